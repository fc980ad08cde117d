//! Section 2: calibration fit time against parameter error, per model rung and solver, with
//! the Cramer-Rao bound as the floor.
//!
//! The truth file (default `measurements/psf_stack_truth.toml`: 27 frames, Noll 5, 7, 8, 11
//! aberrations) is simulated per seed; every configuration is fitted from the same data-driven
//! start. Errors are in units of the Cramer-Rao bound of the true model (z5-11) at the truth:
//! `z = (estimate - truth) / CRB`, whose RMS over the five physical parameters is 1 for an
//! efficient estimator (the dashed floor). "Model levels" are the fit's rungs (defocus only,
//! z5-8, z5-11, z5-22), all of the level-2 pupil model: the fit has no geometric (level 1) or
//! relay (level 3) path, so those levels are compared in section 6 instead.
//! `--quick` shrinks the stack (3 depths x 3 ramps, 48 px, pupil 96).

use super::charts::{line_chart, LineChart, Series};
use super::{f, median, Ctx, SectionOut, Table};
use anyhow::{Context, Result};
use std::collections::BTreeMap;
use std::sync::Arc;
use svaf_calib::fit::{cramer_rao, fit_stack, prepare, FitOptions, PreparedStack, SolverKind};
use svaf_calib::simulate::{simulate, Truth};
use svaf_model::SystemParams;

/// The five physical parameters compared.
pub const PHYSICAL: [&str; 5] = [
    "c0_m2",
    "focus_offset_d",
    "focus_gain_d_per_cpx",
    "plate_rotation_rad",
    "cp1_radius_m",
];

/// A simulated stack for the study, with its truth.
pub struct StudyStack {
    pub stack: PreparedStack,
    pub truth: SystemParams,
    pub truth_noll: Vec<usize>,
    pub pupil_n: usize,
    pub crop: usize,
}

/// Load the truth (shrunk for `--quick`), simulate seed `seed` into a scratch folder, prepare.
pub fn study_stack(ctx: &Ctx, seed: u64) -> Result<StudyStack> {
    let text = std::fs::read_to_string(&ctx.truth)
        .with_context(|| format!("reading truth file {}", ctx.truth.display()))?;
    let mut truth: Truth = toml::from_str(&text)
        .with_context(|| format!("parsing truth file {}", ctx.truth.display()))?;
    if ctx.quick {
        truth.stack.depths_d = vec![1.5, 2.0, 2.5];
        truth.stack.ramps_cpx = vec![-0.08, 0.0, 0.08];
        truth.stack.image_size = 48;
        truth.stack.pupil_n = 96;
    }
    truth.detector.seed = seed;
    let scratch = svaf_calib::publish::cleanup::ScratchDir::new("svaf-evaluate")?;
    let dir = scratch.path().join(format!("seed{seed}"));
    simulate(&truth, &text, &dir, true).context("simulating the study stack")?;
    let opts = FitOptions {
        pupil_n: truth.stack.pupil_n,
        crop: truth.stack.image_size,
        ..FitOptions::default()
    };
    let stack = prepare(&dir, &opts);
    drop(scratch);
    let (sys, noll) = truth.system()?;
    Ok(StudyStack {
        stack: stack?,
        truth: sys,
        truth_noll: noll,
        pupil_n: truth.stack.pupil_n,
        crop: truth.stack.image_size,
    })
}

impl StudyStack {
    /// Fit options for `noll`, `solver` and `max_iters`.
    pub fn options(&self, noll: Vec<usize>, solver: SolverKind, max_iters: u64) -> FitOptions {
        FitOptions {
            pupil_n: self.pupil_n,
            crop: self.crop,
            noll,
            max_iters,
            solver,
            ..FitOptions::default()
        }
    }

