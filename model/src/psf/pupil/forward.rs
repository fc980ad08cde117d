//! The forward pass, its adjoint ([`PsfModel`] for [`PupilPsf`]), the pixel integration and the
//! aliasing guard; the trace and fine-intensity views.

use super::state::{Band, BandState, PupilPsf, PupilTrace, PupilWorkspace};
use crate::config::OpticsConfig;
use crate::error::ModelError;
use crate::fft2::DftScratch;
use crate::params::{Frame, SystemParams};
use crate::psf::{PsfGrad, PsfModel};
use num_complex::Complex64;
use std::f64::consts::{PI, SQRT_2};

impl PupilPsf {
    pub(super) fn check(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre: [f64; 2],
    ) -> Result<(), ModelError> {
        crate::psf::check_inputs(sys, self.noll.len(), frame, centre)
    }

    /// Forward pass that also returns every intermediate.
    pub fn trace(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
    ) -> Result<PupilTrace, ModelError> {
        let mut ws = PupilWorkspace::default();
        let psf = self.forward(sys, frame, centre_px, &mut ws)?;
        let mut amplitude = Vec::new();
        let mut phase_rad = Vec::new();
        for st in &ws.bands {
            amplitude.push(st.pupil.iter().map(|p| p.norm()).collect());
            phase_rad.push(st.pupil.iter().map(|p| p.arg()).collect());
        }
        Ok(PupilTrace {
            amplitude,
            phase_rad,
            intensity: ws.bands.iter().map(|b| b.intensity.clone()).collect(),
            fine_shape: self
                .bands
                .iter()
                .map(|b| (b.rows.n_k, b.cols.n_k))
                .collect(),
            psf,
        })
    }

    /// The unpixelated fine-grid intensity of band 0 (rows x cols of the fine window) and the
    /// window's first signed bins; for validation against other levels.
    pub fn fine_intensity(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
    ) -> Result<(Vec<f64>, usize, usize), ModelError> {
        let mut ws = PupilWorkspace::default();
        self.forward(sys, frame, centre_px, &mut ws)?;
        Ok((
            ws.bands[0].intensity.clone(),
            self.bands[0].rows.n_k,
            self.bands[0].cols.n_k,
        ))
    }

    /// Pixel-integrate a fine intensity window of band `b`, adding `weight *` into `out`.
    pub(super) fn integrate(
        &self,
        b: &Band,
        intensity: &[f64],
        weight: f64,
        out: &mut [f64],
        tmp: &mut Vec<f64>,
    ) {
        let nkx = b.cols.n_k;
        let rows = self.sampling.crop_rows;
        let cols = self.sampling.crop_cols;
        tmp.clear();
        tmp.resize(rows * nkx, 0.0);
        for (r, (k0, w)) in b.rows.taps.iter().enumerate() {
            let t = &mut tmp[r * nkx..(r + 1) * nkx];
            for (i, wi) in w.iter().enumerate() {
                let src = &intensity[(k0 + i) * nkx..(k0 + i + 1) * nkx];
                for (tv, sv) in t.iter_mut().zip(src) {
                    *tv += wi * sv;
                }
            }
        }
        for r in 0..rows {
            let t = &tmp[r * nkx..(r + 1) * nkx];
            for (c, (k0, w)) in b.cols.taps.iter().enumerate() {
                let mut acc = 0.0;
                for (i, wi) in w.iter().enumerate() {
                    acc += wi * t[k0 + i];
                }
                out[r * cols + c] += weight * acc;
            }
        }
    }

    /// Adjoint of [`PupilPsf::integrate`]: `g_fine = weight * Wy^T g Wx`.
    pub(super) fn integrate_adjoint(
        &self,
        b: &Band,
        g: &[f64],
        weight: f64,
        g_fine: &mut [f64],
        tmp: &mut Vec<f64>,
    ) {
        let nkx = b.cols.n_k;
        let rows = self.sampling.crop_rows;
        let cols = self.sampling.crop_cols;
        tmp.clear();
        tmp.resize(rows * nkx, 0.0);
        for r in 0..rows {
            let t = &mut tmp[r * nkx..(r + 1) * nkx];
            for (c, (k0, w)) in b.cols.taps.iter().enumerate() {
                let gv = weight * g[r * cols + c];
                for (i, wi) in w.iter().enumerate() {
                    t[k0 + i] += wi * gv;
                }
            }
        }
        g_fine.fill(0.0);
        for (r, (k0, w)) in b.rows.taps.iter().enumerate() {
            let t = &tmp[r * nkx..(r + 1) * nkx];
            for (i, wi) in w.iter().enumerate() {
                let dst = &mut g_fine[(k0 + i) * nkx..(k0 + i + 1) * nkx];
                for (dv, tv) in dst.iter_mut().zip(t) {
                    *dv += wi * tv;
                }
            }
        }
    }

