use super::*;
use crate::image::GreyImage;
use crate::scenes;
use crate::superpixel::Segmentation;
use pyramid::ssd;
use svaf_model::simd;

/// Blocks of `bw x bh` as regions.
pub(crate) fn grid(w: usize, h: usize, bw: usize, bh: usize) -> Segmentation {
    let nx = w.div_ceil(bw);
    let labels = (0..w * h)
        .map(|i| ((i / w) / bh * nx + (i % w) / bw) as u32)
        .collect();
    Segmentation {
        width: w,
        height: h,
        labels,
        n_labels: nx * h.div_ceil(bh),
    }
}

/// Integer-shifted pair: right(x + d) = left(x), edges replicated.
pub(crate) fn shifted_pair(
    tex: &GreyImage,
    seg: &Segmentation,
    d: &[i64],
) -> (GreyImage, GreyImage) {
    let (w, h) = tex.size();
    let left = tex.clone();
    let right = GreyImage::from_fn(w, h, |x, y| {
        let di = d[seg.labels[y * w + x] as usize];
        let xs = (x as i64 - di).clamp(0, w as i64 - 1) as usize;
        tex.get(xs, y)
    });
    (left, right)
}

#[test]
fn lane_ssd_matches_the_sequential_sum() {
    // The fast estimator's portable 8-lane f32 sum, and its AVX2 and AVX-512 kernels where
    // the CPU has them, against a sequential f64 sum on every run length up to 300 (every
    // tail included), fixed seed.
    let mut state = 12345u64;
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 40) as f32 / (1u64 << 24) as f32
    };
    let a: Vec<f32> = (0..300).map(|_| next()).collect();
    let b: Vec<f32> = (0..300).map(|_| next()).collect();
    for n in 0..=300 {
        let naive: f64 = (0..n).map(|i| ((a[i] - b[i]) as f64).powi(2)).sum();
        let mut fast_sums = vec![ssd::ssd_lanes(&a[..n], &b[..n])];
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: the probe reports AVX2 and FMA.
            fast_sums.push(unsafe { ssd::ssd_avx2(&a[..n], &b[..n]) });
        }
        #[cfg(target_arch = "x86_64")]
        if simd::avx512() {
            // SAFETY: the probe reports AVX-512F.
            fast_sums.push(unsafe { ssd::ssd_avx512(&a[..n], &b[..n]) });
        }
        for fast in fast_sums {
            let fast = fast as f64;
            assert!(
                (fast - naive).abs() <= 1e-5 * naive.max(1e-3),
                "n {n}: {fast} vs {naive}"
            );
        }
    }
}

#[test]
fn multi_shift_ssd_is_bit_identical_to_one_shift_at_a_time() {
    // The AVX-512 kernel that loads a run once for 3, 6, 7 or 8 shifts (and the per-shift
    // fallback for other counts) against the single-shift kernel, on every run length up
    // to 200 and shifts spread over a 40-px row margin, fixed seed.
    #[cfg(target_arch = "x86_64")]
    if simd::avx512() {
        let mut state = 777u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            state >> 33
        };
        let row: Vec<f32> = (0..260).map(|_| (next() % 4096) as f32 / 4096.0).collect();
        let a: Vec<f32> = (0..200).map(|_| (next() % 4096) as f32 / 4096.0).collect();
        for n in 0..=200 {
            for nk in [1usize, 3, 5, 6, 7, 8] {
                let starts: Vec<usize> = (0..nk).map(|_| (next() % 61) as usize).collect();
                let mut out = vec![f32::NAN; nk];
                // SAFETY: AVX-512F reported; every start + n <= 60 + 200 = row.len().
                unsafe { ssd::ssd_multi_avx512(&a[..n], &row, &starts, &mut out) };
                for (k, &s) in starts.iter().enumerate() {
                    // SAFETY: AVX-512F reported.
                    let one = unsafe { ssd::ssd_avx512(&a[..n], &row[s..s + n]) };
                    assert_eq!(out[k].to_bits(), one.to_bits(), "n {n} nk {nk} k {k}");
                }
            }
        }
    }
}

/// 160x96 texture in 40x48 blocks shifted by `(i * 7 % 23) - 11` px, noiseless, +-16 px:
/// views, regions, shifts, settings.
fn integer_shift_case() -> (
    GreyImage,
    GreyImage,
    Segmentation,
    Vec<i64>,
    DisparityParams,
) {
    let (w, h) = (160, 96);
    let tex = scenes::texture(w, h, 3);
    let seg = grid(w, h, 40, 48);
    let shifts: Vec<i64> = (0..seg.n_labels as i64)
        .map(|i| (i * 7 % 23) - 11)
        .collect();
    let (l, r) = shifted_pair(&tex, &seg, &shifts);
    let p = DisparityParams {
        max_disparity_px: 16,
        noise_sigma: Some(0.0),
        ..Default::default()
    };
    (l, r, seg, shifts, p)
}

