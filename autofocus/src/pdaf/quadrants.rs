//! The quadrant estimate of [`super::FocalSurface::Quadrants`]: each kept region cut into four
//! quadrants at its centroid ([`QuadrantCut`], made once per kept segmentation), their mean
//! focus per capture ([`Quadrants`]), and each quadrant's disparity searched near its
//! region's, on the means of [`super::PdafParams::quadrant_row_step`] rows.

use super::geometry::{RegionGeometry, ROW_BLOCK};
use super::PdafLoop;
use crate::disparity::{self, DisparityParams, RegionDisparity};
use crate::error::Result;
use crate::image::GreyImage;
use crate::superpixel::{for_runs, Segmentation};
use rayon::prelude::*;
use std::sync::Arc;

/// The quadrants of a segmentation's regions ([`FocalSurface::Quadrants`]) on blocks of
/// `row_step` rows (the rows the estimate averages, [`GreyImage::row_means`]): row `j` of the
/// labels stands for image rows `j s .. min((j + 1) s, height)`, labelled by the first of them
/// and placed at their mean `y`. Region `r`'s pixels split at its centroid into labels
/// `4 r + (x >= cx) + 2 (y >= cy)`, with each quadrant's centroid (image pixels). All of it
/// depends on the segmentation alone, so the loop cuts a kept segmentation once and reuses the
/// cut, with its label runs, for every capture's mean focus ([`QuadrantCut::focus_means`]).
pub(super) struct QuadrantCut {
    pub(super) seg: Segmentation,
    pub(super) cx: Vec<f64>,
    pub(super) cy: Vec<f64>,
    /// Rows per block, `>= 1`.
    pub(super) row_step: usize,
    /// The image's height (the last block may be shorter).
    image_height: usize,
    /// Label runs `(label, x0, x1)` of every label row in order; row `j`'s are
    /// `runs[row_start[j]..row_start[j + 1]]`.
    runs: Vec<(u32, u32, u32)>,
    row_start: Vec<usize>,
    /// Pixels per quadrant (label pixels: one per block column).
    count: Vec<f64>,
}

/// A capture's quadrants: the cut and each quadrant's mean focus over its blocks' rows
/// (under the map the capture was taken with).
pub(super) struct Quadrants {
    pub(super) cut: Arc<QuadrantCut>,
    pub(super) focus: Vec<f64>,
}

impl Quadrants {
    /// `cx`, `cy`: the regions' centroids (pixels); `row_step >= 1`.
    #[cfg(test)]
    pub(super) fn of(
        seg: &Segmentation,
        cx: &[f64],
        cy: &[f64],
        focus: &GreyImage,
        row_step: usize,
    ) -> Self {
        let cut = Arc::new(QuadrantCut::of(seg, cx, cy, row_step));
        Self {
            focus: cut.focus_means(focus),
            cut,
        }
    }
}

impl QuadrantCut {
    /// `cx`, `cy`: the regions' centroids (pixels); `row_step >= 1`.
    pub(super) fn of(seg: &Segmentation, cx: &[f64], cy: &[f64], row_step: usize) -> Self {
        let (w, n, s) = (seg.width, seg.n_labels, row_step.max(1));
        let hs = seg.height.div_ceil(s);
        let mut labels = vec![0u32; w * hs];
        // Per block of rows: sums of x and y and the count per quadrant, and the runs, along
        // the label runs cut at the centroid's column (x in closed form, exact integers).
        let (sums, runs): (Vec<_>, Vec<_>) = labels
            .par_chunks_mut(w * ROW_BLOCK)
            .enumerate()
            .map(|(b, out)| {
                let mut acc = vec![[0.0f64; 3]; 4 * n];
                let mut runs: Vec<Vec<(u32, u32, u32)>> = Vec::with_capacity(ROW_BLOCK);
                for (j, o) in out.chunks_mut(w).enumerate() {
                    let y0 = (b * ROW_BLOCK + j) * s;
                    // The block's mean row (of rows `y0..(y0 + s).min(height)`).
                    let yc = (y0 + (y0 + s).min(seg.height) - 1) as f64 / 2.0;
                    let mut row = Vec::new();
                    for_runs(&seg.labels[y0 * w..][..w], |l, x0, x1| {
                        let below = 4 * l + 2 * (yc >= cy[l]) as usize;
                        let xs = (cx[l].ceil().max(0.0) as usize).clamp(x0, x1);
                        for (k, a, e) in [(below, x0, xs), (below + 1, xs, x1)] {
                            if a < e {
                                o[a..e].fill(k as u32);
                                row.push((k as u32, a as u32, e as u32));
                                let q = &mut acc[k];
                                q[0] += ((a + e - 1) * (e - a) / 2) as f64;
                                q[1] += yc * (e - a) as f64;
                                q[2] += (e - a) as f64;
                            }
                        }
                    });
                    runs.push(row);
                }
                (acc, runs)
            })
            .unzip();
        let mut total = vec![[0.0f64; 3]; 4 * n];
        for acc in &sums {
            for (x, y) in total.iter_mut().zip(acc) {
                for i in 0..3 {
                    x[i] += y[i];
                }
            }
        }
        let mut row_start = vec![0];
        let runs: Vec<(u32, u32, u32)> = runs
            .into_iter()
            .flatten()
            .flat_map(|row| {
                row_start.push(row_start.last().unwrap() + row.len());
                row
            })
            .collect();
        let mean = |i: usize| -> Vec<f64> { total.iter().map(|a| a[i] / a[2].max(1.0)).collect() };
        Self {
            seg: Segmentation {
                width: w,
                height: hs,
                labels,
                n_labels: 4 * n,
            },
            cx: mean(0),
            cy: mean(1),
            row_step: s,
            image_height: seg.height,
            runs,
            row_start,
            count: total.iter().map(|a| a[2]).collect(),
        }
    }

