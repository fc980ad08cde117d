use super::*;
use crate::camera::Camera;
use crate::focus::by_name;
use crate::geometric_kernel::GeometricKernel;
use crate::image::GreyImage;
use crate::kernel::PupilPart;
use crate::metrics;
use crate::scenes;
use crate::simulator::{Scene, SimConfig, SimulatedCamera};
use crate::superpixel::Segmentation;
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

#[test]
fn windowed_noise_estimate_matches_the_pixel_loop_on_the_crop() {
    // Noise plus texture; whole image, an inner window, one cut at the image border, and
    // windows too small for the mask.
    let (w, h) = (97, 61);
    let tex = scenes::texture(w, h, 8);
    let mut state = 7u64;
    let img = GreyImage::from_fn(w, h, |x, y| {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        tex.get(x, y) + 0.02 * ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5)
    });
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-12);
    let whole = estimate_noise_sigma_naive(&img);
    assert!(whole > 0.0);
    assert!(close(estimate_noise_sigma(&img), whole));
    for (x0, y0, cw, ch) in [(24, 15, 48, 30), (60, 40, 37, 21), (0, 0, 5, 4)] {
        let naive = estimate_noise_sigma_naive(&img.crop(x0, y0, cw, ch));
        let fast = estimate_noise_sigma_in(&img, x0, y0, cw, ch);
        assert!(close(fast, naive), "{x0},{y0} {cw}x{ch}: {fast} vs {naive}");
    }
    let cut = estimate_noise_sigma_in(&img, 80, 50, 40, 40);
    assert!(close(
        cut,
        estimate_noise_sigma_naive(&img.crop(80, 50, 17, 11))
    ));
    assert_eq!(estimate_noise_sigma_in(&img, 10, 10, 2, 30), 0.0);
}

fn camera(scene: Scene, seed: u64) -> SimulatedCamera<GeometricKernel> {
    SimulatedCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &Calibration::nominal(OpticsConfig::prototype(), 2.0),
        SimConfig {
            seed,
            ..SimConfig::default()
        },
    )
    .unwrap()
}

/// A camera whose captures vary in exposure as a real one's do: each capture scaled by its
/// own factor in 0.7-1.3.
struct Dimmed<C> {
    inner: C,
    taken: usize,
}

impl<C: Camera> Camera for Dimmed<C> {
    fn size(&self) -> (usize, usize) {
        self.inner.size()
    }
    fn working_range_d(&self) -> (f64, f64) {
        self.inner.working_range_d()
    }
    fn capture(&mut self, focus_map_d: &GreyImage) -> crate::error::Result<crate::Capture> {
        let mut c = self.inner.capture(focus_map_d)?;
        let k = 0.7 + 0.6 * ((self.taken as f64 + 1.0) * 0.618_034).fract();
        self.taken += 1;
        c.image
            .data
            .iter_mut()
            .for_each(|v| *v = (*v as f64 * k) as f32);
        Ok(c)
    }
    fn captures(&self) -> usize {
        self.inner.captures()
    }
    fn throughput_model(&self) -> Option<&ThroughputCorrection> {
        self.inner.throughput_model()
    }
}

#[test]
fn captures_of_varying_exposure_give_the_depths_of_steady_ones() {
    // Same scene, same noise: with the brightness normalisation the dimmed camera's depth
    // map is the steady one's (the exposure cancels before segmentation and scoring);
    // comparing raw scores, the two differ (0.07-0.30 D RMS), for every measure.
    let scene = scenes::tilted_plane(192, 96, 1.0, 3.0, 12);
    for measure in crate::focus::NAMES {
        let run_with = |dimmed: bool, normalise: bool| {
            let p = CdafParams {
                measure: measure.parse().unwrap(),
                normalise_brightness: normalise,
                ..params(Variant::ThreeCapture)
            };
            let cam = camera(scene.clone(), 13);
            if dimmed {
                run(
                    &mut Dimmed {
                        inner: cam,
                        taken: 0,
                    },
                    &p,
                )
                .unwrap()
                .depth_d
            } else {
                run(&mut { cam }, &p).unwrap().depth_d
            }
        };
        let d = crate::metrics::rmse(&run_with(false, true), &run_with(true, true));
        let raw = crate::metrics::rmse(&run_with(false, false), &run_with(true, false));
        assert!(
            d < 1e-6,
            "{measure}: normalised, dimmed vs steady {d:.2e} D RMS"
        );
        assert!(
            raw > 0.02,
            "{measure}: raw scores, dimmed vs steady {raw:.4} D RMS"
        );
    }
}

