//! CIELAB conversion: 8-bit sRGB through a linearisation table, the XYZ matrix and a
//! division-free cube root; linear grey through a tabulated cube root. Each chunk kernel has
//! AVX-512 and AVX2 builds of the same portable loop, chosen by [`svaf_model::simd`].

use crate::image::GreyImage;
use rayon::prelude::*;
use svaf_model::simd;

/// A three-plane CIELAB image (planar, row-major).
#[derive(Debug, Clone, PartialEq)]
pub struct LabImage {
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// L* planes.
    pub l: Vec<f32>,
    /// a* plane (all zero for grey input).
    pub a: Vec<f32>,
    /// b* plane (all zero for grey input).
    pub b: Vec<f32>,
    /// True when a* and b* are identically zero (grey input): the chroma terms are skipped.
    pub grey: bool,
}

pub(super) const CBRT_N: usize = 8192;
pub(super) const LAB_EPS: f32 = 0.008_856;

/// The sRGB linearisation table and the cube-root table (`CBRT_N + 2` entries over `[0, 1.1]`).
pub(super) struct LabTables {
    pub(super) lin: [f32; 256],
    pub(super) cbrt: Vec<f32>,
}

/// The tables, built once.
pub(super) fn tables() -> &'static LabTables {
    static T: std::sync::OnceLock<LabTables> = std::sync::OnceLock::new();
    T.get_or_init(|| {
        let mut lin = [0.0f32; 256];
        for (i, v) in lin.iter_mut().enumerate() {
            *v = crate::image::srgb_to_linear(i as f32 / 255.0);
        }
        let cbrt = (0..=CBRT_N + 1)
            .map(|i| ((i as f64 / CBRT_N as f64) * 1.1).cbrt() as f32)
            .collect();
        LabTables { lin, cbrt }
    })
}

/// CIELAB's `f(t)` from the interpolated cube-root table: the scalar twin of the grey path
/// ([`LabImage::from_linear_grey`] computes it branch-free, bit for bit, tested).
#[cfg(test)]
pub(super) fn lab_f(t: f32, cbrt: &[f32]) -> f32 {
    if t > LAB_EPS {
        let u = (t.min(1.1) / 1.1) * CBRT_N as f32;
        let i = (u as usize).min(CBRT_N - 1);
        let fr = u - i as f32;
        cbrt[i] + fr * (cbrt[i + 1] - cbrt[i])
    } else {
        7.787 * t + 16.0 / 116.0
    }
}

/// Exact f64 CIELAB (D65) of an 8-bit sRGB pixel: the reference for [`LabImage::from_rgb8`].
pub fn lab_exact(rgb: [u8; 3]) -> [f64; 3] {
    let lin = |c: u8| {
        let c = c as f64 / 255.0;
        if c <= 0.04045 {
            c / 12.92
        } else {
            ((c + 0.055) / 1.055).powf(2.4)
        }
    };
    let (r, g, b) = (lin(rgb[0]), lin(rgb[1]), lin(rgb[2]));
    let x = (0.412453 * r + 0.357580 * g + 0.180423 * b) / 0.950456;
    let y = 0.212671 * r + 0.715160 * g + 0.072169 * b;
    let z = (0.019334 * r + 0.119193 * g + 0.950227 * b) / 1.088754;
    let f = |t: f64| {
        if t > 0.008856 {
            t.cbrt()
        } else {
            7.787 * t + 16.0 / 116.0
        }
    };
    [
        116.0 * f(y) - 16.0,
        500.0 * (f(x) - f(y)),
        200.0 * (f(y) - f(z)),
    ]
}

