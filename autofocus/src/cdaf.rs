//! Spatially-varying contrast-detection autofocus (CDAF), as published
//! (`docs/physics.md#autofocus-as-published`).
//!
//! # The search
//! Over the camera's working range `[lo, hi]` (width `W`), every superpixel keeps a current
//! focus `c` (initially `lo + W/2`) and a step `delta` (initially `W/4`). One iteration:
//! 1. Segment (SLIC on the grey image) the sharpest image so far: the first capture at
//!    `W/2`, then the previous iteration's all-in-focus composite. A new superpixel covering
//!    pixels with different current foci takes their most common focus (the paper's rule),
//!    except that a group of its pixels sharing another focus and making up at least
//!    [`CdafParams::keep_minority_frac`] of it keeps that focus as a superpixel of its own
//!    ([`split_by_state`]). The paper's rule alone overwrites correctly searched pixels
//!    whenever the new boundaries cut across the old ones, and the halving steps cannot undo
//!    that (the robot with both rules: `docs/notes/cdaf-robot.md`).
//! 2. Capture at `c - delta`, `c`, `c + delta` per superpixel (clamped to the range), all
//!    superpixels at once through one spatially-varying focus map per capture: the paper's
//!    `W/4, W/2, 3W/4` of each superpixel's current interval.
//!    [`Variant::TwoCapture`] does not capture `c` again: the previous composite already shows
//!    every pixel at its current focus, so it is scored instead (3 captures in the first
//!    iteration, 2 after). [`Variant::ThreeCapture`] is the paper's (3 per iteration).
//! 3. Each superpixel keeps the candidate with the highest focus measure (ties keep `c`); the
//!    composite takes each superpixel's pixels from its winning image; `delta` halves.
//!
//! After the last iteration a parabola through the three scores of a superpixel whose centre
//! won refines its depth within `+-delta` ([`CdafParams::refine`]).
//!
//! # Confidence and failure behaviour
//! Confidence comes from the first iteration (foci a quarter of the range apart): the relative
//! score spread `(max - min) / (max + min)` times its significance against noise,
//! `1 - exp(-(max - min) / (4 s_noise))`, where `s_noise` is the same measure on a pure-noise
//! image at the noise level estimated from the first capture (Immerkaer's method). Texture gives
//! a confidence near 1; a textureless region, whose scores are noise and light leaked from
//! defocused neighbours, a low one. Light leaking from defocused neighbours gives a flat region
//! a focus-dependent contrast of its own (largest when the neighbours are *out* of focus), so
//! the spread (per pixel, from the first iteration) is also scaled by the region's best score
//! in the *current* iteration relative to a quarter of the median best score of all regions
//! (`min(1, best / (0.25 median))`): leaked gradients are weak next to texture, and the current
//! segmentation (from a sharp composite) separates flat regions better than the first one (from
//! a blurred capture). Superpixels below [`CdafParams::confidence_threshold`] take
//! the median depth of their confident neighbours (repeated outwards), keeping their low
//! confidence (the search state itself is not filled: feeding the filled depth back into the
//! search makes the tilted-plane result worse, `docs/notes/cdaf-robot.md`). The measure is
//! assumed unimodal in focus: a periodic texture whose contrast reverses under defocus can lock
//! onto a side lobe (tested in `tests`, documented in `docs/cdaf.md`, "Accuracy"). If nothing
//! is confident the raw search result is returned.
//!
//! # What the physics cannot give
//! With the focus taken at the destination pixel (`docs/physics.md#the-optical-layout`), a
//! pixel's value depends only
//! on its own focus, so a spatially varying capture is pixel-wise the uniform capture at that
//! focus (up to the simulator's focus bins). Two effects bound the search, whatever its schedule:
//! * Near a depth edge (within the blur reach of the other depth, [`edge_reach_mask`]) the
//!   contrast mixes both depths. A weakly textured near surface turns semi-transparent when
//!   defocused and shows the in-focus background through it, so its score has a second, far
//!   peak that can exceed its own (measured on the robot's near shells with a focal stack;
//!   the study file lists score curves). The coarse first step (candidates 1 D apart) then
//!   picks the far side and the halving steps cannot come back.
//! * Textureless pixels ([`textured_mask`]) give no contrast of their own.
//!
//! [`measurable_mask`] excludes both, for an error reported alongside the plain RMSE.

use crate::camera::Camera;
use crate::error::Result;
use crate::focus::by_name;
use crate::image::GreyImage;
use crate::metrics;
use crate::superpixel::{Segmentation, Slic};
use std::collections::HashMap;

/// Which search variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    /// The paper's: three captures per iteration.
    ThreeCapture,
    /// Reuse the previous composite as the centre capture: two per iteration after the first.
    TwoCapture,
}

/// Parameters of the search.
#[derive(Debug, Clone, PartialEq)]
pub struct CdafParams {
    /// Search variant.
    pub variant: Variant,
    /// Number of halving iterations (final step `W / 2^(iterations + 1)`).
    pub iterations: usize,
    /// SLIC superpixel count.
    pub n_segments: usize,
    /// SLIC compactness.
    pub compactness: f32,
    /// SLIC k-means rounds.
    pub slic_iterations: usize,
    /// Focus measure name (see [`crate::focus::NAMES`]).
    pub measure: String,
    /// Superpixels with a lower confidence take their depth from neighbours.
    pub confidence_threshold: f64,
    /// Parabolic refinement after the last iteration.
    pub refine: bool,
    /// Scale of the focus measure: images are box-smoothed with radius
    /// `round(presmooth_px_per_d * delta)` pixels (capped at 8) before scoring, so the coarse
    /// first steps (`delta` = 1 D, tens of pixels of blur between candidates) compare contrast
    /// at a scale that survives the blur instead of the pixel noise floor; the last steps score
    /// full resolution. 0 disables it (the paper's plain measure).
    pub presmooth_px_per_d: f64,
    /// Re-segment the sharpest image at every iteration (the paper's); `false` keeps the
    /// first capture's superpixels throughout.
    pub resegment: bool,
    /// On re-segmentation, a new superpixel's pixels that share a current focus other than
    /// the most common one keep it as a superpixel of their own when they are at least this
    /// fraction of it (and at least 16 px); smaller groups take the most common focus.
    /// Values above 1 give the paper's rule (every new superpixel takes its most common focus).
    pub keep_minority_frac: f64,
    /// Divide each superpixel's score by its mean intensity to the measure's power
    /// ([`crate::focus::FocusMeasure::brightness_exponent`]), so that captures of different
    /// brightness (the lens's throughput falls away from its rest focus; exposure and
    /// vignetting vary) are compared by contrast alone; every capture is first scaled to a
    /// fixed mean level, so a change of exposure cancels exactly. Default `false` (raw scores):
    /// on the simulator's textureless scene the rescaled captures segment differently and one
    /// flat superpixel's confidence lands just above the fill threshold, leaving it at a range
    /// end; the default waits on an edge-aware fill (`docs/cdaf.md`).
    pub normalise_brightness: bool,
}

