//! Section 4: where methods fail.
//!
//! # Autofocus failure maps
//! A textured tilted plane centred at 2 D over a grid of detector noise (full well 100 000,
//! 3 000, 300, 30 e-; read noise 3 e-) x texture contrast (the texture's deviation from mid grey
//! scaled by 1, 0.3, 0.1, 0.03) x depth range (0.5, 1.5, 3 D across the plane), for CDAF
//! (3-capture) and PDAF. A cell fails when the depth RMSE exceeds [`FAIL_RMSE_D`].
//!
//! # Calibration convergence
//! The study stack of section 2 (seed 1, z5-11 model) is fitted by Levenberg-Marquardt from
//! starts at a growing distance `r` from the truth: focus offset `+- 0.1 r` D, gain
//! `x (1 +- 0.02 r)`, C0 and the CP1 radius `x (1 +- 0.01 r)`, plate rotation `+- 0.005 r` rad,
//! signs drawn per trial (seeded); aberrations start at zero. A trial succeeds when offset,
//! gain and C0 all end within 5 Cramer-Rao bounds of the truth.

use super::aif::setup;
use super::calibration::{crb_reference, study_stack, StudyStack};
use super::charts::{heatmaps, line_chart, LineChart, Panel, Series};
use super::methods::{cdaf_curve, cdaf_params, pdaf_curve, pdaf_params};
use super::{f, Ctx, SectionOut, Table};
use anyhow::Result;
use argmin::core::{Executor, State};
use std::collections::BTreeMap;
use svaf_autofocus::cdaf::Variant;
use svaf_autofocus::simulator::{NoiseModel, Scene};
use svaf_autofocus::{metrics, scenes, GreyImage};
use svaf_calib::fit::lm::LevenbergMarquardt;
use svaf_calib::fit::{build_problem, start_at, FitOptions, SolverKind};
use svaf_model::SystemParams;

/// Depth RMSE above which an autofocus cell counts as failed, dioptres.
pub const FAIL_RMSE_D: f64 = 0.25;

fn grid(quick: bool) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    if quick {
        (vec![10_000.0, 30.0], vec![1.0, 0.03], vec![0.5, 3.0])
    } else {
        (
            vec![100_000.0, 3_000.0, 300.0, 30.0],
            vec![1.0, 0.3, 0.1, 0.03],
            vec![0.5, 1.5, 3.0],
        )
    }
}

/// The autofocus methods of the failure maps.
const METHODS: [&str; 2] = ["CDAF 3-capture", "PDAF"];

/// Depth RMSE per cell, `[method][range][well][contrast]`, dioptres.
type Cells = Vec<Vec<Vec<Vec<f64>>>>;

/// A chart of the section: (file name, PNG bytes, caption).
type Chart = (String, Vec<u8>, String);

pub fn run(ctx: &Ctx) -> Result<SectionOut> {
    let (wells, contrasts, ranges) = grid(ctx.quick);
    let (w, h) = if ctx.quick { (64, 48) } else { (96, 72) };
    let (table, vals) = autofocus_cells(ctx, (w, h), &wells, &contrasts, &ranges)?;
    let mut charts = vec![];
    let mut findings = vec![];
    for (mi, m) in METHODS.iter().enumerate() {
        let (chart, finding) = failure_map(m, &vals[mi], &wells, &contrasts, &ranges)?;
        charts.push(chart);
        findings.push(finding);
    }
    // Calibration convergence.
    let dists: Vec<f64> = if ctx.quick {
        vec![0.0, 16.0]
    } else {
        vec![0.0, 2.0, 4.0, 8.0, 16.0]
    };
    let trials = 2;
    let (conv, pts) = convergence(ctx, &dists, trials)?;
    let chart = line_chart(&LineChart {
        title: "Calibration: convergence vs start distance (LM, z5-11)".into(),
        x_label: "start distance r (0.1 r D offset, 2 r % gain, 1 r % C0)".into(),
        y_label: "success rate".into(),
        series: vec![Series::line("Levenberg-Marquardt", pts.clone())],
        ..Default::default()
    })?;
    charts.push((
        "failure_calibration.png".into(),
        chart,
        "calibration convergence".into(),
    ));
    findings.push(convergence_finding(&pts, &dists));
    Ok(SectionOut {
        title: "Failure maps".into(),
        intro: format!(
            "Autofocus: a {w}x{h} textured tilted plane centred at 2 D; grid full well {wells:?} \
             e- x contrast {contrasts:?} x depth range {ranges:?} D; fail = depth RMSE > \
             {FAIL_RMSE_D} D. Calibration: LM from {trials} seeded random starts per distance."
        ),
        charts,
        tables: vec![conv],
        raw: vec![table],
        findings,
        seconds: 0.0,
    })
}

