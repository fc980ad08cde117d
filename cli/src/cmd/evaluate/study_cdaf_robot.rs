//! `--sections cdaf-robot`: where the CDAF depth error is on the robot (`--robot`): the error
//! broken down by true depth, texture and distance to depth edges (in units of blur reach),
//! per iteration; the segmentation floor; and a focal-stack ceiling (uniform captures every
//! 0.05 D, per-superpixel argmax of the measure) that separates what the measure and the
//! physics give from what the search loses. Writes `cdaf_robot_errors.md` ("Where the robot
//! error is" in `measurements/studies/cdaf_study.md`). In quick mode a 128x96 step edge
//! stands in for the robot.
//!
//! Settings: `--cdaf-segments`, `--cdaf-measure`, `--cdaf-variant`, `--cdaf-seed`,
//! `--cdaf-no-stack` and the search overrides ([`super::studies::StudyArgs`]).

use super::studies::{out, StudyArgs};
use super::study_cdaf::{base_params, camera};
use super::{Ctx, StudyOut};
use anyhow::Result;
use svaf_autofocus::cdaf::{self, CdafOutput, CdafParams, Variant};
use svaf_autofocus::kernel::BlurKernel;
use svaf_autofocus::simulator::{NoiseModel, Scene};
use svaf_autofocus::{scenes, GreyImage};

/// RMSE, bias and share of the pixels of `mask`.
pub(super) fn stats(est: &GreyImage, truth: &GreyImage, mask: &[bool]) -> (f64, f64, f64) {
    let (mut s2, mut s1, mut n) = (0.0, 0.0, 0usize);
    for i in 0..mask.len() {
        if mask[i] {
            let e = (est.data[i] - truth.data[i]) as f64;
            s2 += e * e;
            s1 += e;
            n += 1;
        }
    }
    let n_f = n.max(1) as f64;
    ((s2 / n_f).sqrt(), s1 / n_f, n as f64 / mask.len() as f64)
}

/// A row: share, RMSE, bias and share of the squared error of the pixels of `mask`.
pub(super) fn row(o: &mut String, name: &str, est: &GreyImage, truth: &GreyImage, mask: &[bool]) {
    let (r, b, f) = stats(est, truth, mask);
    let mut s2 = 0.0;
    for i in 0..mask.len() {
        if mask[i] {
            let e = (est.data[i] - truth.data[i]) as f64;
            s2 += e * e;
        }
    }
    let tot: f64 = est
        .data
        .iter()
        .zip(&truth.data)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum();
    out!(
        o,
        "| {name} | {:.1} % | {r:.3} | {b:+.3} | {:.1} % |",
        100.0 * f,
        100.0 * s2 / tot.max(1e-30)
    );
}

/// The pixel classes of the breakdown.
pub(super) struct Masks {
    pub all: Vec<bool>,
    /// `(name, mask)` per 1 D bin of true depth (0-1 .. 3-4 D).
    pub bins: Vec<(String, Vec<bool>)>,
    /// Texture standard deviation over 9x9.
    pub sd: Vec<f32>,
    /// Within blur reach of a depth edge.
    pub reach: Vec<bool>,
    /// Textured (std >= 0.005) and off edges.
    pub good: Vec<bool>,
}

fn masks(tex: &GreyImage, truth: &GreyImage, px_per_d: f64) -> Masks {
    let bins = (0..4)
        .map(|b| {
            (
                format!("true depth {b}-{} D", b + 1),
                truth
                    .data
                    .iter()
                    .map(|&d| (d as usize).min(3) == b)
                    .collect(),
            )
        })
        .collect();
    let sd: Vec<f32> = cdaf::local_std(tex, 4)
        .into_iter()
        .map(|s| s as f32)
        .collect();
    let reach = cdaf::edge_reach_mask(truth, px_per_d, 1.0);
    let good = reach
        .iter()
        .zip(&sd)
        .map(|(&r, &s)| !r && s >= 0.005)
        .collect();
    Masks {
        all: vec![true; truth.data.len()],
        bins,
        sd,
        reach,
        good,
    }
}

