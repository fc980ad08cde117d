//! The measurement folder format: `manifest.toml` plus images (documented in
//! `measurements/README.md`).
//!
//! Required keys are the ones tools outside this project write; optional ones are marked. Every
//! error names the manifest (or image) path, the key and what was expected.

use crate::io::IoError;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use svaf_model::OpticsConfig;

/// `[optics]`: nominal figures, the fit's starting point.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OpticsSection {
    pub wavelength_nm: f64,
    pub relay_focal_mm: f64,
    pub objective_focal_mm: f64,
    pub c0_m2: f64,
    pub stop_radius_mm: f64,
    pub plate_aperture_radius_mm: f64,
    /// Optional nominal focus offset (dioptres focused at zero ramp): the start of
    /// `svaf-calib fit --start nominal|global` (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus_offset_d: Option<f64>,
    /// Optional nominal focus gain, dioptres per cycle/px (default: from C0 and the focal
    /// lengths, `docs/physics.md#object-depth-and-the-ramp-to-dioptre-map`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus_gain_d_per_cpx: Option<f64>,
}

/// `[camera]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSection {
    pub pixel_pitch_um: f64,
    /// Significant bits in the files.
    pub bit_depth: u32,
    /// Optional: how RGB files become grey: "luma" (weighted sum, default) or "r", "g", "b".
    #[serde(default)]
    pub channel: Option<String>,
    /// Optional: electrons per ADU (default 1).
    #[serde(default)]
    pub gain_e_per_adu: Option<f64>,
    /// Optional: where `bit_depth` significant bits sit in a wider integer container, "lsb"
    /// (default: stored as is) or "msb" (shifted up to fill the container).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alignment: Option<String>,
    /// Optional: the value at which the sensor saturates, in ADU after alignment (default
    /// `2^bit_depth - 1`). Pixels at or above it are masked; values above it are refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub saturation_adu: Option<f64>,
}

impl CameraSection {
    /// The saturation level in ADU: `saturation_adu`, else `2^bit_depth - 1`.
    pub fn full_scale_adu(&self) -> f64 {
        self.saturation_adu
            .unwrap_or(((1u64 << self.bit_depth.min(63)) - 1) as f64)
    }
}

/// `[slm]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SlmSection {
    pub pixel_pitch_um: f64,
}

/// One `[[frame]]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameEntry {
    pub file: String,
    /// Optional: the page of a multi-page TIFF (0-based); required for a file with several pages.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub page: Option<u32>,
    /// Depth of the point source(s), dioptres.
    pub object_diopter: f64,
    /// Signed ramp frequency on the SLM, cycles per SLM pixel.
    pub ramp_cycles_per_px: f64,
    /// Optional: frames with the same id share one source position.
    #[serde(default)]
    pub source: Option<u32>,
    /// Optional: dark frame subtracted from this frame.
    #[serde(default)]
    pub dark: Option<String>,
}

/// What a measurement folder holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    PsfStack,
    DotGrid,
}

/// The whole manifest.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    pub kind: Kind,
    pub optics: OpticsSection,
    pub camera: CameraSection,
    pub slm: SlmSection,
    #[serde(rename = "frame")]
    pub frames: Vec<FrameEntry>,
}

/// Errors reading a measurement folder.
#[derive(Debug, thiserror::Error)]
pub enum ManifestError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: key `{key}` = {got}: expected {expected}")]
    Value {
        path: PathBuf,
        key: String,
        got: String,
        expected: String,
    },
    #[error(transparent)]
    Image(#[from] IoError),
}

impl Manifest {
    /// Read and validate `dir/manifest.toml` (files are checked to exist).
    pub fn load(dir: &Path) -> Result<Self, ManifestError> {
        let path = dir.join("manifest.toml");
        let text = std::fs::read_to_string(&path).map_err(|source| ManifestError::Read {
            path: path.clone(),
            source,
        })?;
        let m: Manifest = toml::from_str(&text).map_err(|e| ManifestError::Parse {
            path: path.clone(),
            message: e.to_string(),
        })?;
        m.validate_in(dir, &path)?;
        Ok(m)
    }

