//! Replay camera: plays back a folder of captures (real bench data or pre-rendered) so the
//! autofocus loops run offline.
//!
//! # Folder format
//! `DIR/manifest.json`:
//! ```json
//! { "schema": "svaf-replay", "schema_version": 1,
//!   "working_range_d": [0.0, 4.0],
//!   "captures": [ {"file": "f0.50.png", "focus_d": 0.5}, {"file": "stack.tif", "focus_d": 1.0, "page": 3} ] }
//! ```
//! Each capture is one image taken with one uniform focus `focus_d` (dioptres) over the whole
//! field: a focal stack. Images are read by [`svaf_calib::frames`] (PNG, JPEG, TIFF 8/16/32-bit
//! or float, `.npy`; grey or RGB, reduced to Rec. 709 luma after linearisation); `page` (0-based)
//! picks a page of a multi-page TIFF, which is refused without one. The optional keys
//! `bit_depth` (1..=32; default the file's container), `alignment` (`"lsb"` | `"msb"`),
//! `black_level` (ADU after alignment; needs `"linear"`) and `encoding` (`"srgb"`, the default,
//! | `"linear"`) say how samples become intensity ([`crate::replay_frames`]); a sample above
//! `2^bit_depth - 1` is refused. Vignetting and colour casts are left in. `working_range_d`
//! defaults to the span of the foci. Unknown keys are refused.
//!
//! # Behaviour
//! A request for a focus map returns, per pixel, that pixel of the capture whose focus is
//! nearest the requested one (ties to the lower focus): the best a focal stack can do for a
//! spatially-varying focus. Every request counts as one capture.
//!
//! # Errors
//! A missing or empty manifest ([`AfError::EmptyReplay`]), a malformed one or a bad key
//! ([`AfError::Manifest`], naming the key), an unreadable frame ([`AfError::Frame`]), a named file that does not exist ([`AfError::MissingFile`]) and
//! images of different sizes ([`AfError::SizeMismatch`]) are reported at [`ReplayCamera::open`],
//! before anything is captured.

use crate::camera::{Camera, Capture};
use crate::error::{out_of_range, AfError, Result};
use crate::image::GreyImage;
use crate::replay_frames::{self as rf, FrameFormat};
use crate::replay_manifest::{self as manifest, manifest_err};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One manifest entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayEntry {
    /// File name relative to the folder.
    pub file: String,
    /// Uniform focus of this capture, dioptres.
    pub focus_d: f64,
    /// Page of a multi-page TIFF (0-based).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub page: Option<u32>,
}

/// The manifest file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReplayManifest {
    /// Always "svaf-replay".
    #[serde(default = "default_schema")]
    pub schema: String,
    /// Format version (1).
    #[serde(default = "crate::replay_manifest::one")]
    pub schema_version: u32,
    /// Search range; defaults to the span of the foci.
    #[serde(default)]
    pub working_range_d: Option<(f64, f64)>,
    /// Significant bits of integer samples (default: the file's container).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bit_depth: Option<u32>,
    /// `"lsb"` (default) or `"msb"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alignment: Option<String>,
    /// Value of no light, ADU after alignment (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub black_level: Option<f64>,
    /// `"srgb"` (default) or `"linear"`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub encoding: Option<String>,
    /// The captures.
    pub captures: Vec<ReplayEntry>,
}

/// The focal-stack manifest's top-level keys.
const KEYS: [&str; 8] = [
    "schema",
    "schema_version",
    "working_range_d",
    "captures",
    "bit_depth",
    "alignment",
    "black_level",
    "encoding",
];

fn default_schema() -> String {
    "svaf-replay".into()
}

/// A camera replaying a focal stack.
#[derive(Debug, Clone)]
pub struct ReplayCamera {
    /// Foci (dioptres), ascending, with their images.
    pub stack: Vec<(f64, GreyImage)>,
    range: (f64, f64),
    captures: usize,
}

