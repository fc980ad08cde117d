//! Freeform depth of field: camera-space focus maps (dioptres) for the pattern generator.
//!
//! # Design notes
//! Every function returns a [`FocusMap`] in camera pixels `(x, y) = (col, row)`, dioptres; the
//! pattern generator ([`crate::pattern`]) then warps it to the SLM, clips it to the working range
//! and turns it into ramps. Depth maps are dioptres too (`1 / distance`); NaN means "unknown" and
//! is passed through (the generator counts it or, with `strict`, refuses it).
//!
//! - **All in focus**: the focus map is the depth map.
//! - **Tilt-shift**: a focal *plane* in (x, y, dioptre) space, `D = d0 + gx (x - cx) + gy (y - cy)`,
//!   e.g. through three chosen scene points ([`FocalPlane::through`]).
//! - **Selective focus**: chosen pixels sharp (focus = depth), the others defocused by a chosen
//!   amount in dioptres (towards whichever side stays inside the working range).
//! - **Thin structures**: pixels of a thin occluder (a wire mesh) and a margin of `radius_px` around
//!   them get the focus of the *background* behind them (the farthest, i.e. smallest-dioptre,
//!   unmasked depth within `radius_px`), so the occluder is as far out of focus as possible and
//!   its blur spreads until it vanishes, while the background is sharp.

use crate::pattern::FocusMap;

/// Errors of the freeform builders.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FreeformError {
    #[error("size mismatch for `{what}`: expected {expected}, got {got}")]
    Size {
        what: String,
        expected: usize,
        got: usize,
    },
    #[error("the three points of a focal plane are collinear: expected a triangle in the image")]
    Collinear,
}

fn check(depth: &FocusMap, mask: &[bool]) -> Result<(), FreeformError> {
    if mask.len() != depth.width * depth.height {
        return Err(FreeformError::Size {
            what: "mask".into(),
            expected: depth.width * depth.height,
            got: mask.len(),
        });
    }
    Ok(())
}

/// All in focus: focus each pixel at its own depth.
pub fn all_in_focus(depth: &FocusMap) -> FocusMap {
    depth.clone()
}

/// A focal plane `D = d0 + gx (x - cx) + gy (y - cy)` (dioptres; gradients per pixel).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FocalPlane {
    pub d0: f64,
    pub gx_d_per_px: f64,
    pub gy_d_per_px: f64,
    pub centre_px: (f64, f64),
}

impl FocalPlane {
    /// The plane through three `(x, y, dioptre)` points.
    pub fn through(p: [(f64, f64, f64); 3]) -> Result<Self, FreeformError> {
        let (ax, ay) = (p[1].0 - p[0].0, p[1].1 - p[0].1);
        let (bx, by) = (p[2].0 - p[0].0, p[2].1 - p[0].1);
        let det = ax * by - ay * bx;
        let scale = (ax.abs() + ay.abs()) * (bx.abs() + by.abs());
        if det.abs() <= 1e-12 * scale.max(1e-300) {
            return Err(FreeformError::Collinear);
        }
        let (da, db) = (p[1].2 - p[0].2, p[2].2 - p[0].2);
        let gx = (da * by - db * ay) / det;
        let gy = (ax * db - bx * da) / det;
        Ok(Self {
            d0: p[0].2,
            gx_d_per_px: gx,
            gy_d_per_px: gy,
            centre_px: (p[0].0, p[0].1),
        })
    }

    /// Focus at pixel `(x, y)`.
    pub fn at(&self, x: f64, y: f64) -> f64 {
        self.d0
            + self.gx_d_per_px * (x - self.centre_px.0)
            + self.gy_d_per_px * (y - self.centre_px.1)
    }
}

/// Tilt-shift: the focus map of a focal plane over a `width x height` camera.
pub fn tilt_shift(width: usize, height: usize, plane: &FocalPlane) -> FocusMap {
    FocusMap {
        width,
        height,
        dioptres: (0..width * height)
            .map(|k| plane.at((k % width) as f64, (k / width) as f64) as f32)
            .collect(),
    }
}

/// Selective focus: `sharp[k]` pixels at their depth, the others `defocus_d` dioptres away
/// (nearer if that stays within `range_d`, else farther).
pub fn selective_focus(
    depth: &FocusMap,
    sharp: &[bool],
    defocus_d: f64,
    range_d: (f64, f64),
) -> Result<FocusMap, FreeformError> {
    check(depth, sharp)?;
    let dd = defocus_d.abs();
    let dioptres = depth
        .dioptres
        .iter()
        .zip(sharp)
        .map(|(&d, &s)| {
            if s || d.is_nan() {
                d
            } else {
                let d = d as f64;
                (if d + dd <= range_d.1 { d + dd } else { d - dd }) as f32
            }
        })
        .collect();
    Ok(FocusMap {
        dioptres,
        ..depth.clone()
    })
}

