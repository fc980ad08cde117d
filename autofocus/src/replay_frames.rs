//! How the replay cameras ([`crate::replay`], [`crate::replay_dual_pixel`]) read their frames:
//! the manifest keys that say how a file's samples become linear intensity, their checks, and
//! the reader (through [`svaf_calib::frames`]: PNG, JPEG, TIFF 8/16/32-bit integer or float,
//! multi-page, NumPy `.npy`).
//!
//! A sample `v` (ADU, after the alignment shift) becomes `u = max(0, (v - black_level) /
//! (full - black_level))` with `full = 2^bit_depth - 1` (float samples: `full = 1`), then
//! `srgb_to_linear(u)` for `encoding = "srgb"` or `u` for `"linear"`; RGB frames are reduced to
//! Rec. 709 luma after that linearisation. A sample above `full` is refused, never masked.

use crate::error::{AfError, Result};
use crate::image::{srgb_to_linear, GreyImage};
use crate::replay_manifest::manifest_err;
use serde_json::{Map, Value};
use std::path::Path;
use svaf_calib::frames::{self, Alignment, FrameRead};
use svaf_calib::io::IoError;

/// How a file's values encode intensity.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Encoding {
    /// The sRGB transfer curve (what a camera's JPEG/PNG output holds).
    #[default]
    Srgb,
    /// Proportional to the light (raw sensor data).
    Linear,
}

/// The checked frame keys of a replay manifest (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameFormat {
    /// Significant bits of integer data; `None`: the file's container width (8 or 16).
    pub bit_depth: Option<u32>,
    /// Where those bits sit in the container.
    pub alignment: Alignment,
    /// The value of no light, in ADU after alignment (float data: in the file's units).
    pub black_level: f64,
    /// Transfer curve of the values.
    pub encoding: Encoding,
}

impl Default for FrameFormat {
    fn default() -> Self {
        Self {
            bit_depth: None,
            alignment: Alignment::Lsb,
            black_level: 0.0,
            encoding: Encoding::Srgb,
        }
    }
}

/// The top-level keys [`FrameFormat::from_manifest`] reads.
pub(crate) const FORMAT_KEYS: [&str; 4] = ["bit_depth", "alignment", "black_level", "encoding"];

/// Every key of the JSON object `obj` (at `prefix`, e.g. `"pairs[2]."`) is one of `allowed`;
/// else a manifest error naming the first unknown key.
pub(crate) fn check_keys(mpath: &Path, obj: &Value, prefix: &str, allowed: &[&str]) -> Result<()> {
    if let Value::Object(m) = obj {
        if let Some(k) = m.keys().find(|k| !allowed.contains(&k.as_str())) {
            return Err(manifest_err(
                mpath,
                &format!("{prefix}{k}"),
                &format!("one of the keys {}", allowed.join(", ")),
                "an unknown key",
            ));
        }
    }
    Ok(())
}

/// An optional integer key `field` of `obj` in `lo..=hi`; a manifest error naming `field`
/// for anything else (a fraction, a string, out of range).
pub(crate) fn uint_key(
    mpath: &Path,
    obj: &Map<String, Value>,
    key: &str,
    field: &str,
    lo: u64,
    hi: u64,
) -> Result<Option<u32>> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => match v.as_u64().filter(|n| (lo..=hi).contains(n)) {
            Some(n) => Ok(Some(n as u32)),
            None => Err(manifest_err(
                mpath,
                field,
                &format!("an integer in {lo}..={hi}"),
                v,
            )),
        },
    }
}

/// An optional string key of `obj` that must be one of `names`.
pub(crate) fn name_key<'a>(
    mpath: &Path,
    obj: &'a Map<String, Value>,
    key: &str,
    field: &str,
    names: &[&str],
) -> Result<Option<&'a str>> {
    match obj.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::String(s)) if names.contains(&s.as_str()) => Ok(Some(s.as_str())),
        Some(v) => {
            let quoted: Vec<String> = names.iter().map(|n| format!("\"{n}\"")).collect();
            Err(manifest_err(mpath, field, &quoted.join(" or "), v))
        }
    }
}

impl FrameFormat {
    /// The frame keys of the manifest object `obj`, range-checked: `bit_depth` an integer in
    /// 1..=32, `alignment` `"lsb"` or `"msb"` (`"msb"` needs `bit_depth`), `encoding` `"srgb"`
    /// or `"linear"`, `black_level` finite in `[0, 2^bit_depth - 1)` (needs `encoding =
    /// "linear"`: a transfer curve has no offset).
    pub(crate) fn from_manifest(mpath: &Path, obj: &Map<String, Value>) -> Result<Self> {
        let bit_depth = uint_key(mpath, obj, "bit_depth", "bit_depth", 1, 32)?;
        let alignment = match name_key(mpath, obj, "alignment", "alignment", &["lsb", "msb"])? {
            Some("msb") => Alignment::Msb,
            _ => Alignment::Lsb,
        };
        if alignment == Alignment::Msb && bit_depth.is_none() {
            return Err(manifest_err(
                mpath,
                "bit_depth",
                "the significant bits (1..=32), which `alignment = \"msb\"` needs",
                "absent",
            ));
        }
        let encoding = match name_key(mpath, obj, "encoding", "encoding", &["srgb", "linear"])? {
            Some("linear") => Encoding::Linear,
            _ => Encoding::Srgb,
        };
        let black_level = match obj.get("black_level") {
            None | Some(Value::Null) => 0.0,
            Some(v) => {
                let full = bit_depth.map(|b| ((1u64 << b) - 1) as f64);
                let b = v
                    .as_f64()
                    .filter(|b| b.is_finite() && *b >= 0.0 && full.is_none_or(|f| *b < f));
                let Some(b) = b else {
                    let range = match full {
                        Some(f) => format!("[0, {f}) ADU (bit_depth = {})", bit_depth.unwrap_or(0)),
                        None => "a finite level >= 0 in the file's units".into(),
                    };
                    return Err(manifest_err(mpath, "black_level", &range, v));
                };
                if b > 0.0 && encoding != Encoding::Linear {
                    return Err(manifest_err(
                        mpath,
                        "black_level",
                        "0 unless `encoding = \"linear\"` (an sRGB curve has no offset)",
                        b,
                    ));
                }
                b
            }
        };
        Ok(Self {
            bit_depth,
            alignment,
            black_level,
            encoding,
        })
    }
}

