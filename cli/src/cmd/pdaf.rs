//! `svaf-calib autofocus pdaf`: the phase-detection loop on a simulated dual-pixel camera
//! (`--scene DIR`) or on replayed dual-pixel pairs (`--replay DIR`, the format of
//! `svaf_autofocus::replay_dual_pixel`, documented in `measurements/README.md`).
//!
//! Writes the same outputs as `autofocus cdaf` (`depth.png` 16-bit with offset and scale in
//! `depth.json`, `depth.npy`, `confidence.npy`/`.png`, `all_in_focus.png`, `depth_color.png`),
//! plus, with `--pattern`, the final 8-bit SLM pattern `pattern.png`. `depth.json` also holds
//! the per-capture table (`history`: RMS update, confident share, status, flag shares, stage
//! times in ms, depth RMSE when the truth is known), which is printed too.
//!
//! Gain: the loop's disparity-to-defocus gain comes from `--calib` (or the nominal prototype
//! calibration at `--focus-offset-d`); for a replay this must be the calibration of the camera
//! that took the pairs (the shipped sample was rendered with the nominal one at 2 D).
//!
//! Pattern: the SLM geometry and camera-to-SLM homography come from `--homography`
//! (`homography.json` of `svaf-calib register`, its camera size must be the image size); without
//! it the prototype's 4000x2464 SLM and its registration (for 1224x1024) scaled to the image
//! size. Linear grey response, 2 pi at grey 256, continuous ramps, the camera's working range.
//!
//! Moving scenes (`--frames N`, with `--shift-px-per-frame`, `--approach-d-per-frame` and
//! `--motion-prediction-gain`): after the loop, the simulated scene moves and the loop follows
//! it for `N` frames, one capture each; `depth.json` gets `frames` (focus RMSE per frame
//! against that frame's depth, also away from depth edges, the estimate's RMSE, the RMS
//! update, the `lagging` flag) and a `tracking` summary. The depth maps stay the run's.
//! `--latency-frames L` shows each frame's estimate `L` frames later (default 1).
//! `--sequence DIR` is the same for a moving scene given as frames (any motion, each frame a
//! scene folder; `svaf_autofocus::sequence`, format in `measurements/README.md`): the loop runs
//! on the first frame and follows the others. The whole folder is checked before any capture.
//!
//! Failure: every error (bad folder, manifest, calibration, a focal-stack replay that has no
//! dual-pixel views) is printed with its cause chain and the exit code is non-zero; outputs go
//! to a staging folder renamed into place only when complete, and an existing `--out` is
//! replaced only with `--force`.

