//! PDAF accuracy per scene and capture (release build):
//! `cargo run --release -p svaf-autofocus --example pdaf_study [-- robot_dir]`.
//!
//! Prints a Markdown table: scene, start focus, capture, depth RMSE over all pixels and over
//! confident pixels, RMS update, status; then the dynamic-scene and failure-mode tables.

use std::path::PathBuf;
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::{self, flags, DisparityGain, PdafParams};
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig};
use svaf_autofocus::{metrics, scenes, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn camera(scene: Scene, noise: Option<NoiseModel>, seed: u64) -> DualPixelCamera<GeometricKernel> {
    let optics = OpticsConfig::prototype();
    DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            dual_pixel: true,
            noise,
            seed,
            normalize_coverage: std::env::var("PDAF_NONORM").is_err(),
            ..SimConfig::default()
        },
    )
    .expect("camera")
}

fn gain() -> DisparityGain {
    DisparityGain::from_calibration(&Calibration::nominal(OpticsConfig::prototype(), 2.0))
        .expect("gain")
}

fn rmse_conf(d: &GreyImage, t: &GreyImage, f: &[u8]) -> (f64, f64) {
    let mask: Vec<bool> = f.iter().map(|&b| b & flags::LOW_TEXTURE == 0).collect();
    let share = mask.iter().filter(|&&m| m).count() as f64 / mask.len() as f64;
    (metrics::rmse_masked(d, t, Some(&mask)), share)
}

fn study(name: &str, scene: Scene, start: f64, p: &PdafParams) {
    let truth = scene.depth_d.clone();
    let mut cam = camera(scene, Some(NoiseModel::default()), 1);
    let p = PdafParams {
        start_focus_d: Some(start),
        tolerance_d: 0.0,
        ..p.clone()
    };
    let t0 = std::time::Instant::now();
    let out = pdaf::run(&mut cam, gain(), &p, None).expect("pdaf");
    let secs = t0.elapsed().as_secs_f64();
    for s in &out.history {
        let (rc, share) = rmse_conf(&s.depth_d, &truth, &s.flags);
        println!(
            "| {name} | {start:.1} | {} | {:.3} | {:.3} ({:.0} %) | {:.3} | {} / {} |",
            s.captures,
            metrics::rmse(&s.depth_d, &truth),
            rc,
            share * 100.0,
            s.rms_update_d,
            s.n_regions,
            s.n_superpixels
        );
    }
    eprintln!("{name}: {:?}, {secs:.1} s", out.status);
}

fn main() {
    let robot_dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared/data/scenes/robot"));
    let nseg: usize = std::env::var("PDAF_SEG")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600);
    let p = PdafParams {
        regions: svaf_autofocus::regions::RegionParams {
            n_segments: nseg,
            merge: std::env::var("PDAF_NOMERGE").is_err(),
            ..Default::default()
        },
        ..PdafParams::default()
    };
    println!("| scene | start (D) | captures | depth RMSE (D) | RMSE confident (share) | RMS update (D) | regions / superpixels |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    let only = std::env::var("PDAF_ONLY").unwrap_or_default();
    let want = |s: &str| only.is_empty() || s.contains(&only);
    if want("plane") {
        for (d, start) in [(3.2f32, 2.0), (1.3, 2.0), (3.6, 0.0), (0.4, 4.0)] {
            study(
                &format!("plane 192x128 at {d} D"),
                scenes::tilted_plane(192, 128, d, d, 6),
                start,
                &p,
            );
        }
    }
    if want("tilted") {
        for start in [2.0, 0.0, 4.0] {
            study(
                "tilted plane 256x192 (1-3 D)",
                scenes::tilted_plane(256, 192, 1.0, 3.0, 4),
                start,
                &p,
            );
        }
    }
    if want("step") {
        for start in [2.0, 0.0, 4.0] {
            study(
                "step edge 256x192 (0.8|3.1 D)",
                scenes::step_edge(256, 192, 0.8, 3.1, 5),
                start,
                &p,
            );
        }
    }
    if want("robot") {
        if let Ok(scene) = Scene::load(&robot_dir) {
            for start in [2.0, 0.0] {
                study("robot 1024x1024", scene.clone(), start, &p);
            }
        }
    }
}
