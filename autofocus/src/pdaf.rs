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
//! `examples/pdaf_study.rs` reports the RMSE over all pixels and away from depth edges.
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

use crate::camera::{Camera, Capture};
use crate::disparity::{self, DisparityEstimator, DisparityParams, RegionDisparity};
use crate::error::{out_of_range, AfError, Result};
use crate::image::GreyImage;
use crate::regions::{self, RegionParams};
use crate::simulator::Scene;
use crate::superpixel::{for_runs, Segmentation};
use rayon::prelude::*;
use std::sync::Arc;
use std::time::Instant;
use svaf_calib::calibration::Calibration;
use svaf_calib::pattern::{CameraSteps, FocusMap, Generator};
use svaf_model::OpticsConfig;

/// x-centroid (metres) of the right half (`x > 0`) of the aperture: the stop disk of radius
/// `stop_radius_m` at the origin intersected with CP1's image, radius `cp1_radius_m`, shifted by
/// `shift_m` along y. Closed form (module docs); 0 when the disks do not overlap.
pub fn half_pupil_centroid_m(stop_radius_m: f64, cp1_radius_m: f64, shift_m: f64) -> f64 {
    let (r2, r1, s) = (stop_radius_m, cp1_radius_m, shift_m.abs());
    let area = svaf_model::aperture::disk_intersection_area(r1, r2, s);
    if area <= 0.0 {
        return 0.0;
    }
    let ya = (-r2).max(s - r1);
    let yb = r2.min(s + r1);
    if yb <= ya {
        return 0.0;
    }
    // int w^2 dy: below y* the CP1 chord is the narrower, above it the stop's.
    let f1 = |y: f64| r1 * r1 * y - (y - s).powi(3) / 3.0;
    let f2 = |y: f64| r2 * r2 * y - y.powi(3) / 3.0;
    let ys = if s > 0.0 {
        ((r2 * r2 - r1 * r1 + s * s) / (2.0 * s)).clamp(ya, yb)
    } else if r1 <= r2 {
        yb // concentric: the CP1 disk is the narrower everywhere
    } else {
        ya
    };
    let integral = (f1(ys) - f1(ya)) + (f2(yb) - f2(ys));
    integral / area
}

/// The disparity gain of the calibrated model: px of disparity per dioptre of defocus.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisparityGain {
    /// Optics (stop, relay, objective, pitches, wavelength).
    pub optics: OpticsConfig,
    /// Radius of CP1's image in P2, metres.
    pub cp1_radius_m: f64,
    /// Focus at zero ramp, dioptres.
    pub focus_offset_d: f64,
    /// Dioptres per (cycle per SLM pixel).
    pub focus_gain_d_per_cpx: f64,
}

impl DisparityGain {
    /// From a calibration (its optics, `cp1_radius_m` and ramp-to-focus map).
    ///
    /// Errors: [`AfError::NotIdentified`] for a parameter the calibration lacks, out of range for
    /// a zero or non-finite focus gain.
    pub fn from_calibration(c: &Calibration) -> Result<Self> {
        let get = |v: Option<f64>, name: &str| {
            v.ok_or_else(|| AfError::NotIdentified { field: name.into() })
        };
        let p = &c.parameters;
        let g = Self {
            optics: c.optics,
            cp1_radius_m: get(p.cp1_radius_m.value(), "cp1_radius_m")?,
            focus_offset_d: get(p.focus_offset_d.value(), "focus_offset_d")?,
            focus_gain_d_per_cpx: get(p.focus_gain_d_per_cpx.value(), "focus_gain_d_per_cpx")?,
        };
        if !(g.focus_gain_d_per_cpx.is_finite() && g.focus_gain_d_per_cpx != 0.0) {
            return Err(out_of_range(
                "focus_gain_d_per_cpx",
                "a finite non-zero gain",
                g.focus_gain_d_per_cpx,
            ));
        }
        Ok(g)
    }

    /// Ramp (cycles per SLM px) realising focus `focus_d`.
    pub fn ramp_for_focus(&self, focus_d: f64) -> f64 {
        (focus_d - self.focus_offset_d) / self.focus_gain_d_per_cpx
    }

    /// Sensor px per (dioptre * pupil metre).
    pub fn scale_px_per_d_m(&self) -> f64 {
        self.optics.relay_focal_m * self.optics.defocus_scale() / self.optics.camera_pitch_m
    }

    /// Disparity gain (px per dioptre) at ramp `ramp_cycles_per_px`.
    pub fn px_per_d(&self, ramp_cycles_per_px: f64) -> f64 {
        let s = self
            .optics
            .shift_m(ramp_cycles_per_px, self.optics.wavelength_m);
        2.0 * self.scale_px_per_d_m()
            * half_pupil_centroid_m(self.optics.stop_radius_m, self.cp1_radius_m, s)
    }

    /// Disparity gain (px per dioptre) when the focus is `focus_d`.
    pub fn px_per_d_at_focus(&self, focus_d: f64) -> f64 {
        self.px_per_d(self.ramp_for_focus(focus_d))
    }
}

/// Per-pixel flag bits of [`Step::flags`] / [`PdafOutput::flags`].
pub mod flags {
    /// Confidence below threshold: focus filled from neighbours.
    pub const LOW_TEXTURE: u8 = 1;
    /// Region largely saturated.
    pub const SATURATED: u8 = 2;
    /// Disparity on the search limit or step clamped: beyond the linear range.
    pub const BEYOND_LINEAR: u8 = 4;
    /// The update reversed the previous one without shrinking: step halved.
    pub const OSCILLATING: u8 = 8;
    /// Unconfident alone; the estimate is its coarse parent region's
    /// ([`super::PdafParams::coarse_fallback`]).
    pub const COARSE: u8 = 16;
    /// Moved to a neighbour's focus by the edge probe ([`super::PdafParams::edge_probe_after`]):
    /// the region was sharper there.
    pub const EDGE_PROBE: u8 = 32;
    /// Unconfident, under a uniform focus, and kept its own step because the fill from its
    /// confident neighbours lay too far from it ([`super::PdafParams::edge_fill_guard_d`]).
    pub const OWN_STEP: u8 = 64;
}

/// Loop settings.
#[derive(Debug, Clone, PartialEq)]
pub struct PdafParams {
    /// Captures at most.
    pub max_captures: usize,
    /// Stop when the RMS focus update over confident pixels is below this, dioptres.
    pub tolerance_d: f64,
    /// Initial uniform focus; `None`: the middle of the working range.
    pub start_focus_d: Option<f64>,
    /// Disparity estimator name ([`disparity::NAMES`]).
    pub estimator: String,
    /// Estimator settings; `max_disparity_px == 0` sizes the search to the working range.
    pub disparity: DisparityParams,
    /// Regions.
    pub regions: RegionParams,
    /// Regions below this confidence take their focus from neighbours.
    pub confidence_threshold: f64,
    /// Largest focus change per step, dioptres.
    pub max_step_d: f64,
    /// Image value (sum of the views, full scale 1) at or above which a pixel is saturated.
    pub saturation_level: f64,
    /// Saturated share above which a region is flagged.
    pub saturated_fraction: f64,
    /// Tracking: measured RMS update above which a frame counts as not followed, dioptres.
    pub lag_tolerance_d: f64,
    /// Segment every capture anew (else: segment the first capture, merge, and keep those
    /// regions, so every region keeps one focus and its disparity stays a single shift).
    pub resegment: bool,
    /// Coarse first: the first capture (uniform focus, often far from focus) is segmented into
    /// `n_segments / 4` superpixels, whose larger support keeps blurred texture measurable;
    /// the second, sharper capture is segmented at full count and those regions are kept
    /// (with `resegment` off). Measured on a 0.8 | 3.1 D step edge from 2 D: 48 regions
    /// throughout left most of the near side unconfident (under 0.2) after the first capture
    /// (`docs/notes/pdaf-regions.md`).
    pub coarse_first: bool,
    /// Focal surface within a region: one focus, or a plane through the region's focus whose
    /// slope comes from its neighbours or from its quadrants (see [`FocalSurface`]).
    pub surface: FocalSurface,
    /// Planar surface: neighbours farther than this from the fitted plane are left out (another
    /// surface, across a depth edge), dioptres.
    pub surface_tolerance_d: f64,
    /// Coarse fallback: a region below the confidence threshold takes the estimate of the
    /// coarse region (the first capture's `n_segments / 4` superpixels, kept as parents)
    /// holding most of its pixels, measured at half resolution on the same capture, when that
    /// one is confident (flag [`flags::COARSE`]); only the rest are filled from neighbours.
    /// Measured on a 0.8 | 3.1 D step edge from 4 D: without it the far half, 1.9 D out of
    /// focus after the first step, is unconfident at full count and is filled from the near
    /// half's 3.1 D, where it stays (`docs/notes/pdaf-regions.md`). The parents are
    /// kept until [`PdafLoop::reset_regions`] or a probe, so in [`track`] they are the first
    /// frame's: they pool texture by place, not by object, in a moving scene.
    pub coarse_fallback: bool,
    /// Edge probe (off by default): after this many updates (0: never) the next capture is a
    /// contrast probe instead of a PDAF step. Every region bordering one focused at least
    /// `edge_probe_step_d` away is shown at the focus of its most different neighbour; the
    /// probe capture keeps it there when its contrast (gradient energy of 4x4 block means
    /// over the region's interior, less the noise's) grew more than `edge_probe_gain` times
    /// (plus a noise margin), else puts it back, and every other
    /// region takes its usual PDAF step from the probe capture. Why: at a depth edge PDAF
    /// alone cannot tell a region in focus from a badly defocused near object, whose blurred
    /// alpha lets the background through: the background's texture, sharp at that focus,
    /// reads a disparity near 0 too (`docs/notes/pdaf-edge-probe.md`). The probe
    /// capture's own image is not all in focus (the probed regions are shown at a trial
    /// focus). The schedule counts the loop's updates since it was made, so it probes once.
    /// [`track`] never probes. `pdaf_study`'s edge-probe rows measure it (probing after the
    /// 3rd update); the figures with and without it are in `docs/pdaf.md`, "The edge probe",
    /// and `docs/notes/pdaf-edge-probe.md`.
    pub edge_probe_after: usize,
    /// Edge probe: smallest focus difference to a neighbour, dioptres.
    pub edge_probe_step_d: f64,
    /// Edge probe: contrast ratio that moves a region.
    pub edge_probe_gain: f64,
    /// Fill guard under a uniform focus (the first capture, and each after a probe), dioptres
    /// (0: off). An unconfident region is normally filled from its confident neighbours. It
    /// keeps its own step instead (flag [`flags::OWN_STEP`]) when that step is at least this
    /// large and differs from the fill by at least as much. Under one focus, so large a
    /// disagreement means the fill comes from across a depth edge. On the 0.8 | 3.1 D step
    /// from 2 D, a near region 1.1 D out of focus reads +1.0 to +1.2 D at confidence
    /// 0.16-0.29, while its far neighbours, confident, move by -1.1 to -1.3 D. Not applied
    /// under a focus map, where an unconfident reading next to a depth edge is the halo's
    /// (`docs/notes/pdaf-depth-edges.md`), nor to smaller disagreements (then the region's
    /// own, noisy, magnitude would replace the neighbours' on planes). `PDAF_FILL_GUARD=0`
    /// turns it off in `pdaf_study`; the measurements are in `docs/notes/pdaf-fill-guard.md`.
    pub edge_fill_guard_d: f64,
    /// Motion prediction in [`track`] (0: off, the default): each frame's focus is its
    /// estimate plus this fraction of the change since the last frame's estimate, at pixels
    /// whose estimate moved by at least `lag_tolerance_d` (smaller changes are noise or
    /// convergence, and left alone), clamped to the range. A constant-velocity predictor, as in
    /// servo autofocus: a target moving steadily in depth is met where it will be at the next
    /// capture instead of where it was. The step's `depth_d` stays the estimate. Outside
    /// [`track`] or [`PdafLoop::set_tracking`] (repeated captures of one scene) it does
    /// nothing.
    pub motion_prediction_gain: f64,
    /// Focus seams (0: off): a focus step above this between row neighbours of the map a
    /// capture was taken under cuts the disparity cost's support, so a pixel is compared only
    /// with partners under the same focus ([`disparity::FocusSeams`]), dioptres. Why: the shift
    /// model `right(x + d) ~ left(x)` holds only under one focus, and a region far from its
    /// depth, blurred wider than itself, otherwise reads its sharp neighbour across the seam as
    /// a confident disparity it did not measure. `PDAF_SEAM_STEP=0` turns them off in
    /// `pdaf_study`; what they gain and cost is in `docs/notes/pdaf-focus-seams.md`. The
    /// coarse fallback uses the seams of the focus map at its resolution; the whole-image
    /// fallback estimate is taken without seams.
    pub seam_step_d: f64,
    /// Focus seams: a shift whose pixels with a partner between the same seams are fewer than
    /// this share of those with a partner inside the image is not evaluated, in [0, 1].
    pub seam_min_share: f64,
    /// Quadrant slopes ([`FocalSurface::Quadrants`]): their estimate reads the views' means
    /// of this many consecutive rows ([`GreyImage::row_means`]; 1: every row as it is),
    /// `>= 1`. The disparity is horizontal, so averaging rows keeps each row's shift
    /// resolution; on views blurred over a few rows (a lens's) it also keeps every row's
    /// photons, and the plane needs four readings per region (quadrants about 20 rows tall
    /// on the robot), not every row of them. Skipping rows instead would drop photons, which
    /// the noise cases pay for. `PDAF_QUADRANT_ROW_STEP` sets it in `pdaf_study`, and
    /// `pdaf_profile` prints the estimate's minima on 1024x1024 for every row and for means
    /// of 2 and 4 rows; the comparison of row steps is in `docs/notes/pdaf-focal-surface.md`.
    pub quadrant_row_step: usize,
}