/// CIELAB of the 8-bit sRGB pixels `px` into `l`, `a`, `b`: the AVX-512 build when
/// [`simd::avx512`], the AVX2 build when [`simd::avx2`], else the portable one.
pub(super) fn lab_chunk(px: &[u8], l: &mut [f32], a: &mut [f32], b: &mut [f32], t: &LabTables) {
    #[cfg(target_arch = "x86_64")]
    {
        if simd::avx512() {
            // SAFETY: the probe reports AVX-512 F (with AVX2).
            return unsafe { lab_chunk_avx512(px, l, a, b, t) };
        }
        if simd::avx2() {
            // SAFETY: the probe reports AVX2.
            return unsafe { lab_chunk_avx2(px, l, a, b, t) };
        }
    }
    lab_chunk_generic(px, l, a, b, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
pub(super) unsafe fn lab_chunk_avx512(
    px: &[u8],
    l: &mut [f32],
    a: &mut [f32],
    b: &mut [f32],
    t: &LabTables,
) {
    lab_chunk_generic(px, l, a, b, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn lab_chunk_avx2(
    px: &[u8],
    l: &mut [f32],
    a: &mut [f32],
    b: &mut [f32],
    t: &LabTables,
) {
    lab_chunk_generic(px, l, a, b, t)
}

/// Cube root for `t` in `(LAB_EPS, 1.1]` (other inputs give finite garbage or NaN, which the
/// caller's select discards), without a division: the inverse cube root `r = t^(-1/3)` from a
/// bit-level first guess (within 3.5 %) and three Newton steps `r <- r (4 - t r^3) / 3`, then
/// `t r^2` (relative error 4.4e-7 over the range; tested against 1e-6). All lane-wise
/// multiplies, so the loop vectorises.
#[inline(always)]
pub(super) fn cbrt_newton(t: f32) -> f32 {
    let mut r = f32::from_bits(0x54a2_1d2a - t.to_bits() / 3);
    for _ in 0..3 {
        r = r * (4.0 - t * (r * r * r)) * (1.0 / 3.0);
    }
    t * (r * r)
}

#[inline(always)]
fn lab_f_fast(t: f32) -> f32 {
    let c = cbrt_newton(t);
    let lin = 7.787 * t + 16.0 / 116.0;
    if t > LAB_EPS {
        c
    } else {
        lin
    }
}

#[inline(always)]
pub(super) fn lab_chunk_generic(
    px: &[u8],
    l: &mut [f32],
    a: &mut [f32],
    b: &mut [f32],
    t: &LabTables,
) {
    // Blocks: the table look-ups (linearisation) first, then the arithmetic, which vectorises.
    const B: usize = 64;
    let n = l.len();
    let (mut r, mut g, mut bl) = ([0.0f32; B], [0.0f32; B], [0.0f32; B]);
    let mut start = 0;
    while start < n {
        let m = B.min(n - start);
        for (i, p) in px[start * 3..(start + m) * 3].chunks_exact(3).enumerate() {
            r[i] = t.lin[p[0] as usize];
            g[i] = t.lin[p[1] as usize];
            bl[i] = t.lin[p[2] as usize];
        }
        let (lo, ao, bo) = (
            &mut l[start..start + m],
            &mut a[start..start + m],
            &mut b[start..start + m],
        );
        for i in 0..m {
            let (r, g, bb) = (r[i], g[i], bl[i]);
            let x = (0.412453 * r + 0.357580 * g + 0.180423 * bb) * (1.0 / 0.950456);
            let y = 0.212671 * r + 0.715160 * g + 0.072169 * bb;
            let z = (0.019334 * r + 0.119193 * g + 0.950227 * bb) * (1.0 / 1.088754);
            let (fx, fy, fz) = (lab_f_fast(x), lab_f_fast(y), lab_f_fast(z));
            lo[i] = 116.0 * fy - 16.0;
            ao[i] = 500.0 * (fx - fy);
            bo[i] = 200.0 * (fy - fz);
        }
        start += m;
    }
}

/// L* of linear grey values, `116 f(clamp(y, 0, 1.1)) - 16` with `f` CIELAB's cube root from
/// the interpolated table, into `out`: AVX-512 or AVX2 builds of the same branch-free loop (the
/// table read becomes a gather), bit-identical to the scalar `lab_f` (test-only twin, tested).
/// The build is chosen as for [`lab_chunk`].
fn grey_chunk(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if simd::avx512() {
            // SAFETY: the probe reports AVX-512 F (with AVX2).
            return unsafe { grey_chunk_avx512(y, out, cbrt) };
        }
        if simd::avx2() {
            // SAFETY: the probe reports AVX2.
            return unsafe { grey_chunk_avx2(y, out, cbrt) };
        }
    }
    grey_chunk_generic(y, out, cbrt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
pub(super) unsafe fn grey_chunk_avx512(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    grey_chunk_generic(y, out, cbrt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
pub(super) unsafe fn grey_chunk_avx2(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    grey_chunk_generic(y, out, cbrt)
}

#[inline(always)]
pub(super) fn grey_chunk_generic(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    // The table has CBRT_N + 2 entries and `i <= CBRT_N - 1`, so `i + 1` is in it.
    assert!(cbrt.len() > CBRT_N);
    for (o, &v) in out.iter_mut().zip(y) {
        // `lab_f(clamp(v, 0, 1.1))`, both branches computed and one selected.
        let t = v.clamp(0.0, 1.1);
        let u = (t.min(1.1) / 1.1) * CBRT_N as f32;
        // In u32 (the same integer as `u as usize` on [0, CBRT_N]): its conversions vectorise.
        let i = (u as u32).min(CBRT_N as u32 - 1);
        let fr = u - i as f32;
        let i = i as usize;
        // SAFETY: `i + 1 <= CBRT_N < cbrt.len()` (asserted above).
        let (c0, c1) = unsafe { (*cbrt.get_unchecked(i), *cbrt.get_unchecked(i + 1)) };
        let c = c0 + fr * (c1 - c0);
        let lin = 7.787 * t + 16.0 / 116.0;
        *o = 116.0 * (if t > LAB_EPS { c } else { lin }) - 16.0;
    }
}

impl LabImage {
    /// CIELAB (D65) of an 8-bit sRGB image.
    pub fn from_rgb8(rgb: &image::RgbImage) -> Self {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let t = tables();
        let n = w * h;
        let mut l = vec![0.0f32; n];
        let mut a = vec![0.0f32; n];
        let mut b = vec![0.0f32; n];
        let raw = rgb.as_raw();
        const CH: usize = 4096;
        l.par_chunks_mut(CH)
            .zip(a.par_chunks_mut(CH))
            .zip(b.par_chunks_mut(CH))
            .enumerate()
            .for_each(|(ci, ((l, a), b))| {
                let base = ci * CH;
                let px = &raw[base * 3..(base + l.len()) * 3];
                lab_chunk(px, l, a, b, t);
            });
        Self {
            width: w,
            height: h,
            l,
            a,
            b,
            grey: false,
        }
    }

    /// L* of a linear grey image (a* = b* = 0).
    pub fn from_linear_grey(img: &GreyImage) -> Self {
        let t = tables();
        let n = img.data.len();
        const CH: usize = 4096;
        let mut l = vec![0.0f32; n];
        l.par_chunks_mut(CH)
            .zip(img.data.par_chunks(CH))
            .for_each(|(o, y)| grey_chunk(y, o, &t.cbrt));
        Self {
            width: img.width,
            height: img.height,
            l,
            a: vec![0.0; n],
            b: vec![0.0; n],
            grey: true,
        }
    }
}
