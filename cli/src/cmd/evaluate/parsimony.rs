//! Section 6: model no more than the scene needs.
//!
//! # Focal surfaces
//! For each scene of section 1, the focus map is fitted to the true depth with growing freedom:
//! one plane (a uniform focus, the median depth; 1 number), a tilted plane (least squares
//! `a + b x + c y`; 3), a smooth surface (least-squares bivariate cubic; 10), per superpixel
//! (SLIC on the texture, the median depth of each superpixel; one number per superpixel), and,
//! as the reference only, per pixel. One noisy capture with each map is compared with the oracle.
//! The cheapest surface within 0.5 dB of the best of the four is reported, with the parameters
//! it saves. This isolates the representation: the depth is the truth, not an estimate.
//!
//! # PSF model level
//! A small tilted plane (1.7-2.3 D, so every blur fits the PSF crop of the relay chain) is
//! captured noiselessly with two focus settings (uniform 2.0 D: rest ramp; uniform 1.8 D: a
//! ramp of -0.017 cycles/px) through the simulator with five kernels: the autofocus crate's
//! geometric kernel and the model's levels 1, 2 and 3 ([`svaf_autofocus::model_kernel`], pupil
//! 320, crop 45, the physical focus gain), level 3 being the reference. Reported: PSNR of each
//! capture against level 3's, the difference of each capture's PSNR against the sharp texture
//! from level 3's (the 0.5 dB criterion), and the time per capture (kernels included). The
//! simulator runs without the multi-resolution shortcut so that only the kernels differ.

use super::aif::{scenes, setup};
use super::charts::{line_chart, LineChart, Series};
use super::{f, Ctx, SectionOut, Table};
use anyhow::{anyhow, Result};
use std::time::Instant;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::BlurKernel;
use svaf_autofocus::model_kernel::{Level, ModelKernel};
use svaf_autofocus::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::superpixel::Slic;
use svaf_autofocus::{metrics, scenes as synth, Camera, GreyImage};
use svaf_model::{OpticsConfig, SystemParams};

/// Least-squares fit of `depth` by the monomials `x^i y^j`, `i + j <= degree` (coordinates
/// scaled to [-1, 1]); returns the fitted surface.
pub fn poly_fit(depth: &GreyImage, degree: usize) -> GreyImage {
    let (w, h) = depth.size();
    let terms: Vec<(i32, i32)> = (0..=degree as i32)
        .flat_map(|i| (0..=degree as i32 - i).map(move |j| (i, j)))
        .collect();
    let n = terms.len();
    let sx = |x: usize| 2.0 * x as f64 / (w.max(2) - 1) as f64 - 1.0;
    let sy = |y: usize| 2.0 * y as f64 / (h.max(2) - 1) as f64 - 1.0;
    let mut a = nalgebra::DMatrix::<f64>::zeros(n, n);
    let mut b = nalgebra::DVector::<f64>::zeros(n);
    let mut row = vec![0.0; n];
    for y in 0..h {
        for x in 0..w {
            for (k, &(i, j)) in terms.iter().enumerate() {
                row[k] = sx(x).powi(i) * sy(y).powi(j);
            }
            let d = depth.get(x, y) as f64;
            for p in 0..n {
                b[p] += row[p] * d;
                for q in 0..n {
                    a[(p, q)] += row[p] * row[q];
                }
            }
        }
    }
    let c = a
        .lu()
        .solve(&b)
        .unwrap_or_else(|| nalgebra::DVector::zeros(n));
    GreyImage::from_fn(w, h, |x, y| {
        terms
            .iter()
            .enumerate()
            .map(|(k, &(i, j))| c[k] * sx(x).powi(i) * sy(y).powi(j))
            .sum::<f64>() as f32
    })
}

fn median_f32(mut v: Vec<f32>) -> f32 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn clamp_map(m: GreyImage, lo: f64, hi: f64) -> GreyImage {
    GreyImage {
        data: m
            .data
            .iter()
            .map(|v| v.clamp(lo as f32, hi as f32))
            .collect(),
        ..m
    }
}

fn surfaces(scene: &Scene, quick: bool) -> Vec<(&'static str, usize, GreyImage)> {
    let d = &scene.depth_d;
    let (w, h) = d.size();
    let plane = GreyImage::filled(w, h, median_f32(d.data.clone()));
    let k = ((w * h) as f64 / 256.0).round().clamp(16.0, 600.0) as usize;
    let seg = Slic {
        n_segments: k,
        max_iter: if quick { 3 } else { 5 },
        ..Slic::default()
    }
    .segment_grey(&scene.texture);
    let mut per: Vec<Vec<f32>> = vec![vec![]; seg.n_labels];
    for (i, &l) in seg.labels.iter().enumerate() {
        per[l as usize].push(d.data[i]);
    }
    let med: Vec<f32> = per
        .into_iter()
        .map(|v| if v.is_empty() { 0.0 } else { median_f32(v) })
        .collect();
    let sp = GreyImage::from_vec(w, h, seg.labels.iter().map(|&l| med[l as usize]).collect())
        .expect("size");
    vec![
        ("one plane", 1, plane),
        ("tilted plane", 3, poly_fit(d, 1)),
        ("smooth surface (cubic)", 10, poly_fit(d, 3)),
        ("per superpixel", seg.n_labels, sp),
        ("per pixel (reference)", w * h, d.clone()),
    ]
}

