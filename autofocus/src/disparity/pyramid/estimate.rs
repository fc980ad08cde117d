//! The estimator: levels built coarse to fine, the search at each, the zero-basin hypothesis
//! at level 0, and level 0's parabola and confidence.

use super::super::{check_inputs, check_near, check_seams, finish, noise_sigma, SPAN_OFFSETS};
use super::super::{DisparityEstimator, DisparityParams, FocusSeams, RegionDisparity, RowSeams};
use super::costs::offset_costs;
use super::level::{centre_samples, half, Level};
use super::search::{Costs, SearchLevel};
use crate::error::Result;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use std::borrow::Cow;

/// The coarse-to-fine estimator.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Pyramid;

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
/// from the raw costs there and at the spans [`SPAN_OFFSETS`] around it (one more cost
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
    let (ss, sc) = offset_costs(sp.lv, nr, &fin, &SPAN_OFFSETS, lim, &all);
    let no = SPAN_OFFSETS.len();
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
                    let o = SPAN_OFFSETS.iter().position(|&o| o == d - fin[r])?;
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
