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
//! arithmetic vectorises) the XYZ matrix and the cube root by a bit-level first guess and three
//! Newton steps (relative error < 1e-6, tested; Lab error < 1e-3 against the f64 formula, tested).
//! Grey images use `L` only (tabulated cube root). The planes are copied once per segmentation
//! into rows padded to whole 16-lane vectors (`Padded`), so every centre's window, rounded up,
//! is whole vectors; lanes past the window are masked to an infinite distance. The assignment
//! runs over bands of 16 rows in parallel (each thread has its own band distance buffer; every
//! centre touching the band scans its rows), compiled for AVX-512 or AVX2 at run time with the
//! same arithmetic in the same order as the brute-force twin ([`Slic::assign_brute_force`]),
//! so labels are bit-identical (tested). The centre update is fused into the same pass: each
//! band, still in cache, adds its label runs to the centre sums (Lab in f32 partial sums per run,
//! x and y in closed form, totals in f64); a test bounds the difference to [`update_centres`]
//! (the f64 per-pixel twin) by 1e-3. No early stop: `max_iter` rounds are always run.
//!
//! Measured (`svaf-calib autofocus bench`, which runs scikit-image 0.26 in the same run; K=1000,
//! m=10, 10 iterations, 1224x1024): before, 122 ms (quiet) / 230 ms (loaded); after, 83 ms
//! against scikit-image's 1029 ms in the same run (1/12.3, load average 2.6) and 132 ms against
//! 1727 ms (1/13.1, load 4.3), other sessions building. Target 1/20: not reached. Boundary
//! recall unchanged at 0.7230 (scikit-image 0.7353, -1.7 %).
//!
//! # Failure behaviour
//! `n_segments` is clamped to `[1, N]`; an empty image gives an empty segmentation.

use super::Segmentation;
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