#[test]
fn brute_force_and_pyramid_agree_on_integer_shifts() {
    let (l, r, seg, shifts, p) = integer_shift_case();
    let bf = BruteForce.estimate(&l, &r, &seg, &p).unwrap();
    let py = Pyramid.estimate(&l, &r, &seg, &p).unwrap();
    for (i, (&s, (a, b))) in shifts.iter().zip(bf.iter().zip(&py)).enumerate() {
        assert!(
            (a.disparity_px - s as f64).abs() < 0.15,
            "region {i}: brute force {} vs true {s}",
            a.disparity_px
        );
        assert!(
            (a.disparity_px - b.disparity_px).abs() < 1e-6,
            "region {i}: brute force {} vs pyramid {}",
            a.disparity_px,
            b.disparity_px
        );
        assert!(a.confidence > 0.9 && (a.confidence - b.confidence).abs() < 1e-6);
    }
}

#[test]
fn a_search_near_a_hint_agrees_with_the_exhaustive_one() {
    // `estimate_near` from hints up to 2.4 px off the true shift (the pyramid searches
    // level 0 around them alone) against the exhaustive search, which ignores the hints;
    // also through focus seams. Hints of the wrong count are refused.
    let (l, r, seg, shifts, p) = integer_shift_case();
    let near: Vec<f64> = shifts
        .iter()
        .enumerate()
        .map(|(i, &s)| s as f64 + [-2.4, 1.3, 0.0, 2.2][i % 4])
        .collect();
    let (w, h) = l.size();
    let focus = banded_focus(w, h, &[70, 110], &[1.0, 1.6, 2.2]);
    let seams = FocusSeams {
        focus_d: &focus,
        step_d: 0.15,
        min_share: 0.25,
    };
    for sm in [None, Some(&seams)] {
        let bf = BruteForce
            .estimate_near(&l, &r, &seg, sm, &near, &p)
            .unwrap();
        let py = Pyramid.estimate_near(&l, &r, &seg, sm, &near, &p).unwrap();
        for (i, (a, b)) in bf.iter().zip(&py).enumerate() {
            assert!(
                (a.disparity_px - b.disparity_px).abs() < 1e-6
                    && (a.confidence - b.confidence).abs() < 1e-6,
                "seams {}: region {i}: brute force {a:?} vs near {b:?}",
                sm.is_some()
            );
        }
    }
    let e = Pyramid
        .estimate_near(&l, &r, &seg, None, &near[1..], &p)
        .unwrap_err();
    assert!(e.to_string().contains("near_px"), "{e}");
}

