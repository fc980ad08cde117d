//! Depth edges: the coarse fallback, the focus seams, the fill guard and the edge probe on
//! the 0.8 | 3.1 D step edge.

use crate::{dual_camera, dual_camera_lit, gain};
use svaf_autofocus::pdaf::{self, flags, PdafParams};
use svaf_autofocus::regions::RegionParams;
use svaf_autofocus::{metrics, scenes};

/// The 0.8 | 3.1 D step edge (256x192, 48 superpixels, noisy) run from `start_d` with the
/// loop's defaults changed by `tweak`.
fn run_step_edge(start_d: f64, tweak: impl FnOnce(&mut PdafParams)) -> pdaf::PdafOutput {
    run_step_edge_lit(start_d, true, tweak)
}

/// [`run_step_edge`] with the simulator's throughput dimming on or off. The coarse-fallback
/// and seam tests isolate their mechanism without it: the dimming steps the brightness at
/// every focus seam, which changes which regions are confident on this scene
/// (`docs/notes/cdaf-confidence-fill.md`).
fn run_step_edge_lit(
    start_d: f64,
    apply_throughput: bool,
    tweak: impl FnOnce(&mut PdafParams),
) -> pdaf::PdafOutput {
    let mut cam = dual_camera_lit(
        scenes::step_edge(256, 192, 0.8, 3.1, 5),
        true,
        apply_throughput,
    );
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
        let out = run_step_edge_lit(4.0, false, |p| {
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
fn focus_seams_take_a_step_edge_nearer_its_depths() {
    // A 0.8 | 3.1 D step edge from 2 D, 4 captures. Without seams, far-half regions shown
    // far from their depth compare their blur with the sharp neighbour across the focus step
    // and read a confident near-zero disparity, so they stay (measured 0.561 D); with the
    // seams cutting the cost's support they keep moving. The
    // neighbours' plane as the focal surface, as when the seams were measured (with the
    // default quadrant slopes: 0.418 against 0.657 D).
    let truth = scenes::step_edge(256, 192, 0.8, 3.1, 5).depth_d;
    let run = |seam_step_d: f64| {
        let out = run_step_edge_lit(2.0, false, |p| {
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
