//! Tests of the confidence, the edge-aware fill, the throughput correction and the brightness
//! invariance of the search.

use super::*;
use crate::camera::Camera;
use crate::geometric_kernel::GeometricKernel;
use crate::image::GreyImage;
use crate::kernel::PupilPart;
use crate::scenes;
use crate::simulator::{Scene, SimConfig, SimulatedCamera};
use crate::superpixel::Segmentation;
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn calib() -> Calibration {
    Calibration::nominal(OpticsConfig::prototype(), 2.0)
}

fn camera(scene: Scene, config: SimConfig) -> SimulatedCamera<GeometricKernel> {
    SimulatedCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib(),
        config,
    )
    .unwrap()
}

#[test]
fn the_fill_follows_the_guide_image_across_an_intensity_edge() {
    // A 6x1 strip of 1-px labels: 0 | 1 2 3 4 | 5, dark 0-2 and bright 3-5. The confident ends
    // hold 1 D and 3 D; the unconfident middle takes the depth of the side it looks like.
    let seg = Segmentation::compact((0..6).collect(), 6, 1);
    let guide = GreyImage {
        width: 6,
        height: 1,
        data: vec![0.2, 0.2, 0.2, 0.8, 0.8, 0.8],
    };
    let depth = [1.0, 0.0, 4.0, 0.0, 4.0, 3.0];
    let conf = [0.9, 0.0, 0.0, 0.0, 0.0, 0.9];
    let (d, filled) = fill_edge_aware(&seg, &guide, &depth, &conf, 0.1, 0.1);
    assert_eq!(filled, vec![false, true, true, true, true, false]);
    assert_eq!((d[0], d[5]), (1.0, 3.0));
    for l in 1..3 {
        assert!((d[l] - 1.0).abs() < 0.01, "dark label {l}: {}", d[l]);
    }
    for l in 3..5 {
        assert!((d[l] - 3.0).abs() < 0.01, "bright label {l}: {}", d[l]);
    }
    // Without an intensity edge the middle interpolates between the ends (harmonic on a chain).
    let flat = GreyImage::filled(6, 1, 0.5);
    let (d, _) = fill_edge_aware(&seg, &flat, &depth, &conf, 0.1, 0.1);
    for l in 1..5 {
        let want = 1.0 + 2.0 * l as f64 / 5.0;
        assert!((d[l] - want).abs() < 1e-3, "label {l}: {} vs {want}", d[l]);
    }
    // Nothing confident: nothing filled, values unchanged.
    let (d, filled) = fill_edge_aware(&seg, &guide, &depth, &[0.0; 6], 0.1, 0.1);
    assert_eq!(d, depth.to_vec());
    assert!(filled.iter().all(|&f| !f));
}

#[test]
fn the_throughput_correction_undoes_the_simulated_throughput() {
    // Noiseless captures with the simulator's throughput, divided by the model's throughput
    // from the calibration, equal the captures without it (up to the simulator's 0.02 D focus
    // bins); the dimming itself is real (below 0.9 at the range's ends).
    let (w, h) = (48, 32);
    let scene = Scene::new(scenes::texture(w, h, 3), GreyImage::filled(w, h, 2.0)).unwrap();
    let cfg = SimConfig {
        noise: None,
        ..SimConfig::default()
    };
    assert!(cfg.apply_throughput, "the simulator dims by default");
    let lit = camera(scene.clone(), cfg);
    let plain = camera(
        scene,
        SimConfig {
            apply_throughput: false,
            ..cfg
        },
    );
    let t = ThroughputCorrection::from_calibration(&calib(), cfg.working_range_d).unwrap();
    assert!(t.at(0.0) < 0.9 && t.at(4.0) < 0.9 && (t.at(2.0) - 1.0).abs() < 1e-9);
    let map = GreyImage::from_fn(w, h, |x, _| 0.1 + 3.8 * x as f32 / (w - 1) as f32);
    let a = lit.render(&map, PupilPart::Full).unwrap();
    let b = plain.render(&map, PupilPart::Full).unwrap();
    let mut worst = 0.0f64;
    for i in 0..w * h {
        let corrected = a.data[i] as f64 / t.at(map.data[i] as f64);
        worst = worst.max((corrected - b.data[i] as f64).abs() / b.data[i].max(1e-3) as f64);
    }
    assert!(worst < 5e-3, "worst relative difference {worst}");
    let mut bad = calib();
    bad.parameters.focus_gain_d_per_cpx = svaf_calib::calibration::Estimate::exact(0.0);
    let e = ThroughputCorrection::from_calibration(&bad, (0.0, 4.0)).unwrap_err();
    assert!(e.to_string().contains("focus_gain_d_per_cpx"), "{e}");
}