#[test]
fn row_means_keep_the_noise_of_every_row_and_every_second_row_does_not() {
    // The quadrant estimate's reading of fewer rows (`PdafParams::quadrant_row_step`):
    // on a noisy shifted pair (fixed seed) of a texture seen through a lens (a 5-tap
    // binomial blur, about 1 px), the error over 48 regions with the views' means of two
    // rows (noise over sqrt 2) stays near every row's and well below every second row's
    // (half the photons; measured 0.29, 0.33 and 0.41 px). On pixel-scale texture,
    // uncorrelated from row to row, the means lose as much as skipping: averaging halves
    // its gradient energy too.
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let (w, h) = (256usize, 192usize);
    let sharp = scenes::texture(w, h, 3);
    let taps = [1.0f32, 4.0, 6.0, 4.0, 1.0].map(|t| t / 16.0);
    let at = |x: i64, y: i64| {
        sharp.get(
            x.clamp(0, w as i64 - 1) as usize,
            y.clamp(0, h as i64 - 1) as usize,
        )
    };
    let tex = GreyImage::from_fn(w, h, |x, y| {
        let mut v = 0.0;
        for (i, ti) in taps.iter().enumerate() {
            for (j, tj) in taps.iter().enumerate() {
                v += ti * tj * at(x as i64 + i as i64 - 2, y as i64 + j as i64 - 2);
            }
        }
        v
    });
    let seg = grid(w, h, 32, 32);
    let shifts: Vec<i64> = (0..seg.n_labels as i64).map(|k| k % 7 - 3).collect();
    let (l0, r0) = shifted_pair(&tex, &seg, &shifts);
    let sigma = 0.03;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
    let nd = Normal::new(0.0, sigma).unwrap();
    let near: Vec<f64> = shifts.iter().map(|&d| d as f64 + 0.4).collect();
    // The regions on the kept rows (rows 2 j: also the means' labels).
    let rows2 = Segmentation {
        width: w,
        height: h / 2,
        labels: (0..w * h / 2)
            .map(|i| seg.labels[(i / w) * 2 * w + i % w])
            .collect(),
        n_labels: seg.n_labels,
    };
    // Squared errors summed over the regions.
    let sq = |l: &GreyImage, r: &GreyImage, sg: &Segmentation, noise: f64| -> f64 {
        let p = DisparityParams {
            noise_sigma: Some(noise),
            max_disparity_px: 16,
            ..Default::default()
        };
        let e = Pyramid.estimate_near(l, r, sg, None, &near, &p).unwrap();
        e.iter()
            .zip(&shifts)
            .map(|(e, &s)| (e.disparity_px - s as f64).powi(2))
            .sum()
    };
    // Six noise draws, pooled (288 region estimates per reading).
    let (mut all, mut means, mut skip) = (0.0, 0.0, 0.0);
    let draws = 6;
    for _ in 0..draws {
        let mut noisy = |img: &GreyImage| {
            GreyImage::from_fn(w, h, |x, y| img.get(x, y) + nd.sample(&mut rng) as f32)
        };
        let (l, r) = (noisy(&l0), noisy(&r0));
        all += sq(&l, &r, &seg, sigma);
        means += sq(
            &l.row_means(2),
            &r.row_means(2),
            &rows2,
            sigma / 2f64.sqrt(),
        );
        skip += sq(&l.every_nth_row(2), &r.every_nth_row(2), &rows2, sigma);
    }
    let n = (draws * seg.n_labels) as f64;
    let (all, means, skip) = ((all / n).sqrt(), (means / n).sqrt(), (skip / n).sqrt());
    assert!(
        means < 1.1 * all && means < 0.85 * skip,
        "RMSE px: every row {all:.4}, row means {means:.4}, every second row {skip:.4}"
    );
}

#[test]
fn textureless_region_has_low_confidence_and_a_tame_value() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let (w, h) = (128, 64);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let nd = Normal::new(0.0, 0.01).unwrap();
    let left = GreyImage::from_fn(w, h, |_, _| 0.5 + nd.sample(&mut rng) as f32);
    let right = GreyImage::from_fn(w, h, |_, _| 0.5 + nd.sample(&mut rng) as f32);
    let seg = grid(w, h, 32, 32);
    let p = DisparityParams {
        max_disparity_px: 32,
        ..Default::default()
    };
    for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
        for r in est.estimate(&left, &right, &seg, &p).unwrap() {
            assert!(r.confidence < 0.05, "{}: {r:?}", est.name());
            assert!(r.disparity_px.abs() <= 16.0, "{}: {r:?}", est.name());
        }
    }
}

/// A focus map of column bands: `f[i]` on `[cuts[i - 1], cuts[i])`.
fn banded_focus(w: usize, h: usize, cuts: &[usize], f: &[f32]) -> GreyImage {
    GreyImage::from_fn(w, h, |x, _| f[cuts.iter().filter(|&&c| x >= c).count()])
}

/// 160x96 texture in 40x48 blocks shifted by `(i * 5 % m) - m / 2`: views, regions,
/// shifts.
fn seam_case(m: i64) -> (GreyImage, GreyImage, Segmentation, Vec<i64>) {
    let (w, h) = (160, 96);
    let tex = scenes::texture(w, h, 3);
    let seg = grid(w, h, 40, 48);
    let shifts: Vec<i64> = (0..seg.n_labels as i64)
        .map(|i| (i * 5 % m) - m / 2)
        .collect();
    let (l, r) = shifted_pair(&tex, &seg, &shifts);
    (l, r, seg, shifts)
}

fn seams_of(focus_d: &GreyImage) -> FocusSeams<'_> {
    FocusSeams {
        focus_d,
        step_d: 0.15,
        min_share: 0.25,
    }
}

#[test]
fn a_focus_without_seams_changes_nothing() {
    // A uniform focus (and steps below the seam threshold) has no seam: both estimators
    // give the plain estimate bit for bit.
    let (l, r, seg, _) = seam_case(13);
    let p = DisparityParams {
        max_disparity_px: 16,
        noise_sigma: Some(0.01),
        ..Default::default()
    };
    let gentle = banded_focus(l.width, l.height, &[50, 90], &[1.0, 1.1, 1.2]);
    for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
        let plain = est.estimate(&l, &r, &seg, &p).unwrap();
        let with = est
            .estimate_with(&l, &r, &seg, Some(&seams_of(&gentle)), &p)
            .unwrap();
        assert_eq!(plain, with, "{}", est.name());
    }
}

