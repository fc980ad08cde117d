//! Signed horizontal disparity between the dual-pixel views, one estimate per region.
//!
//! # Convention (checked against the simulator in `tests`)
//! The disparity `d` (sensor pixels) is the horizontal shift of the **right** view (half pupil
//! `x > 0`) relative to the **left** one: `right(x + d, y) ~ left(x, y)`. A point at depth `D`
//! under focus `F` is spread by the half-pupil kernels whose centroids sit at
//! `+-g_half * (D - F)`, so `d = g (D - F)` with `g > 0` (px per dioptre,
//! [`crate::pdaf::DisparityGain`]): positive disparity means the object is nearer (more
//! dioptres) than the focus.
//!
//! # Cost
//! Both estimators minimise the same per-region cost over integer shifts `d`:
//! `C_r(d) = mean over pixels p of region r with x + d inside the image of (L(p) - R(p + d))^2
//! + prior(d)`. The prior `16 * 2 sigma^2 * (d / max_disparity)^2 / sqrt(n)` (sigma: noise of
//! one view) is, at the search limit, about 11 times the noise fluctuation `2 sqrt(2) sigma^2 /
//! sqrt(n)` of a mean cost over `n` pixels: it pulls a
//! region without texture towards zero instead of letting the noise pick a random shift, and is
//! negligible against the cost curvature of real texture (which grows with `n`, not
//! `sqrt(n)`). The integer minimum is refined by a parabola through its neighbours.
//!
//! # Confidence
//! From the cost curve around the integer minimum `d0`, at spans `k = 1, 2, 4, 8, 16` px: the
//! curvature `a_k = (C(d0-k) + C(d0+k) - 2 C(d0)) / (2 k^2)` is kept where the dip `a_k k^2`
//! exceeds 8 times the noise of a cost difference (3 times let pure noise through) (`nu0 = 2.4 sigma^2 / sqrt(n)`); the vertex
//! precision at that span is `nu / (2 sqrt(2) a_k k)` with `nu^2 = nu0^2 + 8 sigma^2 a_k k^2 / n`,
//! and `sigma_px` is the best span's. Wide spans keep blurred (defocused) texture, whose
//! pixel-scale gradients are below the noise, usable. Confidence is
//! `1 / (1 + (sigma_px / sigma_ref)^2)` (`sigma_ref` = 0.25 px), halved on the search limit. A
//! textureless region has no significant dip: confidence 0, and the prior keeps its value
//! near 0. `match_ratio = C(d0) / (2 sigma^2)` is near 1 when the views differ by a shift plus
//! noise.
//!
//! # Focus seams
//! Under a focus map a pixel's views are its own focus's blur of the light arriving there
//! (the SLM is conjugate to the sensor), so `right(x + d) ~ left(x)` holds only while `x + d`
//! sits under the same focus as `x`. Across a step of the map (a *seam*, where the focus of
//! row neighbours differs by more than [`FocusSeams::step_d`]) the partner is another blur:
//! a region far from its focus, blurred wider than itself, then reads its sharp neighbour's
//! texture across the seam as a cost rise, a confident disparity it did not measure.
//! With [`FocusSeams`] the cost of a shift counts only pixels whose partner lies between the
//! same two seams of its row, and a shift that keeps fewer than [`FocusSeams::min_share`] of
//! the pixels the image borders alone would leave it is not evaluated (as a shift past the
//! search limit). Under a uniform focus there is no seam and the estimate is the plain one,
//! bit for bit (tested). Cost: with seams at most region borders the estimate takes about
//! 1.2x as long (`docs/notes/pdaf-real-time.md`); what they gain at depth edges is in
//! `docs/notes/pdaf-focus-seams.md`. The pyramid maps the full-resolution seams to each
//! level: a level pixel lies in the span holding its block's centre sample.
//!
//! # Estimators
//! * [`brute_force::BruteForce`]: every integer shift in `[-max, max]` at full resolution, a
//!   plain per-pixel loop (the slow twin).
//! * [`pyramid::Pyramid`]: coarse-to-fine over a 2x2-mean pyramid: exhaustive at the coarsest
//!   level, then `+-3` px around twice the previous estimate at each finer level (and, at full
//!   resolution, also around 0; the lower cost wins); row runs of
//!   one label are accumulated with vectorisable inner loops, rows in parallel.

pub mod brute_force;
pub mod pyramid;

