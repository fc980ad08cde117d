//! The lens's throughput at each focus, from a calibration: CDAF divides every captured pixel by
//! it ([`super::CdafParams::throughput`]), so captures at different ramps compare at the rest
//! state's brightness.
//!
//! The throughput is the aperture overlap the model computes
//! ([`svaf_model::aperture::throughput`]: stop ∩ CP1's shifted image, relative to the rest
//! state) at the ramp `nu = (F - focus_offset_d) / focus_gain_d_per_cpx` that realises focus
//! `F`, tabulated over the working range (1025 samples, linear in between).

use crate::error::{out_of_range, AfError, Result};
use svaf_calib::calibration::Calibration;

/// Samples of the table over the working range.
const SAMPLES: usize = 1025;

/// Throughput (relative to the rest state) as a function of focus, dioptres.
#[derive(Debug, Clone, PartialEq)]
pub struct ThroughputCorrection {
    lo_d: f64,
    step_d: f64,
    t: Vec<f64>,
}

impl ThroughputCorrection {
    /// The table of `cal`'s throughput over the working range `(lo, hi)` (dioptres). CP1's
    /// radius is the calibration's, or the optics' plate aperture when it is not identified.
    ///
    /// Errors: [`AfError::NotIdentified`] without the focus offset or gain,
    /// [`AfError::OutOfRange`] for a zero or non-finite gain, an empty range, or a throughput
    /// that is not positive somewhere in the range.
    pub fn from_calibration(cal: &Calibration, (lo, hi): (f64, f64)) -> Result<Self> {
        let p = &cal.parameters;
        let get = |e: &svaf_calib::calibration::Estimate, field: &str| {
            e.value().ok_or_else(|| AfError::NotIdentified {
                field: field.into(),
            })
        };
        let offset = get(&p.focus_offset_d, "focus_offset_d")?;
        let gain = get(&p.focus_gain_d_per_cpx, "focus_gain_d_per_cpx")?;
        if gain == 0.0 || !gain.is_finite() {
            return Err(out_of_range(
                "focus_gain_d_per_cpx",
                "a finite non-zero gain",
                gain,
            ));
        }
        if !(lo.is_finite() && hi.is_finite() && hi > lo) {
            return Err(out_of_range(
                "working_range_d",
                "finite lo < hi",
                format!("({lo}, {hi})"),
            ));
        }
        let r1 = p
            .cp1_radius_m
            .value()
            .unwrap_or(cal.optics.plate_aperture_radius_m);
        let step_d = (hi - lo) / (SAMPLES - 1) as f64;
        let t: Vec<f64> = (0..SAMPLES)
            .map(|k| {
                let f = lo + step_d * k as f64;
                svaf_model::aperture::throughput(&cal.optics, r1, (f - offset) / gain)
            })
            .collect();
        if let Some((k, &v)) = t.iter().enumerate().find(|(_, v)| !(**v > 0.0)) {
            return Err(out_of_range(
                "throughput",
                format!("> 0 over the working range [{lo}, {hi}] D"),
                format!("{v} at {:.3} D", lo + step_d * k as f64),
            ));
        }
        Ok(Self {
            lo_d: lo,
            step_d,
            t,
        })
    }

    /// Throughput at focus `focus_d` (clamped to the table's range).
    pub fn at(&self, focus_d: f64) -> f64 {
        let u = ((focus_d - self.lo_d) / self.step_d).clamp(0.0, (self.t.len() - 1) as f64);
        let k = (u as usize).min(self.t.len() - 2);
        let a = u - k as f64;
        self.t[k] * (1.0 - a) + self.t[k + 1] * a
    }
}
