//! Level 1: the geometric PSF, a ray per pupil sample.
//!
//! # Model
//! Each pupil sample `x_i` of the level-2 grid (same soft-edged aperture `A_i`, so the same
//! throughput, dual-pixel halves and ramp-dependent aperture shape) sends a ray of energy
//! `w_lambda A_i^2 / sum A_stop^2` to the sensor point `u_i = f0 grad W(x_i)`, with the same path
//! `W` as level 2 (defocus from the focus map and its walk, plate-rotation astigmatism, the ramp-dependent tilt,
//! Zernikes and the source centre). A defocused point therefore images to a uniform blur over the
//! shifted, clipped aperture shape scaled by the defocus, displaced by the tilt.
//!
//! Each ray is spread over a box the size of its pupil cell's image, `f0 kappa |dD| dx`, widened in
//! quadrature by the diffraction scale `lambda N`, so that an in-focus point is a pixel-sized spot
//! rather than a delta: `b = sqrt((f0 kappa dD dx)^2 + (lambda f0 / 2 R2)^2)`. The box coverage of
//! each pixel is integrated exactly (separable interval overlaps).
//!
//! # Gradients
//! Closed form: the coverage is piecewise linear in the ray's landing point and box width, and
//! every landing point is an explicit function of the parameters (`d u / d theta = f0 grad(dW /
//! d theta)`, with analytic Zernike gradients). No diffraction, so no aliasing guard is needed: rays
//! that land outside the crop are lost.

use super::pupil::soft_disk;
use super::{PsfGrad, PsfModel};
use crate::config::OpticsConfig;
use crate::error::ModelError;
use crate::params::{Frame, Spectrum, SystemParams, View};
use crate::sampling::SamplingSpec;
use crate::zernike::Zernike;
use std::f64::consts::FRAC_PI_4;

/// The level-1 geometric PSF model.
#[derive(Debug, Clone)]
pub struct GeometricPsf {
    optics: OpticsConfig,
    sampling: SamplingSpec,
    noll: Vec<usize>,
    dx: f64,
    xs: Vec<f64>,
    ys: Vec<f64>,
    a_stop: Vec<f64>,
    /// Zernike gradients on the ray grid, 1/m: g[j * n + i].
    zgx: Vec<f64>,
    zgy: Vec<f64>,
    norm: f64,
    bands: Vec<(f64, f64)>,
}

#[derive(Debug, Clone, Copy, Default)]
struct Ray {
    idx: usize,
    /// Energy.
    e: f64,
    /// Landing point, crop pixel coordinates (x = column).
    u: f64,
    v: f64,
    /// Box half-width, pixels.
    h: f64,
    a: f64,
    da_dr1: f64,
}

/// Workspace of [`GeometricPsf`]: the rays of the last forward pass.
#[derive(Default)]
pub struct GeometricWorkspace {
    rays: Vec<Vec<Ray>>,
}

struct Geo {
    s: f64,
    ct: f64,
    st: f64,
    spx: f64,
    spy: f64,
    defocus: f64,
    ramp_gain_factor: f64,
    /// Defocus-walk slope kappa (D_obj - offset) s (see `pupil`).
    walk: f64,
    /// Box width (m) and d width / d defocus.
    width: f64,
    dwidth: f64,
}

/// Pixel overlap fraction of the box [u - h, u + h] with pixel [c - 1/2, c + 1/2], and its
/// derivatives with respect to u and h.
#[inline]
fn coverage(u: f64, h: f64, c: f64) -> (f64, f64, f64) {
    let hi_in = u + h < c + 0.5;
    let lo_in = u - h > c - 0.5;
    let o = (u + h).min(c + 0.5) - (u - h).max(c - 0.5);
    if o <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    let du = (hi_in as i32 - lo_in as i32) as f64;
    let dh = (hi_in as i32 + lo_in as i32) as f64;
    let inv = 1.0 / (2.0 * h);
    (o * inv, du * inv, dh * inv - o * inv / h)
}

