//! Calibration of the Split-Lohmann model from a measured PSF stack: `svaf-calib fit`.
//!
//! # Pipeline
//! 1. [`prepare`]: read the manifest and images, subtract darks, mask saturated and hot pixels,
//!    estimate the read noise, detect the source, cut a crop per source (frames of one source share
//!    it), and weight every pixel by its inverse variance `1 / (d / g + sigma_read^2)`.
//! 2. [`coarse_start`]: a start that does not need a close guess: each frame's background and
//!    flux; per ramp, the depth of best focus from a sharpness measure (parabola through the
//!    sharpest depth and its neighbours); a line through those gives `focus_offset_d` and
//!    `focus_gain_d_per_cpx`; the source position from the sharpest frame's centroid. C0, the plate
//!    rotation and the CP1 radius start at their nominal values, aberrations at zero.
//! 3. [`StackProblem`]: the level-2 model of every frame, `counts = amplitude psf + background`,
//!    with the system parameters shared by all frames, one position per source, one amplitude and
//!    background per frame. It hands Levenberg-Marquardt ([`lm::LevenbergMarquardt`]) the normal
//!    equations assembled frame by frame in parallel from the forward-mode PSF Jacobian (one
//!    matrix product `J^T [W J, W_model J, W r]` per frame). Between full assemblies LM may take
//!    chord steps: the last `J^T W J` with the exact adjoint gradient, while they contract; the
//!    last step always starts from a full assembly within the settling tolerance (criterion in
//!    `FisherTracked`), so the optimum and its Fisher information are those of plain LM. Above
//!    the Nyquist sampling (`fft_factor` > 2) the matrices before that one (the identifiability
//!    probe's too) come from the same model at `fft_factor` 2, about half the cost, while LM's
//!    costs and gradients stay the fit's own: the fixed point does not move. The slow twin
//!    [`fit_stack_reference`] assembles the fit's own Jacobian at every accepted point.
//! 4. Identifiability: before fitting, the Fisher information at the start is checked; a system
//!    parameter along a (near-)null direction (e.g. C0, the plate rotation and the CP1 radius when
//!    every ramp is zero) is held fixed and reported as not identifiable.
//! 5. Uncertainty: `Cov = F^{-1} max(1, chi2/dof)` from the Fisher information `F = J^T W J` at
//!    the optimum; with a known truth, the Cramer-Rao bound `F(truth)^{-1}` for the same data.
//!
//! Frames the sampling cannot represent at the start (the pupil grid's guard) are excluded and
//! listed, instead of being fitted with a wrong PSF.

pub mod dotgrid;
pub mod field;
pub mod global;
pub mod ladder;
pub mod lm;
pub mod quality;
pub mod study;

use crate::calibration::{CalibratedParameters, Calibration, Estimate, FieldTerms, SCHEMA_VERSION};
use crate::io::IoError;
use crate::manifest::{read_grey, GreyImage, Kind, Manifest, ManifestError};
use argmin::core::{CostFunction, Error as ArgminError, Executor, Jacobian, State};
use lm::{LevenbergMarquardt, NormalEquations};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::{
    Frame, ModelError, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams, View,
};

/// Name of the object-space defocus scale `k` in the fit's parameter list: the true
/// `(f_obj / f0)^2` over the nominal one from the manifest's `objective_focal_mm`. It follows the
/// model's system parameters in the flat vector (index `N_SYSTEM_SCALARS + n_zernike`).
pub const OBJECT_DEFOCUS_SCALE: &str = "object_defocus_scale";

/// The names of the flat vector the fit indexes with `free`: the model's system parameters, then
/// [`OBJECT_DEFOCUS_SCALE`].
pub fn fit_parameter_names(noll: &[usize]) -> Vec<String> {
    let mut v = SystemParams::names(noll);
    v.push(OBJECT_DEFOCUS_SCALE.to_string());
    v
}

/// Distinct object depths (dioptres, to 1e-9 D) among the frames `active` (indices into
/// `stack.frames`).
pub fn distinct_depths(stack: &PreparedStack, active: &[usize]) -> usize {
    let mut d: Vec<f64> = active
        .iter()
        .map(|&a| stack.frames[a].frame.object_d)
        .collect();
    d.sort_by(f64::total_cmp);
    d.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    d.len()
}

/// Errors of the fit; each names the file and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{path}: {what}: expected {expected}, got {got}")]
    Data {
        path: PathBuf,
        what: String,
        expected: String,
        got: String,
    },
    #[error("{0}")]
    NotIdentifiable(String),
    #[error("solver failed: {0}")]
    Solver(String),
}

/// Options of the fit.
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// Pupil samples of the level-2 model (DFT 2x).
    pub pupil_n: usize,
    /// Crop size in pixels (at most the image size).
    pub crop: usize,
    /// Zernike terms to fit (Noll indices).
    pub noll: Vec<usize>,
    /// Iteration limit of the solver.
    pub max_iters: u64,
    /// The solver.
    pub solver: SolverKind,
    /// Where the fit starts.
    pub start: StartKind,
    /// Evaluation budget of the global start ([`StartKind::Global`]) and of BOBYQA.
    pub max_evals: u32,
    /// DFT length as a multiple of `pupil_n` (at least 2: the intensity's Nyquist rate).
    /// Default 3: against PSFs rendered at 8x, a 2x fit leaves residual biases of up to 2 sigma
    /// (coma, the focus gain) even with the cubic pixel integration; 3x does not (50-seed study
    /// in `measurements/studies/`, `docs/notes/calibration-sampling.md`).
    pub fft_factor: usize,
    /// Thresholds of the verdict written as `fit.quality` ([`quality`]).
    pub quality_limits: quality::QualityLimits,
    /// Fit the object-space defocus scale ([`OBJECT_DEFOCUS_SCALE`]) when the stack spans at
    /// least 3 object depths (default `true`); otherwise it is held at 1 (the nominal objective).
    pub fit_object_defocus_scale: bool,
}

impl FitOptions {
    /// The model's sampling for a square crop.
    pub fn sampling(&self, crop: usize) -> SamplingSpec {
        SamplingSpec {
            fft_n: self.fft_factor.max(2) * self.pupil_n,
            ..SamplingSpec::new(self.pupil_n, crop)
        }
    }
}

/// Where a fit starts (module docs, step 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StartKind {
    /// Focus offset and gain from the data (best focus per ramp, then a line); C0, the plate
    /// rotation and the CP1 radius at the manifest's nominal values; aberrations zero.
    #[default]
    Coarse,
    /// Everything at the manifest's nominal values (`optics.focus_offset_d`, default 0, and
    /// `optics.focus_gain_d_per_cpx`, default from C0); aberrations zero.
    Nominal,
    /// The nominal start, then NLopt's MLSL over C0, offset and gain ([`global`]), then the
    /// local solver from the best point.
    Global,
}

/// Which solver minimises the weighted least-squares cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// Levenberg-Marquardt on normal equations from the forward-mode Jacobian ([`lm`]).
    #[default]
    LevenbergMarquardt,
    /// argmin's L-BFGS (More-Thuente line search) on the adjoint gradient: one forward and one
    /// backward pass per frame and evaluation, no Jacobian.
    Lbfgs,
    /// NLopt's L-BFGS (`NLOPT_LD_LBFGS`) on the same adjoint gradient: the C library as an
    /// independent alternative.
    NloptLbfgs,
    /// NLopt's BOBYQA (derivative-free) on the variable-projection cost ([`global::bobyqa`]).
    NloptBobyqa,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            pupil_n: 128,
            crop: 64,
            noll: (5..=11).collect(),
            max_iters: 60,
            solver: SolverKind::LevenbergMarquardt,
            start: StartKind::Coarse,
            max_evals: 3000,
            fft_factor: 3,
            quality_limits: quality::QualityLimits::default(),
            fit_object_defocus_scale: true,
        }
    }
}

/// One frame, ready to fit.
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    pub file: String,
    pub frame: Frame,
    pub source: usize,
    /// Crop origin in the image (column, row).
    pub origin: [usize; 2],
    /// Dark-subtracted counts on the crop (ADU), row-major.
    pub counts: Vec<f64>,
    /// Inverse variances (0 = masked).
    pub weights: Vec<f64>,
    pub background0: f64,
    pub flux0: f64,
    pub sharpness: f64,
    pub masked: usize,
    /// Read-noise variance of the dark-subtracted counts, ADU^2.
    pub read_var: f64,
}

/// The prepared measurement.
#[derive(Debug, Clone)]
pub struct PreparedStack {
    pub manifest: Manifest,
    pub frames: Vec<PreparedFrame>,
    pub crop: usize,
    pub n_sources: usize,
    pub read_noise_adu: f64,
    /// Source position estimates (image coordinates, x = column).
    pub sources0: Vec<[f64; 2]>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        0.0
    } else {
        v[v.len() / 2]
    }
}

fn border(img: &GreyImage, width: usize) -> Vec<f64> {
    let mut out = Vec::new();
    for r in 0..img.rows {
        for c in 0..img.cols {
            if r < width || c < width || r + width >= img.rows || c + width >= img.cols {
                out.push(img.data[r * img.cols + c]);
            }
        }
    }
    out
}

