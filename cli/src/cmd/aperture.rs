//! `svaf-calib aperture`: throughput, effective f-number and aperture shape over the working range.

use super::common::OpticsArgs;
use crate::plot::{line_chart_png, Series};
use anyhow::Result;
use clap::Args;
use std::path::{Path, PathBuf};
use svaf_calib::publish::Outputs;
use svaf_model::aperture::{aperture_at, aperture_mask, ramp_for_throughput, slm_efficiency};

/// Most rows of the table (`--steps`).
pub const MAX_STEPS: usize = 10001;

#[derive(Args, Debug)]
pub struct ApertureArgs {
    #[command(flatten)]
    pub optics: OpticsArgs,
    /// Largest |ramp| shown, cycles per SLM pixel (the prototype uses down to 4 px periods).
    #[arg(long, default_value_t = 0.25)]
    pub ramp_max: f64,
    /// Number of ramp settings in the table (odd, symmetric about 0), 2 to 10001.
    #[arg(long, default_value_t = 11)]
    pub steps: usize,
    /// Focus at zero ramp, dioptres (sets the dioptre axis with the nominal gain).
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true)]
    pub focus_offset_d: f64,
    /// Throughput level to solve for, a share in (0, 1).
    #[arg(long, default_value_t = 0.76)]
    pub level: f64,
    /// PNG plot of throughput versus focus dioptre.
    #[arg(long, default_value = "aperture.png")]
    pub plot: PathBuf,
    /// Folder for aperture-mask PNGs (one per table row).
    #[arg(long)]
    pub mask_dir: Option<PathBuf>,
    /// Mask size in pixels, 8 to 4096.
    #[arg(long, default_value_t = 256)]
    pub mask_size: usize,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
    /// Calibration file (`calib.json`): its optics, fitted C0, CP1 radius and ramp-to-dioptre
    /// map replace the optics flags and `--focus-offset-d`.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Use a calibration whose fit failed its quality checks (`fit.quality` not `ok`).
    #[arg(long)]
    pub accept_poor_fit: bool,
}

