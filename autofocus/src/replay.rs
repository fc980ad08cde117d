//! Replay camera: plays back a folder of captures (real bench data or pre-rendered) so the
//! autofocus loops run offline.
//!
//! # Folder format
//! `DIR/manifest.json`:
//! ```json
//! { "schema": "svaf-replay", "schema_version": 1,
//!   "working_range_d": [0.0, 4.0],
//!   "captures": [ {"file": "f0.50.png", "focus_d": 0.5}, {"file": "f1.00.jpg", "focus_d": 1.0} ] }
//! ```
//! Each capture is one image taken with one uniform focus `focus_d` (dioptres) over the whole
//! field: a focal stack. Images may be 8/16-bit grey or RGB PNG/TIFF/JPEG (sRGB, linearised to
//! grey luma); vignetting and colour casts are left in (the normalised-variance measure is the
//! one insensitive to brightness scale). `working_range_d` defaults to the span of the foci.
//!
//! # Behaviour
//! A request for a focus map returns, per pixel, that pixel of the capture whose focus is
//! nearest the requested one (ties to the lower focus): the best a focal stack can do for a
//! spatially-varying focus. Every request counts as one capture.
//!
//! # Errors
//! A missing or empty manifest ([`AfError::EmptyReplay`]), a malformed one
//! ([`AfError::Manifest`]), a named file that does not exist ([`AfError::MissingFile`]) and
//! images of different sizes ([`AfError::SizeMismatch`]) are reported at [`ReplayCamera::open`],
//! before anything is captured.

use crate::camera::{Camera, Capture};
use crate::error::{out_of_range, AfError, Result};
use crate::image::{load_linear_grey, GreyImage};
use crate::replay_manifest::{self as manifest};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One manifest entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayEntry {
    /// File name relative to the folder.
    pub file: String,
    /// Uniform focus of this capture, dioptres.
    pub focus_d: f64,
}

/// The manifest file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// The captures.
    pub captures: Vec<ReplayEntry>,
}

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
        let m: ReplayManifest = manifest::parse_manifest(
            &mpath,
            &text,
            "svaf-replay",
            "JSON with a `captures` list of {file, focus_d}",
        )?;
        Self::from_manifest(dir, &mpath, &m)
    }

    fn from_manifest(dir: &Path, mpath: &Path, m: &ReplayManifest) -> Result<Self> {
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
            let img = load_linear_grey(p)?;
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
        });
    }
    let m = ReplayManifest {
        schema: default_schema(),
        schema_version: 1,
        working_range_d: range,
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
