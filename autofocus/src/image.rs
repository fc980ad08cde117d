//! A minimal grey image: row-major `f32`, `(x, y) = (col, row)`, `data[y * width + x]`.
//!
//! Values are linear intensities (0 = black, 1 = full scale) unless a function says otherwise.

use crate::error::{AfError, Result};
use rayon::prelude::*;
use std::borrow::Cow;
use std::path::Path;

/// Row-major single-channel `f32` image. `(x, y) = (col, row)`; pixel (x, y) is `data[y * width + x]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GreyImage {
    /// Number of columns.
    pub width: usize,
    /// Number of rows.
    pub height: usize,
    /// `width * height` values, row by row.
    pub data: Vec<f32>,
}

impl GreyImage {
    /// An image filled with `value`.
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        Self {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// An image from a function of `(x, y) = (col, row)`.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> f32) -> Self {
        let mut data = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                data.push(f(x, y));
            }
        }
        Self {
            width,
            height,
            data,
        }
    }

    /// Rows `0, step, 2 step, ..` (`height.div_ceil(step)` rows): borrowed for `step <= 1`,
    /// else copied ([`GreyImage::every_nth_row_into`]).
    pub fn every_nth_row(&self, step: usize) -> Cow<'_, GreyImage> {
        self.rows_view(step, Self::every_nth_row_into)
    }

    /// [`GreyImage::every_nth_row`] into `out` (resized; its buffer reused), for any
    /// `step >= 1` (rows in parallel).
    pub fn every_nth_row_into(&self, step: usize, out: &mut GreyImage) {
        let (w, s) = (self.width, step.max(1));
        out.resize_for(w, self.height.div_ceil(s));
        out.data
            .par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(j, row)| row.copy_from_slice(&self.data[j * s * w..][..w]));
    }

    /// Means of `step` consecutive rows: row `j` is the mean of rows `j step ..
    /// min((j + 1) step, height)` (`height.div_ceil(step)` rows; the last one averages what is
    /// left). Borrowed for `step <= 1`, else computed ([`GreyImage::row_means_into`]). Unlike
    /// [`GreyImage::every_nth_row`] it keeps every row's photons: independent pixel noise falls
    /// by `sqrt(step)`.
    pub fn row_means(&self, step: usize) -> Cow<'_, GreyImage> {
        self.rows_view(step, Self::row_means_into)
    }

    /// The image itself for `step <= 1`, else `into(self, step, out)` into a new image.
    fn rows_view(&self, step: usize, into: fn(&Self, usize, &mut Self)) -> Cow<'_, GreyImage> {
        if step <= 1 {
            return Cow::Borrowed(self);
        }
        let mut out = GreyImage::filled(0, 0, 0.0);
        into(self, step, &mut out);
        Cow::Owned(out)
    }

    /// [`GreyImage::row_means`] into `out` (resized; its buffer reused, which a real-time
    /// loop wants: a fresh 2.5 MB buffer per frame costs its page faults), for any
    /// `step >= 1` (rows in parallel).
    pub fn row_means_into(&self, step: usize, out: &mut GreyImage) {
        let (w, h, s) = (self.width, self.height, step.max(1));
        out.resize_for(w, h.div_ceil(s));
        out.data
            .par_chunks_mut(w.max(1))
            .enumerate()
            .for_each(|(j, row)| {
                let rows = j * s..((j + 1) * s).min(h);
                let src = |y: usize| &self.data[y * w..][..w];
                match rows.len() {
                    1 => row.copy_from_slice(src(rows.start)),
                    2 => {
                        // One pass for the default step.
                        let (a, b) = (src(rows.start), src(rows.start + 1));
                        for ((o, &x), &y) in row.iter_mut().zip(a).zip(b) {
                            *o = 0.5 * (x + y);
                        }
                    }
                    n => {
                        row.copy_from_slice(src(rows.start));
                        for y in rows.start + 1..rows.end {
                            for (o, &v) in row.iter_mut().zip(src(y)) {
                                *o += v;
                            }
                        }
                        let scale = 1.0 / n as f32;
                        row.iter_mut().for_each(|o| *o *= scale);
                    }
                }
            });
    }

    /// `w x h`, the buffer reused (contents unspecified until written).
    fn resize_for(&mut self, w: usize, h: usize) {
        self.width = w;
        self.height = h;
        self.data.resize(w * h, 0.0);
    }

    /// Wrap a buffer; errors if its length is not `width * height`.
    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        if data.len() != width * height {
            return Err(AfError::SizeMismatch {
                what: "image buffer".into(),
                expected: format!("{} values ({width}x{height})", width * height),
                got: format!("{} values", data.len()),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Pixel at `(x, y) = (col, row)`.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Mutable pixel at `(x, y) = (col, row)`.
    #[inline]
    pub fn get_mut(&mut self, x: usize, y: usize) -> &mut f32 {
        &mut self.data[y * self.width + x]
    }

    /// `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }

    /// Check that `other` has the same size; `what` names it in the error.
    pub fn check_same_size(&self, other: &GreyImage, what: &str) -> Result<()> {
        if self.size() != other.size() {
            return Err(AfError::SizeMismatch {
                what: what.to_string(),
                expected: format!("{}x{}", self.width, self.height),
                got: format!("{}x{}", other.width, other.height),
            });
        }
        Ok(())
    }

    /// Sub-image `[x0, x0 + w) x [y0, y0 + h)`.
    pub fn crop(&self, x0: usize, y0: usize, w: usize, h: usize) -> GreyImage {
        GreyImage::from_fn(w, h, |x, y| self.get(x0 + x, y0 + y))
    }

    /// Mean value.
    pub fn mean(&self) -> f64 {
        self.data.iter().map(|&v| v as f64).sum::<f64>() / self.data.len().max(1) as f64
    }

    /// Convert to an 8-bit grey image (values clamped to [0, 1]).
    pub fn to_luma8(&self) -> image::GrayImage {
        image::GrayImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            let v = self.get(x as usize, y as usize).clamp(0.0, 1.0);
            image::Luma([(v * 255.0).round() as u8])
        })
    }
}