#[test]
fn brute_force_and_pyramid_agree_within_focus_seams() {
    // Seams through the middle of regions (runs cut) and on region borders; true shifts
    // within each region's support. The pyramid must find the brute force's minimum.
    let (l, r, seg, shifts) = seam_case(11);
    let p = DisparityParams {
        max_disparity_px: 16,
        noise_sigma: Some(0.0),
        ..Default::default()
    };
    let focus = banded_focus(l.width, l.height, &[40, 70, 125], &[0.5, 2.0, 2.1, 3.5]);
    let seams = seams_of(&focus);
    let bf = BruteForce
        .estimate_with(&l, &r, &seg, Some(&seams), &p)
        .unwrap();
    let py = Pyramid
        .estimate_with(&l, &r, &seg, Some(&seams), &p)
        .unwrap();
    // The seams did cut the support (the costs, so the confidences, moved).
    assert_ne!(BruteForce.estimate(&l, &r, &seg, &p).unwrap(), bf);
    for (i, (&s, (a, b))) in shifts.iter().zip(bf.iter().zip(&py)).enumerate() {
        assert!(
            (a.disparity_px - s as f64).abs() < 0.15,
            "region {i}: brute force {} vs true {s}",
            a.disparity_px
        );
        assert!(
            (a.disparity_px - b.disparity_px).abs() < 1e-6
                && (a.confidence - b.confidence).abs() < 1e-6,
            "region {i}: brute force {a:?} vs pyramid {b:?}"
        );
    }
}

#[test]
fn a_seam_hides_a_sharp_neighbour_from_a_blurred_region() {
    // Left block in focus (both views the same texture), right block blurred flat (grey
    // plus independent noise) under another focus. Without seams the right block's cost
    // rises wherever its partners reach the sharp texture, so it gets a confident shift it
    // did not measure (measured: +5.9 px at confidence 0.92). With the seam those pairs
    // are left out and it has no confidence.
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let (w, h) = (128, 64);
    let tex = scenes::texture(w, h, 5);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let nd = Normal::new(0.0, 0.005).unwrap();
    let mut view = |_: u8| {
        GreyImage::from_fn(w, h, |x, y| {
            let n = nd.sample(&mut rng) as f32;
            if x < 64 {
                tex.get(x, y) + n
            } else {
                0.5 + n
            }
        })
    };
    let (l, r) = (view(0), view(1));
    let seg = grid(w, h, 64, 64);
    let p = DisparityParams {
        max_disparity_px: 32,
        noise_sigma: Some(0.005),
        ..Default::default()
    };
    let focus = banded_focus(w, h, &[64], &[0.8, 3.1]);
    let seams = seams_of(&focus);
    for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
        let plain = est.estimate(&l, &r, &seg, &p).unwrap();
        let with = est.estimate_with(&l, &r, &seg, Some(&seams), &p).unwrap();
        assert!(plain[1].confidence > 0.5, "{}: {:?}", est.name(), plain[1]);
        assert!(with[1].confidence < 0.05, "{}: {:?}", est.name(), with[1]);
        // The sharp block is measured as before: 0 px, confident.
        assert!(with[0].confidence > 0.9 && with[0].disparity_px.abs() < 0.1);
    }
}

#[test]
fn bad_inputs_are_errors() {
    let a = GreyImage::filled(8, 8, 0.5);
    let b = GreyImage::filled(9, 8, 0.5);
    let seg = grid(8, 8, 4, 4);
    let p = DisparityParams::default();
    assert!(Pyramid.estimate(&a, &b, &seg, &p).is_err());
    assert!(BruteForce.estimate(&a, &a, &grid(8, 7, 4, 4), &p).is_err());
    let p0 = DisparityParams {
        max_disparity_px: 0,
        ..p
    };
    assert!(Pyramid.estimate(&a, &a, &seg, &p0).is_err());
    assert!(by_name("nope").is_err() && by_name("pyramid").is_ok());
    // Seams: a focus map of another size, a non-positive step, a share outside [0, 1].
    let f9 = GreyImage::filled(9, 8, 1.0);
    let f8 = GreyImage::filled(8, 8, 1.0);
    let bad = [(&f9, 0.15, 0.25), (&f8, 0.0, 0.25), (&f8, 0.15, 1.5)];
    for (focus_d, step_d, min_share) in bad {
        let s = FocusSeams {
            focus_d,
            step_d,
            min_share,
        };
        for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
            let e = est.estimate_with(&a, &a, &seg, Some(&s), &p).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains("focus map") || msg.contains("seam"), "{msg}");
        }
    }
}
