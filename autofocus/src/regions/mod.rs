//! Regions for phase-detection autofocus: superpixels merged by brightness and disparity.
//!
//! Disparity is ambiguous at depth edges: a window straddling an edge sees two shifts. So the
//! PDAF loop estimates each region's disparity alone (only its own pixels enter its cost, see
//! [`crate::disparity`]) over regions that should not straddle depth edges:
//!
//! 1. [`superpixels`]: SLIC on the grey capture, optionally at reduced resolution
//!    (`downsample` x `downsample` block means; labels upsampled by nearest neighbour, so region
//!    boundaries are accurate to `downsample` px). At 1224x1024 SLIC at full resolution takes
//!    ~60 ms, beyond a 33 ms frame; at 1/2 resolution it is ~4x cheaper
//!    (`docs/notes/pdaf-regions.md`).
//! 2. Per-superpixel disparity (the caller runs an estimator).
//! 3. [`merge`]: adjacent superpixels are joined (union-find) when both are confident, their
//!    mean brightness differs by less than `merge_brightness_tol` (relative) and their
//!    disparities agree within `merge_disparity_tol_px` plus twice their combined predicted error.
//!    A merged region has more pixels, so its estimate is more precise; superpixels of different
//!    depth (disparity) stay apart even when their brightness is alike.
//!
//! Failure behaviour: a superpixel that straddles a depth edge (SLIC follows brightness, and a
//! blurred capture has soft edges) takes a shift between the two sides. The loop segments the
//! second, sharper capture at the full count and keeps those regions (or every capture anew
//! with `PdafParams::resegment`), so where SLIC puts the edge bounds the error there
//! (`docs/pdaf.md`, "Depth edges"; `docs/notes/pdaf-superpixel-count.md`).
//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `segment.rs` | [`RegionParams`], [`superpixels`], [`superpixels_multiscale`], [`downsample_mean`], [`upsample_labels`] |
//! | `means.rs` | [`mean_per_region`], [`means_per_region`] and the sequential twin |
//! | `merge.rs` | [`merge`], [`merge_superpixels`], [`merged_adjacency`], [`merged_estimates`] |

mod means;
mod merge;
mod segment;
#[cfg(test)]
mod tests;

pub use means::{mean_per_region, mean_per_region_naive, means_per_region};
pub use merge::{
    merge, merge_superpixels, merge_with_adjacency, merged_adjacency, merged_estimates,
};
pub use segment::{
    downsample_mean, superpixels, superpixels_multiscale, upsample_labels, RegionParams,
    Superpixels,
};
