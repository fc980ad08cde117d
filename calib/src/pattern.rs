//! SLM pattern generation: camera-space focus map -> warp to the SLM -> ramp -> phase -> grey.
//!
//! # Design notes
//! Coordinates are `(x, y) = (col, row)`, pixel centres at integers. The homography `H` (from
//! registration) maps camera pixels to SLM pixels; the generator uses `H^-1` to find, for every SLM
//! pixel, the *nearest* camera pixel (as the prototype does), whose focus sets the local ramp.
//!
//! **Stages.** (1) [`focus_to_increments`]: per camera pixel, dioptres -> ramp frequency
//! `nu = (D - focus_offset(x, y)) / focus_gain` (cycles per SLM pixel; [`RampMap`], from the
//! calibration, with its field terms when it has any) -> a wrapping fixed-point phase step (`2^32` = one cycle, see
//! `svaf_model::slm`). NaN and out-of-range dioptres are clipped and counted, or rejected when
//! `strict`. Optionally the prototype's integer-period rounding ([`RampMode::IntegerPeriod`]).
//! (2) [`render`]: for each SLM row, the runs of SLM pixels that share a nearest camera pixel are
//! found *exactly* from the row's homography (the camera column is a monotone Möbius function of
//! the SLM column, so its half-integer crossings are solved for directly: one division per camera
//! column instead of one per SLM pixel), the row's phase steps are filled run by run, and the
//! phase is accumulated along the ramp axis (`svaf_model::slm` notes: the finite difference of the
//! phase equals the target frequency at every pixel; steps in focus give no phase jump) and
//! quantised through the [`PhaseLut`] (top bits of the fixed-point phase index the table). SLM
//! pixels that see no camera pixel get the `outside` step (the rest focus, `nu = 0`, by default).
//!
//! **Parallelism.** With the ramp along rows, the accumulation runs from the anchor row outwards:
//! the rows above and below the anchor are independent halves, each further split into column
//! strips (each strip carries its own phase state), processed on the rayon pool.
//!
//! **Per-frame cost (target: 4000x2464 from 1224x1024 in <= 5 ms).** Each job keeps its
//! row of steps between rows and rewrites only the *segments* where the nearest camera pixel
//! changed from the previous row (see `Runs`): about a third of the pixels on the prototype
//! homography (camera-row changes) plus a few one-pixel column-boundary moves. Accumulation and
//! the grey output are one fused pass per row; that pass and stage 1 (fused with the clip
//! counts) are compiled for AVX-512 (BW narrows 16 phases to bytes in one instruction) or AVX2,
//! chosen at run time, with the baseline build as the fallback (same integer arithmetic).
//! `svaf-calib bench-slm` times the pattern, the memcpy of the output (the floor), the render
//! stage and stage 1 alone (`docs/benchmarks.md`, "SLM patterns"; the measurements behind this
//! design: `docs/notes/pattern-speed.md`). The target holds only while the cores are free. The
//! non-linear grey-table path (a gather per pixel, not vectorised) takes about 10 ms.
//!
//! **Slow twin.** [`render_naive_phase`] evaluates `H^-1` per pixel in f64, looks the focus up,
//! and accumulates with `svaf_model::slm::accumulate_phase_cycles`; tests compare the two.

use nalgebra::Matrix3;
use rayon::prelude::*;
use svaf_model::slm::{self, PhaseLut, RampAxis};

/// Errors of pattern generation; each names the offending input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PatternError {
    #[error("homography is singular or not finite: determinant {got:e}, expected a finite non-zero value")]
    SingularHomography { got: f64 },
    #[error(
        "homography maps the camera off the SLM: camera centre lands at SLM ({x:.1}, {y:.1}), \
         expected inside 0..{width} x 0..{height}"
    )]
    CameraOffSlm {
        x: f64,
        y: f64,
        width: usize,
        height: usize,
    },
    #[error(
        "homography puts the horizon on the SLM (projective denominator changes sign over it): \
         expected a homography that keeps the whole SLM in front of the camera"
    )]
    HorizonOnSlm,
    #[error("size mismatch for `{what}`: expected {expected}, got {got}")]
    Size {
        what: String,
        expected: String,
        got: String,
    },
    #[error(
        "focus map has {count} NaN values (first at camera pixel ({x}, {y})); expected finite \
         dioptres (drop --strict to replace them by the rest focus and count them)"
    )]
    NanFocus { count: usize, x: usize, y: usize },
    #[error(
        "focus map has {count} values outside the working range {lo:.3}..{hi:.3} D (got \
         {min:.3}..{max:.3} D); drop --strict to clip them"
    )]
    OutOfRange {
        count: usize,
        lo: f64,
        hi: f64,
        min: f64,
        max: f64,
    },
    #[error("ramp map is not usable: `{field}` = {got}, expected {expected}")]
    BadRampMap {
        field: String,
        got: f64,
        expected: String,
    },
    #[error(transparent)]
    Model(#[from] svaf_model::ModelError),
}

/// The SLM's pixel grid and the ramp's direction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SlmGeometry {
    pub width: usize,
    pub height: usize,
    pub axis: RampAxis,
    /// Line (row for [`RampAxis::Rows`]) where the accumulated phase is 0.
    pub anchor: usize,
}

impl SlmGeometry {
    /// The prototype: 4000 x 2464 used pixels, ramps along rows, anchored in the middle row.
    pub fn prototype() -> Self {
        Self::new(4000, 2464, RampAxis::Rows)
    }

    /// A geometry anchored in the middle line.
    pub fn new(width: usize, height: usize, axis: RampAxis) -> Self {
        let along = match axis {
            RampAxis::Rows => height,
            RampAxis::Cols => width,
        };
        Self {
            width,
            height,
            axis,
            anchor: slm::default_anchor(along),
        }
    }
}

/// Field dependence of the focus offset (from the calibration's field terms):
/// `offset(x, y) = offset_d + tilt_x (x - cx) + tilt_y (y - cy) + curvature r^2`, `r^2 = (x - cx)^2
/// + (y - cy)^2`, with `(x, y)` camera pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldOffset {
    pub tilt_x_d_per_px: f64,
    pub tilt_y_d_per_px: f64,
    pub curvature_d_per_px2: f64,
    pub centre_px: (f64, f64),
}

