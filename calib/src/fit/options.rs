//! The fit's options, its choice of start and solver, its errors and its progress callback.

use crate::io::IoError;
use crate::manifest::ManifestError;
use std::path::PathBuf;
use svaf_model::{ModelError, SamplingSpec};

use super::quality;

/// Errors of the fit; each names the file and what was expected.
#[derive(Debug, thiserror::Error)]
pub enum FitError {
    #[error(transparent)]
    Manifest(#[from] ManifestError),
    #[error(transparent)]
    Io(#[from] IoError),
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("{path}: {what}: expected {expected}, got {got}")]
    Data {
        path: PathBuf,
        what: String,
        expected: String,
        got: String,
    },
    #[error("{0}")]
    NotIdentifiable(String),
    #[error("solver failed: {0}")]
    Solver(String),
    /// The method asked for needs a cargo feature this build of `svaf-calib` lacks (the NLopt
    /// solvers and the global start need `nlopt`).
    #[error(
        "{what} needs NLopt, and this build of svaf-calib lacks its `{feature}` cargo feature \
         (build with `--features {feature}`)"
    )]
    MissingFeature { feature: &'static str, what: String },
    /// A model size out of range or over the memory budget ([`crate::budget`]).
    #[error(transparent)]
    Size(#[from] crate::budget::SizeError),
}

impl FitError {
    /// [`FitError::MissingFeature`] for the `nlopt` feature.
    pub fn missing_nlopt(what: impl Into<String>) -> Self {
        Self::MissingFeature {
            feature: "nlopt",
            what: what.into(),
        }
    }
}

/// Options of the fit.
#[derive(Debug, Clone)]
pub struct FitOptions {
    /// Pupil samples of the level-2 model (DFT 2x).
    pub pupil_n: usize,
    /// Crop size in pixels (at most the image size).
    pub crop: usize,
    /// Zernike terms to fit (Noll indices).
    pub noll: Vec<usize>,
    /// Iteration limit of the solver.
    pub max_iters: u64,
    /// The solver.
    pub solver: SolverKind,
    /// Where the fit starts.
    pub start: StartKind,
    /// Evaluation budget of the global start ([`StartKind::Global`]) and of BOBYQA.
    pub max_evals: u32,
    /// DFT length as a multiple of `pupil_n` (at least 2: the intensity's Nyquist rate).
    /// Default 3: against PSFs rendered at 8x, a 2x fit leaves residual biases of up to 2 sigma
    /// (coma, the focus gain) even with the cubic pixel integration; 3x does not (50-seed study
    /// in `measurements/studies/`, `docs/notes/calibration-sampling.md`).
    pub fft_factor: usize,
    /// Thresholds of the verdict written as `fit.quality` ([`quality`]).
    pub quality_limits: quality::QualityLimits,
    /// Fit the object-space defocus scale
    /// ([`OBJECT_DEFOCUS_SCALE`](super::OBJECT_DEFOCUS_SCALE)) when the stack spans at least 3
    /// object depths (default `true`); otherwise it is held at 1 (the nominal objective).
    pub fit_object_defocus_scale: bool,
}

impl FitOptions {
    /// Whether this build can run the chosen solver and start: without the `nlopt` cargo
    /// feature, [`SolverKind::NloptLbfgs`], [`SolverKind::NloptBobyqa`] and
    /// [`StartKind::Global`] give [`FitError::MissingFeature`].
    pub fn check_features(&self) -> Result<(), FitError> {
        if cfg!(feature = "nlopt") {
            return Ok(());
        }
        let what = match (self.solver, self.start) {
            (SolverKind::NloptLbfgs, _) => "the solver `nlopt-lbfgs`",
            (SolverKind::NloptBobyqa, _) => "the solver `nlopt-bobyqa`",
            (_, StartKind::Global) => "the global start",
            _ => return Ok(()),
        };
        Err(FitError::missing_nlopt(what))
    }

    /// Check `pupil_n`, `fft_factor` and `crop` against their limits and the memory budget
    /// ([`crate::budget::check_pupil_model`]), before any frame is read.
    pub fn check_sizes(&self) -> Result<(), FitError> {
        crate::budget::check_count(
            "fft_factor",
            self.fft_factor,
            2,
            crate::budget::MAX_FFT_FACTOR,
        )?;
        crate::budget::check_pupil_model(
            ["pupil_n", "fft_factor", "crop"],
            self.pupil_n,
            self.fft_factor * self.pupil_n,
            self.crop,
        )?;
        Ok(())
    }

    /// The model's sampling for a square crop.
    pub fn sampling(&self, crop: usize) -> SamplingSpec {
        SamplingSpec {
            fft_n: self.fft_factor.max(2) * self.pupil_n,
            ..SamplingSpec::new(self.pupil_n, crop)
        }
    }
}

/// Where a fit starts (module docs, step 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum StartKind {
    /// Focus offset and gain from the data (best focus per ramp, then a line); C0, the plate
    /// rotation and the CP1 radius at the manifest's nominal values; aberrations zero.
    #[default]
    Coarse,
    /// Everything at the manifest's nominal values (`optics.focus_offset_d`, default 0, and
    /// `optics.focus_gain_d_per_cpx`, default from C0); aberrations zero.
    Nominal,
    /// The nominal start, then NLopt's MLSL over C0, offset and gain
    /// ([`global`](super::global)), then the local solver from the best point. Needs the
    /// `nlopt` cargo feature.
    Global,
}

/// Which solver minimises the weighted least-squares cost.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SolverKind {
    /// Levenberg-Marquardt on normal equations from the forward-mode Jacobian
    /// ([`lm`](super::lm)).
    #[default]
    LevenbergMarquardt,
    /// argmin's L-BFGS (More-Thuente line search) on the adjoint gradient: one forward and one
    /// backward pass per frame and evaluation, no Jacobian.
    Lbfgs,
    /// NLopt's L-BFGS (`NLOPT_LD_LBFGS`) on the same adjoint gradient: the C library as an
    /// independent alternative. Needs the `nlopt` cargo feature.
    NloptLbfgs,
    /// NLopt's BOBYQA (derivative-free) on the variable-projection cost
    /// ([`global::bobyqa`](super::global::bobyqa)). Needs the `nlopt` cargo feature.
    NloptBobyqa,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            pupil_n: 128,
            crop: 64,
            noll: (5..=11).collect(),
            max_iters: 60,
            solver: SolverKind::LevenbergMarquardt,
            start: StartKind::Coarse,
            max_evals: 3000,
            fft_factor: 3,
            quality_limits: quality::QualityLimits::default(),
            fit_object_defocus_scale: true,
        }
    }
}

/// Progress callback: `(iteration, cost)` after every solver iteration.
pub type Progress = std::sync::Arc<dyn Fn(u64, f64) + Send + Sync>;
