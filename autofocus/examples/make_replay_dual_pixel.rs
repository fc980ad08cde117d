//! Write the shipped dual-pixel replay sample (the format of `replay_dual_pixel.rs`): a 256x192
//! step edge (0.8 D left | 3.1 D right, texture seed 5) captured by the dual-pixel simulator at 9
//! uniform foci 0, 0.5, .., 4 D, detector noise on (seed 7), 8-bit sRGB PNG views, with the true
//! depth. Regenerates byte-identically:
//! `cargo run --release -p svaf-autofocus --example make_replay_dual_pixel -- measurements/replay_dual_pixel`
//! (the folder must not exist).
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::replay_dual_pixel::{write_replay_dual_pixel, BitDepth, DualPixelPair};
use svaf_autofocus::simulator::{NoiseModel, SimConfig};
use svaf_autofocus::{scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn main() {
    let out = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "measurements/replay_dual_pixel".into());
    let (w, h) = (256, 192);
    let optics = OpticsConfig::prototype();
    let scene = scenes::step_edge(w, h, 0.8, 3.1, 5);
    let truth = scene.depth_d.clone();
    let mut cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            noise: Some(NoiseModel::default()),
            seed: 7,
            ..SimConfig::default()
        },
    )
    .expect("camera");
    let pairs: Vec<DualPixelPair> = (0..=8)
        .map(|i| {
            let f = i as f64 * 0.5;
            let c = cam
                .capture(&GreyImage::filled(w, h, f as f32))
                .expect("capture");
            DualPixelPair {
                focus_d: f,
                left: c.left.expect("left view"),
                right: c.right.expect("right view"),
            }
        })
        .collect();
    write_replay_dual_pixel(
        std::path::Path::new(&out),
        &pairs,
        Some((0.0, 4.0)),
        Some(&truth),
        BitDepth::Eight,
    )
    .expect("write replay");
    println!("wrote {out}");
}
