//! PDAF accuracy per scene and capture, dynamic scenes and failure modes (release build):
//! `cargo run --release -p svaf-autofocus --example pdaf_study [-- robot_dir]`.
//! `PDAF_SEAM_STEP=0` turns the focus seams off (`PdafParams::seam_step_d`),
//! `PDAF_QUADRANT_ROW_STEP=1` reads the quadrant slopes on every row
//! (`PdafParams::quadrant_row_step`), `PDAF_FILL_GUARD=0` turns the fill guard off
//! (`PdafParams::edge_fill_guard_d`), `PDAF_ONLY=static|segments|dynamic|failure|robot|probe` runs one section.
//!
//! Prints Markdown tables (the committed copy is `measurements/studies/pdaf_study.md`):
//! 1. static scenes from several starts: depth RMSE per capture over all pixels and away from
//!    depth edges (more than 16 px from a jump of 0.3 D), confident share, status;
//! 2. the step edge against the superpixel count, with the floor of the loop's regions;
//! 3. dynamic scenes, one capture per frame, each frame's estimate setting the next frame's
//!    focus: an approaching plane and a moving square, the focus error per frame;
//! 4. failure modes: detector noise, no texture, saturation, a mis-registered SLM.
//!
//! Environment: `PDAF_ONLY=static|segments|dynamic|failure|robot|probe` runs one part, `PDAF_SEG` sets the
//! superpixel count of the small scenes (default 48), `PDAF_NONORM` turns the simulator's
//! coverage normalisation off.

use std::path::PathBuf;
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::pdaf::{self, flags, DisparityGain, MisregisteredCamera, PdafLoop, PdafParams};
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig};
use svaf_autofocus::{metrics, scenes, Camera, GreyImage};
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

fn params(n_segments: usize) -> PdafParams {
    let mut p = PdafParams {
        tolerance_d: 0.0,
        ..PdafParams::default()
    };
    p.regions.n_segments = n_segments;
    if let Some(v) = std::env::var("PDAF_SEAM_STEP")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        p.seam_step_d = v;
    }
    if let Some(v) = std::env::var("PDAF_QUADRANT_ROW_STEP")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        p.quadrant_row_step = v;
    }
    if let Some(v) = std::env::var("PDAF_FILL_GUARD")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        p.edge_fill_guard_d = v;
    }
    p
}

/// Depth RMSE over all pixels and away from depth edges (and that mask's share).
fn errors(est: &GreyImage, truth: &GreyImage) -> (f64, f64, f64) {
    let mask = metrics::away_from_depth_edges(truth, 0.3, 16);
    let share = mask.iter().filter(|&&m| m).count() as f64 / mask.len() as f64;
    (
        metrics::rmse(est, truth),
        metrics::rmse_masked(est, truth, Some(&mask)),
        share,
    )
}

/// The oracle all-in-focus image (noiseless, focus = true depth) and the PSNR of a noisy
/// capture at the true depth against it (the noise floor of the AIF column).
fn oracle(cam: &mut DualPixelCamera<GeometricKernel>, truth: &GreyImage) -> (GreyImage, f64) {
    let o = cam.render(truth, PupilPart::Full).expect("oracle");
    let c = cam.capture(truth).expect("capture");
    let floor = metrics::psnr(&c.image, &o, 1.0);
    (o, floor)
}

fn study<C: Camera>(
    name: &str,
    cam: &mut C,
    truth: &GreyImage,
    start: f64,
    p: &PdafParams,
    oracle: &GreyImage,
) {
    let p = PdafParams {
        start_focus_d: Some(start),
        ..p.clone()
    };
    let t0 = std::time::Instant::now();
    let out = pdaf::run(cam, gain(), &p, None).expect("pdaf");
    let secs = t0.elapsed().as_secs_f64();
    for s in &out.history {
        let (all, away, share) = errors(&s.depth_d, truth);
        let last = s.captures == out.captures;
        // The capture of this step was taken at the previous step's focus map.
        let aif = metrics::psnr(&s.image, oracle, 1.0);
        println!(
            "| {name} | {start:.1} | {} | {all:.3} | {away:.3} ({:.0} %) | {aif:.2} | {:.0} % | {:.3} | {}{} |",
            s.captures,
            share * 100.0,
            s.confident_fraction * 100.0,
            s.rms_update_d,
            if s.probed { "probe" } else { "" },
            if last { format!(" {:?}", out.status) } else { String::new() },
        );
    }
    eprintln!("{name} from {start}: {:?}, {secs:.1} s", out.status);
}