    /// Check every key's range and that every named file exists in `dir`; errors name `path`.
    pub fn validate_in(&self, dir: &Path, path: &Path) -> Result<(), ManifestError> {
        let bad = |key: &str, got: f64, expected: &str| ManifestError::Value {
            path: path.to_path_buf(),
            key: key.into(),
            got: got.to_string(),
            expected: expected.into(),
        };
        let positive = [
            (
                "optics.wavelength_nm",
                self.optics.wavelength_nm,
                100.0,
                3000.0,
            ),
            (
                "optics.relay_focal_mm",
                self.optics.relay_focal_mm,
                1.0,
                1e4,
            ),
            (
                "optics.objective_focal_mm",
                self.optics.objective_focal_mm,
                1.0,
                1e4,
            ),
            ("optics.c0_m2", self.optics.c0_m2, 1e-6, 10.0),
            (
                "optics.stop_radius_mm",
                self.optics.stop_radius_mm,
                0.01,
                1e3,
            ),
            (
                "optics.plate_aperture_radius_mm",
                self.optics.plate_aperture_radius_mm,
                0.01,
                1e3,
            ),
            (
                "camera.pixel_pitch_um",
                self.camera.pixel_pitch_um,
                0.1,
                100.0,
            ),
            ("slm.pixel_pitch_um", self.slm.pixel_pitch_um, 0.1, 100.0),
        ];
        for (key, v, lo, hi) in [
            (
                "optics.focus_offset_d",
                self.optics.focus_offset_d,
                -100.0,
                100.0,
            ),
            (
                "optics.focus_gain_d_per_cpx",
                self.optics.focus_gain_d_per_cpx,
                -1e4,
                1e4,
            ),
        ] {
            if let Some(v) = v {
                if !(v.is_finite() && v >= lo && v <= hi) {
                    return Err(bad(key, v, &format!("a number in [{lo}, {hi}]")));
                }
            }
        }
        for (key, v, lo, hi) in positive {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return Err(bad(key, v, &format!("a number in [{lo}, {hi}]")));
            }
        }
        if !(1..=16).contains(&self.camera.bit_depth) {
            return Err(bad(
                "camera.bit_depth",
                self.camera.bit_depth as f64,
                "1 to 16",
            ));
        }
        if let Some(c) = &self.camera.channel {
            if !["luma", "r", "g", "b"].contains(&c.as_str()) {
                return Err(ManifestError::Value {
                    path: path.to_path_buf(),
                    key: "camera.channel".into(),
                    got: format!("\"{c}\""),
                    expected: "\"luma\", \"r\", \"g\" or \"b\"".into(),
                });
            }
        }
        self.validate_camera(path)?;
        if self.frames.is_empty() {
            return Err(ManifestError::Value {
                path: path.to_path_buf(),
                key: "frame".into(),
                got: "no [[frame]] entries".into(),
                expected: "at least one [[frame]]".into(),
            });
        }
        for (i, f) in self.frames.iter().enumerate() {
            if !f.object_diopter.is_finite() || f.object_diopter < -1.0 || f.object_diopter > 100.0
            {
                return Err(bad(
                    &format!("frame[{i}].object_diopter"),
                    f.object_diopter,
                    "a depth in [-1, 100] dioptres",
                ));
            }
            if !f.ramp_cycles_per_px.is_finite() || f.ramp_cycles_per_px.abs() > 0.5 {
                return Err(bad(
                    &format!("frame[{i}].ramp_cycles_per_px"),
                    f.ramp_cycles_per_px,
                    "|ramp| <= 0.5 cycles per SLM pixel",
                ));
            }
            for (key, file) in [("file", Some(&f.file)), ("dark", f.dark.as_ref())] {
                if let Some(file) = file {
                    let p = dir.join(file);
                    if !p.is_file() {
                        let why = if p.is_dir() {
                            "is a directory, not a file"
                        } else {
                            "no such file"
                        };
                        return Err(ManifestError::Value {
                            path: path.to_path_buf(),
                            key: format!("frame[{i}].{key}"),
                            got: format!("\"{file}\" ({why} in {})", dir.display()),
                            expected: "an image file in the measurement folder".into(),
                        });
                    }
                }
            }
        }
        Ok(())
    }

    /// The optional `[camera]` keys: `alignment` and `saturation_adu`.
    fn validate_camera(&self, path: &Path) -> Result<(), ManifestError> {
        let bad = |key: &str, got: f64, expected: &str| ManifestError::Value {
            path: path.to_path_buf(),
            key: key.into(),
            got: got.to_string(),
            expected: expected.into(),
        };
        if let Some(a) = &self.camera.alignment {
            if crate::frames::Alignment::from_name(a).is_none() {
                return Err(ManifestError::Value {
                    path: path.to_path_buf(),
                    key: "camera.alignment".into(),
                    got: format!("\"{a}\""),
                    expected: "\"lsb\" or \"msb\"".into(),
                });
            }
        }
        if let Some(v) = self.camera.saturation_adu {
            let max = ((1u64 << self.camera.bit_depth) - 1) as f64;
            if !(v.is_finite() && v > 0.0 && v <= max) {
                return Err(bad(
                    "camera.saturation_adu",
                    v,
                    &format!(
                        "a level in (0, {max}] ADU (camera.bit_depth = {})",
                        self.camera.bit_depth
                    ),
                ));
            }
        }
        Ok(())
    }

    /// How this manifest's frames are read: channel, bit depth and alignment, without a page.
    pub fn frame_read(&self) -> crate::frames::FrameRead {
        use crate::frames::{Alignment, Channel};
        crate::frames::FrameRead {
            page: None,
            channel: self
                .camera
                .channel
                .as_deref()
                .and_then(Channel::from_name)
                .unwrap_or_default(),
            bit_depth: self.camera.bit_depth,
            alignment: self
                .camera
                .alignment
                .as_deref()
                .and_then(Alignment::from_name)
                .unwrap_or_default(),
        }
    }

    /// Read frame `i` (its page, if any) from the measurement folder `dir` as grey ADU, and
    /// refuse values outside `0..=full scale` (`camera.bit_depth`, `alignment`,
    /// `saturation_adu`), naming the likely cause.
    ///
    /// # Errors
    /// [`ManifestError::Image`] from the reader; [`ManifestError::Value`] for a pixel value out of
    /// the declared range.
    pub fn read_frame(&self, dir: &Path, i: usize) -> Result<GreyImage, ManifestError> {
        let f = &self.frames[i];
        let how = crate::frames::FrameRead {
            page: f.page,
            ..self.frame_read()
        };
        let path = dir.join(&f.file);
        let img = crate::frames::read_frame(&path, &how)?;
        self.check_range(&path, &img, &format!("frame[{i}].file"))?;
        Ok(img)
    }

    /// Read a dark frame named by a `[[frame]]` entry, with the frames' settings.
    pub fn read_dark(&self, dir: &Path, file: &str) -> Result<GreyImage, ManifestError> {
        let path = dir.join(file);
        let img = crate::frames::read_frame(&path, &self.frame_read())?;
        self.check_range(&path, &img, "frame[*].dark")?;
        Ok(img)
    }

    fn check_range(&self, path: &Path, img: &GreyImage, key: &str) -> Result<(), ManifestError> {
        let full = self.camera.full_scale_adu();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for &v in &img.data {
            if v.is_nan() {
                lo = f64::NAN;
                break;
            }
            lo = lo.min(v);
            hi = hi.max(v);
        }
        if lo.is_nan() || !hi.is_finite() {
            return Err(ManifestError::Value {
                path: path.to_path_buf(),
                key: key.into(),
                got: "NaN or infinite pixel values".into(),
                expected: "finite pixel values".into(),
            });
        }
        // Float data may dip below zero after a camera's own offset correction; integers cannot.
        if hi > full * (1.0 + 1e-9) || lo < -full {
            let alignment = self.camera.alignment.as_deref().unwrap_or("lsb");
            let hint = if hi > full
                && alignment == "lsb"
                && hi <= 65535.0
                && self.camera.bit_depth < 16
            {
                " (the data look MSB-aligned in a 16-bit container: set camera.alignment = \"msb\", or raise camera.bit_depth)"
            } else {
                ""
            };
            return Err(ManifestError::Value {
                path: path.to_path_buf(),
                key: key.into(),
                got: format!("pixel values {lo}..{hi} ADU"),
                expected: format!(
                    "values in 0..={full} ADU (camera.bit_depth = {}, camera.alignment = \"{alignment}\"{}){hint}",
                    self.camera.bit_depth,
                    self.camera
                        .saturation_adu
                        .map(|s| format!(", camera.saturation_adu = {s}"))
                        .unwrap_or_default()
                ),
            });
        }
        Ok(())
    }

    /// The nominal optics in SI units.
    pub fn optics_config(&self) -> OpticsConfig {
        OpticsConfig {
            wavelength_m: self.optics.wavelength_nm * 1e-9,
            relay_focal_m: self.optics.relay_focal_mm * 1e-3,
            objective_focal_m: self.optics.objective_focal_mm * 1e-3,
            stop_radius_m: self.optics.stop_radius_mm * 1e-3,
            plate_aperture_radius_m: self.optics.plate_aperture_radius_mm * 1e-3,
            c0_m2: self.optics.c0_m2,
            camera_pitch_m: self.camera.pixel_pitch_um * 1e-6,
            slm_pitch_m: self.slm.pixel_pitch_um * 1e-6,
        }
    }
}

