//! The coarse fallback ([`super::PdafParams::coarse_fallback`]): coarse parent regions
//! ([`Parents`], the first capture's `n_segments / 4` superpixels), the map from the current
//! regions to the parent holding most of their pixels, and the parents' estimates at reduced
//! resolution on the same capture ([`Fallback`]), which an unconfident region may take.

use super::geometry::{RegionGeometry, SmallLabels};
use super::PdafLoop;
use crate::disparity::{self, DisparityParams, RegionDisparity};
use crate::error::Result;
use crate::image::GreyImage;
use crate::regions::{self, RegionParams};
use crate::superpixel::{for_runs, Segmentation};
use rayon::prelude::*;
use std::sync::Arc;

#[cfg(doc)]
use super::PdafParams;

/// Coarse fallback ([`PdafParams::coarse_fallback`]) only for parents at least this far from
/// focus, dioptres: there the fine region's low confidence is the blur's; nearer focus it is
/// the region's own lack of texture, and its confident neighbours know better (the step edge
/// with and without the gate: `docs/notes/pdaf-regions.md`).
pub(super) const COARSE_MIN_STEP_D: f64 = 0.3;

/// Coarse fallback only when the unconfident regions cover at least this share of the image:
/// a few textureless patches are filled from their neighbours without it, and tracking a
/// converged scene skips its cost, 2-3 ms per 1224x1024 frame (`docs/notes/pdaf-regions.md`).
const COARSE_MIN_SHARE: f64 = 0.1;

/// Coarse parent regions ([`PdafParams::coarse_fallback`]).
pub(super) struct Parents {
    /// Full-resolution labels.
    full: Arc<Segmentation>,
    /// Block size of the coarse estimate: 2, doubled while the reduced image stays at least
    /// 256 px wide (4 at 1224 px: the parents' texture is coarse by construction).
    factor: usize,
    /// The labels at `1 / factor` resolution (each block's top-left pixel's).
    small: Segmentation,
    /// The labels SLIC made, when known: the parents' labels upsampled from them.
    slic_small: Option<Arc<SmallLabels>>,
    /// Child regions the last map was made for, and the map.
    map: Option<(Arc<Segmentation>, Arc<Vec<u32>>)>,
}

impl Parents {
    /// Parents from `seg` (shared, not copied: the first capture's regions are also the ones
    /// that capture estimated, recognised by pointer in [`PdafLoop::coarse_estimates`]).
    pub(super) fn of(seg: Arc<Segmentation>, slic_small: Option<Arc<SmallLabels>>) -> Self {
        let mut f = 2;
        while seg.width / (2 * f) >= 256 {
            f *= 2;
        }
        let (w2, h2) = (seg.width / f, seg.height / f);
        let labels = (0..w2 * h2)
            .map(|i| seg.labels[f * (i / w2) * seg.width + f * (i % w2)])
            .collect();
        Self {
            factor: f,
            small: Segmentation {
                width: w2,
                height: h2,
                labels,
                n_labels: seg.n_labels,
            },
            full: seg,
            slic_small,
            map: None,
        }
    }

    /// Child region -> the parent holding most of its pixels (cached per child segmentation).
    /// When the children's labels were upsampled from `small` on the same grid as the
    /// parents', the overlaps are counted on the small labels, each small pixel weighted by the
    /// full pixels it stands for: the same counts from `1 / f^2` of the pixels (tested against
    /// per-pixel counts). Else at full resolution.
    pub(super) fn map_for(
        &mut self,
        seg: &Arc<Segmentation>,
        small: Option<&SmallLabels>,
    ) -> Arc<Vec<u32>> {
        if let Some((s, m)) = &self.map {
            if Arc::ptr_eq(s, seg) {
                return m.clone();
            }
        }
        let np = self.full.n_labels;
        let overlap = match (small, &self.slic_small) {
            (Some(c), Some(q)) if c.same_grid(q) && c.full == (seg.width, seg.height) => {
                overlap_upsampled(&c.labels, &q.labels, c.factor, c.full)
            }
            _ => self.overlap_full(seg),
        };
        let m: Arc<Vec<u32>> = Arc::new(
            overlap
                .chunks(np)
                .map(|row| {
                    row.iter()
                        .enumerate()
                        .max_by_key(|&(_, &k)| k)
                        .map_or(0, |(q, _)| q as u32)
                })
                .collect(),
        );
        self.map = Some((seg.clone(), m.clone()));
        m
    }

    /// Child x parent pixel counts over the full-resolution labels: [`overlap_upsampled`] at
    /// factor 1 (every pixel weight 1).
    fn overlap_full(&self, seg: &Segmentation) -> Vec<u32> {
        overlap_upsampled(seg, &self.full, 1, (seg.width, seg.height))
    }
}

