//! The stack fit's record: the `Calibration` written as `calib.json`, with the estimates, the
//! fitted optics and the `fit` section (solver, start, convergence, chi2, exclusions,
//! correlations).

use super::packing::OBJECT_DEFOCUS_SCALE;
use super::solvers::SolverRun;
use super::{FitOptions, SolverKind, StackProblem, StartKind, Unpacked};
use crate::calibration::{CalibratedParameters, Calibration, Estimate, FieldTerms, SCHEMA_VERSION};
use nalgebra::DMatrix;
use std::collections::BTreeMap;
use svaf_model::OpticsConfig;

/// What the record of a stack fit is made from.
pub(super) struct StackRecord<'a> {
    /// The problem at the optimum.
    pub problem: &'a StackProblem,
    pub opts: &'a FitOptions,
    /// The manifest's (nominal) optics.
    pub optics: OpticsConfig,
    pub run: &'a SolverRun,
    /// The fitted parameters and their standard errors, physical units, named by `names`.
    pub theta: &'a [f64],
    pub sigma: &'a [f64],
    pub correlation: &'a DMatrix<f64>,
    pub chi2_dof: f64,
    pub dof: f64,
    pub global_evals: u64,
    /// Time since the fit started.
    pub seconds: f64,
    pub excluded: &'a [(String, String)],
    pub not_identifiable: &'a [String],
    pub unpacked: &'a Unpacked,
    pub names: &'a [String],
}

/// The calibration of a stack fit (before its verdict is written into `fit`).
pub(super) fn stack_calibration(r: &StackRecord) -> Calibration {
    let StackRecord {
        problem,
        opts,
        optics,
        run,
        theta,
        sigma,
        correlation,
        chi2_dof,
        dof,
        global_evals,
        seconds,
        excluded,
        not_identifiable,
        unpacked: u,
        names,
    } = *r;
    let np = problem.n_params();
    let est = |name: &str| -> Estimate {
        match names.iter().position(|n| n == name) {
            Some(k) => Estimate::Value {
                value: theta[k],
                sigma: sigma[k],
            },
            None => Estimate::not_identifiable(),
        }
    };
    let mut zernike = BTreeMap::new();
    for j in &opts.noll {
        zernike.insert(j.to_string(), est(&format!("zernike[{j}]")));
    }
    // The file's optics carry the fitted objective, so every later stage that maps object
    // dioptres to the pupil (kappa = (f_obj / f0)^2) uses it.
    let mut fitted_optics = optics;
    if u.object_defocus_scale > 0.0 {
        fitted_optics.objective_focal_m = optics.objective_focal_m * u.object_defocus_scale.sqrt();
    }
    Calibration {
        schema: "svaf-calibration".into(),
        schema_version: SCHEMA_VERSION,
        optics: fitted_optics,
        parameters: CalibratedParameters {
            c0_m2: est("c0_m2"),
            focus_offset_d: est("focus_offset_d"),
            focus_gain_d_per_cpx: est("focus_gain_d_per_cpx"),
            plate_rotation_rad: est("plate_rotation_rad"),
            cp1_radius_m: est("cp1_radius_m"),
            object_defocus_scale: est(OBJECT_DEFOCUS_SCALE),
            zernike,
        },
        field_terms: FieldTerms::default(),
        model: format!(
            "pupil-n{}{}-z{}",
            opts.pupil_n,
            if opts.fft_factor != 2 {
                format!("-fft{}x", opts.fft_factor)
            } else {
                String::new()
            },
            opts.noll
                .iter()
                .map(|j| j.to_string())
                .collect::<Vec<_>>()
                .join(",")
        ),
        fit: serde_json::json!({
            "kind": "psf_stack",
            "solver": match opts.solver { SolverKind::LevenbergMarquardt => "levenberg-marquardt", SolverKind::Lbfgs => "lbfgs", SolverKind::NloptLbfgs => "nlopt-lbfgs", SolverKind::NloptBobyqa => "nlopt-bobyqa" },
            "start": match opts.start { StartKind::Coarse => "coarse", StartKind::Nominal => "nominal", StartKind::Global => "global" },
            "global_start_evaluations": global_evals,
            "iterations": run.iterations,
            "chord_steps": run.chord_steps,
            "coarse_assemblies": run.coarse_assemblies,
            "termination": run.termination,
            "converged": run.converged,
            "max_iterations": opts.max_iters,
            "chi2_per_dof": chi2_dof,
            "dof": dof,
            "seconds": seconds,
            "nominal_objective_focal_m": optics.objective_focal_m,
            "frames_used": problem.active.len(),
            "frames_excluded": excluded.iter().map(|(f, r)| serde_json::json!({"file": f, "reason": r})).collect::<Vec<_>>(),
            "not_identifiable": not_identifiable,
            "read_noise_adu": problem.stack.read_noise_adu,
            "sources_px": u.sources,
            "parameter_names": names,
            "correlation": (0..np).map(|i| (0..np).map(|j| correlation[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        }),
    }
}
