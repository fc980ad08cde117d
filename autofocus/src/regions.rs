//! Regions for phase-detection autofocus: superpixels merged by brightness and disparity.
//!
//! Disparity is ambiguous at depth edges: a window straddling an edge sees two shifts. So the
//! PDAF loop estimates each region's disparity alone (only its own pixels enter its cost, see
//! [`crate::disparity`]) over regions that should not straddle depth edges:
//!
//! 1. [`superpixels`]: SLIC on the grey capture, optionally at reduced resolution
//!    (`downsample` x `downsample` block means; labels upsampled by nearest neighbour, so region
//!    boundaries are accurate to `downsample` px). At 1224x1024 SLIC at full resolution takes
//!    ~60 ms (README), beyond a 33 ms frame; at 1/2 resolution it is ~4x cheaper.
//! 2. Per-superpixel disparity (the caller runs an estimator).
//! 3. [`merge`]: adjacent superpixels are joined (union-find) when both are confident, their
//!    mean brightness differs by less than `merge_brightness_tol` (relative) and their
//!    disparities agree within `merge_disparity_tol_px` plus twice their combined predicted error.
//!    A merged region has more pixels, so its estimate is more precise; superpixels of different
//!    depth (disparity) stay apart even when their brightness is alike.
//!
//! Failure behaviour: a superpixel that straddles a depth edge (SLIC follows brightness, and a
//! blurred capture has soft edges) takes a shift between the two sides; the loop re-segments
//! every capture, and captures get sharper as the focus converges, so the edge error shrinks
//! with the iterations (measured in the README).

use crate::disparity::RegionDisparity;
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
                for (o, block) in row.iter_mut().zip(src.chunks_exact(f)) {
                    *o += block.iter().sum::<f32>();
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

/// [`downsample_mean`] pixel by pixel with clamped reads (the slow twin; also the path for an
/// image smaller than one block).
fn downsample_mean_clamped(img: &GreyImage, f: usize) -> GreyImage {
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
    let f = p.downsample.max(1);
    let small = downsample_mean(image, f);
    let slic = Slic {
        n_segments: p.n_segments.max(1),
        compactness: p.compactness,
        max_iter: p.slic_iterations,
        ..Slic::default()
    };
    let seg = slic.segment_grey(&small);
    if f == 1 {
        return seg;
    }
    let (w, h) = image.size();
    let labels = (0..w * h)
        .map(|i| {
            let x = ((i % w) / f).min(small.width - 1);
            let y = ((i / w) / f).min(small.height - 1);
            seg.labels[y * small.width + x]
        })
        .collect();
    Segmentation::compact(labels, w, h)
}

/// Mean of `image` over each label.
pub fn mean_per_region(seg: &Segmentation, image: &GreyImage) -> Vec<f64> {
    let mut s = vec![(0.0f64, 0usize); seg.n_labels];
    for (&l, &v) in seg.labels.iter().zip(&image.data) {
        s[l as usize].0 += v as f64;
        s[l as usize].1 += 1;
    }
    s.into_iter().map(|(a, n)| a / n.max(1) as f64).collect()
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        parent[i as usize] = parent[parent[i as usize] as usize];
        i = parent[i as usize];
    }
    i
}

