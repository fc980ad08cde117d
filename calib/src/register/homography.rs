//! Homography estimation: normalised DLT, RANSAC against outliers, Levenberg-Marquardt refinement.
//!
//! # Parameterisation
//! `H` maps source points `q` (camera pixels) to destination points `p` (SLM pixels):
//! `p ~ H [q; 1]`. Both point sets are normalised first (Hartley: centroid to the origin, mean
//! distance `sqrt 2`), `H = T_dst^-1 H_n T_src`. The refinement minimises the *forward* error
//! `sum |H(q) - p|^2` in destination pixels (the SLM points are exact, the camera points noisy:
//! to first order this is the maximum-likelihood error up to the local scale), over the 8 free
//! entries of `H_n` with `H_n[2][2] = 1` (safe in normalised coordinates, where `H_n[2][2]` is near
//! 1 for any view that keeps the pattern in front of the camera).
//!
//! # Robustness
//! RANSAC over 4-point samples (fixed-seed `ChaCha8Rng`, so results are reproducible), inliers
//! within `threshold_px` of the destination; then DLT + LM on the inliers, re-selection of inliers
//! and a second LM. Degenerate samples (three collinear points) are skipped.

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Apply `h` to `(x, y)`. Returns non-finite values when the point maps to infinity.
pub fn apply(h: &Matrix3<f64>, x: f64, y: f64) -> (f64, f64) {
    let v = h * Vector3::new(x, y, 1.0);
    (v.x / v.z, v.y / v.z)
}

fn normaliser(pts: &[(f64, f64)]) -> Matrix3<f64> {
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |a, p| (a.0 + p.0 / n, a.1 + p.1 / n));
    let md = pts.iter().map(|p| (p.0 - mx).hypot(p.1 - my)).sum::<f64>() / n;
    let s = if md > 0.0 {
        std::f64::consts::SQRT_2 / md
    } else {
        1.0
    };
    Matrix3::new(s, 0.0, -s * mx, 0.0, s, -s * my, 0.0, 0.0, 1.0)
}

