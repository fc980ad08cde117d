//! Detector noise: Poisson shot noise (normal above 50 e-), Gaussian read noise, quantisation.

use crate::image::GreyImage;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use rayon::prelude::*;

/// Detector noise and quantisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Electrons at full scale (value 1.0).
    pub full_well_e: f64,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
    /// ADC bits.
    pub bits: u32,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            full_well_e: 10_000.0,
            read_noise_e: 3.0,
            bits: 10,
        }
    }
}

/// Apply detector noise and quantisation in place; `stream` separates captures and views.
pub fn apply_noise(img: &mut GreyImage, noise: &NoiseModel, seed: u64, stream: u64) {
    let w = img.width;
    let full = noise.full_well_e;
    let max_dn = ((1u64 << noise.bits) - 1) as f64;
    let read = Normal::new(0.0, noise.read_noise_e.max(0.0)).expect("read noise");
    let read_var = noise.read_noise_e.powi(2);
    img.data.par_chunks_mut(w).enumerate().for_each(|(row, r)| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ ((row as u64) << 1),
        );
        let unit = Normal::new(0.0, 1.0).expect("unit normal");
        for v in r.iter_mut() {
            let lambda = (*v as f64).max(0.0) * full;
            let e = if lambda < 50.0 {
                let shot = if lambda <= 0.0 {
                    0.0
                } else {
                    Poisson::new(lambda).expect("poisson").sample(&mut rng)
                };
                shot + read.sample(&mut rng)
            } else {
                // Normal approximation of the shot noise plus the read noise: one draw.
                lambda + (lambda + read_var).sqrt() * unit.sample(&mut rng)
            };
            let dn = (e / full * max_dn).round().clamp(0.0, max_dn);
            *v = (dn / max_dn) as f32;
        }
    });
}