use super::autofocus::{write_outputs, DepthMaps};
use super::slm_io::load_calibration;
use anyhow::{bail, Context, Result};
use clap::Args;
use nalgebra::Matrix3;
use std::path::PathBuf;
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::{
    self, flags, DisparityGain, Estimator, FocalSurface, PdafOutput, PdafParams, Status, Step,
};
use svaf_autofocus::replay_dual_pixel::DualPixelReplay;
use svaf_autofocus::sequence::SceneSequence;
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig};
use svaf_autofocus::{metrics, scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_calib::pattern::{Generator, RampMap, RampMode, SlmGeometry};
use svaf_calib::register::HomographyFile;
use svaf_model::slm::{PhaseLut, RampAxis};

/// Arguments of `autofocus pdaf`.
#[derive(Debug, Args)]
pub struct PdafArgs {
    /// Scene folder (texture.png + diopter.png) to simulate with a dual-pixel sensor.
    #[arg(
        long,
        conflicts_with_all = ["replay", "sequence"],
        required_unless_present_any = ["replay", "sequence"]
    )]
    pub scene: Option<PathBuf>,
    /// Moving-scene folder: one sub-folder per frame (texture.png + diopter.png each, taken in
    /// name order; `svaf_autofocus::sequence`). The loop runs on the first frame, then follows
    /// the others one capture each, as `--frames` does (the per-frame focus error is printed
    /// and written to `depth.json`).
    #[arg(
        long,
        conflicts_with_all = ["replay", "frames", "shift_px_per_frame", "approach_d_per_frame"]
    )]
    pub sequence: Option<PathBuf>,
    /// Dual-pixel replay folder (manifest.json of schema "svaf-replay-dual-pixel" + views).
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
    /// Captures at most (default: the loop's).
    #[arg(long)]
    pub max_captures: Option<usize>,
    /// Disparity estimator.
    #[arg(long, default_value = "pyramid", value_parser = estimator_parser())]
    pub estimator: Estimator,
    /// SLIC superpixels of the first capture (default: the loop's).
    #[arg(long)]
    pub segments: Option<usize>,
    /// Focal surface inside a region: `quadrants` (a plane whose slope is measured on the
    /// region's quadrants; one more estimate per capture, skipped while tracking), `planar`
    /// (the slope of the neighbours' focus) or `constant` (one focus per region). See
    /// `docs/pdaf.md`, "The loop".
    #[arg(long, default_value = "quadrants", value_parser = ["quadrants", "planar", "constant"])]
    pub surface: String,
    /// Make the capture after this many updates a contrast probe of the regions at depth
    /// edges (0: never, the default). Sharper depth edges for one capture that is not itself
    /// all in focus; see `docs/notes/pdaf-edge-probe.md`.
    #[arg(long, default_value_t = 0)]
    pub edge_probe_after: usize,
    /// Focus seams: a focus step above this between row neighbours keeps the disparity cost
    /// from comparing pixels across it, dioptres (0: off; default: the loop's, 0.15). See
    /// `docs/notes/pdaf-focus-seams.md`.
    #[arg(long, allow_hyphen_values = true)]
    pub seam_step_d: Option<f64>,
    /// `--surface quadrants`: read the quadrants' disparity on the means of this many
    /// consecutive rows (1: every row as it is; default: the loop's, 4). See
    /// `docs/notes/pdaf-focal-surface.md`.
    #[arg(long)]
    pub quadrant_row_step: Option<usize>,
    /// Fill guard under a uniform focus, dioptres (0: off; default: the loop's, 1.0): an
    /// unconfident region whose own step is at least this keeps it when the fill from its
    /// confident neighbours lies at least this far from it. See
    /// `docs/notes/pdaf-fill-guard.md`.
    #[arg(long, allow_hyphen_values = true)]
    pub edge_fill_guard_d: Option<f64>,
    /// Initial uniform focus, dioptres (default: the middle of the working range).
    #[arg(long, allow_hyphen_values = true)]
    pub start_focus_d: Option<f64>,
    /// Stop when the RMS focus update over confident pixels is below this, dioptres (default:
    /// the loop's).
    #[arg(long)]
    pub tolerance_d: Option<f64>,
    /// Also write the final SLM pattern as `pattern.png`.
    #[arg(long)]
    pub pattern: bool,
    /// `homography.json` for `--pattern` (default: the prototype's, scaled to the image).
    #[arg(long, requires = "pattern")]
    pub homography: Option<PathBuf>,
    /// Calibration file (calib.json): the simulator's optics and the loop's disparity gain;
    /// default: nominal.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Focus offset (dioptres at zero ramp) of the nominal calibration.
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true)]
    pub focus_offset_d: f64,
    /// Use a calibration whose fit failed its quality checks (`fit.quality` not `ok`).
    #[arg(long)]
    pub accept_poor_fit: bool,
    /// Detector noise seed (simulator).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulate without detector noise.
    #[arg(long)]
    pub noiseless: bool,
    /// After the loop, follow the scene moving for this many frames, one capture each: each
    /// frame's estimate sets the next frame's focus (`svaf_autofocus::pdaf::track`). The
    /// focus error per frame is printed and written to `depth.json` (`frames`). Needs
    /// `--scene`.
    #[arg(long, default_value_t = 0)]
    pub frames: usize,
    /// Frames: the scene (texture and depth) moves right by this many pixels per frame,
    /// wrapping around (negative: left).
    #[arg(long, default_value_t = 0, allow_hyphen_values = true)]
    pub shift_px_per_frame: i64,
    /// Frames: every depth changes by this many dioptres per frame (positive: approaching),
    /// clamped to the working range.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub approach_d_per_frame: f64,
    /// Frames: motion prediction gain in [0, 2] (0: off); see `docs/pdaf.md`, "Moving scenes".
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub motion_prediction_gain: f64,
    /// Frames: the focus map estimated from a frame is shown this many frames later (1: the
    /// next frame; 2: a pattern written while the next frame is exposed). A prediction gain
    /// equal to it leads the focus by the delay (`svaf_autofocus::pdaf::track_with_latency`).
    #[arg(long, default_value_t = 1)]
    pub latency_frames: usize,
}

