//! The dot-grid fit from start to result (module docs, steps 2 to 5): exclusions, the free
//! parameters, the reweighted Levenberg-Marquardt rounds and the uncertainty at the optimum;
//! and the Cramer-Rao bound at a known truth.

use super::calib_json::{grid_calibration, GridRecord};
use super::identify::{coarse_map, exclude_unmodellable, free_sets, FreeSets};
use super::{DotGridOptions, GridProblem, GridUnpacked, PreparedGrid};
use crate::calibration::Calibration;
use crate::fit::field::{FieldModel, Seidel};
use crate::fit::lm::LevenbergMarquardt;
use crate::fit::{FitError, Progress};
use argmin::core::{Error as ArgminError, Executor, State};
use nalgebra::DVector;
use rayon::prelude::*;
use svaf_model::{ModelError, SystemParams};

/// Result of a dot-grid fit.
#[derive(Debug, Clone)]
pub struct DotGridResult {
    pub calibration: Calibration,
    pub names: Vec<String>,
    pub values: Vec<f64>,
    pub sigma: Vec<f64>,
    pub chi2_dof: f64,
    pub chi2: f64,
    pub n_pixels: usize,
    pub iterations: u64,
    pub termination: String,
    /// The verdict on the fit, also written into `calibration.fit`.
    pub quality: crate::fit::quality::QualityReport,
    pub seconds: f64,
    /// Parameters held fixed, with the reason.
    pub not_identifiable: Vec<(String, String)>,
    /// Observations left out (the sampling guard at the start), with the reason.
    pub excluded: Vec<(String, String)>,
    /// The observations fitted (after exclusions), in the order of the nuisance parameters.
    pub grid: PreparedGrid,
    pub unpacked: GridUnpacked,
    pub free_sys: Vec<usize>,
    pub free_field: Vec<usize>,
}

/// Replace the weights of every unmasked pixel of `grid` by the model's inverse independent
/// variance `1 / (max(m, 0) / g + read_var - dark_var)` ([`PreparedGrid::independent_var`]) at the scaled parameters `p` of `problem` (built on `grid`);
/// masked pixels (weight 0) stay masked. Errors are the model's.
pub fn reweight_by_model(
    grid: &mut PreparedGrid,
    problem: &GridProblem,
    p: &DVector<f64>,
) -> Result<(), ModelError> {
    let u = problem.unpack(p);
    let models: Vec<Result<Vec<f64>, ModelError>> = (0..grid.obs.len())
        .into_par_iter()
        .map(|o| problem.model_obs(&u, o))
        .collect();
    let mut inv_var: Vec<Vec<f64>> = Vec::with_capacity(models.len());
    for m in models {
        inv_var.push(m?.iter().map(|&m| 1.0 / grid.independent_var(m)).collect());
    }
    for (ob, iv) in grid.obs.iter_mut().zip(inv_var) {
        for (w, iv) in ob.weights.iter_mut().zip(iv) {
            if *w > 0.0 {
                *w = iv;
            }
        }
    }
    Ok(())
}

struct Observer {
    f: Progress,
}

impl<I: State> argmin::core::observers::Observe<I> for Observer
where
    I::Float: Into<f64>,
{
    fn observe_iter(&mut self, state: &I, _kv: &argmin::core::KV) -> Result<(), ArgminError> {
        (self.f)(state.get_iter(), state.get_cost().into());
        Ok(())
    }
}

