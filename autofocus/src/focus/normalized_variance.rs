//! Normalised variance (Groen, Young and Ligthart 1985): `var(I) / mean(I)` over the region, a
//! statistics-based measure that needs no derivative and is insensitive to a brightness scale
//! common to numerator and denominator (vignetting, throughput), up to the square root of it.

use super::{region_moments, FocusMeasure};
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// Intensity variance divided by the mean intensity.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct NormalizedVariance;

impl FocusMeasure for NormalizedVariance {
    fn name(&self) -> &'static str {
        "normalized-variance"
    }

    fn brightness_exponent(&self) -> i32 {
        1
    }

    fn region_scores(&self, img: &GreyImage, seg: &Segmentation) -> Vec<f64> {
        region_moments(&img.data, seg)
            .iter()
            .map(|m| {
                if m[2] > 0.0 {
                    let mean = m[0] / m[2];
                    let var = (m[1] / m[2] - mean * mean).max(0.0);
                    var / mean.max(1e-9)
                } else {
                    0.0
                }
            })
            .collect()
    }

    fn region_score_naive(&self, img: &GreyImage, seg: &Segmentation, label: u32) -> f64 {
        let v: Vec<f64> = img
            .data
            .iter()
            .zip(&seg.labels)
            .filter(|(_, &l)| l == label)
            .map(|(&p, _)| p as f64)
            .collect();
        if v.is_empty() {
            return 0.0;
        }
        let m = v.iter().sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64;
        var / m.max(1e-9)
    }
}
