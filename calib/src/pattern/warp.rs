//! The inverse homography and the exact camera-index crossings along an SLM row.

use super::runs::Runs;
use super::{PatternError, SlmGeometry};
use nalgebra::Matrix3;

/// The inverse homography, validated against the SLM and camera sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct Warp {
    /// SLM pixel -> camera pixel.
    pub slm_to_cam: Matrix3<f64>,
    /// Camera size (width, height) the warp was validated for.
    pub camera_size: (usize, usize),
    /// SLM size (width, height) the warp was prepared for.
    pub slm_size: (usize, usize),
    pub(super) runs: Runs,
}

impl Warp {
    /// From the camera -> SLM homography. Errors: singular, horizon on the SLM, camera centre off
    /// the SLM.
    pub fn new(
        cam_to_slm: &Matrix3<f64>,
        camera_size: (usize, usize),
        geom: &SlmGeometry,
    ) -> Result<Self, PatternError> {
        let det = cam_to_slm.determinant();
        let scale = cam_to_slm.iter().map(|v| v.abs()).fold(0.0, f64::max);
        if !det.is_finite() || scale == 0.0 || det.abs() <= 1e-12 * scale.powi(3) {
            return Err(PatternError::SingularHomography { got: det });
        }
        let inv = cam_to_slm
            .try_inverse()
            .ok_or(PatternError::SingularHomography { got: det })?;
        let (w, h) = (geom.width as f64 - 1.0, geom.height as f64 - 1.0);
        let den = |x: f64, y: f64| inv[(2, 0)] * x + inv[(2, 1)] * y + inv[(2, 2)];
        let d = [den(0.0, 0.0), den(w, 0.0), den(0.0, h), den(w, h)];
        if !(d.iter().all(|&v| v > 0.0) || d.iter().all(|&v| v < 0.0)) {
            return Err(PatternError::HorizonOnSlm);
        }
        let (cx, cy) = (
            (camera_size.0 as f64 - 1.0) / 2.0,
            (camera_size.1 as f64 - 1.0) / 2.0,
        );
        let (sx, sy) = crate::register::homography::apply(cam_to_slm, cx, cy);
        if !(sx >= -0.5
            && sy >= -0.5
            && sx < geom.width as f64 - 0.5
            && sy < geom.height as f64 - 0.5)
        {
            return Err(PatternError::CameraOffSlm {
                x: sx,
                y: sy,
                width: geom.width,
                height: geom.height,
            });
        }
        let (col_alpha, col_beta) = threshold_lines(&inv, 0, camera_size.0);
        let (row_alpha, row_beta) = threshold_lines(&inv, 1, camera_size.1);
        let lines = [col_alpha, col_beta, row_alpha, row_beta];
        let runs = Runs::new(&inv, &lines, camera_size, geom);
        Ok(Self {
            slm_to_cam: inv,
            camera_size,
            slm_size: (geom.width, geom.height),
            runs,
        })
    }

    /// Nearest camera pixel of SLM pixel `(x, y)`, the reference definition (f64, per pixel):
    /// `(round(u / w), round(v / w))` with `(u, v, w) = H^-1 (x, y, 1)`.
    pub fn nearest_camera(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.slm_to_cam;
        let u = m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)];
        let v = m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)];
        let w = m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)];
        ((u / w).round(), (v / w).round())
    }
}

/// For camera-index thresholds `t_k = k - 0.5`, `k = 0..=n`, the lines in SLM space where the
/// camera coordinate (`which` = 0: column, 1: row) crosses `t_k`, as `x = alpha_k + beta_k * y`
/// (a homography maps lines to lines, so each crossing is linear in the SLM row).
fn threshold_lines(m: &Matrix3<f64>, which: usize, n: usize) -> (Vec<f64>, Vec<f64>) {
    (0..=n)
        .map(|k| {
            let t = k as f64 - 0.5;
            let d = m[(which, 0)] - t * m[(2, 0)];
            (
                -(m[(which, 2)] - t * m[(2, 2)]) / d,
                -(m[(which, 1)] - t * m[(2, 1)]) / d,
            )
        })
        .unzip()
}

/// Camera index (`which` = 0: column, 1: row) of SLM pixel `(x, y)`, clamped to `-1..=limit`.
#[inline]
fn cam_index(m: &Matrix3<f64>, which: usize, x: f64, y: f64, limit: i64) -> i64 {
    let u = m[(which, 0)] * x + m[(which, 1)] * y + m[(which, 2)];
    let w = m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)];
    ((u / w).round() as i64).clamp(-1, limit)
}

/// Positions (relative to `x0`, in `0..=n`) where the clamped camera index steps along SLM row
/// `y`, columns `x0..x0 + n`, in increasing order. Returns (index at `x0`, step sign).
#[allow(clippy::too_many_arguments)]
pub(super) fn row_crossings(
    m: &Matrix3<f64>,
    which: usize,
    alpha: &[f64],
    beta: &[f64],
    limit: i64,
    y: f64,
    x0: usize,
    n: usize,
    out: &mut Vec<u32>,
) -> (i64, i64) {
    out.clear();
    let c0 = cam_index(m, which, x0 as f64, y, limit);
    let c1 = cam_index(m, which, (x0 + n - 1) as f64, y, limit);
    let (lo, hi) = (x0 as f64, (x0 + n) as f64);
    // ceil(clamp(x, lo, hi)) - lo without libm (the x86-64 baseline has no rounding
    // instruction): truncate the non-negative value and step up when truncation went down.
    // Plain slice loops so the compiler vectorises them.
    #[inline(always)]
    fn pos(a: f64, b: f64, y: f64, lo: f64, hi: f64) -> u32 {
        let x = (a + b * y).max(lo).min(hi) - lo;
        let i = x as i32;
        (i + ((i as f64) < x) as i32) as u32
    }
    let (k0, k1, sign) = if c1 > c0 {
        (c0 + 1, c1, 1)
    } else if c1 < c0 {
        (c1 + 1, c0, -1)
    } else {
        return (c0, 0);
    };
    let (k0, k1) = (k0 as usize, k1 as usize);
    let (a, b) = (&alpha[k0..=k1], &beta[k0..=k1]);
    out.resize(k1 - k0 + 1, 0);
    if sign > 0 {
        for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
            *o = pos(a, b, y, lo, hi);
        }
    } else {
        for ((o, &a), &b) in out.iter_mut().zip(a.iter().rev()).zip(b.iter().rev()) {
            *o = pos(a, b, y, lo, hi);
        }
    }
    (c0, sign)
}
