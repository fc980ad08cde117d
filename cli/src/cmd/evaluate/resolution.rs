//! Section 5: modulation transfer of the all-in-focus images on a sine bar target at three
//! depths ([`svaf_autofocus::mtf`]), as in the paper's resolution figure.
//!
//! Methods: one setting of each family of [`super::methods::comparison`] (the focal stack at
//! N = 5), each at its last point, plus two references: the oracle (every pixel focused at its
//! depth, noiseless) and a plain uniform-focus capture at 2 D. Summary: the mean MTF over the
//! target's frequencies per method and depth (an MTF50 is ill-defined here: a per-pixel merge
//! gives non-monotone curves, e.g. the focal stack's 0.37 at 0.03 cycles/px but 0.88 at 0.1),
//! and the highest frequency up to which the MTF is at least 0.5 at every depth.

use super::aif::setup;
use super::charts::{line_chart, LineChart, Series};
use super::methods::comparison;
use super::{f, Ctx, SectionOut, Table};
use anyhow::Result;
use std::collections::BTreeMap;
use svaf_autofocus::mtf::{bar_target, mtf};
use svaf_autofocus::{Camera, GreyImage};

/// Highest frequency of `pts` (sorted) up to which every MTF is at least `level` (NaN if the
/// first is below).
pub fn highest_at_least(pts: &[(f64, f64)], level: f64) -> f64 {
    pts.iter()
        .take_while(|p| p.1 >= level)
        .map(|p| p.0)
        .fold(f64::NAN, f64::max)
}

pub fn run(ctx: &Ctx) -> Result<SectionOut> {
    let (freqs, strip, band, margin): (Vec<f64>, usize, usize, usize) = if ctx.quick {
        (vec![0.03, 0.1, 0.25], 48, 32, 6)
    } else {
        (
            vec![0.02, 0.04, 0.06, 0.09, 0.13, 0.18, 0.25, 0.35],
            96,
            40,
            8,
        )
    };
    let depths = [1.0, 2.0, 3.0];
    let (scene, patches) = bar_target(strip, band, &freqs, &depths, margin);
    let (w, h) = scene.texture.size();
    let s = setup(scene, 5);
    let mut results: Vec<(String, GreyImage)> = vec![("oracle".into(), s.oracle()?)];
    let mut cam = s.camera()?;
    results.push((
        "uniform focus 2 D".into(),
        cam.capture(&GreyImage::filled(w, h, 2.0))?.image,
    ));
    let methods: Vec<_> = comparison(w, h, ctx.quick)
        .into_iter()
        .filter(|m| m.family() != "focal stack" || m.label() == "focal stack N=5")
        .collect();
    let n = methods.len() as f64;
    for (k, m) in methods.iter().enumerate() {
        ctx.progress(k as f64 / n, &format!("5: {}", m.label()));
        let c = m.curve(&s)?;
        let last = c.points.last().expect("a point");
        results.push((
            format!("{} ({} photos)", m.label(), last.captures),
            last.all_in_focus.clone(),
        ));
    }
    let mut raw = Table::new("resolution_mtf", &["method", "depth_d", "freq_cpp", "mtf"]);
    let mut curves: BTreeMap<(usize, String), Vec<(f64, f64)>> = BTreeMap::new();
    for (name, img) in &results {
        for (p, m) in patches.iter().zip(mtf(img, &patches)) {
            raw.push(vec![
                name.clone(),
                f(p.depth_d, 1),
                f(p.freq_cpp, 3),
                f(m, 4),
            ]);
            let di = depths.iter().position(|d| *d == p.depth_d).expect("depth");
            curves
                .entry((di, name.clone()))
                .or_default()
                .push((p.freq_cpp, m));
        }
    }
    let mut header = vec!["method".to_string()];
    header.extend(depths.iter().map(|d| format!("mean_mtf at {d} D")));
    header.push("mean_mtf".into());
    header.push("resolved_cpp (all lower freqs mtf >= 0.5 at all depths)".into());
    let hdr: Vec<&str> = header.iter().map(|s| s.as_str()).collect();
    let mut table = Table::new("resolution_summary", &hdr);
    let mut means = vec![];
    for (name, _) in &results {
        let mut row = vec![name.clone()];
        let mut acc = 0.0;
        let mut worst: Vec<(f64, f64)> = vec![];
        for di in 0..depths.len() {
            let mut pts = curves[&(di, name.clone())].clone();
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            let v = pts.iter().map(|p| p.1).sum::<f64>() / pts.len() as f64;
            acc += v;
            row.push(f(v, 3));
            if worst.is_empty() {
                worst = pts.clone();
            } else {
                for (w, p) in worst.iter_mut().zip(&pts) {
                    w.1 = w.1.min(p.1);
                }
            }
        }
        let mean = acc / depths.len() as f64;
        row.push(f(mean, 3));
        let res = highest_at_least(&worst, 0.5);
        row.push(if res.is_finite() {
            f(res, 3)
        } else {
            "none".into()
        });
        means.push((name.clone(), mean));
        table.push(row);
    }
    let mut charts = vec![];
    for (di, d) in depths.iter().enumerate() {
        let series: Vec<Series> = results
            .iter()
            .map(|(name, _)| {
                let mut pts = curves[&(di, name.clone())].clone();
                pts.sort_by(|a, b| a.0.total_cmp(&b.0));
                Series::line(name.clone(), pts)
            })
            .collect();
        let png = line_chart(&LineChart {
            title: format!("MTF of the all-in-focus image, target at {d} D"),
            x_label: "spatial frequency (cycles/px)".into(),
            y_label: "MTF".into(),
            series,
            ..Default::default()
        })?;
        charts.push((
            format!("resolution_mtf_{}d.png", d),
            png,
            format!("MTF at {d} D"),
        ));
    }
    let mut sorted = means.clone();
    sorted.retain(|m| m.0 != "oracle");
    sorted.sort_by(|a, b| b.1.total_cmp(&a.1));
    let oracle = means[0].1;
    let mut findings = vec![format!(
        "Mean MTF over the frequencies and the three depths (oracle {}): {}.",
        f(oracle, 3),
        sorted
            .iter()
            .map(|(n, v)| format!("{n} {}", f(*v, 3)))
            .collect::<Vec<_>>()
            .join(" > ")
    )];
    let uni = &table.rows[1];
    findings.push(format!(
        "A uniform focus at 2 D keeps the 2 D strip (mean MTF {}) but loses the 1 D and 3 D \
         strips (mean MTF {} and {}): 1 D of defocus is a 32 px blur.",
        uni[2], uni[1], uni[3]
    ));
    Ok(SectionOut {
        title: "Resolution: MTF on a bar target at three depths".into(),
        intro: format!(
            "A sine bar target (modulation 0.8) of {} frequencies ({}-{} cycles/px) placed in \
             three strips at 1, 2 and 3 D ({w}x{h} px, noise seed 5). Each method's final \
             all-in-focus image; MTF = measured modulation / 0.8 per patch (least-squares \
             sinusoid fit of the row-averaged patch interior).",
            freqs.len(),
            freqs[0],
            freqs[freqs.len() - 1]
        ),
        charts,
        tables: vec![table],
        raw: vec![raw],
        findings,
        seconds: 0.0,
    })
}