/// The dioptre <-> ramp map: `D = offset(x, y) + gain_d_per_cpx * nu`, with `offset = offset_d`
/// at the image centre and everywhere when there are no field terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RampMap {
    pub offset_d: f64,
    pub gain_d_per_cpx: f64,
    pub field: Option<FieldOffset>,
}

impl RampMap {
    /// A map without field terms.
    pub fn centre(offset_d: f64, gain_d_per_cpx: f64) -> Self {
        Self {
            offset_d,
            gain_d_per_cpx,
            field: None,
        }
    }

    /// From a calibration (with its field terms, when it has any); fails when the map is not
    /// identified.
    pub fn from_calibration(c: &crate::calibration::Calibration) -> Result<Self, PatternError> {
        let offset_d = c
            .parameters
            .focus_offset_d
            .value()
            .ok_or(PatternError::BadRampMap {
                field: "parameters.focus_offset_d".into(),
                got: f64::NAN,
                expected: "an identified value".into(),
            })?;
        let gain_d_per_cpx =
            c.parameters
                .focus_gain_d_per_cpx
                .value()
                .ok_or(PatternError::BadRampMap {
                    field: "parameters.focus_gain_d_per_cpx".into(),
                    got: f64::NAN,
                    expected: "an identified value".into(),
                })?;
        let ft = &c.field_terms;
        let v = |e: &Option<crate::calibration::Estimate>| e.and_then(|e| e.value()).unwrap_or(0.0);
        let (tx, ty, cu) = (
            v(&ft.focus_tilt_x_d_per_px),
            v(&ft.focus_tilt_y_d_per_px),
            v(&ft.field_curvature_d_per_px2),
        );
        let field = (tx != 0.0 || ty != 0.0 || cu != 0.0).then(|| FieldOffset {
            tilt_x_d_per_px: tx,
            tilt_y_d_per_px: ty,
            curvature_d_per_px2: cu,
            centre_px: ft
                .sensor_size_px
                .map(|(w, h)| ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0))
                .unwrap_or((0.0, 0.0)),
        });
        let m = Self {
            offset_d,
            gain_d_per_cpx,
            field,
        };
        m.validate()?;
        Ok(m)
    }

    /// Focus offset (dioptres) at camera pixel `(x, y)`.
    pub fn offset_at(&self, x: f64, y: f64) -> f64 {
        match &self.field {
            None => self.offset_d,
            Some(f) => {
                let (dx, dy) = (x - f.centre_px.0, y - f.centre_px.1);
                self.offset_d
                    + f.tilt_x_d_per_px * dx
                    + f.tilt_y_d_per_px * dy
                    + f.curvature_d_per_px2 * (dx * dx + dy * dy)
            }
        }
    }

    /// Ramp (cycles per SLM pixel) focusing camera pixel `(x, y)` at `d` dioptres.
    pub fn ramp_at(&self, d: f64, x: f64, y: f64) -> f64 {
        (d - self.offset_at(x, y)) / self.gain_d_per_cpx
    }

    pub fn validate(&self) -> Result<(), PatternError> {
        if !(self.gain_d_per_cpx.is_finite() && self.gain_d_per_cpx != 0.0) {
            return Err(PatternError::BadRampMap {
                field: "gain_d_per_cpx".into(),
                got: self.gain_d_per_cpx,
                expected: "a finite non-zero gain".into(),
            });
        }
        if !self.offset_d.is_finite() {
            return Err(PatternError::BadRampMap {
                field: "offset_d".into(),
                got: self.offset_d,
                expected: "a finite offset".into(),
            });
        }
        Ok(())
    }

    /// Ramp (cycles per SLM pixel) that focuses at `d` dioptres.
    pub fn ramp(&self, d: f64) -> f64 {
        (d - self.offset_d) / self.gain_d_per_cpx
    }

    /// Focus (dioptres) of ramp `nu`.
    pub fn focus(&self, nu: f64) -> f64 {
        self.offset_d + self.gain_d_per_cpx * nu
    }
}

/// Continuous (ours) or integer-period (the prototype's) ramps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum RampMode {
    Continuous,
    /// `nu = sign / round(1/|nu|)`, periods up to `max_period_px` (beyond: flat).
    IntegerPeriod {
        max_period_px: u32,
    },
}

/// A camera-space focus map in dioptres, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct FocusMap {
    pub width: usize,
    pub height: usize,
    pub dioptres: Vec<f32>,
}

impl FocusMap {
    pub fn constant(width: usize, height: usize, d: f32) -> Self {
        Self {
            width,
            height,
            dioptres: vec![d; width * height],
        }
    }
}

/// How many focus values were replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct ClipReport {
    pub nan: usize,
    pub below: usize,
    pub above: usize,
}

/// Per-camera-pixel fixed-point phase steps (`2^32` = one cycle per SLM pixel).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSteps {
    pub width: usize,
    pub height: usize,
    pub steps: Vec<u32>,
}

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

