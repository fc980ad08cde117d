//! `svaf-calib psf`: render a PSF or a through-focus stack at any model level.

use super::common::OpticsArgs;
use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use std::path::{Path, PathBuf};
use svaf_model::psf::geometric::GeometricPsf;
use svaf_model::psf::relay::RelayChain;
use svaf_model::{
    Frame, OpticsConfig, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams, View,
};

/// PSF model level.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Level {
    Geometric,
    Pupil,
    Relay,
}

/// Dual-pixel view.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ViewArg {
    Full,
    Left,
    Right,
}

#[derive(Args, Debug)]
pub struct PsfArgs {
    #[command(flatten)]
    pub optics: OpticsArgs,
    /// Model level.
    #[arg(long, value_enum, default_value_t = Level::Pupil)]
    pub level: Level,
    /// Object depth, dioptres (default: in focus for the ramp).
    #[arg(long)]
    pub object_d: Option<f64>,
    /// Through-focus stack of object depths `FROM:TO:N` in dioptres (overrides --object-d).
    #[arg(long)]
    pub through_focus: Option<String>,
    /// SLM ramp, cycles per SLM pixel.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub ramp: f64,
    /// Pupil part seen (dual pixel).
    #[arg(long, value_enum, default_value_t = ViewArg::Full)]
    pub view: ViewArg,
    /// Focus at zero ramp, dioptres.
    #[arg(long, default_value_t = 2.0, allow_hyphen_values = true)]
    pub focus_offset_d: f64,
    /// Ramp-to-dioptre gain, D per cycle/px (default: nominal from the optics).
    #[arg(long, allow_hyphen_values = true)]
    pub focus_gain: Option<f64>,
    /// Plate rotation error psi, radians.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub plate_rotation_rad: f64,
    /// Zernike coefficients in waves, `NOLL=VALUE` comma-separated (e.g. `5=0.1,11=-0.05`).
    #[arg(long, default_value = "", allow_hyphen_values = true)]
    pub zernike: String,
    /// Wavelengths in nm, comma-separated (default: the design wavelength).
    #[arg(long)]
    pub wavelengths_nm: Option<String>,
    /// Relative weights of the wavelengths, comma-separated.
    #[arg(long)]
    pub weights: Option<String>,
    /// Pupil samples across the stop.
    #[arg(long, default_value_t = 128)]
    pub pupil_n: usize,
    /// DFT length (default 2 * pupil_n).
    #[arg(long)]
    pub fft_n: Option<usize>,
    /// Crop size, sensor pixels.
    #[arg(long, default_value_t = 64)]
    pub crop: usize,
    /// Output: .png / .tif (16-bit, scaled to the peak; a stack gets an index suffix) or .npy
    /// (f64; a stack is one 3-D array).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
    /// Render the calibrated model of this `calib.json`: its optics (the fitted objective), C0,
    /// focus map, plate rotation, CP1 radius and Zernikes replace the optics and system flags;
    /// the default depth is in focus on its map.
    #[arg(long, conflicts_with_all = ["zernike", "focus_gain", "plate_rotation_rad", "focus_offset_d"])]
    pub calib: Option<PathBuf>,
    /// With --calib: the source's sensor position `X,Y` (pixels, x = column), where the
    /// calibration's field terms apply (default: the field centre).
    #[arg(long, requires = "calib")]
    pub source_xy: Option<String>,
    /// With --calib: use a calibration whose fit failed its quality checks.
    #[arg(long, requires = "calib")]
    pub accept_poor_fit: bool,
}

/// The optics, system parameters and Noll list of `--calib` at `--source-xy`.
fn calibrated(args: &PsfArgs, path: &Path) -> Result<(OpticsConfig, SystemParams, Vec<usize>)> {
    let (cal, _) = super::slm_io::load_calibration(Some(path), 0.0, None, args.accept_poor_fit)?;
    let xy = match &args.source_xy {
        None => None,
        Some(s) => {
            let v = parse_list(s, "--source-xy")?;
            if v.len() != 2 || !v.iter().all(|x| x.is_finite()) {
                bail!("--source-xy: expected X,Y in sensor pixels, got `{s}`");
            }
            Some([v[0], v[1]])
        }
    };
    svaf_calib::calibrated_model::calibrated_system(&cal, xy)
        .with_context(|| format!("{}: the calibrated model", path.display()))
}

fn parse_list(s: &str, what: &str) -> Result<Vec<f64>> {
    s.split(',')
        .filter(|t| !t.trim().is_empty())
        .map(|t| {
            t.trim()
                .parse::<f64>()
                .with_context(|| format!("{what}: `{t}` is not a number"))
        })
        .collect()
}

/// Parse `NOLL=VALUE,...` into (noll list, values).
pub fn parse_zernike(s: &str) -> Result<(Vec<usize>, Vec<f64>)> {
    let mut noll = Vec::new();
    let mut vals = Vec::new();
    for tok in s.split(',').filter(|t| !t.trim().is_empty()) {
        let (j, v) = tok
            .split_once('=')
            .with_context(|| format!("--zernike: `{tok}` should be NOLL=VALUE"))?;
        noll.push(
            j.trim()
                .parse::<usize>()
                .with_context(|| format!("--zernike: Noll index `{j}`"))?,
        );
        vals.push(
            v.trim()
                .parse::<f64>()
                .with_context(|| format!("--zernike: value `{v}`"))?,
        );
    }
    Ok((noll, vals))
}

