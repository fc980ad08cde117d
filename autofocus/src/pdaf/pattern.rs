//! The SLM pattern written from the focus map after every update (optional
//! [`svaf_calib::pattern::Generator`], [`super::PdafLoop::with_pattern`]).

use crate::error::{out_of_range, Result};
use crate::image::GreyImage;
use svaf_calib::pattern::{CameraSteps, FocusMap, Generator};

/// A generator with its scratch and its last pattern.
pub(super) struct SlmPattern {
    generator: Generator,
    scratch: CameraSteps,
    /// The last pattern written (8-bit, SLM row-major).
    pub(super) buf: Vec<u8>,
}

impl SlmPattern {
    pub(super) fn new(generator: Generator) -> Self {
        let n = generator.geom.width * generator.geom.height;
        Self {
            generator,
            scratch: CameraSteps {
                width: 0,
                height: 0,
                steps: Vec::new(),
            },
            buf: vec![0u8; n],
        }
    }

    /// Write the pattern of `focus_d` (`w x h`).
    pub(super) fn write(&mut self, focus_d: &mut GreyImage, (w, h): (usize, usize)) -> Result<()> {
        // The focus map is lent to the generator (moved, not copied) and given back.
        let fm = FocusMap {
            width: w,
            height: h,
            dioptres: std::mem::take(&mut focus_d.data),
        };
        let r = self
            .generator
            .generate_with(&fm, false, &mut self.scratch, &mut self.buf);
        focus_d.data = fm.dioptres;
        r.map_err(|e| out_of_range("SLM pattern", "a pattern for the focus map", e.to_string()))?;
        Ok(())
    }
}
