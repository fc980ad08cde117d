//! Level 2: the scalar Fraunhofer PSF of the Split-Lohmann pupil, with its adjoint.
//!
//! # Forward model (`docs/physics.md#the-level-2-pupil-model`)
//! For each wavelength `lambda` of the spectrum, on the pupil grid of [`crate::sampling`]:
//!
//! ```text
//! s      = lambda f0 nu / p_slm                      CP1 image shift along the ramp axis (sensor y)
//! A(x,y) = A_stop(r) A_cp1(|(x, y - s)|) A_view(x)   soft-edged disks: clamp(1/2 + (R - d)/dx, 0, 1)
//! W(x,y) = kappa (D_obj - offset - gain nu lambda/lambda_d) r^2 / 2       (kappa = (f_obj/f0)^2)
//!        - kappa (D_obj - offset) s y                                      defocus walk (see below)
//!        - (3/C0) [ (s'x - s'y)/2 (x'^2 - y'^2) - s'x^2 x' - s'y^2 y' ]   plate-rotation astig + tilt
//!        + sum_j c_j Z_j(x/R2, y/R2) lambda_d                             static aberrations
//!        + p ((cx - cx0) x + (cy - cy0) y) / f0                           source centre
//! E      = DFT_fft_n( A exp(i 2 pi W / lambda) )
//! I      = |E|^2 / (fft_n^2 sum A_stop^2)               sums to the throughput (Parseval)
//! PSF    = sum_lambda w_lambda  Wy I Wx^T               pixel integration (see `sampling`)
//! ```
//! Plate axes: `(x', y') = R(-theta) (x, y)` with `theta = pi/4 - psi`; `s' = R(-theta) (0, s)`.
//!
//! ## The defocus walk
//! See `docs/physics.md#the-defocus-walk`. The object's defocus `kappa (D_obj - D_rest) r^2 / 2`
//! is not centred on the P2
//! axis. Followed plane by plane (level 3, [`super::relay`]), that quadratic is formed in P1 and is
//! relayed to P2 together with CP1's image, so it is centred on the shifted image at `s`:
//! `kappa (D_obj - D_rest) |x - s|^2 / 2 = kappa (D_obj - D_rest) (r^2/2 - s y) + const`. With
//! `D_rest = focus_offset_d` this is the level-2 form above plus the tilt `-kappa (D_obj - offset)
//! s y`: a defocused point's blur is centred on CP1's image (the stop clips it on one side) and the
//! in-focus image shift is `f0 (3 s^2/(sqrt2 C0) - kappa gain nu s)`, which for the physical gain
//! is the plates' own cubic tilt (`docs/physics.md#the-cubic-plates-and-the-ramp`) with the
//! opposite sign. The relay-chain test checks it.
//!
//! # Adjoint
//! With `G = d L / d PSF`: `G_I = w Wy^T G Wx`, `g_E = 2 G_I E / (fft_n^2 S0)`, `g_P = DFT^H g_E`;
//! then `dL/dphi = Im(g_P conj(P))`, `dL/dA = Re(conj(g_P) e^{i phi})`, and every parameter's
//! gradient is the pupil sum of those against `d phi / d theta = (2 pi / lambda) dW/d theta` and
//! `dA / d theta` (only `cp1_radius_m` moves the amplitude). No autodiff, no finite differences.
//!
//! # Failure behaviour
//! Non-physical parameters return [`ModelError::OutOfRange`]. A frame whose rays (the local pupil
//! phase slope) land so far from the crop centre that the periodic DFT would wrap them back into
//! the crop returns [`ModelError::Aliasing`] naming the landing distance and the limit, instead of
//! a wrong PSF.

use super::{PsfGrad, PsfModel};
use crate::config::OpticsConfig;
use crate::error::ModelError;
use crate::fastmath;
use crate::fft2::{DftScratch, PrunedDft};
use crate::params::{Frame, Spectrum, SystemParams, View};
use crate::sampling::{PixelAxis, SamplingSpec};
use crate::zernike::Zernike;
use num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::{FRAC_PI_4, PI, SQRT_2};
use std::sync::Arc;

/// Margin, in sensor pixels, kept between wrapped rays and the crop edge (diffraction spread).
const WRAP_MARGIN_PX: f64 = 2.0;

/// Wavelength-dependent precomputation.
#[derive(Debug, Clone)]
struct Band {
    lambda: f64,
    weight: f64,
    rows: PixelAxis,
    cols: PixelAxis,
    row_bins: Vec<usize>,
    col_bins: Vec<usize>,
    /// Largest allowed phase step between neighbouring pupil samples, per axis (x, y), radians.
    max_step: [f64; 2],
    fov_px: [f64; 2],
    /// The pixel taps without their zero-weight ends (the Jacobian's fused pass): per pixel,
    /// the first local fine index and the weights.
    jrow_taps: Vec<(usize, Vec<f64>)>,
    jcol_taps: Vec<(usize, Vec<f64>)>,
}

/// Taps with their leading and trailing zero weights removed (the products they skip are
/// exact zeros).
fn trim_taps(taps: &[(usize, Vec<f64>)]) -> Vec<(usize, Vec<f64>)> {
    taps.iter()
        .map(|(k0, w)| {
            let first = w.iter().position(|v| *v != 0.0).unwrap_or(w.len());
            let last = w.iter().rposition(|v| *v != 0.0).map_or(first, |i| i + 1);
            (k0 + first, w[first..last.max(first)].to_vec())
        })
        .collect()
}

/// The bins `k_min .. k_min + n` (mod `m`) as at most two contiguous runs `(first bin, count)`.
fn bin_runs(first: usize, n: usize, m: usize) -> [(usize, usize); 2] {
    let a = n.min(m - first);
    [(first, a), (0, n - a)]
}

/// The level-2 (pupil, Fraunhofer) PSF model. Plan once, evaluate many.
#[derive(Debug)]
pub struct PupilPsf {
    optics: OpticsConfig,
    sampling: SamplingSpec,
    noll: Vec<usize>,
    dx: f64,
    /// Pupil sample coordinates (x = column, y = row), metres, row-major pupil_n^2.
    xs: Vec<f64>,
    ys: Vec<f64>,
    a_stop: Vec<f64>,
    /// Indices of samples inside the (soft) stop.
    support: Vec<usize>,
    /// Support-ordered x, y, r^2 and stop amplitude (contiguous for vectorised passes).
    sx: Vec<f64>,
    sy: Vec<f64>,
    sr2: Vec<f64>,
    sa: Vec<f64>,
    /// Support index of the right (+x) and lower (+y) neighbour of each support sample, or
    /// `usize::MAX` at the stop's edge: the aliasing guard walks these pairs.
    right: Vec<usize>,
    down: Vec<usize>,
    /// Zernike basis on the support: basis[j * support.len() + k].
    basis: Vec<f64>,
    norm: f64,
    bands: Vec<Band>,
    dft: PrunedDft,
    /// The support by pupil row: (row, its runs as [first support index, length, first column]).
    runs: Vec<(usize, Vec<[usize; 3]>)>,
    /// The length-`fft_n` forward transform of the Jacobian's fused pass.
    jfft: JacFft,
    /// The quadratic monomials `u, v, u^2, u v, v^2` of the normalised pupil coordinates
    /// `(u, v) = (x, y) / R_stop` on the support, `mono[m * support.len() + k]`: every Jacobian
    /// column whose phase derivative is a quadratic polynomial is a combination of their
    /// columns ([`PupilPsf::quadratic_columns`]).
    mono: Vec<f64>,
    /// Per Zernike term, its coefficients on `mono` when it is a quadratic polynomial (the
    /// constant dropped: a constant phase does not change the intensity).
    zquad: Vec<Option<[f64; 5]>>,
}

/// Monomials combined into the Jacobian's quadratic columns ([`PupilPsf::quadratic_columns`]).
const N_MONO: usize = 5;

/// A planned forward FFT of length `fft_n` (for [`PupilPsf::psf_jacobian_into`]).
struct JacFft {
    fft: Arc<dyn Fft<f64>>,
    scratch_len: usize,
}

impl std::fmt::Debug for JacFft {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "JacFft({})", self.fft.len())
    }
}

