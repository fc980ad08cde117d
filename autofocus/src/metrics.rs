//! Image and depth accuracy: PSNR, SSIM (Wang et al. 2004), RMSE.
//!
//! SSIM uses an 11x11 Gaussian window (sigma 1.5, truncated, normalised, replicated borders),
//! `C1 = (0.01 L)^2`, `C2 = (0.03 L)^2` with data range `L`; the fast path is separable, and
//! [`ssim_naive`] evaluates every window directly.
//!
//! [`region_oracle_sq`] is the floor of a region-wise focus map: every region at its own true
//! surface, which no per-region estimate can beat (its twin in the tests is a per-region SVD
//! least-squares fit).
//!
//! [`image_optimal_focus`] (file `metrics/image_optimal.rs`) finds the focus that serves the
//! image best at every pixel, to report beside the depth error against the truth.
//!
//! [`quality`] holds the measures a depth edge cannot dominate: the gross-error share on
//! textured pixels and the RMSE away from depth edges ([`AfQuality`]).

mod image_optimal;
pub mod quality;
use image_optimal::box_mean;
pub use image_optimal::{depth_on_layers, image_optimal_focus, ImageOptimalFocus};
pub use quality::{gross_error_share, textured_mask, AfQuality};

use crate::image::GreyImage;
use crate::superpixel::Segmentation;

/// Root-mean-square difference.
pub fn rmse(a: &GreyImage, b: &GreyImage) -> f64 {
    rmse_masked(a, b, None)
}

/// RMSE over pixels where `mask` is true (all when `None`).
pub fn rmse_masked(a: &GreyImage, b: &GreyImage, mask: Option<&[bool]>) -> f64 {
    assert_eq!(a.size(), b.size(), "rmse sizes");
    let (mut s, mut n) = (0.0f64, 0usize);
    for (i, (&x, &y)) in a.data.iter().zip(&b.data).enumerate() {
        if mask.is_none_or(|m| m[i]) {
            s += ((x - y) as f64).powi(2);
            n += 1;
        }
    }
    (s / n.max(1) as f64).sqrt()
}

/// PSNR in dB for data range `peak`.
pub fn psnr(a: &GreyImage, b: &GreyImage, peak: f64) -> f64 {
    let e = rmse(a, b);
    if e == 0.0 {
        f64::INFINITY
    } else {
        20.0 * (peak / e).log10()
    }
}

fn gauss_taps() -> [f64; 11] {
    let mut t = [0.0; 11];
    for (i, v) in t.iter_mut().enumerate() {
        let d = i as f64 - 5.0;
        *v = (-d * d / (2.0 * 1.5 * 1.5)).exp();
    }
    let s: f64 = t.iter().sum();
    t.map(|v| v / s)
}

fn blur_sep(v: &[f64], w: usize, h: usize, t: &[f64; 11]) -> Vec<f64> {
    let mut tmp = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (k, &tk) in t.iter().enumerate() {
                let xx = (x as i64 + k as i64 - 5).clamp(0, w as i64 - 1) as usize;
                s += tk * v[y * w + xx];
            }
            tmp[y * w + x] = s;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut s = 0.0;
            for (k, &tk) in t.iter().enumerate() {
                let yy = (y as i64 + k as i64 - 5).clamp(0, h as i64 - 1) as usize;
                s += tk * tmp[yy * w + x];
            }
            out[y * w + x] = s;
        }
    }
    out
}

