//! The calibration file `calib.json`: what `svaf-calib fit` writes and every later stage reads.
//!
//! # Schema (version 1)
//! ```json
//! {
//!   "schema": "svaf-calibration", "schema_version": 1,
//!   "optics": { "wavelength_m": 5.3e-7, "relay_focal_m": 0.085, ... },
//!   "parameters": {
//!     "c0_m2": {"value": 0.0193, "sigma": 1e-5},
//!     "focus_offset_d": {"value": 2.0, "sigma": 0.001},
//!     "focus_gain_d_per_cpx": {"value": 11.9, "sigma": 0.01},
//!     "plate_rotation_rad": {"identifiable": false},
//!     "cp1_radius_m": {"value": 0.00625, "sigma": 1e-6},
//!     "zernike": {"5": {"value": 0.02, "sigma": 0.001}}
//!   },
//!   "field_terms": {...}, "model": "...", "fit": {...}
//! }
//! ```
//! `field_terms` (from dot grids) holds `field_curvature_d_per_px2` and `sensor_size_px`, which
//! the LUT and pattern stages read, and the Seidel terms they come from:
//! `"zernike_field_waves": {"z4_h2": {"value": 0.3, "sigma": 3e-4}, "z5_2hxhy": ..., "z6_hx2_hy2":
//! ..., "z7_hy": ..., "z8_hx": ...}` (waves; `{"identifiable": false}` when the grid cannot tell)
//! and `"field_radius_px"`, the half diagonal that normalises the field position (`fit::field`).
//! Both keys are absent for a PSF stack, so version-1 readers are unaffected.
//! Zernike keys are Noll indices; values are waves at the design wavelength. A calibration made
//! from the nominal optics figures alone ([`Calibration::nominal`]) has every sigma `0`.
//!
//! # The verdict
//! A fitted calibration carries `fit.quality` (`ok`, `not_converged`, `model_inadequate`,
//! `unidentifiable_core` or `out_of_bounds`; [`crate::fit::quality`]) and `fit.quality_checks`
//! with the numbers that decided it. [`Calibration::check_quality`] is what every consumer (LUTs,
//! patterns, autofocus) calls before using one.

use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use svaf_model::OpticsConfig;

/// A calibration whose fit failed its own checks ([`Calibration::check_quality`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("field `fit.quality`: expected \"ok\", got \"{quality}\" ({details})")]
pub struct PoorFit {
    pub quality: String,
    pub details: String,
}

/// Current schema version written by this crate.
pub const SCHEMA_VERSION: u32 = 1;

/// One fitted quantity: a value with its 1-sigma uncertainty, or a statement that the data could
/// not identify it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Estimate {
    /// Identified: value and 1-sigma uncertainty (same units).
    Value { value: f64, sigma: f64 },
    /// Not identifiable from the data; `identifiable` is always `false`.
    NotIdentifiable { identifiable: bool },
}

impl Estimate {
    /// The value, if identified.
    pub fn value(&self) -> Option<f64> {
        match self {
            Estimate::Value { value, .. } => Some(*value),
            Estimate::NotIdentifiable { .. } => None,
        }
    }
    /// An exact value with zero uncertainty (nominal figures).
    pub fn exact(value: f64) -> Self {
        Estimate::Value { value, sigma: 0.0 }
    }
    /// Marker for a parameter the data could not identify.
    pub fn not_identifiable() -> Self {
        Estimate::NotIdentifiable {
            identifiable: false,
        }
    }
}

/// The parameters block of `calib.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CalibratedParameters {
    pub c0_m2: Estimate,
    pub focus_offset_d: Estimate,
    pub focus_gain_d_per_cpx: Estimate,
    pub plate_rotation_rad: Estimate,
    pub cp1_radius_m: Estimate,
    /// The object-space defocus scale: the bench's `(f_obj / f0)^2` over the nominal one, so
    /// `optics.objective_focal_m` = nominal objective x sqrt(scale) (the file's `optics` holds
    /// the fitted objective). `{"identifiable": false}` when the data cannot tell it from the
    /// focus map (fewer than 3 object depths); 1 in a nominal calibration.
    #[serde(default = "nominal_scale")]
    pub object_defocus_scale: Estimate,
    /// Noll index (as a string key) to coefficient in waves at the design wavelength.
    #[serde(default)]
    pub zernike: BTreeMap<String, Estimate>,
}

fn nominal_scale() -> Estimate {
    Estimate::exact(1.0)
}

