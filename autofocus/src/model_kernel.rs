//! The optical model's PSFs as simulator kernels: level 1 (geometric rays), level 2 (pupil /
//! Fraunhofer) and level 3 (relay chain) behind [`BlurKernel`] (`svaf-calib evaluate` section
//! 6, `docs/evaluation.md`; the levels: `docs/physics.md`, "Model levels").
//!
//! # Mapping
//! The simulator asks for a kernel by signed defocus `D - F` (dioptres) and ramp `nu`. The
//! model takes a frame: the object depth and the ramp. The focus of ramp `nu` is
//! `F = focus_offset_d + gain nu`, so the frame's object depth is `F + (D - F)`. The gain is the
//! *physical* gain of the plates ([`svaf_model::psf::relay::physical_focus_gain`]), which level 3
//! obeys by construction; [`ModelKernel::calibration`] gives the simulator the same map, so all
//! three levels see the same focus for the same ramp.
//!
//! The PSF is computed on an odd `crop x crop` grid centred on the source (`centre = (crop -
//! 1) / 2`, so offset `(dx, dy)` is crop pixel `(c + dx, c + dy)`) and energy-normalised (the
//! simulator's convention); [`BlurKernel::throughput`] is the model's aperture throughput.
//!
//! # Failure behaviour
//! A frame the sampling cannot represent (rays wrapping into the crop: too much defocus for
//! `pupil_n`) is a typed error in the model. `BlurKernel::kernel` cannot fail, so the adapter
//! returns an all-zero kernel and records the first error; callers check
//! [`ModelKernel::error`] after simulating. Use [`ModelKernel::check_range`] up front.

use crate::geometric_kernel::GeometricKernel;
use crate::kernel::{BlurKernel, Kernel, PupilPart};
use std::sync::Mutex;
use svaf_calib::calibration::{Calibration, Estimate};
use svaf_model::psf::geometric::GeometricPsf;
use svaf_model::psf::relay::{physical_focus_gain, RelayChain};
use svaf_model::{
    Frame, ModelError, OpticsConfig, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams, View,
};

/// Which model level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    /// Level 1: geometric rays.
    Geometric,
    /// Level 2: pupil function and DFT.
    Pupil,
    /// Level 3: the relay chain plane by plane.
    Relay,
}

impl Level {
    /// Short name.
    pub fn name(&self) -> &'static str {
        match self {
            Level::Geometric => "level 1 geometric",
            Level::Pupil => "level 2 pupil",
            Level::Relay => "level 3 relay chain",
        }
    }
}

/// A model PSF level as a simulator kernel.
pub struct ModelKernel {
    /// The level used.
    pub level: Level,
    optics: OpticsConfig,
    sys: SystemParams,
    crop: usize,
    geometric: GeometricPsf,
    pupil: PupilPsf,
    first_error: Mutex<Option<String>>,
}

impl std::fmt::Debug for ModelKernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ModelKernel")
            .field("level", &self.level)
            .field("crop", &self.crop)
            .finish()
    }
}

fn view(part: PupilPart) -> View {
    match part {
        PupilPart::Full => View::Full,
        PupilPart::Left => View::Left,
        PupilPart::Right => View::Right,
    }
}

impl ModelKernel {
    /// A kernel of `level` for `optics` with system parameters `sys` (no Zernike terms are
    /// used: `sys.zernike_waves` must be empty), `pupil_n` pupil samples and an odd `crop`.
    /// `sys.focus_gain_d_per_cpx` is replaced by the physical gain.
    pub fn new(
        level: Level,
        optics: OpticsConfig,
        mut sys: SystemParams,
        pupil_n: usize,
        crop: usize,
    ) -> Result<Self, ModelError> {
        let crop = crop | 1;
        sys.focus_gain_d_per_cpx = physical_focus_gain(&optics, sys.c0_m2, sys.plate_rotation_rad);
        let sampling = SamplingSpec::new(pupil_n, crop);
        let spectrum = Spectrum::mono(optics.wavelength_m);
        let noll: Vec<usize> = vec![];
        sys.validate(0)?;
        Ok(Self {
            level,
            optics,
            crop,
            geometric: GeometricPsf::new(optics, sampling, spectrum.clone(), &noll)?,
            pupil: PupilPsf::new(optics, sampling, spectrum, &noll)?,
            sys,
            first_error: Mutex::new(None),
        })
    }

    /// The calibration whose ramp-to-focus map matches this kernel (offset and physical gain).
    pub fn calibration(&self) -> Calibration {
        let mut c = Calibration::nominal(self.optics, self.sys.focus_offset_d);
        c.parameters.focus_gain_d_per_cpx = Estimate::exact(self.sys.focus_gain_d_per_cpx);
        c.parameters.c0_m2 = Estimate::exact(self.sys.c0_m2);
        c.parameters.cp1_radius_m = Estimate::exact(self.sys.cp1_radius_m);
        c.parameters.plate_rotation_rad = Estimate::exact(self.sys.plate_rotation_rad);
        c
    }

