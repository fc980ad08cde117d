//! Section 3: autofocus compute time against accuracy, for each method and its settings.
//!
//! Scene: the step edge (0.8 | 3.1 D) of section 1. Compute time is the method's own wall time
//! with the capture simulation subtracted ([`super::methods::TimedCamera`]); accuracy is the
//! depth RMSE against the truth (all pixels) and the all-in-focus PSNR against the oracle.
//! Settings: CDAF superpixel count, focus measure, iterations and variant; PDAF disparity
//! estimator (coarse-to-fine pyramid or brute force: the pyramid is PDAF's "depth" setting) and
//! superpixel count.

use super::aif::setup;
use super::charts::{line_chart, LineChart, Series};
use super::methods::{cdaf_curve, cdaf_params, pdaf_curve, pdaf_params, Curve};
use super::{f, Ctx, SectionOut, Table};
use anyhow::Result;
use std::collections::BTreeMap;
use svaf_autofocus::baselines::Setup;
use svaf_autofocus::cdaf::{CdafParams, Measure, Variant};
use svaf_autofocus::pdaf::{Estimator, PdafParams};
use svaf_autofocus::{metrics, scenes};

pub fn run(ctx: &Ctx) -> Result<SectionOut> {
    let (w, h) = if ctx.quick { (96, 72) } else { (256, 192) };
    let scene = scenes::step_edge(w, h, 0.8, 3.1, 12);
    let truth = scene.depth_d.clone();
    let s = setup(scene, 4);
    let oracle = s.oracle()?;
    let base = cdaf_params(Variant::ThreeCapture, w, h, ctx.quick);
    let seg0 = base.n_segments;
    let pbase = pdaf_params(w, h, ctx.quick);
    let runs = settings(&s, &base, &pbase, (w, h), ctx.quick);
    let mut table = Table::new(
        "af_speed",
        &[
            "method",
            "setting",
            "captures",
            "compute_s",
            "depth_rmse_d",
            "aif_psnr_db",
        ],
    );
    let mut series: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut rows: Vec<SpeedRow> = vec![];
    let n = runs.len() as f64;
    for (k, (name, setting, run)) in runs.iter().enumerate() {
        ctx.progress(k as f64 / n, &format!("3: {name}, {setting}"));
        let c = run()?;
        let last = c.points.last().expect("a point");
        let rmse = metrics::rmse(last.depth_d.as_ref().expect("depth"), &truth);
        let psnr = metrics::psnr(&last.all_in_focus, &oracle, 1.0);
        table.push(vec![
            name.clone(),
            setting.clone(),
            last.captures.to_string(),
            f(c.compute_seconds, 3),
            f(rmse, 3),
            f(psnr, 2),
        ]);
        series
            .entry(name.clone())
            .or_default()
            .push((c.compute_seconds, rmse));
        rows.push((name.clone(), setting.clone(), c.compute_seconds, rmse, psnr));
    }
    let chart = line_chart(&LineChart {
        title: format!("Autofocus: compute time vs depth error (step edge {w}x{h})"),
        x_label: "compute time, simulation excluded (s)".into(),
        y_label: "depth RMSE (D)".into(),
        series: series
            .into_iter()
            .map(|(k, mut v)| {
                v.sort_by(|a, b| a.0.total_cmp(&b.0));
                if v.len() > 1 {
                    Series::line(k, v)
                } else {
                    Series::points(k, v)
                }
            })
            .collect(),
        log_x: true,
        ..Default::default()
    })?;
    let findings = speed_findings(&rows);
    Ok(SectionOut {
        title: "Autofocus: compute time against accuracy".into(),
        intro: format!(
            "Step edge {w}x{h} (0.8 | 3.1 D), noise seed 4. CDAF default: {seg0} superpixels, \
             Tenengrad, {} iterations; PDAF default: {} superpixels, pyramid estimator, up to {} \
             captures. Times are single runs on a shared 2-core machine (simulation excluded).",
            base.iterations, pbase.regions.n_segments, pbase.max_captures
        ),
        charts: vec![(
            "af_time_vs_accuracy.png".into(),
            chart,
            "compute time vs depth RMSE".into(),
        )],
        tables: vec![table],
        raw: vec![],
        findings,
        seconds: 0.0,
    })
}