    /// The truth's system parameters aligned with `noll` (terms not in the truth are zero).
    pub fn truth_for(&self, noll: &[usize]) -> SystemParams {
        let mut t = self.truth.clone();
        t.zernike_waves = noll
            .iter()
            .map(|j| {
                self.truth_noll
                    .iter()
                    .position(|x| x == j)
                    .map(|p| self.truth.zernike_waves[p])
                    .unwrap_or(0.0)
            })
            .collect();
        t
    }

    /// Value of the physical parameter `name` in `sys`.
    pub fn value(sys: &SystemParams, name: &str) -> f64 {
        match name {
            "c0_m2" => sys.c0_m2,
            "focus_offset_d" => sys.focus_offset_d,
            "focus_gain_d_per_cpx" => sys.focus_gain_d_per_cpx,
            "plate_rotation_rad" => sys.plate_rotation_rad,
            "cp1_radius_m" => sys.cp1_radius_m,
            _ => f64::NAN,
        }
    }
}

/// The reference: LM on the true model's terms, and its Cramer-Rao bound per physical parameter.
pub fn crb_reference(s: &StudyStack) -> Result<BTreeMap<String, f64>> {
    let noll: Vec<usize> = (5..=11).collect();
    let opts = s.options(noll.clone(), SolverKind::LevenbergMarquardt, 60);
    let res = fit_stack(s.stack.clone(), &opts, Arc::new(|_, _| {}))?;
    let crb = cramer_rao(&s.stack, &opts, &res, &s.truth_for(&noll))?;
    let mut m = BTreeMap::new();
    for (i, n) in res.names.iter().enumerate() {
        if PHYSICAL.contains(&n.as_str()) {
            m.insert(n.clone(), crb[i]);
        }
    }
    Ok(m)
}

struct Config {
    rung: &'static str,
    noll: Vec<usize>,
    solver: SolverKind,
    solver_name: &'static str,
    max_iters: u64,
}

fn configs(quick: bool) -> Vec<Config> {
    let lm = SolverKind::LevenbergMarquardt;
    let c = |rung, noll: Vec<usize>, solver, solver_name, max_iters| Config {
        rung,
        noll,
        solver,
        solver_name,
        max_iters,
    };
    let z511: Vec<usize> = (5..=11).collect();
    if quick {
        return vec![
            c("defocus", vec![], lm, "lm", 60),
            c("z5-11", z511.clone(), lm, "lm", 60),
            c("z5-11", z511.clone(), SolverKind::Lbfgs, "lbfgs", 20),
            c("z5-11", z511, SolverKind::NloptLbfgs, "nlopt-lbfgs", 20),
        ];
    }
    let mut v = vec![
        c("defocus", vec![], lm, "lm", 60),
        c("z5-8", (5..=8).collect(), lm, "lm", 60),
        c("z5-11", z511.clone(), lm, "lm", 60),
        c("z5-22", (5..=22).collect(), lm, "lm", 60),
        c("z5-11", z511.clone(), lm, "lm", 1),
        c("z5-11", z511.clone(), lm, "lm", 2),
    ];
    for it in [10, 20] {
        v.push(c("z5-11", z511.clone(), SolverKind::Lbfgs, "lbfgs", it));
        v.push(c(
            "z5-11",
            z511.clone(),
            SolverKind::NloptLbfgs,
            "nlopt-lbfgs",
            it,
        ));
    }
    v
}