#[inline]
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
/// caller's select discards): a bit-level first guess (within 4 %) and three Newton steps, all
/// lane-wise arithmetic so the loop vectorises.
#[inline(always)]
fn cbrt_newton(t: f32) -> f32 {
    let mut y = f32::from_bits(t.to_bits() / 3 + 0x2a51_4067);
    for _ in 0..3 {
        y = (2.0 / 3.0) * y + (1.0 / 3.0) * t / (y * y);
    }
    y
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
        let l = img
            .data
            .par_iter()
            .map(|&y| 116.0 * lab_f(y.clamp(0.0, 1.1), &t.cbrt) - 16.0)
            .collect();
        let n = img.data.len();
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
        let (w, h) = (lab.width, lab.height);
        let s = self.step(w, h);
        let nx = ((w as f32 / s).round() as usize).max(1);
        let ny = ((h as f32 / s).round() as usize).max(1);
        let mut c = Vec::with_capacity(nx * ny);
        for j in 0..ny {
            for i in 0..nx {
                let x = (i as f32 + 0.5) * w as f32 / nx as f32;
                let y = (j as f32 + 0.5) * h as f32 / ny as f32;
                let p = (y as usize).min(h - 1) * w + (x as usize).min(w - 1);
                c.push(Centre {
                    l: lab.l[p],
                    a: lab.a[p],
                    b: lab.b[p],
                    x,
                    y,
                });
            }
        }
        c
    }

    /// Segment an 8-bit sRGB image.
    pub fn segment_rgb8(&self, rgb: &image::RgbImage) -> Segmentation {
        self.segment_lab(&LabImage::from_rgb8(rgb))
    }

    /// Segment a linear grey image (L* only).
    pub fn segment_grey(&self, img: &GreyImage) -> Segmentation {
        self.segment_lab(&LabImage::from_linear_grey(img))
    }

    /// Segment a CIELAB image.
    pub fn segment_lab(&self, lab: &LabImage) -> Segmentation {
        let (w, h) = (lab.width, lab.height);
        if w == 0 || h == 0 {
            return Segmentation {
                width: w,
                height: h,
                labels: Vec::new(),
                n_labels: 0,
            };
        }
        let mut centres = self.initial_centres(lab);
        let mut labels = vec![0u32; w * h];
        let p = Padded::new(lab);
        let iters = self.max_iter.max(1);
        for it in 0..iters {
            // The last round's update is not needed (only its labels are).
            centres = self.assign_fused(&p, &centres, &mut labels, it + 1 < iters);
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
                || BandState::new(p.stride, nk),
                |mut st, (bi, out)| {
                    band_dispatch(p, centres, &wins, wsp, bi * BAND, out, &mut st);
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
    fn new(lab: &LabImage) -> Self {
        let (w, h) = (lab.width, lab.height);
        let stride = w.div_ceil(LANES) * LANES + LANES;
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

/// Per-thread scratch of the banded assignment: the band's distances and labels (padded rows)
/// and the running centre sums `[l, a, b, x, y, n]`.
struct BandState {
    dist: Vec<f32>,
    lab: Vec<u32>,
    acc: Vec<[f64; 6]>,
}

impl BandState {
    fn new(stride: usize, k: usize) -> Self {
        Self {
            dist: vec![f32::INFINITY; BAND * stride],
            lab: vec![u32::MAX; BAND * stride],
            acc: vec![[0.0; 6]; k],
        }
    }
}

/// [`band`], compiled for AVX-512 or AVX2 when the CPU has them (same arithmetic in the same
/// order, wider lanes: results are bit-identical to the baseline build).
fn band_dispatch(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: AVX-512 F is available (checked just above).
            return unsafe { band_avx512(p, centres, wins, wsp, r0, out, st) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is available (checked just above).
            return unsafe { band_avx2(p, centres, wins, wsp, r0, out, st) };
        }
    }
    band(p, centres, wins, wsp, r0, out, st)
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
    band(p, centres, wins, wsp, r0, out, st)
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
    band(p, centres, wins, wsp, r0, out, st)
}

/// Assign the rows `r0..` of one band (`out`: their labels, `width` per row), then add the
/// band's pixels to the centre sums when `st.acc` is not empty.
#[inline(always)]
fn band(
    p: &Padded,
    centres: &[Centre],
    wins: &[[u32; 4]],
    wsp: f32,
    r0: usize,
    out: &mut [u32],
    st: &mut BandState,
) {
    let (w, stride) = (p.width, p.stride);
    let nrows = out.len() / w;
    let r1 = r0 + nrows;
    let dist = &mut st.dist[..nrows * stride];
    let labs = &mut st.lab[..nrows * stride];
    // Labels need no reset: a pixel is unassigned while its distance is infinite.
    dist.fill(f32::INFINITY);
    for (k, (c, win)) in centres.iter().zip(wins).enumerate() {
        let (y0, y1) = ((win[2] as usize).max(r0), (win[3] as usize).min(r1));
        let (x0, x1) = (win[0] as usize, win[1] as usize);
        if y0 >= y1 || x0 >= x1 {
            continue;
        }
        let span = (x1 - x0).div_ceil(LANES) * LANES;
        let x1f = x1 as f32;
        let xr = &p.xs[x0..x0 + span];
        for y in y0..y1 {
            let dy = y as f32 - c.y;
            let wdy2 = wsp * (dy * dy);
            let src = y * stride + x0;
            let o = (y - r0) * stride + x0;
            let d = &mut dist[o..o + span];
            let kk = &mut labs[o..o + span];
            if p.grey {
                let l = &p.l[src..src + span];
                row_lanes(xr, l, l, l, d, kk, c, k as u32, wsp, wdy2, x1f, true);
            } else {
                let (l, a, b) = (
                    &p.l[src..src + span],
                    &p.a[src..src + span],
                    &p.b[src..src + span],
                );
                row_lanes(xr, l, a, b, d, kk, c, k as u32, wsp, wdy2, x1f, false);
            }
        }
    }
    for (r, orow) in out.chunks_mut(w).enumerate() {
        let y = r0 + r;
        let lrow = &mut labs[r * stride..r * stride + w];
        let drow = &dist[r * stride..r * stride + w];
        if drow.iter().fold(false, |a, &d| a | (d == f32::INFINITY)) {
            for (x, (l, &d)) in lrow.iter_mut().zip(drow).enumerate() {
                if d == f32::INFINITY {
                    *l = nearest_any_padded(p, centres, x, y, wsp);
                }
            }
        }
        orow.copy_from_slice(lrow);
        if st.acc.is_empty() {
            continue;
        }
        // Centre sums run by run (labels come in runs along a row): Lab in f32 partial sums
        // of 8 lanes per run (runs are at most a window wide, ~2S px), x and y in closed form.
        let base = y * stride;
        let (pl, pa, pb) = (&p.l[base..base + w], &p.a, &p.b);
        let mut x = 0usize;
        while x < w {
            let k = lrow[x];
            let e = run_end(lrow, x);
            let sl = sum_f32(&pl[x..e]);
            let (sa, sb) = if p.grey {
                (0.0, 0.0)
            } else {
                (
                    sum_f32(&pa[base + x..base + e]),
                    sum_f32(&pb[base + x..base + e]),
                )
            };
            let n = (e - x) as f64;
            let s = &mut st.acc[k as usize];
            s[0] += sl;
            s[1] += sa;
            s[2] += sb;
            s[3] += (x + e - 1) as f64 * n * 0.5;
            s[4] += y as f64 * n;
            s[5] += n;
            x = e;
        }
    }
}

/// One centre over one padded row span (all slices a multiple of [`LANES`] long): lanes with
/// `x < x1f` take the centre where its distance is strictly lower (ties keep the lower index,
/// as the brute force does). `grey`: the chroma terms are zero (`a`, `b` are not read).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn row_lanes(
    xr: &[f32],
    l: &[f32],
    a: &[f32],
    b: &[f32],
    d: &mut [f32],
    kk: &mut [u32],
    c: &Centre,
    k: u32,
    wsp: f32,
    wdy2: f32,
    x1f: f32,
    grey: bool,
) {
    let it = xr
        .chunks_exact(LANES)
        .zip(l.chunks_exact(LANES))
        .zip(a.chunks_exact(LANES))
        .zip(b.chunks_exact(LANES))
        .zip(d.chunks_exact_mut(LANES))
        .zip(kk.chunks_exact_mut(LANES));
    for (((((xc, lc), ac), bc), dc), kc) in it {
        let xc: &[f32; LANES] = xc.try_into().expect("lanes");
        let lc: &[f32; LANES] = lc.try_into().expect("lanes");
        let ac: &[f32; LANES] = ac.try_into().expect("lanes");
        let bc: &[f32; LANES] = bc.try_into().expect("lanes");
        let dc: &mut [f32; LANES] = dc.try_into().expect("lanes");
        let kc: &mut [u32; LANES] = kc.try_into().expect("lanes");
        for i in 0..LANES {
            let dx = xc[i] - c.x;
            let v = if grey {
                dist(lc[i] - c.l, 0.0, 0.0, wsp * (dx * dx), wdy2)
            } else {
                dist(lc[i] - c.l, ac[i] - c.a, bc[i] - c.b, wsp * (dx * dx), wdy2)
            };
            let v = if xc[i] < x1f { v } else { f32::INFINITY };
            let (dd, kv) = (dc[i], kc[i]);
            let better = v < dd;
            dc[i] = if better { v } else { dd };
            kc[i] = if better { k } else { kv };
        }
    }
}

/// End of the run of values equal to `r[x0]` that starts at `x0` (blocks of 8 compared at once:
/// runs are tens of pixels long).
#[inline(always)]
fn run_end(r: &[u32], x0: usize) -> usize {
    let v = r[x0];
    let mut x = x0 + 1;
    while x + 8 <= r.len() && r[x..x + 8].iter().fold(true, |a, &q| a & (q == v)) {
        x += 8;
    }
    while x < r.len() && r[x] == v {
        x += 1;
    }
    x
}

/// Sum in 8 f32 lanes (vectorises), returned as f64.
#[inline(always)]
fn sum_f32(v: &[f32]) -> f64 {
    let mut acc = [0.0f32; 8];
    let mut it = v.chunks_exact(8);
    for c in &mut it {
        for i in 0..8 {
            acc[i] += c[i];
        }
    }
    let tail: f32 = it.remainder().iter().sum();
    acc.iter().map(|&v| v as f64).sum::<f64>() + tail as f64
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
    // Runs of equal labels per row.
    let mut runs: Vec<(u32, u32, u32)> = Vec::with_capacity(h * 64); // (x0, x1, label)
    let mut row_start = Vec::with_capacity(h + 1);
    for y in 0..h {
        row_start.push(runs.len());
        let r = &labels[y * w..(y + 1) * w];
        let mut x0 = 0usize;
        while x0 < w {
            let x = run_end(r, x0);
            runs.push((x0 as u32, x as u32, r[x0]));
            x0 = x;
        }
    }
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
    for y in 0..h {
        for r in row_start[y]..row_start[y + 1] {
            let (x0, x1, _) = runs[r];
            out[y * w + x0 as usize..y * w + x1 as usize].fill(fin[root[r] as usize]);
        }
    }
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
