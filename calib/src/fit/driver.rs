//! The stack fit from start to result (module docs, steps 2 to 5): the start (and the global
//! start), the identifiability probe, the solver, and the uncertainty at the optimum.

use super::calib_json::{stack_calibration, StackRecord};
use super::fisher::unidentifiable;
use super::lm::NormalEquations;
use super::packing::{fit_parameter_names, OBJECT_DEFOCUS_SCALE};
use super::solvers::{self, ProgressObserver, SolverRun};
use super::{
    build_problem, distinct_depths, global, quality, start, start_at, FitError, FitOptions,
    PreparedStack, Progress, SolverKind, StackProblem, Start, StartKind, Unpacked,
};
use crate::calibration::Calibration;
use nalgebra::{DMatrix, DVector};
use svaf_model::params::N_SYSTEM_SCALARS;

/// Result of a fit.
#[derive(Debug, Clone)]
pub struct FitResult {
    pub calibration: Calibration,
    pub names: Vec<String>,
    pub values: Vec<f64>,
    pub sigma: Vec<f64>,
    pub correlation: DMatrix<f64>,
    pub chi2_dof: f64,
    pub iterations: u64,
    pub termination: String,
    /// The solver met its convergence criterion (not its iteration or evaluation limit).
    pub converged: bool,
    /// The verdict on the fit, also written into `calibration.fit`.
    pub quality: quality::QualityReport,
    pub seconds: f64,
    pub excluded: Vec<(String, String)>,
    pub not_identifiable: Vec<String>,
    pub problem_names_sys: Vec<String>,
    pub unpacked: Unpacked,
}

/// Fit a prepared stack (module docs). `progress(iteration, cost)` is called after every
/// iteration.
///
/// Errors: too few frames the sampling can model, a Fisher information that is singular at the
/// optimum ([`FitError::NotIdentifiable`]), a solver failure, an NLopt solver or the global
/// start in a build without the `nlopt` feature ([`FitError::MissingFeature`]).
pub fn fit_stack(
    stack: PreparedStack,
    opts: &FitOptions,
    progress: Progress,
) -> Result<FitResult, FitError> {
    fit_stack_with(stack, opts, progress, true)
}

/// The slow twin of [`fit_stack`] for tests and timing: Levenberg-Marquardt without chord steps
/// and without coarse matrices (`FisherTracked`), a full Jacobian of the fit's model at every
/// accepted point. Other solvers run as in [`fit_stack`].
///
/// Errors: as [`fit_stack`].
pub fn fit_stack_reference(
    stack: PreparedStack,
    opts: &FitOptions,
    progress: Progress,
) -> Result<FitResult, FitError> {
    fit_stack_with(stack, opts, progress, false)
}

