//! The Lab planes in rows padded to whole vectors, as the tile assignment reads them.

use super::lab::{lab_chunk, tables, LabImage};
use rayon::prelude::*;

/// Vector width the padded rows are laid out for (16 f32 lanes: AVX-512; AVX2 does two halves).
pub(super) const LANES: usize = 16;

/// The Lab planes with every row padded to `stride` (a multiple of [`LANES`], at least
/// `LANES` more than the width), so that a centre's window rounded up to whole vectors stays
/// inside its row; padding lanes and lanes past the window are masked by `x < x1`.
pub(super) struct Padded {
    pub(super) width: usize,
    pub(super) height: usize,
    pub(super) stride: usize,
    pub(super) l: Vec<f32>,
    pub(super) a: Vec<f32>,
    pub(super) b: Vec<f32>,
    /// `xs[x] = x` over the whole stride.
    pub(super) xs: Vec<f32>,
    pub(super) grey: bool,
}

impl Padded {
    /// Row stride for width `w`.
    pub(super) fn stride(w: usize) -> usize {
        w.div_ceil(LANES) * LANES + LANES
    }

    /// CIELAB of an 8-bit sRGB image, computed into the padded rows (the same conversion as
    /// [`LabImage::from_rgb8`], so the same values as `Padded::new` of it; tested).
    pub(super) fn from_rgb8(rgb: &image::RgbImage) -> Self {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        let stride = Self::stride(w);
        let t = tables();
        // Zeroed allocations: the padding lanes stay 0.
        let mut l = vec![0.0f32; stride * h];
        let mut a = vec![0.0f32; stride * h];
        let mut b = vec![0.0f32; stride * h];
        let raw = rgb.as_raw();
        const ROWS: usize = 8;
        if w > 0 {
            l.par_chunks_mut(ROWS * stride)
                .zip(a.par_chunks_mut(ROWS * stride))
                .zip(b.par_chunks_mut(ROWS * stride))
                .enumerate()
                .for_each(|(ci, ((l, a), b))| {
                    let rows = l.len() / stride;
                    for r in 0..rows {
                        let y = ci * ROWS + r;
                        let o = r * stride;
                        lab_chunk(
                            &raw[y * w * 3..(y + 1) * w * 3],
                            &mut l[o..o + w],
                            &mut a[o..o + w],
                            &mut b[o..o + w],
                            t,
                        );
                    }
                });
        }
        Self {
            width: w,
            height: h,
            stride,
            l,
            a,
            b,
            xs: (0..stride).map(|x| x as f32).collect(),
            grey: false,
        }
    }

    /// `(l, a, b)` of pixel `(x, y)`.
    pub(super) fn px(&self, x: usize, y: usize) -> (f32, f32, f32) {
        let i = y * self.stride + x;
        if self.grey {
            (self.l[i], 0.0, 0.0)
        } else {
            (self.l[i], self.a[i], self.b[i])
        }
    }

    /// The planes of `lab`, padded.
    pub(super) fn new(lab: &LabImage) -> Self {
        let (w, h) = (lab.width, lab.height);
        let stride = Self::stride(w);
        let pad = |src: &[f32]| -> Vec<f32> {
            let mut v = vec![0.0f32; stride * h];
            v.par_chunks_mut(stride)
                .zip(src.par_chunks(w.max(1)))
                .for_each(|(d, s)| d[..w].copy_from_slice(s));
            v
        };
        let (a, b) = if lab.grey {
            (Vec::new(), Vec::new())
        } else {
            (pad(&lab.a), pad(&lab.b))
        };
        Self {
            width: w,
            height: h,
            stride,
            l: pad(&lab.l),
            a,
            b,
            xs: (0..stride).map(|x| x as f32).collect(),
            grey: lab.grey,
        }
    }
}