    /// The model PSF (not normalised) for `defocus_d` at `ramp_cycles_per_px`.
    pub fn psf(
        &self,
        defocus_d: f64,
        ramp_cycles_per_px: f64,
        part: PupilPart,
    ) -> Result<Vec<f64>, ModelError> {
        let focus = self.sys.focus_offset_d + self.sys.focus_gain_d_per_cpx * ramp_cycles_per_px;
        let frame = Frame {
            object_d: focus + defocus_d,
            ramp_cycles_per_px,
            view: view(part),
        };
        let c = (self.crop as f64 - 1.0) / 2.0;
        let centre = [c, c];
        match self.level {
            Level::Geometric => {
                self.geometric
                    .forward(&self.sys, &frame, centre, &mut Default::default())
            }
            Level::Pupil => self
                .pupil
                .forward(&self.sys, &frame, centre, &mut Default::default()),
            Level::Relay => RelayChain::new(&self.pupil)?.psf(&self.sys, &frame, centre),
        }
    }

    /// Compute the kernels at both ends of `[-max_defocus_d, max_defocus_d]` and the given
    /// ramps; returns the first error (model error or light lost outside the crop).
    pub fn check_range(&self, max_defocus_d: f64, ramps: &[f64]) -> Result<(), String> {
        for &r in ramps {
            for d in [-max_defocus_d, 0.0, max_defocus_d] {
                self.kernel(d, r, PupilPart::Full);
                if let Some(e) = self.error() {
                    return Err(e);
                }
            }
        }
        Ok(())
    }

    /// The first error met while producing kernels, if any.
    pub fn error(&self) -> Option<String> {
        self.first_error.lock().expect("poisoned").clone()
    }
}

impl BlurKernel for ModelKernel {
    fn kernel(&self, defocus_d: f64, ramp_cycles_per_px: f64, part: PupilPart) -> Kernel {
        let n = self.crop;
        let half = (n as i64 - 1) / 2;
        let res = self.psf(defocus_d, ramp_cycles_per_px, part).and_then(|p| {
            // Light lost outside the crop would be hidden by the normalisation: refuse.
            let sum: f64 = p.iter().sum();
            let expect = self.throughput(ramp_cycles_per_px)
                * if part == PupilPart::Full { 1.0 } else { 0.5 };
            if sum < 0.95 * expect {
                Err(ModelError::OutOfRange {
                    name: "defocus_d (PSF crop)".into(),
                    got: defocus_d,
                    expected: format!(
                        "a blur inside the {n}x{n} crop (it holds {:.3} of the light, \
                             expected {:.3})",
                        sum, expect
                    ),
                })
            } else {
                Ok(p)
            }
        });
        match res {
            Ok(p) => {
                let full_sum: f64 = match part {
                    PupilPart::Full => p.iter().sum(),
                    // Halves keep their share of the full pupil's light.
                    _ => self
                        .psf(defocus_d, ramp_cycles_per_px, PupilPart::Full)
                        .map(|q| q.iter().sum())
                        .unwrap_or(1.0),
                };
                let s = full_sum.max(1e-300);
                Kernel {
                    width: n,
                    height: n,
                    min_dx: -half,
                    min_dy: -half,
                    data: p.iter().map(|&v| (v.max(0.0) / s) as f32).collect(),
                }
                .trimmed()
            }
            Err(e) => {
                let mut g = self.first_error.lock().expect("poisoned");
                if g.is_none() {
                    *g = Some(format!(
                        "{} at defocus {defocus_d} D, ramp {ramp_cycles_per_px}: {e}",
                        self.level.name()
                    ));
                }
                Kernel {
                    width: 1,
                    height: 1,
                    min_dx: 0,
                    min_dy: 0,
                    data: vec![0.0],
                }
            }
        }
    }
    fn blur_radius_px(&self, defocus_d: f64) -> f64 {
        GeometricKernel::new(self.optics).blur_radius_px(defocus_d)
    }
    fn throughput(&self, ramp_cycles_per_px: f64) -> f64 {
        svaf_model::aperture::throughput(&self.optics, self.sys.cp1_radius_m, ramp_cycles_per_px)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kernel(level: Level) -> ModelKernel {
        let o = OpticsConfig::prototype();
        let sys = SystemParams::nominal(&o, 2.0, 0);
        ModelKernel::new(level, o, sys, 320, 31).unwrap()
    }

    #[test]
    fn levels_agree_on_energy_centre_and_blur_size() {
        let g = GeometricKernel::new(OpticsConfig::prototype());
        for level in [Level::Geometric, Level::Pupil, Level::Relay] {
            let mk = kernel(level);
            for (d, r) in [(0.3, 0.0), (-0.3, 0.05)] {
                let k = mk.kernel(d, r, PupilPart::Full);
                assert!(mk.error().is_none(), "{:?}", mk.error());
                assert!((k.sum() - 1.0).abs() < 1e-4, "{level:?} sum {}", k.sum());
                // Second moment radius against the autofocus geometric kernel's.
                let m2 = |k: &Kernel| {
                    let (cx, cy) = k.centroid();
                    let mut s = 0.0;
                    for j in 0..k.height {
                        for i in 0..k.width {
                            let dx = (i as i64 + k.min_dx) as f64 - cx;
                            let dy = (j as i64 + k.min_dy) as f64 - cy;
                            s += k.data[j * k.width + i] as f64 * (dx * dx + dy * dy);
                        }
                    }
                    (s / k.sum()).sqrt()
                };
                let kg = g.kernel(d, r, PupilPart::Full);
                let (a, b) = (m2(&k), m2(&kg));
                assert!(
                    (a / b - 1.0).abs() < 0.2,
                    "{level:?} d {d}: rms radius {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn a_too_large_defocus_is_recorded_not_hidden() {
        let mk = kernel(Level::Pupil);
        let k = mk.kernel(4.0, 0.0, PupilPart::Full);
        assert_eq!(k.sum(), 0.0);
        assert!(mk.error().is_some());
    }
}
