//! NLopt on the variable-projection cost: a global start and a derivative-free fit.
//!
//! # Variable projection
//! Each frame's amplitude and background enter the model linearly (`counts = a psf + b`), so
//! for given system parameters and source positions the best `(a, b)` of every frame is a 2x2
//! weighted least-squares solve. The projected cost `C*(q) = min_{a,b} C(q, a, b)` depends only on
//! the nonlinear parameters `q` (the free system parameters and the source positions, in the
//! problem's scaled units), which takes the dimension of a 27-frame stack from 70 to 14 and lets
//! methods without derivatives work.
//!
//! # Global start ([`global_start`])
//! NLopt's MLSL with a low-discrepancy sequence (`G_MLSL_LDS`) and BOBYQA as its local
//! optimiser, over a box in C0, the focus offset and the focus gain around the start (the other
//! parameters held at their start values, aberrations at zero): for a nominal start far from the
//! truth, or a stack whose per-ramp sharpness peaks do not fall inside the depth range so that
//! the data-driven coarse start has nothing to go on. The best point is handed to the local
//! solver. Cost: a few hundred projected evaluations (one forward pass per frame each).
//!
//! # Derivative-free fit ([`bobyqa_whitened`])
//! BOBYQA (`LN_BOBYQA`, Powell's quadratic-model trust region) on all nonlinear parameters: an
//! independent check of the gradient-based solvers that needs no adjoint and no derivative in
//! its iterations. In the problem's fixed scales (10 % of C0, 0.1 px, ...) the projected cost is
//! badly conditioned: the standard errors differ by orders of magnitude between parameters and
//! C0, the plate rotation and the source's y position are strongly correlated. BOBYQA's
//! interpolation model then loses the valley, and its trust region shrinks to nothing short of
//! the optimum, several standard errors from LM's, with or without the cost tolerance. So the
//! fit runs BOBYQA in coordinates whitened by the Fisher information at the start (the
//! identifiability probe's, already assembled): one unit is one standard error along every
//! direction, and it stops when its trust region is 0.01 of one (no cost tolerance: NLopt tests
//! that one after every improving evaluation). The runs in fixed and whitened coordinates:
//! `docs/notes/calibration-solvers-and-starts.md`; `examples/bobyqa_check.rs` reproduces the
//! whitened ones. [`bobyqa`] (fixed scales, cost tolerance) remains for the geometric rung,
//! which has no Jacobian. The uncertainty comes from the Fisher information at the optimum like
//! for the other solvers.
//!
//! # Failure behaviour
//! A point the model refuses (sampling guard, radius out of range) costs `+inf`, so both
//! methods step back from it. NLopt's own stop reason is reported as the termination text.
//!
//! # Cargo feature
//! The searches run NLopt's C library, built only with the `nlopt` cargo feature; without it
//! [`global_start`], [`bobyqa`], [`bobyqa_with`] and [`bobyqa_whitened`] return
//! [`FitError::MissingFeature`]. [`Projected`] needs no NLopt.

use super::{FitError, StackProblem};
use nalgebra::DVector;
use rayon::prelude::*;
use svaf_model::{PsfModel, PupilPsf};

/// The problem seen through variable projection: `q` holds the scaled free system parameters
/// and source positions; amplitudes and backgrounds are solved for. The PSF comes from `model`:
/// the problem's own pupil model, or another level with the same parameters (the geometric
/// rung of the model ladder).
pub struct Projected<'a, M: PsfModel = PupilPsf> {
    pub problem: &'a StackProblem,
    pub model: &'a M,
}

impl<'a> Projected<'a, PupilPsf> {
    /// Projection of `problem` with its own pupil model.
    pub fn new(problem: &'a StackProblem) -> Self {
        Self {
            problem,
            model: &problem.model,
        }
    }
}

impl<'a, M: PsfModel> Projected<'a, M> {
    /// Projection of `problem` with the PSF of `model`.
    pub fn with_model(problem: &'a StackProblem, model: &'a M) -> Self {
        Self { problem, model }
    }