/// Run both methods on every cell of the grid: the raw table and the depth RMSE per cell.
fn autofocus_cells(
    ctx: &Ctx,
    (w, h): (usize, usize),
    wells: &[f64],
    contrasts: &[f64],
    ranges: &[f64],
) -> Result<(Table, Cells)> {
    let mut table = Table::new(
        "failure_autofocus",
        &[
            "method",
            "full_well_e",
            "contrast",
            "depth_range_d",
            "depth_rmse_d",
            "failed",
        ],
    );
    // values[method][range][well][contrast]
    let mut vals = vec![vec![vec![vec![0.0; contrasts.len()]; wells.len()]; ranges.len()]; 2];
    let total = (ranges.len() * wells.len() * contrasts.len()) as f64;
    let mut done = 0.0;
    for (ri, &range) in ranges.iter().enumerate() {
        let base = scenes::tilted_plane(
            w,
            h,
            (2.0 - range / 2.0) as f32,
            (2.0 + range / 2.0) as f32,
            31,
        );
        for (wi, &well) in wells.iter().enumerate() {
            for (ci, &c) in contrasts.iter().enumerate() {
                ctx.progress(
                    0.8 * done / total,
                    &format!("4: range {range} D, well {well}, contrast {c}"),
                );
                let tex = GreyImage {
                    data: base
                        .texture
                        .data
                        .iter()
                        .map(|v| 0.5 + c as f32 * (v - 0.5))
                        .collect(),
                    ..base.texture.clone()
                };
                let scene = Scene {
                    texture: tex,
                    depth_d: base.depth_d.clone(),
                };
                let mut s = setup(scene, 7 + wi as u64);
                s.config.noise = Some(NoiseModel {
                    full_well_e: well,
                    ..NoiseModel::default()
                });
                let mut p = cdaf_params(Variant::ThreeCapture, w, h, ctx.quick);
                p.iterations = 4;
                let curves = [
                    cdaf_curve(&s, &p)?,
                    pdaf_curve(&s, &pdaf_params(w, h, ctx.quick))?,
                ];
                for (mi, cv) in curves.iter().enumerate() {
                    let last = cv.points.last().expect("a point");
                    let e = metrics::rmse(last.depth_d.as_ref().expect("depth"), &s.scene.depth_d);
                    vals[mi][ri][wi][ci] = e;
                    table.push(vec![
                        METHODS[mi].into(),
                        f(well, 0),
                        f(c, 2),
                        f(range, 1),
                        f(e, 3),
                        (e > FAIL_RMSE_D).to_string(),
                    ]);
                }
                done += 1.0;
            }
        }
    }
    Ok((table, vals))
}

/// The failure map of method `m` (one heat map per depth range) and its finding: the failed
/// share and the lowest working contrast per noise level. `vals` is `[range][well][contrast]`.
fn failure_map(
    m: &str,
    vals: &[Vec<Vec<f64>>],
    wells: &[f64],
    contrasts: &[f64],
    ranges: &[f64],
) -> Result<(Chart, String)> {
    let panels: Vec<Panel> = ranges
        .iter()
        .enumerate()
        .map(|(ri, r)| Panel {
            title: format!("{m}, depth range {r} D"),
            x_label: "texture contrast".into(),
            y_label: "full well (e-)".into(),
            x_ticks: contrasts.iter().map(|c| format!("{c}")).collect(),
            y_ticks: wells.iter().map(|w| format!("{w:.0}")).collect(),
            values: vals[ri].clone(),
            fail: vals[ri]
                .iter()
                .map(|row| row.iter().map(|&e| failed(e)).collect())
                .collect(),
        })
        .collect();
    let png = heatmaps(
        &format!("{m}: depth RMSE (D); X = failed (> {FAIL_RMSE_D} D)"),
        &panels,
        0.0,
        1.0,
    )?;
    let file = format!("failure_{}.png", m.to_lowercase().replace([' ', '-'], "_"));
    let chart = (file, png, format!("{m} failure map"));
    let cells = ranges.len() * wells.len() * contrasts.len();
    let failed: usize = vals
        .iter()
        .flatten()
        .flatten()
        .filter(|&&e| failed(e))
        .count();
    // Where it fails first: lowest contrast that still works at the best noise, per range.
    let mut limits = vec![];
    for (ri, r) in ranges.iter().enumerate() {
        let ok: Vec<String> = wells
            .iter()
            .enumerate()
            .map(|(wi, w)| {
                let lowest = contrasts
                    .iter()
                    .enumerate()
                    .filter(|(ci, _)| vals[ri][wi][*ci] <= FAIL_RMSE_D)
                    .map(|(_, c)| *c)
                    .fold(f64::NAN, f64::min);
                if lowest.is_finite() {
                    format!("{w:.0} e-: contrast >= {lowest}")
                } else {
                    format!("{w:.0} e-: none")
                }
            })
            .collect();
        limits.push(format!("range {r} D ({})", ok.join(", ")));
    }
    let finding = format!(
        "{m} fails in {failed} of {cells} cells. Lowest working contrast per noise level: {}.",
        limits.join("; ")
    );
    Ok((chart, finding))
}

