//! Dual-pixel replay camera: plays back a folder of left/right view pairs (real dual-pixel or
//! split-polarisation bench data, or pre-rendered) so the PDAF loop runs offline.
//!
//! # Folder format
//! `DIR/manifest.json`:
//! ```json
//! { "schema": "svaf-replay-dual-pixel", "schema_version": 1,
//!   "working_range_d": [0.0, 4.0],
//!   "view_gain": 0.5,
//!   "truth_depth": {"file": "truth_depth.png", "offset_d": 0.0, "scale_d_per_count": 6.1e-5},
//!   "pairs": [ {"focus_d": 0.5, "left": "f0.50_left.png", "right": "f0.50_right.png"} ] }
//! ```
//! * `pairs` (required, at least one): each pair is one dual-pixel exposure taken with one
//!   uniform focus `focus_d` (dioptres) over the whole field; `left` sees the half pupil
//!   `x < 0`, `right` the half `x > 0` (the sign convention of [`crate::pdaf`]: the right view
//!   moves by `+g (D - F)` px relative to the left one). File names are relative to `DIR`.
//! * Images: 8/16-bit grey or RGB PNG/TIFF/JPEG, sRGB-encoded, linearised to grey luma by
//!   [`load_linear_grey`]. Each file holds its view at the photodiode's own full scale (1 = a
//!   saturated sub-pixel). All views must have one size.
//! * `view_gain` (default 0.5, must be in (0, 1]): the share of the whole pixel's full scale
//!   that one view's full scale represents. The capture's views are `view_gain * file` and its
//!   image is `left + right`, so a full-scale image value is 1 as for the other cameras (and the
//!   loop's `saturation_level` keeps its meaning). 0.5 is a dual-pixel sensor (two photodiodes
//!   of half the well each).
//! * `working_range_d` (optional, `[lo, hi]`, dioptres, `lo < hi`): the range the loop searches;
//!   default: the span of the foci (a single pair needs it).
//! * `truth_depth` (optional): a single-channel 8- or 16-bit PNG/TIFF of the true depth, the
//!   size of the views, `depth_d = offset_d + count * scale_d_per_count` with `count` the raw
//!   integer pixel value (0..255 or 0..65535). Only used to report an error; never by the loop.
//! * `schema` (default "svaf-replay-dual-pixel"): any other value is an error, in particular
//!   "svaf-replay", a focal stack (single images) that the CDAF replay ([`crate::replay`]) reads.
//!
//! # Behaviour
//! A request for a focus map returns, per pixel, that pixel of the pair whose focus is nearest
//! the requested one (ties to the lower focus), for both views: the best a set of uniform-focus
//! exposures can do for a spatially-varying focus. Every request counts as one capture.
//!
//! # Errors
//! Reported at [`DualPixelReplay::open`], before anything is captured: a missing folder
//! ([`AfError::Io`]); no manifest or no pairs ([`AfError::EmptyReplay`]); malformed JSON, a
//! wrong schema, a non-finite focus, a bad range, gain or truth scale ([`AfError::Manifest`],
//! naming the field, e.g. `pairs[2].focus_d`); a named file that does not exist
//! ([`AfError::MissingFile`]); an undecodable image ([`AfError::Image`]); views of different
//! sizes, left against right or a pair against the first, or a truth of another size
//! ([`AfError::SizeMismatch`], naming both files and fields).

use crate::camera::{Camera, Capture};
use crate::error::{out_of_range, AfError, Result};
use crate::image::{linear_to_srgb, load_linear_grey, GreyImage};
use crate::replay_manifest::{self as manifest, manifest_err};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The manifest's schema name.
pub const SCHEMA: &str = "svaf-replay-dual-pixel";

/// One manifest pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DualPixelEntry {
    /// Uniform focus of this exposure, dioptres.
    pub focus_d: f64,
    /// Left view (half pupil x < 0), file name relative to the folder.
    pub left: String,
    /// Right view (half pupil x > 0), file name relative to the folder.
    pub right: String,
}