fn level_capture<K: BlurKernel>(
    scene: &Scene,
    kernel: K,
    calib: &svaf_calib::calibration::Calibration,
    focus_d: f64,
) -> Result<(GreyImage, f64)> {
    let cfg = SimConfig {
        noise: None,
        multires_radius_px: None,
        ..SimConfig::default()
    };
    let t = Instant::now();
    let mut cam = SimulatedCamera::new(scene.clone(), kernel, calib, cfg)?;
    let (w, h) = cam.size();
    let img = cam.capture(&GreyImage::filled(w, h, focus_d as f32))?.image;
    Ok((img, t.elapsed().as_secs_f64()))
}

/// One capture of the PSF-level study: (focus D, kernel, PSNR against the sharp texture minus
/// level 3's dB, seconds per capture, level 3's seconds per capture).
type LevelRow = (f64, String, f64, f64, f64);

pub fn run(ctx: &Ctx) -> Result<SectionOut> {
    // Focal surfaces.
    let (raw, table, surf_series, mut findings) = focal_surfaces(ctx)?;
    let chart_surf = line_chart(&LineChart {
        title: "Focal surface: parameters vs capture PSNR (truth-fitted)".into(),
        x_label: "focus-map parameters".into(),
        y_label: "PSNR vs oracle (dB)".into(),
        series: surf_series,
        log_x: true,
        ..Default::default()
    })?;
    // PSF levels.
    let (w, h) = if ctx.quick { (48, 40) } else { (96, 72) };
    let (pupil_n, crop) = (320, 45);
    let (levels, level_rows) = psf_levels(ctx, (w, h), pupil_n, crop)?;
    findings.push(level_finding(&level_rows));
    Ok(SectionOut {
        title: "Model no more than the scene needs".into(),
        intro: format!(
            "Focal surfaces fitted to the true depth of each section-1 scene, one noisy capture \
             each (seed 3) against the oracle; PSF levels on a {w}x{h} tilted plane (1.7-2.3 D), \
             noiseless, pupil {pupil_n}, crop {crop}, level 3 (relay chain) as the reference."
        ),
        charts: vec![(
            "parsimony_surfaces.png".into(),
            chart_surf,
            "focal surface parameters vs PSNR".into(),
        )],
        tables: vec![table, levels],
        raw: vec![raw],
        findings,
        seconds: 0.0,
    })
}

/// The focal-surface study on every scene of section 1: the raw table, the choice table, one
/// chart series per scene and the findings (the scene notes, then one per scene).
fn focal_surfaces(ctx: &Ctx) -> Result<(Table, Table, Vec<Series>, Vec<String>)> {
    let (sc, notes) = scenes(ctx)?;
    let mut raw = Table::new(
        "parsimony_surfaces",
        &["scene", "surface", "parameters", "psnr_db", "ssim"],
    );
    let mut table = Table::new(
        "parsimony_surface_choice",
        &[
            "scene",
            "cheapest_within_0.5dB",
            "parameters",
            "psnr_db",
            "best_surface",
            "best_psnr_db",
            "parameters_saved",
        ],
    );
    let mut findings = notes;
    let mut surf_series: Vec<Series> = vec![];
    for (k, (name, scene)) in sc.iter().enumerate() {
        ctx.progress(
            0.6 * k as f64 / sc.len() as f64,
            &format!("6: surfaces, {name}"),
        );
        let s = setup(scene.clone(), 3);
        let oracle = s.oracle()?;
        let (lo, hi) = s.config.working_range_d;
        let mut res = vec![];
        for (sname, params, map) in surfaces(scene, ctx.quick) {
            let mut cam = s.camera()?;
            let img = cam.capture(&clamp_map(map, lo, hi))?.image;
            let p = metrics::psnr(&img, &oracle, 1.0);
            let q = metrics::ssim(&img, &oracle, 1.0);
            raw.push(vec![
                name.clone(),
                sname.into(),
                params.to_string(),
                f(p, 2),
                f(q, 3),
            ]);
            res.push((sname, params, p));
        }
        surf_series.push(Series::line(
            name.clone(),
            res.iter().take(4).map(|r| (r.1 as f64, r.2)).collect(),
        ));
        let four = &res[..4];
        let best = four
            .iter()
            .max_by(|a, b| a.2.total_cmp(&b.2))
            .expect("four surfaces");
        let cheap = four
            .iter()
            .find(|r| r.2 >= best.2 - 0.5)
            .expect("the best qualifies");
        table.push(vec![
            name.clone(),
            cheap.0.into(),
            cheap.1.to_string(),
            f(cheap.2, 2),
            best.0.into(),
            f(best.2, 2),
            (four[3].1 - cheap.1).to_string(),
        ]);
        let saving = if cheap.0 == four[3].0 {
            "nothing cheaper suffices".to_string()
        } else {
            format!(
                "it needs {} numbers instead of {} per superpixel",
                cheap.1, four[3].1
            )
        };
        findings.push(format!(
            "{name}: {} ({} parameters, {} dB) is within 0.5 dB of the best of the four ({}, {} \
             dB); per pixel (the truth itself) gives {} dB; {saving}.",
            cheap.0,
            cheap.1,
            f(cheap.2, 2),
            best.0,
            f(best.2, 2),
            f(res[4].2, 2),
        ));
    }
    Ok((raw, table, surf_series, findings))
}