/// Read, dark-subtract, mask, crop and weight every frame of a PSF stack.
pub fn prepare(dir: &Path, opts: &FitOptions) -> Result<PreparedStack, FitError> {
    let manifest = Manifest::load(dir)?;
    if manifest.kind != Kind::PsfStack {
        return Err(FitError::Data {
            path: dir.join("manifest.toml"),
            what: "kind".into(),
            expected: "\"psf_stack\" (dot grids are not fitted yet)".into(),
            got: "\"dot_grid\"".into(),
        });
    }
    let channel = manifest.camera.channel.clone();
    let full = ((1u64 << manifest.camera.bit_depth) - 1) as f64;
    let gain = manifest.camera.gain_e_per_adu.unwrap_or(1.0);
    let mut depths: Vec<f64> = manifest.frames.iter().map(|f| f.object_diopter).collect();
    depths.sort_by(|a, b| a.total_cmp(b));
    depths.dedup();
    if depths.len() < 2 {
        return Err(FitError::Data {
            path: dir.join("manifest.toml"),
            what: "frame[*].object_diopter".into(),
            expected: "at least two different depths (with one depth the ramp-to-dioptre map is not identifiable)".into(),
            got: format!("the single depth {} D", depths[0]),
        });
    }
    // Sources: manifest ids, frames without one get their own.
    let mut ids: BTreeMap<Option<u32>, usize> = BTreeMap::new();
    let mut src_of = Vec::new();
    for (i, f) in manifest.frames.iter().enumerate() {
        let key = f.source.map(Some).unwrap_or(None);
        let idx = if key.is_some() {
            let n = ids.len();
            *ids.entry(key).or_insert(n)
        } else {
            let n = ids.len() + i + 1_000_000;
            n
        };
        src_of.push(idx);
    }
    let mut remap: BTreeMap<usize, usize> = BTreeMap::new();
    for s in &mut src_of {
        let n = remap.len();
        *s = *remap.entry(*s).or_insert(n);
    }
    let n_sources = remap.len();
    // Images.
    let mut raws = Vec::new();
    let mut darks: BTreeMap<String, GreyImage> = BTreeMap::new();
    let mut shape = None;
    for f in &manifest.frames {
        let path = dir.join(&f.file);
        let img = read_grey(&path, channel.as_deref())?;
        if img.data.iter().any(|v| !v.is_finite()) {
            return Err(FitError::Data {
                path,
                what: "pixel values".into(),
                expected: "finite numbers".into(),
                got: "NaN or infinity".into(),
            });
        }
        match shape {
            None => shape = Some((img.rows, img.cols, f.file.clone())),
            Some((r, c, ref first)) if (r, c) != (img.rows, img.cols) => {
                return Err(FitError::Data {
                    path,
                    what: "image size".into(),
                    expected: format!("{c}x{r} like {first}"),
                    got: format!("{}x{}", img.cols, img.rows),
                })
            }
            _ => {}
        }
        if let Some(d) = &f.dark {
            if !darks.contains_key(d) {
                let dimg = read_grey(&dir.join(d), channel.as_deref())?;
                if (dimg.rows, dimg.cols) != (img.rows, img.cols) {
                    return Err(FitError::Data {
                        path: dir.join(d),
                        what: "dark frame size".into(),
                        expected: format!("{}x{}", img.cols, img.rows),
                        got: format!("{}x{}", dimg.cols, dimg.rows),
                    });
                }
                darks.insert(d.clone(), dimg);
            }
        }
        raws.push(img);
    }
    let (rows, cols, _) = shape.expect("at least one frame");
    // Read noise: from the dark frames' spread, or the frames' borders.
    let read_noise = {
        let mut devs = Vec::new();
        let samples: Vec<f64> = match darks.values().next() {
            Some(d) => d.data.clone(),
            None => border(&raws[0], 4),
        };
        let mut s = samples.clone();
        let med = median(&mut s);
        for v in &samples {
            devs.push((v - med).abs());
        }
        // Clipped standard deviation (the MAD of integer-valued data is too coarse), which
        // already includes the quantisation noise of the dark frame.
        let clip = 5.0 * 1.4826 * median(&mut devs) + 3.0;
        let kept: Vec<f64> = samples
            .iter()
            .copied()
            .filter(|v| (v - med).abs() <= clip)
            .collect();
        let mean = kept.iter().sum::<f64>() / kept.len().max(1) as f64;
        let var =
            kept.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (kept.len().max(2) - 1) as f64;
        var.sqrt().max(0.5)
    };
    let crop = opts.crop.min(rows).min(cols);
    let mut pre = Vec::new();
    for ((f, img), &src) in manifest.frames.iter().zip(&raws).zip(&src_of) {
        let path = dir.join(&f.file);
        let dark = f.dark.as_ref().map(|d| &darks[d]);
        let mut counts = Vec::with_capacity(img.data.len());
        let mut masked_px = vec![false; img.data.len()];
        for (i, &v) in img.data.iter().enumerate() {
            if v >= full {
                masked_px[i] = true;
            }
            counts.push(v - dark.map(|d| d.data[i]).unwrap_or(0.0));
        }
        if masked_px.iter().all(|m| *m) {
            return Err(FitError::Data {
                path,
                what: "saturation".into(),
                expected: "some unsaturated pixels".into(),
                got: format!("every pixel at full scale {full}"),
            });
        }
        // Hot pixels: far above every neighbour.
        for r in 1..rows - 1 {
            for c in 1..cols - 1 {
                let i = r * cols + c;
                let mut nb = [0.0; 8];
                let mut k = 0;
                for dr in [-1i64, 0, 1] {
                    for dc in [-1i64, 0, 1] {
                        if dr != 0 || dc != 0 {
                            nb[k] = counts
                                [((r as i64 + dr) as usize) * cols + (c as i64 + dc) as usize];
                            k += 1;
                        }
                    }
                }
                let max_nb = nb.iter().cloned().fold(f64::MIN, f64::max);
                if counts[i] > 3.0 * max_nb.max(0.0) + 10.0 * read_noise {
                    masked_px[i] = true;
                }
            }
        }
        let mut b = border(
            &GreyImage {
                rows,
                cols,
                data: counts.clone(),
            },
            3,
        );
        let bg = median(&mut b);
        let peak = counts
            .iter()
            .zip(&masked_px)
            .filter(|(_, m)| !**m)
            .map(|(v, _)| v - bg)
            .fold(f64::MIN, f64::max);
        if peak < 5.0 * read_noise {
            return Err(FitError::Data {
                path,
                what: "source".into(),
                expected: format!(
                    "a point source at least 5 sigma ({:.1} ADU) above the background",
                    5.0 * read_noise
                ),
                got: format!("a peak of {peak:.1} ADU"),
            });
        }
        let flux: f64 = counts
            .iter()
            .zip(&masked_px)
            .filter(|(_, m)| !**m)
            .map(|(v, _)| v - bg)
            .sum();
        // Sharpness: the normalised second moment N sum d^2 / (sum d)^2 (1 for a flat image, N
        // for a single bright pixel); it needs no background estimate, so a blur that fills the
        // image does not fool it.
        let (s1, s2, nn) = counts
            .iter()
            .zip(&masked_px)
            .filter(|(_, m)| !**m)
            .fold((0.0, 0.0, 0.0), |(a, b, n), (v, _)| {
                (a + v.max(0.0), b + v.max(0.0).powi(2), n + 1.0)
            });
        pre.push((
            f,
            src,
            counts,
            masked_px,
            bg,
            flux.max(1.0),
            nn * s2 / (s1 * s1).max(1e-300),
        ));
    }
    // Source positions from the sharpest frame of each source.
    let mut sources0 = vec![[(cols as f64 - 1.0) / 2.0, (rows as f64 - 1.0) / 2.0]; n_sources];
    for s in 0..n_sources {
        let best = pre
            .iter()
            .filter(|p| p.1 == s)
            .max_by(|a, b| a.6.total_cmp(&b.6));
        if let Some((_, _, counts, masked, bg, _, _)) = best {
            let peak = counts.iter().map(|v| v - bg).fold(f64::MIN, f64::max);
            let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
            for r in 0..rows {
                for c in 0..cols {
                    let i = r * cols + c;
                    let v = counts[i] - bg;
                    if !masked[i] && v > 0.2 * peak {
                        sx += v * c as f64;
                        sy += v * r as f64;
                        sw += v;
                    }
                }
            }
            sources0[s] = [sx / sw, sy / sw];
        }
    }
    // Flux: a blur larger than the image loses light over its edges and inflates the border
    // background; start every frame of a source from the flux of its sharpest frames instead,
    // and from the lower decile of the frame as background.
    let mut src_flux = vec![0.0; n_sources];
    for (s, sf) in src_flux.iter_mut().enumerate() {
        let mut v: Vec<(f64, f64)> = pre
            .iter()
            .filter(|p| p.1 == s)
            .map(|p| (p.6, p.5))
            .collect();
        v.sort_by(|a, b| b.0.total_cmp(&a.0));
        let top: Vec<f64> = v.iter().take(v.len().div_ceil(3)).map(|p| p.1).collect();
        *sf = top.iter().sum::<f64>() / top.len().max(1) as f64;
    }
    let mut frames = Vec::new();
    for (f, src, counts, masked, bg, flux, sharp) in pre {
        let mut sorted = counts.clone();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let low = sorted[sorted.len() / 10];
        let bg = bg.min(low.max(0.0));
        let flux = if flux < 0.5 * src_flux[src] {
            src_flux[src]
        } else {
            flux
        };
        let [sx, sy] = sources0[src];
        let c0 = ((sx - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(cols - crop);
        let r0 = ((sy - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(rows - crop);
        // Read-noise variance: the frame's, plus the dark frame's when one was subtracted.
        let read_var = read_noise * read_noise * if f.dark.is_some() { 2.0 } else { 1.0 };
        let mut cc = Vec::with_capacity(crop * crop);
        let mut w = Vec::with_capacity(crop * crop);
        let mut nmask = 0;
        for r in 0..crop {
            for c in 0..crop {
                let i = (r + r0) * cols + c + c0;
                let v = counts[i];
                cc.push(v);
                if masked[i] {
                    w.push(0.0);
                    nmask += 1;
                } else {
                    w.push(1.0 / (v.max(0.0) / gain + read_var));
                }
            }
        }
        frames.push(PreparedFrame {
            file: f.file.clone(),
            frame: Frame {
                object_d: f.object_diopter,
                ramp_cycles_per_px: f.ramp_cycles_per_px,
                view: View::Full,
            },
            source: src,
            origin: [c0, r0],
            counts: cc,
            weights: w,
            background0: bg,
            flux0: flux,
            sharpness: sharp,
            masked: nmask,
            read_var,
        });
    }
    Ok(PreparedStack {
        manifest,
        frames,
        crop,
        n_sources,
        read_noise_adu: read_noise,
        sources0,
    })
}

/// Coarse focus map from the data: per ramp, the depth of best sharpness (parabola-refined),
/// then a least-squares line. Returns (offset, gain, per-ramp best focus).
pub fn coarse_start(stack: &PreparedStack, nominal_gain: f64) -> (f64, f64, Vec<(f64, f64)>) {
    let samples: Vec<(f64, f64, f64)> = stack
        .frames
        .iter()
        .map(|f| (f.frame.ramp_cycles_per_px, f.frame.object_d, f.sharpness))
        .collect();
    focus_line(&samples, nominal_gain)
}

/// The focus map from `(ramp, object depth, sharpness)` samples: per ramp the depth of best
/// sharpness (a parabola through the sharpest depth and its neighbours), then a least-squares
/// line `depth = offset + gain * ramp` through those. With a single ramp the gain is
/// `nominal_gain`. Returns (offset, gain, per-ramp best focus). Shared by the PSF-stack and the
/// dot-grid starts.
pub fn focus_line(samples: &[(f64, f64, f64)], nominal_gain: f64) -> (f64, f64, Vec<(f64, f64)>) {
    let mut ramps: Vec<f64> = samples.iter().map(|s| s.0).collect();
    ramps.sort_by(|a, b| a.total_cmp(b));
    ramps.dedup();
    let mut best = Vec::new();
    for &nu in &ramps {
        let mut pts: Vec<(f64, f64)> = samples
            .iter()
            .filter(|s| s.0 == nu)
            .map(|s| (s.1, s.2))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let Some((k, _)) = pts
            .iter()
            .enumerate()
            .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
        else {
            continue;
        };
        let mut d = pts[k].0;
        if k > 0 && k + 1 < pts.len() {
            let (x0, y0) = pts[k - 1];
            let (x1, y1) = pts[k];
            let (x2, y2) = pts[k + 1];
            let den = (x0 - x1) * (x0 - x2) * (x1 - x2);
            let a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den;
            let b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den;
            if a < 0.0 {
                d = (-b / (2.0 * a)).clamp(x0, x2);
            }
        }
        best.push((nu, d));
    }
    if best.len() >= 2 {
        let n = best.len() as f64;
        let mx = best.iter().map(|p| p.0).sum::<f64>() / n;
        let my = best.iter().map(|p| p.1).sum::<f64>() / n;
        let sxy: f64 = best.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = best.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let gain = if sxx > 0.0 { sxy / sxx } else { nominal_gain };
        (my - gain * mx, gain, best)
    } else {
        let (nu, d) = best.first().copied().unwrap_or((0.0, 0.0));
        (d - nominal_gain * nu, nominal_gain, best)
    }
}

/// The least-squares problem of a PSF stack. Parameters are scaled: `theta = theta0 + scale * p`.
pub struct StackProblem {
    pub model: PupilPsf,
    pub stack: PreparedStack,
    /// Indices (into the flat system vector) of the fitted system parameters.
    pub free: Vec<usize>,
    pub sys0: SystemParams,
    /// The object-space defocus scale where it is not fitted (and the start where it is).
    pub defocus_scale0: f64,
    pub theta0: Vec<f64>,
    pub scale: Vec<f64>,
    /// Frames in use.
    pub active: Vec<usize>,
}

/// Unpacked parameters.
#[derive(Debug, Clone)]
pub struct Unpacked {
    /// The system parameters, the focus map in true object dioptres.
    pub sys: SystemParams,
    /// The object-space defocus scale `k` (1: the nominal objective).
    pub object_defocus_scale: f64,
    /// What the model evaluates: `sys` with the offset and gain times `k` (with every object
    /// depth times `k`, see [`StackProblem::model_frame_of`]).
    pub model_sys: SystemParams,
    pub sources: Vec<[f64; 2]>,
    pub amp: Vec<f64>,
    pub bg: Vec<f64>,
}

impl StackProblem {
    fn n_free(&self) -> usize {
        self.free.len()
    }

    /// Flat index of source `s`'s x.
    fn src_index(&self, s: usize) -> usize {
        self.n_free() + 2 * s
    }

    fn frame_index(&self, a: usize) -> usize {
        self.n_free() + 2 * self.stack.n_sources + 2 * a
    }

    /// Number of fitted parameters.
    pub fn n_params(&self) -> usize {
        self.n_free() + 2 * self.stack.n_sources + 2 * self.active.len()
    }

    /// Names of the fitted parameters.
    pub fn names(&self) -> Vec<String> {
        let sys_names = fit_parameter_names(self.model.noll());
        let mut v: Vec<String> = self.free.iter().map(|&i| sys_names[i].clone()).collect();
        for s in 0..self.stack.n_sources {
            v.push(format!("source[{s}].x_px"));
            v.push(format!("source[{s}].y_px"));
        }
        for &a in &self.active {
            v.push(format!("{}.amplitude", self.stack.frames[a].file));
            v.push(format!("{}.background", self.stack.frames[a].file));
        }
        v
    }

    /// theta from scaled p.
    pub fn theta(&self, p: &DVector<f64>) -> Vec<f64> {
        self.theta0
            .iter()
            .zip(&self.scale)
            .zip(p.iter())
            .map(|((t, s), x)| t + s * x)
            .collect()
    }

    /// Unpack scaled parameters.
    pub fn unpack(&self, p: &DVector<f64>) -> Unpacked {
        let th = self.theta(p);
        let mut flat = self.sys0.to_vec();
        flat.push(self.defocus_scale0);
        for (k, &i) in self.free.iter().enumerate() {
            flat[i] = th[k];
        }
        let k_scale = flat.pop().expect("layout");
        let sys = SystemParams::from_slice(&flat, self.model.n_zernike()).expect("layout");
        let mut model_sys = sys.clone();
        model_sys.focus_offset_d *= k_scale;
        model_sys.focus_gain_d_per_cpx *= k_scale;
        let sources = (0..self.stack.n_sources)
            .map(|s| [th[self.src_index(s)], th[self.src_index(s) + 1]])
            .collect();
        let amp = (0..self.active.len())
            .map(|a| th[self.frame_index(a)])
            .collect();
        let bg = (0..self.active.len())
            .map(|a| th[self.frame_index(a) + 1])
            .collect();
        Unpacked {
            sys,
            object_defocus_scale: k_scale,
            model_sys,
            sources,
            amp,
            bg,
        }
    }

    /// The frame the model evaluates: its object depth times the defocus scale. The defocus and
    /// the defocus walk depend on `k (D - offset - gain nu)` and `k (D - offset)` only
    /// (`docs/physics.md`), so `(k D, k offset, k gain)` in the nominal model is the scaled model.
    pub fn model_frame_of(&self, u: &Unpacked, f: &PreparedFrame) -> Frame {
        Frame {
            object_d: f.frame.object_d * u.object_defocus_scale,
            ..f.frame
        }
    }

    /// Per fitted system parameter `k`, the model's Jacobian columns and coefficients that make
    /// its column on frame `f`: one column for most; `k x` the model's for the offset and gain;
    /// for the defocus scale `(offset - D) d/d offset + gain d/d gain` (the model's columns at
    /// the scaled point; `d/dD = -d/d offset` there).
    fn system_columns(&self, u: &Unpacked, f: &PreparedFrame) -> Vec<[(usize, f64); 2]> {
        let n_model = N_SYSTEM_SCALARS + self.model.n_zernike();
        let k = u.object_defocus_scale;
        self.free
            .iter()
            .map(|&i| match i {
                1 | 2 => [(i, k), (i, 0.0)],
                i if i == n_model => [
                    (1, u.sys.focus_offset_d - f.frame.object_d),
                    (2, u.sys.focus_gain_d_per_cpx),
                ],
                i => [(i, 1.0), (i, 0.0)],
            })
            .collect()
    }

    fn centre(&self, u: &Unpacked, f: &PreparedFrame) -> [f64; 2] {
        let s = u.sources[f.source];
        [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64]
    }

    /// Model counts of active frame `a`.
    pub fn model_frame(&self, u: &Unpacked, a: usize) -> Result<Vec<f64>, ModelError> {
        self.model_frame_ws(u, a, &mut Default::default())
    }

    /// [`StackProblem::model_frame`] with a caller-owned workspace.
    fn model_frame_ws(
        &self,
        u: &Unpacked,
        a: usize,
        ws: &mut svaf_model::psf::pupil::PupilWorkspace,
    ) -> Result<Vec<f64>, ModelError> {
        let f = &self.stack.frames[self.active[a]];
        let psf = self.model.forward(
            &u.model_sys,
            &self.model_frame_of(u, f),
            self.centre(u, f),
            ws,
        )?;
        Ok(psf.iter().map(|p| u.amp[a] * p + u.bg[a]).collect())
    }

    /// Normal equations in scaled parameters, and the cost; `fisher_weights` uses
    /// `1/(m/g + sigma^2)` (the Fisher information) instead of the data-based weights.
    pub fn normal_equations(
        &self,
        p: &DVector<f64>,
        fisher_weights: bool,
    ) -> Result<NormalEquations, ModelError> {
        let (ne, _) = self.assemble(p, fisher_weights, false)?;
        Ok(ne)
    }

    /// The data-weighted normal equations and, from the same Jacobian in the same pass, the
    /// Fisher information `J^T W(model) J` (scaled parameters) at `p`.
    pub fn normal_equations_and_fisher(
        &self,
        p: &DVector<f64>,
    ) -> Result<(NormalEquations, DMatrix<f64>), ModelError> {
        let (ne, f) = self.assemble(p, false, true)?;
        Ok((ne, f.expect("requested")))
    }

    /// One pass over the frames: per frame the forward-mode Jacobian, accumulated into the
    /// normal equations (weights from the data, or from the model with `fisher_weights`) and,
    /// with `also_fisher`, into the Fisher information too. Frames are folded into one
    /// accumulator per rayon job, not one matrix per frame.
    fn assemble(
        &self,
        p: &DVector<f64>,
        fisher_weights: bool,
        also_fisher: bool,
    ) -> Result<(NormalEquations, Option<DMatrix<f64>>), ModelError> {
        let u = self.unpack(p);
        let np = self.n_params();
        let nf = self.n_free();
        let ncols_model = N_SYSTEM_SCALARS + self.model.n_zernike() + 2;
        let gain = self.stack.manifest.camera.gain_e_per_adu.unwrap_or(1.0);
        struct Acc {
            jtj: DMatrix<f64>,
            jtr: DVector<f64>,
            fisher: Option<DMatrix<f64>>,
            cost: f64,
            ws: svaf_model::psf::pupil::PupilWorkspace,
            /// The model's Jacobian (column-major, pixels x model columns), then the PSF and a
            /// column of ones (the amplitude's and the background's columns, unscaled).
            jac: Vec<f64>,
            /// The weighted columns: `w * jac` (data weights), `w_model * jac` (with
            /// `also_fisher`) and `w * r`, column-major.
            rhs: Vec<f64>,
            /// `jac^T rhs`.
            prod: DMatrix<f64>,
        }
        let new_acc = || Acc {
            jtj: DMatrix::zeros(np, np),
            jtr: DVector::zeros(np),
            fisher: also_fisher.then(|| DMatrix::zeros(np, np)),
            cost: 0.0,
            ws: Default::default(),
            jac: Vec::new(),
            rhs: Vec::new(),
            prod: DMatrix::zeros(0, 0),
        };
        let frame = |mut acc: Acc, a: usize| -> Result<Acc, ModelError> {
            let f = &self.stack.frames[self.active[a]];
            let psf = self.model.psf_jacobian_into(
                &u.model_sys,
                &self.model_frame_of(&u, f),
                self.centre(&u, f),
                &mut acc.ws,
                &mut acc.jac,
            )?;
            let npx = psf.len();
            acc.jac.extend_from_slice(&psf);
            acc.jac.extend(std::iter::repeat_n(1.0, npx));
            let nm = ncols_model + 2;
            // Local columns: free system params, source x, y, amplitude, background; their
            // model columns and scales.
            let idx: Vec<usize> = (0..nf)
                .chain([
                    self.src_index(f.source),
                    self.src_index(f.source) + 1,
                    self.frame_index(a),
                    self.frame_index(a) + 1,
                ])
                .collect();
            let nl = idx.len();
            // Each local column as model columns with coefficients (a second coefficient of 0
            // adds nothing, exactly).
            let sys_cols = self.system_columns(&u, f);
            let cols: Vec<[(usize, f64); 2]> = (0..nl)
                .map(|k| match k {
                    k if k < nf => sys_cols[k],
                    k if k < nf + 2 => [(ncols_model - 2 + (k - nf), 1.0), (0, 0.0)],
                    k => [(ncols_model + (k - nf - 2), 1.0), (0, 0.0)],
                })
                .collect();

            let scale: Vec<f64> = (0..nl)
                .map(|k| self.scale[idx[k]] * if k < nf + 2 { u.amp[a] } else { 1.0 })
                .collect();
            // Weights (masked pixels: 0 in both) and weighted residuals.
            let nblocks = if also_fisher { 2 } else { 1 };
            let nr = nblocks * nm + 1;
            acc.rhs.clear();
            acc.rhs.resize(npx * nr, 0.0);
            let (wblocks, wr) = acc.rhs.split_at_mut(nblocks * nm * npx);
            let (w_data, w_model) = wblocks.split_at_mut(nm * npx);
            for px in 0..npx {
                if f.weights[px] <= 0.0 {
                    continue;
                }
                let m = u.amp[a] * psf[px] + u.bg[a];
                let wm = 1.0 / (m.max(0.0) / gain + f.read_var);
                let w = if fisher_weights { wm } else { f.weights[px] };
                let r = m - f.counts[px];
                acc.cost += 0.5 * w * r * r;
                wr[px] = w * r;
                w_data[px] = w;
                if also_fisher {
                    w_model[px] = wm;
                }
            }
            // Weighted copies of the columns (the weights sit in each block's first column).
            for (block, _) in [(&mut *w_data, 0), (&mut *w_model, 1)]
                .into_iter()
                .take(nblocks)
            {
                let (w, rest) = block.split_at_mut(npx);
                for c in (1..nm).rev() {
                    let dst = &mut rest[(c - 1) * npx..c * npx];
                    for ((d, wv), j) in dst.iter_mut().zip(&*w).zip(&acc.jac[c * npx..]) {
                        *d = wv * j;
                    }
                }
                for (wv, j) in w.iter_mut().zip(&acc.jac[..npx]) {
                    *wv *= j;
                }
            }
            // jac^T rhs in one matrix product: nm x nr.
            let jt = nalgebra::DMatrixView::from_slice_with_strides(&acc.jac, nm, npx, npx, 1);
            let rhs = nalgebra::DMatrixView::from_slice(&acc.rhs, npx, nr);
            acc.prod.resize_mut(nm, nr, 0.0);
            acc.prod.gemm(1.0, &jt, &rhs, 0.0);
            // Scatter the scaled upper triangles to the global (symmetric) matrices.
            let prod = &acc.prod;
            let at = |cs: &[(usize, f64); 2], col: usize| -> f64 {
                cs.iter()
                    .filter(|(_, c)| *c != 0.0)
                    .map(|&(m, c)| c * prod[(m, col)])
                    .sum()
            };
            let pair = |ci: &[(usize, f64); 2], cj: &[(usize, f64); 2], off: usize| -> f64 {
                cj.iter()
                    .filter(|(_, c)| *c != 0.0)
                    .map(|&(m, c)| c * at(ci, off + m))
                    .sum()
            };
            let mut jtr_local = vec![0.0; nl];
            let mut jtj_local = vec![0.0; nl * nl];
            let mut fisher_local = vec![0.0; if also_fisher { nl * nl } else { 0 }];
            for j in 0..nl {
                jtr_local[j] = scale[j] * at(&cols[j], nr - 1);
                for i in 0..=j {
                    let s = scale[i] * scale[j];
                    jtj_local[i * nl + j] = s * pair(&cols[i], &cols[j], 0);
                    if also_fisher {
                        fisher_local[i * nl + j] = s * pair(&cols[i], &cols[j], nm);
                    }
                }
            }
            for j in 0..nl {
                acc.jtr[idx[j]] += jtr_local[j];
                for i in 0..=j {
                    let v = jtj_local[i * nl + j];
                    acc.jtj[(idx[i], idx[j])] += v;
                    if i != j {
                        acc.jtj[(idx[j], idx[i])] += v;
                    }
                    if let Some(fm) = acc.fisher.as_mut() {
                        let v = fisher_local[i * nl + j];
                        fm[(idx[i], idx[j])] += v;
                        if i != j {
                            fm[(idx[j], idx[i])] += v;
                        }
                    }
                }
            }
            Ok(acc)
        };
        let total = (0..self.active.len())
            .into_par_iter()
            .try_fold(new_acc, frame)
            .try_reduce(new_acc, |mut a, b| {
                a.jtj += b.jtj;
                a.jtr += b.jtr;
                a.cost += b.cost;
                if let (Some(x), Some(y)) = (a.fisher.as_mut(), b.fisher) {
                    *x += y;
                }
                Ok(a)
            })?;
        Ok((
            NormalEquations {
                jtj: total.jtj,
                jtr: total.jtr,
                cost: total.cost,
            },
            total.fisher,
        ))
    }

    /// Gradient of the cost in scaled parameters from the frames' backward passes.
    pub fn adjoint_gradient(&self, p: &DVector<f64>) -> Result<DVector<f64>, ModelError> {
        Ok(self.cost_and_gradient(p)?.1)
    }

    /// The cost and its gradient in scaled parameters from one forward and one backward pass per
    /// frame (the cost as the loss's sum, which agrees with [`StackProblem::cost_of`] to rounding).
    pub fn cost_and_gradient(&self, p: &DVector<f64>) -> Result<(f64, DVector<f64>), ModelError> {
        use svaf_model::loss::{frame_loss_grad, FrameData, LossKind};
        let u = self.unpack(p);
        let parts: Vec<Result<svaf_model::loss::LossGrad, ModelError>> = (0..self.active.len())
            .into_par_iter()
            .map_init(Default::default, |ws, a| {
                let f = &self.stack.frames[self.active[a]];
                let c = self.centre(&u, f);
                let fp = svaf_model::FrameParams {
                    cx_px: c[0],
                    cy_px: c[1],
                    amplitude: u.amp[a],
                    background: u.bg[a],
                };
                let data = FrameData {
                    counts: &f.counts,
                    weights: &f.weights,
                };
                frame_loss_grad(
                    &self.model,
                    &u.model_sys,
                    &self.model_frame_of(&u, f),
                    &fp,
                    &data,
                    LossKind::WeightedLeastSquares,
                    ws,
                )
            })
            .collect();
        let mut g = DVector::<f64>::zeros(self.n_params());
        let mut cost = 0.0;
        for (a, part) in parts.into_iter().enumerate() {
            let lg = part?;
            cost += lg.loss;
            let sys = lg.system.to_vec();
            let f = &self.stack.frames[self.active[a]];
            for (k, cs) in self.system_columns(&u, f).iter().enumerate() {
                g[k] += cs
                    .iter()
                    .filter(|(_, c)| *c != 0.0)
                    .map(|&(m, c)| c * sys[m])
                    .sum::<f64>();
            }
            let si = self.src_index(f.source);
            g[si] += lg.frame.cx_px;
            g[si + 1] += lg.frame.cy_px;
            let fi = self.frame_index(a);
            g[fi] += lg.frame.amplitude;
            g[fi + 1] += lg.frame.background;
        }
        for (gi, s) in g.iter_mut().zip(&self.scale) {
            *gi *= s;
        }
        Ok((cost, g))
    }

    /// Cost only.
    pub fn cost_of(&self, p: &DVector<f64>) -> Result<f64, ModelError> {
        let u = self.unpack(p);
        let costs: Vec<Result<f64, ModelError>> = (0..self.active.len())
            .into_par_iter()
            .map_init(Default::default, |ws, a| {
                let f = &self.stack.frames[self.active[a]];
                let m = self.model_frame_ws(&u, a, ws)?;
                Ok(m.iter()
                    .zip(&f.counts)
                    .zip(&f.weights)
                    .map(|((m, d), w)| 0.5 * w * (m - d).powi(2))
                    .sum())
            })
            .collect();
        costs.into_iter().sum()
    }
}

impl CostFunction for StackProblem {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        Ok(self.cost_of(p)?)
    }
}

impl argmin::core::Gradient for StackProblem {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    /// The cost's gradient in scaled parameters by the adjoint (no Jacobian).
    fn gradient(&self, p: &DVector<f64>) -> Result<DVector<f64>, ArgminError> {
        Ok(self.adjoint_gradient(p)?)
    }
}

impl Jacobian for StackProblem {
    type Param = DVector<f64>;
    type Jacobian = NormalEquations;
    fn jacobian(&self, p: &DVector<f64>) -> Result<NormalEquations, ArgminError> {
        Ok(self.normal_equations(p, false)?)
    }
}

/// The stack problem for Levenberg-Marquardt, keeping the Fisher information of the last
/// linearisation point (assembled in the same pass as the normal equations), so that the
/// uncertainty does not need another Jacobian after the fit.
///
/// # Chord steps (fewer Jacobians)
/// When LM asks for the normal equations at a new point `p`, and the step that led there was
/// predicted by the last normal equations to within [`CHORD_RATIO_TOL`] (the quadratic model
/// holds), the cost's gradient `g` at `p` is computed by the adjoint (one forward and one
/// backward pass per frame, about a tenth of a Jacobian) and the last full `J^T W J` is kept:
/// LM gets `((J^T W J)_last, g)`, a chord (frozen-matrix) Gauss-Newton step that is exact in
/// the gradient. Chord steps converge linearly, at the rate of the matrix's relative change
/// since it was assembled, so they continue only while the predicted decrease
/// `next = g^T (J^T W J)_last^{-1} g / 2` (chi^2/2 units) shrinks at least 4-fold per step, and
/// at most [`CHORD_MAX_STEPS`] in a row. The full normal equations are assembled again
/// - when `next` falls below the LM's `abs_tol` (0.05: a step of about 0.3 standard errors,
///   see [`lm`]), or is expected to from the last contraction: the point is then within the
///   settling step of the optimum, so the Fisher information assembled there is the one at the
///   optimum (as without chord steps), and LM's step from there settles the fit ("settle");
/// - when the model of the last step was off by more than the tolerance, or the chord does not
///   contract ("refresh").
///
/// # Coarse matrices (cheaper Jacobians)
/// With a `coarse` problem (the same parameters and frames at the intensity's Nyquist sampling,
/// `fft_factor` 2, where a Jacobian costs about half), every assembly before the settling one
/// takes its `J^T W J` from the coarse model, at most [`COARSE_MAX_REFRESH`] times, and its
/// gradient and cost from the fit's own model by the adjoint. LM's cost, gradient and therefore
/// its fixed point stay those of the fine model; the coarse matrix only changes the path (its
/// relative error adds to the chord's contraction rate). The settling assembly, and every one
/// after it, is the fine model's, with its Fisher information: the returned optimum and σ are
/// those of the fine model.
///
/// The returned optimum is therefore reached by a full Gauss-Newton step from within the
/// settling tolerance, as in plain LM; the chord steps and the coarse matrices only replace the
/// intermediate Jacobians.
///
/// A trial cost is evaluated together with its gradient (forward and backward pass) while the
/// next assembly is expected to need it (after a chord step or a coarse assembly), so that an
/// accepted trial does not repeat its forward pass.
struct FisherTracked<'a> {
    inner: &'a StackProblem,
    /// The same problem at a coarser sampling, for the matrices before the settling assembly.
    coarse: Option<&'a StackProblem>,
    last: std::sync::Arc<std::sync::Mutex<Option<(DVector<f64>, DMatrix<f64>)>>>,
    /// The last normal equations handed to LM (full or chord) and where.
    last_ne: std::sync::Mutex<Option<(DVector<f64>, NormalEquations)>>,
    /// `next` of the chord steps since the last full assembly.
    chord: std::sync::Mutex<Vec<f64>>,
    /// Costs (and gradients, when evaluated together) so far (the last few), to reuse at the
    /// same point.
    costs: std::sync::Mutex<Vec<CostEntry>>,
    /// Evaluate the next trial cost with its gradient.
    fuse: std::sync::atomic::AtomicBool,
    /// The fine model has been assembled at a settling point (no coarse matrices after it).
    fine: std::sync::atomic::AtomicBool,
    /// The LM's `abs_tol`; 0 switches chord steps off.
    abs_tol: f64,
    /// Chord steps taken (for the fit's record).
    chord_steps: std::sync::atomic::AtomicUsize,
    /// Coarse assemblies made here (for the fit's record; the start's is counted by the caller).
    coarse_assemblies: std::sync::atomic::AtomicUsize,
}

/// A cached evaluation: the point, its cost and (when evaluated together) its gradient.
type CostEntry = (DVector<f64>, f64, Option<DVector<f64>>);

/// Relative agreement between the predicted and the actual decrease of the last step needed
/// before a chord step is tried ([`FisherTracked`]).
const CHORD_RATIO_TOL: f64 = 0.1;
/// Most chord steps in a row ([`FisherTracked`]).
const CHORD_MAX_STEPS: usize = 4;
/// Most coarse assemblies per fit after the start's ([`FisherTracked`]).
const COARSE_MAX_REFRESH: usize = 3;

/// What [`FisherTracked`] hands LM at a new point.
enum Assembly {
    /// Chord normal equations: the last matrix, the exact gradient.
    Chord(NormalEquations),
    /// A new matrix is needed; the point is not yet within the settling tolerance.
    Refresh,
    /// A new matrix at a point within the settling tolerance (or chord steps are off).
    Settle,
}

impl<'a> FisherTracked<'a> {
    fn new(
        inner: &'a StackProblem,
        coarse: Option<&'a StackProblem>,
        start: (DVector<f64>, NormalEquations),
        abs_tol: f64,
    ) -> Self {
        let coarse = coarse.filter(|_| abs_tol > 0.0);
        Self {
            inner,
            coarse,
            last: Default::default(),
            last_ne: std::sync::Mutex::new(Some(start)),
            chord: Default::default(),
            costs: Default::default(),
            fuse: std::sync::atomic::AtomicBool::new(coarse.is_some()),
            fine: std::sync::atomic::AtomicBool::new(coarse.is_none()),
            abs_tol,
            chord_steps: Default::default(),
            coarse_assemblies: Default::default(),
        }
    }

    /// A cost already evaluated at exactly `p`.
    fn cached_cost(&self, p: &DVector<f64>) -> Option<f64> {
        let costs = self.costs.lock().expect("cost cache");
        costs
            .iter()
            .rev()
            .find(|(q, ..)| q == p)
            .map(|(_, c, _)| *c)
    }

    /// The cost and gradient at `p`, from the cache when a trial evaluated both there.
    fn cost_and_gradient(&self, p: &DVector<f64>) -> Result<(f64, DVector<f64>), ModelError> {
        let hit = {
            let costs = self.costs.lock().expect("cost cache");
            costs
                .iter()
                .rev()
                .find(|(q, ..)| q == p)
                .and_then(|(_, c, g)| g.clone().map(|g| (*c, g)))
        };
        match hit {
            Some(cg) => Ok(cg),
            None => self.inner.cost_and_gradient(p),
        }
    }

    fn remember(&self, p: &DVector<f64>, c: f64, g: Option<DVector<f64>>) {
        let mut costs = self.costs.lock().expect("cost cache");
        if costs.len() >= 8 {
            costs.remove(0);
        }
        costs.push((p.clone(), c, g));
    }

    /// Chord normal equations at `p`, or which full assembly is due (see the type's docs).
    fn try_chord(&self, p: &DVector<f64>) -> Result<Assembly, ModelError> {
        if self.abs_tol <= 0.0 {
            return Ok(Assembly::Settle);
        }
        let chord = self.chord.lock().expect("chord");
        if chord.len() >= CHORD_MAX_STEPS {
            return Ok(Assembly::Refresh);
        }
        if let [.., a, b] = chord.as_slice() {
            // Expected next prediction from the last contraction.
            if b * (b / a) < self.abs_tol {
                return Ok(Assembly::Settle);
            }
        }
        drop(chord);
        let Some(c_new) = self.cached_cost(p) else {
            return Ok(Assembly::Refresh);
        };
        let last = self.last_ne.lock().expect("normal equations");
        let Some((p_old, ne)) = last.as_ref() else {
            return Ok(Assembly::Refresh);
        };
        let d = p - p_old;
        let predicted = -(ne.jtr.dot(&d) + 0.5 * d.dot(&(&ne.jtj * &d)));
        let actual = ne.cost - c_new;
        if self.chord.lock().expect("chord").is_empty()
            && !(predicted > 0.0 && (actual / predicted - 1.0).abs() < CHORD_RATIO_TOL)
        {
            return Ok(Assembly::Refresh);
        }
        let Some(chol) = ne.jtj.clone().cholesky() else {
            return Ok(Assembly::Refresh);
        };
        let jtj = ne.jtj.clone();
        drop(last);
        let (_, g) = self.cost_and_gradient(p)?;
        let next = 0.5 * g.dot(&chol.solve(&g));
        let mut chord = self.chord.lock().expect("chord");
        if next < self.abs_tol {
            return Ok(Assembly::Settle);
        }
        if chord.last().is_some_and(|prev| next >= 0.25 * *prev) {
            return Ok(Assembly::Refresh);
        }
        chord.push(next);
        Ok(Assembly::Chord(NormalEquations {
            jtj,
            jtr: g,
            cost: c_new,
        }))
    }
}

impl CostFunction for FisherTracked<'_> {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        if let Some(c) = self.cached_cost(p) {
            return Ok(c);
        }
        if self.fuse.load(std::sync::atomic::Ordering::Relaxed) {
            let (c, g) = self.inner.cost_and_gradient(p)?;
            self.remember(p, c, Some(g));
            return Ok(c);
        }
        let c = self.inner.cost_of(p)?;
        self.remember(p, c, None);
        Ok(c)
    }
}