/// Where the true depth is and how its counts map to dioptres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthDepth {
    /// Single-channel 8/16-bit image, relative to the folder.
    pub file: String,
    /// Dioptres at count 0.
    pub offset_d: f64,
    /// Dioptres per count.
    pub scale_d_per_count: f64,
}

/// The manifest file (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DualPixelManifest {
    /// Always [`SCHEMA`].
    #[serde(default = "default_schema")]
    pub schema: String,
    /// Format version (1).
    #[serde(default = "crate::replay_manifest::one")]
    pub schema_version: u32,
    /// Search range, dioptres; defaults to the span of the foci.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub working_range_d: Option<(f64, f64)>,
    /// One view's full scale as a share of the whole pixel's (0.5 for dual pixels).
    #[serde(default = "half")]
    pub view_gain: f64,
    /// Optional true depth.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth_depth: Option<TruthDepth>,
    /// The exposures.
    pub pairs: Vec<DualPixelEntry>,
}

fn default_schema() -> String {
    SCHEMA.into()
}
fn half() -> f64 {
    0.5
}

/// One replayed exposure: focus (dioptres) and the views in capture units (`view_gain * file`).
#[derive(Debug, Clone, PartialEq)]
pub struct DualPixelPair {
    /// Uniform focus, dioptres.
    pub focus_d: f64,
    /// Left view.
    pub left: GreyImage,
    /// Right view.
    pub right: GreyImage,
}

/// A camera replaying uniform-focus dual-pixel exposures (see the module docs).
#[derive(Debug, Clone)]
pub struct DualPixelReplay {
    /// Exposures, ascending focus.
    pub pairs: Vec<DualPixelPair>,
    /// True depth (dioptres per pixel), when the manifest names one.
    pub truth_depth_d: Option<GreyImage>,
    range: (f64, f64),
    captures: usize,
}

