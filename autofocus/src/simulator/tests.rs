use super::coarse::block_kernel;
use super::*;
use crate::camera::Camera;
use crate::error::AfError;
use crate::geometric_kernel::GeometricKernel;
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, Kernel, PupilPart};
use rand::{Rng, SeedableRng};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn calib() -> Calibration {
    Calibration::nominal(OpticsConfig::prototype(), 2.0)
}

fn cam(scene: Scene, multires: Option<f64>) -> SimulatedCamera<GeometricKernel> {
    let cfg = SimConfig {
        noise: None,
        multires_radius_px: multires,
        border: Border::Black,
        normalize_coverage: false,
        // The throughput's dimming is its own test's (`throughput_dims_extreme_ramps_when_applied`).
        apply_throughput: false,
        ..SimConfig::default()
    };
    SimulatedCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib(),
        cfg,
    )
    .unwrap()
}

fn random_texture(w: usize, h: usize, seed: u64) -> GreyImage {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    GreyImage::from_fn(w, h, |_, _| rng.gen::<f32>())
}

#[test]
fn point_scene_reproduces_the_kernel() {
    let (w, h) = (64, 64);
    let mut tex = GreyImage::filled(w, h, 0.0);
    *tex.get_mut(30, 33) = 1.0;
    let scene = Scene::new(tex, GreyImage::filled(w, h, 2.5)).unwrap();
    let c = cam(scene, None);
    let focus = GreyImage::filled(w, h, 1.4);
    let img = c.render(&focus, PupilPart::Full).unwrap();
    let k = c
        .kernel
        .kernel(2.5 - 1.4, c.ramp_for_focus(1.4), PupilPart::Full);
    assert!(
        k.width > 20,
        "kernel should be a large blur, got width {}",
        k.width
    );
    let mut err = 0.0f32;
    for y in 0..h {
        for x in 0..w {
            let want = k.at(x as i64 - 30, y as i64 - 33);
            err = err.max((img.get(x, y) - want).abs());
        }
    }
    assert!(err < 1e-5, "max error {err}");
}

/// Plain gather convolution with zero boundary, the obviously-correct twin.
fn naive_convolution(tex: &GreyImage, k: &Kernel) -> GreyImage {
    GreyImage::from_fn(tex.width, tex.height, |qx, qy| {
        let mut s = 0.0f64;
        for py in 0..tex.height {
            for px in 0..tex.width {
                let kv = k.at(qx as i64 - px as i64, qy as i64 - py as i64);
                s += kv as f64 * tex.get(px, py) as f64;
            }
        }
        s as f32
    })
}

#[test]
fn flat_scene_equals_plain_convolution() {
    let (w, h) = (48, 40);
    let tex = random_texture(w, h, 3);
    let scene = Scene::new(tex.clone(), GreyImage::filled(w, h, 3.0)).unwrap();
    let c = cam(scene, None);
    let focus = GreyImage::filled(w, h, 2.6);
    let img = c.render(&focus, PupilPart::Full).unwrap();
    let k = c.kernel.kernel(0.4, c.ramp_for_focus(2.6), PupilPart::Full);
    let want = naive_convolution(&tex, &k);
    let err = img
        .data
        .iter()
        .zip(&want.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-4, "max error {err}");
}

#[test]
fn coarse_blur_is_close_to_full_resolution() {
    let (w, h) = (96, 96);
    let tex = random_texture(w, h, 4);
    let scene = Scene::new(tex, GreyImage::filled(w, h, 3.5)).unwrap();
    let focus = GreyImage::filled(w, h, 2.0);
    let full = cam(scene.clone(), None)
        .render(&focus, PupilPart::Full)
        .unwrap();
    let coarse = cam(scene, Some(12.0))
        .render(&focus, PupilPart::Full)
        .unwrap();
    let rms = (full
        .data
        .iter()
        .zip(&coarse.data)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum::<f64>()
        / (w * h) as f64)
        .sqrt();
    let mean = full.mean();
    assert!(rms < 0.01 * mean, "rms {rms} vs mean {mean}");
}

