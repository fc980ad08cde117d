//! `svaf-calib autofocus`: spatially-varying autofocus on a simulated scene or replayed captures.
//!
//! `cdaf --scene DIR | --replay DIR --out DIR [--force]` runs the contrast search and writes:
//! * `depth.png`: 16-bit depth, `dioptres = offset_d + value * scale_d_per_count` (from
//!   `depth.json`, which also records the run: captures, variant, measure, accuracy when the
//!   truth is known);
//! * `depth.npy`, `confidence.npy`: `f32` arrays `[rows, cols]`, dioptres and [0, 1];
//! * `confidence.png` (8-bit), `all_in_focus.png` (8-bit sRGB), `depth_color.png` (turbo map,
//!   near = red, with a colour bar labelled in dioptres on the right; its range in
//!   `depth.json` `depth_color_png.range_d`).
//!
//! `pdaf --scene DIR | --replay DIR --out DIR` (phase detection on dual-pixel captures, see
//! `pdaf.rs`) writes the same set through [`write_outputs`], plus its per-capture table.
//!
//! Every output file is checked before the run and the set is published all or nothing
//! ([`svaf_calib::publish`]): a failed or interrupted run leaves nothing behind. An existing
//! `--out` is written into only with `--force`, which replaces only these files.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};
use svaf_autofocus::cdaf::{self, CdafParams, Variant};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::replay::ReplayCamera;
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::{metrics, Camera, GreyImage};
use svaf_calib::publish::Outputs;

/// `svaf-calib autofocus ...`
#[derive(Debug, Args)]
pub struct AutofocusArgs {
    #[command(subcommand)]
    pub command: AutofocusCommand,
}

/// Autofocus loops.
#[derive(Debug, Subcommand)]
pub enum AutofocusCommand {
    /// Contrast-detection autofocus (the paper's superpixel search).
    Cdaf(CdafArgs),
    /// Phase-detection autofocus on a simulated dual-pixel camera or replayed dual-pixel pairs.
    Pdaf(super::pdaf::PdafArgs),
    /// Time the simulator, SLIC, CDAF and a PDAF iteration (median milliseconds).
    Bench,
}

/// Arguments of `autofocus cdaf`.
#[derive(Debug, Args)]
pub struct CdafArgs {
    /// Scene folder (texture.png + diopter.png) to simulate.
    #[arg(long, conflicts_with = "replay", required_unless_present = "replay")]
    pub scene: Option<PathBuf>,
    /// Replay folder (manifest.json + captures).
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an existing output folder.
    #[arg(long)]
    pub force: bool,
    /// Focus measure: tenengrad, laplacian, normalized-variance.
    #[arg(long, default_value = "tenengrad")]
    pub measure: String,
    /// Compare captures by contrast alone: each capture scaled to a fixed mean level and each
    /// superpixel's score divided by its mean intensity to the measure's power. For captures
    /// whose brightness varies (exposure, the lens's throughput away from rest, vignetting).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub normalise_brightness: bool,
    /// Captures per iteration: 3 (the paper's) or 2 (centre capture reused).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
    pub captures_per_iteration: u8,
    /// Halving iterations.
    #[arg(long, default_value_t = 5)]
    pub iterations: usize,
    /// SLIC superpixels.
    #[arg(long, default_value_t = 400)]
    pub segments: usize,
    /// Calibration file (calib.json): the simulator's ramp-to-focus map (default: nominal); with
    /// `--replay`, each capture is corrected by its throughput at the capture's focus.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Focus offset (dioptres at zero ramp) of the nominal calibration.
    #[arg(long, default_value_t = 2.0)]
    pub focus_offset_d: f64,
    /// Use a calibration whose fit failed its quality checks (`fit.quality` not `ok`).
    #[arg(long)]
    pub accept_poor_fit: bool,
    /// Detector noise seed (simulator).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulate without detector noise.
    #[arg(long)]
    pub noiseless: bool,
}

