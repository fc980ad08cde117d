//! The least-squares problem of a PSF stack (module docs, step 3): the level-2 model of every
//! frame, its cost, its adjoint gradient and its normal equations from the forward-mode
//! Jacobian.

use super::lm::NormalEquations;
use super::packing::{self, fit_parameter_names, Layout};
use super::{PreparedFrame, PreparedStack};
use argmin::core::{CostFunction, Error as ArgminError, Jacobian};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::{Frame, ModelError, PsfModel, PupilPsf, SystemParams};

/// The least-squares problem of a PSF stack. Parameters are scaled: `theta = theta0 + scale * p`.
pub struct StackProblem {
    pub model: PupilPsf,
    pub stack: PreparedStack,
    /// Indices (into the flat system vector) of the fitted system parameters.
    pub free: Vec<usize>,
    pub sys0: SystemParams,
    /// The object-space defocus scale where it is not fitted (and the start where it is).
    pub defocus_scale0: f64,
    pub theta0: Vec<f64>,
    pub scale: Vec<f64>,
    /// Frames in use.
    pub active: Vec<usize>,
}

/// Unpacked parameters.
#[derive(Debug, Clone)]
pub struct Unpacked {
    /// The system parameters, the focus map in true object dioptres.
    pub sys: SystemParams,
    /// The object-space defocus scale `k` (1: the nominal objective).
    pub object_defocus_scale: f64,
    /// What the model evaluates: `sys` with the offset and gain times `k` (with every object
    /// depth times `k`, see [`StackProblem::model_frame_of`]).
    pub model_sys: SystemParams,
    pub sources: Vec<[f64; 2]>,
    pub amp: Vec<f64>,
    pub bg: Vec<f64>,
}

impl StackProblem {
    /// The layout of the scaled vector: the free system parameters, one position per source,
    /// one level per active frame.
    fn layout(&self) -> Layout {
        Layout {
            head: self.free.len(),
            positions: self.stack.n_sources,
            levels: self.active.len(),
        }
    }

    /// Number of fitted system parameters.
    pub(crate) fn n_free(&self) -> usize {
        self.free.len()
    }

    /// Flat index of source `s`'s x.
    pub(crate) fn src_index(&self, s: usize) -> usize {
        self.layout().position(s)
    }

    /// Flat index of active frame `a`'s amplitude.
    pub(crate) fn frame_index(&self, a: usize) -> usize {
        self.layout().level(a)
    }

    /// Number of fitted parameters.
    pub fn n_params(&self) -> usize {
        self.layout().n_params()
    }

    /// Names of the fitted parameters.
    pub fn names(&self) -> Vec<String> {
        let sys_names = fit_parameter_names(self.model.noll());
        let mut v = packing::gather_names(&sys_names, &self.free);
        packing::push_position_names(&mut v, "source", self.stack.n_sources);
        for &a in &self.active {
            packing::push_level_names(&mut v, &self.stack.frames[a].file);
        }
        v
    }

    /// theta from scaled p.
    pub fn theta(&self, p: &DVector<f64>) -> Vec<f64> {
        packing::theta(&self.theta0, &self.scale, p)
    }

    /// Unpack scaled parameters.
    pub fn unpack(&self, p: &DVector<f64>) -> Unpacked {
        let th = self.theta(p);
        let mut flat = self.sys0.to_vec();
        flat.push(self.defocus_scale0);
        packing::scatter(&mut flat, &self.free, &th);
        let k_scale = flat.pop().expect("layout");
        let sys = SystemParams::from_slice(&flat, self.model.n_zernike()).expect("layout");
        let mut model_sys = sys.clone();
        model_sys.focus_offset_d *= k_scale;
        model_sys.focus_gain_d_per_cpx *= k_scale;
        let layout = self.layout();
        let sources = layout.positions_of(&th);
        let amp = layout.amplitudes_of(&th);
        let bg = layout.backgrounds_of(&th);
        Unpacked {
            sys,
            object_defocus_scale: k_scale,
            model_sys,
            sources,
            amp,
            bg,
        }
    }

