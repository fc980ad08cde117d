//! Renderer check: PSNR of renders at uniform and split focus maps near a 1.3 D plane against
//! the render at its depth (it must rise monotonically as the focus nears the depth):
//! `cargo run --release -p svaf-autofocus --example psnr_probe`.
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::simulator::SimConfig;
use svaf_autofocus::{metrics, scenes, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;
fn main() {
    let optics = OpticsConfig::prototype();
    let scene = scenes::tilted_plane(192, 128, 1.3, 1.3, 6);
    let truth = scene.depth_d.clone();
    let cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            dual_pixel: true,
            noise: None,
            seed: 1,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let o = cam.render(&truth, PupilPart::Full).unwrap();
    for f in [
        1.28f32, 1.29, 1.295, 1.299, 1.2999, 1.3, 1.3001, 1.301, 1.305, 1.31, 1.32, 1.35,
    ] {
        let r = cam
            .render(&GreyImage::filled(192, 128, f), PupilPart::Full)
            .unwrap();
        println!("uniform {f}: {:.2} dB", metrics::psnr(&r, &o, 1.0));
    }
    for (a, b) in [
        (1.299f32, 1.301f32),
        (1.2999, 1.3001),
        (1.29, 1.31),
        (1.3, 1.31),
    ] {
        let m = GreyImage::from_fn(192, 128, |x, _| if x < 96 { a } else { b });
        let r = cam.render(&m, PupilPart::Full).unwrap();
        println!("split {a}|{b}: {:.2} dB", metrics::psnr(&r, &o, 1.0));
    }
}