fn params(variant: Variant) -> CdafParams {
    CdafParams {
        variant,
        iterations: 5,
        n_segments: 50,
        ..CdafParams::default()
    }
}

#[test]
fn step_edge_depths_are_found_by_both_variants() {
    let scene = scenes::step_edge(192, 96, 0.8, 3.1, 3);
    let truth = scene.depth_d.clone();
    // Bounds set on the source-focus simulator (seeds 5-8: 3-capture 0.013-0.14 D away from
    // the edge, 2-capture 0.11-0.18 D); with the destination focus the reused centre is
    // pixel-wise a real capture and both variants agree (measurements/studies/cdaf_study.md).
    for (variant, want_caps, bound) in [
        (Variant::ThreeCapture, 15, 0.1),
        (Variant::TwoCapture, 11, 0.2),
    ] {
        let mut cam = camera(scene.clone(), 5);
        let out = run(&mut cam, &params(variant)).unwrap();
        assert_eq!(out.captures, want_caps);
        assert_eq!(cam.captures(), want_caps);
        // Away from the edge (the superpixels straddling it may take either side).
        let mask: Vec<bool> = (0..192 * 96)
            .map(|i| ((i % 192) as i64 - 96).abs() > 20)
            .collect();
        let e = metrics::rmse_masked(&out.depth_d, &truth, Some(&mask));
        assert!(e < bound, "{variant:?}: depth rmse {e}");
        // The first iteration (1 D steps) is far coarser.
        let first = metrics::rmse_masked(&out.history[0].depth_d, &truth, Some(&mask));
        let unmasked = metrics::rmse(&out.history[0].depth_d, &truth);
        assert!(first > 0.1 && unmasked > e, "{first} {unmasked}");
    }
}