impl ReplayCamera {
    /// Open `dir/manifest.json` and load every capture.
    pub fn open(dir: &Path) -> Result<Self> {
        let (mpath, text) = manifest::read_manifest(dir)?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| manifest_err(&mpath, "(document)", "a JSON object", e))?;
        rf::check_keys(&mpath, &value, "", &KEYS)?;
        match value.get("schema") {
            None => {}
            Some(serde_json::Value::String(s)) if s == "svaf-replay" => {}
            Some(other) => return Err(manifest_err(&mpath, "schema", "\"svaf-replay\"", other)),
        }
        if let Some(serde_json::Value::Array(caps)) = value.get("captures") {
            for (i, c) in caps.iter().enumerate() {
                rf::check_keys(
                    &mpath,
                    c,
                    &format!("captures[{i}]."),
                    &["file", "focus_d", "page"],
                )?;
                if let serde_json::Value::Object(o) = c {
                    let f = format!("captures[{i}].page");
                    rf::uint_key(&mpath, o, "page", &f, 0, 99_999)?;
                }
            }
        }
        let fmt = match &value {
            serde_json::Value::Object(o) => FrameFormat::from_manifest(&mpath, o)?,
            _ => FrameFormat::default(),
        };
        let m: ReplayManifest = serde_json::from_value(value).map_err(|e| {
            manifest_err(
                &mpath,
                "(document)",
                "JSON with a `captures` list of {file, focus_d}",
                e,
            )
        })?;
        if m.schema_version != 1 {
            return Err(manifest_err(
                &mpath,
                "schema_version",
                "1",
                m.schema_version,
            ));
        }
        Self::from_manifest(dir, &mpath, &m, &fmt)
    }

    fn from_manifest(
        dir: &Path,
        mpath: &Path,
        m: &ReplayManifest,
        fmt: &FrameFormat,
    ) -> Result<Self> {
        if m.captures.is_empty() {
            return Err(AfError::EmptyReplay {
                path: dir.to_path_buf(),
                got: "a manifest with 0 captures".into(),
            });
        }
        // Check every file before decoding any.
        let paths: Vec<PathBuf> = m.captures.iter().map(|c| dir.join(&c.file)).collect();
        manifest::check_files(mpath, &paths)?;
        let mut stack = Vec::with_capacity(paths.len());
        for (i, (c, p)) in m.captures.iter().zip(&paths).enumerate() {
            manifest::check_focus(mpath, &format!("captures[{i}].focus_d"), c.focus_d)?;
            let prefix = format!("captures[{i}].");
            let img = rf::read_linear(mpath, (&prefix, "file"), p, c.page, fmt)?.luma();
            if let Some((_, first)) = stack.first() {
                let first: &GreyImage = first;
                if first.size() != img.size() {
                    return Err(AfError::SizeMismatch {
                        what: format!("replay capture {}", p.display()),
                        expected: format!(
                            "{}x{} (as {})",
                            first.width,
                            first.height,
                            paths[0].display()
                        ),
                        got: format!("{}x{}", img.width, img.height),
                    });
                }
            }
            stack.push((c.focus_d, img));
        }
        stack.sort_by(|a, b| a.0.total_cmp(&b.0));
        let range = manifest::check_range(mpath, m.working_range_d, "[lo, hi] with lo < hi")?
            .unwrap_or((stack[0].0, stack[stack.len() - 1].0));
        Ok(Self {
            stack,
            range,
            captures: 0,
        })
    }

    /// Index of the stack image nearest `focus_d` (ties to the lower focus).
    pub fn nearest(&self, focus_d: f64) -> usize {
        manifest::nearest(self.stack.len(), |i| self.stack[i].0, focus_d)
    }
}

impl Camera for ReplayCamera {
    fn size(&self) -> (usize, usize) {
        self.stack[0].1.size()
    }

    fn working_range_d(&self) -> (f64, f64) {
        self.range
    }

    fn capture(&mut self, focus_map_d: &GreyImage) -> Result<Capture> {
        let first = &self.stack[0].1;
        first.check_same_size(focus_map_d, "focus map vs replay captures")?;
        if let Some(v) = focus_map_d.data.iter().find(|v| !v.is_finite()) {
            return Err(out_of_range("focus_map_d", "finite dioptres", v));
        }
        let mut out = GreyImage::filled(first.width, first.height, 0.0);
        let mut realised = GreyImage::filled(first.width, first.height, 0.0);
        // Cache the nearest index per distinct focus value (maps are piecewise constant).
        let mut last = (f32::NAN, 0usize);
        for (i, &f) in focus_map_d.data.iter().enumerate() {
            if f != last.0 {
                last = (f, self.nearest(f as f64));
            }
            out.data[i] = self.stack[last.1].1.data[i];
            realised.data[i] = self.stack[last.1].0 as f32;
        }
        self.captures += 1;
        Ok(Capture {
            image: out,
            left: None,
            right: None,
            realised_focus_d: Some(realised),
        })
    }

