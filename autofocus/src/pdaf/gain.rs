//! The disparity gain of the calibrated model ([`DisparityGain`]): px of disparity per dioptre
//! of defocus, from the half-pupil centroid in closed form ([`half_pupil_centroid_m`]; the
//! derivation is in the [`super`] module docs).

use crate::error::{out_of_range, AfError, Result};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// x-centroid (metres) of the right half (`x > 0`) of the aperture: the stop disk of radius
/// `stop_radius_m` at the origin intersected with CP1's image, radius `cp1_radius_m`, shifted by
/// `shift_m` along y. Closed form (module docs); 0 when the disks do not overlap.
pub fn half_pupil_centroid_m(stop_radius_m: f64, cp1_radius_m: f64, shift_m: f64) -> f64 {
    let (r2, r1, s) = (stop_radius_m, cp1_radius_m, shift_m.abs());
    let area = svaf_model::aperture::disk_intersection_area(r1, r2, s);
    if area <= 0.0 {
        return 0.0;
    }
    let ya = (-r2).max(s - r1);
    let yb = r2.min(s + r1);
    if yb <= ya {
        return 0.0;
    }
    // int w^2 dy: below y* the CP1 chord is the narrower, above it the stop's.
    let f1 = |y: f64| r1 * r1 * y - (y - s).powi(3) / 3.0;
    let f2 = |y: f64| r2 * r2 * y - y.powi(3) / 3.0;
    let ys = if s > 0.0 {
        ((r2 * r2 - r1 * r1 + s * s) / (2.0 * s)).clamp(ya, yb)
    } else if r1 <= r2 {
        yb // concentric: the CP1 disk is the narrower everywhere
    } else {
        ya
    };
    let integral = (f1(ys) - f1(ya)) + (f2(yb) - f2(ys));
    integral / area
}

/// The disparity gain of the calibrated model: px of disparity per dioptre of defocus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisparityGain {
    /// Optics (stop, relay, objective, pitches, wavelength).
    pub optics: OpticsConfig,
    /// Radius of CP1's image in P2, metres.
    pub cp1_radius_m: f64,
    /// Focus at zero ramp, dioptres.
    pub focus_offset_d: f64,
    /// Dioptres per (cycle per SLM pixel).
    pub focus_gain_d_per_cpx: f64,
}

impl DisparityGain {
    /// From a calibration (its optics, `cp1_radius_m` and ramp-to-focus map).
    ///
    /// Errors: [`AfError::NotIdentified`] for a parameter the calibration lacks, out of range for
    /// a zero or non-finite focus gain.
    pub fn from_calibration(c: &Calibration) -> Result<Self> {
        let get = |v: Option<f64>, name: &str| {
            v.ok_or_else(|| AfError::NotIdentified { field: name.into() })
        };
        let p = &c.parameters;
        let g = Self {
            optics: c.optics,
            cp1_radius_m: get(p.cp1_radius_m.value(), "cp1_radius_m")?,
            focus_offset_d: get(p.focus_offset_d.value(), "focus_offset_d")?,
            focus_gain_d_per_cpx: get(p.focus_gain_d_per_cpx.value(), "focus_gain_d_per_cpx")?,
        };
        if !(g.focus_gain_d_per_cpx.is_finite() && g.focus_gain_d_per_cpx != 0.0) {
            return Err(out_of_range(
                "focus_gain_d_per_cpx",
                "a finite non-zero gain",
                g.focus_gain_d_per_cpx,
            ));
        }
        Ok(g)
    }

    /// Ramp (cycles per SLM px) realising focus `focus_d`.
    pub fn ramp_for_focus(&self, focus_d: f64) -> f64 {
        (focus_d - self.focus_offset_d) / self.focus_gain_d_per_cpx
    }

    /// Sensor px per (dioptre * pupil metre).
    pub fn scale_px_per_d_m(&self) -> f64 {
        self.optics.relay_focal_m * self.optics.defocus_scale() / self.optics.camera_pitch_m
    }

    /// Disparity gain (px per dioptre) at ramp `ramp_cycles_per_px`.
    pub fn px_per_d(&self, ramp_cycles_per_px: f64) -> f64 {
        let s = self
            .optics
            .shift_m(ramp_cycles_per_px, self.optics.wavelength_m);
        2.0 * self.scale_px_per_d_m()
            * half_pupil_centroid_m(self.optics.stop_radius_m, self.cp1_radius_m, s)
    }

    /// Disparity gain (px per dioptre) when the focus is `focus_d`.
    pub fn px_per_d_at_focus(&self, focus_d: f64) -> f64 {
        self.px_per_d(self.ramp_for_focus(focus_d))
    }
}