/// Fit a prepared dot grid (module docs, steps 2 to 5).
pub fn fit_dot_grid(
    grid: PreparedGrid,
    opts: &DotGridOptions,
    progress: Progress,
) -> Result<DotGridResult, FitError> {
    let t0 = std::time::Instant::now();
    let optics = grid.manifest.optics_config();
    let noll = opts.model_noll();
    let (off0, gain0) = coarse_map(&grid, optics.nominal_focus_gain_d_per_cpx());
    let mut sys0 = SystemParams::nominal(&optics, off0, noll.len());
    sys0.focus_gain_d_per_cpx = gain0;
    let field0 = vec![0.0; Seidel.len()];
    // Observations the sampling cannot represent at the start (the pupil grid's guard) are
    // excluded and listed, as for the stack.
    let mut grid = grid;
    let excluded = exclude_unmodellable(&mut grid, opts, &sys0, &field0)?;
    let FreeSets {
        sys: free_sys,
        field: free_field,
        not_identifiable,
    } = free_sets(&grid, opts, &sys0, &field0)?;
    let build = |grid: &PreparedGrid, theta: Option<&[f64]>| -> Result<GridProblem, FitError> {
        let mut pr = GridProblem::new(
            grid.clone(),
            opts,
            sys0.clone(),
            field0.clone(),
            free_sys.clone(),
            free_field.clone(),
        )?;
        if let Some(t) = theta {
            pr.theta0 = t.to_vec();
        }
        Ok(pr)
    };
    let Rounds {
        theta,
        p,
        iterations,
        termination,
        converged,
    } = lm_rounds(&mut grid, opts, &progress, &build)?;
    let problem = build(&grid, theta.as_deref())?;
    let ne = problem.normal_equations(&p, true)?;
    let np = problem.n_params();
    let n_pixels: usize = grid
        .obs
        .iter()
        .map(|o| o.weights.iter().filter(|w| **w > 0.0).count())
        .sum();
    let chi2 = 2.0 * problem.cost_of(&p)?;
    let dof = (n_pixels as f64 - np as f64).max(1.0);
    let chi2_dof = chi2 / dof;
    let cov = ne.jtj.clone().try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable("the Fisher information at the optimum is singular".into())
    })?;
    let inflate = chi2_dof.max(1.0);
    let theta = problem.theta(&p);
    let sigma: Vec<f64> = (0..np)
        .map(|i| (cov[(i, i)] * inflate).sqrt() * problem.scale[i])
        .collect();
    let names = problem.names();
    let u = problem.unpack(&p);
    let n_free = free_sys.len() + free_field.len();
    let correlation: Vec<Vec<f64>> = (0..n_free)
        .map(|i| {
            (0..n_free)
                .map(|j| cov[(i, j)] / (cov[(i, i)] * cov[(j, j)]).sqrt())
                .collect()
        })
        .collect();
    let calibration = grid_calibration(&GridRecord {
        grid: &grid,
        opts,
        optics,
        names: &names,
        theta: &theta,
        sigma: &sigma,
        unpacked: &u,
        iterations,
        termination: &termination,
        converged,
        chi2_dof,
        dof,
        seconds: t0.elapsed().as_secs_f64(),
        excluded: &excluded,
        not_identifiable: &not_identifiable,
        n_free,
        correlation,
    });
    let quality = crate::fit::quality::assess(
        &crate::fit::quality::FitSummary {
            names: &names,
            values: &theta,
            not_identifiable: not_identifiable.iter().map(|(n, _)| n.clone()).collect(),
            chi2_dof,
            converged,
            termination: termination.clone(),
            iterations,
            max_iters: opts.max_iters * (opts.reweight as u64 + 1),
        },
        &calibration.optics,
        &opts.quality_limits,
    );
    let mut calibration = calibration;
    quality.write_into(&mut calibration.fit);
    Ok(DotGridResult {
        calibration,
        quality,
        names,
        values: theta,
        sigma,
        chi2_dof,
        chi2,
        n_pixels,
        iterations,
        termination,
        seconds: t0.elapsed().as_secs_f64(),
        not_identifiable,
        excluded,
        grid: grid.clone(),
        unpacked: u,
        free_sys,
        free_field,
    })
}

/// Where the reweighting rounds ended.
struct Rounds {
    /// The last round's start (`theta0`), when it is not the preparation's.
    theta: Option<Vec<f64>>,
    /// The last round's optimum (scaled about `theta`).
    p: DVector<f64>,
    /// Iterations over all rounds.
    iterations: u64,
    /// The last round's termination text and convergence.
    termination: String,
    converged: bool,
}