fn ssim_px(mx: f64, my: f64, sxx: f64, syy: f64, sxy: f64, range: f64) -> f64 {
    let c1 = (0.01 * range).powi(2);
    let c2 = (0.03 * range).powi(2);
    let vx = sxx - mx * mx;
    let vy = syy - my * my;
    let cxy = sxy - mx * my;
    ((2.0 * mx * my + c1) * (2.0 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
}

/// Mean SSIM of `a` against `b` for data range `range`.
pub fn ssim(a: &GreyImage, b: &GreyImage, range: f64) -> f64 {
    assert_eq!(a.size(), b.size(), "ssim sizes");
    let (w, h) = a.size();
    let t = gauss_taps();
    let x: Vec<f64> = a.data.iter().map(|&v| v as f64).collect();
    let y: Vec<f64> = b.data.iter().map(|&v| v as f64).collect();
    let xx: Vec<f64> = x.iter().map(|v| v * v).collect();
    let yy: Vec<f64> = y.iter().map(|v| v * v).collect();
    let xy: Vec<f64> = x.iter().zip(&y).map(|(p, q)| p * q).collect();
    let (mx, my) = (blur_sep(&x, w, h, &t), blur_sep(&y, w, h, &t));
    let (sxx, syy, sxy) = (
        blur_sep(&xx, w, h, &t),
        blur_sep(&yy, w, h, &t),
        blur_sep(&xy, w, h, &t),
    );
    let s: f64 = (0..w * h)
        .map(|i| ssim_px(mx[i], my[i], sxx[i], syy[i], sxy[i], range))
        .sum();
    s / (w * h) as f64
}

/// Direct twin of [`ssim`]: every 11x11 window summed explicitly.
pub fn ssim_naive(a: &GreyImage, b: &GreyImage, range: f64) -> f64 {
    let (w, h) = a.size();
    let t = gauss_taps();
    let mut total = 0.0;
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            let (mut mx, mut my, mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0, 0.0, 0.0);
            for j in 0..11i64 {
                for i in 0..11i64 {
                    let wgt = t[i as usize] * t[j as usize];
                    let xx = (x + i - 5).clamp(0, w as i64 - 1) as usize;
                    let yy = (y + j - 5).clamp(0, h as i64 - 1) as usize;
                    let p = a.get(xx, yy) as f64;
                    let q = b.get(xx, yy) as f64;
                    mx += wgt * p;
                    my += wgt * q;
                    sxx += wgt * p * p;
                    syy += wgt * q * q;
                    sxy += wgt * p * q;
                }
            }
            total += ssim_px(mx, my, sxx, syy, sxy, range);
        }
    }
    total / (w * h) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ssim_fast_equals_naive_and_identity_is_one() {
        let a = crate::scenes::texture(23, 17, 1);
        let b = crate::scenes::texture(23, 17, 2);
        assert!((ssim(&a, &b, 1.0) - ssim_naive(&a, &b, 1.0)).abs() < 1e-10);
        assert!((ssim(&a, &a, 1.0) - 1.0).abs() < 1e-12);
        assert!(ssim(&a, &b, 1.0) < 0.5);
        assert_eq!(psnr(&a, &a, 1.0), f64::INFINITY);
        let c = GreyImage::from_fn(23, 17, |x, y| a.get(x, y) + 0.01);
        assert!((psnr(&a, &c, 1.0) - 40.0).abs() < 1e-3);
    }
}

/// Pixels farther than `margin_px` (Chebyshev distance) from a depth edge, where neighbouring
/// depths (4-connected) differ by more than `jump_d` dioptres: the mask over which a
/// per-region depth estimate can be expected to hold. Near an edge a defocused near object's
/// light spreads over its neighbour (`docs/physics.md#the-optical-layout`), so depth there is
/// ambiguous.
pub fn away_from_depth_edges(depth: &GreyImage, jump_d: f32, margin_px: usize) -> Vec<bool> {
    let (w, h) = depth.size();
    // Distance to the nearest edge pixel along rows, then the max over a column window.
    let mut edge_row = vec![usize::MAX; w * h];
    for y in 0..h {
        let row = &mut edge_row[y * w..(y + 1) * w];
        let is_edge = |x: usize| {
            let d = depth.get(x, y);
            (x + 1 < w && (depth.get(x + 1, y) - d).abs() > jump_d)
                || (x > 0 && (depth.get(x - 1, y) - d).abs() > jump_d)
                || (y + 1 < h && (depth.get(x, y + 1) - d).abs() > jump_d)
                || (y > 0 && (depth.get(x, y - 1) - d).abs() > jump_d)
        };
        let mut last = None::<usize>;
        for x in 0..w {
            if is_edge(x) {
                last = Some(x);
            }
            row[x] = last.map_or(usize::MAX, |l| x - l);
        }
        let mut next = None::<usize>;
        for x in (0..w).rev() {
            if is_edge(x) {
                next = Some(x);
            }
            if let Some(n) = next {
                row[x] = row[x].min(n - x);
            }
        }
    }
    (0..w * h)
        .map(|i| {
            let (x, y) = (i % w, i / w);
            let y0 = y.saturating_sub(margin_px);
            let y1 = (y + margin_px).min(h - 1);
            (y0..=y1).all(|yy| edge_row[yy * w + x] > margin_px)
        })
        .collect()
}