/// The SLM pattern generator for a camera of `size` over `range_d` (see the module docs).
fn generator(
    a: &PdafArgs,
    cal: &Calibration,
    size: (usize, usize),
    range_d: (f64, f64),
) -> Result<Generator> {
    let map = RampMap::from_calibration(cal).context("ramp map of the calibration")?;
    let (geom, h) = match &a.homography {
        Some(p) => {
            let bytes = std::fs::read(p).with_context(|| format!("reading `{}`", p.display()))?;
            let hdoc: HomographyFile = serde_json::from_slice(&bytes)
                .with_context(|| format!("parsing `{}`", p.display()))?;
            if hdoc.camera_size_px != size {
                bail!(
                    "{}: field `camera_size_px`: expected the image size {:?}, got {:?}",
                    p.display(),
                    size,
                    hdoc.camera_size_px
                );
            }
            let geom = SlmGeometry::new(hdoc.slm_size_px.0, hdoc.slm_size_px.1, RampAxis::Rows);
            (geom, hdoc.matrix())
        }
        None => {
            let s = Matrix3::new(
                1224.0 / size.0 as f64,
                0.0,
                0.0,
                0.0,
                1024.0 / size.1 as f64,
                0.0,
                0.0,
                0.0,
                1.0,
            );
            (
                SlmGeometry::prototype(),
                svaf_calib::pattern::bench::prototype_homography() * s,
            )
        }
    };
    let lut = PhaseLut::linear(12, 256.0)?;
    Generator::new(geom, &h, size, map, range_d, RampMode::Continuous, lut)
        .context("preparing the camera-to-SLM warp for --pattern")
}

/// `--estimator`: one of the estimators' names ([`svaf_autofocus::disparity::NAMES`]).
fn estimator_parser() -> impl clap::builder::TypedValueParser<Value = Estimator> {
    use clap::builder::TypedValueParser as _;
    clap::builder::PossibleValuesParser::new(svaf_autofocus::disparity::NAMES)
        .try_map(|name| name.parse::<Estimator>())
}

