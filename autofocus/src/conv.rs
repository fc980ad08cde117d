//! Convolution of image patches with [`Kernel`]s: a naive direct sum (the reference) and an FFT
//! path (rustfft, rows in parallel with rayon) used by the simulator.
//!
//! Both compute the *scatter* form `out(q) = sum_p in(p) k(q - p)` with zero outside the input
//! patch, returning the full linear convolution: a patch of `w x h` at `(x0, y0)` blurred by a
//! kernel of `kw x kh` at offsets `(min_dx, min_dy)` covers `(w + kw - 1) x (h + kh - 1)` pixels
//! starting at `(x0 + min_dx, y0 + min_dy)`. Two real channels are packed into one complex FFT
//! (the kernel is real), so the simulator blurs `texture * alpha` and `alpha` in one pass.

use crate::kernel::Kernel;
use num_complex::Complex32;
use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};
use std::sync::{Arc, Mutex};

/// A convolved patch: `width x height` values whose pixel (0, 0) sits at image `(x0, y0)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Patch {
    /// Image column of the first value (may be negative).
    pub x0: i64,
    /// Image row of the first value (may be negative).
    pub y0: i64,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// First channel, row-major.
    pub a: Vec<f32>,
    /// Second channel, row-major.
    pub b: Vec<f32>,
}

/// Naive direct scatter of two channels; the obviously-correct twin of [`FftConvolver`].
pub fn convolve_direct(
    a: &[f32],
    b: &[f32],
    w: usize,
    h: usize,
    x0: i64,
    y0: i64,
    k: &Kernel,
) -> Patch {
    let ow = w + k.width - 1;
    let oh = h + k.height - 1;
    let mut oa = vec![0.0f32; ow * oh];
    let mut ob = vec![0.0f32; ow * oh];
    for y in 0..h {
        for x in 0..w {
            let va = a[y * w + x];
            let vb = b[y * w + x];
            if va == 0.0 && vb == 0.0 {
                continue;
            }
            for j in 0..k.height {
                let krow = &k.data[j * k.width..(j + 1) * k.width];
                let o = (y + j) * ow + x;
                oa[o..o + k.width]
                    .iter_mut()
                    .zip(krow)
                    .for_each(|(d, &kv)| *d += va * kv);
                ob[o..o + k.width]
                    .iter_mut()
                    .zip(krow)
                    .for_each(|(d, &kv)| *d += vb * kv);
            }
        }
    }
    Patch {
        x0: x0 + k.min_dx,
        y0: y0 + k.min_dy,
        width: ow,
        height: oh,
        a: oa,
        b: ob,
    }
}

/// Smallest `2^a 3^b 5^c >= n`.
pub fn fft_size(n: usize) -> usize {
    let mut best = n.next_power_of_two();
    let mut p5 = 1;
    while p5 < best {
        let mut p35 = p5;
        while p35 < best {
            let mut p = p35;
            while p < n {
                p *= 2;
            }
            best = best.min(p);
            p35 *= 3;
        }
        p5 *= 5;
    }
    best
}

/// FFT convolver with a shared, thread-safe plan cache.
pub struct FftConvolver {
    planner: Mutex<FftPlanner<f32>>,
}

impl Default for FftConvolver {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for FftConvolver {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("FftConvolver")
    }
}

struct Plans {
    fx: Arc<dyn Fft<f32>>,
    ix: Arc<dyn Fft<f32>>,
    fy: Arc<dyn Fft<f32>>,
    iy: Arc<dyn Fft<f32>>,
}

impl FftConvolver {
    /// A convolver with an empty plan cache.
    pub fn new() -> Self {
        Self {
            planner: Mutex::new(FftPlanner::new()),
        }
    }

    fn plans(&self, nx: usize, ny: usize) -> Plans {
        let mut p = self.planner.lock().expect("fft planner poisoned");
        Plans {
            fx: p.plan_fft_forward(nx),
            ix: p.plan_fft_inverse(nx),
            fy: p.plan_fft_forward(ny),
            iy: p.plan_fft_inverse(ny),
        }
    }

