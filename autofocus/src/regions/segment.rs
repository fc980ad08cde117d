//! Superpixels of a capture, at full or reduced resolution: block means down, SLIC, labels
//! up by nearest neighbour.

use crate::image::GreyImage;
use crate::superpixel::{Segmentation, Slic};

/// Segmentation settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionParams {
    /// SLIC superpixel count (at full resolution).
    pub n_segments: usize,
    /// SLIC compactness.
    pub compactness: f32,
    /// SLIC k-means rounds.
    pub slic_iterations: usize,
    /// SLIC runs on `downsample x downsample` block means (1 = full resolution).
    pub downsample: usize,
    /// Merge superpixels of similar disparity and brightness.
    pub merge: bool,
    /// Relative mean-brightness difference below which neighbours may merge.
    pub merge_brightness_tol: f64,
    /// Disparity difference (px) below which neighbours may merge (plus 2 sigma).
    pub merge_disparity_tol_px: f64,
    /// Both neighbours need at least this confidence to merge.
    pub merge_min_confidence: f64,
}

impl Default for RegionParams {
    fn default() -> Self {
        Self {
            n_segments: 600,
            compactness: 10.0,
            slic_iterations: 3,
            downsample: 2,
            merge: true,
            merge_brightness_tol: 0.1,
            merge_disparity_tol_px: 0.3,
            merge_min_confidence: 0.5,
        }
    }
}

/// Block means of `f x f` (the last partial blocks dropped).
pub fn downsample_mean(img: &GreyImage, f: usize) -> GreyImage {
    if f <= 1 {
        return img.clone();
    }
    let (w2, h2) = ((img.width / f).max(1), (img.height / f).max(1));
    let norm = 1.0 / (f * f) as f32;
    if img.width >= f && img.height >= f {
        // Every block lies inside the image: rows of blocks in parallel, no clamping.
        use rayon::prelude::*;
        let w = img.width;
        let mut out = vec![0.0f32; w2 * h2];
        out.par_chunks_mut(w2).enumerate().for_each(|(y, row)| {
            for j in 0..f {
                let src = &img.data[(y * f + j) * w..(y * f + j) * w + w2 * f];
                match f {
                    2 => add_block_sums::<2>(row, src),
                    4 => add_block_sums::<4>(row, src),
                    _ => {
                        for (o, block) in row.iter_mut().zip(src.chunks_exact(f)) {
                            *o += block.iter().sum::<f32>();
                        }
                    }
                }
            }
            row.iter_mut().for_each(|o| *o *= norm);
        });
        return GreyImage {
            width: w2,
            height: h2,
            data: out,
        };
    }
    downsample_mean_clamped(img, f)
}

/// `row[i] += sum(src[F i..F i + F])` (left to right, the sum `Iterator::sum` gives) with the
/// block width known at compile time, so the loop unrolls and vectorises.
#[inline]
fn add_block_sums<const F: usize>(row: &mut [f32], src: &[f32]) {
    for (o, block) in row.iter_mut().zip(src.chunks_exact(F)) {
        let b: &[f32; F] = block.try_into().expect("chunks of F");
        *o += b[1..].iter().fold(b[0], |a, &v| a + v);
    }
}

/// [`downsample_mean`] pixel by pixel with clamped reads (the slow twin; also the path for an
/// image smaller than one block).
pub(super) fn downsample_mean_clamped(img: &GreyImage, f: usize) -> GreyImage {
    let (w2, h2) = ((img.width / f).max(1), (img.height / f).max(1));
    let norm = 1.0 / (f * f) as f32;
    GreyImage::from_fn(w2, h2, |x, y| {
        let mut s = 0.0f32;
        for j in 0..f {
            for i in 0..f {
                let xx = (x * f + i).min(img.width - 1);
                let yy = (y * f + j).min(img.height - 1);
                s += img.get(xx, yy);
            }
        }
        s * norm
    })
}

/// SLIC superpixels of `image` (see the module docs).
pub fn superpixels(image: &GreyImage, p: &RegionParams) -> Segmentation {
    let (small, f) = slic_small(image, p);
    if f == 1 {
        return small;
    }
    upsample_labels(&small, image.width, image.height, f)
}

