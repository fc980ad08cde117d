//! The model's planned data ([`PupilPsf`], per band [`Band`]), its workspaces and the per-frame
//! geometry.

use crate::config::OpticsConfig;
use crate::fft2::{DftScratch, PrunedDft};
use crate::sampling::{PixelAxis, SamplingSpec};
use num_complex::Complex64;
use rustfft::Fft;
use std::sync::Arc;

/// Margin, in sensor pixels, kept between wrapped rays and the crop edge (diffraction spread).
pub(super) const WRAP_MARGIN_PX: f64 = 2.0;

/// Wavelength-dependent precomputation.
#[derive(Debug, Clone)]
pub(super) struct Band {
    pub(super) lambda: f64,
    pub(super) weight: f64,
    pub(super) rows: PixelAxis,
    pub(super) cols: PixelAxis,
    pub(super) row_bins: Vec<usize>,
    pub(super) col_bins: Vec<usize>,
    /// Largest allowed phase step between neighbouring pupil samples, per axis (x, y), radians.
    pub(super) max_step: [f64; 2],
    pub(super) fov_px: [f64; 2],
    /// The pixel taps without their zero-weight ends (the Jacobian's fused pass): per pixel,
    /// the first local fine index and the weights.
    pub(super) jrow_taps: Vec<(usize, Vec<f64>)>,
    pub(super) jcol_taps: Vec<(usize, Vec<f64>)>,
}

/// Taps with their leading and trailing zero weights removed (the products they skip are
/// exact zeros).
pub(super) fn trim_taps(taps: &[(usize, Vec<f64>)]) -> Vec<(usize, Vec<f64>)> {
    taps.iter()
        .map(|(k0, w)| {
            let first = w.iter().position(|v| *v != 0.0).unwrap_or(w.len());
            let last = w.iter().rposition(|v| *v != 0.0).map_or(first, |i| i + 1);
            (k0 + first, w[first..last.max(first)].to_vec())
        })
        .collect()
}

/// The bins `k_min .. k_min + n` (mod `m`) as at most two contiguous runs `(first bin, count)`.
pub(super) fn bin_runs(first: usize, n: usize, m: usize) -> [(usize, usize); 2] {
    let a = n.min(m - first);
    [(first, a), (0, n - a)]
}

/// The level-2 (pupil, Fraunhofer) PSF model. Plan once, evaluate many.
#[derive(Debug)]
pub struct PupilPsf {
    pub(super) optics: OpticsConfig,
    pub(super) sampling: SamplingSpec,
    pub(super) noll: Vec<usize>,
    pub(super) dx: f64,
    /// Pupil sample coordinates (x = column, y = row), metres, row-major pupil_n^2.
    pub(super) xs: Vec<f64>,
    pub(super) ys: Vec<f64>,
    pub(super) a_stop: Vec<f64>,
    /// Indices of samples inside the (soft) stop.
    pub(super) support: Vec<usize>,
    /// Support-ordered x, y, r^2 and stop amplitude (contiguous for vectorised passes).
    pub(super) sx: Vec<f64>,
    pub(super) sy: Vec<f64>,
    pub(super) sr2: Vec<f64>,
    pub(super) sa: Vec<f64>,
    /// Support index of the right (+x) and lower (+y) neighbour of each support sample, or
    /// `usize::MAX` at the stop's edge: the aliasing guard walks these pairs.
    pub(super) right: Vec<usize>,
    pub(super) down: Vec<usize>,
    /// Zernike basis on the support: basis[j * support.len() + k].
    pub(super) basis: Vec<f64>,
    pub(super) norm: f64,
    pub(super) bands: Vec<Band>,
    pub(super) dft: PrunedDft,
    /// The support by pupil row: (row, its runs as [first support index, length, first column]).
    pub(super) runs: Vec<(usize, Vec<[usize; 3]>)>,
    /// The length-`fft_n` forward transform of the Jacobian's fused pass.
    pub(super) jfft: JacFft,
    /// The quadratic monomials `u, v, u^2, u v, v^2` of the normalised pupil coordinates
    /// `(u, v) = (x, y) / R_stop` on the support, `mono[m * support.len() + k]`: every Jacobian
    /// column whose phase derivative is a quadratic polynomial is a combination of their
    /// columns ([`PupilPsf::quadratic_columns`]).
    pub(super) mono: Vec<f64>,
    /// Per Zernike term, its coefficients on `mono` when it is a quadratic polynomial (the
    /// constant dropped: a constant phase does not change the intensity).
    pub(super) zquad: Vec<Option<[f64; 5]>>,
}