impl Default for CdafParams {
    fn default() -> Self {
        Self {
            variant: Variant::ThreeCapture,
            iterations: 5,
            n_segments: 400,
            compactness: 10.0,
            slic_iterations: 5,
            measure: "tenengrad".into(),
            confidence_threshold: 0.1,
            refine: true,
            presmooth_px_per_d: 3.0,
            resegment: true,
            keep_minority_frac: 0.25,
            normalise_brightness: false,
        }
    }
}

/// State after one iteration.
#[derive(Debug, Clone, PartialEq)]
pub struct IterationRecord {
    /// Captures taken so far.
    pub captures: usize,
    /// Depth estimate (dioptres), low-confidence superpixels filled from neighbours.
    pub depth_d: GreyImage,
    /// All-in-focus composite so far.
    pub all_in_focus: GreyImage,
}

/// Result of [`run`].
#[derive(Debug, Clone, PartialEq)]
pub struct CdafOutput {
    /// Depth (dioptres) per pixel.
    pub depth_d: GreyImage,
    /// Confidence in [0, 1] per pixel.
    pub confidence: GreyImage,
    /// Final all-in-focus composite (every pixel from the capture that focused it best).
    pub all_in_focus: GreyImage,
    /// Captures taken by this run.
    pub captures: usize,
    /// One record per iteration.
    pub history: Vec<IterationRecord>,
    /// The last iteration's segmentation (the superpixels `depth_d` is painted on).
    pub segmentation: Segmentation,
    /// Depth (dioptres) per pixel as searched, before low-confidence superpixels are filled.
    pub searched_depth_d: GreyImage,
}

/// Mean level every capture is scaled to under [`CdafParams::normalise_brightness`].
const EXPOSURE_LEVEL: f64 = 0.5;