/// [`fit_stack`] (`shortcuts`) or [`fit_stack_reference`].
fn fit_stack_with(
    stack: PreparedStack,
    opts: &FitOptions,
    progress: Progress,
    shortcuts: bool,
) -> Result<FitResult, FitError> {
    let t0 = std::time::Instant::now();
    opts.check_features()?;
    let optics = stack.manifest.optics_config();
    let (st, global_evals) = start_with_global(&stack, opts, &progress)?;
    let excluded = st.excluded.clone();
    let build = |free: Vec<usize>| build_problem(&stack, opts, &st, free);
    // Levenberg-Marquardt at a sampling finer than the Nyquist rate takes its matrices before the
    // settling step from the Nyquist-rate model (`FisherTracked`), the identifiability probe's too.
    let coarse_opts = (shortcuts
        && opts.solver == SolverKind::LevenbergMarquardt
        && opts.fft_factor > 2)
        .then(|| FitOptions {
            fft_factor: 2,
            ..opts.clone()
        });
    let Probe {
        ne0,
        n_params: probe_n_params,
        n_sys_all,
        free,
        mut not_identifiable,
        sys_names,
        scale_free,
    } = probe(&stack, coarse_opts.as_ref().unwrap_or(opts), &st)?;
    if !scale_free {
        not_identifiable.push(OBJECT_DEFOCUS_SCALE.to_string());
    }
    let problem = build(free.clone())?;
    let p0 = DVector::zeros(problem.n_params());
    let observer = ProgressObserver { f: progress };
    // The probe's parameters that the problem fits: the free system parameters and every
    // nuisance.
    let keep: Vec<usize> = free
        .iter()
        .copied()
        .chain(n_sys_all..probe_n_params)
        .collect();
    let run = match opts.solver {
        SolverKind::NloptBobyqa => {
            // Whitened by the identifiability probe's normal equations at the start (same point,
            // same scaling): BOBYQA's iterations stay derivative-free, its coordinates are the
            // start's standard errors ([`global::bobyqa_whitened`]).
            let fisher = ne0.jtj.select_rows(&keep).select_columns(&keep);
            solvers::bobyqa(&problem, &p0, &fisher, opts, &observer)?
        }
        SolverKind::LevenbergMarquardt => {
            // The identifiability probe's normal equations restricted to the free parameters are
            // the solver's first ones (same point, same scaling).
            let mut ne_start = NormalEquations {
                jtj: ne0.jtj.select_rows(&keep).select_columns(&keep),
                jtr: ne0.jtr.select_rows(&keep),
                cost: ne0.cost,
            };
            // A coarse probe gives the matrix and the first gradient (far from the optimum the
            // models' gradients agree closely); LM's costs are the fit's model's, the start's
            // from the sampling guard's forward passes.
            let coarse = match &coarse_opts {
                Some(co) => {
                    ne_start.cost = match st.cost0 {
                        Some(c) => c,
                        None => problem.cost_of(&p0)?,
                    };
                    Some(build_problem(&stack, co, &st, free.clone())?)
                }
                None => None,
            };
            solvers::levenberg_marquardt(
                &problem,
                coarse.as_ref(),
                &p0,
                ne_start,
                shortcuts,
                opts,
                &observer,
            )?
        }
        SolverKind::Lbfgs => solvers::lbfgs(problem, p0, opts, &observer)?,
        SolverKind::NloptLbfgs => solvers::nlopt_lbfgs(&problem, &p0, opts, &observer)?,
    };
    // The solvers may keep the problem (argmin's line search takes it); rebuild the same one.
    let problem = build(free.clone())?;
    let unc = uncertainty(&problem, &run)?;
    let u = problem.unpack(&run.p);
    let names = problem.names();
    let calibration = stack_calibration(&StackRecord {
        problem: &problem,
        opts,
        optics,
        run: &run,
        theta: &unc.theta,
        sigma: &unc.sigma,
        correlation: &unc.correlation,
        chi2_dof: unc.chi2_dof,
        dof: unc.dof,
        global_evals,
        seconds: t0.elapsed().as_secs_f64(),
        excluded: &excluded,
        not_identifiable: &not_identifiable,
        unpacked: &u,
        names: &names,
    });
    let quality = quality::assess(
        &quality::FitSummary {
            names: &names,
            values: &unc.theta,
            not_identifiable: not_identifiable.clone(),
            chi2_dof: unc.chi2_dof,
            converged: run.converged,
            termination: run.termination.clone(),
            iterations: run.iterations,
            max_iters: opts.max_iters,
        },
        &optics,
        &opts.quality_limits,
    );
    let mut calibration = calibration;
    quality.write_into(&mut calibration.fit);
    Ok(FitResult {
        calibration,
        quality,
        names,
        values: unc.theta,
        sigma: unc.sigma,
        correlation: unc.correlation,
        chi2_dof: unc.chi2_dof,
        iterations: run.iterations,
        termination: run.termination,
        converged: run.converged,
        seconds: t0.elapsed().as_secs_f64(),
        excluded,
        not_identifiable,
        problem_names_sys: sys_names,
        unpacked: u,
    })
}

/// The start (module docs, step 2) and, with [`StartKind::Global`], the global search's
/// evaluations (0 without it): the start is then the global search's best point.
fn start_with_global(
    stack: &PreparedStack,
    opts: &FitOptions,
    progress: &Progress,
) -> Result<(Start, u64), FitError> {
    let mut st = start(stack, opts)?;
    let mut global_evals = 0;
    if opts.start == StartKind::Global {
        let all: Vec<usize> = (0..N_SYSTEM_SCALARS + opts.noll.len()).collect();
        let problem = build_problem(stack, opts, &st, all)?;
        let g = global::global_start(
            &problem,
            global::GlobalBox::default(),
            opts.max_evals,
            &|e, c| (progress)(e, c),
        )?;
        global_evals = g.evaluations;
        // Restart there, so that frames the nominal start could not model come back.
        st = start_at(stack, opts, problem.unpack(&g.p).sys)?;
    }
    Ok((st, global_evals))
}

/// The identifiability probe at the start (module docs, step 4).
struct Probe {
    /// The normal equations at the start over every system parameter that can be fitted.
    ne0: NormalEquations,
    /// The probe's parameter count.
    n_params: usize,
    /// The system parameters probed: the model's, then the object-space defocus scale when it
    /// can be fitted (`scale_free`).
    n_sys_all: usize,
    scale_free: bool,
    /// The system parameters to fit: those off the null directions.
    free: Vec<usize>,
    /// The names of those held fixed (the defocus scale not included).
    not_identifiable: Vec<String>,
    /// The names of the flat system vector.
    sys_names: Vec<String>,
}

