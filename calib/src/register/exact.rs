//! Exact inner corners of a digital (not photographed) checkerboard image, such as the pattern
//! file shown on the SLM.
//!
//! A corner of a pixel-exact checkerboard is a 2x2 block `[a b; b a]` with `|a - b|` above half the
//! image's range: the corner then lies exactly at the shared pixel corner, `(x + 0.5, y + 0.5)` for
//! the block whose top-left pixel is `(x, y)` (pixel centres at integer coordinates). Anti-aliased
//! or scaled patterns do not give such blocks: use [`super::corners::SaddleDetector`] for those.
//! Rasterised convex marker dots never produce a diagonal 2x2 checker, so they add no candidates.

use super::corners::{Candidate, CornerDetector};
use super::gray::GrayF32;

/// Pixel-exact checkerboard corner finder for digital patterns.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ExactCheckerDetector;

impl CornerDetector for ExactCheckerDetector {
    fn detect(&self, img: &GrayF32) -> Vec<Candidate> {
        let (w, h) = (img.width, img.height);
        if w < 2 || h < 2 {
            return Vec::new();
        }
        let (lo, hi) = img.min_max();
        let tol = 0.5 * (hi - lo);
        if tol <= 0.0 {
            return Vec::new();
        }
        let mut out = Vec::new();
        for y in 0..h - 1 {
            let r0 = &img.data[y * w..(y + 1) * w];
            let r1 = &img.data[(y + 1) * w..(y + 2) * w];
            for x in 0..w - 1 {
                let (a, b, c, d) = (r0[x], r0[x + 1], r1[x], r1[x + 1]);
                if (a - b).abs() > tol && a == d && b == c {
                    out.push(Candidate {
                        x: x as f64 + 0.5,
                        y: y as f64 + 0.5,
                        strength: (a - b).abs() as f64,
                    });
                }
            }
        }
        out
    }

    fn exact(&self) -> bool {
        true
    }
}