/// How the focus varies inside a region ([`PdafParams::surface`]).
///
/// A region gets one focus correction per capture (its disparity is one number), so a
/// slanted surface under a constant focus per region keeps an error of the region's depth
/// spread (measured: 0.08-0.12 D RMS on a 1-3 D tilted plane with 40-px regions). `Planar`
/// tilts the focus inside each region along the plane through its own and its neighbours'
/// focus (weighted least squares over the region centroids, neighbours off the plane by more
/// than `surface_tolerance_d` dropped one at a time, slope 0 with fewer than two neighbours
/// left or a degenerate geometry), clamped to the span of the values used: the region's mean
/// focus is unchanged, so its next disparity still measures its mean defocus.
///
/// `Quadrants` measures each region's slope from its own data instead: the region is cut into
/// four quadrants at its centroid, each quadrant's disparity is estimated alone, near its
/// region's ([`disparity::DisparityEstimator::estimate_near`], about half the cost of a full
/// coarse-to-fine estimate; on the means of 4 rows, [`PdafParams::quadrant_row_step`], 2.7 ms
/// on `pdaf_profile`'s 1024x1024 pair against 5.6 ms on every row, `docs/benchmarks.md`; the
/// cut made once per kept segmentation), and the plane
/// is the least-squares fit through the quadrants' new focus (`F_q + d_q / g`, at their
/// centroids; at least three confident quadrants, else the neighbours' plane), through the
/// region's own new focus at its centroid, clamped to twice the quadrants' span (their
/// centroids lie about half-way to the region's border). A neighbour's plane cannot tell a
/// slope from a depth edge a region away; the quadrants see the region's own focus error: a
/// region tilted towards a neighbour across an edge reads the tilt back as a disparity
/// difference between its halves. While tracking (and on the coarse
/// first segmentation) the extra estimate is skipped and the neighbours' plane is used, so
/// the real-time step costs the same. `--surface planar` and `--surface constant` give the
/// alternatives; their comparison (`examples/pdaf_study.rs`, the step-edge sweep) is in
/// `docs/notes/pdaf-focal-surface.md`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FocalSurface {
    /// One focus per region.
    Constant,
    /// A plane per region, its slope from the neighbours' focus.
    Planar,
    /// A plane per region, its slope measured on its quadrants (the default).
    #[default]
    Quadrants,
}

impl Default for PdafParams {
    fn default() -> Self {
        Self {
            max_captures: 4,
            tolerance_d: 0.01,
            start_focus_d: None,
            estimator: "pyramid".into(),
            disparity: DisparityParams {
                max_disparity_px: 0,
                ..DisparityParams::default()
            },
            regions: RegionParams::default(),
            confidence_threshold: 0.3,
            max_step_d: 2.0,
            saturation_level: 0.99,
            saturated_fraction: 0.2,
            lag_tolerance_d: 0.1,
            resegment: false,
            coarse_first: true,
            surface: FocalSurface::Quadrants,
            surface_tolerance_d: 0.1,
            coarse_fallback: true,
            edge_probe_after: 0,
            edge_probe_step_d: 0.5,
            edge_probe_gain: 2.0,
            edge_fill_guard_d: 1.0,
            motion_prediction_gain: 0.0,
            seam_step_d: 0.15,
            seam_min_share: 0.25,
            quadrant_row_step: 4,
        }
    }
}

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

/// The loop state: the focus map and what the next step needs.
pub struct PdafLoop {
    /// Settings.
    pub params: PdafParams,
    /// The model's disparity gain.
    pub gain: DisparityGain,
    /// Current focus map (dioptres per camera pixel).
    pub focus_d: GreyImage,
    range: (f64, f64),
    estimator: Arc<dyn DisparityEstimator>,
    prev_update: Vec<f32>,
    pattern: Option<(Generator, CameraSteps, Vec<u8>)>,
    /// Kept regions, the superpixel count they came from, and their geometry.
    regions: Option<(Arc<Segmentation>, usize, Arc<RegionGeometry>)>,
    segmentations: usize,
    /// Coarse parent regions at half resolution, and the child-to-parent map of the last
    /// regions they served (keyed by those regions).
    parents: Option<Parents>,
    last_regions: Option<Arc<Segmentation>>,
    tried: Vec<f64>,
    start_d: f64,
    /// Updates so far (the edge probe's schedule).
    updates: usize,
    /// The edge probe the next capture answers.
    edge_probe: Option<EdgeProbe>,
    /// Set by [`track`]: every update is a new frame (motion prediction applies).
    tracking: bool,
    /// The last frame's estimate and its change from the one before (motion prediction).
    last_estimate: Option<Vec<f32>>,
    last_velocity: Option<Vec<f32>>,
    /// Scratch for the quadrant estimate ([`PdafParams::quadrant_row_step`]): the views' row
    /// means and the focus map's rows they are labelled by, reused from frame to frame.
    quadrant_views: [GreyImage; 3],
    /// The quadrant cut of the kept regions (keyed by them; [`QuadrantCut`]).
    quadrant_cut: Option<(Arc<Segmentation>, Arc<QuadrantCut>)>,
}

/// A pending edge probe ([`PdafParams::edge_probe_after`]).
struct EdgeProbe {
    /// The regions it was set up on.
    seg: Arc<Segmentation>,
    /// The focus map the update computed, before the probed regions were moved.
    base: Vec<f32>,
    /// Contrast per region in the capture before.
    base_contrast: Vec<f64>,
    /// The focus each probed region was shown at.
    alt: Vec<Option<f64>>,
    /// The noise margin a probed region's contrast must also clear ([`contrast_noise`]).
    floor: f64,
}

impl std::fmt::Debug for PdafLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PdafLoop")
            .field("params", &self.params)
            .field("gain", &self.gain)
            .field("size", &self.focus_d.size())
            .field("range", &self.range)
            .finish()
    }
}

impl PdafLoop {
    /// A loop for a camera of `size` over `range_d`.
    ///
    /// Errors: an unknown estimator, an empty range, a start focus outside it, or non-positive
    /// settings.
    pub fn new(
        size: (usize, usize),
        range_d: (f64, f64),
        gain: DisparityGain,
        mut params: PdafParams,
    ) -> Result<Self> {
        let estimator: Arc<dyn DisparityEstimator> = disparity::by_name(&params.estimator)?.into();
        let (lo, hi) = range_d;
        if !(lo.is_finite() && hi.is_finite() && hi > lo) {
            return Err(out_of_range(
                "working_range_d",
                "finite lo < hi",
                format!("{lo}..{hi}"),
            ));
        }
        let start = params.start_focus_d.unwrap_or(0.5 * (lo + hi));
        if !(lo..=hi).contains(&start) {
            return Err(out_of_range(
                "start_focus_d",
                format!("within the working range {lo}..{hi} D"),
                start,
            ));
        }
        if params.max_captures == 0 {
            return Err(out_of_range("max_captures", ">= 1", 0));
        }
        if !(0.0..=2.0).contains(&params.motion_prediction_gain) {
            return Err(out_of_range(
                "motion_prediction_gain",
                "in [0, 2]",
                params.motion_prediction_gain,
            ));
        }
        if !(params.seam_step_d >= 0.0 && params.seam_step_d.is_finite()) {
            return Err(out_of_range(
                "seam_step_d",
                "a finite step >= 0 dioptres (0: no focus seams)",
                params.seam_step_d,
            ));
        }
        if !(0.0..=1.0).contains(&params.seam_min_share) {
            return Err(out_of_range(
                "seam_min_share",
                "in [0, 1]",
                params.seam_min_share,
            ));
        }
        if params.quadrant_row_step == 0 {
            return Err(out_of_range("quadrant_row_step", ">= 1 (1: every row)", 0));
        }
        if !(params.edge_fill_guard_d >= 0.0 && params.edge_fill_guard_d.is_finite()) {
            return Err(out_of_range(
                "edge_fill_guard_d",
                "a finite step >= 0 dioptres (0: off)",
                params.edge_fill_guard_d,
            ));
        }
        if !(params.edge_probe_gain >= 1.0 && params.edge_probe_gain.is_finite()) {
            return Err(out_of_range(
                "edge_probe_gain",
                "a finite ratio >= 1",
                params.edge_probe_gain,
            ));
        }
        if !(params.edge_probe_step_d > 0.0 && params.edge_probe_step_d.is_finite()) {
            return Err(out_of_range(
                "edge_probe_step_d",
                "a finite value > 0 dioptres",
                params.edge_probe_step_d,
            ));
        }
        if !(params.max_step_d > 0.0) {
            return Err(out_of_range("max_step_d", "> 0", params.max_step_d));
        }
        if params.disparity.max_disparity_px == 0 {
            // Cover the largest defocus of the range at the largest gain, plus a margin.
            let g = (0..=8)
                .map(|i| gain.px_per_d_at_focus(lo + (hi - lo) * i as f64 / 8.0))
                .fold(0.0f64, f64::max);
            let need = (g * (hi - lo)).ceil() as usize + 4;
            params.disparity.max_disparity_px = need.clamp(4, (size.0 / 4).max(4));
        }
        Ok(Self {
            params,
            gain,
            focus_d: GreyImage::filled(size.0, size.1, start as f32),
            range: range_d,
            estimator,
            prev_update: vec![0.0; size.0 * size.1],
            pattern: None,
            regions: None,
            segmentations: 0,
            parents: None,
            last_regions: None,
            tried: Vec::new(),
            start_d: start,
            updates: 0,
            edge_probe: None,
            tracking: false,
            last_estimate: None,
            last_velocity: None,
            quadrant_views: std::array::from_fn(|_| GreyImage::filled(0, 0, 0.0)),
            quadrant_cut: None,
        })
    }

    /// Also write an SLM pattern every step (its camera size must be the loop's).
    pub fn with_pattern(mut self, generator: Generator) -> Self {
        let n = generator.geom.width * generator.geom.height;
        self.pattern = Some((
            generator,
            CameraSteps {
                width: 0,
                height: 0,
                steps: Vec::new(),
            },
            vec![0u8; n],
        ));
        self
    }

    /// The last SLM pattern written (8-bit, SLM row-major), if a generator is attached.
    pub fn pattern(&self) -> Option<&[u8]> {
        self.pattern.as_ref().map(|p| p.2.as_slice())
    }

    /// The regions kept for the next captures, if any.
    pub fn regions(&self) -> Option<&Segmentation> {
        self.regions.as_ref().map(|r| &*r.0)
    }

    /// The regions the last step estimated (kept or not).
    pub fn last_regions(&self) -> Option<&Segmentation> {
        self.last_regions.as_deref()
    }

    /// Drop the kept regions only: the next update segments its capture anew at the full
    /// superpixel count and keeps the coarse parents, as [`track`] does after a frame whose
    /// update exceeded the lag tolerance (the scene moved).
    pub fn resegment_next(&mut self) {
        self.regions = None;
    }

    /// Treat the following updates as frames of a moving scene (`true`, what [`track`] sets for
    /// its frames) or as repeated captures of one scene (`false`, the default). Frames get the
    /// motion prediction ([`PdafParams::motion_prediction_gain`]) and no edge probe (a moving
    /// scene confounds its contrast comparison). Either way the motion history is cleared. For
    /// a caller that drives its own camera frame by frame instead of through [`track`].
    pub fn set_tracking(&mut self, on: bool) {
        self.tracking = on;
        (self.last_estimate, self.last_velocity) = (None, None);
        if on {
            self.edge_probe = None;
        }
    }

    /// Forget the kept regions: the next step segments its capture anew (a scene change).
    pub fn reset_regions(&mut self) {
        self.regions = None;
        self.segmentations = 0;
        self.parents = None;
    }

    /// Capture with the current focus map, then [`PdafLoop::update`].
    pub fn step<C: Camera + ?Sized>(&mut self, cam: &mut C) -> Result<Step> {
        if cam.size() != self.focus_d.size() {
            return Err(AfError::SizeMismatch {
                what: "camera vs PDAF focus map".into(),
                expected: format!("{:?}", self.focus_d.size()),
                got: format!("{:?}", cam.size()),
            });
        }
        let cap = cam.capture(&self.focus_d)?;
        let mut s = self.update_owned(cap)?;
        s.captures = cam.captures();
        Ok(s)
    }

