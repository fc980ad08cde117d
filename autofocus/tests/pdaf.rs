//! PDAF: disparity estimators, the model gain, the sign convention against the simulator, the
//! loop's first step and its failure flags. Small images only.

use svaf_autofocus::disparity::{BruteForce, DisparityEstimator, DisparityParams, Pyramid};
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::{BlurKernel, PupilPart};
use svaf_autofocus::pdaf::{self, flags, DisparityGain, PdafParams, Status};
use svaf_autofocus::regions::{self, RegionParams};
use svaf_autofocus::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::superpixel::Segmentation;
use svaf_autofocus::{metrics, scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn calib() -> Calibration {
    Calibration::nominal(OpticsConfig::prototype(), 2.0)
}

fn gain() -> DisparityGain {
    DisparityGain::from_calibration(&calib()).unwrap()
}

fn grid(w: usize, h: usize, bw: usize, bh: usize) -> Segmentation {
    let nx = w.div_ceil(bw);
    Segmentation {
        width: w,
        height: h,
        labels: (0..w * h)
            .map(|i| ((i / w) / bh * nx + (i % w) / bw) as u32)
            .collect(),
        n_labels: nx * h.div_ceil(bh),
    }
}

fn dual_camera(scene: Scene, noise: bool) -> DualPixelCamera<GeometricKernel> {
    let cfg = SimConfig {
        noise: if noise {
            Some(Default::default())
        } else {
            None
        },
        ..SimConfig::default()
    };
    DualPixelCamera::new(
        scene,
        GeometricKernel::new(OpticsConfig::prototype()),
        &calib(),
        cfg,
    )
    .unwrap()
}

/// A band-limited texture evaluated exactly at any x: sum of sinusoids below 0.35 cycles/px.
fn bandlimited(x: f64, y: f64) -> f32 {
    let waves = [
        (0.031, 0.017, 0.3),
        (0.083, -0.041, 1.1),
        (0.147, 0.061, 2.0),
        (0.211, -0.013, 0.7),
        (0.053, 0.112, 2.9),
        (0.29, 0.07, 4.1),
    ];
    let v: f64 = waves
        .iter()
        .map(|&(fx, fy, ph)| (std::f64::consts::TAU * (fx * x + fy * y) + ph).cos())
        .sum();
    (0.5 + 0.05 * v) as f32
}

#[test]
fn known_subpixel_shifts_are_recovered() {
    // Each 48x40 block has its own shift; right(x + d) = left(x) exactly (analytic texture).
    let (w, h) = (192, 120);
    let seg = grid(w, h, 48, 40);
    let shifts: Vec<f64> = (0..seg.n_labels)
        .map(|i| -7.0 + 1.37 * i as f64 + 0.11 * (i % 3) as f64)
        .collect();
    let left = GreyImage::from_fn(w, h, |x, y| {
        let d = shifts[seg.labels[y * w + x] as usize];
        bandlimited(x as f64 + 0.5 * d, y as f64)
    });
    let right = GreyImage::from_fn(w, h, |x, y| {
        let d = shifts[seg.labels[y * w + x] as usize];
        bandlimited(x as f64 - 0.5 * d, y as f64)
    });
    let p = DisparityParams {
        max_disparity_px: 16,
        noise_sigma: Some(0.002),
        ..Default::default()
    };
    for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
        let e = est.estimate(&left, &right, &seg, &p).unwrap();
        let se: f64 = e
            .iter()
            .zip(&shifts)
            .map(|(e, s)| (e.disparity_px - s).powi(2))
            .sum::<f64>();
        let rmse = (se / shifts.len() as f64).sqrt();
        assert!(rmse <= 0.1, "{}: sub-pixel RMSE {rmse:.3} px", est.name());
        assert!(e.iter().all(|e| e.confidence > 0.9));
    }
}