    /// Pixelated PSF of given pupil fields (one per band, row-major `pupil_n^2`, in the same
    /// normalisation as [`PsfModel::forward`]'s pupil), by the same DFT and pixel integration.
    /// Used by the relay chain (level 3) to share the last propagation exactly.
    pub fn psf_from_pupils(&self, pupils: &[Vec<Complex64>]) -> Result<Vec<f64>, ModelError> {
        if pupils.len() != self.bands.len() {
            return Err(ModelError::Size {
                name: "pupil fields (one per band)".into(),
                expected: self.bands.len(),
                got: pupils.len(),
            });
        }
        let (rows, cols) = self.crop();
        let mut psf = vec![0.0; rows * cols];
        let mut scratch = DftScratch::default();
        let mut tmp = Vec::new();
        for (b, pupil) in self.bands.iter().zip(pupils) {
            let n2 = self.sampling.pupil_n * self.sampling.pupil_n;
            if pupil.len() != n2 {
                return Err(ModelError::Size {
                    name: "pupil field".into(),
                    expected: n2,
                    got: pupil.len(),
                });
            }
            let mut field = vec![Complex64::default(); b.rows.n_k * b.cols.n_k];
            self.dft
                .forward(pupil, &b.row_bins, &b.col_bins, &mut field, &mut scratch);
            let intensity: Vec<f64> = field.iter().map(|e| e.norm_sqr() * self.norm).collect();
            self.integrate(b, &intensity, b.weight, &mut psf, &mut tmp);
        }
        Ok(psf)
    }

    /// Pupil sample coordinates (x = column, y = row), metres, and the stop amplitude.
    pub fn pupil_grid(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.xs, &self.ys, &self.a_stop)
    }

    /// Check the sampled phase for rays that would wrap into the crop (support-ordered phase
    /// and amplitude).
    pub(super) fn guard(&self, b: &Band, phase: &[f64], amp: &[f64]) -> Result<(), ModelError> {
        let mut max = [0.0f64; 2];
        for k in 0..phase.len() {
            if amp[k] <= 0.0 {
                continue;
            }
            let r = self.right[k];
            if r != usize::MAX && amp[r] > 0.0 {
                max[0] = max[0].max((phase[r] - phase[k]).abs());
            }
            let d = self.down[k];
            if d != usize::MAX && amp[d] > 0.0 {
                max[1] = max[1].max((phase[d] - phase[k]).abs());
            }
        }
        for axis in 0..2 {
            if max[axis] > b.max_step[axis] {
                let land = max[axis] / (2.0 * PI) * b.fov_px[axis];
                let limit = b.max_step[axis] / (2.0 * PI) * b.fov_px[axis];
                return Err(ModelError::Aliasing {
                    what: format!(
                        "ray landing distance along {} at {:.0} nm (px from crop centre)",
                        if axis == 0 { "x" } else { "y" },
                        b.lambda * 1e9
                    ),
                    got: land,
                    expected: format!("<= {limit:.1} px, beyond which the DFT wraps rays into the crop"),
                    hint: "reduce the defocus or source offset, or raise pupil_n (with fft_n = 2 pupil_n)"
                        .into(),
                });
            }
        }
        Ok(())
    }
}

impl PsfModel for PupilPsf {
    type Workspace = PupilWorkspace;

