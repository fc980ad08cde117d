//! Losses between a model frame `m = amplitude * psf + background` and measured counts, with
//! gradients through any [`PsfModel`].
//!
//! - [`LossKind::WeightedLeastSquares`]: `L = 1/2 sum w (m - d)^2`, `w` the inverse variance per
//!   pixel (0 masks a pixel).
//! - [`LossKind::PoissonNll`]: `L = sum w (m - d ln m)` (the negative log-likelihood up to a
//!   data-only constant), `w` a 0/1 mask. Requires `m > 0` on unmasked pixels.

use crate::error::ModelError;
use crate::params::{Frame, FrameParams, SystemParams};
use crate::psf::PsfModel;
use serde::{Deserialize, Serialize};

/// Which loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossKind {
    WeightedLeastSquares,
    PoissonNll,
}

/// Measured counts of one frame and per-pixel weights (row-major, crop-sized).
#[derive(Debug, Clone, Copy)]
pub struct FrameData<'a> {
    pub counts: &'a [f64],
    pub weights: &'a [f64],
}

/// Value and gradient of a frame loss.
#[derive(Debug, Clone, PartialEq)]
pub struct LossGrad {
    pub loss: f64,
    pub system: SystemParams,
    pub frame: FrameParams,
}

/// The loss of one frame and `dL/dm` per pixel, given the model frame.
pub fn loss_and_residual_grad(
    kind: LossKind,
    model: &[f64],
    data: &FrameData<'_>,
    dl_dm: &mut Vec<f64>,
) -> Result<f64, ModelError> {
    dl_dm.clear();
    let mut loss = 0.0;
    for (i, ((&m, &d), &w)) in model.iter().zip(data.counts).zip(data.weights).enumerate() {
        match kind {
            LossKind::WeightedLeastSquares => {
                let r = m - d;
                loss += 0.5 * w * r * r;
                dl_dm.push(w * r);
            }
            LossKind::PoissonNll => {
                if w == 0.0 {
                    dl_dm.push(0.0);
                    continue;
                }
                if m <= 0.0 {
                    return Err(ModelError::OutOfRange {
                        name: format!("model counts at pixel {i}"),
                        got: m,
                        expected: "> 0 for the Poisson likelihood (raise the background)".into(),
                    });
                }
                loss += w * (m - d * m.ln());
                dl_dm.push(w * (1.0 - d / m));
            }
        }
    }
    Ok(loss)
}

/// Loss of one frame and its gradient with respect to the system and the frame's nuisance
/// parameters.
pub fn frame_loss_grad<M: PsfModel>(
    model: &M,
    sys: &SystemParams,
    frame: &Frame,
    fp: &FrameParams,
    data: &FrameData<'_>,
    kind: LossKind,
    ws: &mut M::Workspace,
) -> Result<LossGrad, ModelError> {
    let (rows, cols) = model.crop();
    for (name, len) in [
        ("counts", data.counts.len()),
        ("weights", data.weights.len()),
    ] {
        if len != rows * cols {
            return Err(ModelError::Size {
                name: name.into(),
                expected: rows * cols,
                got: len,
            });
        }
    }
    let centre = [fp.cx_px, fp.cy_px];
    let psf = model.forward(sys, frame, centre, ws)?;
    let m: Vec<f64> = psf
        .iter()
        .map(|p| fp.amplitude * p + fp.background)
        .collect();
    let mut g = Vec::with_capacity(m.len());
    let loss = loss_and_residual_grad(kind, &m, data, &mut g)?;
    let d_amp: f64 = g.iter().zip(&psf).map(|(a, b)| a * b).sum();
    let d_bg: f64 = g.iter().sum();
    for v in g.iter_mut() {
        *v *= fp.amplitude;
    }
    let pg = model.backward(sys, frame, centre, ws, &g);
    Ok(LossGrad {
        loss,
        system: pg.system,
        frame: FrameParams {
            cx_px: pg.centre[0],
            cy_px: pg.centre[1],
            amplitude: d_amp,
            background: d_bg,
        },
    })
}

/// One observed frame: its imaging condition, nuisance parameters and data.
#[derive(Debug, Clone, Copy)]
pub struct FrameObs<'a> {
    pub frame: Frame,
    pub params: FrameParams,
    pub data: FrameData<'a>,
}

/// Total loss over frames and its gradient (system, and per frame), frames evaluated in
/// parallel (rayon), each worker with its own workspace.
pub fn batch_loss_grad<M: PsfModel>(
    model: &M,
    sys: &SystemParams,
    obs: &[FrameObs<'_>],
    kind: LossKind,
) -> Result<(f64, SystemParams, Vec<FrameParams>), ModelError> {
    use rayon::prelude::*;
    let results: Vec<Result<LossGrad, ModelError>> = obs
        .par_iter()
        .map_init(M::Workspace::default, |ws, o| {
            frame_loss_grad(model, sys, &o.frame, &o.params, &o.data, kind, ws)
        })
        .collect();
    let mut total = 0.0;
    let mut g = sys.zeros_like();
    let mut frames = Vec::with_capacity(obs.len());
    for r in results {
        let r = r?;
        total += r.loss;
        add_assign(&mut g, &r.system);
        frames.push(r.frame);
    }
    Ok((total, g, frames))
}

/// `a += b` for system-parameter vectors.
pub fn add_assign(a: &mut SystemParams, b: &SystemParams) {
    a.c0_m2 += b.c0_m2;
    a.focus_offset_d += b.focus_offset_d;
    a.focus_gain_d_per_cpx += b.focus_gain_d_per_cpx;
    a.plate_rotation_rad += b.plate_rotation_rad;
    a.cp1_radius_m += b.cp1_radius_m;
    for (x, y) in a.zernike_waves.iter_mut().zip(&b.zernike_waves) {
        *x += y;
    }
}
