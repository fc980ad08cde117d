//! Calibration from dot grids (`kind = "dot_grid"`): many point sources per image at unknown
//! sub-pixel positions, and from them the field dependence of the aberrations.
//!
//! # Pipeline
//! 1. [`prepare_dot_grid`]: read the manifest and images, subtract darks, mask saturated and hot
//!    pixels (same rules as the PSF stack), estimate the read noise from the dark frame. Dots are
//!    detected once on the sum of all dark-subtracted frames (the in-focus frames make sharp
//!    peaks there, while a single defocused frame shows flat discs with several noise maxima):
//!    a 5x5 box filter, local maxima at least `threshold_sigma` robust sigmas above the median
//!    and [`MIN_PEAK_FRACTION`] of the brightest, non-maximum suppression within a crop (the
//!    rings of defocused discs make weak maxima up to a blur radius from the dot), then a
//!    centroid over a 7x7 window. Each dot
//!    gets one `crop x crop` region of interest for every frame (dots do not move between
//!    frames); every frame must show at least one dot `threshold_sigma` above its noise. Dots
//!    closer than a crop to each other see the neighbour's light unmodelled: keep the grid's
//!    spacing above the crop plus the largest blur radius.
//! 2. Start: per frame the mean ROI sharpness over the dots; per ramp the sharpest depth
//!    (parabola through its neighbours); a line through those gives the focus map, as for the
//!    stack. C0, rotation, CP1 radius at nominal; static and field aberrations at zero.
//! 3. [`GridProblem`]: every (frame, dot) pair is one observation with
//!    `counts = amplitude psf(sys_dot, frame, position) + background` on its ROI; `sys_dot` is
//!    the shared system with the dot's Zernike vector ([`super::field`]). Parameters: the free
//!    system parameters, the field terms, one position per dot shared by all frames, and one
//!    amplitude and background per observation. Levenberg-Marquardt ([`super::lm`]) gets the
//!    normal equations assembled over observations in parallel from the forward-mode Jacobian,
//!    with the field columns by the chain rule (see `field`).
//! 4. Identifiability: a field term is held at zero and reported `{"identifiable": false}` when
//!    the grid has fewer than [`MIN_DOTS_FOR_FIELD`] dots or its basis varies too little over
//!    the dots (standard deviation below [`MIN_FIELD_SPREAD`]: the field is too small); then any
//!    parameter along a null direction of the Fisher information at the start is held fixed, as
//!    for the stack.
//!    Observations the sampling cannot represent at the start (the pupil grid's aliasing guard)
//!    are excluded and listed in `fit.observations_excluded`.
//! 5. Uncertainty: `Cov = F^{-1} max(1, chi2/dof)` at the optimum (model-based weights, the
//!    shared dark included); with a known truth the Cramer-Rao bound for the same data
//!    ([`cramer_rao_grid`]).
//!
//! # Noise
//! A dark-subtracted pixel `d_f = s_f + n_f - n_dark` carries photon and read noise of its own
//! frame (`n_f`, variance `m / g + sigma_r^2`) and the read noise of the dark frame (`n_dark`,
//! variance `sigma_r^2`), which is the same in every frame that subtracts that dark. So per dot
//! and dark, the observations of one pixel have the covariance `C = diag(1 / w_f) + c 1 1^T`
//! (`w_f` the inverse independent variance, 0 where masked; `c = PreparedGrid::dark_var`), and
//! the cost is `1/2 sum_px r^T C^-1 r` with `C^-1 = diag(w) - c / (1 + c sum w) w w^T`
//! (Sherman-Morrison, exact: a test compares it with a dense inverse).
//! [`DotGridOptions::correlated_dark`] `= false` treats `n_dark` as independent per frame
//! (variance `2 sigma_r^2` each). The shared part does not average out over frames for the
//! focus gain: the gain's Jacobian is `nu dpsf/dD`, odd in both the ramp and the defocus, and
//! the two ramps' frames sit symmetrically about their foci, so the eight ramped frames see the
//! same dark pattern coherently. It is a small effect at the study's 2 e- read noise (about
//! 0.15 sigma rms per seed on the gain, `docs/notes/dotgrid-noise-model.md`); it grows with the
//! read noise against the photon noise.
//!
//! # Weights
//! Round 0 weights each pixel by the data, `1 / (d / g + sigma_r^2)`: near the start the model
//! is far off, and the data are the only estimate of the variance. Data weights are Neyman's
//! chi2: a pixel that fluctuates low gets a larger weight, so every fitted level comes out low
//! by about its variance over its level (about 1 ADU on the study's 3-photon sky, a test), and
//! so does the gain. Then `DotGridOptions::reweight` rounds (default 2) refit from the previous
//! optimum with the model's inverse variance ([`reweight_by_model`]), which removes that bias;
//! the second round puts the chi2 on the weights of its own optimum. The two rounds cost about
//! 50 % more fit time. The study's figures for each weighting:
//! `docs/notes/dotgrid-noise-model.md`.
//!
//! # Sampling
//! The default model samples the sensor-plane intensity at `fft_n = 4 pupil_n` (twice the
//! Nyquist rate of `fft_n = 2 pupil_n`) and integrates each pixel by cubic convolution
//! ([`svaf_model::sampling`]). On the shipped sample (rendered at 8x) 2x misfits the coma, while
//! 4x puts all 17 system and field parameters within 2 sigma; at 1e6 photons per dot use 8x
//! (`docs/calibration.md`, "Dot grids"; `docs/notes/calibration-sampling.md`). The ROIs of a
//! dot grid cannot sit on the pixel grid the way a simulator's crops can, so the fit must not
//! rely on sharing the renderer's sampling. The simulator renders dot grids at 8x.
//!
//! # Files
//! - `options.rs`: [`DotGridOptions`].
//! - `prepare.rs`: step 1, [`prepare_dot_grid`] into a [`PreparedGrid`].
//! - `identify.rs`: steps 2 and 4, [`coarse_map`], the exclusions, [`field_geometry_check`] and
//!   the null directions.
//! - `problem.rs`: step 3, [`GridProblem`] and its noise groups ([`noise_groups`]).
//! - `driver.rs`: [`fit_dot_grid`] with its reweighting rounds ([`reweight_by_model`]) and the
//!   uncertainty (step 5), [`cramer_rao_grid`].
//! - `calib_json.rs`: the fit's `Calibration` record.
//!
//! The scaled parameter vector is laid out as the stack fit's (`fit::packing`).

mod calib_json;
mod driver;
mod identify;
mod options;
mod prepare;
mod problem;

pub use driver::{cramer_rao_grid, fit_dot_grid, reweight_by_model, DotGridResult};
pub use identify::{coarse_map, field_geometry_check, MIN_DOTS_FOR_FIELD, MIN_FIELD_SPREAD};
pub use options::DotGridOptions;
pub use prepare::{prepare_dot_grid, Dot, Observation, PreparedGrid, MIN_PEAK_FRACTION};
pub use problem::{noise_groups, GridProblem, GridUnpacked};
