//! [`Generator`]: the validated inputs of both stages, and the per-frame entry point.

use super::{
    focus_to_increments_into, render, CameraSteps, ClipReport, FocusMap, PatternError, RampMap,
    RampMode, SlmGeometry, Warp,
};
use nalgebra::Matrix3;
use svaf_model::slm::PhaseLut;

/// Everything the generator needs, validated once; [`Generator::generate`] is the hot path.
#[derive(Debug, Clone)]
pub struct Generator {
    pub geom: SlmGeometry,
    pub warp: Warp,
    pub map: RampMap,
    pub range_d: (f64, f64),
    pub mode: RampMode,
    pub lut: PhaseLut,
    /// Phase step for SLM pixels that see no camera pixel.
    pub outside: u32,
}

impl Generator {
    /// Validate the homography against the camera and SLM sizes and the ramp map.
    pub fn new(
        geom: SlmGeometry,
        cam_to_slm: &Matrix3<f64>,
        camera_size: (usize, usize),
        map: RampMap,
        range_d: (f64, f64),
        mode: RampMode,
        lut: PhaseLut,
    ) -> Result<Self, PatternError> {
        map.validate()?;
        let warp = Warp::new(cam_to_slm, camera_size, &geom)?;
        Ok(Self {
            geom,
            warp,
            map,
            range_d,
            mode,
            lut,
            outside: 0,
        })
    }

    /// Focus map -> pattern (into `out`), with the clip report.
    pub fn generate(
        &self,
        focus: &FocusMap,
        strict: bool,
        out: &mut [u8],
    ) -> Result<ClipReport, PatternError> {
        let mut scratch = CameraSteps {
            width: 0,
            height: 0,
            steps: Vec::new(),
        };
        self.generate_with(focus, strict, &mut scratch, out)
    }

    /// [`Generator::generate`] with a reusable camera-steps buffer (the per-frame path).
    pub fn generate_with(
        &self,
        focus: &FocusMap,
        strict: bool,
        scratch: &mut CameraSteps,
        out: &mut [u8],
    ) -> Result<ClipReport, PatternError> {
        let rep =
            focus_to_increments_into(focus, &self.map, self.range_d, self.mode, strict, scratch)?;
        render(
            &self.geom,
            &self.warp,
            scratch,
            self.outside,
            &self.lut,
            out,
        )?;
        Ok(rep)
    }
}
