//! `--sections cdaf-study`: CDAF accuracy on the robot (`--robot`) and synthetic scenes, 3- and
//! 2-capture variants, against an oracle focused at every pixel's true depth; a noise sweep; a
//! grating whose contrast is not unimodal. Writes `cdaf_study_tables.md` (the "Full study
//! output" of `measurements/studies/cdaf_study.md`) and the chart `cdaf_accuracy.png` (the
//! committed copy is `autofocus/docs/cdaf_accuracy.png`).
//!
//! Settings: `--cdaf-presmooth`, `--cdaf-resegment`, `--cdaf-minority`, `--cdaf-measure`
//! ([`super::studies::StudyArgs`]); the committed tables use none.

use super::studies::{out, pick, StudyArgs};
use super::{Ctx, StudyOut};
use anyhow::{Context, Result};
use svaf_autofocus::cdaf::{self, Accuracy, CdafParams, Variant};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::{BlurKernel, PupilPart};
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::{metrics, scenes, Camera};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// Texture standard deviation (9x9 box) below which a pixel counts as textureless.
pub(super) const MIN_TEXTURE_STD: f64 = 0.005;

/// The search's defaults with the study's overrides.
pub(super) fn base_params(a: &StudyArgs) -> Result<CdafParams> {
    let mut p = CdafParams::default();
    if let Some(v) = a.cdaf_presmooth {
        p.presmooth_px_per_d = v;
    }
    if let Some(v) = a.cdaf_resegment {
        p.resegment = v;
    }
    if let Some(v) = a.cdaf_minority {
        p.keep_minority_frac = v;
    }
    if let Some(m) = &a.cdaf_measure {
        p.measure = m
            .parse()
            .map_err(|e| anyhow::anyhow!("--cdaf-measure {m}: {e}"))?;
    }
    Ok(p)
}

pub(super) fn camera(
    scene: Scene,
    noise: Option<NoiseModel>,
    seed: u64,
) -> Result<SimulatedCamera<GeometricKernel>> {
    let optics = OpticsConfig::prototype();
    Ok(SimulatedCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            noise,
            seed,
            ..SimConfig::default()
        },
    )?)
}

/// One scene and variant.
pub(super) struct Run {
    pub scene: String,
    pub variant: Variant,
    pub acc: Vec<Accuracy>,
    /// Per iteration: depth RMSE over the measurable pixels ([`cdaf::measurable_mask`]).
    rmse_measurable: Vec<f64>,
    measurable_share: f64,
    rmse_confident: f64,
    /// CDAF against the baseline by the edge-robust measures.
    quality: super::study_cdaf_quality::Quality,
}

fn variant_name(v: Variant) -> &'static str {
    if v == Variant::ThreeCapture {
        "3-capture"
    } else {
        "2-capture"
    }
}

fn study(
    a: &StudyArgs,
    name: &str,
    scene: Scene,
    segments: usize,
    variant: Variant,
) -> Result<Run> {
    let truth = scene.depth_d.clone();
    let mut cam = camera(scene, Some(NoiseModel::default()), 7)?;
    let oracle = cam.render(&truth, PupilPart::Full)?;
    let p = CdafParams {
        variant,
        n_segments: segments,
        ..base_params(a)?
    };
    let run = cdaf::run(&mut cam, &p)?;
    let acc = cdaf::accuracy(&run, &truth, &oracle);
    let quality = super::study_cdaf_quality::measure(&cam.scene, &run, &p)?;
    let mask: Vec<bool> = run.confidence.data.iter().map(|&c| c >= 0.1).collect();
    let px_per_d = cam.kernel.blur_radius_px(1.0);
    let meas = cdaf::measurable_mask(&cam.scene.texture, &truth, px_per_d, MIN_TEXTURE_STD);
    let rmse_measurable = run
        .history
        .iter()
        .map(|r| metrics::rmse_masked(&r.depth_d, &truth, Some(&meas)))
        .collect();
    Ok(Run {
        scene: name.into(),
        variant,
        acc,
        rmse_measurable,
        measurable_share: meas.iter().filter(|&&m| m).count() as f64 / meas.len() as f64,
        rmse_confident: metrics::rmse_masked(&run.depth_d, &truth, Some(&mask)),
        quality,
    })
}

