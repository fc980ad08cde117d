//! SLM pattern maths: spatially-varying phase ramps, their phase accumulation and quantisation.
//!
//! # Design notes
//!
//! Coordinates are `(x, y) = (col, row)` in SLM pixels; arrays are row-major (`index = y * width +
//! x`). A ramp of local frequency `nu` (cycles per SLM pixel, `ramp_cycles_per_px`) runs along one
//! explicit [`RampAxis`]; the prototype shows its ramps along the SLM's y axis (rows), i.e. the phase
//! changes from row to row: [`RampAxis::Rows`].
//!
//! **Continuous ramps (ours).** The phase is *accumulated* along the ramp axis: between pixel `k-1`
//! and pixel `k` of a line the phase advances by `2 pi nu[k]` (the frequency of the pixel being
//! entered). Counting from an anchor line `k_a` (phase `0` there), the phase of pixel `k` is
//! `2 pi * sum_{j = k_a+1..=k} nu[j]` for `k > k_a` and `-2 pi * sum_{j = k+1..=k_a} nu[j]` for
//! `k < k_a`. The finite difference of the phase along the axis is therefore exactly the target
//! frequency at every pixel, for any real (fractional-period) `nu`, and a step in `nu` changes the
//! slope of the phase without a jump in it: no phase defect at all along the axis. Across the axis,
//! neighbouring lines that carry different `nu` drift apart by `2 pi * sum (nu_a - nu_b)`, so a
//! focus map that varies *across* the ramp axis gives the ramp a cross-axis frequency component of
//! `sum_j d nu / d x`: anchoring in the middle line (the default of callers, see
//! [`default_anchor`]) halves its largest value. This is inherent to a phase-only ramp whose
//! frequency varies across its own direction; it is documented, not hidden.
//!
//! **Integer periods (the prototype).** The prototype rounds every ramp to an integer period of `P`
//! pixels, `nu = sign(nu) / round(1 / |nu|)`, and writes `phase = 2 pi (k mod P) / P` with the line
//! index `k` counted from `0`. [`integer_period_ramp`] reproduces the rounding; the phase is the same
//! accumulation applied to the rounded frequencies (phase defects at steps aside, the frequencies
//! are what sets the focus, and that is what the comparison tests look at).
//!
//! **Fixed-point phase.** Fast paths hold the phase in cycles as a `u32` where `2^32` is one cycle,
//! so wrapping modulo `2 pi` is the integer overflow ([`cycles_to_fixed`]); the top bits index a
//! phase-to-grey table ([`PhaseLut`]).
//!
//! Nothing here does I/O or prints; bad input is a [`ModelError`].

use crate::error::ModelError;

/// The SLM axis along which the ramp's phase changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RampAxis {
    /// The phase changes from row to row (along y). The prototype's convention.
    Rows,
    /// The phase changes from column to column (along x).
    Cols,
}

/// The prototype's anchor choice for accumulation: the middle line along the ramp axis.
pub fn default_anchor(len_along_axis: usize) -> usize {
    len_along_axis / 2
}

/// One cycle in the fixed-point phase representation (`2^32`).
pub const FIXED_ONE_CYCLE: f64 = 4_294_967_296.0;

/// Convert a phase step in cycles (any real, negative allowed) to its wrapping fixed-point form.
pub fn cycles_to_fixed(cycles: f64) -> u32 {
    let frac = cycles - cycles.floor();
    // frac in [0, 1); rounding may give exactly 2^32, which wraps to 0 (the same phase).
    ((frac * FIXED_ONE_CYCLE).round() as u64 & 0xFFFF_FFFF) as u32
}

/// The phase in cycles, in `[0, 1)`, of a fixed-point phase.
pub fn fixed_to_cycles(phase: u32) -> f64 {
    phase as f64 / FIXED_ONE_CYCLE
}

