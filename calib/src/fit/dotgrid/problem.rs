//! The dot-grid least-squares problem (module docs, step 3): every (frame, dot) observation's
//! model with the field-dependent aberrations, the cost over the noise groups and its normal
//! equations.

use super::{DotGridOptions, PreparedGrid};
use crate::fit::field::{dot_zernike, FieldModel, Seidel};
use crate::fit::lm::NormalEquations;
use crate::fit::packing::{self, Layout};
use crate::fit::FitError;
use argmin::core::{CostFunction, Error as ArgminError, Jacobian};
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use std::collections::BTreeMap;
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::{psf::pupil::PupilWorkspace, ModelError, PsfModel, PupilPsf, SystemParams};

/// The dot-grid least-squares problem. Parameters are scaled: `theta = theta0 + scale * p`, laid
/// out as `[free system | free field terms | dot x, y | observation amplitude, background]`.
pub struct GridProblem {
    pub model: PupilPsf,
    pub grid: PreparedGrid,
    /// Indices into the flat system vector (over the model's Noll list) that are fitted.
    pub free_sys: Vec<usize>,
    /// Indices of the fitted field terms (into [`Seidel`]'s names).
    pub free_field: Vec<usize>,
    pub sys0: SystemParams,
    pub field0: Vec<f64>,
    pub theta0: Vec<f64>,
    pub scale: Vec<f64>,
    /// Observations whose noise is correlated (one dot, frames subtracting the same dark), each
    /// with the shared variance (module docs, "Noise"); every observation is in one group.
    pub groups: Vec<(Vec<usize>, f64)>,
}

/// The noise groups of a grid: per dot and dark, the observations of the frames that subtract
/// that dark, sharing `grid.dark_var`; observations without a dark (or with `dark_var = 0`)
/// alone, sharing nothing.
pub fn noise_groups(grid: &PreparedGrid) -> Vec<(Vec<usize>, f64)> {
    let mut groups: Vec<(Vec<usize>, f64)> = Vec::new();
    let mut key: BTreeMap<(usize, usize), usize> = BTreeMap::new();
    for (o, ob) in grid.obs.iter().enumerate() {
        match grid.frame_dark[ob.frame] {
            Some(k) if grid.dark_var > 0.0 => match key.get(&(ob.dot, k)) {
                Some(&g) => groups[g].0.push(o),
                None => {
                    key.insert((ob.dot, k), groups.len());
                    groups.push((vec![o], grid.dark_var));
                }
            },
            _ => groups.push((vec![o], 0.0)),
        }
    }
    groups
}

/// Unpacked parameters of a [`GridProblem`].
#[derive(Debug, Clone)]
pub struct GridUnpacked {
    /// System parameters over the model's Noll list (static Zernikes).
    pub sys: SystemParams,
    /// Field coefficients (all of [`Seidel`]'s terms; fixed ones at their held value).
    pub field: Vec<f64>,
    pub dots: Vec<[f64; 2]>,
    pub amp: Vec<f64>,
    pub bg: Vec<f64>,
}

impl GridProblem {
    /// Build the problem: `free_sys`/`free_field` are fitted, the rest held at `sys0`/`field0`;
    /// nuisances start from the preparation's estimates.
    pub fn new(
        grid: PreparedGrid,
        opts: &DotGridOptions,
        sys0: SystemParams,
        field0: Vec<f64>,
        free_sys: Vec<usize>,
        free_field: Vec<usize>,
    ) -> Result<Self, FitError> {
        let optics = grid.manifest.optics_config();
        let model = opts.model(optics)?;
        let noll = opts.model_noll();
        let names = SystemParams::names(&noll);
        let flat = sys0.to_vec();
        let mut theta0 = packing::gather(&flat, &free_sys);
        let mut scale: Vec<f64> = free_sys
            .iter()
            .map(|&i| packing::system_scale(&names[i], flat[i]))
            .collect();
        for &t in &free_field {
            theta0.push(field0[t]);
            scale.push(0.05);
        }
        for d in &grid.dots {
            packing::push_position(&mut theta0, &mut scale, &d.xy0);
        }
        for o in &grid.obs {
            packing::push_level(
                &mut theta0,
                &mut scale,
                o.flux0,
                o.background0,
                grid.read_noise_adu,
            );
        }
        let groups = noise_groups(&grid);
        Ok(Self {
            model,
            grid,
            free_sys,
            free_field,
            sys0,
            field0,
            theta0,
            scale,
            groups,
        })
    }