/// Run `autofocus pdaf`.
pub fn run(a: PdafArgs) -> Result<()> {
    let inputs: Vec<&std::path::Path> = [&a.scene, &a.sequence, &a.replay, &a.homography, &a.calib]
        .into_iter()
        .flatten()
        .map(|p| p.as_path())
        .collect();
    super::autofocus::check_out_folder(&a.out, a.force, &inputs)?;
    let (params, sequence) = loop_params(&a)?;
    let (cal, prov) = load_calibration(
        a.calib.as_deref(),
        a.focus_offset_d,
        None,
        a.accept_poor_fit,
    )?;
    let gain =
        DisparityGain::from_calibration(&cal).context("disparity gain of the calibration")?;
    let mut summary = serde_json::json!({
        "command": "pdaf",
        "estimator": params.estimator,
        "segments": params.regions.n_segments,
        "edge_probe_after": params.edge_probe_after,
        "surface": a.surface,
        "seam_step_d": params.seam_step_d,
        "quadrant_row_step": params.quadrant_row_step,
        "edge_fill_guard_d": params.edge_fill_guard_d,
        "max_captures": params.max_captures,
        "tolerance_d": params.tolerance_d,
        "start_focus_d": params.start_focus_d,
        "calibration_sha256": prov.calibration_sha256,
    });
    let simulated = match (&a.scene, &sequence) {
        (Some(dir), _) => {
            Some(Scene::load(dir).with_context(|| format!("loading scene {}", dir.display()))?)
        }
        (None, Some(seq)) => Some(
            seq.load(0)
                .with_context(|| format!("loading frame 0 of sequence {}", seq.dir.display()))?,
        ),
        (None, None) => None,
    };
    let done = if let Some(scene) = simulated {
        run_simulated(&a, scene, &sequence, &cal, gain, &params, &mut summary)?
    } else {
        let dir = a.replay.as_ref().context("expected --scene or --replay")?;
        let mut cam = DualPixelReplay::open(dir)
            .with_context(|| format!("opening dual-pixel replay folder {}", dir.display()))?;
        let gen = prepare(&a, &cal, &cam)?;
        let slm_size = gen.as_ref().map(|g| (g.geom.width, g.geom.height));
        let truth = cam.truth_depth_d.clone();
        let out = pdaf::run(&mut cam, gain, &params, gen)?;
        summary["source"] = serde_json::json!({"replay": dir, "pairs": cam.pairs.len()});
        Run {
            out,
            range: cam.working_range_d(),
            truth,
            slm_size,
            frames: None,
        }
    };
    let Run {
        out,
        range,
        truth,
        slm_size,
        frames,
    } = done;
    let rows: Vec<serde_json::Value> = out
        .history
        .iter()
        .enumerate()
        .map(|(i, s)| row(s, step_status(&out, i, params.tolerance_d), truth.as_ref()))
        .collect();
    print_table(&rows);
    if let Some(f) = &frames {
        print_frames(f);
    }
    summary["captures"] = out.captures.into();
    summary["status"] = serde_json::to_value(out.status)?;
    summary["history"] = rows.into();
    summary["working_range_d"] = serde_json::json!([range.0, range.1]);
    if let Some(rows) = frames {
        summary["frames"] = rows.into();
    }
    if let Some(t) = &truth {
        let mask: Vec<bool> = out
            .flags
            .iter()
            .map(|&f| f & flags::LOW_TEXTURE == 0)
            .collect();
        // Textured pixels judged on the all-in-focus capture (a replay has no texture map).
        let mut acc = metrics::AfQuality::of(&out.depth_d, t, &out.all_in_focus).to_json();
        acc["depth_rmse_d"] = metrics::rmse(&out.depth_d, t).into();
        acc["depth_rmse_confident_d"] =
            finite_or_null(metrics::rmse_masked(&out.depth_d, t, Some(&mask)));
        summary["accuracy"] = acc;
    }
    let mut extra = Vec::new();
    if let (Some(p), Some((w, h))) = (&out.pattern, slm_size) {
        let img = image::GrayImage::from_raw(w as u32, h as u32, p.clone())
            .context("SLM pattern buffer size")?;
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
        extra.push(("pattern.png".to_string(), png));
        summary["pattern_png"] = serde_json::json!({"width": w, "height": h,
            "units": "8-bit grey, linear response with 2 pi at 256"});
    }
    let maps = DepthMaps {
        depth_d: &out.depth_d,
        confidence: &out.confidence,
        all_in_focus: &out.all_in_focus,
    };
    write_outputs(
        &a.out,
        a.force,
        &maps,
        range,
        summary.clone(),
        &extra,
        &["pattern.png"],
    )?;
    let rmse = super::autofocus::accuracy_text(&summary["accuracy"]);
    println!(
        "pdaf: {} captures, {:?}{rmse}, outputs in {}",
        out.captures,
        out.status,
        a.out.display()
    );
    Ok(())
}