impl DualPixelReplay {
    /// Open `dir/manifest.json` and load every pair (and the truth, if named).
    ///
    /// Errors: see the module docs; every check runs before the first capture.
    pub fn open(dir: &Path) -> Result<Self> {
        let (mpath, text) = manifest::read_manifest(dir)?;
        let value: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| manifest_err(&mpath, "(document)", "a JSON object", e.to_string()))?;
        // The schema first, so a focal stack is named as such rather than "missing `pairs`".
        match value.get("schema") {
            None => {}
            Some(serde_json::Value::String(s)) if s == SCHEMA => {}
            Some(serde_json::Value::String(s)) if s == "svaf-replay" => {
                return Err(manifest_err(
                    &mpath,
                    "schema",
                    &format!("\"{SCHEMA}\" (left/right view pairs)"),
                    "\"svaf-replay\": a focal stack of single images, which has no dual-pixel \
                     views (replay it with CDAF)",
                ))
            }
            Some(other) => {
                return Err(manifest_err(
                    &mpath,
                    "schema",
                    &format!("\"{SCHEMA}\""),
                    other,
                ))
            }
        }
        if let Some(v) = value.get("schema_version") {
            if v.as_u64() != Some(1) {
                return Err(manifest_err(&mpath, "schema_version", "1", v));
            }
        }
        let m: DualPixelManifest = serde_json::from_value(value).map_err(|e| {
            manifest_err(
                &mpath,
                "(document)",
                "an object with a `pairs` list of {focus_d, left, right}",
                e.to_string(),
            )
        })?;
        Self::from_manifest(dir, &mpath, &m)
    }

    fn from_manifest(dir: &Path, mpath: &Path, m: &DualPixelManifest) -> Result<Self> {
        if m.pairs.is_empty() {
            return Err(AfError::EmptyReplay {
                path: dir.to_path_buf(),
                got: "a manifest with 0 pairs".into(),
            });
        }
        if m.schema_version != 1 {
            return Err(manifest_err(mpath, "schema_version", "1", m.schema_version));
        }
        if !(m.view_gain.is_finite() && m.view_gain > 0.0 && m.view_gain <= 1.0) {
            return Err(manifest_err(
                mpath,
                "view_gain",
                "a share of the pixel's full scale in (0, 1]",
                m.view_gain,
            ));
        }
        for (i, e) in m.pairs.iter().enumerate() {
            manifest::check_focus(mpath, &format!("pairs[{i}].focus_d"), e.focus_d)?;
        }
        // Check every file before decoding any.
        let mut files: Vec<(String, PathBuf)> = Vec::new();
        for (i, e) in m.pairs.iter().enumerate() {
            files.push((format!("pairs[{i}].left"), dir.join(&e.left)));
            files.push((format!("pairs[{i}].right"), dir.join(&e.right)));
        }
        if let Some(t) = &m.truth_depth {
            files.push(("truth_depth.file".into(), dir.join(&t.file)));
        }
        manifest::check_files(mpath, files.iter().map(|(_, p)| p))?;
        let gain = m.view_gain as f32;
        let mut pairs: Vec<DualPixelPair> = Vec::with_capacity(m.pairs.len());
        for (i, e) in m.pairs.iter().enumerate() {
            let (lp, rp) = (dir.join(&e.left), dir.join(&e.right));
            let mut left = load_linear_grey(&lp)?;
            let mut right = load_linear_grey(&rp)?;
            if left.size() != right.size() {
                return Err(AfError::SizeMismatch {
                    what: format!("pairs[{i}].right {} vs pairs[{i}].left", rp.display()),
                    expected: format!("{}x{} (as {})", left.width, left.height, lp.display()),
                    got: format!("{}x{}", right.width, right.height),
                });
            }
            if let Some(first) = pairs.first() {
                if first.left.size() != left.size() {
                    return Err(AfError::SizeMismatch {
                        what: format!("pairs[{i}].left {} vs pairs[0].left", lp.display()),
                        expected: format!(
                            "{}x{} (as {})",
                            first.left.width,
                            first.left.height,
                            dir.join(&m.pairs[0].left).display()
                        ),
                        got: format!("{}x{}", left.width, left.height),
                    });
                }
            }
            left.data.iter_mut().for_each(|v| *v *= gain);
            right.data.iter_mut().for_each(|v| *v *= gain);
            pairs.push(DualPixelPair {
                focus_d: e.focus_d,
                left,
                right,
            });
        }
        // Stable: equal foci keep the manifest order (the first one wins the nearest search).
        pairs.sort_by(|a, b| a.focus_d.total_cmp(&b.focus_d));
        let (w, h) = pairs[0].left.size();
        let given =
            manifest::check_range(mpath, m.working_range_d, "[lo, hi] dioptres with lo < hi")?;
        let range = match given {
            Some(range) => range,
            None => {
                let (lo, hi) = (pairs[0].focus_d, pairs[pairs.len() - 1].focus_d);
                if !(lo < hi) {
                    return Err(manifest_err(
                        mpath,
                        "working_range_d",
                        "[lo, hi] dioptres (needed when all pairs share one focus)",
                        "absent",
                    ));
                }
                (lo, hi)
            }
        };
        let truth_depth_d = match &m.truth_depth {
            None => None,
            Some(t) => Some(load_truth(dir, mpath, t, (w, h))?),
        };
        Ok(Self {
            pairs,
            truth_depth_d,
            range,
            captures: 0,
        })
    }

    /// Index of the pair nearest `focus_d` (ties to the lower focus).
    pub fn nearest(&self, focus_d: f64) -> usize {
        manifest::nearest(self.pairs.len(), |i| self.pairs[i].focus_d, focus_d)
    }
}