/// Normalised DLT from `n >= 4` correspondences `src[k] -> dst[k]`. `None` if degenerate.
pub fn dlt(src: &[(f64, f64)], dst: &[(f64, f64)]) -> Option<Matrix3<f64>> {
    let n = src.len();
    if n < 4 || dst.len() != n {
        return None;
    }
    let ts = normaliser(src);
    let td = normaliser(dst);
    let rows = (2 * n).max(9);
    let mut a = DMatrix::<f64>::zeros(rows, 9);
    for k in 0..n {
        let (x, y) = apply(&ts, src[k].0, src[k].1);
        let (u, v) = apply(&td, dst[k].0, dst[k].1);
        let r = 2 * k;
        a.row_mut(r)
            .copy_from_slice(&[-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
        a.row_mut(r + 1)
            .copy_from_slice(&[0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
    }
    let svd = a.svd(false, true);
    let vt = svd.v_t?;
    // Smallest singular value's right vector.
    let (kmin, _) = svd
        .singular_values
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let h = vt.row(kmin);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    let hm = td.try_inverse()? * hn * ts;
    if !hm.iter().all(|v| v.is_finite()) || hm[(2, 2)].abs() < 1e-300 {
        return None;
    }
    let hm = hm / hm[(2, 2)];
    Some(hm)
}

/// Per-point forward errors `|H(src) - dst|` in destination units.
pub fn residuals(h: &Matrix3<f64>, src: &[(f64, f64)], dst: &[(f64, f64)]) -> Vec<f64> {
    src.iter()
        .zip(dst)
        .map(|(s, d)| {
            let (u, v) = apply(h, s.0, s.1);
            let e = (u - d.0).hypot(v - d.1);
            if e.is_finite() {
                e
            } else {
                f64::INFINITY
            }
        })
        .collect()
}

/// RMS of the forward errors.
pub fn rms(h: &Matrix3<f64>, src: &[(f64, f64)], dst: &[(f64, f64)]) -> f64 {
    let r = residuals(h, src, dst);
    (r.iter().map(|e| e * e).sum::<f64>() / r.len().max(1) as f64).sqrt()
}

/// Levenberg-Marquardt on the forward error, starting from `h0`. Returns the refined matrix
/// (scaled so `H[2][2] = 1`), never worse than `h0`.
pub fn refine_lm(
    h0: &Matrix3<f64>,
    src: &[(f64, f64)],
    dst: &[(f64, f64)],
    iterations: usize,
) -> Matrix3<f64> {
    let n = src.len();
    if n < 4 {
        return *h0;
    }
    let ts = normaliser(src);
    let td = normaliser(dst);
    let (Some(ts_inv), Some(td_inv)) = (ts.try_inverse(), td.try_inverse()) else {
        return *h0;
    };
    let s: Vec<(f64, f64)> = src.iter().map(|p| apply(&ts, p.0, p.1)).collect();
    let d: Vec<(f64, f64)> = dst.iter().map(|p| apply(&td, p.0, p.1)).collect();
    let hn0 = td * h0 * ts_inv;
    if hn0[(2, 2)].abs() < 1e-12 {
        return *h0;
    }
    let hn0 = hn0 / hn0[(2, 2)];
    let mut p: Vec<f64> = (0..8).map(|k| hn0[(k / 3, k % 3)]).collect();
    let to_m = |p: &[f64]| Matrix3::new(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], 1.0);
    let cost = |p: &[f64]| -> f64 {
        let h = to_m(p);
        s.iter()
            .zip(&d)
            .map(|(a, b)| {
                let (u, v) = apply(&h, a.0, a.1);
                (u - b.0).powi(2) + (v - b.1).powi(2)
            })
            .sum::<f64>()
    };
    let mut c = cost(&p);
    let mut lambda = 1e-3;
    for _ in 0..iterations {
        let mut jtj = DMatrix::<f64>::zeros(8, 8);
        let mut jtr = DVector::<f64>::zeros(8);
        for (a, b) in s.iter().zip(&d) {
            let (x, y) = *a;
            let w = p[6] * x + p[7] * y + 1.0;
            let u = (p[0] * x + p[1] * y + p[2]) / w;
            let v = (p[3] * x + p[4] * y + p[5]) / w;
            let ju = [x / w, y / w, 1.0 / w, 0.0, 0.0, 0.0, -u * x / w, -u * y / w];
            let jv = [0.0, 0.0, 0.0, x / w, y / w, 1.0 / w, -v * x / w, -v * y / w];
            let (ru, rv) = (u - b.0, v - b.1);
            for r in 0..8 {
                jtr[r] += ju[r] * ru + jv[r] * rv;
                for q in 0..8 {
                    jtj[(r, q)] += ju[r] * ju[q] + jv[r] * jv[q];
                }
            }
        }
        let mut improved = false;
        for _ in 0..10 {
            let mut m = jtj.clone();
            for k in 0..8 {
                m[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(delta) = m.lu().solve(&(-&jtr)) else {
                lambda *= 10.0;
                continue;
            };
            let np: Vec<f64> = p.iter().zip(delta.iter()).map(|(a, b)| a + b).collect();
            let nc = cost(&np);
            if nc.is_finite() && nc < c {
                let rel = (c - nc) / c.max(1e-300);
                p = np;
                c = nc;
                lambda = (lambda * 0.3).max(1e-12);
                improved = true;
                if rel < 1e-12 {
                    return finish(&to_m(&p), &td_inv, &ts, h0, src, dst);
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    finish(&to_m(&p), &td_inv, &ts, h0, src, dst)
}

fn finish(
    hn: &Matrix3<f64>,
    td_inv: &Matrix3<f64>,
    ts: &Matrix3<f64>,
    h0: &Matrix3<f64>,
    src: &[(f64, f64)],
    dst: &[(f64, f64)],
) -> Matrix3<f64> {
    let h = td_inv * hn * ts;
    let h = h / h[(2, 2)];
    if rms(&h, src, dst) <= rms(h0, src, dst) {
        h
    } else {
        *h0
    }
}

/// Result of [`estimate_robust`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobustFit {
    pub h: Matrix3<f64>,
    /// Inlier flag per correspondence.
    pub inliers: Vec<bool>,
    /// RMS forward error over the inliers, destination pixels.
    pub rms_px: f64,
}

/// RANSAC (fixed seed) + DLT + LM. `threshold_px` is the inlier distance in destination pixels.
/// `None` when fewer than 4 correspondences agree on any homography.
pub fn estimate_robust(
    src: &[(f64, f64)],
    dst: &[(f64, f64)],
    threshold_px: f64,
    iterations: usize,
    seed: u64,
) -> Option<RobustFit> {
    let n = src.len();
    if n < 4 || dst.len() != n {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut best: Option<(usize, Matrix3<f64>)> = None;
    let collinear = |a: (f64, f64), b: (f64, f64), c: (f64, f64)| {
        let cr = (b.0 - a.0) * (c.1 - a.1) - (b.1 - a.1) * (c.0 - a.0);
        let l = (b.0 - a.0).hypot(b.1 - a.1) * (c.0 - a.0).hypot(c.1 - a.1);
        cr.abs() <= 1e-3 * l
    };
    let count = |h: &Matrix3<f64>| {
        residuals(h, src, dst)
            .iter()
            .filter(|&&e| e < threshold_px)
            .count()
    };
    // The all-points DLT is a candidate too (no outliers: one shot).
    if let Some(h) = dlt(src, dst) {
        best = Some((count(&h), h));
    }
    if best.as_ref().is_none_or(|b| b.0 < n) {
        for _ in 0..iterations {
            let mut idx = [0usize; 4];
            for k in 0..4 {
                loop {
                    let c = rng.gen_range(0..n);
                    if !idx[..k].contains(&c) {
                        idx[k] = c;
                        break;
                    }
                }
            }
            let ss: Vec<(f64, f64)> = idx.iter().map(|&k| src[k]).collect();
            let dd: Vec<(f64, f64)> = idx.iter().map(|&k| dst[k]).collect();
            let degenerate = (0..4).any(|k| {
                let o: Vec<(f64, f64)> = (0..4).filter(|&m| m != k).map(|m| ss[m]).collect();
                collinear(o[0], o[1], o[2])
            });
            if degenerate {
                continue;
            }
            if let Some(h) = dlt(&ss, &dd) {
                let c = count(&h);
                if best.as_ref().is_none_or(|b| c > b.0) {
                    best = Some((c, h));
                    if c == n {
                        break;
                    }
                }
            }
        }
    }
    let (_, mut h) = best?;
    for _ in 0..3 {
        let inl: Vec<bool> = residuals(&h, src, dst)
            .iter()
            .map(|&e| e < threshold_px)
            .collect();
        let s: Vec<(f64, f64)> = src
            .iter()
            .zip(&inl)
            .filter(|x| *x.1)
            .map(|x| *x.0)
            .collect();
        let d: Vec<(f64, f64)> = dst
            .iter()
            .zip(&inl)
            .filter(|x| *x.1)
            .map(|x| *x.0)
            .collect();
        if s.len() < 4 {
            return None;
        }
        let h1 = dlt(&s, &d).unwrap_or(h);
        let h1 = if rms(&h1, &s, &d) <= rms(&h, &s, &d) {
            h1
        } else {
            h
        };
        h = refine_lm(&h1, &s, &d, 50);
    }
    let inl: Vec<bool> = residuals(&h, src, dst)
        .iter()
        .map(|&e| e < threshold_px)
        .collect();
    let s: Vec<(f64, f64)> = src
        .iter()
        .zip(&inl)
        .filter(|x| *x.1)
        .map(|x| *x.0)
        .collect();
    let d: Vec<(f64, f64)> = dst
        .iter()
        .zip(&inl)
        .filter(|x| *x.1)
        .map(|x| *x.0)
        .collect();
    if s.len() < 4 {
        return None;
    }
    let rms_px = rms(&h, &s, &d);
    Some(RobustFit {
        h,
        inliers: inl,
        rms_px,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, Normal};

    fn truth() -> Matrix3<f64> {
        Matrix3::new(2.7, 0.1, 120.0, -0.05, -2.8, 2600.0, 2e-5, -1e-5, 1.0)
    }

    fn grid() -> Vec<(f64, f64)> {
        (0..88)
            .map(|k| {
                (
                    100.0 + 90.0 * (k % 11) as f64,
                    90.0 + 95.0 * (k / 11) as f64,
                )
            })
            .collect()
    }

    #[test]
    fn dlt_recovers_an_exact_homography() {
        let h = truth();
        let src = grid();
        let dst: Vec<_> = src.iter().map(|p| apply(&h, p.0, p.1)).collect();
        let e = dlt(&src, &dst).unwrap();
        // Compare as maps (brute force over the grid), not as entries.
        for p in &src {
            let (a, b) = (apply(&h, p.0, p.1), apply(&e, p.0, p.1));
            assert!((a.0 - b.0).abs() < 1e-6 && (a.1 - b.1).abs() < 1e-6);
        }
        assert!(dlt(&src[..3], &dst[..3]).is_none());
    }

    #[test]
    fn lm_never_worse_and_ransac_rejects_outliers() {
        let h = truth();
        let src = grid();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let noise = Normal::new(0.0, 0.5).unwrap();
        let mut dst: Vec<_> = src
            .iter()
            .map(|p| {
                let q = apply(&h, p.0, p.1);
                (q.0 + noise.sample(&mut rng), q.1 + noise.sample(&mut rng))
            })
            .collect();
        let d0 = dlt(&src, &dst).unwrap();
        let r = refine_lm(&d0, &src, &dst, 50);
        assert!(rms(&r, &src, &dst) <= rms(&d0, &src, &dst));
        // Ten gross outliers.
        for k in (0..88).step_by(9) {
            dst[k].0 += 300.0;
        }
        let fit = estimate_robust(&src, &dst, 5.0, 500, 1).unwrap();
        let outliers: Vec<usize> = (0..88).filter(|&k| !fit.inliers[k]).collect();
        assert_eq!(outliers, (0..88).step_by(9).collect::<Vec<_>>());
        assert!(fit.rms_px < 0.8, "{}", fit.rms_px);
        // The fitted map is close to the truth everywhere on the grid.
        let err: f64 = src
            .iter()
            .map(|p| {
                let (a, b) = (apply(&h, p.0, p.1), apply(&fit.h, p.0, p.1));
                (a.0 - b.0).hypot(a.1 - b.1)
            })
            .fold(0.0, f64::max);
        assert!(err < 0.6, "{err}");
    }
}
