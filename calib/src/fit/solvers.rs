//! The local solvers of the stack fit ([`super::SolverKind`]), each run from the scaled start
//! `p = 0` of a [`StackProblem`] to a [`SolverRun`].

use super::fisher::FisherTracked;
use super::global;
use super::lm::{LevenbergMarquardt, NormalEquations};
use super::{FitError, FitOptions, Progress, StackProblem};
use argmin::core::{CostFunction, Error as ArgminError, Executor, State};
use nalgebra::{DMatrix, DVector};

/// What a solver hands back to the fit.
pub(super) struct SolverRun {
    /// The optimum, scaled parameters.
    pub p: DVector<f64>,
    /// Iterations (or evaluations, for the NLopt solvers).
    pub iterations: u64,
    pub termination: String,
    /// The solver met its own convergence criterion (not a limit).
    pub converged: bool,
    /// Levenberg-Marquardt's chord steps ([`FisherTracked`]).
    pub chord_steps: usize,
    /// Levenberg-Marquardt's coarse assemblies, the start's included.
    pub coarse_assemblies: usize,
    /// The cost at the optimum, when the solver evaluated it there.
    pub final_cost: Option<f64>,
    /// The Fisher information (scaled) at the last linearisation point and that point, when
    /// the solver assembled it.
    pub fisher: Option<(DVector<f64>, DMatrix<f64>)>,
}

impl SolverRun {
    /// A run that leaves the cost and the Fisher information at the optimum to the fit.
    fn plain((p, iterations, termination, converged): (DVector<f64>, u64, String, bool)) -> Self {
        Self {
            p,
            iterations,
            termination,
            converged,
            chord_steps: 0,
            coarse_assemblies: 0,
            final_cost: None,
            fisher: None,
        }
    }
}

/// Progress callback as an argmin observer.
#[derive(Clone)]
pub(super) struct ProgressObserver {
    pub f: Progress,
}

impl<I: State> argmin::core::observers::Observe<I> for ProgressObserver
where
    I::Float: Into<f64>,
{
    fn observe_iter(&mut self, state: &I, _kv: &argmin::core::KV) -> Result<(), ArgminError> {
        (self.f)(state.get_iter(), state.get_cost().into());
        Ok(())
    }
}

/// Best parameter, iteration count, termination text and whether the solver met its own
/// convergence criterion (not a limit) of a finished argmin run.
fn outcome<I: State<Param = DVector<f64>>>(state: &I) -> (DVector<f64>, u64, String, bool) {
    let reason = state.get_termination_reason();
    let term = reason.map(|r| r.text().to_string()).unwrap_or_default();
    let converged = matches!(
        reason,
        Some(
            argmin::core::TerminationReason::SolverConverged
                | argmin::core::TerminationReason::TargetCostReached
                | argmin::core::TerminationReason::SolverExit(_)
        )
    );
    (
        state.get_best_param().cloned().expect("best parameter"),
        state.get_iter(),
        term,
        converged,
    )
}

/// NLopt's BOBYQA on the variable-projection cost, whitened by `fisher` (the start's, scaled,
/// over the problem's parameters); in fixed scales when that is not positive definite.
pub(super) fn bobyqa(
    problem: &StackProblem,
    p0: &DVector<f64>,
    fisher: &DMatrix<f64>,
    opts: &FitOptions,
    observer: &ProgressObserver,
) -> Result<SolverRun, FitError> {
    let progress = |e, c| (observer.f)(e, c);
    let o =
        match global::bobyqa_whitened(problem, p0, fisher, 1.0, 0.01, opts.max_evals, &progress)? {
            Some(o) => o,
            None => global::bobyqa(problem, p0, 10.0, opts.max_evals, &progress)?,
        };
    Ok(SolverRun::plain((
        o.p,
        o.evaluations,
        o.termination,
        o.converged,
    )))
}

/// Levenberg-Marquardt from `p0` with the start's normal equations `ne_start`, through
/// [`FisherTracked`]: with chord steps and the `coarse` matrices first (`shortcuts`); if they
/// end where the Fisher information is singular (seen on a 3x3-frame stack: cp1_radius_m
/// driven to where it has no effect), plain LM again from the start, on the fit's model only.
pub(super) fn levenberg_marquardt(
    problem: &StackProblem,
    coarse: Option<&StackProblem>,
    p0: &DVector<f64>,
    mut ne_start: NormalEquations,
    shortcuts: bool,
    opts: &FitOptions,
    observer: &ProgressObserver,
) -> Result<SolverRun, FitError> {
    let mut chord_steps = 0usize;
    let mut coarse_assemblies = usize::from(coarse.is_some());
    let mut final_cost = None;
    let mut last_fisher = None;
    let lm = LevenbergMarquardt::default();
    let mut out = None;
    for chords in [true, false] {
        if chords && !shortcuts {
            continue;
        }
        let tol = if chords { lm.abs_tol } else { 0.0 };
        if !chords && coarse.is_some() {
            ne_start = problem.normal_equations(p0, false)?;
        }
        let tracked = FisherTracked::new(problem, coarse, (p0.clone(), ne_start.clone()), tol);
        let res = Executor::new(tracked, lm.clone().with_initial(ne_start.clone()))
            .configure(|s| s.param(p0.clone()).max_iters(opts.max_iters))
            .add_observer(
                observer.clone(),
                argmin::core::observers::ObserverMode::Always,
            )
            .run()
            .map_err(|e| FitError::Solver(e.to_string()))?;
        let tracked = res
            .problem
            .problem
            .as_ref()
            .expect("the problem is returned");
        let (p, it, term, conv) = outcome(&res.state);
        // The fine model's Fisher information at its last linearisation point, or at
        // the optimum when LM ended before assembling it.
        let fisher = match tracked.last.lock().expect("fisher lock").take() {
            Some(f) => f,
            None => (p.clone(), problem.normal_equations(&p, true)?.jtj),
        };
        let singular = fisher.1.clone().try_inverse().is_none();
        chord_steps = tracked
            .chord_steps
            .load(std::sync::atomic::Ordering::Relaxed);
        coarse_assemblies += tracked
            .coarse_assemblies
            .load(std::sync::atomic::Ordering::Relaxed);
        final_cost = tracked.cached_cost(&p);
        last_fisher = Some(fisher);
        out = Some((p, it, term, conv));
        if !(chords && singular && (chord_steps > 0 || coarse.is_some())) {
            break;
        }
    }
    let (p, iterations, termination, converged) = out.expect("LM ran");
    Ok(SolverRun {
        p,
        iterations,
        termination,
        converged,
        chord_steps,
        coarse_assemblies,
        final_cost,
        fisher: last_fisher,
    })
}

