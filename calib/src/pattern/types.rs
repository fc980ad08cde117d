//! The stages' inputs and outputs: errors, the SLM geometry, the dioptre <-> ramp map, the
//! focus map, the clip report and the per-camera-pixel steps.

use svaf_model::slm::{self, RampAxis};

/// Errors of pattern generation; each names the offending input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatternError {
    #[error("homography is singular or not finite: determinant {got:e}, expected a finite non-zero value")]
    SingularHomography { got: f64 },
    #[error(
        "homography maps the camera off the SLM: camera centre lands at SLM ({x:.1}, {y:.1}), \
         expected inside 0..{width} x 0..{height}"
    )]
    CameraOffSlm {
        x: f64,
        y: f64,
        width: usize,
        height: usize,
    },
    #[error(
        "homography puts the horizon on the SLM (projective denominator changes sign over it): \
         expected a homography that keeps the whole SLM in front of the camera"
    )]
    HorizonOnSlm,
    #[error("size mismatch for `{what}`: expected {expected}, got {got}")]
    Size {
        what: String,
        expected: String,
        got: String,
    },
    #[error(
        "focus map has {count} NaN values (first at camera pixel ({x}, {y})); expected finite \
         dioptres (drop --strict to replace them by the rest focus and count them)"
    )]
    NanFocus { count: usize, x: usize, y: usize },
    #[error(
        "focus map has {count} values outside the working range {lo:.3}..{hi:.3} D (got \
         {min:.3}..{max:.3} D); drop --strict to clip them"
    )]
    OutOfRange {
        count: usize,
        lo: f64,
        hi: f64,
        min: f64,
        max: f64,
    },
    #[error("ramp map is not usable: `{field}` = {got}, expected {expected}")]
    BadRampMap {
        field: String,
        got: f64,
        expected: String,
    },
    #[error(transparent)]
    Model(#[from] svaf_model::ModelError),
}

/// The SLM's pixel grid and the ramp's direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlmGeometry {
    pub width: usize,
    pub height: usize,
    pub axis: RampAxis,
    /// Line (row for [`RampAxis::Rows`]) where the accumulated phase is 0.
    pub anchor: usize,
}

impl SlmGeometry {
    /// The prototype: 4000 x 2464 used pixels, ramps along rows, anchored in the middle row.
    pub fn prototype() -> Self {
        Self::new(4000, 2464, RampAxis::Rows)
    }

    /// A geometry anchored in the middle line.
    pub fn new(width: usize, height: usize, axis: RampAxis) -> Self {
        let along = match axis {
            RampAxis::Rows => height,
            RampAxis::Cols => width,
        };
        Self {
            width,
            height,
            axis,
            anchor: slm::default_anchor(along),
        }
    }
}

/// Field dependence of the focus offset (from the calibration's field terms):
/// `offset(x, y) = offset_d + tilt_x (x - cx) + tilt_y (y - cy) + curvature r^2`, `r^2 = (x - cx)^2
/// + (y - cy)^2`, with `(x, y)` camera pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldOffset {
    pub tilt_x_d_per_px: f64,
    pub tilt_y_d_per_px: f64,
    pub curvature_d_per_px2: f64,
    pub centre_px: (f64, f64),
}

/// The dioptre <-> ramp map: `D = offset(x, y) + gain_d_per_cpx * nu`, with `offset = offset_d`
/// at the image centre and everywhere when there are no field terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RampMap {
    pub offset_d: f64,
    pub gain_d_per_cpx: f64,
    pub field: Option<FieldOffset>,
}

impl RampMap {
    /// A map without field terms.
    pub fn centre(offset_d: f64, gain_d_per_cpx: f64) -> Self {
        Self {
            offset_d,
            gain_d_per_cpx,
            field: None,
        }
    }

