//! Regions for phase-detection autofocus: superpixels merged by brightness and disparity.
//!
//! Disparity is ambiguous at depth edges: a window straddling an edge sees two shifts. So the
//! PDAF loop estimates each region's disparity alone (only its own pixels enter its cost, see
//! [`crate::disparity`]) over regions that should not straddle depth edges:
//!
//! 1. [`superpixels`]: SLIC on the grey capture, optionally at reduced resolution
//!    (`downsample` x `downsample` block means; labels upsampled by nearest neighbour, so region
//!    boundaries are accurate to `downsample` px). At 1224x1024 SLIC at full resolution takes
//!    ~60 ms, beyond a 33 ms frame; at 1/2 resolution it is ~4x cheaper
//!    (`docs/notes/pdaf-regions.md`).
//! 2. Per-superpixel disparity (the caller runs an estimator).
//! 3. [`merge`]: adjacent superpixels are joined (union-find) when both are confident, their
//!    mean brightness differs by less than `merge_brightness_tol` (relative) and their
//!    disparities agree within `merge_disparity_tol_px` plus twice their combined predicted error.
//!    A merged region has more pixels, so its estimate is more precise; superpixels of different
//!    depth (disparity) stay apart even when their brightness is alike.
//!
//! Failure behaviour: a superpixel that straddles a depth edge (SLIC follows brightness, and a
//! blurred capture has soft edges) takes a shift between the two sides. The loop segments the
//! second, sharper capture at the full count and keeps those regions (or every capture anew
//! with `PdafParams::resegment`), so where SLIC puts the edge bounds the error there
//! (`docs/pdaf.md`, "Depth edges"; `docs/notes/pdaf-superpixel-count.md`).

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
    let (small, f) = slic_small(image, p);
    if f == 1 {
        return small;
    }
    upsample_labels(&small, image.width, image.height, f)
}

/// Superpixels at both resolutions: the labels SLIC made on the block means (`small`), the
/// same labels at full resolution (`full`, [`upsample_labels`] by `factor`) and their
/// adjacency. Per-region passes that only need the labels (compaction, centroids) run on
/// `small`, `1 / factor^2` of the pixels ([`merge_superpixels`]). The adjacency is found on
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

/// Mean of `image` over each label.
///
/// Row blocks in parallel, each summing its label runs (f64 lanes per run, no store-to-load
/// chain through the per-label sums), the block sums then added: the same means
/// as one sequential pass up to the f64 rounding of the sums (tested). `image` has the labels'
/// size (panics otherwise).
pub fn mean_per_region(seg: &Segmentation, image: &GreyImage) -> Vec<f64> {
    let [m] = means_of(seg, [image]);
    m
}

/// [`mean_per_region`] of two images in one pass over the labels (the runs are found once).
pub fn means_per_region(seg: &Segmentation, a: &GreyImage, b: &GreyImage) -> (Vec<f64>, Vec<f64>) {
    let [ma, mb] = means_of(seg, [a, b]);
    (ma, mb)
}

/// The means of `K` images over each label (see [`mean_per_region`]). Every image has the
/// labels' size (panics otherwise).
fn means_of<const K: usize>(seg: &Segmentation, images: [&GreyImage; K]) -> [Vec<f64>; K] {
    use rayon::prelude::*;
    assert!(
        images.iter().all(|i| i.data.len() == seg.labels.len()),
        "region means: an image of another size than the labels"
    );
    let n = seg.n_labels;
    let block = seg.width.max(1) * 32;
    let zero = || {
        (
            std::array::from_fn::<_, K, _>(|_| vec![0.0f64; n]),
            vec![0usize; n],
        )
    };
    let (s, c) = seg
        .labels
        .par_chunks(block)
        .enumerate()
        .fold(zero, |(mut s, mut c), (b, labs)| {
            let base = b * block;
            crate::superpixel::for_runs(labs, |l, i0, i1| {
                for (sk, img) in s.iter_mut().zip(&images) {
                    sk[l] += crate::image::sum_lanes(&img.data[base + i0..base + i1]);
                }
                c[l] += i1 - i0;
            });
            (s, c)
        })
        .reduce(zero, |mut x, y| {
            for (a, b) in x.0.iter_mut().zip(&y.0) {
                a.iter_mut().zip(b).for_each(|(p, q)| *p += q);
            }
            x.1.iter_mut().zip(&y.1).for_each(|(p, q)| *p += q);
            x
        });
    s.map(|sk| {
        sk.iter()
            .zip(&c)
            .map(|(v, &k)| v / k.max(1) as f64)
            .collect()
    })
}

