//! The loop on one scene: the first step, convergence from far and from both ends of the
//! range, fixed points, settings errors, and the failure flags (no texture, saturation, no
//! dual-pixel views).

use crate::{calib, dual_camera, gain};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::{self, flags, PdafParams, Status};
use svaf_autofocus::regions::RegionParams;
use svaf_autofocus::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::{metrics, scenes, Camera, GreyImage};
use svaf_model::OpticsConfig;

#[test]
fn first_step_from_a_uniform_focus_estimates_depth() {
    // One capture at 2 D: a plane at 2.7 D (in the linear range) is estimated to 0.1 D.
    let scene = scenes::tilted_plane(128, 96, 2.7, 2.7, 6);
    let truth = scene.depth_d.clone();
    let mut cam = dual_camera(scene, true);
    let p = PdafParams {
        max_captures: 1,
        regions: RegionParams {
            n_segments: 12,
            ..Default::default()
        },
        ..Default::default()
    };
    let out = pdaf::run(&mut cam, gain(), &p, None).unwrap();
    assert_eq!(out.captures, 1);
    let rmse = metrics::rmse(&out.depth_d, &truth);
    assert!(rmse < 0.1, "rmse {rmse}");
}

#[test]
fn beyond_the_linear_range_the_loop_still_converges() {
    // A plane at 3.6 D seen from 0 D (3.6 D defocus: ~100 px disparity, beyond the search
    // range of a 192-px image, and a 110 px blur): nothing is measurable, so the loop probes
    // new uniform foci (flagged) and converges once the defocus is within reach.
    let scene = scenes::tilted_plane(192, 128, 3.6, 3.6, 6);
    let truth = scene.depth_d.clone();
    let mut cam = dual_camera(scene, true);
    let p = PdafParams {
        start_focus_d: Some(0.0),
        regions: RegionParams {
            n_segments: 48,
            ..Default::default()
        },
        ..Default::default()
    };
    let out = pdaf::run(&mut cam, gain(), &p, None).unwrap();
    assert!(out.history[0].probed);
    assert!(out.history[0].flag_fraction(flags::BEYOND_LINEAR) > 0.99);
    assert!(out.captures <= 4, "{} captures", out.captures);
    let rmse = metrics::rmse(&out.depth_d, &truth);
    assert!(rmse < 0.05, "rmse {rmse}");
}

#[test]
fn tilted_plane_converges_from_both_ends_of_the_range() {
    // A 1-3 D slant from 0 D and from 4 D (1-3 D of defocus): within 0.05 D RMS in 4 captures.
    for start in [0.0, 4.0] {
        let scene = scenes::tilted_plane(256, 192, 1.0, 3.0, 4);
        let truth = scene.depth_d.clone();
        let mut cam = dual_camera(scene, true);
        let p = PdafParams {
            start_focus_d: Some(start),
            tolerance_d: 0.0,
            regions: RegionParams {
                n_segments: 48,
                ..Default::default()
            },
            ..Default::default()
        };
        let out = pdaf::run(&mut cam, gain(), &p, None).unwrap();
        assert_eq!(out.captures, 4);
        let rmse = metrics::rmse(&out.depth_d, &truth);
        assert!(rmse < 0.05, "start {start}: rmse {rmse}");
        // A constant focus per region leaves the slant inside each region.
        let mut cam = dual_camera(scenes::tilted_plane(256, 192, 1.0, 3.0, 4), true);
        let flat = pdaf::run(
            &mut cam,
            gain(),
            &PdafParams {
                surface: pdaf::FocalSurface::Constant,
                ..p.clone()
            },
            None,
        )
        .unwrap();
        let rmse_flat = metrics::rmse(&flat.depth_d, &truth);
        assert!(
            rmse_flat > 1.2 * rmse,
            "constant {rmse_flat} vs quadrants {rmse}"
        );
        // The slope measured on each region's quadrants (the default) against the slope of
        // its neighbours' focus (measured 0.021 / 0.020 against 0.037 / 0.036 D).
        let mut cam = dual_camera(scenes::tilted_plane(256, 192, 1.0, 3.0, 4), true);
        let p_nb = PdafParams {
            surface: pdaf::FocalSurface::Planar,
            ..p.clone()
        };
        let nb = pdaf::run(&mut cam, gain(), &p_nb, None).unwrap();
        let rmse_nb = metrics::rmse(&nb.depth_d, &truth);
        assert!(
            rmse < 0.8 * rmse_nb,
            "start {start}: quadrants {rmse} vs neighbours' plane {rmse_nb}"
        );
        // The quadrants read on the means of 4 rows (the default) against every row
        // (measured 0.020 / 0.019 against 0.021 / 0.020 D).
        assert_eq!(p.quadrant_row_step, 4);
        let mut cam = dual_camera(scenes::tilted_plane(256, 192, 1.0, 3.0, 4), true);
        let p_all = PdafParams {
            quadrant_row_step: 1,
            ..p.clone()
        };
        let all = pdaf::run(&mut cam, gain(), &p_all, None).unwrap();
        let rmse_all = metrics::rmse(&all.depth_d, &truth);
        assert!(
            (rmse - rmse_all).abs() < 0.005,
            "start {start}: means of 4 rows {rmse} vs every row {rmse_all}"
        );
    }
}

