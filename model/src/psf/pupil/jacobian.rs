//! The PSF Jacobian by forward mode: the fused pass, its quadratic columns and the slow twin.

use super::state::{
    bin_runs, Band, CubicTerms, FrameGeom, JacScratch, PupilPsf, PupilWorkspace, JAC_BATCH, N_MONO,
};
use crate::error::ModelError;
use crate::params::{Frame, SystemParams};
use crate::psf::PsfModel;
#[cfg(target_arch = "x86_64")]
use crate::simd;
use num_complex::Complex64;

impl PupilPsf {
    /// Forward pass and the Jacobian of the PSF by forward mode (one pruned DFT per column):
    /// `d psf / d theta` for every system parameter in [`SystemParams::names`] order, then
    /// `cx_px`, `cy_px`. Each column is row-major `rows x cols`. Used by Gauss-Newton-type solvers
    /// and the Fisher information; tested against the backward pass (`J^T u`) and against
    /// [`PupilPsf::psf_jacobian_reference`]. Runs [`PupilPsf::psf_jacobian_into`].
    ///
    /// Errors: as [`PsfModel::forward`].
    pub fn psf_jacobian(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
    ) -> Result<(Vec<f64>, Vec<Vec<f64>>), ModelError> {
        let mut flat = Vec::new();
        let psf = self.psf_jacobian_into(sys, frame, centre_px, ws, &mut flat)?;
        let npx = psf.len();
        Ok((psf, flat.chunks_exact(npx).map(|c| c.to_vec()).collect()))
    }

    /// Number of Jacobian columns: the system parameters, then `cx_px`, `cy_px`.
    pub fn n_jacobian_columns(&self) -> usize {
        crate::params::N_SYSTEM_SCALARS + self.noll.len() + 2
    }