#[test]
fn pyramid_equals_brute_force_on_a_simulated_capture() {
    let scene = scenes::step_edge(128, 64, 1.4, 2.6, 3);
    let mut cam = dual_camera(scene, true);
    let cap = cam.capture(&GreyImage::filled(128, 64, 2.0)).unwrap();
    let (l, r) = (cap.left.unwrap(), cap.right.unwrap());
    let seg = grid(128, 64, 32, 32);
    let p = DisparityParams {
        max_disparity_px: 40,
        ..Default::default()
    };
    let a = BruteForce.estimate(&l, &r, &seg, &p).unwrap();
    let b = Pyramid.estimate(&l, &r, &seg, &p).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert!(
            (x.disparity_px - y.disparity_px).abs() < 1e-3,
            "{x:?} vs {y:?}"
        );
        assert!((x.confidence - y.confidence).abs() < 1e-3);
    }
}

#[test]
fn gain_matches_the_centroids_of_the_half_pupil_kernels() {
    let g = gain();
    let k = GeometricKernel::new(OpticsConfig::prototype());
    for &ramp in &[0.0, 0.08, -0.15, 0.2] {
        let defocus = 1.0;
        let l = k.kernel(defocus, ramp, PupilPart::Left).centroid().0;
        let r = k.kernel(defocus, ramp, PupilPart::Right).centroid().0;
        let numeric = (r - l) / defocus;
        let model = g.px_per_d(ramp);
        assert!(
            (numeric - model).abs() < 0.01 * model,
            "ramp {ramp}: kernels {numeric:.3} px/D vs model {model:.3} px/D"
        );
    }
    // The clipped aperture lowers the gain away from rest.
    assert!(g.px_per_d(0.2) < g.px_per_d(0.0));
}

#[test]
fn sign_convention_matches_the_simulator() {
    // Object nearer than the focus (D > F): the right view moves right (positive disparity).
    let (w, h) = (96, 64);
    for &(depth, focus) in &[(2.4f32, 2.0f32), (1.5, 2.0)] {
        let scene = Scene::new(scenes::texture(w, h, 4), GreyImage::filled(w, h, depth)).unwrap();
        let mut cam = dual_camera(scene, false);
        let cap = cam.capture(&GreyImage::filled(w, h, focus)).unwrap();
        let seg = grid(w, h, 96, 64);
        let p = DisparityParams {
            max_disparity_px: 24,
            ..Default::default()
        };
        let e = Pyramid
            .estimate(
                cap.left.as_ref().unwrap(),
                cap.right.as_ref().unwrap(),
                &seg,
                &p,
            )
            .unwrap();
        let want = gain().px_per_d_at_focus(focus as f64) * (depth - focus) as f64;
        assert!(
            (e[0].disparity_px - want).abs() < 0.05 * want.abs() + 0.2,
            "D {depth} F {focus}: {} px vs {want:.2} px",
            e[0].disparity_px
        );
    }
}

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

/// The 0.8 | 3.1 D step edge (256x192, 48 superpixels, noisy) run from `start_d` with the
/// loop's defaults changed by `tweak`.
fn run_step_edge(start_d: f64, tweak: impl FnOnce(&mut PdafParams)) -> pdaf::PdafOutput {
    let mut cam = dual_camera(scenes::step_edge(256, 192, 0.8, 3.1, 5), true);
    let mut p = PdafParams {
        start_focus_d: Some(start_d),
        tolerance_d: 0.0,
        regions: RegionParams {
            n_segments: 48,
            ..Default::default()
        },
        ..Default::default()
    };
    tweak(&mut p);
    pdaf::run(&mut cam, gain(), &p, None).unwrap()
}

