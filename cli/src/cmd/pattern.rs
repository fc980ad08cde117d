//! `svaf-calib pattern`: the 8-bit SLM pattern for a camera-space focus map.

use super::slm_io::{load_calibration, load_focus_map};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};
use svaf_calib::freeform;
use svaf_calib::lut::{DioptreLut, GreyLut};
use svaf_calib::pattern::{Generator, RampMap, RampMode, SlmGeometry};
use svaf_calib::publish::Outputs;
use svaf_calib::register::HomographyFile;
use svaf_model::slm::{PhaseLut, RampAxis};

#[derive(Args, Debug)]
pub struct PatternArgs {
    /// Focus map in camera coordinates, dioptres: `.npy` (2-D float), or an 8/16-bit PNG or
    /// TIFF read as `--map-offset-d + --map-scale-d * value`.
    /// Not needed with `--tilt-shift`.
    #[arg(long)]
    pub focus: Option<PathBuf>,
    /// Freeform: a tilted focal plane through three camera points, `x1,y1,d1,x2,y2,d2,x3,y3,d3`
    /// (pixels, dioptres), instead of a focus map.
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub tilt_shift: Option<Vec<f64>>,
    /// Freeform: selective focus. Pixels where this mask (camera-sized PNG) is non-zero are
    /// focused at their depth, the others `--defocus-d` away.
    #[arg(long)]
    pub sharp_mask: Option<PathBuf>,
    #[arg(long, default_value_t = 1.0)]
    pub defocus_d: f64,
    /// Freeform: thin structures to defocus (camera-sized PNG mask, non-zero = structure); they
    /// and a margin of `--thin-radius-px` get the background's focus.
    #[arg(long)]
    pub thin_mask: Option<PathBuf>,
    #[arg(long, default_value_t = 3)]
    pub thin_radius_px: usize,
    #[arg(long)]
    pub map_scale_d: Option<f64>,
    #[arg(long, default_value_t = 0.0)]
    pub map_offset_d: f64,
    /// `homography.json` from `svaf-calib register`.
    #[arg(long)]
    pub homography: PathBuf,
    /// Calibration file; without it the nominal prototype figures are used.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Focus offset (dioptres at rest) for the nominal calibration.
    #[arg(long, default_value_t = 2.0)]
    pub focus_offset_d: f64,
    /// `grey_lut.json` from `svaf-calib lut` (default: linear, 2 pi at `--two-pi-grey`).
    #[arg(long)]
    pub grey_lut: Option<PathBuf>,
    #[arg(long, default_value_t = 256.0)]
    pub two_pi_grey: f64,
    /// Working range `lo,hi` in dioptres, lo < hi, within the focus the SLM reaches (ramps up to
    /// 0.5 cycles per pixel) (default: the usable range at `--throughput-floor`).
    #[arg(long, value_delimiter = ',', allow_hyphen_values = true)]
    pub range_d: Option<Vec<f64>>,
    #[arg(long, default_value_t = 0.76)]
    pub throughput_floor: f64,
    /// The prototype's integer-period ramps instead of continuous ones.
    #[arg(long)]
    pub integer_periods: bool,
    /// Ramp along SLM rows (the prototype) or columns.
    #[arg(long, default_value = "rows", value_parser = ["rows", "cols"])]
    pub axis: String,
    /// Fail on NaN or out-of-range focus values instead of clipping and counting them.
    #[arg(long)]
    pub strict: bool,
    /// Output 8-bit PNG.
    #[arg(long, default_value = "pattern.png")]
    pub out: PathBuf,
    #[arg(long)]
    pub force: bool,
    /// Use a calibration whose fit failed its quality checks (`fit.quality` not `ok`).
    #[arg(long)]
    pub accept_poor_fit: bool,
}

