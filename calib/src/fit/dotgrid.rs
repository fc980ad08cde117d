//! Calibration from dot grids (`kind = "dot_grid"`): many point sources per image at unknown
//! sub-pixel positions, and from them the field dependence of the aberrations.
//!
//! # Pipeline
//! 1. [`prepare_dot_grid`]: read the manifest and images, subtract darks, mask saturated and hot
//!    pixels (same rules as the PSF stack), estimate the read noise from the dark frame. Dots are
//!    detected once on the sum of all dark-subtracted frames (the in-focus frames make sharp
//!    peaks there, while a single defocused frame shows flat discs with several noise maxima):
//!    a 5x5 box filter, local maxima at least `threshold_sigma` robust sigmas above the median
//!    and [`MIN_PEAK_FRACTION`] of the brightest, non-maximum suppression within a crop (the
//!    rings of defocused discs make weak maxima up to a blur radius from the dot), then a
//!    centroid over a 7x7 window. Each dot
//!    gets one `crop x crop` region of interest for every frame (dots do not move between
//!    frames); every frame must show at least one dot `threshold_sigma` above its noise. Dots
//!    closer than a crop to each other see the neighbour's light unmodelled: keep the grid's
//!    spacing above the crop plus the largest blur radius.
//! 2. Start: per frame the mean ROI sharpness over the dots; per ramp the sharpest depth
//!    (parabola through its neighbours); a line through those gives the focus map, as for the
//!    stack. C0, rotation, CP1 radius at nominal; static and field aberrations at zero.
//! 3. [`GridProblem`]: every (frame, dot) pair is one observation with
//!    `counts = amplitude psf(sys_dot, frame, position) + background` on its ROI; `sys_dot` is
//!    the shared system with the dot's Zernike vector ([`super::field`]). Parameters: the free
//!    system parameters, the field terms, one position per dot shared by all frames, and one
//!    amplitude and background per observation. Levenberg-Marquardt ([`super::lm`]) gets the
//!    normal equations assembled over observations in parallel from the forward-mode Jacobian,
//!    with the field columns by the chain rule (see `field`).
//! 4. Identifiability: a field term is held at zero and reported `{"identifiable": false}` when
//!    the grid has fewer than [`MIN_DOTS_FOR_FIELD`] dots or its basis varies too little over
//!    the dots (standard deviation below [`MIN_FIELD_SPREAD`]: the field is too small); then any
//!    parameter along a null direction of the Fisher information at the start is held fixed, as
//!    for the stack.
//!    Observations the sampling cannot represent at the start (the pupil grid's aliasing guard)
//!    are excluded and listed in `fit.observations_excluded`.
//! 5. Uncertainty: `Cov = F^{-1} max(1, chi2/dof)` at the optimum (model-based weights, the
//!    shared dark included); with a known truth the Cramer-Rao bound for the same data
//!    ([`cramer_rao_grid`]).
//!
//! # Noise
//! A dark-subtracted pixel `d_f = s_f + n_f - n_dark` carries photon and read noise of its own
//! frame (`n_f`, variance `m / g + sigma_r^2`) and the read noise of the dark frame (`n_dark`,
//! variance `sigma_r^2`), which is the same in every frame that subtracts that dark. So per dot
//! and dark, the observations of one pixel have the covariance `C = diag(1 / w_f) + c 1 1^T`
//! (`w_f` the inverse independent variance, 0 where masked; `c = PreparedGrid::dark_var`), and
//! the cost is `1/2 sum_px r^T C^-1 r` with `C^-1 = diag(w) - c / (1 + c sum w) w w^T`
//! (Sherman-Morrison, exact: a test compares it with a dense inverse).
//! [`DotGridOptions::correlated_dark`] `= false` treats `n_dark` as independent per frame
//! (variance `2 sigma_r^2` each). The shared part does not average out over frames for the
//! focus gain: the gain's Jacobian is `nu dpsf/dD`, odd in both the ramp and the defocus, and
//! the two ramps' frames sit symmetrically about their foci, so the eight ramped frames see the
//! same dark pattern coherently. It is a small effect at the study's 2 e- read noise (about
//! 0.15 sigma rms per seed on the gain, `docs/notes/dotgrid-noise-model.md`); it grows with the
//! read noise against the photon noise.
//!
//! # Weights
//! Round 0 weights each pixel by the data, `1 / (d / g + sigma_r^2)`: near the start the model
//! is far off, and the data are the only estimate of the variance. Data weights are Neyman's
//! chi2: a pixel that fluctuates low gets a larger weight, so every fitted level comes out low
//! by about its variance over its level (about 1 ADU on the study's 3-photon sky, a test), and
//! so does the gain. Then `DotGridOptions::reweight` rounds (default 2) refit from the previous
//! optimum with the model's inverse variance ([`reweight_by_model`]), which removes that bias;
//! the second round puts the chi2 on the weights of its own optimum. The two rounds cost about
//! 50 % more fit time. The study's figures for each weighting:
//! `docs/notes/dotgrid-noise-model.md`.
//!
//! # Sampling
//! The default model samples the sensor-plane intensity at `fft_n = 4 pupil_n` (twice the
//! Nyquist rate of `fft_n = 2 pupil_n`) and integrates each pixel by cubic convolution
//! ([`svaf_model::sampling`]). On the shipped sample (rendered at 8x) 2x misfits the coma, while
//! 4x puts all 17 system and field parameters within 2 sigma; at 1e6 photons per dot use 8x
//! (`docs/calibration.md`, "Dot grids"; `docs/notes/calibration-sampling.md`). The ROIs of a
//! dot grid cannot sit on the pixel grid the way a simulator's crops can, so the fit must not
//! rely on sharing the renderer's sampling. The simulator renders dot grids at 8x.

use super::field::{curvature_d_per_px2, dot_zernike, FieldFrame, FieldModel, Seidel};
use super::lm::{LevenbergMarquardt, NormalEquations};
use super::{FitError, Progress};
use crate::calibration::{CalibratedParameters, Calibration, Estimate, FieldTerms, SCHEMA_VERSION};
use crate::manifest::{read_grey, GreyImage, Kind, Manifest};
use argmin::core::{CostFunction, Error as ArgminError, Executor, Jacobian, State};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::{
    psf::pupil::PupilWorkspace, Frame, ModelError, PsfModel, PupilPsf, SamplingSpec, Spectrum,
    SystemParams, View,
};

/// Fewer dots than this: no field term is identifiable.
pub const MIN_DOTS_FOR_FIELD: usize = 4;
/// A field term whose basis has a smaller standard deviation over the dots (normalised field
/// units, `|h| <= 1` on the sensor) is not identifiable: the grid covers too small a field.
pub const MIN_FIELD_SPREAD: f64 = 0.05;

/// A detection must reach this fraction of the brightest dot's (smoothed, summed) peak.
pub const MIN_PEAK_FRACTION: f64 = 0.1;

