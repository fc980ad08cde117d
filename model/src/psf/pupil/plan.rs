//! Planning: the pupil grid, its support, the Zernike basis and the per-band pixel axes; and the
//! per-frame geometry.

use super::soft_disk;
use super::state::{trim_taps, Band, FrameGeom, JacFft, PupilPsf, N_MONO, WRAP_MARGIN_PX};
use crate::config::OpticsConfig;
use crate::error::ModelError;
use crate::fft2::PrunedDft;
use crate::params::{Frame, Spectrum, SystemParams};
use crate::sampling::{PixelAxis, SamplingSpec};
use crate::zernike::Zernike;
use rustfft::FftPlanner;
use std::f64::consts::{FRAC_PI_4, PI};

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
        let (right, down) = support_neighbours(&support, n);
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
        let zquad = quadratic_zernike(&zern, &mono, &basis, ns);
        let s0: f64 = a_stop.iter().map(|a| a * a).sum();
        let norm = 1.0 / ((sampling.fft_n * sampling.fft_n) as f64 * s0);
        let bands = plan_bands(&optics, &sampling, &spectrum, dx)?;
        let runs = support_runs(&support, n);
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

    pub(super) fn geom(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre: [f64; 2],
        band: &Band,
    ) -> FrameGeom {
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
}

/// Support index of the right (+x) and lower (+y) neighbour of every support sample, or
/// `usize::MAX` at the stop's edge (`n x n` row-major grid).
fn support_neighbours(support: &[usize], n: usize) -> (Vec<usize>, Vec<usize>) {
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
    (right, down)
}

/// Per Zernike term, its coefficients on the quadratic monomials `mono` when it is a quadratic
/// polynomial on the support (`ns` samples), else `None`.
fn quadratic_zernike(
    zern: &[Zernike],
    mono: &[f64],
    basis: &[f64],
    ns: usize,
) -> Vec<Option<[f64; 5]>> {
    zern.iter()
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
        .collect()
}

/// The per-wavelength pixel axes, DFT bins and aliasing limits (`dx`: pupil sample spacing).
fn plan_bands(
    optics: &OpticsConfig,
    sampling: &SamplingSpec,
    spectrum: &Spectrum,
    dx: f64,
) -> Result<Vec<Band>, ModelError> {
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
    Ok(bands)
}

/// The support (row-major indices into the `n x n` grid) by pupil row: `(row, its runs as
/// [first support index, length, first column])`.
fn support_runs(support: &[usize], n: usize) -> Vec<(usize, Vec<[usize; 3]>)> {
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
    runs
}