/// Accumulate the phase (in cycles, *not* wrapped) of a ramp whose local frequency is
/// `nu_cycles_per_px` (row-major, `width * height`), along `axis`, with phase `0` on the anchor
/// line `anchor` (a row index for [`RampAxis::Rows`], a column index for [`RampAxis::Cols`]).
///
/// This is the slow, obviously-correct reference (f64, one pixel at a time); fast generators are
/// tested against it. Errors: a size mismatch, an anchor outside the axis, a non-finite frequency.
pub fn accumulate_phase_cycles(
    nu_cycles_per_px: &[f64],
    width: usize,
    height: usize,
    axis: RampAxis,
    anchor: usize,
) -> Result<Vec<f64>, ModelError> {
    if nu_cycles_per_px.len() != width * height {
        return Err(ModelError::Size {
            name: "nu_cycles_per_px".into(),
            expected: width * height,
            got: nu_cycles_per_px.len(),
        });
    }
    let along = match axis {
        RampAxis::Rows => height,
        RampAxis::Cols => width,
    };
    if anchor >= along.max(1) {
        return Err(ModelError::Size {
            name: "anchor".into(),
            expected: along.saturating_sub(1),
            got: anchor,
        });
    }
    if let Some(bad) = nu_cycles_per_px.iter().find(|v| !v.is_finite()) {
        return Err(ModelError::OutOfRange {
            name: "nu_cycles_per_px".into(),
            got: *bad,
            expected: "finite ramp frequencies".into(),
        });
    }
    let idx = |line: usize, k: usize| match axis {
        RampAxis::Rows => k * width + line,
        RampAxis::Cols => line * width + k,
    };
    let lines = match axis {
        RampAxis::Rows => width,
        RampAxis::Cols => height,
    };
    let mut phase = vec![0.0; width * height];
    for line in 0..lines {
        let mut acc = 0.0;
        for k in anchor + 1..along {
            acc += nu_cycles_per_px[idx(line, k)];
            phase[idx(line, k)] = acc;
        }
        acc = 0.0;
        for k in (0..anchor).rev() {
            acc -= nu_cycles_per_px[idx(line, k + 1)];
            phase[idx(line, k)] = acc;
        }
    }
    Ok(phase)
}

/// The prototype's integer-period rounding: `sign(nu) / round(1 / |nu|)`, with periods limited to
/// `max_period_px` (a smaller `|nu|` than `1 / (2 max_period_px)` becomes `0`, a flat phase).
/// Periods below 2 pixels are not representable and are clamped to 2.
pub fn integer_period_ramp(nu_cycles_per_px: f64, max_period_px: u32) -> f64 {
    if !nu_cycles_per_px.is_finite() || nu_cycles_per_px == 0.0 {
        return 0.0;
    }
    let period = (1.0 / nu_cycles_per_px.abs()).round().max(2.0);
    if period > max_period_px as f64 {
        return 0.0;
    }
    nu_cycles_per_px.signum() / period
}

/// A phase-to-grey table: `2^bits` entries covering one cycle `[0, 2 pi)`; entry `k` is the grey
/// level to show for the phase at the centre of bin `k`, i.e. `(k + 0.5) / 2^bits` cycles.
#[derive(Debug, Clone, PartialEq)]
pub struct PhaseLut {
    bits: u32,
    grey: Vec<u8>,
}

impl PhaseLut {
    /// Build from a table of `2^bits` grey levels (`1 <= bits <= 16`).
    pub fn new(bits: u32, grey: Vec<u8>) -> Result<Self, ModelError> {
        if !(1..=16).contains(&bits) {
            return Err(ModelError::OutOfRange {
                name: "bits".into(),
                got: bits as f64,
                expected: "1..=16".into(),
            });
        }
        if grey.len() != 1 << bits {
            return Err(ModelError::Size {
                name: "grey".into(),
                expected: 1 << bits,
                got: grey.len(),
            });
        }
        Ok(Self { bits, grey })
    }

    /// Build by evaluating `grey_of_cycles(phase in cycles, [0,1))` at every bin centre.
    pub fn from_fn(bits: u32, grey_of_cycles: impl Fn(f64) -> u8) -> Result<Self, ModelError> {
        let n = 1usize << bits.min(16);
        let grey = (0..n)
            .map(|k| grey_of_cycles((k as f64 + 0.5) / n as f64))
            .collect();
        Self::new(bits, grey)
    }

    /// A linear SLM: grey `round(cycles * two_pi_grey)` wrapped into `0..two_pi_grey` (so phase
    /// `2 pi` is grey `two_pi_grey`, not shown).
    pub fn linear(bits: u32, two_pi_grey: f64) -> Result<Self, ModelError> {
        if !(two_pi_grey.is_finite() && two_pi_grey > 1.0 && two_pi_grey <= 256.0) {
            return Err(ModelError::OutOfRange {
                name: "two_pi_grey".into(),
                got: two_pi_grey,
                expected: "a grey level in (1, 256]".into(),
            });
        }
        Self::from_fn(bits, |c| {
            let g = (c * two_pi_grey).floor();
            g.clamp(0.0, 255.0) as u8
        })
    }

    /// Number of index bits.
    pub fn bits(&self) -> u32 {
        self.bits
    }

    /// The table (length `2^bits`).
    pub fn table(&self) -> &[u8] {
        &self.grey
    }

    /// Grey level for a fixed-point phase (top `bits` bits).
    #[inline(always)]
    pub fn grey_fixed(&self, phase: u32) -> u8 {
        self.grey[(phase >> (32 - self.bits)) as usize]
    }

    /// Grey level for a phase in cycles (any real; wrapped).
    pub fn grey_cycles(&self, cycles: f64) -> u8 {
        self.grey_fixed(cycles_to_fixed(cycles))
    }
}

/// Quantise phases (in cycles, any real) to grey levels through `lut`: the slow reference.
pub fn quantise_cycles(phase_cycles: &[f64], lut: &PhaseLut) -> Vec<u8> {
    phase_cycles.iter().map(|&c| lut.grey_cycles(c)).collect()
}