/// Run the search on `cam`.
///
/// Errors: an unknown measure name, or any camera error (propagated unchanged).
pub fn run<C: Camera + ?Sized>(cam: &mut C, p: &CdafParams) -> Result<CdafOutput> {
    let measure = by_name(&p.measure)?;
    let (w, h) = cam.size();
    let n = w * h;
    let (lo, hi) = cam.working_range_d();
    let range = hi - lo;
    let slic = Slic {
        n_segments: p.n_segments,
        compactness: p.compactness,
        max_iter: p.slic_iterations,
        ..Slic::default()
    };
    let start = cam.captures();
    let mut centre = vec![lo + range / 2.0; n];
    let mut conf_px = vec![0.0f32; n];
    let mut delta = range / 4.0;
    let mut aif: Option<GreyImage> = None;
    let mut history = Vec::new();
    let mut last_seg: Option<Segmentation> = None;
    let mut last_depth_sp = Vec::new();
    let mut last_searched_sp = Vec::new();
    let mut last_conf_sp = Vec::new();
    let key_scale = 1e6;
    let mut noise_sigma = 0.0f64;
    // With brightness normalisation every capture is scaled to the mean level EXPOSURE_LEVEL,
    // so exposure changes cancel exactly before segmentation, scoring and compositing; the
    // region scores are then normalised by their own means (throughput and vignetting that
    // vary over the field). The first capture's own level (`exposure`) restores the composites'
    // brightness on output.
    let mut exposure: Option<f64> = None;
    let norm = p.normalise_brightness;
    let take = |cam: &mut C, map: &GreyImage, first: &mut Option<f64>| -> Result<GreyImage> {
        let mut img = cam.capture(map)?.image;
        if norm {
            let mean =
                img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len().max(1) as f64;
            first.get_or_insert(mean);
            if mean > 0.0 {
                let k = (EXPOSURE_LEVEL / mean) as f32;
                img.data.iter_mut().for_each(|v| *v *= k);
            }
        }
        Ok(img)
    };
    for it in 0..p.iterations.max(1) {
        let (seg, c_sp, centre_img) = match &aif {
            None => {
                let img = take(
                    cam,
                    &GreyImage::filled(w, h, (lo + range / 2.0) as f32),
                    &mut exposure,
                )?;
                noise_sigma = estimate_noise_sigma(&img);
                let seg = slic.segment_grey(&img);
                let c = vec![lo + range / 2.0; seg.n_labels];
                (seg, c, img)
            }
            Some(prev) => {
                let seg = match (&last_seg, p.resegment) {
                    (Some(s), false) => s.clone(),
                    _ => slic.segment_grey(prev),
                };
                let (seg, c) = split_by_state(&seg, &centre, key_scale, p.keep_minority_frac);
                let img = match p.variant {
                    Variant::ThreeCapture => take(cam, &focus_map(&seg, &c), &mut exposure)?,
                    Variant::TwoCapture => prev.clone(),
                };
                (seg, c, img)
            }
        };
        let f_minus: Vec<f64> = c_sp.iter().map(|&c| (c - delta).max(lo)).collect();
        let f_plus: Vec<f64> = c_sp.iter().map(|&c| (c + delta).min(hi)).collect();
        let img_minus = take(cam, &focus_map(&seg, &f_minus), &mut exposure)?;
        let img_plus = take(cam, &focus_map(&seg, &f_plus), &mut exposure)?;
        let r = ((p.presmooth_px_per_d * delta).round().max(0.0) as usize).min(8);
        let s_c = scores(&*measure, &centre_img, &seg, r, norm);
        let s_m = scores(&*measure, &img_minus, &seg, r, norm);
        let s_p = scores(&*measure, &img_plus, &seg, r, norm);
        // Score spread that pure noise of the estimated level would produce (per label), on the
        // same scale as the scores (normalised by the centre capture's region means).
        let noise_floor = if it == 0 {
            let mut f = noise_spread(&*measure, &seg, noise_sigma, r);
            if norm {
                let means = mean_per_label(&seg, &centre_img.data);
                for (v, m) in f.iter_mut().zip(&means) {
                    *v /= brightness_norm(*m, measure.brightness_exponent());
                }
            }
            f
        } else {
            Vec::new()
        };
        let last = it + 1 == p.iterations.max(1);
        let median_best = {
            let mut b: Vec<f64> = (0..seg.n_labels)
                .map(|l| s_m[l].max(s_c[l]).max(s_p[l]))
                .collect();
            b.sort_by(f64::total_cmp);
            b.get(b.len() / 2).copied().unwrap_or(0.0)
        };
        let mut choice = vec![0u8; seg.n_labels]; // 0 centre, 1 minus, 2 plus
        let mut new_c = c_sp.clone();
        let mut conf_sp_iter = vec![0.0f32; seg.n_labels];
        let mut texture = vec![0.0f64; seg.n_labels];
        for l in 0..seg.n_labels {
            let (m, c, pl) = (s_m[l], s_c[l], s_p[l]);
            let (best, f) = if m > c && m >= pl {
                (1u8, f_minus[l])
            } else if pl > c && pl > m {
                (2u8, f_plus[l])
            } else {
                (0u8, c_sp[l])
            };
            choice[l] = best;
            new_c[l] = f;
            if last && p.refine && best == 0 {
                let den = m - 2.0 * c + pl;
                if den < 0.0 && f_minus[l] < c_sp[l] && f_plus[l] > c_sp[l] {
                    let off = (0.5 * (m - pl) / den * delta).clamp(-delta, delta);
                    new_c[l] = (c_sp[l] + off).clamp(lo, hi);
                }
            }
            if it == 0 {
                let (mx, mn) = (m.max(c).max(pl), m.min(c).min(pl));
                let rel = (mx - mn) / (mx + mn).max(1e-30);
                let signif = 1.0 - (-(mx - mn) / (4.0 * noise_floor[l]).max(1e-30)).exp();
                conf_sp_iter[l] = (rel * signif) as f32;
            }
            let best = m.max(c).max(pl);
            texture[l] = (best / (0.25 * median_best).max(1e-30)).min(1.0);
        }
        // Composite and per-pixel state.
        let mut comp = GreyImage::filled(w, h, 0.0);
        for i in 0..n {
            let l = seg.labels[i] as usize;
            comp.data[i] = match choice[l] {
                1 => img_minus.data[i],
                2 => img_plus.data[i],
                _ => centre_img.data[i],
            };
            centre[i] = new_c[l];
            if it == 0 {
                conf_px[i] = conf_sp_iter[l];
            }
        }
        let conf_sp: Vec<f64> = mean_per_label(&seg, &conf_px)
            .iter()
            .zip(&texture)
            .map(|(c, t)| c * t)
            .collect();
        let depth_sp = fill_low_confidence(&seg, &new_c, &conf_sp, p.confidence_threshold);

        history.push(IterationRecord {
            captures: cam.captures() - start,
            depth_d: paint(&seg, &depth_sp),
            all_in_focus: comp.clone(),
        });
        aif = Some(comp);
        last_seg = Some(seg);
        last_depth_sp = depth_sp;
        last_searched_sp = new_c;
        last_conf_sp = conf_sp;
        delta /= 2.0;
    }
    let seg = last_seg.expect("at least one iteration");
    let mut all_in_focus = aif.expect("composite");
    if let Some(m) = exposure.filter(|m| *m > 0.0) {
        let k = (m / EXPOSURE_LEVEL) as f32;
        all_in_focus.data.iter_mut().for_each(|v| *v *= k);
        for rec in &mut history {
            rec.all_in_focus.data.iter_mut().for_each(|v| *v *= k);
        }
    }
    Ok(CdafOutput {
        depth_d: paint(&seg, &last_depth_sp),
        confidence: paint(&seg, &last_conf_sp),
        all_in_focus,
        captures: cam.captures() - start,
        history,
        searched_depth_d: paint(&seg, &last_searched_sp),
        segmentation: seg,
    })
}

/// Noise standard deviation of an image (Immerkaer 1996: mean absolute response of the
/// Laplacian-difference mask, which cancels smooth structure).
pub fn estimate_noise_sigma(img: &GreyImage) -> f64 {
    estimate_noise_sigma_in(img, 0, 0, img.width, img.height)
}

/// [`estimate_noise_sigma`] of the `cw x ch` window at `(x0, y0)` (column, row) of `img`,
/// without copying it; the window is cut to the image. Rows in parallel, each row's absolute
/// responses summed in f64, then the rows': the same value as the pixel loop
/// ([`estimate_noise_sigma_naive`] of the cropped window) up to f64 rounding (tested).
pub fn estimate_noise_sigma_in(img: &GreyImage, x0: usize, y0: usize, cw: usize, ch: usize) -> f64 {
    use rayon::prelude::*;
    let (x0, y0) = (x0.min(img.width), y0.min(img.height));
    let (cw, ch) = (cw.min(img.width - x0), ch.min(img.height - y0));
    if cw < 3 || ch < 3 {
        return 0.0;
    }
    let w = img.width;
    let row = |y: usize| &img.data[(y0 + y) * w + x0..][..cw];
    let s: f64 = (1..ch - 1)
        .into_par_iter()
        .map(|y| {
            let (a, b, c) = (row(y - 1), row(y), row(y + 1));
            let mut s = 0.0f64;
            for x in 1..cw - 1 {
                let p = |r: &[f32], i: usize| r[i] as f64;
                let v = p(a, x - 1) - 2.0 * p(a, x) + p(a, x + 1) - 2.0 * p(b, x - 1)
                    + 4.0 * p(b, x)
                    - 2.0 * p(b, x + 1)
                    + p(c, x - 1)
                    - 2.0 * p(c, x)
                    + p(c, x + 1);
                s += v.abs();
            }
            s
        })
        .sum();
    (std::f64::consts::PI / 2.0).sqrt() * s / (6.0 * ((cw - 2) * (ch - 2)) as f64)
}