/// Transforms per FFT call in the Jacobian's fused pass (rows, then columns, in batches).
const JAC_BATCH: usize = 4;

/// Intermediates of one band's forward pass.
#[derive(Default, Clone)]
struct BandState {
    pupil: Vec<Complex64>,
    field: Vec<Complex64>,
    intensity: Vec<f64>,
    /// Support-ordered amplitude, its R1 derivative and phase.
    amp: Vec<f64>,
    da: Vec<f64>,
    phase: Vec<f64>,
    re: Vec<f64>,
    im: Vec<f64>,
    /// Support indices where the CP1 soft edge has a slope.
    edge: Vec<usize>,
}

/// Workspace of [`PupilPsf`].
#[derive(Default)]
pub struct PupilWorkspace {
    bands: Vec<BandState>,
    dft: DftScratch,
    tmp: Vec<f64>,
    grad_pupil: Vec<Complex64>,
    g_field: Vec<Complex64>,
    zpath: Vec<f64>,
    gw: Vec<f64>,
    jac: JacScratch,
}

/// Buffers of the Jacobian's fused pass ([`PupilPsf::psf_jacobian_into`]).
#[derive(Default)]
struct JacScratch {
    /// `JAC_BATCH` lines of `fft_n`.
    lines: Vec<Complex64>,
    fft: Vec<Complex64>,
    /// Row transforms at the needed columns, transposed: `mid[c * pupil_n + iy]`.
    mid: Vec<Complex64>,
    /// The band's field, transposed: `field_t[c * n_rows + r]`.
    field_t: Vec<Complex64>,
    /// Support-ordered pupil derivative and phase derivative of one column.
    dp: Vec<Complex64>,
    dw: Vec<f64>,
    /// Intensity derivative of `JAC_BATCH` fine columns (interleaved), the row-integrated window
    /// (transposed, `n_cols x rows`) and one pixel column.
    di: Vec<f64>,
    tmp: Vec<f64>,
    acc: Vec<f64>,
    /// The monomials' columns of one band (`N_MONO x rows x cols`).
    mono: Vec<f64>,
}

/// Intermediates of a forward pass, for inspection (the "trace mode").
#[derive(Debug, Clone)]
pub struct PupilTrace {
    /// Pupil amplitude per band, row-major pupil_n^2.
    pub amplitude: Vec<Vec<f64>>,
    /// Pupil phase per band, radians.
    pub phase_rad: Vec<Vec<f64>>,
    /// Fine-grid intensity per band (rows x cols of the fine window).
    pub intensity: Vec<Vec<f64>>,
    /// Fine window shape per band (rows, cols).
    pub fine_shape: Vec<(usize, usize)>,
    /// The pixel-integrated PSF.
    pub psf: Vec<f64>,
}

/// Geometry of one frame in one band.
#[derive(Debug, Clone, Copy)]
struct FrameGeom {
    s: f64,
    ct: f64,
    st: f64,
    spx: f64,
    spy: f64,
    defocus: f64, // kappa (D_obj - D_focus)
    ramp_gain_factor: f64,
    ux: f64, // centre offset (metres) / f0 -> slope
    uy: f64,
    walk: f64, // kappa (D_obj - offset) s: the defocus-walk slope along y
    k_phase: f64,
}

/// The split cubic's quadratic phase terms of one frame (shared by the forward model and the
/// fast Jacobian columns; `psf_jacobian_reference` keeps its own copy as the slow twin):
/// `W = k3 a_half (c2 (x^2 - y^2) + 2 s2 x y) + lxr x + lyr y + ...`.
struct CubicTerms {
    k3: f64,
    a_half: f64,
    c2: f64,
    s2: f64,
    lxr: f64,
    lyr: f64,
}

impl FrameGeom {
    fn cubic_terms(&self, c0_m2: f64) -> CubicTerms {
        let k3 = -(3.0 / c0_m2);
        CubicTerms {
            k3,
            a_half: 0.5 * (self.spx - self.spy),
            c2: self.ct * self.ct - self.st * self.st,
            s2: 2.0 * self.st * self.ct,
            lxr: -k3 * (self.spx * self.spx * self.ct - self.spy * self.spy * self.st),
            lyr: -k3 * (self.spx * self.spx * self.st + self.spy * self.spy * self.ct),
        }
    }
}

impl PupilPsf {
    /// Plan a model for the given optics, sampling, spectrum and Zernike Noll indices.
    ///
    /// Errors: invalid optics figures, a sampling that aliases the intensity or whose crop does not
    /// fit the field of view at some wavelength, an unknown Noll index.
    pub fn new(
        optics: OpticsConfig,
        sampling: SamplingSpec,
        spectrum: Spectrum,
        noll: &[usize],
    ) -> Result<Self, ModelError> {
        optics.validate()?;
        sampling.validate()?;
        let n = sampling.pupil_n;
        let r2 = optics.stop_radius_m;
        let dx = 2.0 * r2 / n as f64;
        let zern: Vec<Zernike> = noll
            .iter()
            .map(|&j| Zernike::new(j))
            .collect::<Result<_, _>>()?;
        let mut xs = Vec::with_capacity(n * n);
        let mut ys = Vec::with_capacity(n * n);
        let mut a_stop = Vec::with_capacity(n * n);
        let c = (n as f64 - 1.0) / 2.0;
        for iy in 0..n {
            for ix in 0..n {
                let x = (ix as f64 - c) * dx;
                let y = (iy as f64 - c) * dx;
                xs.push(x);
                ys.push(y);
                a_stop.push(soft_disk((x * x + y * y).sqrt(), r2, dx));
            }
        }
        let support: Vec<usize> = (0..n * n).filter(|&i| a_stop[i] > 0.0).collect();
        let sx: Vec<f64> = support.iter().map(|&i| xs[i]).collect();
        let sy: Vec<f64> = support.iter().map(|&i| ys[i]).collect();
        let sr2: Vec<f64> = sx.iter().zip(&sy).map(|(x, y)| x * x + y * y).collect();
        let sa: Vec<f64> = support.iter().map(|&i| a_stop[i]).collect();
        let mut slot = vec![usize::MAX; n * n];
        for (k, &i) in support.iter().enumerate() {
            slot[i] = k;
        }
        let right: Vec<usize> = support
            .iter()
            .map(|&i| {
                if (i % n) + 1 < n {
                    slot[i + 1]
                } else {
                    usize::MAX
                }
            })
            .collect();
        let down: Vec<usize> = support
            .iter()
            .map(|&i| {
                if i + n < n * n {
                    slot[i + n]
                } else {
                    usize::MAX
                }
            })
            .collect();
        let mut basis = Vec::with_capacity(zern.len() * support.len());
        for z in &zern {
            for &i in &support {
                basis.push(z.eval(xs[i] / r2, ys[i] / r2));
            }
        }
        let mono: Vec<f64> = {
            let (u, v): (Vec<f64>, Vec<f64>) =
                support.iter().map(|&i| (xs[i] / r2, ys[i] / r2)).unzip();
            let mut m = Vec::with_capacity(N_MONO * support.len());
            m.extend_from_slice(&u);
            m.extend_from_slice(&v);
            m.extend(u.iter().map(|u| u * u));
            m.extend(u.iter().zip(&v).map(|(u, v)| u * v));
            m.extend(v.iter().map(|v| v * v));
            m
        };
        let ns = support.len();
        let zquad = zern
            .iter()
            .enumerate()
            .map(|(j, z)| {
                if z.n > 2 {
                    return None;
                }
                // Exact for a quadratic from five points and the centre, then checked on the
                // support.
                let h = 0.5;
                let c = z.eval(0.0, 0.0);
                let (fp, fm) = (z.eval(h, 0.0), z.eval(-h, 0.0));
                let (gp, gm) = (z.eval(0.0, h), z.eval(0.0, -h));
                let au = (fp - fm) / (2.0 * h);
                let auu = (fp + fm - 2.0 * c) / (2.0 * h * h);
                let av = (gp - gm) / (2.0 * h);
                let avv = (gp + gm - 2.0 * c) / (2.0 * h * h);
                let auv = (z.eval(h, h) - c - (au + av) * h - (auu + avv) * h * h) / (h * h);
                let a = [au, av, auu, auv, avv];
                let exact = (0..ns).all(|k| {
                    let q: f64 = (0..N_MONO).map(|m| a[m] * mono[m * ns + k]).sum::<f64>() + c;
                    (q - basis[j * ns + k]).abs() <= 1e-13
                });
                exact.then_some(a)
            })
            .collect();
        let s0: f64 = a_stop.iter().map(|a| a * a).sum();
        let norm = 1.0 / ((sampling.fft_n * sampling.fft_n) as f64 * s0);
        let mut bands = Vec::new();
        for (&lambda, &weight) in spectrum.wavelengths_m.iter().zip(&spectrum.weights) {
            let du = lambda * optics.relay_focal_m / (sampling.fft_n as f64 * dx);
            let rows = PixelAxis::new(
                sampling.crop_rows,
                optics.camera_pitch_m,
                du,
                sampling.fft_n,
            )?;
            let cols = PixelAxis::new(
                sampling.crop_cols,
                optics.camera_pitch_m,
                du,
                sampling.fft_n,
            )?;
            let row_bins = (0..rows.n_k).map(|i| rows.bin(i, sampling.fft_n)).collect();
            let col_bins = (0..cols.n_k).map(|i| cols.bin(i, sampling.fft_n)).collect();
            let fov = lambda * optics.relay_focal_m / dx; // metres
            let p = optics.camera_pitch_m;
            let lim = |crop: usize| {
                let allowed = fov - (0.5 * crop as f64 + WRAP_MARGIN_PX) * p;
                2.0 * PI * allowed / fov
            };
            let jrow_taps = trim_taps(&rows.taps);
            let jcol_taps = trim_taps(&cols.taps);
            bands.push(Band {
                jrow_taps,
                jcol_taps,
                lambda,
                weight,
                rows,
                cols,
                row_bins,
                col_bins,
                max_step: [lim(sampling.crop_cols), lim(sampling.crop_rows)],
                fov_px: [fov / p, fov / p],
            });
        }
        // Support runs along rows (the support is in row-major order).
        let mut runs: Vec<(usize, Vec<[usize; 3]>)> = Vec::new();
        for (k, &i) in support.iter().enumerate() {
            let (iy, ix) = (i / n, i % n);
            if runs.last().map(|r| r.0) != Some(iy) {
                runs.push((iy, Vec::new()));
            }
            let row = &mut runs.last_mut().expect("pushed").1;
            match row.last_mut() {
                Some(r) if r[2] + r[1] == ix => r[1] += 1,
                _ => row.push([k, 1, ix]),
            }
        }
        let fwd = FftPlanner::<f64>::new().plan_fft_forward(sampling.fft_n);
        let jfft = JacFft {
            scratch_len: fwd.get_inplace_scratch_len(),
            fft: fwd,
        };
        Ok(Self {
            runs,
            jfft,
            mono,
            zquad,
            optics,
            sampling,
            noll: noll.to_vec(),
            dx,
            xs,
            ys,
            a_stop,
            support,
            sx,
            sy,
            sr2,
            sa,
            right,
            down,
            basis,
            norm,
            bands,
            dft: PrunedDft::new(n, sampling.fft_n),
        })
    }