    /// The layout of the scaled vector: the free system and field parameters, one position per
    /// dot, one level per observation.
    fn layout(&self) -> Layout {
        Layout {
            head: self.free_sys.len() + self.free_field.len(),
            positions: self.grid.dots.len(),
            levels: self.grid.obs.len(),
        }
    }
    fn dot_index(&self, d: usize) -> usize {
        self.layout().position(d)
    }
    fn obs_index(&self, o: usize) -> usize {
        self.layout().level(o)
    }

    /// Number of fitted parameters.
    pub fn n_params(&self) -> usize {
        self.obs_index(self.grid.obs.len())
    }

    /// Names of the fitted parameters.
    pub fn names(&self) -> Vec<String> {
        let sn = SystemParams::names(self.model.noll());
        let fnames = Seidel.names();
        let mut v = packing::gather_names(&sn, &self.free_sys);
        v.extend(
            self.free_field
                .iter()
                .map(|&t| format!("field.{}", fnames[t])),
        );
        packing::push_position_names(&mut v, "dot", self.grid.dots.len());
        for o in &self.grid.obs {
            let label = format!("{}/dot[{}]", self.grid.files[o.frame], o.dot);
            packing::push_level_names(&mut v, &label);
        }
        v
    }

    /// theta from scaled p.
    pub fn theta(&self, p: &DVector<f64>) -> Vec<f64> {
        packing::theta(&self.theta0, &self.scale, p)
    }

    /// Unpack scaled parameters.
    pub fn unpack(&self, p: &DVector<f64>) -> GridUnpacked {
        let th = self.theta(p);
        let mut flat = self.sys0.to_vec();
        packing::scatter(&mut flat, &self.free_sys, &th);
        let sys = SystemParams::from_slice(&flat, self.model.n_zernike()).expect("layout");
        let mut field = self.field0.clone();
        packing::scatter(&mut field, &self.free_field, &th[self.free_sys.len()..]);
        let layout = self.layout();
        GridUnpacked {
            sys,
            field,
            dots: layout.positions_of(&th),
            amp: layout.amplitudes_of(&th),
            bg: layout.backgrounds_of(&th),
        }
    }

    /// The system a dot sees: the static Zernikes plus the field terms at its position.
    pub fn dot_system(&self, u: &GridUnpacked, d: usize) -> SystemParams {
        let h = self.grid.field_frame.h(u.dots[d]);
        let mut s = u.sys.clone();
        s.zernike_waves = dot_zernike(
            &Seidel,
            self.model.noll(),
            &u.sys.zernike_waves,
            &u.field,
            h,
        );
        s
    }

    fn centre(&self, u: &GridUnpacked, d: usize) -> [f64; 2] {
        let o = self.grid.dots[d].origin;
        [u.dots[d][0] - o[0] as f64, u.dots[d][1] - o[1] as f64]
    }

    /// Model counts of observation `o`.
    pub fn model_obs(&self, u: &GridUnpacked, o: usize) -> Result<Vec<f64>, ModelError> {
        let ob = &self.grid.obs[o];
        let psf = self.model.forward(
            &self.dot_system(u, ob.dot),
            &self.grid.frames[ob.frame],
            self.centre(u, ob.dot),
            &mut Default::default(),
        )?;
        Ok(psf.iter().map(|p| u.amp[o] * p + u.bg[o]).collect())
    }

    /// Cost `1/2 sum_px r^T C^-1 r` over the noise groups (module docs, "Noise"): per pixel,
    /// `C = diag(1 / w) + c 1 1^T` over the group's observations, `w` their weights (0 =
    /// masked) and `c` the shared variance.
    pub fn cost_of(&self, p: &DVector<f64>) -> Result<f64, ModelError> {
        let u = self.unpack(p);
        let parts: Vec<Result<f64, ModelError>> = self
            .groups
            .par_iter()
            .map(|(obs, c)| {
                let models = obs
                    .iter()
                    .map(|&o| self.model_obs(&u, o))
                    .collect::<Result<Vec<_>, _>>()?;
                let npx = models.first().map(|m| m.len()).unwrap_or(0);
                let mut cost = 0.0;
                for px in 0..npx {
                    let (mut s, mut rho) = (0.0, 0.0);
                    for (&o, m) in obs.iter().zip(&models) {
                        let ob = &self.grid.obs[o];
                        let w = ob.weights[px];
                        let r = m[px] - ob.counts[px];
                        cost += 0.5 * w * r * r;
                        s += w;
                        rho += w * r;
                    }
                    if *c > 0.0 {
                        cost -= 0.5 * c / (1.0 + c * s) * rho * rho;
                    }
                }
                Ok(cost)
            })
            .collect();
        parts.into_iter().sum()
    }

