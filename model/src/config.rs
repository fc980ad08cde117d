//! Fixed optical configuration: the figures of the bench that a fit does not change.
//!
//! Everything here is in SI units (metres). Fit parameters live in [`crate::params`].

use crate::error::{check_positive, ModelError};
use serde::{Deserialize, Serialize};

/// The fixed figures of a Split-Lohmann camera (see `docs/physics.md#prototype-figures`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpticsConfig {
    /// Design wavelength in metres (Zernike coefficients are in waves at this wavelength).
    pub wavelength_m: f64,
    /// Relay focal length f0 in metres.
    pub relay_focal_m: f64,
    /// Objective focal length f_obj in metres.
    pub objective_focal_m: f64,
    /// Radius R2 of the stop in pupil plane P2, metres. Defines the Zernike unit disk.
    pub stop_radius_m: f64,
    /// Nominal radius R1 of CP1's clear aperture (imaged into P2), metres.
    pub plate_aperture_radius_m: f64,
    /// Nominal cubic constant C0 in m^2 (plate path h = (x^3 + y^3) / C0).
    pub c0_m2: f64,
    /// Sensor pixel pitch, metres.
    pub camera_pitch_m: f64,
    /// SLM pixel pitch, metres.
    pub slm_pitch_m: f64,
}

impl OpticsConfig {
    /// The published prototype's figures (approx.; `docs/physics.md#prototype-figures`).
    pub fn prototype() -> Self {
        Self {
            wavelength_m: 530e-9,
            relay_focal_m: 85e-3,
            objective_focal_m: 40e-3,
            stop_radius_m: 6.25e-3,
            plate_aperture_radius_m: 6.25e-3,
            c0_m2: 1.9337e-2,
            camera_pitch_m: 3.72e-6,
            slm_pitch_m: 3.74e-6,
        }
    }

    /// Reject non-physical figures with an error naming the field.
    pub fn validate(&self) -> Result<(), ModelError> {
        check_positive("wavelength_m", self.wavelength_m)?;
        check_positive("relay_focal_m", self.relay_focal_m)?;
        check_positive("objective_focal_m", self.objective_focal_m)?;
        check_positive("stop_radius_m", self.stop_radius_m)?;
        check_positive("plate_aperture_radius_m", self.plate_aperture_radius_m)?;
        check_positive("c0_m2", self.c0_m2)?;
        check_positive("camera_pitch_m", self.camera_pitch_m)?;
        check_positive("slm_pitch_m", self.slm_pitch_m)?;
        Ok(())
    }

    /// Rest-state f-number f0 / (2 R2).
    pub fn rest_f_number(&self) -> f64 {
        self.relay_focal_m / (2.0 * self.stop_radius_m)
    }

    /// Lateral shift s (metres, in P2) of CP1's image for a ramp of `ramp_cycles_per_px` cycles per
    /// SLM pixel at wavelength `wavelength_m`: s = lambda f0 nu.
    pub fn shift_m(&self, ramp_cycles_per_px: f64, wavelength_m: f64) -> f64 {
        wavelength_m * self.relay_focal_m * ramp_cycles_per_px / self.slm_pitch_m
    }

    /// Nominal ramp-to-dioptre gain for a diagonal ramp at the design wavelength
    /// (`docs/physics.md#object-depth-and-the-ramp-to-dioptre-map`):
    /// (f0/f_obj)^2 * 3 sqrt(2) lambda f0 / (C0 * slm_pitch), dioptres per (cycle per SLM px).
    pub fn nominal_focus_gain_d_per_cpx(&self) -> f64 {
        let m = self.relay_focal_m / self.objective_focal_m;
        m * m * 3.0 * std::f64::consts::SQRT_2 * self.wavelength_m * self.relay_focal_m
            / (self.c0_m2 * self.slm_pitch_m)
    }

    /// (f_obj / f0)^2: converts object-space dioptres to the P2 path curvature.
    pub fn defocus_scale(&self) -> f64 {
        let m = self.objective_focal_m / self.relay_focal_m;
        m * m
    }
}

impl Default for OpticsConfig {
    fn default() -> Self {
        Self::prototype()
    }
}