#[test]
fn in_focus_pixels_stay_sharp_next_to_defocused_ones() {
    // Gather physics (docs/physics.md#the-optical-layout): a pixel's focus blurs all light
    // arriving there. The
    // far side, focused at 1 D, is sharp beyond the reach of the near side's 0.5 D blur; the
    // defocused near object's light bleeds over the background within that reach (as in a
    // real lens); the near side, focused at 1.5 D and opaque, is sharp up to the edge.
    let (w, h) = (112, 48);
    let tex = random_texture(w, h, 5);
    let edge = 56;
    let (d_far, d_near) = (1.0f32, 1.5f32);
    let depth = GreyImage::from_fn(w, h, |x, _| if x < edge { d_far } else { d_near });
    let scene = Scene::new(tex.clone(), depth.clone()).unwrap();
    let c = cam(scene, Some(12.0));
    // Spatially varying focus: every pixel at its own depth.
    let img = c.render(&depth, PupilPart::Full).unwrap();
    // References: the whole scene at one depth, focused there.
    let reference = |d: f32| {
        cam(
            Scene::new(tex.clone(), GreyImage::filled(w, h, d)).unwrap(),
            None,
        )
        .render(&GreyImage::filled(w, h, d), PupilPart::Full)
        .unwrap()
    };
    let (near, far) = (reference(d_near), reference(d_far));
    let reach = c
        .kernel
        .kernel(
            (d_near - d_far) as f64,
            c.ramp_for_focus(d_far as f64),
            PupilPart::Full,
        )
        .reach();
    assert!(reach > 8 && reach + 12 < edge, "reach {reach}");
    let (mut err, mut bleed, mut nb) = (0.0f32, 0.0f64, 0usize);
    for y in 4..h - 4 {
        for x in 0..w {
            if x + reach + 1 < edge {
                err = err.max((img.get(x, y) - far.get(x, y)).abs());
            } else if x > edge + 3 {
                err = err.max((img.get(x, y) - near.get(x, y)).abs());
            } else if x + 2 < edge && x + reach / 2 >= edge {
                bleed += (img.get(x, y) - far.get(x, y)).abs() as f64;
                nb += 1;
            }
        }
    }
    assert!(err < 1e-4, "max error {err}");
    assert!(
        bleed / nb as f64 > 1e-3,
        "no bleeding: {}",
        bleed / nb as f64
    );
    // And those references are sharp: a delta up to the tilt, variance near the texture's.
    let var = |im: &GreyImage| {
        let m = im.mean();
        im.data.iter().map(|&v| (v as f64 - m).powi(2)).sum::<f64>() / im.data.len() as f64
    };
    let inner = |im: &GreyImage| im.crop(4, 8, edge - reach - 6, h - 16);
    assert!(
        var(&inner(&img)) > 0.45 * var(&inner(&tex)),
        "{} vs {} reach {reach}",
        var(&inner(&img)),
        var(&inner(&tex))
    );
    // Focusing everything at 1 D blurs the near half.
    let blurred = c
        .render(&GreyImage::filled(w, h, d_far), PupilPart::Full)
        .unwrap();
    let right = |im: &GreyImage| im.crop(edge + 8, 8, w - edge - 12, h - 16);
    assert!(var(&right(&blurred)) < 0.1 * var(&right(&tex)));
}

/// The block-to-block kernel by brute force over every source phase (the slow twin).
fn block_kernel_naive(k: &Kernel, f: usize) -> Kernel {
    let fi = f as i64;
    let mut out = block_kernel(k, f);
    out.data.iter_mut().for_each(|v| *v = 0.0);
    let inv = 1.0 / (f * f) as f32;
    for j in 0..k.height {
        for i in 0..k.width {
            let (dx, dy) = (k.min_dx + i as i64, k.min_dy + j as i64);
            let v = k.data[j * k.width + i] * inv;
            for ty in 0..fi {
                for tx in 0..fi {
                    let by = (ty + dy).div_euclid(fi) - out.min_dy;
                    let bx = (tx + dx).div_euclid(fi) - out.min_dx;
                    out.data[by as usize * out.width + bx as usize] += v;
                }
            }
        }
    }
    out
}

#[test]
fn block_kernel_matches_brute_force() {
    let c = cam(
        Scene::new(random_texture(8, 8, 1), GreyImage::filled(8, 8, 2.0)).unwrap(),
        None,
    );
    for &(defocus, ramp, f) in &[(1.3, 0.1, 4usize), (-0.8, -0.2, 2), (2.5, 0.0, 8)] {
        for part in [PupilPart::Full, PupilPart::Left] {
            let k = c.kernel.kernel(defocus, ramp, part);
            let (a, b) = (block_kernel(&k, f), block_kernel_naive(&k, f));
            assert_eq!(
                (a.width, a.height, a.min_dx, a.min_dy),
                (b.width, b.height, b.min_dx, b.min_dy)
            );
            let err = a
                .data
                .iter()
                .zip(&b.data)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(err < 1e-7, "{defocus} {ramp} {f}: {err}");
            assert!((a.sum() - k.sum()).abs() < 1e-5);
        }
    }
}

