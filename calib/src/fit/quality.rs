//! The verdict on a finished fit: `fit.quality` in `calib.json`.
//!
//! # Checks (in order of severity; the first that fails names the verdict)
//! 1. [`FitQuality::OutOfBounds`]: a system parameter far outside its physical range, relative
//!    to the manifest's nominal optics ([`QualityLimits`]). A stack read wrongly (every frame the
//!    same page of a TIFF, say) typically ends at a C0 hundreds of times its nominal value.
//! 2. [`FitQuality::UnidentifiableCore`]: C0, the focus offset or the focus gain held fixed
//!    because the data cannot separate it: the ramp-to-dioptre map is then not calibrated.
//! 3. [`FitQuality::NotConverged`]: the solver stopped at its iteration or evaluation limit.
//! 4. [`FitQuality::ModelInadequate`]: `chi2/dof` above `max_chi2_dof`. A correct model on
//!    Poisson-plus-read-noise data gives `chi2/dof` near 1 (the shipped sample fits at about
//!    1.05); a missing physical unknown leaves a systematic misfit well above that.
//!
//! Every failed check is kept with its numbers and a hint; [`QualityReport::write_into`] writes
//! them beside the verdict. The sigma of a fit are always inflated by `sqrt(max(1, chi2/dof))`
//! (a fit that does not reach its noise floor is less certain than the Fisher information says);
//! the report records that factor.

use serde::{Deserialize, Serialize};
use svaf_model::OpticsConfig;

/// Default `chi2/dof` above which a fit is `model_inadequate`. Between the shipped sample's
/// 1.05 and the 1.45 of a stack whose objective is 4 % off its nominal focal length, fitted with
/// the object-space defocus scale held at its nominal value.
pub const DEFAULT_MAX_CHI2_DOF: f64 = 1.2;

/// Verdict on a fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitQuality {
    Ok,
    NotConverged,
    ModelInadequate,
    UnidentifiableCore,
    OutOfBounds,
}

impl FitQuality {
    /// The name written in `calib.json`.
    pub fn as_str(self) -> &'static str {
        match self {
            FitQuality::Ok => "ok",
            FitQuality::NotConverged => "not_converged",
            FitQuality::ModelInadequate => "model_inadequate",
            FitQuality::UnidentifiableCore => "unidentifiable_core",
            FitQuality::OutOfBounds => "out_of_bounds",
        }
    }

    /// Parse the name written in `calib.json`.
    pub fn parse(s: &str) -> Option<Self> {
        [
            FitQuality::Ok,
            FitQuality::NotConverged,
            FitQuality::ModelInadequate,
            FitQuality::UnidentifiableCore,
            FitQuality::OutOfBounds,
        ]
        .into_iter()
        .find(|q| q.as_str() == s)
    }
}

impl std::fmt::Display for FitQuality {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Thresholds of the checks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QualityLimits {
    /// `chi2/dof` above this is `model_inadequate` (default [`DEFAULT_MAX_CHI2_DOF`]).
    pub max_chi2_dof: f64,
    /// C0, the focus gain, the CP1 radius and the object-space defocus scale (nominal 1) must
    /// lie within `[nominal / f, nominal * f]` with this factor `f` (default 3), and the gain
    /// must keep its nominal sign.
    pub max_ratio_to_nominal: f64,
    /// Largest plausible |focus offset|, dioptres (default 30).
    pub max_abs_focus_offset_d: f64,
    /// Largest plausible |plate rotation|, radians (default 0.3, about 17 degrees).
    pub max_abs_plate_rotation_rad: f64,
    /// Largest plausible |Zernike coefficient|, waves (default 5).
    pub max_abs_zernike_waves: f64,
}

impl Default for QualityLimits {
    fn default() -> Self {
        Self {
            max_chi2_dof: DEFAULT_MAX_CHI2_DOF,
            max_ratio_to_nominal: 3.0,
            max_abs_focus_offset_d: 30.0,
            max_abs_plate_rotation_rad: 0.3,
            max_abs_zernike_waves: 5.0,
        }
    }
}

/// What the checks read from a finished fit.
#[derive(Debug, Clone)]
pub struct FitSummary<'a> {
    /// Fitted parameter names and values (system parameters are recognised by name; others, such
    /// as per-frame amplitudes, are ignored).
    pub names: &'a [String],
    pub values: &'a [f64],
    /// Names of the system parameters held fixed as not identifiable.
    pub not_identifiable: Vec<String>,
    pub chi2_dof: f64,
    /// Whether the solver met its convergence criterion (not its iteration or evaluation limit).
    pub converged: bool,
    pub termination: String,
    pub iterations: u64,
    pub max_iters: u64,
}

/// One failed check.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct QualityFailure {
    pub check: FitQuality,
    /// What failed, with the numbers.
    pub detail: String,
    /// What to try.
    pub hint: String,
}