pub use brute_force::BruteForce;
pub use pyramid::Pyramid;

use crate::error::{out_of_range, Result};
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// Settings shared by the estimators.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DisparityParams {
    /// Largest |disparity| searched, full-resolution pixels.
    pub max_disparity_px: usize,
    /// Noise standard deviation of one view (image units); `None` estimates it (Immerkaer).
    pub noise_sigma: Option<f64>,
    /// Floor on the noise used in the prior and the confidence (quantisation, model error).
    pub sigma_floor: f64,
    /// Disparity precision at which the confidence is 1/2, pixels.
    pub sigma_ref_px: f64,
    /// Weight of the zero-disparity prior (0 disables it).
    pub prior: f64,
}

impl Default for DisparityParams {
    fn default() -> Self {
        Self {
            max_disparity_px: 64,
            noise_sigma: None,
            sigma_floor: 1e-3,
            sigma_ref_px: 0.25,
            prior: 1.0,
        }
    }
}

/// One region's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RegionDisparity {
    /// Shift of the right view relative to the left, pixels.
    pub disparity_px: f64,
    /// In [0, 1]; falls at low texture.
    pub confidence: f64,
    /// Predicted 1-sigma error of `disparity_px` from noise, pixels (infinite without texture).
    pub sigma_px: f64,
    /// Residual cost at the minimum over the pure-noise cost `2 sigma^2`.
    pub match_ratio: f64,
    /// The integer minimum lies on the search limit.
    pub at_limit: bool,
    /// Pixels of the region.
    pub n_px: usize,
}

/// The focus map the views were captured under, and where its seams cut the cost's support
/// (see the module docs, "Focus seams").
#[derive(Debug, Clone, Copy)]
pub struct FocusSeams<'a> {
    /// Focus per pixel, dioptres, the views' size.
    pub focus_d: &'a GreyImage,
    /// A focus step between row neighbours above this is a seam, dioptres (> 0).
    pub step_d: f32,
    /// A shift whose pixels with a partner between the same seams are fewer than this share of
    /// those with a partner inside the image is not evaluated, in [0, 1].
    pub min_share: f64,
}

/// The seams of every row of a focus map: each `x` in `1..w` with `|f[x] - f[x - 1]| > step`;
/// row `y`'s are `cuts[start[y]..start[y + 1]]`, increasing.
pub(crate) struct RowSeams {
    cuts: Vec<u32>,
    start: Vec<usize>,
}

impl RowSeams {
    /// The seams of `focus` (rows in parallel blocks).
    pub(crate) fn of(focus: &GreyImage, step: f32) -> Self {
        use rayon::prelude::*;
        let (w, h) = focus.size();
        let block = 64usize;
        let parts: Vec<(Vec<u32>, Vec<usize>)> = focus.data[..w * h]
            .par_chunks((w * block).max(1))
            .map(|blk| {
                let (mut cuts, mut start) = (Vec::new(), Vec::with_capacity(block));
                for row in blk.chunks(w.max(1)) {
                    start.push(cuts.len());
                    for (x, pair) in row.windows(2).enumerate() {
                        if (pair[1] - pair[0]).abs() > step {
                            cuts.push(x as u32 + 1);
                        }
                    }
                }
                (cuts, start)
            })
            .collect();
        let mut cuts = Vec::new();
        let mut start = Vec::with_capacity(h + 1);
        for (c, st) in parts {
            let base = cuts.len();
            start.extend(st.iter().map(|s| s + base));
            cuts.extend_from_slice(&c);
        }
        start.push(cuts.len());
        Self { cuts, start }
    }

    /// Row `y`'s seams.
    pub(crate) fn row(&self, y: usize) -> &[u32] {
        &self.cuts[self.start[y]..self.start[y + 1]]
    }

    /// No seam anywhere.
    pub(crate) fn is_empty(&self) -> bool {
        self.cuts.is_empty()
    }
}

/// Zeroes every (region, shift) count below `min_share` of the count the image borders alone
/// leave (`img`, same layout), so that shift reads as not evaluated.
pub(crate) fn drop_thin_support(cnt: &mut [u32], img: &[u32], min_share: f64) {
    for (c, &i) in cnt.iter_mut().zip(img) {
        if (*c as f64) < min_share * i as f64 {
            *c = 0;
        }
    }
}