    /// Number of nonlinear parameters.
    pub fn n(&self) -> usize {
        self.problem.n_free() + 2 * self.problem.stack.n_sources
    }

    /// Per active frame at `q`: the weighted least-squares amplitude and background and the
    /// frame's cost (`chi^2 / 2`) there. `Err` when the model refuses `q`.
    pub fn frame_fits(&self, q: &[f64]) -> Result<Vec<(f64, f64, f64)>, svaf_model::ModelError> {
        let pr = self.problem;
        let nq = self.n();
        let mut p = DVector::zeros(pr.n_params());
        p.rows_mut(0, nq).copy_from_slice(q);
        let u = pr.unpack(&p);
        (0..pr.active.len())
            .into_par_iter()
            .map_init(Default::default, |ws, a| {
                let f = &pr.stack.frames[pr.active[a]];
                let psf = self.model.forward(
                    &u.model_sys,
                    &pr.model_frame_of(&u, f),
                    pr.centre(&u, f),
                    ws,
                )?;
                // Weighted normal equations of (a, b).
                let (mut s11, mut s12, mut s22, mut t1, mut t2) = (0.0, 0.0, 0.0, 0.0, 0.0);
                for ((m, d), w) in psf.iter().zip(&f.counts).zip(&f.weights) {
                    s11 += w * m * m;
                    s12 += w * m;
                    s22 += w;
                    t1 += w * m * d;
                    t2 += w * d;
                }
                let det = s11 * s22 - s12 * s12;
                let (amp, bg) = if det.abs() > 1e-300 {
                    ((t1 * s22 - t2 * s12) / det, (s11 * t2 - s12 * t1) / det)
                } else {
                    (f.flux0, f.background0)
                };
                let cost = psf
                    .iter()
                    .zip(&f.counts)
                    .zip(&f.weights)
                    .map(|((m, d), w)| 0.5 * w * (amp * m + bg - d).powi(2))
                    .sum::<f64>();
                Ok((amp, bg, cost))
            })
            .collect()
    }

    /// The full scaled parameter vector for `q`, with every frame's amplitude and background at
    /// its weighted least-squares value, and the cost there. `Err` when the model refuses `q`.
    pub fn expand(&self, q: &[f64]) -> Result<(DVector<f64>, f64), svaf_model::ModelError> {
        let pr = self.problem;
        let nq = self.n();
        let mut p = DVector::zeros(pr.n_params());
        p.rows_mut(0, nq).copy_from_slice(q);
        let mut total = 0.0;
        for (a, (amp, bg, c)) in self.frame_fits(q)?.into_iter().enumerate() {
            let k = pr.frame_index(a);
            p[k] = (amp - pr.theta0[k]) / pr.scale[k];
            p[k + 1] = (bg - pr.theta0[k + 1]) / pr.scale[k + 1];
            total += c;
        }
        Ok((p, total))
    }

    /// The projected cost, `+inf` where the model refuses `q`.
    pub fn cost(&self, q: &[f64]) -> f64 {
        self.expand(q).map(|(_, c)| c).unwrap_or(f64::INFINITY)
    }
}

/// Outcome of an NLopt run: the full scaled parameter vector, evaluations, termination text.
pub struct NloptOutcome {
    pub p: DVector<f64>,
    pub evaluations: u64,
    pub termination: String,
    /// NLopt ended on a tolerance, not its evaluation or time limit.
    pub converged: bool,
}

/// The NLopt algorithms of these searches.
#[derive(Debug, Clone, Copy)]
enum Method {
    /// `G_MLSL_LDS`: multi-level single linkage from low-discrepancy starts.
    MlslLds,
    /// `LN_BOBYQA`: Powell's derivative-free quadratic-model trust region.
    Bobyqa,
}

impl Method {
    #[cfg(feature = "nlopt")]
    fn algorithm(self) -> nlopt::Algorithm {
        match self {
            Self::MlslLds => nlopt::Algorithm::GMlslLds,
            Self::Bobyqa => nlopt::Algorithm::Bobyqa,
        }
    }

