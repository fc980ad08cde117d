//! `svaf-calib lut`: dioptre <-> ramp and grey <-> phase tables with provenance.

use super::slm_io::{load_calibration, npy_bytes};
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use svaf_calib::lut::{DioptreLut, GreyLut, PhaseResponse};
use svaf_calib::publish::Outputs;

#[derive(Args, Debug)]
pub struct LutArgs {
    /// Calibration file (`calib.json`); without it the nominal prototype figures are used.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Focus offset (dioptres at rest) for the nominal calibration.
    #[arg(long, default_value_t = 2.0)]
    pub focus_offset_d: f64,
    /// Wavelength of the tables, metres, 1e-7 to 2e-5 (default: the calibration's design
    /// wavelength).
    #[arg(long)]
    pub wavelength_m: Option<f64>,
    /// Lowest pupil throughput (relative to rest) that counts as usable.
    #[arg(long, default_value_t = 0.76)]
    pub throughput_floor: f64,
    /// Largest ramp shown, cycles per SLM pixel (0.25 = 4-pixel periods).
    #[arg(long, default_value_t = 0.25)]
    pub max_ramp_cpx: f64,
    /// Rows of the dioptre table, 2 to 1000000.
    #[arg(long, default_value_t = 101)]
    pub samples: usize,
    /// Measured SLM response: CSV of `grey,phase_rad`.
    #[arg(long)]
    pub grey_response: Option<PathBuf>,
    /// Wavelength (metres) at which `--grey-response` was measured.
    #[arg(long)]
    pub response_wavelength_m: Option<f64>,
    /// Linear model: the grey level of 2 pi at the design wavelength (used without
    /// `--grey-response`).
    #[arg(long, default_value_t = 256.0)]
    pub two_pi_grey: f64,
    /// Output directory.
    #[arg(long, default_value = ".")]
    pub out_dir: PathBuf,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
    /// Use a calibration whose fit failed its quality checks (`fit.quality` not `ok`).
    #[arg(long)]
    pub accept_poor_fit: bool,
}

/// The files `lut` writes into `--out-dir`.
const FILES: [&str; 8] = [
    "dioptre_lut.csv",
    "dioptre_lut.json",
    "dioptre_lut.npy",
    "dioptre_lut.npy.json",
    "grey_lut.csv",
    "grey_lut.json",
    "grey_lut.npy",
    "grey_lut.npy.json",
];

/// Most rows of the dioptre table (`--samples`).
pub const MAX_SAMPLES: usize = 1_000_000;

pub fn run(args: LutArgs) -> Result<()> {
    use super::bounds;
    bounds::count_in("--samples", args.samples, 2, MAX_SAMPLES)?;
    bounds::dioptres("--focus-offset-d", args.focus_offset_d)?;
    if let Some(w) = args.wavelength_m {
        bounds::finite_in("--wavelength-m", w, 100e-9, 20e-6, " m")?;
    }
    if let Some(w) = args.response_wavelength_m {
        bounds::finite_in("--response-wavelength-m", w, 100e-9, 20e-6, " m")?;
    }
    bounds::finite_open("--throughput-floor", args.throughput_floor, 0.0, 1.0, "")?;
    bounds::finite_above(
        "--max-ramp-cpx",
        args.max_ramp_cpx,
        0.0,
        0.5,
        " cycles per SLM pixel",
    )?;
    bounds::finite_above(
        "--two-pi-grey",
        args.two_pi_grey,
        1.0,
        256.0,
        " grey levels",
    )?;
    let d = &args.out_dir;
    let inputs: Vec<&Path> = [&args.calib, &args.grey_response]
        .into_iter()
        .flatten()
        .map(PathBuf::as_path)
        .collect();
    let dests: Vec<PathBuf> = FILES.iter().map(|f| d.join(f)).collect();
    let staged = Outputs::prepare_apart(&dests, args.force, &inputs)?;
    let (cal, prov) = load_calibration(
        args.calib.as_deref(),
        args.focus_offset_d,
        args.wavelength_m,
        args.accept_poor_fit,
    )?;
    let dl = DioptreLut::build(
        &cal,
        prov.clone(),
        args.throughput_floor,
        args.max_ramp_cpx,
        args.samples,
    )
    .context("building the dioptre table")?;
    let resp = match &args.grey_response {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading `{}`", p.display()))?;
            let wl = args.response_wavelength_m.context(
                "--grey-response needs --response-wavelength-m (the wavelength it was measured at)",
            )?;
            PhaseResponse::from_csv(&text, &p.display().to_string(), wl)?
        }
        None => PhaseResponse::linear(args.two_pi_grey, cal.optics.wavelength_m)?,
    };
    let gl = GreyLut::build(&resp, prov.clone()).context("building the grey table")?;
    let grey_arr =
        ndarray::Array2::from_shape_fn(
            (256, 2),
            |(g, j)| {
                if j == 0 {
                    g as f64
                } else {
                    gl.phase_rad[g]
                }
            },
        );
    let sidecar = |what: &str| -> Result<Vec<u8>> {
        Ok(serde_json::to_vec_pretty(&serde_json::json!({
            "provenance": prov,
            "columns": what,
        }))?)
    };
    let bytes = [
        dl.to_csv().into_bytes(),
        serde_json::to_vec_pretty(&dl)?,
        npy_bytes(&dl.to_array())?,
        sidecar("dioptre_d, ramp_cycles_per_px, period_px, throughput")?,
        gl.to_csv().into_bytes(),
        serde_json::to_vec_pretty(&gl)?,
        npy_bytes(&grey_arr)?,
        sidecar("grey, phase_rad")?,
    ];
    let outputs: Vec<(PathBuf, Vec<u8>)> = dests.into_iter().zip(bytes).collect();
    let n = outputs.len();
    staged.publish(outputs, &[])?;
    println!(
        "usable range {:.3} .. {:.3} D (ramps {:.4} .. {:.4} cycles/px, throughput >= {}) at {:e} m; calibration {}",
        dl.usable_range_d.0,
        dl.usable_range_d.1,
        dl.usable_ramp_cpx.0,
        dl.usable_ramp_cpx.1,
        args.throughput_floor,
        prov.wavelength_m,
        prov.calibration_sha256
    );
    println!("wrote {n} files to {}", d.display());
    Ok(())
}