    fn captures(&self) -> usize {
        self.captures
    }
}

/// Write a focal stack of `images` (linear grey, saved as 16-bit sRGB-encoded PNGs) with their
/// foci as a replay folder at `dir` (must not exist yet; written to a temporary sibling and
/// renamed).
pub fn write_replay(
    dir: &Path,
    images: &[(f64, GreyImage)],
    range: Option<(f64, f64)>,
) -> Result<()> {
    let tmp = manifest::begin_write(dir)?;
    let mut entries = Vec::new();
    for (i, (f, img)) in images.iter().enumerate() {
        let name = format!("capture_{i:03}.png");
        let p = tmp.join(&name);
        let im = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(
            img.width as u32,
            img.height as u32,
            |x, y| {
                let v = crate::image::linear_to_srgb(img.get(x as usize, y as usize));
                image::Luma([(v * 65535.0).round() as u16])
            },
        );
        im.save(&p).map_err(|source| AfError::Image {
            path: p.clone(),
            source,
        })?;
        entries.push(ReplayEntry {
            file: name,
            focus_d: *f,
            page: None,
        });
    }
    let m = ReplayManifest {
        schema: default_schema(),
        schema_version: 1,
        working_range_d: range,
        bit_depth: None,
        alignment: None,
        black_level: None,
        encoding: None,
        captures: entries,
    };
    let text = serde_json::to_string_pretty(&m).expect("manifest json");
    manifest::finish_write(&tmp, dir, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stack() -> Vec<(f64, GreyImage)> {
        (0..3)
            .map(|i| (i as f64, GreyImage::filled(8, 6, 0.1 + 0.3 * i as f32)))
            .collect()
    }

    #[test]
    fn replay_round_trip_and_nearest_focus() {
        let t = tempfile::tempdir().unwrap();
        let d = t.path().join("stack");
        write_replay(&d, &stack(), Some((0.0, 2.0))).unwrap();
        let mut cam = ReplayCamera::open(&d).unwrap();
        assert_eq!(cam.working_range_d(), (0.0, 2.0));
        let map = GreyImage::from_fn(8, 6, |x, _| if x < 4 { 0.2 } else { 1.7 });
        let img = cam.capture(&map).unwrap().image;
        assert!((img.get(0, 0) - 0.1).abs() < 1e-3 && (img.get(7, 0) - 0.7).abs() < 1e-3);
        assert_eq!(cam.captures(), 1);
    }

    #[test]
    fn committed_replay_example_runs_cdaf() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/replay_step_edge");
        let mut cam = ReplayCamera::open(&dir).unwrap();
        assert_eq!(cam.size(), (64, 48));
        assert_eq!(cam.stack.len(), 9);
        let p = crate::cdaf::CdafParams {
            iterations: 3,
            n_segments: 24,
            ..Default::default()
        };
        let out = crate::cdaf::run(&mut cam, &p).unwrap();
        assert_eq!(out.captures, 9);
        // Left half at 1 D, right half at 3 D (the stack's 0.5 D spacing limits precision).
        assert!(
            (out.depth_d.get(6, 24) - 1.0).abs() < 0.3,
            "{}",
            out.depth_d.get(6, 24)
        );
        assert!(
            (out.depth_d.get(58, 24) - 3.0).abs() < 0.3,
            "{}",
            out.depth_d.get(58, 24)
        );
    }

    #[test]
    fn bad_folders_are_clear_errors() {
        let t = tempfile::tempdir().unwrap();
        let e = ReplayCamera::open(t.path()).unwrap_err();
        assert!(matches!(e, AfError::EmptyReplay { .. }), "{e}");
        std::fs::write(t.path().join("manifest.json"), r#"{"captures": []}"#).unwrap();
        assert!(matches!(
            ReplayCamera::open(t.path()).unwrap_err(),
            AfError::EmptyReplay { .. }
        ));
        std::fs::write(
            t.path().join("manifest.json"),
            r#"{"captures": [{"file": "nope.png", "focus_d": 1.0}]}"#,
        )
        .unwrap();
        let e = ReplayCamera::open(t.path()).unwrap_err();
        assert!(
            matches!(e, AfError::MissingFile { .. }) && e.to_string().contains("nope.png"),
            "{e}"
        );
        std::fs::write(t.path().join("manifest.json"), "{").unwrap();
        assert!(matches!(
            ReplayCamera::open(t.path()).unwrap_err(),
            AfError::Manifest { .. }
        ));
    }
}
