//! The search loop: segment the sharpest image so far, capture the candidates, keep each
//! superpixel's best, halve the step (the steps of the module docs, one call of `iteration`
//! each).

use super::confidence::Triplet;
use super::fill::fill_edge_aware;
use super::labels::{box_blur, focus_map, mean_per_label, paint, split_by_state};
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
    // The camera's own throughput model when none is given.
    let with_camera_model;
    let p = if p.throughput.is_none() && cam.throughput_model().is_some() {
        with_camera_model = CdafParams {
            throughput: cam.throughput_model().cloned(),
            ..p.clone()
        };
        &with_camera_model
    } else {
        p
    };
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
        aif_focus: vec![(lo + range / 2.0) as f32; n],
        triplet: None,
        delta: range / 4.0,
        aif: None,
        history: Vec::new(),
        last_seg: None,
        last_depth_sp: Vec::new(),
        last_searched_sp: Vec::new(),
        last_conf_sp: Vec::new(),
        last_filled_sp: Vec::new(),
        noise_sigma: 0.0f64,
        exposure: None,
        flat: None,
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
    if let Some(f) = &st.flat {
        unflatten(&mut all_in_focus, f);
    }
    if let Some(t) = &p.throughput {
        restore_throughput(&mut all_in_focus, &st.aif_focus, t);
    }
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
        filled: seg.paint(&st.last_filled_sp),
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
    /// Focus (dioptres) of the capture each composite pixel comes from.
    aif_focus: Vec<f32>,
    /// The first iteration's captures, for the confidence.
    triplet: Option<Triplet>,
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
    last_filled_sp: Vec<bool>,
    /// Noise level estimated from the first capture.
    noise_sigma: f64,
    /// Mean level of the first capture, under brightness normalisation.
    exposure: Option<f64>,
    /// Flat-field factor per pixel, under brightness normalisation ([`flat_field`]).
    flat: Option<Vec<f32>>,
}

/// Capture `map`. With a throughput correction every pixel is first divided by the lens's
/// throughput at its focus. With brightness normalisation (`p.normalise_brightness`) every
/// capture is then scaled to the mean level [`EXPOSURE_LEVEL`], so exposure changes cancel
/// exactly before segmentation, scoring and compositing; the region scores are then normalised
/// by their own means (throughput and vignetting that vary over the field). The first capture's
/// own level (`first`) restores the composites' brightness on output.
fn take<C: Camera + ?Sized>(
    cam: &mut C,
    map: &GreyImage,
    p: &CdafParams,
    first: &mut Option<f64>,
    flat: Option<&[f32]>,
) -> Result<GreyImage> {
    let mut img = cam.capture(map)?.image;
    if let Some(t) = &p.throughput {
        for (v, &f) in img.data.iter_mut().zip(&map.data) {
            *v = (*v as f64 / t.at(f as f64)) as f32;
        }
    }
    if p.normalise_brightness {
        let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len().max(1) as f64;
        first.get_or_insert(mean);
        if mean > 0.0 {
            let k = (EXPOSURE_LEVEL / mean) as f32;
            img.data.iter_mut().for_each(|v| *v *= k);
        }
    }
    if let Some(f) = flat {
        img.data.iter_mut().zip(f).for_each(|(v, k)| *v *= k);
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
            let mut img = take(
                cam,
                &GreyImage::filled(w, h, (lo + range / 2.0) as f32),
                p,
                &mut st.exposure,
                None,
            )?;
            st.noise_sigma = estimate_noise_sigma(&img);
            if norm {
                let f = flat_field(&img, p.n_segments);
                img.data.iter_mut().zip(&f).for_each(|(v, k)| *v *= k);
                st.flat = Some(f);
            }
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
                Variant::ThreeCapture => take(
                    cam,
                    &focus_map(&seg, &c),
                    p,
                    &mut st.exposure,
                    st.flat.as_deref(),
                )?,
                Variant::TwoCapture => prev.clone(),
            };
            (seg, c, img)
        }
    };
    let f_minus: Vec<f64> = c_sp.iter().map(|&c| (c - delta).max(lo)).collect();
    let f_plus: Vec<f64> = c_sp.iter().map(|&c| (c + delta).min(hi)).collect();
    let flat = st.flat.as_deref();
    let img_minus = take(cam, &focus_map(&seg, &f_minus), p, &mut st.exposure, flat)?;
    let img_plus = take(cam, &focus_map(&seg, &f_plus), p, &mut st.exposure, flat)?;
    let r = ((p.presmooth_px_per_d * delta).round().max(0.0) as usize).min(8);
    let b_c = box_blur(&centre_img, r);
    let b_m = box_blur(&img_minus, r);
    let b_p = box_blur(&img_plus, r);
    let s_c = scores(measure, &b_c, &centre_img, &seg, norm);
    let s_m = scores(measure, &b_m, &img_minus, &seg, norm);
    let s_p = scores(measure, &b_p, &img_plus, &seg, norm);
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
        texture,
    } = decide(&cands, last && p.refine, delta, (lo, hi));
    if it == 0 {
        // The uniform captures at lo + W/4, W/2, 3W/4.
        let foci = [f_minus[0], c_sp[0], f_plus[0]];
        st.triplet = Some(Triplet::new([b_m, b_c, b_p], foci, st.noise_sigma, r));
    }
    // Composite and per-pixel state.
    // The centre capture's focus: `c`, or for a reused composite each pixel's own.
    let reused = it > 0 && p.variant == Variant::TwoCapture;
    let mut comp = GreyImage::filled(w, h, 0.0);
    for i in 0..n {
        let l = seg.labels[i] as usize;
        let (v, f) = match choice[l] {
            1 => (img_minus.data[i], f_minus[l] as f32),
            2 => (img_plus.data[i], f_plus[l] as f32),
            _ if reused => (centre_img.data[i], st.aif_focus[i]),
            _ => (centre_img.data[i], c_sp[l] as f32),
        };
        comp.data[i] = v;
        st.aif_focus[i] = f;
        st.centre[i] = new_c[l];
    }
    let triplet = st.triplet.as_ref().expect("set in the first iteration");
    let (peak, texture_first) = triplet.peakedness(measure, &seg, &new_c, norm);
    let conf_sp: Vec<f64> = (0..seg.n_labels)
        .map(|l| peak[l] * texture[l].min(texture_first[l]))
        .collect();
    let (depth_sp, filled_sp) = fill_edge_aware(
        &seg,
        &comp,
        &new_c,
        &conf_sp,
        p.confidence_threshold,
        p.fill_sigma_rel,
    );
    let mut shown = comp.clone();
    if let Some(f) = &st.flat {
        unflatten(&mut shown, f);
    }
    if let Some(t) = &p.throughput {
        restore_throughput(&mut shown, &st.aif_focus, t);
    }
    st.history.push(IterationRecord {
        captures: cam.captures() - start,
        depth_d: paint(&seg, &depth_sp),
        all_in_focus: shown,
    });
    st.aif = Some(comp);
    st.last_seg = Some(seg);
    st.last_depth_sp = depth_sp;
    st.last_searched_sp = new_c;
    st.last_conf_sp = conf_sp;
    st.last_filled_sp = filled_sp;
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
    /// Best score over a quarter of the median best score, at most 1 ([`texture`]).
    texture: Vec<f64>,
}