/// The stack cost scaled by a constant, with refused trial points mapped to +inf (for L-BFGS).
struct Normalised {
    inner: StackProblem,
    scale: f64,
}

impl CostFunction for Normalised {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        Ok(self
            .inner
            .cost_of(p)
            .map(|c| c * self.scale)
            .unwrap_or(f64::INFINITY))
    }
}

impl argmin::core::Gradient for Normalised {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    fn gradient(&self, p: &DVector<f64>) -> Result<DVector<f64>, ArgminError> {
        Ok(self.inner.adjoint_gradient(p)? * self.scale)
    }
}

/// argmin's L-BFGS (More-Thuente line search) on the adjoint gradient.
///
/// The cost is normalised by its starting value so that the first step (along the raw
/// gradient) is of order one, and a trial point the model refuses (a sampling guard, a negative
/// radius) costs +inf so that the line search backs off.
pub(super) fn lbfgs(
    problem: StackProblem,
    p0: DVector<f64>,
    opts: &FitOptions,
    observer: &ProgressObserver,
) -> Result<SolverRun, FitError> {
    let c0 = problem.cost_of(&p0)?.max(1e-300);
    let wrapped = Normalised {
        inner: problem,
        scale: 1.0 / c0,
    };
    let ls = argmin::solver::linesearch::MoreThuenteLineSearch::new();
    let solver = argmin::solver::quasinewton::LBFGS::new(ls, 10)
        .with_tolerance_cost(1e-14)
        .map_err(|e| FitError::Solver(e.to_string()))?;
    let res = Executor::new(wrapped, solver)
        .configure(|s| s.param(p0).max_iters(opts.max_iters * 10))
        .add_observer(
            observer.clone(),
            argmin::core::observers::ObserverMode::Always,
        )
        .run()
        .map_err(|e| FitError::Solver(e.to_string()))?;
    Ok(SolverRun::plain(outcome(&res.state)))
}

/// NLopt's L-BFGS (`NLOPT_LD_LBFGS`) on the adjoint gradient, the cost normalised by its
/// starting value; a point the model refuses costs +inf.
#[cfg(feature = "nlopt")]
pub(super) fn nlopt_lbfgs(
    problem: &StackProblem,
    p0: &DVector<f64>,
    opts: &FitOptions,
    observer: &ProgressObserver,
) -> Result<SolverRun, FitError> {
    let c0 = problem.cost_of(p0)?.max(1e-300);
    let n = problem.n_params();
    let evals = std::cell::Cell::new(0u64);
    let obj = |x: &[f64], grad: Option<&mut [f64]>, prob: &mut &StackProblem| -> f64 {
        let p = DVector::from_column_slice(x);
        evals.set(evals.get() + 1);
        let Ok(c) = prob.cost_of(&p) else {
            return f64::INFINITY;
        };
        if let Some(g) = grad {
            match prob.adjoint_gradient(&p) {
                Ok(gv) => {
                    for (gi, v) in g.iter_mut().zip(gv.iter()) {
                        *gi = v / c0;
                    }
                }
                Err(_) => return f64::INFINITY,
            }
        }
        (observer.f)(evals.get(), c);
        c / c0
    };
    let mut opt = nlopt::Nlopt::new(
        nlopt::Algorithm::Lbfgs,
        n,
        obj,
        nlopt::Target::Minimize,
        problem,
    );
    let _ = opt.set_maxeval((opts.max_iters * 20) as u32);
    let _ = opt.set_ftol_rel(1e-13);
    let mut x: Vec<f64> = p0.iter().copied().collect();
    let run = opt.optimize(&mut x);
    let converged = global::nlopt_converged(&run);
    let term = match run {
        Ok((state, _)) => format!("NLopt: {state:?}"),
        Err((state, _)) => format!("NLopt stopped: {state:?}"),
    };
    drop(opt);
    Ok(SolverRun::plain((
        DVector::from_vec(x),
        evals.get(),
        term,
        converged,
    )))
}

/// [`nlopt_lbfgs`] in a build without NLopt: [`FitError::MissingFeature`].
#[cfg(not(feature = "nlopt"))]
pub(super) fn nlopt_lbfgs(
    _problem: &StackProblem,
    _p0: &DVector<f64>,
    _opts: &FitOptions,
    _observer: &ProgressObserver,
) -> Result<SolverRun, FitError> {
    Err(FitError::missing_nlopt("the solver `nlopt-lbfgs`"))
}
