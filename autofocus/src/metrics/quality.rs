//! AF quality measures that a depth edge cannot dominate: the share of textured pixels with a
//! gross depth error, and the RMSE away from true-depth discontinuities (reported beside the
//! RMSE over all pixels and the all-in-focus PSNR against the image-optimal focus).
//!
//! *Textured*: a pixel whose relative local gradient energy
//! `E(p) = mean_W(|grad I|^2) / mean_W(I)^2` over the `(2 r + 1)^2` window `W` around `p`
//! (`r` = [`TEXTURE_WINDOW_R`], clipped at the border; `grad` central differences, replicated
//! borders) is at least [`TEXTURE_THRESHOLD`]: an RMS gradient of 3.2 % of the local mean per
//! pixel. Dividing by the mean squared makes the mask blind to brightness; detector noise of
//! 0.5 % of the signal gives `E` near `5e-5`, far below it. Depth is only observable where the
//! image has texture, so an error elsewhere says nothing about the loop.

use super::{away_from_depth_edges, box_mean, rmse, rmse_masked};
use crate::image::GreyImage;

/// Window half-width of the texture mask, pixels.
pub const TEXTURE_WINDOW_R: usize = 2;
/// Relative gradient energy at and above which a pixel counts as textured.
pub const TEXTURE_THRESHOLD: f64 = 1e-3;
/// An error above this is gross, dioptres.
pub const GROSS_ERROR_D: f64 = 0.25;
/// Neighbouring true depths further apart than this make a depth edge, dioptres.
pub const EDGE_JUMP_D: f32 = 0.1;
/// Pixels within this Chebyshev distance of a depth edge are left out of the edge-free RMSE.
pub const EDGE_BAND_PX: usize = 4;

/// The relative local gradient energy `E(p)` of `img` (see the module docs).
pub fn gradient_energy(img: &GreyImage, r: usize) -> Vec<f64> {
    let (w, h) = img.size();
    let at = |x: usize, y: usize| img.get(x, y) as f64;
    let g2: Vec<f64> = (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let gx = 0.5 * (at((x + 1).min(w - 1), y) - at(x.saturating_sub(1), y));
            let gy = 0.5 * (at(x, (y + 1).min(h - 1)) - at(x, y.saturating_sub(1)));
            gx * gx + gy * gy
        })
        .collect();
    let v: Vec<f64> = img.data.iter().map(|&v| v as f64).collect();
    let (eg, m) = (box_mean(&g2, w, h, r), box_mean(&v, w, h, r));
    eg.iter()
        .zip(&m)
        .map(|(e, m)| e / (m * m).max(1e-12))
        .collect()
}

/// Pixels of `img` whose [`gradient_energy`] is at least [`TEXTURE_THRESHOLD`].
pub fn textured_mask(img: &GreyImage) -> Vec<bool> {
    gradient_energy(img, TEXTURE_WINDOW_R)
        .iter()
        .map(|&e| e >= TEXTURE_THRESHOLD)
        .collect()
}

/// Share of the `mask` pixels (all when `None`) where `est` and `truth` differ by more than
/// `threshold_d`; 0 for an empty mask.
///
/// # Panics
/// If the sizes differ.
pub fn gross_error_share(
    est: &GreyImage,
    truth: &GreyImage,
    mask: Option<&[bool]>,
    threshold_d: f64,
) -> f64 {
    assert_eq!(est.size(), truth.size(), "gross_error_share sizes");
    let (mut bad, mut n) = (0usize, 0usize);
    for (i, (&a, &b)) in est.data.iter().zip(&truth.data).enumerate() {
        if mask.is_none_or(|m| m[i]) {
            n += 1;
            bad += usize::from(((a - b) as f64).abs() > threshold_d);
        }
    }
    bad as f64 / n.max(1) as f64
}

/// Depth quality of an estimate against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AfQuality {
    /// RMSE over all pixels, dioptres.
    pub rmse_d: f64,
    /// RMSE over pixels more than [`EDGE_BAND_PX`] from a true-depth edge, dioptres.
    pub rmse_away_from_edges_d: f64,
    /// Share of textured pixels off by more than [`GROSS_ERROR_D`].
    pub gross_error_share: f64,
    /// Share of the pixels that are textured.
    pub textured_share: f64,
}

impl AfQuality {
    /// The measures of `est` against `truth` (dioptres), textured pixels judged on `image`
    /// (the scene's texture when known, else the all-in-focus capture).
    ///
    /// # Panics
    /// If the sizes differ.
    pub fn of(est: &GreyImage, truth: &GreyImage, image: &GreyImage) -> Self {
        let tex = textured_mask(image);
        let away = away_from_depth_edges(truth, EDGE_JUMP_D, EDGE_BAND_PX);
        let n = tex.len().max(1) as f64;
        Self {
            rmse_d: rmse(est, truth),
            rmse_away_from_edges_d: rmse_masked(est, truth, Some(&away)),
            gross_error_share: gross_error_share(est, truth, Some(&tex), GROSS_ERROR_D),
            textured_share: tex.iter().filter(|&&t| t).count() as f64 / n,
        }
    }