/// `near_px` must hold one value per region, finite.
pub(crate) fn check_near(regions: &Segmentation, near_px: &[f64]) -> Result<()> {
    if near_px.len() != regions.n_labels {
        return Err(crate::AfError::SizeMismatch {
            what: "disparity hints (near_px) vs regions".into(),
            expected: format!("{} values", regions.n_labels),
            got: format!("{} values", near_px.len()),
        });
    }
    if let Some(d) = near_px.iter().find(|d| !d.is_finite()) {
        return Err(crate::error::out_of_range(
            "near_px",
            "finite disparities",
            d,
        ));
    }
    Ok(())
}

/// A disparity estimator: per-region horizontal disparity and confidence.
pub trait DisparityEstimator: Send + Sync {
    /// Short name (`brute-force`, `pyramid`).
    fn name(&self) -> &'static str;

    /// Estimate every region's disparity between `left` and `right` (same size as `regions`),
    /// each pixel compared only with partners between the same focus seams when `seams` is
    /// given.
    ///
    /// Errors: [`crate::AfError::SizeMismatch`] for views, labels or focus map of different
    /// sizes, [`crate::AfError::OutOfRange`] for a zero search range or a seam step or share
    /// out of range.
    fn estimate_with(
        &self,
        left: &GreyImage,
        right: &GreyImage,
        regions: &Segmentation,
        seams: Option<&FocusSeams>,
        p: &DisparityParams,
    ) -> Result<Vec<RegionDisparity>>;

    /// [`DisparityEstimator::estimate_with`] when each region's disparity is known to lie near
    /// `near_px[r]` (px; a coarser region's estimate): a fast estimator may search only around
    /// it (a local minimum near it, not the global one). The default is the full estimate.
    ///
    /// Errors: those of [`DisparityEstimator::estimate_with`], and
    /// [`crate::AfError::SizeMismatch`] when `near_px` is not one value per region.
    fn estimate_near(
        &self,
        left: &GreyImage,
        right: &GreyImage,
        regions: &Segmentation,
        seams: Option<&FocusSeams>,
        near_px: &[f64],
        p: &DisparityParams,
    ) -> Result<Vec<RegionDisparity>> {
        check_near(regions, near_px)?;
        self.estimate_with(left, right, regions, seams, p)
    }

    /// [`DisparityEstimator::estimate_with`] without seams (every partner inside the image).
    fn estimate(
        &self,
        left: &GreyImage,
        right: &GreyImage,
        regions: &Segmentation,
        p: &DisparityParams,
    ) -> Result<Vec<RegionDisparity>> {
        self.estimate_with(left, right, regions, None, p)
    }
}

/// The estimators by name.
pub const NAMES: [&str; 2] = ["pyramid", "brute-force"];

/// An estimator by name (see [`NAMES`]).
pub fn by_name(name: &str) -> Result<Box<dyn DisparityEstimator>> {
    match name {
        "pyramid" => Ok(Box::new(Pyramid)),
        "brute-force" => Ok(Box::new(BruteForce)),
        _ => Err(out_of_range(
            "disparity estimator",
            format!("one of {NAMES:?}"),
            name,
        )),
    }
}

pub(crate) fn check_inputs(
    left: &GreyImage,
    right: &GreyImage,
    regions: &Segmentation,
    p: &DisparityParams,
) -> Result<()> {
    left.check_same_size(right, "right view vs left view")?;
    if (regions.width, regions.height) != left.size() || regions.labels.len() != left.data.len() {
        return Err(crate::AfError::SizeMismatch {
            what: "region labels vs dual-pixel views".into(),
            expected: format!("{}x{}", left.width, left.height),
            got: format!("{}x{}", regions.width, regions.height),
        });
    }
    if p.max_disparity_px == 0 {
        return Err(out_of_range("max_disparity_px", ">= 1", 0));
    }
    Ok(())
}

/// [`check_inputs`] and the seams' focus map size and settings.
pub(crate) fn check_seams(left: &GreyImage, seams: Option<&FocusSeams>) -> Result<()> {
    if let Some(s) = seams {
        left.check_same_size(s.focus_d, "focus map vs dual-pixel views")?;
        if s.step_d.is_nan() || s.step_d <= 0.0 {
            return Err(out_of_range("seam step_d", "> 0 dioptres", s.step_d));
        }
        if !(0.0..=1.0).contains(&s.min_share) {
            return Err(out_of_range("seam min_share", "in [0, 1]", s.min_share));
        }
    }
    Ok(())
}

