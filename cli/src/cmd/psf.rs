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
    /// Through-focus stack of object depths `FROM:TO:N` in dioptres (overrides --object-d); N
    /// at most 1000.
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
    /// Pupil samples across the stop, 8 to 4096 (the model must fit the memory budget, 4 GiB
    /// unless `SVAF_MEMORY_BUDGET_BYTES` says otherwise).
    #[arg(long, default_value_t = 128)]
    pub pupil_n: usize,
    /// DFT length, 2 to 16 times --pupil-n (default 2 * pupil_n).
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
    for (&j, &v) in noll.iter().zip(&vals) {
        if j == 0 || j > svaf_model::zernike::MAX_NOLL {
            bail!(
                "--zernike: Noll index {j}: expected 1..={}",
                svaf_model::zernike::MAX_NOLL
            );
        }
        if !(v.is_finite() && v.abs() <= 100.0) {
            bail!("--zernike: {j}={v}: expected a finite coefficient within +-100 waves");
        }
    }
    Ok((noll, vals))
}

/// Most planes of a through-focus stack (`--through-focus FROM:TO:N`).
pub const MAX_PLANES: usize = 1000;

pub fn run(args: PsfArgs) -> Result<()> {
    use super::bounds;
    let fft_n = args.fft_n.unwrap_or(2 * args.pupil_n);
    svaf_calib::budget::check_pupil_model(
        ["--pupil-n", "--fft-n", "--crop"],
        args.pupil_n,
        fft_n,
        args.crop,
    )?;
    bounds::finite_in("--ramp", args.ramp, -0.5, 0.5, " cycles per SLM pixel")?;
    bounds::dioptres("--focus-offset-d", args.focus_offset_d)?;
    if let Some(d) = args.object_d {
        bounds::dioptres("--object-d", d)?;
    }
    if let Some(g) = args.focus_gain {
        bounds::finite_in("--focus-gain", g, -1e4, 1e4, " D per cycle/px")?;
    }
    bounds::finite_in(
        "--plate-rotation-rad",
        args.plate_rotation_rad,
        -3.2,
        3.2,
        " rad",
    )?;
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
        fft_n,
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
            if parts[2] > MAX_PLANES as f64 {
                bail!(
                    "--through-focus: N = {} planes, expected at most {MAX_PLANES}",
                    parts[2]
                );
            }
            bounds::dioptres("--through-focus FROM", parts[0])?;
            bounds::dioptres("--through-focus TO", parts[1])?;
            let n = parts[2] as usize;
            svaf_calib::budget::check(
                format!("a stack of {n} planes of {0}x{0} pixels", args.crop),
                &[n as u64, args.crop as u64, args.crop as u64],
                16,
            )?;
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
    let paths = stack_paths(&args.out, depths.len());
    let staged = svaf_calib::publish::Outputs::prepare(&paths, args.force)?;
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
    write_stack(staged, &paths, args.crop, &stack)
}

/// The files of a stack of `n` PSFs: `out` itself for one PSF or a `.npy`, else
/// `STEM_000.EXT`, `STEM_001.EXT`, ... beside it.
fn stack_paths(out: &Path, n: usize) -> Vec<PathBuf> {
    use svaf_calib::io;
    if n == 1 || io::extension(out) == "npy" {
        return vec![out.to_path_buf()];
    }
    let stem = out
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = io::extension(out);
    (0..n)
        .map(|i| out.with_file_name(format!("{stem}_{i:03}.{ext}")))
        .collect()
}

/// Encode the stack (one `.npy`, or one 16-bit image per PSF scaled to its peak) and publish
/// every file at once.
fn write_stack(
    staged: svaf_calib::publish::Outputs,
    paths: &[PathBuf],
    crop: usize,
    stack: &[Vec<f64>],
) -> Result<()> {
    use svaf_calib::io;
    if paths.len() == 1 && io::extension(&paths[0]) == "npy" {
        let flat: Vec<f64> = stack.iter().flatten().copied().collect();
        let shape = if stack.len() == 1 {
            vec![crop, crop]
        } else {
            vec![stack.len(), crop, crop]
        };
        staged.publish(vec![(paths[0].clone(), io::npy_bytes(&shape, &flat))], &[])?;
        println!("wrote {}", paths[0].display());
        return Ok(());
    }
    let mut files = Vec::new();
    let mut scales = Vec::new();
    for (p, psf) in paths.iter().zip(stack) {
        let (bytes, scale) = io::array_bytes(p, crop, crop, psf, None)?;
        files.push((p.clone(), bytes));
        scales.push(scale);
    }
    staged.publish(files, &[])?;
    for (p, scale) in paths.iter().zip(scales) {
        println!("wrote {} (value = pixel * {scale:.4e})", p.display());
    }
    Ok(())
}
