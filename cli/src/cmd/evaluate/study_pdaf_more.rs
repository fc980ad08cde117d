//! Parts 2-4 of `--sections pdaf-study` (`study_pdaf.rs`): the step edge against the
//! superpixel count, dynamic scenes and failure modes.

use super::studies::{out, pick};
use super::study_pdaf::{errors, gain, Study};
use anyhow::{Context, Result};
use svaf_autofocus::pdaf::{self, flags, MisregisteredCamera, PdafLoop, PdafParams};
use svaf_autofocus::simulator::{NoiseModel, Scene};
use svaf_autofocus::{metrics, scenes, Camera, GreyImage};

/// The step edge against the superpixel count: after 4 captures, the depth RMSE, the floor of
/// the loop's final regions (each at its own true surface, [`metrics::region_oracle_sq`]) and
/// the share of pixels in regions that straddle the edge. The two halves have different
/// textures of the same statistics, so SLIC finds no colour edge there: its regions meet the
/// depth edge only where its grid puts a boundary (48 superpixels on 256x192: a 32-px grid,
/// one boundary at x = 128, the edge). First, what an edge misplaced by a few pixels costs
/// over all pixels even with both sides exact.
pub(super) fn segments_sweep(o: &mut String, st: &Study) -> Result<()> {
    out!(
        o,
        "\n## Step edge 256x192 (0.8 / 3.1 D) against the superpixel count (4 captures)\n"
    );
    let scene = scenes::step_edge(256, 192, 0.8, 3.1, 5);
    let truth = scene.depth_d.clone();
    let (w, h) = truth.size();
    // What a misplaced edge costs on its own: the truth with its edge moved right by `b` px.
    let moved: Vec<String> = [1usize, 2, 4, 8, 16]
        .iter()
        .map(|&b| {
            let m = GreyImage::from_fn(w, h, |x, y| truth.get(x.saturating_sub(b), y));
            format!("{b} px {:.3} D", metrics::rmse(&m, &truth))
        })
        .collect();
    out!(
        o,
        "The true depth with its edge moved sideways, against itself: {}.\n",
        moved.join(", ")
    );
    out!(o, "| superpixels | grid (px) | start (D) | depth RMSE (D) | away from edges | floor of its regions: constant / plane (D) | pixels in straddling regions | status |");
    out!(o, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for n in pick(st.quick, &[24usize, 32, 48, 64, 96, 192]) {
        for start in pick(st.quick, &[2.0, 0.0, 4.0]) {
            sweep_row(o, st, &scene, n, start)?;
        }
    }
    Ok(())
}

/// One row of [`segments_sweep`] (`n` superpixels, from `start`).
fn sweep_row(o: &mut String, st: &Study, scene: &Scene, n: usize, start: f64) -> Result<()> {
    let truth = &scene.depth_d;
    let (w, h) = truth.size();
    let mut cam = st.camera(scene.clone(), Some(NoiseModel::default()), 1)?;
    let p = PdafParams {
        start_focus_d: Some(start),
        ..st.params(n)
    };
    let mut lp = PdafLoop::new(cam.size(), cam.working_range_d(), gain()?, p.clone())?;
    let mut last = None;
    for _ in 0..p.max_captures {
        last = Some(lp.step(&mut cam)?);
    }
    let s = last.context("a capture")?;
    let (all, away, _) = errors(&s.depth_d, truth);
    let seg = lp.last_regions().context("regions")?;
    let (c, pl) = metrics::region_oracle_sq(seg, truth);
    // A region straddles the edge when it holds pixels on both of its sides.
    let mut sides = vec![[0usize; 2]; seg.n_labels];
    for (i, &l) in seg.labels.iter().enumerate() {
        sides[l as usize][(i % w >= w / 2) as usize] += 1;
    }
    let straddling: usize = seg
        .labels
        .iter()
        .filter(|&&l| sides[l as usize].iter().all(|&k| k > 0))
        .count();
    out!(
        o,
        "| {n} | {:.0} | {start:.1} | {all:.3} | {away:.3} | {:.3} / {:.3} | {:.1} % | {} regions, {:.0} % confident |",
        ((w * h) as f64 / n as f64).sqrt(),
        metrics::rms_of_sq(&c, None),
        metrics::rms_of_sq(&pl, None),
        100.0 * straddling as f64 / (w * h) as f64,
        seg.n_labels,
        100.0 * s.confident_fraction,
    );
    Ok(())
}

/// Dynamic scenes, one capture per frame after 3 on frame 0, with `motion_prediction_gain`
/// `prediction`.
pub(super) fn dynamic(o: &mut String, st: &Study, prediction: f64) -> Result<()> {
    if prediction == 0.0 {
        out!(
            o,
            "\n## Dynamic scenes (one capture per frame; 3 captures on frame 0 first)\n"
        );
    } else {
        out!(
            o,
            "\n## Dynamic scenes with motion prediction (`motion_prediction_gain` {prediction}; \
             otherwise as above)\n"
        );
    }
    out!(
        o,
        "| scene | speed | frames | focus RMSE per frame (D) | mean | mean away from edges | lagging frames |"
    );
    out!(o, "| --- | --- | --- | --- | --- | --- | --- |");
    let (w, h) = (256usize, 192usize);
    for rate in pick(st.quick, &[0.05f32, 0.2, 0.5]) {
        track_row(
            o,
            st,
            prediction,
            "approaching plane from 1.2 D",
            &format!("{rate} D/frame"),
            &|t| {
                let d = 1.2 + rate * t as f32;
                scenes::tilted_plane(w, h, d.min(3.9), d.min(3.9), 6)
            },
        )?;
    }
    for speed in pick(st.quick, &[2.0, 8.0, 32.0]) {
        track_row(
            o,
            st,
            prediction,
            "square 64 px at 3 D over 1 D",
            &format!("{speed} px/frame"),
            &|t| pdaf::moving_square(w, h, t, 64, 40.0, speed, 1.0, 3.0, 7),
        )?;
    }
    Ok(())
}

/// One row of [`dynamic`]: converge on frame 0, then track 10 frames (2 in quick mode).
fn track_row(
    o: &mut String,
    st: &Study,
    prediction: f64,
    name: &str,
    speed: &str,
    scene_at: &dyn Fn(usize) -> Scene,
) -> Result<()> {
    let frames = if st.quick { 2usize } else { 10 };
    let s0 = scene_at(0);
    let (w, h) = s0.texture.size();
    let mut lp = PdafLoop::new(
        (w, h),
        (0.0, 4.0),
        gain()?,
        PdafParams {
            start_focus_d: Some(2.0),
            motion_prediction_gain: prediction,
            ..st.params(st.a.pdaf_segments)
        },
    )?;
    let mut cam = st.camera(s0, Some(NoiseModel::default()), 1)?;
    for _ in 0..3 {
        lp.step(&mut cam)?;
    }
    let mut cams = Vec::new();
    for t in 1..=frames {
        let s = scene_at(t);
        let truth = s.depth_d.clone();
        cams.push((
            st.camera(s, Some(NoiseModel::default()), 10 + t as u64)?,
            Some(truth),
        ));
    }
    let rep = pdaf::track(&mut lp, cams)?;
    let errs: Vec<f64> = rep
        .iter()
        .map(|r| r.focus_rmse_d.unwrap_or(f64::NAN))
        .collect();
    let mean = errs.iter().sum::<f64>() / errs.len() as f64;
    let away = rep
        .iter()
        .map(|r| r.focus_rmse_away_d.unwrap_or(f64::NAN))
        .sum::<f64>()
        / rep.len() as f64;
    let lag = rep.iter().filter(|r| r.lagging).count();
    out!(
        o,
        "| {name} | {speed} | {frames} | {} | {mean:.3} | {away:.3} | {lag} |",
        errs.iter()
            .map(|e| format!("{e:.2}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    Ok(())
}

/// One row of [`failure`].
fn failure_row(o: &mut String, name: &str, run: &pdaf::PdafOutput, truth: &GreyImage) {
    let (all, away, _) = errors(&run.depth_d, truth);
    let Some(last) = run.history.last() else {
        return;
    };
    out!(
        o,
        "| {name} | {all:.3} | {away:.3} | {:?} | {:.0} % | {:.0} % | {:.0} % | {:.0} % |",
        run.status,
        100.0 * last.flag_fraction(flags::LOW_TEXTURE),
        100.0 * last.flag_fraction(flags::SATURATED),
        100.0 * last.flag_fraction(flags::BEYOND_LINEAR),
        100.0 * last.flag_fraction(flags::OSCILLATING),
    );
}

/// Failure modes on the tilted plane: detector noise, no texture, saturation, a
/// mis-registered SLM.
pub(super) fn failure(o: &mut String, st: &Study) -> Result<()> {
    out!(
        o,
        "\n## Failure modes (tilted plane 256x192, 1-3 D, start 2 D, 4 captures)\n"
    );
    out!(o, "| case | depth RMSE (D) | away from edges | status | low texture | saturated | beyond linear | oscillating |");
    out!(o, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    let p = PdafParams {
        start_focus_d: Some(2.0),
        ..st.params(st.a.pdaf_segments)
    };
    let base = scenes::tilted_plane(256, 192, 1.0, 3.0, 4);
    let noise = NoiseModel::default();
    for full_well in pick(st.quick, &[10_000.0, 2_000.0, 500.0, 100.0]) {
        let nm = NoiseModel {
            full_well_e: full_well,
            ..noise
        };
        let mut cam = st.camera(base.clone(), Some(nm), 1)?;
        let run = pdaf::run(&mut cam, gain()?, &p, None)?;
        failure_row(
            o,
            &format!("noise: full well {full_well} e-"),
            &run,
            &base.depth_d,
        );
    }
    if st.quick {
        return Ok(());
    }
    let (tl, _) = scenes::textureless(256, 192, 4);
    let mut cam = st.camera(tl.clone(), Some(noise), 1)?;
    let run = pdaf::run(&mut cam, gain()?, &p, None)?;
    failure_row(o, "textureless disk and band", &run, &tl.depth_d);
    let flat = Scene::new(GreyImage::filled(256, 192, 0.4), base.depth_d.clone())?;
    let mut cam = st.camera(flat, Some(noise), 1)?;
    let run = pdaf::run(&mut cam, gain()?, &p, None)?;
    failure_row(o, "no texture at all", &run, &base.depth_d);
    let bright = Scene::new(
        GreyImage::from_fn(256, 192, |x, y| (base.texture.get(x, y) * 2.5).min(1.0)),
        base.depth_d.clone(),
    )?;
    let mut cam = st.camera(bright, Some(noise), 1)?;
    let run = pdaf::run(&mut cam, gain()?, &p, None)?;
    failure_row(o, "overexposed x2.5 (clipped)", &run, &base.depth_d);
    for off in [2i64, 4, 8] {
        let mut cam = MisregisteredCamera {
            inner: st.camera(base.clone(), Some(noise), 1)?,
            offset_px: (off, off),
        };
        let run = pdaf::run(&mut cam, gain()?, &p, None)?;
        failure_row(
            o,
            &format!("SLM mis-registered by ({off}, {off}) px"),
            &run,
            &base.depth_d,
        );
    }
    let step = scenes::step_edge(256, 192, 0.8, 3.1, 5);
    for off in [0i64, 4] {
        let mut cam = MisregisteredCamera {
            inner: st.camera(step.clone(), Some(noise), 1)?,
            offset_px: (off, 0),
        };
        let run = pdaf::run(&mut cam, gain()?, &p, None)?;
        failure_row(
            o,
            &format!("step edge, SLM off by ({off}, 0) px"),
            &run,
            &step.depth_d,
        );
    }
    Ok(())
}
