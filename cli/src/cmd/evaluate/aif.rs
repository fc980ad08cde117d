//! Section 1: all-in-focus quality against the number of photos.
//!
//! Scenes: the robot (centre crop of the shared scene, 2x box-downsampled), a tilted plane
//! (1-3 D), a step edge (0.8 | 3.1 D) and the textureless scene; each method of
//! [`super::methods::comparison`] on each scene and noise seed; PSNR and SSIM against the oracle.

use super::charts::{line_chart, LineChart, Series};
use super::methods::comparison;
use super::{f, Ctx, SectionOut, Table};
use anyhow::Result;
use std::collections::BTreeMap;
use svaf_autofocus::baselines::Setup;
use svaf_autofocus::simulator::{Scene, SimConfig};
use svaf_autofocus::{metrics, scenes, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// Box-downsample by an integer factor.
pub fn downsample(img: &GreyImage, k: usize) -> GreyImage {
    let (w, h) = (img.width / k, img.height / k);
    GreyImage::from_fn(w, h, |x, y| {
        let mut s = 0.0;
        for j in 0..k {
            for i in 0..k {
                s += img.get(x * k + i, y * k + j);
            }
        }
        s / (k * k) as f32
    })
}

/// The evaluation scenes (name, scene). The robot is skipped (and said so) if its folder is
/// missing.
pub fn scenes(ctx: &Ctx) -> Result<(Vec<(String, Scene)>, Vec<String>)> {
    let q = ctx.quick;
    let mut notes = vec![];
    let mut v = vec![];
    let crop = if q { 192 } else { 512 };
    match Scene::load(&ctx.robot) {
        Ok(s) => {
            let (w, h) = s.texture.size();
            let c = crop.min(w).min(h);
            let (x0, y0) = ((w - c) / 2, (h - c) / 2);
            v.push((
                format!("robot {}px", c / 2),
                Scene {
                    texture: downsample(&s.texture.crop(x0, y0, c, c), 2),
                    depth_d: downsample(&s.depth_d.crop(x0, y0, c, c), 2),
                },
            ));
        }
        Err(e) => notes.push(format!(
            "The robot scene was not found ({}: {e}); synthetic scenes only.",
            ctx.robot.display()
        )),
    }
    let (w, h) = if q { (96, 72) } else { (256, 192) };
    v.push((
        "tilted plane".into(),
        scenes::tilted_plane(w, h, 1.0, 3.0, 11),
    ));
    v.push(("step edge".into(), scenes::step_edge(w, h, 0.8, 3.1, 12)));
    let t = if q { 96 } else { 224 };
    v.push(("textureless".into(), scenes::textureless(t, t, 13).0));
    Ok((v, notes))
}

/// The simulated setup of a scene (nominal calibration, offset 2 D, default noise).
pub fn setup(scene: Scene, seed: u64) -> Setup {
    Setup {
        scene,
        optics: OpticsConfig::prototype(),
        calib: Calibration::nominal(OpticsConfig::prototype(), 2.0),
        config: SimConfig {
            seed,
            ..SimConfig::default()
        },
    }
}

struct Row {
    scene: String,
    method: String,
    family: String,
    captures: usize,
    psnr: f64,
    ssim: f64,
}

/// Mean (captures, PSNR dB, SSIM) per family over scenes and seeds, per capture count.
type FamilyPoints = BTreeMap<String, Vec<(usize, f64, f64)>>;

pub fn run(ctx: &Ctx) -> Result<SectionOut> {
    let (sc, notes) = scenes(ctx)?;
    let seeds: Vec<u64> = vec![1];
    let rows = measure(ctx, &sc, &seeds)?;
    let raw = raw_table(&rows);
    // Summary: mean over scenes and seeds per (family, captures).
    let scene_names: Vec<String> = sc.iter().map(|(n, _)| n.clone()).collect();
    let (summary, fam_points) = summary_table(&rows, &scene_names);
    let mut psnr_series = vec![];
    let mut ssim_series = vec![];
    for (fam, pts) in &fam_points {
        let mut pts = pts.clone();
        pts.sort_by_key(|p| p.0);
        let mk = |sel: fn(&(usize, f64, f64)) -> f64| {
            pts.iter().map(|p| (p.0 as f64, sel(p))).collect::<Vec<_>>()
        };
        if pts.len() > 1 {
            psnr_series.push(Series::line(fam, mk(|p| p.1)));
            ssim_series.push(Series::line(fam, mk(|p| p.2)));
        } else {
            psnr_series.push(Series::points(fam, mk(|p| p.1)));
            ssim_series.push(Series::points(fam, mk(|p| p.2)));
        }
    }
    let chart_psnr = line_chart(&LineChart {
        title: format!("All-in-focus PSNR vs photos (mean of {} scenes)", sc.len()),
        x_label: "photos (captures)".into(),
        y_label: "PSNR vs oracle (dB)".into(),
        series: psnr_series,
        ..Default::default()
    })?;
    let chart_ssim = line_chart(&LineChart {
        title: format!("All-in-focus SSIM vs photos (mean of {} scenes)", sc.len()),
        x_label: "photos (captures)".into(),
        y_label: "SSIM vs oracle".into(),
        series: ssim_series,
        ..Default::default()
    })?;
    let findings = aif_findings(notes, &fam_points);
    Ok(SectionOut {
        title: "All-in-focus quality against the number of photos".into(),
        intro: format!(
            "Scenes: {}; noise seeds {:?}. Methods: CDAF (the paper's 3-capture search and the \
             2-capture variant; every iteration is a point), focal stack (N uniform captures at \
             bin centres of the 0-4 D range, merged per pixel by the box-averaged squared \
             Laplacian), focal sweep (one exposure over the range, Wiener deconvolution with the \
             sweep kernel of 2 D), small aperture (f/22, diffraction core, 1/10.5 of the \
             photons), and PDAF when present. Values are means over scenes and seeds.",
            scene_names.join(", "),
            seeds
        ),
        charts: vec![
            (
                "aif_psnr.png".into(),
                chart_psnr,
                "AIF PSNR vs photos".into(),
            ),
            (
                "aif_ssim.png".into(),
                chart_ssim,
                "AIF SSIM vs photos".into(),
            ),
        ],
        tables: vec![summary],
        raw: vec![raw],
        findings,
        seconds: 0.0,
    })
}

/// Every method of the comparison on every scene and seed: one row per point of its curve.
fn measure(ctx: &Ctx, sc: &[(String, Scene)], seeds: &[u64]) -> Result<Vec<Row>> {
    let mut rows: Vec<Row> = vec![];
    let total = (sc.len() * seeds.len()) as f64;
    let mut done = 0.0;
    for (name, scene) in sc {
        for &seed in seeds {
            let s = setup(scene.clone(), seed);
            let oracle = s.oracle()?;
            let (w, h) = scene.texture.size();
            for m in comparison(w, h, ctx.quick) {
                ctx.progress(done / total, &format!("1: {name}, {}", m.label()));
                let c = m.curve(&s)?;
                for p in &c.points {
                    rows.push(Row {
                        scene: name.clone(),
                        method: m.label(),
                        family: m.family(),
                        captures: p.captures,
                        psnr: metrics::psnr(&p.all_in_focus, &oracle, 1.0),
                        ssim: metrics::ssim(&p.all_in_focus, &oracle, 1.0),
                    });
                }
            }
            done += 1.0;
        }
    }
    Ok(rows)
}

/// Raw: every row, averaged over seeds.
fn raw_table(rows: &[Row]) -> Table {
    let mut raw = Table::new(
        "aif_by_scene",
        &["scene", "method", "family", "captures", "psnr_db", "ssim"],
    );
    let mut by_key: BTreeMap<(String, String, String, usize), Vec<(f64, f64)>> = BTreeMap::new();
    for r in rows {
        by_key
            .entry((
                r.family.clone(),
                r.method.clone(),
                r.scene.clone(),
                r.captures,
            ))
            .or_default()
            .push((r.psnr, r.ssim));
    }
    for ((fam, meth, scene, cap), v) in &by_key {
        let n = v.len() as f64;
        raw.push(vec![
            scene.clone(),
            meth.clone(),
            fam.clone(),
            cap.to_string(),
            f(v.iter().map(|x| x.0).sum::<f64>() / n, 3),
            f(v.iter().map(|x| x.1).sum::<f64>() / n, 4),
        ]);
    }
    raw
}

/// The summary table (mean PSNR and SSIM per family and capture count, and the PSNR per scene)
/// and the same means as points per family.
fn summary_table(rows: &[Row], scene_names: &[String]) -> (Table, FamilyPoints) {
    let mut header = vec!["family", "captures", "mean_psnr_db", "mean_ssim"];
    let cols: Vec<String> = scene_names.iter().map(|n| format!("psnr_db {n}")).collect();
    header.extend(cols.iter().map(|s| s.as_str()));
    let mut summary = Table::new("aif_summary", &header);
    let mut fam_points: FamilyPoints = BTreeMap::new();
    let mut groups: BTreeMap<(String, usize), Vec<&Row>> = BTreeMap::new();
    for r in rows {
        groups
            .entry((r.family.clone(), r.captures))
            .or_default()
            .push(r);
    }
    for ((fam, cap), g) in &groups {
        let n = g.len() as f64;
        let mp = g.iter().map(|r| r.psnr).sum::<f64>() / n;
        let ms = g.iter().map(|r| r.ssim).sum::<f64>() / n;
        let mut row = vec![fam.clone(), cap.to_string(), f(mp, 2), f(ms, 3)];
        for sn in scene_names {
            let v: Vec<f64> = g
                .iter()
                .filter(|r| &r.scene == sn)
                .map(|r| r.psnr)
                .collect();
            row.push(f(v.iter().sum::<f64>() / v.len().max(1) as f64, 2));
        }
        summary.push(row);
        fam_points
            .entry(fam.clone())
            .or_default()
            .push((*cap, mp, ms));
    }
    (summary, fam_points)
}

/// The findings after `notes`: each family at its best mean PSNR, the paper's ordering checked
/// pair by pair, the mechanisms, CDAF against the focal stack at equal photos and the small
/// aperture.
fn aif_findings(notes: Vec<String>, fam_points: &FamilyPoints) -> Vec<String> {
    // Findings: each family at its best mean PSNR.
    let mut best: Vec<(String, usize, f64, f64)> = fam_points
        .iter()
        .map(|(fam, pts)| {
            let b = pts
                .iter()
                .max_by(|a, b| a.1.total_cmp(&b.1))
                .expect("points");
            (fam.clone(), b.0, b.1, b.2)
        })
        .collect();
    best.sort_by(|a, b| b.2.total_cmp(&a.2));
    let mut findings = notes;
    findings.push(format!(
        "Ordering by the best mean PSNR each method reaches: {}.",
        best.iter()
            .map(|(fam, cap, p, s)| format!(
                "{fam} {} dB / SSIM {} ({cap} photos)",
                f(*p, 2),
                f(*s, 3)
            ))
            .collect::<Vec<_>>()
            .join(" > ")
    ));
    let get = |fam: &str| best.iter().find(|b| b.0 == fam).cloned();
    let cmp = |a: &str, b: &str| -> Option<(f64, String)> {
        let (x, y) = (get(a)?, get(b)?);
        Some((
            x.2 - y.2,
            format!("{a} {} dB vs {b} {} dB", f(x.2, 2), f(y.2, 2)),
        ))
    };
    let mut agree = vec![];
    let mut disagree = vec![];
    for (hi, lo) in [
        ("PDAF", "CDAF 3-capture"),
        ("PDAF", "focal stack"),
        ("CDAF 3-capture", "focal sweep"),
        ("focal stack", "focal sweep"),
    ] {
        if let Some((d, text)) = cmp(hi, lo) {
            if d > 0.0 {
                agree.push(text);
            } else {
                disagree.push(text);
            }
        }
    }
    if let Some((d, text)) = cmp("CDAF 3-capture", "focal stack") {
        let t = format!("{text} ({} dB apart)", f(d.abs(), 2));
        if d.abs() <= 1.0 {
            agree.push(t);
        } else {
            disagree.push(format!("{t}; the paper has them close"));
        }
    }
    findings.push(format!(
        "The paper found phase-based best, then contrast-based and the focal stack, focal sweep \
         worst. Agreeing pairs (best points): {}. Disagreeing: {}.",
        if agree.is_empty() {
            "none".to_string()
        } else {
            agree.join("; ")
        },
        if disagree.is_empty() {
            "none".to_string()
        } else {
            disagree.join("; ")
        },
    ));
    findings.push(
        "Why, from the mechanisms simulated here: PDAF measures defocus directly from one \
         dual-pixel photo per step and then photographs each region at its estimated depth, so \
         its composite is a real capture (no seams); CDAF pays captures for a bracketing search \
         and its composite mixes captures whose neighbours were defocused differently; the \
         focal stack is limited by the spacing of its foci; the sweep's single deconvolution \
         with one depth-independent kernel cannot restore the frequencies the sweep averages \
         away without amplifying noise."
            .to_string(),
    );
    let same_budget: Vec<String> = [3usize, 5, 9, 15]
        .iter()
        .filter_map(|&n| {
            let c = fam_points
                .get("CDAF 3-capture")?
                .iter()
                .find(|p| p.0 == n)?;
            let s = fam_points.get("focal stack")?.iter().find(|p| p.0 == n)?;
            Some(format!(
                "{n} photos: CDAF {} dB vs stack {} dB",
                f(c.1, 2),
                f(s.1, 2)
            ))
        })
        .collect();
    if !same_budget.is_empty() {
        findings.push(format!(
            "At the same number of photos: {}.",
            same_budget.join("; ")
        ));
    }
    if let Some(sa) = get("small aperture") {
        findings.push(format!(
            "The small aperture (f/22, 1/10.5 of the light) reaches {} dB: its blur is 9.8 px/D \
             instead of 31.6 px/D, but noise and a 1.3 px diffraction core remain.",
            f(sa.2, 2)
        ));
    }
    findings
}