    /// Estimate from one dual-pixel capture taken with the current focus map, update the focus
    /// map and write the pattern (the per-frame work without the capture itself). The step's
    /// `image` is a copy of the capture's; [`PdafLoop::update_owned`] moves it instead.
    pub fn update(&mut self, cap: &Capture) -> Result<Step> {
        let mut s = self.update_inner(cap)?;
        s.image = cap.image.clone();
        Ok(s)
    }

    /// [`PdafLoop::update`] on a capture it keeps: its image becomes the step's `image`, without
    /// the copy (5 MB at 1224x1024; what [`PdafLoop::step`] and [`track`] run).
    pub fn update_owned(&mut self, cap: Capture) -> Result<Step> {
        let mut s = self.update_inner(&cap)?;
        s.image = cap.image;
        Ok(s)
    }

    /// The update; the step's `image` is left empty for the caller to fill.
    fn update_inner(&mut self, cap: &Capture) -> Result<Step> {
        let (left, right) = match (&cap.left, &cap.right) {
            (Some(l), Some(r)) => (l, r),
            _ => {
                return Err(out_of_range(
                    "capture views",
                    "a dual-pixel capture (left and right views)",
                    "a capture without dual-pixel views",
                ))
            }
        };
        left.check_same_size(&cap.image, "left view vs capture image")?;
        left.check_same_size(&self.focus_d, "dual-pixel views vs focus map")?;
        if let Some(real) = &cap.realised_focus_d {
            // The disparity measures defocus from the focus the camera realised (a replay
            // returns the nearest recorded one), not the one requested.
            real.check_same_size(&self.focus_d, "realised focus vs focus map")?;
            self.focus_d.data.copy_from_slice(&real.data);
        }
        let p = self.params.clone();
        let (w, h) = left.size();
        let t0 = Instant::now();
        let sigma = noise_of(left).max(p.disparity.sigma_floor);
        let dp = DisparityParams {
            noise_sigma: Some(sigma),
            ..p.disparity
        };
        let kept = if p.resegment {
            None
        } else {
            self.regions.clone()
        };
        // Quadrant estimates for the measured slope (`FocalSurface::Quadrants`), on kept regions.
        let mut quadrants: Option<(Quadrants, Vec<RegionDisparity>)> = None;
        let (seg, geo, est, n_super, t1, t2) = if let Some((seg, n_super, geo)) = kept {
            let t1 = Instant::now();
            let est =
                self.estimator
                    .estimate_with(left, right, &seg, self.seams().as_ref(), &dp)?;
            if p.surface == FocalSurface::Quadrants && !self.tracking {
                let step = p.quadrant_row_step;
                // The cut is the kept regions' (the cache holds their `Arc`, so its address
                // cannot be reused by other regions).
                let cut = match &self.quadrant_cut {
                    Some((s, c)) if Arc::ptr_eq(s, &seg) && c.row_step == step => c.clone(),
                    _ => {
                        let c = Arc::new(QuadrantCut::of(&seg, &geo.cx, &geo.cy, step));
                        self.quadrant_cut = Some((seg.clone(), c.clone()));
                        c
                    }
                };
                let q = Quadrants {
                    focus: cut.focus_means(&self.focus_d),
                    cut,
                };
                // Each quadrant's disparity lies near its region's: searched there alone, on
                // the means of `step` rows (their noise over `sqrt(step)`).
                let near: Vec<f64> = (0..q.cut.seg.n_labels)
                    .map(|k| est[k / 4].disparity_px)
                    .collect();
                let e = if step == 1 {
                    self.estimator.estimate_near(
                        left,
                        right,
                        &q.cut.seg,
                        self.seams().as_ref(),
                        &near,
                        &dp,
                    )?
                } else {
                    let [lq, rq, fq] = &mut self.quadrant_views;
                    left.row_means_into(step, lq);
                    right.row_means_into(step, rq);
                    self.focus_d.every_nth_row_into(step, fq);
                    let seams = (p.seam_step_d > 0.0).then_some(disparity::FocusSeams {
                        focus_d: fq,
                        step_d: p.seam_step_d as f32,
                        min_share: p.seam_min_share,
                    });
                    let dq = DisparityParams {
                        noise_sigma: Some(sigma / (step as f64).sqrt()),
                        ..dp
                    };
                    self.estimator
                        .estimate_near(lq, rq, &q.cut.seg, seams.as_ref(), &near, &dq)?
                };
                quadrants = Some((q, e));
            }
            (seg, geo, est, n_super, t1, Instant::now())
        } else {
            let first = self.segmentations == 0;
            self.segmentations += 1;
            let rp = if first && p.coarse_first {
                RegionParams {
                    n_segments: (p.regions.n_segments / 4).max(4),
                    ..p.regions
                }
            } else {
                p.regions
            };
            let sp0 = regions::superpixels_multiscale(&cap.image, &rp);
            let t1 = Instant::now();
            let est0 =
                self.estimator
                    .estimate_with(left, right, &sp0.full, self.seams().as_ref(), &dp)?;
            let t2 = Instant::now();
            let n_super = sp0.full.n_labels;
            let (sp, est) = if rp.merge {
                // Neighbours merge when their depths agree. Under a uniform focus that is
                // their disparities agreeing; under a focus map (a capture after the first)
                // each disparity is first referred to the mean focus, `d + g (F_r - F)`, so
                // two regions both near their own focus but at different depths (residual
                // disparity ~0 on either side of a depth edge) stay apart. The brightness the
                // merge compares and the focus are averaged in one pass.
                let (bright, focus) =
                    regions::means_per_region(&sp0.full, &cap.image, &self.focus_d);
                let referred = self.refer_to_mean_focus(&focus, &est0);
                let (m, map) = regions::merge_superpixels(&sp0, &bright, &referred, &rp);
                if m.full.n_labels < n_super {
                    let e =
                        regions::merged_estimates(&map, &est0, m.full.n_labels, dp.sigma_ref_px);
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
                self.regions = Some((seg.clone(), n_super, geo.clone()));
            } else if p.coarse_fallback {
                self.parents = Some(Parents::of(seg.clone(), Some(geo.small.clone())));
            }
            (seg, geo, est, n_super, t1, t2)
        };
        // Unconfident regions: their coarse parents' estimates on the same capture.
        let unconfident_px: usize = est
            .iter()
            .filter(|e| e.confidence < p.confidence_threshold)
            .map(|e| e.n_px)
            .sum();
        let fallback =
            if p.coarse_fallback && unconfident_px as f64 >= COARSE_MIN_SHARE * (w * h) as f64 {
                self.coarse_estimates(&seg, left, right, &geo.small, &cap.image, &dp)?
            } else {
                None
            };
        let t3 = Instant::now();
        // Few confident regions (far from focus, the texture blurred away at region scale):
        // the whole image as one region still carries the sign and a step for the rest.
        let confident_px: usize = est
            .iter()
            .filter(|e| e.confidence >= p.confidence_threshold)
            .map(|e| e.n_px)
            .sum();
        // Only evaluated when some region is out of every confident region's reach.
        let estimator = self.estimator.clone();
        let mut global = || -> Result<Option<RegionDisparity>> {
            if 2 * confident_px >= w * h {
                return Ok(None);
            }
            let one = Segmentation {
                width: w,
                height: h,
                labels: vec![0; w * h],
                n_labels: 1,
            };
            Ok(estimator
                .estimate(left, right, &one, &dp)?
                .into_iter()
                .next()
                .filter(|g| g.confidence >= p.confidence_threshold))
        };
        let pending = self.edge_probe.take();
        // Only on regions the next capture keeps (not the coarse first segmentation), or the
        // probe could not be answered and its trial focus would stay.
        let schedule = p.edge_probe_after > 0
            && !self.tracking
            && self.updates + 1 == p.edge_probe_after
            && pending.is_none()
            && !p.resegment
            && self
                .regions
                .as_ref()
                .is_some_and(|(kept, _, _)| Arc::ptr_eq(kept, &seg));
        let mut out = self.apply(
            &seg,
            &geo,
            &est,
            fallback.as_ref(),
            &mut global,
            &cap.image,
            quadrants.as_ref(),
        )?;
        let mut probed = false;
        if out.3 == 0.0 {
            // Nothing measurable: probe the next untried uniform focus (the centre of the
            // range, then the quarter points); when none is left, return to the start focus
            // and report no texture.
            let (lo, hi) = self.range;
            let wr = hi - lo;
            let probe = [0.5, 0.25, 0.75]
                .iter()
                .map(|t| lo + t * wr)
                .find(|f| self.tried.iter().all(|t| (t - f).abs() > wr / 8.0 - 1e-9));
            let target = probe.unwrap_or(self.start_d);
            let old = self.focus_d.mean();
            self.focus_d
                .data
                .iter_mut()
                .for_each(|v| *v = target as f32);
            self.prev_update.iter_mut().for_each(|v| *v = 0.0);
            self.regions = None;
            self.segmentations = 0;
            self.parents = None;
            if probe.is_some() {
                probed = true;
                out.2 = (target - old).abs();
                out.1.iter_mut().for_each(|f| *f |= flags::BEYOND_LINEAR);
            }
        }
        self.updates += 1;
        let mut edge_probed = false;
        if !probed {
            if let Some(pr) = pending.filter(|pr| Arc::ptr_eq(&pr.seg, &seg)) {
                // This capture was the probe: keep the regions that grew sharper.
                let c = region_contrast(&seg, &cap.image, sigma);
                // Per probed region: Some(true) stays at the probe's focus, Some(false) goes back.
                let stay: Vec<Option<bool>> = (0..seg.n_labels)
                    .map(|r| {
                        pr.alt[r].map(|_| c[r] > p.edge_probe_gain * pr.base_contrast[r] + pr.floor)
                    })
                    .collect();
                for (f, s) in out.1.iter_mut().zip(&stay) {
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
            } else if schedule {
                let after = regions::mean_per_region(&seg, &self.focus_d);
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
                    self.edge_probe = Some(EdgeProbe {
                        seg: seg.clone(),
                        base,
                        base_contrast: region_contrast(&seg, &cap.image, sigma),
                        alt,
                        floor: contrast_noise(sigma),
                    });
                    edge_probed = true;
                }
            }
        }
        // Motion prediction (tracking only): the estimate is kept for the step and the next
        // frame; the focus the pattern shows is moved on by the predicted change.
        let estimate = if self.tracking && p.motion_prediction_gain > 0.0 && !probed {
            let now = self.focus_d.data.clone();
            let n = now.len();
            // Per pixel: this frame's change `v` and the last frame's `u`. A change is motion in
            // depth when it repeats (both at least the tolerance, the same sign, within half of
            // `v` of each other); an edge moving sideways over a pixel changes it once. One
            // pass updates the focus and, in place, the last estimate and change, in f32 and
            // branch-free (it vectorises): it reads and writes three maps (15 MB at 1224x1024;
            // its cost per frame: `docs/notes/pdaf-tracking.md`). The maps are f32 anyway; f32
            // arithmetic moves a predicted focus only by a rounding of its last bits.
            match self.last_estimate.as_mut().filter(|v| v.len() == n) {
                Some(prev) => {
                    let (g, tol) = (p.motion_prediction_gain, p.lag_tolerance_d);
                    let (lo, hi) = self.range;
                    // Without a last change (the first frame after one) nothing repeats yet.
                    let had_velocity = self.last_velocity.as_ref().is_some_and(|v| v.len() == n);
                    if !had_velocity {
                        self.last_velocity = Some(vec![0.0; n]);
                    }
                    let vel = self.last_velocity.as_mut().expect("set above");
                    let block = w * ROW_BLOCK;
                    self.focus_d
                        .data
                        .par_chunks_mut(block)
                        .zip(prev.par_chunks_mut(block))
                        .zip(vel.par_chunks_mut(block))
                        .for_each(|((fs, ps), vs)| {
                            let u_on = if had_velocity { 1.0f32 } else { 0.0 };
                            let (g, tol) = (g as f32, tol as f32);
                            let (lo, hi) = (lo as f32, hi as f32);
                            // Branch-free (vectorises): the repeat test as a select.
                            for ((f, e0), vu) in fs.iter_mut().zip(ps).zip(vs) {
                                let e = *f;
                                let v = e - *e0;
                                let u = *vu * u_on;
                                let repeats = (v.abs() >= tol)
                                    & (u.abs() >= tol)
                                    & (v * u > 0.0)
                                    & ((v - u).abs() <= 0.5 * v.abs());
                                let moved = (e + g * v).max(lo).min(hi);
                                *f = if repeats { moved } else { e };
                                (*e0, *vu) = (e, v);
                            }
                        });
                }
                None => {
                    self.last_estimate = Some(now.clone());
                    self.last_velocity = None;
                }
            }
            Some(GreyImage {
                width: w,
                height: h,
                data: now,
            })
        } else {
            None
        };
        let t4 = Instant::now();
        if let Some((gen, scratch, buf)) = &mut self.pattern {
            // The focus map is lent to the generator (moved, not copied) and given back.
            let fm = FocusMap {
                width: w,
                height: h,
                dioptres: std::mem::take(&mut self.focus_d.data),
            };
            let r = gen.generate_with(&fm, false, scratch, buf);
            self.focus_d.data = fm.dioptres;
            r.map_err(|e| {
                out_of_range("SLM pattern", "a pattern for the focus map", e.to_string())
            })?;
        }
        let t5 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        let n_regions = seg.n_labels;
        self.last_regions = Some(seg.clone());
        Ok(Step {
            captures: 0,
            depth_d: estimate.unwrap_or_else(|| self.focus_d.clone()),
            regions: seg,
            region_confidence: out.0,
            region_flags: out.1,
            image: GreyImage {
                width: 0,
                height: 0,
                data: Vec::new(),
            },
            rms_update_d: out.2,
            confident_fraction: out.3,
            n_regions,
            n_superpixels: n_super,
            noise_sigma: sigma,
            probed: probed || edge_probed,
            times: StageTimes {
                regions_ms: ms(t0, t1),
                estimate_ms: ms(t1, t2),
                merge_ms: ms(t2, t3),
                update_ms: ms(t3, t4),
                pattern_ms: ms(t4, t5),
            },
        })
    }

    /// The focus seams of the map the current capture was taken under (`None` when off).
    fn seams(&self) -> Option<disparity::FocusSeams<'_>> {
        (self.params.seam_step_d > 0.0).then_some(disparity::FocusSeams {
            focus_d: &self.focus_d,
            step_d: self.params.seam_step_d as f32,
            min_share: self.params.seam_min_share,
        })
    }