/// A grey image in ADU (f64), `rows x cols`, row-major.
#[derive(Debug, Clone)]
pub struct GreyImage {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

/// Read PNG (8/16-bit) or TIFF (8/16-bit), grey or RGB; RGB becomes grey by `channel`
/// ("luma": Rec. 709 weights; or one of "r", "g", "b").
pub fn read_grey(path: &Path, channel: Option<&str>) -> Result<GreyImage, IoError> {
    let img = image::ImageReader::open(path)
        .map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .with_guessed_format()
        .map_err(|source| IoError::Io {
            path: path.to_path_buf(),
            source,
        })?
        .decode()
        .map_err(|e| IoError::Decode {
            path: path.to_path_buf(),
            message: e.to_string(),
            supported: crate::frames::SUPPORTED_FORMATS.into(),
        })?;
    let (cols, rows) = (img.width() as usize, img.height() as usize);
    let data: Vec<f64> = match img.color().channel_count() {
        1 | 2 => img.to_luma16().pixels().map(|p| p.0[0] as f64).collect(),
        _ => {
            let rgb = img.to_rgb16();
            let w: [f64; 3] = match channel.unwrap_or("luma") {
                "r" => [1.0, 0.0, 0.0],
                "g" => [0.0, 1.0, 0.0],
                "b" => [0.0, 0.0, 1.0],
                _ => [0.2126, 0.7152, 0.0722],
            };
            rgb.pixels()
                .map(|p| w[0] * p.0[0] as f64 + w[1] * p.0[1] as f64 + w[2] * p.0[2] as f64)
                .collect()
        }
    };
    // to_luma16 scales 8-bit data to 16 bits; bring it back to the file's own units.
    let depth8 = matches!(
        img.color(),
        image::ColorType::L8
            | image::ColorType::La8
            | image::ColorType::Rgb8
            | image::ColorType::Rgba8
    );
    let data = if depth8 {
        data.into_iter().map(|v| v / 257.0).collect()
    } else {
        data
    };
    Ok(GreyImage { rows, cols, data })
}
