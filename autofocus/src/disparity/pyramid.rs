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
//!   exhaustive search would find whenever the coarse levels put the window in its basin.
//! * Level 0 ends with the shared parabola and confidence ([`super::finish`]), so on the same
//!   data the two estimators agree to rounding when the coarse levels find the global basin
//!   (tested).
//!
//! # Cost
//! Per level one pass over the pixels with 7 shifts; rows are split into blocks processed in
//! parallel, each row walked as runs of one label with a contiguous (vectorisable) inner loop.
//! On a 1224x1024 pair with ~1000 regions and a +-112 px range this is a few ms (see the
//! README's real-time table).
//!
//! # Failure behaviour
//! A region with no pixel at a coarse level starts the next level at 0. A periodic texture can
//! put the coarse minimum in a wrong basin (then the result is a wrong local minimum with high
//! confidence, as for any block matcher); a textureless region gets the prior's 0 and a low
//! confidence.

use super::{check_inputs, finish, noise_sigma, prior};
use super::{DisparityEstimator, DisparityParams, RegionDisparity};
use crate::error::Result;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use rayon::prelude::*;

/// The coarse-to-fine estimator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Pyramid;

struct Level {
    w: usize,
    h: usize,
    l: Vec<f32>,
    r: Vec<f32>,
    labels: Vec<u32>,
}

fn half(src: &[f32], w: usize, h: usize) -> Vec<f32> {
    let (w2, h2) = (w / 2, h / 2);
    let mut out = vec![0.0f32; w2 * h2];
    out.par_chunks_mut(w2.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let a = &src[2 * y * w..];
            let b = &src[(2 * y + 1) * w..];
            for (x, o) in row.iter_mut().enumerate() {
                *o = 0.25 * (a[2 * x] + a[2 * x + 1] + b[2 * x] + b[2 * x + 1]);
            }
        });
    out
}

/// Per region and window shift: sum of squared differences and count. Layout `r * nk + k`,
/// shift `centres[r] - hw + k`; shifts outside `[-lim, lim]` are skipped.
#[allow(clippy::too_many_arguments)]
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