/// Merge adjacent superpixels of similar brightness and disparity (see the module docs).
/// Returns the merged segmentation (labels compacted) and, for every old label, its new one.
pub fn merge(
    seg: &Segmentation,
    image: &GreyImage,
    est: &[RegionDisparity],
    p: &RegionParams,
) -> (Segmentation, Vec<u32>) {
    let n = seg.n_labels;
    let mean = mean_per_region(seg, image);
    let adj = seg.adjacency();
    let mut parent: Vec<u32> = (0..n as u32).collect();
    for a in 0..n {
        for &b in &adj[a] {
            let b = b as usize;
            if b <= a {
                continue;
            }
            let (ea, eb) = (&est[a], &est[b]);
            if ea.confidence < p.merge_min_confidence || eb.confidence < p.merge_min_confidence {
                continue;
            }
            let level = 0.5 * (mean[a] + mean[b]).abs().max(1e-6);
            if (mean[a] - mean[b]).abs() > p.merge_brightness_tol * level {
                continue;
            }
            let tol =
                p.merge_disparity_tol_px + 2.0 * (ea.sigma_px.powi(2) + eb.sigma_px.powi(2)).sqrt();
            if (ea.disparity_px - eb.disparity_px).abs() > tol {
                continue;
            }
            let (ra, rb) = (find(&mut parent, a as u32), find(&mut parent, b as u32));
            if ra != rb {
                parent[ra.max(rb) as usize] = ra.min(rb);
            }
        }
    }
    let roots: Vec<u32> = (0..n as u32).map(|i| find(&mut parent, i)).collect();
    // Roots relabelled 0.. in raster order of first appearance (what `Segmentation::compact`
    // gives), in the same pass that writes the labels.
    let mut new_of_root = vec![u32::MAX; n];
    let mut next = 0u32;
    let labels: Vec<u32> = seg
        .labels
        .iter()
        .map(|&l| {
            let m = &mut new_of_root[roots[l as usize] as usize];
            if *m == u32::MAX {
                *m = next;
                next += 1;
            }
            *m
        })
        .collect();
    let merged = Segmentation {
        width: seg.width,
        height: seg.height,
        labels,
        n_labels: next as usize,
    };
    // Old label -> new label (0 for a label without pixels, as before).
    let map = roots
        .iter()
        .map(|&r| match new_of_root[r as usize] {
            u32::MAX => 0,
            v => v,
        })
        .collect();
    (merged, map)
}

