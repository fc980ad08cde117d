//! Coarse-to-fine disparity search over a 2x2-mean pyramid (the fast estimator).
//!
//! # Scheme
//! * Levels `0..=K`: level `k` is the views averaged over `2^k x 2^k` blocks, its labels the
//!   full-resolution label at each block's centre. `K` is the largest level at which the search
//!   range is still >= 4 px and the image >= 16 x 8 px (at most 5).
//! * Coarsest level: every shift in `+-(ceil(max / 2^K) + 1)`, per region, with the same
//!   penalised mean cost as [`super::BruteForce`] (noise `sigma / 2^k`, the level's pixel count).
//! * Each finer level: a window of `+-3` px around `round(2 d)` of the coarser sub-pixel
//!   estimate. A region whose minimum lies on its window's edge (and not on the search limit)
//!   is searched again around it, up to 4 times, so the result is the same local minimum the
//!   exhaustive search would find whenever the coarse levels put the window in its basin. The
//!   window slides: it keeps the `hw + 1` shifts it shares with the old one and evaluates only
//!   the `hw` beyond the old edge (tested against a fresh window at the final centres).
//! * Level 0 also walks from zero (the focus the loop just set), the second hypothesis for
//!   fine texture whose coarse minimum sat in a wrong basin; the lower penalised cost wins. A
//!   walk whose next shift lies in the main search's final window has joined that basin and
//!   stops without a result of its own (those shifts are not evaluated twice: about 7 % of
//!   the level-0 pixel-shifts on the benchmark's tracking frame, `docs/notes/pdaf-real-time.md`).
//! * [`DisparityEstimator::estimate_near`] runs level 0 alone, its window walk started at
//!   each region's hint (no coarse levels, no second hypothesis): the quadrants of
//!   [`crate::pdaf::FocalSurface::Quadrants`], whose disparity is near their region's.
//!   Tested against the exhaustive search from hints up to 2.4 px off.
//! * Level 0 ends with the shared parabola and confidence (`finish` in the parent module),
//!   so on the same data the two estimators agree to rounding when the coarse levels find the
//!   global basin (tested).
//!
//! # Cost
//! Per level one pass over each label run (runs found once per level) for every shift: 7 per
//! window, plus the zero basin and the confidence spans at level 0 (about 20 shifts per pixel
//! there, which is most of the time). The SSD of a run is an AVX2 or AVX-512 kernel with one
//! masked tail load (portable 8-lane code without them); rows are split into blocks processed
//! in parallel. On the benchmark's 1224x1024 robot pair with ~550 regions and a +-112 px range
//! the estimate is about half of a tracking step on 2 cores (`docs/benchmarks.md`, "PDAF").
//!
//! # Failure behaviour
//! A region with no pixel at a coarse level starts the next level at 0. A periodic texture can
//! put the coarse minimum in a wrong basin (then the result is a wrong local minimum with high
//! confidence, as for any block matcher); a textureless region gets the prior's 0 and a low
//! confidence.

use super::{check_inputs, check_near, check_seams, drop_thin_support, finish, noise_sigma};
use super::{prior, RowSeams};
use super::{DisparityEstimator, DisparityParams, FocusSeams, RegionDisparity};
use crate::error::Result;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use rayon::prelude::*;
use std::borrow::Cow;

/// The coarse-to-fine estimator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Pyramid;

/// One pyramid level: the views, and the label image as runs of one label per row (walked by
/// every cost pass, so found once per level).
struct Level<'a> {
    w: usize,
    h: usize,
    l: Cow<'a, [f32]>,
    r: Cow<'a, [f32]>,
    /// Runs `(x0, x1, label)` in row order; row `y`'s are `runs[row_start[y]..row_start[y + 1]]`.
    /// With focus seams a run is also cut at every seam.
    runs: Vec<(u32, u32, u32)>,
    /// Per run, the interval `[lo, hi)` its pixels' partners must lie in: the row between the
    /// seams around the run (`[0, w)` without seams).
    bounds: Vec<(u32, u32)>,
    row_start: Vec<usize>,
    /// Pixels per label.
    n_px: Vec<usize>,
    /// Seams: a shift keeping fewer than this share of the pixels the image borders alone
    /// would leave is not evaluated (0: no seams, no floor).
    min_share: f64,
}

