//! Range checks of command-line numbers, run before any work: each names the flag, the range and
//! the value found. Limits are physical (a throughput level is a share in (0, 1)) or practical
//! (a table of more than a million rows is a mistake); `docs/notes/input-bounds.md` lists them.

use anyhow::{bail, Result};

/// `v` finite and within `lo..=hi`.
pub fn finite_in(flag: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<()> {
    if !(v.is_finite() && v >= lo && v <= hi) {
        bail!("{flag}: expected a finite number in [{lo}, {hi}]{unit}, got {v}");
    }
    Ok(())
}

/// `v` finite and strictly between `lo` and `hi`.
pub fn finite_open(flag: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<()> {
    if !(v.is_finite() && v > lo && v < hi) {
        bail!("{flag}: expected a finite number in ({lo}, {hi}){unit}, got {v}");
    }
    Ok(())
}

/// `v` finite and within `(lo, hi]`.
pub fn finite_above(flag: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<()> {
    if !(v.is_finite() && v > lo && v <= hi) {
        bail!("{flag}: expected a finite number in ({lo}, {hi}]{unit}, got {v}");
    }
    Ok(())
}

/// `n` within `lo..=hi`.
pub fn count_in(flag: &str, n: usize, lo: usize, hi: usize) -> Result<()> {
    if n < lo || n > hi {
        bail!("{flag}: expected a whole number in {lo}..={hi}, got {n}");
    }
    Ok(())
}

/// A focus in dioptres: finite and within +-[`MAX_DIOPTRES`].
pub fn dioptres(flag: &str, v: f64) -> Result<()> {
    finite_in(flag, v, -MAX_DIOPTRES, MAX_DIOPTRES, " D")
}

/// Largest |focus| accepted, dioptres (10 cm in front of the lens and beyond is 10 D; 1000 D is
/// a millimetre).
pub const MAX_DIOPTRES: f64 = 1000.0;

/// A `lo,hi` dioptre range: two finite values with `lo < hi`, not swapped.
pub fn range_d(flag: &str, v: &[f64]) -> Result<(f64, f64)> {
    if v.len() != 2 {
        bail!("{flag}: expected 2 values `lo,hi`, got {}", v.len());
    }
    dioptres(flag, v[0])?;
    dioptres(flag, v[1])?;
    if !(v[0] < v[1]) {
        bail!(
            "{flag}: expected `lo,hi` with lo < hi dioptres, got {},{} (swapped or empty)",
            v[0],
            v[1]
        );
    }
    Ok((v[0], v[1]))
}
