//! The focal-stack ceiling of `--sections cdaf-robot` (`study_cdaf_robot.rs`): 81 uniform
//! captures every 0.05 D; per final superpixel the argmax of the focus measure, per pixel the
//! argmax of the Laplacian energy over 15x15; the first step's choice among 1, 2 and 3 D; and
//! the score curves of a few near superpixels.

use super::studies::out;
use super::study_cdaf_robot::{row, Masks};
use anyhow::{anyhow, Result};
use svaf_autofocus::cdaf::{self, CdafOutput};
use svaf_autofocus::focus::by_name;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::simulator::SimulatedCamera;
use svaf_autofocus::{Camera, GreyImage};

/// Score curves of every final superpixel over the stack, plain and after a 7x7 box.
struct Curves {
    foci: Vec<f64>,
    plain: Vec<Vec<f64>>,
    smoothed: Vec<Vec<f64>>,
}

/// The stack's depth maps (per superpixel, per pixel) and its score curves.
fn stack(
    cam: &mut SimulatedCamera<GeometricKernel>,
    run: &CdafOutput,
    measure: &str,
) -> Result<(GreyImage, GreyImage, Curves)> {
    let seg = &run.segmentation;
    let (w, h) = cam.size();
    let n = w * h;
    let m = by_name(measure).map_err(|e| anyhow!("focus measure {measure}: {e}"))?;
    let foci: Vec<f64> = (0..=80).map(|k| k as f64 * 0.05).collect();
    let mut best = vec![(f64::MIN, 0.0f64); seg.n_labels];
    let mut best_px = vec![(f32::MIN, 0.0f32); n];
    let (mut plain, mut smoothed) = (Vec::new(), Vec::new());
    for &f in &foci {
        let img = cam.capture(&GreyImage::filled(w, h, f as f32))?.image;
        let s = m.region_scores(&img, seg);
        smoothed.push(m.region_scores(&cdaf::box_blur(&img, 3), seg));
        for l in 0..seg.n_labels {
            if s[l] > best[l].0 {
                best[l] = (s[l], f);
            }
        }
        plain.push(s);
        // Per pixel: the Laplacian energy in a 15x15 window.
        let e = svaf_autofocus::baselines::focal_stack::laplacian_energy(&img);
        let e = cdaf::box_blur(&e, 7);
        for i in 0..n {
            if e.data[i] > best_px[i].0 {
                best_px[i] = (e.data[i], f as f32);
            }
        }
    }
    let dff = cdaf::focus_map(seg, &best.iter().map(|b| b.1).collect::<Vec<_>>());
    let dff_px = GreyImage {
        width: w,
        height: h,
        data: best_px.iter().map(|b| b.1).collect(),
    };
    let curves = Curves {
        foci,
        plain,
        smoothed,
    };
    Ok((dff, dff_px, curves))
}

/// First-iteration choice among 1, 2, 3 D (uniform captures) per final superpixel.
fn first_step(o: &mut String, c: &Curves, med: &[f64]) {
    out!(o);
    out!(
        o,
        "first-step choice among 1/2/3 D per final superpixel (uniform captures):"
    );
    out!(o, "| superpixels (median true depth) | n | smoothing r | chose 1 | chose 2 | chose 3 | full-curve argmax RMSE (D) |");
    out!(o, "| --- | --- | --- | --- | --- | --- | --- |");
    for (lo_d, hi_d) in [(0.0, 1.5), (1.5, 2.5), (2.5, 3.0), (3.0, 4.1)] {
        let ls: Vec<usize> = (0..med.len())
            .filter(|&l| med[l] >= lo_d && med[l] < hi_d)
            .collect();
        for (r, curve) in [(0, &c.plain), (3, &c.smoothed)] {
            let mut cnt = [0usize; 3];
            let mut e2 = 0.0;
            for &l in &ls {
                let (s1, s2, s3) = (curve[20][l], curve[40][l], curve[60][l]);
                let k = if s1 > s2 && s1 >= s3 {
                    0
                } else if s3 > s2 && s3 > s1 {
                    2
                } else {
                    1
                };
                cnt[k] += 1;
                let am = (0..curve.len())
                    .max_by(|&a, &b| curve[a][l].total_cmp(&curve[b][l]))
                    .unwrap_or(0);
                e2 += (c.foci[am] - med[l]).powi(2);
            }
            out!(
                o,
                "| {lo_d}-{hi_d} D | {} | {r} | {} | {} | {} | {:.3} |",
                ls.len(),
                cnt[0],
                cnt[1],
                cnt[2],
                (e2 / ls.len().max(1) as f64).sqrt()
            );
        }
    }
}

/// The focal-stack ceiling (see the module notes), appended to `o`.
pub(super) fn ceiling(
    o: &mut String,
    cam: &mut SimulatedCamera<GeometricKernel>,
    run: &CdafOutput,
    truth: &GreyImage,
    m: &Masks,
    measure: &str,
    (per, med): (&[Vec<f32>], &[f64]),
) -> Result<()> {
    let (dff, dff_px, curves) = stack(cam, run, measure)?;
    out!(o);
    out!(o, "focal stack 81 x 0.05 D, argmax per final superpixel ({measure}) and per pixel (Laplacian energy, 15x15):");
    out!(
        o,
        "| pixels | share | RMSE (D) | bias (D) | share of squared error |"
    );
    out!(o, "| --- | --- | --- | --- | --- |");
    for (name, est) in [("stack per superpixel", &dff), ("stack per pixel", &dff_px)] {
        out!(o, "| **{name}** | | | | |");
        row(o, "all", est, truth, &m.all);
        for (nm, mm) in &m.bins {
            row(o, nm, est, truth, mm);
        }
        row(o, "within blur reach of a depth edge", est, truth, &m.reach);
        row(
            o,
            "textured (std >= 0.005) and off edges",
            est,
            truth,
            &m.good,
        );
    }
    first_step(o, &curves, med);
    // A few near superpixels' curves (every 0.25 D).
    let near: Vec<usize> = (0..med.len()).filter(|&l| med[l] >= 3.3).take(6).collect();
    for &l in &near {
        let c0: Vec<String> = (0..=16)
            .map(|k| format!("{:.2e}", curves.plain[k * 5][l]))
            .collect();
        let c3: Vec<String> = (0..=16)
            .map(|k| format!("{:.2e}", curves.smoothed[k * 5][l]))
            .collect();
        out!(
            o,
            "label {l} median {:.2} D size {}: r0 {}",
            med[l],
            per[l].len(),
            c0.join(" ")
        );
        out!(o, "    r3 {}", c3.join(" "));
    }
    Ok(())
}