impl<'a> Level<'a> {
    /// `seams`: the full-resolution seams with their support floor ([`Level::min_share`]), the
    /// full-resolution height and this level's block size `b`, when seams cut the support. A
    /// level pixel lies in the full-resolution span that holds its block's centre sample (the
    /// one its label comes from), so a level seam sits at the first level pixel whose centre
    /// is at or past a full-resolution seam of the centre row.
    fn new(
        w: usize,
        h: usize,
        l: Cow<'a, [f32]>,
        r: Cow<'a, [f32]>,
        labels: &[u32],
        nr: usize,
        seams: Option<(&RowSeams, f64, usize, usize)>,
    ) -> Self {
        // Rows in parallel blocks, concatenated in row order (the same runs as one pass).
        let block_rows = 64usize;
        // Per block: its runs and their bounds, its rows' starts within them, its pixels per
        // label.
        type Block = (
            Vec<(u32, u32, u32)>,
            Vec<(u32, u32)>,
            Vec<usize>,
            Vec<usize>,
        );
        let parts: Vec<Block> = labels[..w * h]
            .par_chunks((w * block_rows).max(1))
            .enumerate()
            .map(|(bi, blk)| {
                let mut runs = Vec::with_capacity(blk.len() / 16 + 1);
                let mut bounds = Vec::with_capacity(blk.len() / 16 + 1);
                let mut starts = Vec::with_capacity(block_rows);
                let mut n_px = vec![0usize; nr];
                let mut cuts: Vec<u32> = Vec::new();
                for (i, labs) in blk.chunks(w.max(1)).enumerate() {
                    starts.push(runs.len());
                    let y = bi * block_rows + i;
                    if let Some((all, _, h0, b)) = seams {
                        cuts.clear();
                        let ys = (y * b + b / 2).min(h0 - 1);
                        for &c in all.row(ys) {
                            let ck = (c as usize).saturating_sub(b / 2).div_ceil(b) as u32;
                            if ck > 0 && (ck as usize) < w && cuts.last() != Some(&ck) {
                                cuts.push(ck);
                            }
                        }
                    }
                    // The next seam after the current run's start, walked along the row.
                    let mut j = 0usize;
                    crate::superpixel::for_runs(labs, |lab, x0, x1| {
                        n_px[lab] += x1 - x0;
                        let (mut a, x1) = (x0 as u32, x1 as u32);
                        while j < cuts.len() && cuts[j] <= a {
                            j += 1;
                        }
                        let mut lo = if j > 0 { cuts[j - 1] } else { 0 };
                        while j < cuts.len() && cuts[j] < x1 {
                            runs.push((a, cuts[j], lab as u32));
                            bounds.push((lo, cuts[j]));
                            (lo, a) = (cuts[j], cuts[j]);
                            j += 1;
                        }
                        let hi = cuts.get(j).copied().unwrap_or(w as u32);
                        runs.push((a, x1, lab as u32));
                        bounds.push((lo, hi));
                    });
                }
                (runs, bounds, starts, n_px)
            })
            .collect();
        let total: usize = parts.iter().map(|p| p.0.len()).sum();
        let mut runs = Vec::with_capacity(total);
        let mut bounds = Vec::with_capacity(total);
        let mut row_start = Vec::with_capacity(h + 1);
        let mut n_px = vec![0usize; nr];
        for (r, bd, st, np) in parts {
            let base = runs.len();
            row_start.extend(st.iter().map(|s| s + base));
            runs.extend_from_slice(&r);
            bounds.extend_from_slice(&bd);
            n_px.iter_mut().zip(&np).for_each(|(a, b)| *a += b);
        }
        row_start.push(runs.len());
        Level {
            w,
            h,
            l,
            r,
            runs,
            bounds,
            row_start,
            n_px,
            min_share: seams.map_or(0.0, |s| s.1),
        }
    }
}

/// The `w x h` image `src` sampled at the centre of each `b x b` block, `w2 x h2` blocks
/// (a level's labels).
fn centre_samples<T: Copy + Default + Send + Sync>(
    src: &[T],
    (w, h): (usize, usize),
    (w2, h2): (usize, usize),
    b: usize,
) -> Vec<T> {
    let mut out = vec![T::default(); w2 * h2];
    out.par_chunks_mut(w2.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let ys = (y * b + b / 2).min(h - 1);
            let src = &src[ys * w..(ys + 1) * w];
            for (x, o) in row.iter_mut().enumerate() {
                *o = src[(x * b + b / 2).min(w - 1)];
            }
        });
    out
}

/// 2x2 block means of a `w x h` image (odd last row/column dropped).
fn half(src: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (w2, h2) = (w / 2, h / 2);
    let mut out = vec![0.0f32; w2 * h2];
    out.par_chunks_mut(w2.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let a = &src[2 * y * w..][..2 * w2];
            let b = &src[(2 * y + 1) * w..][..2 * w2];
            // Pairs by chunks (no index checks; vectorises), the same sums in the same order.
            for ((o, p), q) in row.iter_mut().zip(a.chunks_exact(2)).zip(b.chunks_exact(2)) {
                *o = 0.25 * (p[0] + p[1] + q[0] + q[1]);
            }
        });
    out
}

/// Sum of squared differences of two runs of equal length in 8 independent f32 lanes,
/// pairwise-reduced at the end (the portable kernel): a sequential f32 sum does not vectorise
/// (its order is fixed). The lanes change only the rounding (f32 over one run of at most a row,
/// added to f64 per run; tested against the sequential f64 sum).
#[inline(always)]
pub(crate) fn ssd_lanes(a: &[f32], b: &[f32]) -> f32 {
    const L: usize = 8;
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f32; L];
    let ca = a.chunks_exact(L);
    let cb = b.chunks_exact(L);
    let (ta, tb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for i in 0..L {
            let e = x[i] - y[i];
            acc[i] += e * e;
        }
    }
    for (i, (x, y)) in ta.iter().zip(tb).enumerate() {
        let e = x - y;
        acc[i] += e * e;
    }
    let mut m = L;
    while m > 1 {
        m /= 2;
        for i in 0..m {
            acc[i] += acc[i + m];
        }
    }
    acc[0]
}

/// Per region and window shift: sum of squared differences and count. Layout `r * nk + k`,
/// shift `centres[r] - hw + k`; shifts outside `[-lim, lim]` are skipped.
fn window_costs(
    lv: &Level,
    nr: usize,
    centres: &[i64],
    hw: i64,
    lim: i64,
    active: &[bool],
) -> (Vec<f64>, Vec<u32>) {
    let offsets: Vec<i64> = (-hw..=hw).collect();
    offset_costs(lv, nr, centres, &offsets, lim, active)
}