impl Jacobian for FisherTracked<'_> {
    type Param = DVector<f64>;
    type Jacobian = NormalEquations;
    fn jacobian(&self, p: &DVector<f64>) -> Result<NormalEquations, ArgminError> {
        use std::sync::atomic::Ordering::Relaxed;
        let next = self.try_chord(p)?;
        let coarse = self
            .coarse
            .filter(|_| !self.fine.load(Relaxed))
            .filter(|_| self.coarse_assemblies.load(Relaxed) < COARSE_MAX_REFRESH);
        let ne = match (next, coarse) {
            (Assembly::Chord(ne), _) => {
                self.chord_steps.fetch_add(1, Relaxed);
                // The next point needs its gradient unless the contraction already says it
                // settles there (`try_chord`'s expectation test).
                let settles = match self.chord.lock().expect("chord").as_slice() {
                    [.., a, b] => b * (b / a) < self.abs_tol,
                    _ => false,
                };
                self.fuse.store(!settles, Relaxed);
                ne
            }
            (Assembly::Refresh, Some(coarse)) => {
                self.chord.lock().expect("chord").clear();
                let (cost, jtr) = self.cost_and_gradient(p)?;
                let jtj = coarse.normal_equations(p, false)?.jtj;
                self.coarse_assemblies.fetch_add(1, Relaxed);
                self.fuse.store(true, Relaxed);
                NormalEquations { jtj, jtr, cost }
            }
            (next, _) => {
                self.chord.lock().expect("chord").clear();
                let (ne, fisher) = self.inner.normal_equations_and_fisher(p)?;
                *self.last.lock().expect("fisher lock") = Some((p.clone(), fisher));
                self.fine.store(true, Relaxed);
                // After a settling assembly LM's step usually ends the fit: no gradient then.
                self.fuse.store(
                    matches!(next, Assembly::Refresh) && self.abs_tol > 0.0,
                    Relaxed,
                );
                ne
            }
        };
        *self.last_ne.lock().expect("normal equations") = Some((p.clone(), ne.clone()));
        Ok(ne)
    }
}

