//! What an estimator takes and gives: settings, per-region estimates, focus seams, the
//! [`DisparityEstimator`] trait and the estimators by name.

use super::shared::check_near;
use super::{BruteForce, Pyramid};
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
