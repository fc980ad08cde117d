//! The allocation budget: every size that comes from input (image and pupil sizes, FFT lengths,
//! sample and page counts) is checked here before anything is allocated, so a request that would
//! need more memory than the budget is refused with the number of bytes it would need instead of
//! aborting in the allocator.
//!
//! The budget is [`DEFAULT_LIMIT_BYTES`] (4 GiB), or the environment variable
//! `SVAF_MEMORY_BUDGET_BYTES` (a whole number of bytes) when set.

/// The default budget: 4 GiB.
pub const DEFAULT_LIMIT_BYTES: u64 = 4 << 30;

/// The environment variable that overrides the budget (bytes).
pub const ENV_VAR: &str = "SVAF_MEMORY_BUDGET_BYTES";

/// A request over the budget.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{what} would need {bytes} bytes ({gib:.1} GiB), more than the memory budget of {limit} bytes \
     ({limit_gib:.1} GiB; set {ENV_VAR} to change it)",
    gib = *bytes as f64 / (1u64 << 30) as f64,
    limit_gib = *limit as f64 / (1u64 << 30) as f64
)]
pub struct BudgetError {
    /// What was asked for, with the input that sized it.
    pub what: String,
    /// Bytes it would need (saturating at `u64::MAX`).
    pub bytes: u64,
    /// The budget, bytes.
    pub limit: u64,
}

/// The budget in bytes: `SVAF_MEMORY_BUDGET_BYTES` if set to a whole number, else
/// [`DEFAULT_LIMIT_BYTES`].
pub fn limit_bytes() -> u64 {
    std::env::var(ENV_VAR)
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .unwrap_or(DEFAULT_LIMIT_BYTES)
}

/// The product of `factors` in bytes, saturating at `u64::MAX` (never overflows).
pub fn bytes_of(factors: &[u64]) -> u64 {
    let mut acc: u128 = 1;
    for &f in factors {
        acc = acc.saturating_mul(f as u128);
    }
    u64::try_from(acc).unwrap_or(u64::MAX)
}

/// `Ok` when `bytes` fit the budget; else a [`BudgetError`] naming `what`.
pub fn check_bytes(what: impl Into<String>, bytes: u64) -> Result<(), BudgetError> {
    let limit = limit_bytes();
    if bytes > limit {
        return Err(BudgetError {
            what: what.into(),
            bytes,
            limit,
        });
    }
    Ok(())
}

/// `Ok` when an allocation of `count` elements of `elem_bytes` each (the product of `dims`) fits.
pub fn check(what: impl Into<String>, dims: &[u64], elem_bytes: u64) -> Result<(), BudgetError> {
    let mut f = dims.to_vec();
    f.push(elem_bytes);
    check_bytes(what, bytes_of(&f))
}

/// Largest pupil sampling accepted (`pupil_n`): 4096 samples across the pupil.
pub const MAX_PUPIL_N: usize = 4096;
/// Smallest pupil sampling (the model's own floor).
pub const MIN_PUPIL_N: usize = 8;
/// Largest DFT length as a multiple of the pupil samples (`fft_factor`).
pub const MAX_FFT_FACTOR: usize = 16;
/// Largest square crop of a PSF model, pixels.
pub const MAX_CROP_PX: usize = 4096;

/// A size out of its range, or over the budget.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SizeError {
    #[error("{name} = {got}: expected {expected}")]
    Range {
        name: String,
        got: String,
        expected: String,
    },
    #[error(transparent)]
    Budget(#[from] BudgetError),
}

/// `Ok` when `lo <= n <= hi`; else a [`SizeError::Range`] naming `name`.
pub fn check_count(name: &str, n: usize, lo: usize, hi: usize) -> Result<(), SizeError> {
    if n < lo || n > hi {
        return Err(SizeError::Range {
            name: name.into(),
            got: n.to_string(),
            expected: format!("a whole number in {lo}..={hi}"),
        });
    }
    Ok(())
}

/// Bytes a pupil-plane PSF model holds while it evaluates one frame: three complex DFT-sized
/// planes (field, scratch, intensity spectrum) and about sixteen real pupil-sized planes
/// (aperture, phase, Zernike basis rows, gradients), plus the crop. An estimate within a small
/// factor, used only to refuse requests far beyond the machine.
pub fn pupil_model_bytes(pupil_n: usize, fft_n: usize, crop: usize) -> u64 {
    let (p, f, c) = (pupil_n as u64, fft_n as u64, crop as u64);
    bytes_of(&[f, f, 48])
        .saturating_add(bytes_of(&[p, p, 128]))
        .saturating_add(bytes_of(&[c, c, 64]))
}

/// Check a pupil model's sizes: `pupil_n` in [`MIN_PUPIL_N`]..=[`MAX_PUPIL_N`], `fft_n` at
/// least twice `pupil_n` and at most [`MAX_FFT_FACTOR`] times, `crop` in 1..=[`MAX_CROP_PX`],
/// and [`pupil_model_bytes`] within the budget. `names` are the input's names of the three
/// (flags or keys), used in the messages.
pub fn check_pupil_model(
    names: [&str; 3],
    pupil_n: usize,
    fft_n: usize,
    crop: usize,
) -> Result<(), SizeError> {
    check_count(names[0], pupil_n, MIN_PUPIL_N, MAX_PUPIL_N)?;
    if fft_n < 2 * pupil_n || fft_n > MAX_FFT_FACTOR * pupil_n {
        return Err(SizeError::Range {
            name: names[1].into(),
            got: format!("a DFT of {fft_n} samples for {pupil_n} pupil samples"),
            expected: format!(
                "2 to {MAX_FFT_FACTOR} times the pupil samples (2 = the intensity's Nyquist rate)"
            ),
        });
    }
    check_count(names[2], crop, 1, MAX_CROP_PX)?;
    check_bytes(
        format!(
            "a PSF model with {} = {pupil_n}, a {fft_n}-sample DFT and {} = {crop}",
            names[0], names[2]
        ),
        pupil_model_bytes(pupil_n, fft_n, crop),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn product_saturates_instead_of_overflowing() {
        assert_eq!(bytes_of(&[u64::MAX, u64::MAX, 16]), u64::MAX);
        assert_eq!(bytes_of(&[1000, 1000, 8]), 8_000_000);
    }

    #[test]
    fn over_budget_names_the_bytes() {
        // 100000 x 100000 f64 = 8e10 bytes: over the default 4 GiB.
        let e = check("a 100000x100000 image", &[100_000, 100_000], 8).unwrap_err();
        assert_eq!(e.bytes, 80_000_000_000);
        let msg = e.to_string();
        assert!(msg.contains("80000000000 bytes"), "{msg}");
        assert!(msg.contains("a 100000x100000 image"), "{msg}");
        assert!(check("small", &[64, 64], 8).is_ok());
    }

    #[test]
    fn pupil_model_limits() {
        let n = ["pupil_n", "fft", "crop"];
        assert!(check_pupil_model(n, 128, 384, 64).is_ok());
        let e = check_pupil_model(n, 100_000, 200_000, 64).unwrap_err();
        assert!(e.to_string().contains("pupil_n = 100000"), "{e}");
        let e = check_pupil_model(n, 128, 0, 64).unwrap_err();
        assert!(e.to_string().starts_with("fft = "), "{e}");
        // 4096 x 16 = a 65536-sample DFT: 65536^2 x 48 bytes, over 4 GiB.
        let e = check_pupil_model(n, 4096, 65536, 64).unwrap_err();
        assert!(matches!(e, SizeError::Budget(_)), "{e}");
    }
}
