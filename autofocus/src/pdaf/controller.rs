//! The loop controller ([`PdafLoop`]): its state, the checks of its settings, and the update
//! of one capture, which runs the stages in order: regions and their disparities
//! ([`super::geometry`], [`super::quadrants`], [`super::parents`]), the update rules
//! ([`super::update`]), the probes ([`super::edge_probe`]), the motion prediction
//! ([`super::motion`]) and the SLM pattern ([`super::pattern`]).

use super::edge_probe::EdgeProbeState;
use super::geometry::RegionState;
use super::motion::Motion;
use super::pattern::SlmPattern;
use super::quadrants::QuadrantState;
use super::update::TextureProbe;
use super::{DisparityGain, FocalSurface, PdafParams, StageTimes, Step};
use crate::camera::{Camera, Capture};
use crate::disparity::{self, DisparityEstimator, DisparityParams, RegionDisparity};
use crate::error::{out_of_range, AfError, Result};
use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use std::sync::Arc;
use std::time::Instant;
use svaf_calib::pattern::Generator;

#[cfg(doc)]
use super::track;
#[cfg(doc)]
use crate::regions;

/// The loop state: the focus map and what the next step needs, grouped by the stage that
/// reads and writes it.
pub struct PdafLoop {
    /// Settings.
    pub params: PdafParams,
    /// The model's disparity gain.
    pub gain: DisparityGain,
    /// Current focus map (dioptres per camera pixel).
    pub focus_d: GreyImage,
    pub(super) range: (f64, f64),
    pub(super) estimator: Arc<dyn DisparityEstimator>,
    /// The last update per pixel (the oscillation test of the update rules).
    pub(super) prev_update: Vec<f32>,
    /// The SLM pattern written every step, when a generator is attached.
    pub(super) pattern: Option<SlmPattern>,
    /// Kept regions, coarse parents and the last step's regions.
    pub(super) regions: RegionState,
    /// The uniform foci tried when nothing was measurable, and the start.
    pub(super) texture: TextureProbe,
    /// The edge probe's schedule and the probe the next capture answers.
    pub(super) edge: EdgeProbeState,
    /// Tracking and the motion history.
    pub(super) motion: Motion,
    /// The quadrant estimate's scratch and cut.
    pub(super) quadrants: QuadrantState,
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
    /// Errors: an empty range, a start focus outside it, or non-positive settings.
    pub fn new(
        size: (usize, usize),
        range_d: (f64, f64),
        gain: DisparityGain,
        mut params: PdafParams,
    ) -> Result<Self> {
        let estimator: Arc<dyn DisparityEstimator> = params.estimator.build().into();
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
            regions: RegionState::new(),
            texture: TextureProbe::new(start),
            edge: EdgeProbeState::new(),
            motion: Motion::new(),
            quadrants: QuadrantState::new(),
        })
    }

    /// Also write an SLM pattern every step (its camera size must be the loop's).
    pub fn with_pattern(mut self, generator: Generator) -> Self {
        self.pattern = Some(SlmPattern::new(generator));
        self
    }

    /// The last SLM pattern written (8-bit, SLM row-major), if a generator is attached.
    pub fn pattern(&self) -> Option<&[u8]> {
        self.pattern.as_ref().map(|p| p.buf.as_slice())
    }

    /// The regions kept for the next captures, if any.
    pub fn regions(&self) -> Option<&Segmentation> {
        self.regions.kept.as_ref().map(|r| &*r.0)
    }

    /// The regions the last step estimated (kept or not).
    pub fn last_regions(&self) -> Option<&Segmentation> {
        self.regions.last.as_deref()
    }

    /// Drop the kept regions only: the next update segments its capture anew at the full
    /// superpixel count and keeps the coarse parents, as [`track`] does after a frame whose
    /// update exceeded the lag tolerance (the scene moved).
    pub fn resegment_next(&mut self) {
        self.regions.kept = None;
    }

    /// Treat the following updates as frames of a moving scene (`true`, what [`track`] sets for
    /// its frames) or as repeated captures of one scene (`false`, the default). Frames get the
    /// motion prediction ([`PdafParams::motion_prediction_gain`]) and no edge probe (a moving
    /// scene confounds its contrast comparison). Either way the motion history is cleared. For
    /// a caller that drives its own camera frame by frame instead of through [`track`].
    pub fn set_tracking(&mut self, on: bool) {
        self.motion.tracking = on;
        (self.motion.last_estimate, self.motion.last_velocity) = (None, None);
        if on {
            self.edge.pending = None;
        }
    }

    /// Forget the kept regions: the next step segments its capture anew (a scene change).
    pub fn reset_regions(&mut self) {
        self.regions.reset();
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

    /// The capture's dual-pixel views, checked against the focus map; the focus map becomes
    /// the focus the camera realised, when it reports one.
    fn views_of<'c>(&mut self, cap: &'c Capture) -> Result<(&'c GreyImage, &'c GreyImage)> {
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
        Ok((left, right))
    }

    /// The update; the step's `image` is left empty for the caller to fill.
    fn update_inner(&mut self, cap: &Capture) -> Result<Step> {
        let (left, right) = self.views_of(cap)?;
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
            self.regions.kept.clone()
        };
        // Quadrant estimates for the measured slope (`FocalSurface::Quadrants`), on kept regions.
        let (seg, geo, est, n_super, quadrants, t1, t2) = match kept {
            Some((seg, n_super, geo)) => {
                let t1 = Instant::now();
                let est =
                    self.estimator
                        .estimate_with(left, right, &seg, self.seams().as_ref(), &dp)?;
                let quadrants = if p.surface == FocalSurface::Quadrants && !self.motion.tracking {
                    Some(self.quadrant_estimates(left, right, &seg, &geo, &est, &dp, sigma)?)
                } else {
                    None
                };
                (seg, geo, est, n_super, quadrants, t1, Instant::now())
            }
            None => {
                let (seg, geo, est, n_super, t1, t2) =
                    self.segment_anew(&cap.image, left, right, &dp)?;
                (seg, geo, est, n_super, None, t1, t2)
            }
        };
        // Unconfident regions: their coarse parents' estimates on the same capture.
        let fallback = self.fallback_for(&seg, &geo, &est, left, right, &cap.image, &dp)?;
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
        let pending = self.edge.pending.take();
        let schedule = self.edge_probe_due(&seg, pending.is_none());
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
        if out.confident_fraction == 0.0 {
            probed = self.probe_untried_focus(&mut out);
        }
        self.edge.updates += 1;
        let mut edge_probed = false;
        if !probed {
            if let Some(pr) = pending.filter(|pr| Arc::ptr_eq(&pr.seg, &seg)) {
                // This capture was the probe: keep the regions that grew sharper.
                self.answer_edge_probe(&pr, &seg, &cap.image, sigma, &mut out.flags);
            } else if schedule {
                edge_probed = self.set_up_edge_probe(&seg, &geo, &cap.image, sigma);
            }
        }
        // Motion prediction (tracking only): the estimate is kept for the step and the next
        // frame; the focus the pattern shows is moved on by the predicted change.
        let estimate = if self.motion.tracking && p.motion_prediction_gain > 0.0 && !probed {
            Some(
                self.motion
                    .predict(&mut self.focus_d, (w, h), &p, self.range),
            )
        } else {
            None
        };
        let t4 = Instant::now();
        if let Some(pattern) = &mut self.pattern {
            pattern.write(&mut self.focus_d, (w, h))?;
        }
        let t5 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        let n_regions = seg.n_labels;
        self.regions.last = Some(seg.clone());
        Ok(Step {
            captures: 0,
            depth_d: estimate.unwrap_or_else(|| self.focus_d.clone()),
            regions: seg,
            region_confidence: out.confidence,
            region_flags: out.flags,
            image: GreyImage {
                width: 0,
                height: 0,
                data: Vec::new(),
            },
            rms_update_d: out.rms_update_d,
            confident_fraction: out.confident_fraction,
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
    pub(super) fn seams(&self) -> Option<disparity::FocusSeams<'_>> {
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
    pub(super) fn refer_to_mean_focus(
        &self,
        f: &[f64],
        est: &[RegionDisparity],
    ) -> Vec<RegionDisparity> {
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
}

/// Noise sigma of one view (Immerkaer), from the central quarter of a large image.
fn noise_of(view: &GreyImage) -> f64 {
    let (w, h) = view.size();
    if w * h > 256 * 256 {
        crate::cdaf::estimate_noise_sigma_in(view, w / 4, h / 4, w / 2, h / 2)
    } else {
        crate::cdaf::estimate_noise_sigma(view)
    }
}
