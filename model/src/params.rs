//! Fit parameters: a system block shared by every frame, and a per-frame nuisance block.
//!
//! # Parameterisation (see `docs/physics.md#parameters-and-identifiability`)
//! The quadratic *mean power* of the Split-Lohmann lens is carried by the calibrated ramp-to-
//! dioptre map `D_focus(nu) = focus_offset_d + focus_gain_d_per_cpx * nu_px * lambda/lambda_d`,
//! because from focus data only that combination of C0, f0, f_obj and lambda is identifiable.
//! `c0_m2` carries what the map cannot: the ramp-dependent tilt `(3/C0) (s_x^2 x' + s_y^2 y')` and
//! the astigmatism a plate rotation `psi` adds, `(3 |s| sin psi / (sqrt 2 C0)) (x'^2 - y'^2)`, both
//! in the plate axes. `cp1_radius_m` is the radius of CP1's clear aperture imaged into P2, which
//! with the ramp shift `s = lambda f0 nu` sets the aperture overlap. Zernike coefficients are waves
//! at the design wavelength, Noll-indexed, RMS-normalised over the stop.
//!
//! A flat vector view with named entries ([`SystemParams::names`], [`SystemParams::to_vec`],
//! [`SystemParams::from_slice`]) serves the solvers; the calibration decides how frames share
//! nuisance blocks.

use crate::error::{check_positive, ModelError};
use serde::{Deserialize, Serialize};

/// Which part of the pupil a frame sees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum View {
    /// The whole pupil.
    #[default]
    Full,
    /// Dual pixel: the half pupil x < 0.
    Left,
    /// Dual pixel: the half pupil x > 0.
    Right,
}

/// The imaging condition of one frame (known, not fitted).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Depth of the point source, dioptres (1/m).
    pub object_d: f64,
    /// Signed SLM ramp frequency, cycles per SLM pixel, along the ramp axis (sensor y).
    pub ramp_cycles_per_px: f64,
    /// Pupil part seen by the pixel.
    #[serde(default)]
    pub view: View,
}

/// Parameters shared by all frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SystemParams {
    /// Cubic constant C0, m^2.
    pub c0_m2: f64,
    /// Focus at zero ramp, dioptres.
    pub focus_offset_d: f64,
    /// Focus change per ramp frequency, dioptres per (cycle per SLM pixel), at the design wavelength.
    pub focus_gain_d_per_cpx: f64,
    /// Rotation error psi of the plates away from the 45 degree mount, radians.
    pub plate_rotation_rad: f64,
    /// Radius of CP1's clear aperture imaged into P2, metres.
    pub cp1_radius_m: f64,
    /// Zernike coefficients in waves at the design wavelength, aligned with the model's Noll list.
    pub zernike_waves: Vec<f64>,
}

/// Number of scalar system parameters before the Zernike block.
pub const N_SYSTEM_SCALARS: usize = 5;

impl SystemParams {
    /// Nominal parameters from the optics figures (focus offset given), zero aberrations.
    pub fn nominal(optics: &crate::OpticsConfig, focus_offset_d: f64, n_zernike: usize) -> Self {
        Self {
            c0_m2: optics.c0_m2,
            focus_offset_d,
            focus_gain_d_per_cpx: optics.nominal_focus_gain_d_per_cpx(),
            plate_rotation_rad: 0.0,
            cp1_radius_m: optics.plate_aperture_radius_m,
            zernike_waves: vec![0.0; n_zernike],
        }
    }

    /// A zero vector of the same shape (used for gradients).
    pub fn zeros_like(&self) -> Self {
        Self {
            c0_m2: 0.0,
            focus_offset_d: 0.0,
            focus_gain_d_per_cpx: 0.0,
            plate_rotation_rad: 0.0,
            cp1_radius_m: 0.0,
            zernike_waves: vec![0.0; self.zernike_waves.len()],
        }
    }

