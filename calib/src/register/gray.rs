//! A small single-channel f32 image and the filters registration needs (no I/O).
//!
//! Pixel centres sit at integer coordinates: pixel `(x, y) = (col, row)` covers
//! `[x - 0.5, x + 0.5) x [y - 0.5, y + 0.5)`. Samples outside the image clamp to the border.

/// Row-major single-channel image, `data[y * width + x]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GrayF32 {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl GrayF32 {
    /// A constant image.
    pub fn new(width: usize, height: usize, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Mean of the colour channels, scaled to `[0, 1]` (colour casts only rescale a channel, so the
    /// mean keeps the pattern's edges whatever the cast).
    pub fn from_image(img: &image::DynamicImage) -> Self {
        let rgb = img.to_rgb32f();
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let data = rgb
            .pixels()
            .map(|p| (p.0[0] + p.0[1] + p.0[2]) / 3.0)
            .collect();
        Self {
            width: w,
            height: h,
            data,
        }
    }

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Clamped integer access.
    #[inline]
    pub fn at_clamped(&self, x: isize, y: isize) -> f32 {
        let xc = x.clamp(0, self.width as isize - 1) as usize;
        let yc = y.clamp(0, self.height as isize - 1) as usize;
        self.data[yc * self.width + xc]
    }

    /// Bilinear sample at real coordinates (clamped to the border).
    pub fn bilinear(&self, x: f64, y: f64) -> f32 {
        let x0 = x.floor();
        let y0 = y.floor();
        let fx = (x - x0) as f32;
        let fy = (y - y0) as f32;
        let (xi, yi) = (x0 as isize, y0 as isize);
        let a = self.at_clamped(xi, yi);
        let b = self.at_clamped(xi + 1, yi);
        let c = self.at_clamped(xi, yi + 1);
        let d = self.at_clamped(xi + 1, yi + 1);
        (a * (1.0 - fx) + b * fx) * (1.0 - fy) + (c * (1.0 - fx) + d * fx) * fy
    }

    /// Separable Gaussian blur with standard deviation `sigma_px` (kernel radius `3 sigma`).
    pub fn gaussian(&self, sigma_px: f64) -> Self {
        if sigma_px <= 0.0 {
            return self.clone();
        }
        let r = (3.0 * sigma_px).ceil() as isize;
        let mut k: Vec<f32> = (-r..=r)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma_px * sigma_px)).exp() as f32)
            .collect();
        let s: f32 = k.iter().sum();
        k.iter_mut().for_each(|v| *v /= s);
        let (w, h) = (self.width, self.height);
        let mut tmp = vec![0.0f32; w * h];
        for y in 0..h {
            let row = &self.data[y * w..(y + 1) * w];
            for x in 0..w {
                let mut acc = 0.0;
                for (j, kv) in k.iter().enumerate() {
                    let xx = (x as isize + j as isize - r).clamp(0, w as isize - 1) as usize;
                    acc += kv * row[xx];
                }
                tmp[y * w + x] = acc;
            }
        }
        let mut out = vec![0.0f32; w * h];
        for y in 0..h {
            for (j, kv) in k.iter().enumerate() {
                let yy = (y as isize + j as isize - r).clamp(0, h as isize - 1) as usize;
                let src = &tmp[yy * w..(yy + 1) * w];
                let dst = &mut out[y * w..(y + 1) * w];
                for x in 0..w {
                    dst[x] += kv * src[x];
                }
            }
        }
        Self {
            width: w,
            height: h,
            data: out,
        }
    }

    /// Box mean over a `(2 r + 1)^2` window (clamped at the border), via an integral image.
    pub fn box_mean(&self, r: usize) -> Self {
        let (w, h) = (self.width, self.height);
        let mut integral = vec![0.0f64; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut row = 0.0f64;
            for x in 0..w {
                row += self.data[y * w + x] as f64;
                integral[(y + 1) * (w + 1) + x + 1] = integral[y * (w + 1) + x + 1] + row;
            }
        }
        let mut out = vec![0.0f32; w * h];
        for y in 0..h {
            let y0 = y.saturating_sub(r);
            let y1 = (y + r + 1).min(h);
            for x in 0..w {
                let x0 = x.saturating_sub(r);
                let x1 = (x + r + 1).min(w);
                let s = integral[y1 * (w + 1) + x1]
                    - integral[y0 * (w + 1) + x1]
                    - integral[y1 * (w + 1) + x0]
                    + integral[y0 * (w + 1) + x0];
                out[y * w + x] = (s / ((y1 - y0) * (x1 - x0)) as f64) as f32;
            }
        }
        Self {
            width: w,
            height: h,
            data: out,
        }
    }

    /// Divide by a smooth estimate of the local brightness (a box mean of radius `r`, applied
    /// twice): removes vignetting and a global contrast scale. The result is about 1 on average.
    pub fn flat_field(&self, r: usize) -> Self {
        let bg = self.box_mean(r).box_mean(r);
        let floor = bg.data.iter().cloned().fold(0.0f32, f32::max) * 1e-3 + 1e-6;
        let data = self
            .data
            .iter()
            .zip(&bg.data)
            .map(|(v, b)| v / b.max(floor))
            .collect();
        Self {
            width: self.width,
            height: self.height,
            data,
        }
    }

    /// Minimum and maximum value.
    pub fn min_max(&self) -> (f32, f32) {
        self.data
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_preserves_constant_and_mean_of_impulse() {
        let mut g = GrayF32::new(31, 21, 0.0);
        g.data[10 * 31 + 15] = 1.0;
        let b = g.gaussian(2.0);
        let s: f32 = b.data.iter().sum();
        assert!((s - 1.0).abs() < 1e-4);
        let c = GrayF32::new(9, 9, 0.7).gaussian(1.5);
        assert!(c.data.iter().all(|v| (v - 0.7).abs() < 1e-5));
    }

    #[test]
    fn box_mean_matches_brute_force() {
        let g = GrayF32 {
            width: 13,
            height: 7,
            data: (0..91).map(|i| ((i * 37) % 11) as f32).collect(),
        };
        let b = g.box_mean(2);
        for y in 0..7usize {
            for x in 0..13usize {
                let (mut s, mut n) = (0.0, 0.0);
                for yy in y.saturating_sub(2)..(y + 3).min(7) {
                    for xx in x.saturating_sub(2)..(x + 3).min(13) {
                        s += g.at(xx, yy);
                        n += 1.0;
                    }
                }
                assert!((b.at(x, y) - s / n).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn bilinear_interpolates() {
        let g = GrayF32 {
            width: 2,
            height: 2,
            data: vec![0.0, 1.0, 2.0, 3.0],
        };
        assert!((g.bilinear(0.5, 0.5) - 1.5).abs() < 1e-6);
        assert!((g.bilinear(1.0, 0.0) - 1.0).abs() < 1e-6);
    }
}
