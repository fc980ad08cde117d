//! SLM pattern generation: camera-space focus map -> warp to the SLM -> ramp -> phase -> grey.
//!
//! # Design notes
//! Coordinates are `(x, y) = (col, row)`, pixel centres at integers. The homography `H` (from
//! registration) maps camera pixels to SLM pixels; the generator uses `H^-1` to find, for every SLM
//! pixel, the *nearest* camera pixel (as the prototype does), whose focus sets the local ramp.
//!
//! **Stages.** (1) [`focus_to_increments`]: per camera pixel, dioptres -> ramp frequency
//! `nu = (D - focus_offset(x, y)) / focus_gain` (cycles per SLM pixel; [`RampMap`], from the
//! calibration, with its field terms when it has any) -> a wrapping fixed-point phase step (`2^32` = one cycle, see
//! `svaf_model::slm`). NaN and out-of-range dioptres are clipped and counted, or rejected when
//! `strict`. Optionally the prototype's integer-period rounding ([`RampMode::IntegerPeriod`]).
//! (2) [`render`]: for each SLM row, the runs of SLM pixels that share a nearest camera pixel are
//! found *exactly* from the row's homography (the camera column is a monotone Möbius function of
//! the SLM column, so its half-integer crossings are solved for directly: one division per camera
//! column instead of one per SLM pixel), the row's phase steps are filled run by run, and the
//! phase is accumulated along the ramp axis (`svaf_model::slm` notes: the finite difference of the
//! phase equals the target frequency at every pixel; steps in focus give no phase jump) and
//! quantised through the [`PhaseLut`](svaf_model::slm::PhaseLut) (top bits of the fixed-point phase index the table). SLM
//! pixels that see no camera pixel get the `outside` step (the rest focus, `nu = 0`, by default).
//!
//! **Parallelism.** With the ramp along rows, the accumulation runs from the anchor row outwards:
//! the rows above and below the anchor are independent halves, each further split into column
//! strips (each strip carries its own phase state), processed on the rayon pool.
//!
//! **Per-frame cost (target: 4000x2464 from 1224x1024 in <= 5 ms).** Each job keeps its
//! row of steps between rows and rewrites only the *segments* where the nearest camera pixel
//! changed from the previous row (see `Runs`): about a third of the pixels on the prototype
//! homography (camera-row changes) plus a few one-pixel column-boundary moves. Accumulation and
//! the grey output are one fused pass per row; that pass and stage 1 (fused with the clip
//! counts) are compiled for AVX-512 (BW narrows 16 phases to bytes in one instruction) or AVX2,
//! chosen at run time by `svaf_model::simd` (capped by `SVAF_SIMD`), with the baseline build as
//! the fallback (same integer arithmetic).
//! `svaf-calib bench-slm` times the pattern, the memcpy of the output (the floor), the render
//! stage and stage 1 alone (`docs/benchmarks.md`, "SLM patterns"; the measurements behind this
//! design: `docs/notes/pattern-speed.md`). The target holds only while the cores are free. The
//! non-linear grey-table path (a gather per pixel, not vectorised) takes about 10 ms.
//!
//! **Slow twin.** [`render_naive_phase`] evaluates `H^-1` per pixel in f64, looks the focus up,
//! and accumulates with `svaf_model::slm::accumulate_phase_cycles`; tests compare the two.
//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `types.rs` | [`PatternError`], [`SlmGeometry`], [`RampMap`] (with [`FieldOffset`]), [`RampMode`], [`FocusMap`], [`ClipReport`], [`CameraSteps`] |
//! | `increments.rs` | stage 1: [`focus_to_increments`], [`focus_to_increments_into`] and their AVX2 kernels |
//! | `warp.rs` | [`Warp`] (the inverse homography) and the exact camera-index crossings along a row |
//! | `runs.rs` | the delta-coded nearest-neighbour runs and segments (`Runs`), filled per frame |
//! | `render.rs` | stage 2: [`render`], [`render_phase`] (AVX-512 / AVX2 row jobs) and [`render_naive_phase`] |
//! | `generator.rs` | [`Generator`]: the validated inputs and the per-frame entry point |
//! | [`mod@bench`] | benchmark fixtures and the median-time harness |

pub mod bench;
mod generator;
mod increments;
mod render;
mod runs;
mod types;
mod warp;

pub use generator::Generator;
pub use increments::{focus_to_increments, focus_to_increments_into};
pub use render::{render, render_naive_phase, render_phase};
pub use types::{
    CameraSteps, ClipReport, FieldOffset, FocusMap, PatternError, RampMap, RampMode, SlmGeometry,
};
pub use warp::Warp;

#[cfg(test)]
mod tests;