    /// The optics figures.
    pub fn optics(&self) -> &OpticsConfig {
        &self.optics
    }
    /// The sampling.
    pub fn sampling(&self) -> &SamplingSpec {
        &self.sampling
    }
    /// Pupil sample spacing, metres.
    pub fn dx_m(&self) -> f64 {
        self.dx
    }

    fn geom(&self, sys: &SystemParams, frame: &Frame, centre: [f64; 2], band: &Band) -> FrameGeom {
        let o = &self.optics;
        let lambda = band.lambda;
        let s = o.shift_m(frame.ramp_cycles_per_px, lambda);
        let theta = FRAC_PI_4 - sys.plate_rotation_rad;
        let (st, ct) = theta.sin_cos();
        let ramp_gain_factor = frame.ramp_cycles_per_px * lambda / o.wavelength_m;
        let d_focus = sys.focus_offset_d + sys.focus_gain_d_per_cpx * ramp_gain_factor;
        let p = o.camera_pitch_m;
        let cx0 = (self.sampling.crop_cols as f64 - 1.0) / 2.0;
        let cy0 = (self.sampling.crop_rows as f64 - 1.0) / 2.0;
        FrameGeom {
            s,
            ct,
            st,
            spx: st * s,
            spy: ct * s,
            defocus: o.defocus_scale() * (frame.object_d - d_focus),
            ramp_gain_factor,
            ux: p * (centre[0] - cx0) / o.relay_focal_m,
            uy: p * (centre[1] - cy0) / o.relay_focal_m,
            walk: o.defocus_scale() * (frame.object_d - sys.focus_offset_d) * s,
            k_phase: 2.0 * PI / lambda,
        }
    }