#[test]
fn the_coarse_fallback_brings_a_far_half_back_across_a_depth_edge() {
    // A 0.8 | 3.1 D step edge from 4 D: after the first step the far half is ~1.9 D out of
    // focus, unconfident at the full superpixel count, and without the fallback it is filled
    // from the near half (3.1 D) and stays there. With it, the far half's coarse parents
    // measure its defocus and it comes back. Compared away from the edge's halo (x < 64).
    // The fill guard is off: it alone also keeps the far half from the near half's fill, on
    // the first step, and would hide the fallback's effect.
    let run = |coarse_fallback: bool| {
        let out = run_step_edge(4.0, |p| {
            p.coarse_fallback = coarse_fallback;
            p.edge_fill_guard_d = 0.0;
        });
        let far: Vec<f64> = (0..192)
            .flat_map(|y| (0..64).map(move |x| (x, y)))
            .map(|(x, y)| out.depth_d.get(x, y) as f64)
            .collect();
        let rmse = (far.iter().map(|d| (d - 0.8).powi(2)).sum::<f64>() / far.len() as f64).sqrt();
        let coarse = out
            .history
            .iter()
            .any(|s| s.flag_fraction(flags::COARSE) > 0.0);
        (rmse, coarse)
    };
    let (with, used) = run(true);
    let (without, unused) = run(false);
    assert!(used && !unused);
    assert!(with < 0.1, "far half {with} D off with the fallback");
    assert!(without > 1.0, "far half {without} D off without it");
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
fn tracking_follows_a_slow_plane_and_flags_a_fast_one() {
    // An approaching plane, one capture per frame: at 0.05 D/frame the focus error is the
    // one-frame lag and no frame lags; at 0.5 D/frame the loop falls behind and says so.
    let (w, h) = (192usize, 128usize);
    for (rate, slow) in [(0.05f32, true), (0.5, false)] {
        let at = |t: usize| {
            let d = (1.2 + rate * t as f32).min(3.9);
            scenes::tilted_plane(w, h, d, d, 6)
        };
        let p = PdafParams {
            start_focus_d: Some(2.0),
            regions: RegionParams {
                n_segments: 48,
                ..Default::default()
            },
            ..Default::default()
        };
        let mut lp = pdaf::PdafLoop::new((w, h), (0.0, 4.0), gain(), p).unwrap();
        let mut cam = dual_camera(at(0), true);
        for _ in 0..3 {
            lp.step(&mut cam).unwrap();
        }
        let frames = (1..=5).map(|t| {
            let s = at(t);
            let truth = s.depth_d.clone();
            (dual_camera(s, true), Some(truth))
        });
        let rep = pdaf::track(&mut lp, frames).unwrap();
        let errs: Vec<f64> = rep.iter().map(|r| r.focus_rmse_d.unwrap()).collect();
        let lagging = rep.iter().filter(|r| r.lagging).count();
        if slow {
            assert!(errs.iter().all(|&e| e < 0.08), "errors {errs:?}");
            assert_eq!(lagging, 0, "errors {errs:?}");
        } else {
            assert!(lagging >= 2, "lagging {lagging}, errors {errs:?}");
        }
    }
}

/// A loop (48 superpixels, start 2 D, the given motion prediction gain) after 3 captures of
/// `s0`.
fn settled_loop(s0: Scene, prediction: f64) -> pdaf::PdafLoop {
    let p = PdafParams {
        start_focus_d: Some(2.0),
        motion_prediction_gain: prediction,
        regions: RegionParams {
            n_segments: 48,
            ..Default::default()
        },
        ..Default::default()
    };
    let mut lp = pdaf::PdafLoop::new(s0.texture.size(), (0.0, 4.0), gain(), p).unwrap();
    let mut cam = dual_camera(s0, true);
    for _ in 0..3 {
        lp.step(&mut cam).unwrap();
    }
    lp
}

/// Focus RMSE per frame of `track` over frames 1..=n of `at`, after 3 captures of frame 0.
fn track_errors(at: &dyn Fn(usize) -> Scene, n: usize, prediction: f64) -> Vec<f64> {
    let mut lp = settled_loop(at(0), prediction);
    let frames = (1..=n).map(|t| {
        let s = at(t);
        let truth = s.depth_d.clone();
        (dual_camera(s, true), Some(truth))
    });
    let rep = pdaf::track(&mut lp, frames).unwrap();
    rep.iter().map(|r| r.focus_rmse_d.unwrap()).collect()
}

/// A 192x128 textured plane approaching at 0.2 D/frame from 1.2 D, frame `t`.
fn approaching_plane(t: usize) -> Scene {
    let d = (1.2 + 0.2 * t as f32).min(3.9);
    scenes::tilted_plane(192, 128, d, d, 6)
}

#[test]
fn motion_prediction_removes_the_lag_on_a_plane_moving_in_depth_only() {
    // A plane approaching at 0.2 D/frame: without prediction every frame is one step (0.2 D)
    // behind; with it, once the change has repeated, the focus meets the plane. A square
    // moving sideways changes each pixel once, which is not predicted: no frame gets worse.
    let (w, h) = (192usize, 128usize);
    let plane = approaching_plane;
    let (lag, pred) = (track_errors(&plane, 5, 0.0), track_errors(&plane, 5, 1.0));
    assert!(lag[2..].iter().all(|&e| e > 0.15), "without: {lag:?}");
    assert!(
        pred[3..].iter().all(|&e| e < 0.05),
        "with: {pred:?} (without {lag:?})"
    );
    let square = |t: usize| pdaf::moving_square(w, h, t, 48, 30.0, 8.0, 1.0, 3.0, 7);
    let (a, b) = (track_errors(&square, 4, 0.0), track_errors(&square, 4, 1.0));
    for (x, y) in a.iter().zip(&b) {
        assert!(y <= &(x + 0.01), "square: with {b:?}, without {a:?}");
    }
    // Out of range is an error that names the field.
    let bad = PdafParams {
        motion_prediction_gain: 3.0,
        ..Default::default()
    };
    let e = pdaf::PdafLoop::new((w, h), (0.0, 4.0), gain(), bad).unwrap_err();
    assert!(e.to_string().contains("motion_prediction_gain"), "{e}");
}

#[test]
fn a_loop_driven_frame_by_frame_predicts_only_when_told_it_tracks() {
    // The approaching plane of the test above, one `step` per frame by hand: repeated
    // captures (the default) ignore the gain, bit for bit; `set_tracking(true)` makes them
    // frames, and the focus meets the plane as under `track`.
    let plane = approaching_plane;
    let errors = |prediction: f64, tracking: bool| -> (Vec<f64>, Vec<f32>) {
        let mut lp = settled_loop(plane(0), prediction);
        lp.set_tracking(tracking);
        let mut err = Vec::new();
        let mut last = Vec::new();
        for t in 1..=5 {
            let s = plane(t);
            let truth = s.depth_d.clone();
            let mut cam = dual_camera(s, true);
            lp.resegment_next();
            // The focus this frame is captured under, against its truth (as `track` reports).
            err.push(svaf_autofocus::metrics::rmse(&lp.focus_d, &truth));
            last = lp.step(&mut cam).unwrap().depth_d.data;
        }
        (err, last)
    };
    let (plain, plain_last) = errors(0.0, false);
    let (ignored, ignored_last) = errors(1.0, false);
    assert_eq!(plain, ignored);
    assert!(plain_last == ignored_last);
    let (pred, _) = errors(1.0, true);
    assert!(plain[2..].iter().all(|&e| e > 0.15), "without: {plain:?}");
    assert!(pred[3..].iter().all(|&e| e < 0.05), "with: {pred:?}");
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
fn dual_pixel_views_sum_to_the_image_and_carry_half_the_light() {
    let scene = scenes::step_edge(64, 48, 1.0, 3.0, 2);
    let cam = dual_camera(scene, false);
    let f = GreyImage::filled(64, 48, 2.0);
    let l = cam.render(&f, PupilPart::Left).unwrap();
    let r = cam.render(&f, PupilPart::Right).unwrap();
    let full = cam.render(&f, PupilPart::Full).unwrap();
    let ratio = (l.mean() + r.mean()) / full.mean();
    assert!((ratio - 1.0).abs() < 0.02, "{ratio}");
    assert!((l.mean() / r.mean() - 1.0).abs() < 0.02);
}

#[test]
fn regions_follow_the_capture() {
    let img = scenes::texture(64, 48, 1);
    let seg = regions::superpixels(
        &img,
        &RegionParams {
            n_segments: 10,
            ..Default::default()
        },
    );
    assert!(seg.n_labels >= 4);
}

#[test]
fn focus_seams_take_a_step_edge_nearer_its_depths() {
    // A 0.8 | 3.1 D step edge from 2 D, 4 captures. Without seams, far-half regions shown
    // far from their depth compare their blur with the sharp neighbour across the focus step
    // and read a confident near-zero disparity, so they stay (measured 0.561 D); with the
    // seams cutting the cost's support they keep moving. The
    // neighbours' plane as the focal surface, as when the seams were measured (with the
    // default quadrant slopes: 0.418 against 0.657 D).
    let truth = scenes::step_edge(256, 192, 0.8, 3.1, 5).depth_d;
    let run = |seam_step_d: f64| {
        let out = run_step_edge(2.0, |p| {
            p.seam_step_d = seam_step_d;
            p.surface = pdaf::FocalSurface::Planar;
        });
        assert_eq!(out.captures, 4);
        metrics::rmse(&out.depth_d, &truth)
    };
    let (with, without) = (run(PdafParams::default().seam_step_d), run(0.0));
    assert!(
        with < 0.6 * without,
        "with seams {with} D, without {without} D"
    );
}

#[test]
fn the_fill_guard_keeps_a_near_half_from_being_filled_across_the_depth_edge() {
    // The 0.8 | 3.1 D step edge from 2 D. On the first capture, under one focus, near-half
    // regions 1.1 D out of focus read +1.0 to +1.2 D without confidence, while their
    // confident far neighbours move by -1.1 to -1.3 D. Filled from those, they went to the far
    // depth and came back slowly (measured 0.468 D after 4 captures); keeping their own step
    // gives 0.143 D. From 4 D both sides move the same way but by sizes at least 1 D apart
    // (0.792 against 0.453 D). Only the first step, the one under a uniform focus, may flag it.
    let truth = scenes::step_edge(256, 192, 0.8, 3.1, 5).depth_d;
    let run = |start_d: f64, guard_d: f64| {
        let out = run_step_edge(start_d, |p| p.edge_fill_guard_d = guard_d);
        assert_eq!(out.captures, 4);
        let first = out.history[0].flag_fraction(flags::OWN_STEP);
        let later = out.history[1..]
            .iter()
            .map(|s| s.flag_fraction(flags::OWN_STEP))
            .fold(0.0, f64::max);
        (metrics::rmse(&out.depth_d, &truth), first, later)
    };
    let guard = PdafParams::default().edge_fill_guard_d;
    for (start_d, ratio) in [(2.0, 0.5), (4.0, 0.75)] {
        let (with, flagged, later) = run(start_d, guard);
        let (without, unflagged, _) = run(start_d, 0.0);
        assert!(
            flagged > 0.0 && unflagged == 0.0,
            "from {start_d} D: flagged {flagged}"
        );
        assert_eq!(later, 0.0, "from {start_d} D: flagged under a focus map");
        assert!(
            with < ratio * without,
            "from {start_d} D: with the guard {with} D, without {without} D"
        );
    }
}

#[test]
fn the_fill_guard_leaves_a_plane_alone() {
    // A plane at 3.2 D from 2 D: unconfident regions read the plane's direction, as their
    // confident neighbours do, so the fill stands (letting such a region keep its own, noisier
    // step when the signs agree was measured at 0.035 against 0.005 D). Guard on and off give
    // the same focus map.
    let run = |guard_d: f64| {
        let mut cam = dual_camera(scenes::tilted_plane(192, 128, 3.2, 3.2, 6), true);
        let p = PdafParams {
            start_focus_d: Some(2.0),
            tolerance_d: 0.0,
            edge_fill_guard_d: guard_d,
            regions: RegionParams {
                n_segments: 48,
                ..Default::default()
            },
            ..Default::default()
        };
        pdaf::run(&mut cam, gain(), &p, None).unwrap()
    };
    let (with, without) = (run(1.0), run(0.0));
    assert!(with.history[0].flag_fraction(flags::LOW_TEXTURE) > 0.0);
    assert_eq!(with.history[0].flag_fraction(flags::OWN_STEP), 0.0);
    assert_eq!(with.depth_d.data, without.depth_d.data);
}

#[test]
fn the_edge_probe_moves_regions_stuck_at_the_wrong_side_of_a_depth_edge() {
    // A 0.8 | 3.1 D step edge from 4 D: after 3 updates, regions of the far half next to the
    // edge sit near the near half's focus and read a disparity near 0 (the blurred near side
    // lets the far texture through). Probing them at their far neighbours' focus on the 4th
    // capture and keeping the sharper focus lowers the error (measured 0.473 against
    // 0.792 D; from 2 D the probe costs more than it gains since the focus seams, 0.373
    // against 0.283 D); the probe step says it probed.
    let truth = scenes::step_edge(256, 192, 0.8, 3.1, 5).depth_d;
    let run = |edge_probe_after: usize| {
        let out = run_step_edge(4.0, |p| p.edge_probe_after = edge_probe_after);
        assert_eq!(out.captures, 4);
        let moved = out.history[3].flag_fraction(flags::EDGE_PROBE);
        let probed = out.history[2].probed;
        (metrics::rmse(&out.depth_d, &truth), moved, probed)
    };
    let (with, moved, probed) = run(3);
    let (without, unmoved, unprobed) = run(0);
    assert!(probed && !unprobed, "the third step sets the probe");
    assert!(moved > 0.0 && unmoved == 0.0, "moved share {moved}");
    assert!(
        with < 0.9 * without,
        "with the probe {with} D, without {without} D"
    );
}

#[test]
fn the_edge_probe_waits_for_regions_that_are_kept() {
    // After the 1st update the regions are the coarse first segmentation, which the next
    // capture replaces: a probe set there could not be answered, so none is set.
    let out = run_step_edge(2.0, |p| {
        p.edge_probe_after = 1;
        p.max_captures = 2;
    });
    assert!(out.history.iter().all(|s| !s.probed));
    assert!(out
        .history
        .iter()
        .all(|s| s.flag_fraction(flags::EDGE_PROBE) == 0.0));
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

/// Per frame of `track_with_latency` over frames 1..=n of `at` after 3 captures of frame 0:
/// the focus shown and the estimate, RMSE against the frame's depth.
fn latency_errors(
    at: &dyn Fn(usize) -> Scene,
    n: usize,
    prediction: f64,
    latency: usize,
) -> (Vec<f64>, Vec<f64>) {
    let mut lp = settled_loop(at(0), prediction);
    let frames = (1..=n).map(|t| {
        let s = at(t);
        let truth = s.depth_d.clone();
        (dual_camera(s, true), Some(truth))
    });
    let rep = pdaf::track_with_latency(&mut lp, frames, latency).unwrap();
    rep.iter()
        .map(|r| (r.focus_rmse_d.unwrap(), r.estimate_rmse_d.unwrap()))
        .unzip()
}

#[test]
fn a_pipeline_latency_delays_the_focus_and_a_prediction_of_that_length_leads_it() {
    // The plane approaching at 0.2 D/frame. With the estimate of frame t shown at frame t + 2
    // the focus is two steps behind (about 0.4 D) where `track` is one (0.2 D); the estimates
    // themselves stay right (each is measured from the map the frame was shown), and a
    // prediction gain of 2 leads the focus by the delay once the change has repeated (measured
    // from frame 5 on: latency 1 0.20 D, latency 2 0.40 D, with the prediction 0.07 D, the
    // estimates' noise doubled by the gain).
    // Latency 1 is `track`, bit for bit.
    let plane = approaching_plane;
    let (one, _) = latency_errors(&plane, 6, 0.0, 1);
    assert_eq!(one, track_errors(&plane, 6, 0.0));
    let (two, est) = latency_errors(&plane, 6, 0.0, 2);
    assert!(
        two[2..].iter().all(|&e| e > 0.3),
        "latency 2: {two:?} (1: {one:?})"
    );
    assert!(
        est[2..].iter().all(|&e| e < 0.06),
        "estimates under latency 2: {est:?}"
    );
    let (led, _) = latency_errors(&plane, 6, 2.0, 2);
    assert!(
        led[4..].iter().all(|&e| e < 0.1),
        "latency 2, prediction 2: {led:?} (without {two:?})"
    );
    // No latency is refused, naming the field.
    let mut lp = settled_loop(plane(0), 0.0);
    let frames = std::iter::once((dual_camera(plane(1), true), None));
    let e = pdaf::track_with_latency(&mut lp, frames, 0).unwrap_err();
    assert!(e.to_string().contains("latency_frames"), "{e}");
}
