//! Stage 2: fill the steps along the warp's runs, accumulate the phase and quantise it; and the
//! slow per-pixel twin.

use super::runs::Runs;
use super::{CameraSteps, FocusMap, PatternError, RampMap, RampMode, SlmGeometry, Warp};
use rayon::prelude::*;
#[cfg(target_arch = "x86_64")]
use svaf_model::simd;
use svaf_model::slm::{self, PhaseLut, RampAxis};

/// Split the rows (`w` wide) of `half` into `nstrips` column strips of `strip_w`.
fn split_strips<T>(half: &mut [T], w: usize, strip_w: usize, nstrips: usize) -> Vec<Vec<&mut [T]>> {
    let mut parts: Vec<Vec<&mut [T]>> = (0..nstrips).map(|_| Vec::new()).collect();
    for row in half.chunks_mut(w) {
        let mut rest = row;
        for part in parts.iter_mut() {
            let take = strip_w.min(rest.len());
            let (seg, tail) = rest.split_at_mut(take);
            part.push(seg);
            rest = tail;
        }
    }
    parts
}

/// One job of the row-axis render: one half (rows below or above the anchor) of one strip.
pub(super) struct RowJob<'a> {
    pub(super) runs: &'a Runs,
    pub(super) steps: &'a [u32],
    pub(super) outside: u32,
    pub(super) anchor: usize,
    pub(super) strip: usize,
    pub(super) n: usize,
}

impl RowJob<'_> {
    /// [`RowJob::run`], compiled for AVX-512 (BW: one instruction narrows 16 phases to bytes) or
    /// AVX2, used when [`svaf_model::simd::avx512`] or [`svaf_model::simd::avx2`] allows it (same
    /// integer arithmetic, wider lanes).
    fn run_dispatch<T: Copy>(
        &self,
        is_lower: bool,
        rows: &mut [&mut [T]],
        emit: &impl Fn(u32) -> T,
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if simd::avx512() {
                // SAFETY: `simd::avx512()` implies AVX-512 F/BW/VL and AVX2 on this CPU.
                return unsafe { self.run_avx512(is_lower, rows, emit) };
            }
            if simd::avx2() {
                // SAFETY: `simd::avx2()` implies AVX2 on this CPU.
                return unsafe { self.run_avx2(is_lower, rows, emit) };
            }
        }
        self.run(is_lower, rows, emit)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
    pub(super) unsafe fn run_avx512<T: Copy>(
        &self,
        is_lower: bool,
        rows: &mut [&mut [T]],
        emit: &impl Fn(u32) -> T,
    ) {
        self.run(is_lower, rows, emit)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn run_avx2<T: Copy>(
        &self,
        is_lower: bool,
        rows: &mut [&mut [T]],
        emit: &impl Fn(u32) -> T,
    ) {
        self.run(is_lower, rows, emit)
    }

    /// Accumulate outwards from the anchor: the buffer keeps the previous row's steps, so each
    /// fill writes only the row's changed segments; accumulation and output are one pass.
    #[inline(always)]
    pub(super) fn run<T: Copy>(
        &self,
        is_lower: bool,
        rows: &mut [&mut [T]],
        emit: &impl Fn(u32) -> T,
    ) {
        let n = self.n;
        let mut phase = vec![0u32; n];
        let mut buf = vec![0u32; n + 4];
        let (runs, a, s) = (self.runs, self.anchor, self.strip);
        if is_lower {
            // rows[k] is SLM row a + k; row a has phase 0.
            for (k, dst) in rows.iter_mut().enumerate() {
                let dst = &mut dst[..n];
                if k == 0 {
                    for d in dst.iter_mut() {
                        *d = emit(0);
                    }
                    continue;
                }
                runs.fill(a + k, s, self.steps, self.outside, &mut buf);
                for ((p, b), d) in phase.iter_mut().zip(&buf[..n]).zip(dst.iter_mut()) {
                    *p = p.wrapping_add(*b);
                    *d = emit(*p);
                }
            }
        } else {
            // rows[k] is SLM row k < a; phase(y - 1) = phase(y) - step(y).
            for y in (1..=a).rev() {
                runs.fill(y, s, self.steps, self.outside, &mut buf);
                let dst = &mut rows[y - 1][..n];
                for ((p, b), d) in phase.iter_mut().zip(&buf[..n]).zip(dst.iter_mut()) {
                    *p = p.wrapping_sub(*b);
                    *d = emit(*p);
                }
            }
        }
    }
}

