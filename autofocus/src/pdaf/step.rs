//! What one step of the loop reports ([`Step`], with its [`StageTimes`]) and how a run ended
//! ([`Status`]).

use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use std::sync::Arc;

#[cfg(doc)]
use super::{flags, PdafLoop, PdafParams};

/// Wall time of each stage of one step, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Noise estimate and SLIC superpixels.
    pub regions_ms: f64,
    /// Disparity of the superpixels.
    pub estimate_ms: f64,
    /// Merging and the re-estimate per merged region.
    pub merge_ms: f64,
    /// Gain, update, neighbour fill, focus map.
    pub update_ms: f64,
    /// SLM pattern.
    pub pattern_ms: f64,
}

impl StageTimes {
    /// Sum of the stages.
    pub fn total_ms(&self) -> f64 {
        self.regions_ms + self.estimate_ms + self.merge_ms + self.update_ms + self.pattern_ms
    }
}

/// One step of the loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// Captures so far (camera count).
    pub captures: usize,
    /// Depth estimate after this step (= the new focus map), dioptres.
    pub depth_d: GreyImage,
    /// The regions of this step (their labels map the per-region values below to pixels).
    pub regions: Arc<Segmentation>,
    /// Confidence per region (its superpixels' or its coarse parent's).
    pub region_confidence: Vec<f32>,
    /// Flag bits per region ([`flags`]).
    pub region_flags: Vec<u8>,
    /// The capture's image (sum of the views).
    pub image: GreyImage,
    /// RMS of the focus update over confident pixels, dioptres.
    pub rms_update_d: f64,
    /// Share of pixels in confident regions.
    pub confident_fraction: f64,
    /// Regions after merging.
    pub n_regions: usize,
    /// Superpixels before merging.
    pub n_superpixels: usize,
    /// Noise sigma used (one view).
    pub noise_sigma: f64,
    /// The next capture is a probe, not an estimate: nothing was measurable (too far from
    /// focus or no texture) and it tries a new uniform focus ([`PdafLoop::update`]), or it is
    /// the edge probe ([`PdafParams::edge_probe_after`]). `depth_d` is then the probe's map.
    pub probed: bool,
    /// Stage times.
    pub times: StageTimes,
}

impl Step {
    /// Share of pixels carrying flag bit `bit`.
    pub fn flag_fraction(&self, bit: u8) -> f64 {
        let n = self.regions.sizes();
        let hit: usize = n
            .iter()
            .zip(&self.region_flags)
            .filter(|(_, &f)| f & bit != 0)
            .map(|(&c, _)| c)
            .sum();
        hit as f64 / self.regions.labels.len().max(1) as f64
    }

    /// Confidence per pixel (expanded from the regions; built on demand, so the real-time loop
    /// does not write a full-size image per frame).
    pub fn confidence(&self) -> GreyImage {
        let seg = &self.regions;
        GreyImage {
            width: seg.width,
            height: seg.height,
            data: seg.paint(&self.region_confidence),
        }
    }

    /// Flag bits per pixel ([`flags`]), expanded from the regions on demand.
    pub fn flags(&self) -> Vec<u8> {
        self.regions.paint(&self.region_flags)
    }
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Status {
    /// RMS update below the tolerance.
    Converged,
    /// Out of captures before converging.
    MaxCaptures,
    /// No region had enough texture to estimate.
    NoTexture,
    /// Out of captures with over 10 % of the pixels oscillating.
    Oscillating,
}
