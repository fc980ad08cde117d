//! Motion prediction while tracking ([`super::PdafParams::motion_prediction_gain`]): each
//! frame's focus leads its estimate by the predicted change where a pixel's estimate changed
//! the same way twice (motion in depth), a constant-velocity predictor.

use super::geometry::ROW_BLOCK;
use super::PdafParams;
use crate::image::GreyImage;
use rayon::prelude::*;

/// Tracking and the motion history ([`super::PdafLoop::set_tracking`]).
pub(super) struct Motion {
    /// Set by [`super::track`]: every update is a new frame (motion prediction applies).
    pub(super) tracking: bool,
    /// The last frame's estimate and its change from the one before (motion prediction).
    pub(super) last_estimate: Option<Vec<f32>>,
    pub(super) last_velocity: Option<Vec<f32>>,
}

impl Motion {
    pub(super) fn new() -> Self {
        Self {
            tracking: false,
            last_estimate: None,
            last_velocity: None,
        }
    }

    /// Move `focus_d` (this frame's estimate, `w x h`) on by the predicted change, clamped to
    /// `range`, and update the history; returns the estimate.
    pub(super) fn predict(
        &mut self,
        focus_d: &mut GreyImage,
        (w, h): (usize, usize),
        p: &PdafParams,
        range: (f64, f64),
    ) -> GreyImage {
        let now = focus_d.data.clone();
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
                let (lo, hi) = range;
                // Without a last change (the first frame after one) nothing repeats yet.
                let had_velocity = self.last_velocity.as_ref().is_some_and(|v| v.len() == n);
                if !had_velocity {
                    self.last_velocity = Some(vec![0.0; n]);
                }
                let vel = self.last_velocity.as_mut().expect("set above");
                let block = w * ROW_BLOCK;
                focus_d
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
        GreyImage {
            width: w,
            height: h,
            data: now,
        }
    }
}
