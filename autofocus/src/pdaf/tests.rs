//! Unit tests of the loop's internals: the parallel passes against per-pixel loops, the
//! quadrant cut kept across captures, the half-pupil centroid against sampling.

use super::edge_probe::{region_contrast, CONTRAST_BLOCK};
use super::geometry::{centroids_upsampled, SmallLabels};
use super::parents::{overlap_upsampled, Parents};
use super::quadrants::Quadrants;
use super::surface::quadrant_plane;
use super::{half_pupil_centroid_m, DisparityGain, PdafLoop, PdafParams};
use crate::camera::Camera;
use crate::image::GreyImage;
use crate::regions::{self, RegionParams};
use crate::superpixel::Segmentation;
use std::sync::Arc;

/// SLIC labels over several 32-row blocks (fixed seed), the shape the loop's passes see.
fn slic_labels(w: usize, h: usize, k: usize, seed: u64) -> Segmentation {
    crate::superpixel::Slic {
        n_segments: k,
        ..Default::default()
    }
    .segment_grey(&crate::scenes::texture(w, h, seed))
}

/// Centroids and sizes by a sum over every pixel (the slow twin of `centroids_upsampled`).
fn pixel_centroids(seg: &Segmentation) -> (Vec<f64>, Vec<f64>, Vec<usize>) {
    let mut sx = vec![0u64; seg.n_labels];
    let mut sy = vec![0u64; seg.n_labels];
    let mut c = vec![0usize; seg.n_labels];
    for (i, &l) in seg.labels.iter().enumerate() {
        sx[l as usize] += (i % seg.width) as u64;
        sy[l as usize] += (i / seg.width) as u64;
        c[l as usize] += 1;
    }
    let cx = (0..seg.n_labels)
        .map(|l| sx[l] as f64 / c[l] as f64)
        .collect();
    let cy = (0..seg.n_labels)
        .map(|l| sy[l] as f64 / c[l] as f64)
        .collect();
    (cx, cy, c)
}

#[test]
fn run_centroids_match_per_pixel_sums() {
    // Exact integer sums either way, so the centroids are equal, not close. Labels at full
    // resolution (`f = 1`), and small labels whose upsampling (sizes that are and are not
    // multiples of `f`: the last small column and row reach the image's edge) is summed.
    let seg = slic_labels(157, 101, 40, 3);
    assert!(centroids_upsampled(&seg, 1, 157, 101) == pixel_centroids(&seg));
    for (w, h, f) in [(160, 96, 2), (157, 101, 2), (131, 70, 3), (203, 150, 4)] {
        let small = slic_labels(w / f, h / f, 30, 5);
        let full = regions::upsample_labels(&small, w, h, f);
        assert!(
            centroids_upsampled(&small, f, w, h) == pixel_centroids(&full),
            "{w}x{h} / {f}"
        );
    }
}

#[test]
fn parents_map_matches_per_pixel_overlap_counts() {
    // Children and parents from different SLIC runs, so regions straddle parents.
    let (w, h) = (150, 110);
    let parents = slic_labels(w, h, 10, 4);
    let child = Arc::new(slic_labels(w, h, 45, 9));
    let mut par = Parents::of(Arc::new(parents.clone()), None);
    let map = par.map_for(&child, None);
    let np = parents.n_labels;
    let mut ov = vec![0u32; child.n_labels * np];
    for (&c, &q) in child.labels.iter().zip(&parents.labels) {
        ov[c as usize * np + q as usize] += 1;
    }
    let want: Vec<u32> = ov
        .chunks(np)
        .map(|row| {
            let best = *row.iter().max().expect("parents");
            // The last of equal maxima, as `Iterator::max_by_key` returns.
            row.iter().rposition(|&k| k == best).expect("max") as u32
        })
        .collect();
    assert_eq!(*map, want);
}