    /// Disparities referred to the focus map's mean, `d_r + g(F_r) (F_r - F)` with `F_r = f[r]`
    /// the region's mean focus ([`regions::means_per_region`]) and `F` the map's
    /// ([`PdafLoop::update`], merging). Under a uniform map every `F_r = F` and the disparities
    /// are unchanged (they compare depths themselves then).
    fn refer_to_mean_focus(&self, f: &[f64], est: &[RegionDisparity]) -> Vec<RegionDisparity> {
        let total: usize = est.iter().map(|e| e.n_px).sum();
        let mean = f
            .iter()
            .zip(est)
            .map(|(f, e)| f * e.n_px as f64)
            .sum::<f64>()
            / total.max(1) as f64;
        est.iter()
            .zip(f)
            .map(|(e, &f_r)| RegionDisparity {
                disparity_px: e.disparity_px + self.gain.px_per_d_at_focus(f_r) * (f_r - mean),
                ..*e
            })
            .collect()
    }

    /// The parents' estimates for `seg`'s regions at reduced resolution (`None` without parents,
    /// or when `seg` is the parents' own segmentation). Parents are segmented from `image`
    /// (`n_segments / 4`) when the loop has none.
    fn coarse_estimates(
        &mut self,
        seg: &Arc<Segmentation>,
        left: &GreyImage,
        right: &GreyImage,
        small: &SmallLabels,
        image: &GreyImage,
        dp: &DisparityParams,
    ) -> Result<Option<Fallback>> {
        if self.parents.is_none() {
            let rp = RegionParams {
                n_segments: (self.params.regions.n_segments / 4).max(4),
                ..self.params.regions
            };
            let (full, small) = SmallLabels::split(regions::superpixels_multiscale(image, &rp));
            self.parents = Some(Parents::of(Arc::new(full), Some(Arc::new(small))));
        }
        let par = self.parents.as_ref().expect("parents set above");
        if Arc::ptr_eq(&par.full, seg) {
            return Ok(None);
        }
        let f = par.factor;
        // The focus map at the reduced resolution, for its seams.
        let full_seams = self.seams();
        let focus_small = full_seams.map(|_| regions::downsample_mean(&self.focus_d, f));
        let seams = full_seams
            .zip(focus_small.as_ref())
            .map(|(s, fs)| disparity::FocusSeams { focus_d: fs, ..s });
        let par = self.parents.as_mut().expect("parents set above");
        let parent_of = par.map_for(seg, Some(small));
        let (lh, rh) = (
            regions::downsample_mean(left, f),
            regions::downsample_mean(right, f),
        );
        if lh.size() != (par.small.width, par.small.height) || lh.width < 8 || lh.height < 8 {
            return Ok(None);
        }
        // Reduced pixels: the range, the noise (a mean of f^2) and the confidence's reference
        // precision all scale by 1/f, so the confidence reads full-resolution pixels.
        let k = 1.0 / f as f64;
        let dph = DisparityParams {
            max_disparity_px: (dp.max_disparity_px / f).max(1),
            noise_sigma: dp.noise_sigma.map(|s| k * s),
            sigma_floor: k * dp.sigma_floor,
            sigma_ref_px: k * dp.sigma_ref_px,
            ..*dp
        };
        let est = self
            .estimator
            .estimate_with(&lh, &rh, &par.small, seams.as_ref(), &dph)?
            .into_iter()
            .map(|e| RegionDisparity {
                disparity_px: f as f64 * e.disparity_px,
                sigma_px: f as f64 * e.sigma_px,
                ..e
            })
            .collect();
        Ok(Some(Fallback { parent_of, est }))
    }

    /// Region estimates -> new focus map. Returns (confidence per region, flags per region, rms
    /// update, confident share). The per-pixel passes run over row blocks in parallel.
    fn apply(
        &mut self,
        seg: &Segmentation,
        geo: &RegionGeometry,
        est: &[RegionDisparity],
        fallback: Option<&Fallback>,
        global: &mut dyn FnMut() -> Result<Option<RegionDisparity>>,
        image: &GreyImage,
        quadrants: Option<&(Quadrants, Vec<RegionDisparity>)>,
    ) -> Result<(Vec<f32>, Vec<u8>, f64, f64)> {
        let p = &self.params;
        let n = seg.n_labels;
        let w = seg.width;
        let (lo, hi) = self.range;
        let sat_level = p.saturation_level;
        // Per region: sum of the focus, of the previous update, saturated pixels.
        let block = w * ROW_BLOCK;
        // ... and the focus map's range (a uniform map is a focus tried, for the probes).
        let (sum_f, sum_prev, sat, (fmin, fmax)) = seg
            .labels
            .par_chunks(block)
            .zip(self.focus_d.data.par_chunks(block))
            .zip(self.prev_update.par_chunks(block))
            .zip(image.data.par_chunks(block))
            .map(|(((labs, fd), pu), im)| {
                let mut sf = vec![0.0f64; n];
                let mut sp = vec![0.0f64; n];
                let mut st = vec![0usize; n];
                let (mut mn, mut mx) = (f32::MAX, f32::MIN);
                // Label runs per row: each run's sums in registers, then added to its label's.
                for_runs(labs, |l, i0, i1| {
                    let (f, u, v) = (&fd[i0..i1], &pu[i0..i1], &im[i0..i1]);
                    sf[l] += crate::image::sum_lanes(f);
                    sp[l] += crate::image::sum_lanes(u);
                    st[l] += v.iter().filter(|&&v| v as f64 >= sat_level).count();
                    let (a, b) = crate::image::min_max_lanes(f);
                    mn = mn.min(a);
                    mx = mx.max(b);
                });
                (sf, sp, st, (mn, mx))
            })
            .reduce(
                || (vec![0.0; n], vec![0.0; n], vec![0; n], (f32::MAX, f32::MIN)),
                |mut x, y| {
                    x.0.iter_mut().zip(&y.0).for_each(|(a, b)| *a += b);
                    x.1.iter_mut().zip(&y.1).for_each(|(a, b)| *a += b);
                    x.2.iter_mut().zip(&y.2).for_each(|(a, b)| *a += b);
                    x.3 = (x.3 .0.min(y.3 .0), x.3 .1.max(y.3 .1));
                    x
                },
            );
        let uniform = fmax - fmin < 1e-6;
        if uniform {
            self.tried.push(fmin as f64);
        }
        let cnt = &geo.n_px;
        let mut fl = vec![0u8; n];
        let mut conf = vec![0.0f64; n];
        let mut newf = vec![0.0f64; n];
        let cur: Vec<f64> = (0..n).map(|r| sum_f[r] / cnt[r].max(1) as f64).collect();
        // A parent's focus: the pixel-weighted mean over the regions mapped to it.
        let parent_focus: Vec<f64> = fallback.map_or_else(Vec::new, |fb| {
            let mut sf = vec![0.0f64; fb.est.len()];
            let mut sc = vec![0usize; fb.est.len()];
            for r in 0..n {
                let q = fb.parent_of[r] as usize;
                sf[q] += sum_f[r];
                sc[q] += cnt[r];
            }
            sf.iter()
                .zip(&sc)
                .map(|(f, &c)| f / c.max(1) as f64)
                .collect()
        });
        for r in 0..n {
            let c = cnt[r].max(1) as f64;
            let mut f_r = cur[r];
            let mut e = &est[r];
            let mut cf = e.confidence;
            let sat_share = sat[r] as f64 / c;
            if sat_share > p.saturated_fraction {
                fl[r] |= flags::SATURATED;
                cf *= (1.0 - sat_share).powi(2);
            }
            if let (true, Some(fb)) = (cf < p.confidence_threshold, fallback) {
                let q = fb.parent_of[r] as usize;
                let gq = self.gain.px_per_d_at_focus(parent_focus[q]);
                let big = gq > 0.0 && (fb.est[q].disparity_px / gq).abs() >= COARSE_MIN_STEP_D;
                if fb.est[q].confidence >= p.confidence_threshold && big {
                    // The parent's disparity measures its defocus from its own mean focus.
                    e = &fb.est[q];
                    f_r = parent_focus[q];
                    fl[r] |= flags::COARSE;
                }
            }
            let g = self.gain.px_per_d_at_focus(f_r);
            let mut delta = if g > 0.0 { e.disparity_px / g } else { 0.0 };
            if e.at_limit || delta.abs() > p.max_step_d {
                fl[r] |= flags::BEYOND_LINEAR;
                delta = delta.clamp(-p.max_step_d, p.max_step_d);
            }
            let prev = sum_prev[r] / c;
            if prev * delta < 0.0
                && delta.abs() > 0.5 * prev.abs()
                && delta.abs() > p.tolerance_d.max(OSCILLATION_FLOOR_D)
            {
                fl[r] |= flags::OSCILLATING;
                delta *= 0.5;
            }
            if cf < p.confidence_threshold && fl[r] & flags::COARSE == 0 {
                fl[r] |= flags::LOW_TEXTURE;
            }
            conf[r] = cf;
            newf[r] = (f_r + delta).clamp(lo, hi);
        }
        let mut filled = crate::cdaf::fill_low_confidence_adjacent(
            &geo.adj,
            &newf,
            &conf,
            p.confidence_threshold,
        );
        // Regions no confident region reaches move by the whole image's disparity when it is
        // confident, else take the median of the confident regions: a region left far from its
        // neighbours' focus would see the focus-map step at its border, the same in both views,
        // as a zero-disparity feature and stay stuck.
        let mut confident: Vec<f64> = (0..n)
            .filter(|&r| conf[r] >= p.confidence_threshold)
            .map(|r| newf[r])
            .collect();
        confident.sort_by(|a, b| a.total_cmp(b));
        // Coarse-fallback regions keep their parent's step; they neither fill nor tilt others
        // (their estimate spans more than themselves).
        let mut moved_globally: Vec<bool> = (0..n).map(|r| fl[r] & flags::COARSE != 0).collect();
        // Under a uniform focus, an unconfident region whose own step and fill are far apart
        // (opposite signs, or one far beyond the other) is filled from across a depth edge: it
        // keeps its own step, as a coarse-fallback region keeps its parent's
        // ([`PdafParams::edge_fill_guard_d`]).
        if uniform && p.edge_fill_guard_d > 0.0 {
            for r in 0..n {
                let own = newf[r] - cur[r];
                if conf[r] < p.confidence_threshold
                    && fl[r] & flags::COARSE == 0
                    && own.abs() >= p.edge_fill_guard_d
                    && (newf[r] - filled[r]).abs() >= p.edge_fill_guard_d
                {
                    moved_globally[r] = true;
                    fl[r] |= flags::OWN_STEP;
                }
            }
        }
        for r in 0..n {
            if moved_globally[r] {
                filled[r] = newf[r];
            }
        }
        let orphan: Vec<bool> = (0..n)
            .map(|r| {
                !(conf[r] >= p.confidence_threshold || filled[r] != newf[r] || moved_globally[r])
            })
            .collect();
        let global = if orphan.contains(&true) {
            global()?
        } else {
            None
        };
        for r in 0..n {
            if !orphan[r] {
                continue;
            }
            if let Some(g) = &global {
                let gain = self.gain.px_per_d_at_focus(cur[r]);
                if gain > 0.0 {
                    let delta = (g.disparity_px / gain).clamp(-p.max_step_d, p.max_step_d);
                    filled[r] = (cur[r] + delta).clamp(lo, hi);
                    moved_globally[r] = true;
                    fl[r] |= flags::BEYOND_LINEAR;
                    continue;
                }
            }
            if !confident.is_empty() {
                filled[r] = confident[(confident.len() - 1) / 2];
            }
        }
        let (cx, cy) = (&geo.cx, &geo.cy);
        let mut planes = match p.surface {
            FocalSurface::Constant => vec![Plane::flat(); n],
            FocalSurface::Planar | FocalSurface::Quadrants => plane_fits(
                &geo.adj,
                cx,
                cy,
                &filled,
                &conf,
                p.confidence_threshold,
                p.surface_tolerance_d,
            ),
        };
        if let Some((q, qe)) = quadrants.filter(|(q, _)| q.focus.len() == 4 * n) {
            for r in (0..n).filter(|&r| conf[r] >= p.confidence_threshold) {
                // Each confident quadrant's new focus, relative to the region's centroid and
                // new focus.
                let pts: Vec<(f64, f64, f64)> = (4 * r..4 * r + 4)
                    .filter(|&k| qe[k].confidence >= p.confidence_threshold)
                    .filter_map(|k| {
                        let g = self.gain.px_per_d_at_focus(q.focus[k]);
                        (g > 0.0).then(|| {
                            let d = (qe[k].disparity_px / g).clamp(-p.max_step_d, p.max_step_d);
                            (
                                q.cut.cx[k] - cx[r],
                                q.cut.cy[k] - cy[r],
                                q.focus[k] + d - newf[r],
                            )
                        })
                    })
                    .collect();
                if let Some(pl) = quadrant_plane(&pts) {
                    planes[r] = Plane {
                        lo: newf[r] + pl.lo,
                        hi: newf[r] + pl.hi,
                        ..pl
                    };
                }
            }
        }
        // Per region: the focus is the plane (clamped to its span and the range) where the
        // region moved, else it keeps its focus (a region nobody could fill); the RMS update
        // counts the confident and the globally moved regions. Each region's surface is
        // `a + gx x + gy y` clamped to its span and then to the range, one clamp to
        // `[c(lo), c(hi)]` with `c` the clamp to the range (the same value: clamping to a span and
        // then to the range is clamping to the span's ends clamped to the range).
        let c = |v: f64| v.max(lo).min(hi);
        struct Surface {
            a: f64,
            gx: f64,
            gy: f64,
            lo: f64,
            hi: f64,
        }
        let surf: Vec<Surface> = (0..n)
            .map(|l| {
                // `filled` now also holds the orphans' median fill, so it is read again here.
                let moves =
                    conf[l] >= p.confidence_threshold || filled[l] != newf[l] || moved_globally[l];
                if moves {
                    let pl = &planes[l];
                    Surface {
                        a: filled[l] - pl.gx * cx[l] - pl.gy * cy[l],
                        gx: pl.gx,
                        gy: pl.gy,
                        lo: c(pl.lo.min(filled[l])),
                        hi: c(pl.hi.max(filled[l])),
                    }
                } else {
                    Surface {
                        a: cur[l],
                        gx: 0.0,
                        gy: 0.0,
                        lo,
                        hi,
                    }
                }
            })
            .collect();
        let (mut sq, mut nconf) = (0.0f64, 0usize);
        for l in 0..n {
            if conf[l] >= p.confidence_threshold {
                sq += (newf[l] - cur[l]).powi(2) * geo.n_px[l] as f64;
                nconf += geo.n_px[l];
            } else if moved_globally[l] {
                sq += (filled[l] - cur[l]).powi(2) * geo.n_px[l] as f64;
                nconf += geo.n_px[l];
            }
        }
        let conf32: Vec<f32> = conf.iter().map(|&c| c as f32).collect();
        self.focus_d
            .data
            .par_chunks_mut(block)
            .zip(self.prev_update.par_chunks_mut(block))
            .zip(seg.labels.par_chunks(block))
            .enumerate()
            .for_each(|(b, ((fd, pu), labs))| {
                let y0 = b * ROW_BLOCK;
                for (ry, ((fd, pu), labs)) in fd
                    .chunks_mut(w)
                    .zip(pu.chunks_mut(w))
                    .zip(labs.chunks(w))
                    .enumerate()
                {
                    let y = (y0 + ry) as f64;
                    for_runs(labs, |l, x0, x1| {
                        let q = &surf[l];
                        let run = pu[x0..x1].iter_mut().zip(&mut fd[x0..x1]);
                        if q.gx == 0.0 {
                            // One value along the run (`a + 0 x` is `a`).
                            let f = (q.a + q.gy * y).max(q.lo).min(q.hi);
                            for (pu, fd) in run {
                                *pu = (f - *fd as f64) as f32;
                                *fd = f as f32;
                            }
                        } else {
                            // Columns as i32 (rows are far shorter): an SSE2 conversion.
                            for ((pu, fd), x) in run.zip(x0 as i32..x1 as i32) {
                                let f = (q.a + q.gx * x as f64 + q.gy * y).max(q.lo).min(q.hi);
                                *pu = (f - *fd as f64) as f32;
                                *fd = f as f32;
                            }
                        }
                    });
                }
            });
        let rms = if nconf > 0 {
            (sq / nconf as f64).sqrt()
        } else {
            f64::NAN
        };
        Ok((
            conf32,
            fl,
            rms,
            nconf as f64 / seg.labels.len().max(1) as f64,
        ))
    }
}

