//! Calibration of the Split-Lohmann model from a measured PSF stack: `svaf-calib fit`.
//!
//! # Pipeline
//! 1. [`prepare`]: read the manifest and images, subtract darks, mask saturated and hot pixels,
//!    estimate the read noise, detect the source, cut a crop per source (frames of one source share
//!    it), and weight every pixel by its inverse variance `1 / (d / g + sigma_read^2)`.
//! 2. [`coarse_start`]: a start that does not need a close guess: each frame's background and
//!    flux; per ramp, the depth of best focus from a sharpness measure (parabola through the
//!    sharpest depth and its neighbours); a line through those gives `focus_offset_d` and
//!    `focus_gain_d_per_cpx`; the source position from the sharpest frame's centroid. C0, the plate
//!    rotation and the CP1 radius start at their nominal values, aberrations at zero.
//! 3. [`StackProblem`]: the level-2 model of every frame, `counts = amplitude psf + background`,
//!    with the system parameters shared by all frames, one position per source, one amplitude and
//!    background per frame. It hands Levenberg-Marquardt ([`lm::LevenbergMarquardt`]) the normal
//!    equations assembled frame by frame in parallel from the forward-mode PSF Jacobian (one
//!    matrix product `J^T [W J, W_model J, W r]` per frame). Between full assemblies LM may take
//!    chord steps: the last `J^T W J` with the exact adjoint gradient, while they contract; the
//!    last step always starts from a full assembly within the settling tolerance (criterion in
//!    `FisherTracked`), so the optimum and its Fisher information are those of plain LM. Above
//!    the Nyquist sampling (`fft_factor` > 2) the matrices before that one (the identifiability
//!    probe's too) come from the same model at `fft_factor` 2, about half the cost, while LM's
//!    costs and gradients stay the fit's own: the fixed point does not move. The slow twin
//!    [`fit_stack_reference`] assembles the fit's own Jacobian at every accepted point.
//! 4. Identifiability: before fitting, the Fisher information at the start is checked; a system
//!    parameter along a (near-)null direction (e.g. C0, the plate rotation and the CP1 radius when
//!    every ramp is zero) is held fixed and reported as not identifiable.
//! 5. Uncertainty: `Cov = F^{-1} max(1, chi2/dof)` from the Fisher information `F = J^T W J` at
//!    the optimum; with a known truth, the Cramer-Rao bound `F(truth)^{-1}` for the same data.
//!
//! Frames the sampling cannot represent at the start (the pupil grid's guard) are excluded and
//! listed, instead of being fitted with a wrong PSF.
//!
//! # Cargo feature `nlopt`
//! The NLopt solvers ([`SolverKind::NloptLbfgs`], [`SolverKind::NloptBobyqa`]), the global
//! start ([`StartKind::Global`], [`global`]) and the geometric rung of the model ladder
//! ([`ladder::fit_geometric`]) run NLopt's C library, which `svaf-calib` builds only with its
//! `nlopt` feature (off by default; the CLI turns it on). Without it they return
//! [`FitError::MissingFeature`]; every other method is pure Rust.
//!
//! # Files
//! - `options.rs`: [`FitOptions`], [`StartKind`], [`SolverKind`], [`FitError`], [`Progress`].
//! - `packing.rs`: the scaled parameter vector shared with the dot-grid fit (layout, scales,
//!   names; [`fit_parameter_names`]).
//! - `prepare.rs`: step 1, [`prepare`] into a [`PreparedStack`].
//! - `start.rs`: step 2, [`coarse_start`], [`start`], [`build_problem`].
//! - `problem.rs`: step 3, [`StackProblem`]: model, cost, adjoint gradient, normal equations.
//! - `fisher.rs`: Levenberg-Marquardt's Fisher-tracking view (chord steps, coarse matrices),
//!   the identifiability rule (step 4) and [`cramer_rao`].
//! - `solvers.rs`: the local solvers of [`SolverKind`].
//! - `driver.rs`: [`fit_stack`] from start to [`FitResult`], with the uncertainty (step 5).
//! - `calib_json.rs`: the fit's `Calibration` record.

mod calib_json;
pub mod dotgrid;
mod driver;
pub mod field;
mod fisher;
pub mod global;
pub mod ladder;
pub mod lm;
mod options;
mod packing;
mod prepare;
mod problem;
pub mod quality;
mod solvers;
mod start;
pub mod study;

pub use driver::{fit_stack, fit_stack_reference, FitResult};

/// The keys every `calib.json` `fit` block carries, PSF stack and dot grid alike: `kind`
/// (`psf_stack` | `dot_grid`), the solver and start, the iteration record, χ²/dof and its
/// degrees of freedom, the verdict (`quality`, `quality_checks`, `sigma_inflation`), the
/// parameters held as not identifiable, and `correlation`, the correlation matrix of the
/// fitted parameters named by `parameter_names` (a stack: every fitted parameter; a dot grid:
/// the system and field terms). Each kind adds its own keys (`frames_excluded`, `sources_px`;
/// `observations_excluded`, `dots_px`, ...).
pub const COMMON_FIT_KEYS: [&str; 18] = [
    "kind",
    "solver",
    "start",
    "iterations",
    "max_iterations",
    "converged",
    "termination",
    "seconds",
    "chi2_per_dof",
    "dof",
    "quality",
    "quality_checks",
    "sigma_inflation",
    "not_identifiable",
    "parameter_names",
    "correlation",
    "read_noise_adu",
    "frames_used",
];
pub use fisher::{cramer_rao, cramer_rao_scaled};
pub use options::{FitError, FitOptions, Progress, SolverKind, StartKind};
pub use packing::{fit_parameter_names, OBJECT_DEFOCUS_SCALE};
pub use prepare::{distinct_depths, prepare, PreparedFrame, PreparedStack};
pub use problem::{StackProblem, Unpacked};
pub(crate) use start::system_scales;
pub use start::{
    build_problem, coarse_start, focus_line, stack_problem_at_start, start, start_at, Start,
};