fn load_truth(dir: &Path, mpath: &Path, t: &TruthDepth, size: (usize, usize)) -> Result<GreyImage> {
    if !(t.offset_d.is_finite()) {
        return Err(manifest_err(
            mpath,
            "truth_depth.offset_d",
            "finite dioptres",
            t.offset_d,
        ));
    }
    if !(t.scale_d_per_count.is_finite() && t.scale_d_per_count > 0.0) {
        return Err(manifest_err(
            mpath,
            "truth_depth.scale_d_per_count",
            "a positive finite scale (dioptres per count)",
            t.scale_d_per_count,
        ));
    }
    let p = dir.join(&t.file);
    let img = image::open(&p).map_err(|source| AfError::Image {
        path: p.clone(),
        source,
    })?;
    let dims = (img.width() as usize, img.height() as usize);
    if dims != size {
        return Err(AfError::SizeMismatch {
            what: format!("truth_depth.file {} vs the views", p.display()),
            expected: format!("{}x{}", size.0, size.1),
            got: format!("{}x{}", dims.0, dims.1),
        });
    }
    let counts: Vec<f64> = match img {
        image::DynamicImage::ImageLuma8(g) => g.as_raw().iter().map(|&v| v as f64).collect(),
        image::DynamicImage::ImageLuma16(g) => g.as_raw().iter().map(|&v| v as f64).collect(),
        other => {
            return Err(manifest_err(
                mpath,
                "truth_depth.file",
                "a single-channel 8- or 16-bit image",
                format!("{} ({:?})", p.display(), other.color()),
            ))
        }
    };
    GreyImage::from_vec(
        size.0,
        size.1,
        counts
            .iter()
            .map(|&c| (t.offset_d + c * t.scale_d_per_count) as f32)
            .collect(),
    )
}

impl Camera for DualPixelReplay {
    fn size(&self) -> (usize, usize) {
        self.pairs[0].left.size()
    }

    fn working_range_d(&self) -> (f64, f64) {
        self.range
    }

    fn capture(&mut self, focus_map_d: &GreyImage) -> Result<Capture> {
        let first = &self.pairs[0].left;
        first.check_same_size(focus_map_d, "focus map vs replayed dual-pixel views")?;
        if let Some(v) = focus_map_d.data.iter().find(|v| !v.is_finite()) {
            return Err(out_of_range("focus_map_d", "finite dioptres", v));
        }
        let n = focus_map_d.data.len();
        let (mut left, mut right) = (vec![0.0f32; n], vec![0.0f32; n]);
        let mut realised = vec![0.0f32; n];
        // Cache the nearest index per distinct focus value (maps are piecewise constant).
        let mut last = (f32::NAN, 0usize);
        for (i, &f) in focus_map_d.data.iter().enumerate() {
            if f != last.0 {
                last = (f, self.nearest(f as f64));
            }
            let p = &self.pairs[last.1];
            left[i] = p.left.data[i];
            right[i] = p.right.data[i];
            realised[i] = p.focus_d as f32;
        }
        let image: Vec<f32> = left.iter().zip(&right).map(|(a, b)| a + b).collect();
        let (w, h) = first.size();
        self.captures += 1;
        Ok(Capture {
            image: GreyImage::from_vec(w, h, image)?,
            left: Some(GreyImage::from_vec(w, h, left)?),
            right: Some(GreyImage::from_vec(w, h, right)?),
            realised_focus_d: Some(GreyImage::from_vec(w, h, realised)?),
        })
    }

    fn captures(&self) -> usize {
        self.captures
    }
}

/// How [`write_replay_dual_pixel`] stores the views.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BitDepth {
    /// 8-bit grey PNG.
    Eight,
    /// 16-bit grey PNG.
    Sixteen,
}

