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
//!   "pairs": [ {"focus_d": 0.5, "left": "f0.50_left.png", "right": "f0.50_right.png"},
//!              {"focus_d": 1.0, "polarisation": "f1.00_raw.tif", "page": 0} ] }
//! ```
//! * `pairs` (required, at least one): each pair is one dual-pixel exposure taken with one
//!   uniform focus `focus_d` (dioptres) over the whole field; `left` sees the half pupil
//!   `x < 0`, `right` the half `x > 0` (the sign convention of [`crate::pdaf`]: the right view
//!   moves by `+g (D - F)` px relative to the left one). File names are relative to `DIR`.
//!   Instead of `left` and `right`, a pair may name one split-polarisation frame
//!   `polarisation` holding both views (see [`polarisation`]). `page` (0-based) picks the page
//!   of multi-page TIFFs, for every file of the pair.
//! * Images: read by [`svaf_calib::frames`] (PNG, JPEG, TIFF 8/16/32-bit or float, `.npy`; grey
//!   or RGB, reduced to Rec. 709 luma after linearisation). Each file holds its view at the
//!   photodiode's own full scale (1 = a saturated sub-pixel). All views must have one size.
//! * `bit_depth` (1..=32; default the file's container), `alignment` (`"lsb"` default |
//!   `"msb"`, needs `bit_depth`), `black_level` (ADU after alignment, below full scale; needs
//!   `"linear"`), `encoding` (`"srgb"` default | `"linear"`): how samples become intensity
//!   ([`crate::replay_frames`]). A sample above `2^bit_depth - 1` is refused, never masked.
//! * `polarisation` (optional): the layout of the `polarisation` frames and which angles are
//!   the views ([`polarisation::Polarisation`]; default a 2 x 2 mosaic `[[90, 45], [135, 0]]`,
//!   90 degrees the left view, 0 the right).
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
//! * Unknown keys are refused, naming the key (e.g. `pairs[3].pgae`).
//!
//! # Behaviour
//! A request for a focus map returns, per pixel, that pixel of the pair whose focus is nearest
//! the requested one (ties to the lower focus), for both views: the best a set of uniform-focus
//! exposures can do for a spatially-varying focus. Every request counts as one capture.
//!
//! # Errors
//! Reported at [`DualPixelReplay::open`], before anything is captured: a missing folder
//! ([`AfError::Io`]); no manifest or no pairs ([`AfError::EmptyReplay`]); malformed JSON, a
//! wrong schema, an unknown key, a non-finite focus, a bad range, gain, frame key or truth scale,
//! a sample above the declared bit depth ([`AfError::Manifest`], naming the field, e.g.
//! `pairs[2].focus_d`); a named file that does not exist ([`AfError::MissingFile`]); an
//! undecodable image or a page out of range ([`AfError::Frame`], [`AfError::Image`]); views of
//! different
//! sizes, left against right or a pair against the first, or a truth of another size
//! ([`AfError::SizeMismatch`], naming both files and fields).

use crate::camera::{Camera, Capture};
use crate::error::{out_of_range, AfError, Result};
use crate::image::{linear_to_srgb, GreyImage};
use crate::replay_frames::{self as rf, FrameFormat};
use crate::replay_manifest::{self as manifest, manifest_err};
use polarisation::Polarisation;

pub mod polarisation;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The manifest's schema name.
pub const SCHEMA: &str = "svaf-replay-dual-pixel";

/// One manifest pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DualPixelEntry {
    /// Uniform focus of this exposure, dioptres.
    pub focus_d: f64,
    /// Left view (half pupil x < 0), file name relative to the folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left: Option<String>,
    /// Right view (half pupil x > 0), file name relative to the folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right: Option<String>,
    /// A split-polarisation frame holding both views, instead of `left` and `right`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polarisation: Option<String>,
    /// Page of multi-page TIFFs (0-based).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub page: Option<u32>,
}