pub fn run(args: PsfArgs) -> Result<()> {
    let from_calib = args
        .calib
        .as_deref()
        .map(|p| calibrated(&args, p))
        .transpose()?;
    let o = match &from_calib {
        Some((o, _, _)) => *o,
        None => args.optics.optics()?,
    };
    let (noll, zvals) = match &from_calib {
        Some((_, sys, noll)) => (noll.clone(), sys.zernike_waves.clone()),
        None => parse_zernike(&args.zernike)?,
    };
    let spectrum = match &args.wavelengths_nm {
        None => Spectrum::mono(o.wavelength_m),
        Some(w) => {
            let l: Vec<f64> = parse_list(w, "--wavelengths-nm")?
                .iter()
                .map(|x| x * 1e-9)
                .collect();
            let wt = match &args.weights {
                Some(s) => parse_list(s, "--weights")?,
                None => vec![1.0; l.len()],
            };
            Spectrum::new(l, wt)?
        }
    };
    let sampling = SamplingSpec {
        pupil_n: args.pupil_n,
        fft_n: args.fft_n.unwrap_or(2 * args.pupil_n),
        crop_rows: args.crop,
        crop_cols: args.crop,
    };
    let sys = match from_calib {
        Some((_, sys, _)) => sys,
        None => {
            let mut sys = SystemParams::nominal(&o, args.focus_offset_d, noll.len());
            if let Some(g) = args.focus_gain {
                sys.focus_gain_d_per_cpx = g;
            }
            sys.plate_rotation_rad = args.plate_rotation_rad;
            sys.zernike_waves = zvals;
            sys
        }
    };
    let view = match args.view {
        ViewArg::Full => View::Full,
        ViewArg::Left => View::Left,
        ViewArg::Right => View::Right,
    };
    let in_focus = sys.focus_offset_d + sys.focus_gain_d_per_cpx * args.ramp;
    let depths: Vec<f64> = match &args.through_focus {
        Some(spec) => {
            let parts = parse_list(&spec.replace(':', ","), "--through-focus")?;
            if parts.len() != 3 || parts[2] < 1.0 || parts[2].fract() != 0.0 {
                bail!(
                    "--through-focus: expected FROM:TO:N with N a whole number >= 1, got `{spec}`"
                );
            }
            let n = parts[2] as usize;
            (0..n)
                .map(|i| {
                    if n == 1 {
                        parts[0]
                    } else {
                        parts[0] + (parts[1] - parts[0]) * i as f64 / (n - 1) as f64
                    }
                })
                .collect()
        }
        None => vec![args.object_d.unwrap_or(in_focus)],
    };
    let centre = [(args.crop as f64 - 1.0) / 2.0; 2];
    let mut stack = Vec::new();
    let pupil = PupilPsf::new(o, sampling, spectrum.clone(), &noll)?;
    let geometric = GeometricPsf::new(o, sampling, spectrum.clone(), &noll)?;
    if args.level == Level::Relay && spectrum.wavelengths_m.len() > 1 {
        bail!("--level relay is monochromatic; pass a single wavelength");
    }
    for &d in &depths {
        let frame = Frame {
            object_d: d,
            ramp_cycles_per_px: args.ramp,
            view,
        };
        let psf = match args.level {
            Level::Pupil => pupil.forward(&sys, &frame, centre, &mut Default::default()),
            Level::Geometric => geometric.forward(&sys, &frame, centre, &mut Default::default()),
            Level::Relay => RelayChain::new(&pupil)?.psf(&sys, &frame, centre),
        }
        .with_context(|| format!("object depth {d} D, ramp {} cycles/px", args.ramp))?;
        let total: f64 = psf.iter().sum();
        let peak = psf.iter().cloned().fold(0.0, f64::max);
        let (mut cx, mut cy) = (0.0, 0.0);
        for r in 0..args.crop {
            for c in 0..args.crop {
                cx += c as f64 * psf[r * args.crop + c];
                cy += r as f64 * psf[r * args.crop + c];
            }
        }
        println!(
            "object {d:.3} D (defocus {:+.3} D): energy in crop {total:.5}, peak {peak:.5}, centroid (x, y) = ({:.2}, {:.2}) px",
            d - in_focus,
            cx / total.max(1e-300),
            cy / total.max(1e-300)
        );
        stack.push(psf);
    }
    write_stack(&args.out, args.crop, &stack, args.force)?;
    Ok(())
}

fn write_stack(out: &Path, crop: usize, stack: &[Vec<f64>], force: bool) -> Result<()> {
    use svaf_calib::io;
    if io::extension(out) == "npy" {
        let flat: Vec<f64> = stack.iter().flatten().copied().collect();
        let shape = if stack.len() == 1 {
            vec![crop, crop]
        } else {
            vec![stack.len(), crop, crop]
        };
        io::write_atomic(out, &io::npy_bytes(&shape, &flat), force)?;
        println!("wrote {}", out.display());
        return Ok(());
    }
    let paths: Vec<PathBuf> = if stack.len() == 1 {
        vec![out.to_path_buf()]
    } else {
        let stem = out
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let ext = io::extension(out);
        (0..stack.len())
            .map(|i| out.with_file_name(format!("{stem}_{i:03}.{ext}")))
            .collect()
    };
    for p in &paths {
        io::check_writable(p, force)?;
    }
    for (p, psf) in paths.iter().zip(stack) {
        let scale = io::write_array(p, crop, crop, psf, None, force)?;
        println!("wrote {} (value = pixel * {scale:.4e})", p.display());
    }
    Ok(())
}
