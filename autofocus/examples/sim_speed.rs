//! Time one 1024x1024 capture of the robot scene with the geometric model.
//! `cargo run --release -p svaf-autofocus --example sim_speed [SCENE_DIR]`
use std::time::Instant;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::{Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn main() {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let scene = Scene::load(std::path::Path::new(&dir)).expect("scene");
    let (w, h) = scene.texture.size();
    let calib = Calibration::nominal(OpticsConfig::prototype(), 2.0);
    let mut cam = SimulatedCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib,
        SimConfig::default(),
    )
    .expect("camera");
    for (name, f) in [
        ("uniform 2 D", GreyImage::filled(w, h, 2.0)),
        ("uniform 0.5 D", GreyImage::filled(w, h, 0.5)),
        ("oracle", cam.scene.depth_d.clone()),
    ] {
        let mut t = Vec::new();
        for _ in 0..5 {
            let t0 = Instant::now();
            let _ = cam.capture(&f).expect("capture");
            t.push(t0.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(|a, b| a.total_cmp(b));
        println!("{name}: median {:.1} ms (min {:.1})", t[2], t[0]);
    }
}