impl GeometricPsf {
    /// A geometric model with `sampling.pupil_n^2` rays and the crop of `sampling`
    /// (`fft_n` is unused).
    pub fn new(
        optics: OpticsConfig,
        sampling: SamplingSpec,
        spectrum: Spectrum,
        noll: &[usize],
    ) -> Result<Self, ModelError> {
        optics.validate()?;
        sampling.validate()?;
        let n = sampling.pupil_n;
        let r2 = optics.stop_radius_m;
        let dx = 2.0 * r2 / n as f64;
        let zern: Vec<Zernike> = noll
            .iter()
            .map(|&j| Zernike::new(j))
            .collect::<Result<_, _>>()?;
        let c = (n as f64 - 1.0) / 2.0;
        let (mut xs, mut ys, mut a_stop) = (Vec::new(), Vec::new(), Vec::new());
        for iy in 0..n {
            for ix in 0..n {
                let x = (ix as f64 - c) * dx;
                let y = (iy as f64 - c) * dx;
                let a = soft_disk((x * x + y * y).sqrt(), r2, dx);
                if a > 0.0 {
                    xs.push(x);
                    ys.push(y);
                    a_stop.push(a);
                }
            }
        }
        let m = xs.len();
        let mut zgx = vec![0.0; zern.len() * m];
        let mut zgy = vec![0.0; zern.len() * m];
        for (j, z) in zern.iter().enumerate() {
            for i in 0..m {
                let (_, gx, gy) = z.value_and_grad(xs[i] / r2, ys[i] / r2);
                zgx[j * m + i] = gx / r2;
                zgy[j * m + i] = gy / r2;
            }
        }
        let s0: f64 = a_stop.iter().map(|a| a * a).sum();
        Ok(Self {
            optics,
            sampling,
            noll: noll.to_vec(),
            dx,
            xs,
            ys,
            a_stop,
            zgx,
            zgy,
            norm: 1.0 / s0,
            bands: spectrum
                .wavelengths_m
                .iter()
                .copied()
                .zip(spectrum.weights.iter().copied())
                .collect(),
        })
    }

    fn geo(&self, sys: &SystemParams, frame: &Frame, lambda: f64) -> Geo {
        let o = &self.optics;
        let s = o.shift_m(frame.ramp_cycles_per_px, lambda);
        let theta = FRAC_PI_4 - sys.plate_rotation_rad;
        let (st, ct) = theta.sin_cos();
        let ramp_gain_factor = frame.ramp_cycles_per_px * lambda / o.wavelength_m;
        let d_focus = sys.focus_offset_d + sys.focus_gain_d_per_cpx * ramp_gain_factor;
        let defocus = o.defocus_scale() * (frame.object_d - d_focus);
        let geo_w = o.relay_focal_m * defocus * self.dx;
        let diff = lambda * o.relay_focal_m / (2.0 * o.stop_radius_m);
        let width = (geo_w * geo_w + diff * diff).sqrt();
        Geo {
            s,
            ct,
            st,
            spx: st * s,
            spy: ct * s,
            defocus,
            ramp_gain_factor,
            walk: o.defocus_scale() * (frame.object_d - sys.focus_offset_d) * s,
            width,
            dwidth: o.relay_focal_m * self.dx * geo_w / width,
        }
    }