    /// Jacobian of observation `o`'s model counts with respect to the scaled parameters, as
    /// (global column index, column) pairs, and the model counts.
    #[allow(clippy::type_complexity)]
    pub fn obs_jacobian(
        &self,
        u: &GridUnpacked,
        o: usize,
        ws: &mut PupilWorkspace,
    ) -> Result<(Vec<f64>, Vec<(usize, Vec<f64>)>), ModelError> {
        let ob = &self.grid.obs[o];
        let d = ob.dot;
        let sys_d = self.dot_system(u, d);
        let (psf, jac) =
            self.model
                .psf_jacobian(&sys_d, &self.grid.frames[ob.frame], self.centre(u, d), ws)?;
        let npx = psf.len();
        let ncol = jac.len();
        let amp = u.amp[o];
        let noll = self.model.noll();
        let fnoll = Seidel.noll();
        let ff = &self.grid.field_frame;
        let basis = Seidel.basis(ff.h(u.dots[d]));
        let zcol = |t: usize| N_SYSTEM_SCALARS + noll.iter().position(|j| *j == fnoll[t]).unwrap();
        let mut cols: Vec<(usize, Vec<f64>)> = Vec::new();
        for (k, &i) in self.free_sys.iter().enumerate() {
            let s = amp * self.scale[k];
            cols.push((k, jac[i].iter().map(|v| v * s).collect()));
        }
        let nfs = self.free_sys.len();
        for (k, &t) in self.free_field.iter().enumerate() {
            let s = amp * self.scale[nfs + k] * basis[t].0;
            cols.push((nfs + k, jac[zcol(t)].iter().map(|v| v * s).collect()));
        }
        for axis in 0..2 {
            let mut c = jac[ncol - 2 + axis].clone();
            for (t, (_, db)) in basis.iter().enumerate() {
                let f = u.field[t] * db[axis] / ff.h_max_px;
                if f != 0.0 {
                    for (cv, jv) in c.iter_mut().zip(&jac[zcol(t)]) {
                        *cv += f * jv;
                    }
                }
            }
            let gi = self.dot_index(d) + axis;
            let s = amp * self.scale[gi];
            cols.push((gi, c.into_iter().map(|v| v * s).collect()));
        }
        let ai = self.obs_index(o);
        cols.push((ai, psf.iter().map(|v| v * self.scale[ai]).collect()));
        cols.push((ai + 1, vec![self.scale[ai + 1]; npx]));
        let m = psf.iter().map(|p| amp * p + u.bg[o]).collect();
        Ok((m, cols))
    }

