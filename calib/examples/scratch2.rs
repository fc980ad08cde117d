use svaf_calib::register::{
    self, corners::CornerDetector, gray::GrayF32, homography, lattice, subpix,
};
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let pat = GrayF32::from_image(&image::open(&a[1]).unwrap());
    let cap = GrayF32::from_image(&image::open(&a[2]).unwrap());
    let pv = register::analyse_pattern(&pat, "pattern").unwrap();
    let cfg = register::RegisterConfig::default();
    let cv = register::analyse_capture(&cap, "capture", &cfg, 88).unwrap();
    let cands = cfg.detector.detect(&cap);
    let coarse = lattice::grow(&cands, 0.3, 6);
    let flat = cap.flat_field(102);
    for (name, base) in [("raw", &cap), ("flat", &flat)] {
        for sm in [0.0, 1.0, 2.0, 4.0] {
            let img = base.gaussian(sm);
            for win in [0.15, 0.2, 0.3, 0.4] {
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
                // affine-free check: RMS of all points
                println!(
                    "{name} sm {sm} win {win}: rms {:.3} points {}",
                    r.rms_px, r.points
                );
            }
        }
    }
    let v = register::BoardView {
        lattice: coarse.clone(),
        ..cv.clone()
    };
    let r = register::register_views(&pv, &v, &cfg).unwrap();
    println!("unrefined: rms {:.3} points {}", r.rms_px, r.points);
    let _ = homography::apply;
}
