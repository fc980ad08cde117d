//! The update rules ([`PdafLoop::apply`]): per region, the step `d / g` from its own estimate
//! or its coarse parent's, clamped, halved on an oscillation, flagged; unconfident regions
//! filled from their confident neighbours (or keeping their own step behind the fill guard),
//! those no confident region reaches moved by the whole image's estimate or set to the median;
//! then the focal surfaces written into the focus map. And the fallback when nothing was
//! measurable: the no-texture probe of untried uniform foci ([`TextureProbe`]).

use super::geometry::{RegionGeometry, ROW_BLOCK};
use super::parents::{Fallback, COARSE_MIN_STEP_D};
use super::quadrants::Quadrants;
use super::surface::{focal_planes, surfaces, write_surfaces};
use super::{flags, DisparityGain, PdafLoop, PdafParams};
use crate::disparity::RegionDisparity;
use crate::error::Result;
use crate::image::GreyImage;
use crate::superpixel::{for_runs, Segmentation};
use rayon::prelude::*;

/// Reversals smaller than this are noise, not oscillation (below the 0.05 D accuracy aim),
/// dioptres.
const OSCILLATION_FLOOR_D: f64 = 0.02;

/// What [`PdafLoop::apply`] returns.
pub(super) struct Applied {
    /// Confidence per region.
    pub(super) confidence: Vec<f32>,
    /// Flag bits per region ([`flags`]).
    pub(super) flags: Vec<u8>,
    /// RMS update over the confident and the globally moved regions' pixels, dioptres.
    pub(super) rms_update_d: f64,
    /// Share of the pixels in those regions.
    pub(super) confident_fraction: f64,
}

/// The no-texture probe ([`PdafLoop::probe_untried_focus`]): the uniform foci captured so far
/// (every uniform map [`PdafLoop::apply`] sees), and the start focus it returns to.
pub(super) struct TextureProbe {
    pub(super) tried: Vec<f64>,
    pub(super) start_d: f64,
}

impl TextureProbe {
    pub(super) fn new(start_d: f64) -> Self {
        Self {
            tried: Vec::new(),
            start_d,
        }
    }
}