/// [`estimate_noise_sigma`] pixel by pixel in one sequential sum (the slow twin).
pub fn estimate_noise_sigma_naive(img: &GreyImage) -> f64 {
    let (w, h) = img.size();
    if w < 3 || h < 3 {
        return 0.0;
    }
    let mut s = 0.0f64;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let p = |dx: i64, dy: i64| {
                img.get((x as i64 + dx) as usize, (y as i64 + dy) as usize) as f64
            };
            let v = p(-1, -1) - 2.0 * p(0, -1) + p(1, -1) - 2.0 * p(-1, 0) + 4.0 * p(0, 0)
                - 2.0 * p(1, 0)
                + p(-1, 1)
                - 2.0 * p(0, 1)
                + p(1, 1);
            s += v.abs();
        }
    }
    (std::f64::consts::PI / 2.0).sqrt() * s / (6.0 * ((w - 2) * (h - 2)) as f64)
}

/// Per-label focus scores of `img` smoothed with radius `r`; with `normalise`, each divided by
/// the label's mean intensity to the measure's brightness exponent.
fn scores(
    measure: &dyn crate::focus::FocusMeasure,
    img: &GreyImage,
    seg: &Segmentation,
    r: usize,
    normalise: bool,
) -> Vec<f64> {
    let mut s = measure.region_scores(&box_blur(img, r), seg);
    if normalise {
        let e = measure.brightness_exponent();
        for (v, m) in s.iter_mut().zip(mean_per_label(seg, &img.data)) {
            *v /= brightness_norm(m, e);
        }
    }
    s
}

/// `mean^exponent`, the mean floored at 1e-6 (a black region has no contrast to compare).
fn brightness_norm(mean: f64, exponent: i32) -> f64 {
    mean.max(1e-6).powi(exponent)
}

/// Per-label score of a seeded pure-noise image of standard deviation `sigma` about a mid grey,
/// smoothed like the captures: the level below which a score difference is not texture.
fn noise_spread(
    measure: &dyn crate::focus::FocusMeasure,
    seg: &Segmentation,
    sigma: f64,
    r: usize,
) -> Vec<f64> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
    let nd = Normal::new(0.5, sigma.max(1e-6)).expect("normal");
    let img = GreyImage::from_fn(seg.width, seg.height, |_, _| nd.sample(&mut rng) as f32);
    measure.region_scores(&box_blur(&img, r), seg)
}

/// Box blur of radius `r` (window `2r + 1`), separable running sums, replicated borders.
pub fn box_blur(img: &GreyImage, r: usize) -> GreyImage {
    if r == 0 {
        return img.clone();
    }
    let (w, h) = img.size();
    let pass = |src: &[f32], n: usize, stride: usize, count: usize, step: usize| -> Vec<f32> {
        // Blur `count` lines of length `n`; element j of line i is src[i * step + j * stride].
        let mut out = vec![0.0f32; src.len()];
        let norm = 1.0 / (2 * r + 1) as f32;
        for i in 0..count {
            let at = |j: i64| src[i * step + (j.clamp(0, n as i64 - 1) as usize) * stride];
            let mut acc: f32 = (-(r as i64)..=r as i64).map(at).sum();
            for j in 0..n {
                out[i * step + j * stride] = acc * norm;
                acc += at(j as i64 + r as i64 + 1) - at(j as i64 - r as i64);
            }
        }
        out
    };
    let rows = pass(&img.data, w, 1, h, w);
    let cols = pass(&rows, h, w, w, 1);
    GreyImage {
        width: w,
        height: h,
        data: cols,
    }
}

/// A focus map painting each label's focus.
pub fn focus_map(seg: &Segmentation, focus: &[f64]) -> GreyImage {
    let f32s: Vec<f32> = focus.iter().map(|&f| f as f32).collect();
    GreyImage {
        width: seg.width,
        height: seg.height,
        data: seg.paint(&f32s),
    }
}

fn paint(seg: &Segmentation, v: &[f64]) -> GreyImage {
    focus_map(seg, v)
}

fn mean_per_label(seg: &Segmentation, v: &[f32]) -> Vec<f64> {
    let mut s = vec![(0.0f64, 0usize); seg.n_labels];
    for (&l, &x) in seg.labels.iter().zip(v) {
        s[l as usize].0 += x as f64;
        s[l as usize].1 += 1;
    }
    s.iter().map(|&(a, n)| a / n.max(1) as f64).collect()
}

/// Most common value of `v` over each label (values compared after rounding to `1/scale`;
/// ties go to the smaller value).
pub fn mode_per_label(seg: &Segmentation, v: &[f64], scale: f64) -> Vec<f64> {
    let mut counts: Vec<HashMap<i64, usize>> = vec![HashMap::new(); seg.n_labels];
    for (&l, &x) in seg.labels.iter().zip(v) {
        *counts[l as usize]
            .entry((x * scale).round() as i64)
            .or_insert(0) += 1;
    }
    counts
        .iter()
        .map(|c| {
            let (k, _) = c
                .iter()
                .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
                .map(|(k, n)| (*k, *n))
                .unwrap_or((0, 0));
            k as f64 / scale
        })
        .collect()
}

/// Re-label `seg` by the current per-pixel focus `v`: within each label, the pixels sharing a
/// focus value (compared after rounding to `1/scale`) form a label of their own when they are at
/// least `min_frac` of the label and at least 16 px; the rest take the label's most common value
/// ([`mode_per_label`]). Returns the new segmentation (labels compacted in raster order; a
/// label need not be connected) and each label's focus. `min_frac > 1` reproduces
/// [`mode_per_label`] on the unchanged labels.
pub fn split_by_state(
    seg: &Segmentation,
    v: &[f64],
    scale: f64,
    min_frac: f64,
) -> (Segmentation, Vec<f64>) {
    let mode = mode_per_label(seg, v, scale);
    if min_frac > 1.0 {
        return (seg.clone(), mode);
    }
    let sizes = seg.sizes();
    let mut counts: HashMap<(u32, i64), usize> = HashMap::new();
    for (&l, &x) in seg.labels.iter().zip(v) {
        *counts.entry((l, (x * scale).round() as i64)).or_insert(0) += 1;
    }
    let key_of = |l: u32, x: f64| -> (u32, i64) {
        let k = (x * scale).round() as i64;
        let n = counts[&(l, k)];
        if n >= 16 && n as f64 >= min_frac * sizes[l as usize] as f64 {
            (l, k)
        } else {
            (l, (mode[l as usize] * scale).round() as i64)
        }
    };
    let mut ids: HashMap<(u32, i64), u32> = HashMap::new();
    let mut focus = Vec::new();
    let labels: Vec<u32> = seg
        .labels
        .iter()
        .zip(v)
        .map(|(&l, &x)| {
            let key = key_of(l, x);
            *ids.entry(key).or_insert_with(|| {
                focus.push(key.1 as f64 / scale);
                (focus.len() - 1) as u32
            })
        })
        .collect();
    let n_labels = focus.len();
    (
        Segmentation {
            width: seg.width,
            height: seg.height,
            labels,
            n_labels,
        },
        focus,
    )
}