/// The breakdown of the final maps (filled and searched).
fn breakdown(o: &mut String, run: &CdafOutput, truth: &GreyImage, m: &Masks) {
    out!(o);
    out!(
        o,
        "| pixels | share | RMSE (D) | bias (D) | share of squared error |"
    );
    out!(o, "| --- | --- | --- | --- | --- |");
    for (name, est) in [
        ("final (filled)", &run.depth_d),
        ("final (searched, unfilled)", &run.searched_depth_d),
    ] {
        out!(o, "| **{name}** | | | | |");
        row(o, "all", est, truth, &m.all);
        for (nm, mask) in &m.bins {
            row(o, nm, est, truth, mask);
        }
        for t in [0.002f32, 0.005, 0.01, 0.02] {
            let mask: Vec<bool> = m.sd.iter().map(|&s| s < t).collect();
            row(o, &format!("texture std(9x9) < {t}"), est, truth, &mask);
        }
        row(o, "within blur reach of a depth edge", est, truth, &m.reach);
        row(
            o,
            "textured (std >= 0.005) and off edges",
            est,
            truth,
            &m.good,
        );
        let conf: Vec<bool> = run.confidence.data.iter().map(|&c| c >= 0.1).collect();
        row(o, "confidence >= 0.1", est, truth, &conf);
        let nconf: Vec<bool> = conf.iter().map(|c| !c).collect();
        row(o, "confidence < 0.1", est, truth, &nconf);
    }
}

/// Each final superpixel's pixels' true depths and their median.
pub(super) fn medians(run: &CdafOutput, truth: &GreyImage) -> (Vec<Vec<f32>>, Vec<f64>) {
    let seg = &run.segmentation;
    let mut per: Vec<Vec<f32>> = vec![Vec::new(); seg.n_labels];
    for (i, &l) in seg.labels.iter().enumerate() {
        per[l as usize].push(truth.data[i]);
    }
    let med = per
        .iter_mut()
        .map(|v| {
            v.sort_by(|a, b| a.total_cmp(b));
            v.get(v.len() / 2).copied().unwrap_or(0.0) as f64
        })
        .collect();
    (per, med)
}

/// Per iteration: RMSE overall, off-edge textured, near; the measurable pixels; per depth bin.
fn per_iteration(
    o: &mut String,
    run: &CdafOutput,
    truth: &GreyImage,
    tex: &GreyImage,
    m: &Masks,
    px_per_d: f64,
) {
    out!(o);
    out!(
        o,
        "| iteration | captures | RMSE all | RMSE off-edge textured | RMSE near (>= 3 D) |"
    );
    out!(o, "| --- | --- | --- | --- | --- |");
    for (i, r) in run.history.iter().enumerate() {
        out!(
            o,
            "| {} | {} | {:.3} | {:.3} | {:.3} |",
            i + 1,
            r.captures,
            stats(&r.depth_d, truth, &m.all).0,
            stats(&r.depth_d, truth, &m.good).0,
            stats(&r.depth_d, truth, &m.bins[3].1).0
        );
    }
    let n = truth.data.len();
    let meas = cdaf::measurable_mask(tex, truth, px_per_d, 0.005);
    let (mut gross, mut nm, mut s2) = (0usize, 0usize, 0.0f64);
    for i in 0..n {
        if meas[i] {
            nm += 1;
            let e = (run.depth_d.data[i] - truth.data[i]).abs() as f64;
            if e > 0.5 {
                gross += 1;
            } else {
                s2 += e * e;
            }
        }
    }
    out!(
        o,
        "measurable pixels {:.1} %: RMSE {:.3} D, gross (> 0.5 D) {:.1} %, RMSE of the rest {:.3} D",
        100.0 * nm as f64 / n as f64,
        stats(&run.depth_d, truth, &meas).0,
        100.0 * gross as f64 / nm.max(1) as f64,
        (s2 / (nm.saturating_sub(gross)).max(1) as f64).sqrt()
    );
    out!(o);
    out!(
        o,
        "| iteration | 0-1 D | 1-2 D | 2-3 D | 3-4 D | within blur reach | off reach |"
    );
    out!(o, "| --- | --- | --- | --- | --- | --- | --- |");
    let off: Vec<bool> = m.reach.iter().map(|r| !r).collect();
    for (i, r) in run.history.iter().enumerate() {
        let e: Vec<String> = m
            .bins
            .iter()
            .map(|(_, mask)| mask)
            .chain([&m.reach, &off])
            .map(|mask| format!("{:.3}", stats(&r.depth_d, truth, mask).0))
            .collect();
        out!(o, "| {} | {} |", i + 1, e.join(" | "));
    }
}