pub fn run(args: ApertureArgs) -> Result<()> {
    use super::bounds;
    bounds::count_in("--steps", args.steps, 2, MAX_STEPS)?;
    bounds::finite_open("--level", args.level, 0.0, 1.0, " (a throughput share)")?;
    bounds::dioptres("--focus-offset-d", args.focus_offset_d)?;
    bounds::count_in("--mask-size", args.mask_size, 8, 4096)?;
    let (o, r1, gain, offset_d) = match &args.calib {
        None => {
            let o = args.optics.optics()?;
            let gain = o.nominal_focus_gain_d_per_cpx();
            (o, o.plate_aperture_radius_m, gain, args.focus_offset_d)
        }
        Some(p) => {
            let (cal, _) = super::slm_io::load_calibration(
                Some(p),
                args.focus_offset_d,
                None,
                args.accept_poor_fit,
            )?;
            let mut o = cal.optics;
            let fitted =
                |e: &svaf_calib::calibration::Estimate, nominal: f64| e.value().unwrap_or(nominal);
            o.c0_m2 = fitted(&cal.parameters.c0_m2, o.c0_m2);
            let r1 = fitted(&cal.parameters.cp1_radius_m, o.plate_aperture_radius_m);
            let gain = fitted(
                &cal.parameters.focus_gain_d_per_cpx,
                o.nominal_focus_gain_d_per_cpx(),
            );
            let offset = fitted(&cal.parameters.focus_offset_d, args.focus_offset_d);
            (o, r1, gain, offset)
        }
    };
    anyhow::ensure!(
        args.steps >= 2,
        "--steps must be at least 2, got {}",
        args.steps
    );
    anyhow::ensure!(
        args.ramp_max > 0.0 && args.ramp_max <= 0.5,
        "--ramp-max must be in (0, 0.5] cycles per SLM pixel, got {}",
        args.ramp_max
    );
    let ramps: Vec<f64> = (0..args.steps)
        .map(|i| -args.ramp_max + 2.0 * args.ramp_max * i as f64 / (args.steps - 1) as f64)
        .collect();
    let mut dests = vec![args.plot.clone()];
    if let Some(dir) = &args.mask_dir {
        dests.extend(ramps.iter().map(|&nu| mask_path(dir, nu)));
    }
    let inputs: Vec<&Path> = args.calib.iter().map(PathBuf::as_path).collect();
    let staged = Outputs::prepare_apart(&dests, args.force, &inputs)?;
    println!(
        "optics: f0 {:.1} mm, R2 {:.3} mm, R1 {:.3} mm, C0 {:.5e} m^2, lambda {:.0} nm; rest f/{:.2}; gain {:.3} D per cycle/px",
        o.relay_focal_m * 1e3,
        o.stop_radius_m * 1e3,
        r1 * 1e3,
        o.c0_m2,
        o.wavelength_m * 1e9,
        o.rest_f_number(),
        gain
    );
    println!(
        "{:>10} {:>9} {:>9} {:>11} {:>8} {:>9} {:>9} {:>9}",
        "ramp_cpx",
        "focus_d",
        "shift_mm",
        "throughput",
        "f_number",
        "slm_eff",
        "width_mm",
        "height_mm"
    );
    let mut rows = Vec::new();
    for &nu in &ramps {
        let a = aperture_at(&o, r1, nu);
        println!(
            "{:>10.4} {:>9.3} {:>9.3} {:>11.4} {:>8.2} {:>9.4} {:>9.3} {:>9.3}",
            nu,
            offset_d + gain * nu,
            a.shift_m * 1e3,
            a.throughput,
            a.effective_f_number,
            slm_efficiency(nu),
            a.width_m * 1e3,
            a.height_m * 1e3
        );
        rows.push(a);
    }
    match ramp_for_throughput(&o, r1, args.level) {
        Some(nu) => println!(
            "throughput falls to {:.0} % at |ramp| = {:.4} cycles/px (period {:.2} SLM px), focus {:+.3} D from rest, f/{:.2}",
            args.level * 100.0,
            nu,
            1.0 / nu,
            gain * nu,
            aperture_at(&o, r1, nu).effective_f_number
        ),
        None => println!(
            "throughput stays above {:.0} % up to the SLM's Nyquist limit (0.5 cycles/px)",
            args.level * 100.0
        ),
    }
    // Plot on a fine grid.
    let pts: Vec<(f64, f64)> = (0..=200)
        .map(|i| {
            let nu = -args.ramp_max + 2.0 * args.ramp_max * i as f64 / 200.0;
            (offset_d + gain * nu, aperture_at(&o, r1, nu).throughput)
        })
        .collect();
    let eff: Vec<(f64, f64)> = (0..=200)
        .map(|i| {
            let nu = -args.ramp_max + 2.0 * args.ramp_max * i as f64 / 200.0;
            (
                offset_d + gain * nu,
                aperture_at(&o, r1, nu).throughput * slm_efficiency(nu),
            )
        })
        .collect();
    let plot = line_chart_png(
        "Split-Lohmann throughput versus focus",
        "focus (dioptres)",
        "throughput relative to rest",
        &[
            Series {
                name: "aperture overlap".into(),
                points: pts,
            },
            Series {
                name: "overlap x SLM efficiency sinc^2".into(),
                points: eff,
            },
        ],
    )?;
    let mut files = vec![(args.plot.clone(), plot)];
    if let Some(dir) = &args.mask_dir {
        for a in &rows {
            let m = aperture_mask(&o, r1, a.ramp_cycles_per_px, args.mask_size)?;
            let path = mask_path(dir, a.ramp_cycles_per_px);
            let (png, _) = svaf_calib::io::array_bytes(
                &path,
                args.mask_size,
                args.mask_size,
                &m,
                Some(1.0 / 65535.0),
            )?;
            files.push((path, png));
        }
    }
    staged.publish(files, &[])?;
    println!("wrote {}", args.plot.display());
    if let Some(dir) = &args.mask_dir {
        println!("wrote {} masks to {}", rows.len(), dir.display());
    }
    Ok(())
}

/// The aperture-mask PNG of ramp `nu` in `dir`.
fn mask_path(dir: &Path, nu: f64) -> PathBuf {
    dir.join(format!("mask_ramp{nu:+.4}.png"))
}