/// Run an `autofocus` subcommand.
pub fn run(args: AutofocusArgs) -> Result<()> {
    match args.command {
        AutofocusCommand::Cdaf(a) => run_cdaf(a),
        AutofocusCommand::Pdaf(a) => super::pdaf::run(a),
        AutofocusCommand::Bench => {
            for (kernel, size, ms) in super::bench_af::bench_autofocus() {
                println!("{kernel:<28} {size:>12} {ms:>9.1} ms");
            }
            for (kernel, size, ms, _) in super::bench_pdaf::bench_pdaf(15) {
                println!("{kernel:<28} {size:>12} {ms:>9.1} ms");
            }
            Ok(())
        }
    }
}

fn run_cdaf(a: CdafArgs) -> Result<()> {
    let inputs: Vec<&Path> = [&a.scene, &a.replay, &a.calib]
        .into_iter()
        .flatten()
        .map(|p| p.as_path())
        .collect();
    super::bounds::count_in("--iterations", a.iterations, 1, 1000)?;
    super::bounds::count_in("--segments", a.segments, 1, 1_000_000)?;
    super::bounds::dioptres("--focus-offset-d", a.focus_offset_d)?;
    let staged = check_out_folder(&a.out, a.force, &inputs, &[])?;
    let params = CdafParams {
        variant: if a.captures_per_iteration == 2 {
            Variant::TwoCapture
        } else {
            Variant::ThreeCapture
        },
        iterations: a.iterations,
        n_segments: a.segments,
        // A bad measure name fails here, before any capture.
        measure: a.measure.parse()?,
        normalise_brightness: a.normalise_brightness,
        ..CdafParams::default()
    };
    let mut summary = serde_json::json!({
        "variant": format!("{:?}", params.variant),
        "measure": a.measure,
        "normalise_brightness": a.normalise_brightness,
        "iterations": a.iterations,
        "segments": a.segments,
    });
    let (out, range) = if let Some(dir) = &a.scene {
        let scene = Scene::load(dir).with_context(|| format!("loading scene {}", dir.display()))?;
        let (calib, _) = super::slm_io::load_calibration(
            a.calib.as_deref(),
            a.focus_offset_d,
            None,
            a.accept_poor_fit,
        )?;
        let config = SimConfig {
            seed: a.seed,
            noise: if a.noiseless {
                None
            } else {
                Some(NoiseModel::default())
            },
            ..SimConfig::default()
        };
        let truth = scene.depth_d.clone();
        let mut cam =
            SimulatedCamera::new(scene, GeometricKernel::new(calib.optics), &calib, config)?;
        let texture = cam.scene.texture.clone();
        let out = cdaf::run(&mut cam, &params)?;
        let oracle = cam.render(&truth, PupilPart::Full)?;
        let mut acc = metrics::AfQuality::of(&out.depth_d, &truth, &texture).to_json();
        acc["depth_rmse_d"] = metrics::rmse(&out.depth_d, &truth).into();
        acc["aif_psnr_db_vs_oracle"] = metrics::psnr(&out.all_in_focus, &oracle, 1.0).into();
        acc["aif_ssim_vs_oracle"] = metrics::ssim(&out.all_in_focus, &oracle, 1.0).into();
        summary["accuracy"] = acc;
        summary["source"] = serde_json::json!({"scene": dir});
        print_iterations(&out.history, Some((&truth, &texture)));
        (out, cam.working_range_d())
    } else {
        let dir = a.replay.as_ref().expect("clap: --scene or --replay");
        let mut cam = ReplayCamera::open(dir)
            .with_context(|| format!("opening replay folder {}", dir.display()))?;
        let mut params = params.clone();
        if a.calib.is_some() {
            // The captures are corrected by the calibration's throughput at their focus.
            let (calib, _) = super::slm_io::load_calibration(
                a.calib.as_deref(),
                a.focus_offset_d,
                None,
                a.accept_poor_fit,
            )?;
            params.throughput = Some(cdaf::ThroughputCorrection::from_calibration(
                &calib,
                cam.working_range_d(),
            )?);
            summary["throughput_corrected"] = true.into();
        }
        let out = cdaf::run(&mut cam, &params)?;
        summary["source"] = serde_json::json!({"replay": dir, "captures": cam.stack.len()});
        print_iterations(&out.history, None);
        (out, cam.working_range_d())
    };
    summary["captures"] = out.captures.into();
    let n = out.confidence.data.len().max(1) as f64;
    let confident = out
        .confidence
        .data
        .iter()
        .filter(|&&c| c as f64 >= params.confidence_threshold)
        .count() as f64
        / n;
    summary["confident_share"] = confident.into();
    // Captures without contrast anywhere (a black or uniform scene) give no focus measure: the
    // depth map would be the search's tie-breaking, not a measurement.
    let (lo, hi) = out
        .all_in_focus
        .data
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let nothing = !(hi > lo) || out.confidence.data.iter().all(|&c| !(c > 0.0));
    summary["status"] = if nothing { "no_contrast" } else { "ok" }.into();
    summary["confidence_threshold"] = params.confidence_threshold.into();
    summary["filled_share"] = out.filled_share().into();
    let maps = DepthMaps {
        depth_d: &out.depth_d,
        confidence: &out.confidence,
        all_in_focus: &out.all_in_focus,
    };
    write_outputs(staged, &a.out, &maps, range, summary.clone(), &[], &[])?;
    println!(
        "cdaf: {} captures{}, confident {:.1} % of pixels, outputs in {}",
        out.captures,
        accuracy_text(&summary["accuracy"]),
        100.0 * confident,
        a.out.display()
    );
    if nothing {
        return Err(super::MeasuredNothing(format!(
            "cdaf measured nothing: status no_contrast (the captures have no contrast, \
             values {lo}..{hi}, so no focus measure); the maps in {} are not a measurement",
            a.out.display()
        ))
        .into());
    }
    Ok(())
}

