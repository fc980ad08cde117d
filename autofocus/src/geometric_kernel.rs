//! Geometric (ray-optics) blur kernel of the Split-Lohmann camera.
//!
//! A defocused point images as the effective aperture, scaled by its defocus
//! (`docs/physics.md#aperture-and-throughput`, `docs/physics.md#model-levels`):
//!
//! * Aperture in P2: the stop disk of radius R2 at the origin intersected with CP1's image, a disk
//!   of radius R1 shifted by `s = lambda f0 nu` (nu in cycles per metre on the SLM). The
//!   prototype's ramp runs along the SLM's y axis with the plates at 45 degrees, so `s` lies along
//!   the sensor's y axis (rows) and there is no astigmatism.
//! * Scale: pupil point `(x, y)` (metres) lands at sensor offset `g * D * (x, y)` with
//!   `g = f0 (f_obj / f0)^2 / pitch` pixels per (dioptre metre) and `D = depth - focus` (signed);
//!   the blur radius for the full stop is `f0 (f_obj/f0)^2 |D| R2 / pitch` pixels.
//! * Tilt: the image moves by `f0 * 3 s^2 / (sqrt(2) C0)` metres along +y (rows), whatever the
//!   sign of the ramp (`docs/physics.md#the-cubic-plates-and-the-ramp`, diagonal ramp).
//!
//! The kernel is uniform over the mapped shape, supersampled (`ns x ns` points per pixel, `ns`
//! chosen so the shape spans at least ~8 samples, at most 64), each sample splatted bilinearly
//! onto the pixel centres (a scene pixel is a unit box, a sensor pixel integrates over one: their
//! convolution is the tent), and energy-normalised so that the *full* aperture sums to 1 (a half
//! pupil then sums to its share of the light, about 0.5). Blur below 0.02 px is a delta at the
//! shifted centroid, split bilinearly, which is the same tent: the kernel is continuous in the
//! defocus (tested). A ramp so large that the disks no longer overlap gives an all-zero kernel.

use crate::kernel::{BlurKernel, Kernel, PupilPart};
use svaf_model::OpticsConfig;

/// The geometric kernel for a fixed optical configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GeometricKernel {
    /// Optics (f0, f_obj, R1, R2, C0, pitches, wavelength).
    pub optics: OpticsConfig,
    /// Cubic constant C0 used for the tilt (m^2); from the calibration when identified.
    pub c0_m2: f64,
    /// Radius of CP1's image in P2 (m); from the calibration when identified.
    pub cp1_radius_m: f64,
    /// Minimum supersampling per pixel axis.
    pub min_supersample: usize,
}

impl GeometricKernel {
    /// The kernel of `optics` with its nominal C0 and R1.
    pub fn new(optics: OpticsConfig) -> Self {
        Self {
            optics,
            c0_m2: optics.c0_m2,
            cp1_radius_m: optics.plate_aperture_radius_m,
            min_supersample: 4,
        }
    }

    /// Sensor pixels per (dioptre * pupil metre): `f0 (f_obj/f0)^2 / pitch`.
    pub fn scale_px_per_d_m(&self) -> f64 {
        self.optics.relay_focal_m * self.optics.defocus_scale() / self.optics.camera_pitch_m
    }

    /// CP1 image shift `s` in P2 (metres, along sensor y) for a ramp in cycles per SLM pixel.
    pub fn shift_m(&self, ramp_cycles_per_px: f64) -> f64 {
        self.optics
            .shift_m(ramp_cycles_per_px, self.optics.wavelength_m)
    }

    /// Lateral tilt of the image along +y (rows), in sensor pixels, for a ramp.
    pub fn tilt_px(&self, ramp_cycles_per_px: f64) -> f64 {
        let s = self.shift_m(ramp_cycles_per_px);
        self.optics.relay_focal_m * 3.0 * s * s
            / (std::f64::consts::SQRT_2 * self.c0_m2)
            / self.optics.camera_pitch_m
    }

    /// Whether pupil point `(x, y)` (metres) transmits for shift `s` and `part`.
    #[inline]
    pub fn in_aperture(&self, x: f64, y: f64, s: f64, part: PupilPart) -> bool {
        let r2 = self.optics.stop_radius_m;
        let r1 = self.cp1_radius_m;
        let inside = x * x + y * y <= r2 * r2 && x * x + (y - s) * (y - s) <= r1 * r1;
        inside
            && match part {
                PupilPart::Full => true,
                PupilPart::Left => x < 0.0,
                PupilPart::Right => x > 0.0,
            }
    }