/// Stage-1 loops, compiled for AVX2 when the CPU has it (same arithmetic, wider lanes).
mod kernels {
    /// `pub fn NAME(args) -> R { body }`, dispatched at run time to an AVX2 build of the body.
    macro_rules! dispatch {
        ($(#[$m:meta])* fn $name:ident($($a:ident: $t:ty),*) -> $r:ty $body:block) => {
            $(#[$m])*
            pub(super) fn $name($($a: $t),*) -> $r {
                #[inline(always)]
                fn generic($($a: $t),*) -> $r $body
                #[cfg(target_arch = "x86_64")]
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($a: $t),*) -> $r {
                    generic($($a),*)
                }
                #[cfg(target_arch = "x86_64")]
                {
                    if std::arch::is_x86_feature_detected!("avx2") {
                        // SAFETY: AVX2 is available (checked just above).
                        return unsafe { avx2($($a),*) };
                    }
                }
                generic($($a),*)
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
        /// Also returns [`count`]'s counts against `range32` (one pass over the chunk).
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

/// The inverse homography, validated against the SLM and camera sizes.
#[derive(Debug, Clone, PartialEq)]
pub struct Warp {
    /// SLM pixel -> camera pixel.
    pub slm_to_cam: Matrix3<f64>,
    /// Camera size (width, height) the warp was validated for.
    pub camera_size: (usize, usize),
    /// SLM size (width, height) the warp was prepared for.
    pub slm_size: (usize, usize),
    runs: Runs,
}

impl Warp {
    /// From the camera -> SLM homography. Errors: singular, horizon on the SLM, camera centre off
    /// the SLM.
    pub fn new(
        cam_to_slm: &Matrix3<f64>,
        camera_size: (usize, usize),
        geom: &SlmGeometry,
    ) -> Result<Self, PatternError> {
        let det = cam_to_slm.determinant();
        let scale = cam_to_slm.iter().map(|v| v.abs()).fold(0.0, f64::max);
        if !det.is_finite() || scale == 0.0 || det.abs() <= 1e-12 * scale.powi(3) {
            return Err(PatternError::SingularHomography { got: det });
        }
        let inv = cam_to_slm
            .try_inverse()
            .ok_or(PatternError::SingularHomography { got: det })?;
        let (w, h) = (geom.width as f64 - 1.0, geom.height as f64 - 1.0);
        let den = |x: f64, y: f64| inv[(2, 0)] * x + inv[(2, 1)] * y + inv[(2, 2)];
        let d = [den(0.0, 0.0), den(w, 0.0), den(0.0, h), den(w, h)];
        if !(d.iter().all(|&v| v > 0.0) || d.iter().all(|&v| v < 0.0)) {
            return Err(PatternError::HorizonOnSlm);
        }
        let (cx, cy) = (
            (camera_size.0 as f64 - 1.0) / 2.0,
            (camera_size.1 as f64 - 1.0) / 2.0,
        );
        let (sx, sy) = crate::register::homography::apply(cam_to_slm, cx, cy);
        if !(sx >= -0.5
            && sy >= -0.5
            && sx < geom.width as f64 - 0.5
            && sy < geom.height as f64 - 0.5)
        {
            return Err(PatternError::CameraOffSlm {
                x: sx,
                y: sy,
                width: geom.width,
                height: geom.height,
            });
        }
        let (col_alpha, col_beta) = threshold_lines(&inv, 0, camera_size.0);
        let (row_alpha, row_beta) = threshold_lines(&inv, 1, camera_size.1);
        let lines = [col_alpha, col_beta, row_alpha, row_beta];
        let runs = Runs::new(&inv, &lines, camera_size, geom);
        Ok(Self {
            slm_to_cam: inv,
            camera_size,
            slm_size: (geom.width, geom.height),
            runs,
        })
    }

    /// Nearest camera pixel of SLM pixel `(x, y)`, the reference definition (f64, per pixel):
    /// `(round(u / w), round(v / w))` with `(u, v, w) = H^-1 (x, y, 1)`.
    pub fn nearest_camera(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.slm_to_cam;
        let u = m[(0, 0)] * x + m[(0, 1)] * y + m[(0, 2)];
        let v = m[(1, 0)] * x + m[(1, 1)] * y + m[(1, 2)];
        let w = m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)];
        ((u / w).round(), (v / w).round())
    }
}

/// For camera-index thresholds `t_k = k - 0.5`, `k = 0..=n`, the lines in SLM space where the
/// camera coordinate (`which` = 0: column, 1: row) crosses `t_k`, as `x = alpha_k + beta_k * y`
/// (a homography maps lines to lines, so each crossing is linear in the SLM row).
fn threshold_lines(m: &Matrix3<f64>, which: usize, n: usize) -> (Vec<f64>, Vec<f64>) {
    (0..=n)
        .map(|k| {
            let t = k as f64 - 0.5;
            let d = m[(which, 0)] - t * m[(2, 0)];
            (
                -(m[(which, 2)] - t * m[(2, 2)]) / d,
                -(m[(which, 1)] - t * m[(2, 1)]) / d,
            )
        })
        .unzip()
}

/// Camera index (`which` = 0: column, 1: row) of SLM pixel `(x, y)`, clamped to `-1..=limit`.
#[inline]
fn cam_index(m: &Matrix3<f64>, which: usize, x: f64, y: f64, limit: i64) -> i64 {
    let u = m[(which, 0)] * x + m[(which, 1)] * y + m[(which, 2)];
    let w = m[(2, 0)] * x + m[(2, 1)] * y + m[(2, 2)];
    ((u / w).round() as i64).clamp(-1, limit)
}

/// Positions (relative to `x0`, in `0..=n`) where the clamped camera index steps along SLM row
/// `y`, columns `x0..x0 + n`, in increasing order. Returns (index at `x0`, step sign).
#[allow(clippy::too_many_arguments)]
fn row_crossings(
    m: &Matrix3<f64>,
    which: usize,
    alpha: &[f64],
    beta: &[f64],
    limit: i64,
    y: f64,
    x0: usize,
    n: usize,
    out: &mut Vec<u32>,
) -> (i64, i64) {
    out.clear();
    let c0 = cam_index(m, which, x0 as f64, y, limit);
    let c1 = cam_index(m, which, (x0 + n - 1) as f64, y, limit);
    let (lo, hi) = (x0 as f64, (x0 + n) as f64);
    // ceil(clamp(x, lo, hi)) - lo without libm (the x86-64 baseline has no rounding
    // instruction): truncate the non-negative value and step up when truncation went down.
    // Plain slice loops so the compiler vectorises them.
    #[inline(always)]
    fn pos(a: f64, b: f64, y: f64, lo: f64, hi: f64) -> u32 {
        let x = (a + b * y).max(lo).min(hi) - lo;
        let i = x as i32;
        (i + ((i as f64) < x) as i32) as u32
    }
    let (k0, k1, sign) = if c1 > c0 {
        (c0 + 1, c1, 1)
    } else if c1 < c0 {
        (c1 + 1, c0, -1)
    } else {
        return (c0, 0);
    };
    let (k0, k1) = (k0 as usize, k1 as usize);
    let (a, b) = (&alpha[k0..=k1], &beta[k0..=k1]);
    out.resize(k1 - k0 + 1, 0);
    if sign > 0 {
        for ((o, &a), &b) in out.iter_mut().zip(a).zip(b) {
            *o = pos(a, b, y, lo, hi);
        }
    } else {
        for ((o, &a), &b) in out.iter_mut().zip(a.iter().rev()).zip(b.iter().rev()) {
            *o = pos(a, b, y, lo, hi);
        }
    }
    (c0, sign)
}

/// The warp's nearest-neighbour structure, prepared once per homography: for every SLM row and
/// column strip, the runs of pixels that share a nearest camera pixel. Per frame only the values
/// change, so the per-frame warp is a fill from these runs.
///
/// **Patches.** With the ramp along rows, a job (one half of the SLM, one column strip) fills its
/// rows in a fixed order (outwards from the anchor) into one buffer that it keeps. Consecutive
/// SLM rows mostly see the same camera pixels: an SLM row changes camera row over about
/// `1 / scale` of its width (scale = SLM pixels per camera pixel, 2.7 for the prototype), and a
/// column boundary moves by one SLM pixel every few hundred rows. So a row is coded as
/// *segments* `[x0, x1)`: the ranges where its camera index differs from the row filled before it
/// in the job (ranges less than [`SEG_GAP`] apart are merged); the first row of a job, and every
/// row with [`RampAxis::Cols`] (rows are independent there), is one segment over the whole strip.
/// On the prototype homography this cuts the filled pixels per frame from 9.9 M to about 3.7 M.
///
/// Runs are delta-coded to keep the per-frame memory stream small (2 bytes per run instead of 6):
/// a run is `(length, delta)` with the camera index advancing by `delta` (a column crossing is
/// +-1); runs longer than 255 px are split, and a camera index that is not within +-127 of the
/// previous one (the first run of a segment, camera-row changes, [`OUTSIDE`]) is an escape
/// (`delta == ESCAPE`) whose absolute index is the next entry of `escapes`.
#[derive(Debug, Clone, PartialEq)]
struct Runs {
    strip_w: usize,
    nstrips: usize,
    /// Codes of (row, strip) `k = row * nstrips + strip`: segments at `seg_offsets[k]..[k + 1]`,
    /// runs from `offsets[k]`, escapes from `esc_offsets[k]`.
    seg_offsets: Vec<u32>,
    offsets: Vec<u32>,
    esc_offsets: Vec<u32>,
    /// `[x0, x1, number of runs]`, `x` relative to the strip.
    segs: Vec<[u32; 3]>,
    lens: Vec<u8>,
    deltas: Vec<i8>,
    escapes: Vec<u32>,
}

const ESCAPE: i8 = i8::MIN;

/// Camera index of SLM pixels that see no camera pixel.
const OUTSIDE: u32 = u32::MAX;

/// Changed ranges closer than this (SLM pixels) are coded as one segment.
const SEG_GAP: usize = 8;

/// Runs of SLM row `y`, columns `x0..x0 + n`, appended to `ends` / `cams`.
#[allow(clippy::too_many_arguments)]
fn row_runs(
    warp_m: &Matrix3<f64>,
    lines: &[Vec<f64>; 4],
    camera: (usize, usize),
    y: usize,
    x0: usize,
    n: usize,
    bx: &mut Vec<u32>,
    by: &mut Vec<u32>,
    ends: &mut Vec<u16>,
    cams: &mut Vec<u32>,
) {
    let (cw, ch) = (camera.0 as i64, camera.1 as i64);
    let yf = y as f64;
    let (mut col, sc) = row_crossings(warp_m, 0, &lines[0], &lines[1], cw, yf, x0, n, bx);
    let (mut row, sr) = row_crossings(warp_m, 1, &lines[2], &lines[3], ch, yf, x0, n, by);
    let cam = |col: i64, row: i64| -> u32 {
        if col >= 0 && col < cw && row >= 0 && row < ch {
            (row * cw + col) as u32
        } else {
            OUTSIDE
        }
    };
    // Merge the two sorted crossing lists into runs; empty runs are dropped.
    let mut start = 0u32;
    let (mut ix, mut iy) = (0usize, 0usize);
    loop {
        let nx = bx.get(ix).copied().unwrap_or(u32::MAX);
        let ny = by.get(iy).copied().unwrap_or(u32::MAX);
        let end = nx.min(ny).min(n as u32);
        if end > start {
            ends.push(end as u16);
            cams.push(cam(col, row));
            start = end;
        }
        if end >= n as u32 && nx >= n as u32 && ny >= n as u32 {
            break;
        }
        if nx <= ny {
            col += sc;
            ix += 1;
        } else {
            row += sr;
            iy += 1;
        }
    }
}

/// Per-pixel camera indices of SLM row `y`, columns `x0..x0 + n`, into `out` (preparation only).
#[allow(clippy::too_many_arguments)]
fn row_cams(
    warp_m: &Matrix3<f64>,
    lines: &[Vec<f64>; 4],
    camera: (usize, usize),
    y: usize,
    x0: usize,
    n: usize,
    scratch: &mut (Vec<u32>, Vec<u32>, Vec<u16>, Vec<u32>),
    out: &mut Vec<u32>,
) {
    let (bx, by, ends, cams) = scratch;
    ends.clear();
    cams.clear();
    row_runs(warp_m, lines, camera, y, x0, n, bx, by, ends, cams);
    out.clear();
    let mut start = 0usize;
    for (&e, &c) in ends.iter().zip(cams.iter()) {
        out.resize(e as usize, c);
        start = e as usize;
    }
    debug_assert_eq!(start, n);
}

/// The codes of one (row, strip).
#[derive(Default)]
struct RowCode {
    segs: Vec<[u32; 3]>,
    lens: Vec<u8>,
    deltas: Vec<i8>,
    escapes: Vec<u32>,
}

impl RowCode {
    /// Append the segment `[x0, x1)` of the per-pixel camera indices `cur`.
    fn push_segment(&mut self, cur: &[u32], x0: usize, x1: usize) {
        let first = self.lens.len();
        let mut prev: Option<u32> = None;
        let mut x = x0;
        while x < x1 {
            let c = cur[x];
            let mut e = x + 1;
            while e < x1 && cur[e] == c {
                e += 1;
            }
            let mut len = e - x;
            while len > 0 {
                let l = len.min(255);
                len -= l;
                let delta = match prev {
                    Some(p) if p != OUTSIDE && c != OUTSIDE => {
                        let d = c as i64 - p as i64;
                        (-127..=127).contains(&d).then_some(d as i8)
                    }
                    _ => None,
                };
                self.lens.push(l as u8);
                match delta {
                    Some(d) => self.deltas.push(d),
                    None => {
                        self.deltas.push(ESCAPE);
                        self.escapes.push(c);
                    }
                }
                prev = Some(c);
            }
            x = e;
        }
        self.segs
            .push([x0 as u32, x1 as u32, (self.lens.len() - first) as u32]);
    }
}

impl Runs {
    fn new(
        m: &Matrix3<f64>,
        lines: &[Vec<f64>; 4],
        camera: (usize, usize),
        geom: &SlmGeometry,
    ) -> Self {
        let (w, h) = (geom.width, geom.height);
        let nstrips = match geom.axis {
            RampAxis::Rows => rayon::current_num_threads().clamp(1, 8),
            RampAxis::Cols => 1,
        };
        let strip_w = w.div_ceil(nstrips).max(64).min(w.max(1));
        let nstrips = w.div_ceil(strip_w);
        // The row filled before row y in its job (see the type's notes), if any.
        let a = geom.anchor.min(h.saturating_sub(1));
        let prev_row = |y: usize| -> Option<usize> {
            match geom.axis {
                RampAxis::Cols => None,
                RampAxis::Rows if y > a + 1 => Some(y - 1),
                RampAxis::Rows if y >= 1 && y < a => Some(y + 1),
                RampAxis::Rows => None,
            }
        };
        let per_row: Vec<(Vec<[u32; 3]>, RowCode)> = (0..h)
            .into_par_iter()
            .map_init(
                || (Default::default(), Vec::new(), Vec::new()),
                |(scratch, cur, prev), y| {
                    let mut code = RowCode::default();
                    let mut counts = Vec::with_capacity(nstrips);
                    for s in 0..nstrips {
                        let x0 = s * strip_w;
                        let n = strip_w.min(w - x0);
                        row_cams(m, lines, camera, y, x0, n, scratch, cur);
                        match prev_row(y) {
                            None => code.push_segment(cur, 0, n),
                            Some(p) => {
                                row_cams(m, lines, camera, p, x0, n, scratch, prev);
                                // Changed ranges, merged across gaps below SEG_GAP.
                                let mut x = 0usize;
                                let mut open: Option<(usize, usize)> = None;
                                while x < n {
                                    if cur[x] != prev[x] {
                                        let mut e = x + 1;
                                        while e < n && cur[e] != prev[e] {
                                            e += 1;
                                        }
                                        open = match open {
                                            Some((s0, s1)) if x - s1 < SEG_GAP => Some((s0, e)),
                                            Some((s0, s1)) => {
                                                code.push_segment(cur, s0, s1);
                                                Some((x, e))
                                            }
                                            None => Some((x, e)),
                                        };
                                        x = e;
                                    } else {
                                        x += 1;
                                    }
                                }
                                if let Some((s0, s1)) = open {
                                    code.push_segment(cur, s0, s1);
                                }
                            }
                        }
                        counts.push([
                            code.segs.len() as u32,
                            code.lens.len() as u32,
                            code.escapes.len() as u32,
                        ]);
                    }
                    (counts, code)
                },
            )
            .collect();
        let mut r = Runs {
            strip_w,
            nstrips,
            seg_offsets: Vec::with_capacity(h * nstrips + 1),
            offsets: Vec::with_capacity(h * nstrips + 1),
            esc_offsets: Vec::with_capacity(h * nstrips + 1),
            segs: Vec::new(),
            lens: Vec::new(),
            deltas: Vec::new(),
            escapes: Vec::new(),
        };
        for (counts, code) in per_row {
            let base = [r.segs.len(), r.lens.len(), r.escapes.len()].map(|v| v as u32);
            let mut prev = [0u32; 3];
            for cnt in counts {
                r.seg_offsets.push(base[0] + prev[0]);
                r.offsets.push(base[1] + prev[1]);
                r.esc_offsets.push(base[2] + prev[2]);
                prev = cnt;
            }
            r.segs.extend_from_slice(&code.segs);
            r.lens.extend_from_slice(&code.lens);
            r.deltas.extend_from_slice(&code.deltas);
            r.escapes.extend_from_slice(&code.escapes);
        }
        r.seg_offsets.push(r.segs.len() as u32);
        r.offsets.push(r.lens.len() as u32);
        r.esc_offsets.push(r.escapes.len() as u32);
        r
    }

    /// SLM pixels written per frame by [`Runs::fill`] (the sum of the segment lengths).
    #[cfg(test)]
    fn coded_pixels(&self) -> usize {
        self.segs.iter().map(|s| (s[1] - s[0]) as usize).sum()
    }

    /// Update `buf` (at least strip width + 4 long) to the steps of (row `y`, strip `s`): every
    /// pixel when the row is coded whole, else only its segments, the rest being the row filled
    /// before it in the job (the caller keeps the job's order).
    #[inline(always)]
    fn fill(&self, y: usize, s: usize, steps: &[u32], outside: u32, buf: &mut [u32]) {
        let k = y * self.nstrips + s;
        let segs = &self.segs[self.seg_offsets[k] as usize..self.seg_offsets[k + 1] as usize];
        let mut r = self.offsets[k] as usize;
        let mut esc = self.escapes[self.esc_offsets[k] as usize..].iter();
        for &[x0, x1, nr] in segs {
            let (x0, x1, nr) = (x0 as usize, x1 as usize, nr as usize);
            // Runs are short (about the SLM-to-camera scale, ~3 px): whole 4-wide stores that
            // may spill into the next run, which then overwrites them; the spill past the
            // segment's end is undone (`buf` has 4 of padding).
            let keep: [u32; 4] = buf[x1..x1 + 4].try_into().expect("4 of padding");
            let mut x = x0;
            let mut cam = 0u32;
            for (&l, &d) in self.lens[r..r + nr].iter().zip(&self.deltas[r..r + nr]) {
                cam = if d == ESCAPE {
                    *esc.next().expect("escape entry")
                } else {
                    cam.wrapping_add(d as i32 as u32)
                };
                let v = if cam == OUTSIDE {
                    outside
                } else {
                    steps[cam as usize]
                };
                let e = x + l as usize;
                let mut p = x;
                while p < e {
                    buf[p..p + 4].copy_from_slice(&[v; 4]);
                    p += 4;
                }
                x = e;
            }
            buf[x1..x1 + 4].copy_from_slice(&keep);
            r += nr;
        }
    }
}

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
struct RowJob<'a> {
    runs: &'a Runs,
    steps: &'a [u32],
    outside: u32,
    anchor: usize,
    strip: usize,
    n: usize,
}

impl RowJob<'_> {
    /// [`RowJob::run`], compiled for AVX-512 (BW: one instruction narrows 16 phases to bytes) or
    /// AVX2 when the CPU has them (same integer arithmetic, wider lanes).
    fn run_dispatch<T: Copy>(
        &self,
        is_lower: bool,
        rows: &mut [&mut [T]],
        emit: &impl Fn(u32) -> T,
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vl")
            {
                // SAFETY: AVX-512 F/BW/VL are available (checked just above).
                return unsafe { self.run_avx512(is_lower, rows, emit) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                // SAFETY: AVX2 is available (checked just above).
                return unsafe { self.run_avx2(is_lower, rows, emit) };
            }
        }
        self.run(is_lower, rows, emit)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512vl,avx2")]
    unsafe fn run_avx512<T: Copy>(
        &self,
        is_lower: bool,
        rows: &mut [&mut [T]],
        emit: &impl Fn(u32) -> T,
    ) {
        self.run(is_lower, rows, emit)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2<T: Copy>(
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
    fn run<T: Copy>(&self, is_lower: bool, rows: &mut [&mut [T]], emit: &impl Fn(u32) -> T) {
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
/// ([`Warp::nearest_camera`]), the ramp of its focus (clipped like [`focus_to_increments`]), then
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

/// Everything the generator needs, validated once; [`Generator::generate`] is the hot path.
#[derive(Debug, Clone)]
pub struct Generator {
    pub geom: SlmGeometry,
    pub warp: Warp,
    pub map: RampMap,
    pub range_d: (f64, f64),
    pub mode: RampMode,
    pub lut: PhaseLut,
    /// Phase step for SLM pixels that see no camera pixel.
    pub outside: u32,
}

impl Generator {
    /// Validate the homography against the camera and SLM sizes and the ramp map.
    pub fn new(
        geom: SlmGeometry,
        cam_to_slm: &Matrix3<f64>,
        camera_size: (usize, usize),
        map: RampMap,
        range_d: (f64, f64),
        mode: RampMode,
        lut: PhaseLut,
    ) -> Result<Self, PatternError> {
        map.validate()?;
        let warp = Warp::new(cam_to_slm, camera_size, &geom)?;
        Ok(Self {
            geom,
            warp,
            map,
            range_d,
            mode,
            lut,
            outside: 0,
        })
    }

    /// Focus map -> pattern (into `out`), with the clip report.
    pub fn generate(
        &self,
        focus: &FocusMap,
        strict: bool,
        out: &mut [u8],
    ) -> Result<ClipReport, PatternError> {
        let mut scratch = CameraSteps {
            width: 0,
            height: 0,
            steps: Vec::new(),
        };
        self.generate_with(focus, strict, &mut scratch, out)
    }

    /// [`Generator::generate`] with a reusable camera-steps buffer (the per-frame path).
    pub fn generate_with(
        &self,
        focus: &FocusMap,
        strict: bool,
        scratch: &mut CameraSteps,
        out: &mut [u8],
    ) -> Result<ClipReport, PatternError> {
        let rep =
            focus_to_increments_into(focus, &self.map, self.range_d, self.mode, strict, scratch)?;
        render(
            &self.geom,
            &self.warp,
            scratch,
            self.outside,
            &self.lut,
            out,
        )?;
        Ok(rep)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(w: usize, h: usize) -> (SlmGeometry, Matrix3<f64>) {
        // A mirrored, slightly perspective camera of 60 x 50 px onto an SLM of w x h.
        let g = SlmGeometry::new(w, h, RampAxis::Rows);
        let hm = Matrix3::new(
            3.1,
            0.05,
            10.0,
            -0.02,
            -3.0,
            h as f64 - 5.0,
            1e-4,
            2e-4,
            1.0,
        );
        (g, hm)
    }

    fn smooth_focus(w: usize, h: usize) -> FocusMap {
        FocusMap {
            width: w,
            height: h,
            dioptres: (0..w * h)
                .map(|k| {
                    let (x, y) = ((k % w) as f32, (k / w) as f32);
                    2.0 + 1.5 * (x / 17.0).sin() * (y / 23.0).cos()
                })
                .collect(),
        }
    }

    fn circ(a: f64, b: f64) -> f64 {
        let d = (a - b).rem_euclid(1.0);
        d.min(1.0 - d)
    }

    #[test]
    fn fast_matches_naive_twin_both_axes() {
        let map = RampMap::centre(2.0, 11.93);
        for axis in [RampAxis::Rows, RampAxis::Cols] {
            let (mut g, hm) = setup(230, 170);
            g = SlmGeometry::new(g.width, g.height, axis);
            let warp = Warp::new(&hm, (60, 50), &g).unwrap();
            let f = smooth_focus(60, 50);
            let (steps, _) =
                focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
            let fast = render_phase(&g, &warp, &steps, 0).unwrap();
            let slow =
                render_naive_phase(&g, &warp, &f, &map, (0.0, 4.0), RampMode::Continuous, 0.0)
                    .unwrap();
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
                .fold(0.0, f64::max);
            // f32 focus values, fixed-point steps: agreement to ~1e-6 cycles.
            assert!(
                worst < 1e-5,
                "{axis:?}: worst phase difference {worst} cycles"
            );
            // The camera frame does not cover the whole SLM here: outside pixels exist.
            assert!(slow.contains(&0.0));
        }
    }

    #[test]
    fn field_terms_shift_the_ramp_per_camera_pixel() {
        let (g, hm) = setup(230, 170);
        let map = RampMap {
            field: Some(FieldOffset {
                tilt_x_d_per_px: 0.01,
                tilt_y_d_per_px: -0.02,
                curvature_d_per_px2: 1e-4,
                centre_px: (29.5, 24.5),
            }),
            ..RampMap::centre(2.0, 11.93)
        };
        let warp = Warp::new(&hm, (60, 50), &g).unwrap();
        let f = smooth_focus(60, 50);
        let (steps, _) =
            focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
        // Per camera pixel, the step is the ramp for the local offset.
        for (k, &s) in steps.steps.iter().enumerate() {
            let (x, y) = ((k % 60) as f64, (k / 60) as f64);
            let want = (f.dioptres[k] as f64 - map.offset_at(x, y)) / 11.93;
            let got = slm::fixed_to_cycles(s);
            assert!(circ(got, want) < 1e-9, "{k}");
        }
        assert!((map.offset_at(0.0, 0.0) - map.offset_at(59.0, 0.0)).abs() > 0.5);
        let fast = render_phase(&g, &warp, &steps, 0).unwrap();
        let slow =
            render_naive_phase(&g, &warp, &f, &map, (0.0, 4.0), RampMode::Continuous, 0.0).unwrap();
        let worst = fast
            .iter()
            .zip(&slow)
            .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
            .fold(0.0, f64::max);
        assert!(worst < 1e-5, "worst {worst}");
    }

    #[test]
    fn long_runs_and_outside_regions_match_the_twin() {
        // Each camera pixel spans 300 SLM columns (runs longer than one code) and the camera
        // covers only part of the SLM (escapes to and from the outside).
        let g = SlmGeometry::new(1500, 40, RampAxis::Rows);
        let hm = Matrix3::new(300.0, 0.0, 200.0, 0.0, 10.0, 5.0, 0.0, 0.0, 1.0);
        let warp = Warp::new(&hm, (4, 3), &g).unwrap();
        let map = RampMap::centre(2.0, 11.93);
        let f = FocusMap {
            width: 4,
            height: 3,
            dioptres: (0..12).map(|k| 0.3 * k as f32).collect(),
        };
        let (steps, _) =
            focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
        let outside = slm::cycles_to_fixed(0.0123);
        let fast = render_phase(&g, &warp, &steps, outside).unwrap();
        let slow = render_naive_phase(
            &g,
            &warp,
            &f,
            &map,
            (0.0, 4.0),
            RampMode::Continuous,
            0.0123,
        )
        .unwrap();
        let worst = fast
            .iter()
            .zip(&slow)
            .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
            .fold(0.0, f64::max);
        assert!(worst < 1e-6, "worst {worst}");
        assert!(warp.runs.lens.contains(&255));
        assert!(warp.runs.escapes.contains(&OUTSIDE));
    }

    #[test]
    fn row_patches_match_the_twin_on_rotated_perspective_warps() {
        // Rotated (about 3 and -8 degrees), perspective, 2.9 SLM px per camera px, partly off the
        // SLM: rows differ from their predecessors in short segments (column-boundary moves) and
        // long ones (camera-row changes), and in escapes to and from the outside.
        let map = RampMap::centre(2.0, 11.93);
        let f = smooth_focus(240, 150);
        for (k, (rot, persp)) in [(0.05f64, 2e-5), (-0.14, -3e-5)].into_iter().enumerate() {
            let (c, s) = (2.9 * rot.cos(), 2.9 * rot.sin());
            let hm = Matrix3::new(
                c,
                -s,
                20.0,
                s,
                c,
                15.0 - 30.0 * k as f64,
                persp,
                -persp,
                1.0,
            );
            let g = SlmGeometry::new(700, 450, RampAxis::Rows);
            let warp = Warp::new(&hm, (240, 150), &g).unwrap();
            let coded = warp.runs.coded_pixels();
            assert!(
                coded < 700 * 450 * 6 / 10,
                "patches should cover well under the frame: {coded} of {}",
                700 * 450
            );
            let (steps, _) =
                focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
            let outside = slm::cycles_to_fixed(-0.031);
            let fast = render_phase(&g, &warp, &steps, outside).unwrap();
            let slow = render_naive_phase(
                &g,
                &warp,
                &f,
                &map,
                (0.0, 4.0),
                RampMode::Continuous,
                -0.031,
            )
            .unwrap();
            let worst = fast
                .iter()
                .zip(&slow)
                .map(|(a, b)| circ(slm::fixed_to_cycles(*a), *b))
                .fold(0.0, f64::max);
            assert!(worst < 1e-5, "case {k}: worst {worst}");
        }
    }

    #[test]
    fn grey_output_is_the_lut_of_the_phase() {
        let (g, hm) = setup(200, 150);
        let map = RampMap::centre(2.0, 11.93);
        let lut = PhaseLut::linear(12, 220.0).unwrap();
        let gen = Generator::new(
            g,
            &hm,
            (60, 50),
            map,
            (0.0, 4.0),
            RampMode::Continuous,
            lut.clone(),
        )
        .unwrap();
        let f = smooth_focus(60, 50);
        let mut out = vec![0u8; 200 * 150];
        gen.generate(&f, false, &mut out).unwrap();
        let (steps, _) =
            focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
        let ph = render_phase(&g, &gen.warp, &steps, 0).unwrap();
        assert!(out.iter().zip(&ph).all(|(o, p)| *o == lut.grey_fixed(*p)));
    }

    #[test]
    fn bad_inputs_are_clear_errors() {
        let g = SlmGeometry::new(100, 80, RampAxis::Rows);
        let sing = Matrix3::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0);
        assert!(matches!(
            Warp::new(&sing, (10, 10), &g),
            Err(PatternError::SingularHomography { .. })
        ));
        let off = Matrix3::new(1.0, 0.0, 5000.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
        assert!(matches!(
            Warp::new(&off, (10, 10), &g),
            Err(PatternError::CameraOffSlm { .. })
        ));
        // H^-1 with a denominator 1 - x/50 changes sign inside the SLM.
        let hinv = Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, -0.02, 0.0, 1.0);
        let horizon = hinv.try_inverse().unwrap();
        assert!(matches!(
            Warp::new(&horizon, (10, 10), &g),
            Err(PatternError::HorizonOnSlm)
        ));
        let map = RampMap::centre(2.0, 12.0);
        let mut f = FocusMap::constant(4, 3, 1.0);
        f.dioptres[5] = f32::NAN;
        f.dioptres[7] = 9.0;
        let e = focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, true).unwrap_err();
        assert_eq!(
            e,
            PatternError::NanFocus {
                count: 1,
                x: 1,
                y: 1
            }
        );
        let (_, rep) =
            focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
        assert_eq!(
            rep,
            ClipReport {
                nan: 1,
                below: 0,
                above: 1
            }
        );
        f.dioptres[5] = 1.0;
        let e = focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, true).unwrap_err();
        assert!(matches!(e, PatternError::OutOfRange { count: 1, .. }));
        let bad = RampMap::centre(2.0, 0.0);
        assert!(focus_to_increments(&f, &bad, (0.0, 4.0), RampMode::Continuous, false).is_err());
        let (steps, _) =
            focus_to_increments(&f, &map, (0.0, 4.0), RampMode::Continuous, false).unwrap();
        let w = Warp::new(&Matrix3::identity(), (4, 3), &g).unwrap();
        let lut = PhaseLut::linear(8, 256.0).unwrap();
        assert!(matches!(
            render(&g, &w, &steps, 0, &lut, &mut [0u8; 10]),
            Err(PatternError::Size { .. })
        ));
    }
}

/// Benchmark fixtures and the median-time harness shared by `svaf-calib bench` and criterion.
pub mod bench {
    use super::*;
    use std::time::Instant;

    /// The prototype-like camera -> SLM homography (close to the real registration).
    pub fn prototype_homography() -> Matrix3<f64> {
        Matrix3::new(
            2.7267, 0.0019, 268.5, -0.0130, -2.7300, 2615.6, -1.0e-6, 3.1e-6, 1.0,
        )
    }

    /// A 1224 x 1024 focus map with smooth variation and sharp steps, in 0.2..3.8 D.
    pub fn prototype_focus_map() -> FocusMap {
        let (w, h) = (1224usize, 1024usize);
        FocusMap {
            width: w,
            height: h,
            dioptres: (0..w * h)
                .map(|k| {
                    let (x, y) = ((k % w) as f32, (k / w) as f32);
                    let smooth = 2.0 + 1.2 * (x / 150.0).sin() * (y / 110.0).cos();
                    if ((x / 200.0) as i32 + (y / 200.0) as i32) % 3 == 0 {
                        smooth + 0.5
                    } else {
                        smooth
                    }
                })
                .collect(),
        }
    }

    /// A generator for the prototype (nominal calibration, offset 2 D, working range 0..4 D,
    /// linear LUT with 2 pi at grey 256, 12-bit phase table).
    pub fn prototype_generator() -> Generator {
        let cal =
            crate::calibration::Calibration::nominal(svaf_model::OpticsConfig::prototype(), 2.0);
        Generator::new(
            SlmGeometry::prototype(),
            &prototype_homography(),
            (1224, 1024),
            RampMap::from_calibration(&cal).expect("nominal map"),
            (0.0, 4.0),
            RampMode::Continuous,
            PhaseLut::linear(12, 256.0).expect("linear LUT"),
        )
        .expect("prototype generator")
    }

    /// Median wall time of `f` in milliseconds over `runs` runs (after one warm-up run).
    pub fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
        f();
        let mut t: Vec<f64> = (0..runs.max(1))
            .map(|_| {
                let s = Instant::now();
                f();
                s.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        t.sort_by(|a, b| a.total_cmp(b));
        t[t.len() / 2]
    }

    /// `(kernel, size, median_ms)` rows: the memcpy floor of the 4000 x 2464 output; the whole
    /// per-frame pattern (focus map -> steps -> warp -> phase -> grey) with the warp prepared for
    /// the homography, linear grey response (2 pi at grey 256: the shift path); the same with a
    /// non-linear grey table (the gather path); the same including the preparation for a new
    /// homography; the render stage alone (linear); the focus-to-steps stage alone.
    pub fn run(runs: usize) -> Vec<(String, String, f64)> {
        let gen = prototype_generator();
        let focus = prototype_focus_map();
        let n = gen.geom.width * gen.geom.height;
        let src = vec![7u8; n];
        let mut out = vec![0u8; n];
        let size = format!(
            "{}x{} from {}x{}",
            gen.geom.width, gen.geom.height, focus.width, focus.height
        );
        let copy = median_ms(runs, || {
            out.copy_from_slice(std::hint::black_box(&src));
            std::hint::black_box(&out);
        });
        let mut scratch = CameraSteps {
            width: 0,
            height: 0,
            steps: Vec::new(),
        };
        let full = median_ms(runs, || {
            gen.generate_with(std::hint::black_box(&focus), false, &mut scratch, &mut out)
                .expect("generate");
            std::hint::black_box(&out);
        });
        let cold = median_ms(runs.min(5), || {
            let g = prototype_generator();
            g.generate(std::hint::black_box(&focus), false, &mut out)
                .expect("generate");
            std::hint::black_box(&out);
        });
        // A non-linear (measured-like) grey response takes the table path.
        let mut gen_table = gen.clone();
        gen_table.lut =
            PhaseLut::from_fn(12, |c| (255.0 * c.powf(0.8)).round() as u8).expect("table LUT");
        let table = median_ms(runs, || {
            gen_table
                .generate_with(std::hint::black_box(&focus), false, &mut scratch, &mut out)
                .expect("generate");
            std::hint::black_box(&out);
        });
        let steps_only = median_ms(runs, || {
            focus_to_increments_into(
                std::hint::black_box(&focus),
                &gen.map,
                gen.range_d,
                gen.mode,
                false,
                &mut scratch,
            )
            .expect("steps");
            std::hint::black_box(&scratch);
        });
        let (steps, _) =
            focus_to_increments(&focus, &gen.map, gen.range_d, gen.mode, false).expect("steps");
        let render_only = median_ms(runs, || {
            render(
                &gen.geom,
                &gen.warp,
                &steps,
                gen.outside,
                &gen.lut,
                &mut out,
            )
            .expect("render");
            std::hint::black_box(&out);
        });
        vec![
            ("memcpy_output".into(), format!("{n} bytes"), copy),
            ("slm_pattern".into(), size.clone(), full),
            ("slm_pattern_table_lut".into(), size.clone(), table),
            ("slm_pattern_new_homography".into(), size.clone(), cold),
            ("slm_pattern_render_only".into(), size.clone(), render_only),
            ("slm_pattern_steps_only".into(), size, steps_only),
        ]
    }
}
