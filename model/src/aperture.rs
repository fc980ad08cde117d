//! Effective aperture and throughput of the Split-Lohmann lens versus ramp
//! (`docs/physics.md#aperture-and-throughput`).
//!
//! The pupil in P2 is the intersection of the stop (radius R2, centred) and CP1's clear aperture
//! imaged there (radius R1, displaced by `s = lambda f0 nu` along the ramp axis, sensor y).
//!
//! - [`throughput`]: `area(A(nu)) / area(A(0))`, closed form (circle-circle lens area).
//! - [`effective_f_number`]: `f0 / D_eff` with `D_eff` the equal-area diameter.
//! - [`aperture_mask`]: the shape itself on a grid (what the bokeh looks like).
//! - [`slm_efficiency`]: the fraction of light a pixelated ramp of period `1/nu` SLM pixels sends
//!   into the intended order, `sinc^2(nu)`, an optional extra factor (`docs/physics.md#slm-ramps`).
//!
//! Radii and shifts in metres, ramps in cycles per SLM pixel.

use crate::config::OpticsConfig;
use crate::error::ModelError;
use std::f64::consts::PI;

/// Area (m^2) of the intersection of two disks of radii `r1`, `r2` whose centres are `d` apart.
pub fn disk_intersection_area(r1: f64, r2: f64, d: f64) -> f64 {
    let d = d.abs();
    if d >= r1 + r2 {
        return 0.0;
    }
    let (small, large) = if r1 < r2 { (r1, r2) } else { (r2, r1) };
    if d <= large - small {
        return PI * small * small;
    }
    let a1 = ((d * d + r1 * r1 - r2 * r2) / (2.0 * d * r1))
        .clamp(-1.0, 1.0)
        .acos();
    let a2 = ((d * d + r2 * r2 - r1 * r1) / (2.0 * d * r2))
        .clamp(-1.0, 1.0)
        .acos();
    let tri = 0.5
        * ((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2))
            .max(0.0)
            .sqrt();
    r1 * r1 * a1 + r2 * r2 * a2 - tri
}

/// Aperture figures at one ramp.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ApertureAt {
    /// Ramp, cycles per SLM pixel.
    pub ramp_cycles_per_px: f64,
    /// Shift of CP1's image in P2, metres.
    pub shift_m: f64,
    /// Open area in P2, m^2.
    pub area_m2: f64,
    /// Area relative to the rest state.
    pub throughput: f64,
    /// f0 over the equal-area diameter.
    pub effective_f_number: f64,
    /// Extent of the aperture along the ramp axis (y), metres.
    pub height_m: f64,
    /// Extent across the ramp axis (x), metres.
    pub width_m: f64,
}

/// Aperture figures for CP1 radius `cp1_radius_m` at ramp `ramp_cycles_per_px` (design
/// wavelength).
pub fn aperture_at(
    optics: &OpticsConfig,
    cp1_radius_m: f64,
    ramp_cycles_per_px: f64,
) -> ApertureAt {
    let r2 = optics.stop_radius_m;
    let r1 = cp1_radius_m;
    let s = optics.shift_m(ramp_cycles_per_px, optics.wavelength_m);
    let area = disk_intersection_area(r1, r2, s);
    let rest = disk_intersection_area(r1, r2, 0.0);
    // Extent along y: from max(-r2, s - r1) to min(r2, s + r1).
    let height = ((r2).min(s + r1) - (-r2).max(s - r1)).max(0.0);
    // Width across: the widest chord, at the y where both disks are widest together.
    let width = if area <= 0.0 {
        0.0
    } else {
        // The chord of the lens is widest on the radical line or at a disk centre inside both.
        let y_rad = (s * s + r2 * r2 - r1 * r1) / (2.0 * s.abs().max(1e-300)) * s.signum();
        let chord = |y: f64| {
            let c2 = (r2 * r2 - y * y).max(0.0).sqrt();
            let c1 = (r1 * r1 - (y - s) * (y - s)).max(0.0).sqrt();
            2.0 * c1.min(c2)
        };
        let mut best: f64 = 0.0;
        for y in [0.0, s, if s != 0.0 { y_rad } else { 0.0 }] {
            best = best.max(chord(y));
        }
        best
    };
    let d_eff = 2.0 * (area / PI).sqrt();
    ApertureAt {
        ramp_cycles_per_px,
        shift_m: s,
        area_m2: area,
        throughput: if rest > 0.0 { area / rest } else { 0.0 },
        effective_f_number: if d_eff > 0.0 {
            optics.relay_focal_m / d_eff
        } else {
            f64::INFINITY
        },
        height_m: height,
        width_m: width,
    }
}

/// Throughput relative to the rest state at `ramp_cycles_per_px`.
pub fn throughput(optics: &OpticsConfig, cp1_radius_m: f64, ramp_cycles_per_px: f64) -> f64 {
    aperture_at(optics, cp1_radius_m, ramp_cycles_per_px).throughput
}

