//! The hot loops of the forward and backward passes (amplitude and phase fill, Zernike path,
//! gradient moments and dot products), each with an AVX2+FMA build used when
//! [`crate::simd::avx2`] allows it.

use super::state::{BandState, CubicTerms, FrameGeom, PupilPsf};
use crate::fastmath;
use crate::params::{Frame, SystemParams, View};
#[cfg(target_arch = "x86_64")]
use crate::simd;
use num_complex::Complex64;

impl PupilPsf {
    /// Amplitude, phase and pupil field of one band on the support (the hot loops), compiled twice:
    /// for AVX2+FMA (used when [`crate::simd::avx2`] allows it) and for the baseline.
    pub(super) fn fill_band(
        &self,
        st: &mut BandState,
        g: &FrameGeom,
        sys: &SystemParams,
        frame: &Frame,
        zpath: &[f64],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx2() {
                // SAFETY: `simd::avx2()` implies AVX2 and FMA on this processor.
                unsafe { self.fill_band_avx2(st, g, sys, frame, zpath) };
                return;
            }
        }
        self.fill_band_impl(st, g, sys, frame, zpath)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn fill_band_avx2(
        &self,
        st: &mut BandState,
        g: &FrameGeom,
        sys: &SystemParams,
        frame: &Frame,
        zpath: &[f64],
    ) {
        self.fill_band_impl(st, g, sys, frame, zpath)
    }

    #[inline(always)]
    pub(super) fn fill_band_impl(
        &self,
        st: &mut BandState,
        g: &FrameGeom,
        sys: &SystemParams,
        frame: &Frame,
        zpath: &[f64],
    ) {
        let ns = self.support.len();
        let r1 = sys.cp1_radius_m;
        let inv_dx = 1.0 / self.dx;
        // Amplitude: stop x shifted CP1 disk x dual-pixel half (soft edges), branch-free so
        // that it vectorises; the half-pupil mask is clamp(v0 + v1 x / dx, 0, 1).
        let (v0, v1) = match frame.view {
            View::Full => (1.0, 0.0),
            View::Left => (0.5, -1.0),
            View::Right => (0.5, 1.0),
        };
        for k in 0..ns {
            let x = self.sx[k];
            let dy = self.sy[k] - g.s;
            let t = 0.5 + (r1 - (x * x + dy * dy).sqrt()) * inv_dx;
            let base = self.sa[k] * (v0 + v1 * x * inv_dx).clamp(0.0, 1.0);
            st.amp[k] = base * t.clamp(0.0, 1.0);
            st.da[k] = if t > 0.0 && t < 1.0 {
                base * inv_dx
            } else {
                0.0
            };
        }
        st.edge.extend((0..ns).filter(|&k| st.da[k] != 0.0));
        // Phase: a quadratic polynomial in (x, y) plus the Zernike path.
        let CubicTerms {
            k3,
            a_half,
            c2,
            s2,
            lxr,
            lyr,
        } = g.cubic_terms(sys.c0_m2);
        // W = qa r^2/2 + astig * (c2 (x^2 - y^2) + 2 s2 x y) + lx x + ly y + zpath
        let astig = k3 * a_half;
        let lx = lxr + g.ux;
        let ly = lyr + g.uy - g.walk;
        for k in 0..ns {
            let x = self.sx[k];
            let y = self.sy[k];
            let w = 0.5 * g.defocus * self.sr2[k]
                + astig * (c2 * (x * x - y * y) + 2.0 * s2 * x * y)
                + lx * x
                + ly * y
                + zpath[k];
            st.phase[k] = g.k_phase * w;
        }
        fastmath::polar_into(&st.amp, &st.phase, &mut st.re, &mut st.im);
    }

    /// `gw[k] = k_phase Im(g_P conj(P))` on the support.
    pub(super) fn phase_gradient(
        &self,
        grad_pupil: &[Complex64],
        st: &BandState,
        k_phase: f64,
        gw: &mut Vec<f64>,
    ) {
        gw.clear();
        gw.extend(self.support.iter().enumerate().map(|(k, &i)| {
            let gp = grad_pupil[i];
            (gp.im * st.re[k] - gp.re * st.im[k]) * k_phase
        }));
    }

