//! The regions a capture is estimated on: segmenting a capture anew (SLIC superpixels, merged
//! by brightness and depth; coarse first), the geometry the update needs of them
//! ([`RegionGeometry`]: neighbours, centroids, sizes, small labels), and the regions the loop
//! keeps from capture to capture ([`RegionState`]).

use super::parents::Parents;
use super::PdafLoop;
use crate::disparity::{DisparityParams, RegionDisparity};
use crate::error::Result;
use crate::image::GreyImage;
use crate::regions::{self, RegionParams};
use crate::superpixel::{for_runs, Segmentation};
use rayon::prelude::*;
use std::sync::Arc;
use std::time::Instant;

/// Rows per block of the parallel per-pixel passes.
pub(super) const ROW_BLOCK: usize = 32;

/// What [`PdafLoop::apply`] needs of a segmentation besides its labels, found once per
/// segmentation (kept with the regions while tracking).
#[derive(Debug, Clone, PartialEq)]
pub(super) struct RegionGeometry {
    /// 4-connected neighbours of every region ([`Segmentation::adjacency`]).
    pub(super) adj: Vec<Vec<u32>>,
    /// Centroids (pixels).
    pub(super) cx: Vec<f64>,
    pub(super) cy: Vec<f64>,
    /// Pixels per region.
    pub(super) n_px: Vec<usize>,
    /// The labels the full ones were upsampled from ([`Parents::map_for`] counts overlaps there).
    pub(super) small: Arc<SmallLabels>,
}

/// Labels at `1 / factor` resolution whose nearest-neighbour upsampling
/// ([`regions::upsample_labels`]) to `full` is a segmentation's labels.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct SmallLabels {
    pub(super) labels: Segmentation,
    pub(super) factor: usize,
    pub(super) full: (usize, usize),
}

impl SmallLabels {
    /// The full labels of `sp` and their small labels (moved, not copied).
    pub(super) fn split(sp: regions::Superpixels) -> (Segmentation, Self) {
        let full = (sp.full.width, sp.full.height);
        (
            sp.full,
            Self {
                labels: sp.small,
                factor: sp.factor,
                full,
            },
        )
    }

    /// Two label sets upsampled the same way: equal factors, small sizes and full sizes.
    pub(super) fn same_grid(&self, o: &Self) -> bool {
        self.factor == o.factor
            && self.full == o.full
            && (self.labels.width, self.labels.height) == (o.labels.width, o.labels.height)
    }
}

impl RegionGeometry {
    /// The full-resolution labels of superpixels and their geometry (centroids from the small
    /// labels).
    pub(super) fn of(mut sp: regions::Superpixels) -> (Segmentation, Self) {
        let (cx, cy, n_px) =
            centroids_upsampled(&sp.small, sp.factor, sp.full.width, sp.full.height);
        let adj = std::mem::take(&mut sp.adjacency);
        let (full, small) = SmallLabels::split(sp);
        let small = Arc::new(small);
        (
            full,
            Self {
                adj,
                cx,
                cy,
                n_px,
                small,
            },
        )
    }
}

/// Centroids `(x, y)` (pixels) and sizes of every region of `seg` upsampled by `f` to `w x h`
/// ([`regions::upsample_labels`]), from `seg`'s own label runs: a run of small columns
/// `x0..x1` in small row `y` covers the full columns `f x0 .. f x1` and rows `f y .. f (y + 1)`
/// (the last small column and row reach the image's edge), whose coordinate sums are closed
/// forms. Row blocks in parallel, integer sums, so exact: the same centroids as a sequential
/// sum over the upsampled labels (tested), from `1 / f^2` of the pixels.
pub(super) fn centroids_upsampled(
    seg: &Segmentation,
    f: usize,
    w: usize,
    h: usize,
) -> (Vec<f64>, Vec<f64>, Vec<usize>) {
    let n = seg.n_labels;
    let (sw, sh) = (seg.width.max(1), seg.height);
    // Full-resolution start of small column / row `k` (`k = sw` or `sh`: the image's edge).
    let ex = |k: usize| if k >= sw { w } else { f * k } as u64;
    let ey = |k: usize| if k >= sh { h } else { f * k } as u64;
    let block = sw * ROW_BLOCK;
    let (sx, sy, c) = seg
        .labels
        .par_chunks(block)
        .enumerate()
        .map(|(b, labs)| {
            let (mut sx, mut sy, mut c) = (vec![0u64; n], vec![0u64; n], vec![0u64; n]);
            for (r, row) in labs.chunks(sw).enumerate() {
                let yr = b * ROW_BLOCK + r;
                let (y0, y1) = (ey(yr), ey(yr + 1));
                let (ny, ysum) = (y1 - y0, (y0 + y1 - 1) * (y1 - y0) / 2);
                for_runs(row, |l, a, z| {
                    let (x0, x1) = (ex(a), ex(z));
                    let nx = x1 - x0;
                    sx[l] += ny * ((x0 + x1 - 1) * nx / 2);
                    sy[l] += nx * ysum;
                    c[l] += nx * ny;
                });
            }
            (sx, sy, c)
        })
        .reduce(
            || (vec![0u64; n], vec![0u64; n], vec![0u64; n]),
            |mut a, b| {
                a.0.iter_mut().zip(&b.0).for_each(|(x, y)| *x += y);
                a.1.iter_mut().zip(&b.1).for_each(|(x, y)| *x += y);
                a.2.iter_mut().zip(&b.2).for_each(|(x, y)| *x += y);
                a
            },
        );
    let k = |l: usize| c[l].max(1) as f64;
    (
        (0..n).map(|l| sx[l] as f64 / k(l)).collect(),
        (0..n).map(|l| sy[l] as f64 / k(l)).collect(),
        c.into_iter().map(|v| v as usize).collect(),
    )
}

