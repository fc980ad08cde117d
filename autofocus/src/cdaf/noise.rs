//! Noise level of a capture (Immerkaer 1996), for the confidence's significance test.

use crate::image::GreyImage;

/// Noise standard deviation of an image (Immerkaer 1996: mean absolute response of the
/// Laplacian-difference mask, which cancels smooth structure).
pub fn estimate_noise_sigma(img: &GreyImage) -> f64 {
    estimate_noise_sigma_in(img, 0, 0, img.width, img.height)
}

/// [`estimate_noise_sigma`] of the `cw x ch` window at `(x0, y0)` (column, row) of `img`,
/// without copying it; the window is cut to the image. Rows in parallel, each row's absolute
/// responses summed in f64, then the rows': the same value as the pixel loop
/// ([`estimate_noise_sigma_naive`] of the cropped window) up to f64 rounding (tested).
pub fn estimate_noise_sigma_in(img: &GreyImage, x0: usize, y0: usize, cw: usize, ch: usize) -> f64 {
    use rayon::prelude::*;
    let (x0, y0) = (x0.min(img.width), y0.min(img.height));
    let (cw, ch) = (cw.min(img.width - x0), ch.min(img.height - y0));
    if cw < 3 || ch < 3 {
        return 0.0;
    }
    let w = img.width;
    let row = |y: usize| &img.data[(y0 + y) * w + x0..][..cw];
    let s: f64 = (1..ch - 1)
        .into_par_iter()
        .map(|y| {
            let (a, b, c) = (row(y - 1), row(y), row(y + 1));
            let mut s = 0.0f64;
            for x in 1..cw - 1 {
                let p = |r: &[f32], i: usize| r[i] as f64;
                let v = p(a, x - 1) - 2.0 * p(a, x) + p(a, x + 1) - 2.0 * p(b, x - 1)
                    + 4.0 * p(b, x)
                    - 2.0 * p(b, x + 1)
                    + p(c, x - 1)
                    - 2.0 * p(c, x)
                    + p(c, x + 1);
                s += v.abs();
            }
            s
        })
        .sum();
    (std::f64::consts::PI / 2.0).sqrt() * s / (6.0 * ((cw - 2) * (ch - 2)) as f64)
}

/// [`estimate_noise_sigma`] pixel by pixel in one sequential sum (the slow twin).
pub fn estimate_noise_sigma_naive(img: &GreyImage) -> f64 {
    let (w, h) = img.size();
    if w < 3 || h < 3 {
        return 0.0;
    }
    let mut s = 0.0f64;
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let p = |dx: i64, dy: i64| {
                img.get((x as i64 + dx) as usize, (y as i64 + dy) as usize) as f64
            };
            let v = p(-1, -1) - 2.0 * p(0, -1) + p(1, -1) - 2.0 * p(-1, 0) + 4.0 * p(0, 0)
                - 2.0 * p(1, 0)
                + p(-1, 1)
                - 2.0 * p(0, 1)
                + p(1, 1);
            s += v.abs();
        }
    }
    (std::f64::consts::PI / 2.0).sqrt() * s / (6.0 * ((w - 2) * (h - 2)) as f64)
}