    fn name(&self) -> &'static str {
        "pupil"
    }
    fn crop(&self) -> (usize, usize) {
        (self.sampling.crop_rows, self.sampling.crop_cols)
    }
    fn n_zernike(&self) -> usize {
        self.noll.len()
    }
    fn noll(&self) -> &[usize] {
        &self.noll
    }

    fn forward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
    ) -> Result<Vec<f64>, ModelError> {
        self.check(sys, frame, centre_px)?;
        let n = self.sampling.pupil_n;
        let ns = self.support.len();
        let (rows, cols) = self.crop();
        let mut psf = vec![0.0; rows * cols];
        ws.bands.resize(self.bands.len(), BandState::default());
        self.zernike_path(sys, &mut ws.zpath);
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let st = &mut ws.bands[bi];
            for v in [
                &mut st.amp,
                &mut st.da,
                &mut st.phase,
                &mut st.re,
                &mut st.im,
            ] {
                v.resize(ns, 0.0);
            }
            st.edge.clear();
            self.fill_band(st, &g, sys, frame, &ws.zpath);
            // Only support entries are ever written, so the rest stays zero across calls.
            st.pupil.resize(n * n, Complex64::default());
            for (k, &i) in self.support.iter().enumerate() {
                st.pupil[i] = Complex64::new(st.re[k], st.im[k]);
            }
            self.guard(b, &st.phase, &st.amp)?;
            let nf = b.rows.n_k * b.cols.n_k;
            st.field.resize(nf, Complex64::default());
            self.dft.forward(
                &st.pupil,
                &b.row_bins,
                &b.col_bins,
                &mut st.field,
                &mut ws.dft,
            );
            st.intensity.clear();
            st.intensity
                .extend(st.field.iter().map(|e| e.norm_sqr() * self.norm));
            self.integrate(b, &st.intensity, b.weight, &mut psf, &mut ws.tmp);
        }
        Ok(psf)
    }

    fn backward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
        cotangent: &[f64],
    ) -> PsfGrad {
        let n = self.sampling.pupil_n;
        let mut grad = sys.zeros_like();
        let mut centre = [0.0; 2];

        let o = &self.optics;
        let kappa = o.defocus_scale();
        let mut g_fine = Vec::new();
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let nf = b.rows.n_k * b.cols.n_k;
            g_fine.resize(nf, 0.0);
            self.integrate_adjoint(b, cotangent, b.weight, &mut g_fine, &mut ws.tmp);
            let st = &ws.bands[bi];
            ws.g_field.clear();
            ws.g_field.extend(
                st.field
                    .iter()
                    .zip(&g_fine)
                    .map(|(e, gi)| e * (2.0 * gi * self.norm)),
            );
            ws.grad_pupil.resize(n * n, Complex64::default());
            self.dft.adjoint(
                &ws.g_field,
                &b.row_bins,
                &b.col_bins,
                &mut ws.grad_pupil,
                &mut ws.dft,
            );
            let st = &ws.bands[bi];
            // dL/dW per support sample: k Im(g_P conj(P)).
            self.phase_gradient(&ws.grad_pupil, st, g.k_phase, &mut ws.gw);
            // CP1 radius: dL/dA = Re(conj(g_P) e^{i phi}) on the soft edge.
            for &k in &st.edge {
                let gp = ws.grad_pupil[self.support[k]];
                let a = st.amp[k];
                grad.cp1_radius_m += (gp.re * st.re[k] + gp.im * st.im[k]) / a * st.da[k];
            }
            // Moments of dL/dW: every non-Zernike parameter enters W as a quadratic polynomial.
            let [mx, my, mxx, myy, mxy] = self.moments_dispatch(&ws.gw);
            let c2 = g.ct * g.ct - g.st * g.st;
            let s2 = 2.0 * g.st * g.ct;
            let q = c2 * (mxx - myy) + 2.0 * s2 * mxy; // sum gw (x'^2 - y'^2)
            let xp = g.ct * mx + g.st * my; // sum gw x'
            let yp = -g.st * mx + g.ct * my; // sum gw y'
            let pxy = -0.5 * s2 * (mxx - myy) + c2 * mxy; // sum gw x' y'
            let a_half = 0.5 * (g.spx - g.spy);
            let c0 = sys.c0_m2;
            let bracket = a_half * q - g.spx * g.spx * xp - g.spy * g.spy * yp;
            grad.c0_m2 += (3.0 / (c0 * c0)) * bracket;
            let dt1 = 0.5 * (g.spx + g.spy) * q + 4.0 * a_half * pxy;
            let dt2 = -2.0 * g.spx * g.spy * xp - g.spx * g.spx * yp;
            let dt3 = 2.0 * g.spx * g.spy * yp + g.spy * g.spy * xp;
            grad.plate_rotation_rad += (3.0 / c0) * (dt1 + dt2 + dt3);
            let r2m = mxx + myy;
            grad.focus_offset_d += -0.5 * kappa * r2m + kappa * g.s * my;
            grad.focus_gain_d_per_cpx += -0.5 * kappa * r2m * g.ramp_gain_factor;
            centre[0] += mx * o.camera_pitch_m / o.relay_focal_m;
            centre[1] += my * o.camera_pitch_m / o.relay_focal_m;
            self.zernike_grads(&ws.gw, o.wavelength_m, &mut grad.zernike_waves);
        }
        PsfGrad {
            system: grad,
            centre,
        }
    }
}

/// Power of the Split-Lohmann lens for a diagonal ramp, P2 space, dioptres (3 sqrt2 |s| / C0).
pub fn split_lohmann_power_d(optics: &OpticsConfig, ramp_cycles_per_px: f64) -> f64 {
    3.0 * SQRT_2 * optics.shift_m(ramp_cycles_per_px, optics.wavelength_m) / optics.c0_m2
}