/// Pixels whose error grew by more than 0.5 D from one iteration to the next: count and
/// bounding box.
fn regressions(o: &mut String, run: &CdafOutput, truth: &GreyImage) {
    let (w, h) = truth.size();
    let n = w * h;
    for k in 1..run.history.len() {
        let (a, b) = (&run.history[k - 1].depth_d, &run.history[k].depth_d);
        let (mut cnt, mut x0, mut y0, mut x1, mut y1) = (0usize, w, h, 0usize, 0usize);
        let mut td = Vec::new();
        for i in 0..n {
            let ea = (a.data[i] - truth.data[i]).abs();
            let eb = (b.data[i] - truth.data[i]).abs();
            if eb - ea > 0.5 {
                cnt += 1;
                let (x, y) = (i % w, i / w);
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x);
                y1 = y1.max(y);
                td.push(truth.data[i]);
            }
        }
        td.sort_by(|p, q| p.total_cmp(q));
        out!(
            o,
            "iteration {} -> {}: {cnt} px ({:.2} %) got > 0.5 D worse, bbox ({x0},{y0})-({x1},{y1}), median true depth {:.2} D",
            k,
            k + 1,
            100.0 * cnt as f64 / n as f64,
            td.get(td.len() / 2).copied().unwrap_or(0.0)
        );
    }
}

/// The search's parameters from the settings.
fn params(a: &StudyArgs) -> Result<CdafParams> {
    let mut p = CdafParams {
        variant: if a.cdaf_variant == 2 {
            Variant::TwoCapture
        } else {
            Variant::ThreeCapture
        },
        n_segments: a.cdaf_segments,
        ..base_params(a)?
    };
    if let Some(v) = a.cdaf_refine {
        p.refine = v;
    }
    if let Some(v) = a.cdaf_iterations {
        p.iterations = v;
    }
    if let Some(v) = a.cdaf_compactness {
        p.compactness = v;
    }
    Ok(p)
}

/// Run the study (see the module notes).
pub fn run(ctx: &Ctx) -> Result<StudyOut> {
    let a = &ctx.studies;
    let (scene, segments_note) = if ctx.quick {
        (
            scenes::step_edge(128, 96, 0.8, 3.1, 12),
            "quick: step edge 128x96",
        )
    } else {
        (Scene::load(&ctx.robot)?, "robot")
    };
    let truth = scene.depth_d.clone();
    let tex = scene.texture.clone();
    let mut cam = camera(scene, Some(NoiseModel::default()), a.cdaf_seed)?;
    let px_per_d = cam.kernel.blur_radius_px(1.0);
    let mut p = params(a)?;
    if ctx.quick {
        p.n_segments = p.n_segments.min(60);
    }
    let measure = a.cdaf_measure.clone().unwrap_or_else(|| "tenengrad".into());
    ctx.progress(0.0, "cdaf-robot: search");
    let run = cdaf::run(&mut cam, &p)?;
    let mut o = String::new();
    out!(
        o,
        "blur radius {px_per_d:.2} px/D; {} segments, {measure}, {:?}",
        p.n_segments,
        p.variant
    );
    let m = masks(&tex, &truth, px_per_d);
    breakdown(&mut o, &run, &truth, &m);
    // Segmentation-quantisation floor: each final superpixel at its median true depth.
    let (per, med) = medians(&run, &truth);
    let floor = cdaf::focus_map(&run.segmentation, &med);
    out!(o);
    out!(
        o,
        "segmentation floor (final superpixels at their median true depth): RMSE {:.3} D",
        svaf_autofocus::metrics::rmse(&floor, &truth)
    );
    per_iteration(&mut o, &run, &truth, &tex, &m, px_per_d);
    regressions(&mut o, &run, &truth);
    if !a.cdaf_no_stack {
        ctx.progress(0.3, "cdaf-robot: focal stack");
        super::study_cdaf_stack::ceiling(
            &mut o,
            &mut cam,
            &run,
            &truth,
            &m,
            &measure,
            (&per, &med),
        )?;
    }
    Ok(StudyOut {
        title: "Where the CDAF error is on the robot".into(),
        intro: format!(
            "The CDAF error broken down by true depth, texture and blur reach per iteration, \
             the segmentation floor and the focal-stack ceiling ({segments_note}); \"Where the \
             robot error is\" in `measurements/studies/cdaf_study.md`."
        ),
        files: vec![("cdaf_robot_errors.md".into(), o.into_bytes())],
        seconds: 0.0,
    })
}
