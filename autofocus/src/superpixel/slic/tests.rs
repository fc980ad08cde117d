use super::band::{band, BandState, BAND};
#[cfg(target_arch = "x86_64")]
use super::band::{band_avx2, band_avx512};
use super::lab::LAB_EPS;
use super::lab::{cbrt_newton, grey_chunk_generic, lab_chunk_generic, lab_f, tables, CBRT_N};
#[cfg(target_arch = "x86_64")]
use super::lab::{grey_chunk_avx2, grey_chunk_avx512, lab_chunk_avx2, lab_chunk_avx512};
use super::padded::Padded;
use super::tile::Portable;
use super::*;
use crate::image::GreyImage;
use crate::superpixel::Segmentation;
use rand::{Rng, SeedableRng};
use svaf_model::simd;

fn random_rgb(w: u32, h: u32, seed: u64) -> image::RgbImage {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    // Blocky colours plus noise, so segments have something to follow.
    let cols: Vec<[u8; 3]> = (0..16).map(|_| [rng.gen(), rng.gen(), rng.gen()]).collect();
    image::RgbImage::from_fn(w, h, |x, y| {
        let c = cols[((x / 13 + (y / 11) * 3) % 16) as usize];
        let n: i32 = rng.gen_range(-8..8);
        image::Rgb(c.map(|v| (v as i32 + n).clamp(0, 255) as u8))
    })
}

#[test]
fn grey_lightness_is_the_table_formula_bit_for_bit() {
    // The vectorised grey path against the scalar `lab_f`, on a dense sweep over and beyond
    // the clamp (negative, the linear part below LAB_EPS, the table, above 1.1) and every
    // table knot, at odd lengths (vector tails).
    let t = tables();
    let mut y: Vec<f32> = (0..200_003)
        .map(|i| -0.05 + 1.25 * i as f32 / 200_000.0)
        .collect();
    y.extend((0..=CBRT_N).map(|i| 1.1 * i as f32 / CBRT_N as f32));
    y.extend([0.0, LAB_EPS, 1.1, 1.2, f32::MIN_POSITIVE, -0.0]);
    let img = GreyImage {
        width: y.len(),
        height: 1,
        data: y.clone(),
    };
    let lab = LabImage::from_linear_grey(&img);
    for (k, (&v, &got)) in y.iter().zip(&lab.l).enumerate() {
        let want = 116.0 * lab_f(v.clamp(0.0, 1.1), &t.cbrt) - 16.0;
        assert_eq!(
            got.to_bits(),
            want.to_bits(),
            "y[{k}] = {v}: {got} vs {want}"
        );
    }
}

#[test]
fn lab_table_matches_exact_formula() {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let img =
        image::RgbImage::from_fn(64, 64, |_, _| image::Rgb([rng.gen(), rng.gen(), rng.gen()]));
    let lab = LabImage::from_rgb8(&img);
    let mut err = 0.0f64;
    for (i, p) in img.pixels().enumerate() {
        let e = lab_exact(p.0);
        err = err
            .max((e[0] - lab.l[i] as f64).abs())
            .max((e[1] - lab.a[i] as f64).abs())
            .max((e[2] - lab.b[i] as f64).abs());
    }
    assert!(err < 1e-3, "max Lab error {err}");
}

#[test]
fn newton_cube_root_is_f32_accurate_over_the_lab_range() {
    let mut worst = 0.0f64;
    for k in 0..=20000 {
        let t = LAB_EPS as f64 + (1.1 - LAB_EPS as f64) * k as f64 / 20000.0;
        let got = cbrt_newton(t as f32) as f64;
        worst = worst.max((got - t.cbrt()).abs() / t.cbrt());
    }
    assert!(worst < 1e-6, "relative error {worst}");
}

#[test]
fn fast_assignment_equals_brute_force() {
    let img = random_rgb(71, 53, 3);
    let lab = LabImage::from_rgb8(&img);
    let slic = Slic {
        n_segments: 30,
        ..Slic::default()
    };
    let mut centres = slic.initial_centres(&lab);
    for _ in 0..3 {
        let a = slic.assign(&lab, &centres);
        let b = slic.assign_brute_force(&lab, &centres);
        assert_eq!(a, b);
        centres = update_centres(&lab, &a, &centres);
    }
    // Grey path too.
    let grey = crate::image::rgb_to_linear_grey(&img);
    let lab = LabImage::from_linear_grey(&grey);
    let centres = slic.initial_centres(&lab);
    assert_eq!(
        slic.assign(&lab, &centres),
        slic.assign_brute_force(&lab, &centres)
    );
}

