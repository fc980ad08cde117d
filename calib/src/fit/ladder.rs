//! Model selection: fit a ladder of models of growing complexity and keep the cheapest that the
//! data support, by the Bayesian information criterion.
//!
//! Rungs: `geometric` ([`fit_geometric`]: level 1, ray optics, a uniform disk over the clipped
//! aperture; fitted derivative-free on the variable-projection cost, no uncertainty; it is the
//! cheapest model and the baseline the others must beat), then the level-2 pupil model with
//! `defocus` (no Zernike terms: only the focus map, C0, the plate rotation and the CP1 radius),
//! `z5-8` (plus astigmatism and coma), `z5-11` (plus trefoil and primary spherical), `z5-22`
//! (all terms up to radial order 6). For each rung `BIC = chi2 + k ln N` with `k` fitted
//! parameters and `N` unmasked pixels (`chi2` is `-2 ln L` up to a constant for the Gaussian
//! approximation of the noise used by the fit); the rung with the lowest BIC is chosen, and
//! `delta_bic` of the others is the evidence against them (above 10: very strong).
//!
//! # Held-out frames ([`holdout_ladder`])
//! BIC leans on the Gaussian noise model and on `k ln N`; a check that does neither is to
//! predict frames the fit did not see. The frames are dealt into `K` folds: per source, sorted
//! by (ramp, depth), frame `r` goes to fold `r mod K`, so every fold holds every ramp and a
//! spread of depths and every source keeps training frames (a source with a single frame is
//! never held out). For each rung and fold, the rung is refitted by Levenberg-Marquardt on the
//! other frames, warm-started from its fit to all frames (so a refit takes two or three
//! Jacobians, not a cold fit; the identifiability probe and the Fisher information are
//! skipped, the free parameters are the full fit's). The held-out frames are then predicted
//! with the refit's system parameters and source positions; only each held-out frame's
//! amplitude and background (which carry no model information) are solved for, by weighted
//! least squares. Evidence per rung: the summed held-out `chi2` and `chi2 / (N - 2 n_frames)`.
//! Two rungs are compared on the frames both predicted, with the standard error of the
//! difference from its per-frame spread (`sqrt(n) sd(d_f)`), so "within noise" has a number.
//! The rung with the lowest held-out `chi2` is the held-out choice; it is reported next to
//! BIC's, not used instead of it.

use super::lm::{LevenbergMarquardt, NormalEquations};
use super::{
    build_problem, fit_stack, global, start, system_scales, FitError, FitOptions, FitResult,
    PreparedStack, Progress, StackProblem, Start,
};
use argmin::core::{CostFunction, Error as ArgminError, Executor, Jacobian, State};
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::psf::geometric::GeometricPsf;
use svaf_model::{SamplingSpec, Spectrum, SystemParams};

/// One rung: a name and its Zernike terms.
#[derive(Debug, Clone)]
pub struct Rung {
    pub name: String,
    pub noll: Vec<usize>,
}

/// The default ladder.
pub fn default_ladder() -> Vec<Rung> {
    vec![
        Rung {
            name: "defocus".into(),
            noll: vec![],
        },
        Rung {
            name: "z5-8".into(),
            noll: (5..=8).collect(),
        },
        Rung {
            name: "z5-11".into(),
            noll: (5..=11).collect(),
        },
        Rung {
            name: "z5-22".into(),
            noll: (5..=22).collect(),
        },
    ]
}

/// A fitted rung with its evidence.
#[derive(Debug, Clone)]
pub struct RungFit {
    pub rung: Rung,
    pub n_params: usize,
    pub n_pixels: usize,
    pub chi2: f64,
    pub bic: f64,
    pub result: FitResult,
}

/// Fit every rung; returns the fits and the index of the chosen one (lowest BIC).
pub fn fit_ladder(
    stack: &PreparedStack,
    base: &FitOptions,
    rungs: &[Rung],
    progress: Progress,
) -> Result<(Vec<RungFit>, usize), FitError> {
    let mut fits = Vec::new();
    for rung in rungs {
        let opts = FitOptions {
            noll: rung.noll.clone(),
            ..base.clone()
        };
        let result = fit_stack(stack.clone(), &opts, progress.clone())?;
        let n_pixels: usize = stack
            .frames
            .iter()
            .filter(|f| !result.excluded.iter().any(|(e, _)| *e == f.file))
            .map(|f| f.weights.iter().filter(|w| **w > 0.0).count())
            .sum();
        let n_params = result.names.len();
        let dof = (n_pixels as f64 - n_params as f64).max(1.0);
        let chi2 = result.chi2_dof * dof;
        let bic = chi2 + n_params as f64 * (n_pixels as f64).ln();
        fits.push(RungFit {
            rung: rung.clone(),
            n_params,
            n_pixels,
            chi2,
            bic,
            result,
        });
    }
    let best = fits
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.bic.total_cmp(&b.1.bic))
        .map(|(i, _)| i)
        .ok_or_else(|| FitError::NotIdentifiable("empty model ladder".into()))?;
    Ok((fits, best))
}