    /// The frame the model evaluates: its object depth times the defocus scale. The defocus and
    /// the defocus walk depend on `k (D - offset - gain nu)` and `k (D - offset)` only
    /// (`docs/physics.md`), so `(k D, k offset, k gain)` in the nominal model is the scaled model.
    pub fn model_frame_of(&self, u: &Unpacked, f: &PreparedFrame) -> Frame {
        Frame {
            object_d: f.frame.object_d * u.object_defocus_scale,
            ..f.frame
        }
    }

    /// Per fitted system parameter `k`, the model's Jacobian columns and coefficients that make
    /// its column on frame `f`: one column for most; `k x` the model's for the offset and gain;
    /// for the defocus scale `(offset - D) d/d offset + gain d/d gain` (the model's columns at
    /// the scaled point; `d/dD = -d/d offset` there).
    fn system_columns(&self, u: &Unpacked, f: &PreparedFrame) -> Vec<[(usize, f64); 2]> {
        let n_model = N_SYSTEM_SCALARS + self.model.n_zernike();
        let k = u.object_defocus_scale;
        self.free
            .iter()
            .map(|&i| match i {
                1 | 2 => [(i, k), (i, 0.0)],
                i if i == n_model => [
                    (1, u.sys.focus_offset_d - f.frame.object_d),
                    (2, u.sys.focus_gain_d_per_cpx),
                ],
                i => [(i, 1.0), (i, 0.0)],
            })
            .collect()
    }

    /// The source's position on frame `f`'s crop.
    pub(crate) fn centre(&self, u: &Unpacked, f: &PreparedFrame) -> [f64; 2] {
        let s = u.sources[f.source];
        [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64]
    }

    /// Model counts of active frame `a`.
    pub fn model_frame(&self, u: &Unpacked, a: usize) -> Result<Vec<f64>, ModelError> {
        self.model_frame_ws(u, a, &mut Default::default())
    }

    /// [`StackProblem::model_frame`] with a caller-owned workspace.
    fn model_frame_ws(
        &self,
        u: &Unpacked,
        a: usize,
        ws: &mut svaf_model::psf::pupil::PupilWorkspace,
    ) -> Result<Vec<f64>, ModelError> {
        let f = &self.stack.frames[self.active[a]];
        let psf = self.model.forward(
            &u.model_sys,
            &self.model_frame_of(u, f),
            self.centre(u, f),
            ws,
        )?;
        Ok(psf.iter().map(|p| u.amp[a] * p + u.bg[a]).collect())
    }

    /// Normal equations in scaled parameters, and the cost; `fisher_weights` uses
    /// `1/(m/g + sigma^2)` (the Fisher information) instead of the data-based weights.
    pub fn normal_equations(
        &self,
        p: &DVector<f64>,
        fisher_weights: bool,
    ) -> Result<NormalEquations, ModelError> {
        let (ne, _) = self.assemble(p, fisher_weights, false)?;
        Ok(ne)
    }

    /// The data-weighted normal equations and, from the same Jacobian in the same pass, the
    /// Fisher information `J^T W(model) J` (scaled parameters) at `p`.
    pub fn normal_equations_and_fisher(
        &self,
        p: &DVector<f64>,
    ) -> Result<(NormalEquations, DMatrix<f64>), ModelError> {
        let (ne, f) = self.assemble(p, false, true)?;
        Ok((ne, f.expect("requested")))
    }