impl PdafLoop {
    /// Region estimates -> new focus map: confidence and flags per region, rms update and
    /// confident share ([`Applied`]). The per-pixel passes run over row blocks in parallel.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn apply(
        &mut self,
        seg: &Segmentation,
        geo: &RegionGeometry,
        est: &[RegionDisparity],
        fallback: Option<&Fallback>,
        global: &mut dyn FnMut() -> Result<Option<RegionDisparity>>,
        image: &GreyImage,
        quadrants: Option<&(Quadrants, Vec<RegionDisparity>)>,
    ) -> Result<Applied> {
        let p = &self.params;
        let n = seg.n_labels;
        let (lo, hi) = self.range;
        // Per region: sum of the focus, of the previous update, saturated pixels, and the focus
        // map's range (a uniform map is a focus tried, for the probes).
        let (sum_f, sum_prev, sat, (fmin, fmax)) = region_sums(
            seg,
            &self.focus_d.data,
            &self.prev_update,
            image,
            p.saturation_level,
        );
        let uniform = fmax - fmin < 1e-6;
        if uniform {
            self.texture.tried.push(fmin as f64);
        }
        let cnt = &geo.n_px;
        let cur: Vec<f64> = (0..n).map(|r| sum_f[r] / cnt[r].max(1) as f64).collect();
        let sums = (&sum_f[..], &sum_prev[..], &sat[..]);
        let (mut fl, conf, newf) =
            region_steps(p, &self.gain, (lo, hi), est, fallback, sums, cnt, &cur);
        let (mut filled, mut moved_globally) =
            fill_from_neighbours(p, geo, uniform, &cur, &conf, &newf, &mut fl);
        fill_orphans(
            p,
            &self.gain,
            (lo, hi),
            (&cur, &conf, &newf),
            &mut filled,
            &mut moved_globally,
            &mut fl,
            global,
        )?;
        let planes = focal_planes(p, &self.gain, geo, &conf, &newf, &filled, quadrants);
        let surf = surfaces(
            p,
            (lo, hi),
            geo,
            &planes,
            &cur,
            &conf,
            &newf,
            &filled,
            &moved_globally,
        );
        // The RMS update counts the confident and the globally moved regions.
        let (mut sq, mut nconf) = (0.0f64, 0usize);
        for l in 0..n {
            if conf[l] >= p.confidence_threshold {
                sq += (newf[l] - cur[l]).powi(2) * geo.n_px[l] as f64;
                nconf += geo.n_px[l];
            } else if moved_globally[l] {
                sq += (filled[l] - cur[l]).powi(2) * geo.n_px[l] as f64;
                nconf += geo.n_px[l];
            }
        }
        let conf32: Vec<f32> = conf.iter().map(|&c| c as f32).collect();
        write_surfaces(&mut self.focus_d.data, &mut self.prev_update, seg, &surf);
        let rms = if nconf > 0 {
            (sq / nconf as f64).sqrt()
        } else {
            f64::NAN
        };
        Ok(Applied {
            confidence: conf32,
            flags: fl,
            rms_update_d: rms,
            confident_fraction: nconf as f64 / seg.labels.len().max(1) as f64,
        })
    }

    /// Nothing measurable: probe the next untried uniform focus (the centre of the range, then
    /// the quarter points, [`TextureProbe`]) with the regions forgotten, and flag the step
    /// beyond the linear range; when none is left, return to the start focus (the run then
    /// reports no texture). Returns whether the next capture is a probe.
    pub(super) fn probe_untried_focus(&mut self, out: &mut Applied) -> bool {
        let (lo, hi) = self.range;
        let wr = hi - lo;
        let probe = [0.5, 0.25, 0.75].iter().map(|t| lo + t * wr).find(|f| {
            self.texture
                .tried
                .iter()
                .all(|t| (t - f).abs() > wr / 8.0 - 1e-9)
        });
        let target = probe.unwrap_or(self.texture.start_d);
        let old = self.focus_d.mean();
        self.focus_d
            .data
            .iter_mut()
            .for_each(|v| *v = target as f32);
        self.prev_update.iter_mut().for_each(|v| *v = 0.0);
        self.regions.reset();
        if probe.is_some() {
            out.rms_update_d = (target - old).abs();
            out.flags
                .iter_mut()
                .for_each(|f| *f |= flags::BEYOND_LINEAR);
        }
        probe.is_some()
    }
}

/// Per region of `seg`: the sums of `focus` and of `prev_update` over its pixels and its count
/// of pixels of `image` at or above `sat_level`; and the least and largest focus of the map.
fn region_sums(
    seg: &Segmentation,
    focus: &[f32],
    prev_update: &[f32],
    image: &GreyImage,
    sat_level: f64,
) -> (Vec<f64>, Vec<f64>, Vec<usize>, (f32, f32)) {
    let n = seg.n_labels;
    let w = seg.width;
    let block = w * ROW_BLOCK;
    seg.labels
        .par_chunks(block)
        .zip(focus.par_chunks(block))
        .zip(prev_update.par_chunks(block))
        .zip(image.data.par_chunks(block))
        .map(|(((labs, fd), pu), im)| {
            let mut sf = vec![0.0f64; n];
            let mut sp = vec![0.0f64; n];
            let mut st = vec![0usize; n];
            let (mut mn, mut mx) = (f32::MAX, f32::MIN);
            // Label runs per row: each run's sums in registers, then added to its label's.
            for_runs(labs, |l, i0, i1| {
                let (f, u, v) = (&fd[i0..i1], &pu[i0..i1], &im[i0..i1]);
                sf[l] += crate::image::sum_lanes(f);
                sp[l] += crate::image::sum_lanes(u);
                st[l] += v.iter().filter(|&&v| v as f64 >= sat_level).count();
                let (a, b) = crate::image::min_max_lanes(f);
                mn = mn.min(a);
                mx = mx.max(b);
            });
            (sf, sp, st, (mn, mx))
        })
        .reduce(
            || (vec![0.0; n], vec![0.0; n], vec![0; n], (f32::MAX, f32::MIN)),
            |mut x, y| {
                x.0.iter_mut().zip(&y.0).for_each(|(a, b)| *a += b);
                x.1.iter_mut().zip(&y.1).for_each(|(a, b)| *a += b);
                x.2.iter_mut().zip(&y.2).for_each(|(a, b)| *a += b);
                x.3 = (x.3 .0.min(y.3 .0), x.3 .1.max(y.3 .1));
                x
            },
        )
}

