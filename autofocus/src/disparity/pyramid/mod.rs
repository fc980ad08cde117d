//! Coarse-to-fine disparity search over a 2x2-mean pyramid (the fast estimator).
//!
//! # Scheme
//! * Levels `0..=K`: level `k` is the views averaged over `2^k x 2^k` blocks, its labels the
//!   full-resolution label at each block's centre. `K` is the largest level at which the search
//!   range is still >= 4 px and the image >= 16 x 8 px (at most 5).
//! * Coarsest level: every shift in `+-(ceil(max / 2^K) + 1)`, per region, with the same
//!   penalised mean cost as [`super::BruteForce`] (noise `sigma / 2^k`, the level's pixel count).
//! * Each finer level: a window of `+-3` px around `round(2 d)` of the coarser sub-pixel
//!   estimate. A region whose minimum lies on its window's edge (and not on the search limit)
//!   is searched again around it, up to 4 times, so the result is the same local minimum the
//!   exhaustive search would find whenever the coarse levels put the window in its basin. The
//!   window slides: it keeps the `hw + 1` shifts it shares with the old one and evaluates only
//!   the `hw` beyond the old edge (tested against a fresh window at the final centres).
//! * Level 0 also walks from zero (the focus the loop just set), the second hypothesis for
//!   fine texture whose coarse minimum sat in a wrong basin; the lower penalised cost wins. A
//!   walk whose next shift lies in the main search's final window has joined that basin and
//!   stops without a result of its own (those shifts are not evaluated twice: about 7 % of
//!   the level-0 pixel-shifts on the benchmark's tracking frame, `docs/notes/pdaf-real-time.md`).
//! * [`super::DisparityEstimator::estimate_near`] runs level 0 alone, its window walk started at
//!   each region's hint (no coarse levels, no second hypothesis): the quadrants of
//!   [`crate::pdaf::FocalSurface::Quadrants`], whose disparity is near their region's.
//!   Tested against the exhaustive search from hints up to 2.4 px off.
//! * Level 0 ends with the shared parabola and confidence (`finish` in the parent module),
//!   so on the same data the two estimators agree to rounding when the coarse levels find the
//!   global basin (tested).
//!
//! # Cost
//! Per level one pass over each label run (runs found once per level) for every shift: 7 per
//! window, plus the zero basin and the confidence spans at level 0 (about 20 shifts per pixel
//! there, which is most of the time). The SSD of a run is an AVX2 or AVX-512 kernel with one
//! masked tail load (portable 8-lane code without them; `svaf_model::simd` chooses, and every
//! build of the cost pass is tested against the portable one); rows are split into blocks processed
//! in parallel. On the benchmark's 1224x1024 robot pair with ~550 regions and a +-112 px range
//! the estimate is about half of a tracking step on 2 cores (`docs/benchmarks.md`, "PDAF").
//!
//! # Failure behaviour
//! A region with no pixel at a coarse level starts the next level at 0. A periodic texture can
//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `estimate.rs` | [`Pyramid`]: the levels, the coarse-to-fine search, level 0's result |
//! | `level.rs` | one level's views and label runs; 2x2 means and centre samples |
//! | `search.rs` | one level's window search with re-centring |
//! | `costs.rs` | the cost passes over the label runs, dispatched by `svaf_model::simd` |
//! | `ssd.rs` | the SSD kernels: portable, AVX2, AVX-512, AVX-512 multi-shift |

mod costs;
mod estimate;
mod level;
mod search;
pub(super) mod ssd;
#[cfg(test)]
mod tests;

pub use estimate::Pyramid;
