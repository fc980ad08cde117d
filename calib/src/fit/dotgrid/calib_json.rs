//! The dot-grid fit's record: the `Calibration` written as `calib.json`, with the static and
//! field estimates, the field curvature in dioptres and the `fit` section (convergence, chi2,
//! exclusions, dots).

use super::{DotGridOptions, GridUnpacked, PreparedGrid};
use crate::calibration::{CalibratedParameters, Calibration, Estimate, FieldTerms, SCHEMA_VERSION};
use crate::fit::field::{curvature_d_per_px2, FieldModel, Seidel};
use std::collections::BTreeMap;
use svaf_model::OpticsConfig;

/// What the record of a dot-grid fit is made from.
pub(super) struct GridRecord<'a> {
    /// The observations fitted (after exclusions).
    pub grid: &'a PreparedGrid,
    pub opts: &'a DotGridOptions,
    pub optics: OpticsConfig,
    /// The fitted parameters and their standard errors, physical units, named by `names`.
    pub names: &'a [String],
    pub theta: &'a [f64],
    pub sigma: &'a [f64],
    pub unpacked: &'a GridUnpacked,
    /// Iterations over all rounds.
    pub iterations: u64,
    pub termination: &'a str,
    pub converged: bool,
    pub chi2_dof: f64,
    pub dof: f64,
    /// Time since the fit started.
    pub seconds: f64,
    pub excluded: &'a [(String, String)],
    pub not_identifiable: &'a [(String, String)],
    /// Fitted system parameters and field terms (the first entries of `names`).
    pub n_free: usize,
    /// Correlation matrix of those `n_free` parameters, row-major rows.
    pub correlation: Vec<Vec<f64>>,
}

/// The calibration of a dot-grid fit (before its verdict is written into `fit`).
pub(super) fn grid_calibration(r: &GridRecord) -> Calibration {
    let GridRecord {
        grid,
        opts,
        optics,
        names,
        theta,
        sigma,
        unpacked: u,
        iterations,
        termination,
        converged,
        chi2_dof,
        dof,
        seconds,
        excluded,
        not_identifiable,
        n_free,
        ..
    } = *r;
    let fnames = Seidel.names();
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
    let mut zf = BTreeMap::new();
    if opts.field {
        for n in &fnames {
            zf.insert(n.to_string(), est(&format!("field.{n}")));
        }
    }
    let h_max = grid.field_frame.h_max_px;
    let curvature = zf.get("z4_h2").map(|e| match *e {
        Estimate::Value { value, sigma } => Estimate::Value {
            value: curvature_d_per_px2(&optics, value, h_max),
            sigma: curvature_d_per_px2(&optics, sigma, h_max).abs(),
        },
        other => other,
    });
    Calibration {
        schema: "svaf-calibration".into(),
        schema_version: SCHEMA_VERSION,
        optics,
        parameters: CalibratedParameters {
            c0_m2: est("c0_m2"),
            focus_offset_d: est("focus_offset_d"),
            focus_gain_d_per_cpx: est("focus_gain_d_per_cpx"),
            plate_rotation_rad: est("plate_rotation_rad"),
            cp1_radius_m: est("cp1_radius_m"),
            object_defocus_scale: Estimate::not_identifiable(),
            zernike,
        },
        field_terms: FieldTerms {
            focus_tilt_x_d_per_px: None,
            focus_tilt_y_d_per_px: None,
            field_curvature_d_per_px2: curvature,
            sensor_size_px: Some(grid.image_px),
            zernike_field_waves: zf,
            field_radius_px: opts.field.then_some(h_max),
        },
        model: format!(
            "dot-grid-pupil-n{}-fft{}x-z{}{}",
            opts.pupil_n,
            opts.fft_factor,
            opts.noll
                .iter()
                .map(|j| j.to_string())
                .collect::<Vec<_>>()
                .join(","),
            if opts.field { "-seidel-field" } else { "" }
        ),
        fit: serde_json::json!({
            "kind": "dot_grid",
            "solver": "levenberg-marquardt",
            "iterations": iterations,
            "termination": termination,
            "converged": converged,
            "max_iterations": opts.max_iters,
            "chi2_per_dof": chi2_dof,
            "dof": dof,
            "seconds": seconds,
            "frames_used": grid.frames.len(),
            "observations_used": grid.obs.len(),
            "observations_excluded": excluded.iter().map(|(n, r)| serde_json::json!({"observation": n, "reason": r})).collect::<Vec<_>>(),
            "dots": grid.dots.len(),
            "dots_found_per_frame": grid.dots_found,
            "crop_px": grid.crop,
            "not_identifiable": not_identifiable.iter().map(|(n, r)| serde_json::json!({"parameter": n, "reason": r})).collect::<Vec<_>>(),
            "read_noise_adu": grid.read_noise_adu,
            "dots_px": u.dots,
            "field_h": u.dots.iter().map(|&d| grid.field_frame.h(d)).collect::<Vec<_>>(),
            "start": "coarse",
            "parameter_names": names.iter().take(n_free).collect::<Vec<_>>(),
            "correlation": r.correlation,
        }),
    }
}