/// The stack cost scaled by a constant, with refused trial points mapped to +inf (for L-BFGS).
struct Normalised {
    inner: StackProblem,
    scale: f64,
}

impl CostFunction for Normalised {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        Ok(self
            .inner
            .cost_of(p)
            .map(|c| c * self.scale)
            .unwrap_or(f64::INFINITY))
    }
}

impl argmin::core::Gradient for Normalised {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    fn gradient(&self, p: &DVector<f64>) -> Result<DVector<f64>, ArgminError> {
        Ok(self.inner.adjoint_gradient(p)? * self.scale)
    }
}

/// Best parameter, iteration count, termination text and whether the solver met its own
/// convergence criterion (not a limit) of a finished argmin run.
fn outcome<I: State<Param = DVector<f64>>>(state: &I) -> (DVector<f64>, u64, String, bool) {
    let reason = state.get_termination_reason();
    let term = reason.map(|r| r.text().to_string()).unwrap_or_default();
    let converged = matches!(
        reason,
        Some(
            argmin::core::TerminationReason::SolverConverged
                | argmin::core::TerminationReason::TargetCostReached
                | argmin::core::TerminationReason::SolverExit(_)
        )
    );
    (
        state.get_best_param().cloned().expect("best parameter"),
        state.get_iter(),
        term,
        converged,
    )
}

