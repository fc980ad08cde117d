//! The scaled parameter vector shared by the PSF-stack fit ([`super::StackProblem`]) and the
//! dot-grid fit ([`super::dotgrid::GridProblem`]).
//!
//! Both solve for `p` with `theta = theta0 + scale * p`, laid out as
//! `[head | x, y per position | amplitude, background per level]` ([`Layout`]): the head holds
//! the fitted system parameters (for the dot grid also the field terms), picked from a flat
//! vector by a list of indices ([`gather`], [`scatter`]); a position is a source or a dot
//! (pixels), a level a frame or an observation (ADU). The scales make one unit of `p` a
//! plausible step: [`system_scale`] for the system parameters, 0.1 px for a position, 1 % of the
//! flux for an amplitude and the read noise for a background ([`push_position`],
//! [`push_level`]).

use nalgebra::DVector;
use svaf_model::SystemParams;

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

/// Index layout of a scaled parameter vector (module docs).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Layout {
    /// Length of the head: the fitted system (and field) parameters.
    pub head: usize,
    /// Number of positions, two parameters each (x, y in pixels).
    pub positions: usize,
    /// Number of levels, two parameters each (amplitude, background).
    pub levels: usize,
}

impl Layout {
    /// Index of position `s`'s x (its y follows).
    pub fn position(&self, s: usize) -> usize {
        self.head + 2 * s
    }

    /// Index of level `a`'s amplitude (its background follows).
    pub fn level(&self, a: usize) -> usize {
        self.head + 2 * self.positions + 2 * a
    }

    /// Length of the vector.
    pub fn n_params(&self) -> usize {
        self.level(self.levels)
    }

    /// The positions in `theta`.
    pub fn positions_of(&self, th: &[f64]) -> Vec<[f64; 2]> {
        (0..self.positions)
            .map(|s| [th[self.position(s)], th[self.position(s) + 1]])
            .collect()
    }

    /// The amplitudes in `theta`.
    pub fn amplitudes_of(&self, th: &[f64]) -> Vec<f64> {
        (0..self.levels).map(|a| th[self.level(a)]).collect()
    }

    /// The backgrounds in `theta`.
    pub fn backgrounds_of(&self, th: &[f64]) -> Vec<f64> {
        (0..self.levels).map(|a| th[self.level(a) + 1]).collect()
    }
}

/// `theta = theta0 + scale * p`.
pub(crate) fn theta(theta0: &[f64], scale: &[f64], p: &DVector<f64>) -> Vec<f64> {
    theta0
        .iter()
        .zip(scale)
        .zip(p.iter())
        .map(|((t, s), x)| t + s * x)
        .collect()
}

/// The entries `free` of the flat vector `flat`, in that order.
pub(crate) fn gather(flat: &[f64], free: &[usize]) -> Vec<f64> {
    free.iter().map(|&i| flat[i]).collect()
}

/// Write `values[k]` to `flat[free[k]]` for every `k` (the inverse of [`gather`]).
pub(crate) fn scatter(flat: &mut [f64], free: &[usize], values: &[f64]) {
    for (k, &i) in free.iter().enumerate() {
        flat[i] = values[k];
    }
}

/// The names `free` of `names`, in that order.
pub(crate) fn gather_names(names: &[String], free: &[usize]) -> Vec<String> {
    free.iter().map(|&i| names[i].clone()).collect()
}

/// The scale of the system parameter `name` at `value`: 10 % of C0, the CP1 radius and the
/// focus gain, 0.1 D in the focus offset, 0.01 rad in the plate rotation, 0.01 in the
/// object-space defocus scale, 0.05 waves in a Zernike coefficient.
pub(crate) fn system_scale(name: &str, value: f64) -> f64 {
    match name {
        "c0_m2" | "cp1_radius_m" | "focus_gain_d_per_cpx" => value.abs().max(1e-12) * 0.1,
        "focus_offset_d" => 0.1,
        "plate_rotation_rad" => 0.01,
        OBJECT_DEFOCUS_SCALE => 0.01,
        _ => 0.05,
    }
}

/// Append a position (start `xy`, pixels; scale 0.1 px).
pub(crate) fn push_position(theta0: &mut Vec<f64>, scale: &mut Vec<f64>, xy: &[f64; 2]) {
    theta0.extend_from_slice(xy);
    scale.extend_from_slice(&[0.1, 0.1]);
}

/// Append a level: amplitude `flux0` (scale 1 % of it, at least 0.01) and background
/// `background0` (scale the read noise, at least 1 ADU).
pub(crate) fn push_level(
    theta0: &mut Vec<f64>,
    scale: &mut Vec<f64>,
    flux0: f64,
    background0: f64,
    read_noise_adu: f64,
) {
    theta0.push(flux0);
    theta0.push(background0);
    scale.push(0.01 * flux0.max(1.0));
    scale.push(read_noise_adu.max(1.0));
}

/// Append the names of `n` positions: `{prefix}[s].x_px`, `{prefix}[s].y_px`.
pub(crate) fn push_position_names(v: &mut Vec<String>, prefix: &str, n: usize) {
    for s in 0..n {
        v.push(format!("{prefix}[{s}].x_px"));
        v.push(format!("{prefix}[{s}].y_px"));
    }
}

/// Append the names of a level: `{label}.amplitude`, `{label}.background`.
pub(crate) fn push_level_names(v: &mut Vec<String>, label: &str) {
    v.push(format!("{label}.amplitude"));
    v.push(format!("{label}.background"));
}
