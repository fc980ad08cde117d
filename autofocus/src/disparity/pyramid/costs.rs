//! The cost passes: per region and shift, the sum of squared differences and the pixel count
//! over the level's label runs, rows in parallel blocks, on the SSD kernels the probe allows.

use super::super::drop_thin_support;
use super::level::Level;
use super::ssd::{multi_each, ssd_lanes};
#[cfg(target_arch = "x86_64")]
use super::ssd::{ssd_avx2, ssd_avx512, ssd_multi_avx512};
use rayon::prelude::*;
use svaf_model::simd;

/// Per region and window shift: sum of squared differences and count. Layout `r * nk + k`,
/// shift `centres[r] - hw + k`; shifts outside `[-lim, lim]` are skipped.
pub(super) fn window_costs(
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
pub(super) const MULTI_MAX: usize = 8;

/// [`rows_costs`] compiled for a set of CPU features, with that set's SSD kernel inlined.
macro_rules! rows_costs_for {
    ($name:ident, $features:literal, $kernel:ident, $multi:expr) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        #[allow(clippy::too_many_arguments)]
        pub(super) unsafe fn $name(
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

/// [`rows_costs`] with the portable SSD kernels.
#[allow(clippy::too_many_arguments)]
pub(super) fn rows_costs_portable(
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
        ssd_lanes,
        |a, row, st, out| multi_each(a, row, st, out, ssd_lanes),
    )
}

/// Like [`window_costs`] for arbitrary shifts `centres[r] + offsets[k]`. Rows are split into
/// blocks processed in parallel, each with its own accumulators; the AVX-512 kernels when
/// [`simd::avx512`], the AVX2 ones when [`simd::avx2`], else the portable ones (the same
/// arithmetic; only the summation order inside a run differs from the portable path).
pub(super) fn offset_costs(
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
    let (avx512, avx2) = (simd::avx512(), simd::avx2());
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
                // SAFETY: the probe reports AVX-512F, AVX2 and FMA.
                unsafe { rows_costs_avx512(lv, ys, centres, offsets, lim, active, s, n, i) };
                return (sum, cnt, img);
            } else if avx2 {
                // SAFETY: the probe reports AVX2 and FMA.
                unsafe { rows_costs_avx2(lv, ys, centres, offsets, lim, active, s, n, i) };
                return (sum, cnt, img);
            }
            rows_costs_portable(lv, ys, centres, offsets, lim, active, s, n, i);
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