/// Whether an NLopt run ended on one of its tolerances rather than an evaluation or time limit.
pub(crate) fn nlopt_converged(
    r: &Result<(nlopt::SuccessState, f64), (nlopt::FailState, f64)>,
) -> bool {
    matches!(
        r,
        Ok((
            nlopt::SuccessState::Success
                | nlopt::SuccessState::StopValReached
                | nlopt::SuccessState::FtolReached
                | nlopt::SuccessState::XtolReached,
            _
        ))
    )
}

/// Result of a fit.
#[derive(Debug, Clone)]
pub struct FitResult {
    pub calibration: Calibration,
    pub names: Vec<String>,
    pub values: Vec<f64>,
    pub sigma: Vec<f64>,
    pub correlation: DMatrix<f64>,
    pub chi2_dof: f64,
    pub iterations: u64,
    pub termination: String,
    /// The solver met its convergence criterion (not its iteration or evaluation limit).
    pub converged: bool,
    /// The verdict on the fit, also written into `calibration.fit`.
    pub quality: quality::QualityReport,
    pub seconds: f64,
    pub excluded: Vec<(String, String)>,
    pub not_identifiable: Vec<String>,
    pub problem_names_sys: Vec<String>,
    pub unpacked: Unpacked,
}

/// Which system parameters to hold fixed: those along near-null directions of the scaled Fisher
/// information (the data cannot tell them apart from the others).
fn unidentifiable(ne: &NormalEquations, n_sys: usize) -> Vec<usize> {
    let n = ne.jtj.nrows();
    let d: Vec<f64> = (0..n).map(|i| ne.jtj[(i, i)].max(1e-300).sqrt()).collect();
    let mut corr = ne.jtj.clone();
    for i in 0..n {
        for j in 0..n {
            corr[(i, j)] /= d[i] * d[j];
        }
    }
    let mut drop = Vec::new();
    for i in 0..n_sys {
        if ne.jtj[(i, i)] <= 1e-20 * (0..n).map(|k| ne.jtj[(k, k)]).fold(0.0, f64::max) {
            drop.push(i);
        }
    }
    loop {
        let keep: Vec<usize> = (0..n).filter(|i| !drop.contains(i)).collect();
        let sub = DMatrix::from_fn(keep.len(), keep.len(), |a, b| corr[(keep[a], keep[b])]);
        let eig = sub.symmetric_eigen();
        let (kmin, &lmin) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        if lmin > 1e-9 {
            break;
        }
        let v = eig.eigenvectors.column(kmin);
        let Some((a, _)) = keep
            .iter()
            .enumerate()
            .filter(|(_, &g)| g < n_sys)
            .max_by(|x, y| v[x.0].abs().total_cmp(&v[y.0].abs()))
        else {
            break;
        };
        drop.push(keep[a]);
    }
    drop
}

