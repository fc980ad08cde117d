use super::segment::downsample_mean_clamped;
use super::*;
use crate::disparity::RegionDisparity;
use crate::image::GreyImage;
use crate::superpixel::{Segmentation, Slic};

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
