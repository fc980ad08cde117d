//! Sub-pixel refinement of a checkerboard corner by gradient orthogonality.
//!
//! At a corner `q`, every image gradient `g(p)` near `q` is either ~0 (flat squares) or normal to
//! an edge through `q`, so `g(p) . (q - p) = 0` for all `p` in a window. Least squares over a
//! Gaussian-weighted window gives `(sum w g g^T) q = sum w g g^T p`, iterated with the window
//! re-centred on the new `q` (Förstner; OpenCV's `cornerSubPix`). Blur does not bias it (blur
//! keeps edges straight and through the corner) and vignetting hardly does (its gradients are
//! small and weighted by `|g|^2`). The window must hold the corner's own edges only: callers pass a
//! half-size of about 0.3 lattice spacings. Returns `None` when the system is singular (no corner
//! there) or the estimate runs out of the window.

use super::gray::GrayF32;

/// Refine `(x0, y0)` on image `img` (preferably lightly smoothed) with a window of half-size
/// `half_px`; at most `iterations` re-centrings.
pub fn refine_corner(
    img: &GrayF32,
    x0: f64,
    y0: f64,
    half_px: f64,
    iterations: usize,
) -> Option<(f64, f64)> {
    let (mut qx, mut qy) = (x0, y0);
    let r = half_px.ceil() as isize;
    let sig2 = (0.6 * half_px).powi(2);
    for _ in 0..iterations {
        let (cx, cy) = (qx.round() as isize, qy.round() as isize);
        if cx - r - 1 < 0
            || cy - r - 1 < 0
            || cx + r + 1 >= img.width as isize
            || cy + r + 1 >= img.height as isize
        {
            return None;
        }
        let (mut a, mut b, mut c, mut bx, mut by) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for dy in -r..=r {
            for dx in -r..=r {
                let (px, py) = (cx + dx, cy + dy);
                let fx = px as f64 - qx;
                let fy = py as f64 - qy;
                let wgt = (-(fx * fx + fy * fy) / (2.0 * sig2)).exp();
                let (ux, uy) = (px as usize, py as usize);
                let gx = 0.5 * (img.at(ux + 1, uy) - img.at(ux - 1, uy)) as f64;
                let gy = 0.5 * (img.at(ux, uy + 1) - img.at(ux, uy - 1)) as f64;
                let (gxx, gxy, gyy) = (wgt * gx * gx, wgt * gx * gy, wgt * gy * gy);
                a += gxx;
                b += gxy;
                c += gyy;
                bx += gxx * px as f64 + gxy * py as f64;
                by += gxy * px as f64 + gyy * py as f64;
            }
        }
        let det = a * c - b * b;
        if det.is_nan() || det.abs() <= 1e-12 * (a * c).abs().max(1e-300) {
            return None;
        }
        let nx = (c * bx - b * by) / det;
        let ny = (a * by - b * bx) / det;
        let step = ((nx - qx).powi(2) + (ny - qy).powi(2)).sqrt();
        qx = nx;
        qy = ny;
        if ((qx - x0).powi(2) + (qy - y0).powi(2)).sqrt() > half_px {
            return None;
        }
        if step < 1e-3 {
            break;
        }
    }
    Some((qx, qy))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_blurred_rotated_corner() {
        // An X-junction at (20.3, 17.8) with edges rotated by 0.3 rad, blurred.
        let (w, h) = (41, 37);
        let (cx, cy, th) = (20.3f64, 17.8f64, 0.3f64);
        let mut g = GrayF32::new(w, h, 0.0);
        for y in 0..h {
            for x in 0..w {
                // 4x4 supersampling for a fair edge.
                let mut s = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let px = x as f64 - 0.375 + sx as f64 * 0.25 - cx;
                        let py = y as f64 - 0.375 + sy as f64 * 0.25 - cy;
                        let u = px * th.cos() + py * th.sin();
                        let v = -px * th.sin() + py * th.cos();
                        s += if u * v > 0.0 { 1.0 } else { 0.0 };
                    }
                }
                g.data[y * w + x] = 0.2 + 0.5 * s / 16.0;
            }
        }
        let g = g.gaussian(2.0);
        let (x, y) = refine_corner(&g, 19.0, 19.0, 8.0, 30).unwrap();
        assert!((x - cx).abs() < 0.02 && (y - cy).abs() < 0.02, "{x} {y}");
    }
}
