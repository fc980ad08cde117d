//! File helpers shared by the registration, LUT and pattern subcommands: calibration and
//! focus-map loading.

use anyhow::{bail, Context, Result};
use std::path::Path;
use svaf_calib::calibration::Calibration;
use svaf_calib::lut::{sha256_hex, Provenance};
use svaf_calib::pattern::FocusMap;
use svaf_model::OpticsConfig;

/// The calibration from `path`, or the nominal one (prototype optics, `offset_d`) with
/// provenance `"nominal"`.
pub fn load_calibration(
    path: Option<&Path>,
    offset_d: f64,
    wavelength_m: Option<f64>,
    accept_poor_fit: bool,
) -> Result<(Calibration, Provenance)> {
    let (cal, sha, p) = match path {
        Some(p) => {
            let (cal, bytes) = Calibration::load(p)?;
            check_fit_quality(&cal, p, accept_poor_fit)?;
            (cal, sha256_hex(&bytes), Some(p.display().to_string()))
        }
        None => (
            Calibration::nominal(OpticsConfig::prototype(), offset_d),
            "nominal".to_string(),
            None,
        ),
    };
    let wl = wavelength_m.unwrap_or(cal.optics.wavelength_m);
    let prov = Provenance {
        calibration_sha256: sha,
        calibration_path: p,
        wavelength_m: wl,
        tool: format!("svaf-calib {}", env!("CARGO_PKG_VERSION")),
    };
    Ok((cal, prov))
}

/// Refuse a calibration whose fit failed its own checks, unless `accept` (`--accept-poor-fit`).
pub fn check_fit_quality(cal: &Calibration, path: &Path, accept: bool) -> Result<()> {
    match cal.check_quality() {
        Ok(()) => Ok(()),
        Err(_) if accept => Ok(()),
        Err(e) => Err(anyhow::Error::new(e).context(format!(
            "{}: this calibration failed its fit's quality checks; refit it (see `svaf-calib fit \
             --help`), or pass --accept-poor-fit to use it anyway",
            path.display()
        ))),
    }
}

/// A focus map in dioptres from `.npy` (2-D f32 or f64), or an integer PNG/TIFF (8 or 16 bit)
/// read as `offset_d + scale_d * value`.
pub fn load_focus_map(path: &Path, scale_d: Option<f64>, offset_d: f64) -> Result<FocusMap> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_lowercase())
        .unwrap_or_default();
    if path.is_dir() {
        bail!(
            "focus map `{}`: is a directory, not an image or .npy file",
            path.display()
        );
    }
    if ext == "npy" {
        // The frame reader checks the header against the file's length before allocating.
        let how = svaf_calib::frames::FrameRead {
            bit_depth: 16,
            ..Default::default()
        };
        let g = svaf_calib::frames::read_frame(path, &how)
            .with_context(|| format!("reading focus map `{}`", path.display()))?;
        // NaN (no focus wanted) is kept: the generator clips and counts it, or refuses it
        // under --strict.
        return Ok(FocusMap {
            width: g.cols,
            height: g.rows,
            dioptres: g.data.iter().map(|&v| v as f32).collect(),
        });
    }
    let img =
        image::open(path).with_context(|| format!("reading focus map `{}`", path.display()))?;
    let (w, h) = (img.width() as usize, img.height() as usize);
    let float = matches!(
        img.color(),
        image::ColorType::Rgb32F | image::ColorType::Rgba32F
    );
    let dioptres: Vec<f32> = if float {
        img.to_rgb32f()
            .pixels()
            .map(|p| (offset_d + p.0[0] as f64) as f32)
            .collect()
    } else {
        let scale = scale_d.with_context(|| {
            format!(
                "{}: an integer image needs --map-scale-d (dioptres per grey count)",
                path.display()
            )
        })?;
        img.to_luma16()
            .pixels()
            .map(|p| {
                let v = if matches!(
                    img.color(),
                    image::ColorType::L8
                        | image::ColorType::Rgb8
                        | image::ColorType::Rgba8
                        | image::ColorType::La8
                ) {
                    (p.0[0] / 257) as f64
                } else {
                    p.0[0] as f64
                };
                (offset_d + scale * v) as f32
            })
            .collect()
    };
    Ok(FocusMap {
        width: w,
        height: h,
        dioptres,
    })
}

/// Bytes of a 2-D f64 array in `.npy` form.
pub fn npy_bytes(a: &ndarray::Array2<f64>) -> Result<Vec<u8>> {
    use ndarray_npy::WriteNpyExt;
    let mut v = Vec::new();
    a.write_npy(&mut v).context("encoding .npy")?;
    Ok(v)
}