    /// The measures as a JSON object (keys with units).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "rmse_d": self.rmse_d,
            "rmse_away_from_edges_d": self.rmse_away_from_edges_d,
            "edge_band_px": EDGE_BAND_PX,
            "gross_error_share": self.gross_error_share,
            "gross_error_threshold_d": GROSS_ERROR_D,
            "textured_share": self.textured_share,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive_energy(img: &GreyImage, r: usize) -> Vec<f64> {
        let (w, h) = img.size();
        let at = |x: i64, y: i64| {
            img.get(
                x.clamp(0, w as i64 - 1) as usize,
                y.clamp(0, h as i64 - 1) as usize,
            ) as f64
        };
        let mut out = Vec::new();
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let (mut e, mut m, mut n) = (0.0, 0.0, 0.0);
                for yy in (y - r as i64).max(0)..=(y + r as i64).min(h as i64 - 1) {
                    for xx in (x - r as i64).max(0)..=(x + r as i64).min(w as i64 - 1) {
                        let gx = (at(xx + 1, yy) - at(xx - 1, yy)) / 2.0;
                        let gy = (at(xx, yy + 1) - at(xx, yy - 1)) / 2.0;
                        e += gx * gx + gy * gy;
                        m += at(xx, yy);
                        n += 1.0;
                    }
                }
                out.push((e / n) / (m / n).powi(2));
            }
        }
        out
    }

    #[test]
    fn gradient_energy_matches_a_direct_sum_and_ignores_brightness() {
        // Textured left half, flat right half.
        let img = GreyImage::from_fn(19, 13, |x, y| {
            if x < 9 {
                0.4 + 0.2 * (((x * 7 + y * 3) % 5) as f32 / 4.0)
            } else {
                0.5
            }
        });
        let (a, b) = (gradient_energy(&img, 2), naive_energy(&img, 2));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 1e-9 * y.abs().max(1e-9), "{x} vs {y}");
        }
        let dim = GreyImage::from_fn(19, 13, |x, y| 0.3 * img.get(x, y));
        for (x, y) in gradient_energy(&dim, 2).iter().zip(&a) {
            assert!((x - y).abs() <= 1e-6 * y.max(1e-6));
        }
        let m = textured_mask(&img);
        assert!(m[6 * 19 + 3] && !m[6 * 19 + 16]);
    }

    #[test]
    fn gross_share_and_edge_free_rmse_match_direct_counts() {
        let (w, h) = (20, 10);
        let truth = GreyImage::from_fn(w, h, |x, _| if x < 10 { 1.0 } else { 3.0 });
        // Errors: 0.5 D in a column band next to the edge, 0.1 D elsewhere, 0.3 D at x = 0.
        let est = GreyImage::from_fn(w, h, |x, y| {
            truth.get(x, y)
                + match x {
                    8..=11 => 0.5,
                    0 => 0.3,
                    _ => 0.1,
                }
        });
        let mask: Vec<bool> = (0..w * h).map(|i| (i / w) % 2 == 0).collect();
        let naive_share = {
            let idx: Vec<usize> = (0..w * h).filter(|&i| mask[i]).collect();
            let bad = idx
                .iter()
                .filter(|&&i| (est.data[i] - truth.data[i]).abs() as f64 > 0.25)
                .count();
            bad as f64 / idx.len() as f64
        };
        let share = gross_error_share(&est, &truth, Some(&mask), 0.25);
        assert!((share - naive_share).abs() < 1e-12 && (share - 0.25).abs() < 1e-12);
        // Away from the edge (columns 9 | 10) by more than 2 px: columns 0..=6 and 13..=19.
        let away = away_from_depth_edges(&truth, EDGE_JUMP_D, 2);
        let (mut s, mut n) = (0.0f64, 0.0f64);
        for y in 0..h {
            for x in 0..w {
                // The edge pixels are columns 9 and 10; Chebyshev distance > 2 to both.
                if (x as i64 - 9).abs() > 2 && (x as i64 - 10).abs() > 2 {
                    assert!(away[y * w + x], "({x}, {y})");
                    s += ((est.get(x, y) - truth.get(x, y)) as f64).powi(2);
                    n += 1.0;
                } else {
                    assert!(!away[y * w + x], "({x}, {y})");
                }
            }
        }
        let q = rmse_masked(&est, &truth, Some(&away));
        assert!((q - (s / n).sqrt()).abs() < 1e-9, "{q}");
        // The whole-image RMSE is dominated by the band; the edge-free one is not.
        assert!(rmse(&est, &truth) > 1.5 * q);
    }
}
