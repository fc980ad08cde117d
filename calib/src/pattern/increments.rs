//! Stage 1: camera-space dioptres -> wrapping fixed-point ramp steps, with the clip counts.

use super::{CameraSteps, ClipReport, FocusMap, PatternError, RampMap, RampMode};
use rayon::prelude::*;
use svaf_model::slm;

/// Stage 1: dioptres -> fixed-point ramp steps, clipping to `range_d` (or failing when `strict`).
/// NaN becomes the rest focus (`nu = 0`).
pub fn focus_to_increments(
    focus: &FocusMap,
    map: &RampMap,
    range_d: (f64, f64),
    mode: RampMode,
    strict: bool,
) -> Result<(CameraSteps, ClipReport), PatternError> {
    let mut steps = CameraSteps {
        width: focus.width,
        height: focus.height,
        steps: Vec::new(),
    };
    let rep = focus_to_increments_into(focus, map, range_d, mode, strict, &mut steps)?;
    Ok((steps, rep))
}

/// [`focus_to_increments`] into a reusable buffer (the per-frame path: no allocation).
pub fn focus_to_increments_into(
    focus: &FocusMap,
    map: &RampMap,
    range_d: (f64, f64),
    mode: RampMode,
    strict: bool,
    out: &mut CameraSteps,
) -> Result<ClipReport, PatternError> {
    map.validate()?;
    if focus.dioptres.len() != focus.width * focus.height {
        return Err(PatternError::Size {
            what: "focus map".into(),
            expected: format!("{} values", focus.width * focus.height),
            got: format!("{}", focus.dioptres.len()),
        });
    }
    let (lo, hi) = range_d;
    // One parallel pass: steps and statistics per chunk.
    let scale = slm::FIXED_ONE_CYCLE / map.gain_d_per_cpx;
    let offset = map.offset_d;
    out.width = focus.width;
    out.height = focus.height;
    out.steps.resize(focus.dioptres.len(), 0);
    let steps = &mut out.steps;
    #[derive(Clone, Copy)]
    struct Stats {
        rep: ClipReport,
        min: f64,
        max: f64,
        first_nan: Option<usize>,
    }
    let chunk = 16384;
    let stats = steps
        .par_chunks_mut(chunk)
        .zip(focus.dioptres.par_chunks(chunk))
        .enumerate()
        .map(|(c, (dst, src))| {
            let mut st = Stats {
                rep: ClipReport::default(),
                min: f64::INFINITY,
                max: f64::NEG_INFINITY,
                first_nan: None,
            };
            // Statistics (rarely non-zero): a cheap branch-free count, fused with the steps on
            // the common path.
            let fused = mode == RampMode::Continuous && map.field.is_none();
            let (nan, below, above) = if fused {
                kernels::steps(dst, src, offset, scale, (lo, hi), (lo as f32, hi as f32))
            } else {
                kernels::count(src, lo as f32, hi as f32)
            };
            st.rep = ClipReport {
                nan: nan as usize,
                below: below as usize,
                above: above as usize,
            };
            if nan + below + above > 0 {
                for (k, &d) in src.iter().enumerate() {
                    let d = d as f64;
                    if d.is_nan() {
                        st.first_nan.get_or_insert(c * chunk + k);
                    } else {
                        st.min = st.min.min(d);
                        st.max = st.max.max(d);
                    }
                }
            }
            match mode {
                RampMode::Continuous if map.field.is_some() => {
                    // Field terms: the offset depends on the camera pixel (the slower path).
                    for (k, (o, &d)) in dst.iter_mut().zip(src).enumerate() {
                        let i = c * chunk + k;
                        let (x, y) = ((i % focus.width) as f64, (i / focus.width) as f64);
                        let d = d as f64;
                        let nu = if d.is_nan() {
                            0.0
                        } else {
                            map.ramp_at(d.clamp(lo, hi), x, y)
                        };
                        *o = slm::cycles_to_fixed(nu);
                    }
                }
                RampMode::Continuous => {} // done above (fused with the counts)
                RampMode::IntegerPeriod { max_period_px } => {
                    for (k, (o, &d)) in dst.iter_mut().zip(src).enumerate() {
                        let i = c * chunk + k;
                        let (x, y) = ((i % focus.width) as f64, (i / focus.width) as f64);
                        let d = d as f64;
                        let nu = if d.is_nan() {
                            0.0
                        } else {
                            map.ramp_at(d.clamp(lo, hi), x, y)
                        };
                        *o = slm::cycles_to_fixed(slm::integer_period_ramp(nu, max_period_px));
                    }
                }
            }
            st
        })
        .reduce_with(|a, b| Stats {
            rep: ClipReport {
                nan: a.rep.nan + b.rep.nan,
                below: a.rep.below + b.rep.below,
                above: a.rep.above + b.rep.above,
            },
            min: a.min.min(b.min),
            max: a.max.max(b.max),
            first_nan: a.first_nan.or(b.first_nan),
        });
    let rep = stats.map_or(ClipReport::default(), |s| s.rep);
    if strict {
        if let Some(st) = stats {
            if let Some(k) = st.first_nan {
                return Err(PatternError::NanFocus {
                    count: rep.nan,
                    x: k % focus.width,
                    y: k / focus.width,
                });
            }
            if rep.below + rep.above > 0 {
                return Err(PatternError::OutOfRange {
                    count: rep.below + rep.above,
                    lo,
                    hi,
                    min: st.min,
                    max: st.max,
                });
            }
        }
    }
    Ok(rep)
}