/// Levenberg-Marquardt on the problems `build` makes of `grid`, once with the data's weights
/// and `opts.reweight` times more with the model's ([`reweight_by_model`], which rewrites
/// `grid`'s weights).
fn lm_rounds(
    grid: &mut PreparedGrid,
    opts: &DotGridOptions,
    progress: &Progress,
    build: &dyn Fn(&PreparedGrid, Option<&[f64]>) -> Result<GridProblem, FitError>,
) -> Result<Rounds, FitError> {
    // Round 0 weights by the data; each further round by the model at the previous round's
    // optimum (module docs, "Weights"), restarting LM there.
    let mut theta: Option<Vec<f64>> = None;
    let mut iterations = 0;
    let mut termination = String::new();
    let mut converged = false;
    let mut p = DVector::zeros(0);
    for round in 0..=opts.reweight {
        if round > 0 {
            let pr = build(grid, theta.as_deref())?;
            reweight_by_model(grid, &pr, &p)?;
            theta = Some(pr.theta(&p));
        }
        let problem = build(grid, theta.as_deref())?;
        let p0 = DVector::zeros(problem.n_params());
        let res = Executor::new(problem, LevenbergMarquardt::default())
            .configure(|s| s.param(p0).max_iters(opts.max_iters))
            .add_observer(
                Observer {
                    f: progress.clone(),
                },
                argmin::core::observers::ObserverMode::Always,
            )
            .run()
            .map_err(|e| FitError::Solver(e.to_string()))?;
        p = res
            .state
            .get_best_param()
            .cloned()
            .ok_or_else(|| FitError::Solver("no best parameter".into()))?;
        iterations += res.state.get_iter();
        let reason = res.state.get_termination_reason();
        termination = reason.map(|r| r.text().to_string()).unwrap_or_default();
        converged = matches!(
            reason,
            Some(
                argmin::core::TerminationReason::SolverConverged
                    | argmin::core::TerminationReason::TargetCostReached
                    | argmin::core::TerminationReason::SolverExit(_)
            )
        );
    }
    Ok(Rounds {
        theta,
        p,
        iterations,
        termination,
        converged,
    })
}

/// Cramer-Rao bound (1 sigma, same order as `result.names`) for the same data (the fit's
/// observations, `result.grid`), at the true
/// system `truth` (over any Noll list; missing terms zero), the true field terms `field_truth`
/// (Seidel order) and the fit's nuisance values.
pub fn cramer_rao_grid(
    opts: &DotGridOptions,
    result: &DotGridResult,
    truth: &SystemParams,
    truth_noll: &[usize],
    field_truth: &[f64],
) -> Result<Vec<f64>, FitError> {
    let noll = opts.model_noll();
    let mut sys = truth.clone();
    sys.zernike_waves = noll
        .iter()
        .map(|j| {
            truth_noll
                .iter()
                .position(|k| k == j)
                .map(|p| truth.zernike_waves[p])
                .unwrap_or(0.0)
        })
        .collect();
    let mut problem = GridProblem::new(
        result.grid.clone(),
        opts,
        sys.clone(),
        field_truth.to_vec(),
        result.free_sys.clone(),
        result.free_field.clone(),
    )?;
    // Start at the truth for system and field, at the fit for the nuisances.
    let flat = sys.to_vec();
    let nfs = result.free_sys.len();
    for (k, &i) in result.free_sys.iter().enumerate() {
        problem.theta0[k] = flat[i];
    }
    for (k, &t) in result.free_field.iter().enumerate() {
        problem.theta0[nfs + k] = field_truth[t];
    }
    let n0 = nfs + result.free_field.len();
    for k in n0..problem.theta0.len() {
        problem.theta0[k] = result.values[k];
    }
    let ne = problem.normal_equations(&DVector::zeros(problem.n_params()), true)?;
    let cov = ne.jtj.try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable("Fisher information at the truth is singular".into())
    })?;
    Ok((0..cov.nrows())
        .map(|i| cov[(i, i)].sqrt() * problem.scale[i])
        .collect())
}