#[test]
fn piecewise_focus_on_a_plane_has_no_seams() {
    // The scatter model (focus taken at the source) left a dark or doubled column in each
    // dual-pixel view wherever the focus changed: the half kernels of the two sides move
    // their light in opposite directions. Gathering at the destination leaves every pixel
    // equal to the uniform-focus render of its own focus.
    let (w, h) = (96, 40);
    let tex = random_texture(w, h, 8);
    let scene = Scene::new(tex, GreyImage::filled(w, h, 1.3)).unwrap();
    let c = cam(scene, None);
    let stripes = GreyImage::from_fn(w, h, |x, _| if (x / 24) % 2 == 0 { 1.35 } else { 1.25 });
    for part in [PupilPart::Full, PupilPart::Left, PupilPart::Right] {
        let img = c.render(&stripes, part).unwrap();
        let a = c.render(&GreyImage::filled(w, h, 1.35), part).unwrap();
        let b = c.render(&GreyImage::filled(w, h, 1.25), part).unwrap();
        let mut err = 0.0f32;
        for y in 0..h {
            for x in 0..w {
                let want = if (x / 24) % 2 == 0 {
                    a.get(x, y)
                } else {
                    b.get(x, y)
                };
                err = err.max((img.get(x, y) - want).abs());
            }
        }
        assert!(err < 1e-5, "{part:?}: max error {err}");
    }
}

#[test]
fn reflect_border_keeps_a_flat_scene_flat() {
    let (w, h) = (40, 30);
    let scene = Scene::new(GreyImage::filled(w, h, 0.5), GreyImage::filled(w, h, 3.0)).unwrap();
    let cfg = SimConfig {
        noise: None,
        apply_throughput: false,
        ..SimConfig::default()
    };
    let k = GeometricKernel::new(OpticsConfig::prototype());
    let c = SimulatedCamera::new(scene.clone(), k, &calib(), cfg).unwrap();
    let img = c
        .render(&GreyImage::filled(w, h, 2.5), PupilPart::Full)
        .unwrap();
    let err = img
        .data
        .iter()
        .map(|v| (v - 0.5).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-3, "reflect border: {err}");
    // With a black border (and no normalisation) the corners darken.
    let c = cam(scene, None);
    let img = c
        .render(&GreyImage::filled(w, h, 2.5), PupilPart::Full)
        .unwrap();
    assert!(img.get(0, 0) < 0.4);
}

#[test]
fn throughput_dims_extreme_ramps_when_applied() {
    let (w, h) = (48, 32);
    let scene = Scene::new(GreyImage::filled(w, h, 0.5), GreyImage::filled(w, h, 3.0)).unwrap();
    let k = GeometricKernel::new(OpticsConfig::prototype());
    let cfg = SimConfig {
        noise: None,
        apply_throughput: true,
        ..SimConfig::default()
    };
    let c = SimulatedCamera::new(scene, k, &calib(), cfg).unwrap();
    for f in [2.0, 3.5, 0.5] {
        let img = c
            .render(&GreyImage::filled(w, h, f), PupilPart::Full)
            .unwrap();
        let want = 0.5 * k.throughput(c.ramp_for_focus(f as f64));
        let got = img.crop(8, 8, 32, 16).mean();
        assert!((got - want).abs() < 1e-3, "focus {f}: {got} vs {want}");
    }
    assert!(k.throughput(c.ramp_for_focus(3.5)) < 0.95);
}

