//! One CPU-feature probe for every SIMD path in the workspace.
//!
//! Every kernel with a vector path asks [`level`] which instruction set to use, so the whole
//! workspace runs one of three paths, chosen once per process:
//!
//! | [`SimdLevel`] | requires | used for |
//! | --- | --- | --- |
//! | `Baseline` | nothing | the portable scalar (auto-vectorised) code |
//! | `Avx2` | AVX2 and FMA | 256-bit kernels |
//! | `Avx512` | AVX-512 F, BW and VL, plus AVX2 and FMA | 512-bit kernels |
//!
//! The environment variable `SVAF_SIMD` (`baseline`, `avx2` or `avx512`) caps the level, so a test
//! run can force the baseline path, or the AVX2 path on an AVX-512 host. A cap above what the CPU
//! has falls back to the detected level; any other value is ignored. The level is read once, at
//! the first call, and never changes afterwards.
use std::sync::OnceLock;

/// The instruction-set level a SIMD kernel may use. Ordered: a higher level includes the lower.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum SimdLevel {
    /// Portable code only.
    Baseline,
    /// AVX2 with FMA.
    Avx2,
    /// AVX-512 F/BW/VL with AVX2 and FMA.
    Avx512,
}

impl SimdLevel {
    /// The name `SVAF_SIMD` takes for this level.
    pub fn name(self) -> &'static str {
        match self {
            SimdLevel::Baseline => "baseline",
            SimdLevel::Avx2 => "avx2",
            SimdLevel::Avx512 => "avx512",
        }
    }

    /// The level named `name` (as `SVAF_SIMD` spells it), if any.
    pub fn from_name(name: &str) -> Option<SimdLevel> {
        match name.trim().to_ascii_lowercase().as_str() {
            "baseline" | "scalar" | "none" => Some(SimdLevel::Baseline),
            "avx2" => Some(SimdLevel::Avx2),
            "avx512" => Some(SimdLevel::Avx512),
            _ => None,
        }
    }
}

/// The highest level this CPU supports, ignoring `SVAF_SIMD`.
pub fn detected() -> SimdLevel {
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma");
        let avx512 = avx2
            && std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl");
        if avx512 {
            SimdLevel::Avx512
        } else if avx2 {
            SimdLevel::Avx2
        } else {
            SimdLevel::Baseline
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        SimdLevel::Baseline
    }
}

/// The detected level capped by `cap` (the `SVAF_SIMD` value), if any.
pub fn capped(detected: SimdLevel, cap: Option<&str>) -> SimdLevel {
    match cap.and_then(SimdLevel::from_name) {
        Some(c) => c.min(detected),
        None => detected,
    }
}

/// The level every SIMD kernel of this process uses: [`detected`] capped by `SVAF_SIMD`.
pub fn level() -> SimdLevel {
    static LEVEL: OnceLock<SimdLevel> = OnceLock::new();
    *LEVEL.get_or_init(|| capped(detected(), std::env::var("SVAF_SIMD").ok().as_deref()))
}

/// Whether the AVX2 (with FMA) kernels may run.
#[inline]
pub fn avx2() -> bool {
    level() >= SimdLevel::Avx2
}

/// Whether the AVX-512 kernels may run.
#[inline]
pub fn avx512() -> bool {
    level() >= SimdLevel::Avx512
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cap_lowers_the_level_and_never_raises_it() {
        assert_eq!(capped(SimdLevel::Avx512, Some("avx2")), SimdLevel::Avx2);
        assert_eq!(
            capped(SimdLevel::Avx512, Some("baseline")),
            SimdLevel::Baseline
        );
        assert_eq!(capped(SimdLevel::Avx2, Some("avx512")), SimdLevel::Avx2);
        assert_eq!(capped(SimdLevel::Avx2, Some("nonsense")), SimdLevel::Avx2);
        assert_eq!(capped(SimdLevel::Baseline, None), SimdLevel::Baseline);
    }

    #[test]
    fn the_level_in_use_is_what_svaf_simd_asks_for() {
        let want = capped(detected(), std::env::var("SVAF_SIMD").ok().as_deref());
        assert_eq!(level(), want);
        if let Some(cap) = std::env::var("SVAF_SIMD")
            .ok()
            .as_deref()
            .and_then(SimdLevel::from_name)
        {
            assert!(level() <= cap);
        }
    }
}