#[test]
fn parents_map_on_small_labels_matches_per_pixel_overlap_counts() {
    // Children and parents upsampled from small labels of different SLIC runs; sizes that
    // are and are not multiples of the factor (the last small column and row stretch to
    // the edge), so the weights of the last column and row are exercised. The map from the
    // weighted small counts equals the per-pixel one, and so do the counts themselves.
    for (w, h, f) in [(160, 96, 2), (157, 101, 2), (131, 70, 3)] {
        let (sw, sh) = (w / f, h / f);
        let small = |k, seed| SmallLabels {
            labels: slic_labels(sw, sh, k, seed),
            factor: f,
            full: (w, h),
        };
        let (cs, ps) = (small(45, 9), small(10, 4));
        let child = Arc::new(regions::upsample_labels(&cs.labels, w, h, f));
        let parents = Arc::new(regions::upsample_labels(&ps.labels, w, h, f));
        let np = parents.n_labels;
        let mut ov = vec![0u32; child.n_labels * np];
        for (&c, &q) in child.labels.iter().zip(&parents.labels) {
            ov[c as usize * np + q as usize] += 1;
        }
        assert_eq!(
            overlap_upsampled(&cs.labels, &ps.labels, f, (w, h)),
            ov,
            "{w}x{h} / {f}"
        );
        let per_pixel = Parents::of(parents.clone(), None).map_for(&child, None);
        let on_small = Parents::of(parents, Some(Arc::new(ps))).map_for(&child, Some(&cs));
        assert_eq!(on_small, per_pixel, "{w}x{h} / {f}");
    }
}

#[test]
#[allow(clippy::manual_clamp)] // the two-clamp form is what this test compares against
fn one_clamp_to_the_clamped_span_is_the_two_clamps() {
    // The focus write's identity: clamp(clamp(f, a, b), lo, hi) = clamp(f, c(a), c(b)) with
    // c the clamp to [lo, hi], for spans inside, across and outside the range.
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let (lo, hi) = (0.0f64, 4.0f64);
    let c = |v: f64| v.max(lo).min(hi);
    for _ in 0..20_000 {
        let a: f64 = rng.gen_range(-3.0..7.0);
        let b = a + rng.gen_range(0.0..5.0);
        let f: f64 = rng.gen_range(-5.0..9.0);
        let two = f.max(a).min(b).max(lo).min(hi);
        assert_eq!(f.max(c(a)).min(c(b)), two, "f {f} span {a}..{b}");
    }
    let two = 2.5f64
        .max(f64::NEG_INFINITY)
        .min(f64::INFINITY)
        .max(lo)
        .min(hi);
    assert_eq!(2.5f64.max(c(f64::NEG_INFINITY)).min(c(f64::INFINITY)), two);
}

#[test]
fn lane_sums_and_extremes_match_the_sequential_ones() {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    for n in [0usize, 1, 7, 8, 9, 63, 1000] {
        let v: Vec<f32> = (0..n).map(|_| rng.gen_range(-2.0..3.0)).collect();
        let seq: f64 = v.iter().map(|&x| x as f64).sum();
        assert!((crate::image::sum_lanes(&v) - seq).abs() <= 1e-12 * (1.0 + seq.abs()));
        let (mn, mx) = crate::image::min_max_lanes(&v);
        assert_eq!(mn, v.iter().copied().fold(f32::MAX, f32::min));
        assert_eq!(mx, v.iter().copied().fold(f32::MIN, f32::max));
    }
}

