//! Synthetic captures of an SLM pattern through a known homography, for tests and demos.
//!
//! Each camera pixel averages `supersample^2` point samples of the pattern (nearest SLM pixel at
//! `H(q)`, `0` off the SLM), then the capture is blurred (Gaussian), contrast-compressed and
//! optionally inverted, vignetted (brightness `1 - vignetting * (r / r_corner)^2`), colour-cast
//! (per-channel gains), given Gaussian noise (fixed seed) and optionally JPEG-compressed.

use super::gray::GrayF32;
use super::homography::apply;
use image::{DynamicImage, RgbImage};
use nalgebra::Matrix3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Parameters of a synthetic capture.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthCapture {
    pub width: usize,
    pub height: usize,
    /// Camera pixel -> SLM pixel.
    pub h_cam_to_slm: Matrix3<f64>,
    pub supersample: usize,
    pub blur_sigma_px: f64,
    /// Output levels for pattern 0 and 1 (before vignetting and gains), in [0, 1].
    pub levels: (f32, f32),
    /// Fractional brightness loss at the image corners.
    pub vignetting: f32,
    pub gains: [f32; 3],
    /// Noise standard deviation in [0, 1] units.
    pub noise_sigma: f32,
    pub jpeg_quality: Option<u8>,
    pub seed: u64,
}

impl SynthCapture {
    /// A hard case modelled on the real capture: 1224x1024, mirrored and slightly perspective,
    /// blur 3 px, contrast 0.55..0.8 inverted, 45 % vignetting, a magenta cast, noise 1 %, JPEG 85.
    pub fn prototype_like(h_cam_to_slm: Matrix3<f64>, seed: u64) -> Self {
        Self {
            width: 1224,
            height: 1024,
            h_cam_to_slm,
            supersample: 3,
            blur_sigma_px: 3.0,
            levels: (0.8, 0.55),
            vignetting: 0.45,
            gains: [0.9, 0.7, 0.85],
            noise_sigma: 0.01,
            jpeg_quality: Some(85),
            seed,
        }
    }

    /// Render the capture of `pattern` (values in [0, 1]).
    pub fn render(&self, pattern: &GrayF32) -> DynamicImage {
        let (w, h, n) = (self.width, self.height, self.supersample.max(1));
        let mut g = GrayF32::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                let mut s = 0.0f32;
                for sy in 0..n {
                    for sx in 0..n {
                        let ox = (sx as f64 + 0.5) / n as f64 - 0.5;
                        let oy = (sy as f64 + 0.5) / n as f64 - 0.5;
                        let (u, v) = apply(&self.h_cam_to_slm, x as f64 + ox, y as f64 + oy);
                        let (ui, vi) = (u.round(), v.round());
                        if ui >= 0.0
                            && vi >= 0.0
                            && (ui as usize) < pattern.width
                            && (vi as usize) < pattern.height
                        {
                            s += pattern.at(ui as usize, vi as usize);
                        }
                    }
                }
                g.data[y * w + x] = s / (n * n) as f32;
            }
        }
        let g = g.gaussian(self.blur_sigma_px);
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let noise = Normal::new(0.0f32, self.noise_sigma.max(1e-12)).unwrap();
        let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
        let rc2 = cx * cx + cy * cy;
        let mut img = RgbImage::new(w as u32, h as u32);
        for y in 0..h {
            for x in 0..w {
                let v = g.at(x, y);
                let lvl = self.levels.0 + (self.levels.1 - self.levels.0) * v;
                let r2 = (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2);
                let vig = 1.0 - self.vignetting * r2 / rc2;
                let mut px = [0u8; 3];
                for c in 0..3 {
                    let val = lvl * vig * self.gains[c]
                        + if self.noise_sigma > 0.0 {
                            noise.sample(&mut rng)
                        } else {
                            0.0
                        };
                    px[c] = (val * 255.0).round().clamp(0.0, 255.0) as u8;
                }
                img.put_pixel(x as u32, y as u32, image::Rgb(px));
            }
        }
        match self.jpeg_quality {
            None => DynamicImage::ImageRgb8(img),
            Some(q) => {
                let mut buf = Vec::new();
                let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, q);
                img.write_with_encoder(enc)
                    .expect("in-memory JPEG encoding");
                image::load_from_memory(&buf).expect("decoding our own JPEG")
            }
        }
    }
}