/// Per region: its step from its estimate `est` (or its coarse parent's, when it is
/// unconfident and the parent is confident and far enough from focus), saturation-weighted,
/// clamped to `max_step_d`, halved when it reverses the previous update without shrinking to
/// half of it. `sums`: the region sums of the focus, the previous update and the saturated
/// pixels; `cnt`: pixels per region; `cur`: the mean focus per region. Returns the flags, the
/// confidence and the new focus (clamped to the range) per region.
#[allow(clippy::too_many_arguments)]
fn region_steps(
    p: &PdafParams,
    gain: &DisparityGain,
    (lo, hi): (f64, f64),
    est: &[RegionDisparity],
    fallback: Option<&Fallback>,
    (sum_f, sum_prev, sat): (&[f64], &[f64], &[usize]),
    cnt: &[usize],
    cur: &[f64],
) -> (Vec<u8>, Vec<f64>, Vec<f64>) {
    let n = cur.len();
    let mut fl = vec![0u8; n];
    let mut conf = vec![0.0f64; n];
    let mut newf = vec![0.0f64; n];
    // A parent's focus: the pixel-weighted mean over the regions mapped to it.
    let parent_focus: Vec<f64> = fallback.map_or_else(Vec::new, |fb| {
        let mut sf = vec![0.0f64; fb.est.len()];
        let mut sc = vec![0usize; fb.est.len()];
        for r in 0..n {
            let q = fb.parent_of[r] as usize;
            sf[q] += sum_f[r];
            sc[q] += cnt[r];
        }
        sf.iter()
            .zip(&sc)
            .map(|(f, &c)| f / c.max(1) as f64)
            .collect()
    });
    for r in 0..n {
        let c = cnt[r].max(1) as f64;
        let mut f_r = cur[r];
        let mut e = &est[r];
        let mut cf = e.confidence;
        let sat_share = sat[r] as f64 / c;
        if sat_share > p.saturated_fraction {
            fl[r] |= flags::SATURATED;
            cf *= (1.0 - sat_share).powi(2);
        }
        if let (true, Some(fb)) = (cf < p.confidence_threshold, fallback) {
            let q = fb.parent_of[r] as usize;
            let gq = gain.px_per_d_at_focus(parent_focus[q]);
            let big = gq > 0.0 && (fb.est[q].disparity_px / gq).abs() >= COARSE_MIN_STEP_D;
            if fb.est[q].confidence >= p.confidence_threshold && big {
                // The parent's disparity measures its defocus from its own mean focus.
                e = &fb.est[q];
                f_r = parent_focus[q];
                fl[r] |= flags::COARSE;
            }
        }
        let g = gain.px_per_d_at_focus(f_r);
        let mut delta = if g > 0.0 { e.disparity_px / g } else { 0.0 };
        if e.at_limit || delta.abs() > p.max_step_d {
            fl[r] |= flags::BEYOND_LINEAR;
            delta = delta.clamp(-p.max_step_d, p.max_step_d);
        }
        let prev = sum_prev[r] / c;
        if prev * delta < 0.0
            && delta.abs() > 0.5 * prev.abs()
            && delta.abs() > p.tolerance_d.max(OSCILLATION_FLOOR_D)
        {
            fl[r] |= flags::OSCILLATING;
            delta *= 0.5;
        }
        if cf < p.confidence_threshold && fl[r] & flags::COARSE == 0 {
            fl[r] |= flags::LOW_TEXTURE;
        }
        conf[r] = cf;
        newf[r] = (f_r + delta).clamp(lo, hi);
    }
    (fl, conf, newf)
}