/// Write `pairs` (views in capture units: each holds `view_gain = 0.5` of the pixel's full
/// scale, as [`crate::dual_pixel::DualPixelCamera`] returns them) as a replay folder at `dir`,
/// sRGB-encoded grey PNGs at `bits`, with the optional true depth (16-bit PNG, 4 D / 65535 per
/// count from `offset_d = 0`; depths outside 0..4 D are clamped). `dir` must not exist yet; the
/// folder is written to a temporary sibling and renamed. Output is byte-identical for equal
/// input. Errors: [`AfError::Io`] / [`AfError::Image`] naming the path.
pub fn write_replay_dual_pixel(
    dir: &Path,
    pairs: &[DualPixelPair],
    range: Option<(f64, f64)>,
    truth_depth_d: Option<&GreyImage>,
    bits: BitDepth,
) -> Result<()> {
    let view_gain = 0.5f32;
    let tmp = manifest::begin_write(dir)?;
    let res = (|| -> Result<()> {
        let save = |img: &GreyImage, name: &str| -> Result<()> {
            let p = tmp.join(name);
            let code = |x: u32, y: u32| linear_to_srgb(img.get(x as usize, y as usize) / view_gain);
            let (w, h) = (img.width as u32, img.height as u32);
            let r = match bits {
                BitDepth::Eight => image::GrayImage::from_fn(w, h, |x, y| {
                    image::Luma([(code(x, y) * 255.0).round() as u8])
                })
                .save(&p),
                BitDepth::Sixteen => {
                    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(w, h, |x, y| {
                        image::Luma([(code(x, y) * 65535.0).round() as u16])
                    })
                    .save(&p)
                }
            };
            r.map_err(|source| AfError::Image { path: p, source })
        };
        let mut entries = Vec::new();
        for (i, p) in pairs.iter().enumerate() {
            let stem = format!("pair_{i:02}_f{:.2}", p.focus_d);
            let (l, r) = (format!("{stem}_left.png"), format!("{stem}_right.png"));
            save(&p.left, &l)?;
            save(&p.right, &r)?;
            entries.push(DualPixelEntry {
                focus_d: p.focus_d,
                left: l,
                right: r,
            });
        }
        let truth = match truth_depth_d {
            None => None,
            Some(t) => {
                let scale = 4.0 / 65535.0;
                let p = tmp.join("truth_depth.png");
                image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(
                    t.width as u32,
                    t.height as u32,
                    |x, y| {
                        let d = t.get(x as usize, y as usize) as f64;
                        image::Luma([(d / scale).round().clamp(0.0, 65535.0) as u16])
                    },
                )
                .save(&p)
                .map_err(|source| AfError::Image {
                    path: p.clone(),
                    source,
                })?;
                Some(TruthDepth {
                    file: "truth_depth.png".into(),
                    offset_d: 0.0,
                    scale_d_per_count: scale,
                })
            }
        };
        let m = DualPixelManifest {
            schema: default_schema(),
            schema_version: 1,
            working_range_d: range,
            view_gain: view_gain as f64,
            truth_depth: truth,
            pairs: entries,
        };
        let mut text = serde_json::to_string_pretty(&m).expect("manifest json");
        text.push('\n');
        manifest::finish_write(&tmp, dir, &text)
    })();
    if res.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    res
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dual_pixel::DualPixelCamera;
    use crate::geometric_kernel::GeometricKernel;
    use crate::simulator::SimConfig;
    use svaf_calib::calibration::Calibration;
    use svaf_model::OpticsConfig;

    /// Three flat pairs with distinct left/right levels per focus (0, 1, 2 D).
    fn flat_pairs(w: usize, h: usize) -> Vec<DualPixelPair> {
        (0..3)
            .map(|i| DualPixelPair {
                focus_d: i as f64,
                left: GreyImage::filled(w, h, 0.05 + 0.1 * i as f32),
                right: GreyImage::filled(w, h, 0.08 + 0.1 * i as f32),
            })
            .collect()
    }

    fn write(dir: &Path, m: &str) {
        std::fs::write(dir.join("manifest.json"), m).unwrap();
    }

    #[test]
    fn round_trip_of_simulated_pairs_and_nearest_focus() {
        let (w, h) = (48, 32);
        let optics = OpticsConfig::prototype();
        let scene = crate::scenes::step_edge(w, h, 1.0, 3.0, 4);
        let truth = scene.depth_d.clone();
        let mut cam = DualPixelCamera::new(
            scene,
            GeometricKernel::new(optics),
            &Calibration::nominal(optics, 2.0),
            SimConfig {
                noise: None,
                ..SimConfig::default()
            },
        )
        .unwrap();
        let pairs: Vec<DualPixelPair> = [0.0, 1.5, 3.0]
            .iter()
            .map(|&f| {
                let c = cam.capture(&GreyImage::filled(w, h, f as f32)).unwrap();
                DualPixelPair {
                    focus_d: f,
                    left: c.left.unwrap(),
                    right: c.right.unwrap(),
                }
            })
            .collect();
        let t = tempfile::tempdir().unwrap();
        for bits in [BitDepth::Sixteen, BitDepth::Eight] {
            let d = t.path().join(format!("dp{bits:?}"));
            write_replay_dual_pixel(&d, &pairs, Some((0.0, 4.0)), Some(&truth), bits).unwrap();
            let mut rep = DualPixelReplay::open(&d).unwrap();
            assert_eq!(rep.size(), (w, h));
            assert_eq!(rep.working_range_d(), (0.0, 4.0));
            // Views come back at half scale within the quantisation of the sRGB code.
            let tol = if bits == BitDepth::Eight { 4e-3 } else { 1e-4 };
            for (a, b) in rep.pairs.iter().zip(&pairs) {
                assert_eq!(a.focus_d, b.focus_d);
                for (x, y) in a.left.data.iter().zip(&b.left.data) {
                    assert!((x - y).abs() <= tol, "{bits:?}: {x} vs {y}");
                }
                for (x, y) in a.right.data.iter().zip(&b.right.data) {
                    assert!((x - y).abs() <= tol, "{bits:?}: {x} vs {y}");
                }
            }
            let td = rep.truth_depth_d.as_ref().unwrap();
            assert!(crate::metrics::rmse(td, &truth) < 1e-4);
            // Columns < 16 ask for 0.6 D (nearest 0), 16..32 for 2.4 D (nearest 3, not 1.5),
            // the rest for 2.25 D (tie between 1.5 and 3: the lower).
            let map = GreyImage::from_fn(w, h, |x, _| match x {
                0..=15 => 0.6,
                16..=31 => 2.4,
                _ => 2.25,
            });
            let c = rep.capture(&map).unwrap();
            let (l, r) = (c.left.unwrap(), c.right.unwrap());
            for (x, want) in [(3usize, 0usize), (20, 2), (40, 1)] {
                let p = &rep.pairs[want];
                assert_eq!(l.get(x, 5), p.left.get(x, 5));
                assert_eq!(r.get(x, 5), p.right.get(x, 5));
                assert_eq!(c.image.get(x, 5), p.left.get(x, 5) + p.right.get(x, 5));
            }
            assert_eq!(rep.captures(), 1);
            rep.capture(&map).unwrap();
            assert_eq!(rep.captures(), 2);
            // Wrong-size and non-finite maps are refused.
            assert!(matches!(
                rep.capture(&GreyImage::filled(w + 1, h, 1.0)),
                Err(AfError::SizeMismatch { .. })
            ));
            assert!(matches!(
                rep.capture(&GreyImage::filled(w, h, f32::NAN)),
                Err(AfError::OutOfRange { .. })
            ));
        }
    }

    #[test]
    fn committed_sample_opens_with_its_truth() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/replay_dual_pixel");
        let rep = DualPixelReplay::open(&dir).unwrap();
        assert_eq!(rep.size(), (256, 192));
        assert_eq!(rep.working_range_d(), (0.0, 4.0));
        let foci: Vec<f64> = rep.pairs.iter().map(|p| p.focus_d).collect();
        assert_eq!(foci, (0..=8).map(|i| 0.5 * i as f64).collect::<Vec<_>>());
        // The generator's scene: step edge, 0.8 D left of column 128, 3.1 D right of it.
        let want = crate::scenes::step_edge(256, 192, 0.8, 3.1, 5).depth_d;
        let truth = rep.truth_depth_d.as_ref().unwrap();
        assert!(crate::metrics::rmse(truth, &want) < 1e-4);
        // Views hold half the light: within [0, 0.5], image mean near the texture's.
        for p in &rep.pairs {
            for v in p.left.data.iter().chain(&p.right.data) {
                assert!((0.0..=0.5).contains(v), "{v}");
            }
            let mean = (p.left.mean() + p.right.mean()) as f32;
            let tex = crate::scenes::step_edge(256, 192, 0.8, 3.1, 5)
                .texture
                .mean() as f32;
            assert!((mean - tex).abs() < 0.05, "{mean} vs {tex}");
        }
    }

    #[test]
    fn writing_is_byte_identical() {
        let t = tempfile::tempdir().unwrap();
        let p = flat_pairs(8, 6);
        let truth = GreyImage::filled(8, 6, 1.25);
        for n in ["a", "b"] {
            write_replay_dual_pixel(&t.path().join(n), &p, None, Some(&truth), BitDepth::Eight)
                .unwrap();
        }
        for f in ["manifest.json", "pair_01_f1.00_left.png", "truth_depth.png"] {
            assert_eq!(
                std::fs::read(t.path().join("a").join(f)).unwrap(),
                std::fs::read(t.path().join("b").join(f)).unwrap(),
                "{f}"
            );
        }
        // The existing folder is not overwritten.
        assert!(matches!(
            write_replay_dual_pixel(&t.path().join("a"), &p, None, None, BitDepth::Eight),
            Err(AfError::Io { .. })
        ));
        // Default range is the span of the foci; RGB views are read as their luma.
        let d = t.path().join("a");
        let rgb = image::RgbImage::from_pixel(8, 6, image::Rgb([200, 100, 50]));
        rgb.save(d.join("pair_00_f0.00_left.png")).unwrap();
        let rep = DualPixelReplay::open(&d).unwrap();
        assert_eq!(rep.working_range_d(), (0.0, 2.0));
        let want = 0.5 * crate::image::rgb_to_linear_grey(&rgb).get(0, 0);
        assert!((rep.pairs[0].left.get(3, 3) - want).abs() < 1e-6);
    }

    #[test]
    fn bad_folders_are_clear_errors() {
        let t = tempfile::tempdir().unwrap();
        let root = t.path();
        // Not a folder.
        let e = DualPixelReplay::open(&root.join("nope")).unwrap_err();
        assert!(matches!(e, AfError::Io { .. }), "{e}");
        // No manifest.
        let e = DualPixelReplay::open(root).unwrap_err();
        assert!(matches!(e, AfError::EmptyReplay { .. }), "{e}");
        // Malformed JSON, no pairs, zero pairs.
        write(root, "{");
        let e = DualPixelReplay::open(root).unwrap_err();
        assert!(matches!(e, AfError::Manifest { .. }), "{e}");
        write(root, r#"{"working_range_d": [0, 4]}"#);
        let e = DualPixelReplay::open(root).unwrap_err();
        assert!(
            matches!(e, AfError::Manifest { .. }) && e.to_string().contains("pairs"),
            "{e}"
        );
        write(root, r#"{"pairs": []}"#);
        let e = DualPixelReplay::open(root).unwrap_err();
        assert!(matches!(e, AfError::EmptyReplay { .. }), "{e}");
        // A focal-stack manifest is named as such.
        write(
            root,
            r#"{"schema": "svaf-replay", "captures": [{"file": "a.png", "focus_d": 1}]}"#,
        );
        let e = DualPixelReplay::open(root).unwrap_err();
        assert!(
            matches!(&e, AfError::Manifest { field, .. } if field == "schema")
                && e.to_string().contains("focal stack"),
            "{e}"
        );
        write(root, r#"{"schema": "other", "pairs": []}"#);
        let e = DualPixelReplay::open(root).unwrap_err();
        assert!(
            matches!(&e, AfError::Manifest { field, .. } if field == "schema"),
            "{e}"
        );
        // Missing files name the file.
        let d = root.join("ok");
        write_replay_dual_pixel(&d, &flat_pairs(8, 6), None, None, BitDepth::Eight).unwrap();
        let good = std::fs::read_to_string(d.join("manifest.json")).unwrap();
        let m: DualPixelManifest = serde_json::from_str(&good).unwrap();
        let edit = |f: &dyn Fn(&mut DualPixelManifest)| {
            let mut m = m.clone();
            f(&mut m);
            write(&d, &serde_json::to_string(&m).unwrap());
            DualPixelReplay::open(&d).unwrap_err()
        };
        let e = edit(&|m| m.pairs[1].right = "gone.png".into());
        assert!(
            matches!(e, AfError::MissingFile { .. }) && e.to_string().contains("gone.png"),
            "{e}"
        );
        let e = edit(&|m| {
            m.truth_depth = Some(TruthDepth {
                file: "no_truth.png".into(),
                offset_d: 0.0,
                scale_d_per_count: 1e-3,
            })
        });
        assert!(e.to_string().contains("no_truth.png"), "{e}");
        // Bad fields name the field.
        let field_of = |e: AfError| match e {
            AfError::Manifest { field, .. } => field,
            other => panic!("expected a manifest error, got {other}"),
        };
        assert_eq!(
            field_of(edit(&|m| m.working_range_d = Some((3.0, 1.0)))),
            "working_range_d"
        );
        assert_eq!(field_of(edit(&|m| m.view_gain = 0.0)), "view_gain");
        assert_eq!(field_of(edit(&|m| m.schema_version = 2)), "schema_version");
        write(
            &d,
            &good.replacen("\"focus_d\": 1.0", "\"focus_d\": \"near\"", 1),
        );
        assert!(matches!(
            DualPixelReplay::open(&d).unwrap_err(),
            AfError::Manifest { .. }
        ));
        // One focus and no range: the range is needed.
        assert_eq!(
            field_of(edit(&|m| {
                m.pairs.truncate(1);
                m.working_range_d = None;
            })),
            "working_range_d"
        );
        // Size mismatch: right vs left of one pair, and a pair vs the first.
        write(&d, &good);
        let small = image::GrayImage::from_pixel(7, 6, image::Luma([90]));
        small.save(d.join("pair_01_f1.00_right.png")).unwrap();
        let e = DualPixelReplay::open(&d).unwrap_err();
        assert!(
            matches!(&e, AfError::SizeMismatch { what, .. }
                if what.contains("pairs[1].right") && what.contains("pair_01_f1.00_right.png")),
            "{e}"
        );
        small.save(d.join("pair_01_f1.00_left.png")).unwrap();
        let e = DualPixelReplay::open(&d).unwrap_err();
        assert!(
            matches!(&e, AfError::SizeMismatch { what, .. }
                if what.contains("pairs[1].left") && what.contains("pairs[0].left")),
            "{e}"
        );
        // Undecodable image.
        std::fs::write(d.join("pair_01_f1.00_left.png"), b"not a png").unwrap();
        let e = DualPixelReplay::open(&d).unwrap_err();
        assert!(
            matches!(&e, AfError::Image { path, .. } if path.ends_with("pair_01_f1.00_left.png")),
            "{e}"
        );
        // Truth: wrong size, wrong type, bad scale.
        let d2 = root.join("ok2");
        let truth = GreyImage::filled(8, 6, 1.0);
        write_replay_dual_pixel(&d2, &flat_pairs(8, 6), None, Some(&truth), BitDepth::Eight)
            .unwrap();
        image::GrayImage::from_pixel(8, 5, image::Luma([9]))
            .save(d2.join("truth_depth.png"))
            .unwrap();
        let e = DualPixelReplay::open(&d2).unwrap_err();
        assert!(
            matches!(&e, AfError::SizeMismatch { what, .. } if what.contains("truth_depth")),
            "{e}"
        );
        image::RgbImage::from_pixel(8, 6, image::Rgb([9, 9, 9]))
            .save(d2.join("truth_depth.png"))
            .unwrap();
        let e = DualPixelReplay::open(&d2).unwrap_err();
        assert!(
            matches!(&e, AfError::Manifest { field, .. } if field == "truth_depth.file"),
            "{e}"
        );
        let text = std::fs::read_to_string(d2.join("manifest.json")).unwrap();
        let mut m2: DualPixelManifest = serde_json::from_str(&text).unwrap();
        m2.truth_depth.as_mut().unwrap().scale_d_per_count = -1.0;
        write(&d2, &serde_json::to_string(&m2).unwrap());
        let e = DualPixelReplay::open(&d2).unwrap_err();
        assert!(
            matches!(&e, AfError::Manifest { field, .. } if field == "truth_depth.scale_d_per_count"),
            "{e}"
        );
    }
}