    /// What needs NLopt, for [`FitError::MissingFeature`].
    #[cfg(not(feature = "nlopt"))]
    fn name(self) -> &'static str {
        match self {
            Self::MlslLds => "NLopt's MLSL global search",
            Self::Bobyqa => "NLopt's BOBYQA",
        }
    }
}

/// Minimise the projected cost of `proj` at `map(x)` over `x` in the box `[lower, upper]` from
/// `q0` with `algorithm` (and `local` as MLSL's local optimiser); the best point as a full
/// scaled parameter vector.
#[cfg(feature = "nlopt")]
#[allow(clippy::too_many_arguments)]
fn run_nlopt<M: PsfModel>(
    proj: &Projected<M>,
    algorithm: Method,
    lower: &[f64],
    upper: &[f64],
    q0: Vec<f64>,
    max_evals: u32,
    local: Option<Method>,
    // Applied to a subset of q: `map(x) -> q`.
    map: &dyn Fn(&[f64]) -> Vec<f64>,
    stops: Stops,
    progress: &dyn Fn(u64, f64),
) -> Result<NloptOutcome, FitError> {
    let n = lower.len();
    let evals = std::cell::Cell::new(0u64);
    let best = std::cell::Cell::new(f64::INFINITY);
    let c_ref = proj.cost(&map(&q0)).max(1e-300);
    let obj = |x: &[f64], _g: Option<&mut [f64]>, _: &mut ()| -> f64 {
        evals.set(evals.get() + 1);
        let c = proj.cost(&map(x));
        if c < best.get() {
            best.set(c);
        }
        progress(evals.get(), best.get());
        c / c_ref
    };
    let mut opt = nlopt::Nlopt::new(algorithm.algorithm(), n, obj, nlopt::Target::Minimize, ());
    let _ = opt.set_lower_bounds(lower);
    let _ = opt.set_upper_bounds(upper);
    let _ = opt.set_maxeval(max_evals);
    // The cost is handed to NLopt divided by its starting value.
    if let Some(f) = stops.ftol_abs {
        let _ = opt.set_ftol_abs(f / c_ref);
    }
    let _ = opt.set_xtol_rel(1e-10);
    if let Some(x) = stops.xtol_abs {
        let _ = opt.set_xtol_abs1(x);
    }
    if local.is_none() {
        let _ = opt.set_initial_step1(stops.initial_step);
    }
    if let Some(alg) = local {
        let mut l = opt.get_local_optimizer(alg.algorithm());
        let _ = l.set_ftol_rel(1e-6);
        let _ = l.set_xtol_rel(1e-4);
        let _ = opt.set_local_optimizer(l);
    }
    let mut x = q0;
    let run = opt.optimize(&mut x);
    let converged = nlopt_converged(&run);
    let termination = match run {
        Ok((state, _)) => format!("NLopt: {state:?}"),
        Err((state, _)) => format!("NLopt stopped: {state:?}"),
    };
    drop(opt);
    let q = map(&x);
    let p = proj
        .expand(&q)
        .map(|(p, _)| p)
        .unwrap_or_else(|_| DVector::zeros(proj.problem.n_params()));
    Ok(NloptOutcome {
        p,
        evaluations: evals.get(),
        termination,
        converged,
    })
}

/// [`run_nlopt`] in a build without NLopt: [`FitError::MissingFeature`].
#[cfg(not(feature = "nlopt"))]
#[allow(clippy::too_many_arguments)]
fn run_nlopt<M: PsfModel>(
    _proj: &Projected<M>,
    algorithm: Method,
    _lower: &[f64],
    _upper: &[f64],
    _q0: Vec<f64>,
    _max_evals: u32,
    _local: Option<Method>,
    _map: &dyn Fn(&[f64]) -> Vec<f64>,
    _stops: Stops,
    _progress: &dyn Fn(u64, f64),
) -> Result<NloptOutcome, FitError> {
    Err(FitError::missing_nlopt(algorithm.name()))
}