/// The estimates of the merged regions of [`merge`] from their superpixels' estimates, without
/// a second pass over the pixels: a merged region joins only confident superpixels whose
/// disparities agree, and near its minimum each one's cost is a parabola of curvature
/// `1 / sigma_px^2`, so the minimum of their sum is the inverse-variance mean, with
/// `sigma_px = (sum 1 / sigma_i^2)^(-1/2)`. The confidence follows from `sigma_px` as in the
/// estimators (`1 / (1 + (sigma_px / sigma_ref_px)^2)`, halved when a member's minimum lies on
/// the search limit); `match_ratio` is the pixel-weighted mean. A region of one superpixel
/// keeps its estimate. Tested against re-estimating the merged regions.
///
/// `map` is [`merge`]'s old-to-new label map, `n_new` the merged label count.
pub fn merged_estimates(
    map: &[u32],
    est: &[RegionDisparity],
    n_new: usize,
    sigma_ref_px: f64,
) -> Vec<RegionDisparity> {
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); n_new];
    for (old, &new) in map.iter().enumerate() {
        members[new as usize].push(old);
    }
    members
        .iter()
        .map(|m| {
            if m.len() == 1 {
                return est[m[0]];
            }
            let (mut sw, mut swd, mut n, mut smr) = (0.0f64, 0.0f64, 0usize, 0.0f64);
            let mut at_limit = false;
            for &i in m {
                let e = &est[i];
                let w = if e.sigma_px.is_finite() && e.sigma_px > 0.0 {
                    e.sigma_px.powi(-2)
                } else {
                    0.0
                };
                sw += w;
                swd += w * e.disparity_px;
                n += e.n_px;
                smr += e.match_ratio * e.n_px as f64;
                at_limit |= e.at_limit;
            }
            let (disparity_px, sigma_px) = if sw > 0.0 {
                (swd / sw, sw.sqrt().recip())
            } else {
                let d = m.iter().map(|&i| est[i].disparity_px).sum::<f64>() / m.len() as f64;
                (d, f64::INFINITY)
            };
            let mut confidence = 1.0 / (1.0 + (sigma_px / sigma_ref_px).powi(2));
            if at_limit {
                confidence *= 0.5;
            }
            RegionDisparity {
                disparity_px,
                confidence,
                sigma_px,
                match_ratio: smr / n.max(1) as f64,
                at_limit,
                n_px: n,
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn block_means_match_the_clamped_pixel_loop() {
        // Odd sizes (a partial last block dropped), factors 2-4, and an image smaller than one
        // block (the clamped path itself).
        for (w, h, f) in [(37, 23, 2), (64, 48, 4), (50, 31, 3), (3, 2, 4)] {
            let img = crate::scenes::texture(w, h, 11);
            let fast = downsample_mean(&img, f);
            let slow = downsample_mean_clamped(&img, f);
            assert_eq!(fast.size(), slow.size());
            for (a, b) in fast.data.iter().zip(&slow.data) {
                assert!((a - b).abs() < 1e-6, "{w}x{h} / {f}: {a} vs {b}");
            }
        }
    }

    fn est(d: f64, c: f64) -> RegionDisparity {
        RegionDisparity {
            disparity_px: d,
            confidence: c,
            sigma_px: 0.01,
            match_ratio: 1.0,
            at_limit: false,
            n_px: 100,
        }
    }

    #[test]
    fn merge_joins_only_similar_confident_neighbours() {
        // Four vertical stripes: 0 and 1 alike (merge), 2 differs in disparity, 3 in
        // brightness, and 3 is not confident either.
        let (w, h) = (40, 10);
        let labels = (0..w * h).map(|i| ((i % w) / 10) as u32).collect();
        let seg = Segmentation {
            width: w,
            height: h,
            labels,
            n_labels: 4,
        };
        let img = GreyImage::from_fn(w, h, |x, _| if x >= 30 { 0.9 } else { 0.5 });
        let e = [est(1.0, 0.9), est(1.1, 0.9), est(3.0, 0.9), est(3.0, 0.2)];
        let (m, map) = merge(&seg, &img, &e, &RegionParams::default());
        assert_eq!(m.n_labels, 3);
        assert_eq!(map[0], map[1]);
        assert_ne!(map[1], map[2]);
        assert_ne!(map[2], map[3]);
    }

    #[test]
    fn merged_estimates_match_re_estimating_the_merged_regions() {
        use crate::disparity::{DisparityEstimator, DisparityParams, Pyramid};
        // A textured pair shifted by 2.4 px on the left half and -1.3 px on the right; 4x2
        // blocks merged into the two halves.
        let (w, h) = (192, 96);
        let tex = crate::scenes::texture(w + 16, h, 7);
        let shift = |x: usize| if x < w / 2 { 2.4f32 } else { -1.3 };
        let sample = |x: f32, y: usize| {
            let x0 = x.floor();
            let t = x - x0;
            let i = (x0 as i64).clamp(0, (w + 15) as i64) as usize;
            let j = (i + 1).min(w + 15);
            tex.get(i, y) * (1.0 - t) + tex.get(j, y) * t
        };
        let left = GreyImage::from_fn(w, h, |x, y| sample(x as f32 + 8.0, y));
        let right = GreyImage::from_fn(w, h, |x, y| sample(x as f32 + 8.0 - shift(x), y));
        let block = |x: usize, y: usize| ((y / 48) * 4 + x / 48) as u32;
        let seg = Segmentation {
            width: w,
            height: h,
            labels: (0..w * h).map(|i| block(i % w, i / w)).collect(),
            n_labels: 8,
        };
        let p = DisparityParams {
            max_disparity_px: 8,
            noise_sigma: Some(0.002),
            ..Default::default()
        };
        let est = Pyramid.estimate(&left, &right, &seg, &p).unwrap();
        let map: Vec<u32> = (0..8).map(|l| u32::from(l % 4 >= 2)).collect();
        let merged = Segmentation {
            width: w,
            height: h,
            labels: seg.labels.iter().map(|&l| map[l as usize]).collect(),
            n_labels: 2,
        };
        let direct = Pyramid.estimate(&left, &right, &merged, &p).unwrap();
        let combined = merged_estimates(&map, &est, 2, p.sigma_ref_px);
        for (c, d) in combined.iter().zip(&direct) {
            assert_eq!(c.n_px, d.n_px);
            assert!(
                (c.disparity_px - d.disparity_px).abs() < 0.05,
                "{} vs {}",
                c.disparity_px,
                d.disparity_px
            );
            assert!((c.confidence - d.confidence).abs() < 0.1, "{c:?} vs {d:?}");
        }
    }

    #[test]
    fn downsampled_superpixels_cover_the_image() {
        let img = crate::scenes::texture(64, 48, 2);
        let p = RegionParams {
            n_segments: 12,
            ..Default::default()
        };
        let seg = superpixels(&img, &p);
        assert_eq!((seg.width, seg.height), (64, 48));
        assert!(seg.n_labels >= 6 && seg.n_labels <= 30, "{}", seg.n_labels);
        assert!(seg.sizes().iter().all(|&s| s > 0));
    }
}