/// The normal equations at the start `st` over every system parameter, with the probe model
/// `opts` (the fit's, or its Nyquist-rate twin), and the parameters along their null directions.
fn probe(stack: &PreparedStack, opts: &FitOptions, st: &Start) -> Result<Probe, FitError> {
    // The model's system parameters, then the object-space defocus scale when three or more
    // object depths can tell it from the focus map (docs/physics.md, identifiability).
    let n_model_sys = N_SYSTEM_SCALARS + opts.noll.len();
    let scale_free = opts.fit_object_defocus_scale && distinct_depths(stack, &st.active) >= 3;
    let n_sys_all = n_model_sys + usize::from(scale_free);
    let all: Vec<usize> = (0..n_sys_all).collect();
    let probe = build_problem(stack, opts, st, all.clone())?;
    let p0 = DVector::zeros(probe.n_params());
    let ne0 = probe.normal_equations(&p0, false)?;
    let dropped = unidentifiable(&ne0, n_sys_all);
    let sys_names = fit_parameter_names(&opts.noll);
    let not_identifiable: Vec<String> = dropped.iter().map(|&i| sys_names[i].clone()).collect();
    let free: Vec<usize> = all.into_iter().filter(|i| !dropped.contains(i)).collect();
    Ok(Probe {
        ne0,
        n_params: probe.n_params(),
        n_sys_all,
        scale_free,
        free,
        not_identifiable,
        sys_names,
    })
}

/// The estimates and their uncertainty at a solver's optimum.
struct Uncertainty {
    /// Degrees of freedom: unmasked pixels less fitted parameters (at least 1).
    dof: f64,
    chi2_dof: f64,
    /// The fitted parameters, physical units.
    theta: Vec<f64>,
    /// Their standard errors, physical units.
    sigma: Vec<f64>,
    correlation: DMatrix<f64>,
}

/// Uncertainty from the Fisher information at the optimum (module docs, step 5):
/// `Cov = F^{-1} max(1, chi2/dof)`. Levenberg-Marquardt's last linearisation point is within
/// its settling step (about 0.3 sigma, see `lm`) of the optimum, and its Fisher information was
/// assembled there; other solvers assemble it anew.
///
/// Errors: a singular Fisher information ([`FitError::NotIdentifiable`], naming the degenerate
/// parameters), the model's.
fn uncertainty(problem: &StackProblem, run: &SolverRun) -> Result<Uncertainty, FitError> {
    let p = &run.p;
    let fisher = match &run.fisher {
        Some((_, f)) => f.clone(),
        None => problem.normal_equations(p, true)?.jtj,
    };
    let np = problem.n_params();
    let n_px: usize = problem
        .active
        .iter()
        .map(|&a| {
            problem.stack.frames[a]
                .weights
                .iter()
                .filter(|w| **w > 0.0)
                .count()
        })
        .sum();
    let chi2 = 2.0
        * match run.final_cost {
            Some(c) => c,
            None => problem.cost_of(p)?,
        };
    let dof = (n_px as f64 - np as f64).max(1.0);
    let chi2_dof = chi2 / dof;
    let degenerate = |f: &DMatrix<f64>| -> String {
        let probe = NormalEquations {
            jtj: f.clone(),
            jtr: DVector::zeros(f.nrows()),
            cost: 0.0,
        };
        let names = problem.names();
        unidentifiable(&probe, problem.n_free())
            .iter()
            .map(|&i| names[i].clone())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let cov_s = fisher.clone().try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable(format!(
            "the Fisher information at the optimum is singular (degenerate there: {}); \
             the solver ended where the data do not constrain these parameters: try --solver lm \
             or fewer free terms",
            degenerate(&fisher)
        ))
    })?;
    let inflate = chi2_dof.max(1.0);
    let theta = problem.theta(p);
    let sigma: Vec<f64> = (0..np)
        .map(|i| (cov_s[(i, i)] * inflate).sqrt() * problem.scale[i])
        .collect();
    let correlation = DMatrix::from_fn(np, np, |i, j| {
        cov_s[(i, j)] / (cov_s[(i, i)] * cov_s[(j, j)]).sqrt()
    });
    Ok(Uncertainty {
        dof,
        chi2_dof,
        theta,
        sigma,
        correlation,
    })
}
