//! The edge probe ([`super::PdafParams::edge_probe_after`]): after its scheduled update, every
//! region bordering one focused far from it is shown at its most different neighbour's focus
//! for one capture; the probe capture keeps it there when its contrast ([`region_contrast`])
//! grew enough, else puts it back.

use super::geometry::RegionGeometry;
use super::{flags, PdafLoop};
use crate::image::GreyImage;
use crate::regions;
use crate::superpixel::Segmentation;
use rayon::prelude::*;
use std::sync::Arc;

#[cfg(doc)]
use super::PdafParams;

/// A pending edge probe ([`PdafParams::edge_probe_after`]).
pub(super) struct EdgeProbe {
    /// The regions it was set up on.
    pub(super) seg: Arc<Segmentation>,
    /// The focus map the update computed, before the probed regions were moved.
    base: Vec<f32>,
    /// Contrast per region in the capture before.
    base_contrast: Vec<f64>,
    /// The focus each probed region was shown at.
    alt: Vec<Option<f64>>,
    /// The noise margin a probed region's contrast must also clear ([`contrast_noise`]).
    floor: f64,
}

/// The edge probe's schedule and the probe pending.
pub(super) struct EdgeProbeState {
    /// Updates so far (the edge probe's schedule).
    pub(super) updates: usize,
    /// The edge probe the next capture answers.
    pub(super) pending: Option<EdgeProbe>,
}

impl EdgeProbeState {
    pub(super) fn new() -> Self {
        Self {
            updates: 0,
            pending: None,
        }
    }
}

impl PdafLoop {
    /// Whether this update sets up the edge probe: its scheduled update, no probe pending
    /// (`none_pending`), not tracking, and on the regions `seg` the next capture keeps.
    pub(super) fn edge_probe_due(&self, seg: &Arc<Segmentation>, none_pending: bool) -> bool {
        let p = &self.params;
        // Only on regions the next capture keeps (not the coarse first segmentation), or the
        // probe could not be answered and its trial focus would stay.
        p.edge_probe_after > 0
            && !self.motion.tracking
            && self.edge.updates + 1 == p.edge_probe_after
            && none_pending
            && !p.resegment
            && self
                .regions
                .kept
                .as_ref()
                .is_some_and(|(kept, _, _)| Arc::ptr_eq(kept, seg))
    }

    /// This capture (`image`, noise `sigma` of one view) answers the probe `pr` on `seg`: a
    /// probed region whose contrast grew enough stays at the probe's focus (flag
    /// [`flags::EDGE_PROBE`] in `region_flags`), the others go back to the focus the update
    /// had computed.
    pub(super) fn answer_edge_probe(
        &mut self,
        pr: &EdgeProbe,
        seg: &Segmentation,
        image: &GreyImage,
        sigma: f64,
        region_flags: &mut [u8],
    ) {
        let p = &self.params;
        let c = region_contrast(seg, image, sigma);
        // Per probed region: Some(true) stays at the probe's focus, Some(false) goes back.
        let stay: Vec<Option<bool>> = (0..seg.n_labels)
            .map(|r| pr.alt[r].map(|_| c[r] > p.edge_probe_gain * pr.base_contrast[r] + pr.floor))
            .collect();
        for (f, s) in region_flags.iter_mut().zip(&stay) {
            if *s == Some(true) {
                *f |= flags::EDGE_PROBE;
            }
        }
        for (i, &l) in seg.labels.iter().enumerate() {
            match stay[l as usize] {
                Some(true) => {
                    self.focus_d.data[i] = pr.alt[l as usize].expect("probed") as f32;
                    self.prev_update[i] = 0.0;
                }
                Some(false) => {
                    self.focus_d.data[i] = pr.base[i];
                    self.prev_update[i] = 0.0;
                }
                None => {}
            }
        }
    }