#[test]
fn fused_update_matches_update_centres() {
    // Width not a multiple of the lane count, windows clipped at every border.
    let img = random_rgb(83, 61, 5);
    let grey = crate::image::rgb_to_linear_grey(&img);
    for lab in [LabImage::from_rgb8(&img), LabImage::from_linear_grey(&grey)] {
        let slic = Slic {
            n_segments: 40,
            ..Slic::default()
        };
        let p = Padded::new(&lab);
        let mut c = slic.initial_centres(&lab);
        for _ in 0..3 {
            let mut labels = vec![0u32; 83 * 61];
            let fused = slic.assign_fused(&p, &c, &mut labels, true);
            assert_eq!(labels, slic.assign_brute_force(&lab, &c));
            let slow = update_centres(&lab, &labels, &c);
            for (a, b) in fused.iter().zip(&slow) {
                let d = [a.l - b.l, a.a - b.a, a.b - b.b, a.x - b.x, a.y - b.y];
                assert!(d.iter().all(|v| v.abs() < 1e-3), "{a:?} vs {b:?}");
            }
            // Centres move between rounds (the test exercises changing windows).
            assert!(slow.iter().zip(&c).any(|(a, b)| (a.x - b.x).abs() > 0.1));
            c = slow;
        }
    }
}

#[test]
fn portable_tile_kernels_equal_the_dispatched_ones() {
    // On an AVX-512 machine this compares the intrinsics with the portable lane loops
    // (elsewhere both sides run the same code and the test is trivially true).
    let img = random_rgb(83, 61, 6);
    let grey = crate::image::rgb_to_linear_grey(&img);
    for lab in [LabImage::from_rgb8(&img), LabImage::from_linear_grey(&grey)] {
        let slic = Slic {
            n_segments: 40,
            ..Slic::default()
        };
        let p = Padded::new(&lab);
        let mut c = slic.initial_centres(&lab);
        for _ in 0..3 {
            let mut fast = vec![0u32; 83 * 61];
            let mut port = vec![0u32; 83 * 61];
            let cf = slic.assign_fused_with(&p, &c, &mut fast, true, false);
            let cp = slic.assign_fused_with(&p, &c, &mut port, true, true);
            assert_eq!(fast, port);
            assert_eq!(cf, cp);
            c = cf;
        }
    }
}

#[test]
fn padded_lab_from_rgb8_equals_padding_the_lab_image() {
    let img = random_rgb(83, 61, 7);
    let direct = Padded::from_rgb8(&img);
    let via = Padded::new(&LabImage::from_rgb8(&img));
    assert_eq!(direct.stride, via.stride);
    assert_eq!(direct.l, via.l);
    assert_eq!(direct.a, via.a);
    assert_eq!(direct.b, via.b);
    // And the whole segmentation through either path.
    let slic = Slic {
        n_segments: 40,
        ..Slic::default()
    };
    assert_eq!(
        slic.segment_rgb8(&img),
        slic.segment_lab(&LabImage::from_rgb8(&img))
    );
}

#[test]
fn segments_are_connected_and_follow_edges() {
    let img = random_rgb(96, 80, 4);
    let slic = Slic {
        n_segments: 60,
        ..Slic::default()
    };
    let seg = slic.segment_rgb8(&img);
    assert!(seg.n_labels > 30 && seg.n_labels < 120, "{}", seg.n_labels);
    // Run-based connectivity equals the flood fill, on raw assignments too.
    let lab = LabImage::from_rgb8(&img);
    let raw = slic.assign(&lab, &slic.initial_centres(&lab));
    for min in [1, 20, 200] {
        assert_eq!(
            enforce_connectivity(&raw, 96, 80, min),
            enforce_connectivity_naive(&raw, 96, 80, min)
        );
    }
    // Every label is one 4-connected piece.
    let again = enforce_connectivity(&seg.labels, seg.width, seg.height, 1);
    assert_eq!(again.n_labels, seg.n_labels);
    // Boundary recall of the colour blocks' edges is high.
    let grey: Vec<f32> = img
        .pixels()
        .map(|p| ((p.0[0] as u32 / 32) * 64 + (p.0[1] as u32 / 32) * 8 + p.0[2] as u32 / 32) as f32)
        .collect();
    let _ = grey;
    let blocks: Vec<f32> = (0..96 * 80)
        .map(|i| ((i % 96) / 13 + ((i / 96) / 11) * 3) as f32 % 16.0)
        .collect();
    let truth = crate::superpixel::boundary::jumps(&blocks, 96, 80, 0.5);
    let r = crate::superpixel::boundary_recall(&seg, &truth, 2).unwrap();
    assert!(r > 0.8, "boundary recall {r}");
    // A regular grid (no colour) recalls much less.
    let grid = Segmentation::compact(
        (0..96 * 80)
            .map(|i| ((i % 96) / 12 + (i / 96) / 10 * 8) as u32)
            .collect(),
        96,
        80,
    );
    let rg = crate::superpixel::boundary_recall(&grid, &truth, 2).unwrap();
    assert!(r > rg + 0.1, "slic {r} vs grid {rg}");
}

