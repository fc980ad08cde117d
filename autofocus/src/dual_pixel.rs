//! A dual-pixel simulated camera whose half-pupil views composite occlusions correctly.
//!
//! # Why not `SimConfig::dual_pixel` (history: the simulator is fixed the same way now)
//! The layered simulator blurred each layer's colour *and* its alpha with the view's kernel. A
//! half-pupil kernel carries half the light (it sums to 0.5), so a view's layer alpha is 0.5
//! inside an opaque object: the background then shows through a foreground object at half
//! strength, and the coverage normalisation (default on) divides the 0.5 away, so each view
//! comes out at the *full* image level. `SimulatedCamera::capture` then doubles it for the
//! half-well noise and clips everything above half scale (measured: on a texture in
//! 0.1..0.9 the views were pinned at 0.5 over most of the field, which made a third of the
//! regions unusable for disparity).
//!
//! # What this camera does
//! It renders each view with the half-pupil kernel rescaled to sum 1 ([`WholeHalf`]: the shape
//! of the half aperture, the energy of a whole one), so layers occlude as they should, then
//! halves it: each view holds half the light and `left + right` is the full image, as on a
//! dual-pixel sensor. Noise: each view is one photodiode with half the full well (the same
//! electrons as `SimulatedCamera`'s dual-pixel path), seeded by `(seed, capture, view)`.
//! A full-scale view value is 0.5; the image saturates at 1.

use crate::camera::{Camera, Capture};
use crate::error::Result;
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, Kernel, PupilPart};
use crate::simulator::{apply_noise, NoiseModel, Scene, SimConfig, SimulatedCamera};
use svaf_calib::calibration::Calibration;

/// A kernel whose half-pupil views are rescaled to the energy of the full aperture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WholeHalf<K: BlurKernel>(pub K);

impl<K: BlurKernel> BlurKernel for WholeHalf<K> {
    fn kernel(&self, defocus_d: f64, ramp_cycles_per_px: f64, part: PupilPart) -> Kernel {
        let mut k = self.0.kernel(defocus_d, ramp_cycles_per_px, part);
        if part != PupilPart::Full {
            let full = self
                .0
                .kernel(defocus_d, ramp_cycles_per_px, PupilPart::Full)
                .sum();
            let s = k.sum();
            if s > 0.0 && full > 0.0 {
                let f = (full / s) as f32;
                k.data.iter_mut().for_each(|v| *v *= f);
            }
        }
        k
    }
    fn blur_radius_px(&self, defocus_d: f64) -> f64 {
        self.0.blur_radius_px(defocus_d)
    }
    fn throughput(&self, ramp_cycles_per_px: f64) -> f64 {
        self.0.throughput(ramp_cycles_per_px)
    }
}

/// Dual-pixel camera over the layered simulator (see the module docs).
pub struct DualPixelCamera<K: BlurKernel> {
    /// The renderer (its own `dual_pixel` and `noise` settings are not used).
    pub sim: SimulatedCamera<WholeHalf<K>>,
    /// Detector noise of the whole pixel (each view gets half the well).
    pub noise: Option<NoiseModel>,
    seed: u64,
    captures: usize,
}

impl<K: BlurKernel> std::fmt::Debug for DualPixelCamera<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DualPixelCamera")
            .field("sim", &self.sim)
            .field("noise", &self.noise)
            .field("captures", &self.captures)
            .finish()
    }
}

impl<K: BlurKernel> DualPixelCamera<K> {
    /// A camera for `scene`; `config.noise` and `config.seed` set the detector.
    pub fn new(scene: Scene, kernel: K, calib: &Calibration, config: SimConfig) -> Result<Self> {
        let noise = config.noise;
        let seed = config.seed;
        let sim = SimulatedCamera::new(
            scene,
            WholeHalf(kernel),
            calib,
            SimConfig {
                noise: None,
                dual_pixel: false,
                ..config
            },
        )?;
        Ok(Self {
            sim,
            noise,
            seed,
            captures: 0,
        })
    }

    /// The noiseless view (`Left`/`Right`: half the light; `Full`: the whole image).
    pub fn render(&self, focus_map_d: &GreyImage, part: PupilPart) -> Result<GreyImage> {
        // The simulator's half-pupil views hold half the light themselves (since its
        // dual-pixel fix); the kernel here already sums to one.
        self.sim.render(focus_map_d, part)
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
        let index = self.captures as u64;
        let mut views = Vec::with_capacity(2);
        for (part, s) in [(PupilPart::Left, 1u64), (PupilPart::Right, 2u64)] {
            // At the photodiode's own full scale (the simulator returns half the light).
            let mut img = self.sim.render(focus_map_d, part)?;
            img.data.iter_mut().for_each(|v| *v *= 2.0);
            if let Some(n) = &self.noise {
                let half = NoiseModel {
                    full_well_e: n.full_well_e * 0.5,
                    ..*n
                };
                apply_noise(&mut img, &half, self.seed, index * 4 + s);
            }
            img.data.iter_mut().for_each(|v| *v *= 0.5);
            views.push(img);
        }
        let right = views.pop().expect("two views");
        let left = views.pop().expect("two views");
        let image = GreyImage {
            width: left.width,
            height: left.height,
            data: left
                .data
                .iter()
                .zip(&right.data)
                .map(|(a, b)| a + b)
                .collect(),
        };
        self.captures += 1;
        Ok(Capture {
            image,
            left: Some(left),
            right: Some(right),
            realised_focus_d: None,
        })
    }
    fn captures(&self) -> usize {
        self.captures
    }
}
