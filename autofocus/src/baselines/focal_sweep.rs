//! Focal sweep: one exposure while the focus sweeps the working range, then deconvolution.
//!
//! # Capture
//! The focus moves uniformly over `[lo, hi]` during one exposure. The sensor integrates the
//! images of every focus: we render `steps` noiseless uniform-focus images at the bin centres
//! ([`super::bin_centres`]), average them, and add detector noise once (one exposure, one photon
//! budget). With the prototype's 31.6 px/D blur, 24 steps over 4 D are 5.3 px of blur apart,
//! fine against the swept blur of up to 126 px.
//!
//! # Kernel and deconvolution
//! A point at depth `D` is spread by the *sweep kernel* `mean_i k(D - f_i, nu(f_i))` (the
//! simulator's kernel for each focus `f_i` at its ramp `nu`), which depends only weakly on `D`:
//! that is the point of a sweep. We deconvolve with the sweep kernel of the middle of the working
//! range (the camera does not know the depth), by a Wiener filter
//! `X = conj(K) Y / (|K|^2 + lambda)` with a flat noise-to-signal ratio
//! `lambda = sigma_n^2 / var(y)` (noise from Immerkaer's estimate on the capture; floor 1e-6).
//! The image is mirrored by the kernel's reach before the (circular) FFT, so borders do not ring.
//!
//! Failure behaviour: depths far from the middle see a kernel that differs from the one
//! deconvolved (mostly its tails and the ramp tilt's shift), which leaves residual blur and
//! ringing; noise is amplified where `|K|` is small (high frequencies), limited by `lambda`.

use super::{bin_centres, AifResult, AllInFocusMethod, Setup};
use crate::cdaf::estimate_noise_sigma;
use crate::error::Result;
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, Kernel, PupilPart};
use crate::simulator::{apply_noise, SimConfig};
use num_complex::Complex64;
use rustfft::FftPlanner;

/// The focal-sweep baseline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FocalSweep {
    /// Focus positions the sweep is integrated over.
    pub steps: usize,
}

impl Default for FocalSweep {
    fn default() -> Self {
        Self { steps: 24 }
    }
}

/// The sweep kernel for a point at `depth_d`: the mean of `kernel(depth_d - f, ramp_of(f))`
/// over `foci`, on one grid.
pub fn sweep_kernel(
    kernel: &dyn BlurKernel,
    depth_d: f64,
    foci: &[f64],
    ramp_of: &dyn Fn(f64) -> f64,
) -> Kernel {
    let ks: Vec<Kernel> = foci
        .iter()
        .map(|&f| kernel.kernel(depth_d - f, ramp_of(f), PupilPart::Full))
        .collect();
    let min_dx = ks.iter().map(|k| k.min_dx).min().unwrap_or(0);
    let min_dy = ks.iter().map(|k| k.min_dy).min().unwrap_or(0);
    let max_dx = ks
        .iter()
        .map(|k| k.min_dx + k.width as i64)
        .max()
        .unwrap_or(1);
    let max_dy = ks
        .iter()
        .map(|k| k.min_dy + k.height as i64)
        .max()
        .unwrap_or(1);
    let (w, h) = ((max_dx - min_dx) as usize, (max_dy - min_dy) as usize);
    let mut data = vec![0.0f64; w * h];
    for k in &ks {
        for j in 0..k.height {
            for i in 0..k.width {
                let x = (k.min_dx - min_dx) as usize + i;
                let y = (k.min_dy - min_dy) as usize + j;
                data[y * w + x] += k.data[j * k.width + i] as f64;
            }
        }
    }
    let n = ks.len().max(1) as f64;
    Kernel {
        width: w,
        height: h,
        min_dx,
        min_dy,
        data: data.iter().map(|v| (v / n) as f32).collect(),
    }
}