    /// Normal equations in scaled parameters and the cost, over the noise groups with the
    /// covariance of [`Self::cost_of`] (Sherman-Morrison: `C^-1 = diag(w) - beta w w^T`, `beta
    /// = c / (1 + c sum w)`); `fisher_weights` uses the model-based weights `1 / independent
    /// variance(m)` (the Fisher information) instead of the data's.
    #[allow(clippy::needless_range_loop)]
    pub fn normal_equations(
        &self,
        p: &DVector<f64>,
        fisher_weights: bool,
    ) -> Result<NormalEquations, ModelError> {
        let u = self.unpack(p);
        let np = self.n_params();
        type Acc = (DMatrix<f64>, DVector<f64>, f64, Option<ModelError>);
        let zero = || -> Acc { (DMatrix::zeros(np, np), DVector::zeros(np), 0.0, None) };
        let (mut jtj, jtr, cost, err) = self
            .groups
            .par_iter()
            .fold(
                || (zero(), PupilWorkspace::default()),
                |(mut acc, mut ws), (obs, c)| {
                    if acc.3.is_some() {
                        return (acc, ws);
                    }
                    let mut parts = Vec::with_capacity(obs.len());
                    for &o in obs {
                        match self.obs_jacobian(&u, o, &mut ws) {
                            Ok(x) => parts.push(x),
                            Err(e) => {
                                acc.3 = Some(e);
                                return (acc, ws);
                            }
                        }
                    }
                    // Local column numbering over the union of the group's columns.
                    let mut glob: Vec<usize> = Vec::new();
                    let loc: Vec<Vec<usize>> = parts
                        .iter()
                        .map(|(_, cols)| {
                            cols.iter()
                                .map(|(g, _)| match glob.iter().position(|x| x == g) {
                                    Some(l) => l,
                                    None => {
                                        glob.push(*g);
                                        glob.len() - 1
                                    }
                                })
                                .collect()
                        })
                        .collect();
                    let nl = glob.len();
                    let mut ljtj = vec![0.0; nl * nl];
                    let mut ljtr = vec![0.0; nl];
                    let mut q = vec![0.0; nl];
                    let npx = parts.first().map(|x| x.0.len()).unwrap_or(0);
                    for px in 0..npx {
                        let (mut s, mut rho) = (0.0, 0.0);
                        for (k, (&o, (m, cols))) in obs.iter().zip(&parts).enumerate() {
                            let ob = &self.grid.obs[o];
                            let w = if fisher_weights {
                                if ob.weights[px] > 0.0 {
                                    1.0 / self.grid.independent_var(m[px])
                                } else {
                                    0.0
                                }
                            } else {
                                ob.weights[px]
                            };
                            if w == 0.0 {
                                continue;
                            }
                            let r = m[px] - ob.counts[px];
                            acc.2 += 0.5 * w * r * r;
                            s += w;
                            rho += w * r;
                            let lk = &loc[k];
                            for a in 0..cols.len() {
                                let wa = w * cols[a].1[px];
                                ljtr[lk[a]] += wa * r;
                                if *c > 0.0 {
                                    q[lk[a]] += wa;
                                }
                                for b in a..cols.len() {
                                    let (i, j) = if lk[a] <= lk[b] {
                                        (lk[a], lk[b])
                                    } else {
                                        (lk[b], lk[a])
                                    };
                                    ljtj[i * nl + j] += wa * cols[b].1[px];
                                }
                            }
                        }
                        if *c > 0.0 && s > 0.0 {
                            let beta = c / (1.0 + c * s);
                            acc.2 -= 0.5 * beta * rho * rho;
                            for i in 0..nl {
                                let bq = beta * q[i];
                                if bq == 0.0 {
                                    continue;
                                }
                                ljtr[i] -= bq * rho;
                                for j in i..nl {
                                    ljtj[i * nl + j] -= bq * q[j];
                                }
                            }
                            q.iter_mut().for_each(|v| *v = 0.0);
                        }
                    }
                    for a in 0..nl {
                        let ga = glob[a];
                        acc.1[ga] += ljtr[a];
                        for b in a..nl {
                            let gb = glob[b];
                            acc.0[(ga, gb)] += ljtj[a * nl + b];
                            if ga != gb {
                                acc.0[(gb, ga)] += ljtj[a * nl + b];
                            }
                        }
                    }
                    (acc, ws)
                },
            )
            .map(|(acc, _)| acc)
            .reduce(zero, |mut a, b| {
                if a.3.is_none() && b.3.is_none() {
                    a.0 += b.0;
                    a.1 += b.1;
                    a.2 += b.2;
                } else if a.3.is_none() {
                    a.3 = b.3;
                }
                a
            });
        if let Some(e) = err {
            return Err(e);
        }
        // Symmetrise exactly (both halves were written from the same sums).
        jtj = (&jtj + jtj.transpose()) * 0.5;
        Ok(NormalEquations { jtj, jtr, cost })
    }
}

impl CostFunction for GridProblem {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        Ok(self.cost_of(p)?)
    }
}

impl Jacobian for GridProblem {
    type Param = DVector<f64>;
    type Jacobian = NormalEquations;
    fn jacobian(&self, p: &DVector<f64>) -> Result<NormalEquations, ArgminError> {
        Ok(self.normal_equations(p, false)?)
    }
}
