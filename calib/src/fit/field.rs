//! Field dependence of the aberrations, for dot grids: every dot sees its own Zernike
//! coefficients, the static ones plus field terms evaluated at the dot's field position.
//!
//! # Parameterisation (Seidel field dependence)
//! The normalised field position of a dot at image pixel `(x, y)` (x = column) is
//! `h = ((x - cx) / h_max, (y - cy) / h_max)` with the image centre `(cx, cy) = ((cols - 1)/2,
//! (rows - 1)/2)` and `h_max = sqrt(cx^2 + cy^2)`, the half diagonal: `|h| <= 1` on the sensor.
//! Seidel's wavefront `W(h, rho) = W220 |h|^2 rho^2 + W222 (h . rho)^2 + W131 (h . rho) rho^2`
//! written in Noll Zernikes (`Z4 ~ 2 rho^2 - 1`, `Z5 ~ rho^2 sin 2t`, `Z6 ~ rho^2 cos 2t`,
//! `Z7 ~ (3 rho^3 - 2 rho) sin t`, `Z8 ~ (3 rho^3 - 2 rho) cos t`) gives, with
//! `(h . rho)^2 = |h|^2 rho^2 / 2 + rho^2 [(hx^2 - hy^2) cos 2t + 2 hx hy sin 2t] / 2`:
//!
//! | term (name in calib.json) | Noll | basis `b(h)` | Seidel origin |
//! | --- | --- | --- | --- |
//! | `z4_h2` | 4 | `hx^2 + hy^2` | field curvature W220 (+ the W222 mean) |
//! | `z5_2hxhy` | 5 | `2 hx hy` | astigmatism W222 (oblique part) |
//! | `z6_hx2_hy2` | 6 | `hx^2 - hy^2` | astigmatism W222 (x/y part) |
//! | `z7_hy` | 7 | `hy` | coma W131 (y part) |
//! | `z8_hx` | 8 | `hx` | coma W131 (x part) |
//!
//! So `zernike_j(dot) = static_j + sum_t coef_t b_t(h_dot)` over the terms `t` on Noll `j`, in
//! waves at the design wavelength, on the same stop-centred unit disk as the static terms. A
//! rotationally symmetric lens has `z5_2hxhy = z6_hx2_hy2` and `z7_hy = z8_hx`; the two halves
//! are kept as separate coefficients so that a decentred or tilted element is not forced into
//! that symmetry (the fit then reports both). The brief's order "z5/z6 ~ (hx^2 - hy^2, 2 hx hy)"
//! is swapped here on purpose: in Noll's convention the odd index carries the sine, so the
//! `hx^2 - hy^2` (cos 2t) pattern belongs to Z6. The Seidel coma also adds a tilt `~ h rho cos t`
//! and distortion moves dots by `~ h^3`: both only move the image, and each dot's position is a
//! free parameter, so neither needs a term here. No static Z4 is fitted: the ramp-to-dioptre map
//! carries defocus.
//!
//! # Field curvature in dioptres
//! The model's defocus path is `-kappa (D_focus - D_obj) r^2 / 2` (`kappa = (f_obj/f0)^2`) and
//! `lambda c4 Z4 = lambda c4 sqrt3 (2 r^2 / R2^2 - 1)`, so a Z4 coefficient `c4` moves the focus
//! by `dD = -4 sqrt3 lambda c4 / (kappa R2^2)`. Hence the calib.json key
//! `field_curvature_d_per_px2 = -4 sqrt3 lambda z4_h2 / (kappa R2^2 h_max^2)`, which the LUT and
//! pattern stages read as `offset(x, y) = offset + c ((x - cx)^2 + (y - cy)^2)`. This is exact at
//! zero ramp; at a ramp `s != 0` the model also centres the object's defocus on CP1's image (the
//! defocus walk, `docs/physics.md#the-defocus-walk`), which a field Z4 on the stop does not do:
//! the difference is a tilt `kappa dD s y`, below 0.01 px for the field curvature of the shipped
//! sample.
//!
//! # The ramp-dependent tilt
//! The plates sit in pupil planes and the ramp is uniform over the SLM, so every field point sees
//! the same shift `s = lambda f0 nu` of CP1's image and the same path `W_SL`
//! (`docs/physics.md#the-cubic-plates-and-the-ramp`):
//! the tilt `f0 (3/C0) (s_x^2, s_y^2)` is the same for every dot. The level-2 model carries it
//! through `c0_m2`, and a dot grid identifies C0 from it better than a single source (every dot
//! shares it, and each dot's position is shared by all frames). A field-dependent tilt would need
//! a field-dependent `s` (a non-telecentric relay or a curved SLM), which the physics contract
//! does not have; no term is added.
//!
//! # Gradients
//! A field coefficient enters the PSF only through the dot's Zernike coefficients, so its
//! Jacobian column is `sum_j (d psf / d z_j) b_t(h)`: the chain rule over the per-dot Zernike
//! columns that [`svaf_model::PupilPsf::psf_jacobian`] gives. The dot's position moves `h` as
//! well, which adds `sum_t coef_t (d b_t / d h) / h_max` times the same columns to the position
//! columns. Tests compare both with central finite differences of the PSF.