/// The geometric rung: level 1 fitted to the same frames.
#[derive(Debug, Clone)]
pub struct GeometricFit {
    /// Fitted parameters (system, then source positions), physical units.
    pub names: Vec<String>,
    pub values: Vec<f64>,
    pub n_params: usize,
    pub n_pixels: usize,
    pub chi2: f64,
    pub chi2_dof: f64,
    pub bic: f64,
    pub evaluations: u64,
    pub seconds: f64,
    pub termination: String,
}

/// Fit the geometric (ray-optics) model: the focus map, C0, the plate rotation, the CP1
/// radius and the source positions by BOBYQA on the variable-projection cost, from the same
/// start as the pupil rungs. Its BIC is comparable with theirs (same pixels, same weights).
///
/// Errors: the start's, the model's; [`FitError::MissingFeature`] in a build without the
/// `nlopt` feature (BOBYQA is NLopt's).
pub fn fit_geometric(
    stack: &PreparedStack,
    base: &FitOptions,
    progress: Progress,
) -> Result<GeometricFit, FitError> {
    let t0 = std::time::Instant::now();
    let opts = FitOptions {
        noll: Vec::new(),
        ..base.clone()
    };
    let st = start(stack, &opts)?;
    let problem = build_problem(stack, &opts, &st, (0..N_SYSTEM_SCALARS).collect())?;
    let optics = stack.manifest.optics_config();
    // Rays: a 64 x 64 grid over the stop is enough for a disk of uniform irradiance at the
    // crop's pixel scale, and a quarter of the pupil rungs' cost per frame.
    let geo = GeometricPsf::new(
        optics,
        SamplingSpec::new(opts.pupil_n.min(64), stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &[],
    )?;
    let proj = global::Projected::with_model(&problem, &geo);
    let p0 = nalgebra::DVector::zeros(problem.n_params());
    let out = global::bobyqa_with(&proj, &p0, 50.0, opts.max_evals.min(1000), &|e, c| {
        progress(e, c)
    })?;
    let (_, cost) = proj.expand(&out.p.as_slice()[..proj.n()])?;
    let n_pixels: usize = problem
        .active
        .iter()
        .map(|&a| stack.frames[a].weights.iter().filter(|w| **w > 0.0).count())
        .sum();
    let n_params = problem.n_params();
    let chi2 = 2.0 * cost;
    let theta = problem.theta(&out.p);
    let names = problem.names();
    let nq = proj.n();
    Ok(GeometricFit {
        names: names[..nq].to_vec(),
        values: theta[..nq].to_vec(),
        n_params,
        n_pixels,
        chi2,
        chi2_dof: chi2 / (n_pixels as f64 - n_params as f64).max(1.0),
        bic: chi2 + n_params as f64 * (n_pixels as f64).ln(),
        evaluations: out.evaluations,
        seconds: t0.elapsed().as_secs_f64(),
        termination: out.termination,
    })
}

/// The fold of every frame of `stack` for `folds`-fold held-out validation (module docs), or
/// `None` for a frame that is never held out (its source has a single frame, or `folds < 2`).
pub fn holdout_folds(stack: &PreparedStack, folds: usize) -> Vec<Option<usize>> {
    let mut out = vec![None; stack.frames.len()];
    if folds < 2 {
        return out;
    }
    for s in 0..stack.n_sources {
        let mut idx: Vec<usize> = (0..stack.frames.len())
            .filter(|&i| stack.frames[i].source == s)
            .collect();
        if idx.len() < 2 {
            continue;
        }
        idx.sort_by(|&a, &b| {
            let (fa, fb) = (&stack.frames[a].frame, &stack.frames[b].frame);
            fa.ramp_cycles_per_px
                .total_cmp(&fb.ramp_cycles_per_px)
                .then(fa.object_d.total_cmp(&fb.object_d))
        });
        for (r, &i) in idx.iter().enumerate() {
            out[i] = Some(r % folds);
        }
    }
    out
}

/// Held-out evidence of one rung.
#[derive(Debug, Clone)]
pub struct HoldOut {
    /// Per frame of the stack: the held-out `chi2` and its weighted pixels, `None` for a frame
    /// not predicted (never held out, or excluded from the rung's fit).
    pub frame_chi2: Vec<Option<(f64, usize)>>,
    /// Summed held-out `chi2`.
    pub chi2: f64,
    pub n_pixels: usize,
    pub n_frames: usize,
    /// `chi2 / (n_pixels - 2 n_frames)` (each frame's amplitude and background are solved).
    pub chi2_dof: f64,
    /// Levenberg-Marquardt iterations over all refits.
    pub iterations: u64,
    pub seconds: f64,
}

/// Held-out validation of a fitted ladder.
#[derive(Debug, Clone)]
pub struct HoldOutSelection {
    pub folds: usize,
    /// One per rung, in ladder order.
    pub rungs: Vec<HoldOut>,
    /// Index of the rung with the lowest held-out `chi2` (on the frames every rung predicted).
    pub best: usize,
    /// Per rung: held-out `chi2` minus the best rung's and its standard error (paired over
    /// frames), on the frames both predicted.
    pub delta_vs_best: Vec<(f64, f64)>,
}

impl HoldOutSelection {
    /// Whether the held-out choice is `bic_best`, or `bic_best` is within `n_se` standard errors
    /// of it.
    pub fn supports(&self, bic_best: usize, n_se: f64) -> bool {
        let (d, se) = self.delta_vs_best[bic_best];
        bic_best == self.best || d <= n_se * se
    }
}

/// Held-out `chi2` difference `a - b` over the frames both predicted, and its standard error
/// `sqrt(n) sd(d_f)` from the per-frame differences.
pub fn holdout_difference(a: &HoldOut, b: &HoldOut) -> (f64, f64) {
    let d: Vec<f64> = a
        .frame_chi2
        .iter()
        .zip(&b.frame_chi2)
        .filter_map(|(x, y)| Some(x.as_ref()?.0 - y.as_ref()?.0))
        .collect();
    let n = d.len() as f64;
    if d.is_empty() {
        return (0.0, f64::INFINITY);
    }
    let sum: f64 = d.iter().sum();
    let mean = sum / n;
    let var = d.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0).max(1.0);
    (sum, (n * var).sqrt())
}

