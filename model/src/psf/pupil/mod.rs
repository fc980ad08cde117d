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
//! Non-physical parameters return [`ModelError::OutOfRange`](crate::error::ModelError::OutOfRange). A frame whose rays (the local pupil
//! phase slope) land so far from the crop centre that the periodic DFT would wrap them back into
//! the crop returns [`ModelError::Aliasing`](crate::error::ModelError::Aliasing) naming the landing distance and the limit, instead of
//! a wrong PSF.
//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `state.rs` | [`PupilPsf`] and its planned per-band data, [`PupilWorkspace`], [`PupilTrace`], the per-frame geometry |
//! | `plan.rs` | [`PupilPsf::new`] (grid, support, Zernike basis, pixel axes) and the frame geometry |
//! | `kernels.rs` | the hot loops (pupil fill, Zernike path, gradient moments), with AVX2+FMA builds |
//! | `forward.rs` | [`PsfModel`](super::PsfModel) for [`PupilPsf`]: forward, backward, pixel integration, aliasing guard |
//! | `jacobian.rs` | [`PupilPsf::psf_jacobian`]: the fused forward-mode pass and its slow twin |

mod forward;
mod jacobian;
mod kernels;
mod plan;
mod state;

pub use forward::split_lohmann_power_d;
pub(crate) use kernels::soft_disk;
pub use state::{PupilPsf, PupilTrace, PupilWorkspace};

#[cfg(test)]
mod tests;
