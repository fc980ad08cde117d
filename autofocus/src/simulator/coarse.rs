//! Large blurs at reduced resolution: block means, the exact block-to-block kernel, bilinear
//! upsampling.

use super::camera::SimulatedCamera;
use super::groups::Group;
use crate::conv::Patch;
use crate::kernel::{BlurKernel, Kernel};
use rayon::prelude::*;

impl<K: BlurKernel> SimulatedCamera<K> {
    /// Blur at 1/f resolution (f a power of two): block means, the block-to-block kernel `lk`
    /// ([`block_kernel`]), bilinear up.
    pub(super) fn blur_coarse(&self, g: &Group, lk: &Kernel, f: usize) -> Patch {
        let (w, _) = self.work.texture.size();
        let tex = &self.work.texture.data;
        let gain = {
            let n = g.pixels.len() as f64;
            self.gain(g.sum_focus / n)
        };
        let fi = f as i64;
        let (x0, y0) = (g.x0 as i64, g.y0 as i64);
        let bx0 = x0.div_euclid(fi);
        let by0 = y0.div_euclid(fi);
        let bx1 = (g.x1 as i64).div_euclid(fi);
        let by1 = (g.y1 as i64).div_euclid(fi);
        let lw = (bx1 - bx0 + 1) as usize;
        let lh = (by1 - by0 + 1) as usize;
        let mut la = vec![0.0f32; lw * lh];
        let mut lb = vec![0.0f32; lw * lh];
        let inv = 1.0 / (f * f) as f32;
        let mut nonzero = 0usize;
        for &i in &g.pixels {
            let (x, y) = ((i as usize % w) as i64, (i as usize / w) as i64);
            let o = (y.div_euclid(fi) - by0) as usize * lw + (x.div_euclid(fi) - bx0) as usize;
            la[o] += tex[i as usize] * gain * inv;
            lb[o] += inv;
        }
        for v in &lb {
            if *v > 0.0 {
                nonzero += 1;
            }
        }
        let low = self.blur_patch(&la, &lb, lw, lh, bx0, by0, lk, nonzero);
        upsample_bilinear(&low, f)
    }
}

/// Block-to-block kernel at 1/f resolution: the light a block of `f x f` source pixels (each
/// carrying its block mean) sends to each target block, averaged over the source position `t`
/// in its block. A fine offset `d` moves `t + d` into block `floor(d / f)` for `f - d mod f`
/// of the `f` phases and into the next block for the rest, per axis: each tap feeds at most
/// four blocks, O(kernel area).
pub(super) fn block_kernel(k: &Kernel, f: usize) -> Kernel {
    let fi = f as i64;
    let kmin_x = k.min_dx.div_euclid(fi);
    let kmin_y = k.min_dy.div_euclid(fi);
    let kmax_x = (k.min_dx + k.width as i64 - 1 + fi - 1).div_euclid(fi);
    let kmax_y = (k.min_dy + k.height as i64 - 1 + fi - 1).div_euclid(fi);
    let kw = (kmax_x - kmin_x + 1) as usize;
    let kh = (kmax_y - kmin_y + 1) as usize;
    let mut kd = vec![0.0f32; kw * kh];
    let inv = 1.0 / (f * f) as f32;
    for j in 0..k.height {
        let dy = k.min_dy + j as i64;
        let by = (dy.div_euclid(fi) - kmin_y) as usize;
        let ry = dy.rem_euclid(fi);
        let wy = [(fi - ry) as f32, ry as f32];
        for i in 0..k.width {
            let v = k.data[j * k.width + i];
            if v == 0.0 {
                continue;
            }
            let dx = k.min_dx + i as i64;
            let bx = (dx.div_euclid(fi) - kmin_x) as usize;
            let rx = dx.rem_euclid(fi);
            let wx = [(fi - rx) as f32, rx as f32];
            let vv = v * inv;
            for (a, &wa) in wy.iter().enumerate() {
                if wa == 0.0 {
                    continue;
                }
                let row = (by + a) * kw + bx;
                for (b, &wb) in wx.iter().enumerate() {
                    if wb != 0.0 {
                        kd[row + b] += vv * wa * wb;
                    }
                }
            }
        }
    }
    Kernel {
        width: kw,
        height: kh,
        min_dx: kmin_x,
        min_dy: kmin_y,
        data: kd,
    }
}

/// Bilinear upsampling of a block-mean patch by `f`; block `Q` is sampled at full-resolution
/// position `Q f + (f - 1) / 2`, zero outside. Separable: columns first, then rows.
fn upsample_bilinear(low: &Patch, f: usize) -> Patch {
    let fi = f as i64;
    let (lw, lh) = (low.width, low.height);
    let w = lw * f;
    let h = lh * f;
    let half = (f as f64 - 1.0) / 2.0;
    // Taps along one axis: (index0, weight0, weight1) with index0 in -1..n-1.
    let taps = |n_out: usize| -> Vec<(i64, f32, f32)> {
        (0..n_out)
            .map(|o| {
                let l = (o as f64 - half) / f as f64;
                let i0 = l.floor() as i64;
                let fr = (l - i0 as f64) as f32;
                (i0, 1.0 - fr, fr)
            })
            .collect()
    };
    let tx = taps(w);
    let ty = taps(h);
    let up_x = |ch: &[f32]| -> Vec<f32> {
        let mut out = vec![0.0f32; lh * w];
        out.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
            let src = &ch[r * lw..(r + 1) * lw];
            for (o, &(i0, w0, w1)) in row.iter_mut().zip(&tx) {
                let a = if i0 >= 0 { src[i0 as usize] } else { 0.0 };
                let b = if i0 + 1 < lw as i64 {
                    src[(i0 + 1) as usize]
                } else {
                    0.0
                };
                *o = w0 * a + w1 * b;
            }
        });
        out
    };
    let up_y = |mid: &[f32]| -> Vec<f32> {
        let mut out = vec![0.0f32; h * w];
        out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let (i0, w0, w1) = ty[y];
            if i0 >= 0 {
                let s = &mid[i0 as usize * w..(i0 as usize + 1) * w];
                row.iter_mut().zip(s).for_each(|(o, &v)| *o = w0 * v);
            }
            if i0 + 1 < lh as i64 {
                let s = &mid[(i0 + 1) as usize * w..(i0 + 2) as usize * w];
                row.iter_mut().zip(s).for_each(|(o, &v)| *o += w1 * v);
            }
        });
        out
    };
    let a = up_y(&up_x(&low.a));
    let b = up_y(&up_x(&low.b));
    Patch {
        x0: low.x0 * fi,
        y0: low.y0 * fi,
        width: w,
        height: h,
        a,
        b,
    }
}