/// The loop's parameters from the flags, each checked before any capture, and the
/// `--sequence` folder opened (checked whole: every frame's files and size).
fn loop_params(a: &PdafArgs) -> Result<(PdafParams, Option<SceneSequence>)> {
    let mut params = PdafParams {
        estimator: a.estimator,
        start_focus_d: a.start_focus_d,
        ..PdafParams::default()
    };
    if let Some(n) = a.max_captures {
        params.max_captures = n;
    }
    if let Some(t) = a.tolerance_d {
        if !(t.is_finite() && t >= 0.0) {
            bail!("--tolerance-d: expected a finite value >= 0 dioptres, got {t}");
        }
        params.tolerance_d = t;
    }
    params.edge_probe_after = a.edge_probe_after;
    params.surface = match a.surface.as_str() {
        "planar" => FocalSurface::Planar,
        "constant" => FocalSurface::Constant,
        _ => FocalSurface::Quadrants,
    };
    // Validated with the other parameters when the loop is made, before any capture.
    if let Some(v) = a.seam_step_d {
        params.seam_step_d = v;
    }
    if let Some(v) = a.quadrant_row_step {
        params.quadrant_row_step = v;
    }
    if let Some(v) = a.edge_fill_guard_d {
        params.edge_fill_guard_d = v;
    }
    if a.frames > 0 && a.scene.is_none() {
        bail!("--frames: expected --scene (a simulated scene to move), got a replay");
    }
    if a.latency_frames == 0 {
        bail!("--latency-frames: expected at least 1 frame, got 0");
    }
    // Checked whole (every frame's files and size) before the first capture.
    let sequence = match &a.sequence {
        Some(d) => Some(
            SceneSequence::open(d)
                .with_context(|| format!("opening scene sequence {}", d.display()))?,
        ),
        None => None,
    };
    // Validated with the other parameters when the loop is made, before any capture.
    params.motion_prediction_gain = a.motion_prediction_gain;
    if !a.approach_d_per_frame.is_finite() {
        bail!(
            "--approach-d-per-frame: expected a finite rate in dioptres per frame, got {}",
            a.approach_d_per_frame
        );
    }
    if let Some(n) = a.segments {
        if n == 0 {
            bail!("--segments: expected at least 1, got 0");
        }
        params.regions.n_segments = n;
    }
    Ok((params, sequence))
}

/// What a loop run hands to the outputs.
struct Run {
    out: PdafOutput,
    /// The camera's working range, dioptres.
    range: (f64, f64),
    /// The true depth map when known, dioptres.
    truth: Option<GreyImage>,
    /// `--pattern`: the SLM size (width, height), pixels.
    slm_size: Option<(usize, usize)>,
    /// `--frames` / `--sequence`: one row per followed frame.
    frames: Option<Vec<serde_json::Value>>,
}

/// `--scene` / `--sequence`: the loop on a simulated dual-pixel camera of `scene` (frame 0 of a
/// sequence), then following the moving scene (`summary["tracking"]`); sets
/// `summary["source"]`.
fn run_simulated(
    a: &PdafArgs,
    scene: Scene,
    sequence: &Option<SceneSequence>,
    cal: &Calibration,
    gain: DisparityGain,
    params: &PdafParams,
    summary: &mut serde_json::Value,
) -> Result<Run> {
    let config = SimConfig {
        seed: a.seed,
        noise: if a.noiseless {
            None
        } else {
            Some(NoiseModel::default())
        },
        ..SimConfig::default()
    };
    let truth = scene.depth_d.clone();
    let moving = (a.frames > 0).then(|| scene.clone());
    let mut cam = DualPixelCamera::new(scene, GeometricKernel::new(cal.optics), cal, config)
        .context("dual-pixel camera for the scene")?;
    let gen = prepare(a, cal, &cam)?;
    let slm_size = gen.as_ref().map(|g| (g.geom.width, g.geom.height));
    let out = pdaf::run(&mut cam, gain, params, gen)?;
    let range_d = cam.working_range_d();
    let frames_of: Option<(usize, Box<FrameSource>)> = match (&moving, sequence) {
        (Some(scene), _) => Some((
            a.frames,
            Box::new(move |t| {
                Ok(scenes::moved(
                    scene,
                    t,
                    a.shift_px_per_frame,
                    a.approach_d_per_frame,
                    range_d,
                ))
            }),
        )),
        (None, Some(seq)) => Some((
            seq.len() - 1,
            Box::new(move |t| {
                seq.load(t)
                    .with_context(|| format!("loading frame {t} of sequence {}", seq.dir.display()))
            }),
        )),
        (None, None) => None,
    };
    let mut frames = None;
    if let Some((n, source)) = frames_of {
        let rows = follow(
            n,
            a.latency_frames,
            &*source,
            cal,
            config,
            gain,
            params,
            &out,
            &mut cam,
        )?;
        let errs: Vec<f64> = rows
            .iter()
            .filter_map(|r| r["focus_rmse_d"].as_f64())
            .collect();
        summary["tracking"] = serde_json::json!({
            "frames": n,
            "sequence": a.sequence,
            "shift_px_per_frame": a.shift_px_per_frame,
            "approach_d_per_frame": a.approach_d_per_frame,
            "motion_prediction_gain": a.motion_prediction_gain,
            "latency_frames": a.latency_frames,
            "mean_focus_rmse_d": errs.iter().sum::<f64>() / errs.len().max(1) as f64,
            "lagging_frames": rows.iter().filter(|r| r["lagging"] == true).count(),
        });
        frames = Some(rows);
    }
    summary["source"] = match (&a.scene, sequence) {
        (Some(dir), _) => serde_json::json!({"scene": dir, "seed": a.seed,
            "noise": !a.noiseless}),
        (None, seq) => serde_json::json!({"sequence": seq.as_ref().map(|s| &s.dir),
            "frames": seq.as_ref().map(|s| s.len()), "seed": a.seed, "noise": !a.noiseless}),
    };
    Ok(Run {
        out,
        range: cam.working_range_d(),
        truth: Some(truth),
        slm_size,
        frames,
    })
}

