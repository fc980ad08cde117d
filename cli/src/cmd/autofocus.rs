//! `svaf-calib autofocus`: spatially-varying autofocus on a simulated scene or replayed captures.
//!
//! `cdaf --scene DIR | --replay DIR --out DIR [--force]` runs the contrast search and writes:
//! * `depth.png`: 16-bit depth, `dioptres = offset_d + value * scale_d_per_count` (from
//!   `depth.json`, which also records the run: captures, variant, measure, accuracy when the
//!   truth is known);
//! * `depth.npy`, `confidence.npy`: `f32` arrays `[rows, cols]`, dioptres and [0, 1];
//! * `confidence.png` (8-bit), `all_in_focus.png` (8-bit sRGB), `depth_color.png` (turbo map,
//!   near = red).
//!
//! `pdaf --scene DIR | --replay DIR --out DIR` (phase detection on dual-pixel captures, see
//! `pdaf.rs`) writes the same set through [`write_outputs`], plus its per-capture table.
//!
//! All outputs are written to a staging folder next to `--out` and renamed into place only when
//! complete: a failed run leaves nothing behind. An existing `--out` is replaced only with
//! `--force`.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use std::path::{Path, PathBuf};
use svaf_autofocus::cdaf::{self, CdafParams, Variant};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::replay::ReplayCamera;
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::{metrics, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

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
    /// Captures per iteration: 3 (the paper's) or 2 (centre capture reused).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
    pub captures_per_iteration: u8,
    /// Halving iterations.
    #[arg(long, default_value_t = 5)]
    pub iterations: usize,
    /// SLIC superpixels.
    #[arg(long, default_value_t = 400)]
    pub segments: usize,
    /// Calibration file (calib.json) for the simulator's ramp-to-focus map; default: nominal.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Focus offset (dioptres at zero ramp) of the nominal calibration.
    #[arg(long, default_value_t = 2.0)]
    pub focus_offset_d: f64,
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
    if a.out.exists() && !a.force {
        bail!(
            "output folder {} exists: expected a new path, or --force to replace it",
            a.out.display()
        );
    }
    let params = CdafParams {
        variant: if a.captures_per_iteration == 2 {
            Variant::TwoCapture
        } else {
            Variant::ThreeCapture
        },
        iterations: a.iterations,
        n_segments: a.segments,
        measure: a.measure.clone(),
        ..CdafParams::default()
    };
    // Fail on a bad measure name before any capture.
    svaf_autofocus::focus::by_name(&a.measure)?;
    let mut summary = serde_json::json!({
        "variant": format!("{:?}", params.variant),
        "measure": a.measure,
        "iterations": a.iterations,
        "segments": a.segments,
    });
    let (out, range) = if let Some(dir) = &a.scene {
        let scene = Scene::load(dir).with_context(|| format!("loading scene {}", dir.display()))?;
        let calib = match &a.calib {
            Some(p) => {
                let text = std::fs::read_to_string(p)
                    .with_context(|| format!("reading calibration {}", p.display()))?;
                serde_json::from_str::<Calibration>(&text)
                    .with_context(|| format!("parsing calibration {}", p.display()))?
            }
            None => Calibration::nominal(OpticsConfig::prototype(), a.focus_offset_d),
        };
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
        let out = cdaf::run(&mut cam, &params)?;
        let oracle = cam.render(&truth, PupilPart::Full)?;
        summary["accuracy"] = serde_json::json!({
            "depth_rmse_d": metrics::rmse(&out.depth_d, &truth),
            "aif_psnr_db_vs_oracle": metrics::psnr(&out.all_in_focus, &oracle, 1.0),
            "aif_ssim_vs_oracle": metrics::ssim(&out.all_in_focus, &oracle, 1.0),
        });
        summary["source"] = serde_json::json!({"scene": dir});
        (out, cam.working_range_d())
    } else {
        let dir = a.replay.as_ref().expect("clap: --scene or --replay");
        let mut cam = ReplayCamera::open(dir)
            .with_context(|| format!("opening replay folder {}", dir.display()))?;
        let out = cdaf::run(&mut cam, &params)?;
        summary["source"] = serde_json::json!({"replay": dir});
        (out, cam.working_range_d())
    };
    summary["captures"] = out.captures.into();
    let maps = DepthMaps {
        depth_d: &out.depth_d,
        confidence: &out.confidence,
        all_in_focus: &out.all_in_focus,
    };
    write_outputs(&a.out, a.force, &maps, range, summary, &[])?;
    println!(
        "cdaf: {} captures, outputs in {}",
        out.captures,
        a.out.display()
    );
    Ok(())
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

/// Write every output (plus `extra` files: name, bytes) into a staging folder, then move it to
/// `out`.
pub(crate) fn write_outputs(
    out: &Path,
    force: bool,
    res: &DepthMaps,
    range: (f64, f64),
    mut summary: serde_json::Value,
    extra: &[(String, Vec<u8>)],
) -> Result<()> {
    let parent = out
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = out
        .file_name()
        .with_context(|| format!("--out {} has no folder name", out.display()))?;
    let stage = parent.join(format!(
        ".{}.partial-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| -> Result<()> {
        std::fs::create_dir_all(&stage)?;
        let (w, h) = res.depth_d.size();
        let (lo, hi) = range;
        let scale = (hi - lo) / 65535.0;
        let depth16 = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(
            w as u32,
            h as u32,
            |x, y| {
                let d = res.depth_d.get(x as usize, y as usize) as f64;
                image::Luma([((d - lo) / scale).round().clamp(0.0, 65535.0) as u16])
            },
        );
        depth16.save(stage.join("depth.png"))?;
        summary["depth_png"] = serde_json::json!({
            "units": "dioptres",
            "offset_d": lo,
            "scale_d_per_count": scale,
            "formula": "depth_d = offset_d + value * scale_d_per_count",
            "width": w,
            "height": h,
        });
        write_npy(&stage.join("depth.npy"), &res.depth_d)?;
        write_npy(&stage.join("confidence.npy"), &res.confidence)?;
        res.confidence
            .to_luma8()
            .save(stage.join("confidence.png"))?;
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
        aif.to_luma8().save(stage.join("all_in_focus.png"))?;
        let color = image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
            let t = (res.depth_d.get(x as usize, y as usize) as f64 - lo) / (hi - lo);
            image::Rgb(turbo(t))
        });
        color.save(stage.join("depth_color.png"))?;
        for (name, bytes) in extra {
            std::fs::write(stage.join(name), bytes).with_context(|| format!("writing {name}"))?;
        }
        std::fs::write(
            stage.join("depth.json"),
            serde_json::to_string_pretty(&summary)?,
        )?;
        if out.exists() {
            if !force {
                bail!("output folder {} appeared during the run", out.display());
            }
            std::fs::remove_dir_all(out)
                .with_context(|| format!("removing old {}", out.display()))?;
        }
        std::fs::rename(&stage, out)
            .with_context(|| format!("moving outputs to {}", out.display()))?;
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&stage);
    }
    result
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