/// The cost pass over rows `ys` into `sum`/`cnt` (see [`offset_costs`]).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn rows_costs(
    lv: &Level,
    ys: std::ops::Range<usize>,
    centres: &[i64],
    offsets: &[i64],
    lim: i64,
    active: &[bool],
    sum: &mut [f64],
    cnt: &mut [u32],
    cnt_img: &mut [u32],
    ssd: impl Fn(&[f32], &[f32]) -> f32,
    multi: impl Fn(&[f32], &[f32], &[usize], &mut [f32]),
) {
    let nk = offsets.len();
    let w = lv.w;
    let omin = offsets.iter().copied().min().unwrap_or(0);
    let omax = offsets.iter().copied().max().unwrap_or(0);
    // Shifts relative to the smallest (the multi-shift path reads the row from there).
    let mut rel = [0usize; MULTI_MAX];
    for (r, &o) in rel.iter_mut().zip(offsets) {
        *r = (o - omin) as usize;
    }
    let mut out = [0.0f32; MULTI_MAX];
    for y in ys {
        let lrow = &lv.l[y * w..(y + 1) * w];
        let rrow = &lv.r[y * w..(y + 1) * w];
        let span = lv.row_start[y]..lv.row_start[y + 1];
        for (&(x0, x1, lab), &(lo, hi)) in lv.runs[span.clone()].iter().zip(&lv.bounds[span]) {
            let r = lab as usize;
            if !active[r] {
                continue;
            }
            let (x0, x1, lo, hi) = (x0 as i64, x1 as i64, lo as i64, hi as i64);
            let c = centres[r];
            let in_lim = nk <= MULTI_MAX && c + omin >= -lim && c + omax <= lim;
            // Every shift in range and the whole run's partners inside [lo, hi) at each: the
            // view's run is loaded once for all shifts (the same sums as the per-shift path
            // below). Between seams, the middle of the run, whose partners lie in [lo, hi) at
            // every shift, still goes through that kernel and only the run's ends shift by
            // shift (runs bounded by the image alone keep the per-shift path, as before).
            let whole = in_lim && x0 + c + omin >= lo && x1 + c + omax <= hi;
            let (ia, ib) = if whole {
                (x0, x1)
            } else {
                (x0.max(lo - c - omin), x1.min(hi - c - omax))
            };
            let middle =
                whole || (in_lim && (lo > 0 || hi < w as i64) && ib - ia >= MULTI_MIN_MIDDLE);
            if middle {
                let from = (ia + c + omin) as usize;
                let to = (ib + c + omax) as usize;
                multi(
                    &lrow[ia as usize..ib as usize],
                    &rrow[from..to],
                    &rel[..nk],
                    &mut out[..nk],
                );
            }
            if whole {
                for (k, &v) in out[..nk].iter().enumerate() {
                    sum[r * nk + k] += v as f64;
                    cnt[r * nk + k] += (x1 - x0) as u32;
                }
                if !cnt_img.is_empty() {
                    for c in &mut cnt_img[r * nk..(r + 1) * nk] {
                        *c += (x1 - x0) as u32;
                    }
                }
                continue;
            }
            for (k, &o) in offsets.iter().enumerate() {
                let d = centres[r] + o;
                if d.abs() > lim {
                    continue;
                }
                if !cnt_img.is_empty() {
                    let n = x1.min(w as i64 - d) - x0.max(-d);
                    cnt_img[r * nk + k] += n.max(0) as u32;
                }
                // x in [x0, x1) with x + d in [lo, hi).
                let xa = x0.max(lo - d);
                let xb = x1.min(hi - d);
                if xb <= xa {
                    continue;
                }
                let piece = |a: i64, b: i64| {
                    ssd(
                        &lrow[a as usize..b as usize],
                        &rrow[(a + d) as usize..(b + d) as usize],
                    ) as f64
                };
                sum[r * nk + k] += if middle {
                    // [xa, xb) holds [ia, ib) (valid at every shift).
                    out[k] as f64
                        + if ia > xa { piece(xa, ia) } else { 0.0 }
                        + if xb > ib { piece(ib, xb) } else { 0.0 }
                } else {
                    piece(xa, xb)
                };
                cnt[r * nk + k] += (xb - xa) as u32;
            }
        }
    }
}

/// Shortest run middle worth a multi-shift pass of its own ([`rows_costs`]), pixels.
const MULTI_MIN_MIDDLE: i64 = 8;

/// Most shifts of one run evaluated together ([`rows_costs`]): the level-0 window (7) and the
/// confidence spans (6).
const MULTI_MAX: usize = 8;

/// `out[k]` = SSD of `a` against `row[starts[k]..starts[k] + a.len()]`, one shift at a time with
/// `ssd` (the portable and AVX2 paths).
#[inline(always)]
fn multi_each(
    a: &[f32],
    row: &[f32],
    starts: &[usize],
    out: &mut [f32],
    ssd: impl Fn(&[f32], &[f32]) -> f32,
) {
    for (o, &s) in out.iter_mut().zip(starts) {
        *o = ssd(a, &row[s..s + a.len()]);
    }
}