    /// One pass over the frames: per frame the forward-mode Jacobian, accumulated into the
    /// normal equations (weights from the data, or from the model with `fisher_weights`) and,
    /// with `also_fisher`, into the Fisher information too. Frames are folded into one
    /// accumulator per rayon job, not one matrix per frame.
    fn assemble(
        &self,
        p: &DVector<f64>,
        fisher_weights: bool,
        also_fisher: bool,
    ) -> Result<(NormalEquations, Option<DMatrix<f64>>), ModelError> {
        let u = self.unpack(p);
        let np = self.n_params();
        let pass = Pass {
            u: &u,
            ncols_model: N_SYSTEM_SCALARS + self.model.n_zernike() + 2,
            gain: self.stack.manifest.camera.gain_e_per_adu.unwrap_or(1.0),
            fisher_weights,
            also_fisher,
        };
        let new_acc = || Acc {
            jtj: DMatrix::zeros(np, np),
            jtr: DVector::zeros(np),
            fisher: also_fisher.then(|| DMatrix::zeros(np, np)),
            cost: 0.0,
            ws: Default::default(),
            jac: Vec::new(),
            rhs: Vec::new(),
            prod: DMatrix::zeros(0, 0),
        };
        let total = (0..self.active.len())
            .into_par_iter()
            .try_fold(new_acc, |acc, a| self.assemble_frame(&pass, acc, a))
            .try_reduce(new_acc, |mut a, b| {
                a.jtj += b.jtj;
                a.jtr += b.jtr;
                a.cost += b.cost;
                if let (Some(x), Some(y)) = (a.fisher.as_mut(), b.fisher) {
                    *x += y;
                }
                Ok(a)
            })?;
        Ok((
            NormalEquations {
                jtj: total.jtj,
                jtr: total.jtr,
                cost: total.cost,
            },
            total.fisher,
        ))
    }

    /// Active frame `a`'s part of [`Self::assemble`]: its Jacobian, weights and weighted
    /// residuals, `jac^T [W J, W_model J, W r]` in one matrix product, scattered into `acc`.
    fn assemble_frame(&self, pass: &Pass, mut acc: Acc, a: usize) -> Result<Acc, ModelError> {
        let Pass {
            u,
            ncols_model,
            gain,
            fisher_weights,
            also_fisher,
        } = *pass;
        let nf = self.n_free();
        let f = &self.stack.frames[self.active[a]];
        let psf = self.model.psf_jacobian_into(
            &u.model_sys,
            &self.model_frame_of(u, f),
            self.centre(u, f),
            &mut acc.ws,
            &mut acc.jac,
        )?;
        let npx = psf.len();
        acc.jac.extend_from_slice(&psf);
        acc.jac.extend(std::iter::repeat_n(1.0, npx));
        let nm = ncols_model + 2;
        // Local columns: free system params, source x, y, amplitude, background; their
        // model columns and scales.
        let idx: Vec<usize> = (0..nf)
            .chain([
                self.src_index(f.source),
                self.src_index(f.source) + 1,
                self.frame_index(a),
                self.frame_index(a) + 1,
            ])
            .collect();
        let nl = idx.len();
        // Each local column as model columns with coefficients (a second coefficient of 0
        // adds nothing, exactly).
        let sys_cols = self.system_columns(u, f);
        let cols: Vec<[(usize, f64); 2]> = (0..nl)
            .map(|k| match k {
                k if k < nf => sys_cols[k],
                k if k < nf + 2 => [(ncols_model - 2 + (k - nf), 1.0), (0, 0.0)],
                k => [(ncols_model + (k - nf - 2), 1.0), (0, 0.0)],
            })
            .collect();

        let scale: Vec<f64> = (0..nl)
            .map(|k| self.scale[idx[k]] * if k < nf + 2 { u.amp[a] } else { 1.0 })
            .collect();
        // Weights (masked pixels: 0 in both) and weighted residuals.
        let nblocks = if also_fisher { 2 } else { 1 };
        let nr = nblocks * nm + 1;
        acc.rhs.clear();
        acc.rhs.resize(npx * nr, 0.0);
        let (wblocks, wr) = acc.rhs.split_at_mut(nblocks * nm * npx);
        let (w_data, w_model) = wblocks.split_at_mut(nm * npx);
        for px in 0..npx {
            if f.weights[px] <= 0.0 {
                continue;
            }
            let m = u.amp[a] * psf[px] + u.bg[a];
            let wm = 1.0 / (m.max(0.0) / gain + f.read_var);
            let w = if fisher_weights { wm } else { f.weights[px] };
            let r = m - f.counts[px];
            acc.cost += 0.5 * w * r * r;
            wr[px] = w * r;
            w_data[px] = w;
            if also_fisher {
                w_model[px] = wm;
            }
        }
        // Weighted copies of the columns (the weights sit in each block's first column).
        for (block, _) in [(&mut *w_data, 0), (&mut *w_model, 1)]
            .into_iter()
            .take(nblocks)
        {
            let (w, rest) = block.split_at_mut(npx);
            for c in (1..nm).rev() {
                let dst = &mut rest[(c - 1) * npx..c * npx];
                for ((d, wv), j) in dst.iter_mut().zip(&*w).zip(&acc.jac[c * npx..]) {
                    *d = wv * j;
                }
            }
            for (wv, j) in w.iter_mut().zip(&acc.jac[..npx]) {
                *wv *= j;
            }
        }
        // jac^T rhs in one matrix product: nm x nr.
        let jt = nalgebra::DMatrixView::from_slice_with_strides(&acc.jac, nm, npx, npx, 1);
        let rhs = nalgebra::DMatrixView::from_slice(&acc.rhs, npx, nr);
        acc.prod.resize_mut(nm, nr, 0.0);
        acc.prod.gemm(1.0, &jt, &rhs, 0.0);
        scatter_frame(&mut acc, &idx, &cols, &scale, nm, nr, also_fisher);
        Ok(acc)
    }