/// Unconfident regions filled from their confident neighbours
/// ([`crate::cdaf::fill_low_confidence_adjacent`]), except coarse-fallback regions and, under
/// a uniform focus, those behind the fill guard, which keep their own step (flag
/// [`flags::OWN_STEP`]). Returns the filled focus per region and which regions moved by their
/// own (or their parent's) step.
fn fill_from_neighbours(
    p: &PdafParams,
    geo: &RegionGeometry,
    uniform: bool,
    cur: &[f64],
    conf: &[f64],
    newf: &[f64],
    fl: &mut [u8],
) -> (Vec<f64>, Vec<bool>) {
    let n = newf.len();
    let mut filled =
        crate::cdaf::fill_low_confidence_adjacent(&geo.adj, newf, conf, p.confidence_threshold);
    // Coarse-fallback regions keep their parent's step; they neither fill nor tilt others
    // (their estimate spans more than themselves).
    let mut moved_globally: Vec<bool> = (0..n).map(|r| fl[r] & flags::COARSE != 0).collect();
    // Under a uniform focus, an unconfident region whose own step and fill are far apart
    // (opposite signs, or one far beyond the other) is filled from across a depth edge: it
    // keeps its own step, as a coarse-fallback region keeps its parent's
    // ([`PdafParams::edge_fill_guard_d`]).
    if uniform && p.edge_fill_guard_d > 0.0 {
        for r in 0..n {
            let own = newf[r] - cur[r];
            if conf[r] < p.confidence_threshold
                && fl[r] & flags::COARSE == 0
                && own.abs() >= p.edge_fill_guard_d
                && (newf[r] - filled[r]).abs() >= p.edge_fill_guard_d
            {
                moved_globally[r] = true;
                fl[r] |= flags::OWN_STEP;
            }
        }
    }
    for r in 0..n {
        if moved_globally[r] {
            filled[r] = newf[r];
        }
    }
    (filled, moved_globally)
}

/// The orphans: regions neither confident, nor filled, nor moved by their own step (flag
/// [`flags::BEYOND_LINEAR`] when the whole image's estimate moves them).
/// `(cur, conf, newf)`: the mean focus, confidence and new focus per region; `global`: the
/// whole image's estimate, evaluated only when some region is an orphan.
#[allow(clippy::too_many_arguments)]
fn fill_orphans(
    p: &PdafParams,
    gain: &DisparityGain,
    (lo, hi): (f64, f64),
    (cur, conf, newf): (&[f64], &[f64], &[f64]),
    filled: &mut [f64],
    moved_globally: &mut [bool],
    fl: &mut [u8],
    global: &mut dyn FnMut() -> Result<Option<RegionDisparity>>,
) -> Result<()> {
    let n = newf.len();
    // Regions no confident region reaches move by the whole image's disparity when it is
    // confident, else take the median of the confident regions: a region left far from its
    // neighbours' focus would see the focus-map step at its border, the same in both views,
    // as a zero-disparity feature and stay stuck.
    let mut confident: Vec<f64> = (0..n)
        .filter(|&r| conf[r] >= p.confidence_threshold)
        .map(|r| newf[r])
        .collect();
    confident.sort_by(|a, b| a.total_cmp(b));
    let orphan: Vec<bool> = (0..n)
        .map(|r| !(conf[r] >= p.confidence_threshold || filled[r] != newf[r] || moved_globally[r]))
        .collect();
    let global = if orphan.contains(&true) {
        global()?
    } else {
        None
    };
    for r in 0..n {
        if !orphan[r] {
            continue;
        }
        if let Some(g) = &global {
            let g_r = gain.px_per_d_at_focus(cur[r]);
            if g_r > 0.0 {
                let delta = (g.disparity_px / g_r).clamp(-p.max_step_d, p.max_step_d);
                filled[r] = (cur[r] + delta).clamp(lo, hi);
                moved_globally[r] = true;
                fl[r] |= flags::BEYOND_LINEAR;
                continue;
            }
        }
        if !confident.is_empty() {
            filled[r] = confident[(confident.len() - 1) / 2];
        }
    }
    Ok(())
}