/// Calibration convergence: `trials` seeded starts at each distance of `dists` (see the module
/// notes); the table and the (distance, success rate) points.
fn convergence(ctx: &Ctx, dists: &[f64], trials: usize) -> Result<(Table, Vec<(f64, f64)>)> {
    ctx.progress(0.8, "4: calibration convergence");
    let s: StudyStack = study_stack(ctx, 1)?;
    let crb = crb_reference(&s)?;
    let noll: Vec<usize> = (5..=11).collect();
    let opts = s.options(noll.clone(), SolverKind::LevenbergMarquardt, 60);
    let truth = s.truth_for(&noll);
    // splitmix64: seeded signs without another dependency.
    let mut state: u64 = 77;
    let mut next_bit = move || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        (z ^ (z >> 31)) & 1 == 1
    };
    let mut conv = Table::new(
        "failure_calibration",
        &[
            "distance",
            "trials",
            "converged",
            "success_rate",
            "median_iterations",
        ],
    );
    let mut pts = vec![];
    for (di, &r) in dists.iter().enumerate() {
        let mut ok = 0;
        let mut its = vec![];
        for t in 0..trials {
            ctx.progress(
                0.8 + 0.2 * (di * trials + t) as f64 / (dists.len() * trials) as f64,
                &format!("4: calibration start distance {r}"),
            );
            let mut sign = || if next_bit() { 1.0 } else { -1.0 };
            let mut sys0 = truth.clone();
            sys0.zernike_waves.iter_mut().for_each(|z| *z = 0.0);
            sys0.focus_offset_d += 0.1 * r * sign();
            sys0.focus_gain_d_per_cpx *= 1.0 + 0.02 * r * sign();
            sys0.c0_m2 *= 1.0 + 0.01 * r * sign();
            sys0.cp1_radius_m *= 1.0 + 0.01 * r * sign();
            sys0.plate_rotation_rad += 0.005 * r * sign();
            let success = trial(&s, &opts, &noll, &truth, &crb, &sys0);
            // A start the model cannot evaluate (aliasing) counts as a failure.
            if let Ok((good, it)) = success {
                if good {
                    ok += 1;
                }
                its.push(it as f64);
            }
        }
        let rate = ok as f64 / trials as f64;
        conv.push(vec![
            f(r, 0),
            trials.to_string(),
            ok.to_string(),
            f(rate, 2),
            f(super::median(its), 0),
        ]);
        pts.push((r, rate));
    }
    Ok((conv, pts))
}

/// One convergence trial: LM (30 iterations at most) from `sys0`; whether offset, gain and C0
/// end within 5 Cramer-Rao bounds of `truth`, and the iterations it took.
fn trial(
    s: &StudyStack,
    opts: &FitOptions,
    noll: &[usize],
    truth: &SystemParams,
    crb: &BTreeMap<String, f64>,
    sys0: &SystemParams,
) -> Result<(bool, u64)> {
    let st = start_at(&s.stack, opts, sys0.clone())?;
    let all: Vec<usize> = (0..5 + noll.len()).collect();
    let problem = build_problem(&s.stack, opts, &st, all)?;
    let p0 = nalgebra::DVector::zeros(problem.n_params());
    let probe = build_problem(&s.stack, opts, &st, (0..5 + noll.len()).collect())?;
    let res = Executor::new(problem, LevenbergMarquardt::default())
        .configure(|c| c.param(p0).max_iters(30))
        .run()
        .map_err(|e| anyhow::anyhow!("LM: {e}"))?;
    let best = res
        .state
        .get_best_param()
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("no parameter"))?;
    let sys = probe.unpack(&best).sys;
    let within = |name: &str, v: f64, t: f64| (v - t).abs() < 5.0 * crb[name];
    Ok((
        within("focus_offset_d", sys.focus_offset_d, truth.focus_offset_d)
            && within(
                "focus_gain_d_per_cpx",
                sys.focus_gain_d_per_cpx,
                truth.focus_gain_d_per_cpx,
            )
            && within("c0_m2", sys.c0_m2, truth.c0_m2),
        res.state.get_iter(),
    ))
}

/// The convergence finding: the largest distance every start converged from, and the first
/// success rate below 1.
fn convergence_finding(pts: &[(f64, f64)], dists: &[f64]) -> String {
    let first_fail = pts.iter().find(|p| p.1 < 1.0);
    match first_fail {
        Some(p) => format!(
            "Calibration: every start up to distance {} converges; at {} the success rate is {}.",
            f(
                pts.iter()
                    .take_while(|q| q.1 >= 1.0)
                    .last()
                    .map(|q| q.0)
                    .unwrap_or(f64::NAN),
                0
            ),
            f(p.0, 0),
            f(p.1, 2)
        ),
        None => format!(
            "Calibration: every start converged, up to distance {} (offset off by {} D, gain by \
             {} %).",
            f(dists[dists.len() - 1], 0),
            f(0.1 * dists[dists.len() - 1], 1),
            f(2.0 * dists[dists.len() - 1], 0)
        ),
    }
}

/// A cell fails when its depth RMSE is above the threshold or not a number (a run that measured
/// nothing).
fn failed(rmse_d: f64) -> bool {
    rmse_d.is_nan() || rmse_d > FAIL_RMSE_D
}