    pub(super) fn moments_dispatch(&self, gw: &[f64]) -> [f64; 5] {
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx2() {
                // SAFETY: `simd::avx2()` implies AVX2 and FMA on this processor.
                return unsafe { moments_avx2(gw, &self.sx, &self.sy) };
            }
        }
        moments(gw, &self.sx, &self.sy)
    }

    /// `out[j] += lambda_d * <Z_j, gw>` for every Zernike term.
    pub(super) fn zernike_grads(&self, gw: &[f64], lambda_d: f64, out: &mut [f64]) {
        let ns = self.support.len();
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx2() {
                for (j, gz) in out.iter_mut().enumerate() {
                    // SAFETY: `simd::avx2()` implies AVX2 and FMA on this processor.
                    *gz += unsafe { dot_avx2(&self.basis[j * ns..(j + 1) * ns], gw) } * lambda_d;
                }
                return;
            }
        }
        for (j, gz) in out.iter_mut().enumerate() {
            *gz += dot(&self.basis[j * ns..(j + 1) * ns], gw) * lambda_d;
        }
    }

    /// Zernike path (metres) on the support, accumulated term by term (contiguous access).
    pub(super) fn zernike_path(&self, sys: &SystemParams, out: &mut Vec<f64>) {
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx2() {
                // SAFETY: `simd::avx2()` implies AVX2 and FMA on this processor.
                unsafe { self.zernike_path_avx2(sys, out) };
                return;
            }
        }
        self.zernike_path_impl(sys, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn zernike_path_avx2(&self, sys: &SystemParams, out: &mut Vec<f64>) {
        self.zernike_path_impl(sys, out)
    }

    #[inline(always)]
    pub(super) fn zernike_path_impl(&self, sys: &SystemParams, out: &mut Vec<f64>) {
        let ns = self.support.len();
        out.clear();
        out.resize(ns, 0.0);
        for (j, c) in sys.zernike_waves.iter().enumerate() {
            if *c == 0.0 {
                continue;
            }
            let cw = c * self.optics.wavelength_m;
            for (o, b) in out.iter_mut().zip(&self.basis[j * ns..(j + 1) * ns]) {
                *o += cw * b;
            }
        }
    }
}

/// Dot product with eight independent accumulators (vectorises; no fast-math needed).
#[inline(always)]
pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `[sum w x, sum w y, sum w x^2, sum w y^2, sum w x y]`, four lanes at a time.
#[inline(always)]
pub(super) fn moments(w: &[f64], x: &[f64], y: &[f64]) -> [f64; 5] {
    let mut acc = [[0.0f64; 4]; 5];
    let n4 = w.len() / 4 * 4;
    for k in (0..n4).step_by(4) {
        for l in 0..4 {
            let (wi, xi, yi) = (w[k + l], x[k + l], y[k + l]);
            let wx = wi * xi;
            let wy = wi * yi;
            acc[0][l] += wx;
            acc[1][l] += wy;
            acc[2][l] += wx * xi;
            acc[3][l] += wy * yi;
            acc[4][l] += wx * yi;
        }
    }
    let mut out = [0.0; 5];
    for (o, a) in out.iter_mut().zip(&acc) {
        *o = a.iter().sum();
    }
    for k in n4..w.len() {
        let (wi, xi, yi) = (w[k], x[k], y[k]);
        out[0] += wi * xi;
        out[1] += wi * yi;
        out[2] += wi * xi * xi;
        out[3] += wi * yi * yi;
        out[4] += wi * xi * yi;
    }
    out
}

/// [`dot`] compiled for AVX2+FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn dot_avx2(a: &[f64], b: &[f64]) -> f64 {
    dot(a, b)
}

/// [`moments`] compiled for AVX2+FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
pub(super) unsafe fn moments_avx2(w: &[f64], x: &[f64], y: &[f64]) -> [f64; 5] {
    moments(w, x, y)
}

/// Soft-edged disk: 1 inside, 0 outside, linear over one sample `dx` across the edge.
#[inline]
pub(crate) fn soft_disk(d: f64, radius: f64, dx: f64) -> f64 {
    (0.5 + (radius - d) / dx).clamp(0.0, 1.0)
}