/// [`mean_per_region`] in one sequential pass over the pixels (the slow twin).
pub fn mean_per_region_naive(seg: &Segmentation, image: &GreyImage) -> Vec<f64> {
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
    merge_with_adjacency(seg, &seg.adjacency(), image, est, p)
}

/// [`merge`] given `seg`'s adjacency ([`Segmentation::adjacency`]), which the caller keeps to
/// derive the merged regions' adjacency ([`merged_adjacency`]) without another pass.
pub fn merge_with_adjacency(
    seg: &Segmentation,
    adj: &[Vec<u32>],
    image: &GreyImage,
    est: &[RegionDisparity],
    p: &RegionParams,
) -> (Segmentation, Vec<u32>) {
    let roots = merge_roots(adj, &mean_per_region(seg, image), est, p);
    let map = compact_map(seg, &roots);
    let merged = Segmentation {
        width: seg.width,
        height: seg.height,
        labels: relabel(&seg.labels, &map),
        n_labels: map.n_new,
    };
    (merged, map.old_to_new)
}

/// [`merge_with_adjacency`] on [`Superpixels`], given the mean brightness of every superpixel
/// ([`mean_per_region`] of the image over `sp.full`, which the caller may have found with
/// another mean, [`means_per_region`]). The same merged labels and map (tested): the merged
/// labels are compacted on the small labels (nearest-neighbour upsampling keeps the order of
/// first appearance) and upsampled instead of relabelled at full resolution. Returns the merged
/// superpixels (their adjacency from the superpixels', [`merged_adjacency`]) and the map.
pub fn merge_superpixels(
    sp: &Superpixels,
    mean: &[f64],
    est: &[RegionDisparity],
    p: &RegionParams,
) -> (Superpixels, Vec<u32>) {
    let roots = merge_roots(&sp.adjacency, mean, est, p);
    let map = compact_map(&sp.small, &roots);
    let small = Segmentation {
        width: sp.small.width,
        height: sp.small.height,
        labels: relabel(&sp.small.labels, &map),
        n_labels: map.n_new,
    };
    let full = if sp.factor == 1 {
        small.clone()
    } else {
        upsample_labels(&small, sp.full.width, sp.full.height, sp.factor)
    };
    let adjacency = merged_adjacency(&sp.adjacency, &map.old_to_new, map.n_new);
    let merged = Superpixels {
        full,
        small,
        factor: sp.factor,
        adjacency,
    };
    (merged, map.old_to_new)
}

/// The union-find of [`merge`]: for every label, the label naming its group.
fn merge_roots(
    adj: &[Vec<u32>],
    mean: &[f64],
    est: &[RegionDisparity],
    p: &RegionParams,
) -> Vec<u32> {
    let n = adj.len();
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
    (0..n as u32).map(|i| find(&mut parent, i)).collect()
}

/// Old label -> new label, and the new label count.
struct CompactMap {
    old_to_new: Vec<u32>,
    n_new: usize,
}