/// Whether an NLopt run ended on one of its tolerances rather than an evaluation or time limit.
#[cfg(feature = "nlopt")]
pub(crate) fn nlopt_converged(
    r: &Result<(nlopt::SuccessState, f64), (nlopt::FailState, f64)>,
) -> bool {
    matches!(
        r,
        Ok((
            nlopt::SuccessState::Success
                | nlopt::SuccessState::StopValReached
                | nlopt::SuccessState::FtolReached
                | nlopt::SuccessState::XtolReached,
            _
        ))
    )
}

/// Stopping rules and first step of an NLopt run (in the optimiser's coordinates).
#[derive(Debug, Clone, Copy)]
#[cfg_attr(not(feature = "nlopt"), allow(dead_code))]
struct Stops {
    /// First step (BOBYQA's initial trust-region radius `rhobeg`).
    initial_step: f64,
    /// Stop when an improving evaluation lowers the cost (`chi^2 / 2`) by less than this.
    /// NLopt's BOBYQA tests this after every improving evaluation, so along a poorly scaled
    /// valley, where single steps gain little, it stops early.
    ftol_abs: Option<f64>,
    /// Stop when the trust region has shrunk to this (BOBYQA's `rhoend`).
    xtol_abs: Option<f64>,
}

/// The stops of the unwhitened searches: a cost change below 1e-4 (chi^2 / 2), first step 0.1
/// scaled units.
const COST_STOPS: Stops = Stops {
    initial_step: 0.1,
    ftol_abs: Some(1e-4),
    xtol_abs: None,
};

/// Half-widths of the global search box, in physical units around the start.
#[derive(Debug, Clone, Copy)]
pub struct GlobalBox {
    /// Relative half-width in C0 (0.5 = +-50 %).
    pub c0_rel: f64,
    /// Half-width in the focus offset, dioptres.
    pub offset_d: f64,
    /// Relative half-width in the focus gain.
    pub gain_rel: f64,
}

impl Default for GlobalBox {
    fn default() -> Self {
        Self {
            c0_rel: 0.5,
            offset_d: 2.0,
            gain_rel: 0.4,
        }
    }
}

/// MLSL (low-discrepancy starts, BOBYQA local searches) over C0, the focus offset and the focus
/// gain within `bx` around the problem's start, the remaining parameters at their start values.
/// Returns the full scaled parameter vector of the best point found.
///
/// Errors: [`FitError::MissingFeature`] in a build without the `nlopt` feature.
pub fn global_start(
    problem: &StackProblem,
    bx: GlobalBox,
    max_evals: u32,
    progress: &dyn Fn(u64, f64),
) -> Result<NloptOutcome, FitError> {
    let proj = Projected::new(problem);
    let names = problem.names();
    let nq = proj.n();
    let q_start = vec![0.0; nq];
    let find = |n: &str| names.iter().position(|x| x == n);
    let dims: Vec<(usize, f64)> = [
        (
            "c0_m2",
            bx.c0_rel * problem.theta0[find("c0_m2").unwrap_or(0)].abs(),
        ),
        ("focus_offset_d", bx.offset_d),
        (
            "focus_gain_d_per_cpx",
            bx.gain_rel * problem.theta0[find("focus_gain_d_per_cpx").unwrap_or(0)].abs(),
        ),
    ]
    .iter()
    .filter_map(|(n, half)| find(n).map(|k| (k, half / problem.scale[k])))
    .collect();
    let lower: Vec<f64> = dims.iter().map(|d| -d.1).collect();
    let upper: Vec<f64> = dims.iter().map(|d| d.1).collect();
    let map = |x: &[f64]| {
        let mut q = q_start.clone();
        for (v, d) in x.iter().zip(&dims) {
            q[d.0] = *v;
        }
        q
    };
    run_nlopt(
        &proj,
        Method::MlslLds,
        &lower,
        &upper,
        vec![0.0; dims.len()],
        max_evals,
        Some(Method::Bobyqa),
        &map,
        COST_STOPS,
        progress,
    )
}

