//! SLIC superpixels (Achanta et al., "SLIC superpixels compared to state-of-the-art superpixel
//! methods", TPAMI 2012).
//!
//! # Parameterisation
//! * `n_segments` K: the grid step is `S = sqrt(N / K)`; centres start on a regular grid of
//!   `round(w / S) x round(h / S)` cells.
//! * `compactness` m: the distance is `d_lab^2 + (m / S)^2 d_xy^2` (CIELAB units, pixels), the
//!   same trade-off as scikit-image's `slic` (larger m: more regular, less adherent).
//! * Each centre searches a `2S x 2S` window (`|x - cx| <= S`, `|y - cy| <= S`); `max_iter`
//!   assignment/update rounds (no early stop, so runs are reproducible).
//! * Connectivity enforcement: 4-connected pieces smaller than `min_size_factor * N / K` pixels
//!   are merged into the neighbouring segment met first in raster order; labels are then made
//!   consecutive.
//!
//! # Implementation
//! CIELAB from 8-bit sRGB: a 256-entry linearisation table, then (in blocks of 64 pixels, so the
//! arithmetic vectorises) the XYZ matrix and the cube root by a division-free inverse-cube-root
//! Newton iteration (relative error < 1e-6, tested; Lab error < 1e-3 against the f64 formula,
//! tested), written straight into the padded rows the assignment reads.
//! Grey images use `L` only (tabulated cube root). The planes live in rows padded to whole
//! 16-lane vectors (`Padded`; an 8-bit image is converted straight into them, a [`LabImage`] is
//! copied once).
//!
//! The assignment is pixel-major: bands of 16 rows run in parallel (per-thread buffers), each
//! cut into tiles of 16 columns with the list of centres whose window meets the tile (in centre
//! order, with the x term `wsp (x - cx)^2` per lane precomputed, `+inf` outside the window).
//! Each tile row keeps its pixels and its running best distance and label in registers while it
//! runs through that list (AVX-512 intrinsics, or portable lane loops compiled for AVX2 or the
//! baseline; same arithmetic in the same order as the brute-force twin
//! ([`Slic::assign_brute_force`]), so labels are bit-identical, tested, and the two kernels are
//! tested equal). No distance buffer is read or written. The centre update is fused into the
//! same pass: per tile and candidate, masked lane sums over the band's rows in f32 (at most 16
//! values per lane), a fixed pairwise lane reduction, totals in f64; a test bounds the
//! difference to [`update_centres`] (the f64 per-pixel twin) by 1e-3. No early stop:
//! `max_iter` rounds are always run.
//!
//! Speed: `svaf-calib autofocus bench` times it against scikit-image 0.26 in the same run
//! (K=1000, m=10, 10 iterations, 1224x1024; target 1/20 of scikit-image's time), and its
//! `slic stage` rows (also `svaf-calib bench --filter slic`) split the stages. Figures and
//! boundary recall (0.7230 against scikit-image's 0.7353): `docs/benchmarks.md`, "Simulator
//! and SLIC"; the measurements
//! behind the kernel's design: `docs/notes/slic-speed.md`.
//!
//! # Failure behaviour
//! `n_segments` is clamped to `[1, N]`; an empty image gives an empty segmentation.

use super::{run_end, Segmentation};
use crate::image::GreyImage;
use rayon::prelude::*;

/// SLIC parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slic {
    /// Approximate number of superpixels K.
    pub n_segments: usize,
    /// Compactness m (CIELAB units per grid step).
    pub compactness: f32,
    /// Assignment/update rounds.
    pub max_iter: usize,
    /// Merge small disconnected pieces.
    pub enforce_connectivity: bool,
    /// Pieces below `min_size_factor * N / K` pixels are merged.
    pub min_size_factor: f32,
}

impl Default for Slic {
    fn default() -> Self {
        Self {
            n_segments: 400,
            compactness: 10.0,
            max_iter: 10,
            enforce_connectivity: true,
            min_size_factor: 0.5,
        }
    }
}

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

const CBRT_N: usize = 8192;
const LAB_EPS: f32 = 0.008_856;

struct LabTables {
    lin: [f32; 256],
    cbrt: Vec<f32>,
}

