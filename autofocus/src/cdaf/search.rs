//! The search loop: segment the sharpest image so far, capture the candidates, keep each
//! superpixel's best, halve the step (the steps of the module docs, one call of `iteration`
//! each).

use super::labels::{
    box_blur, fill_low_confidence, focus_map, mean_per_label, paint, split_by_state,
};
use super::noise::estimate_noise_sigma;
use super::params::{CdafOutput, CdafParams, IterationRecord, Variant};
use crate::camera::Camera;
use crate::error::Result;
use crate::focus::FocusMeasure;
use crate::image::GreyImage;
use crate::superpixel::{Segmentation, Slic};

/// Mean level every capture is scaled to under [`CdafParams::normalise_brightness`].
const EXPOSURE_LEVEL: f64 = 0.5;

/// Run the search on `cam`.
///
/// Errors: any camera error (propagated unchanged).
pub fn run<C: Camera + ?Sized>(cam: &mut C, p: &CdafParams) -> Result<CdafOutput> {
    let measure = p.measure.build();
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
    let mut st = State {
        centre: vec![lo + range / 2.0; n],
        conf_px: vec![0.0f32; n],
        delta: range / 4.0,
        aif: None,
        history: Vec::new(),
        last_seg: None,
        last_depth_sp: Vec::new(),
        last_searched_sp: Vec::new(),
        last_conf_sp: Vec::new(),
        noise_sigma: 0.0f64,
        exposure: None,
    };
    let frame = Frame {
        w,
        h,
        lo,
        hi,
        start,
    };
    for it in 0..p.iterations.max(1) {
        iteration(cam, p, &*measure, &slic, &frame, it, &mut st)?;
    }
    let seg = st.last_seg.expect("at least one iteration");
    let mut all_in_focus = st.aif.expect("composite");
    let mut history = st.history;
    if let Some(m) = st.exposure.filter(|m| *m > 0.0) {
        let k = (m / EXPOSURE_LEVEL) as f32;
        all_in_focus.data.iter_mut().for_each(|v| *v *= k);
        for rec in &mut history {
            rec.all_in_focus.data.iter_mut().for_each(|v| *v *= k);
        }
    }
    Ok(CdafOutput {
        depth_d: paint(&seg, &st.last_depth_sp),
        confidence: paint(&seg, &st.last_conf_sp),
        all_in_focus,
        captures: cam.captures() - start,
        history,
        searched_depth_d: paint(&seg, &st.last_searched_sp),
        segmentation: seg,
    })
}

/// The camera's size and working range, and its capture count before the search.
struct Frame {
    w: usize,
    h: usize,
    /// Working range, dioptres.
    lo: f64,
    hi: f64,
    /// Captures taken before the search.
    start: usize,
}

/// What one iteration hands the next.
struct State {
    /// Current focus per pixel, dioptres.
    centre: Vec<f64>,
    /// Confidence per pixel from the first iteration.
    conf_px: Vec<f32>,
    /// Current step, dioptres.
    delta: f64,
    /// All-in-focus composite so far (none before the first iteration).
    aif: Option<GreyImage>,
    history: Vec<IterationRecord>,
    last_seg: Option<Segmentation>,
    /// Per label of `last_seg`: filled depth, searched depth, confidence.
    last_depth_sp: Vec<f64>,
    last_searched_sp: Vec<f64>,
    last_conf_sp: Vec<f64>,
    /// Noise level estimated from the first capture.
    noise_sigma: f64,
    /// Mean level of the first capture, under brightness normalisation.
    exposure: Option<f64>,
}

/// Capture `map`. With brightness normalisation (`norm`) every capture is scaled to the mean
/// level [`EXPOSURE_LEVEL`], so exposure changes cancel exactly before segmentation, scoring
/// and compositing; the region scores are then normalised by their own means (throughput and
/// vignetting that vary over the field). The first capture's own level (`first`) restores the
/// composites' brightness on output.
fn take<C: Camera + ?Sized>(
    cam: &mut C,
    map: &GreyImage,
    norm: bool,
    first: &mut Option<f64>,
) -> Result<GreyImage> {
    let mut img = cam.capture(map)?.image;
    if norm {
        let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len().max(1) as f64;
        first.get_or_insert(mean);
        if mean > 0.0 {
            let k = (EXPOSURE_LEVEL / mean) as f32;
            img.data.iter_mut().for_each(|v| *v *= k);
        }
    }
    Ok(img)
}