    /// Amplitude, phase and pupil field of one band on the support (the hot loops), compiled twice:
    /// for AVX2+FMA when the processor has them (chosen at run time) and for the baseline.
    fn fill_band(
        &self,
        st: &mut BandState,
        g: &FrameGeom,
        sys: &SystemParams,
        frame: &Frame,
        zpath: &[f64],
    ) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the features were detected on this processor.
                unsafe { self.fill_band_avx2(st, g, sys, frame, zpath) };
                return;
            }
        }
        self.fill_band_impl(st, g, sys, frame, zpath)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn fill_band_avx2(
        &self,
        st: &mut BandState,
        g: &FrameGeom,
        sys: &SystemParams,
        frame: &Frame,
        zpath: &[f64],
    ) {
        self.fill_band_impl(st, g, sys, frame, zpath)
    }

    #[inline(always)]
    fn fill_band_impl(
        &self,
        st: &mut BandState,
        g: &FrameGeom,
        sys: &SystemParams,
        frame: &Frame,
        zpath: &[f64],
    ) {
        let ns = self.support.len();
        let r1 = sys.cp1_radius_m;
        let inv_dx = 1.0 / self.dx;
        // Amplitude: stop x shifted CP1 disk x dual-pixel half (soft edges), branch-free so
        // that it vectorises; the half-pupil mask is clamp(v0 + v1 x / dx, 0, 1).
        let (v0, v1) = match frame.view {
            View::Full => (1.0, 0.0),
            View::Left => (0.5, -1.0),
            View::Right => (0.5, 1.0),
        };
        for k in 0..ns {
            let x = self.sx[k];
            let dy = self.sy[k] - g.s;
            let t = 0.5 + (r1 - (x * x + dy * dy).sqrt()) * inv_dx;
            let base = self.sa[k] * (v0 + v1 * x * inv_dx).clamp(0.0, 1.0);
            st.amp[k] = base * t.clamp(0.0, 1.0);
            st.da[k] = if t > 0.0 && t < 1.0 {
                base * inv_dx
            } else {
                0.0
            };
        }
        st.edge.extend((0..ns).filter(|&k| st.da[k] != 0.0));
        // Phase: a quadratic polynomial in (x, y) plus the Zernike path.
        let CubicTerms {
            k3,
            a_half,
            c2,
            s2,
            lxr,
            lyr,
        } = g.cubic_terms(sys.c0_m2);
        // W = qa r^2/2 + astig * (c2 (x^2 - y^2) + 2 s2 x y) + lx x + ly y + zpath
        let astig = k3 * a_half;
        let lx = lxr + g.ux;
        let ly = lyr + g.uy - g.walk;
        for k in 0..ns {
            let x = self.sx[k];
            let y = self.sy[k];
            let w = 0.5 * g.defocus * self.sr2[k]
                + astig * (c2 * (x * x - y * y) + 2.0 * s2 * x * y)
                + lx * x
                + ly * y
                + zpath[k];
            st.phase[k] = g.k_phase * w;
        }
        fastmath::polar_into(&st.amp, &st.phase, &mut st.re, &mut st.im);
    }

    /// `gw[k] = k_phase Im(g_P conj(P))` on the support.
    fn phase_gradient(
        &self,
        grad_pupil: &[Complex64],
        st: &BandState,
        k_phase: f64,
        gw: &mut Vec<f64>,
    ) {
        gw.clear();
        gw.extend(self.support.iter().enumerate().map(|(k, &i)| {
            let gp = grad_pupil[i];
            (gp.im * st.re[k] - gp.re * st.im[k]) * k_phase
        }));
    }

    fn moments_dispatch(&self, gw: &[f64]) -> [f64; 5] {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn m(w: &[f64], x: &[f64], y: &[f64]) -> [f64; 5] {
                    moments(w, x, y)
                }
                // SAFETY: the features were detected on this processor.
                return unsafe { m(gw, &self.sx, &self.sy) };
            }
        }
        moments(gw, &self.sx, &self.sy)
    }

    /// `out[j] += lambda_d * <Z_j, gw>` for every Zernike term.
    fn zernike_grads(&self, gw: &[f64], lambda_d: f64, out: &mut [f64]) {
        let ns = self.support.len();
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn d(a: &[f64], b: &[f64]) -> f64 {
                    dot(a, b)
                }
                for (j, gz) in out.iter_mut().enumerate() {
                    // SAFETY: the features were detected on this processor.
                    *gz += unsafe { d(&self.basis[j * ns..(j + 1) * ns], gw) } * lambda_d;
                }
                return;
            }
        }
        for (j, gz) in out.iter_mut().enumerate() {
            *gz += dot(&self.basis[j * ns..(j + 1) * ns], gw) * lambda_d;
        }
    }

    /// Zernike path (metres) on the support, accumulated term by term (contiguous access).
    fn zernike_path(&self, sys: &SystemParams, out: &mut Vec<f64>) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                // SAFETY: the features were detected on this processor.
                unsafe { self.zernike_path_avx2(sys, out) };
                return;
            }
        }
        self.zernike_path_impl(sys, out)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn zernike_path_avx2(&self, sys: &SystemParams, out: &mut Vec<f64>) {
        self.zernike_path_impl(sys, out)
    }

    #[inline(always)]
    fn zernike_path_impl(&self, sys: &SystemParams, out: &mut Vec<f64>) {
        let ns = self.support.len();
        out.clear();
        out.resize(ns, 0.0);
        for (j, c) in sys.zernike_waves.iter().enumerate() {
            if *c == 0.0 {
                continue;
            }
            let cw = c * self.optics.wavelength_m;
            for (o, b) in out.iter_mut().zip(&self.basis[j * ns..(j + 1) * ns]) {
                *o += cw * b;
            }
        }
    }

    fn check(&self, sys: &SystemParams, frame: &Frame, centre: [f64; 2]) -> Result<(), ModelError> {
        super::check_inputs(sys, self.noll.len(), frame, centre)
    }

    /// Forward pass that also returns every intermediate.
    pub fn trace(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
    ) -> Result<PupilTrace, ModelError> {
        let mut ws = PupilWorkspace::default();
        let psf = self.forward(sys, frame, centre_px, &mut ws)?;
        let mut amplitude = Vec::new();
        let mut phase_rad = Vec::new();
        for st in &ws.bands {
            amplitude.push(st.pupil.iter().map(|p| p.norm()).collect());
            phase_rad.push(st.pupil.iter().map(|p| p.arg()).collect());
        }
        Ok(PupilTrace {
            amplitude,
            phase_rad,
            intensity: ws.bands.iter().map(|b| b.intensity.clone()).collect(),
            fine_shape: self
                .bands
                .iter()
                .map(|b| (b.rows.n_k, b.cols.n_k))
                .collect(),
            psf,
        })
    }

    /// The unpixelated fine-grid intensity of band 0 (rows x cols of the fine window) and the
    /// window's first signed bins; for validation against other levels.
    pub fn fine_intensity(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
    ) -> Result<(Vec<f64>, usize, usize), ModelError> {
        let mut ws = PupilWorkspace::default();
        self.forward(sys, frame, centre_px, &mut ws)?;
        Ok((
            ws.bands[0].intensity.clone(),
            self.bands[0].rows.n_k,
            self.bands[0].cols.n_k,
        ))
    }

    /// Pixel-integrate a fine intensity window of band `b`, adding `weight *` into `out`.
    fn integrate(
        &self,
        b: &Band,
        intensity: &[f64],
        weight: f64,
        out: &mut [f64],
        tmp: &mut Vec<f64>,
    ) {
        let nkx = b.cols.n_k;
        let rows = self.sampling.crop_rows;
        let cols = self.sampling.crop_cols;
        tmp.clear();
        tmp.resize(rows * nkx, 0.0);
        for (r, (k0, w)) in b.rows.taps.iter().enumerate() {
            let t = &mut tmp[r * nkx..(r + 1) * nkx];
            for (i, wi) in w.iter().enumerate() {
                let src = &intensity[(k0 + i) * nkx..(k0 + i + 1) * nkx];
                for (tv, sv) in t.iter_mut().zip(src) {
                    *tv += wi * sv;
                }
            }
        }
        for r in 0..rows {
            let t = &tmp[r * nkx..(r + 1) * nkx];
            for (c, (k0, w)) in b.cols.taps.iter().enumerate() {
                let mut acc = 0.0;
                for (i, wi) in w.iter().enumerate() {
                    acc += wi * t[k0 + i];
                }
                out[r * cols + c] += weight * acc;
            }
        }
    }

    /// Adjoint of [`PupilPsf::integrate`]: `g_fine = weight * Wy^T g Wx`.
    fn integrate_adjoint(
        &self,
        b: &Band,
        g: &[f64],
        weight: f64,
        g_fine: &mut [f64],
        tmp: &mut Vec<f64>,
    ) {
        let nkx = b.cols.n_k;
        let rows = self.sampling.crop_rows;
        let cols = self.sampling.crop_cols;
        tmp.clear();
        tmp.resize(rows * nkx, 0.0);
        for r in 0..rows {
            let t = &mut tmp[r * nkx..(r + 1) * nkx];
            for (c, (k0, w)) in b.cols.taps.iter().enumerate() {
                let gv = weight * g[r * cols + c];
                for (i, wi) in w.iter().enumerate() {
                    t[k0 + i] += wi * gv;
                }
            }
        }
        g_fine.fill(0.0);
        for (r, (k0, w)) in b.rows.taps.iter().enumerate() {
            let t = &tmp[r * nkx..(r + 1) * nkx];
            for (i, wi) in w.iter().enumerate() {
                let dst = &mut g_fine[(k0 + i) * nkx..(k0 + i + 1) * nkx];
                for (dv, tv) in dst.iter_mut().zip(t) {
                    *dv += wi * tv;
                }
            }
        }
    }

    /// Forward pass and the Jacobian of the PSF by forward mode (one pruned DFT per column):
    /// `d psf / d theta` for every system parameter in [`SystemParams::names`] order, then
    /// `cx_px`, `cy_px`. Each column is row-major `rows x cols`. Used by Gauss-Newton-type solvers
    /// and the Fisher information; tested against the backward pass (`J^T u`) and against
    /// [`PupilPsf::psf_jacobian_reference`]. Runs [`PupilPsf::psf_jacobian_into`].
    ///
    /// Errors: as [`PsfModel::forward`].
    pub fn psf_jacobian(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
    ) -> Result<(Vec<f64>, Vec<Vec<f64>>), ModelError> {
        let mut flat = Vec::new();
        let psf = self.psf_jacobian_into(sys, frame, centre_px, ws, &mut flat)?;
        let npx = psf.len();
        Ok((psf, flat.chunks_exact(npx).map(|c| c.to_vec()).collect()))
    }

    /// Number of Jacobian columns: the system parameters, then `cx_px`, `cy_px`.
    pub fn n_jacobian_columns(&self) -> usize {
        crate::params::N_SYSTEM_SCALARS + self.noll.len() + 2
    }

    /// [`PupilPsf::psf_jacobian`] into a caller-owned buffer: `jac` is resized to
    /// [`PupilPsf::n_jacobian_columns`]` x rows x cols`, column `c` (same order) at
    /// `jac[c * rows * cols..]`, each row-major. Returns the PSF.
    ///
    /// The fused pass: per column, the support-ordered pupil derivative goes through the row
    /// FFTs (only rows with support, batched, keeping the needed output bins, stored transposed)
    /// and the column FFTs (batched); each transformed column is turned into the intensity
    /// derivative `2 Re(conj(E) dE)` and integrated over the pixel rows while it is in cache,
    /// then the pixel columns. Same transforms, products and summation order as
    /// [`PupilPsf::psf_jacobian_reference`] (the slow twin, tested against it), without the
    /// full `pupil_n^2` scatter, the strided column gathers and the fine-grid temporaries.
    ///
    /// Errors: as [`PsfModel::forward`].
    pub fn psf_jacobian_into(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
        jac: &mut Vec<f64>,
    ) -> Result<Vec<f64>, ModelError> {
        let psf = self.forward(sys, frame, centre_px, ws)?;
        let ns = self.support.len();
        let (rows, cols) = self.crop();
        let npx = rows * cols;
        let ncol = self.n_jacobian_columns();
        jac.clear();
        jac.resize(ncol * npx, 0.0);
        let js = &mut ws.jac;
        js.dw.resize(ns, 0.0);
        js.dp.resize(ns, Complex64::default());
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let st = &ws.bands[bi];
            let (nr, nc) = (b.rows.n_k, b.cols.n_k);
            js.field_t.resize(nr * nc, Complex64::default());
            for r in 0..nr {
                for c in 0..nc {
                    js.field_t[c * nr + r] = st.field[r * nc + c];
                }
            }
            // The quadratic columns: combinations of the monomials' columns.
            let quad = self.quadratic_columns(&g, sys);
            let mut mono = std::mem::take(&mut js.mono);
            mono.clear();
            mono.resize(N_MONO * npx, 0.0);
            for (mi, out) in mono.chunks_exact_mut(npx).enumerate() {
                let md = &self.mono[mi * ns..(mi + 1) * ns];
                for (k, d) in js.dp.iter_mut().enumerate() {
                    let f = g.k_phase * md[k];
                    *d = Complex64::new(-st.im[k] * f, st.re[k] * f);
                }
                self.jac_column(b, js, out);
            }
            for (col, a) in &quad {
                let out = &mut jac[col * npx..(col + 1) * npx];
                for (px, o) in out.iter_mut().enumerate() {
                    let mut v = 0.0;
                    for (m, am) in a.iter().enumerate() {
                        v += am * mono[m * npx + px];
                    }
                    *o += v;
                }
            }
            js.mono = mono;
            for col in 0..ncol {
                if quad.iter().any(|(c, _)| *c == col) {
                    continue;
                }
                if col == 4 {
                    // CP1 radius: only the soft edge moves the amplitude.
                    js.dp.fill(Complex64::default());
                    for &k in &st.edge {
                        let a = st.amp[k];
                        js.dp[k] = Complex64::new(st.re[k], st.im[k]) * (st.da[k] / a);
                    }
                } else {
                    self.jac_dw(col, &g, sys, &mut js.dw);
                    for (k, d) in js.dp.iter_mut().enumerate() {
                        // dP = i k dW P
                        let f = g.k_phase * js.dw[k];
                        *d = Complex64::new(-st.im[k] * f, st.re[k] * f);
                    }
                }
                self.jac_column(b, js, &mut jac[col * npx..(col + 1) * npx]);
            }
        }
        Ok(psf)
    }

    /// The Jacobian columns whose `dW / d theta` ([`PupilPsf::jac_dw`]) is a quadratic
    /// polynomial in the pupil coordinates: C0, the focus offset and gain, the plate rotation, the
    /// source centre and the Zernike terms of radial order up to 2; each with its coefficients
    /// on `u, v, u^2, u v, v^2` (`(u, v) = (x, y) / R_stop`, the constant dropped: it does not
    /// change the intensity). Tested against `jac_dw` sample by sample.
    fn quadratic_columns(&self, g: &FrameGeom, sys: &SystemParams) -> Vec<(usize, [f64; 5])> {
        let o = &self.optics;
        let kappa = o.defocus_scale();
        let ncol = self.n_jacobian_columns();
        let c0 = sys.c0_m2;
        let CubicTerms {
            k3,
            a_half,
            c2,
            s2,
            lxr,
            lyr,
        } = g.cubic_terms(c0);
        let r = o.stop_radius_m;
        // [x, y, x^2, x y, y^2] in metres, then scaled to (u, v).
        let norm = |a: [f64; 5]| [a[0] * r, a[1] * r, a[2] * r * r, a[3] * r * r, a[4] * r * r];
        let mut out = Vec::with_capacity(8);
        let q = k3 * a_half / c0;
        out.push((
            0,
            norm([-lxr / c0, -lyr / c0, -q * c2, -2.0 * q * s2, q * c2]),
        ));
        out.push((1, norm([0.0, kappa * g.s, -0.5 * kappa, 0.0, -0.5 * kappa])));
        let gk = -0.5 * kappa * g.ramp_gain_factor;
        out.push((2, norm([0.0, 0.0, gk, 0.0, gk])));
        let f = 3.0 / c0;
        let h = 0.5 * (g.spx + g.spy);
        let ax = -2.0 * g.spx * g.spy + g.spy * g.spy; // coefficient of x'
        let ay = -g.spx * g.spx + 2.0 * g.spx * g.spy; // coefficient of y'
        out.push((
            3,
            norm([
                f * (ax * g.ct - ay * g.st),
                f * (ax * g.st + ay * g.ct),
                f * (h * c2 - 2.0 * a_half * s2),
                f * (2.0 * h * s2 + 4.0 * a_half * c2),
                f * (-h * c2 + 2.0 * a_half * s2),
            ]),
        ));
        for (j, zq) in self.zquad.iter().enumerate() {
            if let Some(a) = zq {
                out.push((5 + j, a.map(|v| v * o.wavelength_m)));
            }
        }
        let t = o.camera_pitch_m / o.relay_focal_m;
        out.push((ncol - 2, norm([t, 0.0, 0.0, 0.0, 0.0])));
        out.push((ncol - 1, norm([0.0, t, 0.0, 0.0, 0.0])));
        out
    }

    /// `dW / d theta` (metres per unit) of Jacobian column `col` (not the CP1 radius) on the
    /// support, with the expressions of [`PupilPsf::psf_jacobian_reference`].
    fn jac_dw(&self, col: usize, g: &FrameGeom, sys: &SystemParams, dw: &mut [f64]) {
        let o = &self.optics;
        let kappa = o.defocus_scale();
        let ncol = self.n_jacobian_columns();
        let c0 = sys.c0_m2;
        let CubicTerms {
            k3,
            a_half,
            c2,
            s2,
            lxr,
            lyr,
        } = g.cubic_terms(c0);
        let (sx, sy, sr2) = (&self.sx, &self.sy, &self.sr2);
        let ns = self.support.len();
        match col {
            0 => {
                for k in 0..ns {
                    let (x, y) = (sx[k], sy[k]);
                    dw[k] = -(k3 * a_half * (c2 * (x * x - y * y) + 2.0 * s2 * x * y)
                        + lxr * x
                        + lyr * y)
                        / c0;
                }
            }
            1 => {
                for k in 0..ns {
                    dw[k] = -0.5 * kappa * sr2[k] + kappa * g.s * sy[k];
                }
            }
            2 => {
                for k in 0..ns {
                    dw[k] = -0.5 * kappa * sr2[k] * g.ramp_gain_factor;
                }
            }
            3 => {
                for k in 0..ns {
                    let (x, y) = (sx[k], sy[k]);
                    let xp = g.ct * x + g.st * y;
                    let yp = -g.st * x + g.ct * y;
                    let dt1 = 0.5 * (g.spx + g.spy) * (xp * xp - yp * yp) + a_half * 4.0 * xp * yp;
                    let dt2 = -2.0 * g.spx * g.spy * xp - g.spx * g.spx * yp;
                    let dt3 = 2.0 * g.spx * g.spy * yp + g.spy * g.spy * xp;
                    dw[k] = (3.0 / c0) * (dt1 + dt2 + dt3);
                }
            }
            c if c < ncol - 2 => {
                let z = &self.basis[(c - 5) * ns..(c - 4) * ns];
                for k in 0..ns {
                    dw[k] = z[k] * o.wavelength_m;
                }
            }
            c if c == ncol - 2 => {
                for k in 0..ns {
                    dw[k] = o.camera_pitch_m * sx[k] / o.relay_focal_m;
                }
            }
            _ => {
                for k in 0..ns {
                    dw[k] = o.camera_pitch_m * sy[k] / o.relay_focal_m;
                }
            }
        }
    }

    /// One Jacobian column of band `b` from the support-ordered pupil derivative `js.dp` and the
    /// transposed field `js.field_t`: adds `weight * Wy dI Wx^T` into `out` (row-major crop).
    /// Compiled for AVX2+FMA when the processor has them (chosen at run time) and for the
    /// baseline; no fused multiply-adds either way (the same products and sums as the reference).
    fn jac_column(&self, b: &Band, js: &mut JacScratch, out: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
                #[target_feature(enable = "avx2,fma")]
                unsafe fn f(m: &PupilPsf, b: &Band, js: &mut JacScratch, out: &mut [f64]) {
                    m.jac_column_impl(b, js, out)
                }
                // SAFETY: the features were detected on this processor.
                unsafe { f(self, b, js, out) };
                return;
            }
        }
        self.jac_column_impl(b, js, out)
    }

    #[inline(always)]
    fn jac_column_impl(&self, b: &Band, js: &mut JacScratch, out: &mut [f64]) {
        const B: usize = JAC_BATCH;
        let n = self.sampling.pupil_n;
        let m = self.sampling.fft_n;
        let (nr, nc) = (b.rows.n_k, b.cols.n_k);
        let (rows, cols) = self.crop();
        js.lines.resize(B * m, Complex64::default());
        js.fft.resize(self.jfft.scratch_len, Complex64::default());
        // Row transforms at the needed columns, row-major `mid[iy * nc + c]`; rows without
        // support are never written and stay zero.
        js.mid.resize(n * nc, Complex64::default());
        let zero = Complex64::default();
        let col_runs = bin_runs(b.col_bins[0], nc, m);
        for chunk in self.runs.chunks(B) {
            let lines = &mut js.lines[..chunk.len() * m];
            for (l, (_, row)) in chunk.iter().enumerate() {
                // The runs, and zeros around them (the support's runs are in column order).
                let line = &mut lines[l * m..(l + 1) * m];
                let mut end = 0;
                for &[k0, len, ix0] in row {
                    line[end..ix0].fill(zero);
                    line[ix0..ix0 + len].copy_from_slice(&js.dp[k0..k0 + len]);
                    end = ix0 + len;
                }
                line[end..].fill(zero);
            }
            self.jfft.fft.process_with_scratch(lines, &mut js.fft);
            for (l, (iy, _)) in chunk.iter().enumerate() {
                let mut c = iy * nc;
                for &(k, len) in &col_runs {
                    js.mid[c..c + len].copy_from_slice(&lines[l * m + k..l * m + k + len]);
                    c += len;
                }
            }
        }
        // Column transforms (B per call); the intensity derivative of the B fine columns
        // (interleaved, `di[r * B + l]`) and their integration over pixel rows into the
        // transposed window `tmp[c * rows + r]`.
        let row_runs = bin_runs(b.row_bins[0], nr, m);
        js.di.resize(nr * B, 0.0);
        js.tmp.resize(nc * rows, 0.0);
        let mut c0 = 0;
        while c0 < nc {
            let nb = B.min(nc - c0);
            let lines = &mut js.lines[..nb * m];
            for l in 0..nb {
                lines[l * m + n..(l + 1) * m].fill(zero);
            }
            for iy in 0..n {
                let src = &js.mid[iy * nc + c0..iy * nc + c0 + nb];
                for (l, v) in src.iter().enumerate() {
                    lines[l * m + iy] = *v;
                }
            }
            self.jfft.fft.process_with_scratch(lines, &mut js.fft);
            for l in 0..nb {
                let line = &lines[l * m..(l + 1) * m];
                let e = &js.field_t[(c0 + l) * nr..(c0 + l + 1) * nr];
                let mut r = 0;
                for &(k, len) in &row_runs {
                    for ((o, e), d) in js.di[r * B + l..]
                        .iter_mut()
                        .step_by(B)
                        .zip(&e[r..r + len])
                        .zip(&line[k..k + len])
                    {
                        *o = 2.0 * (e.re * d.re + e.im * d.im) * self.norm;
                    }
                    r += len;
                }
            }
            for (r, (k0, w)) in b.jrow_taps.iter().enumerate() {
                let mut acc = [0.0f64; B];
                let di = &js.di[k0 * B..(k0 + w.len()) * B];
                for (wi, d) in w.iter().zip(di.chunks_exact(B)) {
                    for l in 0..B {
                        acc[l] += wi * d[l];
                    }
                }
                for l in 0..nb {
                    js.tmp[(c0 + l) * rows + r] = acc[l];
                }
            }
            c0 += nb;
        }
        // Integration over pixel columns, vectorised over the pixel rows.
        js.acc.resize(rows, 0.0);
        for (c, (k0, w)) in b.jcol_taps.iter().enumerate() {
            js.acc.fill(0.0);
            for (i, wi) in w.iter().enumerate() {
                let src = &js.tmp[(k0 + i) * rows..(k0 + i + 1) * rows];
                for (a, s) in js.acc.iter_mut().zip(src) {
                    *a += wi * s;
                }
            }
            for (r, a) in js.acc.iter().enumerate() {
                out[r * cols + c] += b.weight * a;
            }
        }
    }

    /// The slow twin of [`PupilPsf::psf_jacobian`]: the same forward-mode columns, each through
    /// the general pruned DFT ([`PrunedDft::forward`]) on the full pupil grid and the general
    /// pixel integration. Kept for the tests.
    ///
    /// Errors: as [`PsfModel::forward`].
    pub fn psf_jacobian_reference(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
    ) -> Result<(Vec<f64>, Vec<Vec<f64>>), ModelError> {
        let psf = self.forward(sys, frame, centre_px, ws)?;
        let n = self.sampling.pupil_n;
        let ns = self.support.len();
        let (rows, cols) = self.crop();
        let nz = self.noll.len();
        let ncol = crate::params::N_SYSTEM_SCALARS + nz + 2;
        let mut jac = vec![vec![0.0; rows * cols]; ncol];
        let o = &self.optics;
        let kappa = o.defocus_scale();
        let mut dw = vec![0.0; ns];
        let mut dp = vec![Complex64::default(); n * n];
        let mut de = Vec::new();
        let mut di = Vec::new();
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let c0 = sys.c0_m2;
            let k3 = -(3.0 / c0);
            let a_half = 0.5 * (g.spx - g.spy);
            let c2 = g.ct * g.ct - g.st * g.st;
            let s2 = 2.0 * g.st * g.ct;
            let lxr = -k3 * (g.spx * g.spx * g.ct - g.spy * g.spy * g.st);
            let lyr = -k3 * (g.spx * g.spx * g.st + g.spy * g.spy * g.ct);
            for col in 0..ncol {
                let st = &ws.bands[bi];
                let is_r1 = col == 4;
                if is_r1 {
                    for &i in &self.support {
                        dp[i] = Complex64::default();
                    }
                    for &k in &st.edge {
                        let a = st.amp[k];
                        let i = self.support[k];
                        dp[i] = Complex64::new(st.re[k], st.im[k]) * (st.da[k] / a);
                    }
                } else {
                    for k in 0..ns {
                        let x = self.sx[k];
                        let y = self.sy[k];
                        dw[k] = match col {
                            0 => {
                                -(k3 * a_half * (c2 * (x * x - y * y) + 2.0 * s2 * x * y)
                                    + lxr * x
                                    + lyr * y)
                                    / c0
                            }
                            1 => -0.5 * kappa * self.sr2[k] + kappa * g.s * y,
                            2 => -0.5 * kappa * self.sr2[k] * g.ramp_gain_factor,
                            3 => {
                                let xp = g.ct * x + g.st * y;
                                let yp = -g.st * x + g.ct * y;
                                let dt1 = 0.5 * (g.spx + g.spy) * (xp * xp - yp * yp)
                                    + a_half * 4.0 * xp * yp;
                                let dt2 = -2.0 * g.spx * g.spy * xp - g.spx * g.spx * yp;
                                let dt3 = 2.0 * g.spx * g.spy * yp + g.spy * g.spy * xp;
                                (3.0 / c0) * (dt1 + dt2 + dt3)
                            }
                            c if c < ncol - 2 => self.basis[(c - 5) * ns + k] * o.wavelength_m,
                            c if c == ncol - 2 => o.camera_pitch_m * x / o.relay_focal_m,
                            _ => o.camera_pitch_m * y / o.relay_focal_m,
                        };
                    }
                    for (k, &i) in self.support.iter().enumerate() {
                        // dP = i k dW P
                        let f = g.k_phase * dw[k];
                        dp[i] = Complex64::new(-st.im[k] * f, st.re[k] * f);
                    }
                }
                de.resize(b.rows.n_k * b.cols.n_k, Complex64::default());
                self.dft
                    .forward(&dp, &b.row_bins, &b.col_bins, &mut de, &mut ws.dft);
                di.clear();
                di.extend(
                    st.field
                        .iter()
                        .zip(&de)
                        .map(|(e, d)| 2.0 * (e.re * d.re + e.im * d.im) * self.norm),
                );
                self.integrate(b, &di, b.weight, &mut jac[col], &mut ws.tmp);
            }
        }
        Ok((psf, jac))
    }

    /// Pixelated PSF of given pupil fields (one per band, row-major `pupil_n^2`, in the same
    /// normalisation as [`PsfModel::forward`]'s pupil), by the same DFT and pixel integration.
    /// Used by the relay chain (level 3) to share the last propagation exactly.
    pub fn psf_from_pupils(&self, pupils: &[Vec<Complex64>]) -> Result<Vec<f64>, ModelError> {
        if pupils.len() != self.bands.len() {
            return Err(ModelError::Size {
                name: "pupil fields (one per band)".into(),
                expected: self.bands.len(),
                got: pupils.len(),
            });
        }
        let (rows, cols) = self.crop();
        let mut psf = vec![0.0; rows * cols];
        let mut scratch = DftScratch::default();
        let mut tmp = Vec::new();
        for (b, pupil) in self.bands.iter().zip(pupils) {
            let n2 = self.sampling.pupil_n * self.sampling.pupil_n;
            if pupil.len() != n2 {
                return Err(ModelError::Size {
                    name: "pupil field".into(),
                    expected: n2,
                    got: pupil.len(),
                });
            }
            let mut field = vec![Complex64::default(); b.rows.n_k * b.cols.n_k];
            self.dft
                .forward(pupil, &b.row_bins, &b.col_bins, &mut field, &mut scratch);
            let intensity: Vec<f64> = field.iter().map(|e| e.norm_sqr() * self.norm).collect();
            self.integrate(b, &intensity, b.weight, &mut psf, &mut tmp);
        }
        Ok(psf)
    }

    /// Pupil sample coordinates (x = column, y = row), metres, and the stop amplitude.
    pub fn pupil_grid(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.xs, &self.ys, &self.a_stop)
    }

    /// Check the sampled phase for rays that would wrap into the crop (support-ordered phase
    /// and amplitude).
    fn guard(&self, b: &Band, phase: &[f64], amp: &[f64]) -> Result<(), ModelError> {
        let mut max = [0.0f64; 2];
        for k in 0..phase.len() {
            if amp[k] <= 0.0 {
                continue;
            }
            let r = self.right[k];
            if r != usize::MAX && amp[r] > 0.0 {
                max[0] = max[0].max((phase[r] - phase[k]).abs());
            }
            let d = self.down[k];
            if d != usize::MAX && amp[d] > 0.0 {
                max[1] = max[1].max((phase[d] - phase[k]).abs());
            }
        }
        for axis in 0..2 {
            if max[axis] > b.max_step[axis] {
                let land = max[axis] / (2.0 * PI) * b.fov_px[axis];
                let limit = b.max_step[axis] / (2.0 * PI) * b.fov_px[axis];
                return Err(ModelError::Aliasing {
                    what: format!(
                        "ray landing distance along {} at {:.0} nm (px from crop centre)",
                        if axis == 0 { "x" } else { "y" },
                        b.lambda * 1e9
                    ),
                    got: land,
                    expected: format!("<= {limit:.1} px, beyond which the DFT wraps rays into the crop"),
                    hint: "reduce the defocus or source offset, or raise pupil_n (with fft_n = 2 pupil_n)"
                        .into(),
                });
            }
        }
        Ok(())
    }
}