#[test]
fn every_lab_kernel_build_equals_the_portable_one() {
    // The AVX-512 and AVX2 builds of the sRGB and grey conversion loops, each where the probe
    // allows it, against the portable build, bit for bit, at lengths with every vector tail.
    let t = tables();
    let img = random_rgb(257, 3, 9);
    let raw = img.as_raw();
    let mut y: Vec<f32> = (0..4099)
        .map(|i| -0.05 + 1.25 * i as f32 / 4098.0)
        .collect();
    y.extend([0.0, LAB_EPS, 1.1, 1.2, f32::MIN_POSITIVE, -0.0]);
    for n in [0usize, 1, 7, 15, 16, 17, 63, 64, 65, 200, 257 * 3] {
        let px = &raw[..n * 3];
        let lab = |f: &dyn Fn(&mut [f32], &mut [f32], &mut [f32])| {
            let (mut l, mut a, mut b) = (vec![0.0f32; n], vec![0.0f32; n], vec![0.0f32; n]);
            f(&mut l, &mut a, &mut b);
            [l, a, b].map(|v| v.iter().map(|x| x.to_bits()).collect::<Vec<u32>>())
        };
        let grey = |f: &dyn Fn(&mut [f32])| {
            let mut o = vec![0.0f32; n];
            f(&mut o);
            o.iter().map(|x| x.to_bits()).collect::<Vec<u32>>()
        };
        let yn = &y[..n];
        let want = lab(&|l, a, b| lab_chunk_generic(px, l, a, b, t));
        let want_grey = grey(&|o| grey_chunk_generic(yn, o, &t.cbrt));
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx2() {
                // SAFETY: the probe reports AVX2.
                let got = lab(&|l, a, b| unsafe { lab_chunk_avx2(px, l, a, b, t) });
                assert_eq!(got, want, "AVX2 Lab, {n} px");
                let got = grey(&|o| unsafe { grey_chunk_avx2(yn, o, &t.cbrt) });
                assert_eq!(got, want_grey, "AVX2 grey, {n} px");
            }
            if simd::avx512() {
                // SAFETY: the probe reports AVX-512 F with AVX2.
                let got = lab(&|l, a, b| unsafe { lab_chunk_avx512(px, l, a, b, t) });
                assert_eq!(got, want, "AVX-512 Lab, {n} px");
                let got = grey(&|o| unsafe { grey_chunk_avx512(yn, o, &t.cbrt) });
                assert_eq!(got, want_grey, "AVX-512 grey, {n} px");
            }
        }
        let _ = (&want, &want_grey);
    }
}

#[test]
fn every_band_kernel_build_equals_the_portable_one() {
    // Each band through the AVX-512 tile kernels and the AVX2 build of the portable ones (where
    // the probe allows them) against the baseline build of the portable kernels: labels and
    // centre sums bit for bit, colour and grey, with centres moved off the grid.
    let img = random_rgb(83, 61, 10);
    let grey = crate::image::rgb_to_linear_grey(&img);
    for lab in [LabImage::from_rgb8(&img), LabImage::from_linear_grey(&grey)] {
        let slic = Slic {
            n_segments: 40,
            ..Slic::default()
        };
        let p = Padded::new(&lab);
        let (w, h) = (p.width, p.height);
        let mut centres = slic.initial_centres(&lab);
        for (k, c) in centres.iter_mut().enumerate() {
            c.x += [3.7, -5.1, 0.0, 11.3][k % 4];
            c.y += [-2.2, 6.4, 9.8, 0.0][k % 4];
        }
        let wins = slic.windows(&centres, w, h);
        let wsp = slic.spatial_weight(w, h);
        type Kernel<'a> = &'a dyn Fn(usize, &mut [u32], &mut BandState);
        let run = |f: Kernel| {
            let mut labels = vec![0u32; w * h];
            let mut st = BandState::new(centres.len());
            for (bi, out) in labels.chunks_mut(BAND * w).enumerate() {
                f(bi * BAND, out, &mut st);
            }
            let acc: Vec<[u64; 6]> = st.acc.iter().map(|s| s.map(f64::to_bits)).collect();
            (labels, acc)
        };
        let want = run(&|r0, out, st| band::<Portable>(&p, &centres, &wins, wsp, r0, out, st));
        assert!(want.0.iter().all(|&l| (l as usize) < centres.len()));
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx2() {
                // SAFETY: the probe reports AVX2.
                let got =
                    run(&|r0, o, st| unsafe { band_avx2(&p, &centres, &wins, wsp, r0, o, st) });
                assert_eq!(got, want, "AVX2 build (grey {})", lab.grey);
            }
            if simd::avx512() {
                // SAFETY: the probe reports AVX-512 F with AVX2.
                let got =
                    run(&|r0, o, st| unsafe { band_avx512(&p, &centres, &wins, wsp, r0, o, st) });
                assert_eq!(got, want, "AVX-512 kernels (grey {})", lab.grey);
            }
        }
    }
}
