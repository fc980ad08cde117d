//! Sampling specifications: explicit values, checked against aliasing.
//!
//! # Grids
//! - Pupil (plane P2): `pupil_n x pupil_n` samples spanning the stop diameter exactly,
//!   `dx = 2 R2 / pupil_n`, sample centres at `(i - (pupil_n - 1)/2) dx` (symmetric, x = columns).
//! - Sensor (fine): the `fft_n`-point DFT of the zero-padded pupil gives the field at
//!   `u_k = k du`, `du = lambda f0 / (fft_n dx)`, `k` in `(-fft_n/2, fft_n/2]`; `u = 0` is the crop
//!   centre. The field of view is `lambda f0 / dx`, about `pupil_n` sensor pixels in the prototype.
//! - Crop: `crop_rows x crop_cols` sensor pixels of pitch `p`; pixel `(r, c)` has its centre at
//!   `((c - (cols-1)/2) p, (r - (rows-1)/2) p)`.
//!
//! # Guards
//! - `fft_n >= 2 pupil_n`: the intensity (autocorrelation of the pupil) is then not aliased.
//! - The crop plus one fine sample each side must lie inside the fine grid.
//! - At evaluation, rays may not land so far from the crop centre that the periodic DFT wraps them
//!   back into the crop (checked per frame from the pupil phase; see `psf::pupil`).

use crate::error::ModelError;
use serde::{Deserialize, Serialize};

/// The sampling of a PSF computation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct SamplingSpec {
    /// Pupil samples across the stop diameter.
    pub pupil_n: usize,
    /// DFT length (>= 2 pupil_n).
    pub fft_n: usize,
    /// Crop height in sensor pixels (rows, y).
    pub crop_rows: usize,
    /// Crop width in sensor pixels (columns, x).
    pub crop_cols: usize,
}

impl SamplingSpec {
    /// Pupil `n`, DFT `2n`, a square crop.
    pub fn new(pupil_n: usize, crop: usize) -> Self {
        Self {
            pupil_n,
            fft_n: 2 * pupil_n,
            crop_rows: crop,
            crop_cols: crop,
        }
    }

    /// Structural checks that do not depend on the optics.
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.pupil_n < 8 {
            return Err(ModelError::OutOfRange {
                name: "pupil_n".into(),
                got: self.pupil_n as f64,
                expected: "at least 8 samples".into(),
            });
        }
        if self.fft_n < 2 * self.pupil_n {
            return Err(ModelError::Aliasing {
                what: "fft_n / pupil_n".into(),
                got: self.fft_n as f64 / self.pupil_n as f64,
                expected: ">= 2 (the intensity spectrum spans twice the pupil)".into(),
                hint: format!("use fft_n >= {}", 2 * self.pupil_n),
            });
        }
        if self.crop_rows == 0 || self.crop_cols == 0 {
            return Err(ModelError::OutOfRange {
                name: "crop".into(),
                got: 0.0,
                expected: "at least one pixel each way".into(),
            });
        }
        Ok(())
    }
}

/// Keys' cubic convolution kernel (`a = -1/2`): interpolates exactly up to quadratics, with a
/// flat passband (the linear hat's response is `sinc^2`, 0.81 at half the Nyquist rate).
pub const KEYS_A: f64 = -0.5;

/// Antiderivative of Keys' cubic convolution kernel, from -inf to `t`.
pub fn keys_integral(t: f64) -> f64 {
    let a = KEYS_A;
    let x = t.abs();
    let half = if x >= 2.0 {
        0.5
    } else if x <= 1.0 {
        (a + 2.0) * x.powi(4) / 4.0 - (a + 3.0) * x.powi(3) / 3.0 + x
    } else {
        let f = |s: f64| {
            a * s.powi(4) / 4.0 - 5.0 * a * s.powi(3) / 3.0 + 4.0 * a * s * s - 4.0 * a * s
        };
        (a + 2.0) / 4.0 - (a + 3.0) / 3.0 + 1.0 + f(x) - f(1.0)
    };
    if t >= 0.0 {
        0.5 + half
    } else {
        0.5 - half
    }
}

