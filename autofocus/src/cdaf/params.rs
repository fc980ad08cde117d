//! The search's parameters and results.

use super::throughput::ThroughputCorrection;
use crate::focus::Measure;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// Which search variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The paper's: three captures per iteration.
    ThreeCapture,
    /// Reuse the previous composite as the centre capture: two per iteration after the first.
    TwoCapture,
}

/// Parameters of the search.
#[derive(Debug, Clone, PartialEq)]
pub struct CdafParams {
    /// Search variant.
    pub variant: Variant,
    /// Number of halving iterations (final step `W / 2^(iterations + 1)`).
    pub iterations: usize,
    /// SLIC superpixel count.
    pub n_segments: usize,
    /// SLIC compactness.
    pub compactness: f32,
    /// SLIC k-means rounds.
    pub slic_iterations: usize,
    /// Focus measure (named as in [`crate::focus::NAMES`] on the wire and on the command line).
    pub measure: Measure,
    /// Superpixels with a lower confidence take their depth from their neighbours (the
    /// edge-aware fill, [`super::fill_edge_aware`]).
    pub confidence_threshold: f64,
    /// Parabolic refinement after the last iteration.
    pub refine: bool,
    /// Scale of the focus measure: images are box-smoothed with radius
    /// `round(presmooth_px_per_d * delta)` pixels (capped at 8) before scoring, so the coarse
    /// first steps (`delta` = 1 D, tens of pixels of blur between candidates) compare contrast
    /// at a scale that survives the blur instead of the pixel noise floor; the last steps score
    /// full resolution. 0 disables it (the paper's plain measure).
    pub presmooth_px_per_d: f64,
    /// Re-segment the sharpest image at every iteration (the paper's); `false` keeps the
    /// first capture's superpixels throughout.
    pub resegment: bool,
    /// On re-segmentation, a new superpixel's pixels that share a current focus other than
    /// the most common one keep it as a superpixel of their own when they are at least this
    /// fraction of it (and at least 16 px); smaller groups take the most common focus.
    /// Values above 1 give the paper's rule (every new superpixel takes its most common focus).
    pub keep_minority_frac: f64,
    /// Divide each superpixel's score by its mean intensity to the measure's power
    /// ([`crate::focus::FocusMeasure::brightness_exponent`]), so that captures of different
    /// brightness (the lens's throughput falls away from its rest focus; exposure and
    /// vignetting vary) are compared by contrast alone; every capture is first scaled to a
    /// fixed mean level, so a change of exposure cancels exactly. Default `true`.
    pub normalise_brightness: bool,
    /// Relative intensity scale of the edge-aware fill's joint-bilateral weights
    /// ([`super::fill_edge_aware`]): neighbours whose mean composite intensities differ by this
    /// fraction weigh `exp(-1/2)` as much as equal ones.
    pub fill_sigma_rel: f64,
    /// The lens's throughput per focus, from a calibration: every captured pixel is divided by
    /// it at its focus before anything else (`None`: the camera's own model,
    /// [`crate::Camera::throughput_model`], if it has one, else captures used as they come).
    pub throughput: Option<ThroughputCorrection>,
}

impl Default for CdafParams {
    fn default() -> Self {
        Self {
            variant: Variant::ThreeCapture,
            iterations: 5,
            n_segments: 400,
            compactness: 10.0,
            slic_iterations: 5,
            measure: Measure::Tenengrad,
            confidence_threshold: 0.1,
            refine: true,
            presmooth_px_per_d: 3.0,
            resegment: true,
            keep_minority_frac: 0.25,
            normalise_brightness: true,
            fill_sigma_rel: 0.1,
            throughput: None,
        }
    }
}

/// State after one iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationRecord {
    /// Captures taken so far.
    pub captures: usize,
    /// Depth estimate (dioptres), low-confidence superpixels filled from neighbours.
    pub depth_d: GreyImage,
    /// All-in-focus composite so far.
    pub all_in_focus: GreyImage,
}

/// Result of [`super::run`].
#[derive(Debug, Clone, PartialEq)]
pub struct CdafOutput {
    /// Depth (dioptres) per pixel.
    pub depth_d: GreyImage,
    /// Confidence in [0, 1] per pixel.
    pub confidence: GreyImage,
    /// Final all-in-focus composite (every pixel from the capture that focused it best).
    pub all_in_focus: GreyImage,
    /// Captures taken by this run.
    pub captures: usize,
    /// One record per iteration.
    pub history: Vec<IterationRecord>,
    /// The last iteration's segmentation (the superpixels `depth_d` is painted on).
    pub segmentation: Segmentation,
    /// Depth (dioptres) per pixel as searched, before low-confidence superpixels are filled.
    pub searched_depth_d: GreyImage,
    /// Per pixel: its superpixel's depth was filled from the neighbours (confidence below
    /// [`CdafParams::confidence_threshold`]).
    pub filled: Vec<bool>,
}

impl CdafOutput {
    /// Share of the pixels whose depth was filled from their neighbours.
    pub fn filled_share(&self) -> f64 {
        self.filled.iter().filter(|&&f| f).count() as f64 / self.filled.len().max(1) as f64
    }
}