/// Where the true depth is and how its counts map to dioptres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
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
    /// Layout of split-polarisation frames (checked by [`Polarisation`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polarisation: Option<serde_json::Value>,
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
        let (fmt, pol) = check_keys(&mpath, &value)?;
        let m: DualPixelManifest = serde_json::from_value(value).map_err(|e| {
            manifest_err(
                &mpath,
                "(document)",
                "an object with a `pairs` list of {focus_d, left, right}",
                e.to_string(),
            )
        })?;
        Self::from_manifest(dir, &mpath, &m, &fmt, &pol)
    }

    fn from_manifest(
        dir: &Path,
        mpath: &Path,
        m: &DualPixelManifest,
        fmt: &FrameFormat,
        pol: &Polarisation,
    ) -> Result<Self> {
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
        let mut files: Vec<PathBuf> = Vec::new();
        for (i, e) in m.pairs.iter().enumerate() {
            match (&e.left, &e.right, &e.polarisation) {
                (Some(l), Some(r), None) => files.extend([dir.join(l), dir.join(r)]),
                (None, None, Some(p)) => files.push(dir.join(p)),
                _ => {
                    return Err(manifest_err(
                        mpath,
                        &format!("pairs[{i}]"),
                        "either `left` and `right`, or `polarisation`",
                        format!(
                            "left {}, right {}, polarisation {}",
                            given(&e.left),
                            given(&e.right),
                            given(&e.polarisation)
                        ),
                    ))
                }
            }
        }
        if let Some(t) = &m.truth_depth {
            files.push(dir.join(&t.file));
        }
        manifest::check_files(mpath, &files)?;
        let gain = m.view_gain as f32;
        let mut pairs: Vec<DualPixelPair> = Vec::with_capacity(m.pairs.len());
        for (i, e) in m.pairs.iter().enumerate() {
            let (mut left, mut right, lp, rp) = read_views(dir, mpath, i, e, fmt, pol)?;
            if left.size() != right.size() {
                return Err(AfError::SizeMismatch {
                    what: format!("pairs[{i}].right {rp} vs pairs[{i}].left"),
                    expected: format!("{}x{} (as {lp})", left.width, left.height),
                    got: format!("{}x{}", right.width, right.height),
                });
            }
            if let Some(first) = pairs.first() {
                if first.left.size() != left.size() {
                    return Err(AfError::SizeMismatch {
                        what: format!("pairs[{i}].left {lp} vs pairs[0].left"),
                        expected: format!("{}x{}", first.left.width, first.left.height),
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

/// `"given"` or `"absent"`, for an error message.
fn given(v: &Option<String>) -> &'static str {
    if v.is_some() {
        "given"
    } else {
        "absent"
    }
}

/// The manifest's keys: unknown ones refused (top level, `pairs[i]`, `truth_depth`), the frame
/// keys and the polarisation section checked.
fn check_keys(mpath: &Path, value: &serde_json::Value) -> Result<(FrameFormat, Polarisation)> {
    let top = [
        "schema",
        "schema_version",
        "working_range_d",
        "view_gain",
        "truth_depth",
        "pairs",
        "polarisation",
    ];
    let allowed: Vec<&str> = top.iter().chain(&rf::FORMAT_KEYS).copied().collect();
    rf::check_keys(mpath, value, "", &allowed)?;
    if let Some(t) = value.get("truth_depth") {
        let keys = ["file", "offset_d", "scale_d_per_count"];
        rf::check_keys(mpath, t, "truth_depth.", &keys)?;
    }
    if let Some(serde_json::Value::Array(pairs)) = value.get("pairs") {
        let keys = ["focus_d", "left", "right", "polarisation", "page"];
        for (i, p) in pairs.iter().enumerate() {
            rf::check_keys(mpath, p, &format!("pairs[{i}]."), &keys)?;
            if let serde_json::Value::Object(o) = p {
                rf::uint_key(mpath, o, "page", &format!("pairs[{i}].page"), 0, 99_999)?;
            }
        }
    }
    let fmt = match value {
        serde_json::Value::Object(o) => FrameFormat::from_manifest(mpath, o)?,
        _ => FrameFormat::default(),
    };
    let pol = match value.get("polarisation") {
        Some(v) => Polarisation::from_value(mpath, v)?,
        None => Polarisation::default(),
    };
    Ok((fmt, pol))
}

/// Pair `i`'s left and right views (file units) and the paths they came from, for messages.
fn read_views(
    dir: &Path,
    mpath: &Path,
    i: usize,
    e: &DualPixelEntry,
    fmt: &FrameFormat,
    pol: &Polarisation,
) -> Result<(GreyImage, GreyImage, String, String)> {
    if let Some(f) = &e.polarisation {
        let p = dir.join(f);
        let prefix = format!("pairs[{i}].");
        let field = format!("{prefix}polarisation");
        let frame = rf::read_linear(mpath, (&prefix, "polarisation"), &p, e.page, fmt)?;
        let (l, r) = pol.split(mpath, &field, &p, &frame)?;
        let name = p.display().to_string();
        return Ok((l, r, name.clone(), name));
    }
    let (l, r) = (e.left.as_deref(), e.right.as_deref());
    let (lp, rp) = (dir.join(l.unwrap_or("")), dir.join(r.unwrap_or("")));
    let prefix = format!("pairs[{i}].");
    let left = rf::read_linear(mpath, (&prefix, "left"), &lp, e.page, fmt)?.luma();
    let right = rf::read_linear(mpath, (&prefix, "right"), &rp, e.page, fmt)?.luma();
    Ok((
        left,
        right,
        lp.display().to_string(),
        rp.display().to_string(),
    ))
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
                left: Some(l),
                right: Some(r),
                polarisation: None,
                page: None,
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
            bit_depth: None,
            alignment: None,
            black_level: None,
            encoding: None,
            polarisation: None,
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
mod tests;
