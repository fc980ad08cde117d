//! Split-polarisation captures: one frame holding four polarisation channels (0, 45, 90 and
//! 135 degrees), two of which are the half-pupil views of a split-polarisation aperture.
//!
//! Layouts (the manifest's `polarisation.layout`):
//! * `"mosaic"` (default; the prototype's 2448 x 2048 polarisation sensor): the raw
//!   single-channel sensor frame, each 2 x 2 super-pixel holding the four angles as
//!   `mosaic_deg` (rows top to bottom, columns left to right; default `[[90, 45], [135, 0]]`,
//!   the Sony Polarsens IMX250MZR order). A view is one angle's pixel of every super-pixel:
//!   `(W/2) x (H/2)`, `view(x, y) = frame(2x + dx, 2y + dy)`. The views' pixels sit up to one
//!   sensor pixel apart inside the super-pixel; that constant offset is a disparity offset the
//!   calibration absorbs, and is not interpolated away.
//! * `"channels"`: four samples per pixel in the order 0, 45, 90, 135 degrees (a demosaicked
//!   `PolarizedAngles_0d_45d_90d_135d` frame saved as a 4-sample TIFF or PNG).
//!
//! `left_deg` (default 90) and `right_deg` (default 0) name the views: `left` the half pupil
//! `x < 0`, `right` the half `x > 0`, as for the `left`/`right` files of a pair.

use crate::error::Result;
use crate::image::GreyImage;
use crate::replay_frames::{check_keys, name_key, LinearFrame};
use crate::replay_manifest::manifest_err;
use serde_json::Value;
use std::path::Path;

/// The four polarisation angles, degrees, in the `"channels"` order.
pub const ANGLES_DEG: [u32; 4] = [0, 45, 90, 135];

/// How the four channels are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// 2 x 2 super-pixels of one single-channel frame.
    Mosaic,
    /// Four samples per pixel, 0/45/90/135 degrees.
    Channels,
}

/// A checked `polarisation` section (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Polarisation {
    /// Channel layout.
    pub layout: Layout,
    /// Angle of each super-pixel position, `[row][col]` (mosaic only).
    pub mosaic_deg: [[u32; 2]; 2],
    /// Angle of the left view (half pupil `x < 0`).
    pub left_deg: u32,
    /// Angle of the right view.
    pub right_deg: u32,
}

impl Default for Polarisation {
    fn default() -> Self {
        Self {
            layout: Layout::Mosaic,
            mosaic_deg: [[90, 45], [135, 0]],
            left_deg: 90,
            right_deg: 0,
        }
    }
}

fn angle(mpath: &Path, field: &str, v: &Value) -> Result<u32> {
    v.as_u64()
        .map(|a| a as u32)
        .filter(|a| ANGLES_DEG.contains(a))
        .ok_or_else(|| manifest_err(mpath, field, "one of 0, 45, 90, 135 (degrees)", v))
}

impl Polarisation {
    /// The manifest's `polarisation` object, every key checked and named on error.
    pub(crate) fn from_value(mpath: &Path, v: &Value) -> Result<Self> {
        let keys = ["layout", "mosaic_deg", "left_deg", "right_deg"];
        check_keys(mpath, v, "polarisation.", &keys)?;
        let Value::Object(o) = v else {
            return Err(manifest_err(
                mpath,
                "polarisation",
                "an object {layout, mosaic_deg, left_deg, right_deg}",
                v,
            ));
        };
        let mut p = Self::default();
        let names = ["mosaic", "channels"];
        if let Some("channels") = name_key(mpath, o, "layout", "polarisation.layout", &names)? {
            p.layout = Layout::Channels;
        }
        if let Some(m) = o.get("mosaic_deg") {
            let bad = || {
                manifest_err(
                    mpath,
                    "polarisation.mosaic_deg",
                    "[[a, b], [c, d]]: the four angles 0, 45, 90, 135 each once",
                    m,
                )
            };
            let rows = m.as_array().filter(|r| r.len() == 2).ok_or_else(bad)?;
            let mut seen = Vec::new();
            for (r, row) in rows.iter().enumerate() {
                let cols = row.as_array().filter(|c| c.len() == 2).ok_or_else(bad)?;
                for (c, a) in cols.iter().enumerate() {
                    let a = angle(mpath, &format!("polarisation.mosaic_deg[{r}][{c}]"), a)?;
                    p.mosaic_deg[r][c] = a;
                    seen.push(a);
                }
            }
            seen.sort_unstable();
            if seen != ANGLES_DEG {
                return Err(bad());
            }
        }
        if let Some(a) = o.get("left_deg") {
            p.left_deg = angle(mpath, "polarisation.left_deg", a)?;
        }
        if let Some(a) = o.get("right_deg") {
            p.right_deg = angle(mpath, "polarisation.right_deg", a)?;
        }
        if p.left_deg == p.right_deg {
            return Err(manifest_err(
                mpath,
                "polarisation.right_deg",
                &format!("an angle other than left_deg = {}", p.left_deg),
                p.right_deg,
            ));
        }
        Ok(p)
    }

    /// The left and right views of `frame` (read from `path`, named at `field`).
    ///
    /// Errors: a manifest error at `field` for a frame of the wrong shape (a mosaic with colour
    /// channels or an odd size, a `"channels"` frame without four samples per pixel).
    pub(crate) fn split(
        &self,
        mpath: &Path,
        field: &str,
        path: &Path,
        frame: &LinearFrame,
    ) -> Result<(GreyImage, GreyImage)> {
        let (w, h, c) = (frame.width, frame.height, frame.channels);
        match self.layout {
            Layout::Mosaic => {
                if c != 1 || w % 2 != 0 || h % 2 != 0 || w < 2 || h < 2 {
                    return Err(manifest_err(
                        mpath,
                        field,
                        "a single-channel mosaic of even width and height (polarisation.layout = \"mosaic\")",
                        format!("{w}x{h} with {c} sample(s) per pixel in {}", path.display()),
                    ));
                }
                let view = |deg: u32| {
                    let (mut dy, mut dx) = (0, 0);
                    for (r, row) in self.mosaic_deg.iter().enumerate() {
                        for (col, &a) in row.iter().enumerate() {
                            if a == deg {
                                (dy, dx) = (r, col);
                            }
                        }
                    }
                    GreyImage::from_fn(w / 2, h / 2, |x, y| {
                        frame.samples[(2 * y + dy) * w + 2 * x + dx]
                    })
                };
                Ok((view(self.left_deg), view(self.right_deg)))
            }
            Layout::Channels => {
                if c != 4 {
                    return Err(manifest_err(
                        mpath,
                        field,
                        "four samples per pixel, 0/45/90/135 degrees (polarisation.layout = \"channels\")",
                        format!("{c} sample(s) per pixel in {}", path.display()),
                    ));
                }
                let view = |deg: u32| {
                    let k = ANGLES_DEG.iter().position(|&a| a == deg).unwrap_or(0);
                    GreyImage::from_fn(w, h, |x, y| frame.samples[(y * w + x) * 4 + k])
                };
                Ok((view(self.left_deg), view(self.right_deg)))
            }
        }
    }
}