fn tables() -> &'static LabTables {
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
fn lab_f(t: f32, cbrt: &[f32]) -> f32 {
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

fn lab_chunk(px: &[u8], l: &mut [f32], a: &mut [f32], b: &mut [f32], t: &LabTables) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512 F is available (checked just above).
            return unsafe { lab_chunk_avx512(px, l, a, b, t) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is available (checked just above).
            return unsafe { lab_chunk_avx2(px, l, a, b, t) };
        }
    }
    lab_chunk_generic(px, l, a, b, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
unsafe fn lab_chunk_avx512(px: &[u8], l: &mut [f32], a: &mut [f32], b: &mut [f32], t: &LabTables) {
    lab_chunk_generic(px, l, a, b, t)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn lab_chunk_avx2(px: &[u8], l: &mut [f32], a: &mut [f32], b: &mut [f32], t: &LabTables) {
    lab_chunk_generic(px, l, a, b, t)
}

/// Cube root for `t` in `(LAB_EPS, 1.1]` (other inputs give finite garbage or NaN, which the
/// caller's select discards), without a division: the inverse cube root `r = t^(-1/3)` from a
/// bit-level first guess (within 3.5 %) and three Newton steps `r <- r (4 - t r^3) / 3`, then
/// `t r^2` (relative error 4.4e-7 over the range; tested against 1e-6). All lane-wise
/// multiplies, so the loop vectorises.
#[inline(always)]
fn cbrt_newton(t: f32) -> f32 {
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
fn lab_chunk_generic(px: &[u8], l: &mut [f32], a: &mut [f32], b: &mut [f32], t: &LabTables) {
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
fn grey_chunk(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512 F is available (checked just above).
            return unsafe { grey_chunk_avx512(y, out, cbrt) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is available (checked just above).
            return unsafe { grey_chunk_avx2(y, out, cbrt) };
        }
    }
    grey_chunk_generic(y, out, cbrt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
unsafe fn grey_chunk_avx512(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    grey_chunk_generic(y, out, cbrt)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn grey_chunk_avx2(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    grey_chunk_generic(y, out, cbrt)
}

#[inline(always)]
fn grey_chunk_generic(y: &[f32], out: &mut [f32], cbrt: &[f32]) {
    // The table has CBRT_N + 2 entries and `i <= CBRT_N - 1`, so `i + 1` is in it.
    assert!(cbrt.len() >= CBRT_N + 1);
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

/// A cluster centre: colour and position (x = col, y = row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Centre {
    /// L*.
    pub l: f32,
    /// a*.
    pub a: f32,
    /// b*.
    pub b: f32,
    /// Column.
    pub x: f32,
    /// Row.
    pub y: f32,
}

#[inline(always)]
fn dist(dl: f32, da: f32, db: f32, wdx2: f32, wdy2: f32) -> f32 {
    dl * dl + da * da + db * db + wdx2 + wdy2
}

/// Integer window `[lo, hi)` of positions within `s` of `c`, clipped to `[0, n)`.
#[inline]
fn window(c: f32, s: f32, n: usize) -> (usize, usize) {
    let lo = (c - s).ceil().max(0.0) as usize;
    let hi = ((c + s).floor() + 1.0).clamp(0.0, n as f32) as usize;
    (lo.min(n), hi)
}

impl Slic {
    /// Grid step S in pixels for a `w x h` image.
    pub fn step(&self, w: usize, h: usize) -> f32 {
        let k = self.n_segments.clamp(1, (w * h).max(1));
        ((w * h) as f32 / k as f32).sqrt()
    }

    /// Initial centres on the regular grid.
    pub fn initial_centres(&self, lab: &LabImage) -> Vec<Centre> {
        let w = lab.width;
        self.grid_centres(w, lab.height, |x, y| {
            let p = y * w + x;
            (lab.l[p], lab.a[p], lab.b[p])
        })
    }

    /// Initial centres on the regular grid of a `w x h` image, colours from `px(x, y)`.
    fn grid_centres(
        &self,
        w: usize,
        h: usize,
        px: impl Fn(usize, usize) -> (f32, f32, f32),
    ) -> Vec<Centre> {
        let s = self.step(w, h);
        let nx = ((w as f32 / s).round() as usize).max(1);
        let ny = ((h as f32 / s).round() as usize).max(1);
        let mut c = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let x = (i as f32 + 0.5) * w as f32 / nx as f32;
                let y = (j as f32 + 0.5) * h as f32 / ny as f32;
                let (l, a, b) = px((x as usize).min(w - 1), (y as usize).min(h - 1));
                c.push(Centre { l, a, b, x, y });
            }
        }
        c
    }

    /// Segment an 8-bit sRGB image.
    pub fn segment_rgb8(&self, rgb: &image::RgbImage) -> Segmentation {
        // Lab straight into the padded planes (no unpadded copy).
        self.segment_padded(&Padded::from_rgb8(rgb))
    }

    /// Segment a linear grey image (L* only).
    pub fn segment_grey(&self, img: &GreyImage) -> Segmentation {
        self.segment_lab(&LabImage::from_linear_grey(img))
    }

    /// Segment a CIELAB image.
    pub fn segment_lab(&self, lab: &LabImage) -> Segmentation {
        self.segment_padded(&Padded::new(lab))
    }

    fn segment_padded(&self, p: &Padded) -> Segmentation {
        let (w, h) = (p.width, p.height);
        if w == 0 || h == 0 {
            return Segmentation {
                width: w,
                height: h,
                labels: Vec::new(),
                n_labels: 0,
            };
        }
        let mut centres = self.grid_centres(w, h, |x, y| p.px(x, y));
        let mut labels = vec![0u32; w * h];
        let iters = self.max_iter.max(1);
        for it in 0..iters {
            // The last round's update is not needed (only its labels are).
            centres = self.assign_fused(p, &centres, &mut labels, it + 1 < iters);
        }
        if self.enforce_connectivity {
            let min_size = (self.min_size_factor * (w * h) as f32 / centres.len() as f32) as usize;
            enforce_connectivity(&labels, w, h, min_size.max(1))
        } else {
            Segmentation::compact(labels, w, h)
        }
    }

    /// Spatial weight `(m / S)^2`.
    fn spatial_weight(&self, w: usize, h: usize) -> f32 {
        let s = self.step(w, h);
        (self.compactness / s).powi(2)
    }

    /// One assignment step (fast, banded, parallel). Pixels that no window reaches (possible
    /// only when centres drift far) take the nearest centre over all, by the same distance.
    pub fn assign(&self, lab: &LabImage, centres: &[Centre]) -> Vec<u32> {
        let p = Padded::new(lab);
        let mut labels = vec![0u32; lab.width * lab.height];
        self.assign_fused(&p, centres, &mut labels, false);
        labels
    }

    /// One assignment step and the centre update of its result in one pass (the update sums each
    /// band while it is in cache): labels into `labels`, the new centres returned (centres
    /// without pixels keep their old value, as in [`update_centres`]). With `sums == false` the
    /// update is skipped and the old centres are returned.
    fn assign_fused(
        &self,
        p: &Padded,
        centres: &[Centre],
        labels: &mut [u32],
        sums: bool,
    ) -> Vec<Centre> {
        self.assign_fused_with(p, centres, labels, sums, false)
    }

    /// [`Slic::assign_fused`]; `generic` forces the portable tile kernels (for the tests that
    /// compare them with the AVX-512 ones).
    fn assign_fused_with(
        &self,
        p: &Padded,
        centres: &[Centre],
        labels: &mut [u32],
        sums: bool,
        generic: bool,
    ) -> Vec<Centre> {
        let (w, h) = (p.width, p.height);
        let s = self.step(w, h);
        let wsp = self.spatial_weight(w, h);
        let nk = if sums { centres.len() } else { 0 };
        // Per centre: its integer windows, computed once.
        let wins: Vec<[u32; 4]> = centres
            .iter()
            .map(|c| {
                let (x0, x1) = window(c.x, s, w);
                let (y0, y1) = window(c.y, s, h);
                [x0 as u32, x1 as u32, y0 as u32, y1 as u32]
            })
            .collect();
        let acc = labels
            .par_chunks_mut(BAND * w)
            .enumerate()
            .fold(
                || BandState::new(nk),
                |mut st, (bi, out)| {
                    band_dispatch(p, centres, &wins, wsp, bi * BAND, out, &mut st, generic);
                    st
                },
            )
            .map(|st| st.acc)
            .reduce(
                || vec![[0.0f64; 6]; nk],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(&b) {
                        for t in 0..6 {
                            x[t] += y[t];
                        }
                    }
                    a
                },
            );
        if !sums {
            return centres.to_vec();
        }
        acc.iter()
            .zip(centres)
            .map(|(s, o)| {
                if s[5] == 0.0 {
                    *o
                } else {
                    let n = s[5];
                    Centre {
                        l: (s[0] / n) as f32,
                        a: (s[1] / n) as f32,
                        b: (s[2] / n) as f32,
                        x: (s[3] / n) as f32,
                        y: (s[4] / n) as f32,
                    }
                }
            })
            .collect()
    }

    /// Brute-force twin of [`Slic::assign`]: per pixel, the best centre among all whose window
    /// contains it (ties to the lower index), else the nearest of all.
    pub fn assign_brute_force(&self, lab: &LabImage, centres: &[Centre]) -> Vec<u32> {
        let (w, h) = (lab.width, lab.height);
        let s = self.step(w, h);
        let wsp = self.spatial_weight(w, h);
        let mut labels = vec![0u32; w * h];
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let mut best = (f32::INFINITY, u32::MAX);
                for (k, c) in centres.iter().enumerate() {
                    let (x0, x1) = window(c.x, s, w);
                    let (y0, y1) = window(c.y, s, h);
                    if x < x0 || x >= x1 || y < y0 || y >= y1 {
                        continue;
                    }
                    let dx = x as f32 - c.x;
                    let dy = y as f32 - c.y;
                    let v = dist(
                        lab.l[i] - c.l,
                        lab.a[i] - c.a,
                        lab.b[i] - c.b,
                        wsp * (dx * dx),
                        wsp * (dy * dy),
                    );
                    if v < best.0 {
                        best = (v, k as u32);
                    }
                }
                labels[i] = if best.1 == u32::MAX {
                    nearest_any(lab, centres, x, y, wsp)
                } else {
                    best.1
                };
            }
        }
        labels
    }
}

/// Rows per band of the parallel assignment.
const BAND: usize = 16;
/// Vector width the padded rows are laid out for (16 f32 lanes: AVX-512; AVX2 does two halves).
const LANES: usize = 16;

/// The Lab planes with every row padded to `stride` (a multiple of [`LANES`], at least
/// `LANES` more than the width), so that a centre's window rounded up to whole vectors stays
/// inside its row; padding lanes and lanes past the window are masked by `x < x1`.
struct Padded {
    width: usize,
    height: usize,
    stride: usize,
    l: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
    /// `xs[x] = x` over the whole stride.
    xs: Vec<f32>,
    grey: bool,
}

impl Padded {
    /// Row stride for width `w`.
    fn stride(w: usize) -> usize {
        w.div_ceil(LANES) * LANES + LANES
    }

    /// CIELAB of an 8-bit sRGB image, computed into the padded rows (the same conversion as
    /// [`LabImage::from_rgb8`], so the same values as `Padded::new` of it; tested).
    fn from_rgb8(rgb: &image::RgbImage) -> Self {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let stride = Self::stride(w);
        let t = tables();
        // Zeroed allocations: the padding lanes stay 0.
        let mut l = vec![0.0f32; stride * h];
        let mut a = vec![0.0f32; stride * h];
        let mut b = vec![0.0f32; stride * h];
        let raw = rgb.as_raw();
        const ROWS: usize = 8;
        if w > 0 {
            l.par_chunks_mut(ROWS * stride)
                .zip(a.par_chunks_mut(ROWS * stride))
                .zip(b.par_chunks_mut(ROWS * stride))
                .enumerate()
                .for_each(|(ci, ((l, a), b))| {
                    let rows = l.len() / stride;
                    for r in 0..rows {
                        let y = ci * ROWS + r;
                        let o = r * stride;
                        lab_chunk(
                            &raw[y * w * 3..(y + 1) * w * 3],
                            &mut l[o..o + w],
                            &mut a[o..o + w],
                            &mut b[o..o + w],
                            t,
                        );
                    }
                });
        }
        Self {
            width: w,
            height: h,
            stride,
            l,
            a,
            b,
            xs: (0..stride).map(|x| x as f32).collect(),
            grey: false,
        }
    }

    /// `(l, a, b)` of pixel `(x, y)`.
    fn px(&self, x: usize, y: usize) -> (f32, f32, f32) {
        let i = y * self.stride + x;
        if self.grey {
            (self.l[i], 0.0, 0.0)
        } else {
            (self.l[i], self.a[i], self.b[i])
        }
    }

    fn new(lab: &LabImage) -> Self {
        let (w, h) = (lab.width, lab.height);
        let stride = Self::stride(w);
        let pad = |src: &[f32]| -> Vec<f32> {
            let mut v = vec![0.0f32; stride * h];
            v.par_chunks_mut(stride)
                .zip(src.par_chunks(w.max(1)))
                .for_each(|(d, s)| d[..w].copy_from_slice(s));
            v
        };
        let (a, b) = if lab.grey {
            (Vec::new(), Vec::new())
        } else {
            (pad(&lab.a), pad(&lab.b))
        };
        Self {
            width: w,
            height: h,
            stride,
            l: pad(&lab.l),
            a,
            b,
            xs: (0..stride).map(|x| x as f32).collect(),
            grey: lab.grey,
        }
    }
}

/// One candidate centre of one tile (a [`LANES`]-pixel column span of a band): its index, the
/// rows of its window, its colour and row, and its spatial x term on the tile's lanes.
#[derive(Debug, Clone, Copy)]
struct Cand {
    k: u32,
    /// Window rows `[y0, y1)` (image rows).
    y0: u32,
    y1: u32,
    l: f32,
    a: f32,
    b: f32,
    /// Centre row.
    cy: f32,
    /// `wsp * (x - cx)^2` for the tile's lanes inside the window, `+inf` outside it.
    wdx2: [f32; LANES],
}

/// Per-thread scratch of the banded assignment: the candidate lists of the band's tiles and the
/// running centre sums `[l, a, b, x, y, n]` (empty when the update is not wanted).
struct BandState {
    /// Candidates, tile after tile (`start[t]..start[t + 1]`), each tile's in centre order.
    cands: Vec<Cand>,
    start: Vec<usize>,
    cursor: Vec<usize>,
    acc: Vec<[f64; 6]>,
    /// The band's labels, rows of whole tiles.
    tl: Vec<u32>,
    /// Columns of the current row that no window reached.
    fallback: Vec<usize>,
}

impl BandState {
    fn new(k: usize) -> Self {
        Self {
            cands: Vec::new(),
            start: Vec::new(),
            cursor: Vec::new(),
            acc: vec![[0.0; 6]; k],
            tl: Vec::new(),
            fallback: Vec::new(),
        }
    }
}

/// [`band`] with the AVX-512 tile kernels when the CPU has AVX-512 F, else compiled for AVX2
/// when it has that, else the baseline build; `generic` forces the portable kernels (tests).
/// Every variant does the same arithmetic in the same order, so results are bit-identical.
#[allow(clippy::too_many_arguments)]
fn band_dispatch(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
    generic: bool,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if !generic && std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512 F is available (checked just above).
            return unsafe { band_avx512(p, centres, wins, wsp, r0, out, st) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is available (checked just above).
            return unsafe { band_avx2(p, centres, wins, wsp, r0, out, st) };
        }
    }
    let _ = generic;
    band::<Portable>(p, centres, wins, wsp, r0, out, st)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx2")]
unsafe fn band_avx512(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    band::<Avx512>(p, centres, wins, wsp, r0, out, st)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn band_avx2(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    band::<Portable>(p, centres, wins, wsp, r0, out, st)
}

/// The two inner loops of the tile assignment. `l`, `a`, `b`: one tile row (`a`, `b` unread
/// when `grey`).
trait TileKernel {
    /// Best candidate of the row `y` among `cs` (in order, strictly lower distance wins): the
    /// distances and labels, `+inf` and `u32::MAX` where no candidate's window reaches.
    ///
    /// # Safety
    /// The CPU must have the kernel's instruction set.
    unsafe fn best(
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        cs: &[Cand],
        y: usize,
        wsp: f32,
        grey: bool,
    ) -> ([f32; LANES], [u32; LANES]);

    /// Add the lanes labelled `k` of one row to the lane sums `s` (`[l, a, b, x, y, n]`).
    ///
    /// # Safety
    /// The CPU must have the kernel's instruction set.
    #[allow(clippy::too_many_arguments)]
    unsafe fn sum_row(
        s: &mut [[f32; LANES]; 6],
        labels: &[u32; LANES],
        k: u32,
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        xs: &[f32; LANES],
        y: f32,
        grey: bool,
    );
}

/// Portable lane loops (vectorised by the compiler for whatever the caller is compiled for).
struct Portable;

impl TileKernel for Portable {
    #[inline(always)]
    unsafe fn best(
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        cs: &[Cand],
        y: usize,
        wsp: f32,
        grey: bool,
    ) -> ([f32; LANES], [u32; LANES]) {
        let mut bd = [f32::INFINITY; LANES];
        let mut bk = [u32::MAX; LANES];
        for c in cs {
            if (y as u32) < c.y0 || (y as u32) >= c.y1 {
                continue;
            }
            let dy = y as f32 - c.cy;
            let wdy2 = wsp * (dy * dy);
            let (cl, ca, cb, ck) = (c.l, c.a, c.b, c.k);
            let wdx2 = c.wdx2;
            for i in 0..LANES {
                let v = if grey {
                    dist(l[i] - cl, 0.0, 0.0, wdx2[i], wdy2)
                } else {
                    dist(l[i] - cl, a[i] - ca, b[i] - cb, wdx2[i], wdy2)
                };
                let better = v < bd[i];
                bd[i] = if better { v } else { bd[i] };
                bk[i] = if better { ck } else { bk[i] };
            }
        }
        (bd, bk)
    }

    #[inline(always)]
    unsafe fn sum_row(
        s: &mut [[f32; LANES]; 6],
        labels: &[u32; LANES],
        k: u32,
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        xs: &[f32; LANES],
        y: f32,
        grey: bool,
    ) {
        for i in 0..LANES {
            let m = labels[i] == k;
            s[0][i] += if m { l[i] } else { 0.0 };
            if !grey {
                s[1][i] += if m { a[i] } else { 0.0 };
                s[2][i] += if m { b[i] } else { 0.0 };
            }
            s[3][i] += if m { xs[i] } else { 0.0 };
            s[4][i] += if m { y } else { 0.0 };
            s[5][i] += if m { 1.0 } else { 0.0 };
        }
    }
}

/// AVX-512 F intrinsics: one 16-lane register per quantity, so the running best distance and
/// label of a tile row never leave registers. Only inlined into `#[target_feature]` callers.
#[cfg(target_arch = "x86_64")]
struct Avx512;

#[cfg(target_arch = "x86_64")]
impl TileKernel for Avx512 {
    #[inline(always)]
    unsafe fn best(
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        cs: &[Cand],
        y: usize,
        wsp: f32,
        grey: bool,
    ) -> ([f32; LANES], [u32; LANES]) {
        use std::arch::x86_64::*;
        let lv = _mm512_loadu_ps(l.as_ptr());
        let av = _mm512_loadu_ps(a.as_ptr());
        let bv = _mm512_loadu_ps(b.as_ptr());
        let mut bd = _mm512_set1_ps(f32::INFINITY);
        let mut bk = _mm512_set1_epi32(-1);
        for c in cs {
            if (y as u32) < c.y0 || (y as u32) >= c.y1 {
                continue;
            }
            let dy = y as f32 - c.cy;
            let wdy2 = _mm512_set1_ps(wsp * (dy * dy));
            let dl = _mm512_sub_ps(lv, _mm512_set1_ps(c.l));
            // Same order as `dist`: ((dl^2 + da^2) + db^2) + wdx2 + wdy2; for grey the chroma
            // terms are +0 and adding +0 to a square changes nothing.
            let mut v = _mm512_mul_ps(dl, dl);
            if !grey {
                let da = _mm512_sub_ps(av, _mm512_set1_ps(c.a));
                let db = _mm512_sub_ps(bv, _mm512_set1_ps(c.b));
                v = _mm512_add_ps(v, _mm512_mul_ps(da, da));
                v = _mm512_add_ps(v, _mm512_mul_ps(db, db));
            }
            v = _mm512_add_ps(v, _mm512_loadu_ps(c.wdx2.as_ptr()));
            v = _mm512_add_ps(v, wdy2);
            let m = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(v, bd);
            bd = _mm512_mask_mov_ps(bd, m, v);
            bk = _mm512_mask_mov_epi32(bk, m, _mm512_set1_epi32(c.k as i32));
        }
        let mut d = [0.0f32; LANES];
        let mut k = [0u32; LANES];
        _mm512_storeu_ps(d.as_mut_ptr(), bd);
        _mm512_storeu_si512(k.as_mut_ptr().cast(), bk);
        (d, k)
    }

    #[inline(always)]
    unsafe fn sum_row(
        s: &mut [[f32; LANES]; 6],
        labels: &[u32; LANES],
        k: u32,
        l: &[f32; LANES],
        a: &[f32; LANES],
        b: &[f32; LANES],
        xs: &[f32; LANES],
        y: f32,
        grey: bool,
    ) {
        use std::arch::x86_64::*;
        let lab = _mm512_loadu_si512(labels.as_ptr().cast());
        let m = _mm512_cmpeq_epi32_mask(lab, _mm512_set1_epi32(k as i32));
        let add = |s: &mut [f32; LANES], v: __m512| {
            let acc = _mm512_loadu_ps(s.as_ptr());
            _mm512_storeu_ps(s.as_mut_ptr(), _mm512_mask_add_ps(acc, m, acc, v));
        };
        add(&mut s[0], _mm512_loadu_ps(l.as_ptr()));
        if !grey {
            add(&mut s[1], _mm512_loadu_ps(a.as_ptr()));
            add(&mut s[2], _mm512_loadu_ps(b.as_ptr()));
        }
        add(&mut s[3], _mm512_loadu_ps(xs.as_ptr()));
        add(&mut s[4], _mm512_set1_ps(y));
        add(&mut s[5], _mm512_set1_ps(1.0));
    }
}

/// Pairwise sum of the lanes (a fixed tree, so every kernel gets the same value; exact for the
/// integer-valued x, y and count lanes, which stay far below 2^24).
#[inline(always)]
fn hsum(v: &[f32; LANES]) -> f32 {
    let mut h = *v;
    let mut n = LANES / 2;
    while n > 0 {
        for i in 0..n {
            h[i] += h[i + n];
        }
        n /= 2;
    }
    h[0]
}

/// Fill `st.cands` / `st.start` with the candidates of every tile of the band `r0..r1`: the
/// centres whose window meets the tile, in centre order.
#[inline(always)]
fn band_candidates(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    r1: usize,
    st: &mut BandState,
) {
    let ntile = p.width.div_ceil(LANES);
    st.start.clear();
    st.start.resize(ntile + 1, 0);
    let meets =
        |win: &[u32; 4]| (win[2] as usize) < r1 && (win[3] as usize) > r0 && win[0] < win[1];
    for win in wins.iter().filter(|w| meets(w)) {
        for t in win[0] as usize / LANES..=(win[1] as usize - 1) / LANES {
            st.start[t + 1] += 1;
        }
    }
    for t in 0..ntile {
        st.start[t + 1] += st.start[t];
    }
    st.cursor.clear();
    st.cursor.extend_from_slice(&st.start[..ntile]);
    let blank = Cand {
        k: 0,
        y0: 0,
        y1: 0,
        l: 0.0,
        a: 0.0,
        b: 0.0,
        cy: 0.0,
        wdx2: [0.0; LANES],
    };
    st.cands.clear();
    st.cands.resize(st.start[ntile], blank);
    for (k, (c, win)) in centres.iter().zip(wins).enumerate() {
        if !meets(win) {
            continue;
        }
        let (x0, x1) = (win[0] as usize, win[1] as usize);
        for t in x0 / LANES..=(x1 - 1) / LANES {
            let xs: &[f32; LANES] = p.xs[t * LANES..(t + 1) * LANES].try_into().expect("lanes");
            let (x0f, x1f) = (x0 as f32, x1 as f32);
            let mut wdx2 = [0.0f32; LANES];
            for i in 0..LANES {
                // Same expression as the brute force: `wsp * (dx * dx)`.
                let dx = xs[i] - c.x;
                let v = wsp * (dx * dx);
                wdx2[i] = if xs[i] >= x0f && xs[i] < x1f {
                    v
                } else {
                    f32::INFINITY
                };
            }
            st.cands[st.cursor[t]] = Cand {
                k: k as u32,
                y0: win[2],
                y1: win[3],
                l: c.l,
                a: c.a,
                b: c.b,
                cy: c.y,
                wdx2,
            };
            st.cursor[t] += 1;
        }
    }
}

/// Assign the rows `r0..` of one band (`out`: their labels, `width` per row), then add the
/// band's pixels to the centre sums when `st.acc` is not empty.
///
/// Pixel-major: the band is cut into tiles of [`LANES`] columns; every row of a tile keeps its
/// pixels and its best distance and label in registers while it runs through the tile's
/// candidates (in centre order, strictly lower distance wins: the brute force's tie rule), so
/// no distance buffer is read or written. The sums then run candidate by candidate over the
/// tile's rows (masked lane sums in f32, at most `BAND` values per lane, reduced to f64).
#[inline(always)]
fn band<K: TileKernel>(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    let (w, stride, grey) = (p.width, p.stride, p.grey);
    let nrows = out.len() / w;
    let r1 = r0 + nrows;
    band_candidates(p, centres, wins, wsp, r0, r1, st);
    let ntile = w.div_ceil(LANES);
    let ts = ntile * LANES;
    let sums = !st.acc.is_empty();
    let BandState {
        cands,
        start,
        acc,
        tl,
        fallback,
        ..
    } = st;
    // The band's labels for the sums, rows of `ts`: u32::MAX where no window reached (those
    // pixels are summed on their own) and past the image.
    tl.resize(BAND * ts, u32::MAX);
    let zeros = [0.0f32; LANES];
    // The (l, a, b) lanes of row `y` from column `x0` (zeros for `a`, `b` when grey).
    let row = |y: usize, x0: usize| -> (&[f32; LANES], &[f32; LANES], &[f32; LANES]) {
        let src = y * stride + x0;
        let l = p.l[src..src + LANES].try_into().expect("lanes");
        if grey {
            (l, &zeros, &zeros)
        } else {
            (
                l,
                p.a[src..src + LANES].try_into().expect("lanes"),
                p.b[src..src + LANES].try_into().expect("lanes"),
            )
        }
    };
    // Assignment row by row (the planes are read in order, which the prefetchers follow).
    for r in 0..nrows {
        let y = r0 + r;
        let trow = &mut tl[r * ts..(r + 1) * ts];
        fallback.clear();
        for t in 0..ntile {
            let cs = &cands[start[t]..start[t + 1]];
            let x0 = t * LANES;
            let (l, a, b) = row(y, x0);
            // SAFETY: `K`'s instruction set is available (the dispatcher checked it).
            let (bd, bk) = unsafe { K::best(l, a, b, cs, y, wsp, grey) };
            let o: &mut [u32; LANES] = (&mut trow[x0..x0 + LANES]).try_into().expect("lanes");
            *o = bk;
            if bd.iter().fold(false, |q, &d| q | (d == f32::INFINITY)) {
                let n = LANES.min(w - x0);
                fallback.extend((0..n).filter(|&i| bd[i] == f32::INFINITY).map(|i| x0 + i));
            }
        }
        let orow = &mut out[r * w..(r + 1) * w];
        orow.copy_from_slice(&trow[..w]);
        for &x in fallback.iter() {
            let k = nearest_any_padded(p, centres, x, y, wsp);
            orow[x] = k;
            if sums {
                let j = y * stride + x;
                let (pa, pb) = if grey { (0.0, 0.0) } else { (p.a[j], p.b[j]) };
                let s = &mut acc[k as usize];
                s[0] += p.l[j] as f64;
                s[1] += pa as f64;
                s[2] += pb as f64;
                s[3] += x as f64;
                s[4] += y as f64;
                s[5] += 1.0;
            }
        }
    }
    if !sums {
        return;
    }
    // Sums tile by tile, candidate by candidate (the band's planes are in cache by now).
    for t in 0..ntile {
        let cs = &cands[start[t]..start[t + 1]];
        let x0 = t * LANES;
        let xs: &[f32; LANES] = p.xs[x0..x0 + LANES].try_into().expect("lanes");
        for c in cs {
            let (ya, yb) = ((c.y0 as usize).max(r0), (c.y1 as usize).min(r1));
            let mut s = [[0.0f32; LANES]; 6];
            for y in ya..yb {
                let (l, a, b) = row(y, x0);
                let o = (y - r0) * ts + x0;
                let lab: &[u32; LANES] = tl[o..o + LANES].try_into().expect("lanes");
                // SAFETY: as above.
                unsafe { K::sum_row(&mut s, lab, c.k, l, a, b, xs, y as f32, grey) };
            }
            let n = hsum(&s[5]);
            if n == 0.0 {
                continue;
            }
            let d = &mut acc[c.k as usize];
            for (q, v) in d[..5].iter_mut().zip(&s) {
                *q += hsum(v) as f64;
            }
            d[5] += n as f64;
        }
    }
}

fn nearest_any_padded(p: &Padded, centres: &[Centre], x: usize, y: usize, wsp: f32) -> u32 {
    let i = y * p.stride + x;
    let (a, b) = if p.grey { (0.0, 0.0) } else { (p.a[i], p.b[i]) };
    let mut best = (f32::INFINITY, 0u32);
    for (k, c) in centres.iter().enumerate() {
        let dx = x as f32 - c.x;
        let dy = y as f32 - c.y;
        let v = dist(p.l[i] - c.l, a - c.a, b - c.b, wsp * dx * dx, wsp * dy * dy);
        if v < best.0 {
            best = (v, k as u32);
        }
    }
    best.1
}

fn nearest_any(lab: &LabImage, centres: &[Centre], x: usize, y: usize, wsp: f32) -> u32 {
    let i = y * lab.width + x;
    let mut best = (f32::INFINITY, 0u32);
    for (k, c) in centres.iter().enumerate() {
        let dx = x as f32 - c.x;
        let dy = y as f32 - c.y;
        let v = dist(
            lab.l[i] - c.l,
            lab.a[i] - c.a,
            lab.b[i] - c.b,
            wsp * dx * dx,
            wsp * dy * dy,
        );
        if v < best.0 {
            best = (v, k as u32);
        }
    }
    best.1
}

/// Mean colour and position of each label; labels without pixels keep their centre.
pub fn update_centres(lab: &LabImage, labels: &[u32], old: &[Centre]) -> Vec<Centre> {
    let w = lab.width;
    let k = old.len();
    let rows_per = 32usize;
    let sums = labels
        .par_chunks(rows_per * w)
        .enumerate()
        .fold(
            || vec![[0.0f64; 6]; k],
            |mut acc, (ci, chunk)| {
                for (r, lrow) in chunk.chunks(w).enumerate() {
                    let y = (ci * rows_per + r) as f64;
                    let base = (ci * rows_per + r) * w;
                    let (ll, aa, bb) = (
                        &lab.l[base..base + w],
                        &lab.a[base..base + w],
                        &lab.b[base..base + w],
                    );
                    for (x, &l) in lrow.iter().enumerate() {
                        let s = &mut acc[l as usize];
                        s[0] += ll[x] as f64;
                        s[1] += aa[x] as f64;
                        s[2] += bb[x] as f64;
                        s[3] += x as f64;
                        s[4] += y;
                        s[5] += 1.0;
                    }
                }
                acc
            },
        )
        .reduce(
            || vec![[0.0f64; 6]; k],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(&b) {
                    for t in 0..6 {
                        x[t] += y[t];
                    }
                }
                a
            },
        );
    sums.iter()
        .zip(old)
        .map(|(s, o)| {
            if s[5] == 0.0 {
                *o
            } else {
                let n = s[5];
                Centre {
                    l: (s[0] / n) as f32,
                    a: (s[1] / n) as f32,
                    b: (s[2] / n) as f32,
                    x: (s[3] / n) as f32,
                    y: (s[4] / n) as f32,
                }
            }
        })
        .collect()
}

/// Split labels into 4-connected pieces; pieces under `min_size` pixels join the neighbouring
/// piece met first in raster order (the piece left of their first pixel, or above it when it
/// starts a row). Run-length union-find; [`enforce_connectivity_naive`] is its flood-fill twin.
pub fn enforce_connectivity(labels: &[u32], w: usize, h: usize, min_size: usize) -> Segmentation {
    if w == 0 || h == 0 {
        return Segmentation::compact(labels.to_vec(), w, h);
    }
    // Runs of equal labels per row, (x0, x1, label): blocks of rows in parallel, then joined.
    const ROWS: usize = 64;
    let blocks: Vec<(Vec<(u32, u32, u32)>, Vec<usize>)> = labels
        .par_chunks(ROWS * w)
        .map(|blk| {
            let mut runs = Vec::with_capacity(blk.len() / 16);
            let mut starts = Vec::with_capacity(ROWS);
            for r in blk.chunks(w) {
                starts.push(runs.len());
                let mut x0 = 0usize;
                while x0 < w {
                    let x = run_end(r, x0);
                    runs.push((x0 as u32, x as u32, r[x0]));
                    x0 = x;
                }
            }
            (runs, starts)
        })
        .collect();
    let total: usize = blocks.iter().map(|b| b.0.len()).sum();
    let mut runs: Vec<(u32, u32, u32)> = Vec::with_capacity(total);
    let mut row_start = Vec::with_capacity(h + 1);
    for (r, st) in &blocks {
        let base = runs.len();
        row_start.extend(st.iter().map(|&s| s + base));
        runs.extend_from_slice(r);
    }
    drop(blocks);
    row_start.push(runs.len());
    let n = runs.len();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(p: &mut [u32], mut i: u32) -> u32 {
        while p[i as usize] != i {
            p[i as usize] = p[p[i as usize] as usize];
            i = p[i as usize];
        }
        i
    }
    for y in 1..h {
        let (mut i, ie) = (row_start[y], row_start[y + 1]);
        let (mut j, je) = (row_start[y - 1], row_start[y]);
        while i < ie && j < je {
            let (a0, a1, la) = runs[i];
            let (b0, b1, lb) = runs[j];
            if a0 < b1 && b0 < a1 && la == lb {
                let (ra, rb) = (find(&mut parent, i as u32), find(&mut parent, j as u32));
                if ra != rb {
                    // Keep the earlier run as root, so a root is its component's first run.
                    let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
                    parent[hi as usize] = lo;
                }
            }
            if a1 < b1 {
                i += 1;
            } else {
                j += 1;
            }
        }
    }
    let mut size = vec![0usize; n];
    let mut root = vec![0u32; n];
    for r in 0..n {
        let q = find(&mut parent, r as u32);
        root[r] = q;
        size[q as usize] += (runs[r].1 - runs[r].0) as usize;
    }
    // Final labels, components in raster order of their first run (= their root).
    let mut fin = vec![u32::MAX; n];
    let mut next = 0u32;
    let mut y = 0usize;
    for r in 0..n {
        while r >= row_start[y + 1] {
            y += 1;
        }
        if root[r] as usize != r {
            continue;
        }
        let (x0, _, _) = runs[r];
        let adjacent = if x0 > 0 {
            Some(fin[root[r - 1] as usize])
        } else if y > 0 {
            // The run above covering column 0 is the first run of the previous row.
            Some(fin[root[row_start[y - 1]] as usize])
        } else {
            None
        };
        fin[r] = match adjacent {
            Some(a) if size[r] < min_size => a,
            _ => {
                next += 1;
                next - 1
            }
        };
    }
    let mut out = vec![0u32; w * h];
    out.par_chunks_mut(ROWS * w)
        .enumerate()
        .for_each(|(bi, blk)| {
            for (j, orow) in blk.chunks_mut(w).enumerate() {
                let y = bi * ROWS + j;
                for r in row_start[y]..row_start[y + 1] {
                    let (x0, x1, _) = runs[r];
                    orow[x0 as usize..x1 as usize].fill(fin[root[r] as usize]);
                }
            }
        });
    // Already compact: labels are handed out in raster order of the components' first runs,
    // and a merged piece takes an earlier label, so `next` labels appear in first-appearance
    // order (what `Segmentation::compact` would produce; the flood-fill twin's test checks it).
    Segmentation {
        width: w,
        height: h,
        labels: out,
        n_labels: next as usize,
    }
}

/// Flood-fill twin of [`enforce_connectivity`].
pub fn enforce_connectivity_naive(
    labels: &[u32],
    w: usize,
    h: usize,
    min_size: usize,
) -> Segmentation {
    let n = w * h;
    let mut out = vec![u32::MAX; n];
    let mut next = 0u32;
    let mut stack: Vec<usize> = Vec::new();
    let mut piece: Vec<usize> = Vec::new();
    for start in 0..n {
        if out[start] != u32::MAX {
            continue;
        }
        let l = labels[start];
        // Neighbouring already-final label (left or above), for merging.
        let (sx, sy) = (start % w, start / w);
        let adjacent = if sx > 0 {
            Some(out[start - 1])
        } else if sy > 0 {
            Some(out[start - w])
        } else {
            None
        };
        piece.clear();
        stack.clear();
        stack.push(start);
        out[start] = next;
        while let Some(p) = stack.pop() {
            piece.push(p);
            let (x, y) = (p % w, p / w);
            let mut visit = |q: usize| {
                if out[q] == u32::MAX && labels[q] == l {
                    out[q] = next;
                    stack.push(q);
                }
            };
            if x > 0 {
                visit(p - 1);
            }
            if x + 1 < w {
                visit(p + 1);
            }
            if y > 0 {
                visit(p - w);
            }
            if y + 1 < h {
                visit(p + w);
            }
        }
        match adjacent {
            Some(a) if piece.len() < min_size => {
                for &p in &piece {
                    out[p] = a;
                }
            }
            _ => next += 1,
        }
    }
    Segmentation::compact(out, w, h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn random_rgb(w: u32, h: u32, seed: u64) -> image::RgbImage {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        // Blocky colours plus noise, so segments have something to follow.
        let cols: Vec<[u8; 3]> = (0..16).map(|_| [rng.gen(), rng.gen(), rng.gen()]).collect();
        image::RgbImage::from_fn(w, h, |x, y| {
            let c = cols[((x / 13 + (y / 11) * 3) % 16) as usize];
            let n: i32 = rng.gen_range(-8..8);
            image::Rgb(c.map(|v| (v as i32 + n).clamp(0, 255) as u8))
        })
    }

    #[test]
    fn grey_lightness_is_the_table_formula_bit_for_bit() {
        // The vectorised grey path against the scalar `lab_f`, on a dense sweep over and beyond
        // the clamp (negative, the linear part below LAB_EPS, the table, above 1.1) and every
        // table knot, at odd lengths (vector tails).
        let t = tables();
        let mut y: Vec<f32> = (0..200_003)
            .map(|i| -0.05 + 1.25 * i as f32 / 200_000.0)
            .collect();
        y.extend((0..=CBRT_N).map(|i| 1.1 * i as f32 / CBRT_N as f32));
        y.extend([0.0, LAB_EPS, 1.1, 1.2, f32::MIN_POSITIVE, -0.0]);
        let img = GreyImage {
            width: y.len(),
            height: 1,
            data: y.clone(),
        };
        let lab = LabImage::from_linear_grey(&img);
        for (k, (&v, &got)) in y.iter().zip(&lab.l).enumerate() {
            let want = 116.0 * lab_f(v.clamp(0.0, 1.1), &t.cbrt) - 16.0;
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "y[{k}] = {v}: {got} vs {want}"
            );
        }
    }

    #[test]
    fn lab_table_matches_exact_formula() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let img =
            image::RgbImage::from_fn(64, 64, |_, _| image::Rgb([rng.gen(), rng.gen(), rng.gen()]));
        let lab = LabImage::from_rgb8(&img);
        let mut err = 0.0f64;
        for (i, p) in img.pixels().enumerate() {
            let e = lab_exact(p.0);
            err = err
                .max((e[0] - lab.l[i] as f64).abs())
                .max((e[1] - lab.a[i] as f64).abs())
                .max((e[2] - lab.b[i] as f64).abs());
        }
        assert!(err < 1e-3, "max Lab error {err}");
    }

    #[test]
    fn newton_cube_root_is_f32_accurate_over_the_lab_range() {
        let mut worst = 0.0f64;
        for k in 0..=20000 {
            let t = LAB_EPS as f64 + (1.1 - LAB_EPS as f64) * k as f64 / 20000.0;
            let got = cbrt_newton(t as f32) as f64;
            worst = worst.max((got - t.cbrt()).abs() / t.cbrt());
        }
        assert!(worst < 1e-6, "relative error {worst}");
    }

    #[test]
    fn fast_assignment_equals_brute_force() {
        let img = random_rgb(71, 53, 3);
        let lab = LabImage::from_rgb8(&img);
        let slic = Slic {
            n_segments: 30,
            ..Slic::default()
        };
        let mut centres = slic.initial_centres(&lab);
        for _ in 0..3 {
            let a = slic.assign(&lab, &centres);
            let b = slic.assign_brute_force(&lab, &centres);
            assert_eq!(a, b);
            centres = update_centres(&lab, &a, &centres);
        }
        // Grey path too.
        let grey = crate::image::rgb_to_linear_grey(&img);
        let lab = LabImage::from_linear_grey(&grey);
        let centres = slic.initial_centres(&lab);
        assert_eq!(
            slic.assign(&lab, &centres),
            slic.assign_brute_force(&lab, &centres)
        );
    }

    #[test]
    fn fused_update_matches_update_centres() {
        // Width not a multiple of the lane count, windows clipped at every border.
        let img = random_rgb(83, 61, 5);
        let grey = crate::image::rgb_to_linear_grey(&img);
        for lab in [LabImage::from_rgb8(&img), LabImage::from_linear_grey(&grey)] {
            let slic = Slic {
                n_segments: 40,
                ..Slic::default()
            };
            let p = Padded::new(&lab);
            let mut c = slic.initial_centres(&lab);
            for _ in 0..3 {
                let mut labels = vec![0u32; 83 * 61];
                let fused = slic.assign_fused(&p, &c, &mut labels, true);
                assert_eq!(labels, slic.assign_brute_force(&lab, &c));
                let slow = update_centres(&lab, &labels, &c);
                for (a, b) in fused.iter().zip(&slow) {
                    let d = [a.l - b.l, a.a - b.a, a.b - b.b, a.x - b.x, a.y - b.y];
                    assert!(d.iter().all(|v| v.abs() < 1e-3), "{a:?} vs {b:?}");
                }
                // Centres move between rounds (the test exercises changing windows).
                assert!(slow.iter().zip(&c).any(|(a, b)| (a.x - b.x).abs() > 0.1));
                c = slow;
            }
        }
    }

    #[test]
    fn portable_tile_kernels_equal_the_dispatched_ones() {
        // On an AVX-512 machine this compares the intrinsics with the portable lane loops
        // (elsewhere both sides run the same code and the test is trivially true).
        let img = random_rgb(83, 61, 6);
        let grey = crate::image::rgb_to_linear_grey(&img);
        for lab in [LabImage::from_rgb8(&img), LabImage::from_linear_grey(&grey)] {
            let slic = Slic {
                n_segments: 40,
                ..Slic::default()
            };
            let p = Padded::new(&lab);
            let mut c = slic.initial_centres(&lab);
            for _ in 0..3 {
                let mut fast = vec![0u32; 83 * 61];
                let mut port = vec![0u32; 83 * 61];
                let cf = slic.assign_fused_with(&p, &c, &mut fast, true, false);
                let cp = slic.assign_fused_with(&p, &c, &mut port, true, true);
                assert_eq!(fast, port);
                assert_eq!(cf, cp);
                c = cf;
            }
        }
    }

    #[test]
    fn padded_lab_from_rgb8_equals_padding_the_lab_image() {
        let img = random_rgb(83, 61, 7);
        let direct = Padded::from_rgb8(&img);
        let via = Padded::new(&LabImage::from_rgb8(&img));
        assert_eq!(direct.stride, via.stride);
        assert_eq!(direct.l, via.l);
        assert_eq!(direct.a, via.a);
        assert_eq!(direct.b, via.b);
        // And the whole segmentation through either path.
        let slic = Slic {
            n_segments: 40,
            ..Slic::default()
        };
        assert_eq!(
            slic.segment_rgb8(&img),
            slic.segment_lab(&LabImage::from_rgb8(&img))
        );
    }

    #[test]
    fn segments_are_connected_and_follow_edges() {
        let img = random_rgb(96, 80, 4);
        let slic = Slic {
            n_segments: 60,
            ..Slic::default()
        };
        let seg = slic.segment_rgb8(&img);
        assert!(seg.n_labels > 30 && seg.n_labels < 120, "{}", seg.n_labels);
        // Run-based connectivity equals the flood fill, on raw assignments too.
        let lab = LabImage::from_rgb8(&img);
        let raw = slic.assign(&lab, &slic.initial_centres(&lab));
        for min in [1, 20, 200] {
            assert_eq!(
                enforce_connectivity(&raw, 96, 80, min),
                enforce_connectivity_naive(&raw, 96, 80, min)
            );
        }
        // Every label is one 4-connected piece.
        let again = enforce_connectivity(&seg.labels, seg.width, seg.height, 1);
        assert_eq!(again.n_labels, seg.n_labels);
        // Boundary recall of the colour blocks' edges is high.
        let grey: Vec<f32> = img
            .pixels()
            .map(|p| {
                ((p.0[0] as u32 / 32) * 64 + (p.0[1] as u32 / 32) * 8 + p.0[2] as u32 / 32) as f32
            })
            .collect();
        let _ = grey;
        let blocks: Vec<f32> = (0..96 * 80)
            .map(|i| ((i % 96) / 13 + ((i / 96) / 11) * 3) as f32 % 16.0)
            .collect();
        let truth = crate::superpixel::boundary::jumps(&blocks, 96, 80, 0.5);
        let r = crate::superpixel::boundary_recall(&seg, &truth, 2).unwrap();
        assert!(r > 0.8, "boundary recall {r}");
        // A regular grid (no colour) recalls much less.
        let grid = Segmentation::compact(
            (0..96 * 80)
                .map(|i| ((i % 96) / 12 + (i / 96) / 10 * 8) as u32)
                .collect(),
            96,
            80,
        );
        let rg = crate::superpixel::boundary_recall(&grid, &truth, 2).unwrap();
        assert!(r > rg + 0.1, "slic {r} vs grid {rg}");
    }
}