/// Replace the depth of labels with `conf < threshold` by the median depth of their confident
/// (or already filled) neighbours, in rounds outwards from the confident ones.
pub fn fill_low_confidence(
    seg: &Segmentation,
    depth: &[f64],
    conf: &[f64],
    threshold: f64,
) -> Vec<f64> {
    if !conf.iter().any(|&c| c >= threshold) {
        return depth.to_vec();
    }
    fill_low_confidence_adjacent(&seg.adjacency(), depth, conf, threshold)
}

/// [`fill_low_confidence`] on a precomputed [`Segmentation::adjacency`] (`adj[l]`: the labels
/// next to `l`).
pub fn fill_low_confidence_adjacent(
    adj: &[Vec<u32>],
    depth: &[f64],
    conf: &[f64],
    threshold: f64,
) -> Vec<f64> {
    let mut d = depth.to_vec();
    let mut known: Vec<bool> = conf.iter().map(|&c| c >= threshold).collect();
    if !known.iter().any(|&k| k) {
        return d;
    }
    loop {
        let mut updates = Vec::new();
        for l in 0..adj.len() {
            if known[l] {
                continue;
            }
            let mut v: Vec<f64> = adj[l]
                .iter()
                .filter(|&&q| known[q as usize])
                .map(|&q| d[q as usize])
                .collect();
            if v.is_empty() {
                continue;
            }
            v.sort_by(|a, b| a.total_cmp(b));
            updates.push((l, v[(v.len() - 1) / 2]));
        }
        if updates.is_empty() {
            break;
        }
        for (l, v) in updates {
            d[l] = v;
            known[l] = true;
        }
    }
    d
}

/// Square-window half-widths (px) at which [`edge_reach_mask`] looks for depth differences:
/// steps of about `sqrt 2`, up to 256 px (8 D at 32 px/D).
pub const REACH_RADII_PX: [usize; 16] =
    [1, 2, 3, 4, 6, 8, 11, 16, 23, 32, 45, 64, 91, 128, 181, 256];

/// Pixels within the blur reach of a depth edge: `p` is flagged when, for some half-width `r` of
/// [`REACH_RADII_PX`], the `(2r + 1)^2` square around `p` (clipped to the image) holds a pixel `q`
/// with `scale * px_per_d * |D(q) - D(p)| >= r`, i.e. `q`'s light, blurred by the disk it makes
/// when the camera focuses at `p`'s depth (radius `px_per_d` px per dioptre of defocus), can
/// reach `p` (up to the square's corners and the sampled radii). Within that reach the contrast
/// at `p` mixes two depths and the physics does not give `p`'s depth alone. Smooth slopes whose
/// depth changes by less than `1 / (scale px_per_d)` D per pixel are never flagged.
pub fn edge_reach_mask(depth_d: &GreyImage, px_per_d: f64, scale: f64) -> Vec<bool> {
    let (w, h) = depth_d.size();
    let mut out = vec![false; w * h];
    let k = (scale * px_per_d) as f32;
    for &r in &REACH_RADII_PX {
        if r > w.max(h) {
            break;
        }
        let (mn, mx) = window_min_max(&depth_d.data, w, h, r);
        for i in 0..w * h {
            let d = depth_d.data[i];
            if !out[i] && k * (mx[i] - d).max(d - mn[i]) >= r as f32 {
                out[i] = true;
            }
        }
    }
    out
}

/// The definition of [`edge_reach_mask`] evaluated directly (slow twin, for tests).
pub fn edge_reach_mask_naive(depth_d: &GreyImage, px_per_d: f64, scale: f64) -> Vec<bool> {
    let (w, h) = depth_d.size();
    let k = (scale * px_per_d) as f32;
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let d = depth_d.data[i];
            REACH_RADII_PX.iter().any(|&r| {
                let r = r as i64;
                (y - r..=y + r).any(|yy| {
                    (x - r..=x + r).any(|xx| {
                        xx >= 0
                            && yy >= 0
                            && xx < w as i64
                            && yy < h as i64
                            && k * (depth_d.get(xx as usize, yy as usize) - d).abs() >= r as f32
                    })
                })
            })
        })
        .collect()
}

/// Minimum and maximum over `(2r + 1)^2` squares clipped to the image (separable, monotone
/// deques: O(n) per pass).
fn window_min_max(v: &[f32], w: usize, h: usize, r: usize) -> (Vec<f32>, Vec<f32>) {
    fn pass(
        src: &[f32],
        n: usize,
        stride: usize,
        count: usize,
        step: usize,
        r: usize,
        max: bool,
    ) -> Vec<f32> {
        let mut out = vec![0.0f32; src.len()];
        let mut dq: std::collections::VecDeque<usize> = std::collections::VecDeque::new();
        let better = |a: f32, b: f32| if max { a >= b } else { a <= b };
        for i in 0..count {
            dq.clear();
            let at = |j: usize| src[i * step + j * stride];
            let mut next = 0usize; // next index to push
            for j in 0..n {
                let hi = (j + r).min(n - 1);
                while next <= hi {
                    let v = at(next);
                    while let Some(&b) = dq.back() {
                        if better(v, at(b)) {
                            dq.pop_back();
                        } else {
                            break;
                        }
                    }
                    dq.push_back(next);
                    next += 1;
                }
                while let Some(&f) = dq.front() {
                    if f + r < j {
                        dq.pop_front();
                    } else {
                        break;
                    }
                }
                out[i * step + j * stride] = at(*dq.front().expect("window not empty"));
            }
        }
        out
    }
    let mn = pass(&pass(v, w, 1, h, w, r, false), h, w, w, 1, r, false);
    let mx = pass(&pass(v, w, 1, h, w, r, true), h, w, w, 1, r, true);
    (mn, mx)
}