    /// [`PupilPsf::psf_jacobian`] into a caller-owned buffer: `jac` is resized to
    /// [`PupilPsf::n_jacobian_columns`]` x rows x cols`, column `c` (same order) at
    /// `jac[c * rows * cols..]`, each row-major. Returns the PSF.
    ///
    /// The fused pass: per column, the support-ordered pupil derivative goes through the row
    /// FFTs (only rows with support, batched, keeping the needed output bins, stored transposed)
    /// and the column FFTs (batched); each transformed column is turned into the intensity
    /// derivative `2 Re(conj(E) dE)` and integrated over the pixel rows while it is in cache,
    /// then the pixel columns. Same transforms, products and summation order as
    /// [`PupilPsf::psf_jacobian_reference`] (the slow twin, tested against it), without the
    /// full `pupil_n^2` scatter, the strided column gathers and the fine-grid temporaries.
    ///
    /// Errors: as [`PsfModel::forward`].
    pub fn psf_jacobian_into(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
        jac: &mut Vec<f64>,
    ) -> Result<Vec<f64>, ModelError> {
        let psf = self.forward(sys, frame, centre_px, ws)?;
        let ns = self.support.len();
        let (rows, cols) = self.crop();
        let npx = rows * cols;
        let ncol = self.n_jacobian_columns();
        jac.clear();
        jac.resize(ncol * npx, 0.0);
        let js = &mut ws.jac;
        js.dw.resize(ns, 0.0);
        js.dp.resize(ns, Complex64::default());
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let st = &ws.bands[bi];
            let (nr, nc) = (b.rows.n_k, b.cols.n_k);
            js.field_t.resize(nr * nc, Complex64::default());
            for r in 0..nr {
                for c in 0..nc {
                    js.field_t[c * nr + r] = st.field[r * nc + c];
                }
            }
            // The quadratic columns: combinations of the monomials' columns.
            let quad = self.quadratic_columns(&g, sys);
            let mut mono = std::mem::take(&mut js.mono);
            mono.clear();
            mono.resize(N_MONO * npx, 0.0);
            for (mi, out) in mono.chunks_exact_mut(npx).enumerate() {
                let md = &self.mono[mi * ns..(mi + 1) * ns];
                for (k, d) in js.dp.iter_mut().enumerate() {
                    let f = g.k_phase * md[k];
                    *d = Complex64::new(-st.im[k] * f, st.re[k] * f);
                }
                self.jac_column(b, js, out);
            }
            for (col, a) in &quad {
                let out = &mut jac[col * npx..(col + 1) * npx];
                for (px, o) in out.iter_mut().enumerate() {
                    let mut v = 0.0;
                    for (m, am) in a.iter().enumerate() {
                        v += am * mono[m * npx + px];
                    }
                    *o += v;
                }
            }
            js.mono = mono;
            for col in 0..ncol {
                if quad.iter().any(|(c, _)| *c == col) {
                    continue;
                }
                if col == 4 {
                    // CP1 radius: only the soft edge moves the amplitude.
                    js.dp.fill(Complex64::default());
                    for &k in &st.edge {
                        let a = st.amp[k];
                        js.dp[k] = Complex64::new(st.re[k], st.im[k]) * (st.da[k] / a);
                    }
                } else {
                    self.jac_dw(col, &g, sys, &mut js.dw);
                    for (k, d) in js.dp.iter_mut().enumerate() {
                        // dP = i k dW P
                        let f = g.k_phase * js.dw[k];
                        *d = Complex64::new(-st.im[k] * f, st.re[k] * f);
                    }
                }
                self.jac_column(b, js, &mut jac[col * npx..(col + 1) * npx]);
            }
        }
        Ok(psf)
    }

    /// The Jacobian columns whose `dW / d theta` ([`PupilPsf::jac_dw`]) is a quadratic
    /// polynomial in the pupil coordinates: C0, the focus offset and gain, the plate rotation, the
    /// source centre and the Zernike terms of radial order up to 2; each with its coefficients
    /// on `u, v, u^2, u v, v^2` (`(u, v) = (x, y) / R_stop`, the constant dropped: it does not
    /// change the intensity). Tested against `jac_dw` sample by sample.
    pub(super) fn quadratic_columns(
        &self,
        g: &FrameGeom,
        sys: &SystemParams,
    ) -> Vec<(usize, [f64; 5])> {
        let o = &self.optics;
        let kappa = o.defocus_scale();
        let ncol = self.n_jacobian_columns();
        let c0 = sys.c0_m2;
        let CubicTerms {
            k3,
            a_half,
            c2,
            s2,
            lxr,
            lyr,
        } = g.cubic_terms(c0);
        let r = o.stop_radius_m;
        // [x, y, x^2, x y, y^2] in metres, then scaled to (u, v).
        let norm = |a: [f64; 5]| [a[0] * r, a[1] * r, a[2] * r * r, a[3] * r * r, a[4] * r * r];
        let mut out = Vec::with_capacity(8);
        let q = k3 * a_half / c0;
        out.push((
            0,
            norm([-lxr / c0, -lyr / c0, -q * c2, -2.0 * q * s2, q * c2]),
        ));
        out.push((1, norm([0.0, kappa * g.s, -0.5 * kappa, 0.0, -0.5 * kappa])));
        let gk = -0.5 * kappa * g.ramp_gain_factor;
        out.push((2, norm([0.0, 0.0, gk, 0.0, gk])));
        let f = 3.0 / c0;
        let h = 0.5 * (g.spx + g.spy);
        let ax = -2.0 * g.spx * g.spy + g.spy * g.spy; // coefficient of x'
        let ay = -g.spx * g.spx + 2.0 * g.spx * g.spy; // coefficient of y'
        out.push((
            3,
            norm([
                f * (ax * g.ct - ay * g.st),
                f * (ax * g.st + ay * g.ct),
                f * (h * c2 - 2.0 * a_half * s2),
                f * (2.0 * h * s2 + 4.0 * a_half * c2),
                f * (-h * c2 + 2.0 * a_half * s2),
            ]),
        ));
        for (j, zq) in self.zquad.iter().enumerate() {
            if let Some(a) = zq {
                out.push((5 + j, a.map(|v| v * o.wavelength_m)));
            }
        }
        let t = o.camera_pitch_m / o.relay_focal_m;
        out.push((ncol - 2, norm([t, 0.0, 0.0, 0.0, 0.0])));
        out.push((ncol - 1, norm([0.0, t, 0.0, 0.0, 0.0])));
        out
    }

    /// `dW / d theta` (metres per unit) of Jacobian column `col` (not the CP1 radius) on the
    /// support, with the expressions of [`PupilPsf::psf_jacobian_reference`].
    pub(super) fn jac_dw(&self, col: usize, g: &FrameGeom, sys: &SystemParams, dw: &mut [f64]) {
        let o = &self.optics;
        let kappa = o.defocus_scale();
        let ncol = self.n_jacobian_columns();
        let c0 = sys.c0_m2;
        let CubicTerms {
            k3,
            a_half,
            c2,
            s2,
            lxr,
            lyr,
        } = g.cubic_terms(c0);
        let (sx, sy, sr2) = (&self.sx, &self.sy, &self.sr2);
        let ns = self.support.len();
        match col {
            0 => {
                for k in 0..ns {
                    let (x, y) = (sx[k], sy[k]);
                    dw[k] = -(k3 * a_half * (c2 * (x * x - y * y) + 2.0 * s2 * x * y)
                        + lxr * x
                        + lyr * y)
                        / c0;
                }
            }
            1 => {
                for k in 0..ns {
                    dw[k] = -0.5 * kappa * sr2[k] + kappa * g.s * sy[k];
                }
            }
            2 => {
                for k in 0..ns {
                    dw[k] = -0.5 * kappa * sr2[k] * g.ramp_gain_factor;
                }
            }
            3 => {
                for k in 0..ns {
                    let (x, y) = (sx[k], sy[k]);
                    let xp = g.ct * x + g.st * y;
                    let yp = -g.st * x + g.ct * y;
                    let dt1 = 0.5 * (g.spx + g.spy) * (xp * xp - yp * yp) + a_half * 4.0 * xp * yp;
                    let dt2 = -2.0 * g.spx * g.spy * xp - g.spx * g.spx * yp;
                    let dt3 = 2.0 * g.spx * g.spy * yp + g.spy * g.spy * xp;
                    dw[k] = (3.0 / c0) * (dt1 + dt2 + dt3);
                }
            }
            c if c < ncol - 2 => {
                let z = &self.basis[(c - 5) * ns..(c - 4) * ns];
                for k in 0..ns {
                    dw[k] = z[k] * o.wavelength_m;
                }
            }
            c if c == ncol - 2 => {
                for k in 0..ns {
                    dw[k] = o.camera_pitch_m * sx[k] / o.relay_focal_m;
                }
            }
            _ => {
                for k in 0..ns {
                    dw[k] = o.camera_pitch_m * sy[k] / o.relay_focal_m;
                }
            }
        }
    }

    /// One Jacobian column of band `b` from the support-ordered pupil derivative `js.dp` and the
    /// transposed field `js.field_t`: adds `weight * Wy dI Wx^T` into `out` (row-major crop).
    /// Compiled for AVX2+FMA (used when [`crate::simd::avx2`] allows it) and for the baseline;
    /// no fused multiply-adds either way (the same products and sums as the reference).
    pub(super) fn jac_column(&self, b: &Band, js: &mut JacScratch, out: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx2() {
                // SAFETY: `simd::avx2()` implies AVX2 and FMA on this processor.
                unsafe { self.jac_column_avx2(b, js, out) };
                return;
            }
        }
        self.jac_column_impl(b, js, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn jac_column_avx2(&self, b: &Band, js: &mut JacScratch, out: &mut [f64]) {
        self.jac_column_impl(b, js, out)
    }

    #[inline(always)]
    pub(super) fn jac_column_impl(&self, b: &Band, js: &mut JacScratch, out: &mut [f64]) {
        const B: usize = JAC_BATCH;
        let n = self.sampling.pupil_n;
        let m = self.sampling.fft_n;
        let (nr, nc) = (b.rows.n_k, b.cols.n_k);
        let (rows, cols) = self.crop();
        js.lines.resize(B * m, Complex64::default());
        js.fft.resize(self.jfft.scratch_len, Complex64::default());
        // Row transforms at the needed columns, row-major `mid[iy * nc + c]`; rows without
        // support are never written and stay zero.
        js.mid.resize(n * nc, Complex64::default());
        let zero = Complex64::default();
        let col_runs = bin_runs(b.col_bins[0], nc, m);
        for chunk in self.runs.chunks(B) {
            let lines = &mut js.lines[..chunk.len() * m];
            for (l, (_, row)) in chunk.iter().enumerate() {
                // The runs, and zeros around them (the support's runs are in column order).
                let line = &mut lines[l * m..(l + 1) * m];
                let mut end = 0;
                for &[k0, len, ix0] in row {
                    line[end..ix0].fill(zero);
                    line[ix0..ix0 + len].copy_from_slice(&js.dp[k0..k0 + len]);
                    end = ix0 + len;
                }
                line[end..].fill(zero);
            }
            self.jfft.fft.process_with_scratch(lines, &mut js.fft);
            for (l, (iy, _)) in chunk.iter().enumerate() {
                let mut c = iy * nc;
                for &(k, len) in &col_runs {
                    js.mid[c..c + len].copy_from_slice(&lines[l * m + k..l * m + k + len]);
                    c += len;
                }
            }
        }
        // Column transforms (B per call); the intensity derivative of the B fine columns
        // (interleaved, `di[r * B + l]`) and their integration over pixel rows into the
        // transposed window `tmp[c * rows + r]`.
        let row_runs = bin_runs(b.row_bins[0], nr, m);
        js.di.resize(nr * B, 0.0);
        js.tmp.resize(nc * rows, 0.0);
        let mut c0 = 0;
        while c0 < nc {
            let nb = B.min(nc - c0);
            let lines = &mut js.lines[..nb * m];
            for l in 0..nb {
                lines[l * m + n..(l + 1) * m].fill(zero);
            }
            for iy in 0..n {
                let src = &js.mid[iy * nc + c0..iy * nc + c0 + nb];
                for (l, v) in src.iter().enumerate() {
                    lines[l * m + iy] = *v;
                }
            }
            self.jfft.fft.process_with_scratch(lines, &mut js.fft);
            for l in 0..nb {
                let line = &lines[l * m..(l + 1) * m];
                let e = &js.field_t[(c0 + l) * nr..(c0 + l + 1) * nr];
                let mut r = 0;
                for &(k, len) in &row_runs {
                    for ((o, e), d) in js.di[r * B + l..]
                        .iter_mut()
                        .step_by(B)
                        .zip(&e[r..r + len])
                        .zip(&line[k..k + len])
                    {
                        *o = 2.0 * (e.re * d.re + e.im * d.im) * self.norm;
                    }
                    r += len;
                }
            }
            for (r, (k0, w)) in b.jrow_taps.iter().enumerate() {
                let mut acc = [0.0f64; B];
                let di = &js.di[k0 * B..(k0 + w.len()) * B];
                for (wi, d) in w.iter().zip(di.chunks_exact(B)) {
                    for l in 0..B {
                        acc[l] += wi * d[l];
                    }
                }
                for l in 0..nb {
                    js.tmp[(c0 + l) * rows + r] = acc[l];
                }
            }
            c0 += nb;
        }
        // Integration over pixel columns, vectorised over the pixel rows.
        js.acc.resize(rows, 0.0);
        for (c, (k0, w)) in b.jcol_taps.iter().enumerate() {
            js.acc.fill(0.0);
            for (i, wi) in w.iter().enumerate() {
                let src = &js.tmp[(k0 + i) * rows..(k0 + i + 1) * rows];
                for (a, s) in js.acc.iter_mut().zip(src) {
                    *a += wi * s;
                }
            }
            for (r, a) in js.acc.iter().enumerate() {
                out[r * cols + c] += b.weight * a;
            }
        }
    }

    /// The slow twin of [`PupilPsf::psf_jacobian`]: the same forward-mode columns, each through
    /// the general pruned DFT ([`crate::fft2::PrunedDft::forward`]) on the full pupil grid and the general
    /// pixel integration. Kept for the tests.
    ///
    /// Errors: as [`PsfModel::forward`].
    pub fn psf_jacobian_reference(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
    ) -> Result<(Vec<f64>, Vec<Vec<f64>>), ModelError> {
        let psf = self.forward(sys, frame, centre_px, ws)?;
        let n = self.sampling.pupil_n;
        let ns = self.support.len();
        let (rows, cols) = self.crop();
        let nz = self.noll.len();
        let ncol = crate::params::N_SYSTEM_SCALARS + nz + 2;
        let mut jac = vec![vec![0.0; rows * cols]; ncol];
        let o = &self.optics;
        let kappa = o.defocus_scale();
        let mut dw = vec![0.0; ns];
        let mut dp = vec![Complex64::default(); n * n];
        let mut de = Vec::new();
        let mut di = Vec::new();
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let c0 = sys.c0_m2;
            let k3 = -(3.0 / c0);
            let a_half = 0.5 * (g.spx - g.spy);
            let c2 = g.ct * g.ct - g.st * g.st;
            let s2 = 2.0 * g.st * g.ct;
            let lxr = -k3 * (g.spx * g.spx * g.ct - g.spy * g.spy * g.st);
            let lyr = -k3 * (g.spx * g.spx * g.st + g.spy * g.spy * g.ct);
            for col in 0..ncol {
                let st = &ws.bands[bi];
                let is_r1 = col == 4;
                if is_r1 {
                    for &i in &self.support {
                        dp[i] = Complex64::default();
                    }
                    for &k in &st.edge {
                        let a = st.amp[k];
                        let i = self.support[k];
                        dp[i] = Complex64::new(st.re[k], st.im[k]) * (st.da[k] / a);
                    }
                } else {
                    for k in 0..ns {
                        let x = self.sx[k];
                        let y = self.sy[k];
                        dw[k] = match col {
                            0 => {
                                -(k3 * a_half * (c2 * (x * x - y * y) + 2.0 * s2 * x * y)
                                    + lxr * x
                                    + lyr * y)
                                    / c0
                            }
                            1 => -0.5 * kappa * self.sr2[k] + kappa * g.s * y,
                            2 => -0.5 * kappa * self.sr2[k] * g.ramp_gain_factor,
                            3 => {
                                let xp = g.ct * x + g.st * y;
                                let yp = -g.st * x + g.ct * y;
                                let dt1 = 0.5 * (g.spx + g.spy) * (xp * xp - yp * yp)
                                    + a_half * 4.0 * xp * yp;
                                let dt2 = -2.0 * g.spx * g.spy * xp - g.spx * g.spx * yp;
                                let dt3 = 2.0 * g.spx * g.spy * yp + g.spy * g.spy * xp;
                                (3.0 / c0) * (dt1 + dt2 + dt3)
                            }
                            c if c < ncol - 2 => self.basis[(c - 5) * ns + k] * o.wavelength_m,
                            c if c == ncol - 2 => o.camera_pitch_m * x / o.relay_focal_m,
                            _ => o.camera_pitch_m * y / o.relay_focal_m,
                        };
                    }
                    for (k, &i) in self.support.iter().enumerate() {
                        // dP = i k dW P
                        let f = g.k_phase * dw[k];
                        dp[i] = Complex64::new(-st.im[k] * f, st.re[k] * f);
                    }
                }
                de.resize(b.rows.n_k * b.cols.n_k, Complex64::default());
                self.dft
                    .forward(&dp, &b.row_bins, &b.col_bins, &mut de, &mut ws.dft);
                di.clear();
                di.extend(
                    st.field
                        .iter()
                        .zip(&de)
                        .map(|(e, d)| 2.0 * (e.re * d.re + e.im * d.im) * self.norm),
                );
                self.integrate(b, &di, b.weight, &mut jac[col], &mut ws.tmp);
            }
        }
        Ok((psf, jac))
    }
}
