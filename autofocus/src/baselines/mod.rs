//! All-in-focus baselines the spatially-varying autofocus is compared with (`svaf-calib
//! evaluate` section 1, `docs/evaluation.md`),
//! one per file behind [`AllInFocusMethod`].
//!
//! | method | file | photos | what |
//! | --- | --- | --- | --- |
//! | [`FocalStack`] | `focal_stack.rs` | N | N uniform-focus captures at the centres of N equal bins of the working range, merged per pixel by a local focus measure |
//! | [`FocalSweep`] | `focal_sweep.rs` | 1 | one exposure while the focus sweeps the working range (the mean of the swept images, noise added once), then Wiener deconvolution with the sweep's mean kernel |
//! | [`SmallAperture`] | `small_aperture.rs` | 1 | the stop closed down to f/N: blur shrinks with the stop radius, the photon budget with its area, and diffraction grows with N |
//!
//! The depth baseline [`SuperpixelArgmax`] (`superpixel_argmax.rs`) is the naive per-superpixel
//! argmax of the brightness-normalised Tenengrad over uniform captures, which CDAF must beat.
//!
//! Every method runs on a [`Setup`]: the scene, the optical figures, the calibration (its
//! ramp-to-focus map) and the simulator settings (noise model and seed), so that all methods
//! see the same scene through the same simulated camera ([`Setup::camera`], geometric kernel).
//! The oracle all-in-focus image ([`Setup::oracle`]) is the noiseless capture focused at every
//! pixel's true depth.
//!
//! Photon budget: every capture of every method has the same exposure (full scale =
//! `noise.full_well_e` electrons at the rest aperture). A focal sweep spreads that one exposure
//! over its sweep; the small aperture collects `(R2'/R2)^2` of the light and is amplified back
//! to the same brightness (so its noise is higher).

pub mod focal_stack;
pub mod focal_sweep;
pub mod small_aperture;
pub mod superpixel_argmax;

pub use focal_stack::FocalStack;
pub use focal_sweep::FocalSweep;
pub use small_aperture::SmallAperture;
pub use superpixel_argmax::SuperpixelArgmax;

use crate::error::Result;
use crate::geometric_kernel::GeometricKernel;
use crate::image::GreyImage;
use crate::kernel::PupilPart;
use crate::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// What every method runs on.
#[derive(Debug, Clone)]
pub struct Setup {
    /// The scene (texture and true depth).
    pub scene: Scene,
    /// Optical figures (the rest aperture).
    pub optics: OpticsConfig,
    /// Ramp-to-focus map of the simulated camera.
    pub calib: Calibration,
    /// Simulator settings (noise, seed, working range).
    pub config: SimConfig,
}

impl Setup {
    /// The simulated camera with the geometric kernel at the rest aperture.
    pub fn camera(&self) -> Result<SimulatedCamera<GeometricKernel>> {
        SimulatedCamera::new(
            self.scene.clone(),
            GeometricKernel::new(self.optics),
            &self.calib,
            self.config,
        )
    }

    /// The oracle all-in-focus image: noiseless, focused at every pixel's true depth.
    pub fn oracle(&self) -> Result<GreyImage> {
        let cam = self.camera()?;
        cam.render(&self.scene.depth_d, PupilPart::Full)
    }
}

/// Result of one method.
#[derive(Debug, Clone)]
pub struct AifResult {
    /// The all-in-focus estimate.
    pub all_in_focus: GreyImage,
    /// Photos taken.
    pub captures: usize,
    /// Depth estimate, when the method gives one (dioptres).
    pub depth_d: Option<GreyImage>,
}

/// A method that produces an all-in-focus image of a [`Setup`]'s scene.
pub trait AllInFocusMethod: Send + Sync {
    /// Label for tables and charts (includes the setting, e.g. `focal stack N=5`).
    fn name(&self) -> String;
    /// Family name (`focal stack`, ...), shared by the settings of one method.
    fn family(&self) -> &'static str;
    /// Run on `setup`.
    fn run(&self, setup: &Setup) -> Result<AifResult>;
}

/// `n` focus positions at the centres of `n` equal bins of `[lo, hi]`.
pub fn bin_centres(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| lo + (i as f64 + 0.5) * (hi - lo) / n as f64)
        .collect()
}