/// Superpixels at both resolutions: the labels SLIC made on the block means (`small`), the
/// same labels at full resolution (`full`, [`upsample_labels`] by `factor`) and their
/// adjacency. Per-region passes that only need the labels (compaction, centroids) run on
/// `small`, `1 / factor^2` of the pixels ([`super::merge_superpixels`]). The adjacency is found on
/// the small labels: nearest-neighbour upsampling makes two labels touch exactly where they
/// touch in the small image, so that is the same adjacency (tested).
#[derive(Debug, Clone, PartialEq)]
pub struct Superpixels {
    /// Full-resolution labels.
    pub full: Segmentation,
    /// The labels at `1 / factor` resolution; `full` is their upsampling.
    pub small: Segmentation,
    /// Block size between `small` and `full` (1: the same labels).
    pub factor: usize,
    /// 4-connected neighbours of every label ([`Segmentation::adjacency`]).
    pub adjacency: Vec<Vec<u32>>,
}

/// [`superpixels`] with the small labels and the adjacency kept ([`Superpixels`]).
pub fn superpixels_multiscale(image: &GreyImage, p: &RegionParams) -> Superpixels {
    let (small, factor) = slic_small(image, p);
    let adjacency = small.adjacency();
    let full = if factor == 1 {
        small.clone()
    } else {
        upsample_labels(&small, image.width, image.height, factor)
    };
    Superpixels {
        full,
        small,
        factor,
        adjacency,
    }
}

/// SLIC on the `downsample x downsample` block means, and that factor.
fn slic_small(image: &GreyImage, p: &RegionParams) -> (Segmentation, usize) {
    let f = p.downsample.max(1);
    let slic = Slic {
        n_segments: p.n_segments.max(1),
        compactness: p.compactness,
        max_iter: p.slic_iterations,
        ..Slic::default()
    };
    (slic.segment_grey(&downsample_mean(image, f)), f)
}

/// Nearest-neighbour upsampling of `small`'s labels by `f` to `w x h` (columns and rows past
/// `f` times the small size take the last small column or row). Small rows in parallel: each
/// one's first full row is expanded, its other rows copied from it (cheaper than filling every
/// row; `docs/notes/pdaf-real-time.md`). The raster map from big
/// to small pixels is monotone and onto, so a compact `small` (labels in order of first
/// appearance, what SLIC returns) stays compact and needs no relabelling pass (tested against
/// relabelling). Expects
/// `w >= f * small.width` and `h >= f * small.height` (what [`downsample_mean`] leaves), so
/// every small pixel, and so every label, appears.
pub fn upsample_labels(small: &Segmentation, w: usize, h: usize, f: usize) -> Segmentation {
    use rayon::prelude::*;
    let f = f.max(1);
    let (sw, sh) = (small.width, small.height);
    let mut labels = vec![0u32; w * h];
    if sw > 0 && sh > 0 && w > 0 {
        // Per small row its `f` full rows (rows past `f sh` take the last small row): the
        // first expanded, the others copied from it.
        let expand = |row: &mut [u32], sy: usize| {
            let src = &small.labels[sy * sw..][..sw];
            let (body, tail) = row.split_at_mut((sw * f).min(w));
            match f {
                2 => body.chunks_exact_mut(2).zip(src).for_each(|(o, &l)| {
                    o[0] = l;
                    o[1] = l;
                }),
                _ => body.chunks_mut(f).zip(src).for_each(|(o, &l)| o.fill(l)),
            }
            tail.fill(src[sw - 1]);
        };
        labels
            .par_chunks_mut(w * f)
            .enumerate()
            .for_each(|(k, rows)| {
                let (first, rest) = rows.split_at_mut(w);
                expand(first, k.min(sh - 1));
                rest.chunks_mut(w).for_each(|r| r.copy_from_slice(first));
            });
    }
    Segmentation {
        width: w,
        height: h,
        labels,
        n_labels: small.n_labels,
    }
}