#[test]
fn quadrants_match_a_per_pixel_loop_and_their_plane_is_exact_on_a_plane() {
    // The parallel quadrant pass against one sequential loop (labels, centroids, mean
    // focus) on SLIC labels over several row blocks, fixed seed.
    let (w, h) = (150usize, 110usize);
    let seg = slic_labels(w, h, 40, 3);
    let (cx, cy, _) = pixel_centroids(&seg);
    let focus = GreyImage::from_fn(w, h, |x, y| ((x * 7 + y * 13) % 29) as f32 * 0.1);
    let n = seg.n_labels;
    // Every row, blocks of two (110 rows: even) and of three (odd: 37 blocks, the last
    // one image rows 108-109 alone).
    for step in [1usize, 2, 3] {
        let q = Quadrants::of(&seg, &cx, &cy, &focus, step);
        assert_eq!((q.cut.seg.width, q.cut.seg.height), (w, h.div_ceil(step)));
        let mut acc = vec![[0.0f64; 4]; 4 * n];
        for j in 0..h.div_ceil(step) {
            // The block's rows, its mean row, and per column its mean focus.
            let rows: Vec<usize> = (j * step..((j + 1) * step).min(h)).collect();
            let y = rows.iter().sum::<usize>() as f64 / rows.len() as f64;
            for xi in 0..w {
                let x = xi as f64;
                let l = seg.labels[j * step * w + xi] as usize;
                let f = rows
                    .iter()
                    .map(|&r| focus.data[r * w + xi] as f64)
                    .sum::<f64>()
                    / rows.len() as f64;
                let mut k = 4 * l;
                if x >= cx[l] {
                    k += 1;
                }
                if y >= cy[l] {
                    k += 2;
                }
                assert_eq!(
                    q.cut.seg.labels[j * w + xi] as usize,
                    k,
                    "step {step}, block {j}, column {xi}"
                );
                for (a, v) in acc[k].iter_mut().zip([x, y, f, 1.0]) {
                    *a += v;
                }
            }
        }
        assert_eq!(q.cut.seg.n_labels, 4 * n);
        for (k, a) in acc.iter().enumerate() {
            let c = a[3].max(1.0);
            for (got, want) in [
                (q.cut.cx[k], a[0] / c),
                (q.cut.cy[k], a[1] / c),
                (q.focus[k], a[2] / c),
            ] {
                assert!(
                    (got - want).abs() <= 1e-9 * want.abs().max(1.0),
                    "step {step}, quadrant {k}"
                );
            }
        }
    }
    // Points on a plane through the origin give back its slope, and the span is twice the
    // points'; fewer than three points, or three on a line, give none.
    let (gx, gy) = (0.004, -0.002);
    let on = |dx: f64, dy: f64| (dx, dy, gx * dx + gy * dy);
    let pts = [on(-9.0, -7.0), on(8.0, -6.5), on(-10.0, 7.5), on(9.5, 8.0)];
    let pl = quadrant_plane(&pts).expect("a plane");
    assert!((pl.gx - gx).abs() < 1e-12 && (pl.gy - gy).abs() < 1e-12);
    let vs = pts.map(|p| p.2);
    let (lo, hi) = (
        vs.iter().copied().fold(0.0, f64::min),
        vs.iter().copied().fold(0.0, f64::max),
    );
    assert!((pl.lo - 2.0 * lo).abs() < 1e-12 && (pl.hi - 2.0 * hi).abs() < 1e-12);
    assert!(quadrant_plane(&pts[..2]).is_none());
    assert!(quadrant_plane(&[on(1.0, 1.0), on(2.0, 2.0), on(-3.0, -3.0)]).is_none());
}

#[test]
fn a_kept_quadrant_cut_gives_the_steps_a_fresh_cut_gives() {
    // Two loops on the same captures of a step edge; `b` forgets its quadrant cut before
    // every update. The regions are dropped before the fifth capture, so `a`'s cut must
    // follow the new ones (a stale cut would label the wrong regions' quadrants).
    use crate::dual_pixel::DualPixelCamera;
    use crate::geometric_kernel::GeometricKernel;
    let optics = svaf_model::OpticsConfig::prototype();
    let calib = svaf_calib::calibration::Calibration::nominal(optics, 2.0);
    let mut cam = DualPixelCamera::new(
        crate::scenes::step_edge(128, 96, 0.8, 3.1, 5),
        GeometricKernel::new(optics),
        &calib,
        crate::simulator::SimConfig::default(),
    )
    .unwrap();
    let p = PdafParams {
        regions: RegionParams {
            n_segments: 40,
            ..Default::default()
        },
        ..Default::default()
    };
    let gain = DisparityGain::from_calibration(&calib).unwrap();
    let (size, range) = (cam.size(), cam.working_range_d());
    let mut a = PdafLoop::new(size, range, gain, p.clone()).unwrap();
    let mut b = PdafLoop::new(size, range, gain, p).unwrap();
    let (mut made, mut kept) = (0, 0);
    for k in 0..8 {
        if k == 4 {
            a.reset_regions();
            b.reset_regions();
        }
        let cap = cam.capture(&a.focus_d).unwrap();
        let before = a.quadrants.cut.as_ref().map(|c| c.1.clone());
        b.quadrants.cut = None;
        let (sa, sb) = (a.update(&cap).unwrap(), b.update(&cap).unwrap());
        assert_eq!(sa.depth_d, sb.depth_d, "capture {k}");
        assert_eq!(a.focus_d, b.focus_d, "capture {k}");
        let Some(c) = &a.quadrants.cut else { continue };
        if before.is_some_and(|old| Arc::ptr_eq(&old, &c.1)) {
            kept += 1;
        } else {
            made += 1;
            let regions = &a.regions.kept.as_ref().expect("kept regions").0;
            assert!(
                Arc::ptr_eq(&c.0, regions),
                "capture {k}: the cut of other regions"
            );
        }
    }
    // Captures 0 and 4 segment coarsely, 1 and 5 finely (no quadrants); 2 and 6 cut the
    // regions kept, 3 and 7 reuse the cut, and 4 and 5 leave it as it was.
    assert_eq!((made, kept), (2, 4));
}