/// The verdict and every failed check.
#[derive(Debug, Clone, PartialEq)]
pub struct QualityReport {
    pub quality: FitQuality,
    pub failures: Vec<QualityFailure>,
    pub chi2_dof: f64,
    pub max_chi2_dof: f64,
    pub converged: bool,
    /// Factor applied to every sigma: `sqrt(max(1, chi2/dof))`.
    pub sigma_inflation: f64,
}

/// The three parameters the ramp-to-dioptre map and the tilt need.
pub const CORE_PARAMETERS: [&str; 3] = ["c0_m2", "focus_offset_d", "focus_gain_d_per_cpx"];

/// Run the checks of the module docs.
pub fn assess(fit: &FitSummary, optics: &OpticsConfig, limits: &QualityLimits) -> QualityReport {
    let mut failures = Vec::new();
    let value = |name: &str| {
        fit.names
            .iter()
            .position(|n| n == name)
            .map(|k| fit.values[k])
    };
    let f = limits.max_ratio_to_nominal;
    let mut out_of_bounds = Vec::new();
    for (name, nominal) in [
        ("c0_m2", optics.c0_m2),
        (
            "focus_gain_d_per_cpx",
            optics.nominal_focus_gain_d_per_cpx(),
        ),
        ("cp1_radius_m", optics.plate_aperture_radius_m),
        ("object_defocus_scale", 1.0),
    ] {
        if let Some(v) = value(name) {
            let ratio = v / nominal;
            if !(ratio.is_finite() && ratio >= 1.0 / f && ratio <= f) {
                out_of_bounds.push(format!(
                    "{name} = {v:.4e} is {ratio:.3}x its nominal {nominal:.4e} (expected {:.3}x .. {f}x)",
                    1.0 / f
                ));
            }
        }
    }
    let abs_checks = [
        ("focus_offset_d", limits.max_abs_focus_offset_d, "D"),
        (
            "plate_rotation_rad",
            limits.max_abs_plate_rotation_rad,
            "rad",
        ),
    ];
    for (name, max, unit) in abs_checks {
        if let Some(v) = value(name) {
            if !(v.is_finite() && v.abs() <= max) {
                out_of_bounds.push(format!(
                    "{name} = {v:.4} {unit} (expected |value| <= {max} {unit})"
                ));
            }
        }
    }
    for (n, v) in fit.names.iter().zip(fit.values) {
        if n.starts_with("zernike[") && !(v.is_finite() && v.abs() <= limits.max_abs_zernike_waves)
        {
            out_of_bounds.push(format!(
                "{n} = {v:.3} waves (expected |value| <= {} waves)",
                limits.max_abs_zernike_waves
            ));
        }
    }
    if !out_of_bounds.is_empty() {
        failures.push(QualityFailure {
            check: FitQuality::OutOfBounds,
            detail: out_of_bounds.join("; "),
            hint: "the data are probably not what the manifest says: check the frame files (a \
                   multi-page TIFF needs a page per frame), the object depths, the ramps and the \
                   nominal optics"
                .into(),
        });
    }
    let core: Vec<&str> = CORE_PARAMETERS
        .into_iter()
        .filter(|c| fit.not_identifiable.iter().any(|n| n == c))
        .collect();
    if !core.is_empty() {
        failures.push(QualityFailure {
            check: FitQuality::UnidentifiableCore,
            detail: format!("not identifiable from these data: {}", core.join(", ")),
            hint: "the stack must span at least two ramps and three object depths per ramp, \
                   with non-zero ramps; see docs/physics.md, identifiability"
                .into(),
        });
    }
    if !fit.converged {
        failures.push(QualityFailure {
            check: FitQuality::NotConverged,
            detail: format!(
                "the solver stopped after {} of at most {} iterations: {}",
                fit.iterations, fit.max_iters, fit.termination
            ),
            hint: "raise --max-iters, or try --start global or --solver lm".into(),
        });
    }
    if !(fit.chi2_dof.is_finite() && fit.chi2_dof <= limits.max_chi2_dof) {
        failures.push(QualityFailure {
            check: FitQuality::ModelInadequate,
            detail: format!(
                "chi2/dof = {:.3} is above --max-chi2-dof {}",
                fit.chi2_dof, limits.max_chi2_dof
            ),
            hint: "look at residuals.png: structured residuals mean a missing unknown or term \
                   (try --zernike auto or more terms); uniform excess means the noise model is \
                   off (check gain_e_per_adu, the dark frame and the bit depth)"
                .into(),
        });
    }
    let quality = failures.first().map(|f| f.check).unwrap_or(FitQuality::Ok);
    QualityReport {
        quality,
        failures,
        chi2_dof: fit.chi2_dof,
        max_chi2_dof: limits.max_chi2_dof,
        converged: fit.converged,
        sigma_inflation: fit.chi2_dof.max(1.0).sqrt(),
    }
}

impl QualityReport {
    pub fn is_ok(&self) -> bool {
        self.quality == FitQuality::Ok
    }