#[test]
fn invalid_loop_parameters_are_errors_naming_the_field() {
    let cases = [
        (
            "quadrant_row_step",
            PdafParams {
                quadrant_row_step: 0,
                ..Default::default()
            },
        ),
        (
            "edge_fill_guard_d",
            PdafParams {
                edge_fill_guard_d: -1.0,
                ..Default::default()
            },
        ),
        (
            "edge_fill_guard_d",
            PdafParams {
                edge_fill_guard_d: f64::NAN,
                ..Default::default()
            },
        ),
    ];
    for (field, p) in cases {
        let err = pdaf::PdafLoop::new((64, 48), (0.0, 4.0), gain(), p)
            .unwrap_err()
            .to_string();
        assert!(err.contains(field), "{field}: {err}");
    }
}

#[test]
fn a_slant_in_focus_is_a_fixed_point() {
    // Started at the true depth, the loop must stay there. It did not while superpixels merged
    // on raw disparity: under a focus map every in-focus region reads ~0 px, so all 12 coarse
    // regions merged into one and the slant was flattened to its mean (0.58 D RMS after one
    // capture); they now merge on disparities referred to the mean focus.
    let scene = scenes::tilted_plane(256, 192, 1.0, 3.0, 4);
    let truth = scene.depth_d.clone();
    let mut cam = dual_camera(scene, true);
    let p = PdafParams {
        tolerance_d: 0.0,
        regions: RegionParams {
            n_segments: 48,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut lp = pdaf::PdafLoop::new(cam.size(), cam.working_range_d(), gain(), p).unwrap();
    lp.focus_d.data.copy_from_slice(&truth.data);
    for k in 0..3 {
        let s = lp.step(&mut cam).unwrap();
        let rmse = metrics::rmse(&s.depth_d, &truth);
        // The first capture's coarse regions clamp each plane to the span of the values
        // fitted, which leaves the slant's two ends about 0.1 D short (0.06 D RMS).
        let limit = if k == 0 { 0.08 } else { 0.05 };
        assert!(rmse < limit, "capture {k}: rmse {rmse}");
    }
}

#[test]
fn textureless_scene_stops_with_a_flag() {
    let (w, h) = (96, 64);
    let scene = Scene::new(GreyImage::filled(w, h, 0.4), GreyImage::filled(w, h, 2.8)).unwrap();
    let mut cam = dual_camera(scene, true);
    let p = PdafParams {
        regions: RegionParams {
            n_segments: 8,
            ..Default::default()
        },
        ..Default::default()
    };
    let out = pdaf::run(&mut cam, gain(), &p, None).unwrap();
    assert_eq!(out.status, Status::NoTexture);
    // The start (the centre) and the two quarter points were tried, then it gave up.
    assert_eq!(out.captures, 3);
    assert!(out.history[..2].iter().all(|s| s.probed));
    assert!(out.flags.iter().all(|&f| f & flags::LOW_TEXTURE != 0));
    // The focus is back at the start, not sent somewhere by noise.
    assert!((out.depth_d.mean() - 2.0).abs() < 1e-6);
}

#[test]
fn saturated_regions_are_flagged() {
    let (w, h) = (96, 64);
    let tex = scenes::texture(w, h, 2);
    let bright = GreyImage::from_fn(w, h, |x, y| {
        if x < w / 2 {
            3.0 * tex.get(x, y)
        } else {
            tex.get(x, y)
        }
    });
    let scene = Scene::new(bright, GreyImage::filled(w, h, 2.3)).unwrap();
    let mut cam = dual_camera(scene, true);
    let p = PdafParams {
        max_captures: 1,
        regions: RegionParams {
            n_segments: 8,
            merge: false,
            ..Default::default()
        },
        ..Default::default()
    };
    let out = pdaf::run(&mut cam, gain(), &p, None).unwrap();
    let sat_left = (0..h)
        .flat_map(|y| (0..w / 4).map(move |x| (x, y)))
        .filter(|&(x, y)| out.flags[y * w + x] & flags::SATURATED != 0)
        .count();
    let sat_right = (0..h)
        .flat_map(|y| (3 * w / 4..w).map(move |x| (x, y)))
        .filter(|&(x, y)| out.flags[y * w + x] & flags::SATURATED != 0)
        .count();
    assert!(sat_left > (w / 4) * h / 2, "{sat_left}");
    assert_eq!(sat_right, 0);
    // The step keeps flags and confidence per region; its per-pixel views and shares agree
    // with the output's images (expanded through the labels).
    let last = out.history.last().unwrap();
    assert_eq!(last.flags(), out.flags);
    assert_eq!(last.confidence(), out.confidence);
    for bit in [flags::SATURATED, flags::LOW_TEXTURE, flags::BEYOND_LINEAR] {
        let direct = out.flags.iter().filter(|&&f| f & bit != 0).count() as f64 / (w * h) as f64;
        assert!((last.flag_fraction(bit) - direct).abs() < 1e-12);
    }
    assert!(last.flag_fraction(flags::SATURATED) > 0.1);
}

#[test]
fn a_camera_without_dual_pixel_views_is_an_error() {
    let scene = scenes::tilted_plane(32, 32, 2.0, 2.0, 1);
    let mut cam = SimulatedCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib(),
        SimConfig::default(),
    )
    .unwrap();
    let e = pdaf::run(&mut cam, gain(), &PdafParams::default(), None).unwrap_err();
    assert!(e.to_string().contains("dual-pixel"), "{e}");
}

#[test]
fn an_owned_update_is_the_borrowed_update_without_the_copy() {
    // Two loops on the same captures of a step edge (a new segmentation, then kept regions,
    // the coarse fallback): `update_owned` must give the same step as `update`, image included.
    let scene = scenes::step_edge(128, 96, 0.8, 3.1, 5);
    let mut cam = dual_camera(scene, true);
    let p = PdafParams {
        regions: RegionParams {
            n_segments: 40,
            ..Default::default()
        },
        ..Default::default()
    };
    let (size, range) = (cam.size(), cam.working_range_d());
    let mut a = pdaf::PdafLoop::new(size, range, gain(), p.clone()).unwrap();
    let mut b = pdaf::PdafLoop::new(size, range, gain(), p).unwrap();
    for k in 0..3 {
        let cap = cam.capture(&a.focus_d).unwrap();
        let want = cap.image.clone();
        let sa = a.update(&cap).unwrap();
        let sb = b.update_owned(cap).unwrap();
        assert_eq!(sa.image, want, "capture {k}");
        assert_eq!(sb.image, want, "capture {k}");
        assert_eq!(sa.depth_d, sb.depth_d, "capture {k}");
        assert_eq!(sa.region_flags, sb.region_flags, "capture {k}");
        assert_eq!(a.focus_d, b.focus_d, "capture {k}");
    }
}
