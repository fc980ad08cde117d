//! The naive depth baseline CDAF is judged against: uniform captures at given foci, SLIC
//! superpixels on their mean, and per superpixel the focus whose capture maximises the
//! brightness-normalised Tenengrad `T / m^2` (`T` the superpixel's mean squared Sobel gradient,
//! `m` its mean intensity), so a capture that is brighter or darker as a whole, or in part,
//! does not win for that. No search, no confidence, no fill: what an argmax over a focal stack
//! gives.

use crate::camera::Camera;
use crate::error::{out_of_range, Result};
use crate::focus::{FocusMeasure, Tenengrad};
use crate::image::GreyImage;
use crate::superpixel::{Segmentation, Slic};

/// The baseline's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SuperpixelArgmax {
    /// SLIC superpixels requested.
    pub n_segments: usize,
    /// SLIC compactness.
    pub compactness: f32,
}

impl Default for SuperpixelArgmax {
    fn default() -> Self {
        Self {
            n_segments: 200,
            compactness: Slic::default().compactness,
        }
    }
}

/// What [`SuperpixelArgmax::run`] returns.
#[derive(Debug, Clone)]
pub struct ArgmaxDepth {
    /// The chosen focus per pixel, dioptres.
    pub depth_d: GreyImage,
    /// The superpixels the choice was made on.
    pub segmentation: Segmentation,
    /// Captures taken (one per focus).
    pub captures: usize,
}

/// `n` foci evenly spaced over `range` (both ends included; the middle for `n = 1`).
pub fn even_foci(range: (f64, f64), n: usize) -> Vec<f64> {
    match n {
        0 => Vec::new(),
        1 => vec![0.5 * (range.0 + range.1)],
        _ => (0..n)
            .map(|k| range.0 + (range.1 - range.0) * k as f64 / (n - 1) as f64)
            .collect(),
    }
}

impl SuperpixelArgmax {
    /// Capture `cam` at every focus of `foci_d` (uniform maps) and pick each superpixel's best.
    ///
    /// Errors: no foci or a non-finite one ([`crate::AfError::OutOfRange`]); camera errors.
    pub fn run<C: Camera + ?Sized>(&self, cam: &mut C, foci_d: &[f64]) -> Result<ArgmaxDepth> {
        if foci_d.is_empty() || foci_d.iter().any(|f| !f.is_finite()) {
            return Err(out_of_range(
                "foci_d",
                "at least one finite focus (dioptres)",
                format!("{foci_d:?}"),
            ));
        }
        let (w, h) = cam.size();
        let start = cam.captures();
        let mut images = Vec::with_capacity(foci_d.len());
        for &f in foci_d {
            images.push(cam.capture(&GreyImage::filled(w, h, f as f32))?.image);
        }
        let mut mean = GreyImage::filled(w, h, 0.0);
        for img in &images {
            mean.data
                .iter_mut()
                .zip(&img.data)
                .for_each(|(m, v)| *m += v);
        }
        let k = 1.0 / images.len() as f32;
        mean.data.iter_mut().for_each(|m| *m *= k);
        let seg = Slic {
            n_segments: self.n_segments,
            compactness: self.compactness,
            ..Slic::default()
        }
        .segment_grey(&mean);
        let best = best_per_region(&images, &seg);
        let values: Vec<f32> = best.iter().map(|&i| foci_d[i] as f32).collect();
        Ok(ArgmaxDepth {
            depth_d: GreyImage::from_vec(w, h, seg.paint(&values))?,
            segmentation: seg,
            captures: cam.captures() - start,
        })
    }
}

/// Per region of `seg`, the index of the image with the largest `T / m^2` (ties to the first).
pub fn best_per_region(images: &[GreyImage], seg: &Segmentation) -> Vec<usize> {
    let sizes = seg.sizes();
    let mut best = vec![(f64::NEG_INFINITY, 0usize); seg.n_labels];
    for (k, img) in images.iter().enumerate() {
        let t = Tenengrad.region_scores(img, seg);
        let mut sum = vec![0.0f64; seg.n_labels];
        for (&l, &v) in seg.labels.iter().zip(&img.data) {
            sum[l as usize] += v as f64;
        }
        for l in 0..seg.n_labels {
            let m = sum[l] / sizes[l].max(1) as f64;
            let score = t[l] / (m * m).max(1e-12);
            if score > best[l].0 {
                best[l] = (score, k);
            }
        }
    }
    best.iter().map(|b| b.1).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::replay::ReplayCamera;
    use std::path::Path;

    #[test]
    fn brightness_does_not_move_the_argmax_and_the_step_is_found() {
        // Two regions; the sharp capture of each is dimmed to a third, the blurred one not.
        let (w, h) = (32, 16);
        let seg = Segmentation::compact((0..w * h).map(|i| u32::from(i % w >= 16)).collect(), w, h);
        let tex = crate::scenes::texture(w, h, 3);
        let blur = GreyImage::from_fn(w, h, |x, y| {
            let xs = [x.saturating_sub(1), x, (x + 1).min(w - 1)];
            xs.iter().map(|&xx| tex.get(xx, y)).sum::<f32>() / 3.0
        });
        let a = GreyImage::from_fn(w, h, |x, y| {
            if x < 16 {
                0.3 * tex.get(x, y)
            } else {
                blur.get(x, y)
            }
        });
        let b = GreyImage::from_fn(w, h, |x, y| {
            if x < 16 {
                blur.get(x, y)
            } else {
                0.3 * tex.get(x, y)
            }
        });
        assert_eq!(best_per_region(&[a.clone(), b.clone()], &seg), vec![0, 1]);
        // Unnormalised Tenengrad prefers the brighter blurred capture somewhere.
        let t = |img: &GreyImage| Tenengrad.region_scores(img, &seg);
        assert!(t(&a)[0] < t(&b)[0] || t(&b)[1] < t(&a)[1]);
        // On the shipped focal stack (left half 1 D, right half 3 D).
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/replay_step_edge");
        let mut cam = ReplayCamera::open(&dir).unwrap();
        let foci: Vec<f64> = cam.stack.iter().map(|s| s.0).collect();
        let out = SuperpixelArgmax {
            n_segments: 24,
            ..Default::default()
        }
        .run(&mut cam, &foci)
        .unwrap();
        assert_eq!(out.captures, foci.len());
        assert!((out.depth_d.get(6, 24) - 1.0).abs() < 0.3);
        assert!((out.depth_d.get(58, 24) - 3.0).abs() < 0.3);
        assert_eq!(even_foci((0.0, 4.0), 5), vec![0.0, 1.0, 2.0, 3.0, 4.0]);
        assert!(SuperpixelArgmax::default().run(&mut cam, &[]).is_err());
    }
}