/// Monomials combined into the Jacobian's quadratic columns ([`PupilPsf::quadratic_columns`]).
pub(super) const N_MONO: usize = 5;

/// A planned forward FFT of length `fft_n` (for [`PupilPsf::psf_jacobian_into`]).
pub(super) struct JacFft {
    pub(super) fft: Arc<dyn Fft<f64>>,
    pub(super) scratch_len: usize,
}

impl std::fmt::Debug for JacFft {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "JacFft({})", self.fft.len())
    }
}

/// Transforms per FFT call in the Jacobian's fused pass (rows, then columns, in batches).
pub(super) const JAC_BATCH: usize = 4;

/// Intermediates of one band's forward pass.
#[derive(Default, Clone)]
pub(super) struct BandState {
    pub(super) pupil: Vec<Complex64>,
    pub(super) field: Vec<Complex64>,
    pub(super) intensity: Vec<f64>,
    /// Support-ordered amplitude, its R1 derivative and phase.
    pub(super) amp: Vec<f64>,
    pub(super) da: Vec<f64>,
    pub(super) phase: Vec<f64>,
    pub(super) re: Vec<f64>,
    pub(super) im: Vec<f64>,
    /// Support indices where the CP1 soft edge has a slope.
    pub(super) edge: Vec<usize>,
}

/// Workspace of [`PupilPsf`].
#[derive(Default)]
pub struct PupilWorkspace {
    pub(super) bands: Vec<BandState>,
    pub(super) dft: DftScratch,
    pub(super) tmp: Vec<f64>,
    pub(super) grad_pupil: Vec<Complex64>,
    pub(super) g_field: Vec<Complex64>,
    pub(super) zpath: Vec<f64>,
    pub(super) gw: Vec<f64>,
    pub(super) jac: JacScratch,
}

/// Buffers of the Jacobian's fused pass ([`PupilPsf::psf_jacobian_into`]).
#[derive(Default)]
pub(super) struct JacScratch {
    /// `JAC_BATCH` lines of `fft_n`.
    pub(super) lines: Vec<Complex64>,
    pub(super) fft: Vec<Complex64>,
    /// Row transforms at the needed columns, transposed: `mid[c * pupil_n + iy]`.
    pub(super) mid: Vec<Complex64>,
    /// The band's field, transposed: `field_t[c * n_rows + r]`.
    pub(super) field_t: Vec<Complex64>,
    /// Support-ordered pupil derivative and phase derivative of one column.
    pub(super) dp: Vec<Complex64>,
    pub(super) dw: Vec<f64>,
    /// Intensity derivative of `JAC_BATCH` fine columns (interleaved), the row-integrated window
    /// (transposed, `n_cols x rows`) and one pixel column.
    pub(super) di: Vec<f64>,
    pub(super) tmp: Vec<f64>,
    pub(super) acc: Vec<f64>,
    /// The monomials' columns of one band (`N_MONO x rows x cols`).
    pub(super) mono: Vec<f64>,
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
pub(super) struct FrameGeom {
    pub(super) s: f64,
    pub(super) ct: f64,
    pub(super) st: f64,
    pub(super) spx: f64,
    pub(super) spy: f64,
    pub(super) defocus: f64, // kappa (D_obj - D_focus)
    pub(super) ramp_gain_factor: f64,
    pub(super) ux: f64, // centre offset (metres) / f0 -> slope
    pub(super) uy: f64,
    pub(super) walk: f64, // kappa (D_obj - offset) s: the defocus-walk slope along y
    pub(super) k_phase: f64,
}

/// The split cubic's quadratic phase terms of one frame (shared by the forward model and the
/// fast Jacobian columns; `psf_jacobian_reference` keeps its own copy as the slow twin):
/// `W = k3 a_half (c2 (x^2 - y^2) + 2 s2 x y) + lxr x + lyr y + ...`.
pub(super) struct CubicTerms {
    pub(super) k3: f64,
    pub(super) a_half: f64,
    pub(super) c2: f64,
    pub(super) s2: f64,
    pub(super) lxr: f64,
    pub(super) lyr: f64,
}

impl FrameGeom {
    pub(super) fn cubic_terms(&self, c0_m2: f64) -> CubicTerms {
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