/// Dot product with eight independent accumulators (vectorises; no fast-math needed).
#[inline(always)]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    acc.iter().sum::<f64>() + tail
}

/// `[sum w x, sum w y, sum w x^2, sum w y^2, sum w x y]`, four lanes at a time.
#[inline(always)]
fn moments(w: &[f64], x: &[f64], y: &[f64]) -> [f64; 5] {
    let mut acc = [[0.0f64; 4]; 5];
    let n4 = w.len() / 4 * 4;
    for k in (0..n4).step_by(4) {
        for l in 0..4 {
            let (wi, xi, yi) = (w[k + l], x[k + l], y[k + l]);
            let wx = wi * xi;
            let wy = wi * yi;
            acc[0][l] += wx;
            acc[1][l] += wy;
            acc[2][l] += wx * xi;
            acc[3][l] += wy * yi;
            acc[4][l] += wx * yi;
        }
    }
    let mut out = [0.0; 5];
    for (o, a) in out.iter_mut().zip(&acc) {
        *o = a.iter().sum();
    }
    for k in n4..w.len() {
        let (wi, xi, yi) = (w[k], x[k], y[k]);
        out[0] += wi * xi;
        out[1] += wi * yi;
        out[2] += wi * xi * xi;
        out[3] += wi * yi * yi;
        out[4] += wi * xi * yi;
    }
    out
}