/// BOBYQA on every nonlinear parameter from the scaled start `p0` (a box of +-`half_width`
/// scaled units around it), amplitudes and backgrounds by projection.
///
/// Errors: [`FitError::MissingFeature`] in a build without the `nlopt` feature.
pub fn bobyqa(
    problem: &StackProblem,
    p0: &DVector<f64>,
    half_width: f64,
    max_evals: u32,
    progress: &dyn Fn(u64, f64),
) -> Result<NloptOutcome, FitError> {
    bobyqa_with(
        &Projected::new(problem),
        p0,
        half_width,
        max_evals,
        progress,
    )
}

/// [`bobyqa`] with the PSF of another model level.
pub fn bobyqa_with<M: PsfModel>(
    proj: &Projected<M>,
    p0: &DVector<f64>,
    half_width: f64,
    max_evals: u32,
    progress: &dyn Fn(u64, f64),
) -> Result<NloptOutcome, FitError> {
    let nq = proj.n();
    let q0: Vec<f64> = p0.iter().take(nq).copied().collect();
    // The CP1 radius only matters while the CP1 disk clips the stop: keep it within +-10 % of
    // its start, beyond which the cost is flat and the search loses its way (measured: BOBYQA
    // ended at +40 % with a singular Fisher information).
    let names = proj.problem.names();
    let half: Vec<f64> = (0..nq)
        .map(|k| {
            if names[k] == "cp1_radius_m" {
                half_width.min(1.0)
            } else {
                half_width
            }
        })
        .collect();
    let lower: Vec<f64> = q0.iter().zip(&half).map(|(q, h)| q - h).collect();
    let upper: Vec<f64> = q0.iter().zip(&half).map(|(q, h)| q + h).collect();
    let map = |x: &[f64]| x.to_vec();
    run_nlopt(
        proj,
        Method::Bobyqa,
        &lower,
        &upper,
        q0,
        max_evals,
        None,
        &map,
        COST_STOPS,
        progress,
    )
}

/// BOBYQA on every nonlinear parameter from the scaled start `p0`, in coordinates whitened by
/// the Fisher information `fisher` at `p0` (scaled parameters, all of them, amplitudes and
/// backgrounds included): `q = q0 + L z` with `L L^T` the `q` block of `fisher^{-1}` (the
/// covariance of `q` with the amplitudes and backgrounds profiled out, which is what the
/// projected cost sees). Near the optimum the projected cost is then `|z - z*|^2 / 2 + const`:
/// one unit of `z` is one standard error along every direction. BOBYQA starts with a trust
/// region of `initial_sigma` and stops when it has shrunk to `final_sigma` standard errors; no
/// cost tolerance (NLopt tests it after every improving evaluation). The box is +-`1e4`
/// standard errors. `None` when `fisher` is not positive definite.
///
/// Errors: [`FitError::MissingFeature`] in a build without the `nlopt` feature.
pub fn bobyqa_whitened(
    problem: &StackProblem,
    p0: &DVector<f64>,
    fisher: &nalgebra::DMatrix<f64>,
    initial_sigma: f64,
    final_sigma: f64,
    max_evals: u32,
    progress: &dyn Fn(u64, f64),
) -> Result<Option<NloptOutcome>, FitError> {
    let proj = Projected::new(problem);
    let nq = proj.n();
    let Some(chol) = fisher.clone().cholesky() else {
        return Ok(None);
    };
    let cov = chol.inverse();
    let Some(chol_q) = cov.view((0, 0), (nq, nq)).clone_owned().cholesky() else {
        return Ok(None);
    };
    let l = chol_q.l();
    let q0: Vec<f64> = p0.iter().take(nq).copied().collect();
    let map = |z: &[f64]| -> Vec<f64> {
        let z = DVector::from_column_slice(z);
        let d = &l * z;
        q0.iter().zip(d.iter()).map(|(a, b)| a + b).collect()
    };
    let half = 1e4;
    run_nlopt(
        &proj,
        Method::Bobyqa,
        &vec![-half; nq],
        &vec![half; nq],
        vec![0.0; nq],
        max_evals,
        None,
        &map,
        Stops {
            initial_step: initial_sigma,
            ftol_abs: None,
            xtol_abs: Some(final_sigma),
        },
        progress,
    )
    .map(Some)
}