    /// Same contract as [`convolve_direct`], computed by FFT.
    #[allow(clippy::too_many_arguments)]
    pub fn convolve(
        &self,
        a: &[f32],
        b: &[f32],
        w: usize,
        h: usize,
        x0: i64,
        y0: i64,
        k: &Kernel,
    ) -> Patch {
        let ow = w + k.width - 1;
        let oh = h + k.height - 1;
        let nx = fft_size(ow);
        let ny = fft_size(oh);
        let plans = self.plans(nx, ny);
        // Input spectrum.
        let mut buf = vec![Complex32::new(0.0, 0.0); nx * ny];
        for y in 0..h {
            let row = &mut buf[y * nx..y * nx + w];
            for x in 0..w {
                row[x] = Complex32::new(a[y * w + x], b[y * w + x]);
            }
        }
        let spec = forward_2d(buf, nx, ny, h, &plans);
        // Kernel spectrum.
        let mut kbuf = vec![Complex32::new(0.0, 0.0); nx * ny];
        for j in 0..k.height {
            for i in 0..k.width {
                kbuf[j * nx + i] = Complex32::new(k.data[j * k.width + i], 0.0);
            }
        }
        let kspec = forward_2d(kbuf, nx, ny, k.height, &plans);
        let mut prod = spec;
        prod.par_iter_mut()
            .zip(kspec.par_iter())
            .for_each(|(p, q)| *p *= *q);
        let out = inverse_2d(prod, nx, ny, oh, &plans);
        let scale = 1.0 / (nx * ny) as f32;
        let mut oa = vec![0.0f32; ow * oh];
        let mut ob = vec![0.0f32; ow * oh];
        for y in 0..oh {
            for x in 0..ow {
                let v = out[y * nx + x];
                oa[y * ow + x] = v.re * scale;
                ob[y * ow + x] = v.im * scale;
            }
        }
        Patch {
            x0: x0 + k.min_dx,
            y0: y0 + k.min_dy,
            width: ow,
            height: oh,
            a: oa,
            b: ob,
        }
    }
}

fn fft_rows(buf: &mut [Complex32], n: usize, rows: usize, fft: &Arc<dyn Fft<f32>>) {
    let scratch_len = fft.get_inplace_scratch_len();
    buf[..rows * n].par_chunks_mut(n * 8).for_each_init(
        || vec![Complex32::new(0.0, 0.0); scratch_len],
        |scratch, chunk| fft.process_with_scratch(chunk, scratch),
    );
}

/// Transpose `rows x cols` (row-major) into `cols x rows`.
fn transpose(src: &[Complex32], rows: usize, cols: usize) -> Vec<Complex32> {
    let mut dst = vec![Complex32::new(0.0, 0.0); rows * cols];
    const B: usize = 32;
    dst.par_chunks_mut(rows * B)
        .enumerate()
        .for_each(|(bi, chunk)| {
            // chunk holds dst rows c in [bi*B, bi*B + B) (each of length `rows`).
            let c0 = bi * B;
            let nc = chunk.len() / rows;
            for r0 in (0..rows).step_by(B) {
                let r1 = (r0 + B).min(rows);
                for dc in 0..nc {
                    let c = c0 + dc;
                    for r in r0..r1 {
                        chunk[dc * rows + r] = src[r * cols + c];
                    }
                }
            }
        });
    dst
}

/// Forward 2-D FFT of an `ny x nx` buffer whose rows past `used_rows` are zero. Returns the
/// spectrum transposed (`nx` rows of length `ny`).
fn forward_2d(
    mut buf: Vec<Complex32>,
    nx: usize,
    ny: usize,
    used_rows: usize,
    p: &Plans,
) -> Vec<Complex32> {
    fft_rows(&mut buf, nx, used_rows.min(ny), &p.fx);
    let mut t = transpose(&buf, ny, nx);
    fft_rows(&mut t, ny, nx, &p.fy);
    t
}

/// Inverse of [`forward_2d`] (unnormalised); returns `ny x nx` row-major, only the first
/// `need_rows` rows are valid.
fn inverse_2d(
    mut t: Vec<Complex32>,
    nx: usize,
    ny: usize,
    need_rows: usize,
    p: &Plans,
) -> Vec<Complex32> {
    fft_rows(&mut t, ny, nx, &p.iy);
    let mut buf = transpose(&t, nx, ny);
    fft_rows(&mut buf, nx, need_rows.min(ny), &p.ix);
    buf
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn fft_size_is_smooth_and_minimal() {
        for n in 1..600 {
            let s = fft_size(n);
            assert!(s >= n);
            let mut m = s;
            for p in [2, 3, 5] {
                while m.is_multiple_of(p) {
                    m /= p;
                }
            }
            assert_eq!(m, 1, "{s} not 5-smooth");
            assert!((n..s).all(|t| {
                let mut m = t;
                for p in [2, 3, 5] {
                    while m % p == 0 {
                        m /= p;
                    }
                }
                m != 1
            }));
        }
    }

    #[test]
    fn fft_convolution_equals_direct_sum() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (w, h) = (37, 23);
        let a: Vec<f32> = (0..w * h).map(|_| rng.gen()).collect();
        let b: Vec<f32> = (0..w * h).map(|_| rng.gen()).collect();
        let k = Kernel {
            width: 9,
            height: 6,
            min_dx: -3,
            min_dy: 2,
            data: (0..54).map(|_| rng.gen::<f32>()).collect(),
        };
        let d = convolve_direct(&a, &b, w, h, 5, -4, &k);
        let f = FftConvolver::new().convolve(&a, &b, w, h, 5, -4, &k);
        assert_eq!(
            (d.x0, d.y0, d.width, d.height),
            (f.x0, f.y0, f.width, f.height)
        );
        let err =
            d.a.iter()
                .zip(&f.a)
                .chain(d.b.iter().zip(&f.b))
                .map(|(p, q)| (p - q).abs())
                .fold(0.0f32, f32::max);
        assert!(err < 1e-4, "max error {err}");
    }
}