/// sRGB transfer function (8-bit code / 255) to linear intensity.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear intensity to the sRGB transfer function (0..1).
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

/// Load any image file as linear grey (Rec. 709 luma of the linearised sRGB channels).
///
/// Errors: [`AfError::Io`] / [`AfError::Image`] naming `path`.
pub fn load_linear_grey(path: &Path) -> Result<GreyImage> {
    let img = open(path)?;
    use image::ColorType::*;
    match img.color() {
        L8 | La8 | Rgb8 | Rgba8 => Ok(rgb_to_linear_grey(&img.to_rgb8())),
        _ => {
            // 16-bit or float: keep the precision.
            let f = img.to_rgb32f();
            let (w, h) = (f.width() as usize, f.height() as usize);
            let data = f
                .as_raw()
                .chunks_exact(3)
                .map(|p| {
                    0.2126 * srgb_to_linear(p[0])
                        + 0.7152 * srgb_to_linear(p[1])
                        + 0.0722 * srgb_to_linear(p[2])
                })
                .collect();
            GreyImage::from_vec(w, h, data)
        }
    }
}

fn open(path: &Path) -> Result<image::DynamicImage> {
    if !path.exists() {
        return Err(AfError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "file not found"),
        });
    }
    if path.is_dir() {
        return Err(AfError::Io {
            path: path.to_path_buf(),
            source: std::io::Error::other("is a directory, not an image file"),
        });
    }
    image::open(path).map_err(|source| AfError::Image {
        path: path.to_path_buf(),
        source,
    })
}

/// Load an image file as 8-bit RGB.
pub fn load_rgb8(path: &Path) -> Result<image::RgbImage> {
    Ok(open(path)?.to_rgb8())
}

/// Linearise an 8-bit sRGB image and take its Rec. 709 luma.
pub fn rgb_to_linear_grey(rgb: &image::RgbImage) -> GreyImage {
    let lut: Vec<f32> = (0..256).map(|v| srgb_to_linear(v as f32 / 255.0)).collect();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let raw = rgb.as_raw();
    let data = raw
        .chunks_exact(3)
        .map(|p| {
            0.2126 * lut[p[0] as usize] + 0.7152 * lut[p[1] as usize] + 0.0722 * lut[p[2] as usize]
        })
        .collect();
    GreyImage {
        width: w,
        height: h,
        data,
    }
}
/// Sum of `v` in f64, in 8 independent lanes (so it vectorises and no add waits on the last),
/// the lanes then added pairwise: the sequential sum up to f64 rounding.
#[inline]
pub(crate) fn sum_lanes(v: &[f32]) -> f64 {
    let mut acc = [0.0f64; 8];
    let mut it = v.chunks_exact(8);
    for c in &mut it {
        for (a, &x) in acc.iter_mut().zip(c) {
            *a += x as f64;
        }
    }
    for (a, &x) in acc.iter_mut().zip(it.remainder()) {
        *a += x as f64;
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]))
}

/// `(min, max)` of `v` (`(f32::MAX, f32::MIN)` when empty), in 8 lanes.
#[inline]
pub(crate) fn min_max_lanes(v: &[f32]) -> (f32, f32) {
    let (mut mn, mut mx) = ([f32::MAX; 8], [f32::MIN; 8]);
    let mut it = v.chunks_exact(8);
    for c in &mut it {
        for k in 0..8 {
            mn[k] = mn[k].min(c[k]);
            mx[k] = mx[k].max(c[k]);
        }
    }
    for (k, &x) in it.remainder().iter().enumerate() {
        mn[k] = mn[k].min(x);
        mx[k] = mx[k].max(x);
    }
    (
        mn.iter().fold(f32::MAX, |a, &b| a.min(b)),
        mx.iter().fold(f32::MIN, |a, &b| a.max(b)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_means_average_each_block_of_rows_and_the_last_partial_one() {
        // Against the formula in f64, for even and odd heights; step 1 is the image itself.
        let img = GreyImage::from_fn(5, 7, |x, y| ((10 * y + x) as f32).sqrt());
        assert!(matches!(img.row_means(1), Cow::Borrowed(_)));
        for step in [2usize, 3, 7, 9] {
            let m = img.row_means(step);
            assert_eq!((m.width, m.height), (5, 7usize.div_ceil(step)));
            for j in 0..m.height {
                let rows: Vec<usize> = (j * step..((j + 1) * step).min(7)).collect();
                for x in 0..5 {
                    let want =
                        rows.iter().map(|&y| img.get(x, y) as f64).sum::<f64>() / rows.len() as f64;
                    let got = m.data[j * 5 + x] as f64;
                    assert!((got - want).abs() < 1e-6, "step {step} row {j} col {x}");
                }
            }
        }
    }

    #[test]
    fn every_nth_row_keeps_rows_zero_step_two_step() {
        // Against the pixel formula, for even and odd heights; step 1 is the image itself.
        let img = GreyImage::from_fn(5, 7, |x, y| (10 * y + x) as f32);
        assert!(matches!(img.every_nth_row(1), Cow::Borrowed(_)));
        for step in [2usize, 3, 7, 9] {
            let s = img.every_nth_row(step);
            assert_eq!((s.width, s.height), (5, 7usize.div_ceil(step)));
            for j in 0..s.height {
                for x in 0..5 {
                    assert_eq!(s.data[j * 5 + x], (10 * j * step + x) as f32, "step {step}");
                }
            }
        }
    }
}