/// [`rows_costs`] compiled for a set of CPU features, with that set's SSD kernel inlined.
macro_rules! rows_costs_for {
    ($name:ident, $features:literal, $kernel:ident, $multi:expr) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        unsafe fn $name(
            lv: &Level,
            ys: std::ops::Range<usize>,
            centres: &[i64],
            offsets: &[i64],
            lim: i64,
            active: &[bool],
            sum: &mut [f64],
            cnt: &mut [u32],
            cnt_img: &mut [u32],
        ) {
            // SAFETY: called only where the CPU has these features (the caller checks).
            rows_costs(
                lv,
                ys,
                centres,
                offsets,
                lim,
                active,
                sum,
                cnt,
                cnt_img,
                |a, b| unsafe { $kernel(a, b) },
                $multi,
            )
        }
    };
}
rows_costs_for!(
    rows_costs_avx2,
    "avx2,fma",
    ssd_avx2,
    |a: &[f32], row: &[f32], st: &[usize], out: &mut [f32]| {
        // SAFETY: inside a function compiled for (and called only with) AVX2 and FMA.
        multi_each(a, row, st, out, |x, y| unsafe { ssd_avx2(x, y) })
    }
);
rows_costs_for!(
    rows_costs_avx512,
    "avx512f,avx2,fma",
    ssd_avx512,
    |a: &[f32], row: &[f32], st: &[usize], out: &mut [f32]| {
        // SAFETY: inside a function compiled for (and called only with) AVX-512F; `rows_costs`
        // passes `row` as the span from the smallest shift's start to the largest shift's end,
        // so every `st[k] + a.len()` (relative shifts) lies inside it, one output per shift.
        unsafe { ssd_multi_avx512(a, row, st, out) }
    }
);

/// [`ssd_avx512`] of one run `a` against several runs of `row` (`row[starts[k]..][..a.len()]`
/// into `out[k]`), loading `a` once per 16 lanes: each sum is bit-identical to
/// [`ssd_avx512`] on the same pair (the same loads, subtractions, fused multiply-adds and
/// reduction; tested). At most [`MULTI_MAX`] shifts.
///
/// # Safety
/// The CPU must support AVX-512F.
///
/// `row[starts[k]..starts[k] + a.len()]` must lie inside `row` for every `k`, and `out` be as
/// long as `starts` (checked in debug builds only: this is the estimator's inner loop, and
/// its one caller derives both from the run's bounds).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn ssd_multi_avx512(a: &[f32], row: &[f32], starts: &[usize], out: &mut [f32]) {
    #[target_feature(enable = "avx512f")]
    #[inline]
    unsafe fn fixed<const N: usize>(a: &[f32], row: &[f32], starts: &[usize], out: &mut [f32]) {
        use std::arch::x86_64::*;
        let n = a.len();
        let mut st = [0usize; N];
        st.copy_from_slice(starts);
        let (pa, pb) = (a.as_ptr(), row.as_ptr());
        // SAFETY (all loads below): a[i..i + 16] and row[st[k] + i..][..16] lie within the
        // slices (i + 16 <= n, st[k] + n <= row.len(), checked by the caller), and the masked
        // tail reads only lanes below n.
        let mut acc = [_mm512_setzero_ps(); N];
        let mut i = 0usize;
        while i + 16 <= n {
            let x = unsafe { _mm512_loadu_ps(pa.add(i)) };
            for k in 0..N {
                let e = unsafe { _mm512_sub_ps(x, _mm512_loadu_ps(pb.add(st[k] + i))) };
                acc[k] = _mm512_fmadd_ps(e, e, acc[k]);
            }
            i += 16;
        }
        if i < n {
            let m: __mmask16 = ((1u32 << (n - i)) - 1) as u16;
            let x = unsafe { _mm512_maskz_loadu_ps(m, pa.add(i)) };
            for k in 0..N {
                let e = unsafe { _mm512_sub_ps(x, _mm512_maskz_loadu_ps(m, pb.add(st[k] + i))) };
                acc[k] = _mm512_fmadd_ps(e, e, acc[k]);
            }
        }
        for k in 0..N {
            out[k] = _mm512_reduce_add_ps(acc[k]);
        }
    }
    debug_assert_eq!(starts.len(), out.len(), "one output per shift");
    debug_assert!(
        starts.iter().all(|&s| s + a.len() <= row.len()),
        "every shifted run inside the row"
    );
    // SAFETY: the CPU supports AVX-512F and the runs lie inside `row` (the caller's contract).
    unsafe {
        match starts.len() {
            3 => fixed::<3>(a, row, starts, out),
            6 => fixed::<6>(a, row, starts, out),
            7 => fixed::<7>(a, row, starts, out),
            8 => fixed::<8>(a, row, starts, out),
            _ => multi_each(a, row, starts, out, |x, y| ssd_avx512(x, y)),
        }
    }
}

/// [`ssd_lanes`] in AVX2: 8 lanes with fused multiply-add, the tail as one masked load.
/// Tested against the sequential sum.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[inline]
pub(crate) unsafe fn ssd_avx2(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let mut acc = _mm256_setzero_ps();
    let mut i = 0usize;
    while i + 8 <= n {
        // SAFETY: i + 8 <= n, within both slices.
        let e = unsafe { _mm256_sub_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i))) };
        acc = _mm256_fmadd_ps(e, e, acc);
        i += 8;
    }
    if i < n {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let m = _mm256_cmpgt_epi32(_mm256_set1_epi32((n - i) as i32), lanes);
        // SAFETY: the mask reads only lanes i..n, within both slices.
        let e = unsafe {
            _mm256_sub_ps(
                _mm256_maskload_ps(pa.add(i), m),
                _mm256_maskload_ps(pb.add(i), m),
            )
        };
        acc = _mm256_fmadd_ps(e, e, acc);
    }
    let h = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps::<1>(acc));
    let h = _mm_add_ps(h, _mm_movehl_ps(h, h));
    let h = _mm_add_ss(h, _mm_shuffle_ps::<1>(h, h));
    _mm_cvtss_f32(h)
}

