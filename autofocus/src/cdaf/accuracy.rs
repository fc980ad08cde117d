//! What the physics can give, and accuracy against the truth: the blur reach of depth edges,
//! textured pixels, their intersection, and per-iteration RMSE, PSNR and SSIM.

use super::labels::box_blur;
use super::params::CdafOutput;
use crate::image::GreyImage;
use crate::metrics;

/// Square-window half-widths (px) at which [`edge_reach_mask`] looks for depth differences:
/// steps of about `sqrt 2`, up to 256 px (8 D at 32 px/D).
pub const REACH_RADII_PX: [usize; 16] =
    [1, 2, 3, 4, 6, 8, 11, 16, 23, 32, 45, 64, 91, 128, 181, 256];

/// Pixels within the blur reach of a depth edge: `p` is flagged when, for some half-width `r` of
/// [`REACH_RADII_PX`], the `(2r + 1)^2` square around `p` (clipped to the image) holds a pixel `q`
/// with `scale * px_per_d * |D(q) - D(p)| >= r`, i.e. `q`'s light, blurred by the disk it makes
/// when the camera focuses at `p`'s depth (radius `px_per_d` px per dioptre of defocus), can
/// reach `p` (up to the square's corners and the sampled radii). Within that reach the contrast
/// at `p` mixes two depths and the physics does not give `p`'s depth alone. Smooth slopes whose
/// depth changes by less than `1 / (scale px_per_d)` D per pixel are never flagged.
pub fn edge_reach_mask(depth_d: &GreyImage, px_per_d: f64, scale: f64) -> Vec<bool> {
    let (w, h) = depth_d.size();
    let mut out = vec![false; w * h];
    let k = (scale * px_per_d) as f32;
    for &r in &REACH_RADII_PX {
        if r > w.max(h) {
            break;
        }
        let (mn, mx) = window_min_max(&depth_d.data, w, h, r);
        for i in 0..w * h {
            let d = depth_d.data[i];
            if !out[i] && k * (mx[i] - d).max(d - mn[i]) >= r as f32 {
                out[i] = true;
            }
        }
    }
    out
}

/// The definition of [`edge_reach_mask`] evaluated directly (slow twin, for tests).
pub fn edge_reach_mask_naive(depth_d: &GreyImage, px_per_d: f64, scale: f64) -> Vec<bool> {
    let (w, h) = depth_d.size();
    let k = (scale * px_per_d) as f32;
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as i64, (i / w) as i64);
            let d = depth_d.data[i];
            REACH_RADII_PX.iter().any(|&r| {
                let r = r as i64;
                (y - r..=y + r).any(|yy| {
                    (x - r..=x + r).any(|xx| {
                        xx >= 0
                            && yy >= 0
                            && xx < w as i64
                            && yy < h as i64
                            && k * (depth_d.get(xx as usize, yy as usize) - d).abs() >= r as f32
                    })
                })
            })
        })
        .collect()
}

/// Minimum and maximum over `(2r + 1)^2` squares clipped to the image (separable, monotone
/// deques: O(n) per pass).
fn window_min_max(v: &[f32], w: usize, h: usize, r: usize) -> (Vec<f32>, Vec<f32>) {
    fn pass(
        src: &[f32],
        n: usize,
        stride: usize,
        count: usize,
        step: usize,
        r: usize,
        max: bool,
    ) -> Vec<f32> {
        let mut out = vec![0.0f32; src.len()];
        let mut dq: std::collections::VecDeque<usize> = std::collections::VecDeque::new();
        let better = |a: f32, b: f32| if max { a >= b } else { a <= b };
        for i in 0..count {
            dq.clear();
            let at = |j: usize| src[i * step + j * stride];
            let mut next = 0usize; // next index to push
            for j in 0..n {
                let hi = (j + r).min(n - 1);
                while next <= hi {
                    let v = at(next);
                    while let Some(&b) = dq.back() {
                        if better(v, at(b)) {
                            dq.pop_back();
                        } else {
                            break;
                        }
                    }
                    dq.push_back(next);
                    next += 1;
                }
                while let Some(&f) = dq.front() {
                    if f + r < j {
                        dq.pop_front();
                    } else {
                        break;
                    }
                }
                out[i * step + j * stride] = at(*dq.front().expect("window not empty"));
            }
        }
        out
    }
    let mn = pass(&pass(v, w, 1, h, w, r, false), h, w, w, 1, r, false);
    let mx = pass(&pass(v, w, 1, h, w, r, true), h, w, w, 1, r, true);
    (mn, mx)
}

/// Local standard deviation of `img` over the `(2r + 1)^2` box around every pixel (replicated
/// borders), from box means of the values and their squares.
pub fn local_std(img: &GreyImage, r: usize) -> Vec<f64> {
    let m = box_blur(img, r);
    let sq = GreyImage {
        width: img.width,
        height: img.height,
        data: img.data.iter().map(|v| v * v).collect(),
    };
    let m2 = box_blur(&sq, r);
    m.data
        .iter()
        .zip(&m2.data)
        .map(|(&a, &b)| (b as f64 - (a as f64).powi(2)).max(0.0).sqrt())
        .collect()
}

/// Pixels whose scene texture has a local standard deviation ([`local_std`]) of at least
/// `min_std`: where contrast can be measured at all. A pixel below it is textureless at that
/// scale; its depth comes from neighbours, not from physics.
pub fn textured_mask(texture: &GreyImage, r: usize, min_std: f64) -> Vec<bool> {
    local_std(texture, r)
        .iter()
        .map(|&s| s >= min_std)
        .collect()
}

/// Depth error that the physics can give: pixels that are textured ([`textured_mask`], 9x9 box,
/// std >= `min_std`) and outside the blur reach of depth edges ([`edge_reach_mask`], scale 1).
pub fn measurable_mask(
    texture: &GreyImage,
    depth_d: &GreyImage,
    px_per_d: f64,
    min_std: f64,
) -> Vec<bool> {
    textured_mask(texture, 4, min_std)
        .iter()
        .zip(edge_reach_mask(depth_d, px_per_d, 1.0))
        .map(|(&t, e)| t && !e)
        .collect()
}

/// Accuracy of one result against the truth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Accuracy {
    /// Captures used.
    pub captures: usize,
    /// Depth RMSE over all pixels, dioptres.
    pub depth_rmse_d: f64,
    /// All-in-focus PSNR against the oracle capture, dB (data range 1).
    pub aif_psnr_db: f64,
    /// All-in-focus SSIM against the oracle capture.
    pub aif_ssim: f64,
}

/// Accuracy of every iteration of `out` against the true depth and an oracle all-in-focus image
/// (the camera focused at every pixel's true depth).
pub fn accuracy(out: &CdafOutput, truth_d: &GreyImage, oracle: &GreyImage) -> Vec<Accuracy> {
    out.history
        .iter()
        .map(|r| Accuracy {
            captures: r.captures,
            depth_rmse_d: metrics::rmse(&r.depth_d, truth_d),
            aif_psnr_db: metrics::psnr(&r.all_in_focus, oracle, 1.0),
            aif_ssim: metrics::ssim(&r.all_in_focus, oracle, 1.0),
        })
        .collect()
}