    /// Each quadrant's mean focus over its blocks' rows of `focus` (the image's size): per
    /// block, the column means of its rows (one vectorised pass), summed along the cut's runs.
    pub(super) fn focus_means(&self, focus: &GreyImage) -> Vec<f64> {
        let (w, s, h) = (self.seg.width, self.row_step, self.image_height);
        let nb = self.seg.height.div_ceil(ROW_BLOCK);
        let sums = (0..nb)
            .into_par_iter()
            .map(|b| {
                let mut acc = vec![0.0f64; self.seg.n_labels];
                let mut col = vec![0.0f64; w];
                for j in b * ROW_BLOCK..((b + 1) * ROW_BLOCK).min(self.seg.height) {
                    let rows = j * s..((j + 1) * s).min(h);
                    let inv = 1.0 / rows.len() as f64;
                    col.fill(0.0);
                    for y in rows {
                        for (c, &v) in col.iter_mut().zip(&focus.data[y * w..][..w]) {
                            *c += v as f64;
                        }
                    }
                    col.iter_mut().for_each(|c| *c *= inv);
                    for &(k, a, e) in &self.runs[self.row_start[j]..self.row_start[j + 1]] {
                        acc[k as usize] += col[a as usize..e as usize].iter().sum::<f64>();
                    }
                }
                acc
            })
            .reduce(
                || vec![0.0f64; self.seg.n_labels],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                },
            );
        sums.iter()
            .zip(&self.count)
            .map(|(f, c)| f / c.max(1.0))
            .collect()
    }
}

/// The quadrant estimate's state, reused from capture to capture.
pub(super) struct QuadrantState {
    /// Scratch ([`PdafParams::quadrant_row_step`](super::PdafParams::quadrant_row_step)): the
    /// views' row means and the focus map's rows they are labelled by, reused from frame to
    /// frame.
    pub(super) views: [GreyImage; 3],
    /// The quadrant cut of the kept regions (keyed by them; [`QuadrantCut`]).
    pub(super) cut: Option<(Arc<Segmentation>, Arc<QuadrantCut>)>,
}

impl QuadrantState {
    pub(super) fn new() -> Self {
        Self {
            views: std::array::from_fn(|_| GreyImage::filled(0, 0, 0.0)),
            cut: None,
        }
    }
}

impl PdafLoop {
    /// The quadrants of the kept regions `seg` under the current focus map, and each
    /// quadrant's disparity, searched near its region's estimate in `est` (`dp`: the estimate's
    /// settings, `sigma`: the noise of one view).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn quadrant_estimates(
        &mut self,
        left: &GreyImage,
        right: &GreyImage,
        seg: &Arc<Segmentation>,
        geo: &RegionGeometry,
        est: &[RegionDisparity],
        dp: &DisparityParams,
        sigma: f64,
    ) -> Result<(Quadrants, Vec<RegionDisparity>)> {
        let p = &self.params;
        let step = p.quadrant_row_step;
        // The cut is the kept regions' (the cache holds their `Arc`, so its address
        // cannot be reused by other regions).
        let cut = match &self.quadrants.cut {
            Some((s, c)) if Arc::ptr_eq(s, seg) && c.row_step == step => c.clone(),
            _ => {
                let c = Arc::new(QuadrantCut::of(seg, &geo.cx, &geo.cy, step));
                self.quadrants.cut = Some((seg.clone(), c.clone()));
                c
            }
        };
        let q = Quadrants {
            focus: cut.focus_means(&self.focus_d),
            cut,
        };
        // Each quadrant's disparity lies near its region's: searched there alone, on
        // the means of `step` rows (their noise over `sqrt(step)`).
        let near: Vec<f64> = (0..q.cut.seg.n_labels)
            .map(|k| est[k / 4].disparity_px)
            .collect();
        let e = if step == 1 {
            self.estimator.estimate_near(
                left,
                right,
                &q.cut.seg,
                self.seams().as_ref(),
                &near,
                dp,
            )?
        } else {
            let [lq, rq, fq] = &mut self.quadrants.views;
            left.row_means_into(step, lq);
            right.row_means_into(step, rq);
            self.focus_d.every_nth_row_into(step, fq);
            let seams = (p.seam_step_d > 0.0).then_some(disparity::FocusSeams {
                focus_d: fq,
                step_d: p.seam_step_d as f32,
                min_share: p.seam_min_share,
            });
            let dq = DisparityParams {
                noise_sigma: Some(sigma / (step as f64).sqrt()),
                ..*dp
            };
            self.estimator
                .estimate_near(lq, rq, &q.cut.seg, seams.as_ref(), &near, &dq)?
        };
        Ok((q, e))
    }
}
