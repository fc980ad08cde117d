//! Variance of the Laplacian (Pech-Pacheco et al. 2000): the region variance of the
//! 4-neighbour Laplacian `[0 1 0; 1 -4 1; 0 1 0]`, replicated borders.

use super::{px, region_moments, response_map, FocusMeasure};
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// Variance of the Laplacian response over the region.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct VarianceOfLaplacian;

#[inline]
fn lap(img: &GreyImage, x: i64, y: i64) -> f32 {
    px(img, x - 1, y) + px(img, x + 1, y) + px(img, x, y - 1) + px(img, x, y + 1)
        - 4.0 * px(img, x, y)
}

impl FocusMeasure for VarianceOfLaplacian {
    fn name(&self) -> &'static str {
        "laplacian"
    }

    fn region_scores(&self, img: &GreyImage, seg: &Segmentation) -> Vec<f64> {
        let r = response_map(img, lap);
        region_moments(&r, seg)
            .iter()
            .map(|m| {
                if m[2] > 0.0 {
                    let mean = m[0] / m[2];
                    (m[1] / m[2] - mean * mean).max(0.0)
                } else {
                    0.0
                }
            })
            .collect()
    }

    fn region_score_naive(&self, img: &GreyImage, seg: &Segmentation, label: u32) -> f64 {
        let mut v = Vec::new();
        for y in 0..img.height as i64 {
            for x in 0..img.width as i64 {
                if seg.labels[(y * img.width as i64 + x) as usize] == label {
                    let c = px(img, x, y) as f64;
                    v.push(
                        px(img, x - 1, y) as f64
                            + px(img, x + 1, y) as f64
                            + px(img, x, y - 1) as f64
                            + px(img, x, y + 1) as f64
                            - 4.0 * c,
                    );
                }
            }
        }
        if v.is_empty() {
            return 0.0;
        }
        let m = v.iter().sum::<f64>() / v.len() as f64;
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64
    }
}