/// [`ssd_lanes`] in AVX-512: 16 lanes with fused multiply-add, the tail as one masked load
/// (no scalar loop; runs are a few tens of pixels, so the tail matters). Tested against the
/// sequential sum.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn ssd_avx512(a: &[f32], b: &[f32]) -> f32 {
    use std::arch::x86_64::*;
    let n = a.len().min(b.len());
    let (pa, pb) = (a.as_ptr(), b.as_ptr());
    let mut acc = _mm512_setzero_ps();
    let mut i = 0usize;
    while i + 16 <= n {
        // SAFETY: i + 16 <= n, within both slices.
        let e = unsafe { _mm512_sub_ps(_mm512_loadu_ps(pa.add(i)), _mm512_loadu_ps(pb.add(i))) };
        acc = _mm512_fmadd_ps(e, e, acc);
        i += 16;
    }
    if i < n {
        let m: __mmask16 = ((1u32 << (n - i)) - 1) as u16;
        // SAFETY: the mask reads only lanes i..n, within both slices.
        let e = unsafe {
            _mm512_sub_ps(
                _mm512_maskz_loadu_ps(m, pa.add(i)),
                _mm512_maskz_loadu_ps(m, pb.add(i)),
            )
        };
        acc = _mm512_fmadd_ps(e, e, acc);
    }
    _mm512_reduce_add_ps(acc)
}

/// Like [`window_costs`] for arbitrary shifts `centres[r] + offsets[k]`. Rows are split into
/// blocks processed in parallel, each with its own accumulators; AVX2 when the CPU has it (the
/// same arithmetic; only the summation order inside a run differs from the portable path).
fn offset_costs(
    lv: &Level,
    nr: usize,
    centres: &[i64],
    offsets: &[i64],
    lim: i64,
    active: &[bool],
) -> (Vec<f64>, Vec<u32>) {
    let nk = offsets.len();
    let h = lv.h;
    let threads = rayon::current_num_threads().max(1);
    let rows_per = h.div_ceil(threads * 2).max(1);
    #[cfg(target_arch = "x86_64")]
    let (avx512, avx2) = {
        let avx2 = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        (avx2 && std::arch::is_x86_feature_detected!("avx512f"), avx2)
    };
    let seamed = lv.min_share > 0.0;
    type Part = (Vec<f64>, Vec<u32>, Vec<u32>);
    let parts: Vec<Part> = (0..h.div_ceil(rows_per))
        .into_par_iter()
        .map(|c| {
            let mut sum = vec![0.0f64; nr * nk];
            let mut cnt = vec![0u32; nr * nk];
            let mut img = vec![0u32; if seamed { nr * nk } else { 0 }];
            let ys = c * rows_per..((c + 1) * rows_per).min(h);
            let (s, n, i) = (&mut sum, &mut cnt, &mut img);
            #[cfg(target_arch = "x86_64")]
            if avx512 {
                // SAFETY: the CPU supports AVX-512F, AVX2 and FMA (checked above).
                unsafe { rows_costs_avx512(lv, ys, centres, offsets, lim, active, s, n, i) };
                return (sum, cnt, img);
            } else if avx2 {
                // SAFETY: the CPU supports AVX2 and FMA (checked above).
                unsafe { rows_costs_avx2(lv, ys, centres, offsets, lim, active, s, n, i) };
                return (sum, cnt, img);
            }
            rows_costs(
                lv,
                ys,
                centres,
                offsets,
                lim,
                active,
                s,
                n,
                i,
                ssd_lanes,
                |a, row, st, out| multi_each(a, row, st, out, ssd_lanes),
            );
            (sum, cnt, img)
        })
        .collect();
    let mut it = parts.into_iter();
    let (mut sum, mut cnt, mut img) = it.next().unwrap_or_else(|| {
        let n_img = if seamed { nr * nk } else { 0 };
        (vec![0.0; nr * nk], vec![0; nr * nk], vec![0; n_img])
    });
    for (s, c, i) in it {
        sum.iter_mut().zip(s).for_each(|(a, b)| *a += b);
        cnt.iter_mut().zip(c).for_each(|(a, b)| *a += b);
        img.iter_mut().zip(i).for_each(|(a, b)| *a += b);
    }
    if seamed {
        drop_thin_support(&mut cnt, &img, lv.min_share);
    }
    (sum, cnt)
}

/// Penalised mean cost at window slot `k` of region `r`.
struct Costs<'a> {
    sum: &'a [f64],
    cnt: &'a [u32],
    nk: usize,
    hw: i64,
    lim: f64,
    sigma: f64,
    weight: f64,
}

impl Costs<'_> {
    fn at(&self, r: usize, centre: i64, k: i64, n: usize) -> Option<f64> {
        if k < 0 || k >= self.nk as i64 {
            return None;
        }
        let i = r * self.nk + k as usize;
        (self.cnt[i] > 0).then(|| {
            self.sum[i] / self.cnt[i] as f64
                + prior(
                    (centre - self.hw + k) as f64,
                    self.lim,
                    self.sigma,
                    n,
                    self.weight,
                )
        })
    }

    /// Window slot of the minimum (ties to the smaller |d|).
    fn argmin(&self, r: usize, centre: i64, n: usize) -> Option<i64> {
        let mut best: Option<(i64, f64)> = None;
        for k in 0..self.nk as i64 {
            if let Some(c) = self.at(r, centre, k, n) {
                let d = centre - self.hw + k;
                let better = match best {
                    None => true,
                    Some((kb, cb)) => {
                        c < cb || (c == cb && d.abs() < (centre - self.hw + kb).abs())
                    }
                };
                if better {
                    best = Some((k, c));
                }
            }
        }
        best.map(|b| b.0)
    }
}