/// 2-D FFT in place (rows then columns), `forward` or inverse (unnormalised).
fn fft2(buf: &mut [Complex64], w: usize, h: usize, forward: bool) {
    let mut planner = FftPlanner::<f64>::new();
    let (fx, fy) = if forward {
        (planner.plan_fft_forward(w), planner.plan_fft_forward(h))
    } else {
        (planner.plan_fft_inverse(w), planner.plan_fft_inverse(h))
    };
    for row in buf.chunks_exact_mut(w) {
        fx.process(row);
    }
    let mut col = vec![Complex64::default(); h];
    for x in 0..w {
        for y in 0..h {
            col[y] = buf[y * w + x];
        }
        fy.process(&mut col);
        for y in 0..h {
            buf[y * w + x] = col[y];
        }
    }
}

/// Spectrum of `k` placed circularly on a `w x h` grid (offset `(dx, dy)` at `(dx mod w, dy mod h)`).
fn kernel_spectrum(k: &Kernel, w: usize, h: usize) -> Vec<Complex64> {
    let mut buf = vec![Complex64::default(); w * h];
    for j in 0..k.height {
        for i in 0..k.width {
            let x = (k.min_dx + i as i64).rem_euclid(w as i64) as usize;
            let y = (k.min_dy + j as i64).rem_euclid(h as i64) as usize;
            buf[y * w + x] += Complex64::new(k.data[j * k.width + i] as f64, 0.0);
        }
    }
    fft2(&mut buf, w, h, true);
    buf
}

/// Circular convolution of `img` with `k` by direct summation (the twin of the FFT paths).
pub fn convolve_circular_naive(img: &GreyImage, k: &Kernel) -> GreyImage {
    let (w, h) = img.size();
    let mut out = vec![0.0f64; w * h];
    for y in 0..h {
        for x in 0..w {
            let v = img.get(x, y) as f64;
            for j in 0..k.height {
                for i in 0..k.width {
                    let xx = (x as i64 + k.min_dx + i as i64).rem_euclid(w as i64) as usize;
                    let yy = (y as i64 + k.min_dy + j as i64).rem_euclid(h as i64) as usize;
                    out[yy * w + xx] += v * k.data[j * k.width + i] as f64;
                }
            }
        }
    }
    GreyImage {
        width: w,
        height: h,
        data: out.iter().map(|&v| v as f32).collect(),
    }
}

/// Wiener deconvolution treating `img` as periodic: `X = conj(K) Y / (|K|^2 + lambda)`.
pub fn wiener_circular(img: &GreyImage, k: &Kernel, lambda: f64) -> GreyImage {
    let (w, h) = img.size();
    let kspec = kernel_spectrum(k, w, h);
    let mut buf: Vec<Complex64> = img
        .data
        .iter()
        .map(|&v| Complex64::new(v as f64, 0.0))
        .collect();
    fft2(&mut buf, w, h, true);
    for (y, kk) in buf.iter_mut().zip(&kspec) {
        *y = kk.conj() * *y / (kk.norm_sqr() + lambda);
    }
    fft2(&mut buf, w, h, false);
    let s = 1.0 / (w * h) as f64;
    GreyImage {
        width: w,
        height: h,
        data: buf.iter().map(|c| (c.re * s) as f32).collect(),
    }
}

/// Wiener deconvolution of a (non-periodic) image: mirrored by the kernel's reach plus 8 px on
/// every side, deconvolved circularly, cropped back.
pub fn wiener_deconvolve(img: &GreyImage, k: &Kernel, lambda: f64) -> GreyImage {
    let (w, h) = img.size();
    let m = k.reach() + 8;
    let mirror = |i: i64, n: usize| -> usize {
        let n = n as i64;
        let p = i.rem_euclid(2 * n);
        (if p < n { p } else { 2 * n - 1 - p }) as usize
    };
    let padded = GreyImage::from_fn(w + 2 * m, h + 2 * m, |x, y| {
        img.get(
            mirror(x as i64 - m as i64, w),
            mirror(y as i64 - m as i64, h),
        )
    });
    wiener_circular(&padded, k, lambda).crop(m, m, w, h)
}