/// A frame's samples as linear intensity (1 = full scale), channels kept.
#[derive(Debug, Clone)]
pub(crate) struct LinearFrame {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    /// `height * width * channels`, interleaved.
    pub samples: Vec<f32>,
}

impl LinearFrame {
    /// Rec. 709 luma of the linear channels (grey: channel 0; alpha is ignored).
    pub(crate) fn luma(&self) -> GreyImage {
        let c = self.channels;
        let data = self
            .samples
            .chunks_exact(c)
            .map(|p| match c {
                1 | 2 => p[0],
                _ => 0.2126 * p[0] + 0.7152 * p[1] + 0.0722 * p[2],
            })
            .collect();
        GreyImage {
            width: self.width,
            height: self.height,
            data,
        }
    }
}

/// Read `path` (named by the manifest `mpath` at key `prefix` + `key`, e.g. `captures[2].` +
/// `file`; TIFF `page`) as linear samples.
///
/// Errors: [`AfError::Frame`] from the reader (format, page out of range, a multi-page TIFF
/// without a page, then named at `prefix` + `page`); [`AfError::Manifest`] at the key for a value above the declared full scale
/// or a non-finite one, and at `bit_depth` for `"msb"` data in a narrower container.
pub(crate) fn read_linear(
    mpath: &Path,
    (prefix, key): (&str, &str),
    path: &Path,
    page: Option<u32>,
    fmt: &FrameFormat,
) -> Result<LinearFrame> {
    let field = &format!("{prefix}{key}");
    let how = FrameRead {
        page,
        bit_depth: fmt.bit_depth.unwrap_or(32),
        alignment: fmt.alignment,
        ..FrameRead::default()
    };
    let raw = frames::read_frame_raw(path, &how).map_err(|source| {
        // A page out of range or missing is the capture's `page` key's fault.
        let is_page = matches!(&source, IoError::Invalid { what, .. } if what == "page");
        AfError::Frame {
            manifest: mpath.to_path_buf(),
            field: if is_page {
                format!("{prefix}page")
            } else {
                field.clone()
            },
            source: Box::new(source),
        }
    })?;
    let full = match (raw.container_bits, fmt.bit_depth) {
        (None, _) => 1.0,
        (Some(c), Some(b)) if fmt.alignment == Alignment::Msb && b > c => {
            return Err(manifest_err(
                mpath,
                "bit_depth",
                &format!(
                    "at most the {c}-bit container of {} for `alignment = \"msb\"`",
                    path.display()
                ),
                b,
            ))
        }
        (Some(c), b) => ((1u64 << b.unwrap_or(c)) - 1) as f64,
    };
    check_values(mpath, field, path, &raw.samples, full, fmt)?;
    let black = fmt.black_level;
    if black >= full {
        return Err(manifest_err(
            mpath,
            "black_level",
            &format!("a level below the full scale {full} of {}", path.display()),
            black,
        ));
    }
    let scale = 1.0 / (full - black);
    let srgb = fmt.encoding == Encoding::Srgb;
    let samples = raw
        .samples
        .iter()
        .map(|&v| {
            let u = (((v - black) * scale).max(0.0)) as f32;
            if srgb {
                srgb_to_linear(u)
            } else {
                u
            }
        })
        .collect();
    Ok(LinearFrame {
        width: raw.cols,
        height: raw.rows,
        channels: raw.channels,
        samples,
    })
}

/// Refuse a non-finite sample or one above `full`, naming the declared format.
fn check_values(
    mpath: &Path,
    field: &str,
    path: &Path,
    samples: &[f64],
    full: f64,
    fmt: &FrameFormat,
) -> Result<()> {
    let mut hi = f64::NEG_INFINITY;
    for &v in samples {
        if !v.is_finite() {
            return Err(manifest_err(
                mpath,
                field,
                "finite sample values",
                format!("{v} in {}", path.display()),
            ));
        }
        hi = hi.max(v);
    }
    if hi <= full * (1.0 + 1e-6) {
        return Ok(());
    }
    let declared = match fmt.bit_depth {
        Some(b) => format!(
            "bit_depth = {b}, alignment = \"{}\"",
            if fmt.alignment == Alignment::Msb {
                "msb"
            } else {
                "lsb"
            }
        ),
        None if full == 1.0 => "float samples, 1 = full scale".into(),
        None => "no bit_depth: the file's container".into(),
    };
    let hint = if fmt.bit_depth.is_some_and(|b| b < 16)
        && fmt.alignment == Alignment::Lsb
        && hi <= 65535.0
    {
        " (the data look MSB-aligned in a 16-bit container: set alignment = \"msb\", or raise bit_depth)"
    } else {
        ""
    };
    Err(manifest_err(
        mpath,
        field,
        &format!("sample values in 0..={full} ({declared})"),
        format!("values up to {hi} in {}{hint}", path.display()),
    ))
}
