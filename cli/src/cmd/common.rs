//! Arguments shared by several subcommands.

use clap::Args;
use svaf_model::OpticsConfig;

/// Optical figures: the prototype's by default, each overridable.
#[derive(Args, Debug, Clone)]
pub struct OpticsArgs {
    /// Design wavelength, nm.
    #[arg(long, default_value_t = 530.0, allow_hyphen_values = true)]
    pub wavelength_nm: f64,
    /// Relay focal length f0, mm.
    #[arg(long, default_value_t = 85.0, allow_hyphen_values = true)]
    pub relay_focal_mm: f64,
    /// Objective focal length, mm.
    #[arg(long, default_value_t = 40.0, allow_hyphen_values = true)]
    pub objective_focal_mm: f64,
    /// Cubic constant C0, m^2.
    #[arg(long, default_value_t = 1.9337e-2, allow_hyphen_values = true)]
    pub c0_m2: f64,
    /// Stop radius R2, mm.
    #[arg(long, default_value_t = 6.25, allow_hyphen_values = true)]
    pub stop_radius_mm: f64,
    /// CP1 clear-aperture radius R1 (imaged into P2), mm.
    #[arg(long, default_value_t = 6.25, allow_hyphen_values = true)]
    pub plate_aperture_radius_mm: f64,
    /// Sensor pixel pitch, um.
    #[arg(long, default_value_t = 3.72, allow_hyphen_values = true)]
    pub pixel_pitch_um: f64,
    /// SLM pixel pitch, um.
    #[arg(long, default_value_t = 3.74, allow_hyphen_values = true)]
    pub slm_pitch_um: f64,
}

impl OpticsArgs {
    /// The optics figures in SI units, validated.
    pub fn optics(&self) -> anyhow::Result<OpticsConfig> {
        let o = OpticsConfig {
            wavelength_m: self.wavelength_nm * 1e-9,
            relay_focal_m: self.relay_focal_mm * 1e-3,
            objective_focal_m: self.objective_focal_mm * 1e-3,
            stop_radius_m: self.stop_radius_mm * 1e-3,
            plate_aperture_radius_m: self.plate_aperture_radius_mm * 1e-3,
            c0_m2: self.c0_m2,
            camera_pitch_m: self.pixel_pitch_um * 1e-6,
            slm_pitch_m: self.slm_pitch_um * 1e-6,
        };
        o.validate()?;
        Ok(o)
    }
}
