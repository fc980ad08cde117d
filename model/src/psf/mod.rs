//! PSF models: three levels of the same physics sharing one parameter set.
//!
//! | level | file | what | cost |
//! | --- | --- | --- | --- |
//! | 1 | [`geometric`] | rays from every pupil sample, landing at `f0 grad W`, spread over their mapped cell | cheapest |
//! | 2 | [`pupil`] | scalar Fraunhofer: `|DFT(A e^{i 2 pi W / lambda})|^2`, pixel-integrated | medium |
//! | 3 | [`relay`] | the whole relay train plane by plane (CP1, SLM ramp, CP2, stop); validation only | expensive |
//!
//! Every model implements [`PsfModel`]: a forward pass that leaves its intermediates in a
//! workspace, and a hand-written backward pass (vector-Jacobian product) with respect to every
//! system parameter and the sub-pixel centre. Losses ([`crate::loss`]) are written once on top.

pub mod geometric;
pub mod pupil;
pub mod relay;

use crate::error::ModelError;
use crate::params::{Frame, SystemParams};

/// Gradient of a scalar with respect to the system parameters and the frame's source centre.
#[derive(Debug, Clone, PartialEq)]
pub struct PsfGrad {
    /// d/d(system parameters), same layout as [`SystemParams`].
    pub system: SystemParams,
    /// d/d(cx_px), d/d(cy_px).
    pub centre: [f64; 2],
}

/// A PSF model: maps (system parameters, frame, source centre) to a normalised PSF on the crop.
///
/// The PSF is normalised so that an unclipped rest-state PSF integrates to one; a ramp that
/// shrinks the aperture lowers the total in proportion to the throughput, a dual-pixel half
/// sees about half, and what falls outside the crop is lost.
pub trait PsfModel: Send + Sync {
    /// Workspace holding intermediates of the last forward pass.
    type Workspace: Default + Send;
    /// Short name (`"geometric"`, `"pupil"`, `"relay"`).
    fn name(&self) -> &'static str;
    /// Crop size `(rows, cols)`.
    fn crop(&self) -> (usize, usize);
    /// Number of Zernike coefficients expected in [`SystemParams::zernike_waves`].
    fn n_zernike(&self) -> usize;
    /// Noll indices of the Zernike block.
    fn noll(&self) -> &[usize];
    /// Forward pass: the PSF, row-major `rows x cols`, source centre `(cx, cy)` in crop pixels
    /// (x = column). Errors on non-physical parameters or a frame the sampling cannot represent.
    fn forward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut Self::Workspace,
    ) -> Result<Vec<f64>, ModelError>;
    /// Backward pass for the same arguments as the last `forward` on `ws`: the gradient of
    /// `sum(cotangent * psf)`.
    fn backward(
        &self,
        sys: &SystemParams,
        frame: &Frame,
        centre_px: [f64; 2],
        ws: &mut Self::Workspace,
        cotangent: &[f64],
    ) -> PsfGrad;
}

/// Shared input checks of every PSF level: valid system parameters, finite frame and centre, a
/// ramp within the SLM's Nyquist limit.
pub(crate) fn check_inputs(
    sys: &SystemParams,
    n_zernike: usize,
    frame: &Frame,
    centre: [f64; 2],
) -> Result<(), ModelError> {
    sys.validate(n_zernike)?;
    for (name, v) in [
        ("object_d", frame.object_d),
        ("ramp_cycles_per_px", frame.ramp_cycles_per_px),
        ("cx_px", centre[0]),
        ("cy_px", centre[1]),
    ] {
        if !v.is_finite() {
            return Err(ModelError::OutOfRange {
                name: name.into(),
                got: v,
                expected: "a finite value".into(),
            });
        }
    }
    if frame.ramp_cycles_per_px.abs() > 0.5 {
        return Err(ModelError::OutOfRange {
            name: "ramp_cycles_per_px".into(),
            got: frame.ramp_cycles_per_px,
            expected: "|nu| <= 0.5 cycles per SLM pixel (the SLM's Nyquist limit)".into(),
        });
    }
    Ok(())
}