/// Like [`window_costs`] for arbitrary shifts `centres[r] + offsets[k]`.
fn offset_costs(
    lv: &Level,
    nr: usize,
    centres: &[i64],
    offsets: &[i64],
    lim: i64,
    active: &[bool],
) -> (Vec<f64>, Vec<u32>) {
    let nk = offsets.len();
    let (w, h) = (lv.w, lv.h);
    let threads = rayon::current_num_threads().max(1);
    let rows_per = h.div_ceil(threads * 2).max(1);
    let parts: Vec<(Vec<f64>, Vec<u32>)> = (0..h.div_ceil(rows_per))
        .into_par_iter()
        .map(|c| {
            let mut sum = vec![0.0f64; nr * nk];
            let mut cnt = vec![0u32; nr * nk];
            for y in c * rows_per..((c + 1) * rows_per).min(h) {
                let lrow = &lv.l[y * w..(y + 1) * w];
                let rrow = &lv.r[y * w..(y + 1) * w];
                let labs = &lv.labels[y * w..(y + 1) * w];
                let mut x0 = 0usize;
                while x0 < w {
                    let lab = labs[x0];
                    let mut x1 = x0 + 1;
                    while x1 < w && labs[x1] == lab {
                        x1 += 1;
                    }
                    let r = lab as usize;
                    if active[r] {
                        for k in 0..nk {
                            let d = centres[r] + offsets[k];
                            if d.abs() > lim {
                                continue;
                            }
                            // x in [x0, x1) with x + d in [0, w).
                            let xa = (x0 as i64).max(-d) as usize;
                            let xb = (x1 as i64).min(w as i64 - d);
                            if xb <= xa as i64 {
                                continue;
                            }
                            let xb = xb as usize;
                            let ls = &lrow[xa..xb];
                            let rs = &rrow[(xa as i64 + d) as usize..(xb as i64 + d) as usize];
                            let s: f32 = ls
                                .iter()
                                .zip(rs)
                                .map(|(a, b)| {
                                    let e = a - b;
                                    e * e
                                })
                                .sum();
                            sum[r * nk + k] += s as f64;
                            cnt[r * nk + k] += (xb - xa) as u32;
                        }
                    }
                    x0 = x1;
                }
            }
            (sum, cnt)
        })
        .collect();
    let mut it = parts.into_iter();
    let (mut sum, mut cnt) = it
        .next()
        .unwrap_or_else(|| (vec![0.0; nr * nk], vec![0; nr * nk]));
    for (s, c) in it {
        sum.iter_mut().zip(s).for_each(|(a, b)| *a += b);
        cnt.iter_mut().zip(c).for_each(|(a, b)| *a += b);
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
    lv: &'a Level,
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
    fn search(&self, mut centres: Vec<i64>) -> Searched {
        let (nr, hw, lim) = (self.nr, self.hw, self.lim);
        let all = vec![true; nr];
        let (mut sum, mut cnt) = window_costs(self.lv, nr, &centres, hw, lim, &all);
        let nk = (2 * hw + 1) as usize;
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
                        again[r] = true;
                    }
                }
            }
            if !again.iter().any(|&a| a) {
                break;
            }
            // Re-centre the regions on their window edge and recompute them only.
            for r in 0..nr {
                if again[r] {
                    centres[r] = centres[r] - hw + best[r].expect("again implies a minimum");
                }
            }
            let (s2, c2) = window_costs(self.lv, nr, &centres, hw, lim, &again);
            for r in 0..nr {
                if again[r] {
                    sum[r * nk..(r + 1) * nk].copy_from_slice(&s2[r * nk..(r + 1) * nk]);
                    cnt[r * nk..(r + 1) * nk].copy_from_slice(&c2[r * nk..(r + 1) * nk]);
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

    fn estimate(
        &self,
        left: &GreyImage,
        right: &GreyImage,
        regions: &Segmentation,
        p: &DisparityParams,
    ) -> Result<Vec<RegionDisparity>> {
        check_inputs(left, right, regions, p)?;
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
        let mut levels = vec![Level {
            w,
            h,
            l: left.data.clone(),
            r: right.data.clone(),
            labels: regions.labels.clone(),
        }];
        for k in 1..=kmax {
            let prev = &levels[k - 1];
            let (w2, h2) = (prev.w / 2, prev.h / 2);
            let b = 1usize << k;
            let labels = (0..w2 * h2)
                .map(|i| {
                    let (x, y) = (i % w2, i / w2);
                    let xs = (x * b + b / 2).min(w - 1);
                    let ys = (y * b + b / 2).min(h - 1);
                    regions.labels[ys * w + xs]
                })
                .collect();
            levels.push(Level {
                w: w2,
                h: h2,
                l: half(&prev.l, prev.w, prev.h),
                r: half(&prev.r, prev.w, prev.h),
                labels,
            });
        }
        let mut d_sub = vec![0.0f64; nr];
        let all = vec![true; nr];
        let mut result = Vec::new();
        for k in (0..=kmax).rev() {
            let lv = &levels[k];
            let lim = if k == 0 { m } else { (m + (1 << k) - 1) >> k };
            let hw = if k == kmax { lim + 1 } else { 3 };
            let sig_k = sigma / (1u64 << k) as f64;
            let mut n_k = vec![0usize; nr];
            for &l in &lv.labels {
                n_k[l as usize] += 1;
            }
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
            let (mut centres, mut best, mut sum, mut cnt) = sp.search(centres);
            if k == 0 && kmax > 0 {
                // Second hypothesis: the basin around zero (the focus the loop just set). A
                // region of fine texture is nearly flat at the coarse levels, whose minimum can
                // then sit in a wrong basin; the lower penalised cost of the two wins.
                let (c0, b0, s0, n0) = sp.search(vec![0; nr]);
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
                let fin: Vec<i64> = (0..nr)
                    .map(|r| best[r].map_or(0, |kb| centres[r] - hw + kb))
                    .collect();
                let (ss, sc) = offset_costs(lv, nr, &fin, &super::SPAN_OFFSETS, lim, &all);
                let no = super::SPAN_OFFSETS.len();
                result = (0..nr)
                    .map(|r| match best[r] {
                        None => finish(0, [None; 3], |_| None, sigma, m, n_k[r], p),
                        Some(kb) => {
                            let raw = |d: i64| -> Option<f64> {
                                let k = d - (centres[r] - hw);
                                if (0..nk as i64).contains(&k) {
                                    let i = r * nk + k as usize;
                                    return (cnt[i] > 0).then(|| sum[i] / cnt[i] as f64);
                                }
                                let o =
                                    super::SPAN_OFFSETS.iter().position(|&o| o == d - fin[r])?;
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
                                m,
                                n_k[r],
                                p,
                            )
                        }
                    })
                    .collect();
            }
        }
        Ok(result)
    }
}