#[test]
fn dual_pixel_views_sum_to_the_full_image_and_split_with_defocus() {
    let (w, h) = (40, 40);
    let mut tex = GreyImage::filled(w, h, 0.0);
    *tex.get_mut(20, 20) = 1.0;
    let c = cam(Scene::new(tex, GreyImage::filled(w, h, 2.3)).unwrap(), None);
    let focus = GreyImage::filled(w, h, 2.0);
    let full = c.render(&focus, PupilPart::Full).unwrap();
    let l = c.render(&focus, PupilPart::Left).unwrap();
    let r = c.render(&focus, PupilPart::Right).unwrap();
    let err = full
        .data
        .iter()
        .zip(l.data.iter().zip(&r.data))
        .map(|(f, (a, b))| (f - a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-5, "{err}");
    let cx = |im: &GreyImage| {
        let (mut s, mut n) = (0.0, 0.0);
        for y in 0..h {
            for x in 0..w {
                s += x as f64 * im.get(x, y) as f64;
                n += im.get(x, y) as f64;
            }
        }
        s / n
    };
    assert!(cx(&l) < 19.0 && cx(&r) > 21.0, "{} {}", cx(&l), cx(&r));
}

#[test]
fn dual_pixel_views_hold_half_the_light_with_coverage_normalisation() {
    // The default configuration (coverage normalisation, mirrored border) on a textured
    // two-depth scene: each view holds half of the image, the views sum to the full-pupil
    // image, and an occluder hides the background in each view as in the full image.
    let (w, h) = (48, 48);
    let mut tex = GreyImage::filled(w, h, 0.0);
    let mut depth = GreyImage::filled(w, h, 1.5);
    for y in 0..h {
        for x in 0..w {
            *tex.get_mut(x, y) = 0.3 + 0.2 * (((x * 7 + y * 3) % 11) as f32 / 11.0);
            if x >= 24 {
                *depth.get_mut(x, y) = 2.8;
            }
        }
    }
    let scene = Scene::new(tex, depth).unwrap();
    let c = SimulatedCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib(),
        SimConfig {
            noise: None,
            apply_throughput: false,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let focus = GreyImage::filled(w, h, 2.0);
    let full = c.render(&focus, PupilPart::Full).unwrap();
    let l = c.render(&focus, PupilPart::Left).unwrap();
    let r = c.render(&focus, PupilPart::Right).unwrap();
    let mean =
        |im: &GreyImage| im.data.iter().map(|v| *v as f64).sum::<f64>() / im.data.len() as f64;
    assert!(
        (mean(&l) / mean(&full) - 0.5).abs() < 0.02,
        "{} vs {}",
        mean(&l),
        mean(&full)
    );
    assert!(
        (mean(&r) / mean(&full) - 0.5).abs() < 0.02,
        "{} vs {}",
        mean(&r),
        mean(&full)
    );
    let worst = full
        .data
        .iter()
        .zip(l.data.iter().zip(&r.data))
        .map(|(f, (a, b))| ((f - a - b) / f).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 0.05, "views sum to the full image within {worst}");
}

#[test]
fn noise_has_the_expected_statistics_and_quantisation() {
    let mut img = GreyImage::filled(200, 100, 0.5);
    let n = NoiseModel::default();
    apply_noise(&mut img, &n, 9, 0);
    let m = img.mean();
    let sd = (img
        .data
        .iter()
        .map(|&v| (v as f64 - m).powi(2))
        .sum::<f64>()
        / img.data.len() as f64)
        .sqrt();
    let want = (0.5 * n.full_well_e + n.read_noise_e.powi(2)).sqrt() / n.full_well_e;
    assert!((m - 0.5).abs() < 1e-3, "mean {m}");
    // Quantisation (step 1/1023) adds step^2/12 of variance.
    let q = 1.0 / 1023.0;
    let want = (want * want + q * q / 12.0).sqrt();
    assert!((sd / want - 1.0).abs() < 0.05, "sd {sd} vs {want}");
    for &v in &img.data {
        let dn = v as f64 * 1023.0;
        assert!((dn - dn.round()).abs() < 1e-3);
    }
}

#[test]
fn bad_input_is_rejected() {
    let e = Scene::new(GreyImage::filled(4, 4, 0.0), GreyImage::filled(4, 5, 1.0)).unwrap_err();
    assert!(matches!(e, AfError::SizeMismatch { .. }), "{e}");
    let s = Scene::new(GreyImage::filled(4, 4, 0.0), GreyImage::filled(4, 4, 4.5)).unwrap();
    let e = SimulatedCamera::new(
        s,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib(),
        SimConfig::default(),
    )
    .unwrap_err();
    assert!(matches!(e, AfError::OutOfRange { .. }), "{e}");
    let mut c = cam(
        Scene::new(GreyImage::filled(4, 4, 0.0), GreyImage::filled(4, 4, 1.0)).unwrap(),
        None,
    );
    assert!(c.capture(&GreyImage::filled(5, 4, 1.0)).is_err());
    assert!(c.capture(&GreyImage::filled(4, 4, 9.0)).is_err());
    assert_eq!(c.captures(), 0);
    c.capture(&GreyImage::filled(4, 4, 1.0)).unwrap();
    assert_eq!(c.captures(), 1);
}