    /// Area of the full aperture (m^2) for shift `s`, by the closed-form lens area.
    pub fn aperture_area_m2(&self, s: f64) -> f64 {
        lens_area(self.optics.stop_radius_m, self.cp1_radius_m, s.abs())
    }
}

/// Area of the intersection of disks of radii `a`, `b` whose centres are `d` apart.
pub fn lens_area(a: f64, b: f64, d: f64) -> f64 {
    use std::f64::consts::PI;
    if d >= a + b {
        return 0.0;
    }
    if d <= (a - b).abs() {
        let r = a.min(b);
        return PI * r * r;
    }
    let ca = ((d * d + a * a - b * b) / (2.0 * d * a))
        .clamp(-1.0, 1.0)
        .acos();
    let cb = ((d * d + b * b - a * a) / (2.0 * d * b))
        .clamp(-1.0, 1.0)
        .acos();
    let k = ((-d + a + b) * (d + a - b) * (d - a + b) * (d + a + b))
        .max(0.0)
        .sqrt();
    a * a * ca + b * b * cb - 0.5 * k
}

impl BlurKernel for GeometricKernel {
    /// Throughput relative to the rest state, area(A at s) / area(A at 0).
    fn throughput(&self, ramp_cycles_per_px: f64) -> f64 {
        self.aperture_area_m2(self.shift_m(ramp_cycles_per_px)) / self.aperture_area_m2(0.0)
    }

    fn blur_radius_px(&self, defocus_d: f64) -> f64 {
        self.scale_px_per_d_m() * defocus_d.abs() * self.optics.stop_radius_m
    }

    fn kernel(&self, defocus_d: f64, ramp_cycles_per_px: f64, part: PupilPart) -> Kernel {
        let s = self.shift_m(ramp_cycles_per_px);
        let tilt = self.tilt_px(ramp_cycles_per_px);
        let r2 = self.optics.stop_radius_m;
        let r1 = self.cp1_radius_m;
        let full_area = self.aperture_area_m2(s);
        if full_area <= 0.0 {
            return Kernel {
                data: vec![0.0],
                ..Kernel::delta()
            };
        }
        // Pupil bounding box of the (full) aperture.
        let (px0, px1) = (-r2.min(r1), r2.min(r1));
        let (py0, py1) = ((-r2).max(s - r1), r2.min(s + r1));
        let scale = self.scale_px_per_d_m() * defocus_d; // px per pupil metre, signed
        let blur = self.blur_radius_px(defocus_d);
        if blur < 0.02 {
            // Delta at the centroid of the part, bilinear.
            let (cx, cy) = pupil_centroid(self, s, part, (px0, px1, py0, py1));
            let frac = match part {
                PupilPart::Full => 1.0,
                _ => 0.5,
            };
            return bilinear_delta(scale * cx, scale * cy + tilt, frac);
        }
        // Sensor bounding box.
        let xs = [scale * px0, scale * px1];
        let ys = [scale * py0 + tilt, scale * py1 + tilt];
        let min_dx = xs[0].min(xs[1]).floor() as i64 - 1;
        let max_dx = xs[0].max(xs[1]).ceil() as i64 + 1;
        let min_dy = ys[0].min(ys[1]).floor() as i64 - 1;
        let max_dy = ys[0].max(ys[1]).ceil() as i64 + 1;
        let width = (max_dx - min_dx + 1) as usize;
        let height = (max_dy - min_dy + 1) as usize;
        let ns = ((8.0 / blur).ceil() as usize).clamp(self.min_supersample, 64);
        let inv = 1.0 / scale;
        let mut data = vec![0.0f32; width * height];
        let step = 1.0 / ns as f64;
        // Energy per sample: one sample covers (step)^2 px^2 = (step/|scale|)^2 m^2 of pupil.
        let sample_area = (step * inv).powi(2);
        let w_sample = sample_area / full_area;
        // Each pupil sample is splatted bilinearly onto the four nearest pixel centres (a
        // scene pixel is a unit box, integrated over a unit-box sensor pixel: their
        // convolution, a tent, weights the sample). At vanishing blur this is the bilinear
        // delta of the branch above, so the kernel is continuous in the defocus (rounding a
        // sub-pixel tilt to the nearest pixel would make it jump at the threshold;
        // `kernels_are_continuous_at_the_delta_threshold`,
        // `docs/notes/simulator-destination-focus.md`).
        // Samples lie on one grid `(m + 1/2) / ns` px; a pixel whose whole tent support
        // `[dx - 1, dx + 1]^2` lies inside the (convex) shape takes the full weight.
        let full = (ns * ns) as f64 * w_sample;
        let grid = |v: f64| ((v * ns as f64) - 0.5).ceil() as i64; // first m with (m + 1/2)/ns >= v
        for j in 0..height {
            let dy = (j as i64 + min_dy) as f64;
            for i in 0..width {
                let dx = (i as i64 + min_dx) as f64;
                let corner =
                    |ux: f64, uy: f64| self.in_aperture(ux * inv, (uy - tilt) * inv, s, part);
                if corner(dx - 1.0, dy - 1.0)
                    && corner(dx + 1.0, dy - 1.0)
                    && corner(dx - 1.0, dy + 1.0)
                    && corner(dx + 1.0, dy + 1.0)
                {
                    data[j * width + i] = full as f32;
                    continue;
                }
                let mut acc = 0.0f64;
                for b in grid(dy - 1.0)..grid(dy + 1.0) {
                    let uy = (b as f64 + 0.5) * step;
                    let ty = 1.0 - (uy - dy).abs();
                    let y = (uy - tilt) * inv;
                    if ty <= 0.0 || y < py0.min(py1) - 1e-12 || y > py0.max(py1) + 1e-12 {
                        continue;
                    }
                    for a in grid(dx - 1.0)..grid(dx + 1.0) {
                        let ux = (a as f64 + 0.5) * step;
                        let tx = 1.0 - (ux - dx).abs();
                        if tx > 0.0 && self.in_aperture(ux * inv, y, s, part) {
                            acc += tx * ty;
                        }
                    }
                }
                data[j * width + i] = (acc * w_sample) as f32;
            }
        }
        // Fix the sampling error of the total: rescale to the exact area fraction.
        let got: f64 = data.iter().map(|&v| v as f64).sum();
        let want = match part {
            PupilPart::Full => 1.0,
            _ => 0.5,
        };
        if got > 0.0 {
            let k = (want / got) as f32;
            data.iter_mut().for_each(|v| *v *= k);
        } else {
            let (cx, cy) = pupil_centroid(self, s, part, (px0, px1, py0, py1));
            return bilinear_delta(scale * cx, scale * cy + tilt, want);
        }
        Kernel {
            width,
            height,
            min_dx,
            min_dy,
            data,
        }
        .trimmed()
    }
}