/// A stack problem borrowed for argmin (no Fisher information tracked).
struct Borrowed<'a>(&'a StackProblem);

impl CostFunction for Borrowed<'_> {
    type Param = nalgebra::DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &nalgebra::DVector<f64>) -> Result<f64, ArgminError> {
        Ok(self.0.cost_of(p)?)
    }
}

impl Jacobian for Borrowed<'_> {
    type Param = nalgebra::DVector<f64>;
    type Jacobian = NormalEquations;
    fn jacobian(&self, p: &nalgebra::DVector<f64>) -> Result<NormalEquations, ArgminError> {
        Ok(self.0.normal_equations(p, false)?)
    }
}

/// The problem on `frames` at the system parameters `sys` and source positions `sources`, with
/// the same free system parameters as `fit`; `amp_bg(frame)` gives each frame's start.
fn problem_at(
    stack: &PreparedStack,
    opts: &FitOptions,
    free: &[usize],
    sys: &SystemParams,
    defocus_scale0: f64,
    sources: &[[f64; 2]],
    frames: &[usize],
    amp_bg: &dyn Fn(usize) -> Option<(f64, f64)>,
) -> Result<StackProblem, FitError> {
    let st = Start {
        sys0: sys.clone(),
        defocus_scale0,
        active: frames.to_vec(),
        excluded: Vec::new(),
        sys_scale: system_scales(opts, sys),
        cost0: None,
    };
    let mut pr = build_problem(stack, opts, &st, free.to_vec())?;
    let nf = free.len();
    for (s, xy) in sources.iter().enumerate() {
        pr.theta0[nf + 2 * s] = xy[0];
        pr.theta0[nf + 2 * s + 1] = xy[1];
    }
    for (a, &i) in frames.iter().enumerate() {
        if let Some((amp, bg)) = amp_bg(i) {
            let k = nf + 2 * stack.n_sources + 2 * a;
            pr.theta0[k] = amp;
            pr.theta0[k + 1] = bg;
        }
    }
    Ok(pr)
}

