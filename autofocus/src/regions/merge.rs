//! Merging adjacent superpixels of similar brightness and disparity (union-find), and the
//! merged regions' labels, adjacency and estimates.

use super::means::mean_per_region;
use super::segment::{upsample_labels, RegionParams, Superpixels};
use crate::disparity::RegionDisparity;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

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
/// another mean, [`super::means_per_region`]). The same merged labels and map (tested): the merged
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