/// One level's search with re-centring (see the module docs).
struct SearchLevel<'a> {
    lv: &'a Level<'a>,
    nr: usize,
    hw: i64,
    lim: i64,
    sigma: f64,
    n_k: &'a [usize],
    prior: f64,
}

type Searched = (Vec<i64>, Vec<Option<i64>>, Vec<f64>, Vec<u32>);

impl SearchLevel<'_> {
    fn costs<'b>(&self, sum: &'b [f64], cnt: &'b [u32]) -> Costs<'b> {
        Costs {
            sum,
            cnt,
            nk: (2 * self.hw + 1) as usize,
            hw: self.hw,
            lim: self.lim as f64,
            sigma: self.sigma,
            weight: self.prior,
        }
    }

    /// Windows of `+-hw` around `centres`, re-centred up to 4 times on a window edge.
    /// Only the `active` regions are searched (the others get no minimum).
    ///
    /// `join`: the centres of a finished search (the main one, for the second hypothesis). A
    /// region whose walk would step next into that search's final window has walked into its
    /// basin: it stops with no minimum (the finished search's result stands, and those shifts
    /// are not evaluated twice).
    fn search(&self, mut centres: Vec<i64>, active: &[bool], join: Option<&[i64]>) -> Searched {
        let (nr, hw, lim) = (self.nr, self.hw, self.lim);
        let (mut sum, mut cnt) = window_costs(self.lv, nr, &centres, hw, lim, active);
        let nk = (2 * hw + 1) as usize;
        let new_offsets: Vec<i64> = (1..=hw).collect();
        let mut best: Vec<Option<i64>> = vec![None; nr];
        for round in 0..5 {
            let costs = self.costs(&sum, &cnt);
            let mut again = vec![false; nr];
            for r in 0..nr {
                let b = costs.argmin(r, centres[r], self.n_k[r]);
                best[r] = b;
                if let Some(kb) = b {
                    let d = centres[r] - hw + kb;
                    let on_edge = kb == 0 || kb == nk as i64 - 1;
                    if on_edge && d.abs() < lim && round < 4 {
                        // The next shift of the walk inside the finished search's window.
                        let next = d + if kb > 0 { 1 } else { -1 };
                        if join.is_some_and(|j| (next - j[r]).abs() <= hw) {
                            best[r] = None;
                        } else {
                            again[r] = true;
                        }
                    }
                }
            }
            if !again.iter().any(|&a| a) {
                break;
            }
            // Re-centre the regions on their window edge. The new window keeps `hw + 1` shifts
            // of the old one (slid along); only the `hw` beyond the old edge are evaluated,
            // from a base just outside them: `base + 1 ..= base + hw`.
            let mut base = vec![0i64; nr];
            let mut up = vec![false; nr];
            for r in 0..nr {
                if again[r] {
                    let kb = best[r].expect("again implies a minimum");
                    up[r] = kb > 0;
                    centres[r] += kb - hw;
                    base[r] = if up[r] {
                        centres[r]
                    } else {
                        centres[r] - hw - 1
                    };
                }
            }
            let (s2, c2) = offset_costs(self.lv, nr, &base, &new_offsets, lim, &again);
            let h = hw as usize;
            for r in 0..nr {
                if again[r] {
                    let (s, c) = (
                        &mut sum[r * nk..(r + 1) * nk],
                        &mut cnt[r * nk..(r + 1) * nk],
                    );
                    let (ns, nc) = (&s2[r * h..(r + 1) * h], &c2[r * h..(r + 1) * h]);
                    if up[r] {
                        // Old slots hw..nk are the new 0..=hw; the new shifts fill hw+1..nk.
                        s.copy_within(h.., 0);
                        c.copy_within(h.., 0);
                        s[h + 1..].copy_from_slice(ns);
                        c[h + 1..].copy_from_slice(nc);
                    } else {
                        // Old slots 0..=hw are the new hw..nk; the new shifts fill 0..hw.
                        s.copy_within(..=h, h);
                        c.copy_within(..=h, h);
                        s[..h].copy_from_slice(ns);
                        c[..h].copy_from_slice(nc);
                    }
                }
            }
        }
        (centres, best, sum, cnt)
    }
}