    /// grad W_rot (sensor frame) and its derivative with respect to theta, at (x, y).
    #[inline]
    fn rot_grad(&self, g: &Geo, c0: f64, x: f64, y: f64) -> ([f64; 2], [f64; 2]) {
        let xp = g.ct * x + g.st * y;
        let yp = -g.st * x + g.ct * y;
        let a = 0.5 * (g.spx - g.spy);
        let k = -3.0 / c0;
        let gpx = 2.0 * a * xp - g.spx * g.spx;
        let gpy = -2.0 * a * yp - g.spy * g.spy;
        let grad = [k * (g.ct * gpx - g.st * gpy), k * (g.st * gpx + g.ct * gpy)];
        let sum = g.spx + g.spy;
        let dgx = sum * xp + 2.0 * a * yp - 2.0 * g.spx * g.spy;
        let dgy = -sum * yp + 2.0 * a * xp + 2.0 * g.spx * g.spy;
        let dgrad = [
            k * (-g.st * gpx - g.ct * gpy + g.ct * dgx - g.st * dgy),
            k * (g.ct * gpx - g.st * gpy + g.st * dgx + g.ct * dgy),
        ];
        (grad, dgrad)
    }

    fn amplitude(&self, i: usize, view: View, s: f64, r1: f64) -> (f64, f64) {
        let x = self.xs[i];
        let dy = self.ys[i] - s;
        let t = 0.5 + (r1 - (x * x + dy * dy).sqrt()) / self.dx;
        let (a1, da1) = if t <= 0.0 {
            (0.0, 0.0)
        } else if t >= 1.0 {
            (1.0, 0.0)
        } else {
            (t, 1.0 / self.dx)
        };
        let av = match view {
            View::Full => 1.0,
            View::Left => (0.5 - x / self.dx).clamp(0.0, 1.0),
            View::Right => (0.5 + x / self.dx).clamp(0.0, 1.0),
        };
        (self.a_stop[i] * av * a1, self.a_stop[i] * av * da1)
    }
}

impl PsfModel for GeometricPsf {
    type Workspace = GeometricWorkspace;