/// Held-out validation of one fitted rung (module docs): `folds` refits on all frames but one
/// fold, warm-started from `full`, each predicting its fold.
pub fn holdout_rung(
    stack: &PreparedStack,
    opts: &FitOptions,
    full: &FitResult,
    folds: usize,
) -> Result<HoldOut, FitError> {
    let t0 = std::time::Instant::now();
    let sys_names = super::fit_parameter_names(&opts.noll);
    let free: Vec<usize> = full
        .names
        .iter()
        .filter_map(|n| sys_names.iter().position(|s| s == n))
        .collect();
    let active: Vec<usize> = (0..stack.frames.len())
        .filter(|&i| {
            !full
                .excluded
                .iter()
                .any(|(e, _)| *e == stack.frames[i].file)
        })
        .collect();
    let full_amp_bg = |i: usize| {
        active
            .iter()
            .position(|&a| a == i)
            .map(|a| (full.unpacked.amp[a], full.unpacked.bg[a]))
    };
    let fold_of = holdout_folds(stack, folds);
    let mut frame_chi2 = vec![None; stack.frames.len()];
    let mut iterations = 0;
    for k in 0..folds {
        let test: Vec<usize> = active
            .iter()
            .copied()
            .filter(|&i| fold_of[i] == Some(k))
            .collect();
        if test.is_empty() {
            continue;
        }
        let train: Vec<usize> = active
            .iter()
            .copied()
            .filter(|&i| fold_of[i] != Some(k))
            .collect();
        let pr = problem_at(
            stack,
            opts,
            &free,
            &full.unpacked.sys,
            full.unpacked.object_defocus_scale,
            &full.unpacked.sources,
            &train,
            &full_amp_bg,
        )?;
        let res = Executor::new(Borrowed(&pr), LevenbergMarquardt::default())
            .configure(|s| {
                s.param(nalgebra::DVector::zeros(pr.n_params()))
                    .max_iters(opts.max_iters)
            })
            .run()
            .map_err(|e| FitError::Solver(format!("held-out refit, fold {k}: {e}")))?;
        iterations += res.state.get_iter();
        let p = res.state.get_best_param().cloned().expect("best parameter");
        let u = pr.unpack(&p);
        let ho = problem_at(
            stack,
            opts,
            &free,
            &u.sys,
            u.object_defocus_scale,
            &u.sources,
            &test,
            &|_| None,
        )?;
        let proj = global::Projected::new(&ho);
        let fits = proj.frame_fits(&vec![0.0; proj.n()])?;
        for (&i, (_, _, cost)) in test.iter().zip(fits) {
            let npx = stack.frames[i].weights.iter().filter(|w| **w > 0.0).count();
            frame_chi2[i] = Some((2.0 * cost, npx));
        }
    }
    let (chi2, n_pixels, n_frames) = frame_chi2
        .iter()
        .flatten()
        .fold((0.0, 0, 0), |(c, n, f), (x, m)| (c + x, n + m, f + 1));
    Ok(HoldOut {
        frame_chi2,
        chi2,
        n_pixels,
        n_frames,
        chi2_dof: chi2 / (n_pixels as f64 - 2.0 * n_frames as f64).max(1.0),
        iterations,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Held-out validation of every rung of a fitted ladder (`fits` from [`fit_ladder`] with the
/// same `base` options), `folds` folds. `progress(rung)` after each rung.
pub fn holdout_ladder(
    stack: &PreparedStack,
    base: &FitOptions,
    fits: &[RungFit],
    folds: usize,
    progress: &dyn Fn(usize),
) -> Result<HoldOutSelection, FitError> {
    if folds < 2 {
        return Err(FitError::NotIdentifiable(format!(
            "held-out validation needs at least 2 folds, got {folds}"
        )));
    }
    let mut rungs = Vec::new();
    for (r, f) in fits.iter().enumerate() {
        let opts = FitOptions {
            noll: f.rung.noll.clone(),
            ..base.clone()
        };
        rungs.push(holdout_rung(stack, &opts, &f.result, folds)?);
        progress(r + 1);
    }
    // Lowest summed chi2 over the frames every rung predicted.
    let common: Vec<usize> = (0..stack.frames.len())
        .filter(|&i| rungs.iter().all(|h| h.frame_chi2[i].is_some()))
        .collect();
    let on_common = |h: &HoldOut| -> f64 {
        common
            .iter()
            .map(|&i| h.frame_chi2[i].expect("common").0)
            .sum()
    };
    let best = (0..rungs.len())
        .min_by(|&a, &b| on_common(&rungs[a]).total_cmp(&on_common(&rungs[b])))
        .ok_or_else(|| FitError::NotIdentifiable("empty model ladder".into()))?;
    let delta_vs_best = rungs
        .iter()
        .map(|h| holdout_difference(h, &rungs[best]))
        .collect();
    Ok(HoldOutSelection {
        folds,
        rungs,
        best,
        delta_vs_best,
    })
}