/// The regions the loop keeps from capture to capture (written by [`PdafLoop::segment_anew`],
/// dropped by [`PdafLoop::reset_regions`], [`PdafLoop::resegment_next`] and the no-texture
/// probe).
pub(super) struct RegionState {
    /// Kept regions, the superpixel count they came from, and their geometry.
    pub(super) kept: Option<(Arc<Segmentation>, usize, Arc<RegionGeometry>)>,
    /// Segmentations since the last reset (the first is the coarse one).
    pub(super) segmentations: usize,
    /// Coarse parent regions at half resolution, and the child-to-parent map of the last
    /// regions they served (keyed by those regions).
    pub(super) parents: Option<Parents>,
    /// The regions the last step estimated.
    pub(super) last: Option<Arc<Segmentation>>,
}

impl RegionState {
    pub(super) fn new() -> Self {
        Self {
            kept: None,
            segmentations: 0,
            parents: None,
            last: None,
        }
    }

    /// Forget the kept regions and the coarse parents: the next capture is segmented anew.
    pub(super) fn reset(&mut self) {
        self.kept = None;
        self.segmentations = 0;
        self.parents = None;
    }
}

impl PdafLoop {
    /// Segment `image` anew and estimate the disparity of its superpixels, merged when
    /// [`RegionParams::merge`] (each merged region re-estimated alone): the regions, their
    /// geometry and estimates, the superpixel count, and the times after the superpixels and
    /// after their estimate. Coarse first ([`super::PdafParams::coarse_first`]): the first
    /// segmentation is at a quarter of the count and becomes the coarse parents; the others
    /// are kept.
    #[allow(clippy::type_complexity)]
    pub(super) fn segment_anew(
        &mut self,
        image: &GreyImage,
        left: &GreyImage,
        right: &GreyImage,
        dp: &DisparityParams,
    ) -> Result<(
        Arc<Segmentation>,
        Arc<RegionGeometry>,
        Vec<RegionDisparity>,
        usize,
        Instant,
        Instant,
    )> {
        let p = &self.params;
        let first = self.regions.segmentations == 0;
        self.regions.segmentations += 1;
        let rp = if first && p.coarse_first {
            RegionParams {
                n_segments: (p.regions.n_segments / 4).max(4),
                ..p.regions
            }
        } else {
            p.regions
        };
        let sp0 = regions::superpixels_multiscale(image, &rp);
        let t1 = Instant::now();
        let est0 =
            self.estimator
                .estimate_with(left, right, &sp0.full, self.seams().as_ref(), dp)?;
        let t2 = Instant::now();
        let n_super = sp0.full.n_labels;
        let (sp, est) = if rp.merge {
            // Neighbours merge when their depths agree. Under a uniform focus that is
            // their disparities agreeing; under a focus map (a capture after the first)
            // each disparity is first referred to the mean focus, `d + g (F_r - F)`, so
            // two regions both near their own focus but at different depths (residual
            // disparity ~0 on either side of a depth edge) stay apart. The brightness the
            // merge compares and the focus are averaged in one pass.
            let (bright, focus) = regions::means_per_region(&sp0.full, image, &self.focus_d);
            let referred = self.refer_to_mean_focus(&focus, &est0);
            let (m, map) = regions::merge_superpixels(&sp0, &bright, &referred, &rp);
            if m.full.n_labels < n_super {
                let e = regions::merged_estimates(&map, &est0, m.full.n_labels, dp.sigma_ref_px);
                (m, e)
            } else {
                (sp0, est0)
            }
        } else {
            (sp0, est0)
        };
        let (seg, geo) = RegionGeometry::of(sp);
        let (seg, geo) = (Arc::new(seg), Arc::new(geo));
        if !(first && p.coarse_first) {
            self.regions.kept = Some((seg.clone(), n_super, geo.clone()));
        } else if p.coarse_fallback {
            self.regions.parents = Some(Parents::of(seg.clone(), Some(geo.small.clone())));
        }
        Ok((seg, geo, est, n_super, t1, t2))
    }
}
