//! Modulation transfer of all-in-focus images on a sine bar target (`svaf-calib evaluate`
//! section 5, `docs/evaluation.md`).
//!
//! # Target
//! [`bar_target`] lays out vertical sine gratings `0.5 + 0.4 sin(2 pi f x)` (modulation 0.8) in
//! a grid: one column strip per depth (the target placed at several depths side by side) and one
//! band per spatial frequency `f` (cycles per pixel) within each strip. A sine target rather than
//! square bars: each patch then carries exactly one frequency, so its modulation *is* the MTF at
//! that frequency (a square bar's harmonics would mix in).
//!
//! # Measurement
//! [`modulation`] averages the rows of a patch's interior into a profile and fits
//! `a + b cos(2 pi f x) + c sin(2 pi f x)` by least squares (3x3 normal equations, exact for any
//! profile length); the modulation is `sqrt(b^2 + c^2) / a`. The MTF of an image at a patch is
//! its modulation divided by the target's (0.8). Patch interiors leave a margin of
//! [`MtfPatch::margin_px`] to the neighbouring patches, whose blurred light would otherwise leak
//! in. A blur that shifts the grating (the ramp tilt) changes the phase, not the modulation.
//!
//! Checked analytically: a sampled sinusoid's modulation is recovered to rounding, and a
//! `(2r+1)`-tap box average along x multiplies it by the Dirichlet kernel
//! `|sin(pi f L) / (L sin(pi f))|`, `L = 2r + 1`.

use crate::image::GreyImage;
use crate::simulator::Scene;

/// One patch of the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MtfPatch {
    /// Depth of the strip, dioptres.
    pub depth_d: f64,
    /// Grating frequency, cycles per pixel.
    pub freq_cpp: f64,
    /// Patch rectangle (whole patch), `(x, y) = (col, row)`.
    pub x0: usize,
    /// See `x0`.
    pub y0: usize,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Margin excluded from the measurement on every side, pixels.
    pub margin_px: usize,
}

/// Target modulation (`0.4 / 0.5`).
pub const TARGET_MODULATION: f64 = 0.8;

/// The sine bar target: `depths_d.len()` column strips of `strip_w` px and `freqs_cpp.len()`
/// bands of `band_h` px each. Returns the scene and its patches.
pub fn bar_target(
    strip_w: usize,
    band_h: usize,
    freqs_cpp: &[f64],
    depths_d: &[f64],
    margin_px: usize,
) -> (Scene, Vec<MtfPatch>) {
    let w = strip_w * depths_d.len();
    let h = band_h * freqs_cpp.len();
    let texture = GreyImage::from_fn(w, h, |x, y| {
        let f = freqs_cpp[(y / band_h).min(freqs_cpp.len() - 1)];
        (0.5 + 0.4 * (2.0 * std::f64::consts::PI * f * x as f64).sin()) as f32
    });
    let depth = GreyImage::from_fn(w, h, |x, _| {
        depths_d[(x / strip_w).min(depths_d.len() - 1)] as f32
    });
    let mut patches = Vec::new();
    for (i, &d) in depths_d.iter().enumerate() {
        for (j, &f) in freqs_cpp.iter().enumerate() {
            patches.push(MtfPatch {
                depth_d: d,
                freq_cpp: f,
                x0: i * strip_w,
                y0: j * band_h,
                width: strip_w,
                height: band_h,
                margin_px,
            });
        }
    }
    (
        Scene {
            texture,
            depth_d: depth,
        },
        patches,
    )
}

/// Least-squares fit of `a + b cos(2 pi f x) + c sin(2 pi f x)` to `profile` (x = index);
/// returns `(a, sqrt(b^2 + c^2))`.
pub fn fit_sinusoid(profile: &[f64], freq_cpp: f64) -> (f64, f64) {
    let mut m = nalgebra::Matrix3::<f64>::zeros();
    let mut r = nalgebra::Vector3::<f64>::zeros();
    for (x, &p) in profile.iter().enumerate() {
        let t = 2.0 * std::f64::consts::PI * freq_cpp * x as f64;
        let v = nalgebra::Vector3::new(1.0, t.cos(), t.sin());
        m += v * v.transpose();
        r += v * p;
    }
    match m.lu().solve(&r) {
        Some(s) => (s[0], (s[1] * s[1] + s[2] * s[2]).sqrt()),
        None => (f64::NAN, f64::NAN),
    }
}

/// Modulation of the grating of `patch` in `img` (interior only).
pub fn modulation(img: &GreyImage, patch: &MtfPatch) -> f64 {
    let m = patch.margin_px;
    let (x0, x1) = (patch.x0 + m, patch.x0 + patch.width - m);
    let (y0, y1) = (patch.y0 + m, patch.y0 + patch.height - m);
    let n = (y1 - y0) as f64;
    let profile: Vec<f64> = (x0..x1)
        .map(|x| (y0..y1).map(|y| img.get(x, y) as f64).sum::<f64>() / n)
        .collect();
    // Phase origin at the patch's first interior column: the fit is shift-invariant anyway.
    let (a, amp) = fit_sinusoid(&profile, patch.freq_cpp);
    amp / a
}

/// MTF of `img` at every patch: `modulation / TARGET_MODULATION`.
pub fn mtf(img: &GreyImage, patches: &[MtfPatch]) -> Vec<f64> {
    patches
        .iter()
        .map(|p| modulation(img, p) / TARGET_MODULATION)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_sinusoid_has_its_modulation() {
        for (f, a, b, phase) in [
            (0.05, 0.5, 0.2, 0.3),
            (0.21, 0.3, 0.1, 1.7),
            (0.4, 0.6, 0.5, 0.0),
        ] {
            let p: Vec<f64> = (0..77)
                .map(|x| a + b * (2.0 * std::f64::consts::PI * f * x as f64 + phase).cos())
                .collect();
            let (ma, mb) = fit_sinusoid(&p, f);
            assert!(
                (ma - a).abs() < 1e-12 && (mb - b).abs() < 1e-12,
                "{f}: {ma} {mb}"
            );
        }
    }

    #[test]
    fn box_blur_along_x_gives_the_dirichlet_kernel() {
        let freqs = [0.03, 0.08, 0.15, 0.3];
        let (scene, patches) = bar_target(120, 30, &freqs, &[1.0], 10);
        let t = &scene.texture;
        let unit = mtf(t, &patches);
        for u in &unit {
            assert!((u - 1.0).abs() < 1e-5, "target MTF {u}");
        }
        let r = 2usize;
        let l = (2 * r + 1) as f64;
        let (w, h) = t.size();
        let blurred = GreyImage::from_fn(w, h, |x, y| {
            let s: f32 = (0..=2 * r)
                .map(|k| t.get((x + k).clamp(r, w - 1 + r) - r, y))
                .sum();
            s / l as f32
        });
        for (p, m) in patches.iter().zip(mtf(&blurred, &patches)) {
            let pf = std::f64::consts::PI * p.freq_cpp;
            let want = ((pf * l).sin() / (l * pf.sin())).abs();
            assert!((m - want).abs() < 2e-4, "f {}: {m} vs {want}", p.freq_cpp);
        }
    }
}
