//! Running the loop: [`run`] on one scene until converged or out of captures, and [`track`] /
//! [`track_with_latency`] over the frames of a moving one.

use super::{flags, DisparityGain, PdafLoop, PdafParams, Status, Step};
use crate::camera::Camera;
use crate::error::{out_of_range, AfError, Result};
use crate::image::GreyImage;
use svaf_calib::pattern::Generator;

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
