//! Where one PDAF iteration's time goes, finer than `svaf-calib bench --filter pdaf`.
//!
//! `cargo run --release -p svaf-autofocus --example pdaf_profile [-- robot_dir [repeats]]`.
//! Renders the robot pair at a uniform 2 D (1024x1024 here, not mirrored to 1224 like the
//! bench) and prints the minimum ms (over `repeats`; robust to the machine's load) of the disparity estimate on the loop's regions, the
//! whole-image estimate, a first-frame [`PdafLoop::update`] (a fresh loop), one segmenting anew
//! (a moving scene, [`PdafLoop::resegment_next`]) and one while tracking.

use std::time::Instant;
use svaf_autofocus::disparity::{self, DisparityParams};
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams};
use svaf_autofocus::simulator::{Scene, SimConfig};
use svaf_autofocus::superpixel::Segmentation;
use svaf_autofocus::{Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn min_ms(n: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut v: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    // The minimum: this 2-core machine is shared, and the minimum is what the code costs.
    v[0]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let n: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(15);
    let scene = Scene::load(std::path::Path::new(&dir)).expect("robot scene");
    let (w, h) = scene.texture.size();
    let optics = OpticsConfig::prototype();
    let calib = Calibration::nominal(optics, 2.0);
    let mut cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &calib,
        SimConfig::default(),
    )
    .unwrap();
    let cap = cam.capture(&GreyImage::filled(w, h, 2.0)).unwrap();
    let gain = DisparityGain::from_calibration(&calib).unwrap();
    let mut lp = PdafLoop::new((w, h), cam.working_range_d(), gain, PdafParams::default()).unwrap();
    lp.update(&cap).unwrap();
    lp.update(&cap).unwrap();
    let seg = lp.regions().expect("kept regions").clone();
    let (l, r) = (cap.left.clone().unwrap(), cap.right.clone().unwrap());
    let dp = DisparityParams {
        noise_sigma: Some(0.01),
        ..lp.params.disparity
    };
    let est = disparity::by_name("pyramid").unwrap();
    let one = Segmentation {
        width: w,
        height: h,
        labels: vec![0; w * h],
        n_labels: 1,
    };
    println!(
        "{w}x{h}, {} regions, {} threads",
        seg.n_labels,
        rayon::current_num_threads()
    );
    println!(
        "estimate (regions)      {:8.2} ms",
        min_ms(n, || {
            est.estimate(&l, &r, &seg, &dp).unwrap();
        })
    );
    println!(
        "estimate (whole image)  {:8.2} ms",
        min_ms(n, || {
            est.estimate(&l, &r, &one, &dp).unwrap();
        })
    );
    let mut first = Vec::new();
    println!(
        "update (first frame)    {:8.2} ms",
        min_ms(n, || {
            let mut fresh =
                PdafLoop::new((w, h), cam.working_range_d(), gain, PdafParams::default()).unwrap();
            first.push(fresh.update(&cap).unwrap().times);
        })
    );
    print_stage_minima(&first);
    let mut moving = Vec::new();
    println!(
        "update (moving scene)   {:8.2} ms",
        min_ms(n, || {
            lp.resegment_next();
            moving.push(lp.update(&cap).unwrap().times);
        })
    );
    print_stage_minima(&moving);
    let mut stages = Vec::new();
    println!(
        "update (tracking)       {:8.2} ms",
        min_ms(n, || {
            stages.push(lp.update(&cap).unwrap().times);
        })
    );
    print_stage_minima(&stages);
}

/// Each stage's minimum over the timed updates.
fn print_stage_minima(stages: &[svaf_autofocus::pdaf::StageTimes]) {
    let m = |f: fn(&svaf_autofocus::pdaf::StageTimes) -> f64| {
        stages.iter().map(f).fold(f64::INFINITY, f64::min)
    };
    println!(
        "  stage minima: regions {:.2}, estimate {:.2}, merge {:.2}, update {:.2}, pattern {:.2} ms",
        m(|t| t.regions_ms),
        m(|t| t.estimate_ms),
        m(|t| t.merge_ms),
        m(|t| t.update_ms),
        m(|t| t.pattern_ms)
    );
}