/// Stage-1 loops, compiled for AVX2 when [`svaf_model::simd::avx2`] allows it (same arithmetic,
/// wider lanes).
pub(super) mod kernels {
    /// `fn NAME(args) -> R { body }`: the function `NAME`, which runs `NAME::avx2` (an AVX2 build
    /// of the body) when [`svaf_model::simd::avx2`] allows it and `NAME::portable` otherwise;
    /// both builds stay callable, for the tests.
    macro_rules! dispatch {
        ($(#[$m:meta])* fn $name:ident($($a:ident: $t:ty),*) -> $r:ty $body:block) => {
            $(#[$m])*
            pub(in crate::pattern) fn $name($($a: $t),*) -> $r {
                #[cfg(target_arch = "x86_64")]
                {
                    if svaf_model::simd::avx2() {
                        // SAFETY: `simd::avx2()` implies AVX2 on this CPU.
                        return unsafe { $name::avx2($($a),*) };
                    }
                }
                $name::portable($($a),*)
            }

            #[doc = concat!("The builds of `", stringify!($name), "`: portable and AVX2.")]
            pub(in crate::pattern) mod $name {
                /// The portable build.
                #[inline(always)]
                pub(in crate::pattern) fn portable($($a: $t),*) -> $r $body

                /// The AVX2 build.
                #[cfg(target_arch = "x86_64")]
                #[target_feature(enable = "avx2")]
                pub(in crate::pattern) unsafe fn avx2($($a: $t),*) -> $r {
                    portable($($a),*)
                }
            }
        };
    }

    dispatch! {
        /// NaN, below-`lo` and above-`hi` counts (branch-free).
        fn count(src: &[f32], lo: f32, hi: f32) -> (u32, u32, u32) {
            let (mut nan, mut below, mut above) = (0u32, 0u32, 0u32);
            for &d in src {
                nan += d.is_nan() as u32;
                below += (d < lo) as u32;
                above += (d > hi) as u32;
            }
            (nan, below, above)
        }
    }

    dispatch! {
        /// `round((clamp(d, lo, hi) - offset) * scale)` modulo `2^32`; NaN gives 0 (the rest
        /// focus). Branch-free: adding 1.5 * 2^52 leaves the rounded integer (two's complement,
        /// so wrapping) in the low mantissa bits (|value| < 2^51). Vectorises; no libm rounding.
        /// Also returns [`count()`]'s counts against `range32` (one pass over the chunk).
        fn steps(
            dst: &mut [u32],
            src: &[f32],
            offset: f64,
            scale: f64,
            range: (f64, f64),
            range32: (f32, f32)
        ) -> (u32, u32, u32) {
            const MAGIC: f64 = 6_755_399_441_055_744.0;
            let (lo, hi) = range;
            let (mut nan, mut below, mut above) = (0u32, 0u32, 0u32);
            for (o, &d) in dst.iter_mut().zip(src) {
                nan += d.is_nan() as u32;
                below += (d < range32.0) as u32;
                above += (d > range32.1) as u32;
                let d = d as f64;
                #[allow(clippy::eq_op)]
                let dc = if d == d { d } else { offset };
                let dc = if dc < lo { lo } else { dc };
                let dc = if dc > hi { hi } else { dc };
                *o = ((dc - offset) * scale + MAGIC).to_bits() as u32;
            }
            (nan, below, above)
        }
    }
}