/// Local standard deviation of `img` over the `(2r + 1)^2` box around every pixel (replicated
/// borders), from box means of the values and their squares.
pub fn local_std(img: &GreyImage, r: usize) -> Vec<f64> {
    let m = box_blur(img, r);
    let sq = GreyImage {
        width: img.width,
        height: img.height,
        data: img.data.iter().map(|v| v * v).collect(),
    };
    let m2 = box_blur(&sq, r);
    m.data
        .iter()
        .zip(&m2.data)
        .map(|(&a, &b)| (b as f64 - (a as f64).powi(2)).max(0.0).sqrt())
        .collect()
}

/// Pixels whose scene texture has a local standard deviation ([`local_std`]) of at least
/// `min_std`: where contrast can be measured at all. A pixel below it is textureless at that
/// scale; its depth comes from neighbours, not from physics.
pub fn textured_mask(texture: &GreyImage, r: usize, min_std: f64) -> Vec<bool> {
    local_std(texture, r)
        .iter()
        .map(|&s| s >= min_std)
        .collect()
}

/// Depth error that the physics can give: pixels that are textured ([`textured_mask`], 9x9 box,
/// std >= `min_std`) and outside the blur reach of depth edges ([`edge_reach_mask`], scale 1).
pub fn measurable_mask(
    texture: &GreyImage,
    depth_d: &GreyImage,
    px_per_d: f64,
    min_std: f64,
) -> Vec<bool> {
    textured_mask(texture, 4, min_std)
        .iter()
        .zip(edge_reach_mask(depth_d, px_per_d, 1.0))
        .map(|(&t, e)| t && !e)
        .collect()
}

/// Accuracy of one result against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accuracy {
    /// Captures used.
    pub captures: usize,
    /// Depth RMSE over all pixels, dioptres.
    pub depth_rmse_d: f64,
    /// All-in-focus PSNR against the oracle capture, dB (data range 1).
    pub aif_psnr_db: f64,
    /// All-in-focus SSIM against the oracle capture.
    pub aif_ssim: f64,
}

