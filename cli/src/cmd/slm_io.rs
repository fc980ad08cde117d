//! File helpers shared by the registration, LUT and pattern subcommands: all-or-nothing writes
//! that never overwrite without `--force`, calibration and focus-map loading.

use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use svaf_calib::calibration::Calibration;
use svaf_calib::lut::{sha256_hex, Provenance};
use svaf_calib::pattern::FocusMap;
use svaf_model::OpticsConfig;

/// Write every `(path, bytes)` or none: refuse existing outputs unless `force`, create a missing
/// output folder, write each file to a temporary beside it, then move them into place. An old
/// output is set aside before its replacement moves in; if any step fails, the new files are
/// removed, the old ones put back and a folder this call created removed, so the destination
/// is as it was.
pub fn write_all_atomic(outputs: &[(PathBuf, Vec<u8>)], force: bool) -> Result<()> {
    for (p, _) in outputs {
        if p.exists() && !force {
            bail!(
                "output `{}` exists: expected a new path, or pass --force to overwrite",
                p.display()
            );
        }
        if p.is_dir() {
            bail!("output `{}`: expected a file, found a folder", p.display());
        }
    }
    let mut temps: Vec<PathBuf> = Vec::new();
    let mut created: Vec<PathBuf> = Vec::new();
    let mut set_aside: Vec<(PathBuf, PathBuf)> = Vec::new();
    let mut placed: Vec<PathBuf> = Vec::new();
    let result = (|| -> Result<()> {
        for (p, bytes) in outputs {
            let dir = p
                .parent()
                .filter(|d| !d.as_os_str().is_empty())
                .unwrap_or(Path::new("."));
            if !dir.is_dir() {
                std::fs::create_dir_all(dir)
                    .with_context(|| format!("creating output folder `{}`", dir.display()))?;
                created.push(dir.to_path_buf());
            }
            let name = p.file_name().context("output path has no file name")?;
            let tmp = dir.join(format!(
                ".{}.tmp-{}",
                name.to_string_lossy(),
                std::process::id()
            ));
            temps.push(tmp.clone());
            std::fs::write(&tmp, bytes)
                .with_context(|| format!("writing temporary file `{}`", tmp.display()))?;
        }
        for ((p, _), tmp) in outputs.iter().zip(&temps) {
            if p.exists() {
                let name = p.file_name().context("output path has no file name")?;
                let old = p.with_file_name(format!(
                    ".{}.old-{}",
                    name.to_string_lossy(),
                    std::process::id()
                ));
                std::fs::rename(p, &old)
                    .with_context(|| format!("setting aside `{}`", p.display()))?;
                set_aside.push((p.clone(), old));
            }
            std::fs::rename(tmp, p)
                .with_context(|| format!("renaming `{}` to `{}`", tmp.display(), p.display()))?;
            placed.push(p.clone());
        }
        Ok(())
    })();
    for t in &temps {
        let _ = std::fs::remove_file(t);
    }
    match &result {
        Ok(()) => {
            for (_, old) in &set_aside {
                let _ = std::fs::remove_file(old);
            }
        }
        Err(_) => {
            for p in &placed {
                let _ = std::fs::remove_file(p);
            }
            for (p, old) in &set_aside {
                let _ = std::fs::rename(old, p);
            }
            for d in created.iter().rev() {
                let _ = std::fs::remove_dir(d);
            }
        }
    }
    result
}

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