    /// Gradient of the cost in scaled parameters from the frames' backward passes.
    pub fn adjoint_gradient(&self, p: &DVector<f64>) -> Result<DVector<f64>, ModelError> {
        Ok(self.cost_and_gradient(p)?.1)
    }

    /// The cost and its gradient in scaled parameters from one forward and one backward pass per
    /// frame (the cost as the loss's sum, which agrees with [`StackProblem::cost_of`] to rounding).
    pub fn cost_and_gradient(&self, p: &DVector<f64>) -> Result<(f64, DVector<f64>), ModelError> {
        use svaf_model::loss::{frame_loss_grad, FrameData, LossKind};
        let u = self.unpack(p);
        let parts: Vec<Result<svaf_model::loss::LossGrad, ModelError>> = (0..self.active.len())
            .into_par_iter()
            .map_init(Default::default, |ws, a| {
                let f = &self.stack.frames[self.active[a]];
                let c = self.centre(&u, f);
                let fp = svaf_model::FrameParams {
                    cx_px: c[0],
                    cy_px: c[1],
                    amplitude: u.amp[a],
                    background: u.bg[a],
                };
                let data = FrameData {
                    counts: &f.counts,
                    weights: &f.weights,
                };
                frame_loss_grad(
                    &self.model,
                    &u.model_sys,
                    &self.model_frame_of(&u, f),
                    &fp,
                    &data,
                    LossKind::WeightedLeastSquares,
                    ws,
                )
            })
            .collect();
        let mut g = DVector::<f64>::zeros(self.n_params());
        let mut cost = 0.0;
        for (a, part) in parts.into_iter().enumerate() {
            let lg = part?;
            cost += lg.loss;
            let sys = lg.system.to_vec();
            let f = &self.stack.frames[self.active[a]];
            for (k, cs) in self.system_columns(&u, f).iter().enumerate() {
                g[k] += cs
                    .iter()
                    .filter(|(_, c)| *c != 0.0)
                    .map(|&(m, c)| c * sys[m])
                    .sum::<f64>();
            }
            let si = self.src_index(f.source);
            g[si] += lg.frame.cx_px;
            g[si + 1] += lg.frame.cy_px;
            let fi = self.frame_index(a);
            g[fi] += lg.frame.amplitude;
            g[fi + 1] += lg.frame.background;
        }
        for (gi, s) in g.iter_mut().zip(&self.scale) {
            *gi *= s;
        }
        Ok((cost, g))
    }

    /// Cost only.
    pub fn cost_of(&self, p: &DVector<f64>) -> Result<f64, ModelError> {
        let u = self.unpack(p);
        let costs: Vec<Result<f64, ModelError>> = (0..self.active.len())
            .into_par_iter()
            .map_init(Default::default, |ws, a| {
                let f = &self.stack.frames[self.active[a]];
                let m = self.model_frame_ws(&u, a, ws)?;
                Ok(m.iter()
                    .zip(&f.counts)
                    .zip(&f.weights)
                    .map(|((m, d), w)| 0.5 * w * (m - d).powi(2))
                    .sum())
            })
            .collect();
        costs.into_iter().sum()
    }
}

