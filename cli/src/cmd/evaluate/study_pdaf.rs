//! `--sections pdaf-study`: PDAF accuracy per scene and capture, dynamic scenes and failure
//! modes; writes `pdaf_study.md` (the committed copy is `measurements/studies/pdaf_study.md`):
//! 1. static scenes from several starts: depth RMSE per capture over all pixels and away from
//!    depth edges (more than 16 px from a jump of 0.3 D), confident share, status;
//! 2. the step edge against the superpixel count, with the floor of the loop's regions;
//! 3. dynamic scenes, one capture per frame, each frame's estimate setting the next frame's
//!    focus: an approaching plane and a moving square, the focus error per frame;
//! 4. failure modes: detector noise, no texture, saturation, a mis-registered SLM;
//! 5. the robot (`--robot`) and the edge probe after the 3rd update.
//!
//! Settings: `--pdaf-parts`, `--pdaf-segments`, `--pdaf-seam-step`, `--pdaf-quadrant-row-step`,
//! `--pdaf-fill-guard`, `--pdaf-no-coverage-norm` ([`super::studies::StudyArgs`]).

use super::studies::{out, pick, StudyArgs};
use super::{Ctx, StudyOut};
use anyhow::Result;
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::pdaf::{self, DisparityGain, PdafParams};
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig};
use svaf_autofocus::{metrics, scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// The parts of the study, in order.
const PARTS: [&str; 6] = ["static", "segments", "dynamic", "failure", "robot", "probe"];

/// The settings every part reads.
pub(super) struct Study<'a> {
    pub a: &'a StudyArgs,
    pub quick: bool,
}

impl Study<'_> {
    pub fn camera(
        &self,
        scene: Scene,
        noise: Option<NoiseModel>,
        seed: u64,
    ) -> Result<DualPixelCamera<GeometricKernel>> {
        let optics = OpticsConfig::prototype();
        Ok(DualPixelCamera::new(
            scene,
            GeometricKernel::new(optics),
            &Calibration::nominal(optics, 2.0),
            SimConfig {
                dual_pixel: true,
                noise,
                seed,
                normalize_coverage: !self.a.pdaf_no_coverage_norm,
                ..SimConfig::default()
            },
        )?)
    }

    pub fn params(&self, n_segments: usize) -> PdafParams {
        let mut p = PdafParams {
            tolerance_d: 0.0,
            ..PdafParams::default()
        };
        p.regions.n_segments = n_segments;
        if let Some(v) = self.a.pdaf_seam_step {
            p.seam_step_d = v;
        }
        if let Some(v) = self.a.pdaf_quadrant_row_step {
            p.quadrant_row_step = v;
        }
        if let Some(v) = self.a.pdaf_fill_guard {
            p.edge_fill_guard_d = v;
        }
        p
    }

    /// The oracle all-in-focus image (noiseless, focus = true depth) and the PSNR of a noisy
    /// capture at the true depth against it (the noise floor of the AIF column).
    pub fn oracle(&self, scene: &Scene) -> Result<(GreyImage, f64)> {
        let truth = &scene.depth_d;
        let mut cam = self.camera(scene.clone(), Some(NoiseModel::default()), 99)?;
        let o = cam.render(truth, PupilPart::Full)?;
        let c = cam.capture(truth)?;
        let floor = metrics::psnr(&c.image, &o, 1.0);
        Ok((o, floor))
    }
}

pub(super) fn gain() -> Result<DisparityGain> {
    Ok(DisparityGain::from_calibration(&Calibration::nominal(
        OpticsConfig::prototype(),
        2.0,
    ))?)
}

/// Depth RMSE over all pixels and away from depth edges (and that mask's share).
pub(super) fn errors(est: &GreyImage, truth: &GreyImage) -> (f64, f64, f64) {
    let mask = metrics::away_from_depth_edges(truth, 0.3, 16);
    let share = mask.iter().filter(|&&m| m).count() as f64 / mask.len() as f64;
    (
        metrics::rmse(est, truth),
        metrics::rmse_masked(est, truth, Some(&mask)),
        share,
    )
}