impl DisparityEstimator for Pyramid {
    fn name(&self) -> &'static str {
        "pyramid"
    }

    fn estimate_with(
        &self,
        left: &GreyImage,
        right: &GreyImage,
        regions: &Segmentation,
        seams: Option<&FocusSeams>,
        p: &DisparityParams,
    ) -> Result<Vec<RegionDisparity>> {
        check_inputs(left, right, regions, p)?;
        check_seams(left, seams)?;
        let (w, h) = left.size();
        let m = p.max_disparity_px as i64;
        let nr = regions.n_labels;
        let sigma = noise_sigma(left, p);
        // Levels.
        let mut kmax = 0usize;
        while kmax < 5
            && (m >> (kmax + 1)) >= 4
            && (w >> (kmax + 1)) >= 16
            && (h >> (kmax + 1)) >= 8
        {
            kmax += 1;
        }
        let row_seams = row_seams_of(seams);
        let at = |b: usize| row_seams.as_ref().map(|(r, share)| (r, *share, h, b));
        // Level k's labels: the full-resolution label at each block's centre.
        let mut levels = vec![Level::new(
            w,
            h,
            Cow::Borrowed(&left.data[..]),
            Cow::Borrowed(&right.data[..]),
            &regions.labels,
            nr,
            at(1),
        )];
        for k in 1..=kmax {
            let prev = &levels[k - 1];
            let (w2, h2) = (prev.w / 2, prev.h / 2);
            let b = 1usize << k;
            let labels = centre_samples(&regions.labels, (w, h), (w2, h2), b);
            let (l2, r2) = rayon::join(
                || half(&prev.l, prev.w, prev.h),
                || half(&prev.r, prev.w, prev.h),
            );
            let lv = Level::new(w2, h2, Cow::Owned(l2), Cow::Owned(r2), &labels, nr, at(b));
            levels.push(lv);
        }
        let mut d_sub = vec![0.0f64; nr];
        let all = vec![true; nr];
        let mut result = Vec::new();
        for k in (0..=kmax).rev() {
            let lv = &levels[k];
            let lim = if k == 0 { m } else { (m + (1 << k) - 1) >> k };
            let hw = if k == kmax { lim + 1 } else { 3 };
            let sig_k = sigma / (1u64 << k) as f64;
            let n_k = lv.n_px.clone();
            let centres: Vec<i64> = if k == kmax {
                vec![0; nr]
            } else {
                d_sub
                    .iter()
                    .map(|&d| ((2.0 * d).round() as i64).clamp(-lim, lim))
                    .collect()
            };
            let nk = (2 * hw + 1) as usize;
            let sp = SearchLevel {
                lv,
                nr,
                hw,
                lim,
                sigma: sig_k,
                n_k: &n_k,
                prior: p.prior,
            };
            // A region whose coarse estimate already starts at 0 would search the zero basin
            // below a second time, to the same result: skipped.
            let from_zero: Vec<bool> = centres.iter().map(|&c| c != 0).collect();
            let (mut centres, mut best, mut sum, mut cnt) = sp.search(centres, &all, None);
            if k == 0 && kmax > 0 {
                // Second hypothesis: the basin around zero (the focus the loop just set). A
                // region of fine texture is nearly flat at the coarse levels, whose minimum can
                // then sit in a wrong basin; the lower penalised cost of the two wins.
                // A walk from zero that reaches the main window joins its basin and stops.
                let (c0, b0, s0, n0) = sp.search(vec![0; nr], &from_zero, Some(&centres));
                for r in 0..nr {
                    let val = |c: &[i64], b: &[Option<i64>], s: &[f64], n: &[u32]| {
                        let costs = sp.costs(s, n);
                        b[r].and_then(|kb| costs.at(r, c[r], kb, n_k[r]))
                    };
                    let cur = val(&centres, &best, &sum, &cnt);
                    let alt = val(&c0, &b0, &s0, &n0);
                    let take = match (cur, alt) {
                        (None, Some(_)) => true,
                        (Some(x), Some(y)) => y < x,
                        _ => false,
                    };
                    if take {
                        centres[r] = c0[r];
                        best[r] = b0[r];
                        sum[r * nk..(r + 1) * nk].copy_from_slice(&s0[r * nk..(r + 1) * nk]);
                        cnt[r * nk..(r + 1) * nk].copy_from_slice(&n0[r * nk..(r + 1) * nk]);
                    }
                }
            }
            let costs = Costs {
                sum: &sum,
                cnt: &cnt,
                nk,
                hw,
                lim: lim as f64,
                sigma: sig_k,
                weight: p.prior,
            };
            if k > 0 {
                for r in 0..nr {
                    d_sub[r] = match best[r] {
                        None => 0.0,
                        Some(kb) => {
                            let c = [
                                costs.at(r, centres[r], kb - 1, n_k[r]),
                                costs.at(r, centres[r], kb, n_k[r]),
                                costs.at(r, centres[r], kb + 1, n_k[r]),
                            ];
                            let mut delta = 0.0;
                            if let [Some(a), Some(b), Some(cc)] = c {
                                let den = a + cc - 2.0 * b;
                                if den > 0.0 {
                                    delta = (0.5 * (a - cc) / den).clamp(-0.5, 0.5);
                                }
                            }
                            (centres[r] - hw + kb) as f64 + delta
                        }
                    };
                }
            } else {
                result = finish_level0(&sp, &centres, &best, &sum, &cnt, p);
            }
        }
        Ok(result)
    }

    fn estimate_near(
        &self,
        left: &GreyImage,
        right: &GreyImage,
        regions: &Segmentation,
        seams: Option<&FocusSeams>,
        near_px: &[f64],
        p: &DisparityParams,
    ) -> Result<Vec<RegionDisparity>> {
        check_inputs(left, right, regions, p)?;
        check_seams(left, seams)?;
        check_near(regions, near_px)?;
        let (w, h) = left.size();
        let m = p.max_disparity_px as i64;
        let nr = regions.n_labels;
        let row_seams = row_seams_of(seams);
        let lv = Level::new(
            w,
            h,
            Cow::Borrowed(&left.data[..]),
            Cow::Borrowed(&right.data[..]),
            &regions.labels,
            nr,
            row_seams.as_ref().map(|(r, share)| (r, *share, h, 1)),
        );
        let n_k = lv.n_px.clone();
        let sp = SearchLevel {
            lv: &lv,
            nr,
            hw: 3,
            lim: m,
            sigma: noise_sigma(left, p),
            n_k: &n_k,
            prior: p.prior,
        };
        let centres: Vec<i64> = near_px
            .iter()
            .map(|&d| (d.round() as i64).clamp(-m, m))
            .collect();
        let (centres, best, sum, cnt) = sp.search(centres, &vec![true; nr], None);
        Ok(finish_level0(&sp, &centres, &best, &sum, &cnt, p))
    }
}

/// The seams of `seams`' focus map and its support floor, only where the map has any (else
/// the plain estimate, bit for bit).
fn row_seams_of(seams: Option<&FocusSeams>) -> Option<(RowSeams, f64)> {
    seams
        .map(|s| (RowSeams::of(s.focus_d, s.step_d), s.min_share))
        .filter(|(r, _)| !r.is_empty())
}