/// Options of the dot-grid fit.
#[derive(Debug, Clone)]
pub struct DotGridOptions {
    /// Pupil samples of the level-2 model.
    pub pupil_n: usize,
    /// DFT length as a multiple of `pupil_n` (module docs: 4 by default).
    pub fft_factor: usize,
    /// ROI size per dot, pixels.
    pub crop: usize,
    /// Static Zernike terms (Noll; 4 is not allowed, the focus map carries defocus).
    pub noll: Vec<usize>,
    /// Fit the field terms.
    pub field: bool,
    /// Iteration limit.
    pub max_iters: u64,
    /// Detection threshold in robust sigmas.
    pub threshold_sigma: f64,
    /// Rounds of refitting with weights from the model instead of the data (module docs,
    /// "Weights"); 0 keeps the data-based weights.
    pub reweight: usize,
    /// Treat the read noise of a dark frame as shared by every frame that subtracts it (module
    /// docs, "Noise"); `false` treats it as independent per frame. Read by
    /// [`prepare_dot_grid`] (it sets `PreparedGrid::dark_var`).
    pub correlated_dark: bool,
    /// Thresholds of the verdict written as `fit.quality` ([`super::quality`]).
    pub quality_limits: super::quality::QualityLimits,
}

impl Default for DotGridOptions {
    fn default() -> Self {
        Self {
            pupil_n: 96,
            fft_factor: 4,
            crop: 48,
            noll: (5..=11).collect(),
            field: true,
            max_iters: 40,
            threshold_sigma: 5.0,
            reweight: 2,
            correlated_dark: true,
            quality_limits: super::quality::QualityLimits::default(),
        }
    }
}

impl DotGridOptions {
    fn sampling(&self) -> SamplingSpec {
        SamplingSpec {
            pupil_n: self.pupil_n,
            fft_n: self.fft_factor.max(2) * self.pupil_n,
            crop_rows: self.crop,
            crop_cols: self.crop,
        }
    }
    /// Noll list of the model: the static terms and the field terms' (4..8).
    pub fn model_noll(&self) -> Vec<usize> {
        crate::simulate_dotgrid::model_noll(&self.noll)
    }
    fn model(&self, optics: svaf_model::OpticsConfig) -> Result<PupilPsf, ModelError> {
        PupilPsf::new(
            optics,
            self.sampling(),
            Spectrum::mono(optics.wavelength_m),
            &self.model_noll(),
        )
    }
}

/// One (frame, dot) observation.
#[derive(Debug, Clone)]
pub struct Observation {
    pub frame: usize,
    pub dot: usize,
    /// Dark-subtracted counts on the dot's ROI (ADU), row-major.
    pub counts: Vec<f64>,
    /// Inverse variances (0 = masked).
    pub weights: Vec<f64>,
    pub background0: f64,
    pub flux0: f64,
    pub sharpness: f64,
}

/// A detected dot.
#[derive(Debug, Clone, Copy)]
pub struct Dot {
    /// Position estimate, image pixels (x = column).
    pub xy0: [f64; 2],
    /// ROI origin (column, row).
    pub origin: [usize; 2],
}

/// A prepared dot-grid measurement.
#[derive(Debug, Clone)]
pub struct PreparedGrid {
    pub manifest: Manifest,
    pub files: Vec<String>,
    pub frames: Vec<Frame>,
    pub dots: Vec<Dot>,
    pub obs: Vec<Observation>,
    pub crop: usize,
    /// Image size (cols, rows).
    pub image_px: (usize, usize),
    pub field_frame: FieldFrame,
    pub read_noise_adu: f64,
    /// Read-noise variance of the dark-subtracted counts, ADU^2 (the frame's and, with darks,
    /// the dark's).
    pub read_var: f64,
    /// The part of `read_var` that is the dark frame's read noise, ADU^2: shared by every frame
    /// that subtracts the same dark (module docs, "Noise"); 0 without darks or with
    /// `correlated_dark = false`.
    pub dark_var: f64,
    /// Per frame, the index of the dark frame it subtracts (`None`: no dark).
    pub frame_dark: Vec<Option<usize>>,
    /// Dots found per frame (ROI peak above the threshold).
    pub dots_found: Vec<usize>,
}