/// Each label keeps the candidate with the highest score (ties keep `c`); with `refine` a label
/// whose centre won takes the parabola's vertex within `+-delta`.
fn decide(k: &Candidates, refine: bool, delta: f64, (lo, hi): (f64, f64)) -> Decision {
    let Candidates {
        s_m,
        s_c,
        s_p,
        f_minus,
        f_plus,
        c_sp,
    } = *k;
    let n_labels = c_sp.len();
    let mut choice = vec![0u8; n_labels]; // 0 centre, 1 minus, 2 plus
    let mut new_c = c_sp.to_vec();
    let mut best_score = vec![0.0f64; n_labels];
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
        best_score[l] = m.max(c).max(pl);
    }
    Decision {
        choice,
        new_c,
        texture: texture(&best_score),
    }
}

/// Each label's best score over a quarter of the median best score, at most 1: whether a region
/// has contrast of its own next to the others.
pub(super) fn texture(best: &[f64]) -> Vec<f64> {
    let mut b = best.to_vec();
    b.sort_by(f64::total_cmp);
    let median = b.get(b.len() / 2).copied().unwrap_or(0.0);
    best.iter()
        .map(|&x| (x / (0.25 * median).max(1e-30)).min(1.0))
        .collect()
}

/// Per-label focus scores of `blurred` (the capture `img` smoothed at the step's scale); with
/// `normalise`, each divided by the label's mean intensity in `img` to the measure's brightness
/// exponent.
fn scores(
    measure: &dyn FocusMeasure,
    blurred: &GreyImage,
    img: &GreyImage,
    seg: &Segmentation,
    normalise: bool,
) -> Vec<f64> {
    let mut s = measure.region_scores(blurred, seg);
    if normalise {
        let e = measure.brightness_exponent();
        for (v, m) in s.iter_mut().zip(mean_per_label(seg, &img.data)) {
            *v /= m.max(1e-6).powi(e);
        }
    }
    s
}

/// Flat-field factor per pixel: the image's mean over its local mean in a box of twice the
/// superpixel spacing `sqrt(pixels / n_segments)`. Every capture is multiplied by it (one field
/// for all), so a smooth fixed fall-off of brightness (vignetting, the scene's own shading) adds
/// no gradient of its own to the focus measure; at the field's corners such a gradient
/// otherwise outweighs a defocused texture's and decides weakly textured superpixels.
fn flat_field(img: &GreyImage, n_segments: usize) -> Vec<f32> {
    let n = img.data.len().max(1);
    let r = (2.0 * (n as f64 / n_segments.max(1) as f64).sqrt()).round() as usize;
    let local = box_blur(img, r.max(1));
    let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    local
        .data
        .iter()
        .map(|&m| (mean / (m as f64).max(1e-6)) as f32)
        .collect()
}

/// Undo [`flat_field`]'s factor on a composite.
fn unflatten(img: &mut GreyImage, f: &[f32]) {
    img.data
        .iter_mut()
        .zip(f)
        .for_each(|(v, k)| *v /= k.max(1e-12));
}

/// Multiply every pixel of `img` by the throughput at its capture's focus (`focus`): the
/// composite back at the brightness the camera recorded.
fn restore_throughput(img: &mut GreyImage, focus: &[f32], t: &super::ThroughputCorrection) {
    for (v, &f) in img.data.iter_mut().zip(focus) {
        *v = (*v as f64 * t.at(f as f64)) as f32;
    }
}