impl AllInFocusMethod for FocalSweep {
    fn name(&self) -> String {
        "focal sweep".into()
    }
    fn family(&self) -> &'static str {
        "focal sweep"
    }
    fn run(&self, setup: &Setup) -> Result<AifResult> {
        let quiet = Setup {
            config: SimConfig {
                noise: None,
                ..setup.config
            },
            ..setup.clone()
        };
        let cam = quiet.camera()?;
        let (w, h) = setup.scene.texture.size();
        let (lo, hi) = setup.config.working_range_d;
        let foci = bin_centres(lo, hi, self.steps.max(1));
        let mut acc = vec![0.0f64; w * h];
        for &f in &foci {
            let img = cam.render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)?;
            for (a, v) in acc.iter_mut().zip(&img.data) {
                *a += *v as f64;
            }
        }
        let n = foci.len() as f64;
        let mut y = GreyImage::from_vec(w, h, acc.iter().map(|v| (v / n) as f32).collect())?;
        if let Some(noise) = &setup.config.noise {
            apply_noise(&mut y, noise, setup.config.seed, 0x5EE9);
        }
        let k = sweep_kernel(&cam.kernel, 0.5 * (lo + hi), &foci, &|f| {
            cam.ramp_for_focus(f)
        });
        let sigma = estimate_noise_sigma(&y);
        let mean = y.mean();
        let var = y
            .data
            .iter()
            .map(|&v| (v as f64 - mean).powi(2))
            .sum::<f64>()
            / y.data.len().max(1) as f64;
        let lambda = (sigma * sigma / var.max(1e-12)).max(1e-6);
        Ok(AifResult {
            all_in_focus: wiener_deconvolve(&y, &k, lambda),
            captures: 1,
            depth_d: None,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometric_kernel::GeometricKernel;
    use svaf_model::OpticsConfig;

    #[test]
    fn sweep_kernel_integrates_to_one_and_is_nearly_depth_invariant() {
        let g = GeometricKernel::new(OpticsConfig::prototype());
        let foci = bin_centres(0.0, 4.0, 24);
        let ramp = |f: f64| (f - 2.0) / OpticsConfig::prototype().nominal_focus_gain_d_per_cpx();
        for d in [0.5, 2.0, 3.5] {
            let k = sweep_kernel(&g, d, &foci, &ramp);
            assert!((k.sum() - 1.0).abs() < 1e-4, "depth {d}: sum {}", k.sum());
        }
        // Peak (the in-focus part) is similar at the middle and a quarter of the way in.
        let a = sweep_kernel(&g, 2.0, &foci, &ramp);
        let b = sweep_kernel(&g, 1.0, &foci, &ramp);
        let pa = a.data.iter().cloned().fold(0.0, f32::max);
        let pb = b.data.iter().cloned().fold(0.0, f32::max);
        assert!((pa / pb - 1.0).abs() < 0.5, "peaks {pa} vs {pb}");
    }

    fn gauss(sigma: f64, r: i64) -> Kernel {
        let mut data = Vec::new();
        for j in -r..=r {
            for i in -r..=r {
                data.push((-((i * i + j * j) as f64) / (2.0 * sigma * sigma)).exp() as f32);
            }
        }
        let s: f32 = data.iter().sum();
        Kernel {
            width: (2 * r + 1) as usize,
            height: (2 * r + 1) as usize,
            min_dx: -r,
            min_dy: -r + 1, // asymmetric on purpose
            data: data.iter().map(|v| v / s).collect(),
        }
    }

    #[test]
    fn wiener_recovers_a_noiseless_circular_blur_near_exactly() {
        let img = crate::scenes::texture(40, 32, 9);
        let k = gauss(0.8, 3);
        let blurred = convolve_circular_naive(&img, &k);
        let rec = wiener_circular(&blurred, &k, 1e-12);
        let err = crate::metrics::rmse(&rec, &img);
        assert!(err < 2e-4, "rmse {err}");
        // The blur itself was substantial.
        assert!(crate::metrics::rmse(&blurred, &img) > 0.02);
        // Large lambda shrinks towards zero: the regulariser matters.
        let over = wiener_circular(&blurred, &k, 10.0);
        assert!(over.mean() < 0.2 * img.mean());
    }

    #[test]
    fn padded_wiener_of_a_flat_field_is_flat() {
        let img = GreyImage::filled(30, 20, 0.4);
        let k = gauss(2.0, 6);
        let rec = wiener_deconvolve(&img, &k, 1e-4);
        for v in &rec.data {
            assert!((v - 0.4).abs() < 1e-4, "{v}");
        }
    }
}