/// Field dependence of focus (from dot grids): focus_offset_d(x, y) = offset + a*x + b*y +
/// c*(x^2 + y^2), with (x, y) = (col, row) in sensor pixels relative to the image centre.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FieldTerms {
    /// Dioptres per pixel along x (columns).
    #[serde(default)]
    pub focus_tilt_x_d_per_px: Option<Estimate>,
    /// Dioptres per pixel along y (rows).
    #[serde(default)]
    pub focus_tilt_y_d_per_px: Option<Estimate>,
    /// Field curvature, dioptres per pixel^2.
    #[serde(default)]
    pub field_curvature_d_per_px2: Option<Estimate>,
    /// Sensor size the field terms refer to, (cols, rows).
    #[serde(default)]
    pub sensor_size_px: Option<(usize, usize)>,
    /// Dot grids: the Seidel field terms of the Zernike coefficients, waves at the design
    /// wavelength, keyed by term (`z4_h2`, `z5_2hxhy`, `z6_hx2_hy2`, `z7_hy`, `z8_hx`; see
    /// `fit::field`). A dot at field position `h` has `zernike_j = static_j + sum coef * b(h)`.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub zernike_field_waves: BTreeMap<String, Estimate>,
    /// Dot grids: the field normalisation `h = (x - cx, y - cy) / field_radius_px` (the half
    /// diagonal of the sensor), pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field_radius_px: Option<f64>,
}

/// The whole calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub schema: String,
    pub schema_version: u32,
    pub optics: OpticsConfig,
    pub parameters: CalibratedParameters,
    #[serde(default)]
    pub field_terms: FieldTerms,
    /// Name of the chosen model (e.g. "pupil-z15"), or "nominal".
    pub model: String,
    /// Fit statistics (chi2/dof, evidence, solver...), free-form.
    #[serde(default)]
    pub fit: serde_json::Value,
}

impl Calibration {
    /// A calibration from the nominal optics figures alone: the map from the nominal gain and an
    /// offset of `focus_offset_d`, no aberrations, every sigma zero.
    pub fn nominal(optics: OpticsConfig, focus_offset_d: f64) -> Self {
        Self {
            schema: "svaf-calibration".into(),
            schema_version: SCHEMA_VERSION,
            optics,
            parameters: CalibratedParameters {
                c0_m2: Estimate::exact(optics.c0_m2),
                focus_offset_d: Estimate::exact(focus_offset_d),
                focus_gain_d_per_cpx: Estimate::exact(optics.nominal_focus_gain_d_per_cpx()),
                plate_rotation_rad: Estimate::exact(0.0),
                cp1_radius_m: Estimate::exact(optics.plate_aperture_radius_m),
                object_defocus_scale: Estimate::exact(1.0),
                zernike: BTreeMap::new(),
            },
            field_terms: FieldTerms::default(),
            model: "nominal".into(),
            fit: serde_json::Value::Null,
        }
    }

    /// The fit's verdict `fit.quality`, when the calibration comes from a fit that wrote one.
    pub fn quality(&self) -> Option<&str> {
        self.fit.get("quality").and_then(|q| q.as_str())
    }

    /// `Ok` for a nominal calibration and for a fit whose `fit.quality` is `ok`; otherwise the
    /// verdict and the failed checks' details. A fit block without a verdict (a `calib.json` of
    /// an older svaf-calib) is refused too: nothing says it passed.
    pub fn check_quality(&self) -> Result<(), PoorFit> {
        if self.fit.is_null() {
            return Ok(());
        }
        let details = self.fit["quality_checks"]["failures"]
            .as_array()
            .map(|fs| {
                fs.iter()
                    .filter_map(|f| f["detail"].as_str().map(str::to_string))
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default();
        match self.quality() {
            Some("ok") => Ok(()),
            Some(q) => Err(PoorFit {
                quality: q.to_string(),
                details: if details.is_empty() {
                    "no details recorded".into()
                } else {
                    details.join("; ")
                },
            }),
            None => Err(PoorFit {
                quality: "missing".into(),
                details: "the fit block has no `quality` (written before fits were judged): refit with this svaf-calib"
                    .into(),
            }),
        }
    }

    /// Focus (dioptres) at ramp `ramp_cycles_per_px` at the image centre, when the map is
    /// identified: offset + gain * ramp.
    pub fn focus_d(&self, ramp_cycles_per_px: f64) -> Option<f64> {
        Some(
            self.parameters.focus_offset_d.value()?
                + self.parameters.focus_gain_d_per_cpx.value()? * ramp_cycles_per_px,
        )
    }
}