#[test]
fn region_contrast_matches_a_per_block_loop() {
    // The parallel pass against one plain loop over the 4x4 block means, on a random
    // image with irregular labels (fixed seed), noise share 0 and with a noise share.
    use rand::{Rng, SeedableRng};
    let (w, h) = (161usize, 131usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    let image = GreyImage::from_fn(w, h, |_, _| rng.gen::<f32>());
    let seg = Segmentation {
        width: w,
        height: h,
        labels: (0..w * h)
            .map(|i| (((i % w) / 37 + (i / w) / 29 * 3) % 7) as u32)
            .collect(),
        n_labels: 7,
    };
    for sigma in [0.0, 0.05] {
        let fast = region_contrast(&seg, &image, sigma);
        let f = CONTRAST_BLOCK;
        let (bw, bh) = (w / f, h / f);
        let block = |bx: usize, by: usize| -> f64 {
            let mut s = 0.0f64;
            for y in by * f..by * f + f {
                for x in bx * f..bx * f + f {
                    s += image.get(x, y) as f64;
                }
            }
            s / (f * f) as f64
        };
        let label = |bx: usize, by: usize| seg.labels[by * f * w + bx * f];
        let mut sum = [0.0f64; 7];
        let mut cnt = [0usize; 7];
        for by in 2..bh - 2 {
            for bx in 2..bw - 2 {
                let r = label(bx, by);
                let inside = label(bx - 2, by) == r
                    && label(bx + 2, by) == r
                    && label(bx, by - 2) == r
                    && label(bx, by + 2) == r;
                if inside {
                    let gx = block(bx + 1, by) - block(bx - 1, by);
                    let gy = block(bx, by + 1) - block(bx, by - 1);
                    sum[r as usize] += gx * gx + gy * gy;
                    cnt[r as usize] += 1;
                }
            }
        }
        let noise = 8.0 * sigma * sigma / 16.0;
        for r in 0..7 {
            let slow = (sum[r] / cnt[r].max(1) as f64 - noise).max(0.0);
            assert!(
                (fast[r] - slow).abs() <= 1e-5 * slow.max(1e-3),
                "region {r}, sigma {sigma}: {} vs {slow}",
                fast[r]
            );
        }
        assert!(cnt.iter().filter(|&&c| c > 0).count() >= 3);
    }
}

/// Centroid of the right half-aperture by sampling the pupil on a fine grid.
fn centroid_sampled(r2: f64, r1: f64, s: f64) -> f64 {
    let n = 1200;
    let lim = r1.max(r2) + s.abs();
    let (mut sx, mut c) = (0.0, 0.0);
    for j in 0..n {
        let y = -lim + 2.0 * lim * (j as f64 + 0.5) / n as f64;
        for i in 0..n / 2 {
            let x = lim * (i as f64 + 0.5) / (n / 2) as f64;
            if x * x + y * y <= r2 * r2 && x * x + (y - s) * (y - s) <= r1 * r1 {
                sx += x;
                c += 1.0;
            }
        }
    }
    if c == 0.0 {
        0.0
    } else {
        sx / c
    }
}

#[test]
fn half_pupil_centroid_matches_sampling() {
    for &(r2, r1) in &[(1.0, 1.0), (1.0, 1.3), (1.2, 1.0)] {
        for &s in &[0.0, 0.2, -0.5, 0.9, 1.6] {
            let want = centroid_sampled(r2, r1, s);
            let got = half_pupil_centroid_m(r2, r1, s);
            assert!(
                (got - want).abs() < 2e-3 * r2,
                "r2 {r2} r1 {r1} s {s}: {got} vs {want}"
            );
        }
    }
    // Round stop: 4 R / (3 pi).
    let c = half_pupil_centroid_m(1.0, 1.0, 0.0);
    assert!((c - 4.0 / (3.0 * std::f64::consts::PI)).abs() < 1e-12);
}