/// Defocus thin structures: pixels within `radius_px` of a `structure` pixel get the farthest
/// (smallest-dioptre) depth of the non-structure pixels within `radius_px` of them; pixels with no
/// such neighbour keep their depth.
pub fn defocus_thin_structures(
    depth: &FocusMap,
    structure: &[bool],
    radius_px: usize,
) -> Result<FocusMap, FreeformError> {
    check(depth, structure)?;
    let (w, h) = (depth.width, depth.height);
    let r = radius_px as isize;
    // Pixels near the structure: dilate the mask.
    let mut near = vec![false; w * h];
    for y in 0..h {
        for x in 0..w {
            if structure[y * w + x] {
                for yy in (y as isize - r).max(0)..=(y as isize + r).min(h as isize - 1) {
                    for xx in (x as isize - r).max(0)..=(x as isize + r).min(w as isize - 1) {
                        near[yy as usize * w + xx as usize] = true;
                    }
                }
            }
        }
    }
    let mut out = depth.dioptres.clone();
    for y in 0..h {
        for x in 0..w {
            if !near[y * w + x] {
                continue;
            }
            let mut far = f32::INFINITY;
            for yy in (y as isize - r).max(0)..=(y as isize + r).min(h as isize - 1) {
                for xx in (x as isize - r).max(0)..=(x as isize + r).min(w as isize - 1) {
                    let k = yy as usize * w + xx as usize;
                    let d = depth.dioptres[k];
                    if !structure[k] && !d.is_nan() && d < far {
                        far = d;
                    }
                }
            }
            if far.is_finite() {
                out[y * w + x] = far;
            }
        }
    }
    Ok(FocusMap {
        dioptres: out,
        ..depth.clone()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_through_three_points_reproduces_them() {
        let pts = [(10.0, 20.0, 1.0), (300.0, 40.0, 2.5), (50.0, 400.0, 0.5)];
        let p = FocalPlane::through(pts).unwrap();
        for (x, y, d) in pts {
            assert!((p.at(x, y) - d).abs() < 1e-12);
        }
        let m = tilt_shift(320, 410, &p);
        assert!((m.dioptres[20 * 320 + 10] - 1.0).abs() < 1e-6);
        assert!(FocalPlane::through([(0.0, 0.0, 1.0), (1.0, 1.0, 2.0), (2.0, 2.0, 3.0)]).is_err());
    }

    #[test]
    fn selective_focus_keeps_sharp_pixels_and_stays_in_range() {
        let depth = FocusMap {
            width: 4,
            height: 1,
            dioptres: vec![1.0, 3.8, 2.0, f32::NAN],
        };
        let sharp = [true, false, false, false];
        let f = selective_focus(&depth, &sharp, 0.5, (0.0, 4.0)).unwrap();
        assert_eq!(f.dioptres[0], 1.0);
        assert!((f.dioptres[1] - 3.3).abs() < 1e-6);
        assert!((f.dioptres[2] - 2.5).abs() < 1e-6);
        assert!(f.dioptres[3].is_nan());
        assert!(selective_focus(&depth, &[true], 0.5, (0.0, 4.0)).is_err());
    }

    #[test]
    fn thin_structures_take_the_background_focus() {
        // Background at 0.5 D with a near object at 2 D on the right; a wire (3 D) down column 5.
        let (w, h) = (12, 8);
        let mut depth = FocusMap::constant(w, h, 0.5);
        let mut wire = vec![false; w * h];
        for y in 0..h {
            depth.dioptres[y * w + 5] = 3.0;
            wire[y * w + 5] = true;
            for x in 9..w {
                depth.dioptres[y * w + x] = 2.0;
            }
        }
        let f = defocus_thin_structures(&depth, &wire, 2).unwrap();
        for y in 0..h {
            for x in 0..w {
                let k = y * w + x;
                if (3..=7).contains(&x) {
                    assert_eq!(f.dioptres[k], 0.5, "x {x}");
                } else {
                    assert_eq!(f.dioptres[k], depth.dioptres[k], "x {x}");
                }
            }
        }
        assert_eq!(all_in_focus(&depth), depth);
    }
}
