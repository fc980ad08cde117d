use svaf_autofocus::focus::by_name;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::simulator::{SimConfig, SimulatedCamera};
use svaf_autofocus::{scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;
fn main() {
    let (w, h) = (96, 64);
    let scene = scenes::step_edge(w, h, 0.8, 3.1, 3);
    let mut cam = SimulatedCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &Calibration::nominal(OpticsConfig::prototype(), 2.0),
        SimConfig {
            seed: 5,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let m = by_name("tenengrad").unwrap();
    for f in [0.5, 0.8, 1.0, 2.0, 3.0] {
        let img = cam.capture(&GreyImage::filled(w, h, f)).unwrap().image;
        let n = cam
            .render(
                &GreyImage::filled(w, h, f),
                svaf_autofocus::kernel::PupilPart::Full,
            )
            .unwrap();
        println!(
            "focus {f}: TL {:.5} (noiseless {:.5}) BL {:.5} mean {:.3}",
            m.score(&img.crop(12, 0, 24, 16)),
            m.score(&n.crop(12, 0, 24, 16)),
            m.score(&img.crop(12, 40, 24, 16)),
            img.crop(12, 0, 24, 16).mean()
        );
    }
}