/// A setting's run: the method's curve on the scene.
type Run = Box<dyn Fn() -> Result<Curve>>;

/// One run: (method, setting, compute s, depth RMSE D, AIF PSNR dB).
type SpeedRow = (String, String, f64, f64, f64);

/// Every setting of the section as (series, setting label, run): CDAF 3-capture around `base`
/// (superpixels, focus measure, iterations), CDAF 2-capture, and PDAF around `pbase`
/// (estimator x superpixels).
fn settings(
    s: &Setup,
    base: &CdafParams,
    pbase: &PdafParams,
    (w, h): (usize, usize),
    quick: bool,
) -> Vec<(String, String, Run)> {
    let seg0 = base.n_segments;
    let segs: Vec<usize> = if quick {
        vec![seg0 / 2, seg0]
    } else {
        vec![seg0 / 6, seg0 / 2, seg0, seg0 * 2]
    };
    let mut runs: Vec<(String, String, Run)> = vec![];
    for &n in &segs {
        let mut p = base.clone();
        p.n_segments = n;
        let st = s.clone();
        runs.push((
            "CDAF 3-capture: superpixels".into(),
            format!("{n} superpixels"),
            Box::new(move || cdaf_curve(&st, &p)),
        ));
    }
    for m in [Measure::Laplacian, Measure::NormalizedVariance] {
        let mut p = base.clone();
        p.measure = m;
        let st = s.clone();
        runs.push((
            "CDAF 3-capture: focus measure".into(),
            m.to_string(),
            Box::new(move || cdaf_curve(&st, &p)),
        ));
    }
    let iters: Vec<usize> = if quick { vec![2] } else { vec![3, 4] };
    for it in iters {
        let mut p = base.clone();
        p.iterations = it;
        let st = s.clone();
        runs.push((
            "CDAF 3-capture: iterations".into(),
            format!("{it} iterations"),
            Box::new(move || cdaf_curve(&st, &p)),
        ));
    }
    {
        let p = cdaf_params(Variant::TwoCapture, w, h, quick);
        let st = s.clone();
        runs.push((
            "CDAF 2-capture".into(),
            "default".into(),
            Box::new(move || cdaf_curve(&st, &p)),
        ));
    }
    let pseg: Vec<usize> = if quick {
        vec![pbase.regions.n_segments]
    } else {
        vec![pbase.regions.n_segments / 2, pbase.regions.n_segments]
    };
    for est in Estimator::ALL {
        for &n in &pseg {
            let mut p = pbase.clone();
            p.estimator = est;
            p.regions.n_segments = n;
            let st = s.clone();
            runs.push((
                format!("PDAF {est}"),
                format!("{n} superpixels"),
                Box::new(move || pdaf_curve(&st, &p)),
            ));
        }
    }
    runs
}

/// The most accurate and the fastest run, and the Pareto front of time against error.
fn speed_findings(rows: &[SpeedRow]) -> Vec<String> {
    let best = rows
        .iter()
        .min_by(|a, b| a.3.total_cmp(&b.3))
        .expect("runs");
    let fastest = rows
        .iter()
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .expect("runs");
    // Pareto front: no other run both faster and more accurate.
    let front: Vec<String> = rows
        .iter()
        .filter(|r| !rows.iter().any(|o| o.2 < r.2 && o.3 < r.3))
        .map(|r| format!("{} / {} ({} s, {} D)", r.0, r.1, f(r.2, 3), f(r.3, 3)))
        .collect();
    vec![
        format!(
            "Most accurate: {} / {}: depth RMSE {} D in {} s. Fastest: {} / {}: {} s, {} D.",
            best.0,
            best.1,
            f(best.3, 3),
            f(best.2, 3),
            fastest.0,
            fastest.1,
            f(fastest.2, 3),
            f(fastest.3, 3)
        ),
        format!("Pareto front (time, error): {}.", front.join("; ")),
    ]
}