fn static_scenes(nseg: usize) {
    println!("\n## Static scenes\n");
    println!("| scene | start (D) | captures | depth RMSE (D) | away from edges (share) | capture PSNR vs oracle (dB) | confident | RMS update (D) | status |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let p = params(nseg);
    let mut floors = Vec::new();
    let mut run = |name: &str, scene: Scene, start: f64| {
        let truth = scene.depth_d.clone();
        let mut cam = camera(scene, Some(NoiseModel::default()), 1);
        let (o, floor) = oracle(
            &mut camera(cam.sim.scene.clone(), Some(NoiseModel::default()), 99),
            &truth,
        );
        if !floors.iter().any(|(n, _)| n == name) {
            floors.push((name.to_string(), floor));
        }
        study(name, &mut cam, &truth, start, &p, &o);
    };
    for (d, start) in [(3.2f32, 2.0), (1.3, 2.0), (3.6, 0.0), (0.4, 4.0)] {
        run(
            &format!("plane 192x128 at {d} D"),
            scenes::tilted_plane(192, 128, d, d, 6),
            start,
        );
    }
    for start in [2.0, 0.0, 4.0] {
        run(
            "tilted plane 256x192 (1-3 D)",
            scenes::tilted_plane(256, 192, 1.0, 3.0, 4),
            start,
        );
    }
    for start in [2.0, 0.0, 4.0] {
        run(
            "step edge 256x192 (0.8 / 3.1 D)",
            scenes::step_edge(256, 192, 0.8, 3.1, 5),
            start,
        );
    }
    println!();
    for (name, floor) in floors {
        println!("oracle noise floor {name}: a capture at the true depth, PSNR {floor:.2} dB");
    }
}

/// The step edge against the superpixel count: after 4 captures, the depth RMSE, the floor of
/// the loop's final regions (each at its own true surface, [`metrics::region_oracle_sq`]) and
/// the share of pixels in regions that straddle the edge. The two halves have different
/// textures of the same statistics, so SLIC finds no colour edge there: its regions meet the
/// depth edge only where its grid puts a boundary (48 superpixels on 256x192: a 32-px grid,
/// one boundary at x = 128, the edge). First, what an edge misplaced by a few pixels costs
/// over all pixels even with both sides exact.
fn segments_sweep() {
    println!("\n## Step edge 256x192 (0.8 / 3.1 D) against the superpixel count (4 captures)\n");
    let scene = scenes::step_edge(256, 192, 0.8, 3.1, 5);
    let truth = scene.depth_d.clone();
    let (w, h) = truth.size();
    // What a misplaced edge costs on its own: the truth with its edge moved right by `b` px.
    let moved: Vec<String> = [1usize, 2, 4, 8, 16]
        .iter()
        .map(|&b| {
            let m = GreyImage::from_fn(w, h, |x, y| truth.get(x.saturating_sub(b), y));
            format!("{b} px {:.3} D", metrics::rmse(&m, &truth))
        })
        .collect();
    println!(
        "The true depth with its edge moved sideways, against itself: {}.\n",
        moved.join(", ")
    );
    println!("| superpixels | grid (px) | start (D) | depth RMSE (D) | away from edges | floor of its regions: constant / plane (D) | pixels in straddling regions | status |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for n in [24usize, 32, 48, 64, 96, 192] {
        for start in [2.0, 0.0, 4.0] {
            let mut cam = camera(scene.clone(), Some(NoiseModel::default()), 1);
            let p = PdafParams {
                start_focus_d: Some(start),
                ..params(n)
            };
            let mut lp =
                PdafLoop::new(cam.size(), cam.working_range_d(), gain(), p.clone()).expect("loop");
            let mut last = None;
            for _ in 0..p.max_captures {
                last = Some(lp.step(&mut cam).expect("step"));
            }
            let s = last.expect("a capture");
            let (all, away, _) = errors(&s.depth_d, &truth);
            let seg = lp.last_regions().expect("regions");
            let (c, pl) = metrics::region_oracle_sq(seg, &truth);
            // A region straddles the edge when it holds pixels on both of its sides.
            let mut sides = vec![[0usize; 2]; seg.n_labels];
            for (i, &l) in seg.labels.iter().enumerate() {
                sides[l as usize][(i % w >= w / 2) as usize] += 1;
            }
            let straddling: usize = seg
                .labels
                .iter()
                .filter(|&&l| sides[l as usize].iter().all(|&k| k > 0))
                .count();
            println!(
                "| {n} | {:.0} | {start:.1} | {all:.3} | {away:.3} | {:.3} / {:.3} | {:.1} % | {} regions, {:.0} % confident |",
                ((w * h) as f64 / n as f64).sqrt(),
                metrics::rms_of_sq(&c, None),
                metrics::rms_of_sq(&pl, None),
                100.0 * straddling as f64 / (w * h) as f64,
                seg.n_labels,
                100.0 * s.confident_fraction,
            );
        }
    }
}

fn robot(dir: &std::path::Path) {
    let Ok(scene) = Scene::load(dir) else {
        eprintln!("robot scene not found at {}", dir.display());
        return;
    };
    println!("\n## Robot (1024x1024, 600 superpixels)\n");
    println!("| scene | start (D) | captures | depth RMSE (D) | away from edges (share) | capture PSNR vs oracle (dB) | confident | RMS update (D) | status |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let truth = scene.depth_d.clone();
    let (o, floor) = oracle(
        &mut camera(scene.clone(), Some(NoiseModel::default()), 99),
        &truth,
    );
    for start in [2.0, 0.0] {
        let mut cam = camera(scene.clone(), Some(NoiseModel::default()), 1);
        study("robot", &mut cam, &truth, start, &params(600), &o);
    }
    println!("\noracle noise floor robot: a capture at the true depth, PSNR {floor:.2} dB");
}

/// The edge probe ([`svaf_autofocus::pdaf::PdafParams::edge_probe_after`]) after the 3rd update:
/// the 4th capture is the probe, so its image (the PSNR column) is not all in focus.
fn edge_probe(nseg: usize, dir: &std::path::Path) {
    println!("\n## Edge probe after the 3rd update (the 4th capture is the probe)\n");
    println!("| scene | start (D) | captures | depth RMSE (D) | away from edges (share) | capture PSNR vs oracle (dB) | confident | RMS update (D) | status |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    let with_probe = |n: usize| PdafParams {
        edge_probe_after: 3,
        ..params(n)
    };
    let mut cases: Vec<(String, Scene, f64, usize)> = Vec::new();
    for start in [2.0, 0.0, 4.0] {
        cases.push((
            "tilted plane 256x192 (1-3 D)".into(),
            scenes::tilted_plane(256, 192, 1.0, 3.0, 4),
            start,
            nseg,
        ));
    }
    for start in [2.0, 0.0, 4.0] {
        cases.push((
            "step edge 256x192 (0.8 / 3.1 D)".into(),
            scenes::step_edge(256, 192, 0.8, 3.1, 5),
            start,
            nseg,
        ));
    }
    if let Ok(scene) = Scene::load(dir) {
        for start in [2.0, 0.0] {
            cases.push(("robot".into(), scene.clone(), start, 600));
        }
    }
    for (name, scene, start, n) in cases {
        let truth = scene.depth_d.clone();
        let (o, _) = oracle(
            &mut camera(scene.clone(), Some(NoiseModel::default()), 99),
            &truth,
        );
        let mut cam = camera(scene, Some(NoiseModel::default()), 1);
        study(&name, &mut cam, &truth, start, &with_probe(n), &o);
    }
}

fn dynamic(nseg: usize, prediction: f64) {
    if prediction == 0.0 {
        println!("\n## Dynamic scenes (one capture per frame; 3 captures on frame 0 first)\n");
    } else {
        println!(
            "\n## Dynamic scenes with motion prediction (`motion_prediction_gain` {prediction}; \
             otherwise as above)\n"
        );
    }
    println!(
        "| scene | speed | frames | focus RMSE per frame (D) | mean | mean away from edges | lagging frames |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    let (w, h) = (256usize, 192usize);
    let frames = 10usize;
    let report = |name: &str, speed: &str, scene_at: &dyn Fn(usize) -> Scene| {
        let s0 = scene_at(0);
        let mut lp = PdafLoop::new(
            (w, h),
            (0.0, 4.0),
            gain(),
            PdafParams {
                start_focus_d: Some(2.0),
                motion_prediction_gain: prediction,
                ..params(nseg)
            },
        )
        .expect("loop");
        let mut cam = camera(s0, Some(NoiseModel::default()), 1);
        for _ in 0..3 {
            lp.step(&mut cam).expect("step");
        }
        let cams = (1..=frames).map(|t| {
            let s = scene_at(t);
            let truth = s.depth_d.clone();
            (
                camera(s, Some(NoiseModel::default()), 10 + t as u64),
                Some(truth),
            )
        });
        let rep = pdaf::track(&mut lp, cams).expect("track");
        let errs: Vec<f64> = rep
            .iter()
            .map(|r| r.focus_rmse_d.unwrap_or(f64::NAN))
            .collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let away = rep
            .iter()
            .map(|r| r.focus_rmse_away_d.unwrap_or(f64::NAN))
            .sum::<f64>()
            / rep.len() as f64;
        let lag = rep.iter().filter(|r| r.lagging).count();
        println!(
            "| {name} | {speed} | {frames} | {} | {mean:.3} | {away:.3} | {lag} |",
            errs.iter()
                .map(|e| format!("{e:.2}"))
                .collect::<Vec<_>>()
                .join(" ")
        );
    };
    for rate in [0.05f32, 0.2, 0.5] {
        report(
            "approaching plane from 1.2 D",
            &format!("{rate} D/frame"),
            &|t| {
                let d = 1.2 + rate * t as f32;
                scenes::tilted_plane(w, h, d.min(3.9), d.min(3.9), 6)
            },
        );
    }
    for speed in [2.0, 8.0, 32.0] {
        report(
            "square 64 px at 3 D over 1 D",
            &format!("{speed} px/frame"),
            &|t| pdaf::moving_square(w, h, t, 64, 40.0, speed, 1.0, 3.0, 7),
        );
    }
}

fn failure(nseg: usize) {
    println!("\n## Failure modes (tilted plane 256x192, 1-3 D, start 2 D, 4 captures)\n");
    println!("| case | depth RMSE (D) | away from edges | status | low texture | saturated | beyond linear | oscillating |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let p = PdafParams {
        start_focus_d: Some(2.0),
        ..params(nseg)
    };
    let line = |name: &str, out: &pdaf::PdafOutput, truth: &GreyImage| {
        let (all, away, _) = errors(&out.depth_d, truth);
        let last = out.history.last().expect("a step");
        println!(
            "| {name} | {all:.3} | {away:.3} | {:?} | {:.0} % | {:.0} % | {:.0} % | {:.0} % |",
            out.status,
            100.0 * last.flag_fraction(flags::LOW_TEXTURE),
            100.0 * last.flag_fraction(flags::SATURATED),
            100.0 * last.flag_fraction(flags::BEYOND_LINEAR),
            100.0 * last.flag_fraction(flags::OSCILLATING),
        );
    };
    let base = scenes::tilted_plane(256, 192, 1.0, 3.0, 4);
    for full_well in [10_000.0, 2_000.0, 500.0, 100.0] {
        let noise = NoiseModel {
            full_well_e: full_well,
            ..NoiseModel::default()
        };
        let mut cam = camera(base.clone(), Some(noise), 1);
        let out = pdaf::run(&mut cam, gain(), &p, None).expect("pdaf");
        line(
            &format!("noise: full well {full_well} e-"),
            &out,
            &base.depth_d,
        );
    }
    let (tl, _) = scenes::textureless(256, 192, 4);
    let mut cam = camera(tl.clone(), Some(NoiseModel::default()), 1);
    let out = pdaf::run(&mut cam, gain(), &p, None).expect("pdaf");
    line("textureless disk and band", &out, &tl.depth_d);
    let flat = Scene::new(GreyImage::filled(256, 192, 0.4), base.depth_d.clone()).expect("scene");
    let mut cam = camera(flat, Some(NoiseModel::default()), 1);
    let out = pdaf::run(&mut cam, gain(), &p, None).expect("pdaf");
    line("no texture at all", &out, &base.depth_d);
    let bright = Scene::new(
        GreyImage::from_fn(256, 192, |x, y| (base.texture.get(x, y) * 2.5).min(1.0)),
        base.depth_d.clone(),
    )
    .expect("scene");
    let mut cam = camera(bright, Some(NoiseModel::default()), 1);
    let out = pdaf::run(&mut cam, gain(), &p, None).expect("pdaf");
    line("overexposed x2.5 (clipped)", &out, &base.depth_d);
    for off in [2i64, 4, 8] {
        let mut cam = MisregisteredCamera {
            inner: camera(base.clone(), Some(NoiseModel::default()), 1),
            offset_px: (off, off),
        };
        let out = pdaf::run(&mut cam, gain(), &p, None).expect("pdaf");
        line(
            &format!("SLM mis-registered by ({off}, {off}) px"),
            &out,
            &base.depth_d,
        );
    }
    let step = scenes::step_edge(256, 192, 0.8, 3.1, 5);
    for off in [0i64, 4] {
        let mut cam = MisregisteredCamera {
            inner: camera(step.clone(), Some(NoiseModel::default()), 1),
            offset_px: (off, 0),
        };
        let out = pdaf::run(&mut cam, gain(), &p, None).expect("pdaf");
        line(
            &format!("step edge, SLM off by ({off}, 0) px"),
            &out,
            &step.depth_d,
        );
    }
}

fn main() {
    let robot_dir = std::env::args()
        .nth(1)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("../shared/data/scenes/robot"));
    let nseg: usize = std::env::var("PDAF_SEG")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(48);
    let only = std::env::var("PDAF_ONLY").unwrap_or_default();
    let want = |s: &str| only.is_empty() || s == only;
    println!("# PDAF study (`cargo run --release -p svaf-autofocus --example pdaf_study`)");
    println!(
        "\nSimulated dual-pixel camera (geometric kernel, prototype optics, nominal calibration"
    );
    println!(
        "with focus offset 2 D), detector noise 10000 e- full well (5000 per view), 3 e- read"
    );
    println!("noise, 10 bits unless stated. Depth RMSE is over all pixels; 'away from edges' over");
    println!("pixels more than 16 px from a depth jump above 0.3 D.");
    if want("static") {
        static_scenes(nseg);
    }
    if want("segments") {
        segments_sweep();
    }
    if want("dynamic") {
        dynamic(nseg, 0.0);
        dynamic(nseg, 1.0);
    }
    if want("failure") {
        failure(nseg);
    }
    if want("robot") {
        robot(&robot_dir);
    }
    if want("probe") {
        edge_probe(nseg, &robot_dir);
    }
}
