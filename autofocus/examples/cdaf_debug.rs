use svaf_autofocus::cdaf::{self, CdafParams, Variant};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::scenes;
use svaf_autofocus::simulator::{SimConfig, SimulatedCamera};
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
    let out = cdaf::run(
        &mut cam,
        &CdafParams {
            variant: Variant::ThreeCapture,
            n_segments: 40,
            ..Default::default()
        },
    )
    .unwrap();
    for r in &out.history {
        println!("caps {}", r.captures);
        for y in (0..h).step_by(8) {
            let row: Vec<String> = (0..w)
                .step_by(6)
                .map(|x| format!("{:.2}", r.depth_d.get(x, y)))
                .collect();
            println!("  {}", row.join(" "));
        }
    }
}