/// The scenes of the accuracy table (robot, or in quick mode a small step edge only).
fn scene_list(ctx: &Ctx) -> Vec<(String, Scene, usize)> {
    let mut list: Vec<(String, Scene, usize)> = Vec::new();
    if ctx.quick {
        list.push((
            "step edge 128x96 (0.8 / 3.1 D)".into(),
            scenes::step_edge(128, 96, 0.8, 3.1, 12),
            60,
        ));
        return list;
    }
    match Scene::load(&ctx.robot) {
        Ok(s) => list.push(("robot 1024x1024".into(), s, 600)),
        Err(e) => ctx.bar.println(format!("robot scene not loaded: {e}")),
    }
    list.push((
        "tilted plane 512x384 (1-3 D)".into(),
        scenes::tilted_plane(512, 384, 1.0, 3.0, 11),
        300,
    ));
    list.push((
        "step edge 512x384 (0.8 / 3.1 D)".into(),
        scenes::step_edge(512, 384, 0.8, 3.1, 12),
        300,
    ));
    list.push((
        "textureless 384x384".into(),
        scenes::textureless(384, 384, 13).0,
        250,
    ));
    list
}

/// The accuracy tables and the oracle noise floors.
fn accuracy_tables(o: &mut String, runs: &[Run], list: &[(String, Scene, usize)]) -> Result<()> {
    out!(
        o,
        "| scene | variant | iteration | captures | depth RMSE (D) | measurable RMSE (D) | AIF PSNR (dB) | AIF SSIM |"
    );
    out!(o, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    for r in runs {
        for (i, a) in r.acc.iter().enumerate() {
            out!(
                o,
                "| {} | {} | {} | {} | {:.3} | {:.3} | {:.2} | {:.3} |",
                r.scene,
                variant_name(r.variant),
                i + 1,
                a.captures,
                a.depth_rmse_d,
                r.rmse_measurable[i],
                a.aif_psnr_db,
                a.aif_ssim
            );
        }
    }
    out!(o);
    out!(
        o,
        "| scene | variant | final depth RMSE, confident pixels (D) | measurable pixels |"
    );
    out!(o, "| --- | --- | --- | --- |");
    for r in runs {
        out!(
            o,
            "| {} | {:?} | {:.3} | {:.1} % |",
            r.scene,
            r.variant,
            r.rmse_confident,
            100.0 * r.measurable_share
        );
    }
    let rows: Vec<_> = runs
        .iter()
        .map(|r| {
            let captures = r.acc.last().map_or(0, |a| a.captures);
            (
                r.scene.clone(),
                variant_name(r.variant),
                captures,
                &r.quality,
            )
        })
        .collect();
    super::study_cdaf_quality::table(o, &rows);
    out!(o);
    // Oracle noise floor: a noisy capture at the true depth against the noiseless one.
    for (name, scene, _) in list {
        let truth = scene.depth_d.clone();
        let mut cam = camera(scene.clone(), Some(NoiseModel::default()), 99)?;
        let clean = cam.render(&truth, PupilPart::Full)?;
        let noisy = cam.capture(&truth)?.image;
        out!(
            o,
            "oracle noise floor {name}: PSNR {:.2} dB, SSIM {:.3}",
            metrics::psnr(&noisy, &clean, 1.0),
            metrics::ssim(&noisy, &clean, 1.0)
        );
    }
    Ok(())
}

/// Noise sweep: step edge and tilted plane (256x192, 100 superpixels), both variants.
fn noise_sweep(o: &mut String, a: &StudyArgs, quick: bool) -> Result<()> {
    out!(o);
    out!(o, "| scene | full well (e-) | read noise (e-) | variant | captures | final depth RMSE (D) | measurable RMSE (D) | AIF PSNR (dB) |");
    out!(o, "| --- | --- | --- | --- | --- | --- | --- | --- |");
    let makers: [(&str, fn() -> Scene); 2] = [
        ("step edge 256x192", || {
            scenes::step_edge(256, 192, 0.8, 3.1, 21)
        }),
        ("tilted plane 256x192", || {
            scenes::tilted_plane(256, 192, 1.0, 3.0, 22)
        }),
    ];
    for (sname, make) in pick(quick, &makers) {
        let wells = [100_000.0, 10_000.0, 1_000.0, 300.0, 100.0, 30.0, 10.0];
        for fw in pick(quick, &wells) {
            for variant in [Variant::ThreeCapture, Variant::TwoCapture] {
                let scene = make();
                let truth = scene.depth_d.clone();
                let noise = NoiseModel {
                    full_well_e: fw,
                    read_noise_e: 3.0,
                    bits: 10,
                };
                let mut cam = camera(scene, Some(noise), 3)?;
                let oracle = cam.render(&truth, PupilPart::Full)?;
                let p = CdafParams {
                    variant,
                    n_segments: 100,
                    ..base_params(a)?
                };
                let run = cdaf::run(&mut cam, &p)?;
                let acc = cdaf::accuracy(&run, &truth, &oracle);
                let l = acc.last().context("an iteration")?;
                let meas = cdaf::measurable_mask(
                    &cam.scene.texture,
                    &truth,
                    cam.kernel.blur_radius_px(1.0),
                    MIN_TEXTURE_STD,
                );
                out!(
                    o,
                    "| {sname} | {fw} | 3 | {} | {} | {:.3} | {:.3} | {:.2} |",
                    variant_name(variant),
                    l.captures,
                    l.depth_rmse_d,
                    metrics::rmse_masked(&run.depth_d, &truth, Some(&meas)),
                    l.aif_psnr_db
                );
            }
        }
    }
    Ok(())
}

/// Grating: contrast is not unimodal in focus.
fn grating(o: &mut String, a: &StudyArgs, quick: bool) -> Result<()> {
    out!(o);
    out!(
        o,
        "| grating period (px) | true depth (D) | estimate (D, median) | error (D) |"
    );
    out!(o, "| --- | --- | --- | --- |");
    for period in pick(quick, &[4.0f32, 8.0, 16.0]) {
        let scene = scenes::grating(256, 128, period, 1.6);
        let mut cam = camera(scene, Some(NoiseModel::default()), 5)?;
        let run = cdaf::run(
            &mut cam,
            &CdafParams {
                n_segments: 60,
                ..base_params(a)?
            },
        )?;
        let mut d = run.depth_d.data.clone();
        d.sort_by(|a, b| a.total_cmp(b));
        let med = d[d.len() / 2];
        out!(o, "| {period} | 1.6 | {med:.3} | {:+.3} |", med - 1.6);
    }
    Ok(())
}

/// Run the study (see the module notes).
pub fn run(ctx: &Ctx) -> Result<StudyOut> {
    let a = &ctx.studies;
    let list = scene_list(ctx);
    let mut runs = Vec::new();
    for (k, (name, scene, segments)) in list.iter().enumerate() {
        ctx.progress(
            0.8 * k as f64 / list.len() as f64,
            &format!("cdaf-study: {name}"),
        );
        for v in [Variant::ThreeCapture, Variant::TwoCapture] {
            runs.push(study(a, name, scene.clone(), *segments, v)?);
        }
    }
    let mut o = String::new();
    accuracy_tables(&mut o, &runs, &list)?;
    ctx.progress(0.8, "cdaf-study: noise sweep");
    noise_sweep(&mut o, a, ctx.quick)?;
    ctx.progress(0.95, "cdaf-study: grating");
    grating(&mut o, a, ctx.quick)?;
    let chart = super::study_cdaf_chart::draw(&runs)?;
    Ok(StudyOut {
        title: "CDAF study".into(),
        intro: "CDAF accuracy per scene, variant and iteration against the oracle, the noise \
                sweep and the grating (the \"Full study output\" of \
                `measurements/studies/cdaf_study.md`), and the chart of \
                `autofocus/docs/cdaf_accuracy.png`."
            .into(),
        files: vec![
            ("cdaf_study_tables.md".into(), o.into_bytes()),
            ("cdaf_accuracy.png".into(), chart),
        ],
        seconds: 0.0,
    })
}
