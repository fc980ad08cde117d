//! PDAF real-time benchmark for `svaf-calib bench` / `svaf-calib autofocus bench`.
//!
//! One iteration of the loop, [`PdafLoop::update`] (everything but the exposure: noise
//! estimate, superpixels, disparity, merge, focus update, SLM pattern; and a copy of the
//! capture's image into the step, which [`PdafLoop::step`] moves instead), on one 1224x1024
//! dual-pixel pair, writing a 4000x2464 SLM pattern (the prototype generator of
//! `svaf_calib::pattern::bench`: nominal calibration, prototype homography, linear grey
//! response). The pair is rendered once by [`DualPixelCamera`] (noise on, seed 1) at a uniform
//! 2 D from the robot scene (`measurements/scenes/robot`, 1024x1024, mirrored to 1224 columns)
//! or, without it, a synthetic 1224x1024 step edge (0.8 | 3.1 D). The loop runs with
//! [`PdafParams::default`], so the rows follow the loop's defaults.
//!
//! Rows (median wall ms over `runs` runs, after one warm-up):
//! * `pdaf update (first frame)`: a fresh loop each run (construction not timed), so the step
//!   segments and merges; with each stage's median ms and share ([`StageTimes`]) and the 33 ms
//!   real-time target (the prototype's 30 frames/s camera);
//! * `pdaf update (static scene, quadrant slopes)`: one loop again and again with its regions
//!   kept, not tracking, so each update also estimates the regions' quadrants for their slopes
//!   ([`svaf_autofocus::pdaf::FocalSurface::Quadrants`]; the cost of a static scene's capture);
//! * `pdaf update (tracking)`: that loop in tracking mode ([`PdafLoop::set_tracking`], as
//!   [`svaf_autofocus::pdaf::track`] runs it: the neighbours' slopes, no extra estimate), what
//!   each frame costs while following a scene;
//! * `pdaf update (tracking, motion prediction on)`: the tracking row with
//!   `motion_prediction_gain = 1` in tracking mode ([`PdafLoop::set_tracking`]), and its ratio
//!   to the tracking row;
//! * `pdaf update (moving scene, segmented anew)`: that loop with its regions dropped before
//!   every run ([`PdafLoop::resegment_next`]), so each frame segments at the full superpixel
//!   count and merges, as [`svaf_autofocus::pdaf::track`] does after a frame with a large update;
//! * `pdaf update (tracking, again after the peers)`: the tracking row re-measured after the
//!   peers ran, to show how much the machine's load drifted meanwhile;
//! * the peers, on the same views in the same run, by `autofocus/benches/pdaf_peers.py`: the
//!   prototype's box-filter disparity in numpy/OpenCV (the one-step gradient form, and the
//!   block-matching search over the loop's disparity range and over +-16 px) and OpenCV's DIS
//!   optical flow (presets fast and medium), each with the ratios svaf / peer of the first
//!   frame, the static scene, tracking and the frame segmented anew. The Python is
//!   `$SVAF_CV2_PYTHON`, else the first of `.venv-cv2/bin/python`, `/tmp/cvenv/bin/python`,
//!   `python3` that imports cv2 and numpy; without one the row says the peer is unavailable.