/// Estimate the local ramp frequency (cycles per pixel) of a line of phases in cycles by a
/// least-squares slope over the unwrapped samples. `wrapped` phases in `[0, 1)` are unwrapped
/// assuming `|nu| < 0.5`.
pub fn fit_frequency(phase_cycles: &[f64], wrapped: bool) -> f64 {
    let n = phase_cycles.len();
    if n < 2 {
        return 0.0;
    }
    let mut unwrapped = Vec::with_capacity(n);
    let mut prev = phase_cycles[0];
    let mut acc = phase_cycles[0];
    unwrapped.push(acc);
    for &p in &phase_cycles[1..] {
        let mut d = p - prev;
        if wrapped {
            d -= d.round();
        }
        acc += d;
        unwrapped.push(acc);
        prev = p;
    }
    let mean_k = (n as f64 - 1.0) / 2.0;
    let mean_p = unwrapped.iter().sum::<f64>() / n as f64;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (k, p) in unwrapped.iter().enumerate() {
        let dk = k as f64 - mean_k;
        sxy += dk * (p - mean_p);
        sxx += dk * dk;
    }
    sxy / sxx
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accumulated_phase_difference_equals_target_frequency() {
        let (w, h) = (3, 50);
        let nu: Vec<f64> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                0.01 * x as f64 + if y < 20 { 0.1 } else { 0.2371 }
            })
            .collect();
        let ph = accumulate_phase_cycles(&nu, w, h, RampAxis::Rows, 25).unwrap();
        for x in 0..w {
            assert_eq!(ph[25 * w + x], 0.0);
            for y in 1..h {
                let d = ph[y * w + x] - ph[(y - 1) * w + x];
                assert!((d - nu[y * w + x]).abs() < 1e-12, "x={x} y={y} d={d}");
            }
        }
    }

    #[test]
    fn cols_axis_is_the_transpose() {
        let (w, h) = (7, 4);
        let nu: Vec<f64> = (0..w * h).map(|i| (i as f64 * 0.37).sin() * 0.2).collect();
        let t: Vec<f64> = (0..w * h).map(|i| nu[(i % h) * w + i / h]).collect();
        let a = accumulate_phase_cycles(&nu, w, h, RampAxis::Cols, 3).unwrap();
        let b = accumulate_phase_cycles(&t, h, w, RampAxis::Rows, 3).unwrap();
        for i in 0..w * h {
            assert_eq!(a[(i % h) * w + i / h], b[i]);
        }
    }

    #[test]
    fn bad_input_is_rejected() {
        assert!(accumulate_phase_cycles(&[0.0; 5], 2, 2, RampAxis::Rows, 0).is_err());
        assert!(accumulate_phase_cycles(&[0.0; 4], 2, 2, RampAxis::Rows, 2).is_err());
        assert!(
            accumulate_phase_cycles(&[0.0, f64::NAN, 0.0, 0.0], 2, 2, RampAxis::Rows, 0).is_err()
        );
        assert!(PhaseLut::new(8, vec![0; 255]).is_err());
        assert!(PhaseLut::linear(8, 0.5).is_err());
    }

    #[test]
    fn integer_period_rounds_like_the_prototype() {
        assert_eq!(integer_period_ramp(0.24, 1000), 0.25);
        assert_eq!(integer_period_ramp(-0.23, 1000), -0.25);
        assert_eq!(integer_period_ramp(0.22, 1000), 0.2);
        assert_eq!(integer_period_ramp(0.0, 1000), 0.0);
        assert_eq!(integer_period_ramp(1e-4, 1000), 0.0);
    }

    #[test]
    fn fixed_point_round_trip_and_lut() {
        for c in [-1.25, -0.5, 0.0, 0.3, 0.999_999, 7.75] {
            let back = fixed_to_cycles(cycles_to_fixed(c));
            let want = c - c.floor();
            let d = (back - want).abs();
            assert!(d.min(1.0 - d) < 1e-9, "{c}");
        }
        let lut = PhaseLut::linear(12, 256.0).unwrap();
        assert_eq!(lut.grey_cycles(0.0), 0);
        assert_eq!(lut.grey_cycles(0.5), 128);
        assert_eq!(lut.grey_cycles(-0.001), 255);
    }

    #[test]
    fn fitted_frequency_of_wrapped_ramp() {
        let nu = 0.2137;
        let p: Vec<f64> = (0..400).map(|k| (k as f64 * nu).rem_euclid(1.0)).collect();
        assert!((fit_frequency(&p, true) - nu).abs() < 1e-12);
        let p: Vec<f64> = (0..400)
            .map(|k| (-(k as f64) * nu).rem_euclid(1.0))
            .collect();
        assert!((fit_frequency(&p, true) + nu).abs() < 1e-12);
    }
}
