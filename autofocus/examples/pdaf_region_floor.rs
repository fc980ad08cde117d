//! The floor of a region-wise focus map on the robot scene (diagnostic):
//! `cargo run --release -p svaf-autofocus --example pdaf_region_floor -- [robot_dir]`.
//!
//! PDAF estimates one disparity per region, so its focus map is one surface per region. Here
//! every region is given its *true* surface, an oracle no estimator can beat: `constant` (the
//! region's mean true depth) or `planar` (the least-squares plane through its true depths, the
//! loop's default [`svaf_autofocus::pdaf::FocalSurface::Planar`] at best). Printed: the RMS
//! error against the per-pixel true depth, overall and beyond 16 px of a depth edge (a jump of
//! more than 0.3 D), for SLIC superpixels of the in-focus capture, of a capture at a uniform
//! 2 D, and of the noise-free texture itself, at 600 (the loop's default) to 5000 regions.
//! Also the simulator's own floor: it renders depth in 0.1 D layers at each layer's mean depth.
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::regions::{self, RegionParams};
use svaf_autofocus::simulator::{Scene, SimConfig};
use svaf_autofocus::{metrics, Camera, GreyImage};

fn main() {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let robot = Scene::load(std::path::Path::new(&dir)).expect("robot scene");
    let truth = robot.depth_d.clone();
    let (w, h) = truth.size();
    let away16 = metrics::away_from_depth_edges(&truth, 0.3, 16);
    println!(
        "robot {w}x{h}; {:.1} % of pixels within 16 px of a depth edge",
        100.0 * away16.iter().filter(|&&a| !a).count() as f64 / (w * h) as f64
    );
    // The simulator's layers: depth rounded to `depth_step_d`, each layer at its mean depth.
    let ds = SimConfig::default().depth_step_d;
    let mut layer: std::collections::BTreeMap<i64, (f64, usize)> = Default::default();
    for &d in &truth.data {
        let e = layer.entry((d as f64 / ds).round() as i64).or_default();
        e.0 += d as f64;
        e.1 += 1;
    }
    let layer_sq: Vec<f64> = truth
        .data
        .iter()
        .map(|&d| {
            let (s, n) = layer[&((d as f64 / ds).round() as i64)];
            (d as f64 - s / n as f64).powi(2)
        })
        .collect();
    println!(
        "simulator layers ({ds} D): rendered depth vs true depth {:.3} D RMS",
        metrics::rms_of_sq(&layer_sq, None)
    );
    let mut cam = DualPixelCamera::prototype(robot.clone(), None, 0).unwrap();
    let sharp = cam.capture(&truth).unwrap().image;
    let uniform = cam.capture(&GreyImage::filled(w, h, 2.0)).unwrap().image;
    println!("SLIC on             regions | constant: all  >16px | planar: all  >16px  (D RMS)");
    for (name, img) in [
        ("in-focus capture", &sharp),
        ("capture at 2 D", &uniform),
        ("texture", &robot.texture),
    ] {
        for n in [600usize, 1200, 2400, 5000] {
            let rp = RegionParams {
                n_segments: n,
                ..RegionParams::default()
            };
            let seg = regions::superpixels(img, &rp);
            let (c, p) = metrics::region_oracle_sq(&seg, &truth);
            println!(
                "{name:>16} {:>10} |     {:.3}  {:.3}     |   {:.3}  {:.3}",
                seg.n_labels,
                metrics::rms_of_sq(&c, None),
                metrics::rms_of_sq(&c, Some(&away16)),
                metrics::rms_of_sq(&p, None),
                metrics::rms_of_sq(&p, Some(&away16))
            );
        }
    }
}