/// Iteration `it`: segment, capture `c - delta` and `c + delta` (and `c`), choose per
/// superpixel, composite, halve the step.
fn iteration<C: Camera + ?Sized>(
    cam: &mut C,
    p: &CdafParams,
    measure: &dyn FocusMeasure,
    slic: &Slic,
    frame: &Frame,
    it: usize,
    st: &mut State,
) -> Result<()> {
    let Frame {
        w,
        h,
        lo,
        hi,
        start,
    } = *frame;
    let n = w * h;
    let range = hi - lo;
    let key_scale = 1e6;
    let norm = p.normalise_brightness;
    let delta = st.delta;
    let (seg, c_sp, centre_img) = match &st.aif {
        None => {
            let img = take(
                cam,
                &GreyImage::filled(w, h, (lo + range / 2.0) as f32),
                norm,
                &mut st.exposure,
            )?;
            st.noise_sigma = estimate_noise_sigma(&img);
            let seg = slic.segment_grey(&img);
            let c = vec![lo + range / 2.0; seg.n_labels];
            (seg, c, img)
        }
        Some(prev) => {
            let seg = match (&st.last_seg, p.resegment) {
                (Some(s), false) => s.clone(),
                _ => slic.segment_grey(prev),
            };
            let (seg, c) = split_by_state(&seg, &st.centre, key_scale, p.keep_minority_frac);
            let img = match p.variant {
                Variant::ThreeCapture => take(cam, &focus_map(&seg, &c), norm, &mut st.exposure)?,
                Variant::TwoCapture => prev.clone(),
            };
            (seg, c, img)
        }
    };
    let f_minus: Vec<f64> = c_sp.iter().map(|&c| (c - delta).max(lo)).collect();
    let f_plus: Vec<f64> = c_sp.iter().map(|&c| (c + delta).min(hi)).collect();
    let img_minus = take(cam, &focus_map(&seg, &f_minus), norm, &mut st.exposure)?;
    let img_plus = take(cam, &focus_map(&seg, &f_plus), norm, &mut st.exposure)?;
    let r = ((p.presmooth_px_per_d * delta).round().max(0.0) as usize).min(8);
    let s_c = scores(measure, &centre_img, &seg, r, norm);
    let s_m = scores(measure, &img_minus, &seg, r, norm);
    let s_p = scores(measure, &img_plus, &seg, r, norm);
    // Score spread that pure noise of the estimated level would produce (per label), on the
    // same scale as the scores (normalised by the centre capture's region means).
    let noise_floor = if it == 0 {
        let mut f = noise_spread(measure, &seg, st.noise_sigma, r);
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
    let cands = Candidates {
        s_m: &s_m,
        s_c: &s_c,
        s_p: &s_p,
        f_minus: &f_minus,
        f_plus: &f_plus,
        c_sp: &c_sp,
    };
    let Decision {
        choice,
        new_c,
        conf: conf_sp_iter,
        texture,
    } = decide(
        &cands,
        &noise_floor,
        it == 0,
        last && p.refine,
        delta,
        (lo, hi),
    );
    // Composite and per-pixel state.
    let mut comp = GreyImage::filled(w, h, 0.0);
    for i in 0..n {
        let l = seg.labels[i] as usize;
        comp.data[i] = match choice[l] {
            1 => img_minus.data[i],
            2 => img_plus.data[i],
            _ => centre_img.data[i],
        };
        st.centre[i] = new_c[l];
        if it == 0 {
            st.conf_px[i] = conf_sp_iter[l];
        }
    }
    let conf_sp: Vec<f64> = mean_per_label(&seg, &st.conf_px)
        .iter()
        .zip(&texture)
        .map(|(c, t)| c * t)
        .collect();
    let depth_sp = fill_low_confidence(&seg, &new_c, &conf_sp, p.confidence_threshold);

    st.history.push(IterationRecord {
        captures: cam.captures() - start,
        depth_d: paint(&seg, &depth_sp),
        all_in_focus: comp.clone(),
    });
    st.aif = Some(comp);
    st.last_seg = Some(seg);
    st.last_depth_sp = depth_sp;
    st.last_searched_sp = new_c;
    st.last_conf_sp = conf_sp;
    st.delta /= 2.0;
    Ok(())
}

/// One iteration's candidates per label: the scores at `c - delta`, `c` and `c + delta`, and
/// the foci `c - delta`, `c + delta` (clamped to the range) and `c`.
struct Candidates<'a> {
    s_m: &'a [f64],
    s_c: &'a [f64],
    s_p: &'a [f64],
    f_minus: &'a [f64],
    f_plus: &'a [f64],
    c_sp: &'a [f64],
}