#[test]
fn vignetting_and_exposure_jitter_scale_the_captures() {
    let (w, h) = (41, 31);
    let scene = Scene::new(GreyImage::filled(w, h, 0.5), GreyImage::filled(w, h, 2.0)).unwrap();
    let cfg = SimConfig {
        noise: None,
        vignetting_corner: 0.7,
        exposure_jitter: 0.3,
        ..SimConfig::default()
    };
    let mut cam = camera(scene.clone(), cfg);
    let focus = GreyImage::filled(w, h, 2.0);
    let mut exposures = Vec::new();
    for _ in 0..6 {
        let img = cam.capture(&focus).unwrap().image;
        let centre = img.get(20, 15) as f64 / 0.5;
        let corner = img.get(0, 0) as f64 / 0.5;
        assert!((corner / centre - 0.7).abs() < 1e-4, "{corner} / {centre}");
        assert!((0.7 - 1e-6..=1.3 + 1e-6).contains(&centre), "{centre}");
        exposures.push(centre);
    }
    exposures.sort_by(f64::total_cmp);
    assert!(exposures[5] - exposures[0] > 0.05, "{exposures:?}");
    for (field, bad) in [
        (
            "vignetting_corner",
            SimConfig {
                vignetting_corner: 0.0,
                ..cfg
            },
        ),
        (
            "exposure_jitter",
            SimConfig {
                exposure_jitter: 1.0,
                ..cfg
            },
        ),
    ] {
        let e = SimulatedCamera::new(
            scene.clone(),
            GeometricKernel::new(OpticsConfig::prototype()),
            &calib(),
            bad,
        )
        .unwrap_err();
        assert!(e.to_string().contains(field), "{e}");
    }
}

/// A textured plane from `d_left` to `d_right` D with three flat patches (texture std below
/// 0.001); returns the scene and the patches' mask.
fn plane_with_flat_patches(w: usize, h: usize) -> (Scene, Vec<bool>) {
    let mut scene = scenes::tilted_plane(w, h, 0.5, 3.5, 21);
    let patches = [(w / 10, h / 4), (w / 2 - 24, h / 2), (3 * w / 4 - 8, h / 6)];
    let mut mask = vec![false; w * h];
    for &(x0, y0) in &patches {
        for y in y0..(y0 + 48).min(h) {
            for x in x0..(x0 + 48).min(w) {
                let v = scene.texture.get(x, y);
                *scene.texture.get_mut(x, y) = 0.5 + 0.003 * (v - 0.5);
                mask[y * w + x] = true;
            }
        }
    }
    (scene, mask)
}

/// Pixels off by more than 0.25 D, as a share of `mask`'s pixels.
fn gross_share(depth: &GreyImage, truth: &GreyImage, mask: &[bool]) -> f64 {
    let (mut bad, mut n) = (0usize, 0usize);
    for i in 0..mask.len() {
        if mask[i] {
            n += 1;
            bad += ((depth.data[i] - truth.data[i]).abs() > 0.25) as usize;
        }
    }
    bad as f64 / n.max(1) as f64
}

