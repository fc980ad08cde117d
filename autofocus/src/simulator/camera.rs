//! The simulated camera: construction from a calibration, the padded working scene, focus-map
//! checks and the [`Camera`] implementation (noise per view, dual-pixel sum).

use super::config::{Border, SimConfig};
use super::noise::{apply_noise, NoiseModel};
use super::scene::Scene;
use crate::camera::{Camera, Capture};
use crate::conv::FftConvolver;
use crate::error::{out_of_range, AfError, Result};
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, PupilPart};
use svaf_calib::calibration::Calibration;

/// A simulated camera: a [`Scene`], a [`BlurKernel`] and the calibration's ramp-to-focus map.
pub struct SimulatedCamera<K: BlurKernel> {
    /// The scene.
    pub scene: Scene,
    /// The PSF model.
    pub kernel: K,
    /// Settings.
    pub config: SimConfig,
    pub(super) focus_offset_d: f64,
    pub(super) focus_gain_d_per_cpx: f64,
    pub(super) captures: usize,
    pub(super) fft: FftConvolver,
    /// The scene extended by `margin` pixels on every side (see [`Border`]).
    pub(super) work: Scene,
    pub(super) margin: usize,
    pub(super) scratch: std::sync::Mutex<Option<Scratch>>,
    /// The calibration's throughput per focus, when [`SimConfig::apply_throughput`] dims.
    pub(super) throughput_model: Option<crate::cdaf::ThroughputCorrection>,
}

/// Reusable layer colour, layer alpha and coverage buffers.
pub(super) type Scratch = (Vec<f32>, Vec<f32>, Vec<f32>);

/// Mirror index `i` (may be outside) into `0..n`, period `2n`.
fn mirror(i: i64, n: usize) -> usize {
    let n = n as i64;
    let p = i.rem_euclid(2 * n);
    (if p < n { p } else { 2 * n - 1 - p }) as usize
}

fn pad_reflect(img: &GreyImage, m: usize) -> GreyImage {
    let (w, h) = img.size();
    GreyImage::from_fn(w + 2 * m, h + 2 * m, |x, y| {
        img.get(
            mirror(x as i64 - m as i64, w),
            mirror(y as i64 - m as i64, h),
        )
    })
}

fn pad_replicate(img: &GreyImage, m: usize) -> GreyImage {
    let (w, h) = img.size();
    GreyImage::from_fn(w + 2 * m, h + 2 * m, |x, y| {
        let xx = (x as i64 - m as i64).clamp(0, w as i64 - 1) as usize;
        let yy = (y as i64 - m as i64).clamp(0, h as i64 - 1) as usize;
        img.get(xx, yy)
    })
}

impl<K: BlurKernel> std::fmt::Debug for SimulatedCamera<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimulatedCamera")
            .field("size", &self.scene.texture.size())
            .field("config", &self.config)
            .field("captures", &self.captures)
            .finish()
    }
}

