use nalgebra::Matrix3;
use svaf_calib::register::{
    self, corners::CornerDetector, gray::GrayF32, homography, lattice, subpix, synth::SynthCapture,
};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let pat = GrayF32::from_image(&image::open(&a[1]).unwrap());
    let pv = register::analyse_pattern(&pat, "pattern").unwrap();
    let cfg = register::RegisterConfig {
        ..Default::default()
    };
    for (k, ht) in [
        Matrix3::new(
            2.735, 0.0016, 265.6, -0.011, -2.734, 2619.0, 8e-7, 2.7e-6, 1.0,
        ),
        Matrix3::new(2.6, 0.15, 265.6, -0.1, -2.7, 2619.0, 3e-5, -2e-5, 1.0),
        Matrix3::new(2.9, -0.2, 200.0, 0.1, 2.8, -150.0, -2e-5, 4e-5, 1.0),
    ]
    .iter()
    .enumerate()
    {
        let t = std::time::Instant::now();
        let sc = SynthCapture::prototype_like(*ht, 1 + k as u64);
        let img = sc.render(&pat);
        img.to_rgb8().save(format!("/tmp/synth{k}.png")).unwrap();
        let cap = GrayF32::from_image(&img);
        let tr = t.elapsed();
        let cv = match register::analyse_capture(&cap, "synth", &cfg, 88) {
            Ok(v) => v,
            Err(e) => {
                println!("{e}");
                continue;
            }
        };
        let hinv = ht.try_inverse().unwrap();
        let slm_pts: Vec<(f64, f64)> = pv.lattice.nodes.iter().map(|n| (n.x, n.y)).collect();
        let cands = cfg.detector.detect(&cap);
        let coarse = lattice::grow(&cands, 0.3, 6);
        let flat = cap.flat_field(102);
        for (name, base) in [("raw", &cap), ("flat", &flat)] {
            for sm in [0.0, 1.0, 2.0] {
                let img = base.gaussian(sm);
                for win in [0.15, 0.25, 0.35] {
                    let mut l = coarse.clone();
                    l.nodes = coarse
                        .nodes
                        .iter()
                        .filter_map(|n| {
                            subpix::refine_corner(&img, n.x, n.y, win * coarse.spacing_px, 40)
                                .map(|(x, y)| lattice::Node { x, y, ..*n })
                        })
                        .collect();
                    let v = register::BoardView {
                        lattice: l,
                        ..cv.clone()
                    };
                    let r = register::register_views(&pv, &v, &cfg).unwrap();
                    let truth_rms = (slm_pts
                        .iter()
                        .map(|p| {
                            let q = homography::apply(&hinv, p.0, p.1);
                            let e = homography::apply(&r.homography, q.0, q.1);
                            (e.0 - p.0).powi(2) + (e.1 - p.1).powi(2)
                        })
                        .sum::<f64>()
                        / slm_pts.len() as f64)
                        .sqrt();
                    println!("H{k} {name} sm {sm} win {win}: rms {:.3} truth {:.3} points {} mirrored {}", r.rms_px, truth_rms, r.points, r.mirrored);
                }
            }
        }
        println!("render {:?}", tr);
    }
}