/// What one [`StackProblem::assemble`] pass shares between its frames.
#[derive(Clone, Copy)]
struct Pass<'a> {
    u: &'a Unpacked,
    /// The model's Jacobian columns: system parameters, then the source's x and y.
    ncols_model: usize,
    /// Camera gain, e-/ADU.
    gain: f64,
    fisher_weights: bool,
    also_fisher: bool,
}

/// The accumulator of a [`StackProblem::assemble`] pass, with its per-frame buffers.
struct Acc {
    jtj: DMatrix<f64>,
    jtr: DVector<f64>,
    fisher: Option<DMatrix<f64>>,
    cost: f64,
    ws: svaf_model::psf::pupil::PupilWorkspace,
    /// The model's Jacobian (column-major, pixels x model columns), then the PSF and a
    /// column of ones (the amplitude's and the background's columns, unscaled).
    jac: Vec<f64>,
    /// The weighted columns: `w * jac` (data weights), `w_model * jac` (with
    /// `also_fisher`) and `w * r`, column-major.
    rhs: Vec<f64>,
    /// `jac^T rhs`.
    prod: DMatrix<f64>,
}

/// Scatter a frame's scaled upper triangles of `acc.prod` (`nm` model columns by `nr`) to the
/// global (symmetric) matrices: local column `k` is global `idx[k]`, the combination `cols[k]`
/// of model columns, times `scale[k]`.
fn scatter_frame(
    acc: &mut Acc,
    idx: &[usize],
    cols: &[[(usize, f64); 2]],
    scale: &[f64],
    nm: usize,
    nr: usize,
    also_fisher: bool,
) {
    let nl = idx.len();
    let prod = &acc.prod;
    let at = |cs: &[(usize, f64); 2], col: usize| -> f64 {
        cs.iter()
            .filter(|(_, c)| *c != 0.0)
            .map(|&(m, c)| c * prod[(m, col)])
            .sum()
    };
    let pair = |ci: &[(usize, f64); 2], cj: &[(usize, f64); 2], off: usize| -> f64 {
        cj.iter()
            .filter(|(_, c)| *c != 0.0)
            .map(|&(m, c)| c * at(ci, off + m))
            .sum()
    };
    let mut jtr_local = vec![0.0; nl];
    let mut jtj_local = vec![0.0; nl * nl];
    let mut fisher_local = vec![0.0; if also_fisher { nl * nl } else { 0 }];
    for j in 0..nl {
        jtr_local[j] = scale[j] * at(&cols[j], nr - 1);
        for i in 0..=j {
            let s = scale[i] * scale[j];
            jtj_local[i * nl + j] = s * pair(&cols[i], &cols[j], 0);
            if also_fisher {
                fisher_local[i * nl + j] = s * pair(&cols[i], &cols[j], nm);
            }
        }
    }
    for j in 0..nl {
        acc.jtr[idx[j]] += jtr_local[j];
        for i in 0..=j {
            let v = jtj_local[i * nl + j];
            acc.jtj[(idx[i], idx[j])] += v;
            if i != j {
                acc.jtj[(idx[j], idx[i])] += v;
            }
            if let Some(fm) = acc.fisher.as_mut() {
                let v = fisher_local[i * nl + j];
                fm[(idx[i], idx[j])] += v;
                if i != j {
                    fm[(idx[j], idx[i])] += v;
                }
            }
        }
    }
}

impl CostFunction for StackProblem {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        Ok(self.cost_of(p)?)
    }
}

impl argmin::core::Gradient for StackProblem {
    type Param = DVector<f64>;
    type Gradient = DVector<f64>;
    /// The cost's gradient in scaled parameters by the adjoint (no Jacobian).
    fn gradient(&self, p: &DVector<f64>) -> Result<DVector<f64>, ArgminError> {
        Ok(self.adjoint_gradient(p)?)
    }
}

impl Jacobian for StackProblem {
    type Param = DVector<f64>;
    type Jacobian = NormalEquations;
    fn jacobian(&self, p: &DVector<f64>) -> Result<NormalEquations, ArgminError> {
        Ok(self.normal_equations(p, false)?)
    }
}