/// The oracle region-wise focus maps of `seg` against the per-pixel `truth` (dioptres):
/// every region at its mean true depth (`constant`) and at the least-squares plane through
/// its true depths, `z = a + b x + c y` in pixel coordinates `(x, y) = (col, row)`
/// (`planar`; a region of fewer than 3 pixels, or whose pixels lie on a line, takes its
/// mean). Returns the squared error of each pixel under each, in `seg.labels` order, so that
/// callers can take the RMS over any mask. No estimator whose focus map is one such surface
/// per region can beat these on `seg`.
///
/// # Panics
/// If `truth` and `seg` differ in size.
pub fn region_oracle_sq(seg: &Segmentation, truth: &GreyImage) -> (Vec<f64>, Vec<f64>) {
    assert_eq!(
        (seg.width, seg.height),
        truth.size(),
        "segmentation vs truth size"
    );
    let w = seg.width;
    // Per region, coordinates centred on the image: sums of 1, x, y, xx, xy, yy, d, xd, yd.
    let mut s = vec![[0.0f64; 9]; seg.n_labels];
    let (cx, cy) = (0.5 * w as f64, 0.5 * seg.height as f64);
    for (i, &l) in seg.labels.iter().enumerate() {
        let (x, y) = ((i % w) as f64 - cx, (i / w) as f64 - cy);
        let d = truth.data[i] as f64;
        let a = &mut s[l as usize];
        for (k, v) in [1.0, x, y, x * x, x * y, y * y, d, x * d, y * d]
            .iter()
            .enumerate()
        {
            a[k] += v;
        }
    }
    let planes: Vec<[f64; 3]> = s
        .iter()
        .map(|a| {
            let m = nalgebra::Matrix3::new(a[0], a[1], a[2], a[1], a[3], a[4], a[2], a[4], a[5]);
            let b = nalgebra::Vector3::new(a[6], a[7], a[8]);
            // A region on a line has a singular (or all but singular) normal matrix.
            let det = m.determinant();
            match m.lu().solve(&b) {
                Some(p) if a[0] >= 3.0 && det.abs() > 1e-9 * a[0].powi(3) => [p[0], p[1], p[2]],
                _ => [a[6] / a[0].max(1.0), 0.0, 0.0],
            }
        })
        .collect();
    let mut constant = Vec::with_capacity(seg.labels.len());
    let mut planar = Vec::with_capacity(seg.labels.len());
    for (i, &l) in seg.labels.iter().enumerate() {
        let (x, y) = ((i % w) as f64 - cx, (i / w) as f64 - cy);
        let d = truth.data[i] as f64;
        let a = &s[l as usize];
        let p = &planes[l as usize];
        constant.push((d - a[6] / a[0]).powi(2));
        planar.push((d - (p[0] + p[1] * x + p[2] * y)).powi(2));
    }
    (constant, planar)
}

/// Root of the mean of `sq` over the pixels where `mask` is true (all when `None`).
pub fn rms_of_sq(sq: &[f64], mask: Option<&[bool]>) -> f64 {
    let (mut s, mut n) = (0.0, 0usize);
    for (i, &e) in sq.iter().enumerate() {
        if mask.is_none_or(|m| m[i]) {
            s += e;
            n += 1;
        }
    }
    (s / n.max(1) as f64).sqrt()
}

#[cfg(test)]
mod oracle_tests {
    use super::*;

    /// Per region, the least-squares plane by SVD of its design matrix `[1 x y]` (the naive
    /// twin of the normal equations).
    fn naive_planar_sq(seg: &Segmentation, truth: &GreyImage) -> Vec<f64> {
        let w = seg.width;
        let mut out = vec![0.0; seg.labels.len()];
        for l in 0..seg.n_labels as u32 {
            let idx: Vec<usize> = (0..seg.labels.len())
                .filter(|&i| seg.labels[i] == l)
                .collect();
            let a = nalgebra::DMatrix::from_fn(idx.len(), 3, |r, c| match c {
                0 => 1.0,
                1 => (idx[r] % w) as f64,
                _ => (idx[r] / w) as f64,
            });
            let b = nalgebra::DVector::from_fn(idx.len(), |r, _| truth.data[idx[r]] as f64);
            let p = a
                .clone()
                .svd(true, true)
                .solve(&b, 1e-12)
                .expect("svd solve");
            let fit = &a * p;
            for (r, &i) in idx.iter().enumerate() {
                out[i] = (b[r] - fit[r]).powi(2);
            }
        }
        out
    }

