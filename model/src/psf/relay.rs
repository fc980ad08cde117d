//! Level 3: the relay chain, plane by plane, as a reference for level 2.
//!
//! # Propagation (`docs/physics.md#the-optical-layout`)
//! A point source at depth `D_obj` forms in P1 the path `kappa (D_obj - D_rest) |x1|^2 / 2`
//! (about P1's axis), times CP1's clear aperture (soft disk of radius R1) and CP1's profile. The 4f
//! relay L2-SLM-L3 images P1 onto P2 inverted (two forward DFTs give `f(-x)`); the SLM ramp
//! `exp(i 2 pi nu xi)` in between shifts the image by `s = lambda f0 nu`. CP1 is mounted so that its
//! inverted image is `h(x - s)` (its profile is `h(-x1) = -h(x1)`). In P2 the field meets CP2
//! (`-h`), the stop, the static Zernike aberrations and the source's tilt, and the last lens L4
//! takes it to the sensor with exactly the DFT and pixel integration of level 2
//! ([`PupilPsf::psf_from_pupils`]).
//!
//! Nothing here uses the focus map: the Split-Lohmann power, its astigmatism and tilt come from the
//! plates themselves. Level 2 agrees when its `focus_gain_d_per_cpx` is the physical value
//! [`physical_focus_gain`] and `focus_offset_d = D_rest`.
//!
//! # Grids
//! One grid of spacing `dx` (the level-2 pupil spacing) for P1, the SLM and P2, large enough that
//! the shifted CP1 image does not wrap into the stop (`N dx >= R1 + R2 + |s|`), with half-integer
//! sample coordinates so that the stop grid equals level 2's. The inversion of the double DFT is
//! about index 0, so a one-sample ramp restores the half-integer centring. The cubic profile must be
//! sampled without aliasing: a phase step over `0.9 pi` between P1 samples is refused.
//!
//! The DFT realises the ramp's shift exactly when `s / dx` is an integer; otherwise it interpolates
//! the (soft-edged) CP1 image band-limitedly, which differs from level 2's analytic shift by a
//! ringing at the aperture edge (see the level-2 comparison test).
//!
//! Monochromatic (the first band of the level-2 model); forward only (a validation tool).

use super::pupil::{soft_disk, PupilPsf};
use super::PsfModel;
use crate::error::ModelError;
use crate::params::{Frame, SystemParams, View};
use crate::zernike::Zernike;
use num_complex::Complex64;
use rustfft::FftPlanner;
use std::f64::consts::{FRAC_PI_4, PI, SQRT_2};

/// The physical ramp-to-dioptre gain of plates of constant `c0_m2` rotated by `psi` (design
/// wavelength): `3 sqrt2 lambda f0 cos(psi) / (kappa C0 p_slm)`.
pub fn physical_focus_gain(optics: &crate::OpticsConfig, c0_m2: f64, psi: f64) -> f64 {
    3.0 * SQRT_2 * optics.wavelength_m * optics.relay_focal_m * psi.cos()
        / (optics.defocus_scale() * c0_m2 * optics.slm_pitch_m)
}

/// The level-3 relay-chain model (built on a level-2 model for its grids and last propagation).
pub struct RelayChain<'a> {
    level2: &'a PupilPsf,
    zern: Vec<Zernike>,
}

impl<'a> RelayChain<'a> {
    /// A relay chain sharing `level2`'s optics, pupil grid, Zernike list, DFT and crop.
    pub fn new(level2: &'a PupilPsf) -> Result<Self, ModelError> {
        let zern = level2
            .noll()
            .iter()
            .map(|&j| Zernike::new(j))
            .collect::<Result<_, _>>()?;
        Ok(Self { level2, zern })
    }