pub fn run(ctx: &Ctx) -> Result<SectionOut> {
    let seeds: Vec<u64> = vec![1];
    let cfgs = configs(ctx.quick);
    let (raw, agg, crb_gain) = fit_all(ctx, &seeds, &cfgs)?;
    let mut table = Table::new(
        "calibration_summary",
        &[
            "rung",
            "solver",
            "max_iters",
            "median_fit_s",
            "median_rms_z",
            "median_abs_gain_z",
            "median_chi2_dof",
        ],
    );
    let mut by_solver: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    let mut summary_rows = vec![];
    for (k, v) in &agg {
        let c = &cfgs[*k];
        let t = median(v.iter().map(|x| x.0).collect());
        let r = median(v.iter().map(|x| x.1).collect());
        let g = median(v.iter().map(|x| x.2).collect());
        let x = median(v.iter().map(|x| x.3).collect());
        table.push(vec![
            c.rung.into(),
            c.solver_name.into(),
            c.max_iters.to_string(),
            f(t, 3),
            f(r, 3),
            f(g, 3),
            f(x, 4),
        ]);
        let key = if c.solver_name == "lm" && c.max_iters == 60 {
            "lm, rungs (defocus / z5-8 / z5-11 / z5-22)".to_string()
        } else if c.solver_name == "lm" {
            "lm z5-11, iteration limit".to_string()
        } else {
            format!("{} z5-11", c.solver_name)
        };
        by_solver.entry(key).or_default().push((t, r));
        summary_rows.push((c, t, r, g, x));
    }
    let mut series = vec![];
    for (k, mut pts) in by_solver {
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        series.push(if pts.len() > 1 && !k.contains("rungs") {
            Series::line(k, pts)
        } else {
            Series::points(k, pts)
        });
    }
    let chart = line_chart(&LineChart {
        title: "Calibration: fit time vs parameter error".into(),
        x_label: "fit time (s)".into(),
        y_label: "RMS error of the 5 physical parameters / CRB".into(),
        series,
        log_x: true,
        log_y: true,
        hlines: vec![("Cramer-Rao floor (RMS z = 1)".into(), 1.0)],
    })?;
    let findings = summary_findings(&summary_rows, crb_gain);
    Ok(SectionOut {
        title: "Calibration: fit time against parameter error".into(),
        intro: format!(
            "Truth `{}`{}; seeds {:?}; every configuration from the same data-driven start. \
             Error unit: the Cramer-Rao bound of the true model (z5-11) at the truth; RMS over \
             c0, focus offset, focus gain, plate rotation and CP1 radius. The dashed line is the \
             floor of an efficient estimator. All rungs are the level-2 pupil model (the fit has \
             no level-1 or level-3 path; section 6 compares the levels on captures).",
            ctx.truth.display(),
            if ctx.quick {
                " shrunk to 3 depths x 3 ramps, 48 px, pupil 96"
            } else {
                ""
            },
            seeds
        ),
        charts: vec![(
            "calibration_time_vs_error.png".into(),
            chart,
            "fit time vs error".into(),
        )],
        tables: vec![table],
        raw: vec![raw],
        findings,
        seconds: 0.0,
    })
}

/// Per configuration and seed (seconds, RMS z, |gain z|, chi2/dof).
type Aggregate = BTreeMap<usize, Vec<(f64, f64, f64, f64)>>;