/// The header of the per-capture tables.
pub(super) fn capture_header(o: &mut String) {
    out!(o, "| scene | start (D) | captures | depth RMSE (D) | away from edges (share) | capture PSNR vs oracle (dB) | confident | RMS update (D) | status |");
    out!(o, "| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
}

/// One run of the loop from `start`: a row per capture.
pub(super) fn study<C: Camera>(
    o: &mut String,
    name: &str,
    cam: &mut C,
    truth: &GreyImage,
    start: f64,
    p: &PdafParams,
    oracle: &GreyImage,
) -> Result<()> {
    let p = PdafParams {
        start_focus_d: Some(start),
        ..p.clone()
    };
    let run = pdaf::run(cam, gain()?, &p, None)?;
    for s in &run.history {
        let (all, away, share) = errors(&s.depth_d, truth);
        let last = s.captures == run.captures;
        // The capture of this step was taken at the previous step's focus map.
        let aif = metrics::psnr(&s.image, oracle, 1.0);
        out!(
            o,
            "| {name} | {start:.1} | {} | {all:.3} | {away:.3} ({:.0} %) | {aif:.2} | {:.0} % | {:.3} | {}{} |",
            s.captures,
            share * 100.0,
            s.confident_fraction * 100.0,
            s.rms_update_d,
            if s.probed { "probe" } else { "" },
            if last { format!(" {:?}", run.status) } else { String::new() },
        );
    }
    Ok(())
}

fn static_scenes(o: &mut String, st: &Study) -> Result<()> {
    out!(o, "\n## Static scenes\n");
    capture_header(o);
    let p = st.params(st.a.pdaf_segments);
    let mut floors: Vec<(String, f64)> = Vec::new();
    let mut cases: Vec<(String, Scene, f64)> = Vec::new();
    for (d, start) in pick(
        st.quick,
        &[(3.2f32, 2.0), (1.3, 2.0), (3.6, 0.0), (0.4, 4.0)],
    ) {
        cases.push((
            format!("plane 192x128 at {d} D"),
            scenes::tilted_plane(192, 128, d, d, 6),
            start,
        ));
    }
    for start in pick(st.quick, &[2.0, 0.0, 4.0]) {
        cases.push((
            "tilted plane 256x192 (1-3 D)".into(),
            scenes::tilted_plane(256, 192, 1.0, 3.0, 4),
            start,
        ));
    }
    for start in pick(st.quick, &[2.0, 0.0, 4.0]) {
        cases.push((
            "step edge 256x192 (0.8 / 3.1 D)".into(),
            scenes::step_edge(256, 192, 0.8, 3.1, 5),
            start,
        ));
    }
    for (name, scene, start) in cases {
        let truth = scene.depth_d.clone();
        let mut cam = st.camera(scene, Some(NoiseModel::default()), 1)?;
        let (oracle, floor) = st.oracle(&cam.sim.scene)?;
        if !floors.iter().any(|(n, _)| *n == name) {
            floors.push((name.clone(), floor));
        }
        study(o, &name, &mut cam, &truth, start, &p, &oracle)?;
    }
    out!(o);
    for (name, floor) in floors {
        out!(
            o,
            "oracle noise floor {name}: a capture at the true depth, PSNR {floor:.2} dB"
        );
    }
    Ok(())
}

fn robot(o: &mut String, st: &Study, ctx: &Ctx) -> Result<()> {
    let Ok(scene) = Scene::load(&ctx.robot) else {
        ctx.bar
            .println(format!("robot scene not found at {}", ctx.robot.display()));
        return Ok(());
    };
    out!(o, "\n## Robot (1024x1024, 600 superpixels)\n");
    capture_header(o);
    let truth = scene.depth_d.clone();
    let (oracle, floor) = st.oracle(&scene)?;
    for start in [2.0, 0.0] {
        let mut cam = st.camera(scene.clone(), Some(NoiseModel::default()), 1)?;
        study(
            o,
            "robot",
            &mut cam,
            &truth,
            start,
            &st.params(600),
            &oracle,
        )?;
    }
    out!(
        o,
        "\noracle noise floor robot: a capture at the true depth, PSNR {floor:.2} dB"
    );
    Ok(())
}

/// The edge probe ([`PdafParams::edge_probe_after`]) after the 3rd update: the 4th capture is
/// the probe, so its image (the PSNR column) is not all in focus.
fn edge_probe(o: &mut String, st: &Study, ctx: &Ctx) -> Result<()> {
    out!(
        o,
        "\n## Edge probe after the 3rd update (the 4th capture is the probe)\n"
    );
    capture_header(o);
    let with_probe = |n: usize| PdafParams {
        edge_probe_after: 3,
        ..st.params(n)
    };
    let nseg = st.a.pdaf_segments;
    let mut cases: Vec<(String, Scene, f64, usize)> = Vec::new();
    for start in pick(st.quick, &[2.0, 0.0, 4.0]) {
        cases.push((
            "tilted plane 256x192 (1-3 D)".into(),
            scenes::tilted_plane(256, 192, 1.0, 3.0, 4),
            start,
            nseg,
        ));
    }
    for start in pick(st.quick, &[2.0, 0.0, 4.0]) {
        cases.push((
            "step edge 256x192 (0.8 / 3.1 D)".into(),
            scenes::step_edge(256, 192, 0.8, 3.1, 5),
            start,
            nseg,
        ));
    }
    if !st.quick {
        if let Ok(scene) = Scene::load(&ctx.robot) {
            for start in [2.0, 0.0] {
                cases.push(("robot".into(), scene.clone(), start, 600));
            }
        }
    }
    for (name, scene, start, n) in cases {
        let truth = scene.depth_d.clone();
        let (oracle, _) = st.oracle(&scene)?;
        let mut cam = st.camera(scene, Some(NoiseModel::default()), 1)?;
        study(o, &name, &mut cam, &truth, start, &with_probe(n), &oracle)?;
    }
    Ok(())
}

/// Run the study (see the module notes).
pub fn run(ctx: &Ctx) -> Result<StudyOut> {
    let a = &ctx.studies;
    for p in &a.pdaf_parts {
        anyhow::ensure!(
            PARTS.contains(&p.as_str()),
            "--pdaf-parts: expected some of {}, got {p}",
            PARTS.join(", ")
        );
    }
    let want = |s: &str| a.pdaf_parts.is_empty() || a.pdaf_parts.iter().any(|p| p == s);
    let st = Study {
        a,
        quick: ctx.quick,
    };
    let mut o = String::new();
    out!(
        o,
        "# PDAF study (`svaf-calib evaluate --sections pdaf-study`)"
    );
    out!(
        o,
        "\nSimulated dual-pixel camera (geometric kernel, prototype optics, nominal calibration"
    );
    out!(
        o,
        "with focus offset 2 D), detector noise 10000 e- full well (5000 per view), 3 e- read"
    );
    out!(
        o,
        "noise, 10 bits unless stated. Depth RMSE is over all pixels; 'away from edges' over"
    );
    out!(o, "pixels more than 16 px from a depth jump above 0.3 D.");
    let mut done = 0.0;
    let mut step = |what: &str| {
        ctx.progress(done / PARTS.len() as f64, &format!("pdaf-study: {what}"));
        done += 1.0;
    };
    if want("static") {
        step("static scenes");
        static_scenes(&mut o, &st)?;
    }
    if want("segments") {
        step("superpixel count");
        super::study_pdaf_more::segments_sweep(&mut o, &st)?;
    }
    if want("dynamic") {
        step("dynamic scenes");
        super::study_pdaf_more::dynamic(&mut o, &st, 0.0)?;
        super::study_pdaf_more::dynamic(&mut o, &st, 1.0)?;
    }
    if want("failure") {
        step("failure modes");
        super::study_pdaf_more::failure(&mut o, &st)?;
    }
    if want("robot") && !ctx.quick {
        step("robot");
        robot(&mut o, &st, ctx)?;
    }
    if want("probe") {
        step("edge probe");
        edge_probe(&mut o, &st, ctx)?;
    }
    Ok(StudyOut {
        title: "PDAF study".into(),
        intro: "PDAF accuracy per scene and capture (static scenes, the step edge against the \
                superpixel count, dynamic scenes, failure modes, the robot, the edge probe); \
                the committed copy is `measurements/studies/pdaf_study.md`."
            .into(),
        files: vec![("pdaf_study.md".into(), o.into_bytes())],
        seconds: 0.0,
    })
}