impl<K: BlurKernel> SimulatedCamera<K> {
    /// A camera for `scene`, using `calib`'s focus offset and gain.
    ///
    /// Errors: [`AfError::NotIdentified`] if the calibration lacks the map,
    /// [`AfError::OutOfRange`] for scene depths outside `config.working_range_d`.
    pub fn new(scene: Scene, kernel: K, calib: &Calibration, config: SimConfig) -> Result<Self> {
        let focus_offset_d =
            calib
                .parameters
                .focus_offset_d
                .value()
                .ok_or_else(|| AfError::NotIdentified {
                    field: "focus_offset_d".into(),
                })?;
        let focus_gain_d_per_cpx =
            calib
                .parameters
                .focus_gain_d_per_cpx
                .value()
                .ok_or_else(|| AfError::NotIdentified {
                    field: "focus_gain_d_per_cpx".into(),
                })?;
        if focus_gain_d_per_cpx == 0.0 || !focus_gain_d_per_cpx.is_finite() {
            return Err(out_of_range(
                "focus_gain_d_per_cpx",
                "a finite non-zero gain",
                focus_gain_d_per_cpx,
            ));
        }
        for (name, v) in [
            ("depth_step_d", config.depth_step_d),
            ("focus_step_d", config.focus_step_d),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(out_of_range(name, "> 0", v));
            }
        }
        if !(config.vignetting_corner > 0.0 && config.vignetting_corner <= 1.0) {
            return Err(out_of_range(
                "vignetting_corner",
                "in (0, 1]",
                config.vignetting_corner,
            ));
        }
        if !(config.exposure_jitter >= 0.0 && config.exposure_jitter < 1.0) {
            return Err(out_of_range(
                "exposure_jitter",
                "in [0, 1)",
                config.exposure_jitter,
            ));
        }
        let (lo, hi) = config.working_range_d;
        scene.check_depth_range(lo, hi)?;
        let margin = match config.border {
            Border::Black => 0,
            Border::Reflect { max_margin_px } => {
                (kernel.blur_radius_px(hi - lo).ceil() as usize + 2).min(max_margin_px)
            }
        };
        let work = if margin == 0 {
            scene.clone()
        } else {
            Scene {
                texture: pad_reflect(&scene.texture, margin),
                depth_d: pad_reflect(&scene.depth_d, margin),
            }
        };
        let throughput_model = if config.apply_throughput {
            crate::cdaf::ThroughputCorrection::from_calibration(calib, (lo, hi)).ok()
        } else {
            None
        };
        Ok(Self {
            throughput_model,
            work,
            margin,
            scratch: std::sync::Mutex::new(None),
            scene,
            kernel,
            config,
            focus_offset_d,
            focus_gain_d_per_cpx,
            captures: 0,
            fft: FftConvolver::new(),
        })
    }

    /// Ramp (cycles per SLM pixel) that realises focus `focus_d`.
    pub fn ramp_for_focus(&self, focus_d: f64) -> f64 {
        (focus_d - self.focus_offset_d) / self.focus_gain_d_per_cpx
    }

    /// The noiseless image for `focus_map_d` seen through `part` of the pupil.
    pub fn render(&self, focus_map_d: &GreyImage, part: PupilPart) -> Result<GreyImage> {
        self.check_focus_map(focus_map_d)?;
        let m = self.margin;
        let focus_p = if m == 0 {
            focus_map_d.clone()
        } else {
            pad_replicate(focus_map_d, m)
        };
        let full = self.render_work(&focus_p, part)?;
        if m == 0 {
            return Ok(full);
        }
        let (w, h) = self.scene.texture.size();
        Ok(full.crop(m, m, w, h))
    }

    /// Multiply `img` by capture `index`'s exposure ([`SimConfig::exposure_jitter`]) and the
    /// vignetting field ([`SimConfig::vignetting_corner`]).
    fn illuminate(&self, img: &mut GreyImage, index: u64) {
        let (v, j) = (self.config.vignetting_corner, self.config.exposure_jitter);
        if v == 1.0 && j == 0.0 {
            return;
        }
        let exposure = if j > 0.0 {
            // splitmix64 of (seed, index) to a uniform in [-1, 1].
            let mut z = self.config.seed ^ index.wrapping_mul(0x9e37_79b9_7f4a_7c15);
            z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            1.0 + j * (2.0 * (z >> 11) as f64 / (1u64 << 53) as f64 - 1.0)
        } else {
            1.0
        };
        let (w, h) = img.size();
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let r2c = (cx * cx + cy * cy).max(1e-12);
        for (i, p) in img.data.iter_mut().enumerate() {
            let (x, y) = ((i % w) as f64 - cx, (i / w) as f64 - cy);
            let k = exposure * (1.0 - (1.0 - v) * (x * x + y * y) / r2c);
            *p = (*p as f64 * k) as f32;
        }
    }

    fn check_focus_map(&self, focus_map_d: &GreyImage) -> Result<()> {
        self.scene
            .texture
            .check_same_size(focus_map_d, "focus map vs sensor")?;
        let max = self.config.max_ramp_cycles_per_px;
        for &f in &focus_map_d.data {
            let nu = self.ramp_for_focus(f as f64);
            if !f.is_finite() || nu.abs() > max + 1e-9 {
                return Err(out_of_range(
                    "focus_map_d",
                    format!(
                        "finite focus with |ramp| <= {max} cycles/px ([{:.3}, {:.3}] D)",
                        self.focus_offset_d - max * self.focus_gain_d_per_cpx.abs(),
                        self.focus_offset_d + max * self.focus_gain_d_per_cpx.abs()
                    ),
                    format!("{f} D (ramp {nu:.4} cycles/px)"),
                ));
            }
        }
        Ok(())
    }
}

impl<K: BlurKernel> Camera for SimulatedCamera<K> {
    fn size(&self) -> (usize, usize) {
        self.scene.texture.size()
    }

    fn working_range_d(&self) -> (f64, f64) {
        self.config.working_range_d
    }

    fn capture(&mut self, focus_map_d: &GreyImage) -> Result<Capture> {
        let index = self.captures as u64;
        let seed = self.config.seed;
        let cap = if self.config.dual_pixel {
            let mut left = self.render(focus_map_d, PupilPart::Left)?;
            let mut right = self.render(focus_map_d, PupilPart::Right)?;
            self.illuminate(&mut left, index);
            self.illuminate(&mut right, index);
            if let Some(n) = &self.config.noise {
                let half = NoiseModel {
                    full_well_e: n.full_well_e * 0.5,
                    ..*n
                };
                // Views hold half the light each; scale to the half well, noise, scale back.
                for (img, s) in [(&mut left, 1u64), (&mut right, 2u64)] {
                    img.data.iter_mut().for_each(|v| *v *= 2.0);
                    apply_noise(img, &half, seed, index * 4 + s);
                    img.data.iter_mut().for_each(|v| *v *= 0.5);
                }
            }
            let image = GreyImage {
                width: left.width,
                height: left.height,
                data: left
                    .data
                    .iter()
                    .zip(&right.data)
                    .map(|(l, r)| l + r)
                    .collect(),
            };
            Capture {
                image,
                left: Some(left),
                right: Some(right),
                realised_focus_d: None,
            }
        } else {
            let mut image = self.render(focus_map_d, PupilPart::Full)?;
            self.illuminate(&mut image, index);
            if let Some(n) = &self.config.noise {
                apply_noise(&mut image, n, seed, index * 4);
            }
            Capture {
                image,
                left: None,
                right: None,
                realised_focus_d: None,
            }
        };
        self.captures += 1;
        Ok(cap)
    }

    fn captures(&self) -> usize {
        self.captures
    }

    /// The calibration's throughput model when the captures are dimmed by it.
    fn throughput_model(&self) -> Option<&crate::cdaf::ThroughputCorrection> {
        self.throughput_model.as_ref()
    }
}
