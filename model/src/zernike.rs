//! Zernike polynomials: Noll indexing, RMS-normalised over the unit disk.
//!
//! # Conventions
//! - Noll index `j >= 1` maps to radial order `n` and azimuthal frequency `m` (Noll 1976): within
//!   an order, `|m|` increases with `j`; even `j` carries `cos(m theta)`, odd `j` `sin(m theta)`.
//! - Normalisation: `Z_j = sqrt(n + 1) R_n^0(rho)` for `m = 0`, `sqrt(2 (n + 1)) R_n^m(rho)
//!   cos|sin (m theta)` otherwise, so that every term has unit RMS over the unit disk.
//! - The unit disk is the stop (radius R2); `x` follows sensor columns, `y` sensor rows and
//!   `theta = atan2(y, x)`.
//!
//! # Numerics
//! The radial polynomial is evaluated by its explicit sum with coefficients computed in f64 by a
//! running product (no factorial overflow). It is exact to rounding for `n <= 40`; higher orders are
//! refused with [`ModelError::UnknownZernike`] because the alternating sum loses all digits there.

use crate::error::ModelError;

/// Highest Noll index accepted (radial order 40).
pub const MAX_NOLL: usize = 861;

/// Radial order `n` and signed azimuthal frequency `m` of Noll index `j` (`m > 0`: cosine term,
/// `m < 0`: sine term, `m = 0`: rotationally symmetric).
pub fn noll_to_nm(j: usize) -> Result<(usize, i32), ModelError> {
    if j == 0 || j > MAX_NOLL {
        return Err(ModelError::UnknownZernike {
            got: j,
            max: MAX_NOLL,
        });
    }
    // Find n with n(n+1)/2 < j <= (n+1)(n+2)/2.
    let mut n = 0usize;
    while (n + 1) * (n + 2) / 2 < j {
        n += 1;
    }
    // Position within the order: the |m| values in order n are listed in increasing order, each
    // non-zero |m| appearing twice (cos/sin pair); Noll's parity rule picks cos for even j.
    let first = n * (n + 1) / 2 + 1; // first j of order n
    let k = j - first; // 0-based position within order
    let m_abs = if n.is_multiple_of(2) {
        // m = 0, 2, 2, 4, 4, ...
        2 * k.div_ceil(2)
    } else {
        // m = 1, 1, 3, 3, ...
        2 * (k / 2) + 1
    };
    let m = if m_abs == 0 {
        0
    } else if j.is_multiple_of(2) {
        m_abs as i32
    } else {
        -(m_abs as i32)
    };
    Ok((n, m))
}

/// Coefficients of the radial polynomial R_n^|m|(rho) = sum_k a_k rho^(n - 2k), k = 0..(n-|m|)/2.
fn radial_coefficients(n: usize, m_abs: usize) -> Vec<f64> {
    let kmax = (n - m_abs) / 2;
    let mut out = Vec::with_capacity(kmax + 1);
    for k in 0..=kmax {
        // (-1)^k (n-k)! / (k! ((n+m)/2 - k)! ((n-m)/2 - k)!) computed as a product of ratios.
        let a = (n + m_abs) / 2 - k;
        let b = (n - m_abs) / 2 - k;
        let mut c = 1.0f64;
        // (n-k)! / (k! a! b!) with n - k = k + a + b: multinomial coefficient.
        // Multiply (n-k)!/(a! b!) / k! term by term.
        let mut num = (n - k) as f64;
        let mut denoms: Vec<f64> = Vec::new();
        for i in 1..=k {
            denoms.push(i as f64);
        }
        for i in 1..=a {
            denoms.push(i as f64);
        }
        for i in 1..=b {
            denoms.push(i as f64);
        }
        // numerator factors: (n-k), (n-k-1), ..., 1
        let mut di = 0;
        while num >= 1.0 {
            c *= num;
            while di < denoms.len() && c > 1e6 {
                c /= denoms[di];
                di += 1;
            }
            num -= 1.0;
        }
        while di < denoms.len() {
            c /= denoms[di];
            di += 1;
        }
        out.push(if k % 2 == 0 { c } else { -c });
    }
    out
}

/// One Zernike term, ready to evaluate.
#[derive(Debug, Clone)]
pub struct Zernike {
    /// Noll index.
    pub noll: usize,
    /// Radial order.
    pub n: usize,
    /// Signed azimuthal frequency (see [`noll_to_nm`]).
    pub m: i32,
    norm: f64,
    coeffs: Vec<f64>,
}

impl Zernike {
    /// The term of Noll index `j`.
    pub fn new(j: usize) -> Result<Self, ModelError> {
        let (n, m) = noll_to_nm(j)?;
        let m_abs = m.unsigned_abs() as usize;
        let norm = if m == 0 {
            ((n + 1) as f64).sqrt()
        } else {
            (2.0 * (n + 1) as f64).sqrt()
        };
        Ok(Self {
            noll: j,
            n,
            m,
            norm,
            coeffs: radial_coefficients(n, m_abs),
        })
    }

    /// Radial polynomial R_n^|m|(rho) (unnormalised).
    pub fn radial(&self, rho: f64) -> f64 {
        let m_abs = self.m.unsigned_abs() as usize;
        // Horner in rho^2 (a_0 has the highest power), times rho^|m|.
        let r2 = rho * rho;
        let mut acc = 0.0;
        for &c in self.coeffs.iter() {
            acc = acc * r2 + c;
        }
        acc * rho.powi(m_abs as i32)
    }