/// The quadrants of a segmentation's regions ([`FocalSurface::Quadrants`]) on blocks of
/// `row_step` rows (the rows the estimate averages, [`GreyImage::row_means`]): row `j` of the
/// labels stands for image rows `j s .. min((j + 1) s, height)`, labelled by the first of them
/// and placed at their mean `y`. Region `r`'s pixels split at its centroid into labels
/// `4 r + (x >= cx) + 2 (y >= cy)`, with each quadrant's centroid (image pixels). All of it
/// depends on the segmentation alone, so the loop cuts a kept segmentation once and reuses the
/// cut, with its label runs, for every capture's mean focus ([`QuadrantCut::focus_means`]).
struct QuadrantCut {
    seg: Segmentation,
    cx: Vec<f64>,
    cy: Vec<f64>,
    /// Rows per block, `>= 1`.
    row_step: usize,
    /// The image's height (the last block may be shorter).
    image_height: usize,
    /// Label runs `(label, x0, x1)` of every label row in order; row `j`'s are
    /// `runs[row_start[j]..row_start[j + 1]]`.
    runs: Vec<(u32, u32, u32)>,
    row_start: Vec<usize>,
    /// Pixels per quadrant (label pixels: one per block column).
    count: Vec<f64>,
}

/// A capture's quadrants: the cut and each quadrant's mean focus over its blocks' rows
/// (under the map the capture was taken with).
struct Quadrants {
    cut: Arc<QuadrantCut>,
    focus: Vec<f64>,
}

impl Quadrants {
    /// `cx`, `cy`: the regions' centroids (pixels); `row_step >= 1`.
    #[cfg(test)]
    fn of(seg: &Segmentation, cx: &[f64], cy: &[f64], focus: &GreyImage, row_step: usize) -> Self {
        let cut = Arc::new(QuadrantCut::of(seg, cx, cy, row_step));
        Self {
            focus: cut.focus_means(focus),
            cut,
        }
    }
}

impl QuadrantCut {
    /// `cx`, `cy`: the regions' centroids (pixels); `row_step >= 1`.
    fn of(seg: &Segmentation, cx: &[f64], cy: &[f64], row_step: usize) -> Self {
        let (w, n, s) = (seg.width, seg.n_labels, row_step.max(1));
        let hs = seg.height.div_ceil(s);
        let mut labels = vec![0u32; w * hs];
        // Per block of rows: sums of x and y and the count per quadrant, and the runs, along
        // the label runs cut at the centroid's column (x in closed form, exact integers).
        let (sums, runs): (Vec<_>, Vec<_>) = labels
            .par_chunks_mut(w * ROW_BLOCK)
            .enumerate()
            .map(|(b, out)| {
                let mut acc = vec![[0.0f64; 3]; 4 * n];
                let mut runs: Vec<Vec<(u32, u32, u32)>> = Vec::with_capacity(ROW_BLOCK);
                for (j, o) in out.chunks_mut(w).enumerate() {
                    let y0 = (b * ROW_BLOCK + j) * s;
                    // The block's mean row (of rows `y0..(y0 + s).min(height)`).
                    let yc = (y0 + (y0 + s).min(seg.height) - 1) as f64 / 2.0;
                    let mut row = Vec::new();
                    for_runs(&seg.labels[y0 * w..][..w], |l, x0, x1| {
                        let below = 4 * l + 2 * (yc >= cy[l]) as usize;
                        let xs = (cx[l].ceil().max(0.0) as usize).clamp(x0, x1);
                        for (k, a, e) in [(below, x0, xs), (below + 1, xs, x1)] {
                            if a < e {
                                o[a..e].fill(k as u32);
                                row.push((k as u32, a as u32, e as u32));
                                let q = &mut acc[k];
                                q[0] += ((a + e - 1) * (e - a) / 2) as f64;
                                q[1] += yc * (e - a) as f64;
                                q[2] += (e - a) as f64;
                            }
                        }
                    });
                    runs.push(row);
                }
                (acc, runs)
            })
            .unzip();
        let mut total = vec![[0.0f64; 3]; 4 * n];
        for acc in &sums {
            for (x, y) in total.iter_mut().zip(acc) {
                for i in 0..3 {
                    x[i] += y[i];
                }
            }
        }
        let mut row_start = vec![0];
        let runs: Vec<(u32, u32, u32)> = runs
            .into_iter()
            .flatten()
            .flat_map(|row| {
                row_start.push(row_start.last().unwrap() + row.len());
                row
            })
            .collect();
        let mean = |i: usize| -> Vec<f64> { total.iter().map(|a| a[i] / a[2].max(1.0)).collect() };
        Self {
            seg: Segmentation {
                width: w,
                height: hs,
                labels,
                n_labels: 4 * n,
            },
            cx: mean(0),
            cy: mean(1),
            row_step: s,
            image_height: seg.height,
            runs,
            row_start,
            count: total.iter().map(|a| a[2]).collect(),
        }
    }

    /// Each quadrant's mean focus over its blocks' rows of `focus` (the image's size): per
    /// block, the column means of its rows (one vectorised pass), summed along the cut's runs.
    fn focus_means(&self, focus: &GreyImage) -> Vec<f64> {
        let (w, s, h) = (self.seg.width, self.row_step, self.image_height);
        let nb = self.seg.height.div_ceil(ROW_BLOCK);
        let sums = (0..nb)
            .into_par_iter()
            .map(|b| {
                let mut acc = vec![0.0f64; self.seg.n_labels];
                let mut col = vec![0.0f64; w];
                for j in b * ROW_BLOCK..((b + 1) * ROW_BLOCK).min(self.seg.height) {
                    let rows = j * s..((j + 1) * s).min(h);
                    let inv = 1.0 / rows.len() as f64;
                    col.fill(0.0);
                    for y in rows {
                        for (c, &v) in col.iter_mut().zip(&focus.data[y * w..][..w]) {
                            *c += v as f64;
                        }
                    }
                    col.iter_mut().for_each(|c| *c *= inv);
                    for &(k, a, e) in &self.runs[self.row_start[j]..self.row_start[j + 1]] {
                        acc[k as usize] += col[a as usize..e as usize].iter().sum::<f64>();
                    }
                }
                acc
            })
            .reduce(
                || vec![0.0f64; self.seg.n_labels],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                },
            );
        sums.iter()
            .zip(&self.count)
            .map(|(f, c)| f / c.max(1.0))
            .collect()
    }
}