/// Old label -> new label for `roots` (old label -> the old label naming its group), new
/// labels `0..n_new` in raster order of each group's first pixel (what [`Segmentation::compact`]
/// of the relabelled image gives). A label without pixels maps to its group's label, a group
/// without pixels to 0.
fn compact_map(seg: &Segmentation, roots: &[u32]) -> CompactMap {
    use rayon::prelude::*;
    let n = seg.n_labels;
    let w = seg.width.max(1);
    // Each label's first pixel (raster index), row blocks in parallel, at run starts only.
    let first_px = seg
        .labels
        .par_chunks(w * 32)
        .enumerate()
        .fold(
            || vec![usize::MAX; n],
            |mut first, (b, labs)| {
                let base = b * w * 32;
                let mut prev = u32::MAX;
                for (i, &l) in labs.iter().enumerate() {
                    if l != prev {
                        let f = &mut first[l as usize];
                        *f = (*f).min(base + i);
                        prev = l;
                    }
                }
                first
            },
        )
        .reduce(
            || vec![usize::MAX; n],
            |mut a, b| {
                a.iter_mut().zip(&b).for_each(|(x, &y)| *x = (*x).min(y));
                a
            },
        );
    let mut group_first = vec![usize::MAX; n];
    for (l, &r) in roots.iter().enumerate() {
        let g = &mut group_first[r as usize];
        *g = (*g).min(first_px[l]);
    }
    let mut order: Vec<usize> = (0..n).filter(|&r| group_first[r] != usize::MAX).collect();
    order.sort_unstable_by_key(|&r| group_first[r]);
    let mut new_of_root = vec![0u32; n];
    for (k, &r) in order.iter().enumerate() {
        new_of_root[r] = k as u32;
    }
    CompactMap {
        old_to_new: roots.iter().map(|&r| new_of_root[r as usize]).collect(),
        n_new: order.len(),
    }
}

/// `map[label]` for every pixel, rows in parallel.
fn relabel(labels: &[u32], map: &CompactMap) -> Vec<u32> {
    use rayon::prelude::*;
    let mut out = vec![0u32; labels.len()];
    out.par_chunks_mut(1 << 15)
        .zip(labels.par_chunks(1 << 15))
        .for_each(|(o, l)| {
            o.iter_mut()
                .zip(l)
                .for_each(|(o, &l)| *o = map.old_to_new[l as usize]);
        });
    out
}