/// Per-label outcome of one iteration.
struct Decision {
    /// The winning candidate: 0 centre, 1 minus, 2 plus.
    choice: Vec<u8>,
    /// The new focus, dioptres.
    new_c: Vec<f64>,
    /// Confidence from the score spread (first iteration only; zeros later).
    conf: Vec<f32>,
    /// Best score over a quarter of the median best score, at most 1.
    texture: Vec<f64>,
}

/// Each label keeps the candidate with the highest score (ties keep `c`); with `refine` a label
/// whose centre won takes the parabola's vertex within `+-delta`. In the `first` iteration the
/// confidence is the relative spread times its significance against `noise_floor`.
fn decide(
    k: &Candidates,
    noise_floor: &[f64],
    first: bool,
    refine: bool,
    delta: f64,
    (lo, hi): (f64, f64),
) -> Decision {
    let Candidates {
        s_m,
        s_c,
        s_p,
        f_minus,
        f_plus,
        c_sp,
    } = *k;
    let n_labels = c_sp.len();
    let median_best = {
        let mut b: Vec<f64> = (0..n_labels)
            .map(|l| s_m[l].max(s_c[l]).max(s_p[l]))
            .collect();
        b.sort_by(f64::total_cmp);
        b.get(b.len() / 2).copied().unwrap_or(0.0)
    };
    let mut choice = vec![0u8; n_labels]; // 0 centre, 1 minus, 2 plus
    let mut new_c = c_sp.to_vec();
    let mut conf_sp_iter = vec![0.0f32; n_labels];
    let mut texture = vec![0.0f64; n_labels];
    for l in 0..n_labels {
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
        if refine && best == 0 {
            let den = m - 2.0 * c + pl;
            if den < 0.0 && f_minus[l] < c_sp[l] && f_plus[l] > c_sp[l] {
                let off = (0.5 * (m - pl) / den * delta).clamp(-delta, delta);
                new_c[l] = (c_sp[l] + off).clamp(lo, hi);
            }
        }
        if first {
            let (mx, mn) = (m.max(c).max(pl), m.min(c).min(pl));
            let rel = (mx - mn) / (mx + mn).max(1e-30);
            let signif = 1.0 - (-(mx - mn) / (4.0 * noise_floor[l]).max(1e-30)).exp();
            conf_sp_iter[l] = (rel * signif) as f32;
        }
        let best = m.max(c).max(pl);
        texture[l] = (best / (0.25 * median_best).max(1e-30)).min(1.0);
    }
    Decision {
        choice,
        new_c,
        conf: conf_sp_iter,
        texture,
    }
}

/// Per-label focus scores of `img` smoothed with radius `r`; with `normalise`, each divided by
/// the label's mean intensity to the measure's brightness exponent.
fn scores(
    measure: &dyn FocusMeasure,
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
fn noise_spread(measure: &dyn FocusMeasure, seg: &Segmentation, sigma: f64, r: usize) -> Vec<f64> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0x5eed);
    let nd = Normal::new(0.5, sigma.max(1e-6)).expect("normal");
    let img = GreyImage::from_fn(seg.width, seg.height, |_, _| nd.sample(&mut rng) as f32);
    measure.region_scores(&box_blur(&img, r), seg)
}