/// Least-squares slope `(gx, gy)` of `dv = gx dx + gy dy` (a plane through the origin) over
/// `(dx, dy, dv)` points; `None` for a degenerate geometry (points on a line through the
/// origin, or too few).
fn slope_through_origin(pts: &[(f64, f64, f64)]) -> Option<(f64, f64)> {
    let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(dx, dy, dv) in pts {
        a11 += dx * dx;
        a12 += dx * dy;
        a22 += dy * dy;
        b1 += dx * dv;
        b2 += dy * dv;
    }
    let det = a11 * a22 - a12 * a12;
    if !(det > 1e-3 * (a11 + a22).powi(2)) {
        return None;
    }
    Some(((a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det))
}

/// The plane through the origin (a region's centroid at its new focus) fitted by least squares
/// to `(dx, dy, dv)` points (its quadrants' centroids and new focus relative to it): `None`
/// with fewer than three points, a degenerate geometry or a slope above
/// [`MAX_SLOPE_D_PER_PX`]. The span is twice the points' (relative to the origin).
fn quadrant_plane(pts: &[(f64, f64, f64)]) -> Option<Plane> {
    if pts.len() < 3 {
        return None;
    }
    let (gx, gy) = slope_through_origin(pts)?;
    if gx.hypot(gy) > MAX_SLOPE_D_PER_PX {
        return None;
    }
    let (lo, hi) = pts.iter().fold((0.0f64, 0.0f64), |(lo, hi), &(_, _, dv)| {
        (lo.min(dv), hi.max(dv))
    });
    Some(Plane {
        gx,
        gy,
        lo: 2.0 * lo,
        hi: 2.0 * hi,
    })
}

/// Coarse parent regions ([`PdafParams::coarse_fallback`]).
struct Parents {
    /// Full-resolution labels.
    full: Arc<Segmentation>,
    /// Block size of the coarse estimate: 2, doubled while the reduced image stays at least
    /// 256 px wide (4 at 1224 px: the parents' texture is coarse by construction).
    factor: usize,
    /// The labels at `1 / factor` resolution (each block's top-left pixel's).
    small: Segmentation,
    /// The labels SLIC made, when known: the parents' labels upsampled from them.
    slic_small: Option<Arc<SmallLabels>>,
    /// Child regions the last map was made for, and the map.
    map: Option<(Arc<Segmentation>, Arc<Vec<u32>>)>,
}

impl Parents {
    /// Parents from `seg` (shared, not copied: the first capture's regions are also the ones
    /// that capture estimated, recognised by pointer in [`PdafLoop::coarse_estimates`]).
    fn of(seg: Arc<Segmentation>, slic_small: Option<Arc<SmallLabels>>) -> Self {
        let mut f = 2;
        while seg.width / (2 * f) >= 256 {
            f *= 2;
        }
        let (w2, h2) = (seg.width / f, seg.height / f);
        let labels = (0..w2 * h2)
            .map(|i| seg.labels[f * (i / w2) * seg.width + f * (i % w2)])
            .collect();
        Self {
            factor: f,
            small: Segmentation {
                width: w2,
                height: h2,
                labels,
                n_labels: seg.n_labels,
            },
            full: seg,
            slic_small,
            map: None,
        }
    }

    /// Child region -> the parent holding most of its pixels (cached per child segmentation).
    /// When the children's labels were upsampled from `small` on the same grid as the
    /// parents', the overlaps are counted on the small labels, each small pixel weighted by the
    /// full pixels it stands for: the same counts from `1 / f^2` of the pixels (tested against
    /// per-pixel counts). Else at full resolution.
    fn map_for(&mut self, seg: &Arc<Segmentation>, small: Option<&SmallLabels>) -> Arc<Vec<u32>> {
        if let Some((s, m)) = &self.map {
            if Arc::ptr_eq(s, seg) {
                return m.clone();
            }
        }
        let np = self.full.n_labels;
        let overlap = match (small, &self.slic_small) {
            (Some(c), Some(q)) if c.same_grid(q) && c.full == (seg.width, seg.height) => {
                overlap_upsampled(&c.labels, &q.labels, c.factor, c.full)
            }
            _ => self.overlap_full(seg),
        };
        let m: Arc<Vec<u32>> = Arc::new(
            overlap
                .chunks(np)
                .map(|row| {
                    row.iter()
                        .enumerate()
                        .max_by_key(|&(_, &k)| k)
                        .map_or(0, |(q, _)| q as u32)
                })
                .collect(),
        );
        self.map = Some((seg.clone(), m.clone()));
        m
    }

    /// Child x parent pixel counts over the full-resolution labels: [`overlap_upsampled`] at
    /// factor 1 (every pixel weight 1).
    fn overlap_full(&self, seg: &Segmentation) -> Vec<u32> {
        overlap_upsampled(seg, &self.full, 1, (seg.width, seg.height))
    }
}

/// Child x parent counts of the full pixels, from child labels `c` and parent labels `q` on the
/// same grid, each the `1 / f` labels of a `full`-size segmentation ([`SmallLabels::same_grid`];
/// `f = 1`: the full labels themselves). A small pixel stands for `f x f` full ones, except in
/// the last small column and row, which [`regions::upsample_labels`] stretches to the image's
/// edge (`w - f (sw - 1)` columns, `h - f (sh - 1)` rows).
///
/// One row block per thread: each holds a whole child x parent table (76 k counts at 1224 px),
/// so finer blocks would spend their time zeroing and adding tables
/// (`docs/notes/pdaf-real-time.md`). Along a row the (child, parent) pair repeats
/// pixel after pixel, so each run of one pair (a parent run inside a child run, both found 8
/// labels at a time) is counted once.
fn overlap_upsampled(
    c: &Segmentation,
    q: &Segmentation,
    f: usize,
    (w, h): (usize, usize),
) -> Vec<u32> {
    let (sw, sh) = (c.width, c.height);
    let np = q.n_labels;
    let size = c.n_labels * np;
    if sw == 0 || sh == 0 {
        return vec![0; size];
    }
    let last_col = (w - f * (sw - 1)) as u32;
    let last_row = h - f * (sh - 1);
    let rows = sh.div_ceil(rayon::current_num_threads().max(1)).max(1);
    c.labels
        .par_chunks(rows * sw)
        .zip(q.labels.par_chunks(rows * sw))
        .enumerate()
        .fold(
            || vec![0u32; size],
            |mut ov, (b, (cs, qs))| {
                for (r, (cr, qr)) in cs.chunks(sw).zip(qs.chunks(sw)).enumerate() {
                    let y = b * rows + r;
                    let wy = (if y + 1 == sh { last_row } else { f }) as u32;
                    for_runs(cr, |cl, i0, i1| {
                        let row = &mut ov[cl * np..][..np];
                        for_runs(&qr[i0..i1], |ql, j0, j1| {
                            let (a, e) = (i0 + j0, i0 + j1);
                            // Columns `a..e`: f each, the last small column its stretch.
                            let wx = if e == sw {
                                f as u32 * (e - a - 1) as u32 + last_col
                            } else {
                                f as u32 * (e - a) as u32
                            };
                            row[ql] += wx * wy;
                        });
                    });
                }
                ov
            },
        )
        .reduce(
            || vec![0u32; size],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                a
            },
        )
}

/// The coarse parents' estimates for the current regions.
struct Fallback {
    /// Region -> parent.
    parent_of: Arc<Vec<u32>>,
    /// Per parent, in full-resolution pixels.
    est: Vec<RegionDisparity>,
}

/// Rows per block of the parallel per-pixel passes.
const ROW_BLOCK: usize = 32;

/// What [`PdafLoop::apply`] needs of a segmentation besides its labels, found once per
/// segmentation (kept with the regions while tracking).
#[derive(Debug, Clone, PartialEq)]
struct RegionGeometry {
    /// 4-connected neighbours of every region ([`Segmentation::adjacency`]).
    adj: Vec<Vec<u32>>,
    /// Centroids (pixels).
    cx: Vec<f64>,
    cy: Vec<f64>,
    /// Pixels per region.
    n_px: Vec<usize>,
    /// The labels the full ones were upsampled from ([`Parents::map_for`] counts overlaps there).
    small: Arc<SmallLabels>,
}

/// Labels at `1 / factor` resolution whose nearest-neighbour upsampling
/// ([`regions::upsample_labels`]) to `full` is a segmentation's labels.
#[derive(Debug, Clone, PartialEq)]
struct SmallLabels {
    labels: Segmentation,
    factor: usize,
    full: (usize, usize),
}

