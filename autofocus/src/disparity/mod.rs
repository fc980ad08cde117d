//! Signed horizontal disparity between the dual-pixel views, one estimate per region.
//!
//! # Convention (checked against the simulator in `tests`)
//! The disparity `d` (sensor pixels) is the horizontal shift of the **right** view (half pupil
//! `x > 0`) relative to the **left** one: `right(x + d, y) ~ left(x, y)`. A point at depth `D`
//! under focus `F` is spread by the half-pupil kernels whose centroids sit at
//! `+-g_half * (D - F)`, so `d = g (D - F)` with `g > 0` (px per dioptre,
//! [`crate::pdaf::DisparityGain`]): positive disparity means the object is nearer (more
//! dioptres) than the focus.
//!
//! # Cost
//! Both estimators minimise the same per-region cost over integer shifts `d`:
//! `C_r(d) = mean over pixels p of region r with x + d inside the image of (L(p) - R(p + d))^2 +
//! prior(d)`. The prior `16 * 2 sigma^2 * (d / max_disparity)^2 / sqrt(n)` (sigma: noise of
//! one view) is, at the search limit, about 11 times the noise fluctuation `2 sqrt(2) sigma^2 /
//! sqrt(n)` of a mean cost over `n` pixels: it pulls a
//! region without texture towards zero instead of letting the noise pick a random shift, and is
//! negligible against the cost curvature of real texture (which grows with `n`, not
//! `sqrt(n)`). The integer minimum is refined by a parabola through its neighbours.
//!
//! # Confidence
//! From the cost curve around the integer minimum `d0`, at spans `k = 1, 2, 4, 8, 16` px: the
//! curvature `a_k = (C(d0-k) + C(d0+k) - 2 C(d0)) / (2 k^2)` is kept where the dip `a_k k^2`
//! exceeds 8 times the noise of a cost difference (3 times let pure noise through) (`nu0 = 2.4 sigma^2 / sqrt(n)`); the vertex
//! precision at that span is `nu / (2 sqrt(2) a_k k)` with `nu^2 = nu0^2 + 8 sigma^2 a_k k^2 / n`,
//! and `sigma_px` is the best span's. Wide spans keep blurred (defocused) texture, whose
//! pixel-scale gradients are below the noise, usable. Confidence is
//! `1 / (1 + (sigma_px / sigma_ref)^2)` (`sigma_ref` = 0.25 px), halved on the search limit. A
//! textureless region has no significant dip: confidence 0, and the prior keeps its value
//! near 0. `match_ratio = C(d0) / (2 sigma^2)` is near 1 when the views differ by a shift plus
//! noise.
//!
//! # Focus seams
//! Under a focus map a pixel's views are its own focus's blur of the light arriving there
//! (the SLM is conjugate to the sensor), so `right(x + d) ~ left(x)` holds only while `x + d`
//! sits under the same focus as `x`. Across a step of the map (a *seam*, where the focus of
//! row neighbours differs by more than [`FocusSeams::step_d`]) the partner is another blur:
//! a region far from its focus, blurred wider than itself, then reads its sharp neighbour's
//! texture across the seam as a cost rise, a confident disparity it did not measure.
//! With [`FocusSeams`] the cost of a shift counts only pixels whose partner lies between the
//! same two seams of its row, and a shift that keeps fewer than [`FocusSeams::min_share`] of
//! the pixels the image borders alone would leave it is not evaluated (as a shift past the
//! search limit). Under a uniform focus there is no seam and the estimate is the plain one,
//! bit for bit (tested). Cost: with seams at most region borders the estimate takes about
//! 1.2x as long (`docs/notes/pdaf-real-time.md`); what they gain at depth edges is in
//! `docs/notes/pdaf-focus-seams.md`. The pyramid maps the full-resolution seams to each
//! level: a level pixel lies in the span holding its block's centre sample.
//!
//! # Estimators
//! * [`brute_force::BruteForce`]: every integer shift in `[-max, max]` at full resolution, a
//!   plain per-pixel loop (the slow twin).
//! * [`pyramid::Pyramid`]: coarse-to-fine over a 2x2-mean pyramid: exhaustive at the coarsest
//!   level, then `+-3` px around twice the previous estimate at each finer level (and, at full
//!   resolution, also around 0; the lower cost wins); row runs of
//!   one label are accumulated with vectorisable inner loops, rows in parallel.//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `estimator.rs` | [`DisparityParams`], [`RegionDisparity`], [`FocusSeams`], [`DisparityEstimator`], [`by_name`] |
//! | `seams.rs` | the focus seams of each row and the support floor |
//! | `shared.rs` | input checks, [`noise_sigma`], the prior, the parabola and confidence |
//! | `brute_force.rs` | [`BruteForce`] |
//! | `pyramid/` | [`Pyramid`] |

pub mod brute_force;
mod estimator;
pub mod pyramid;
mod seams;
mod shared;
#[cfg(test)]
mod tests;

pub use brute_force::BruteForce;
pub use estimator::{
    by_name, DisparityEstimator, DisparityParams, FocusSeams, RegionDisparity, NAMES,
};
pub use pyramid::Pyramid;
pub use shared::noise_sigma;

pub(crate) use seams::{drop_thin_support, RowSeams};
pub(crate) use shared::{check_inputs, check_near, check_seams, finish, prior, SPAN_OFFSETS};