/// A parameterisation of the field dependence: named terms, each adding `coef * b(h)` to one
/// Noll coefficient.
pub trait FieldModel: Send + Sync {
    /// Names of the terms (calib.json keys), in parameter order.
    fn names(&self) -> Vec<&'static str>;
    /// Noll index each term adds to.
    fn noll(&self) -> Vec<usize>;
    /// Basis values `b_t(h)` and their derivatives `(d b_t / d hx, d b_t / d hy)`.
    fn basis(&self, h: [f64; 2]) -> Vec<(f64, [f64; 2])>;
    /// Number of terms.
    fn len(&self) -> usize {
        self.names().len()
    }
    /// Whether there are no terms.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// The five Seidel terms of the module docs.
#[derive(Debug, Clone, Copy, Default)]
pub struct Seidel;

impl FieldModel for Seidel {
    fn names(&self) -> Vec<&'static str> {
        vec!["z4_h2", "z5_2hxhy", "z6_hx2_hy2", "z7_hy", "z8_hx"]
    }
    fn noll(&self) -> Vec<usize> {
        vec![4, 5, 6, 7, 8]
    }
    fn basis(&self, h: [f64; 2]) -> Vec<(f64, [f64; 2])> {
        let [x, y] = h;
        vec![
            (x * x + y * y, [2.0 * x, 2.0 * y]),
            (2.0 * x * y, [2.0 * y, 2.0 * x]),
            (x * x - y * y, [2.0 * x, -2.0 * y]),
            (y, [0.0, 1.0]),
            (x, [1.0, 0.0]),
        ]
    }
}

/// The normalisation of field positions for an image of `cols x rows` pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldFrame {
    /// Image centre (x = column), pixels.
    pub centre_px: [f64; 2],
    /// Half diagonal, pixels.
    pub h_max_px: f64,
}

impl FieldFrame {
    /// The field frame of an image `cols x rows`.
    pub fn of_image(cols: usize, rows: usize) -> Self {
        let cx = (cols as f64 - 1.0) / 2.0;
        let cy = (rows as f64 - 1.0) / 2.0;
        Self {
            centre_px: [cx, cy],
            h_max_px: (cx * cx + cy * cy).sqrt().max(0.5),
        }
    }
    /// Normalised field position of image pixel `xy`.
    pub fn h(&self, xy: [f64; 2]) -> [f64; 2] {
        [
            (xy[0] - self.centre_px[0]) / self.h_max_px,
            (xy[1] - self.centre_px[1]) / self.h_max_px,
        ]
    }
}

/// The Zernike vector of one dot on `model_noll`: `static_waves` (aligned with `model_noll`)
/// plus the field terms `coef` of `field` at `h`.
pub fn dot_zernike(
    field: &dyn FieldModel,
    model_noll: &[usize],
    static_waves: &[f64],
    coef: &[f64],
    h: [f64; 2],
) -> Vec<f64> {
    let mut z = static_waves.to_vec();
    for ((j, (b, _)), c) in field.noll().iter().zip(field.basis(h)).zip(coef) {
        if let Some(k) = model_noll.iter().position(|m| m == j) {
            z[k] += c * b;
        }
    }
    z
}

/// Field curvature in dioptres per pixel^2 of a `z4_h2` coefficient (module docs).
pub fn curvature_d_per_px2(optics: &svaf_model::OpticsConfig, z4_h2: f64, h_max_px: f64) -> f64 {
    -4.0 * 3f64.sqrt() * optics.wavelength_m * z4_h2
        / (optics.defocus_scale() * optics.stop_radius_m.powi(2) * h_max_px * h_max_px)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_derivatives_match_finite_differences() {
        let s = Seidel;
        let h = [0.31, -0.57];
        let e = 1e-6;
        let b0 = s.basis(h);
        for axis in 0..2 {
            let mut hp = h;
            let mut hm = h;
            hp[axis] += e;
            hm[axis] -= e;
            let (bp, bm) = (s.basis(hp), s.basis(hm));
            for t in 0..s.len() {
                let fd = (bp[t].0 - bm[t].0) / (2.0 * e);
                assert!((fd - b0[t].1[axis]).abs() < 1e-8, "term {t} axis {axis}");
            }
        }
    }

    #[test]
    fn seidel_astigmatism_is_the_zernike_expansion_of_h_dot_rho_squared() {
        // (h . rho)^2 - |h|^2 rho^2 / 2 = (b6 rho^2 cos 2t + b5 rho^2 sin 2t) / 2.
        let s = Seidel;
        let h = [0.4, 0.7];
        let b = s.basis(h);
        for &(r, t) in &[(0.3, 0.2), (0.9, 2.1), (0.6, -1.3)] {
            let (x, y) = (r * f64::cos(t), r * f64::sin(t));
            let lhs = (h[0] * x + h[1] * y).powi(2) - 0.5 * (h[0] * h[0] + h[1] * h[1]) * r * r;
            let rhs = 0.5 * r * r * (b[2].0 * (2.0 * t).cos() + b[1].0 * (2.0 * t).sin());
            assert!((lhs - rhs).abs() < 1e-12);
        }
    }
}
