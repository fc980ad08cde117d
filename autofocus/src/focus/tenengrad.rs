//! Tenengrad (Tenenbaum 1970): mean over the region of `Gx^2 + Gy^2`, Sobel 3x3, replicated
//! borders. Scales with contrast squared.

use super::{px, region_moments, response_map, FocusMeasure};
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// Mean squared Sobel gradient magnitude.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tenengrad;

#[inline]
fn sobel2(img: &GreyImage, x: i64, y: i64) -> f32 {
    let p = |dx: i64, dy: i64| px(img, x + dx, y + dy);
    let gx = (p(1, -1) + 2.0 * p(1, 0) + p(1, 1)) - (p(-1, -1) + 2.0 * p(-1, 0) + p(-1, 1));
    let gy = (p(-1, 1) + 2.0 * p(0, 1) + p(1, 1)) - (p(-1, -1) + 2.0 * p(0, -1) + p(1, -1));
    gx * gx + gy * gy
}

impl FocusMeasure for Tenengrad {
    fn name(&self) -> &'static str {
        "tenengrad"
    }

    fn region_scores(&self, img: &GreyImage, seg: &Segmentation) -> Vec<f64> {
        let r = response_map(img, sobel2);
        region_moments(&r, seg)
            .iter()
            .map(|m| if m[2] > 0.0 { m[0] / m[2] } else { 0.0 })
            .collect()
    }

    fn region_score_naive(&self, img: &GreyImage, seg: &Segmentation, label: u32) -> f64 {
        let (mut s, mut n) = (0.0f64, 0.0f64);
        for y in 0..img.height {
            for x in 0..img.width {
                if seg.labels[y * img.width + x] != label {
                    continue;
                }
                let mut gx = 0.0f64;
                let mut gy = 0.0f64;
                let kx = [[-1.0, 0.0, 1.0], [-2.0, 0.0, 2.0], [-1.0, 0.0, 1.0]];
                for (j, row) in kx.iter().enumerate() {
                    for (i, &k) in row.iter().enumerate() {
                        let (dx, dy) = (i as i64 - 1, j as i64 - 1);
                        gx += k * px(img, x as i64 + dx, y as i64 + dy) as f64;
                        // Sobel y is the transpose.
                        gy += k * px(img, x as i64 + dy, y as i64 + dx) as f64;
                    }
                }
                s += gx * gx + gy * gy;
                n += 1.0;
            }
        }
        if n > 0.0 {
            s / n
        } else {
            0.0
        }
    }
}