/// The fit's starting point: coarse system parameters, the frames in use (and those excluded,
/// with the reason) and the parameter scales.
pub struct Start {
    pub sys0: SystemParams,
    /// The object-space defocus scale at the start (1: the nominal objective).
    pub defocus_scale0: f64,
    pub active: Vec<usize>,
    pub excluded: Vec<(String, String)>,
    sys_scale: Vec<f64>,
    /// The cost of the active frames at the start (the problem's `p = 0`), from the sampling
    /// guard's forward passes, when known.
    cost0: Option<f64>,
}

impl Start {
    /// The cost (`chi^2 / 2`) of the active frames at this start, when it was computed with it
    /// (by [`start`] and [`start_at`], from the sampling guard's forward passes).
    pub fn cost(&self) -> Option<f64> {
        self.cost0
    }
}

/// Compute the starting point of a fit (see the module docs, step 2).
pub fn start(stack: &PreparedStack, opts: &FitOptions) -> Result<Start, FitError> {
    let optics = stack.manifest.optics_config();
    let nominal_gain = stack
        .manifest
        .optics
        .focus_gain_d_per_cpx
        .unwrap_or(optics.nominal_focus_gain_d_per_cpx());
    let (off0, gain0) = match opts.start {
        StartKind::Coarse => {
            let (o, g, _) = coarse_start(stack, nominal_gain);
            (o, g)
        }
        StartKind::Nominal | StartKind::Global => (
            stack.manifest.optics.focus_offset_d.unwrap_or(0.0),
            nominal_gain,
        ),
    };
    let mut sys0 = SystemParams::nominal(&optics, off0, opts.noll.len());
    sys0.focus_gain_d_per_cpx = gain0;
    start_at(stack, opts, sys0)
}

