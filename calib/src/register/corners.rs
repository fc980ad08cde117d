//! Checkerboard inner-corner candidates: the [`CornerDetector`] trait and the saddle detector for
//! photographs.
//!
//! # Saddle detector (photographs)
//! An inner corner of a checkerboard is a saddle of the (blurred) intensity: locally
//! `I ~ a x' y'` in axes along the two edges, so the Hessian determinant is `-a^2` there, while
//! along an edge one eigenvalue vanishes (determinant ~ 0), a marker dot is a blob (positive
//! determinant) and the outer L-corners of the board reach only ~1/16 of a saddle's response. The
//! detector flat-fields the image (divides by a smooth local brightness, which removes vignetting,
//! colour cast and global contrast), smooths it with a Gaussian of `sigma_px`, takes
//! `-det(Hessian)` by central differences, and keeps the local maxima within a window of radius
//! `2 sigma` whose response exceeds `rel_threshold` times the strongest one. Positions are
//! pixel-accurate; sub-pixel accuracy comes from [`super::subpix`] once the lattice spacing is
//! known. Spurious candidates are expected: the lattice stage rejects what does not fit a grid.

use super::gray::GrayF32;

/// A corner candidate: position `(x, y) = (col, row)` in pixels and a detector strength (larger is
/// stronger; only comparable within one image).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Candidate {
    pub x: f64,
    pub y: f64,
    pub strength: f64,
}

/// Something that finds checkerboard inner-corner candidates in an image.
pub trait CornerDetector {
    /// Candidates in no particular order (may include false ones).
    fn detect(&self, img: &GrayF32) -> Vec<Candidate>;
    /// Whether positions are already exact (digital patterns), so sub-pixel refinement must be
    /// skipped.
    fn exact(&self) -> bool {
        false
    }
}

/// Hessian-saddle detector for photographs of a checkerboard (see the module notes).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SaddleDetector {
    /// Gaussian scale in pixels; `None`: `max(2, min(width, height) / 200)`.
    pub sigma_px: Option<f64>,
    /// Radius of the flat-field box in pixels; `None`: `min(width, height) / 10`.
    pub flat_radius_px: Option<usize>,
    /// Keep maxima above this fraction of the strongest response.
    pub rel_threshold: f64,
}

impl Default for SaddleDetector {
    fn default() -> Self {
        Self {
            sigma_px: None,
            flat_radius_px: None,
            rel_threshold: 0.08,
        }
    }
}

impl SaddleDetector {
    /// The scale actually used for an image of `width x height`.
    pub fn sigma_for(&self, width: usize, height: usize) -> f64 {
        self.sigma_px
            .unwrap_or_else(|| (width.min(height) as f64 / 200.0).max(2.0))
    }

    /// The response map `-det(Hessian)` of the flat-fielded, smoothed image (positive at saddles).
    pub fn response(&self, img: &GrayF32) -> GrayF32 {
        let (w, h) = (img.width, img.height);
        let flat_r = self
            .flat_radius_px
            .unwrap_or_else(|| (w.min(h) / 10).max(4));
        let s = img.flat_field(flat_r).gaussian(self.sigma_for(w, h));
        let mut out = GrayF32::new(w, h, 0.0);
        for y in 1..h.saturating_sub(1) {
            for x in 1..w.saturating_sub(1) {
                let c = s.at(x, y);
                let ixx = s.at(x + 1, y) - 2.0 * c + s.at(x - 1, y);
                let iyy = s.at(x, y + 1) - 2.0 * c + s.at(x, y - 1);
                let ixy = 0.25
                    * (s.at(x + 1, y + 1) - s.at(x - 1, y + 1) - s.at(x + 1, y - 1)
                        + s.at(x - 1, y - 1));
                out.data[y * w + x] = ixy * ixy - ixx * iyy;
            }
        }
        out
    }
}

impl CornerDetector for SaddleDetector {
    fn detect(&self, img: &GrayF32) -> Vec<Candidate> {
        let (w, h) = (img.width, img.height);
        if w < 8 || h < 8 {
            return Vec::new();
        }
        let resp = self.response(img);
        let (_, max) = resp.min_max();
        if max <= 0.0 {
            return Vec::new();
        }
        let thr = max * self.rel_threshold as f32;
        let r = (2.0 * self.sigma_for(w, h)).ceil() as isize;
        let mut out = Vec::new();
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let v = resp.at(x, y);
                if v < thr {
                    continue;
                }
                let mut is_max = true;
                'win: for dy in -r..=r {
                    for dx in -r..=r {
                        if dx == 0 && dy == 0 {
                            continue;
                        }
                        let u = resp.at_clamped(x as isize + dx, y as isize + dy);
                        // Ties broken by raster order so a plateau yields one maximum.
                        if u > v || (u == v && (dy < 0 || (dy == 0 && dx < 0))) {
                            is_max = false;
                            break 'win;
                        }
                    }
                }
                if is_max {
                    out.push(Candidate {
                        x: x as f64,
                        y: y as f64,
                        strength: v as f64,
                    });
                }
            }
        }
        out
    }
}
