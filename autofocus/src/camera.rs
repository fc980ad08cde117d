//! The camera abstraction the autofocus loops run against.
//!
//! A [`Camera`] takes a *focus map*: the focus (dioptres) each sensor pixel should see, as the SLM
//! would realise it through its local ramps (the SLM pattern stage turns such maps into phase
//! patterns). It returns a [`Capture`] and counts captures, since the number of photos is the
//! cost the autofocus loops are judged by. Implementations: [`crate::simulator::SimulatedCamera`]
//! (a scene plus the optical model) and [`crate::replay::ReplayCamera`] (a folder of real or
//! pre-rendered captures); [`MisregisteredCamera`] wraps one with a mis-registered SLM (a test
//! camera).

use crate::error::Result;
use crate::image::GreyImage;

/// One exposure.
#[derive(Debug, Clone, PartialEq)]
pub struct Capture {
    /// Grey linear image in [0, 1] (`(x, y) = (col, row)`).
    pub image: GreyImage,
    /// Dual-pixel left view (half pupil x < 0), when the camera provides it.
    pub left: Option<GreyImage>,
    /// Dual-pixel right view (half pupil x > 0), when the camera provides it.
    pub right: Option<GreyImage>,
    /// The focus (dioptres) each pixel was actually captured at, when the camera knows it
    /// differs from the request (a replay of uniform-focus captures returns the nearest one);
    /// `None`: as requested. The PDAF loop measures disparity from this focus.
    pub realised_focus_d: Option<GreyImage>,
}

/// A camera whose focus can be set per pixel.
pub trait Camera {
    /// Sensor size `(width, height)` in pixels.
    fn size(&self) -> (usize, usize);

    /// Focus range `(near_limit_low_d, high_d)` the camera can realise, in dioptres; the
    /// autofocus search runs over it.
    fn working_range_d(&self) -> (f64, f64);

    /// Expose once with `focus_map_d` (dioptres per pixel, sensor size). Counts one capture.
    ///
    /// Errors: [`crate::AfError::SizeMismatch`] if the map is not the sensor size,
    /// [`crate::AfError::OutOfRange`] if a focus cannot be realised (non-finite, or a ramp beyond
    /// the SLM's limit).
    fn capture(&mut self, focus_map_d: &GreyImage) -> Result<Capture>;

    /// Number of captures taken so far.
    fn captures(&self) -> usize;

    /// The lens's throughput per focus from the camera's calibration, when the camera knows it
    /// and its captures carry it; CDAF then divides every captured pixel by it
    /// ([`crate::cdaf::CdafParams::throughput`]). Default `None`.
    fn throughput_model(&self) -> Option<&crate::cdaf::ThroughputCorrection> {
        None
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
    fn throughput_model(&self) -> Option<&crate::cdaf::ThroughputCorrection> {
        self.inner.throughput_model()
    }
}