/// `", depth RMSE .. D, gross errors .. % of textured pixels"` from a summary's `accuracy`
/// object, empty without a truth.
pub(crate) fn accuracy_text(acc: &serde_json::Value) -> String {
    let mut s = String::new();
    if let Some(v) = acc["depth_rmse_d"].as_f64() {
        s += &format!(", depth RMSE {v:.3} D");
    }
    if let Some(v) = acc["rmse_away_from_edges_d"].as_f64() {
        s += &format!(" ({v:.3} D away from depth edges)");
    }
    if let Some(v) = acc["gross_error_share"].as_f64() {
        s += &format!(
            ", gross errors (> 0.25 D) {:.1} % of textured pixels",
            100.0 * v
        );
    }
    s
}

/// One line per CDAF iteration on stdout: captures so far, and with a truth (depth, texture)
/// the depth RMSE and gross-error share of that iteration's estimate.
fn print_iterations(history: &[cdaf::IterationRecord], truth: Option<(&GreyImage, &GreyImage)>) {
    for (i, r) in history.iter().enumerate() {
        let acc = truth
            .map(|(t, tex)| metrics::AfQuality::of(&r.depth_d, t, tex))
            .map(|q| {
                format!(
                    ", depth RMSE {:.3} D, gross errors {:.1} %",
                    q.rmse_d,
                    100.0 * q.gross_error_share
                )
            })
            .unwrap_or_default();
        println!("cdaf iteration {}: {} captures{acc}", i + 1, r.captures);
    }
}

/// The per-pixel results every autofocus command writes.
pub(crate) struct DepthMaps<'a> {
    /// Depth estimate, dioptres.
    pub depth_d: &'a GreyImage,
    /// Confidence in [0, 1].
    pub confidence: &'a GreyImage,
    /// All-in-focus image, linear.
    pub all_in_focus: &'a GreyImage,
}

/// The files every autofocus command writes into `--out`.
pub(crate) const MAP_FILES: [&str; 7] = [
    "depth.png",
    "depth.npy",
    "confidence.npy",
    "confidence.png",
    "all_in_focus.png",
    "depth_color.png",
    "depth.json",
];

/// Check an autofocus `--out` folder before any work: it must be new, or (with `force`) an
/// existing folder that is not, and does not contain, any of `inputs`; each file it will write
/// ([`MAP_FILES`] and `extra`) is checked and a staging folder made ([`Outputs`]). `--force`
/// replaces only those files; the folder's other contents stay.
pub(crate) fn check_out_folder(
    out: &Path,
    force: bool,
    inputs: &[&Path],
    extra: &[&str],
) -> Result<Outputs> {
    if out.exists() && out.is_dir() && !force {
        bail!(
            "output folder {} exists: expected a new path, or --force to replace the files \
             this command writes there",
            out.display()
        );
    }
    let names: Vec<&str> = MAP_FILES.iter().chain(extra).copied().collect();
    Ok(Outputs::prepare_folder(out, &names, force, inputs)?)
}

