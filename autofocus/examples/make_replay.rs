//! Write a small simulated focal stack as a replay folder (the format of `replay.rs`).
//! `cargo run --release -p svaf-autofocus --example make_replay -- measurements/replay_step_edge`
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::simulator::{SimConfig, SimulatedCamera};
use svaf_autofocus::{scenes, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "measurements/replay_step_edge".into());
    let (w, h) = (64, 48);
    let optics = OpticsConfig::prototype();
    let cam = SimulatedCamera::new(
        scenes::step_edge(w, h, 1.0, 3.0, 5),
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig::default(),
    )
    .expect("camera");
    let stack: Vec<(f64, GreyImage)> = (0..=8)
        .map(|i| {
            let f = i as f64 * 0.5;
            let img = cam
                .render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)
                .expect("render");
            (f, img)
        })
        .collect();
    svaf_autofocus::replay::write_replay(std::path::Path::new(&out), &stack, Some((0.0, 4.0)))
        .expect("write replay");
    println!("wrote {out}");
}
