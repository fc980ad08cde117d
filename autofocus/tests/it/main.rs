//! The crate's integration tests, one test executable: one module per topic. PDAF on small
//! images only.

mod convergence;
mod depth_edges;
mod disparity;
mod replays;
mod tracking;

use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::DisparityGain;
use svaf_autofocus::simulator::{Scene, SimConfig};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn calib() -> Calibration {
    Calibration::nominal(OpticsConfig::prototype(), 2.0)
}

fn gain() -> DisparityGain {
    DisparityGain::from_calibration(&calib()).unwrap()
}

fn dual_camera(scene: Scene, noise: bool) -> DualPixelCamera<GeometricKernel> {
    dual_camera_lit(scene, noise, true)
}

/// [`dual_camera`] with the throughput's dimming on or off.
fn dual_camera_lit(
    scene: Scene,
    noise: bool,
    apply_throughput: bool,
) -> DualPixelCamera<GeometricKernel> {
    let cfg = SimConfig {
        apply_throughput,
        noise: if noise {
            Some(Default::default())
        } else {
            None
        },
        ..SimConfig::default()
    };
    DualPixelCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib(),
        cfg,
    )
    .unwrap()
}
