//! The options of the dot-grid fit and the model they define.

use svaf_model::{ModelError, PupilPsf, SamplingSpec, Spectrum};

/// Options of the dot-grid fit.
#[derive(Debug, Clone)]
pub struct DotGridOptions {
    /// Pupil samples of the level-2 model.
    pub pupil_n: usize,
    /// DFT length as a multiple of `pupil_n` (module docs: 4 by default).
    pub fft_factor: usize,
    /// ROI size per dot, pixels.
    pub crop: usize,
    /// Static Zernike terms (Noll; 4 is not allowed, the focus map carries defocus).
    pub noll: Vec<usize>,
    /// Fit the field terms.
    pub field: bool,
    /// Iteration limit.
    pub max_iters: u64,
    /// Detection threshold in robust sigmas.
    pub threshold_sigma: f64,
    /// Rounds of refitting with weights from the model instead of the data (module docs,
    /// "Weights"); 0 keeps the data-based weights.
    pub reweight: usize,
    /// Treat the read noise of a dark frame as shared by every frame that subtracts it (module
    /// docs, "Noise"); `false` treats it as independent per frame. Read by
    /// [`prepare_dot_grid`](super::prepare_dot_grid) (it sets `PreparedGrid::dark_var`).
    pub correlated_dark: bool,
    /// Thresholds of the verdict written as `fit.quality` ([`crate::fit::quality`]).
    pub quality_limits: crate::fit::quality::QualityLimits,
}

impl Default for DotGridOptions {
    fn default() -> Self {
        Self {
            pupil_n: 96,
            fft_factor: 4,
            crop: 48,
            noll: (5..=11).collect(),
            field: true,
            max_iters: 40,
            threshold_sigma: 5.0,
            reweight: 2,
            correlated_dark: true,
            quality_limits: crate::fit::quality::QualityLimits::default(),
        }
    }
}

impl DotGridOptions {
    pub(super) fn sampling(&self) -> SamplingSpec {
        SamplingSpec {
            pupil_n: self.pupil_n,
            fft_n: self.fft_factor.max(2) * self.pupil_n,
            crop_rows: self.crop,
            crop_cols: self.crop,
        }
    }
    /// Noll list of the model: the static terms and the field terms' (4..8).
    pub fn model_noll(&self) -> Vec<usize> {
        crate::simulate_dotgrid::model_noll(&self.noll)
    }
    pub(super) fn model(&self, optics: svaf_model::OpticsConfig) -> Result<PupilPsf, ModelError> {
        PupilPsf::new(
            optics,
            self.sampling(),
            Spectrum::mono(optics.wavelength_m),
            &self.model_noll(),
        )
    }
}