    /// Names of the flat entries for Noll list `noll`.
    pub fn names(noll: &[usize]) -> Vec<String> {
        let mut v: Vec<String> = [
            "c0_m2",
            "focus_offset_d",
            "focus_gain_d_per_cpx",
            "plate_rotation_rad",
            "cp1_radius_m",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect();
        v.extend(noll.iter().map(|j| format!("zernike[{j}]")));
        v
    }

    /// Flat vector view, in the order of [`SystemParams::names`].
    pub fn to_vec(&self) -> Vec<f64> {
        let mut v = vec![
            self.c0_m2,
            self.focus_offset_d,
            self.focus_gain_d_per_cpx,
            self.plate_rotation_rad,
            self.cp1_radius_m,
        ];
        v.extend_from_slice(&self.zernike_waves);
        v
    }

    /// Inverse of [`SystemParams::to_vec`].
    pub fn from_slice(v: &[f64], n_zernike: usize) -> Result<Self, ModelError> {
        if v.len() != N_SYSTEM_SCALARS + n_zernike {
            return Err(ModelError::Size {
                name: "system parameter vector".into(),
                expected: N_SYSTEM_SCALARS + n_zernike,
                got: v.len(),
            });
        }
        Ok(Self {
            c0_m2: v[0],
            focus_offset_d: v[1],
            focus_gain_d_per_cpx: v[2],
            plate_rotation_rad: v[3],
            cp1_radius_m: v[4],
            zernike_waves: v[5..].to_vec(),
        })
    }

    /// Reject non-physical values, naming the parameter.
    pub fn validate(&self, n_zernike: usize) -> Result<(), ModelError> {
        check_positive("c0_m2", self.c0_m2)?;
        check_positive("cp1_radius_m", self.cp1_radius_m)?;
        for (name, v) in [
            ("focus_offset_d", self.focus_offset_d),
            ("focus_gain_d_per_cpx", self.focus_gain_d_per_cpx),
            ("plate_rotation_rad", self.plate_rotation_rad),
        ] {
            if !v.is_finite() {
                return Err(ModelError::OutOfRange {
                    name: name.into(),
                    got: v,
                    expected: "a finite value".into(),
                });
            }
        }
        if self.zernike_waves.len() != n_zernike {
            return Err(ModelError::Size {
                name: "zernike_waves".into(),
                expected: n_zernike,
                got: self.zernike_waves.len(),
            });
        }
        for (i, z) in self.zernike_waves.iter().enumerate() {
            if !z.is_finite() {
                return Err(ModelError::OutOfRange {
                    name: format!("zernike_waves[{i}]"),
                    got: *z,
                    expected: "a finite value".into(),
                });
            }
        }
        Ok(())
    }
}

/// Per-frame nuisance parameters of the measured image: `counts = amplitude * psf + background`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FrameParams {
    /// Source position (before the ramp tilt), crop pixel coordinates: x = column.
    pub cx_px: f64,
    /// Source position, crop pixel coordinates: y = row.
    pub cy_px: f64,
    /// Total counts of an unclipped rest-state PSF.
    pub amplitude: f64,
    /// Background counts per pixel.
    pub background: f64,
}

impl FrameParams {
    /// Names of the flat entries.
    pub const NAMES: [&'static str; 4] = ["cx_px", "cy_px", "amplitude", "background"];
    /// Flat view.
    pub fn to_array(&self) -> [f64; 4] {
        [self.cx_px, self.cy_px, self.amplitude, self.background]
    }
    /// From a flat view.
    pub fn from_array(a: [f64; 4]) -> Self {
        Self {
            cx_px: a[0],
            cy_px: a[1],
            amplitude: a[2],
            background: a[3],
        }
    }
}

/// A spectrum: wavelengths (metres) and weights (normalised to sum 1 on construction).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spectrum {
    pub wavelengths_m: Vec<f64>,
    pub weights: Vec<f64>,
}

impl Spectrum {
    /// A single wavelength.
    pub fn mono(wavelength_m: f64) -> Self {
        Self {
            wavelengths_m: vec![wavelength_m],
            weights: vec![1.0],
        }
    }
    /// Several wavelengths with relative weights (normalised here).
    pub fn new(wavelengths_m: Vec<f64>, weights: Vec<f64>) -> Result<Self, ModelError> {
        if wavelengths_m.len() != weights.len() || wavelengths_m.is_empty() {
            return Err(ModelError::Size {
                name: "spectrum weights".into(),
                expected: wavelengths_m.len().max(1),
                got: weights.len(),
            });
        }
        for (i, &l) in wavelengths_m.iter().enumerate() {
            check_positive(&format!("wavelengths_m[{i}]"), l)?;
        }
        let total: f64 = weights.iter().sum();
        for (i, &w) in weights.iter().enumerate() {
            if !(w.is_finite() && w >= 0.0) {
                return Err(ModelError::OutOfRange {
                    name: format!("spectrum weights[{i}]"),
                    got: w,
                    expected: "a finite value >= 0".into(),
                });
            }
        }
        check_positive("sum of spectrum weights", total)?;
        Ok(Self {
            wavelengths_m,
            weights: weights.iter().map(|w| w / total).collect(),
        })
    }
}