/// Soft-edged disk: 1 inside, 0 outside, linear over one sample `dx` across the edge.
#[inline]
pub(crate) fn soft_disk(d: f64, radius: f64, dx: f64) -> f64 {
    (0.5 + (radius - d) / dx).clamp(0.0, 1.0)
}

impl PsfModel for PupilPsf {
    type Workspace = PupilWorkspace;

    fn name(&self) -> &'static str {
        "pupil"
    }
    fn crop(&self) -> (usize, usize) {
        (self.sampling.crop_rows, self.sampling.crop_cols)
    }
    fn n_zernike(&self) -> usize {
        self.noll.len()
    }
    fn noll(&self) -> &[usize] {
        &self.noll
    }

    fn forward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
    ) -> Result<Vec<f64>, ModelError> {
        self.check(sys, frame, centre_px)?;
        let n = self.sampling.pupil_n;
        let ns = self.support.len();
        let (rows, cols) = self.crop();
        let mut psf = vec![0.0; rows * cols];
        ws.bands.resize(self.bands.len(), BandState::default());
        self.zernike_path(sys, &mut ws.zpath);
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let st = &mut ws.bands[bi];
            for v in [
                &mut st.amp,
                &mut st.da,
                &mut st.phase,
                &mut st.re,
                &mut st.im,
            ] {
                v.resize(ns, 0.0);
            }
            st.edge.clear();
            self.fill_band(st, &g, sys, frame, &ws.zpath);
            // Only support entries are ever written, so the rest stays zero across calls.
            st.pupil.resize(n * n, Complex64::default());
            for (k, &i) in self.support.iter().enumerate() {
                st.pupil[i] = Complex64::new(st.re[k], st.im[k]);
            }
            self.guard(b, &st.phase, &st.amp)?;
            let nf = b.rows.n_k * b.cols.n_k;
            st.field.resize(nf, Complex64::default());
            self.dft.forward(
                &st.pupil,
                &b.row_bins,
                &b.col_bins,
                &mut st.field,
                &mut ws.dft,
            );
            st.intensity.clear();
            st.intensity
                .extend(st.field.iter().map(|e| e.norm_sqr() * self.norm));
            self.integrate(b, &st.intensity, b.weight, &mut psf, &mut ws.tmp);
        }
        Ok(psf)
    }

    fn backward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut PupilWorkspace,
        cotangent: &[f64],
    ) -> PsfGrad {
        let n = self.sampling.pupil_n;
        let mut grad = sys.zeros_like();
        let mut centre = [0.0; 2];

        let o = &self.optics;
        let kappa = o.defocus_scale();
        let mut g_fine = Vec::new();
        for (bi, b) in self.bands.iter().enumerate() {
            let g = self.geom(sys, frame, centre_px, b);
            let nf = b.rows.n_k * b.cols.n_k;
            g_fine.resize(nf, 0.0);
            self.integrate_adjoint(b, cotangent, b.weight, &mut g_fine, &mut ws.tmp);
            let st = &ws.bands[bi];
            ws.g_field.clear();
            ws.g_field.extend(
                st.field
                    .iter()
                    .zip(&g_fine)
                    .map(|(e, gi)| e * (2.0 * gi * self.norm)),
            );
            ws.grad_pupil.resize(n * n, Complex64::default());
            self.dft.adjoint(
                &ws.g_field,
                &b.row_bins,
                &b.col_bins,
                &mut ws.grad_pupil,
                &mut ws.dft,
            );
            let st = &ws.bands[bi];
            // dL/dW per support sample: k Im(g_P conj(P)).
            self.phase_gradient(&ws.grad_pupil, st, g.k_phase, &mut ws.gw);
            // CP1 radius: dL/dA = Re(conj(g_P) e^{i phi}) on the soft edge.
            for &k in &st.edge {
                let gp = ws.grad_pupil[self.support[k]];
                let a = st.amp[k];
                grad.cp1_radius_m += (gp.re * st.re[k] + gp.im * st.im[k]) / a * st.da[k];
            }
            // Moments of dL/dW: every non-Zernike parameter enters W as a quadratic polynomial.
            let [mx, my, mxx, myy, mxy] = self.moments_dispatch(&ws.gw);
            let c2 = g.ct * g.ct - g.st * g.st;
            let s2 = 2.0 * g.st * g.ct;
            let q = c2 * (mxx - myy) + 2.0 * s2 * mxy; // sum gw (x'^2 - y'^2)
            let xp = g.ct * mx + g.st * my; // sum gw x'
            let yp = -g.st * mx + g.ct * my; // sum gw y'
            let pxy = -0.5 * s2 * (mxx - myy) + c2 * mxy; // sum gw x' y'
            let a_half = 0.5 * (g.spx - g.spy);
            let c0 = sys.c0_m2;
            let bracket = a_half * q - g.spx * g.spx * xp - g.spy * g.spy * yp;
            grad.c0_m2 += (3.0 / (c0 * c0)) * bracket;
            let dt1 = 0.5 * (g.spx + g.spy) * q + 4.0 * a_half * pxy;
            let dt2 = -2.0 * g.spx * g.spy * xp - g.spx * g.spx * yp;
            let dt3 = 2.0 * g.spx * g.spy * yp + g.spy * g.spy * xp;
            grad.plate_rotation_rad += (3.0 / c0) * (dt1 + dt2 + dt3);
            let r2m = mxx + myy;
            grad.focus_offset_d += -0.5 * kappa * r2m + kappa * g.s * my;
            grad.focus_gain_d_per_cpx += -0.5 * kappa * r2m * g.ramp_gain_factor;
            centre[0] += mx * o.camera_pitch_m / o.relay_focal_m;
            centre[1] += my * o.camera_pitch_m / o.relay_focal_m;
            self.zernike_grads(&ws.gw, o.wavelength_m, &mut grad.zernike_waves);
        }
        PsfGrad {
            system: grad,
            centre,
        }
    }
}