/// Pixel integration along one axis: pixel `m` collects `sum_k w[m][k] I_k` from the fine samples,
/// where `w` integrates the cubic-convolution (Keys) interpolant of the samples over the pixel's
/// width. At `fft_n = 2 pupil_n` the intensity is sampled at exactly its Nyquist rate; a
/// piecewise-linear interpolant misfits an in-focus PSF against an 8x reference by several
/// sigma in the focus gain, the cubic one does not (`docs/notes/calibration-sampling.md`).
/// The weights of a fine sample over a full tiling of pixels sum to one (energy is conserved).
#[derive(Debug, Clone)]
pub struct PixelAxis {
    /// Lowest fine index `k` (signed) used by any pixel.
    pub k_min: i64,
    /// Number of fine samples used, `k_min .. k_min + n_k`.
    pub n_k: usize,
    /// For pixel m: first local fine index (into `0..n_k`) and its weights.
    pub taps: Vec<(usize, Vec<f64>)>,
}

impl PixelAxis {
    /// Weights for `n_px` pixels of pitch `pitch_m`, centred on u = 0, fine spacing `du_m`.
    pub fn new(n_px: usize, pitch_m: f64, du_m: f64, fft_n: usize) -> Result<Self, ModelError> {
        let centre = (n_px as f64 - 1.0) / 2.0;
        let lo = (-centre * pitch_m - 0.5 * pitch_m) / du_m - 2.0;
        let hi = ((n_px as f64 - 1.0 - centre) * pitch_m + 0.5 * pitch_m) / du_m + 2.0;
        let k_min = lo.floor() as i64;
        let k_max = hi.ceil() as i64;
        let half = (fft_n / 2) as i64;
        if k_min <= -half || k_max >= half {
            return Err(ModelError::Aliasing {
                what: "crop width over field of view".into(),
                got: (k_max - k_min) as f64 / fft_n as f64,
                expected: "< 1 (the crop must lie inside the DFT field of view)".into(),
                hint: format!(
                    "{n_px} px of {:.3} um need {} fine samples of {:.3} um; raise pupil_n or crop less",
                    pitch_m * 1e6,
                    k_max - k_min,
                    du_m * 1e6
                ),
            });
        }
        let n_k = (k_max - k_min + 1) as usize;
        let mut taps = Vec::with_capacity(n_px);
        for m in 0..n_px {
            let c = (m as f64 - centre) * pitch_m;
            let a = (c - 0.5 * pitch_m) / du_m;
            let b = (c + 0.5 * pitch_m) / du_m;
            let k0 = (a.floor() as i64 - 2).max(k_min);
            let k1 = (b.ceil() as i64 + 2).min(k_max);
            let mut w = Vec::with_capacity((k1 - k0 + 1) as usize);
            for k in k0..=k1 {
                let kf = k as f64;
                w.push(keys_integral(b - kf) - keys_integral(a - kf));
            }
            taps.push(((k0 - k_min) as usize, w));
        }
        Ok(Self { k_min, n_k, taps })
    }

    /// DFT bin of local fine index `i`.
    pub fn bin(&self, i: usize, fft_n: usize) -> usize {
        (self.k_min + i as i64).rem_euclid(fft_n as i64) as usize
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_weights_conserve_energy_and_integrate_linear_functions() {
        let ax = PixelAxis::new(9, 3.72, 1.8, 64).unwrap();
        // A constant density of 1 per fine sample gives p/du per pixel.
        for (k0, w) in &ax.taps {
            let s: f64 = w.iter().sum();
            assert!((s - 3.72 / 1.8).abs() < 1e-12, "{s} at {k0}");
        }
        // A linear density is integrated exactly by the piecewise-linear rule.
        let centre = 4.0;
        for (m, (k0, w)) in ax.taps.iter().enumerate() {
            let got: f64 = w
                .iter()
                .enumerate()
                .map(|(i, wi)| wi * ((ax.k_min + (k0 + i) as i64) as f64 * 1.8))
                .sum::<f64>()
                * 1.8;
            let c = (m as f64 - centre) * 3.72;
            let want = c * 3.72; // integral of u over [c - p/2, c + p/2]
            assert!((got - want).abs() < 1e-9, "pixel {m}: {got} vs {want}");
        }
    }

    #[test]
    fn crop_larger_than_field_of_view_is_refused() {
        assert!(matches!(
            PixelAxis::new(40, 3.72, 1.8, 64),
            Err(ModelError::Aliasing { .. })
        ));
        assert!(SamplingSpec {
            pupil_n: 64,
            fft_n: 100,
            crop_rows: 8,
            crop_cols: 8
        }
        .validate()
        .is_err());
    }
}
