//! Exhaustive disparity search: every integer shift in `[-max, max]` at full resolution, then
//! the parabola (the slow, obviously-correct twin of [`super::Pyramid`]).
//!
//! Cost: `O(w h (2 max + 1))`, one plain loop per shift and pixel in `f64`. Use it in tests and
//! on small images; it finds the global minimum of the cost by construction.

use super::{check_inputs, check_seams, drop_thin_support, finish, noise_sigma, prior, RowSeams};
use super::{DisparityEstimator, DisparityParams, FocusSeams, RegionDisparity};
use crate::error::Result;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// The exhaustive full-resolution search.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BruteForce;

impl DisparityEstimator for BruteForce {
    fn name(&self) -> &'static str {
        "brute-force"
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
        let nd = (2 * m + 1) as usize;
        let nr = regions.n_labels;
        let sigma = noise_sigma(left, p);
        // Each pixel's partner interval: the row between the seams around it (the whole row
        // without seams).
        let mut bounds = vec![(0i64, w as i64); w * h];
        if let Some(s) = seams {
            let all = RowSeams::of(s.focus_d, s.step_d);
            for y in 0..h {
                let mut lo = 0i64;
                let mut next = all.row(y).iter().map(|&c| c as i64).chain([w as i64]);
                let mut hi = next.next().unwrap_or(w as i64);
                for x in 0..w as i64 {
                    if x == hi {
                        lo = hi;
                        hi = next.next().unwrap_or(w as i64);
                    }
                    bounds[y * w + x as usize] = (lo, hi);
                }
            }
        }
        let mut sum = vec![0.0f64; nr * nd];
        let mut cnt = vec![0u32; nr * nd];
        // The counts the image borders alone leave.
        let mut img = vec![0u32; nr * nd];
        for (k, d) in (-m..=m).enumerate() {
            for y in 0..h {
                for x in 0..w {
                    let xs = x as i64 + d;
                    let (lo, hi) = bounds[y * w + x];
                    if (0..w as i64).contains(&xs) {
                        img[regions.labels[y * w + x] as usize * nd + k] += 1;
                    }
                    if xs < lo || xs >= hi {
                        continue;
                    }
                    let e = left.get(x, y) as f64 - right.get(xs as usize, y) as f64;
                    let r = regions.labels[y * w + x] as usize;
                    sum[r * nd + k] += e * e;
                    cnt[r * nd + k] += 1;
                }
            }
        }
        let sizes = regions.sizes();
        if let Some(s) = seams {
            drop_thin_support(&mut cnt, &img, s.min_share);
        }
        Ok((0..nr)
            .map(|r| {
                let n = sizes[r];
                let cost = |k: usize| -> Option<f64> {
                    let c = cnt[r * nd + k];
                    (c > 0).then(|| {
                        sum[r * nd + k] / c as f64
                            + prior((k as i64 - m) as f64, m as f64, sigma, n, p.prior)
                    })
                };
                // Argmin; ties go to the smaller |d|.
                let mut best: Option<(usize, f64)> = None;
                for k in 0..nd {
                    if let Some(c) = cost(k) {
                        let better = match best {
                            None => true,
                            Some((kb, cb)) => {
                                c < cb || (c == cb && (k as i64 - m).abs() < (kb as i64 - m).abs())
                            }
                        };
                        if better {
                            best = Some((k, c));
                        }
                    }
                }
                let Some((k0, _)) = best else {
                    return finish(0, [None; 3], |_| None, sigma, m, n, p);
                };
                let at = |k: i64| {
                    if k < 0 || k >= nd as i64 {
                        None
                    } else {
                        cost(k as usize)
                    }
                };
                let raw = |d: i64| -> Option<f64> {
                    let k = d + m;
                    if k < 0 || k >= nd as i64 {
                        return None;
                    }
                    let i = r * nd + k as usize;
                    (cnt[i] > 0).then(|| sum[i] / cnt[i] as f64)
                };
                let k0i = k0 as i64;
                finish(
                    k0i - m,
                    [at(k0i - 1), at(k0i), at(k0i + 1)],
                    raw,
                    sigma,
                    m,
                    n,
                    p,
                )
            })
            .collect())
    }
}