use anyhow::{Context, Result};
use std::path::PathBuf;
use std::time::Instant;
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams, StageTimes, Step};
use svaf_autofocus::simulator::{Scene, SimConfig};
use svaf_autofocus::{scenes, Camera, Capture, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// Real-time target per frame, ms.
pub const TARGET_MS: f64 = 33.0;

/// One benchmark row: kernel, size/notes, median ms, extra JSON fields (`, "k": v...`).
pub type Row = (String, String, f64, String);

use super::common::robot_dir;

/// Mirror (or crop) an image to `w` columns and pad/crop to `h` rows the same way.
fn mirror_to(img: &GreyImage, w: usize, h: usize) -> GreyImage {
    let fold = |i: usize, n: usize| -> usize {
        let p = 2 * n.max(2) - 2;
        let j = i % p;
        if j < n {
            j
        } else {
            p - j
        }
    };
    GreyImage::from_fn(w, h, |x, y| {
        img.get(fold(x, img.width), fold(y, img.height))
    })
}

/// The scene (and its name), 1224x1024.
pub fn scene() -> (Scene, &'static str) {
    let (w, h) = (1224, 1024);
    if let Some(s) = robot_dir().and_then(|d| Scene::load(&d).ok()) {
        let tex = mirror_to(&s.texture, w, h);
        let dep = mirror_to(&s.depth_d, w, h);
        if let Ok(s) = Scene::new(tex, dep) {
            return (s, "robot");
        }
    }
    (scenes::step_edge(w, h, 0.8, 3.1, 5), "step edge")
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median per stage and of the wall time.
struct Timing {
    wall_ms: f64,
    stages: StageTimes,
}

/// `one` once to warm up, then `runs` timed calls: the median timing and the last step.
fn timed(runs: usize, mut one: impl FnMut() -> Result<(f64, Step)>) -> Result<(Timing, Step)> {
    let mut last = one()?.1;
    let (mut wall, mut st) = (Vec::new(), Vec::new());
    for _ in 0..runs {
        let (ms, step) = one()?;
        wall.push(ms);
        st.push(step.times);
        last = step;
    }
    Ok((summarise(wall, &st), last))
}

fn summarise(wall: Vec<f64>, st: &[StageTimes]) -> Timing {
    let m = |f: fn(&StageTimes) -> f64| median(st.iter().map(f).collect());
    Timing {
        wall_ms: median(wall),
        stages: StageTimes {
            regions_ms: m(|t| t.regions_ms),
            estimate_ms: m(|t| t.estimate_ms),
            merge_ms: m(|t| t.merge_ms),
            update_ms: m(|t| t.update_ms),
            pattern_ms: m(|t| t.pattern_ms),
        },
    }
}

fn describe(t: &Timing, size: &str) -> (String, String) {
    let s = &t.stages;
    let total = t.wall_ms.max(1e-9);
    let pct = |v: f64| 100.0 * v / total;
    let text = format!(
        "{size}; regions {:.0} %, estimate {:.0} %, merge {:.0} %, update {:.0} %, pattern {:.0} %; \
         target {TARGET_MS} ms ({})",
        pct(s.regions_ms),
        pct(s.estimate_ms),
        pct(s.merge_ms),
        pct(s.update_ms),
        pct(s.pattern_ms),
        if t.wall_ms <= TARGET_MS {
            "met"
        } else {
            "missed"
        }
    );
    let extra = format!(
        ", \"stages_ms\": {{\"regions\": {:.3}, \"estimate\": {:.3}, \"merge\": {:.3}, \"update\": {:.3}, \"pattern\": {:.3}}}, \"target_ms\": {TARGET_MS}, \"target_met\": {}",
        s.regions_ms,
        s.estimate_ms,
        s.merge_ms,
        s.update_ms,
        s.pattern_ms,
        t.wall_ms <= TARGET_MS
    );
    (text, extra)
}

/// A row of `kernel` from a timing (see [`describe`]).
fn timing_row(kernel: &str, t: &Timing, size: &str) -> Row {
    let (text, extra) = describe(t, size);
    (kernel.into(), text, t.wall_ms, extra)
}

/// Run the PDAF benchmark (see the module docs); `runs` is raised to at least 15.
pub fn bench_pdaf(runs: usize) -> Vec<Row> {
    match bench(runs.max(15)) {
        Ok(rows) => rows,
        Err(e) => vec![(
            "pdaf update (not run)".into(),
            format!("{e:#}").replace('"', "'"),
            f64::NAN,
            String::new(),
        )],
    }
}

fn bench(runs: usize) -> Result<Vec<Row>> {
    let optics = OpticsConfig::prototype();
    let calib = Calibration::nominal(optics, 2.0);
    let (scene, name) = scene();
    let (w, h) = scene.texture.size();
    let mut cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &calib,
        SimConfig::default(),
    )
    .context("benchmark dual-pixel camera")?;
    let cap = cam
        .capture(&GreyImage::filled(w, h, 2.0))
        .context("rendering the benchmark pair")?;
    let range = cam.working_range_d();
    let gain = DisparityGain::from_calibration(&calib)?;
    let gen = svaf_calib::pattern::bench::prototype_generator();
    let (sw, sh) = (gen.geom.width, gen.geom.height);
    let new_loop = || -> Result<PdafLoop> {
        Ok(PdafLoop::new((w, h), range, gain, PdafParams::default())?.with_pattern(gen.clone()))
    };
    let size = format!("{w}x{h} {name} -> {sw}x{sh} pattern");
    let mut rows = Vec::new();

    // First frame: a fresh loop per run. `update` copies the capture's image into the step,
    // which `PdafLoop::step` (`update_owned`) does not: 5 MB more than the loop copies.
    let time_first = |lp: &mut PdafLoop, cap: &Capture| -> Result<(f64, Step)> {
        let t0 = Instant::now();
        let s = lp.update(cap)?;
        Ok((t0.elapsed().as_secs_f64() * 1e3, s))
    };
    let mut max_disp = 0;
    let (first, step) = timed(runs, || {
        let mut lp = new_loop()?;
        max_disp = lp.params.disparity.max_disparity_px;
        time_first(&mut lp, &cap)
    })?;
    rows.push(timing_row(
        "pdaf update (first frame)",
        &first,
        &format!(
            "{size}, {} superpixels -> {} regions",
            step.n_superpixels, step.n_regions
        ),
    ));

    // A static scene: one loop again and again, regions kept from its second frame, not
    // tracking: each update also estimates the regions' quadrants (`FocalSurface::Quadrants`).
    let mut lp = new_loop()?;
    lp.update(&cap)?;
    let (stat, _) = timed(runs, || time_first(&mut lp, &cap))?;
    rows.push(timing_row(
        "pdaf update (static scene, quadrant slopes)",
        &stat,
        &size,
    ));

    // Tracking: the same loop in tracking mode (`PdafLoop::set_tracking`, as `pdaf::track`
    // runs it): regions kept, the neighbours' slopes, no extra estimate.
    lp.set_tracking(true);
    let (track, _) = timed(runs, || time_first(&mut lp, &cap))?;
    rows.push(timing_row("pdaf update (tracking)", &track, &size));

    // Tracking with motion prediction (gain 1, `PdafLoop::set_tracking`): what its passes over
    // the focus map add. The scene holds still, so no change repeats and the focus stays the
    // estimate, but every pixel is still tested.
    let mut lp_mp = PdafLoop::new(
        (w, h),
        range,
        gain,
        PdafParams {
            motion_prediction_gain: 1.0,
            ..PdafParams::default()
        },
    )?
    .with_pattern(gen.clone());
    lp_mp.update(&cap)?;
    lp_mp.set_tracking(true);
    let (mp, _) = timed(runs, || time_first(&mut lp_mp, &cap))?;
    rows.push(timing_row(
        "pdaf update (tracking, motion prediction on)",
        &mp,
        &format!(
            "{size}; over tracking {:.2}",
            mp.wall_ms / track.wall_ms.max(1e-9)
        ),
    ));

    // Moving scene: every frame segmented anew at the full count (what `pdaf::track` does after
    // a frame whose update exceeded the lag tolerance).
    let (moving, step) = timed(runs, || {
        lp.resegment_next();
        time_first(&mut lp, &cap)
    })?;
    rows.push(timing_row(
        "pdaf update (moving scene, segmented anew)",
        &moving,
        &format!(
            "{size}, {} superpixels -> {} regions",
            step.n_superpixels, step.n_regions
        ),
    ));

    // Peers.
    let (left, right) = match (&cap.left, &cap.right) {
        (Some(l), Some(r)) => (l, r),
        _ => anyhow::bail!("the benchmark capture has no dual-pixel views"),
    };
    match peers(left, right, &[max_disp, 16], 15, runs) {
        Ok(p) => rows.extend(peer_rows(
            &p,
            max_disp,
            (w, h),
            [&first, &stat, &track, &moving],
        )),
        Err(e) => rows.push((
            "pdaf peers (unavailable)".into(),
            format!("{e:#}").replace('"', "'"),
            f64::NAN,
            String::new(),
        )),
    }
    // The tracking step again: how much the load drifted while the peers ran.
    let (again, _) = timed(runs, || time_first(&mut lp, &cap))?;
    rows.push(timing_row(
        "pdaf update (tracking, again after the peers)",
        &again,
        &size,
    ));
    Ok(rows)
}

/// The peers' rows from their script's JSON `p`, each with the ratios svaf / peer of the
/// first-frame, static-scene, tracking and segmented-anew timings `t`.
fn peer_rows(
    p: &serde_json::Value,
    max_disp: usize,
    (w, h): (usize, usize),
    t: [&Timing; 4],
) -> Vec<Row> {
    let [first, stat, track, moving] = t;
    let mut rows = Vec::new();
    let threads = p["threads"].as_u64().unwrap_or(0);
    let ver = p["cv2"].as_str().unwrap_or("?").to_string();
    let mut peer_ms: Vec<(String, Option<f64>)> = vec![(
        "box-filter gradient disparity (numpy/opencv, 15 px)".into(),
        p["box_gradient_ms"].as_f64(),
    )];
    for r in [max_disp, 16] {
        peer_ms.push((
            format!("box-filter SAD search +-{r} px (numpy/opencv, 15 px)"),
            p["box_sad_ms"][r.to_string()].as_f64(),
        ));
    }
    for preset in ["fast", "medium"] {
        peer_ms.push((
            format!("opencv DIS flow ({preset})"),
            p["dis_ms"][preset].as_f64(),
        ));
    }
    for (k, ms) in peer_ms {
        let Some(ms) = ms else { continue };
        rows.push((
            format!("pdaf peer: {k}"),
            format!(
                "{w}x{h}, cv2 {ver}, {threads} threads; svaf / peer: first frame {:.2}, \
                 static scene {:.2}, tracking {:.2}, segmented anew {:.2}",
                first.wall_ms / ms,
                stat.wall_ms / ms,
                track.wall_ms / ms,
                moving.wall_ms / ms
            ),
            ms,
            format!(
                ", \"ratio_first_over_peer\": {:.4}, \"ratio_static_over_peer\": {:.4}, \
                 \"ratio_tracking_over_peer\": {:.4}, \"ratio_moving_over_peer\": {:.4}",
                first.wall_ms / ms,
                stat.wall_ms / ms,
                track.wall_ms / ms,
                moving.wall_ms / ms
            ),
        ));
    }
    rows
}

/// The Python that runs the peers (see the module notes).
fn cv2_python() -> Result<PathBuf> {
    super::common::find_python(
        "SVAF_CV2_PYTHON",
        &[".venv-cv2/bin/python", "/tmp/cvenv/bin/python"],
        "cv2, numpy",
        "peer unavailable; e.g. python3 -m venv .venv-cv2 && .venv-cv2/bin/pip install numpy \
         opencv-python-headless",
    )
}

use super::autofocus::write_npy;

/// Time the peers on `left`/`right` (their script's JSON).
fn peers(
    left: &GreyImage,
    right: &GreyImage,
    ranges_px: &[usize],
    window_px: usize,
    repeats: usize,
) -> Result<serde_json::Value> {
    let py = cv2_python()?;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../autofocus/benches/pdaf_peers.py"
    );
    super::common::run_peer_script(
        &py,
        script,
        "pdaf",
        |dir| {
            write_npy(&dir.join("left.npy"), left)?;
            write_npy(&dir.join("right.npy"), right)?;
            let params = serde_json::json!({"ranges_px": ranges_px, "window_px": window_px,
                "repeats": repeats});
            std::fs::write(dir.join("params.json"), params.to_string())?;
            Ok(())
        },
        |dir| {
            let text = std::fs::read_to_string(dir.join("peers_timing.json"))?;
            Ok(serde_json::from_str(&text)?)
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_pads_by_reflection_and_crops() {
        let img = GreyImage::from_fn(4, 3, |x, y| (10 * y + x) as f32);
        let m = mirror_to(&img, 7, 2);
        // Columns 0 1 2 3 2 1 0, rows cropped to 2.
        let want = [0, 1, 2, 3, 2, 1, 0];
        for (x, &c) in want.iter().enumerate() {
            assert_eq!(m.get(x, 1), (10 + c) as f32);
        }
        assert_eq!(m.size(), (7, 2));
    }
}