    /// The PSF on the crop, propagated plane by plane. `sys.focus_gain_d_per_cpx` is ignored.
    pub fn psf(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
    ) -> Result<Vec<f64>, ModelError> {
        let l2 = self.level2;
        sys.validate(l2.n_zernike())?;
        let o = *l2.optics();
        let sampling = *l2.sampling();
        let n2 = sampling.pupil_n;
        let dx = l2.dx_m();
        let lambda = o.wavelength_m;
        let k = 2.0 * PI / lambda;
        let s = o.shift_m(frame.ramp_cycles_per_px, lambda);
        let r1 = sys.cp1_radius_m;
        let r2 = o.stop_radius_m;
        let need = ((r1 + r2 + s.abs()) / dx).ceil() as usize + 8;
        let n = need.max(n2 + 8).div_ceil(16) * 16;
        let theta = FRAC_PI_4 - sys.plate_rotation_rad;
        let (st, ct) = theta.sin_cos();
        let cubic = |x: f64, y: f64| {
            let xp = ct * x + st * y;
            let yp = -st * x + ct * y;
            (xp * xp * xp + yp * yp * yp) / sys.c0_m2
        };
        let coord = |j: usize| {
            let m = if j < n / 2 {
                j as f64
            } else {
                j as f64 - n as f64
            };
            (m + 0.5) * dx
        };
        let kappa = o.defocus_scale();
        let d_rest = sys.focus_offset_d;
        // P1: defocus about P1's axis, CP1 aperture and profile -h.
        let mut field = vec![Complex64::default(); n * n];
        let mut phase = vec![f64::NAN; n * n];
        for jy in 0..n {
            let y = coord(jy);
            for jx in 0..n {
                let x = coord(jx);
                let a = soft_disk((x * x + y * y).sqrt(), r1, dx);
                if a <= 0.0 {
                    continue;
                }
                let w = 0.5 * kappa * (frame.object_d - d_rest) * (x * x + y * y) - cubic(x, y);
                phase[jy * n + jx] = k * w;
                field[jy * n + jx] = Complex64::from_polar(a, k * w);
            }
        }
        // Sampling guard on the P1 phase.
        let mut max_step: f64 = 0.0;
        for jy in 0..n {
            for jx in 0..n {
                let p = phase[jy * n + jx];
                if p.is_nan() {
                    continue;
                }
                let right = phase[jy * n + (jx + 1) % n];
                let down = phase[((jy + 1) % n) * n + jx];
                if !right.is_nan() && jx + 1 < n {
                    max_step = max_step.max((right - p).abs());
                }
                if !down.is_nan() && jy + 1 < n {
                    max_step = max_step.max((down - p).abs());
                }
            }
        }
        if max_step > 0.9 * PI {
            return Err(ModelError::Aliasing {
                what: "phase step between P1 samples (cubic plate and defocus), radians".into(),
                got: max_step,
                expected: format!("<= {:.3} (0.9 pi)", 0.9 * PI),
                hint: "raise pupil_n: the cubic profile needs finer sampling".into(),
            });
        }
        let mut planner = FftPlanner::<f64>::new();
        let fft = planner.plan_fft_forward(n);
        let fft2 = |f: &mut Vec<Complex64>| {
            for row in f.chunks_mut(n) {
                fft.process(row);
            }
            let mut col = vec![Complex64::default(); n];
            for jx in 0..n {
                for jy in 0..n {
                    col[jy] = f[jy * n + jx];
                }
                fft.process(&mut col);
                for jy in 0..n {
                    f[jy * n + jx] = col[jy];
                }
            }
        };
        fft2(&mut field);
        // SLM plane: the ramp along y (shift s) and the one-sample re-centring on both axes.
        let a_y = s / dx - 1.0;
        let a_x = -1.0;
        for ky in 0..n {
            let kys = if ky < n / 2 {
                ky as f64
            } else {
                ky as f64 - n as f64
            };
            for kx in 0..n {
                let ph = 2.0 * PI * (kys * a_y + kx as f64 * a_x) / n as f64;
                field[ky * n + kx] *= Complex64::from_polar(1.0, ph);
            }
        }
        fft2(&mut field);
        let scale = 1.0 / (n * n) as f64;
        // P2: CP2, stop, Zernikes, source tilt, dual-pixel half; cut to the level-2 pupil grid.
        let p = o.camera_pitch_m;
        let cx0 = (sampling.crop_cols as f64 - 1.0) / 2.0;
        let cy0 = (sampling.crop_rows as f64 - 1.0) / 2.0;
        let ux = p * (centre_px[0] - cx0) / o.relay_focal_m;
        let uy = p * (centre_px[1] - cy0) / o.relay_focal_m;
        let mut pupil = vec![Complex64::default(); n2 * n2];
        for iy in 0..n2 {
            let jy = (iy as i64 - (n2 / 2) as i64).rem_euclid(n as i64) as usize;
            let y = coord(jy);
            for ix in 0..n2 {
                let jx = (ix as i64 - (n2 / 2) as i64).rem_euclid(n as i64) as usize;
                let x = coord(jx);
                let stop = soft_disk((x * x + y * y).sqrt(), r2, dx);
                let view = match frame.view {
                    View::Full => 1.0,
                    View::Left => (0.5 - x / dx).clamp(0.0, 1.0),
                    View::Right => (0.5 + x / dx).clamp(0.0, 1.0),
                };
                if stop * view <= 0.0 {
                    continue;
                }
                let mut wz = 0.0;
                for (z, c) in self.zern.iter().zip(&sys.zernike_waves) {
                    wz += c * z.eval(x / r2, y / r2);
                }
                let w = -cubic(x, y) + wz * o.wavelength_m + ux * x + uy * y;
                pupil[iy * n2 + ix] =
                    field[jy * n + jx] * scale * Complex64::from_polar(stop * view, k * w);
            }
        }
        l2.psf_from_pupils(&[pupil])
    }
}