/// The noise level the estimators use: given, or estimated from the left view, floored.
pub fn noise_sigma(left: &GreyImage, p: &DisparityParams) -> f64 {
    p.noise_sigma
        .unwrap_or_else(|| crate::cdaf::estimate_noise_sigma(left))
        .max(p.sigma_floor)
}

/// The zero-disparity prior added to a mean cost (see the module docs); `d` and `max` in the
/// pixels of the level, `sigma` the level's noise.
#[inline]
pub(crate) fn prior(d: f64, max: f64, sigma: f64, n: usize, weight: f64) -> f64 {
    if n == 0 {
        return 0.0;
    }
    weight * 32.0 * sigma * sigma * (d / max) * (d / max) / (n as f64).sqrt()
}

/// Offsets from the integer minimum at which the confidence reads the cost curve.
pub(crate) const SPAN_OFFSETS: [i64; 6] = [-16, -8, -4, 4, 8, 16];

/// Sub-pixel refinement and confidence around the integer minimum `d0`.
///
/// `c` = penalised costs at `d0 - 1, d0, d0 + 1` (`None` outside the search range) for the
/// parabola; `raw(d)` = the unpenalised mean cost at shift `d` (at least for `d0 + -16..=16`
/// in the steps of [`SPAN_OFFSETS`] and `+-1, +-2`), `sigma` the noise, `n_px` the region size.
pub(crate) fn finish(
    d0: i64,
    c: [Option<f64>; 3],
    raw: impl Fn(i64) -> Option<f64>,
    sigma: f64,
    max: i64,
    n_px: usize,
    p: &DisparityParams,
) -> RegionDisparity {
    let mut delta = 0.0;
    if let [Some(a), Some(b), Some(cc)] = c {
        let den = a + cc - 2.0 * b;
        if den > 0.0 {
            delta = (0.5 * (a - cc) / den).clamp(-0.5, 0.5);
        }
    }
    let at_limit = d0.abs() >= max;
    let s2 = sigma * sigma;
    let n = n_px.max(1) as f64;
    let mut sigma_px = f64::INFINITY;
    let c0 = raw(d0);
    if let Some(c0) = c0 {
        for k in [1i64, 2, 4, 8, 16] {
            let (Some(cm), Some(cp)) = (raw(d0 - k), raw(d0 + k)) else {
                continue;
            };
            let kf = k as f64;
            let a = (cm + cp - 2.0 * c0) / (2.0 * kf * kf);
            // Noise of a cost difference: the cross term of the two views' noise, and the
            // texture-noise term (both of a mean over n pixels).
            let nu0 = 2.4 * s2 / n.sqrt();
            if a * kf * kf <= 8.0 * nu0 {
                continue; // the dip is not significant at this span
            }
            let nu = ((nu0 * nu0) + 8.0 * s2 * a * kf * kf / n).sqrt();
            sigma_px = sigma_px.min(nu / (2.0 * std::f64::consts::SQRT_2 * a * kf));
        }
    }
    let mut confidence = 1.0 / (1.0 + (sigma_px / p.sigma_ref_px).powi(2));
    if at_limit {
        confidence *= 0.5;
    }
    RegionDisparity {
        disparity_px: d0 as f64 + delta,
        confidence,
        sigma_px,
        match_ratio: c0.unwrap_or(0.0) / (2.0 * s2),
        at_limit,
        n_px,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenes;

    /// Blocks of `bw x bh` as regions.
    pub(crate) fn grid(w: usize, h: usize, bw: usize, bh: usize) -> Segmentation {
        let nx = w.div_ceil(bw);
        let labels = (0..w * h)
            .map(|i| ((i / w) / bh * nx + (i % w) / bw) as u32)
            .collect();
        Segmentation {
            width: w,
            height: h,
            labels,
            n_labels: nx * h.div_ceil(bh),
        }
    }

    /// Integer-shifted pair: right(x + d) = left(x), edges replicated.
    pub(crate) fn shifted_pair(
        tex: &GreyImage,
        seg: &Segmentation,
        d: &[i64],
    ) -> (GreyImage, GreyImage) {
        let (w, h) = tex.size();
        let left = tex.clone();
        let right = GreyImage::from_fn(w, h, |x, y| {
            let di = d[seg.labels[y * w + x] as usize];
            let xs = (x as i64 - di).clamp(0, w as i64 - 1) as usize;
            tex.get(xs, y)
        });
        (left, right)
    }

    #[test]
    fn lane_ssd_matches_the_sequential_sum() {
        // The fast estimator's portable 8-lane f32 sum, and its AVX2 and AVX-512 kernels where
        // the CPU has them, against a sequential f64 sum on every run length up to 300 (every
        // tail included), fixed seed.
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 40) as f32 / (1u64 << 24) as f32
        };
        let a: Vec<f32> = (0..300).map(|_| next()).collect();
        let b: Vec<f32> = (0..300).map(|_| next()).collect();
        for n in 0..=300 {
            let naive: f64 = (0..n).map(|i| ((a[i] - b[i]) as f64).powi(2)).sum();
            let mut fast_sums = vec![pyramid::ssd_lanes(&a[..n], &b[..n])];
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                // SAFETY: the CPU supports AVX2 and FMA (checked).
                fast_sums.push(unsafe { pyramid::ssd_avx2(&a[..n], &b[..n]) });
            }
            #[cfg(target_arch = "x86_64")]
            if std::arch::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F (checked).
                fast_sums.push(unsafe { pyramid::ssd_avx512(&a[..n], &b[..n]) });
            }
            for fast in fast_sums {
                let fast = fast as f64;
                assert!(
                    (fast - naive).abs() <= 1e-5 * naive.max(1e-3),
                    "n {n}: {fast} vs {naive}"
                );
            }
        }
    }

    #[test]
    fn multi_shift_ssd_is_bit_identical_to_one_shift_at_a_time() {
        // The AVX-512 kernel that loads a run once for 3, 6, 7 or 8 shifts (and the per-shift
        // fallback for other counts) against the single-shift kernel, on every run length up
        // to 200 and shifts spread over a 40-px row margin, fixed seed.
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f") {
            let mut state = 777u64;
            let mut next = || {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                state >> 33
            };
            let row: Vec<f32> = (0..260).map(|_| (next() % 4096) as f32 / 4096.0).collect();
            let a: Vec<f32> = (0..200).map(|_| (next() % 4096) as f32 / 4096.0).collect();
            for n in 0..=200 {
                for nk in [1usize, 3, 5, 6, 7, 8] {
                    let starts: Vec<usize> = (0..nk).map(|_| (next() % 61) as usize).collect();
                    let mut out = vec![f32::NAN; nk];
                    // SAFETY: AVX-512F checked; every start + n <= 60 + 200 = row.len().
                    unsafe { pyramid::ssd_multi_avx512(&a[..n], &row, &starts, &mut out) };
                    for (k, &s) in starts.iter().enumerate() {
                        // SAFETY: AVX-512F checked.
                        let one = unsafe { pyramid::ssd_avx512(&a[..n], &row[s..s + n]) };
                        assert_eq!(out[k].to_bits(), one.to_bits(), "n {n} nk {nk} k {k}");
                    }
                }
            }
        }
    }

    /// 160x96 texture in 40x48 blocks shifted by `(i * 7 % 23) - 11` px, noiseless, +-16 px:
    /// views, regions, shifts, settings.
    fn integer_shift_case() -> (
        GreyImage,
        GreyImage,
        Segmentation,
        Vec<i64>,
        DisparityParams,
    ) {
        let (w, h) = (160, 96);
        let tex = scenes::texture(w, h, 3);
        let seg = grid(w, h, 40, 48);
        let shifts: Vec<i64> = (0..seg.n_labels as i64)
            .map(|i| (i * 7 % 23) - 11)
            .collect();
        let (l, r) = shifted_pair(&tex, &seg, &shifts);
        let p = DisparityParams {
            max_disparity_px: 16,
            noise_sigma: Some(0.0),
            ..Default::default()
        };
        (l, r, seg, shifts, p)
    }

    #[test]
    fn brute_force_and_pyramid_agree_on_integer_shifts() {
        let (l, r, seg, shifts, p) = integer_shift_case();
        let bf = BruteForce.estimate(&l, &r, &seg, &p).unwrap();
        let py = Pyramid.estimate(&l, &r, &seg, &p).unwrap();
        for (i, (&s, (a, b))) in shifts.iter().zip(bf.iter().zip(&py)).enumerate() {
            assert!(
                (a.disparity_px - s as f64).abs() < 0.15,
                "region {i}: brute force {} vs true {s}",
                a.disparity_px
            );
            assert!(
                (a.disparity_px - b.disparity_px).abs() < 1e-6,
                "region {i}: brute force {} vs pyramid {}",
                a.disparity_px,
                b.disparity_px
            );
            assert!(a.confidence > 0.9 && (a.confidence - b.confidence).abs() < 1e-6);
        }
    }

    #[test]
    fn a_search_near_a_hint_agrees_with_the_exhaustive_one() {
        // `estimate_near` from hints up to 2.4 px off the true shift (the pyramid searches
        // level 0 around them alone) against the exhaustive search, which ignores the hints;
        // also through focus seams. Hints of the wrong count are refused.
        let (l, r, seg, shifts, p) = integer_shift_case();
        let near: Vec<f64> = shifts
            .iter()
            .enumerate()
            .map(|(i, &s)| s as f64 + [-2.4, 1.3, 0.0, 2.2][i % 4])
            .collect();
        let (w, h) = l.size();
        let focus = banded_focus(w, h, &[70, 110], &[1.0, 1.6, 2.2]);
        let seams = FocusSeams {
            focus_d: &focus,
            step_d: 0.15,
            min_share: 0.25,
        };
        for sm in [None, Some(&seams)] {
            let bf = BruteForce
                .estimate_near(&l, &r, &seg, sm, &near, &p)
                .unwrap();
            let py = Pyramid.estimate_near(&l, &r, &seg, sm, &near, &p).unwrap();
            for (i, (a, b)) in bf.iter().zip(&py).enumerate() {
                assert!(
                    (a.disparity_px - b.disparity_px).abs() < 1e-6
                        && (a.confidence - b.confidence).abs() < 1e-6,
                    "seams {}: region {i}: brute force {a:?} vs near {b:?}",
                    sm.is_some()
                );
            }
        }
        let e = Pyramid
            .estimate_near(&l, &r, &seg, None, &near[1..], &p)
            .unwrap_err();
        assert!(e.to_string().contains("near_px"), "{e}");
    }

    #[test]
    fn row_means_keep_the_noise_of_every_row_and_every_second_row_does_not() {
        // The quadrant estimate's reading of fewer rows (`PdafParams::quadrant_row_step`):
        // on a noisy shifted pair (fixed seed) of a texture seen through a lens (a 5-tap
        // binomial blur, about 1 px), the error over 48 regions with the views' means of two
        // rows (noise over sqrt 2) stays near every row's and well below every second row's
        // (half the photons; measured 0.29, 0.33 and 0.41 px). On pixel-scale texture,
        // uncorrelated from row to row, the means lose as much as skipping: averaging halves
        // its gradient energy too.
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let (w, h) = (256usize, 192usize);
        let sharp = scenes::texture(w, h, 3);
        let taps = [1.0f32, 4.0, 6.0, 4.0, 1.0].map(|t| t / 16.0);
        let at = |x: i64, y: i64| {
            sharp.get(
                x.clamp(0, w as i64 - 1) as usize,
                y.clamp(0, h as i64 - 1) as usize,
            )
        };
        let tex = GreyImage::from_fn(w, h, |x, y| {
            let mut v = 0.0;
            for (i, ti) in taps.iter().enumerate() {
                for (j, tj) in taps.iter().enumerate() {
                    v += ti * tj * at(x as i64 + i as i64 - 2, y as i64 + j as i64 - 2);
                }
            }
            v
        });
        let seg = grid(w, h, 32, 32);
        let shifts: Vec<i64> = (0..seg.n_labels as i64).map(|k| k % 7 - 3).collect();
        let (l0, r0) = shifted_pair(&tex, &seg, &shifts);
        let sigma = 0.03;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let nd = Normal::new(0.0, sigma).unwrap();
        let near: Vec<f64> = shifts.iter().map(|&d| d as f64 + 0.4).collect();
        // The regions on the kept rows (rows 2 j: also the means' labels).
        let rows2 = Segmentation {
            width: w,
            height: h / 2,
            labels: (0..w * h / 2)
                .map(|i| seg.labels[(i / w) * 2 * w + i % w])
                .collect(),
            n_labels: seg.n_labels,
        };
        // Squared errors summed over the regions.
        let sq = |l: &GreyImage, r: &GreyImage, sg: &Segmentation, noise: f64| -> f64 {
            let p = DisparityParams {
                noise_sigma: Some(noise),
                max_disparity_px: 16,
                ..Default::default()
            };
            let e = Pyramid.estimate_near(l, r, sg, None, &near, &p).unwrap();
            e.iter()
                .zip(&shifts)
                .map(|(e, &s)| (e.disparity_px - s as f64).powi(2))
                .sum()
        };
        // Six noise draws, pooled (288 region estimates per reading).
        let (mut all, mut means, mut skip) = (0.0, 0.0, 0.0);
        let draws = 6;
        for _ in 0..draws {
            let mut noisy = |img: &GreyImage| {
                GreyImage::from_fn(w, h, |x, y| img.get(x, y) + nd.sample(&mut rng) as f32)
            };
            let (l, r) = (noisy(&l0), noisy(&r0));
            all += sq(&l, &r, &seg, sigma);
            means += sq(
                &l.row_means(2),
                &r.row_means(2),
                &rows2,
                sigma / 2f64.sqrt(),
            );
            skip += sq(&l.every_nth_row(2), &r.every_nth_row(2), &rows2, sigma);
        }
        let n = (draws * seg.n_labels) as f64;
        let (all, means, skip) = ((all / n).sqrt(), (means / n).sqrt(), (skip / n).sqrt());
        assert!(
            means < 1.1 * all && means < 0.85 * skip,
            "RMSE px: every row {all:.4}, row means {means:.4}, every second row {skip:.4}"
        );
    }

    #[test]
    fn textureless_region_has_low_confidence_and_a_tame_value() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let (w, h) = (128, 64);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let nd = Normal::new(0.0, 0.01).unwrap();
        let left = GreyImage::from_fn(w, h, |_, _| 0.5 + nd.sample(&mut rng) as f32);
        let right = GreyImage::from_fn(w, h, |_, _| 0.5 + nd.sample(&mut rng) as f32);
        let seg = grid(w, h, 32, 32);
        let p = DisparityParams {
            max_disparity_px: 32,
            ..Default::default()
        };
        for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
            for r in est.estimate(&left, &right, &seg, &p).unwrap() {
                assert!(r.confidence < 0.05, "{}: {r:?}", est.name());
                assert!(r.disparity_px.abs() <= 16.0, "{}: {r:?}", est.name());
            }
        }
    }

    /// A focus map of column bands: `f[i]` on `[cuts[i - 1], cuts[i])`.
    fn banded_focus(w: usize, h: usize, cuts: &[usize], f: &[f32]) -> GreyImage {
        GreyImage::from_fn(w, h, |x, _| f[cuts.iter().filter(|&&c| x >= c).count()])
    }

    /// 160x96 texture in 40x48 blocks shifted by `(i * 5 % m) - m / 2`: views, regions,
    /// shifts.
    fn seam_case(m: i64) -> (GreyImage, GreyImage, Segmentation, Vec<i64>) {
        let (w, h) = (160, 96);
        let tex = scenes::texture(w, h, 3);
        let seg = grid(w, h, 40, 48);
        let shifts: Vec<i64> = (0..seg.n_labels as i64)
            .map(|i| (i * 5 % m) - m / 2)
            .collect();
        let (l, r) = shifted_pair(&tex, &seg, &shifts);
        (l, r, seg, shifts)
    }

    fn seams_of(focus_d: &GreyImage) -> FocusSeams<'_> {
        FocusSeams {
            focus_d,
            step_d: 0.15,
            min_share: 0.25,
        }
    }

    #[test]
    fn a_focus_without_seams_changes_nothing() {
        // A uniform focus (and steps below the seam threshold) has no seam: both estimators
        // give the plain estimate bit for bit.
        let (l, r, seg, _) = seam_case(13);
        let p = DisparityParams {
            max_disparity_px: 16,
            noise_sigma: Some(0.01),
            ..Default::default()
        };
        let gentle = banded_focus(l.width, l.height, &[50, 90], &[1.0, 1.1, 1.2]);
        for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
            let plain = est.estimate(&l, &r, &seg, &p).unwrap();
            let with = est
                .estimate_with(&l, &r, &seg, Some(&seams_of(&gentle)), &p)
                .unwrap();
            assert_eq!(plain, with, "{}", est.name());
        }
    }

    #[test]
    fn brute_force_and_pyramid_agree_within_focus_seams() {
        // Seams through the middle of regions (runs cut) and on region borders; true shifts
        // within each region's support. The pyramid must find the brute force's minimum.
        let (l, r, seg, shifts) = seam_case(11);
        let p = DisparityParams {
            max_disparity_px: 16,
            noise_sigma: Some(0.0),
            ..Default::default()
        };
        let focus = banded_focus(l.width, l.height, &[40, 70, 125], &[0.5, 2.0, 2.1, 3.5]);
        let seams = seams_of(&focus);
        let bf = BruteForce
            .estimate_with(&l, &r, &seg, Some(&seams), &p)
            .unwrap();
        let py = Pyramid
            .estimate_with(&l, &r, &seg, Some(&seams), &p)
            .unwrap();
        // The seams did cut the support (the costs, so the confidences, moved).
        assert_ne!(BruteForce.estimate(&l, &r, &seg, &p).unwrap(), bf);
        for (i, (&s, (a, b))) in shifts.iter().zip(bf.iter().zip(&py)).enumerate() {
            assert!(
                (a.disparity_px - s as f64).abs() < 0.15,
                "region {i}: brute force {} vs true {s}",
                a.disparity_px
            );
            assert!(
                (a.disparity_px - b.disparity_px).abs() < 1e-6
                    && (a.confidence - b.confidence).abs() < 1e-6,
                "region {i}: brute force {a:?} vs pyramid {b:?}"
            );
        }
    }

    #[test]
    fn a_seam_hides_a_sharp_neighbour_from_a_blurred_region() {
        // Left block in focus (both views the same texture), right block blurred flat (grey
        // plus independent noise) under another focus. Without seams the right block's cost
        // rises wherever its partners reach the sharp texture, so it gets a confident shift it
        // did not measure (measured: +5.9 px at confidence 0.92). With the seam those pairs
        // are left out and it has no confidence.
        use rand::SeedableRng;
        use rand_distr::{Distribution, Normal};
        let (w, h) = (128, 64);
        let tex = scenes::texture(w, h, 5);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let nd = Normal::new(0.0, 0.005).unwrap();
        let mut view = |_: u8| {
            GreyImage::from_fn(w, h, |x, y| {
                let n = nd.sample(&mut rng) as f32;
                if x < 64 {
                    tex.get(x, y) + n
                } else {
                    0.5 + n
                }
            })
        };
        let (l, r) = (view(0), view(1));
        let seg = grid(w, h, 64, 64);
        let p = DisparityParams {
            max_disparity_px: 32,
            noise_sigma: Some(0.005),
            ..Default::default()
        };
        let focus = banded_focus(w, h, &[64], &[0.8, 3.1]);
        let seams = seams_of(&focus);
        for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
            let plain = est.estimate(&l, &r, &seg, &p).unwrap();
            let with = est.estimate_with(&l, &r, &seg, Some(&seams), &p).unwrap();
            assert!(plain[1].confidence > 0.5, "{}: {:?}", est.name(), plain[1]);
            assert!(with[1].confidence < 0.05, "{}: {:?}", est.name(), with[1]);
            // The sharp block is measured as before: 0 px, confident.
            assert!(with[0].confidence > 0.9 && with[0].disparity_px.abs() < 0.1);
        }
    }

    #[test]
    fn bad_inputs_are_errors() {
        let a = GreyImage::filled(8, 8, 0.5);
        let b = GreyImage::filled(9, 8, 0.5);
        let seg = grid(8, 8, 4, 4);
        let p = DisparityParams::default();
        assert!(Pyramid.estimate(&a, &b, &seg, &p).is_err());
        assert!(BruteForce.estimate(&a, &a, &grid(8, 7, 4, 4), &p).is_err());
        let p0 = DisparityParams {
            max_disparity_px: 0,
            ..p
        };
        assert!(Pyramid.estimate(&a, &a, &seg, &p0).is_err());
        assert!(by_name("nope").is_err() && by_name("pyramid").is_ok());
        // Seams: a focus map of another size, a non-positive step, a share outside [0, 1].
        let f9 = GreyImage::filled(9, 8, 1.0);
        let f8 = GreyImage::filled(8, 8, 1.0);
        let bad = [(&f9, 0.15, 0.25), (&f8, 0.0, 0.25), (&f8, 0.15, 1.5)];
        for (focus_d, step_d, min_share) in bad {
            let s = FocusSeams {
                focus_d,
                step_d,
                min_share,
            };
            for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
                let e = est.estimate_with(&a, &a, &seg, Some(&s), &p).unwrap_err();
                let msg = e.to_string();
                assert!(msg.contains("focus map") || msg.contains("seam"), "{msg}");
            }
        }
    }
}