    /// Set up the edge probe on `seg` after this update: every region whose most different
    /// neighbour is focused at least `edge_probe_step_d` away is shown at that neighbour's
    /// focus by the next capture. Returns whether any region is probed.
    pub(super) fn set_up_edge_probe(
        &mut self,
        seg: &Arc<Segmentation>,
        geo: &RegionGeometry,
        image: &GreyImage,
        sigma: f64,
    ) -> bool {
        let p = &self.params;
        let after = regions::mean_per_region(seg, &self.focus_d);
        let n = seg.n_labels;
        let alt: Vec<Option<f64>> = (0..n)
            .map(|r| {
                geo.adj[r]
                    .iter()
                    .map(|&q| after[q as usize])
                    .max_by(|a, b| (a - after[r]).abs().total_cmp(&(b - after[r]).abs()))
                    .filter(|f| (f - after[r]).abs() >= p.edge_probe_step_d)
            })
            .collect();
        if alt.iter().any(Option::is_some) {
            let base = self.focus_d.data.clone();
            for (i, &l) in seg.labels.iter().enumerate() {
                if let Some(f) = alt[l as usize] {
                    self.focus_d.data[i] = f as f32;
                }
            }
            self.edge.pending = Some(EdgeProbe {
                seg: seg.clone(),
                base,
                base_contrast: region_contrast(seg, image, sigma),
                alt,
                floor: contrast_noise(sigma),
            });
            return true;
        }
        false
    }
}

/// Block size of [`region_contrast`].
pub(super) const CONTRAST_BLOCK: usize = 4;

/// The noise's share of [`region_contrast`] before it is subtracted: each central difference
/// is of two block means of the sum image, whose noise is `2 sigma^2 / CONTRAST_BLOCK^2` (the
/// image is the sum of two views of noise `sigma`): `2 * 2 * 2 sigma^2 / 16`.
fn contrast_noise(sigma: f64) -> f64 {
    8.0 * sigma * sigma / (CONTRAST_BLOCK * CONTRAST_BLOCK) as f64
}

/// Contrast per region for the edge probe ([`PdafParams::edge_probe_after`]): the mean squared
/// central-difference gradient of `image`'s `4 x 4` block means over the blocks whose label
/// (their top-left pixel's) is the region's and is also the label 2 blocks away in each axis
/// direction (so a region's border, where a sharp neighbour's edge would count, is left out),
/// less the noise's share ([`contrast_noise`]), at least 0. Measured on the study's noise (10000
/// e-): a 4-neighbour Laplacian at full or half resolution is below the noise in most regions of
/// the step edge, so nothing could be decided (`docs/notes/pdaf-edge-probe.md`).
pub(super) fn region_contrast(seg: &Segmentation, image: &GreyImage, sigma: f64) -> Vec<f64> {
    let f = CONTRAST_BLOCK;
    let small = regions::downsample_mean(image, f);
    let (w, h) = small.size();
    let full_w = seg.width;
    let lab_at = |x: usize, y: usize| seg.labels[(y * f) * full_w + x * f];
    let n = seg.n_labels;
    const E: usize = 2;
    let (sum, cnt) = (E..h.saturating_sub(E))
        .into_par_iter()
        .fold(
            || (vec![0.0f64; n], vec![0usize; n]),
            |(mut s, mut c), y| {
                let row = |yy: usize| &small.data[yy * w..(yy + 1) * w];
                let (up, mid, down) = (row(y - 1), row(y), row(y + 1));
                for x in E..w.saturating_sub(E) {
                    let r = lab_at(x, y);
                    if [(x - E, y), (x + E, y), (x, y - E), (x, y + E)]
                        .iter()
                        .any(|&(a, b)| lab_at(a, b) != r)
                    {
                        continue;
                    }
                    let (gx, gy) = (mid[x + 1] - mid[x - 1], down[x] - up[x]);
                    s[r as usize] += (gx * gx + gy * gy) as f64;
                    c[r as usize] += 1;
                }
                (s, c)
            },
        )
        .reduce(
            || (vec![0.0; n], vec![0; n]),
            |mut a, b| {
                a.0.iter_mut().zip(&b.0).for_each(|(x, y)| *x += y);
                a.1.iter_mut().zip(&b.1).for_each(|(x, y)| *x += y);
                a
            },
        );
    let noise = contrast_noise(sigma);
    sum.iter()
        .zip(&cnt)
        .map(|(s, &c)| (s / c.max(1) as f64 - noise).max(0.0))
        .collect()
}
