//! A dual-pixel simulated camera: the layered simulator with its dual-pixel views switched on.
//!
//! Each view is rendered with its half-pupil kernel at unit sum (so layers occlude as in the
//! full image) and then halved: each view holds half the light and `left + right` is the full
//! image, as on a dual-pixel sensor. Noise: each view is one photodiode with half the full
//! well, seeded by `(seed, capture, view)`. A full-scale view value is 0.5; the image saturates
//! at 1. All of this lives in [`SimulatedCamera`] (`SimConfig::dual_pixel`); this type only
//! fixes that setting, so PDAF code cannot be handed a camera without views by mistake.
//!
//! Why unit sum for the alpha: blurred by the half kernel as it is (sum 0.5), occluders would
//! be half transparent and, with coverage normalisation, each view at full brightness; a test
//! in [`crate::simulator`] covers it (`docs/notes/simulator-destination-focus.md`).

use crate::camera::{Camera, Capture};
use crate::error::Result;
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, PupilPart};
use crate::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_calib::calibration::Calibration;

/// Dual-pixel camera over the layered simulator (see the module docs).
pub struct DualPixelCamera<K: BlurKernel> {
    /// The renderer, in dual-pixel mode.
    pub sim: SimulatedCamera<K>,
}

impl<K: BlurKernel> std::fmt::Debug for DualPixelCamera<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DualPixelCamera")
            .field("sim", &self.sim)
            .finish()
    }
}

impl<K: BlurKernel> DualPixelCamera<K> {
    /// A camera for `scene`; `config.noise` and `config.seed` set the detector (its
    /// `dual_pixel` setting is forced on).
    pub fn new(scene: Scene, kernel: K, calib: &Calibration, config: SimConfig) -> Result<Self> {
        let sim = SimulatedCamera::new(
            scene,
            kernel,
            calib,
            SimConfig {
                dual_pixel: true,
                ..config
            },
        )?;
        Ok(Self { sim })
    }

    /// The noiseless view (`Left`/`Right`: half the light; `Full`: the whole image).
    pub fn render(&self, focus_map_d: &GreyImage, part: PupilPart) -> Result<GreyImage> {
        self.sim.render(focus_map_d, part)
    }
}

impl DualPixelCamera<crate::geometric_kernel::GeometricKernel> {
    /// The prototype's dual-pixel camera on `scene`, as the PDAF studies use it: the geometric
    /// kernel of [`svaf_model::OpticsConfig::prototype`], its nominal calibration with the focus
    /// offset at 2 D, detector `noise` (`None`: noiseless) and `seed`; otherwise the default
    /// [`SimConfig`].
    ///
    /// Errors: as [`DualPixelCamera::new`].
    pub fn prototype(
        scene: Scene,
        noise: Option<crate::simulator::NoiseModel>,
        seed: u64,
    ) -> Result<Self> {
        let optics = svaf_model::OpticsConfig::prototype();
        Self::new(
            scene,
            crate::geometric_kernel::GeometricKernel::new(optics),
            &Calibration::nominal(optics, 2.0),
            SimConfig {
                noise,
                seed,
                ..SimConfig::default()
            },
        )
    }
}

impl<K: BlurKernel> Camera for DualPixelCamera<K> {
    fn size(&self) -> (usize, usize) {
        self.sim.size()
    }
    fn working_range_d(&self) -> (f64, f64) {
        self.sim.working_range_d()
    }
    fn capture(&mut self, focus_map_d: &GreyImage) -> Result<Capture> {
        self.sim.capture(focus_map_d)
    }
    fn captures(&self) -> usize {
        self.sim.captures()
    }
}