/// Fit every configuration on every seed's stack: the raw table (one row per fit and physical
/// parameter), the aggregate per configuration and the focus-gain Cramer-Rao bound per seed.
fn fit_all(ctx: &Ctx, seeds: &[u64], cfgs: &[Config]) -> Result<(Table, Aggregate, Vec<f64>)> {
    let mut raw = Table::new(
        "calibration_fits",
        &[
            "seed",
            "rung",
            "solver",
            "max_iters",
            "iterations",
            "fit_s",
            "chi2_dof",
            "parameter",
            "estimate",
            "truth",
            "crb",
            "z",
        ],
    );
    // (config index) -> per seed (seconds, rms z, |gain z|, chi2)
    let mut agg: Aggregate = BTreeMap::new();
    let mut crb_gain = vec![];
    let total = (seeds.len() * (cfgs.len() + 1)) as f64;
    let mut done = 0.0;
    for &seed in seeds {
        ctx.progress(
            done / total,
            &format!("2: seed {seed}, simulate + reference"),
        );
        let s = study_stack(ctx, seed)?;
        let crb = crb_reference(&s)?;
        crb_gain.push(crb.get("focus_gain_d_per_cpx").copied().unwrap_or(f64::NAN));
        done += 1.0;
        for (k, c) in cfgs.iter().enumerate() {
            ctx.progress(
                done / total,
                &format!(
                    "2: seed {seed}, {} {} {}",
                    c.rung, c.solver_name, c.max_iters
                ),
            );
            let opts = s.options(c.noll.clone(), c.solver, c.max_iters);
            let res = fit_stack(s.stack.clone(), &opts, Arc::new(|_, _| {}))
                .with_context(|| format!("fit {} {} seed {seed}", c.rung, c.solver_name))?;
            let mut zs = vec![];
            let mut gz = f64::NAN;
            for name in PHYSICAL {
                let Some(i) = res.names.iter().position(|n| n == name) else {
                    continue;
                };
                let t = StudyStack::value(&s.truth, name);
                let b = crb[name];
                let z = (res.values[i] - t) / b;
                zs.push(z);
                if name == "focus_gain_d_per_cpx" {
                    gz = z;
                }
                raw.push(vec![
                    seed.to_string(),
                    c.rung.into(),
                    c.solver_name.into(),
                    c.max_iters.to_string(),
                    res.iterations.to_string(),
                    f(res.seconds, 3),
                    f(res.chi2_dof, 4),
                    name.into(),
                    format!("{:e}", res.values[i]),
                    format!("{t:e}"),
                    format!("{b:e}"),
                    f(z, 3),
                ]);
            }
            let rms = (zs.iter().map(|z| z * z).sum::<f64>() / zs.len().max(1) as f64).sqrt();
            agg.entry(k)
                .or_default()
                .push((res.seconds, rms, gz.abs(), res.chi2_dof));
            done += 1.0;
        }
    }
    Ok((raw, agg, crb_gain))
}

/// The findings: the fastest configuration near the floor, the biased rungs, each gradient
/// solver against LM and the focus-gain bound. `summary_rows` are (config, median fit s, median RMS z,
/// median |gain z|, median chi2/dof).
fn summary_findings(
    summary_rows: &[(&Config, f64, f64, f64, f64)],
    crb_gain: Vec<f64>,
) -> Vec<String> {
    let mut findings = vec![];
    let efficient: Vec<_> = summary_rows.iter().filter(|r| r.2 <= 2.0).collect();
    if let Some(fast) = efficient.iter().min_by(|a, b| a.1.total_cmp(&b.1)) {
        findings.push(format!(
            "Fastest configuration within 2x of the Cramer-Rao floor: {} {} (limit {}): {} s, \
             RMS z {}.",
            fast.0.rung,
            fast.0.solver_name,
            fast.0.max_iters,
            f(fast.1, 3),
            f(fast.2, 3)
        ));
    }
    for r in summary_rows {
        if r.0.solver_name == "lm" && r.0.max_iters == 60 && r.2 > 3.0 {
            findings.push(format!(
                "Rung {} is biased: RMS z {} (gain off by {} CRB) in {} s: a too-small model is \
                 not merely imprecise.",
                r.0.rung,
                f(r.2, 2),
                f(r.3, 1),
                f(r.1, 3)
            ));
        }
    }
    let lm = summary_rows
        .iter()
        .find(|r| r.0.rung == "z5-11" && r.0.solver_name == "lm" && r.0.max_iters == 60);
    if let Some(lm) = lm {
        for name in ["lbfgs", "nlopt-lbfgs", "nlopt-bobyqa"] {
            if let Some(b) = summary_rows
                .iter()
                .filter(|r| r.0.solver_name == name)
                .max_by_key(|r| r.0.max_iters)
            {
                findings.push(format!(
                    "{name} (limit {}) against LM on z5-11: {} s vs {} s ({}x), RMS z {} vs {}.",
                    b.0.max_iters,
                    f(b.1, 3),
                    f(lm.1, 3),
                    f(b.1 / lm.1, 1),
                    f(b.2, 3),
                    f(lm.2, 3)
                ));
            }
        }
    }
    findings.push(format!(
        "The focus-gain Cramer-Rao bound (1 sigma) is {} D per cycle/px (median over seeds).",
        f(median(crb_gain), 5)
    ));
    findings
}