    #[test]
    fn the_region_oracle_matches_a_per_region_svd_fit_and_is_exact_on_planes() {
        // Regions: three vertical bands and a square, over a depth with a step, a slant and a
        // seeded texture of depth noise.
        let (w, h) = (37, 23);
        let labels: Vec<u32> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if (8..16).contains(&x) && (5..12).contains(&y) {
                    3
                } else {
                    (x * 3 / w) as u32
                }
            })
            .collect();
        let seg = Segmentation {
            width: w,
            height: h,
            labels,
            n_labels: 4,
        };
        let noise = crate::scenes::texture(w, h, 7);
        let truth = GreyImage::from_fn(w, h, |x, y| {
            let step = if x > 20 { 1.5 } else { 0.5 };
            step + 0.03 * x as f32 - 0.02 * y as f32 + 0.3 * noise.get(x, y)
        });
        let (constant, planar) = region_oracle_sq(&seg, &truth);
        let naive = naive_planar_sq(&seg, &truth);
        for (i, (&a, &b)) in planar.iter().zip(&naive).enumerate() {
            assert!((a - b).abs() < 1e-9, "pixel {i}: {a} vs {b}");
        }
        // The constant floor is each region's variance, never below the planar one.
        let means = crate::regions::mean_per_region(&seg, &truth);
        for (i, &l) in seg.labels.iter().enumerate() {
            let want = (truth.data[i] as f64 - means[l as usize]).powi(2);
            assert!((constant[i] - want).abs() < 1e-9, "pixel {i}");
        }
        assert!(rms_of_sq(&planar, None) < rms_of_sq(&constant, None));
        // A plane per region is its own floor.
        let plane = GreyImage::from_fn(w, h, |x, y| 1.0 + 0.05 * x as f32 + 0.01 * y as f32);
        let (c, p) = region_oracle_sq(&seg, &plane);
        assert!(rms_of_sq(&p, None) < 1e-6);
        assert!(rms_of_sq(&c, None) > 0.1);
        // A mask picks its pixels.
        let mask: Vec<bool> = (0..w * h).map(|i| i % w > 20).collect();
        let want = (constant
            .iter()
            .zip(&mask)
            .filter(|(_, &m)| m)
            .map(|(e, _)| e)
            .sum::<f64>()
            / mask.iter().filter(|&&m| m).count() as f64)
            .sqrt();
        assert!((rms_of_sq(&constant, Some(&mask)) - want).abs() < 1e-12);
        // A region on a line (one column) has no plane through it: it takes its mean.
        let column = Segmentation {
            width: w,
            height: h,
            labels: (0..w * h).map(|i| (i % w == 30) as u32).collect(),
            n_labels: 2,
        };
        let (c, p) = region_oracle_sq(&column, &truth);
        let on_line: Vec<bool> = (0..w * h).map(|i| i % w == 30).collect();
        assert!(rms_of_sq(&c, Some(&on_line)) > 0.01);
        assert_eq!(rms_of_sq(&p, Some(&on_line)), rms_of_sq(&c, Some(&on_line)));
    }
}

#[cfg(test)]
mod edge_tests {
    use super::*;

    #[test]
    fn away_from_depth_edges_matches_brute_force() {
        let (w, h) = (40, 30);
        let depth = GreyImage::from_fn(w, h, |x, y| {
            if (x as i64 - 25).pow(2) + (y as i64 - 12).pow(2) < 49 || x < 6 {
                3.0
            } else {
                1.0 + 0.01 * x as f32
            }
        });
        let m = 3;
        let got = away_from_depth_edges(&depth, 0.3, m);
        let is_edge = |x: i64, y: i64| {
            let d = depth.get(x as usize, y as usize);
            [(1, 0), (-1, 0), (0, 1), (0, -1)].iter().any(|&(dx, dy)| {
                let (xx, yy) = (x + dx, y + dy);
                xx >= 0
                    && yy >= 0
                    && xx < w as i64
                    && yy < h as i64
                    && (depth.get(xx as usize, yy as usize) - d).abs() > 0.3
            })
        };
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                let want = (-(m as i64)..=m as i64).all(|dy| {
                    (-(m as i64)..=m as i64).all(|dx| {
                        let (xx, yy) = (x + dx, y + dy);
                        xx < 0 || yy < 0 || xx >= w as i64 || yy >= h as i64 || !is_edge(xx, yy)
                    })
                });
                assert_eq!(got[(y as usize) * w + x as usize], want, "({x}, {y})");
            }
        }
        assert!(got.iter().any(|&v| v) && got.iter().any(|&v| !v));
    }
}