#[test]
fn flat_patches_in_a_textured_plane_are_filled_flagged_and_off_the_range_ends() {
    let (w, h) = (256, 160);
    let (scene, patch) = plane_with_flat_patches(w, h);
    let truth = scene.depth_d.clone();
    let textured = textured_mask(&scene.texture, 4, 0.005);
    let mut cam = camera(scene, SimConfig::default());
    let p = CdafParams {
        n_segments: 80,
        ..CdafParams::default()
    };
    let out = run(&mut cam, &p).unwrap();
    // The patches' interiors (at least 6 px inside) are filled and flagged.
    let inside: Vec<bool> = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            (-6..=6).all(|d| {
                let (xx, yy) = (
                    (x + d).clamp(0, w as i64 - 1),
                    (y + d).clamp(0, h as i64 - 1),
                );
                let (xy, yx) = (
                    (x + d).clamp(0, w as i64 - 1),
                    (y - d).clamp(0, h as i64 - 1),
                );
                patch[yy as usize * w + xx as usize] && patch[yx as usize * w + xy as usize]
            })
        })
        .collect();
    let n_in = inside.iter().filter(|&&b| b).count();
    let flagged = (0..w * h).filter(|&i| inside[i] && out.filled[i]).count();
    let patch_rmse = crate::metrics::rmse_masked(&out.depth_d, &truth, Some(&inside));
    let searched_rmse = crate::metrics::rmse_masked(&out.searched_depth_d, &truth, Some(&inside));
    let gross = gross_share(&out.depth_d, &truth, &textured);
    let kept: Vec<bool> = (0..w * h).map(|i| inside[i] && !out.filled[i]).collect();
    let kept_gross = gross_share(&out.depth_d, &truth, &kept);
    eprintln!(
        "patch interiors: {flagged} / {n_in} flagged, RMSE {patch_rmse:.3} D (searched \
         {searched_rmse:.3} D), unflagged gross share {kept_gross:.3}; textured gross share \
         {gross:.4}; filled share {:.3}",
        out.filled_share()
    );
    // Where the patches are not flagged, their neighbours' defocused light measured them.
    assert!(flagged as f64 >= 0.25 * n_in as f64, "{flagged} / {n_in}");
    assert!(
        patch_rmse < 0.2 && patch_rmse < 0.5 * searched_rmse,
        "patch RMSE {patch_rmse} (searched {searched_rmse})"
    );
    // No filled pixel at a range end: the plane spans 0.5-3.5 D of the 0-4 D range.
    for i in 0..w * h {
        if out.filled[i] {
            let d = out.depth_d.data[i];
            assert!((0.25..=3.75).contains(&d), "filled pixel {i} at {d} D");
        }
    }
    assert!(
        gross <= 0.01,
        "gross-error share on textured pixels {gross}"
    );
}

#[test]
fn brightness_scaled_captures_give_the_depths_of_unscaled_ones() {
    // Each capture scaled by its own factor in 0.7-1.3 and a radial fall-off to 70 % at the
    // corners, default settings, noiseless (detector noise would differ with the signal).
    let (w, h) = (192, 128);
    let scene = scenes::tilted_plane(w, h, 0.5, 3.5, 23);
    let p = CdafParams {
        n_segments: 60,
        ..CdafParams::default()
    };
    let cfg = SimConfig {
        noise: None,
        ..SimConfig::default()
    };
    let plain = run(&mut camera(scene.clone(), cfg), &p).unwrap();
    // Exposure alone cancels exactly.
    let jitter_cfg = SimConfig {
        exposure_jitter: 0.3,
        ..cfg
    };
    let jittered = run(&mut camera(scene.clone(), jitter_cfg), &p).unwrap();
    let d = crate::metrics::rmse(&plain.depth_d, &jittered.depth_d);
    assert!(d < 1e-6, "exposure jitter: {d} D RMS");
    let scaled_cfg = SimConfig {
        vignetting_corner: 0.7,
        ..jitter_cfg
    };
    let scaled = run(&mut camera(scene, scaled_cfg), &p).unwrap();
    let rms = crate::metrics::rmse(&plain.depth_d, &scaled.depth_d);
    let both: Vec<bool> = (0..w * h)
        .map(|i| !plain.filled[i] && !scaled.filled[i])
        .collect();
    let n_both = both.iter().filter(|&&b| b).count();
    let differ = (0..w * h)
        .filter(|&i| both[i] && (plain.depth_d.data[i] - scaled.depth_d.data[i]).abs() > 0.1)
        .count();
    eprintln!(
        "with the fall-off: {rms:.4} D RMS; confident in both {n_both} px, {differ} differ by > 0.1 D"
    );
    // The fall-off moves SLIC's superpixels a little (the flat field is estimated, not known).
    assert!(rms < 0.05, "{rms} D RMS");
    assert!(differ as f64 <= 0.05 * n_both as f64, "{differ} / {n_both}");
}