/// The PSF-level study on a `w`x`h` tilted plane at two foci (see the module notes): the table
/// and one row per capture.
fn psf_levels(
    ctx: &Ctx,
    (w, h): (usize, usize),
    pupil_n: usize,
    crop: usize,
) -> Result<(Table, Vec<LevelRow>)> {
    let scene = synth::tilted_plane(w, h, 1.7, 2.3, 21);
    let optics = OpticsConfig::prototype();
    let sys = SystemParams::nominal(&optics, 2.0, 0);
    let mk = |l| ModelKernel::new(l, optics, sys.clone(), pupil_n, crop);
    let l3 = mk(Level::Relay)?;
    let calib = l3.calibration();
    let sharp = scene.texture.clone();
    let mut levels = Table::new(
        "parsimony_psf_levels",
        &[
            "focus_d",
            "level",
            "psnr_vs_level3_db",
            "psnr_vs_sharp_db",
            "delta_vs_level3_db",
            "seconds_per_capture",
        ],
    );
    let focus_list = [2.0, 1.8];
    let mut level_rows: Vec<LevelRow> = vec![];
    for (fi, &focus) in focus_list.iter().enumerate() {
        ctx.progress(
            0.6 + 0.4 * fi as f64 / 2.0,
            &format!("6: PSF levels, focus {focus} D"),
        );
        let (ref_img, ref_t) = level_capture(&scene, mk(Level::Relay)?, &calib, focus)?;
        let ref_sharp = metrics::psnr(&ref_img, &sharp, 1.0);
        let mut caps: Vec<(String, GreyImage, f64)> = vec![];
        let g = GeometricKernel::new(optics);
        let (img, t) = level_capture(&scene, g, &calib, focus)?;
        caps.push(("autofocus geometric kernel".into(), img, t));
        for l in [Level::Geometric, Level::Pupil] {
            let k = mk(l)?;
            let (img, t) = level_capture(&scene, k, &calib, focus)?;
            caps.push((l.name().into(), img, t));
        }
        if let Some(e) = l3.error() {
            return Err(anyhow!("relay-chain kernel: {e}"));
        }
        for (name, img, t) in &caps {
            let ps = metrics::psnr(img, &sharp, 1.0);
            let row = vec![
                f(focus, 1),
                name.clone(),
                f(metrics::psnr(img, &ref_img, 1.0), 2),
                f(ps, 2),
                f(ps - ref_sharp, 3),
                f(*t, 3),
            ];
            level_rows.push((focus, name.clone(), ps - ref_sharp, *t, ref_t));
            levels.push(row);
        }
        levels.push(vec![
            f(focus, 1),
            Level::Relay.name().into(),
            "inf".into(),
            f(ref_sharp, 2),
            f(0.0, 3),
            f(ref_t, 3),
        ]);
    }
    Ok((levels, level_rows))
}

/// The PSF-level finding: the cheapest kernel within 0.5 dB of level 3 at every focus, ordered
/// by cost, with its time per capture.
fn level_finding(level_rows: &[LevelRow]) -> String {
    // Cheapest level within 0.5 dB at every focus, ordered by cost.
    let order = [
        "autofocus geometric kernel",
        Level::Geometric.name(),
        Level::Pupil.name(),
    ];
    let cheapest = order.iter().find(|n| {
        level_rows
            .iter()
            .filter(|r| r.1 == **n)
            .all(|r| r.2.abs() <= 0.5)
    });
    let mean_t = |n: &str| {
        let v: Vec<f64> = level_rows
            .iter()
            .filter(|r| r.1 == n)
            .map(|r| r.3)
            .collect();
        v.iter().sum::<f64>() / v.len().max(1) as f64
    };
    let ref_t = level_rows.iter().map(|r| r.4).sum::<f64>() / level_rows.len().max(1) as f64;
    match cheapest {
        Some(n) => format!(
            "PSF level: the cheapest kernel whose captures come within 0.5 dB of the relay \
             chain at both foci is the {n} ({} s per capture against {} s for level 3: {}x \
             faster); largest |delta| {} dB.",
            f(mean_t(n), 3),
            f(ref_t, 3),
            f(ref_t / mean_t(n).max(1e-9), 1),
            f(
                level_rows
                    .iter()
                    .filter(|r| r.1 == *n)
                    .map(|r| r.2.abs())
                    .fold(0.0, f64::max),
                3
            )
        ),
        None => "PSF level: no cheaper level comes within 0.5 dB of the relay chain at both foci."
            .into(),
    }
}