/// Encode every output (plus `extra` files: name, bytes) and publish the set into `out`
/// ([`Outputs::publish`]). `optional` names the files the command writes only in some runs
/// (the PDAF pattern): an old one this run did not write is removed with the rest, so the
/// folder never mixes two runs. Files in `out` that the command never writes are not touched.
pub(crate) fn write_outputs(
    staged: Outputs,
    out: &Path,
    res: &DepthMaps,
    range: (f64, f64),
    mut summary: serde_json::Value,
    extra: &[(String, Vec<u8>)],
    optional: &[&str],
) -> Result<()> {
    let (w, h) = res.depth_d.size();
    let (lo, hi) = range;
    let scale = (hi - lo) / 65535.0;
    let depth16 =
        image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w as u32, h as u32, |x, y| {
            let d = res.depth_d.get(x as usize, y as usize) as f64;
            image::Luma([((d - lo) / scale).round().clamp(0.0, 65535.0) as u16])
        });
    summary["depth_png"] = serde_json::json!({
        "units": "dioptres",
        "offset_d": lo,
        "scale_d_per_count": scale,
        "formula": "depth_d = offset_d + value * scale_d_per_count",
        "width": w,
        "height": h,
    });
    let aif = GreyImage {
        width: w,
        height: h,
        data: res
            .all_in_focus
            .data
            .iter()
            .map(|&v| svaf_autofocus::image::linear_to_srgb(v))
            .collect(),
    };
    let color = super::depth_color::render(res.depth_d, range, turbo);
    summary["depth_color_png"] = serde_json::json!({
        "range_d": [lo, hi],
        "colour_map": "turbo, near (range_d[1]) red, far (range_d[0]) blue",
        "colour_bar": format!(
            "the {} px at the right: the range in dioptres, near end at the top",
            super::depth_color::margin_px(h, range)
        ),
        "map_width": w,
    });
    let mut json = serde_json::to_string_pretty(&summary)?;
    json.push('\n');
    let bytes = [
        png(&depth16, "depth.png")?,
        npy(res.depth_d)?,
        npy(res.confidence)?,
        png(&res.confidence.to_luma8(), "confidence.png")?,
        png(&aif.to_luma8(), "all_in_focus.png")?,
        png(&color, "depth_color.png")?,
        json.into_bytes(),
    ];
    let mut files: Vec<(PathBuf, Vec<u8>)> = MAP_FILES
        .iter()
        .zip(bytes)
        .map(|(n, b)| (out.join(n), b))
        .collect();
    files.extend(extra.iter().map(|(n, b)| (out.join(n), b.clone())));
    let retire: Vec<PathBuf> = optional.iter().map(|n| out.join(n)).collect();
    staged.publish(files, &retire)?;
    Ok(())
}

/// PNG bytes of an image (`name` for the message).
fn png<P, C>(img: &image::ImageBuffer<P, C>, name: &str) -> Result<Vec<u8>>
where
    P: image::PixelWithColorType,
    [P::Subpixel]: image::EncodableLayout,
    C: std::ops::Deref<Target = [P::Subpixel]>,
{
    let mut v = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut v), image::ImageFormat::Png)
        .with_context(|| format!("encoding {name}"))?;
    Ok(v)
}

/// `.npy` bytes (`f32`, `[rows, cols]`) of an image.
fn npy(img: &GreyImage) -> Result<Vec<u8>> {
    use ndarray_npy::WriteNpyExt;
    let arr = ndarray::Array2::from_shape_vec((img.height, img.width), img.data.clone())?;
    let mut v = Vec::new();
    arr.write_npy(&mut v).context("encoding .npy")?;
    Ok(v)
}

pub(crate) fn write_npy(path: &Path, img: &GreyImage) -> Result<()> {
    let arr = ndarray::Array2::from_shape_vec((img.height, img.width), img.data.clone())?;
    ndarray_npy::write_npy(path, &arr).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Turbo colour map (Mikhailov 2019, polynomial approximation), `t` in [0, 1].
fn turbo(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let r = 0.13572138
        + t * (4.6153926
            + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261
        + t * (2.19418839
            + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.1066733
        + t * (12.64194608
            + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    [r, g, b].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}