/// The generic kernel: for every SLM pixel, the accumulated fixed-point phase, mapped by `emit`
/// into the output element `T` (grey `u8`, or the raw phase `u32`).
fn render_generic<T: Send + Copy + Default>(
    geom: &SlmGeometry,
    warp: &Warp,
    steps: &CameraSteps,
    outside: u32,
    out: &mut [T],
    emit: impl Fn(u32) -> T + Sync,
) -> Result<(), PatternError> {
    let (w, h) = (geom.width, geom.height);
    if out.len() != w * h || (w, h) != warp.slm_size {
        return Err(PatternError::Size {
            what: "output".into(),
            expected: format!("{} x {} (the warp's SLM)", warp.slm_size.0, warp.slm_size.1),
            got: format!("{w} x {h} ({} values)", out.len()),
        });
    }
    if steps.steps.len() != steps.width * steps.height
        || (steps.width, steps.height) != warp.camera_size
    {
        return Err(PatternError::Size {
            what: "camera steps".into(),
            expected: format!(
                "{} x {} (the warp's camera)",
                warp.camera_size.0, warp.camera_size.1
            ),
            got: format!(
                "{} x {} ({} values)",
                steps.width,
                steps.height,
                steps.steps.len()
            ),
        });
    }
    let runs = &warp.runs;
    let st = &steps.steps[..];
    match geom.axis {
        RampAxis::Rows => {
            let a = geom.anchor.min(h.saturating_sub(1));
            let (strip_w, nstrips) = (runs.strip_w, runs.nstrips);
            let (upper, lower) = out.split_at_mut(a * w);
            let upper_parts = split_strips(upper, w, strip_w, nstrips);
            let lower_parts = split_strips(lower, w, strip_w, nstrips);
            let jobs: Vec<(bool, usize, usize, Vec<&mut [T]>)> = upper_parts
                .into_iter()
                .zip(lower_parts)
                .enumerate()
                .flat_map(|(s, (u, l))| {
                    let n = strip_w.min(w - s * strip_w);
                    [(false, s, n, u), (true, s, n, l)]
                })
                .collect();
            jobs.into_par_iter().for_each(|(is_lower, s, n, mut rows)| {
                let job = RowJob {
                    runs,
                    steps: st,
                    outside,
                    anchor: a,
                    strip: s,
                    n,
                };
                job.run_dispatch(is_lower, &mut rows, &emit);
            });
        }
        RampAxis::Cols => {
            let a = geom.anchor.min(w.saturating_sub(1));
            out.par_chunks_mut(w).enumerate().for_each_init(
                || vec![0u32; w + 4],
                |buf, (y, dst)| {
                    runs.fill(y, 0, st, outside, buf);
                    let mut p = 0u32;
                    dst[a] = emit(0);
                    for x in a + 1..w {
                        p = p.wrapping_add(buf[x]);
                        dst[x] = emit(p);
                    }
                    p = 0;
                    for x in (0..a).rev() {
                        p = p.wrapping_sub(buf[x + 1]);
                        dst[x] = emit(p);
                    }
                },
            );
        }
    }
    Ok(())
}

/// Stage 2, fast: the 8-bit pattern into `out` (`width * height`, row-major).
pub fn render(
    geom: &SlmGeometry,
    warp: &Warp,
    steps: &CameraSteps,
    outside: u32,
    lut: &PhaseLut,
    out: &mut [u8],
) -> Result<(), PatternError> {
    // Resampled to a 12-bit table (fits L1; 0.09 degree bins, far below one grey level), indexed by
    // the top 12 bits so the compiler can drop the bounds check.
    let table: Box<[u8; 4096]> = if lut.bits() == 12 {
        Box::new(lut.table().try_into().expect("12-bit table"))
    } else {
        Box::new(std::array::from_fn(|k| {
            lut.grey_fixed(((k as u32) << 20) | (1 << 19))
        }))
    };
    let table = &*table;
    // The linear SLM with 2 pi at grey 256 is a shift of the phase (bin k -> grey k >> 4): a
    // gather-free path the compiler vectorises. Same output as the table, by construction.
    if table.iter().enumerate().all(|(k, &g)| g as usize == k >> 4) {
        return render_generic(geom, warp, steps, outside, out, |p| (p >> 24) as u8);
    }
    render_generic(geom, warp, steps, outside, out, |p| {
        table[(p >> 20) as usize]
    })
}

/// Stage 2, fast, raw fixed-point phases (for tests and diagnostics).
pub fn render_phase(
    geom: &SlmGeometry,
    warp: &Warp,
    steps: &CameraSteps,
    outside: u32,
) -> Result<Vec<u32>, PatternError> {
    let mut out = vec![0u32; geom.width * geom.height];
    render_generic(geom, warp, steps, outside, &mut out, |p| p)?;
    Ok(out)
}

/// The slow, obviously-correct twin: per SLM pixel, the nearest camera pixel in f64
/// ([`Warp::nearest_camera`]), the ramp of its focus (clipped like [`super::focus_to_increments`]), then
/// `svaf_model::slm::accumulate_phase_cycles`. Returns unwrapped phases in cycles.
pub fn render_naive_phase(
    geom: &SlmGeometry,
    warp: &Warp,
    focus: &FocusMap,
    map: &RampMap,
    range_d: (f64, f64),
    mode: RampMode,
    outside_nu: f64,
) -> Result<Vec<f64>, PatternError> {
    let (w, h) = (geom.width, geom.height);
    let mut nu = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (u, v) = warp.nearest_camera(x as f64, y as f64);
            nu[y * w + x] = if u >= 0.0
                && v >= 0.0
                && (u as usize) < focus.width
                && (v as usize) < focus.height
            {
                let d = focus.dioptres[v as usize * focus.width + u as usize] as f64;
                let n = if d.is_nan() {
                    0.0
                } else {
                    map.ramp_at(d.clamp(range_d.0, range_d.1), u, v)
                };
                match mode {
                    RampMode::Continuous => n,
                    RampMode::IntegerPeriod { max_period_px } => {
                        slm::integer_period_ramp(n, max_period_px)
                    }
                }
            } else {
                outside_nu
            };
        }
    }
    Ok(slm::accumulate_phase_cycles(
        &nu,
        w,
        h,
        geom.axis,
        geom.anchor,
    )?)
}
