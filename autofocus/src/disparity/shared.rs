//! What both estimators share: input checks, the noise level, the zero-disparity prior, and the
//! parabola and confidence around the integer minimum.

use super::estimator::{DisparityParams, FocusSeams, RegionDisparity};
use crate::error::{out_of_range, Result};
use crate::image::GreyImage;
use crate::superpixel::Segmentation;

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