impl PreparedGrid {
    /// Variance (ADU^2) of a dark-subtracted pixel of expected level `level_adu` that is not
    /// shared with other frames: photon noise and the frame's own read noise.
    pub fn independent_var(&self, level_adu: f64) -> f64 {
        let gain = self.manifest.camera.gain_e_per_adu.unwrap_or(1.0);
        level_adu.max(0.0) / gain + self.read_var - self.dark_var
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Robust (median, sigma) of a sample: the median and 1.4826 MAD.
fn robust(v: &[f64]) -> (f64, f64) {
    let mut s = v.to_vec();
    let m = median(&mut s);
    let mut d: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
    (m, 1.4826 * median(&mut d))
}

/// 5x5 box mean (edges: the available pixels).
fn box5(data: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    let mut out = vec![0.0; data.len()];
    for r in 0..rows {
        for c in 0..cols {
            let (mut s, mut n) = (0.0, 0.0);
            for rr in r.saturating_sub(2)..(r + 3).min(rows) {
                for cc in c.saturating_sub(2)..(c + 3).min(cols) {
                    s += data[rr * cols + cc];
                    n += 1.0;
                }
            }
            out[r * cols + c] = s / n;
        }
    }
    out
}

fn bad_data(path: &Path, what: &str, expected: String, got: String) -> FitError {
    FitError::Data {
        path: path.to_path_buf(),
        what: what.into(),
        expected,
        got,
    }
}

/// Read, dark-subtract, mask, detect dots, cut ROIs and weight every frame of a dot grid.
pub fn prepare_dot_grid(dir: &Path, opts: &DotGridOptions) -> Result<PreparedGrid, FitError> {
    let manifest = Manifest::load(dir)?;
    let mpath = dir.join("manifest.toml");
    if manifest.kind != Kind::DotGrid {
        return Err(bad_data(
            &mpath,
            "kind",
            "\"dot_grid\"".into(),
            "\"psf_stack\" (fit it with the PSF-stack fit)".into(),
        ));
    }
    if opts.noll.contains(&4) {
        return Err(bad_data(
            &mpath,
            "static Zernike terms",
            "Noll indices other than 4 (the focus map carries defocus)".into(),
            format!("{:?}", opts.noll),
        ));
    }
    let mut depths: Vec<f64> = manifest.frames.iter().map(|f| f.object_diopter).collect();
    depths.sort_by(|a, b| a.total_cmp(b));
    depths.dedup();
    if depths.len() < 2 {
        return Err(bad_data(
            &mpath,
            "frame[*].object_diopter",
            "at least two different depths (with one depth the ramp-to-dioptre map is not identifiable)".into(),
            format!("the single depth {} D", depths[0]),
        ));
    }
    let channel = manifest.camera.channel.clone();
    let full = ((1u64 << manifest.camera.bit_depth) - 1) as f64;
    let gain = manifest.camera.gain_e_per_adu.unwrap_or(1.0);
    let mut raws: Vec<GreyImage> = Vec::new();
    let mut darks: BTreeMap<String, GreyImage> = BTreeMap::new();
    for f in &manifest.frames {
        let path = dir.join(&f.file);
        let img = read_grey(&path, channel.as_deref())?;
        if img.data.iter().any(|v| !v.is_finite()) {
            return Err(bad_data(
                &path,
                "pixel values",
                "finite numbers".into(),
                "NaN or infinity".into(),
            ));
        }
        if let Some(first) = raws.first() {
            if (first.rows, first.cols) != (img.rows, img.cols) {
                return Err(bad_data(
                    &path,
                    "image size",
                    format!(
                        "{}x{} like {}",
                        first.cols, first.rows, manifest.frames[0].file
                    ),
                    format!("{}x{}", img.cols, img.rows),
                ));
            }
        }
        if let Some(d) = &f.dark {
            if !darks.contains_key(d) {
                let dimg = read_grey(&dir.join(d), channel.as_deref())?;
                if (dimg.rows, dimg.cols) != (img.rows, img.cols) {
                    return Err(bad_data(
                        &dir.join(d),
                        "dark frame size",
                        format!("{}x{}", img.cols, img.rows),
                        format!("{}x{}", dimg.cols, dimg.rows),
                    ));
                }
                darks.insert(d.clone(), dimg);
            }
        }
        raws.push(img);
    }
    let (rows, cols) = (raws[0].rows, raws[0].cols);
    let crop = opts.crop.min(rows).min(cols);
    // Read noise: clipped standard deviation of a dark frame (or of the first frame's lower half).
    let read_noise = {
        let samples: Vec<f64> = match darks.values().next() {
            Some(d) => d.data.clone(),
            None => {
                let mut s = raws[0].data.clone();
                s.sort_by(|a, b| a.total_cmp(b));
                s.truncate(s.len() / 2);
                s
            }
        };
        let (med, sig) = robust(&samples);
        let clip = 5.0 * sig + 3.0;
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
    let any_dark = manifest.frames.iter().any(|f| f.dark.is_some());
    let read_var = read_noise * read_noise * if any_dark { 2.0 } else { 1.0 };
    let dark_var = if any_dark && opts.correlated_dark {
        read_noise * read_noise
    } else {
        0.0
    };
    let dark_names: Vec<&String> = darks.keys().collect();
    let frame_dark: Vec<Option<usize>> = manifest
        .frames
        .iter()
        .map(|f| {
            f.dark
                .as_ref()
                .map(|d| dark_names.iter().position(|n| *n == d).expect("dark read"))
        })
        .collect();
    // Dark subtraction and masks.
    let mut counts_all: Vec<Vec<f64>> = Vec::new();
    let mut masks: Vec<Vec<bool>> = Vec::new();
    for (f, img) in manifest.frames.iter().zip(&raws) {
        let path = dir.join(&f.file);
        let dark = f.dark.as_ref().map(|d| &darks[d]);
        let mut counts = Vec::with_capacity(img.data.len());
        let mut mask = vec![false; img.data.len()];
        for (i, &v) in img.data.iter().enumerate() {
            mask[i] = v >= full;
            counts.push(v - dark.map(|d| d.data[i]).unwrap_or(0.0));
        }
        if mask.iter().all(|m| *m) {
            return Err(bad_data(
                &path,
                "saturation",
                "some unsaturated pixels".into(),
                format!("every pixel at full scale {full}"),
            ));
        }
        for r in 1..rows.saturating_sub(1) {
            for c in 1..cols.saturating_sub(1) {
                let i = r * cols + c;
                let mut max_nb = f64::MIN;
                for dr in [-1i64, 0, 1] {
                    for dc in [-1i64, 0, 1] {
                        if dr != 0 || dc != 0 {
                            let j = ((r as i64 + dr) as usize) * cols + (c as i64 + dc) as usize;
                            max_nb = max_nb.max(counts[j]);
                        }
                    }
                }
                if counts[i] > 3.0 * max_nb.max(0.0) + 10.0 * read_noise {
                    mask[i] = true;
                }
            }
        }
        counts_all.push(counts);
        masks.push(mask);
    }
    // Per-frame background (dots cover a small part of the image) and the summed image.
    let bgs: Vec<f64> = counts_all.iter().map(|c| robust(c).0).collect();
    let mut sum = vec![0.0; rows * cols];
    for ((c, m), bg) in counts_all.iter().zip(&masks).zip(&bgs) {
        for i in 0..sum.len() {
            if !m[i] {
                sum[i] += c[i] - bg;
            }
        }
    }
    let smooth = box5(&sum, rows, cols);
    let (s_med, s_sig) = robust(&smooth);
    let thr = s_med + opts.threshold_sigma * s_sig.max(1e-9);
    let mut cands: Vec<(f64, usize, usize)> = Vec::new();
    for r in 1..rows.saturating_sub(1) {
        for c in 1..cols.saturating_sub(1) {
            let v = smooth[r * cols + c];
            if v <= thr {
                continue;
            }
            let mut is_max = true;
            'nb: for dr in [-1i64, 0, 1] {
                for dc in [-1i64, 0, 1] {
                    let j = ((r as i64 + dr) as usize) * cols + (c as i64 + dc) as usize;
                    if (dr != 0 || dc != 0) && smooth[j] > v {
                        is_max = false;
                        break 'nb;
                    }
                }
            }
            if is_max {
                cands.push((v, r, c));
            }
        }
    }
    cands.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Suppression within a whole crop (neighbouring dots must be a crop apart anyway, and the
    // rings of defocused discs make weak maxima up to a blur radius away), and at least
    // `MIN_PEAK_FRACTION` of the brightest dot.
    let nms = (crop as f64).max(3.0);
    let floor = cands
        .first()
        .map(|c| MIN_PEAK_FRACTION * (c.0 - s_med))
        .unwrap_or(0.0);
    let mut peaks: Vec<(usize, usize)> = Vec::new();
    for &(v, r, c) in &cands {
        if v - s_med < floor {
            break;
        }
        if peaks.iter().all(|&(pr, pc)| {
            let (dr, dc) = (pr as f64 - r as f64, pc as f64 - c as f64);
            dr * dr + dc * dc > nms * nms
        }) {
            peaks.push((r, c));
        }
    }
    if peaks.is_empty() {
        return Err(bad_data(
            &mpath,
            "dots",
            format!(
                "at least one dot {} sigma ({:.1} ADU after a 5x5 mean) above the background in the sum of the {} frames ({} ...)",
                opts.threshold_sigma,
                thr - s_med,
                manifest.frames.len(),
                manifest.frames[0].file
            ),
            "0 dots found".into(),
        ));
    }
    // Sub-pixel centroid over a 7x7 window of the (unsmoothed) sum, row-major dot order.
    peaks.sort_by_key(|&(r, c)| (r / crop.max(1), c));
    let mut dots = Vec::new();
    for &(r, c) in &peaks {
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        for rr in r.saturating_sub(3)..(r + 4).min(rows) {
            for cc in c.saturating_sub(3)..(c + 4).min(cols) {
                let v = sum[rr * cols + cc].max(0.0);
                sx += v * cc as f64;
                sy += v * rr as f64;
                sw += v;
            }
        }
        let xy0 = if sw > 0.0 {
            [sx / sw, sy / sw]
        } else {
            [c as f64, r as f64]
        };
        let ox = ((xy0[0] - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(cols - crop);
        let oy = ((xy0[1] - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(rows - crop);
        dots.push(Dot {
            xy0,
            origin: [ox, oy],
        });
    }
    // Observations and per-frame detection check.
    let mut obs = Vec::new();
    let mut dots_found = Vec::new();
    for (fi, (f, (counts, mask))) in manifest
        .frames
        .iter()
        .zip(counts_all.iter().zip(&masks))
        .enumerate()
    {
        let sm = box5(counts, rows, cols);
        let (fm, fs) = robust(&sm);
        let mut found = 0;
        for (di, d) in dots.iter().enumerate() {
            let mut cc = Vec::with_capacity(crop * crop);
            let mut w = Vec::with_capacity(crop * crop);
            let mut edge = Vec::new();
            let mut peak_s = f64::MIN;
            for r in 0..crop {
                for c in 0..crop {
                    let i = (r + d.origin[1]) * cols + c + d.origin[0];
                    let v = counts[i];
                    cc.push(v);
                    w.push(if mask[i] {
                        0.0
                    } else {
                        1.0 / (v.max(0.0) / gain + read_var - dark_var)
                    });
                    if !mask[i] && (r < 2 || c < 2 || r + 2 >= crop || c + 2 >= crop) {
                        edge.push(v);
                    }
                    peak_s = peak_s.max(sm[i]);
                }
            }
            if peak_s > fm + opts.threshold_sigma * fs.max(1e-9) {
                found += 1;
            }
            let bg0 = median(&mut edge);
            let (mut s1, mut s2, mut nn) = (0.0, 0.0, 0.0);
            for (v, wt) in cc.iter().zip(&w) {
                if *wt > 0.0 {
                    let d = (v - bg0).max(0.0);
                    s1 += d;
                    s2 += d * d;
                    nn += 1.0;
                }
            }
            obs.push(Observation {
                frame: fi,
                dot: di,
                counts: cc,
                weights: w,
                background0: bg0,
                flux0: s1.max(1.0),
                sharpness: nn * s2 / (s1 * s1).max(1e-300),
            });
        }
        if found == 0 {
            return Err(bad_data(
                &dir.join(&f.file),
                "dots",
                format!(
                    "at least one of the {} dots {} sigma above this frame's background",
                    dots.len(),
                    opts.threshold_sigma
                ),
                "0 dots found".into(),
            ));
        }
        dots_found.push(found);
    }
    let frames = manifest
        .frames
        .iter()
        .map(|f| Frame {
            object_d: f.object_diopter,
            ramp_cycles_per_px: f.ramp_cycles_per_px,
            view: View::Full,
        })
        .collect();
    Ok(PreparedGrid {
        files: manifest.frames.iter().map(|f| f.file.clone()).collect(),
        manifest,
        frames,
        dots,
        obs,
        crop,
        image_px: (cols, rows),
        field_frame: FieldFrame::of_image(cols, rows),
        read_noise_adu: read_noise,
        read_var,
        dark_var,
        frame_dark,
        dots_found,
    })
}

/// Coarse focus map: per ramp the depth of best mean sharpness over the dots (parabola), then a
/// line. Returns (offset, gain).
pub fn coarse_map(grid: &PreparedGrid, nominal_gain: f64) -> (f64, f64) {
    let nf = grid.frames.len();
    let mut sharp = vec![0.0; nf];
    let mut n = vec![0.0f64; nf];
    for o in &grid.obs {
        sharp[o.frame] += o.sharpness;
        n[o.frame] += 1.0;
    }
    let samples: Vec<(f64, f64, f64)> = (0..nf)
        .map(|i| {
            (
                grid.frames[i].ramp_cycles_per_px,
                grid.frames[i].object_d,
                sharp[i] / n[i].max(1.0),
            )
        })
        .collect();
    let (offset, gain, _) = super::focus_line(&samples, nominal_gain);
    (offset, gain)
}

/// The dot-grid least-squares problem. Parameters are scaled: `theta = theta0 + scale * p`, laid
/// out as `[free system | free field terms | dot x, y | observation amplitude, background]`.
pub struct GridProblem {
    pub model: PupilPsf,
    pub grid: PreparedGrid,
    /// Indices into the flat system vector (over the model's Noll list) that are fitted.
    pub free_sys: Vec<usize>,
    /// Indices of the fitted field terms (into [`Seidel`]'s names).
    pub free_field: Vec<usize>,
    pub sys0: SystemParams,
    pub field0: Vec<f64>,
    pub theta0: Vec<f64>,
    pub scale: Vec<f64>,
    /// Observations whose noise is correlated (one dot, frames subtracting the same dark), each
    /// with the shared variance (module docs, "Noise"); every observation is in one group.
    pub groups: Vec<(Vec<usize>, f64)>,
}

/// The noise groups of a grid: per dot and dark, the observations of the frames that subtract
/// that dark, sharing `grid.dark_var`; observations without a dark (or with `dark_var = 0`)
/// alone, sharing nothing.
pub fn noise_groups(grid: &PreparedGrid) -> Vec<(Vec<usize>, f64)> {
    let mut groups: Vec<(Vec<usize>, f64)> = Vec::new();
    let mut key: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    for (o, ob) in grid.obs.iter().enumerate() {
        match grid.frame_dark[ob.frame] {
            Some(k) if grid.dark_var > 0.0 => match key.get(&(ob.dot, k)) {
                Some(&g) => groups[g].0.push(o),
                None => {
                    key.insert((ob.dot, k), groups.len());
                    groups.push((vec![o], grid.dark_var));
                }
            },
            _ => groups.push((vec![o], 0.0)),
        }
    }
    groups
}

/// Unpacked parameters of a [`GridProblem`].
#[derive(Debug, Clone)]
pub struct GridUnpacked {
    /// System parameters over the model's Noll list (static Zernikes).
    pub sys: SystemParams,
    /// Field coefficients (all of [`Seidel`]'s terms; fixed ones at their held value).
    pub field: Vec<f64>,
    pub dots: Vec<[f64; 2]>,
    pub amp: Vec<f64>,
    pub bg: Vec<f64>,
}

impl GridProblem {
    /// Build the problem: `free_sys`/`free_field` are fitted, the rest held at `sys0`/`field0`;
    /// nuisances start from the preparation's estimates.
    pub fn new(
        grid: PreparedGrid,
        opts: &DotGridOptions,
        sys0: SystemParams,
        field0: Vec<f64>,
        free_sys: Vec<usize>,
        free_field: Vec<usize>,
    ) -> Result<Self, FitError> {
        let optics = grid.manifest.optics_config();
        let model = opts.model(optics)?;
        let noll = opts.model_noll();
        let names = SystemParams::names(&noll);
        let flat = sys0.to_vec();
        let mut theta0: Vec<f64> = free_sys.iter().map(|&i| flat[i]).collect();
        let mut scale: Vec<f64> = free_sys
            .iter()
            .map(|&i| match names[i].as_str() {
                "c0_m2" | "cp1_radius_m" | "focus_gain_d_per_cpx" => flat[i].abs().max(1e-12) * 0.1,
                "focus_offset_d" => 0.1,
                "plate_rotation_rad" => 0.01,
                _ => 0.05,
            })
            .collect();
        for &t in &free_field {
            theta0.push(field0[t]);
            scale.push(0.05);
        }
        for d in &grid.dots {
            theta0.extend_from_slice(&d.xy0);
            scale.extend_from_slice(&[0.1, 0.1]);
        }
        for o in &grid.obs {
            theta0.push(o.flux0);
            theta0.push(o.background0);
            scale.push(0.01 * o.flux0.max(1.0));
            scale.push(grid.read_noise_adu.max(1.0));
        }
        let groups = noise_groups(&grid);
        Ok(Self {
            model,
            grid,
            free_sys,
            free_field,
            sys0,
            field0,
            theta0,
            scale,
            groups,
        })
    }

    fn dot_index(&self, d: usize) -> usize {
        self.free_sys.len() + self.free_field.len() + 2 * d
    }
    fn obs_index(&self, o: usize) -> usize {
        self.free_sys.len() + self.free_field.len() + 2 * self.grid.dots.len() + 2 * o
    }

    /// Number of fitted parameters.
    pub fn n_params(&self) -> usize {
        self.obs_index(self.grid.obs.len())
    }

    /// Names of the fitted parameters.
    pub fn names(&self) -> Vec<String> {
        let sn = SystemParams::names(self.model.noll());
        let fnames = Seidel.names();
        let mut v: Vec<String> = self.free_sys.iter().map(|&i| sn[i].clone()).collect();
        v.extend(
            self.free_field
                .iter()
                .map(|&t| format!("field.{}", fnames[t])),
        );
        for d in 0..self.grid.dots.len() {
            v.push(format!("dot[{d}].x_px"));
            v.push(format!("dot[{d}].y_px"));
        }
        for o in &self.grid.obs {
            v.push(format!(
                "{}/dot[{}].amplitude",
                self.grid.files[o.frame], o.dot
            ));
            v.push(format!(
                "{}/dot[{}].background",
                self.grid.files[o.frame], o.dot
            ));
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
    pub fn unpack(&self, p: &DVector<f64>) -> GridUnpacked {
        let th = self.theta(p);
        let mut flat = self.sys0.to_vec();
        for (k, &i) in self.free_sys.iter().enumerate() {
            flat[i] = th[k];
        }
        let sys = SystemParams::from_slice(&flat, self.model.n_zernike()).expect("layout");
        let mut field = self.field0.clone();
        for (k, &t) in self.free_field.iter().enumerate() {
            field[t] = th[self.free_sys.len() + k];
        }
        let dots = (0..self.grid.dots.len())
            .map(|d| [th[self.dot_index(d)], th[self.dot_index(d) + 1]])
            .collect();
        let no = self.grid.obs.len();
        GridUnpacked {
            sys,
            field,
            dots,
            amp: (0..no).map(|o| th[self.obs_index(o)]).collect(),
            bg: (0..no).map(|o| th[self.obs_index(o) + 1]).collect(),
        }
    }

    /// The system a dot sees: the static Zernikes plus the field terms at its position.
    pub fn dot_system(&self, u: &GridUnpacked, d: usize) -> SystemParams {
        let h = self.grid.field_frame.h(u.dots[d]);
        let mut s = u.sys.clone();
        s.zernike_waves = dot_zernike(
            &Seidel,
            self.model.noll(),
            &u.sys.zernike_waves,
            &u.field,
            h,
        );
        s
    }

    fn centre(&self, u: &GridUnpacked, d: usize) -> [f64; 2] {
        let o = self.grid.dots[d].origin;
        [u.dots[d][0] - o[0] as f64, u.dots[d][1] - o[1] as f64]
    }

    /// Model counts of observation `o`.
    pub fn model_obs(&self, u: &GridUnpacked, o: usize) -> Result<Vec<f64>, ModelError> {
        let ob = &self.grid.obs[o];
        let psf = self.model.forward(
            &self.dot_system(u, ob.dot),
            &self.grid.frames[ob.frame],
            self.centre(u, ob.dot),
            &mut Default::default(),
        )?;
        Ok(psf.iter().map(|p| u.amp[o] * p + u.bg[o]).collect())
    }

    /// Cost `1/2 sum_px r^T C^-1 r` over the noise groups (module docs, "Noise"): per pixel,
    /// `C = diag(1 / w) + c 1 1^T` over the group's observations, `w` their weights (0 =
    /// masked) and `c` the shared variance.
    pub fn cost_of(&self, p: &DVector<f64>) -> Result<f64, ModelError> {
        let u = self.unpack(p);
        let parts: Vec<Result<f64, ModelError>> = self
            .groups
            .par_iter()
            .map(|(obs, c)| {
                let models = obs
                    .iter()
                    .map(|&o| self.model_obs(&u, o))
                    .collect::<Result<Vec<_>, _>>()?;
                let npx = models.first().map(|m| m.len()).unwrap_or(0);
                let mut cost = 0.0;
                for px in 0..npx {
                    let (mut s, mut rho) = (0.0, 0.0);
                    for (&o, m) in obs.iter().zip(&models) {
                        let ob = &self.grid.obs[o];
                        let w = ob.weights[px];
                        let r = m[px] - ob.counts[px];
                        cost += 0.5 * w * r * r;
                        s += w;
                        rho += w * r;
                    }
                    if *c > 0.0 {
                        cost -= 0.5 * c / (1.0 + c * s) * rho * rho;
                    }
                }
                Ok(cost)
            })
            .collect();
        parts.into_iter().sum()
    }

    /// Jacobian of observation `o`'s model counts with respect to the scaled parameters, as
    /// (global column index, column) pairs, and the model counts.
    #[allow(clippy::type_complexity)]
    pub fn obs_jacobian(
        &self,
        u: &GridUnpacked,
        o: usize,
        ws: &mut PupilWorkspace,
    ) -> Result<(Vec<f64>, Vec<(usize, Vec<f64>)>), ModelError> {
        let ob = &self.grid.obs[o];
        let d = ob.dot;
        let sys_d = self.dot_system(u, d);
        let (psf, jac) =
            self.model
                .psf_jacobian(&sys_d, &self.grid.frames[ob.frame], self.centre(u, d), ws)?;
        let npx = psf.len();
        let ncol = jac.len();
        let amp = u.amp[o];
        let noll = self.model.noll();
        let fnoll = Seidel.noll();
        let ff = &self.grid.field_frame;
        let basis = Seidel.basis(ff.h(u.dots[d]));
        let zcol = |t: usize| N_SYSTEM_SCALARS + noll.iter().position(|j| *j == fnoll[t]).unwrap();
        let mut cols: Vec<(usize, Vec<f64>)> = Vec::new();
        for (k, &i) in self.free_sys.iter().enumerate() {
            let s = amp * self.scale[k];
            cols.push((k, jac[i].iter().map(|v| v * s).collect()));
        }
        let nfs = self.free_sys.len();
        for (k, &t) in self.free_field.iter().enumerate() {
            let s = amp * self.scale[nfs + k] * basis[t].0;
            cols.push((nfs + k, jac[zcol(t)].iter().map(|v| v * s).collect()));
        }
        for axis in 0..2 {
            let mut c = jac[ncol - 2 + axis].clone();
            for (t, (_, db)) in basis.iter().enumerate() {
                let f = u.field[t] * db[axis] / ff.h_max_px;
                if f != 0.0 {
                    for (cv, jv) in c.iter_mut().zip(&jac[zcol(t)]) {
                        *cv += f * jv;
                    }
                }
            }
            let gi = self.dot_index(d) + axis;
            let s = amp * self.scale[gi];
            cols.push((gi, c.into_iter().map(|v| v * s).collect()));
        }
        let ai = self.obs_index(o);
        cols.push((ai, psf.iter().map(|v| v * self.scale[ai]).collect()));
        cols.push((ai + 1, vec![self.scale[ai + 1]; npx]));
        let m = psf.iter().map(|p| amp * p + u.bg[o]).collect();
        Ok((m, cols))
    }

    /// Normal equations in scaled parameters and the cost, over the noise groups with the
    /// covariance of [`Self::cost_of`] (Sherman-Morrison: `C^-1 = diag(w) - beta w w^T`, `beta
    /// = c / (1 + c sum w)`); `fisher_weights` uses the model-based weights `1 / independent
    /// variance(m)` (the Fisher information) instead of the data's.
    #[allow(clippy::needless_range_loop)]
    pub fn normal_equations(
        &self,
        p: &DVector<f64>,
        fisher_weights: bool,
    ) -> Result<NormalEquations, ModelError> {
        let u = self.unpack(p);
        let np = self.n_params();
        type Acc = (DMatrix<f64>, DVector<f64>, f64, Option<ModelError>);
        let zero = || -> Acc { (DMatrix::zeros(np, np), DVector::zeros(np), 0.0, None) };
        let (mut jtj, jtr, cost, err) = self
            .groups
            .par_iter()
            .fold(
                || (zero(), PupilWorkspace::default()),
                |(mut acc, mut ws), (obs, c)| {
                    if acc.3.is_some() {
                        return (acc, ws);
                    }
                    let mut parts = Vec::with_capacity(obs.len());
                    for &o in obs {
                        match self.obs_jacobian(&u, o, &mut ws) {
                            Ok(x) => parts.push(x),
                            Err(e) => {
                                acc.3 = Some(e);
                                return (acc, ws);
                            }
                        }
                    }
                    // Local column numbering over the union of the group's columns.
                    let mut glob: Vec<usize> = Vec::new();
                    let loc: Vec<Vec<usize>> = parts
                        .iter()
                        .map(|(_, cols)| {
                            cols.iter()
                                .map(|(g, _)| match glob.iter().position(|x| x == g) {
                                    Some(l) => l,
                                    None => {
                                        glob.push(*g);
                                        glob.len() - 1
                                    }
                                })
                                .collect()
                        })
                        .collect();
                    let nl = glob.len();
                    let mut ljtj = vec![0.0; nl * nl];
                    let mut ljtr = vec![0.0; nl];
                    let mut q = vec![0.0; nl];
                    let npx = parts.first().map(|x| x.0.len()).unwrap_or(0);
                    for px in 0..npx {
                        let (mut s, mut rho) = (0.0, 0.0);
                        for (k, (&o, (m, cols))) in obs.iter().zip(&parts).enumerate() {
                            let ob = &self.grid.obs[o];
                            let w = if fisher_weights {
                                if ob.weights[px] > 0.0 {
                                    1.0 / self.grid.independent_var(m[px])
                                } else {
                                    0.0
                                }
                            } else {
                                ob.weights[px]
                            };
                            if w == 0.0 {
                                continue;
                            }
                            let r = m[px] - ob.counts[px];
                            acc.2 += 0.5 * w * r * r;
                            s += w;
                            rho += w * r;
                            let lk = &loc[k];
                            for a in 0..cols.len() {
                                let wa = w * cols[a].1[px];
                                ljtr[lk[a]] += wa * r;
                                if *c > 0.0 {
                                    q[lk[a]] += wa;
                                }
                                for b in a..cols.len() {
                                    let (i, j) = if lk[a] <= lk[b] {
                                        (lk[a], lk[b])
                                    } else {
                                        (lk[b], lk[a])
                                    };
                                    ljtj[i * nl + j] += wa * cols[b].1[px];
                                }
                            }
                        }
                        if *c > 0.0 && s > 0.0 {
                            let beta = c / (1.0 + c * s);
                            acc.2 -= 0.5 * beta * rho * rho;
                            for i in 0..nl {
                                let bq = beta * q[i];
                                if bq == 0.0 {
                                    continue;
                                }
                                ljtr[i] -= bq * rho;
                                for j in i..nl {
                                    ljtj[i * nl + j] -= bq * q[j];
                                }
                            }
                            q.iter_mut().for_each(|v| *v = 0.0);
                        }
                    }
                    for a in 0..nl {
                        let ga = glob[a];
                        acc.1[ga] += ljtr[a];
                        for b in a..nl {
                            let gb = glob[b];
                            acc.0[(ga, gb)] += ljtj[a * nl + b];
                            if ga != gb {
                                acc.0[(gb, ga)] += ljtj[a * nl + b];
                            }
                        }
                    }
                    (acc, ws)
                },
            )
            .map(|(acc, _)| acc)
            .reduce(zero, |mut a, b| {
                if a.3.is_none() && b.3.is_none() {
                    a.0 += b.0;
                    a.1 += b.1;
                    a.2 += b.2;
                } else if a.3.is_none() {
                    a.3 = b.3;
                }
                a
            });
        if let Some(e) = err {
            return Err(e);
        }
        // Symmetrise exactly (both halves were written from the same sums).
        jtj = (&jtj + jtj.transpose()) * 0.5;
        Ok(NormalEquations { jtj, jtr, cost })
    }
}

impl CostFunction for GridProblem {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        Ok(self.cost_of(p)?)
    }
}

impl Jacobian for GridProblem {
    type Param = DVector<f64>;
    type Jacobian = NormalEquations;
    fn jacobian(&self, p: &DVector<f64>) -> Result<NormalEquations, ArgminError> {
        Ok(self.normal_equations(p, false)?)
    }
}

/// Result of a dot-grid fit.
#[derive(Debug, Clone)]
pub struct DotGridResult {
    pub calibration: Calibration,
    pub names: Vec<String>,
    pub values: Vec<f64>,
    pub sigma: Vec<f64>,
    pub chi2_dof: f64,
    pub chi2: f64,
    pub n_pixels: usize,
    pub iterations: u64,
    pub termination: String,
    /// The verdict on the fit, also written into `calibration.fit`.
    pub quality: super::quality::QualityReport,
    pub seconds: f64,
    /// Parameters held fixed, with the reason.
    pub not_identifiable: Vec<(String, String)>,
    /// Observations left out (the sampling guard at the start), with the reason.
    pub excluded: Vec<(String, String)>,
    /// The observations fitted (after exclusions), in the order of the nuisance parameters.
    pub grid: PreparedGrid,
    pub unpacked: GridUnpacked,
    pub free_sys: Vec<usize>,
    pub free_field: Vec<usize>,
}

/// Replace the weights of every unmasked pixel of `grid` by the model's inverse independent
/// variance `1 / (max(m, 0) / g + read_var - dark_var)` ([`PreparedGrid::independent_var`]) at the scaled parameters `p` of `problem` (built on `grid`);
/// masked pixels (weight 0) stay masked. Errors are the model's.
pub fn reweight_by_model(
    grid: &mut PreparedGrid,
    problem: &GridProblem,
    p: &DVector<f64>,
) -> Result<(), ModelError> {
    let u = problem.unpack(p);
    let models: Vec<Result<Vec<f64>, ModelError>> = (0..grid.obs.len())
        .into_par_iter()
        .map(|o| problem.model_obs(&u, o))
        .collect();
    let mut inv_var: Vec<Vec<f64>> = Vec::with_capacity(models.len());
    for m in models {
        inv_var.push(m?.iter().map(|&m| 1.0 / grid.independent_var(m)).collect());
    }
    for (ob, iv) in grid.obs.iter_mut().zip(inv_var) {
        for (w, iv) in ob.weights.iter_mut().zip(iv) {
            if *w > 0.0 {
                *w = iv;
            }
        }
    }
    Ok(())
}

/// Field terms that the grid's geometry cannot identify: (term index, reason).
pub fn field_geometry_check(grid: &PreparedGrid) -> Vec<(usize, String)> {
    let nd = grid.dots.len();
    let names = Seidel.names();
    if nd < MIN_DOTS_FOR_FIELD {
        return (0..names.len())
            .map(|t| {
                (
                    t,
                    format!("{nd} dot(s) found; field terms need at least {MIN_DOTS_FOR_FIELD}"),
                )
            })
            .collect();
    }
    let hs: Vec<[f64; 2]> = grid
        .dots
        .iter()
        .map(|d| grid.field_frame.h(d.xy0))
        .collect();
    let mut out = Vec::new();
    for t in 0..names.len() {
        let b: Vec<f64> = hs.iter().map(|&h| Seidel.basis(h)[t].0).collect();
        let m = b.iter().sum::<f64>() / nd as f64;
        let sd = (b.iter().map(|x| (x - m).powi(2)).sum::<f64>() / nd as f64).sqrt();
        if sd < MIN_FIELD_SPREAD {
            out.push((
                t,
                format!(
                    "its field basis varies by {sd:.3} (std over the {nd} dots) < {MIN_FIELD_SPREAD}: the dots cover too small a field"
                ),
            ));
        }
    }
    out
}

/// Indices (among the first `n_check` parameters) along near-null directions of the scaled
/// Fisher information (the PSF stack's rule).
fn null_directions(ne: &NormalEquations, n_check: usize) -> Vec<usize> {
    let n = ne.jtj.nrows();
    let d: Vec<f64> = (0..n).map(|i| ne.jtj[(i, i)].max(1e-300).sqrt()).collect();
    let corr = DMatrix::from_fn(n, n, |i, j| ne.jtj[(i, j)] / (d[i] * d[j]));
    let dmax = (0..n).map(|k| ne.jtj[(k, k)]).fold(0.0, f64::max);
    let mut drop: Vec<usize> = (0..n_check)
        .filter(|&i| ne.jtj[(i, i)] <= 1e-20 * dmax)
        .collect();
    loop {
        let keep: Vec<usize> = (0..n).filter(|i| !drop.contains(i)).collect();
        let sub = DMatrix::from_fn(keep.len(), keep.len(), |a, b| corr[(keep[a], keep[b])]);
        let eig = sub.symmetric_eigen();
        let Some((kmin, &lmin)) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
        else {
            break;
        };
        if lmin > 1e-9 {
            break;
        }
        let v = eig.eigenvectors.column(kmin);
        let Some((a, _)) = keep
            .iter()
            .enumerate()
            .filter(|(_, &g)| g < n_check)
            .max_by(|x, y| v[x.0].abs().total_cmp(&v[y.0].abs()))
        else {
            break;
        };
        drop.push(keep[a]);
    }
    drop
}

struct Observer {
    f: Progress,
}

impl<I: State> argmin::core::observers::Observe<I> for Observer
where
    I::Float: Into<f64>,
{
    fn observe_iter(&mut self, state: &I, _kv: &argmin::core::KV) -> Result<(), ArgminError> {
        (self.f)(state.get_iter(), state.get_cost().into());
        Ok(())
    }
}

/// Fit a prepared dot grid (module docs, steps 2 to 5).
pub fn fit_dot_grid(
    grid: PreparedGrid,
    opts: &DotGridOptions,
    progress: Progress,
) -> Result<DotGridResult, FitError> {
    let t0 = std::time::Instant::now();
    let optics = grid.manifest.optics_config();
    let noll = opts.model_noll();
    let sys_names = SystemParams::names(&noll);
    let fnames = Seidel.names();
    let (off0, gain0) = coarse_map(&grid, optics.nominal_focus_gain_d_per_cpx());
    let mut sys0 = SystemParams::nominal(&optics, off0, noll.len());
    sys0.focus_gain_d_per_cpx = gain0;
    let field0 = vec![0.0; Seidel.len()];
    // Observations the sampling cannot represent at the start (the pupil grid's guard) are
    // excluded and listed, as for the stack.
    let mut grid = grid;
    let mut excluded: Vec<(String, String)> = Vec::new();
    {
        let probe = GridProblem::new(
            grid.clone(),
            opts,
            sys0.clone(),
            field0.clone(),
            Vec::new(),
            Vec::new(),
        )?;
        let u0 = probe.unpack(&DVector::zeros(probe.n_params()));
        let status: Vec<Result<(), ModelError>> = (0..grid.obs.len())
            .into_par_iter()
            .map(|o| probe.model_obs(&u0, o).map(|_| ()))
            .collect();
        let mut keep = Vec::new();
        for (o, st) in status.into_iter().enumerate() {
            match st {
                Ok(()) => keep.push(o),
                Err(e @ ModelError::Aliasing { .. }) => {
                    let ob = &grid.obs[o];
                    excluded.push((
                        format!("{}/dot[{}]", grid.files[ob.frame], ob.dot),
                        e.to_string(),
                    ));
                }
                Err(e) => return Err(e.into()),
            }
        }
        if keep.is_empty() {
            return Err(FitError::NotIdentifiable(format!(
                "no observation can be modelled at pupil_n = {}; raise --grid-pupil-n (excluded: {:?})",
                opts.pupil_n, excluded
            )));
        }
        let obs = std::mem::take(&mut grid.obs);
        grid.obs = obs
            .into_iter()
            .enumerate()
            .filter(|(o, _)| keep.contains(o))
            .map(|(_, ob)| ob)
            .collect();
    }
    // Static Z4 is never fitted (the map carries defocus); it is not "not identifiable" either.
    let static_ok =
        |i: usize| i < N_SYSTEM_SCALARS || opts.noll.contains(&noll[i - N_SYSTEM_SCALARS]);
    let all_sys: Vec<usize> = (0..sys_names.len()).filter(|&i| static_ok(i)).collect();
    let mut not_identifiable: Vec<(String, String)> = Vec::new();
    let mut free_field: Vec<usize> = Vec::new();
    if opts.field {
        let geo = field_geometry_check(&grid);
        for (t, name) in fnames.iter().enumerate() {
            match geo.iter().find(|g| g.0 == t) {
                Some((_, why)) => not_identifiable.push((format!("field.{name}"), why.clone())),
                None => free_field.push(t),
            }
        }
    }
    // Fisher null directions at the start.
    let probe = GridProblem::new(
        grid.clone(),
        opts,
        sys0.clone(),
        field0.clone(),
        all_sys.clone(),
        free_field.clone(),
    )?;
    let ne0 = probe.normal_equations(&DVector::zeros(probe.n_params()), false)?;
    let n_check = all_sys.len() + free_field.len();
    let dropped = null_directions(&ne0, n_check);
    let mut free_sys = Vec::new();
    for (k, &i) in all_sys.iter().enumerate() {
        if dropped.contains(&k) {
            not_identifiable.push((
                sys_names[i].clone(),
                "a null direction of the Fisher information (held at its nominal value)".into(),
            ));
        } else {
            free_sys.push(i);
        }
    }
    let mut ff = Vec::new();
    for (k, &t) in free_field.iter().enumerate() {
        if dropped.contains(&(all_sys.len() + k)) {
            not_identifiable.push((
                format!("field.{}", fnames[t]),
                "a null direction of the Fisher information (held at zero)".into(),
            ));
        } else {
            ff.push(t);
        }
    }
    let free_field = ff;
    let build = |grid: &PreparedGrid, theta: Option<&[f64]>| -> Result<GridProblem, FitError> {
        let mut pr = GridProblem::new(
            grid.clone(),
            opts,
            sys0.clone(),
            field0.clone(),
            free_sys.clone(),
            free_field.clone(),
        )?;
        if let Some(t) = theta {
            pr.theta0 = t.to_vec();
        }
        Ok(pr)
    };
    // Round 0 weights by the data; each further round by the model at the previous round's
    // optimum (module docs, "Weights"), restarting LM there.
    let mut theta: Option<Vec<f64>> = None;
    let mut iterations = 0;
    let mut termination = String::new();
    let mut converged = false;
    let mut p = DVector::zeros(0);
    for round in 0..=opts.reweight {
        if round > 0 {
            let pr = build(&grid, theta.as_deref())?;
            reweight_by_model(&mut grid, &pr, &p)?;
            theta = Some(pr.theta(&p));
        }
        let problem = build(&grid, theta.as_deref())?;
        let p0 = DVector::zeros(problem.n_params());
        let res = Executor::new(problem, LevenbergMarquardt::default())
            .configure(|s| s.param(p0).max_iters(opts.max_iters))
            .add_observer(
                Observer {
                    f: progress.clone(),
                },
                argmin::core::observers::ObserverMode::Always,
            )
            .run()
            .map_err(|e| FitError::Solver(e.to_string()))?;
        p = res
            .state
            .get_best_param()
            .cloned()
            .ok_or_else(|| FitError::Solver("no best parameter".into()))?;
        iterations += res.state.get_iter();
        let reason = res.state.get_termination_reason();
        termination = reason.map(|r| r.text().to_string()).unwrap_or_default();
        converged = matches!(
            reason,
            Some(
                argmin::core::TerminationReason::SolverConverged
                    | argmin::core::TerminationReason::TargetCostReached
                    | argmin::core::TerminationReason::SolverExit(_)
            )
        );
    }
    let problem = build(&grid, theta.as_deref())?;
    let ne = problem.normal_equations(&p, true)?;
    let np = problem.n_params();
    let n_pixels: usize = grid
        .obs
        .iter()
        .map(|o| o.weights.iter().filter(|w| **w > 0.0).count())
        .sum();
    let chi2 = 2.0 * problem.cost_of(&p)?;
    let dof = (n_pixels as f64 - np as f64).max(1.0);
    let chi2_dof = chi2 / dof;
    let cov = ne.jtj.clone().try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable("the Fisher information at the optimum is singular".into())
    })?;
    let inflate = chi2_dof.max(1.0);
    let theta = problem.theta(&p);
    let sigma: Vec<f64> = (0..np)
        .map(|i| (cov[(i, i)] * inflate).sqrt() * problem.scale[i])
        .collect();
    let names = problem.names();
    let u = problem.unpack(&p);
    let est = |name: &str| -> Estimate {
        match names.iter().position(|n| n == name) {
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
    let mut zf = BTreeMap::new();
    if opts.field {
        for n in &fnames {
            zf.insert(n.to_string(), est(&format!("field.{n}")));
        }
    }
    let h_max = grid.field_frame.h_max_px;
    let curvature = zf.get("z4_h2").map(|e| match *e {
        Estimate::Value { value, sigma } => Estimate::Value {
            value: curvature_d_per_px2(&optics, value, h_max),
            sigma: curvature_d_per_px2(&optics, sigma, h_max).abs(),
        },
        other => other,
    });
    let calibration = Calibration {
        schema: "svaf-calibration".into(),
        schema_version: SCHEMA_VERSION,
        optics,
        parameters: CalibratedParameters {
            c0_m2: est("c0_m2"),
            focus_offset_d: est("focus_offset_d"),
            focus_gain_d_per_cpx: est("focus_gain_d_per_cpx"),
            plate_rotation_rad: est("plate_rotation_rad"),
            cp1_radius_m: est("cp1_radius_m"),
            object_defocus_scale: Estimate::not_identifiable(),
            zernike,
        },
        field_terms: FieldTerms {
            focus_tilt_x_d_per_px: None,
            focus_tilt_y_d_per_px: None,
            field_curvature_d_per_px2: curvature,
            sensor_size_px: Some(grid.image_px),
            zernike_field_waves: zf,
            field_radius_px: opts.field.then_some(h_max),
        },
        model: format!(
            "dot-grid-pupil-n{}-fft{}x-z{}{}",
            opts.pupil_n,
            opts.fft_factor,
            opts.noll
                .iter()
                .map(|j| j.to_string())
                .collect::<Vec<_>>()
                .join(","),
            if opts.field { "-seidel-field" } else { "" }
        ),
        fit: serde_json::json!({
            "kind": "dot_grid",
            "solver": "levenberg-marquardt",
            "iterations": iterations,
            "termination": termination,
            "converged": converged,
            "max_iterations": opts.max_iters,
            "chi2_per_dof": chi2_dof,
            "dof": dof,
            "seconds": t0.elapsed().as_secs_f64(),
            "frames_used": grid.frames.len(),
            "observations_used": grid.obs.len(),
            "observations_excluded": excluded.iter().map(|(n, r)| serde_json::json!({"observation": n, "reason": r})).collect::<Vec<_>>(),
            "dots": grid.dots.len(),
            "dots_found_per_frame": grid.dots_found,
            "crop_px": grid.crop,
            "not_identifiable": not_identifiable.iter().map(|(n, r)| serde_json::json!({"parameter": n, "reason": r})).collect::<Vec<_>>(),
            "read_noise_adu": grid.read_noise_adu,
            "dots_px": u.dots,
            "field_h": u.dots.iter().map(|&d| grid.field_frame.h(d)).collect::<Vec<_>>(),
            "system_parameter_names": names.iter().take(free_sys.len() + free_field.len()).collect::<Vec<_>>(),
        }),
    };
    let quality = super::quality::assess(
        &super::quality::FitSummary {
            names: &names,
            values: &theta,
            not_identifiable: not_identifiable.iter().map(|(n, _)| n.clone()).collect(),
            chi2_dof,
            converged,
            termination: termination.clone(),
            iterations,
            max_iters: opts.max_iters * (opts.reweight as u64 + 1),
        },
        &calibration.optics,
        &opts.quality_limits,
    );
    let mut calibration = calibration;
    quality.write_into(&mut calibration.fit);
    Ok(DotGridResult {
        calibration,
        quality,
        names,
        values: theta,
        sigma,
        chi2_dof,
        chi2,
        n_pixels,
        iterations,
        termination,
        seconds: t0.elapsed().as_secs_f64(),
        not_identifiable,
        excluded,
        grid: grid.clone(),
        unpacked: u,
        free_sys,
        free_field,
    })
}

/// Cramer-Rao bound (1 sigma, same order as `result.names`) for the same data (the fit's
/// observations, `result.grid`), at the true
/// system `truth` (over any Noll list; missing terms zero), the true field terms `field_truth`
/// (Seidel order) and the fit's nuisance values.
pub fn cramer_rao_grid(
    opts: &DotGridOptions,
    result: &DotGridResult,
    truth: &SystemParams,
    truth_noll: &[usize],
    field_truth: &[f64],
) -> Result<Vec<f64>, FitError> {
    let noll = opts.model_noll();
    let mut sys = truth.clone();
    sys.zernike_waves = noll
        .iter()
        .map(|j| {
            truth_noll
                .iter()
                .position(|k| k == j)
                .map(|p| truth.zernike_waves[p])
                .unwrap_or(0.0)
        })
        .collect();
    let mut problem = GridProblem::new(
        result.grid.clone(),
        opts,
        sys.clone(),
        field_truth.to_vec(),
        result.free_sys.clone(),
        result.free_field.clone(),
    )?;
    // Start at the truth for system and field, at the fit for the nuisances.
    let flat = sys.to_vec();
    let nfs = result.free_sys.len();
    for (k, &i) in result.free_sys.iter().enumerate() {
        problem.theta0[k] = flat[i];
    }
    for (k, &t) in result.free_field.iter().enumerate() {
        problem.theta0[nfs + k] = field_truth[t];
    }
    let n0 = nfs + result.free_field.len();
    for k in n0..problem.theta0.len() {
        problem.theta0[k] = result.values[k];
    }
    let ne = problem.normal_equations(&DVector::zeros(problem.n_params()), true)?;
    let cov = ne.jtj.try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable("Fisher information at the truth is singular".into())
    })?;
    Ok((0..cov.nrows())
        .map(|i| cov[(i, i)].sqrt() * problem.scale[i])
        .collect())
}
