//! Spatially-varying contrast-detection autofocus (CDAF), as published
//! (`docs/physics.md#autofocus-as-published`).
//!
//! # The search
//! Over the camera's working range `[lo, hi]` (width `W`), every superpixel keeps a current
//! focus `c` (initially `lo + W/2`) and a step `delta` (initially `W/4`). One iteration:
//! 1. Segment (SLIC on the grey image) the sharpest image so far: the first capture at
//!    `W/2`, then the previous iteration's all-in-focus composite. A new superpixel covering
//!    pixels with different current foci takes their most common focus (the paper's rule),
//!    except that a group of its pixels sharing another focus and making up at least
//!    [`CdafParams::keep_minority_frac`] of it keeps that focus as a superpixel of its own
//!    ([`split_by_state`]). The paper's rule alone overwrites correctly searched pixels
//!    whenever the new boundaries cut across the old ones, and the halving steps cannot undo
//!    that (the robot with both rules: `docs/notes/cdaf-robot.md`).
//! 2. Capture at `c - delta`, `c`, `c + delta` per superpixel (clamped to the range), all
//!    superpixels at once through one spatially-varying focus map per capture: the paper's
//!    `W/4, W/2, 3W/4` of each superpixel's current interval.
//!    [`Variant::TwoCapture`] does not capture `c` again: the previous composite already shows
//!    every pixel at its current focus, so it is scored instead (3 captures in the first
//!    iteration, 2 after). [`Variant::ThreeCapture`] is the paper's (3 per iteration).
//! 3. Each superpixel keeps the candidate with the highest focus measure (ties keep `c`); the
//!    composite takes each superpixel's pixels from its winning image; `delta` halves.
//!
//! After the last iteration a parabola through the three scores of a superpixel whose centre
//! won refines its depth within `+-delta` ([`CdafParams::refine`]).
//!
//! # Confidence and failure behaviour
//! A decision's confidence is the peakedness of its contrast curve over the first iteration's
//! three uniform captures, scored on the current superpixels (`confidence.rs`: the relative
//! score spread times its significance against a pure-noise image at the noise level estimated
//! from the first capture, Immerkaer's method; for a decision beyond the first or last of those
//! foci only the drop towards that end counts, and none when the samples contradict it), times
//! the region's best score in the *current* iteration relative to a quarter of the median best
//! score (`min(1, best / (0.25 median))`): light leaked from defocused neighbours gives a flat
//! region weak gradients of its own. Superpixels below [`CdafParams::confidence_threshold`]
//! are filled edge-aware ([`fill_edge_aware`]: the harmonic interpolation of the confident
//! depths over the region graph with joint-bilateral weights from the composite), keep their
//! low confidence and are marked in [`CdafOutput::filled`]. A filled depth is a weighted mean of
//! confident ones, so no unconfident superpixel is left at a range end unless its confident
//! surroundings are. The search state itself is not filled (feeding the filled depth back into
//! the search makes the tilted-plane result worse, `docs/notes/cdaf-robot.md`). The measure is
//! assumed unimodal in focus: a periodic texture whose contrast reverses under defocus can lock
//! onto a side lobe (tested in `tests`, documented in `docs/cdaf.md`, "Accuracy"). If nothing
//! is confident the raw search result is returned.
//!
//! # Brightness
//! With [`CdafParams::throughput`] every captured pixel is divided by the lens's throughput at
//! its focus ([`ThroughputCorrection`], from a calibration); with
//! [`CdafParams::normalise_brightness`] (default) every capture is scaled to a fixed mean and
//! every region score divided by its mean intensity to the measure's exponent, so exposure,
//! throughput and vignetting do not decide. The all-in-focus output keeps the brightness the
//! camera recorded (the first capture's exposure, each pixel at its capture's throughput).
//!
//! # What the physics cannot give
//! With the focus taken at the destination pixel (`docs/physics.md#the-optical-layout`), a
//! pixel's value depends only
//! on its own focus, so a spatially varying capture is pixel-wise the uniform capture at that
//! focus (up to the simulator's focus bins). Two effects bound the search, whatever its schedule:
//! * Near a depth edge (within the blur reach of the other depth, [`edge_reach_mask`]) the
//!   contrast mixes both depths. A weakly textured near surface turns semi-transparent when
//!   defocused and shows the in-focus background through it, so its score has a second, far
//!   peak that can exceed its own (measured on the robot's near shells with a focal stack;
//!   the study file lists score curves). The coarse first step (candidates 1 D apart) then
//!   picks the far side and the halving steps cannot come back.
//! * Textureless pixels ([`textured_mask`]) give no contrast of their own.
//!
//! [`measurable_mask`] excludes both, for an error reported alongside the plain RMSE.
//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `params.rs` | [`Variant`], [`CdafParams`], [`IterationRecord`], [`CdafOutput`] |
//! | `search.rs` | [`run`]: one iteration after another, the per-superpixel choice |
//! | `noise.rs` | [`estimate_noise_sigma`] (Immerkaer) and its window and pixel-loop twins |
//! | `labels.rs` | per-superpixel state: [`focus_map`], [`split_by_state`], the median fill [`fill_low_confidence`], [`box_blur`] |
//! | `confidence.rs` | the contrast curve's peakedness over the first iteration's captures |
//! | `fill.rs` | the edge-aware fill: [`bilateral_graph`], [`fill_harmonic`], [`fill_edge_aware`] |
//! | `throughput.rs` | [`ThroughputCorrection`]: the lens's throughput per focus from a calibration |
//! | `accuracy.rs` | [`edge_reach_mask`], [`textured_mask`], [`measurable_mask`], [`accuracy`] |

mod accuracy;
mod confidence;
mod fill;
mod labels;
mod noise;
mod params;
mod search;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_fill;
mod throughput;

pub use crate::focus::Measure;
pub use accuracy::{
    accuracy, edge_reach_mask, edge_reach_mask_naive, local_std, measurable_mask, textured_mask,
    Accuracy, REACH_RADII_PX,
};
pub use fill::{bilateral_graph, fill_edge_aware, fill_harmonic, RegionGraph};
pub use labels::{
    box_blur, fill_low_confidence, fill_low_confidence_adjacent, focus_map, mode_per_label,
    split_by_state,
};
pub use noise::{estimate_noise_sigma, estimate_noise_sigma_in, estimate_noise_sigma_naive};
pub use params::{CdafOutput, CdafParams, IterationRecord, Variant};
pub use search::run;
pub use throughput::ThroughputCorrection;