    /// Radial polynomial and its derivative d/d rho.
    pub fn radial_and_derivative(&self, rho: f64) -> (f64, f64) {
        let mut r = 0.0;
        let mut dr = 0.0;
        for (k, &c) in self.coeffs.iter().enumerate() {
            let p = (self.n - 2 * k) as i32;
            r += c * rho.powi(p);
            if p > 0 {
                dr += c * p as f64 * rho.powi(p - 1);
            }
        }
        (r, dr)
    }

    /// Value and gradient `(Z, dZ/dx, dZ/dy)` at unit-disk coordinates (x, y), analytically.
    /// At the origin the gradient of the `m = 1` terms is taken as its limit.
    pub fn value_and_grad(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let rho = (x * x + y * y).sqrt().max(1e-15);
        let (r, dr) = self.radial_and_derivative(rho);
        let th = y.atan2(x);
        let ma = self.m.unsigned_abs() as f64;
        let (t, dt) = if self.m == 0 {
            (1.0, 0.0)
        } else if self.m > 0 {
            ((ma * th).cos(), -ma * (ma * th).sin())
        } else {
            ((ma * th).sin(), ma * (ma * th).cos())
        };
        let (c, s) = (x / rho, y / rho);
        // d/dx = cos(th) d/drho - sin(th)/rho d/dth; d/dy = sin(th) d/drho + cos(th)/rho d/dth.
        let r_over_rho = if rho > 1e-12 { r / rho } else { dr };
        let gx = self.norm * (dr * t * c - r_over_rho * dt * s);
        let gy = self.norm * (dr * t * s + r_over_rho * dt * c);
        (self.norm * r * t, gx, gy)
    }

    /// Value at unit-disk coordinates (x, y) (x = columns, y = rows).
    pub fn eval(&self, x: f64, y: f64) -> f64 {
        let rho = (x * x + y * y).sqrt();
        let r = self.radial(rho);
        if self.m == 0 {
            self.norm * r
        } else {
            let th = y.atan2(x);
            let ma = self.m.unsigned_abs() as f64;
            if self.m > 0 {
                self.norm * r * (ma * th).cos()
            } else {
                self.norm * r * (ma * th).sin()
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noll_table_matches_definition() {
        // Noll's table (1976) for the first 11 terms, derived from the rule in the module docs by
        // a brute enumeration: order n ascending, |m| ascending, cos for even j.
        let mut j = 1;
        for n in 0..8usize {
            let mut ms: Vec<usize> = (0..=n).filter(|m| (n - m) % 2 == 0).collect();
            ms.sort();
            for m in ms {
                let reps = if m == 0 { 1 } else { 2 };
                for _ in 0..reps {
                    let (nn, mm) = noll_to_nm(j).unwrap();
                    assert_eq!(nn, n, "j={j}");
                    assert_eq!(mm.unsigned_abs() as usize, m, "j={j}");
                    if m != 0 {
                        assert_eq!(mm > 0, j % 2 == 0, "parity j={j}");
                    }
                    j += 1;
                }
            }
        }
        assert!(noll_to_nm(0).is_err());
        assert!(noll_to_nm(MAX_NOLL + 1).is_err());
    }

    #[test]
    fn terms_are_orthonormal_over_unit_disk() {
        // Midpoint quadrature on a fine grid: <Zi, Zj> / area = delta_ij.
        let terms: Vec<Zernike> = (1..=21).map(|j| Zernike::new(j).unwrap()).collect();
        let n = 600;
        let h = 2.0 / n as f64;
        let mut gram = vec![0.0; terms.len() * terms.len()];
        let mut count = 0.0;
        for iy in 0..n {
            let y = -1.0 + (iy as f64 + 0.5) * h;
            for ix in 0..n {
                let x = -1.0 + (ix as f64 + 0.5) * h;
                if x * x + y * y > 1.0 {
                    continue;
                }
                count += 1.0;
                let v: Vec<f64> = terms.iter().map(|t| t.eval(x, y)).collect();
                for a in 0..v.len() {
                    for b in 0..v.len() {
                        gram[a * v.len() + b] += v[a] * v[b];
                    }
                }
            }
        }
        for a in 0..terms.len() {
            for b in 0..terms.len() {
                let g = gram[a * terms.len() + b] / count;
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((g - want).abs() < 2e-2, "gram[{a},{b}] = {g}");
            }
        }
    }

    #[test]
    fn analytic_gradient_matches_central_differences() {
        for j in 1..=36 {
            let z = Zernike::new(j).unwrap();
            for &(x, y) in &[(0.3, -0.2), (-0.7, 0.1), (0.05, 0.6), (-0.4, -0.55)] {
                let h = 1e-6;
                let (v, gx, gy) = z.value_and_grad(x, y);
                assert!((v - z.eval(x, y)).abs() < 1e-12);
                let fx = (z.eval(x + h, y) - z.eval(x - h, y)) / (2.0 * h);
                let fy = (z.eval(x, y + h) - z.eval(x, y - h)) / (2.0 * h);
                assert!(
                    (gx - fx).abs() < 1e-6 * (1.0 + fx.abs()),
                    "j={j} gx {gx} vs {fx}"
                );
                assert!(
                    (gy - fy).abs() < 1e-6 * (1.0 + fy.abs()),
                    "j={j} gy {gy} vs {fy}"
                );
            }
        }
    }

    #[test]
    fn radial_at_edge_is_one() {
        for j in 1..200 {
            let z = Zernike::new(j).unwrap();
            assert!(
                (z.radial(1.0) - 1.0).abs() < 1e-9,
                "j={j}: {}",
                z.radial(1.0)
            );
        }
    }
}
