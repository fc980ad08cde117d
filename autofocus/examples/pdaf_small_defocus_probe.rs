//! Does a region near its focus read its small defocus (diagnostic)?
//! `cargo run --release -p svaf-autofocus --example pdaf_small_defocus_probe -- [robot_dir]`.
//!
//! Renders the robot scene noiselessly with the focus off the truth by `delta` and prints, per
//! case, the ratio of the correction each confident region reads (disparity / gain) to the one
//! it needs (`-delta`), as percentiles over regions (1 = reads its defocus, 0 = reads none):
//! `exact` (focus = truth + delta per pixel), `region` (each region at its mean true depth +
//! delta, so the focus map steps at region borders as in the loop), `flat` (the robot texture on
//! a plane at 2 D, focus 2 D + delta: no depth edges, no focus steps).
use svaf_autofocus::disparity::{self, DisparityParams};
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::pdaf::DisparityGain;
use svaf_autofocus::regions::{self, RegionParams};
use svaf_autofocus::simulator::Scene;
use svaf_autofocus::{metrics, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn main() {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let robot = Scene::load(std::path::Path::new(&dir)).expect("robot scene");
    let gain =
        DisparityGain::from_calibration(&Calibration::nominal(OpticsConfig::prototype(), 2.0))
            .unwrap();
    let truth = robot.depth_d.clone();
    let (w, h) = truth.size();
    let interior = metrics::away_from_depth_edges(&truth, 0.3, 64);
    // Regions from an in-focus capture, as the loop's second segmentation sees them.
    let mut cam = DualPixelCamera::prototype(robot.clone(), None, 0).unwrap();
    let sharp = cam.capture(&truth).unwrap();
    let seg = regions::superpixels(&sharp.image, &RegionParams::default());
    let mean_truth = regions::mean_per_region(&seg, &truth);
    let est =
        disparity::by_name(&std::env::var("EST").unwrap_or_else(|_| "pyramid".into())).unwrap();
    let dp = DisparityParams {
        max_disparity_px: 40,
        ..DisparityParams::default()
    };
    let flat = Scene {
        texture: robot.texture.clone(),
        depth_d: GreyImage::filled(w, h, 2.0),
    };
    let mut flat_cam = DualPixelCamera::prototype(flat, None, 0).unwrap();
    // Seams: the flat plane at 2 D with every region's focus off by its own random delta in
    // +-SEAM_D (the focus map steps at every region border).
    let amp: f64 = std::env::var("SEAM_D")
        .ok()
        .map_or(0.6, |v| v.parse().unwrap());
    let mut rng = 12345u64;
    let deltas: Vec<f64> = (0..seg.n_labels)
        .map(|_| {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            amp * (2.0 * ((rng >> 11) as f64 / (1u64 << 53) as f64) - 1.0)
        })
        .collect();
    let focus = GreyImage::from_fn(w, h, |x, y| {
        2.0 + deltas[seg.labels[y * w + x] as usize] as f32
    });
    let cap = flat_cam.capture(&focus).unwrap();
    let e = est
        .estimate(
            cap.left.as_ref().unwrap(),
            cap.right.as_ref().unwrap(),
            &seg,
            &dp,
        )
        .unwrap();
    let mut ratios: Vec<f64> = e
        .iter()
        .enumerate()
        .filter(|(k, e)| e.confidence >= 0.7 && deltas[*k].abs() > 0.1)
        .map(|(k, e)| e.disparity_px / gain.px_per_d_at_focus(2.0 + deltas[k]) / -deltas[k])
        .collect();
    ratios.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| ratios[((ratios.len() - 1) as f64 * p).round() as usize];
    println!(
        "seams (flat 2 D, region focus 2 +- {amp} D): n {} p10 {:+.2} p25 {:+.2} median {:+.2} p75 {:+.2} p90 {:+.2}",
        ratios.len(), q(0.1), q(0.25), q(0.5), q(0.75), q(0.9)
    );
    if std::env::var("SEAM_ONLY").is_ok() {
        return;
    }
    for delta in [0.05f32, -0.1, 0.1, 0.3] {
        for case in ["exact", "region", "flat"] {
            let focus = match case {
                "exact" => GreyImage::from_fn(w, h, |x, y| truth.get(x, y) + delta),
                "region" => GreyImage::from_fn(w, h, |x, y| {
                    mean_truth[seg.labels[y * w + x] as usize] as f32 + delta
                }),
                _ => GreyImage::filled(w, h, 2.0 + delta),
            };
            let cap = if case == "flat" {
                flat_cam.capture(&focus).unwrap()
            } else {
                cam.capture(&focus).unwrap()
            };
            let (l, r) = (cap.left.unwrap(), cap.right.unwrap());
            let e = est.estimate(&l, &r, &seg, &dp).unwrap();
            let f_r = regions::mean_per_region(&seg, &focus);
            let mut inside = vec![0usize; seg.n_labels];
            for (i, &lab) in seg.labels.iter().enumerate() {
                inside[lab as usize] += interior[i] as usize;
            }
            let mut all = Vec::new();
            let mut int = Vec::new();
            for (k, e) in e.iter().enumerate() {
                if e.confidence < 0.7 {
                    continue;
                }
                let read = e.disparity_px / gain.px_per_d_at_focus(f_r[k]);
                let ratio = read / -(delta as f64);
                all.push(ratio);
                if inside[k] as f64 > 0.9 * e.n_px as f64 {
                    int.push(ratio);
                }
            }
            let pct = |v: &mut Vec<f64>| {
                v.sort_by(|a, b| a.total_cmp(b));
                let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
                format!(
                    "n {:3}  p10 {:+.2}  p25 {:+.2}  median {:+.2}  p75 {:+.2}  p90 {:+.2}",
                    v.len(),
                    q(0.1),
                    q(0.25),
                    q(0.5),
                    q(0.75),
                    q(0.9)
                )
            };
            println!("delta {delta:+.2} D {case:>6}: all      {}", pct(&mut all));
            if case != "flat" {
                println!("                  {case:>6}: interior {}", pct(&mut int));
            }
        }
    }
}