/// The starting point at given system parameters: the frames the sampling can represent there
/// (the others excluded, with the reason) and the parameter scales.
pub fn start_at(
    stack: &PreparedStack,
    opts: &FitOptions,
    sys0: SystemParams,
) -> Result<Start, FitError> {
    let optics = stack.manifest.optics_config();
    let model = PupilPsf::new(
        optics,
        opts.sampling(stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &opts.noll,
    )?;
    // Exclude frames the sampling cannot represent at the start.
    let mut active = Vec::new();
    let mut excluded = Vec::new();
    // Each frame's cost there too, as `StackProblem::cost_of` sums it at `p = 0`.
    let guards: Vec<Result<f64, ModelError>> = stack
        .frames
        .par_iter()
        .map_init(Default::default, |ws, f| {
            let s = stack.sources0[f.source];
            let centre = [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64];
            let psf = model.forward(&sys0, &f.frame, centre, ws)?;
            Ok(psf
                .iter()
                .map(|p| f.flux0 * p + f.background0)
                .zip(&f.counts)
                .zip(&f.weights)
                .map(|((m, d), w)| 0.5 * w * (m - d).powi(2))
                .sum())
        })
        .collect();
    let mut cost0 = 0.0;
    for (i, (f, g)) in stack.frames.iter().zip(guards).enumerate() {
        match g {
            Ok(c) => {
                active.push(i);
                cost0 += c;
            }
            Err(e @ ModelError::Aliasing { .. }) => excluded.push((f.file.clone(), e.to_string())),
            Err(e) => return Err(e.into()),
        }
    }
    if active.len() < 2 {
        return Err(FitError::NotIdentifiable(format!(
            "only {} frame(s) can be modelled at pupil_n = {}; raise --pupil-n (excluded: {:?})",
            active.len(),
            opts.pupil_n,
            excluded
        )));
    }
    let sys_scale = system_scales(opts, &sys0);
    Ok(Start {
        sys0,
        defocus_scale0: 1.0,
        active,
        excluded,
        sys_scale,
        cost0: Some(cost0),
    })
}

/// The scales of the flat fit parameters at `sys0` (`theta = theta0 + scale p`): 10 % of
/// C0, the CP1 radius and the gain, 0.1 D in the offset, 0.01 rad, 0.05 waves, and 0.01 in the
/// object-space defocus scale.
pub(crate) fn system_scales(opts: &FitOptions, sys0: &SystemParams) -> Vec<f64> {
    let mut flat = sys0.to_vec();
    flat.push(1.0);
    fit_parameter_names(&opts.noll)
        .iter()
        .zip(&flat)
        .map(|(n, v)| match n.as_str() {
            "c0_m2" | "cp1_radius_m" | "focus_gain_d_per_cpx" => v.abs().max(1e-12) * 0.1,
            "focus_offset_d" => 0.1,
            "plate_rotation_rad" => 0.01,
            OBJECT_DEFOCUS_SCALE => 0.01,
            _ => 0.05,
        })
        .collect()
}

/// The least-squares problem at `start` with the system parameters `free` fitted.
pub fn build_problem(
    stack: &PreparedStack,
    opts: &FitOptions,
    start: &Start,
    free: Vec<usize>,
) -> Result<StackProblem, FitError> {
    let optics = stack.manifest.optics_config();
    let mut sys_flat = start.sys0.to_vec();
    sys_flat.push(start.defocus_scale0);
    let mut theta0: Vec<f64> = free.iter().map(|&i| sys_flat[i]).collect();
    let mut scale: Vec<f64> = free.iter().map(|&i| start.sys_scale[i]).collect();
    for s in &stack.sources0 {
        theta0.extend_from_slice(s);
        scale.extend_from_slice(&[0.1, 0.1]);
    }
    for &a in &start.active {
        let f: &PreparedFrame = &stack.frames[a];
        theta0.push(f.flux0);
        theta0.push(f.background0);
        scale.push(0.01 * f.flux0.max(1.0));
        scale.push(stack.read_noise_adu.max(1.0));
    }
    Ok(StackProblem {
        model: PupilPsf::new(
            optics,
            opts.sampling(stack.crop),
            Spectrum::mono(optics.wavelength_m),
            &opts.noll,
        )?,
        stack: stack.clone(),
        free,
        sys0: start.sys0.clone(),
        defocus_scale0: start.defocus_scale0,
        theta0,
        scale,
        active: start.active.clone(),
    })
}

/// The problem at the fit's start with every system parameter and the object-space defocus
/// scale free (for tests and tools).
pub fn stack_problem_at_start(
    stack: &PreparedStack,
    opts: &FitOptions,
) -> Result<StackProblem, FitError> {
    let st = start(stack, opts)?;
    build_problem(
        stack,
        opts,
        &st,
        (0..=N_SYSTEM_SCALARS + opts.noll.len()).collect(),
    )
}

/// Fit a prepared stack (module docs). `progress(iteration, cost)` is called after every
/// iteration.
///
/// Errors: too few frames the sampling can model, a Fisher information that is singular at the
/// optimum ([`FitError::NotIdentifiable`]), a solver failure.
pub fn fit_stack(
    stack: PreparedStack,
    opts: &FitOptions,
    progress: Progress,
) -> Result<FitResult, FitError> {
    fit_stack_with(stack, opts, progress, true)
}

/// The slow twin of [`fit_stack`] for tests and timing: Levenberg-Marquardt without chord steps
/// and without coarse matrices (`FisherTracked`), a full Jacobian of the fit's model at every
/// accepted point. Other solvers run as in [`fit_stack`].
///
/// Errors: as [`fit_stack`].
pub fn fit_stack_reference(
    stack: PreparedStack,
    opts: &FitOptions,
    progress: Progress,
) -> Result<FitResult, FitError> {
    fit_stack_with(stack, opts, progress, false)
}

/// [`fit_stack`] (`shortcuts`) or [`fit_stack_reference`].
fn fit_stack_with(
    stack: PreparedStack,
    opts: &FitOptions,
    progress: Progress,
    shortcuts: bool,
) -> Result<FitResult, FitError> {
    let t0 = std::time::Instant::now();
    let optics = stack.manifest.optics_config();
    let mut st = start(&stack, opts)?;
    let mut global_evals = 0;
    if opts.start == StartKind::Global {
        let all: Vec<usize> = (0..N_SYSTEM_SCALARS + opts.noll.len()).collect();
        let problem = build_problem(&stack, opts, &st, all)?;
        let g = global::global_start(
            &problem,
            global::GlobalBox::default(),
            opts.max_evals,
            &|e, c| (progress)(e, c),
        );
        global_evals = g.evaluations;
        // Restart there, so that frames the nominal start could not model come back.
        st = start_at(&stack, opts, problem.unpack(&g.p).sys)?;
    }
    let excluded = st.excluded.clone();
    // The model's system parameters, then the object-space defocus scale when three or more
    // object depths can tell it from the focus map (docs/physics.md, identifiability).
    let n_model_sys = N_SYSTEM_SCALARS + opts.noll.len();
    let scale_free = opts.fit_object_defocus_scale && distinct_depths(&stack, &st.active) >= 3;
    let n_sys_all = n_model_sys + usize::from(scale_free);
    let build = |free: Vec<usize>| build_problem(&stack, opts, &st, free);
    let all: Vec<usize> = (0..n_sys_all).collect();
    // Levenberg-Marquardt at a sampling finer than the Nyquist rate takes its matrices before the
    // settling step from the Nyquist-rate model (`FisherTracked`), the identifiability probe's too.
    let coarse_opts = (shortcuts
        && opts.solver == SolverKind::LevenbergMarquardt
        && opts.fft_factor > 2)
        .then(|| FitOptions {
            fft_factor: 2,
            ..opts.clone()
        });
    let probe = build_problem(
        &stack,
        coarse_opts.as_ref().unwrap_or(opts),
        &st,
        all.clone(),
    )?;
    let p0 = DVector::zeros(probe.n_params());
    let ne0 = probe.normal_equations(&p0, false)?;
    let dropped = unidentifiable(&ne0, n_sys_all);
    let sys_names = fit_parameter_names(&opts.noll);
    let mut not_identifiable: Vec<String> = dropped.iter().map(|&i| sys_names[i].clone()).collect();
    if !scale_free {
        not_identifiable.push(OBJECT_DEFOCUS_SCALE.to_string());
    }
    let free: Vec<usize> = all.into_iter().filter(|i| !dropped.contains(i)).collect();
    let problem = build(free.clone())?;
    let p0 = DVector::zeros(problem.n_params());
    let observer = ProgressObserver { f: progress };
    let last_fisher = std::sync::Arc::new(std::sync::Mutex::new(None));
    // Set by Levenberg-Marquardt: chord steps taken, the cost at its optimum.
    let mut chord_steps = 0usize;
    let mut coarse_assemblies = 0usize;
    let mut final_cost = None;
    let (p, iterations, termination, converged) = match opts.solver {
        SolverKind::NloptBobyqa => {
            let keep: Vec<usize> = free
                .iter()
                .copied()
                .chain(n_sys_all..probe.n_params())
                .collect();
            // Whitened by the identifiability probe's normal equations at the start (same point,
            // same scaling): BOBYQA's iterations stay derivative-free, its coordinates are the
            // start's standard errors ([`global::bobyqa_whitened`]).
            let fisher = ne0.jtj.select_rows(&keep).select_columns(&keep);
            let progress = |e, c| (observer.f)(e, c);
            let o = match global::bobyqa_whitened(
                &problem,
                &p0,
                &fisher,
                1.0,
                0.01,
                opts.max_evals,
                &progress,
            ) {
                Some(o) => o,
                None => global::bobyqa(&problem, &p0, 10.0, opts.max_evals, &progress),
            };
            (o.p, o.evaluations, o.termination, o.converged)
        }
        SolverKind::LevenbergMarquardt => {
            // The identifiability probe's normal equations restricted to the free parameters are
            // the solver's first ones (same point, same scaling).
            let keep: Vec<usize> = free
                .iter()
                .copied()
                .chain(n_sys_all..probe.n_params())
                .collect();
            let mut ne_start = NormalEquations {
                jtj: ne0.jtj.select_rows(&keep).select_columns(&keep),
                jtr: ne0.jtr.select_rows(&keep),
                cost: ne0.cost,
            };
            // A coarse probe gives the matrix and the first gradient (far from the optimum the
            // models' gradients agree closely); LM's costs are the fit's model's, the start's
            // from the sampling guard's forward passes.
            let coarse = match &coarse_opts {
                Some(co) => {
                    ne_start.cost = match st.cost0 {
                        Some(c) => c,
                        None => problem.cost_of(&p0)?,
                    };
                    coarse_assemblies = 1;
                    Some(build_problem(&stack, co, &st, free.clone())?)
                }
                None => None,
            };
            let lm = LevenbergMarquardt::default();
            // With chord steps (and coarse matrices) first; if they end where the Fisher
            // information is singular (seen on a 3x3-frame stack: cp1_radius_m driven to where
            // it has no effect), plain LM again from the start, on the fit's model only.
            let mut out = None;
            for chords in [true, false] {
                if chords && !shortcuts {
                    continue;
                }
                let tol = if chords { lm.abs_tol } else { 0.0 };
                if !chords && coarse.is_some() {
                    ne_start = problem.normal_equations(&p0, false)?;
                }
                let tracked = FisherTracked::new(
                    &problem,
                    coarse.as_ref(),
                    (p0.clone(), ne_start.clone()),
                    tol,
                );
                let res = Executor::new(tracked, lm.clone().with_initial(ne_start.clone()))
                    .configure(|s| s.param(p0.clone()).max_iters(opts.max_iters))
                    .add_observer(
                        observer.clone(),
                        argmin::core::observers::ObserverMode::Always,
                    )
                    .run()
                    .map_err(|e| FitError::Solver(e.to_string()))?;
                let tracked = res
                    .problem
                    .problem
                    .as_ref()
                    .expect("the problem is returned");
                let (p, it, term, conv) = outcome(&res.state);
                // The fine model's Fisher information at its last linearisation point, or at
                // the optimum when LM ended before assembling it.
                let fisher = match tracked.last.lock().expect("fisher lock").take() {
                    Some(f) => f,
                    None => (p.clone(), problem.normal_equations(&p, true)?.jtj),
                };
                let singular = fisher.1.clone().try_inverse().is_none();
                chord_steps = tracked
                    .chord_steps
                    .load(std::sync::atomic::Ordering::Relaxed);
                coarse_assemblies += tracked
                    .coarse_assemblies
                    .load(std::sync::atomic::Ordering::Relaxed);
                final_cost = tracked.cached_cost(&p);
                *last_fisher.lock().expect("fisher lock") = Some(fisher);
                out = Some((p, it, term, conv));
                if !(chords && singular && (chord_steps > 0 || coarse.is_some())) {
                    break;
                }
            }
            out.expect("LM ran")
        }
        SolverKind::Lbfgs => {
            // The cost is normalised by its starting value so that the first step (along the
            // raw gradient) is of order one, and a trial point the model refuses (a sampling
            // guard, a negative radius) costs +inf so that the line search backs off.
            let c0 = problem.cost_of(&p0)?.max(1e-300);
            let wrapped = Normalised {
                inner: problem,
                scale: 1.0 / c0,
            };
            let ls = argmin::solver::linesearch::MoreThuenteLineSearch::new();
            let solver = argmin::solver::quasinewton::LBFGS::new(ls, 10)
                .with_tolerance_cost(1e-14)
                .map_err(|e| FitError::Solver(e.to_string()))?;
            let res = Executor::new(wrapped, solver)
                .configure(|s| s.param(p0).max_iters(opts.max_iters * 10))
                .add_observer(observer, argmin::core::observers::ObserverMode::Always)
                .run()
                .map_err(|e| FitError::Solver(e.to_string()))?;
            outcome(&res.state)
        }
        SolverKind::NloptLbfgs => {
            let c0 = problem.cost_of(&p0)?.max(1e-300);
            let n = problem.n_params();
            let evals = std::cell::Cell::new(0u64);
            let obj = |x: &[f64], grad: Option<&mut [f64]>, prob: &mut &StackProblem| -> f64 {
                let p = DVector::from_column_slice(x);
                evals.set(evals.get() + 1);
                let Ok(c) = prob.cost_of(&p) else {
                    return f64::INFINITY;
                };
                if let Some(g) = grad {
                    match prob.adjoint_gradient(&p) {
                        Ok(gv) => {
                            for (gi, v) in g.iter_mut().zip(gv.iter()) {
                                *gi = v / c0;
                            }
                        }
                        Err(_) => return f64::INFINITY,
                    }
                }
                (observer.f)(evals.get(), c);
                c / c0
            };
            let mut opt = nlopt::Nlopt::new(
                nlopt::Algorithm::Lbfgs,
                n,
                obj,
                nlopt::Target::Minimize,
                &problem,
            );
            let _ = opt.set_maxeval((opts.max_iters * 20) as u32);
            let _ = opt.set_ftol_rel(1e-13);
            let mut x: Vec<f64> = p0.iter().copied().collect();
            let run = opt.optimize(&mut x);
            let converged = nlopt_converged(&run);
            let term = match run {
                Ok((state, _)) => format!("NLopt: {state:?}"),
                Err((state, _)) => format!("NLopt stopped: {state:?}"),
            };
            drop(opt);
            (DVector::from_vec(x), evals.get(), term, converged)
        }
    };
    // The solvers may keep the problem (argmin's line search takes it); rebuild the same one.
    let problem = build(free.clone())?;
    // Uncertainty from the Fisher information at the optimum. Levenberg-Marquardt's last
    // linearisation point is within its settling step (about 0.3 sigma, see `lm`) of the
    // optimum, and its Fisher information was assembled there; other solvers assemble it anew.
    let fisher = match last_fisher.lock().expect("fisher lock").take() {
        Some((_, f)) => f,
        None => problem.normal_equations(&p, true)?.jtj,
    };
    let np = problem.n_params();
    let n_px: usize = problem
        .active
        .iter()
        .map(|&a| {
            problem.stack.frames[a]
                .weights
                .iter()
                .filter(|w| **w > 0.0)
                .count()
        })
        .sum();
    let chi2 = 2.0
        * match final_cost {
            Some(c) => c,
            None => problem.cost_of(&p)?,
        };
    let dof = (n_px as f64 - np as f64).max(1.0);
    let chi2_dof = chi2 / dof;
    let degenerate = |f: &DMatrix<f64>| -> String {
        let probe = NormalEquations {
            jtj: f.clone(),
            jtr: DVector::zeros(f.nrows()),
            cost: 0.0,
        };
        let names = problem.names();
        unidentifiable(&probe, problem.n_free())
            .iter()
            .map(|&i| names[i].clone())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let cov_s = fisher.clone().try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable(format!(
            "the Fisher information at the optimum is singular (degenerate there: {}); \
             the solver ended where the data do not constrain these parameters: try --solver lm \
             or fewer free terms",
            degenerate(&fisher)
        ))
    })?;
    let inflate = chi2_dof.max(1.0);
    let theta = problem.theta(&p);
    let sigma: Vec<f64> = (0..np)
        .map(|i| (cov_s[(i, i)] * inflate).sqrt() * problem.scale[i])
        .collect();
    let correlation = DMatrix::from_fn(np, np, |i, j| {
        cov_s[(i, j)] / (cov_s[(i, i)] * cov_s[(j, j)]).sqrt()
    });
    let u = problem.unpack(&p);
    // calib.json
    let est = |name: &str| -> Estimate {
        match problem.names().iter().position(|n| n == name) {
            Some(k) => Estimate::Value {
                value: theta[k],
                sigma: sigma[k],
            },
            None => Estimate::not_identifiable(),
        }
    };
    let mut zernike = BTreeMap::new();
    for j in &opts.noll {
        zernike.insert(j.to_string(), est(&format!("zernike[{j}]")));
    }
    let names = problem.names();
    // The file's optics carry the fitted objective, so every later stage that maps object
    // dioptres to the pupil (kappa = (f_obj / f0)^2) uses it.
    let mut fitted_optics = optics;
    if u.object_defocus_scale > 0.0 {
        fitted_optics.objective_focal_m = optics.objective_focal_m * u.object_defocus_scale.sqrt();
    }
    let calibration = Calibration {
        schema: "svaf-calibration".into(),
        schema_version: SCHEMA_VERSION,
        optics: fitted_optics,
        parameters: CalibratedParameters {
            c0_m2: est("c0_m2"),
            focus_offset_d: est("focus_offset_d"),
            focus_gain_d_per_cpx: est("focus_gain_d_per_cpx"),
            plate_rotation_rad: est("plate_rotation_rad"),
            cp1_radius_m: est("cp1_radius_m"),
            object_defocus_scale: est(OBJECT_DEFOCUS_SCALE),
            zernike,
        },
        field_terms: FieldTerms::default(),
        model: format!(
            "pupil-n{}{}-z{}",
            opts.pupil_n,
            if opts.fft_factor != 2 {
                format!("-fft{}x", opts.fft_factor)
            } else {
                String::new()
            },
            opts.noll
                .iter()
                .map(|j| j.to_string())
                .collect::<Vec<_>>()
                .join(",")
        ),
        fit: serde_json::json!({
            "solver": match opts.solver { SolverKind::LevenbergMarquardt => "levenberg-marquardt", SolverKind::Lbfgs => "lbfgs", SolverKind::NloptLbfgs => "nlopt-lbfgs", SolverKind::NloptBobyqa => "nlopt-bobyqa" },
            "start": match opts.start { StartKind::Coarse => "coarse", StartKind::Nominal => "nominal", StartKind::Global => "global" },
            "global_start_evaluations": global_evals,
            "iterations": iterations,
            "chord_steps": chord_steps,
            "coarse_assemblies": coarse_assemblies,
            "termination": termination,
            "converged": converged,
            "max_iterations": opts.max_iters,
            "chi2_per_dof": chi2_dof,
            "dof": dof,
            "seconds": t0.elapsed().as_secs_f64(),
            "nominal_objective_focal_m": optics.objective_focal_m,
            "frames_used": problem.active.len(),
            "frames_excluded": excluded.iter().map(|(f, r)| serde_json::json!({"file": f, "reason": r})).collect::<Vec<_>>(),
            "not_identifiable": not_identifiable,
            "read_noise_adu": problem.stack.read_noise_adu,
            "sources_px": u.sources,
            "parameter_names": names,
            "correlation": (0..np).map(|i| (0..np).map(|j| correlation[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
        }),
    };
    let quality = quality::assess(
        &quality::FitSummary {
            names: &names,
            values: &theta,
            not_identifiable: not_identifiable.clone(),
            chi2_dof,
            converged,
            termination: termination.clone(),
            iterations,
            max_iters: opts.max_iters,
        },
        &optics,
        &opts.quality_limits,
    );
    let mut calibration = calibration;
    quality.write_into(&mut calibration.fit);
    Ok(FitResult {
        calibration,
        quality,
        names,
        values: theta,
        sigma,
        correlation,
        chi2_dof,
        iterations,
        termination,
        converged,
        seconds: t0.elapsed().as_secs_f64(),
        excluded,
        not_identifiable,
        problem_names_sys: sys_names,
        unpacked: u,
    })
    .map(|r| {
        let _ = &free;
        r
    })
}

/// Cramer-Rao bound (1 sigma) of the fitted parameters for the same frames, at the true
/// parameters `truth` (system) and the fit's nuisance values, with the nominal objective.
pub fn cramer_rao(
    stack: &PreparedStack,
    opts: &FitOptions,
    result: &FitResult,
    truth: &SystemParams,
) -> Result<Vec<f64>, FitError> {
    cramer_rao_scaled(stack, opts, result, truth, 1.0)
}

/// [`cramer_rao`] at a true object-space defocus scale `truth_defocus_scale`.
pub fn cramer_rao_scaled(
    stack: &PreparedStack,
    opts: &FitOptions,
    result: &FitResult,
    truth: &SystemParams,
    truth_defocus_scale: f64,
) -> Result<Vec<f64>, FitError> {
    let optics = stack.manifest.optics_config();
    let model = PupilPsf::new(
        optics,
        opts.sampling(stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &opts.noll,
    )?;
    let sys_names = fit_parameter_names(&opts.noll);
    let free: Vec<usize> = result
        .names
        .iter()
        .filter_map(|n| sys_names.iter().position(|s| s == n))
        .collect();
    let mut truth_flat = truth.to_vec();
    truth_flat.push(truth_defocus_scale);
    let active: Vec<usize> = stack
        .frames
        .iter()
        .enumerate()
        .filter(|(_, f)| !result.excluded.iter().any(|(e, _)| *e == f.file))
        .map(|(i, _)| i)
        .collect();
    let theta0 = result.values.clone();
    let mut theta0 = theta0;
    for (k, &i) in free.iter().enumerate() {
        theta0[k] = truth_flat[i];
    }
    let scale = vec![1.0; theta0.len()];
    let problem = StackProblem {
        model,
        stack: stack.clone(),
        free,
        sys0: truth.clone(),
        defocus_scale0: truth_defocus_scale,
        theta0,
        scale,
        active,
    };
    let p = DVector::zeros(problem.n_params());
    let ne = problem.normal_equations(&p, true)?;
    let cov = ne.jtj.try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable("Fisher information at the truth is singular".into())
    })?;
    Ok((0..cov.nrows()).map(|i| cov[(i, i)].sqrt()).collect())
}

/// Progress callback: `(iteration, cost)` after every solver iteration.
pub type Progress = std::sync::Arc<dyn Fn(u64, f64) + Send + Sync>;

#[derive(Clone)]
struct ProgressObserver {
    f: Progress,
}

impl<I: State> argmin::core::observers::Observe<I> for ProgressObserver
where
    I::Float: Into<f64>,
{
    fn observe_iter(&mut self, state: &I, _kv: &argmin::core::KV) -> Result<(), ArgminError> {
        (self.f)(state.get_iter(), state.get_cost().into());
        Ok(())
    }
}