    /// Insert `quality`, `quality_checks` and `sigma_inflation` into a `calib.json` fit block.
    pub fn write_into(&self, fit: &mut serde_json::Value) {
        if !fit.is_object() {
            *fit = serde_json::json!({});
        }
        fit["quality"] = serde_json::json!(self.quality.as_str());
        fit["quality_checks"] = serde_json::json!({
            "chi2_per_dof": self.chi2_dof,
            "max_chi2_per_dof": self.max_chi2_dof,
            "converged": self.converged,
            "failures": self.failures,
        });
        fit["sigma_inflation"] = serde_json::json!(self.sigma_inflation);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary<'a>(names: &'a [String], values: &'a [f64]) -> FitSummary<'a> {
        FitSummary {
            names,
            values,
            not_identifiable: Vec::new(),
            chi2_dof: 1.03,
            converged: true,
            termination: "Solver converged".into(),
            iterations: 7,
            max_iters: 60,
        }
    }

    fn nominal() -> (Vec<String>, Vec<f64>, OpticsConfig) {
        let o = OpticsConfig::prototype();
        let names = [
            "c0_m2",
            "focus_offset_d",
            "focus_gain_d_per_cpx",
            "plate_rotation_rad",
            "cp1_radius_m",
            "zernike[5]",
            "amplitude[0]",
            "object_defocus_scale",
        ]
        .map(String::from)
        .to_vec();
        let values = vec![
            o.c0_m2 * 1.03,
            2.0,
            o.nominal_focus_gain_d_per_cpx() * 0.98,
            0.01,
            o.plate_aperture_radius_m,
            0.05,
            1e9,
            1.04,
        ];
        (names, values, o)
    }

    #[test]
    fn a_plausible_converged_fit_at_its_noise_floor_is_ok() {
        let (n, v, o) = nominal();
        let q = assess(&summary(&n, &v), &o, &QualityLimits::default());
        assert_eq!(q.quality, FitQuality::Ok);
        assert!(q.failures.is_empty());
        assert!((q.sigma_inflation - 1.03f64.sqrt()).abs() < 1e-15);
        let mut fit = serde_json::Value::Null;
        q.write_into(&mut fit);
        assert_eq!(fit["quality"], "ok");
        assert_eq!(fit["quality_checks"]["max_chi2_per_dof"], 1.2);
    }

    #[test]
    fn each_check_fails_on_its_own_condition_and_the_worst_names_the_verdict() {
        let (n, v, o) = nominal();
        let lim = QualityLimits::default();
        let mut s = summary(&n, &v);
        s.chi2_dof = 1.44;
        assert_eq!(assess(&s, &o, &lim).quality, FitQuality::ModelInadequate);
        s.chi2_dof = f64::NAN;
        assert_eq!(assess(&s, &o, &lim).quality, FitQuality::ModelInadequate);
        s.converged = false;
        let q = assess(&s, &o, &lim);
        assert_eq!(q.quality, FitQuality::NotConverged);
        assert_eq!(q.failures.len(), 2);
        s.not_identifiable = vec!["focus_gain_d_per_cpx".into(), "plate_rotation_rad".into()];
        let q = assess(&s, &o, &lim);
        assert_eq!(q.quality, FitQuality::UnidentifiableCore);
        assert!(q.failures[0].detail.contains("focus_gain_d_per_cpx"));
        assert!(!q.failures[0].detail.contains("plate_rotation_rad"));
        // C0 at 500x its nominal value (a stack read as one page for every frame).
        let mut bad = v.clone();
        bad[0] = o.c0_m2 * 500.0;
        let s2 = FitSummary {
            values: &bad,
            ..s.clone()
        };
        let q = assess(&s2, &o, &lim);
        assert_eq!(q.quality, FitQuality::OutOfBounds);
        assert!(
            q.failures[0].detail.contains("c0_m2"),
            "{}",
            q.failures[0].detail
        );
        assert_eq!(q.failures.len(), 4);
    }

    #[test]
    fn bounds_cover_sign_offset_rotation_and_zernikes_but_not_nuisances() {
        let (n, v, o) = nominal();
        let lim = QualityLimits::default();
        for (k, bad) in [
            (7usize, 0.2),
            (7, -1.0),
            (2, -v[2]),
            (1, 45.0),
            (3, 0.5),
            (5, 7.0),
            (4, f64::INFINITY),
        ] {
            let mut w = v.clone();
            w[k] = bad;
            let s = summary(&n, &w);
            let q = assess(&s, &o, &lim);
            assert_eq!(q.quality, FitQuality::OutOfBounds, "{} = {bad}", n[k]);
            assert!(q.failures[0].detail.contains(&n[k]));
        }
        // The amplitude (1e9) is a nuisance parameter: never bounded here.
        assert!(assess(&summary(&n, &v), &o, &lim).is_ok());
    }

    #[test]
    fn names_round_trip() {
        for q in [
            FitQuality::Ok,
            FitQuality::NotConverged,
            FitQuality::ModelInadequate,
            FitQuality::UnidentifiableCore,
            FitQuality::OutOfBounds,
        ] {
            assert_eq!(FitQuality::parse(q.as_str()), Some(q));
            assert_eq!(serde_json::to_value(q).unwrap(), q.as_str());
        }
        assert_eq!(FitQuality::parse("good"), None);
    }
}