/// Effective f-number at `ramp_cycles_per_px`.
pub fn effective_f_number(
    optics: &OpticsConfig,
    cp1_radius_m: f64,
    ramp_cycles_per_px: f64,
) -> f64 {
    aperture_at(optics, cp1_radius_m, ramp_cycles_per_px).effective_f_number
}

/// The smallest `|nu| >= 0` at which the throughput falls to `level` (0 < level < 1), by
/// bisection on `[0, 0.5]`; `None` if it stays above `level` up to the SLM's Nyquist limit.
pub fn ramp_for_throughput(optics: &OpticsConfig, cp1_radius_m: f64, level: f64) -> Option<f64> {
    let f = |nu: f64| throughput(optics, cp1_radius_m, nu) - level;
    let (mut lo, mut hi) = (0.0, 0.5);
    if f(hi) > 0.0 {
        return None;
    }
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if f(mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(0.5 * (lo + hi))
}

/// Diffraction efficiency of a pixelated ramp into its intended order: `sinc^2(nu)` with
/// `sinc(x) = sin(pi x) / (pi x)` (0.81 at a 4-pixel period).
pub fn slm_efficiency(ramp_cycles_per_px: f64) -> f64 {
    let x = PI * ramp_cycles_per_px;
    if x.abs() < 1e-12 {
        1.0
    } else {
        (x.sin() / x).powi(2)
    }
}

/// The aperture as an `n x n` grid of area fractions (anti-aliased by 4x4 supersampling),
/// spanning the stop's bounding box; row-major, rows along y (the ramp axis).
pub fn aperture_mask(
    optics: &OpticsConfig,
    cp1_radius_m: f64,
    ramp_cycles_per_px: f64,
    n: usize,
) -> Result<Vec<f64>, ModelError> {
    if n == 0 {
        return Err(ModelError::OutOfRange {
            name: "mask size".into(),
            got: 0.0,
            expected: "at least one pixel".into(),
        });
    }
    let r2 = optics.stop_radius_m;
    let s = optics.shift_m(ramp_cycles_per_px, optics.wavelength_m);
    let h = 2.0 * r2 / n as f64;
    let sub = 4;
    let mut out = vec![0.0; n * n];
    for iy in 0..n {
        for ix in 0..n {
            let mut acc = 0.0;
            for sy in 0..sub {
                for sx in 0..sub {
                    let x = -r2 + (ix as f64 + (sx as f64 + 0.5) / sub as f64) * h;
                    let y = -r2 + (iy as f64 + (sy as f64 + 0.5) / sub as f64) * h;
                    if x * x + y * y <= r2 * r2
                        && x * x + (y - s) * (y - s) <= cp1_radius_m * cp1_radius_m
                    {
                        acc += 1.0;
                    }
                }
            }
            out[iy * n + ix] = acc / (sub * sub) as f64;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equal_disks_match_the_closed_form_of_optics_md() {
        let r = 6.25e-3;
        for d in [0.0, 1e-3, 3e-3, 7e-3, 12e-3] {
            let q: f64 = d / (2.0 * r);
            let frac = 2.0 / PI * (q.acos() - q * (1.0 - q * q).sqrt());
            let got = disk_intersection_area(r, r, d) / (PI * r * r);
            assert!((got - frac).abs() < 1e-12, "d={d}: {got} vs {frac}");
        }
    }

    #[test]
    fn mask_area_matches_closed_form() {
        let o = OpticsConfig::prototype();
        for nu in [0.0, 0.1, -0.2] {
            let m = aperture_mask(&o, 6.0e-3, nu, 400).unwrap();
            let h = 2.0 * o.stop_radius_m / 400.0;
            let area: f64 = m.iter().sum::<f64>() * h * h;
            let want = aperture_at(&o, 6.0e-3, nu).area_m2;
            assert!(
                (area / want - 1.0).abs() < 2e-3,
                "nu={nu}: {area} vs {want}"
            );
        }
    }

    #[test]
    fn prototype_rest_f_number_and_efficiency() {
        let o = OpticsConfig::prototype();
        let a = aperture_at(&o, o.plate_aperture_radius_m, 0.0);
        assert!((a.effective_f_number - 6.8).abs() < 1e-9);
        assert!((slm_efficiency(0.25) - 0.8106).abs() < 1e-3);
        let nu = ramp_for_throughput(&o, o.plate_aperture_radius_m, 0.76).unwrap();
        assert!((throughput(&o, o.plate_aperture_radius_m, nu) - 0.76).abs() < 1e-9);
        assert!((throughput(&o, o.plate_aperture_radius_m, -nu) - 0.76).abs() < 1e-9);
    }
}