/// The adjacency of a merged segmentation from its superpixels' ([`Segmentation::adjacency`]
/// of the superpixels, `map` from [`merge`]): two merged regions touch where two of their
/// superpixels do. Sorted and deduplicated, so equal to the merged segmentation's own
/// adjacency (tested).
pub fn merged_adjacency(adj: &[Vec<u32>], map: &[u32], n_new: usize) -> Vec<Vec<u32>> {
    let mut out: Vec<Vec<u32>> = vec![Vec::new(); n_new];
    for (a, nb) in adj.iter().enumerate() {
        let ma = map[a];
        for &b in nb {
            let mb = map[b as usize];
            if mb != ma {
                out[ma as usize].push(mb);
            }
        }
    }
    for l in &mut out {
        l.sort_unstable();
        l.dedup();
    }
    out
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
    /// Nearest-neighbour upsampling pixel by pixel, then relabelled (the slow twin).
    fn upsample_naive(small: &Segmentation, w: usize, h: usize, f: usize) -> Segmentation {
        let labels = (0..w * h)
            .map(|i| {
                let x = ((i % w) / f).min(small.width - 1);
                let y = ((i / w) / f).min(small.height - 1);
                small.labels[y * small.width + x]
            })
            .collect();
        Segmentation::compact(labels, w, h)
    }

    #[test]
    fn upsampled_labels_match_the_relabelled_pixel_loop() {
        // Sizes that are and are not multiples of f (trailing columns and rows), SLIC labels
        // on the block means, as `superpixels` makes them.
        for (w, h, f, k) in [
            (64, 48, 2, 12),
            (67, 45, 2, 20),
            (50, 31, 3, 9),
            (129, 70, 4, 30),
        ] {
            let img = crate::scenes::texture(w, h, 5);
            let p = RegionParams {
                n_segments: k,
                downsample: f,
                ..Default::default()
            };
            let small = Slic {
                n_segments: k,
                compactness: p.compactness,
                max_iter: p.slic_iterations,
                ..Slic::default()
            }
            .segment_grey(&downsample_mean(&img, f));
            let fast = superpixels(&img, &p);
            let slow = upsample_naive(&small, w, h, f);
            // `assert!`, not `assert_eq!`: a failure would print every label.
            assert!(fast == slow, "{w}x{h} / {f}: labels differ");
            assert!(fast == upsample_labels(&small, w, h, f));
            let sp = superpixels_multiscale(&img, &p);
            assert!(sp.full == fast && sp.small == small && sp.factor == f);
            assert_eq!(sp.adjacency, fast.adjacency_naive(), "{w}x{h} / {f}");
        }
    }

    /// SLIC superpixels of a seeded texture, and the texture.
    fn slic_on_texture(w: usize, h: usize, k: usize, seed: u64) -> (Segmentation, GreyImage) {
        let img = crate::scenes::texture(w, h, seed);
        let seg = Slic {
            n_segments: k,
            ..Slic::default()
        }
        .segment_grey(&img);
        (seg, img)
    }

    #[test]
    fn region_means_match_the_sequential_pass() {
        // More rows than one 32-row block, labels in many runs.
        let (seg, img) = slic_on_texture(150, 101, 40, 3);
        let fast = mean_per_region(&seg, &img);
        let slow = mean_per_region_naive(&seg, &img);
        assert_eq!(fast.len(), seg.n_labels);
        for (a, b) in fast.iter().zip(&slow) {
            assert!((a - b).abs() <= 1e-12 * b.abs().max(1.0), "{a} vs {b}");
        }
    }

    #[test]
    fn two_means_in_one_pass_are_the_single_means() {
        let (seg, img) = slic_on_texture(150, 101, 40, 3);
        let other = crate::scenes::texture(150, 101, 8);
        let (a, b) = means_per_region(&seg, &img, &other);
        // Up to the f64 rounding of sums the parallel blocks may group differently.
        let close = |x: &[f64], y: &[f64]| {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| (p - q).abs() <= 1e-12)
        };
        assert!(close(&a, &mean_per_region_naive(&seg, &img)));
        assert!(close(&b, &mean_per_region_naive(&seg, &other)));
    }

    #[test]
    fn merging_on_the_small_labels_matches_merging_at_full_resolution() {
        // Even and odd sizes, factors 2 and 3; a flat image (brightness never blocks a merge)
        // and a third of the superpixels at another disparity, so groups of several form.
        for (w, h, f) in [(160, 120, 2), (167, 121, 2), (151, 98, 3)] {
            let img = crate::scenes::texture(w, h, 9);
            let p = RegionParams {
                n_segments: 60,
                downsample: f,
                ..Default::default()
            };
            let sp = superpixels_multiscale(&img, &p);
            assert!(sp.full == superpixels(&img, &p));
            let flat = GreyImage::filled(w, h, 0.5);
            let e: Vec<RegionDisparity> = (0..sp.full.n_labels)
                .map(|l| est(if l % 3 == 0 { 4.0 } else { 1.0 }, 0.9))
                .collect();
            let mean = mean_per_region(&sp.full, &flat);
            let (m, map) = merge_superpixels(&sp, &mean, &e, &p);
            let (slow, slow_map) = merge_with_adjacency(&sp.full, &sp.adjacency, &flat, &e, &p);
            assert!(m.full.n_labels > 1 && m.full.n_labels < sp.full.n_labels);
            assert!(m.full == slow, "{w}x{h} / {f}: merged labels differ");
            assert_eq!(map, slow_map);
            assert!(m.full == upsample_labels(&m.small, w, h, f));
            assert_eq!(m.adjacency, slow.adjacency());
        }
    }

    #[test]
    fn merged_labels_are_compact_and_their_adjacency_follows_from_the_superpixels() {
        // SLIC superpixels over several 32-row blocks, one brightness (a flat image) and a
        // third of them at another disparity, so groups of several superpixels form.
        let (w, h) = (160, 120);
        let (seg, _) = slic_on_texture(w, h, 60, 9);
        let flat = GreyImage::filled(w, h, 0.5);
        let e: Vec<RegionDisparity> = (0..seg.n_labels)
            .map(|l| est(if l % 3 == 0 { 4.0 } else { 1.0 }, 0.9))
            .collect();
        let adj = seg.adjacency();
        let (m, map) = merge_with_adjacency(&seg, &adj, &flat, &e, &RegionParams::default());
        assert!(
            m.n_labels < seg.n_labels && m.n_labels > 1,
            "{}",
            m.n_labels
        );
        assert!(m.labels == seg.paint(&map));
        assert!(Segmentation::compact(m.labels.clone(), w, h) == m);
        assert_eq!(merged_adjacency(&adj, &map, m.n_labels), m.adjacency());
        assert!(merge(&seg, &flat, &e, &RegionParams::default()) == (m, map));
    }
}