/// Power of the Split-Lohmann lens for a diagonal ramp, P2 space, dioptres (3 sqrt2 |s| / C0).
pub fn split_lohmann_power_d(optics: &OpticsConfig, ramp_cycles_per_px: f64) -> f64 {
    3.0 * SQRT_2 * optics.shift_m(ramp_cycles_per_px, optics.wavelength_m) / optics.c0_m2
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The quadratic columns' monomial coefficients against `jac_dw`, sample by sample on the
    /// support (up to a constant, which does not change the intensity), for both ramp signs,
    /// a rotated plate and two wavelengths.
    #[test]
    fn quadratic_columns_reproduce_the_phase_derivatives() {
        let o = OpticsConfig::prototype();
        let noll = [2, 3, 4, 5, 6, 7, 8, 11];
        let spectrum = Spectrum::new(vec![500e-9, 560e-9], vec![1.0, 2.0]).unwrap();
        let m = PupilPsf::new(o, SamplingSpec::new(48, 24), spectrum, &noll).unwrap();
        let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
        sys.plate_rotation_rad = 0.04;
        let ns = m.support.len();
        let mut dw = vec![0.0; ns];
        let mut n_quad = 0;
        for ramp in [-0.06, 0.0, 0.05] {
            let frame = Frame {
                object_d: 2.15 + sys.focus_gain_d_per_cpx * ramp,
                ramp_cycles_per_px: ramp,
                view: View::Full,
            };
            for b in &m.bands {
                let g = m.geom(&sys, &frame, [10.3, 12.8], b);
                let quad = m.quadratic_columns(&g, &sys);
                // Every column but the CP1 radius and the Zernike terms of order 3 (7, 8, 11).
                assert_eq!(quad.len(), m.n_jacobian_columns() - 4);
                for (col, a) in &quad {
                    m.jac_dw(*col, &g, &sys, &mut dw);
                    let scale = dw.iter().fold(0.0f64, |s, v| s.max(v.abs()));
                    let resid: Vec<f64> = (0..ns)
                        .map(|k| {
                            (0..N_MONO).map(|i| a[i] * m.mono[i * ns + k]).sum::<f64>() - dw[k]
                        })
                        .collect();
                    let err = resid
                        .iter()
                        .fold(0.0f64, |s, r| s.max((r - resid[0]).abs()));
                    assert!(
                        err <= 1e-12 * scale.max(1e-300),
                        "column {col}, ramp {ramp}: {err} of {scale}"
                    );
                    n_quad += 1;
                }
            }
        }
        assert!(n_quad > 0);
    }

    /// The fused Jacobian pass against its slow twin (general pruned DFT on the full grid, general
    /// pixel integration), column by column, for a full and a half-pupil view, one and two bands,
    /// 2x and 3x DFT lengths and a rectangular crop.
    #[test]
    fn fused_jacobian_equals_the_reference() {
        let o = OpticsConfig::prototype();
        let noll = [4, 5, 6, 7, 8, 11, 16];
        let cases = [
            (View::Full, Spectrum::mono(530e-9), 2, (24, 24)),
            (View::Full, Spectrum::mono(530e-9), 3, (20, 28)),
            (
                View::Left,
                Spectrum::new(vec![500e-9, 560e-9], vec![1.0, 2.0]).unwrap(),
                3,
                (24, 24),
            ),
        ];
        for (view, spectrum, factor, (rows, cols)) in cases {
            let sampling = SamplingSpec {
                fft_n: factor * 48,
                crop_rows: rows,
                crop_cols: cols,
                ..SamplingSpec::new(48, rows)
            };
            let m = PupilPsf::new(o, sampling, spectrum, &noll).unwrap();
            let mut sys = SystemParams::nominal(&o, 2.0, noll.len());
            sys.zernike_waves = vec![0.05, -0.03, 0.02, 0.04, -0.02, 0.01, 0.03];
            sys.plate_rotation_rad = 0.04;
            sys.cp1_radius_m *= 0.95;
            let frame = Frame {
                object_d: 2.15 + sys.focus_gain_d_per_cpx * 0.06,
                ramp_cycles_per_px: 0.06,
                view,
            };
            let centre = [(cols as f64) / 2.0 - 0.7, (rows as f64) / 2.0 + 0.4];
            let mut ws = PupilWorkspace::default();
            let (psf_r, jac_r) = m
                .psf_jacobian_reference(&sys, &frame, centre, &mut ws)
                .unwrap();
            // Twice with one workspace: stale buffers must not leak into the second call.
            for _ in 0..2 {
                let (psf, jac) = m.psf_jacobian(&sys, &frame, centre, &mut ws).unwrap();
                assert_eq!(psf, psf_r);
                assert_eq!(jac.len(), jac_r.len());
                for (c, (a, b)) in jac.iter().zip(&jac_r).enumerate() {
                    let scale = b.iter().fold(0.0f64, |s, v| s.max(v.abs()));
                    assert!(scale > 0.0, "column {c} is zero");
                    let err = a
                        .iter()
                        .zip(b)
                        .fold(0.0f64, |s, (x, y)| s.max((x - y).abs()));
                    assert!(err <= 1e-12 * scale, "column {c}: {err} of {scale}");
                }
            }
        }
    }
}
