//! Focal surfaces inside a region ([`FocalSurface`]): the plane fits (to the neighbours'
//! focus, [`plane_fits`], or to the region's quadrants, [`quadrant_plane`]), and the per-pixel
//! write of every region's surface into the focus map ([`write_surfaces`]).

use super::geometry::{RegionGeometry, ROW_BLOCK};
use super::quadrants::Quadrants;
use super::{DisparityGain, FocalSurface, PdafParams};
use crate::disparity::RegionDisparity;
use crate::superpixel::{for_runs, Segmentation};
use rayon::prelude::*;

/// A region's focal plane: slope (dioptres per pixel along x and y) and the span it may cover.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Plane {
    pub(super) gx: f64,
    pub(super) gy: f64,
    pub(super) lo: f64,
    pub(super) hi: f64,
}

impl Plane {
    pub(super) fn flat() -> Self {
        Self {
            gx: 0.0,
            gy: 0.0,
            lo: f64::INFINITY,
            hi: f64::NEG_INFINITY,
        }
    }
}

/// Steepest focal slope a plane may take, dioptres per pixel (a 4 D range over 80 px).
const MAX_SLOPE_D_PER_PX: f64 = 0.05;

/// Least-squares slope `(gx, gy)` of `dv = gx dx + gy dy` (a plane through the origin) over
/// `(dx, dy, dv)` points; `None` for a degenerate geometry (points on a line through the
/// origin, or too few).
fn slope_through_origin(pts: &[(f64, f64, f64)]) -> Option<(f64, f64)> {
    let (mut a11, mut a12, mut a22, mut b1, mut b2) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for &(dx, dy, dv) in pts {
        a11 += dx * dx;
        a12 += dx * dy;
        a22 += dy * dy;
        b1 += dx * dv;
        b2 += dy * dv;
    }
    let det = a11 * a22 - a12 * a12;
    if !(det > 1e-3 * (a11 + a22).powi(2)) {
        return None;
    }
    Some(((a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det))
}

/// The plane through the origin (a region's centroid at its new focus) fitted by least squares
/// to `(dx, dy, dv)` points (its quadrants' centroids and new focus relative to it): `None`
/// with fewer than three points, a degenerate geometry or a slope above
/// [`MAX_SLOPE_D_PER_PX`]. The span is twice the points' (relative to the origin).
pub(super) fn quadrant_plane(pts: &[(f64, f64, f64)]) -> Option<Plane> {
    if pts.len() < 3 {
        return None;
    }
    let (gx, gy) = slope_through_origin(pts)?;
    if gx.hypot(gy) > MAX_SLOPE_D_PER_PX {
        return None;
    }
    let (lo, hi) = pts.iter().fold((0.0f64, 0.0f64), |(lo, hi), &(_, _, dv)| {
        (lo.min(dv), hi.max(dv))
    });
    Some(Plane {
        gx,
        gy,
        lo: 2.0 * lo,
        hi: 2.0 * hi,
    })
}

/// Per-region planes through `(centroid, value)` fitted to the confident neighbours
/// ([`FocalSurface::Planar`]).
pub(super) fn plane_fits(
    adj: &[Vec<u32>],
    cx: &[f64],
    cy: &[f64],
    value: &[f64],
    conf: &[f64],
    threshold: f64,
    tol_d: f64,
) -> Vec<Plane> {
    (0..adj.len())
        .map(|r| {
            if conf[r] < threshold {
                return Plane::flat();
            }
            let mut nb: Vec<(f64, f64, f64)> = adj[r]
                .iter()
                .map(|&q| q as usize)
                .filter(|&q| conf[q] >= threshold)
                .map(|q| (cx[q] - cx[r], cy[q] - cy[r], value[q] - value[r]))
                .collect();
            loop {
                if nb.len() < 2 {
                    return Plane::flat();
                }
                let Some((gx, gy)) = slope_through_origin(&nb) else {
                    return Plane::flat();
                };
                let (worst, err) = nb
                    .iter()
                    .enumerate()
                    .map(|(i, &(dx, dy, dv))| (i, (dv - gx * dx - gy * dy).abs()))
                    .fold((0, 0.0), |m, e| if e.1 > m.1 { e } else { m });
                if err > tol_d {
                    nb.swap_remove(worst);
                    continue;
                }
                if gx.hypot(gy) > MAX_SLOPE_D_PER_PX {
                    return Plane::flat();
                }
                let (lo, hi) = nb.iter().fold((0.0f64, 0.0f64), |(lo, hi), &(_, _, dv)| {
                    (lo.min(dv), hi.max(dv))
                });
                return Plane {
                    gx,
                    gy,
                    lo: value[r] + lo,
                    hi: value[r] + hi,
                };
            }
        })
        .collect()
}

/// Each region's focal plane ([`PdafParams::surface`]), relative to its centroid: flat, fitted
/// to the confident neighbours' `filled` focus, and, where the region's quadrants were measured
/// (`quadrants`), fitted to its confident quadrants' new focus through its own new focus
/// `newf` ([`quadrant_plane`]).
pub(super) fn focal_planes(
    p: &PdafParams,
    gain: &DisparityGain,
    geo: &RegionGeometry,
    conf: &[f64],
    newf: &[f64],
    filled: &[f64],
    quadrants: Option<&(Quadrants, Vec<RegionDisparity>)>,
) -> Vec<Plane> {
    let n = newf.len();
    let (cx, cy) = (&geo.cx, &geo.cy);
    let mut planes = match p.surface {
        FocalSurface::Constant => vec![Plane::flat(); n],
        FocalSurface::Planar | FocalSurface::Quadrants => plane_fits(
            &geo.adj,
            cx,
            cy,
            filled,
            conf,
            p.confidence_threshold,
            p.surface_tolerance_d,
        ),
    };
    if let Some((q, qe)) = quadrants.filter(|(q, _)| q.focus.len() == 4 * n) {
        for r in (0..n).filter(|&r| conf[r] >= p.confidence_threshold) {
            // Each confident quadrant's new focus, relative to the region's centroid and
            // new focus.
            let pts: Vec<(f64, f64, f64)> = (4 * r..4 * r + 4)
                .filter(|&k| qe[k].confidence >= p.confidence_threshold)
                .filter_map(|k| {
                    let g = gain.px_per_d_at_focus(q.focus[k]);
                    (g > 0.0).then(|| {
                        let d = (qe[k].disparity_px / g).clamp(-p.max_step_d, p.max_step_d);
                        (
                            q.cut.cx[k] - cx[r],
                            q.cut.cy[k] - cy[r],
                            q.focus[k] + d - newf[r],
                        )
                    })
                })
                .collect();
            if let Some(pl) = quadrant_plane(&pts) {
                planes[r] = Plane {
                    lo: newf[r] + pl.lo,
                    hi: newf[r] + pl.hi,
                    ..pl
                };
            }
        }
    }
    planes
}

/// A region's focus surface: `a + gx x + gy y` (pixels), clamped to `[lo, hi]`.
pub(super) struct Surface {
    a: f64,
    gx: f64,
    gy: f64,
    lo: f64,
    hi: f64,
}

/// Per region: the focus is the plane (clamped to its span and the range) where the
/// region moved, else it keeps its focus (a region nobody could fill). Each region's surface is
/// `a + gx x + gy y` clamped to its span and then to the range, one clamp to
/// `[c(lo), c(hi)]` with `c` the clamp to the range (the same value: clamping to a span and
/// then to the range is clamping to the span's ends clamped to the range).
#[allow(clippy::too_many_arguments)]
pub(super) fn surfaces(
    p: &PdafParams,
    (lo, hi): (f64, f64),
    geo: &RegionGeometry,
    planes: &[Plane],
    cur: &[f64],
    conf: &[f64],
    newf: &[f64],
    filled: &[f64],
    moved_globally: &[bool],
) -> Vec<Surface> {
    let n = newf.len();
    let (cx, cy) = (&geo.cx, &geo.cy);
    let c = |v: f64| v.max(lo).min(hi);
    (0..n)
        .map(|l| {
            // `filled` now also holds the orphans' median fill, so it is read again here.
            let moves =
                conf[l] >= p.confidence_threshold || filled[l] != newf[l] || moved_globally[l];
            if moves {
                let pl = &planes[l];
                Surface {
                    a: filled[l] - pl.gx * cx[l] - pl.gy * cy[l],
                    gx: pl.gx,
                    gy: pl.gy,
                    lo: c(pl.lo.min(filled[l])),
                    hi: c(pl.hi.max(filled[l])),
                }
            } else {
                Surface {
                    a: cur[l],
                    gx: 0.0,
                    gy: 0.0,
                    lo,
                    hi,
                }
            }
        })
        .collect()
}

/// Write every region's surface into `focus` (the focus map's pixels, row-major like `seg`'s
/// labels) and the change per pixel into `prev_update`, along the label runs of row blocks in
/// parallel.
pub(super) fn write_surfaces(
    focus: &mut [f32],
    prev_update: &mut [f32],
    seg: &Segmentation,
    surfaces: &[Surface],
) {
    let w = seg.width;
    let block = w * ROW_BLOCK;
    focus
        .par_chunks_mut(block)
        .zip(prev_update.par_chunks_mut(block))
        .zip(seg.labels.par_chunks(block))
        .enumerate()
        .for_each(|(b, ((fd, pu), labs))| {
            let y0 = b * ROW_BLOCK;
            for (ry, ((fd, pu), labs)) in fd
                .chunks_mut(w)
                .zip(pu.chunks_mut(w))
                .zip(labs.chunks(w))
                .enumerate()
            {
                let y = (y0 + ry) as f64;
                for_runs(labs, |l, x0, x1| {
                    let q = &surfaces[l];
                    let run = pu[x0..x1].iter_mut().zip(&mut fd[x0..x1]);
                    if q.gx == 0.0 {
                        // One value along the run (`a + 0 x` is `a`).
                        let f = (q.a + q.gy * y).max(q.lo).min(q.hi);
                        for (pu, fd) in run {
                            *pu = (f - *fd as f64) as f32;
                            *fd = f as f32;
                        }
                    } else {
                        // Columns as i32 (rows are far shorter): an SSE2 conversion.
                        for ((pu, fd), x) in run.zip(x0 as i32..x1 as i32) {
                            let f = (q.a + q.gx * x as f64 + q.gy * y).max(q.lo).min(q.hi);
                            *pu = (f - *fd as f64) as f32;
                            *fd = f as f32;
                        }
                    }
                });
            }
        });
}
