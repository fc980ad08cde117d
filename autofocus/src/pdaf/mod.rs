//! Spatially-varying phase-detection autofocus (PDAF) and its real-time loop
//! (`docs/physics.md#dual-pixel-views`, `docs/physics.md#autofocus-as-published`).
//!
//! # Disparity to defocus: the gain from the model
//! A point at depth `D` under focus `F` is blurred by the aperture scaled by `D - F`: pupil
//! point `(x, y)` (metres in P2) lands at sensor offset `k (D - F) (x, y)` pixels with
//! `k = f0 (f_obj/f0)^2 / pitch` ([`crate::geometric_kernel::GeometricKernel::scale_px_per_d_m`]).
//! The left/right views see the halves `x < 0` / `x > 0` of the aperture, so their blurs are
//! centred at `k (D - F) (-c, +c)` where `c` is the x-centroid of the right half. The aperture is
//! the stop (radius R2) intersected with CP1's image (radius R1) shifted by `s = lambda f0 nu`
//! along y, so `c` depends on the ramp `nu`, i.e. on the focus itself. In closed form, with the
//! half-width `w(y) = min(sqrt(R2^2 - y^2), sqrt(R1^2 - (y - s)^2))`:
//! `c = int w(y)^2 dy / area`, piecewise polynomial ([`half_pupil_centroid_m`]).
//! The disparity gain is `g(nu) = 2 k c(nu)` px per dioptre ([`DisparityGain`]): 26.8 px/D at
//! rest for the prototype figures (`4 R / (3 pi)` for a round stop), less where the clipped
//! aperture narrows. It comes from the calibration's optics, `cp1_radius_m` and ramp map, not
//! from a tuned constant. Tested against the centroids of the simulator's half-pupil kernels.
//!
//! Sign (checked against the simulator): the right view moves by `+g (D - F)` relative to the
//! left one (see [`crate::disparity`]); a positive disparity means "focus nearer" (increase F).
//! The estimate `F + d / g` is exact only in the linear range: far from focus the half-pupil
//! blurs differ in shape and wipe out fine texture, so `|d|` is underestimated (the prior of the
//! estimator pulls it towards 0), but its sign stays right, and the loop converges anyway.
//!
//! # The loop ([`PdafLoop::step`])
//! 1. Capture with the current focus map (dual-pixel views required).
//! 2. Regions: SLIC superpixels of the capture ([`crate::regions`]), disparity per superpixel,
//!    neighbours of similar brightness and depth merged (their disparities referred to the
//!    focus map's mean, `d + g (F_r - F)`, so that under a focus map two in-focus regions at
//!    different depths stay apart), disparity re-estimated per merged region (each region
//!    alone). Coarse first ([`PdafParams::coarse_first`]): the first
//!    capture, often far from focus, is cut into a quarter of the superpixels; the second,
//!    sharper one at full count, and those regions are kept for the rest of the run.
//! 3. Per region: `F_r` = mean current focus over its pixels; `delta = d / g(F_r)`, clamped to
//!    `+-max_step_d`; new focus `F_r + delta` (clamped to the working range). Regions with a
//!    confidence below the threshold take the median new focus of confident neighbours; those
//!    no confident region reaches move by the whole image's disparity when more than half of
//!    the image is unconfident and the image as one region is confident, else take the median
//!    of the confident regions. (A region left far from its neighbours' focus sees the
//!    focus-map step at its border, identical in both views, as a zero-disparity feature with
//!    high confidence, and stays stuck: measured on a tilted plane from 0 D.) Under a uniform
//!    focus, an unconfident region whose own step is at least `edge_fill_guard_d` and lies at
//!    least that far from its fill is being filled from across a depth edge, and keeps its
//!    own step ([`PdafParams::edge_fill_guard_d`], flag [`flags::OWN_STEP`]).
//! 4. Focal surface ([`FocalSurface`]): constant per region, a plane through the region's new
//!    focus with the slope of its confident neighbours, or (default) with the slope measured
//!    on its own quadrants (one more estimate, on the means of blocks of 4 rows; the
//!    neighbours' slope while tracking).
//! 5. Nothing measurable at all (no confident region, no confident whole image: the start is
//!    too far from focus, or there is no texture): the next capture probes a uniform focus at
//!    the centre of the range, then at the quarter points ([`Step::probed`], flagged beyond the
//!    linear range); when all are tried, the focus returns to the start and the run ends with
//!    [`Status::NoTexture`].
//! 6. Write the SLM pattern from the new focus map (optional [`svaf_calib::pattern::Generator`]).
//! 7. Repeat until the RMS update over confident pixels is below `tolerance_d`, or
//!    `max_captures`.
//!
//! The depth estimate after a capture is the new focus map. The all-in-focus image is the last
//! capture (taken at the previous estimate).
//!
//! # Depth edges (measured, the open problem)
//! With the focus taken at the destination pixel (`docs/physics.md#the-optical-layout`;
//! [`crate::simulator`]), a
//! defocused near object's light spreads over the background beside it, with its own
//! disparity. A region within that band sees two shifts, and the estimator often picks the
//! foreground's, so on a 0.8 | 3.1 D step edge the band on the far side of the edge settles
//! between the two depths (`docs/notes/pdaf-depth-edges.md`, "the halo").
//! `svaf-calib evaluate --sections pdaf-study` reports the RMSE over all pixels and away from depth edges.
//!
//! The converse also happens: a near region focused far too far is blurred past its own width,
//! its blurred alpha lets the background through, and that background, sharp at this focus,
//! reads a disparity near 0, as if the region were in focus. Disparity alone cannot tell the
//! two apart; contrast can. The optional edge probe ([`PdafParams::edge_probe_after`]) spends
//! one capture showing every region at a large focus step at its most different neighbour's
//! focus, and keeps whichever focus made the region sharper.
//!
//! A third mechanism is the focus map's own steps: the shift model holds only under one
//! focus, so a region far from its depth, next to a sharp neighbour under another focus, reads
//! the neighbour across the step as a confident disparity. The focus seams
//! ([`PdafParams::seam_step_d`], [`disparity::FocusSeams`], on by default) compare a pixel
//! only with partners between the same steps of its row (`docs/notes/pdaf-focus-seams.md`).
//! From 4 D the far-side regions next to the edge stay at the near side's focus: no step
//! separates them from it, and blurred flat they read 0. The fill guard (step 3) keeps the
//! first capture from filling one side's unconfident regions from the other side
//! (`docs/notes/pdaf-fill-guard.md`). Current figures: `docs/pdaf.md`, "Depth edges".
//!
//! # Flags (never a silent divergence)
//! Per pixel bits ([`flags`]): low texture (confidence below threshold: focus filled from
//! neighbours), saturated (more than `saturated_fraction` of the region's pixels at or above
//! `saturation_level`: confidence scaled by the unsaturated share squared), beyond the linear
//! range (minimum on the search limit or step clamped), oscillating (the update reversed the
//! previous one without shrinking to half of it: the step is halved; a mis-registered SLM makes
//! depth-edge bands do this). The run ends with a [`Status`]: converged, out of captures, no
//! texture anywhere, or oscillating. In tracking ([`track`]) a frame is flagged `lagging` when
//! the measured update stays above `lag_tolerance_d` for two frames in a row: the scene moves
//! faster than the loop follows. With `motion_prediction_gain` above 0, tracking leads the
//! focus by the predicted change where a pixel's estimate changed the same way twice (motion
//! in depth; a sideways edge changes a pixel once), which removes the one-frame lag on a
//! plane moving steadily in depth (`docs/pdaf.md`, "Moving scenes"). [`track_with_latency`]
//! shows each estimate some frames later (a real pipeline's delay) and measures every frame's
//! disparity from the map it was shown; a prediction gain equal to the delay leads the focus
//! by it.
//!
//! # Files
//! * `gain`: the disparity gain of the model ([`DisparityGain`], [`half_pupil_centroid_m`]).
//! * `params`: the settings ([`PdafParams`], [`FocalSurface`], [`Estimator`]); `flags`: the
//!   per-pixel flag bits ([`flags`]); `step`: what a step reports ([`Step`], [`StageTimes`],
//!   [`Status`]).
//! * `controller`: the loop state and the update of one capture ([`PdafLoop`]); `geometry`:
//!   segmenting a capture and the regions kept; `quadrants`: the quadrant estimate;
//!   `parents`: the coarse fallback.
//! * `update`: the update rules, the fills and the no-texture probe; `surface`: the focal
//!   surfaces and their write into the focus map; `edge_probe`: the edge probe; `motion`:
//!   the motion prediction; `pattern`: the SLM pattern.
//! * `run`: [`run`], [`track`], [`track_with_latency`].
//!
//! The test scene [`moving_square`] and the test camera [`MisregisteredCamera`] live in
//! [`crate::scenes`] and [`crate::camera`].

mod controller;
mod edge_probe;
pub mod flags;
mod gain;
mod geometry;
mod motion;
mod params;
mod parents;
mod pattern;
mod quadrants;
mod run;
mod step;
mod surface;
mod update;

#[cfg(test)]
mod tests;

#[cfg(doc)]
use crate::disparity;

pub use crate::camera::MisregisteredCamera;
pub use crate::scenes::moving_square;
pub use controller::PdafLoop;
pub use gain::{half_pupil_centroid_m, DisparityGain};
pub use params::{Estimator, FocalSurface, PdafParams};
pub use run::{run, track, track_with_latency, FrameReport, PdafOutput};
pub use step::{StageTimes, Status, Step};