/// Centroid of the aperture part in pupil metres (numerical, 64x64 samples).
fn pupil_centroid(
    k: &GeometricKernel,
    s: f64,
    part: PupilPart,
    bb: (f64, f64, f64, f64),
) -> (f64, f64) {
    let n = 64;
    let (mut sx, mut sy, mut c) = (0.0, 0.0, 0.0);
    for j in 0..n {
        let y = bb.2 + (bb.3 - bb.2) * (j as f64 + 0.5) / n as f64;
        for i in 0..n {
            let x = bb.0 + (bb.1 - bb.0) * (i as f64 + 0.5) / n as f64;
            if k.in_aperture(x, y, s, part) {
                sx += x;
                sy += y;
                c += 1.0;
            }
        }
    }
    if c == 0.0 {
        (0.0, 0.0)
    } else {
        (sx / c, sy / c)
    }
}

/// A delta of weight `w` at fractional offset `(cx, cy)`, split bilinearly over 4 pixels.
fn bilinear_delta(cx: f64, cy: f64, w: f64) -> Kernel {
    let x0 = cx.floor();
    let y0 = cy.floor();
    let fx = cx - x0;
    let fy = cy - y0;
    Kernel {
        width: 2,
        height: 2,
        min_dx: x0 as i64,
        min_dy: y0 as i64,
        data: vec![
            (w * (1.0 - fx) * (1.0 - fy)) as f32,
            (w * fx * (1.0 - fy)) as f32,
            (w * (1.0 - fx) * fy) as f32,
            (w * fx * fy) as f32,
        ],
    }
    .trimmed()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> GeometricKernel {
        GeometricKernel::new(OpticsConfig::prototype())
    }

    #[test]
    fn lens_area_matches_overlap_formula() {
        // docs/physics.md#aperture-and-throughput: equal radii, overlap fraction
        // (2/pi)(acos(q) - q sqrt(1-q^2)), q = d/2R.
        let r = 1.0;
        for &d in &[0.0, 0.3, 1.0, 1.7] {
            let q: f64 = d / (2.0 * r);
            let want = (2.0 / std::f64::consts::PI) * (q.acos() - q * (1.0 - q * q).sqrt());
            let got = lens_area(r, r, d) / (std::f64::consts::PI * r * r);
            assert!((got - want).abs() < 1e-12, "d={d}: {got} vs {want}");
        }
    }

    #[test]
    fn kernel_sums_to_one_and_radius_scales_with_defocus() {
        let g = k();
        for &d in &[0.1, 0.5, -0.5, 1.0] {
            let ker = g.kernel(d, 0.0, PupilPart::Full);
            assert!((ker.sum() - 1.0).abs() < 1e-5);
            // Width of the support ~ 2 * blur radius (+ up to 3 px: pixel coverage and the
            // scene pixel's tent).
            let r = g.blur_radius_px(d);
            assert!(
                (ker.width as f64 - 2.0 * r).abs() <= 3.5,
                "d={d} w={} r={r}",
                ker.width
            );
            // Rest state: centred.
            let (cx, cy) = ker.centroid();
            assert!(cx.abs() < 0.05 && cy.abs() < 0.05, "centroid {cx},{cy}");
        }
    }

    /// Weight of `k` at `(dx, dy)` (0 outside its box).
    fn at(k: &Kernel, dx: i64, dy: i64) -> f64 {
        let (i, j) = (dx - k.min_dx, dy - k.min_dy);
        if i < 0 || j < 0 || i >= k.width as i64 || j >= k.height as i64 {
            return 0.0;
        }
        k.data[j as usize * k.width + i as usize] as f64
    }

    #[test]
    fn kernels_are_continuous_at_the_delta_threshold() {
        // Just below 0.02 px of blur the kernel is a bilinear delta at the (tilted) centroid;
        // just above, the sampled shape. With a fractional tilt the two must agree: rounding
        // the tilt to the nearest pixel made a 0.001 D focus error cost 37 dB of PSNR.
        let g = k();
        for nu in [0.0, 0.07, 0.15, -0.11] {
            let tilt = g.tilt_px(nu);
            let d_per_px = 1.0 / g.blur_radius_px(1.0);
            let below = g.kernel(0.019 * d_per_px, nu, PupilPart::Full);
            for blur in [0.021, 0.05, 0.2] {
                let above = g.kernel(blur * d_per_px, nu, PupilPart::Full);
                let mut l1 = 0.0;
                for dy in -4..=8 {
                    for dx in -4..=4 {
                        l1 += (at(&below, dx, dy) - at(&above, dx, dy)).abs();
                    }
                }
                // A blur of b px moves at most ~b of the weight.
                assert!(
                    l1 < 0.02 + 2.0 * blur,
                    "nu {nu} (tilt {tilt:.3} px), blur {blur}: L1 {l1}"
                );
            }
        }
    }

    #[test]
    fn ramp_tilts_and_clips_the_kernel() {
        let g = k();
        let nu = 0.15;
        let tilt = g.tilt_px(nu);
        // Closed form of the brief: f0 * 3 s^2 / (sqrt 2 C0).
        let s = 530e-9 * 0.085 * nu / 3.74e-6;
        let want = 0.085 * 3.0 * s * s / (std::f64::consts::SQRT_2 * 1.9337e-2) / 3.72e-6;
        assert!((tilt - want).abs() < 1e-9 && tilt > 1.0);
        // In focus: a delta moved by the tilt (plus nothing else).
        let ker = g.kernel(0.0, nu, PupilPart::Full);
        let (cx, cy) = ker.centroid();
        assert!(
            cx.abs() < 1e-6 && (cy - tilt).abs() < 1e-3,
            "{cx} {cy} vs {tilt}"
        );
        // Defocused: the clipped aperture is narrower along y than x.
        let ker = g.kernel(1.0, nu, PupilPart::Full);
        let rows = (0..ker.height)
            .filter(|&j| (0..ker.width).any(|i| ker.data[j * ker.width + i] > 0.0))
            .count();
        let cols = (0..ker.width)
            .filter(|&i| (0..ker.height).any(|j| ker.data[j * ker.width + i] > 0.0))
            .count();
        assert!(rows + 4 < cols, "rows {rows} cols {cols}");
        // Throughput below 1 and equal to the area ratio.
        let t = g.throughput(nu);
        assert!(t < 0.95 && t > 0.5);
    }

    #[test]
    fn half_pupils_split_the_light_and_shift_with_defocus_sign() {
        let g = k();
        let l = g.kernel(0.5, 0.0, PupilPart::Left);
        let r = g.kernel(0.5, 0.0, PupilPart::Right);
        assert!((l.sum() - 0.5).abs() < 1e-5 && (r.sum() - 0.5).abs() < 1e-5);
        let (lx, _) = l.centroid();
        let (rx, _) = r.centroid();
        assert!(lx < -1.0 && rx > 1.0);
        let l2 = g.kernel(-0.5, 0.0, PupilPart::Left);
        assert!(
            l2.centroid().0 > 1.0,
            "sign of defocus flips the left view's shift"
        );
    }
}