    fn name(&self) -> &'static str {
        "geometric"
    }
    fn crop(&self) -> (usize, usize) {
        (self.sampling.crop_rows, self.sampling.crop_cols)
    }
    fn n_zernike(&self) -> usize {
        self.noll.len()
    }
    fn noll(&self) -> &[usize] {
        &self.noll
    }

    fn forward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut GeometricWorkspace,
    ) -> Result<Vec<f64>, ModelError> {
        super::check_inputs(sys, self.noll.len(), frame, centre_px)?;
        let o = &self.optics;
        let (rows, cols) = self.crop();
        let p = o.camera_pitch_m;
        let f0 = o.relay_focal_m;
        let mut psf = vec![0.0; rows * cols];
        ws.rays.resize(self.bands.len(), Vec::new());
        let m = self.xs.len();
        for (bi, &(lambda, wb)) in self.bands.iter().enumerate() {
            let g = self.geo(sys, frame, lambda);
            let rays = &mut ws.rays[bi];
            rays.clear();
            let h = 0.5 * g.width / p;
            for i in 0..m {
                let (a, da) = self.amplitude(i, frame.view, g.s, sys.cp1_radius_m);
                if a <= 0.0 && da == 0.0 {
                    continue;
                }
                let (x, y) = (self.xs[i], self.ys[i]);
                let (gr, _) = self.rot_grad(&g, sys.c0_m2, x, y);
                let mut wx = g.defocus * x + gr[0];
                let mut wy = g.defocus * y + gr[1] - g.walk;
                for (j, c) in sys.zernike_waves.iter().enumerate() {
                    wx += c * o.wavelength_m * self.zgx[j * m + i];
                    wy += c * o.wavelength_m * self.zgy[j * m + i];
                }
                let u = centre_px[0] + f0 * wx / p;
                let v = centre_px[1] + f0 * wy / p;
                let e = wb * a * a * self.norm;
                rays.push(Ray {
                    idx: i,
                    e,
                    u,
                    v,
                    h,
                    a,
                    da_dr1: da,
                });
                if e == 0.0 {
                    continue;
                }
                let c_lo = ((u - h + 0.5).floor() as i64).max(0);
                let c_hi = ((u + h + 0.5).floor() as i64).min(cols as i64 - 1);
                let r_lo = ((v - h + 0.5).floor() as i64).max(0);
                let r_hi = ((v + h + 0.5).floor() as i64).min(rows as i64 - 1);
                for r in r_lo..=r_hi {
                    let (fy, _, _) = coverage(v, h, r as f64);
                    if fy == 0.0 {
                        continue;
                    }
                    for c in c_lo..=c_hi {
                        let (fx, _, _) = coverage(u, h, c as f64);
                        psf[r as usize * cols + c as usize] += e * fx * fy;
                    }
                }
            }
        }
        Ok(psf)
    }

    fn backward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        _centre_px: [f64; 2],
        ws: &mut GeometricWorkspace,
        cotangent: &[f64],
    ) -> PsfGrad {
        let o = &self.optics;
        let (rows, cols) = self.crop();
        let p = o.camera_pitch_m;
        let f0 = o.relay_focal_m;
        let kappa = o.defocus_scale();
        let m = self.xs.len();
        let mut grad = sys.zeros_like();
        let mut centre = [0.0; 2];
        for (bi, &(lambda, wb)) in self.bands.iter().enumerate() {
            let g = self.geo(sys, frame, lambda);
            for ray in &ws.rays[bi] {
                let (u, v, h) = (ray.u, ray.v, ray.h);
                let c_lo = ((u - h + 0.5).floor() as i64).max(0);
                let c_hi = ((u + h + 0.5).floor() as i64).min(cols as i64 - 1);
                let r_lo = ((v - h + 0.5).floor() as i64).max(0);
                let r_hi = ((v + h + 0.5).floor() as i64).min(rows as i64 - 1);
                // d(sum G * cov) / d(u, v, h) and the plain sum (for the energy).
                let (mut s, mut su, mut sv, mut sh) = (0.0, 0.0, 0.0, 0.0);
                for r in r_lo..=r_hi {
                    let (fy, fyv, fyh) = coverage(v, h, r as f64);
                    if fy == 0.0 && fyv == 0.0 && fyh == 0.0 {
                        continue;
                    }
                    for c in c_lo..=c_hi {
                        let (fx, fxu, fxh) = coverage(u, h, c as f64);
                        let gv = cotangent[r as usize * cols + c as usize];
                        s += gv * fx * fy;
                        su += gv * fxu * fy;
                        sv += gv * fx * fyv;
                        sh += gv * (fxh * fy + fx * fyh);
                    }
                }
                let e = ray.e;
                // Energy: e = wb A^2 norm.
                grad.cp1_radius_m += s * 2.0 * wb * ray.a * self.norm * ray.da_dr1;
                if e == 0.0 {
                    continue;
                }
                let gu = e * su; // d/d u (pixels)
                let gvv = e * sv;
                let gh = e * sh;
                centre[0] += gu;
                centre[1] += gvv;
                let i = ray.idx;
                let (x, y) = (self.xs[i], self.ys[i]);
                // d(pixels)/d(slope) = f0 / p.
                let k = f0 / p;
                let (gr, dgr) = self.rot_grad(&g, sys.c0_m2, x, y);
                // Defocus: slope = defocus * (x, y); h = width / 2p.
                let d_defocus = k * (gu * x + gvv * y) + gh * g.dwidth / (2.0 * p);
                grad.focus_offset_d += d_defocus * (-kappa) + k * gvv * kappa * g.s;
                grad.focus_gain_d_per_cpx += d_defocus * (-kappa * g.ramp_gain_factor);
                grad.c0_m2 += k * (gu * gr[0] + gvv * gr[1]) * (-1.0 / sys.c0_m2);
                grad.plate_rotation_rad += -k * (gu * dgr[0] + gvv * dgr[1]);
                for (j, gz) in grad.zernike_waves.iter_mut().enumerate() {
                    *gz +=
                        k * o.wavelength_m * (gu * self.zgx[j * m + i] + gvv * self.zgy[j * m + i]);
                }
            }
        }
        PsfGrad {
            system: grad,
            centre,
        }
    }
}