/// Frame `t` of a moving scene (`--frames` or `--sequence`).
type FrameSource<'a> = dyn Fn(usize) -> Result<Scene> + 'a;

/// `--frames` / `--sequence`: a loop started from the run's focus map captures frame 0 once
/// (its regions), then [`pdaf::track_with_latency`] follows frames `1..=n` of `frame`
/// (detector noise seeded `seed + t`), each estimate shown `latency_frames` later. One JSON
/// row per frame.
#[allow(clippy::too_many_arguments)]
fn follow(
    n: usize,
    latency_frames: usize,
    frame: &FrameSource,
    cal: &Calibration,
    config: SimConfig,
    gain: DisparityGain,
    params: &PdafParams,
    out: &PdafOutput,
    cam: &mut DualPixelCamera<GeometricKernel>,
) -> Result<Vec<serde_json::Value>> {
    let range = cam.working_range_d();
    let mut lp = pdaf::PdafLoop::new(cam.size(), range, gain, params.clone())
        .context("the tracking loop")?;
    lp.focus_d = out.depth_d.clone();
    lp.step(cam).context("frame 0 under the loop's focus map")?;
    // Each frame's camera is made when `track` asks for it (a sequence of the robot would not
    // fit in memory at once); the first error ends the sequence and is returned.
    let mut failed = None;
    let cams = (1..=n).map_while(|t| {
        let s = match frame(t) {
            Ok(s) => s,
            Err(e) => {
                failed = Some(e);
                return None;
            }
        };
        let truth = s.depth_d.clone();
        let c = SimConfig {
            seed: config.seed.wrapping_add(t as u64),
            ..config
        };
        match DualPixelCamera::new(s, GeometricKernel::new(cal.optics), cal, c) {
            Ok(cam) => Some((cam, Some(truth))),
            Err(e) => {
                failed =
                    Some(anyhow::Error::new(e).context(format!("dual-pixel camera for frame {t}")));
                None
            }
        }
    });
    let reports = pdaf::track_with_latency(&mut lp, cams, latency_frames)
        .context("tracking the moving scene")?;
    if let Some(e) = failed {
        return Err(e);
    }
    Ok(reports
        .iter()
        .map(|r| {
            let opt = |v: Option<f64>| v.map_or(serde_json::Value::Null, finite_or_null);
            serde_json::json!({
                "frame": r.frame + 1,
                "focus_rmse_d": opt(r.focus_rmse_d),
                "focus_rmse_away_d": opt(r.focus_rmse_away_d),
                "estimate_rmse_d": opt(r.estimate_rmse_d),
                "rms_update_d": finite_or_null(r.rms_update_d),
                "lagging": r.lagging,
            })
        })
        .collect())
}