    /// From a calibration (with its field terms, when it has any); fails when the map is not
    /// identified.
    pub fn from_calibration(c: &crate::calibration::Calibration) -> Result<Self, PatternError> {
        let offset_d = c
            .parameters
            .focus_offset_d
            .value()
            .ok_or(PatternError::BadRampMap {
                field: "parameters.focus_offset_d".into(),
                got: f64::NAN,
                expected: "an identified value".into(),
            })?;
        let gain_d_per_cpx =
            c.parameters
                .focus_gain_d_per_cpx
                .value()
                .ok_or(PatternError::BadRampMap {
                    field: "parameters.focus_gain_d_per_cpx".into(),
                    got: f64::NAN,
                    expected: "an identified value".into(),
                })?;
        let ft = &c.field_terms;
        let v = |e: &Option<crate::calibration::Estimate>| e.and_then(|e| e.value()).unwrap_or(0.0);
        let (tx, ty, cu) = (
            v(&ft.focus_tilt_x_d_per_px),
            v(&ft.focus_tilt_y_d_per_px),
            v(&ft.field_curvature_d_per_px2),
        );
        let field = (tx != 0.0 || ty != 0.0 || cu != 0.0).then(|| FieldOffset {
            tilt_x_d_per_px: tx,
            tilt_y_d_per_px: ty,
            curvature_d_per_px2: cu,
            centre_px: ft
                .sensor_size_px
                .map(|(w, h)| ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0))
                .unwrap_or((0.0, 0.0)),
        });
        let m = Self {
            offset_d,
            gain_d_per_cpx,
            field,
        };
        m.validate()?;
        Ok(m)
    }

    /// Focus offset (dioptres) at camera pixel `(x, y)`.
    pub fn offset_at(&self, x: f64, y: f64) -> f64 {
        match &self.field {
            None => self.offset_d,
            Some(f) => {
                let (dx, dy) = (x - f.centre_px.0, y - f.centre_px.1);
                self.offset_d
                    + f.tilt_x_d_per_px * dx
                    + f.tilt_y_d_per_px * dy
                    + f.curvature_d_per_px2 * (dx * dx + dy * dy)
            }
        }
    }

    /// Ramp (cycles per SLM pixel) focusing camera pixel `(x, y)` at `d` dioptres.
    pub fn ramp_at(&self, d: f64, x: f64, y: f64) -> f64 {
        (d - self.offset_at(x, y)) / self.gain_d_per_cpx
    }

    pub fn validate(&self) -> Result<(), PatternError> {
        if !(self.gain_d_per_cpx.is_finite() && self.gain_d_per_cpx != 0.0) {
            return Err(PatternError::BadRampMap {
                field: "gain_d_per_cpx".into(),
                got: self.gain_d_per_cpx,
                expected: "a finite non-zero gain".into(),
            });
        }
        if !self.offset_d.is_finite() {
            return Err(PatternError::BadRampMap {
                field: "offset_d".into(),
                got: self.offset_d,
                expected: "a finite offset".into(),
            });
        }
        Ok(())
    }

    /// Ramp (cycles per SLM pixel) that focuses at `d` dioptres.
    pub fn ramp(&self, d: f64) -> f64 {
        (d - self.offset_d) / self.gain_d_per_cpx
    }

    /// Focus (dioptres) of ramp `nu`.
    pub fn focus(&self, nu: f64) -> f64 {
        self.offset_d + self.gain_d_per_cpx * nu
    }
}

/// Continuous (ours) or integer-period (the prototype's) ramps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RampMode {
    Continuous,
    /// `nu = sign / round(1/|nu|)`, periods up to `max_period_px` (beyond: flat).
    IntegerPeriod {
        max_period_px: u32,
    },
}

/// A camera-space focus map in dioptres, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct FocusMap {
    pub width: usize,
    pub height: usize,
    pub dioptres: Vec<f32>,
}

impl FocusMap {
    pub fn constant(width: usize, height: usize, d: f32) -> Self {
        Self {
            width,
            height,
            dioptres: vec![d; width * height],
        }
    }
}

/// How many focus values were replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct ClipReport {
    pub nan: usize,
    pub below: usize,
    pub above: usize,
}

/// Per-camera-pixel fixed-point phase steps (`2^32` = one cycle per SLM pixel).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSteps {
    pub width: usize,
    pub height: usize,
    pub steps: Vec<u32>,
}