/// Accuracy of every iteration of `out` against the true depth and an oracle all-in-focus image
/// (the camera focused at every pixel's true depth).
pub fn accuracy(out: &CdafOutput, truth_d: &GreyImage, oracle: &GreyImage) -> Vec<Accuracy> {
    out.history
        .iter()
        .map(|r| Accuracy {
            captures: r.captures,
            depth_rmse_d: metrics::rmse(&r.depth_d, truth_d),
            aif_psnr_db: metrics::psnr(&r.all_in_focus, oracle, 1.0),
            aif_ssim: metrics::ssim(&r.all_in_focus, oracle, 1.0),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometric_kernel::GeometricKernel;
    use crate::kernel::PupilPart;
    use crate::scenes;
    use crate::simulator::{Scene, SimConfig, SimulatedCamera};
    use svaf_calib::calibration::Calibration;
    use svaf_model::OpticsConfig;

    #[test]
    fn windowed_noise_estimate_matches_the_pixel_loop_on_the_crop() {
        // Noise plus texture; whole image, an inner window, one cut at the image border, and
        // windows too small for the mask.
        let (w, h) = (97, 61);
        let tex = scenes::texture(w, h, 8);
        let mut state = 7u64;
        let img = GreyImage::from_fn(w, h, |x, y| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            tex.get(x, y) + 0.02 * ((state >> 40) as f32 / (1u64 << 24) as f32 - 0.5)
        });
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-12 * b.abs().max(1e-12);
        let whole = estimate_noise_sigma_naive(&img);
        assert!(whole > 0.0);
        assert!(close(estimate_noise_sigma(&img), whole));
        for (x0, y0, cw, ch) in [(24, 15, 48, 30), (60, 40, 37, 21), (0, 0, 5, 4)] {
            let naive = estimate_noise_sigma_naive(&img.crop(x0, y0, cw, ch));
            let fast = estimate_noise_sigma_in(&img, x0, y0, cw, ch);
            assert!(close(fast, naive), "{x0},{y0} {cw}x{ch}: {fast} vs {naive}");
        }
        let cut = estimate_noise_sigma_in(&img, 80, 50, 40, 40);
        assert!(close(
            cut,
            estimate_noise_sigma_naive(&img.crop(80, 50, 17, 11))
        ));
        assert_eq!(estimate_noise_sigma_in(&img, 10, 10, 2, 30), 0.0);
    }

    fn camera(scene: Scene, seed: u64) -> SimulatedCamera<GeometricKernel> {
        SimulatedCamera::new(
            scene,
            GeometricKernel::new(OpticsConfig::prototype()),
            &Calibration::nominal(OpticsConfig::prototype(), 2.0),
            SimConfig {
                seed,
                ..SimConfig::default()
            },
        )
        .unwrap()
    }

    /// A camera whose captures vary in exposure as a real one's do: each capture scaled by its
    /// own factor in 0.7-1.3.
    struct Dimmed<C> {
        inner: C,
        taken: usize,
    }

    impl<C: Camera> Camera for Dimmed<C> {
        fn size(&self) -> (usize, usize) {
            self.inner.size()
        }
        fn working_range_d(&self) -> (f64, f64) {
            self.inner.working_range_d()
        }
        fn capture(&mut self, focus_map_d: &GreyImage) -> crate::error::Result<crate::Capture> {
            let mut c = self.inner.capture(focus_map_d)?;
            let k = 0.7 + 0.6 * ((self.taken as f64 + 1.0) * 0.618_034).fract();
            self.taken += 1;
            c.image
                .data
                .iter_mut()
                .for_each(|v| *v = (*v as f64 * k) as f32);
            Ok(c)
        }
        fn captures(&self) -> usize {
            self.inner.captures()
        }
    }

    #[test]
    fn captures_of_varying_exposure_give_the_depths_of_steady_ones() {
        // Same scene, same noise: with the brightness normalisation the dimmed camera's depth
        // map is the steady one's (the exposure cancels before segmentation and scoring);
        // comparing raw scores, the two differ (0.07-0.30 D RMS), for every measure.
        let scene = scenes::tilted_plane(192, 96, 1.0, 3.0, 12);
        for measure in crate::focus::NAMES {
            let run_with = |dimmed: bool, normalise: bool| {
                let p = CdafParams {
                    measure: measure.into(),
                    normalise_brightness: normalise,
                    ..params(Variant::ThreeCapture)
                };
                let cam = camera(scene.clone(), 13);
                if dimmed {
                    run(
                        &mut Dimmed {
                            inner: cam,
                            taken: 0,
                        },
                        &p,
                    )
                    .unwrap()
                    .depth_d
                } else {
                    run(&mut { cam }, &p).unwrap().depth_d
                }
            };
            let d = crate::metrics::rmse(&run_with(false, true), &run_with(true, true));
            let raw = crate::metrics::rmse(&run_with(false, false), &run_with(true, false));
            assert!(
                d < 1e-6,
                "{measure}: normalised, dimmed vs steady {d:.2e} D RMS"
            );
            assert!(
                raw > 0.02,
                "{measure}: raw scores, dimmed vs steady {raw:.4} D RMS"
            );
        }
    }

    fn params(variant: Variant) -> CdafParams {
        CdafParams {
            variant,
            iterations: 5,
            n_segments: 50,
            ..CdafParams::default()
        }
    }

    #[test]
    fn step_edge_depths_are_found_by_both_variants() {
        let scene = scenes::step_edge(192, 96, 0.8, 3.1, 3);
        let truth = scene.depth_d.clone();
        // Bounds set on the source-focus simulator (seeds 5-8: 3-capture 0.013-0.14 D away from
        // the edge, 2-capture 0.11-0.18 D); with the destination focus the reused centre is
        // pixel-wise a real capture and both variants agree (measurements/studies/cdaf_study.md).
        for (variant, want_caps, bound) in [
            (Variant::ThreeCapture, 15, 0.1),
            (Variant::TwoCapture, 11, 0.2),
        ] {
            let mut cam = camera(scene.clone(), 5);
            let out = run(&mut cam, &params(variant)).unwrap();
            assert_eq!(out.captures, want_caps);
            assert_eq!(cam.captures(), want_caps);
            // Away from the edge (the superpixels straddling it may take either side).
            let mask: Vec<bool> = (0..192 * 96)
                .map(|i| ((i % 192) as i64 - 96).abs() > 20)
                .collect();
            let e = metrics::rmse_masked(&out.depth_d, &truth, Some(&mask));
            assert!(e < bound, "{variant:?}: depth rmse {e}");
            // The first iteration (1 D steps) is far coarser.
            let first = metrics::rmse_masked(&out.history[0].depth_d, &truth, Some(&mask));
            let unmasked = metrics::rmse(&out.history[0].depth_d, &truth);
            assert!(first > 0.1 && unmasked > e, "{first} {unmasked}");
        }
    }

    #[test]
    fn textureless_regions_get_low_confidence_and_neighbour_depths() {
        let n = 144;
        let (scene, flat) = scenes::textureless(n, n, 4);
        let mut cam = camera(scene, 6);
        let p = CdafParams {
            n_segments: 80,
            ..params(Variant::TwoCapture)
        };
        let out = run(&mut cam, &p).unwrap();
        // Interior of each kind: the whole 9x9 neighbourhood is of that kind.
        let interior = |i: usize, want: bool| {
            let (x, y) = ((i % n) as i64, (i / n) as i64);
            (-4..=4).all(|dy| {
                (-4..=4).all(|dx| {
                    let (xx, yy) = (x + dx, y + dy);
                    xx >= 0
                        && yy >= 0
                        && xx < n as i64
                        && yy < n as i64
                        && flat[(yy * n as i64 + xx) as usize] == want
                })
            })
        };
        let mean = |want: bool| {
            let v: Vec<f64> = (0..n * n)
                .filter(|&i| interior(i, want))
                .map(|i| out.confidence.data[i] as f64)
                .collect();
            v.iter().sum::<f64>() / v.len() as f64
        };
        let (c_flat, c_tex) = (mean(true), mean(false));
        assert!(c_flat < 0.6 * c_tex, "flat {c_flat} vs textured {c_tex}");
        // Depth in flat areas stays near the scene's range (no wild values). Flat regions take
        // their neighbours' depths, and a textured neighbour beside an occluding edge can itself
        // be off by up to ~0.5 D: with the destination focus (docs/physics.md#the-optical-layout)
        // the nearer
        // object's defocused light bleeds over it and shifts its contrast peak.
        for (i, &d) in out.depth_d.data.iter().enumerate() {
            if flat[i] {
                assert!(
                    (0.4..=3.6).contains(&d),
                    "flat pixel {i} depth {d} confidence {}",
                    out.confidence.data[i]
                );
            }
        }
    }

    #[test]
    fn all_in_focus_approaches_the_oracle() {
        let scene = scenes::tilted_plane(192, 96, 1.0, 3.0, 8);
        let truth = scene.depth_d.clone();
        let mut cam = camera(scene, 9);
        let oracle = cam.render(&truth, PupilPart::Full).unwrap();
        let out = run(&mut cam, &params(Variant::ThreeCapture)).unwrap();
        let acc = accuracy(&out, &truth, &oracle);
        let first = acc[0];
        let last = acc[acc.len() - 1];
        let best_psnr = acc.iter().map(|a| a.aif_psnr_db).fold(f64::MIN, f64::max);
        assert!(best_psnr > first.aif_psnr_db + 0.5, "{acc:?}");
        assert!(
            last.depth_rmse_d < 0.2 && last.depth_rmse_d < 0.6 * first.depth_rmse_d,
            "{acc:?}"
        );
        assert!(last.aif_ssim > first.aif_ssim, "{acc:?}");
        // The 2-capture variant reaches the same depth accuracy with fewer captures.
        let mut cam2 = camera(scenes::tilted_plane(192, 96, 1.0, 3.0, 8), 9);
        let out2 = run(&mut cam2, &params(Variant::TwoCapture)).unwrap();
        let last2 = *accuracy(&out2, &truth, &oracle).last().unwrap();
        assert!(last2.captures < last.captures, "{last2:?} vs {last:?}");
        assert!(
            last2.depth_rmse_d < last.depth_rmse_d + 0.02,
            "{last2:?} vs {last:?}"
        );
    }

    #[test]
    fn grating_contrast_is_not_unimodal_in_focus() {
        // A disk blur's transfer function has zeros: a grating's contrast falls to zero at a
        // blur radius of about 0.61 periods and comes back (reversed) beyond it. The search
        // assumes unimodality, so this is the documented failure case.
        let (w, h) = (96, 48);
        let cam = SimulatedCamera::new(
            scenes::grating(w, h, 8.0, 2.0),
            GeometricKernel::new(OpticsConfig::prototype()),
            &Calibration::nominal(OpticsConfig::prototype(), 2.0),
            SimConfig {
                noise: None,
                ..SimConfig::default()
            },
        )
        .unwrap();
        let m = by_name("tenengrad").unwrap();
        let s: Vec<f64> = (0..=40)
            .map(|i| {
                let f = 2.0 + i as f64 * 0.01;
                let img = cam
                    .render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)
                    .unwrap();
                m.score(&img.crop(16, 8, 64, 32))
            })
            .collect();
        let local_max = (1..s.len() - 1)
            .filter(|&i| s[i] > s[i - 1] && s[i] > s[i + 1])
            .count();
        assert!(local_max >= 1, "expected a side lobe: {s:?}");
        let argmax = (0..s.len()).max_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap();
        assert!(argmax <= 2, "in focus is the main peak: {s:?}");
    }

    #[test]
    fn box_blur_equals_direct_average() {
        let img = scenes::texture(13, 9, 1);
        let b = box_blur(&img, 2);
        for y in 0..9i64 {
            for x in 0..13i64 {
                let mut s = 0.0f64;
                for j in -2..=2i64 {
                    for i in -2..=2i64 {
                        s += img.get((x + i).clamp(0, 12) as usize, (y + j).clamp(0, 8) as usize)
                            as f64;
                    }
                }
                assert!((b.get(x as usize, y as usize) as f64 - s / 25.0).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn mode_and_fill_helpers() {
        let seg = Segmentation::compact(vec![0, 0, 0, 1, 1, 2], 6, 1);
        assert_eq!(
            mode_per_label(&seg, &[1.0, 2.0, 2.0, 3.0, 1.0, 0.5], 1e6),
            vec![2.0, 1.0, 0.5]
        );
        let d = fill_low_confidence(&seg, &[1.0, 7.0, 2.0], &[0.9, 0.0, 0.9], 0.1);
        assert_eq!(d, vec![1.0, 1.0, 2.0]);
    }

    #[test]
    fn split_by_state_equals_the_per_pixel_rule() {
        // Labels: 8x8-px blocks of a 24x16 image; states: a random few values per pixel.
        use rand::{Rng, SeedableRng};
        let (w, h) = (24usize, 16usize);
        let labels: Vec<u32> = (0..w * h)
            .map(|i| ((i % w) / 8 + 3 * ((i / w) / 8)) as u32)
            .collect();
        let seg = Segmentation::compact(labels, w, h);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        // Mostly one value per label, some pixels of another, a few of a third.
        let v: Vec<f64> = seg
            .labels
            .iter()
            .map(|&l| {
                let u: f64 = rng.gen();
                l as f64
                    + if u < 0.6 {
                        0.0
                    } else if u < 0.95 {
                        0.25
                    } else {
                        0.5
                    }
            })
            .collect();
        let sizes = seg.sizes();
        let mode = mode_per_label(&seg, &v, 1e6);
        for frac in [0.05, 0.2, 0.5, 2.0] {
            let (s2, f2) = split_by_state(&seg, &v, 1e6, frac);
            let got = focus_map(&s2, &f2);
            assert_eq!(s2.n_labels, f2.len());
            // The 35 % groups (about 22 px) split off at 0.2 but not at 0.5.
            assert_eq!(
                s2.n_labels > seg.n_labels,
                frac <= 0.2,
                "frac {frac}: {}",
                s2.n_labels
            );
            for i in 0..w * h {
                let l = seg.labels[i] as usize;
                let same = (0..w * h)
                    .filter(|&j| seg.labels[j] as usize == l && v[j] == v[i])
                    .count();
                let want = if frac <= 1.0 && same >= 16 && same as f64 >= frac * sizes[l] as f64 {
                    v[i]
                } else {
                    mode[l]
                };
                assert!(
                    (got.data[i] as f64 - want).abs() < 1e-6,
                    "frac {frac} pixel {i}"
                );
                // A new label lies inside one old label.
                let nl = s2.labels[i];
                assert!((0..w * h)
                    .filter(|&j| s2.labels[j] == nl)
                    .all(|j| seg.labels[j] as usize == l));
            }
        }
    }

    #[test]
    fn edge_reach_and_texture_masks_equal_their_definitions() {
        use rand::{Rng, SeedableRng};
        let (w, h) = (37usize, 23usize);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        // Piecewise-constant depth (a step and a disk) plus a gentle slope and a little jitter.
        let depth = GreyImage::from_fn(w, h, |x, y| {
            let base = if x < 15 { 1.0 } else { 2.5 };
            let disk = if (x as f32 - 28.0).powi(2) + (y as f32 - 8.0).powi(2) < 16.0 {
                1.0
            } else {
                0.0
            };
            base + disk + 0.002 * y as f32 + 0.001 * rng.gen::<f32>()
        });
        for (k, scale) in [(2.0, 1.0), (0.7, 1.0), (3.0, 0.5)] {
            let fast = edge_reach_mask(&depth, k, scale);
            let slow = edge_reach_mask_naive(&depth, k, scale);
            assert_eq!(fast, slow, "px_per_d {k} scale {scale}");
            assert!(fast.iter().any(|&b| b) && fast.iter().any(|&b| !b));
        }
        let tex = scenes::texture(w, h, 2);
        let tex = GreyImage::from_fn(w, h, |x, y| if x < 18 { 0.4 } else { tex.get(x, y) });
        let r = 2i64;
        let fast = textured_mask(&tex, r as usize, 0.01);
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let v: Vec<f64> = (-r..=r)
                    .flat_map(|j| (-r..=r).map(move |i| (i, j)))
                    .map(|(i, j)| {
                        tex.get(
                            (x + i).clamp(0, w as i64 - 1) as usize,
                            (y + j).clamp(0, h as i64 - 1) as usize,
                        ) as f64
                    })
                    .collect();
                let m = v.iter().sum::<f64>() / v.len() as f64;
                let sd = (v.iter().map(|a| (a - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
                // Away from the threshold, the f32 box sums agree with the direct std.
                if (sd - 0.01).abs() > 1e-4 {
                    assert_eq!(
                        fast[y as usize * w + x as usize],
                        sd >= 0.01,
                        "({x}, {y}) sd {sd}"
                    );
                }
            }
        }
        assert!(!fast[0] && fast[w - 1]);
    }
}