fn print_frames(rows: &[serde_json::Value]) {
    println!(
        "{:>5} {:>13} {:>12} {:>12} {:>10} {:>7}",
        "frame", "focus_rmse_D", "away_edge_D", "estimate_D", "rms_upd_D", "lagging"
    );
    for r in rows {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:>5} {:>13.3} {:>12.3} {:>12.3} {:>10.4} {:>7}",
            r["frame"].as_u64().unwrap_or(0),
            f("focus_rmse_d"),
            f("focus_rmse_away_d"),
            f("estimate_rmse_d"),
            f("rms_update_d"),
            if r["lagging"] == true { "yes" } else { "" }
        );
    }
}

/// The generator for `--pattern` (checked before the first capture).
fn prepare(a: &PdafArgs, cal: &Calibration, cam: &dyn Camera) -> Result<Option<Generator>> {
    if !a.pattern {
        return Ok(None);
    }
    Ok(Some(generator(a, cal, cam.size(), cam.working_range_d())?))
}

/// The run's status as it stood after step `i`.
fn step_status(out: &PdafOutput, i: usize, tol: f64) -> String {
    let s = &out.history[i];
    if i + 1 == out.history.len() {
        format!("{:?}", out.status)
    } else if s.confident_fraction == 0.0 {
        format!("{:?}", Status::NoTexture)
    } else if s.rms_update_d < tol {
        format!("{:?}", Status::Converged)
    } else {
        "running".into()
    }
}

fn finite_or_null(v: f64) -> serde_json::Value {
    if v.is_finite() {
        v.into()
    } else {
        serde_json::Value::Null
    }
}

/// One row of the per-capture table.
fn row(s: &Step, status: String, truth: Option<&GreyImage>) -> serde_json::Value {
    let t = &s.times;
    serde_json::json!({
        "captures": s.captures,
        "rms_update_d": finite_or_null(s.rms_update_d),
        "confident_fraction": s.confident_fraction,
        "status": status,
        "regions": s.n_regions,
        "superpixels": s.n_superpixels,
        "noise_sigma": s.noise_sigma,
        "flag_fraction": {
            "low_texture": s.flag_fraction(flags::LOW_TEXTURE),
            "saturated": s.flag_fraction(flags::SATURATED),
            "beyond_linear": s.flag_fraction(flags::BEYOND_LINEAR),
            "oscillating": s.flag_fraction(flags::OSCILLATING),
        },
        "times_ms": {
            "regions": t.regions_ms,
            "estimate": t.estimate_ms,
            "merge": t.merge_ms,
            "update": t.update_ms,
            "pattern": t.pattern_ms,
            "total": t.total_ms(),
        },
        "depth_rmse_d": truth.map(|t| metrics::rmse(&s.depth_d, t)),
    })
}

fn print_table(rows: &[serde_json::Value]) {
    println!(
        "{:>4} {:>10} {:>7} {:<11} {:>7} {:>6} {:>6} {:>6} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "cap", "rms_upd_D", "conf%", "status", "regions", "lowtx%", "sat%", "beyond%", "osc%",
        "rmse_D", "reg_ms", "est_ms", "merge_ms", "upd_ms", "pat_ms"
    );
    for r in rows {
        let f = |v: &serde_json::Value| v.as_f64().unwrap_or(f64::NAN);
        let ff = &r["flag_fraction"];
        let tm = &r["times_ms"];
        println!(
            "{:>4} {:>10.4} {:>7.1} {:<11} {:>7} {:>6.1} {:>6.1} {:>6.1} {:>6.1} {:>8.3} {:>8.1} {:>8.1} {:>8.1} {:>8.1} {:>8.1}",
            r["captures"].as_u64().unwrap_or(0),
            f(&r["rms_update_d"]),
            100.0 * f(&r["confident_fraction"]),
            r["status"].as_str().unwrap_or("?"),
            r["regions"].as_u64().unwrap_or(0),
            100.0 * f(&ff["low_texture"]),
            100.0 * f(&ff["saturated"]),
            100.0 * f(&ff["beyond_linear"]),
            100.0 * f(&ff["oscillating"]),
            f(&r["depth_rmse_d"]),
            f(&tm["regions"]),
            f(&tm["estimate"]),
            f(&tm["merge"]),
            f(&tm["update"]),
            f(&tm["pattern"]),
        );
    }
}