#[test]
fn textureless_regions_get_low_confidence_and_neighbour_depths() {
    let n = 144;
    let (scene, flat) = scenes::textureless(n, n, 4);
    let mut cam = camera(scene, 6);
    let p = CdafParams {
        n_segments: 80,
        ..params(Variant::TwoCapture)
    };
    let out = run(&mut cam, &p).unwrap();
    // Interior of each kind: the whole 9x9 neighbourhood is of that kind.
    let interior = |i: usize, want: bool| {
        let (x, y) = ((i % n) as i64, (i / n) as i64);
        (-4..=4).all(|dy| {
            (-4..=4).all(|dx| {
                let (xx, yy) = (x + dx, y + dy);
                xx >= 0
                    && yy >= 0
                    && xx < n as i64
                    && yy < n as i64
                    && flat[(yy * n as i64 + xx) as usize] == want
            })
        })
    };
    let mean = |want: bool| {
        let v: Vec<f64> = (0..n * n)
            .filter(|&i| interior(i, want))
            .map(|i| out.confidence.data[i] as f64)
            .collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let (c_flat, c_tex) = (mean(true), mean(false));
    assert!(c_flat < 0.6 * c_tex, "flat {c_flat} vs textured {c_tex}");
    // Depth in flat areas stays near the scene's range (no wild values). Flat regions take
    // their neighbours' depths, and a textured neighbour beside an occluding edge can itself
    // be off by up to ~0.5 D: with the destination focus (docs/physics.md#the-optical-layout)
    // the nearer
    // object's defocused light bleeds over it and shifts its contrast peak.
    for (i, &d) in out.depth_d.data.iter().enumerate() {
        if flat[i] {
            assert!(
                (0.4..=3.6).contains(&d),
                "flat pixel {i} depth {d} confidence {}",
                out.confidence.data[i]
            );
        }
    }
}

#[test]
fn all_in_focus_approaches_the_oracle() {
    let scene = scenes::tilted_plane(192, 96, 1.0, 3.0, 8);
    let truth = scene.depth_d.clone();
    let mut cam = camera(scene, 9);
    let oracle = cam.render(&truth, PupilPart::Full).unwrap();
    let out = run(&mut cam, &params(Variant::ThreeCapture)).unwrap();
    let acc = accuracy(&out, &truth, &oracle);
    let first = acc[0];
    let last = acc[acc.len() - 1];
    let best_psnr = acc.iter().map(|a| a.aif_psnr_db).fold(f64::MIN, f64::max);
    assert!(best_psnr > first.aif_psnr_db + 0.5, "{acc:?}");
    assert!(
        last.depth_rmse_d < 0.2 && last.depth_rmse_d < 0.6 * first.depth_rmse_d,
        "{acc:?}"
    );
    assert!(last.aif_ssim > first.aif_ssim, "{acc:?}");
    // The 2-capture variant reaches the same depth accuracy with fewer captures.
    let mut cam2 = camera(scenes::tilted_plane(192, 96, 1.0, 3.0, 8), 9);
    let out2 = run(&mut cam2, &params(Variant::TwoCapture)).unwrap();
    let last2 = *accuracy(&out2, &truth, &oracle).last().unwrap();
    assert!(last2.captures < last.captures, "{last2:?} vs {last:?}");
    assert!(
        last2.depth_rmse_d < last.depth_rmse_d + 0.02,
        "{last2:?} vs {last:?}"
    );
}

#[test]
fn grating_contrast_is_not_unimodal_in_focus() {
    // A disk blur's transfer function has zeros: a grating's contrast falls to zero at a
    // blur radius of about 0.61 periods and comes back (reversed) beyond it. The search
    // assumes unimodality, so this is the documented failure case.
    let (w, h) = (96, 48);
    let cam = SimulatedCamera::new(
        scenes::grating(w, h, 8.0, 2.0),
        GeometricKernel::new(OpticsConfig::prototype()),
        &Calibration::nominal(OpticsConfig::prototype(), 2.0),
        SimConfig {
            noise: None,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let m = by_name("tenengrad").unwrap();
    let s: Vec<f64> = (0..=40)
        .map(|i| {
            let f = 2.0 + i as f64 * 0.01;
            let img = cam
                .render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)
                .unwrap();
            m.score(&img.crop(16, 8, 64, 32))
        })
        .collect();
    let local_max = (1..s.len() - 1)
        .filter(|&i| s[i] > s[i - 1] && s[i] > s[i + 1])
        .count();
    assert!(local_max >= 1, "expected a side lobe: {s:?}");
    let argmax = (0..s.len()).max_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap();
    assert!(argmax <= 2, "in focus is the main peak: {s:?}");
}

#[test]
fn box_blur_equals_direct_average() {
    let img = scenes::texture(13, 9, 1);
    let b = box_blur(&img, 2);
    for y in 0..9i64 {
        for x in 0..13i64 {
            let mut s = 0.0f64;
            for j in -2..=2i64 {
                for i in -2..=2i64 {
                    s +=
                        img.get((x + i).clamp(0, 12) as usize, (y + j).clamp(0, 8) as usize) as f64;
                }
            }
            assert!((b.get(x as usize, y as usize) as f64 - s / 25.0).abs() < 1e-5);
        }
    }
}

#[test]
fn mode_and_fill_helpers() {
    let seg = Segmentation::compact(vec![0, 0, 0, 1, 1, 2], 6, 1);
    assert_eq!(
        mode_per_label(&seg, &[1.0, 2.0, 2.0, 3.0, 1.0, 0.5], 1e6),
        vec![2.0, 1.0, 0.5]
    );
    let d = fill_low_confidence(&seg, &[1.0, 7.0, 2.0], &[0.9, 0.0, 0.9], 0.1);
    assert_eq!(d, vec![1.0, 1.0, 2.0]);
}

#[test]
fn split_by_state_equals_the_per_pixel_rule() {
    // Labels: 8x8-px blocks of a 24x16 image; states: a random few values per pixel.
    use rand::{Rng, SeedableRng};
    let (w, h) = (24usize, 16usize);
    let labels: Vec<u32> = (0..w * h)
        .map(|i| ((i % w) / 8 + 3 * ((i / w) / 8)) as u32)
        .collect();
    let seg = Segmentation::compact(labels, w, h);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    // Mostly one value per label, some pixels of another, a few of a third.
    let v: Vec<f64> = seg
        .labels
        .iter()
        .map(|&l| {
            let u: f64 = rng.gen();
            l as f64
                + if u < 0.6 {
                    0.0
                } else if u < 0.95 {
                    0.25
                } else {
                    0.5
                }
        })
        .collect();
    let sizes = seg.sizes();
    let mode = mode_per_label(&seg, &v, 1e6);
    for frac in [0.05, 0.2, 0.5, 2.0] {
        let (s2, f2) = split_by_state(&seg, &v, 1e6, frac);
        let got = focus_map(&s2, &f2);
        assert_eq!(s2.n_labels, f2.len());
        // The 35 % groups (about 22 px) split off at 0.2 but not at 0.5.
        assert_eq!(
            s2.n_labels > seg.n_labels,
            frac <= 0.2,
            "frac {frac}: {}",
            s2.n_labels
        );
        for i in 0..w * h {
            let l = seg.labels[i] as usize;
            let same = (0..w * h)
                .filter(|&j| seg.labels[j] as usize == l && v[j] == v[i])
                .count();
            let want = if frac <= 1.0 && same >= 16 && same as f64 >= frac * sizes[l] as f64 {
                v[i]
            } else {
                mode[l]
            };
            assert!(
                (got.data[i] as f64 - want).abs() < 1e-6,
                "frac {frac} pixel {i}"
            );
            // A new label lies inside one old label.
            let nl = s2.labels[i];
            assert!((0..w * h)
                .filter(|&j| s2.labels[j] == nl)
                .all(|j| seg.labels[j] as usize == l));
        }
    }
}

#[test]
fn edge_reach_and_texture_masks_equal_their_definitions() {
    use rand::{Rng, SeedableRng};
    let (w, h) = (37usize, 23usize);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    // Piecewise-constant depth (a step and a disk) plus a gentle slope and a little jitter.
    let depth = GreyImage::from_fn(w, h, |x, y| {
        let base = if x < 15 { 1.0 } else { 2.5 };
        let disk = if (x as f32 - 28.0).powi(2) + (y as f32 - 8.0).powi(2) < 16.0 {
            1.0
        } else {
            0.0
        };
        base + disk + 0.002 * y as f32 + 0.001 * rng.gen::<f32>()
    });
    for (k, scale) in [(2.0, 1.0), (0.7, 1.0), (3.0, 0.5)] {
        let fast = edge_reach_mask(&depth, k, scale);
        let slow = edge_reach_mask_naive(&depth, k, scale);
        assert_eq!(fast, slow, "px_per_d {k} scale {scale}");
        assert!(fast.iter().any(|&b| b) && fast.iter().any(|&b| !b));
    }
    let tex = scenes::texture(w, h, 2);
    let tex = GreyImage::from_fn(w, h, |x, y| if x < 18 { 0.4 } else { tex.get(x, y) });
    let r = 2i64;
    let fast = textured_mask(&tex, r as usize, 0.01);
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let v: Vec<f64> = (-r..=r)
                .flat_map(|j| (-r..=r).map(move |i| (i, j)))
                .map(|(i, j)| {
                    tex.get(
                        (x + i).clamp(0, w as i64 - 1) as usize,
                        (y + j).clamp(0, h as i64 - 1) as usize,
                    ) as f64
                })
                .collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            // Away from the threshold, the f32 box sums agree with the direct std.
            if (sd - 0.01).abs() > 1e-4 {
                assert_eq!(
                    fast[y as usize * w + x as usize],
                    sd >= 0.01,
                    "({x}, {y}) sd {sd}"
                );
            }
        }
    }
    assert!(!fast[0] && fast[w - 1]);
}
