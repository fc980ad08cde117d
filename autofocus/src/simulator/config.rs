//! Simulator settings and what lies beyond the field of view.

use super::noise::NoiseModel;

/// Simulator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Depth layer thickness, dioptres.
    pub depth_step_d: f64,
    /// Focus bin width within a layer, dioptres.
    pub focus_step_d: f64,
    /// Detector noise; `None` gives noiseless, unquantised captures.
    pub noise: Option<NoiseModel>,
    /// Noise seed.
    pub seed: u64,
    /// Also render the dual-pixel views.
    pub dual_pixel: bool,
    /// Blur radius (px) above which a group is blurred at reduced resolution; `None` = always
    /// full resolution.
    pub multires_radius_px: Option<f64>,
    /// Largest ramp the SLM can show, cycles per SLM pixel (period 4 px: 0.25).
    pub max_ramp_cycles_per_px: f64,
    /// Working range of the autofocus search, dioptres.
    pub working_range_d: (f64, f64),
    /// What lies beyond the field of view.
    pub border: Border,
    /// Divide the composite by the accumulated layer coverage `1 - prod(1 - A_l)`: a blurred
    /// layer then does not darken where a nearer layer hides the scene behind it (the layered
    /// scene has no hidden surfaces; this assumes they look like the visible ones on average).
    /// Off gives the plain layered "over" composite (and a plain convolution for one layer).
    pub normalize_coverage: bool,
    /// Dim each pixel by the kernel's throughput at its ramp (the clipped aperture passes less
    /// light: about 0.8 at the ends of a 4 D range), as the lens does. Default on.
    pub apply_throughput: bool,
    /// Relative illumination at the field corners, in (0, 1] (1: none): every capture (not
    /// [`super::SimulatedCamera::render`]) is multiplied by `1 - (1 - v) (r / r_corner)^2`, `r`
    /// the distance from the image centre, before the detector noise.
    pub vignetting_corner: f64,
    /// Exposure jitter `j` in [0, 1): capture `k` is multiplied by `1 + j u_k`, `u_k` uniform in
    /// [-1, 1] and seeded by `(seed, k)`, before the detector noise. 0: none.
    pub exposure_jitter: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            depth_step_d: 0.1,
            focus_step_d: 0.02,
            noise: Some(NoiseModel::default()),
            seed: 1,
            dual_pixel: false,
            multires_radius_px: Some(12.0),
            max_ramp_cycles_per_px: 0.25,
            working_range_d: (0.0, 4.0),
            border: Border::Reflect { max_margin_px: 64 },
            normalize_coverage: true,
            apply_throughput: true,
            vignetting_corner: 1.0,
            exposure_jitter: 0.0,
        }
    }
}

/// What lies beyond the sensor's field of view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Border {
    /// Nothing (black): light leaving the field is lost and none comes in; a plain convolution
    /// with zero padding. Image borders darken under blur.
    Black,
    /// The scene continues mirrored, for `margin_px` pixels at most (enough for the blur of the
    /// whole working range, capped): no artificial dark border under blur.
    Reflect {
        /// Largest margin, pixels.
        max_margin_px: usize,
    },
}