/// Level 0's result per region (`finish` in the parent module): the parabola through the
/// penalised costs around the window minimum `best` of the search `sp`, and the confidence
/// from the raw costs there and at the spans [`super::SPAN_OFFSETS`] around it (one more cost
/// pass). A region without a minimum gets the prior's 0 and no confidence.
fn finish_level0(
    sp: &SearchLevel,
    centres: &[i64],
    best: &[Option<i64>],
    sum: &[f64],
    cnt: &[u32],
    p: &DisparityParams,
) -> Vec<RegionDisparity> {
    let (nr, hw, lim, sigma, n_k) = (sp.nr, sp.hw, sp.lim, sp.sigma, sp.n_k);
    let nk = (2 * hw + 1) as usize;
    let costs = sp.costs(sum, cnt);
    let fin: Vec<i64> = (0..nr)
        .map(|r| best[r].map_or(0, |kb| centres[r] - hw + kb))
        .collect();
    let all = vec![true; nr];
    let (ss, sc) = offset_costs(sp.lv, nr, &fin, &super::SPAN_OFFSETS, lim, &all);
    let no = super::SPAN_OFFSETS.len();
    (0..nr)
        .map(|r| match best[r] {
            None => finish(0, [None; 3], |_| None, sigma, lim, n_k[r], p),
            Some(kb) => {
                let raw = |d: i64| -> Option<f64> {
                    let k = d - (centres[r] - hw);
                    if (0..nk as i64).contains(&k) {
                        let i = r * nk + k as usize;
                        return (cnt[i] > 0).then(|| sum[i] / cnt[i] as f64);
                    }
                    let o = super::SPAN_OFFSETS.iter().position(|&o| o == d - fin[r])?;
                    let i = r * no + o;
                    (sc[i] > 0).then(|| ss[i] / sc[i] as f64)
                };
                finish(
                    fin[r],
                    [
                        costs.at(r, centres[r], kb - 1, n_k[r]),
                        costs.at(r, centres[r], kb, n_k[r]),
                        costs.at(r, centres[r], kb + 1, n_k[r]),
                    ],
                    raw,
                    sigma,
                    lim,
                    n_k[r],
                    p,
                )
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::super::tests::{grid, shifted_pair};
    use super::*;

    #[test]
    fn a_slid_window_holds_the_costs_a_fresh_window_computes_and_a_walk_joins_a_finished_one() {
        // Re-centring slides the window and evaluates only the shifts beyond its old edge.
        // Regions shifted by up to +-14 px, searched from 0 with +-3 windows (so most slide up
        // to 4 times, either way): the costs the search ends with against one fresh pass at
        // its final centres, with and without seams, and the walk reaching each true shift (a
        // texture of 80-px period along x: one basin 40 px wide).
        let (w, h) = (192, 80);
        let tex = GreyImage::from_fn(w, h, |x, y| {
            0.5 + 0.3 * (std::f32::consts::TAU * x as f32 / 80.0 + y as f32 / 7.0).cos()
        });
        // Full-width bands (no neighbour along a row to pull a band's minimum).
        let seg = grid(w, h, w, 8);
        let shifts: Vec<i64> = vec![14, -13, 9, -8, 0, 11, -14, 6, 2, -3];
        let (l, r) = shifted_pair(&tex, &seg, &shifts);
        let focus: Vec<f32> = (0..w * h)
            .map(|i| if i % w < 100 { 1.0 } else { 2.0 })
            .collect();
        let row_seams = RowSeams::of(&GreyImage::from_vec(w, h, focus).unwrap(), 0.15);
        for seamed in [false, true] {
            let lv = Level::new(
                w,
                h,
                Cow::Borrowed(&l.data[..]),
                Cow::Borrowed(&r.data[..]),
                &seg.labels,
                seg.n_labels,
                seamed.then_some((&row_seams, 0.25, h, 1)),
            );
            let nr = seg.n_labels;
            let n_k = lv.n_px.clone();
            let sp = SearchLevel {
                lv: &lv,
                nr,
                hw: 3,
                lim: 20,
                sigma: 0.0,
                n_k: &n_k,
                prior: 0.0,
            };
            let all = vec![true; nr];
            let (centres, best, sum, cnt) = sp.search(vec![0; nr], &all, None);
            let (fs, fc) = window_costs(&lv, nr, &centres, 3, 20, &vec![true; nr]);
            assert_eq!(cnt, fc, "seams {seamed}: counts");
            for (i, (a, b)) in sum.iter().zip(&fs).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-5 * b.abs().max(1e-3),
                    "seams {seamed} slot {i}"
                );
            }
            for r in 0..nr {
                let d = centres[r] - 3 + best[r].expect("a minimum");
                assert_eq!(d, shifts[r], "seams {seamed}: region {r}");
            }
            // The second hypothesis's walk from zero joins the finished search once its next
            // shift lies in that search's window: no minimum of its own. A finished search
            // sitting at the true shifts: every band whose minimum lies on the first window's edge
            // or beyond (|s| >= 3) is joined, the others find the shift themselves.
            let truth: Vec<i64> = shifts.clone();
            let (c0, b0, _, _) = sp.search(vec![0; nr], &all, Some(&truth));
            for r in 0..nr {
                if shifts[r].abs() >= 3 {
                    assert_eq!(b0[r], None, "seams {seamed}: band {r} joined");
                } else {
                    assert_eq!(c0[r] - 3 + b0[r].expect("a minimum"), shifts[r]);
                }
            }
        }
    }
}
