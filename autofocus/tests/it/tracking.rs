//! Moving scenes: tracking and its lag flag, the motion prediction, and a pipeline latency.

use crate::{dual_camera, gain};
use svaf_autofocus::pdaf::{self, PdafParams};
use svaf_autofocus::regions::RegionParams;
use svaf_autofocus::scenes;
use svaf_autofocus::simulator::Scene;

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
