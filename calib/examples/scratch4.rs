use nalgebra::Matrix3;
use svaf_calib::register::{
    corners::CornerDetector, gray::GrayF32, lattice, synth::SynthCapture, RegisterConfig,
};
#[path = "scratch.rs"]
#[allow(dead_code)]
mod s;
fn main() {
    let pat = GrayF32::from_image(&image::open("measurements/slm_checkerboard.png").unwrap());
    let h = Matrix3::new(2.0, 0.05, 800.0, 0.03, 2.0, 250.0, 1e-5, 0.0, 1.0);
    let cap = GrayF32::from_image(&SynthCapture::prototype_like(h, 3).render(&pat));
    let cfg = RegisterConfig::default();
    let c = cfg.detector.detect(&cap);
    let l = lattice::grow(&c, 0.3, 6);
    println!(
        "{} cands, lattice {} spacing {}",
        c.len(),
        l.nodes.len(),
        l.spacing_px
    );
    s::dump(&cap, &c, "/tmp/cands4.png");
    dbg(&c);
}
#[allow(dead_code)]
fn dbg(c: &[svaf_calib::register::corners::Candidate]) {
    let mut v: Vec<_> = c.to_vec();
    v.sort_by(|a, b| b.strength.total_cmp(&a.strength));
    for p in v.iter().take(45) {
        let nn = c
            .iter()
            .filter(|q| (q.x - p.x).hypot(q.y - p.y) > 0.0)
            .map(|q| (q.x - p.x).hypot(q.y - p.y))
            .fold(f64::MAX, f64::min);
        println!("{:.0} {:.0} s {:.4} nn {:.1}", p.x, p.y, p.strength, nn);
    }
}