impl SmallLabels {
    /// The full labels of `sp` and their small labels (moved, not copied).
    fn split(sp: regions::Superpixels) -> (Segmentation, Self) {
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
    fn same_grid(&self, o: &Self) -> bool {
        self.factor == o.factor
            && self.full == o.full
            && (self.labels.width, self.labels.height) == (o.labels.width, o.labels.height)
    }
}

impl RegionGeometry {
    /// The full-resolution labels of superpixels and their geometry (centroids from the small
    /// labels).
    fn of(mut sp: regions::Superpixels) -> (Segmentation, Self) {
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
fn centroids_upsampled(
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

/// A region's focal plane: slope (dioptres per pixel along x and y) and the span it may cover.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Plane {
    gx: f64,
    gy: f64,
    lo: f64,
    hi: f64,
}

impl Plane {
    fn flat() -> Self {
        Self {
            gx: 0.0,
            gy: 0.0,
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
        }
    }
}

/// Coarse fallback ([`PdafParams::coarse_fallback`]) only for parents at least this far from
/// focus, dioptres: there the fine region's low confidence is the blur's; nearer focus it is
/// the region's own lack of texture, and its confident neighbours know better (the step edge
/// with and without the gate: `docs/notes/pdaf-regions.md`).
const COARSE_MIN_STEP_D: f64 = 0.3;

/// Coarse fallback only when the unconfident regions cover at least this share of the image:
/// a few textureless patches are filled from their neighbours without it, and tracking a
/// converged scene skips its cost, 2-3 ms per 1224x1024 frame (`docs/notes/pdaf-regions.md`).
const COARSE_MIN_SHARE: f64 = 0.1;

/// Reversals smaller than this are noise, not oscillation (below the 0.05 D accuracy aim),
/// dioptres.
const OSCILLATION_FLOOR_D: f64 = 0.02;

/// Steepest focal slope a plane may take, dioptres per pixel (a 4 D range over 80 px).
const MAX_SLOPE_D_PER_PX: f64 = 0.05;

/// Per-region planes through `(centroid, value)` fitted to the confident neighbours
/// ([`FocalSurface::Planar`]).
fn plane_fits(
    adj: &[Vec<u32>],
    cx: &[f64],
    cy: &[f64],
    value: &[f64],
    conf: &[f64],
    threshold: f64,
    tol_d: f64,
) -> Vec<Plane> {
    (0..adj.len())
        .map(|r| {
            if conf[r] < threshold {
                return Plane::flat();
            }
            let mut nb: Vec<(f64, f64, f64)> = adj[r]
                .iter()
                .map(|&q| q as usize)
                .filter(|&q| conf[q] >= threshold)
                .map(|q| (cx[q] - cx[r], cy[q] - cy[r], value[q] - value[r]))
                .collect();
            loop {
                if nb.len() < 2 {
                    return Plane::flat();
                }
                let Some((gx, gy)) = slope_through_origin(&nb) else {
                    return Plane::flat();
                };
                let (worst, err) = nb
                    .iter()
                    .enumerate()
                    .map(|(i, &(dx, dy, dv))| (i, (dv - gx * dx - gy * dy).abs()))
                    .fold((0, 0.0), |m, e| if e.1 > m.1 { e } else { m });
                if err > tol_d {
                    nb.swap_remove(worst);
                    continue;
                }
                if gx.hypot(gy) > MAX_SLOPE_D_PER_PX {
                    return Plane::flat();
                }
                let (lo, hi) = nb.iter().fold((0.0f64, 0.0f64), |(lo, hi), &(_, _, dv)| {
                    (lo.min(dv), hi.max(dv))
                });
                return Plane {
                    gx,
                    gy,
                    lo: value[r] + lo,
                    hi: value[r] + hi,
                };
            }
        })
        .collect()
}

/// Noise sigma of one view (Immerkaer), from the central quarter of a large image.
/// Block size of [`region_contrast`].
const CONTRAST_BLOCK: usize = 4;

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
fn region_contrast(seg: &Segmentation, image: &GreyImage, sigma: f64) -> Vec<f64> {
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

fn noise_of(view: &GreyImage) -> f64 {
    let (w, h) = view.size();
    if w * h > 256 * 256 {
        crate::cdaf::estimate_noise_sigma_in(view, w / 4, h / 4, w / 2, h / 2)
    } else {
        crate::cdaf::estimate_noise_sigma(view)
    }
}

/// Result of [`run`].
#[derive(Debug, Clone, PartialEq)]
pub struct PdafOutput {
    /// Depth estimate (dioptres).
    pub depth_d: GreyImage,
    /// Confidence per pixel (last step).
    pub confidence: GreyImage,
    /// Flag bits per pixel (last step).
    pub flags: Vec<u8>,
    /// The last capture (taken at the previous estimate).
    pub all_in_focus: GreyImage,
    /// Captures used.
    pub captures: usize,
    /// How the run ended.
    pub status: Status,
    /// Every step.
    pub history: Vec<Step>,
    /// Last SLM pattern, when a generator was attached.
    pub pattern: Option<Vec<u8>>,
}

/// Run the loop on `cam` until converged or out of captures.
///
/// Errors: camera errors, a camera without dual-pixel views, bad settings.
pub fn run<C: Camera + ?Sized>(
    cam: &mut C,
    gain: DisparityGain,
    params: &PdafParams,
    generator: Option<Generator>,
) -> Result<PdafOutput> {
    let mut lp = PdafLoop::new(cam.size(), cam.working_range_d(), gain, params.clone())?;
    if let Some(g) = generator {
        lp = lp.with_pattern(g);
    }
    let mut history: Vec<Step> = Vec::new();
    let mut status = Status::MaxCaptures;
    for _ in 0..params.max_captures {
        let s = lp.step(cam)?;
        let done = s.rms_update_d < params.tolerance_d;
        let none = s.confident_fraction == 0.0 && !s.probed;
        let probed = s.probed;
        history.push(s);
        if probed {
            continue;
        }
        if none {
            status = Status::NoTexture;
            break;
        }
        if done {
            status = Status::Converged;
            break;
        }
    }
    let last = history.last().expect("at least one capture");
    if status == Status::MaxCaptures && last.flag_fraction(flags::OSCILLATING) > 0.1 {
        status = Status::Oscillating;
    }
    Ok(PdafOutput {
        depth_d: last.depth_d.clone(),
        confidence: last.confidence(),
        flags: last.flags(),
        all_in_focus: last.image.clone(),
        captures: cam.captures(),
        status,
        pattern: lp.pattern().map(|p| p.to_vec()),
        history,
    })
}

/// One frame of [`track`].
#[derive(Debug, Clone, PartialEq)]
pub struct FrameReport {
    /// Frame index.
    pub frame: usize,
    /// RMSE of the focus the frame was captured with against its true depth (how well focus
    /// follows), dioptres; `None` without truth.
    pub focus_rmse_d: Option<f64>,
    /// The same over pixels more than 16 px from a depth jump above 0.3 D
    /// ([`crate::metrics::away_from_depth_edges`]).
    pub focus_rmse_away_d: Option<f64>,
    /// RMSE of the estimate after the frame against the frame's true depth.
    pub estimate_rmse_d: Option<f64>,
    /// Measured RMS update (needs no truth).
    pub rms_update_d: f64,
    /// The measured update stayed above `lag_tolerance_d` for this and the previous frame.
    pub lagging: bool,
}

/// Follow a moving scene: one capture per frame, each frame's estimate sets the next frame's
/// focus. `frames` yields a camera per frame (the scene at that time) and its true depth.
///
/// Regions: the first frame, and every frame after one whose measured update exceeded
/// `lag_tolerance_d` (the scene changed), is segmented anew at the full superpixel count
/// ([`PdafLoop::resegment_next`]); while the updates stay small the regions are kept, so a
/// steady frame costs a tracking step, not a re-segmented one (`svaf-calib bench --filter
/// pdaf`, rows "tracking" and "moving scene, segmented anew"; `docs/benchmarks.md`).
/// Re-segmenting every frame is no better on average on the moving square, nor on the
/// approaching planes (`docs/notes/pdaf-tracking.md`).
pub fn track<C: Camera, I: IntoIterator<Item = (C, Option<GreyImage>)>>(
    lp: &mut PdafLoop,
    frames: I,
) -> Result<Vec<FrameReport>> {
    track_with_latency(lp, frames, 1)
}

/// [`track`] with a pipeline `latency_frames` long: the focus map estimated from frame `t` is
/// shown from frame `t + latency_frames` on (1: the next frame, as [`track`]; a camera whose
/// SLM pattern is written while the next frame is exposed has 2). Until then the frame is
/// captured under an older map, and the loop measures its disparity from that map (the
/// capture's realised focus), so the estimate stays right and only the focus shown lags.
/// Each frame's `focus_rmse_d` is that of the map shown. To lead by the delay, set
/// [`PdafParams::motion_prediction_gain`] to `latency_frames` (at most 2).
///
/// # Errors
/// `latency_frames` of 0 ([`AfError::OutOfRange`]), and those of [`track`].
pub fn track_with_latency<C: Camera, I: IntoIterator<Item = (C, Option<GreyImage>)>>(
    lp: &mut PdafLoop,
    frames: I,
    latency_frames: usize,
) -> Result<Vec<FrameReport>> {
    if latency_frames == 0 {
        return Err(out_of_range(
            "latency_frames",
            "at least 1 frame (the estimate of a frame is shown at the next frame at the earliest)",
            0,
        ));
    }
    let mut out: Vec<FrameReport> = Vec::new();
    // Every update a new frame: motion prediction applies, from this call's frames only, and
    // no edge probe.
    lp.set_tracking(true);
    let frames_out = track_frames(lp, frames, latency_frames, &mut out);
    lp.set_tracking(false);
    frames_out?;
    Ok(out)
}

fn track_frames<C: Camera, I: IntoIterator<Item = (C, Option<GreyImage>)>>(
    lp: &mut PdafLoop,
    frames: I,
    latency_frames: usize,
    out: &mut Vec<FrameReport>,
) -> Result<()> {
    // The maps requested but not shown yet, oldest first: the loop's map at the start stays on
    // for the first `latency_frames - 1` frames.
    let mut pending: std::collections::VecDeque<GreyImage> =
        std::iter::repeat_n(lp.focus_d.clone(), latency_frames - 1).collect();
    for (i, (mut cam, truth)) in frames.into_iter().enumerate() {
        // The scene changed (first frame, or the last update was large): segment anew.
        if out
            .last()
            .is_none_or(|f| !(f.rms_update_d <= lp.params.lag_tolerance_d))
        {
            lp.resegment_next();
        }
        // The map this frame is shown: with a latency, one requested frames ago.
        let shown = if latency_frames > 1 {
            pending.push_back(lp.focus_d.clone());
            pending.pop_front()
        } else {
            None
        };
        let shown_map = shown.as_ref().unwrap_or(&lp.focus_d);
        let focus_rmse_d = truth.as_ref().map(|t| crate::metrics::rmse(shown_map, t));
        let focus_rmse_away_d = truth.as_ref().map(|t| {
            let mask = crate::metrics::away_from_depth_edges(t, 0.3, 16);
            crate::metrics::rmse_masked(shown_map, t, Some(&mask))
        });
        let s = match shown {
            None => lp.step(&mut cam)?,
            Some(map) => {
                if cam.size() != map.size() {
                    return Err(AfError::SizeMismatch {
                        what: format!("camera of frame {i} vs PDAF focus map"),
                        expected: format!("{:?}", map.size()),
                        got: format!("{:?}", cam.size()),
                    });
                }
                let mut cap = cam.capture(&map)?;
                // Unless the camera realised another focus still, the disparity is measured
                // from the map shown.
                cap.realised_focus_d.get_or_insert(map);
                let mut s = lp.update_owned(cap)?;
                s.captures = cam.captures();
                s
            }
        };
        let estimate_rmse_d = truth.as_ref().map(|t| crate::metrics::rmse(&s.depth_d, t));
        let over = !(s.rms_update_d <= lp.params.lag_tolerance_d);
        let lagging = over
            && out
                .last()
                .is_some_and(|f| !(f.rms_update_d <= lp.params.lag_tolerance_d));
        out.push(FrameReport {
            frame: i,
            focus_rmse_d,
            focus_rmse_away_d,
            estimate_rmse_d,
            rms_update_d: s.rms_update_d,
            lagging,
        });
    }
    Ok(())
}

/// A dynamic test scene at frame `t`: a textured background plane at `bg_d` and a textured
/// square of side `size_px` at `obj_d` whose left edge is at `x0_px + speed_px * t` (wrapping
/// around the width), vertically centred.
#[allow(clippy::too_many_arguments)]
pub fn moving_square(
    w: usize,
    h: usize,
    t: usize,
    size_px: usize,
    x0_px: f64,
    speed_px: f64,
    bg_d: f32,
    obj_d: f32,
    seed: u64,
) -> Scene {
    let bg = crate::scenes::texture(w, h, seed);
    let fg = crate::scenes::texture(size_px.max(1), size_px.max(1), seed + 77);
    let left = (x0_px + speed_px * t as f64).rem_euclid(w as f64) as usize;
    let top = h.saturating_sub(size_px) / 2;
    let inside = |x: usize, y: usize| -> Option<(usize, usize)> {
        let dx = (x + w - left) % w;
        let dy = y.checked_sub(top)?;
        (dx < size_px && dy < size_px).then_some((dx, dy))
    };
    Scene {
        texture: GreyImage::from_fn(w, h, |x, y| match inside(x, y) {
            Some((i, j)) => fg.get(i, j),
            None => bg.get(x, y),
        }),
        depth_d: GreyImage::from_fn(
            w,
            h,
            |x, y| {
                if inside(x, y).is_some() {
                    obj_d
                } else {
                    bg_d
                }
            },
        ),
    }
}

/// A camera whose SLM is mis-registered: the focus it realises at pixel `(x, y)` is the one
/// requested at `(x - dx, y - dy)` (a homography off by a translation; edges replicated).
#[derive(Debug)]
pub struct MisregisteredCamera<C: Camera> {
    /// The camera.
    pub inner: C,
    /// Offset in camera pixels.
    pub offset_px: (i64, i64),
}

impl<C: Camera> Camera for MisregisteredCamera<C> {
    fn size(&self) -> (usize, usize) {
        self.inner.size()
    }
    fn working_range_d(&self) -> (f64, f64) {
        self.inner.working_range_d()
    }
    fn capture(&mut self, focus_map_d: &GreyImage) -> Result<Capture> {
        let (w, h) = focus_map_d.size();
        let (dx, dy) = self.offset_px;
        let shifted = GreyImage::from_fn(w, h, |x, y| {
            let xs = (x as i64 - dx).clamp(0, w as i64 - 1) as usize;
            let ys = (y as i64 - dy).clamp(0, h as i64 - 1) as usize;
            focus_map_d.get(xs, ys)
        });
        self.inner.capture(&shifted)
    }
    fn captures(&self) -> usize {
        self.inner.captures()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SLIC labels over several 32-row blocks (fixed seed), the shape the loop's passes see.
    fn slic_labels(w: usize, h: usize, k: usize, seed: u64) -> Segmentation {
        crate::superpixel::Slic {
            n_segments: k,
            ..Default::default()
        }
        .segment_grey(&crate::scenes::texture(w, h, seed))
    }

    /// Centroids and sizes by a sum over every pixel (the slow twin of `centroids_upsampled`).
    fn pixel_centroids(seg: &Segmentation) -> (Vec<f64>, Vec<f64>, Vec<usize>) {
        let mut sx = vec![0u64; seg.n_labels];
        let mut sy = vec![0u64; seg.n_labels];
        let mut c = vec![0usize; seg.n_labels];
        for (i, &l) in seg.labels.iter().enumerate() {
            sx[l as usize] += (i % seg.width) as u64;
            sy[l as usize] += (i / seg.width) as u64;
            c[l as usize] += 1;
        }
        let cx = (0..seg.n_labels)
            .map(|l| sx[l] as f64 / c[l] as f64)
            .collect();
        let cy = (0..seg.n_labels)
            .map(|l| sy[l] as f64 / c[l] as f64)
            .collect();
        (cx, cy, c)
    }

    #[test]
    fn run_centroids_match_per_pixel_sums() {
        // Exact integer sums either way, so the centroids are equal, not close. Labels at full
        // resolution (`f = 1`), and small labels whose upsampling (sizes that are and are not
        // multiples of `f`: the last small column and row reach the image's edge) is summed.
        let seg = slic_labels(157, 101, 40, 3);
        assert!(centroids_upsampled(&seg, 1, 157, 101) == pixel_centroids(&seg));
        for (w, h, f) in [(160, 96, 2), (157, 101, 2), (131, 70, 3), (203, 150, 4)] {
            let small = slic_labels(w / f, h / f, 30, 5);
            let full = regions::upsample_labels(&small, w, h, f);
            assert!(
                centroids_upsampled(&small, f, w, h) == pixel_centroids(&full),
                "{w}x{h} / {f}"
            );
        }
    }

    #[test]
    fn parents_map_matches_per_pixel_overlap_counts() {
        // Children and parents from different SLIC runs, so regions straddle parents.
        let (w, h) = (150, 110);
        let parents = slic_labels(w, h, 10, 4);
        let child = Arc::new(slic_labels(w, h, 45, 9));
        let mut par = Parents::of(Arc::new(parents.clone()), None);
        let map = par.map_for(&child, None);
        let np = parents.n_labels;
        let mut ov = vec![0u32; child.n_labels * np];
        for (&c, &q) in child.labels.iter().zip(&parents.labels) {
            ov[c as usize * np + q as usize] += 1;
        }
        let want: Vec<u32> = ov
            .chunks(np)
            .map(|row| {
                let best = *row.iter().max().expect("parents");
                // The last of equal maxima, as `Iterator::max_by_key` returns.
                row.iter().rposition(|&k| k == best).expect("max") as u32
            })
            .collect();
        assert_eq!(*map, want);
    }

    #[test]
    fn parents_map_on_small_labels_matches_per_pixel_overlap_counts() {
        // Children and parents upsampled from small labels of different SLIC runs; sizes that
        // are and are not multiples of the factor (the last small column and row stretch to
        // the edge), so the weights of the last column and row are exercised. The map from the
        // weighted small counts equals the per-pixel one, and so do the counts themselves.
        for (w, h, f) in [(160, 96, 2), (157, 101, 2), (131, 70, 3)] {
            let (sw, sh) = (w / f, h / f);
            let small = |k, seed| SmallLabels {
                labels: slic_labels(sw, sh, k, seed),
                factor: f,
                full: (w, h),
            };
            let (cs, ps) = (small(45, 9), small(10, 4));
            let child = Arc::new(regions::upsample_labels(&cs.labels, w, h, f));
            let parents = Arc::new(regions::upsample_labels(&ps.labels, w, h, f));
            let np = parents.n_labels;
            let mut ov = vec![0u32; child.n_labels * np];
            for (&c, &q) in child.labels.iter().zip(&parents.labels) {
                ov[c as usize * np + q as usize] += 1;
            }
            assert_eq!(
                overlap_upsampled(&cs.labels, &ps.labels, f, (w, h)),
                ov,
                "{w}x{h} / {f}"
            );
            let per_pixel = Parents::of(parents.clone(), None).map_for(&child, None);
            let on_small = Parents::of(parents, Some(Arc::new(ps))).map_for(&child, Some(&cs));
            assert_eq!(on_small, per_pixel, "{w}x{h} / {f}");
        }
    }

    #[test]
    fn one_clamp_to_the_clamped_span_is_the_two_clamps() {
        // The focus write's identity: clamp(clamp(f, a, b), lo, hi) = clamp(f, c(a), c(b)) with
        // c the clamp to [lo, hi], for spans inside, across and outside the range.
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let (lo, hi) = (0.0f64, 4.0f64);
        let c = |v: f64| v.max(lo).min(hi);
        for _ in 0..20_000 {
            let a: f64 = rng.gen_range(-3.0..7.0);
            let b = a + rng.gen_range(0.0..5.0);
            let f: f64 = rng.gen_range(-5.0..9.0);
            let two = f.max(a).min(b).max(lo).min(hi);
            assert_eq!(f.max(c(a)).min(c(b)), two, "f {f} span {a}..{b}");
        }
        let two = 2.5f64
            .max(f64::NEG_INFINITY)
            .min(f64::INFINITY)
            .max(lo)
            .min(hi);
        assert_eq!(2.5f64.max(c(f64::NEG_INFINITY)).min(c(f64::INFINITY)), two);
    }

    #[test]
    fn lane_sums_and_extremes_match_the_sequential_ones() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for n in [0usize, 1, 7, 8, 9, 63, 1000] {
            let v: Vec<f32> = (0..n).map(|_| rng.gen_range(-2.0..3.0)).collect();
            let seq: f64 = v.iter().map(|&x| x as f64).sum();
            assert!((crate::image::sum_lanes(&v) - seq).abs() <= 1e-12 * (1.0 + seq.abs()));
            let (mn, mx) = crate::image::min_max_lanes(&v);
            assert_eq!(mn, v.iter().copied().fold(f32::MAX, f32::min));
            assert_eq!(mx, v.iter().copied().fold(f32::MIN, f32::max));
        }
    }

    #[test]
    fn quadrants_match_a_per_pixel_loop_and_their_plane_is_exact_on_a_plane() {
        // The parallel quadrant pass against one sequential loop (labels, centroids, mean
        // focus) on SLIC labels over several row blocks, fixed seed.
        let (w, h) = (150usize, 110usize);
        let seg = slic_labels(w, h, 40, 3);
        let (cx, cy, _) = pixel_centroids(&seg);
        let focus = GreyImage::from_fn(w, h, |x, y| ((x * 7 + y * 13) % 29) as f32 * 0.1);
        let n = seg.n_labels;
        // Every row, blocks of two (110 rows: even) and of three (odd: 37 blocks, the last
        // one image rows 108-109 alone).
        for step in [1usize, 2, 3] {
            let q = Quadrants::of(&seg, &cx, &cy, &focus, step);
            assert_eq!((q.cut.seg.width, q.cut.seg.height), (w, h.div_ceil(step)));
            let mut acc = vec![[0.0f64; 4]; 4 * n];
            for j in 0..h.div_ceil(step) {
                // The block's rows, its mean row, and per column its mean focus.
                let rows: Vec<usize> = (j * step..((j + 1) * step).min(h)).collect();
                let y = rows.iter().sum::<usize>() as f64 / rows.len() as f64;
                for xi in 0..w {
                    let x = xi as f64;
                    let l = seg.labels[j * step * w + xi] as usize;
                    let f = rows
                        .iter()
                        .map(|&r| focus.data[r * w + xi] as f64)
                        .sum::<f64>()
                        / rows.len() as f64;
                    let mut k = 4 * l;
                    if x >= cx[l] {
                        k += 1;
                    }
                    if y >= cy[l] {
                        k += 2;
                    }
                    assert_eq!(
                        q.cut.seg.labels[j * w + xi] as usize,
                        k,
                        "step {step}, block {j}, column {xi}"
                    );
                    for (a, v) in acc[k].iter_mut().zip([x, y, f, 1.0]) {
                        *a += v;
                    }
                }
            }
            assert_eq!(q.cut.seg.n_labels, 4 * n);
            for (k, a) in acc.iter().enumerate() {
                let c = a[3].max(1.0);
                for (got, want) in [
                    (q.cut.cx[k], a[0] / c),
                    (q.cut.cy[k], a[1] / c),
                    (q.focus[k], a[2] / c),
                ] {
                    assert!(
                        (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                        "step {step}, quadrant {k}"
                    );
                }
            }
        }
        // Points on a plane through the origin give back its slope, and the span is twice the
        // points'; fewer than three points, or three on a line, give none.
        let (gx, gy) = (0.004, -0.002);
        let on = |dx: f64, dy: f64| (dx, dy, gx * dx + gy * dy);
        let pts = [on(-9.0, -7.0), on(8.0, -6.5), on(-10.0, 7.5), on(9.5, 8.0)];
        let pl = quadrant_plane(&pts).expect("a plane");
        assert!((pl.gx - gx).abs() < 1e-12 && (pl.gy - gy).abs() < 1e-12);
        let vs = pts.map(|p| p.2);
        let (lo, hi) = (
            vs.iter().copied().fold(0.0, f64::min),
            vs.iter().copied().fold(0.0, f64::max),
        );
        assert!((pl.lo - 2.0 * lo).abs() < 1e-12 && (pl.hi - 2.0 * hi).abs() < 1e-12);
        assert!(quadrant_plane(&pts[..2]).is_none());
        assert!(quadrant_plane(&[on(1.0, 1.0), on(2.0, 2.0), on(-3.0, -3.0)]).is_none());
    }

    #[test]
    fn a_kept_quadrant_cut_gives_the_steps_a_fresh_cut_gives() {
        // Two loops on the same captures of a step edge; `b` forgets its quadrant cut before
        // every update. The regions are dropped before the fifth capture, so `a`'s cut must
        // follow the new ones (a stale cut would label the wrong regions' quadrants).
        use crate::dual_pixel::DualPixelCamera;
        use crate::geometric_kernel::GeometricKernel;
        let optics = svaf_model::OpticsConfig::prototype();
        let calib = svaf_calib::calibration::Calibration::nominal(optics, 2.0);
        let mut cam = DualPixelCamera::new(
            crate::scenes::step_edge(128, 96, 0.8, 3.1, 5),
            GeometricKernel::new(optics),
            &calib,
            crate::simulator::SimConfig::default(),
        )
        .unwrap();
        let p = PdafParams {
            regions: RegionParams {
                n_segments: 40,
                ..Default::default()
            },
            ..Default::default()
        };
        let gain = DisparityGain::from_calibration(&calib).unwrap();
        let (size, range) = (cam.size(), cam.working_range_d());
        let mut a = PdafLoop::new(size, range, gain, p.clone()).unwrap();
        let mut b = PdafLoop::new(size, range, gain, p).unwrap();
        let (mut made, mut kept) = (0, 0);
        for k in 0..8 {
            if k == 4 {
                a.reset_regions();
                b.reset_regions();
            }
            let cap = cam.capture(&a.focus_d).unwrap();
            let before = a.quadrant_cut.as_ref().map(|c| c.1.clone());
            b.quadrant_cut = None;
            let (sa, sb) = (a.update(&cap).unwrap(), b.update(&cap).unwrap());
            assert_eq!(sa.depth_d, sb.depth_d, "capture {k}");
            assert_eq!(a.focus_d, b.focus_d, "capture {k}");
            let Some(c) = &a.quadrant_cut else { continue };
            if before.is_some_and(|old| Arc::ptr_eq(&old, &c.1)) {
                kept += 1;
            } else {
                made += 1;
                let regions = &a.regions.as_ref().expect("kept regions").0;
                assert!(
                    Arc::ptr_eq(&c.0, regions),
                    "capture {k}: the cut of other regions"
                );
            }
        }
        // Captures 0 and 4 segment coarsely, 1 and 5 finely (no quadrants); 2 and 6 cut the
        // regions kept, 3 and 7 reuse the cut, and 4 and 5 leave it as it was.
        assert_eq!((made, kept), (2, 4));
    }

    #[test]
    fn region_contrast_matches_a_per_block_loop() {
        // The parallel pass against one plain loop over the 4x4 block means, on a random
        // image with irregular labels (fixed seed), noise share 0 and with a noise share.
        use rand::{Rng, SeedableRng};
        let (w, h) = (161usize, 131usize);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let image = GreyImage::from_fn(w, h, |_, _| rng.gen::<f32>());
        let seg = Segmentation {
            width: w,
            height: h,
            labels: (0..w * h)
                .map(|i| (((i % w) / 37 + (i / w) / 29 * 3) % 7) as u32)
                .collect(),
            n_labels: 7,
        };
        for sigma in [0.0, 0.05] {
            let fast = region_contrast(&seg, &image, sigma);
            let f = CONTRAST_BLOCK;
            let (bw, bh) = (w / f, h / f);
            let block = |bx: usize, by: usize| -> f64 {
                let mut s = 0.0f64;
                for y in by * f..by * f + f {
                    for x in bx * f..bx * f + f {
                        s += image.get(x, y) as f64;
                    }
                }
                s / (f * f) as f64
            };
            let label = |bx: usize, by: usize| seg.labels[by * f * w + bx * f];
            let mut sum = vec![0.0f64; 7];
            let mut cnt = vec![0usize; 7];
            for by in 2..bh - 2 {
                for bx in 2..bw - 2 {
                    let r = label(bx, by);
                    let inside = label(bx - 2, by) == r
                        && label(bx + 2, by) == r
                        && label(bx, by - 2) == r
                        && label(bx, by + 2) == r;
                    if inside {
                        let gx = block(bx + 1, by) - block(bx - 1, by);
                        let gy = block(bx, by + 1) - block(bx, by - 1);
                        sum[r as usize] += gx * gx + gy * gy;
                        cnt[r as usize] += 1;
                    }
                }
            }
            let noise = 8.0 * sigma * sigma / 16.0;
            for r in 0..7 {
                let slow = (sum[r] / cnt[r].max(1) as f64 - noise).max(0.0);
                assert!(
                    (fast[r] - slow).abs() <= 1e-5 * slow.max(1e-3),
                    "region {r}, sigma {sigma}: {} vs {slow}",
                    fast[r]
                );
            }
            assert!(cnt.iter().filter(|&&c| c > 0).count() >= 3);
        }
    }

    /// Centroid of the right half-aperture by sampling the pupil on a fine grid.
    fn centroid_sampled(r2: f64, r1: f64, s: f64) -> f64 {
        let n = 1200;
        let lim = r1.max(r2) + s.abs();
        let (mut sx, mut c) = (0.0, 0.0);
        for j in 0..n {
            let y = -lim + 2.0 * lim * (j as f64 + 0.5) / n as f64;
            for i in 0..n / 2 {
                let x = lim * (i as f64 + 0.5) / (n / 2) as f64;
                if x * x + y * y <= r2 * r2 && x * x + (y - s) * (y - s) <= r1 * r1 {
                    sx += x;
                    c += 1.0;
                }
            }
        }
        if c == 0.0 {
            0.0
        } else {
            sx / c
        }
    }

    #[test]
    fn half_pupil_centroid_matches_sampling() {
        for &(r2, r1) in &[(1.0, 1.0), (1.0, 1.3), (1.2, 1.0)] {
            for &s in &[0.0, 0.2, -0.5, 0.9, 1.6] {
                let want = centroid_sampled(r2, r1, s);
                let got = half_pupil_centroid_m(r2, r1, s);
                assert!(
                    (got - want).abs() < 2e-3 * r2,
                    "r2 {r2} r1 {r1} s {s}: {got} vs {want}"
                );
            }
        }
        // Round stop: 4 R / (3 pi).
        let c = half_pupil_centroid_m(1.0, 1.0, 0.0);
        assert!((c - 4.0 / (3.0 * std::f64::consts::PI)).abs() < 1e-12);
    }
}