pub fn run(args: PatternArgs) -> Result<()> {
    let mut inputs: Vec<&Path> = [
        &args.focus,
        &args.sharp_mask,
        &args.thin_mask,
        &args.calib,
        &args.grey_lut,
    ]
    .into_iter()
    .flatten()
    .map(PathBuf::as_path)
    .collect();
    inputs.push(&args.homography);
    let staged = Outputs::prepare_apart(std::slice::from_ref(&args.out), args.force, &inputs)?;
    let (cal, prov) = load_calibration(
        args.calib.as_deref(),
        args.focus_offset_d,
        None,
        args.accept_poor_fit,
    )?;
    use super::bounds;
    if let Some(s) = args.map_scale_d {
        bounds::finite_in("--map-scale-d", s, -1e3, 1e3, " D per grey count")?;
        if s == 0.0 {
            bail!("--map-scale-d: expected a non-zero scale (D per grey count), got 0");
        }
    }
    bounds::dioptres("--map-offset-d", args.map_offset_d)?;
    bounds::dioptres("--defocus-d", args.defocus_d)?;
    bounds::dioptres("--focus-offset-d", args.focus_offset_d)?;
    bounds::count_in("--thin-radius-px", args.thin_radius_px, 0, 1000)?;
    bounds::finite_open("--throughput-floor", args.throughput_floor, 0.0, 1.0, "")?;
    if let Some(v) = &args.tilt_shift {
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            bail!("--tilt-shift: expected finite numbers, got {x}");
        }
    }
    let user_range = args
        .range_d
        .as_deref()
        .map(|v| bounds::range_d("--range-d", v))
        .transpose()?;
    let map = RampMap::from_calibration(&cal)?;
    let hdoc = HomographyFile::load(&args.homography)?;
    if let Some(v) = &args.tilt_shift {
        if v.len() != 9 {
            bail!(
                "--tilt-shift: expected 9 values `x1,y1,d1,x2,y2,d2,x3,y3,d3`, got {}",
                v.len()
            );
        }
    }
    let usable =
        DioptreLut::build(&cal, prov.clone(), args.throughput_floor, 0.25, 2)?.usable_range_d;
    let range = match user_range {
        Some((lo, hi)) => {
            // The SLM reaches ramps up to its Nyquist limit, 0.5 cycles per pixel.
            let dm = svaf_calib::lut::DioptreMap::from_calibration(&cal)?;
            let (a, b) = (dm.focus(-0.5), dm.focus(0.5));
            let reach = (a.min(b), a.max(b));
            if lo < reach.0 || hi > reach.1 {
                bail!(
                    "--range-d {lo},{hi}: expected a range the SLM can reach with this \
                     calibration, within {:.3}..{:.3} D (ramps up to 0.5 cycles per pixel; \
                     usable at throughput >= {}: {:.3}..{:.3} D)",
                    reach.0,
                    reach.1,
                    args.throughput_floor,
                    usable.0,
                    usable.1
                );
            }
            (lo, hi)
        }
        None => usable,
    };
    let (cw, ch) = hdoc.camera_size_px;
    let focus_name = args
        .focus
        .as_ref()
        .map(|p| p.display().to_string())
        .unwrap_or_else(|| "tilt-shift plane".into());
    let mut focus = match (&args.tilt_shift, &args.focus) {
        (Some(v), _) => {
            let plane = freeform::FocalPlane::through([
                (v[0], v[1], v[2]),
                (v[3], v[4], v[5]),
                (v[6], v[7], v[8]),
            ])?;
            freeform::tilt_shift(cw, ch, &plane)
        }
        (None, Some(p)) => load_focus_map(p, args.map_scale_d, args.map_offset_d)?,
        (None, None) => bail!("expected --focus <map> or --tilt-shift <plane>"),
    };
    if (focus.width, focus.height) != (cw, ch) {
        bail!(
            "size mismatch: focus map `{}` is {} x {}, expected the homography's camera size {} x {} (`{}`)",
            focus_name,
            focus.width,
            focus.height,
            cw,
            ch,
            args.homography.display()
        );
    }
    let load_mask = |p: &PathBuf| -> Result<Vec<bool>> {
        let m = image::open(p)
            .with_context(|| format!("reading mask `{}`", p.display()))?
            .to_luma8();
        if (m.width() as usize, m.height() as usize) != (cw, ch) {
            bail!(
                "size mismatch: mask `{}` is {} x {}, expected the camera size {} x {}",
                p.display(),
                m.width(),
                m.height(),
                cw,
                ch
            );
        }
        Ok(m.pixels().map(|v| v.0[0] != 0).collect())
    };
    if let Some(p) = &args.sharp_mask {
        focus = freeform::selective_focus(&focus, &load_mask(p)?, args.defocus_d, range)?;
    }
    if let Some(p) = &args.thin_mask {
        focus = freeform::defocus_thin_structures(&focus, &load_mask(p)?, args.thin_radius_px)?;
    }
    let lut = match &args.grey_lut {
        Some(p) => GreyLut::load(p)?.phase_lut()?,
        None => PhaseLut::linear(12, args.two_pi_grey)?,
    };
    let axis = if args.axis == "cols" {
        RampAxis::Cols
    } else {
        RampAxis::Rows
    };
    let geom = SlmGeometry::new(hdoc.slm_size_px.0, hdoc.slm_size_px.1, axis);
    let mode = if args.integer_periods {
        RampMode::IntegerPeriod {
            max_period_px: 4096,
        }
    } else {
        RampMode::Continuous
    };
    let gen = Generator::new(
        geom,
        &hdoc.matrix(),
        hdoc.camera_size_px,
        map,
        range,
        mode,
        lut,
    )
    .with_context(|| format!("preparing the warp from `{}`", args.homography.display()))?;
    let mut out = vec![0u8; geom.width * geom.height];
    let rep = gen
        .generate(&focus, args.strict, &mut out)
        .with_context(|| format!("focus map `{focus_name}`"))?;
    let img = image::GrayImage::from_raw(geom.width as u32, geom.height as u32, out)
        .context("pattern buffer size")?;
    let mut png = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)?;
    staged.publish(vec![(args.out.clone(), png)], &[])?;
    println!(
        "wrote {} ({} x {}, range {:.3}..{:.3} D, {}); clipped: {} NaN, {} below, {} above; calibration {}",
        args.out.display(),
        geom.width,
        geom.height,
        range.0,
        range.1,
        if args.integer_periods { "integer periods" } else { "continuous" },
        rep.nan,
        rep.below,
        rep.above,
        prov.calibration_sha256
    );
    Ok(())
}