/// Child x parent counts of the full pixels, from child labels `c` and parent labels `q` on the
/// same grid, each the `1 / f` labels of a `full`-size segmentation ([`SmallLabels::same_grid`];
/// `f = 1`: the full labels themselves). A small pixel stands for `f x f` full ones, except in
/// the last small column and row, which [`regions::upsample_labels`] stretches to the image's
/// edge (`w - f (sw - 1)` columns, `h - f (sh - 1)` rows).
///
/// One row block per thread: each holds a whole child x parent table (76 k counts at 1224 px),
/// so finer blocks would spend their time zeroing and adding tables
/// (`docs/notes/pdaf-real-time.md`). Along a row the (child, parent) pair repeats
/// pixel after pixel, so each run of one pair (a parent run inside a child run, both found 8
/// labels at a time) is counted once.
pub(super) fn overlap_upsampled(
    c: &Segmentation,
    q: &Segmentation,
    f: usize,
    (w, h): (usize, usize),
) -> Vec<u32> {
    let (sw, sh) = (c.width, c.height);
    let np = q.n_labels;
    let size = c.n_labels * np;
    if sw == 0 || sh == 0 {
        return vec![0; size];
    }
    let last_col = (w - f * (sw - 1)) as u32;
    let last_row = h - f * (sh - 1);
    let rows = sh.div_ceil(rayon::current_num_threads().max(1)).max(1);
    c.labels
        .par_chunks(rows * sw)
        .zip(q.labels.par_chunks(rows * sw))
        .enumerate()
        .fold(
            || vec![0u32; size],
            |mut ov, (b, (cs, qs))| {
                for (r, (cr, qr)) in cs.chunks(sw).zip(qs.chunks(sw)).enumerate() {
                    let y = b * rows + r;
                    let wy = (if y + 1 == sh { last_row } else { f }) as u32;
                    for_runs(cr, |cl, i0, i1| {
                        let row = &mut ov[cl * np..][..np];
                        for_runs(&qr[i0..i1], |ql, j0, j1| {
                            let (a, e) = (i0 + j0, i0 + j1);
                            // Columns `a..e`: f each, the last small column its stretch.
                            let wx = if e == sw {
                                f as u32 * (e - a - 1) as u32 + last_col
                            } else {
                                f as u32 * (e - a) as u32
                            };
                            row[ql] += wx * wy;
                        });
                    });
                }
                ov
            },
        )
        .reduce(
            || vec![0u32; size],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        )
}

/// The coarse parents' estimates for the current regions.
pub(super) struct Fallback {
    /// Region -> parent.
    pub(super) parent_of: Arc<Vec<u32>>,
    /// Per parent, in full-resolution pixels.
    pub(super) est: Vec<RegionDisparity>,
}

impl PdafLoop {
    /// The coarse fallback for the regions `seg` (geometry `geo`, estimates `est`) when it is
    /// on and their unconfident regions cover at least [`COARSE_MIN_SHARE`] of the image: the
    /// parents' estimates ([`PdafLoop::coarse_estimates`]).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn fallback_for(
        &mut self,
        seg: &Arc<Segmentation>,
        geo: &RegionGeometry,
        est: &[RegionDisparity],
        left: &GreyImage,
        right: &GreyImage,
        image: &GreyImage,
        dp: &DisparityParams,
    ) -> Result<Option<Fallback>> {
        let p = &self.params;
        let (w, h) = left.size();
        let unconfident_px: usize = est
            .iter()
            .filter(|e| e.confidence < p.confidence_threshold)
            .map(|e| e.n_px)
            .sum();
        if p.coarse_fallback && unconfident_px as f64 >= COARSE_MIN_SHARE * (w * h) as f64 {
            self.coarse_estimates(seg, left, right, &geo.small, image, dp)
        } else {
            Ok(None)
        }
    }

    /// The parents' estimates for `seg`'s regions at reduced resolution (`None` without parents,
    /// or when `seg` is the parents' own segmentation). Parents are segmented from `image`
    /// (`n_segments / 4`) when the loop has none.
    fn coarse_estimates(
        &mut self,
        seg: &Arc<Segmentation>,
        left: &GreyImage,
        right: &GreyImage,
        small: &SmallLabels,
        image: &GreyImage,
        dp: &DisparityParams,
    ) -> Result<Option<Fallback>> {
        if self.regions.parents.is_none() {
            let rp = RegionParams {
                n_segments: (self.params.regions.n_segments / 4).max(4),
                ..self.params.regions
            };
            let (full, small) = SmallLabels::split(regions::superpixels_multiscale(image, &rp));
            self.regions.parents = Some(Parents::of(Arc::new(full), Some(Arc::new(small))));
        }
        let par = self.regions.parents.as_ref().expect("parents set above");
        if Arc::ptr_eq(&par.full, seg) {
            return Ok(None);
        }
        let f = par.factor;
        // The focus map at the reduced resolution, for its seams.
        let full_seams = self.seams();
        let focus_small = full_seams.map(|_| regions::downsample_mean(&self.focus_d, f));
        let seams = full_seams
            .zip(focus_small.as_ref())
            .map(|(s, fs)| disparity::FocusSeams { focus_d: fs, ..s });
        let par = self.regions.parents.as_mut().expect("parents set above");
        let parent_of = par.map_for(seg, Some(small));
        let (lh, rh) = (
            regions::downsample_mean(left, f),
            regions::downsample_mean(right, f),
        );
        if lh.size() != (par.small.width, par.small.height) || lh.width < 8 || lh.height < 8 {
            return Ok(None);
        }
        // Reduced pixels: the range, the noise (a mean of f^2) and the confidence's reference
        // precision all scale by 1/f, so the confidence reads full-resolution pixels.
        let k = 1.0 / f as f64;
        let dph = DisparityParams {
            max_disparity_px: (dp.max_disparity_px / f).max(1),
            noise_sigma: dp.noise_sigma.map(|s| k * s),
            sigma_floor: k * dp.sigma_floor,
            sigma_ref_px: k * dp.sigma_ref_px,
            ..*dp
        };
        let est = self
            .estimator
            .estimate_with(&lh, &rh, &par.small, seams.as_ref(), &dph)?
            .into_iter()
            .map(|e| RegionDisparity {
                disparity_px: f as f64 * e.disparity_px,
                sigma_px: f as f64 * e.sigma_px,
                ..e
            })
            .collect();
        Ok(Some(Fallback { parent_of, est }))
    }
}
