//! The Fisher information of the stack fit (module docs, steps 3 to 5): Levenberg-Marquardt's
//! view of the problem that keeps it from the last linearisation point (with chord steps and
//! coarse matrices in between, [`FisherTracked`]), the identifiability rule on it, and the
//! Cramer-Rao bound at a known truth.

use super::lm::NormalEquations;
use super::packing::fit_parameter_names;
use super::{FitError, FitOptions, FitResult, PreparedStack, StackProblem};
use argmin::core::{CostFunction, Error as ArgminError, Jacobian};
use nalgebra::{DMatrix, DVector};
use svaf_model::{ModelError, PupilPsf, Spectrum, SystemParams};

/// The stack problem for Levenberg-Marquardt, keeping the Fisher information of the last
/// linearisation point (assembled in the same pass as the normal equations), so that the
/// uncertainty does not need another Jacobian after the fit.
///
/// # Chord steps (fewer Jacobians)
/// When LM asks for the normal equations at a new point `p`, and the step that led there was
/// predicted by the last normal equations to within [`CHORD_RATIO_TOL`] (the quadratic model
/// holds), the cost's gradient `g` at `p` is computed by the adjoint (one forward and one
/// backward pass per frame, about a tenth of a Jacobian) and the last full `J^T W J` is kept:
/// LM gets `((J^T W J)_last, g)`, a chord (frozen-matrix) Gauss-Newton step that is exact in
/// the gradient. Chord steps converge linearly, at the rate of the matrix's relative change
/// since it was assembled, so they continue only while the predicted decrease
/// `next = g^T (J^T W J)_last^{-1} g / 2` (chi^2/2 units) shrinks at least 4-fold per step, and
/// at most [`CHORD_MAX_STEPS`] in a row. The full normal equations are assembled again
/// - when `next` falls below the LM's `abs_tol` (0.05: a step of about 0.3 standard errors,
///   see [`lm`](super::lm)), or is expected to from the last contraction: the point is then
///   within the settling step of the optimum, so the Fisher information assembled there is the
///   one at the optimum (as without chord steps), and LM's step from there settles the fit
///   ("settle");
/// - when the model of the last step was off by more than the tolerance, or the chord does not
///   contract ("refresh").
///
/// # Coarse matrices (cheaper Jacobians)
/// With a `coarse` problem (the same parameters and frames at the intensity's Nyquist sampling,
/// `fft_factor` 2, where a Jacobian costs about half), every assembly before the settling one
/// takes its `J^T W J` from the coarse model, at most [`COARSE_MAX_REFRESH`] times, and its
/// gradient and cost from the fit's own model by the adjoint. LM's cost, gradient and therefore
/// its fixed point stay those of the fine model; the coarse matrix only changes the path (its
/// relative error adds to the chord's contraction rate). The settling assembly, and every one
/// after it, is the fine model's, with its Fisher information: the returned optimum and σ are
/// those of the fine model.
///
/// The returned optimum is therefore reached by a full Gauss-Newton step from within the
/// settling tolerance, as in plain LM; the chord steps and the coarse matrices only replace the
/// intermediate Jacobians.
///
/// A trial cost is evaluated together with its gradient (forward and backward pass) while the
/// next assembly is expected to need it (after a chord step or a coarse assembly), so that an
/// accepted trial does not repeat its forward pass.
pub(super) struct FisherTracked<'a> {
    inner: &'a StackProblem,
    /// The same problem at a coarser sampling, for the matrices before the settling assembly.
    coarse: Option<&'a StackProblem>,
    pub(super) last: std::sync::Arc<std::sync::Mutex<Option<(DVector<f64>, DMatrix<f64>)>>>,
    /// The last normal equations handed to LM (full or chord) and where.
    last_ne: std::sync::Mutex<Option<(DVector<f64>, NormalEquations)>>,
    /// `next` of the chord steps since the last full assembly.
    chord: std::sync::Mutex<Vec<f64>>,
    /// Costs (and gradients, when evaluated together) so far (the last few), to reuse at the
    /// same point.
    costs: std::sync::Mutex<Vec<CostEntry>>,
    /// Evaluate the next trial cost with its gradient.
    fuse: std::sync::atomic::AtomicBool,
    /// The fine model has been assembled at a settling point (no coarse matrices after it).
    fine: std::sync::atomic::AtomicBool,
    /// The LM's `abs_tol`; 0 switches chord steps off.
    abs_tol: f64,
    /// Chord steps taken (for the fit's record).
    pub(super) chord_steps: std::sync::atomic::AtomicUsize,
    /// Coarse assemblies made here (for the fit's record; the start's is counted by the caller).
    pub(super) coarse_assemblies: std::sync::atomic::AtomicUsize,
}

/// A cached evaluation: the point, its cost and (when evaluated together) its gradient.
type CostEntry = (DVector<f64>, f64, Option<DVector<f64>>);

/// Relative agreement between the predicted and the actual decrease of the last step needed
/// before a chord step is tried ([`FisherTracked`]).
const CHORD_RATIO_TOL: f64 = 0.1;
/// Most chord steps in a row ([`FisherTracked`]).
const CHORD_MAX_STEPS: usize = 4;
/// Most coarse assemblies per fit after the start's ([`FisherTracked`]).
const COARSE_MAX_REFRESH: usize = 3;

/// What [`FisherTracked`] hands LM at a new point.
enum Assembly {
    /// Chord normal equations: the last matrix, the exact gradient.
    Chord(NormalEquations),
    /// A new matrix is needed; the point is not yet within the settling tolerance.
    Refresh,
    /// A new matrix at a point within the settling tolerance (or chord steps are off).
    Settle,
}

impl<'a> FisherTracked<'a> {
    pub(super) fn new(
        inner: &'a StackProblem,
        coarse: Option<&'a StackProblem>,
        start: (DVector<f64>, NormalEquations),
        abs_tol: f64,
    ) -> Self {
        let coarse = coarse.filter(|_| abs_tol > 0.0);
        Self {
            inner,
            coarse,
            last: Default::default(),
            last_ne: std::sync::Mutex::new(Some(start)),
            chord: Default::default(),
            costs: Default::default(),
            fuse: std::sync::atomic::AtomicBool::new(coarse.is_some()),
            fine: std::sync::atomic::AtomicBool::new(coarse.is_none()),
            abs_tol,
            chord_steps: Default::default(),
            coarse_assemblies: Default::default(),
        }
    }

    /// A cost already evaluated at exactly `p`.
    pub(super) fn cached_cost(&self, p: &DVector<f64>) -> Option<f64> {
        let costs = self.costs.lock().expect("cost cache");
        costs
            .iter()
            .rev()
            .find(|(q, ..)| q == p)
            .map(|(_, c, _)| *c)
    }

    /// The cost and gradient at `p`, from the cache when a trial evaluated both there.
    fn cost_and_gradient(&self, p: &DVector<f64>) -> Result<(f64, DVector<f64>), ModelError> {
        let hit = {
            let costs = self.costs.lock().expect("cost cache");
            costs
                .iter()
                .rev()
                .find(|(q, ..)| q == p)
                .and_then(|(_, c, g)| g.clone().map(|g| (*c, g)))
        };
        match hit {
            Some(cg) => Ok(cg),
            None => self.inner.cost_and_gradient(p),
        }
    }

    fn remember(&self, p: &DVector<f64>, c: f64, g: Option<DVector<f64>>) {
        let mut costs = self.costs.lock().expect("cost cache");
        if costs.len() >= 8 {
            costs.remove(0);
        }
        costs.push((p.clone(), c, g));
    }

    /// Chord normal equations at `p`, or which full assembly is due (see the type's docs).
    fn try_chord(&self, p: &DVector<f64>) -> Result<Assembly, ModelError> {
        if self.abs_tol <= 0.0 {
            return Ok(Assembly::Settle);
        }
        let chord = self.chord.lock().expect("chord");
        if chord.len() >= CHORD_MAX_STEPS {
            return Ok(Assembly::Refresh);
        }
        if let [.., a, b] = chord.as_slice() {
            // Expected next prediction from the last contraction.
            if b * (b / a) < self.abs_tol {
                return Ok(Assembly::Settle);
            }
        }
        drop(chord);
        let Some(c_new) = self.cached_cost(p) else {
            return Ok(Assembly::Refresh);
        };
        let last = self.last_ne.lock().expect("normal equations");
        let Some((p_old, ne)) = last.as_ref() else {
            return Ok(Assembly::Refresh);
        };
        let d = p - p_old;
        let predicted = -(ne.jtr.dot(&d) + 0.5 * d.dot(&(&ne.jtj * &d)));
        let actual = ne.cost - c_new;
        if self.chord.lock().expect("chord").is_empty()
            && !(predicted > 0.0 && (actual / predicted - 1.0).abs() < CHORD_RATIO_TOL)
        {
            return Ok(Assembly::Refresh);
        }
        let Some(chol) = ne.jtj.clone().cholesky() else {
            return Ok(Assembly::Refresh);
        };
        let jtj = ne.jtj.clone();
        drop(last);
        let (_, g) = self.cost_and_gradient(p)?;
        let next = 0.5 * g.dot(&chol.solve(&g));
        let mut chord = self.chord.lock().expect("chord");
        if next < self.abs_tol {
            return Ok(Assembly::Settle);
        }
        if chord.last().is_some_and(|prev| next >= 0.25 * *prev) {
            return Ok(Assembly::Refresh);
        }
        chord.push(next);
        Ok(Assembly::Chord(NormalEquations {
            jtj,
            jtr: g,
            cost: c_new,
        }))
    }
}

impl CostFunction for FisherTracked<'_> {
    type Param = DVector<f64>;
    type Output = f64;
    fn cost(&self, p: &DVector<f64>) -> Result<f64, ArgminError> {
        if let Some(c) = self.cached_cost(p) {
            return Ok(c);
        }
        if self.fuse.load(std::sync::atomic::Ordering::Relaxed) {
            let (c, g) = self.inner.cost_and_gradient(p)?;
            self.remember(p, c, Some(g));
            return Ok(c);
        }
        let c = self.inner.cost_of(p)?;
        self.remember(p, c, None);
        Ok(c)
    }
}

impl Jacobian for FisherTracked<'_> {
    type Param = DVector<f64>;
    type Jacobian = NormalEquations;
    fn jacobian(&self, p: &DVector<f64>) -> Result<NormalEquations, ArgminError> {
        use std::sync::atomic::Ordering::Relaxed;
        let next = self.try_chord(p)?;
        let coarse = self
            .coarse
            .filter(|_| !self.fine.load(Relaxed))
            .filter(|_| self.coarse_assemblies.load(Relaxed) < COARSE_MAX_REFRESH);
        let ne = match (next, coarse) {
            (Assembly::Chord(ne), _) => {
                self.chord_steps.fetch_add(1, Relaxed);
                // The next point needs its gradient unless the contraction already says it
                // settles there (`try_chord`'s expectation test).
                let settles = match self.chord.lock().expect("chord").as_slice() {
                    [.., a, b] => b * (b / a) < self.abs_tol,
                    _ => false,
                };
                self.fuse.store(!settles, Relaxed);
                ne
            }
            (Assembly::Refresh, Some(coarse)) => {
                self.chord.lock().expect("chord").clear();
                let (cost, jtr) = self.cost_and_gradient(p)?;
                let jtj = coarse.normal_equations(p, false)?.jtj;
                self.coarse_assemblies.fetch_add(1, Relaxed);
                self.fuse.store(true, Relaxed);
                NormalEquations { jtj, jtr, cost }
            }
            (next, _) => {
                self.chord.lock().expect("chord").clear();
                let (ne, fisher) = self.inner.normal_equations_and_fisher(p)?;
                *self.last.lock().expect("fisher lock") = Some((p.clone(), fisher));
                self.fine.store(true, Relaxed);
                // After a settling assembly LM's step usually ends the fit: no gradient then.
                self.fuse.store(
                    matches!(next, Assembly::Refresh) && self.abs_tol > 0.0,
                    Relaxed,
                );
                ne
            }
        };
        *self.last_ne.lock().expect("normal equations") = Some((p.clone(), ne.clone()));
        Ok(ne)
    }
}

/// Which system parameters to hold fixed: those along near-null directions of the scaled Fisher
/// information (the data cannot tell them apart from the others).
pub(super) fn unidentifiable(ne: &NormalEquations, n_sys: usize) -> Vec<usize> {
    let n = ne.jtj.nrows();
    let d: Vec<f64> = (0..n).map(|i| ne.jtj[(i, i)].max(1e-300).sqrt()).collect();
    let mut corr = ne.jtj.clone();
    for i in 0..n {
        for j in 0..n {
            corr[(i, j)] /= d[i] * d[j];
        }
    }
    let mut drop = Vec::new();
    for i in 0..n_sys {
        if ne.jtj[(i, i)] <= 1e-20 * (0..n).map(|k| ne.jtj[(k, k)]).fold(0.0, f64::max) {
            drop.push(i);
        }
    }
    loop {
        let keep: Vec<usize> = (0..n).filter(|i| !drop.contains(i)).collect();
        let sub = DMatrix::from_fn(keep.len(), keep.len(), |a, b| corr[(keep[a], keep[b])]);
        let eig = sub.symmetric_eigen();
        let (kmin, &lmin) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
            .unwrap();
        if lmin > 1e-9 {
            break;
        }
        let v = eig.eigenvectors.column(kmin);
        let Some((a, _)) = keep
            .iter()
            .enumerate()
            .filter(|(_, &g)| g < n_sys)
            .max_by(|x, y| v[x.0].abs().total_cmp(&v[y.0].abs()))
        else {
            break;
        };
        drop.push(keep[a]);
    }
    drop
}

/// Cramer-Rao bound (1 sigma) of the fitted parameters for the same frames, at the true
/// parameters `truth` (system) and the fit's nuisance values, with the nominal objective.
pub fn cramer_rao(
    stack: &PreparedStack,
    opts: &FitOptions,
    result: &FitResult,
    truth: &SystemParams,
) -> Result<Vec<f64>, FitError> {
    cramer_rao_scaled(stack, opts, result, truth, 1.0)
}

/// [`cramer_rao`] at a true object-space defocus scale `truth_defocus_scale`.
pub fn cramer_rao_scaled(
    stack: &PreparedStack,
    opts: &FitOptions,
    result: &FitResult,
    truth: &SystemParams,
    truth_defocus_scale: f64,
) -> Result<Vec<f64>, FitError> {
    let optics = stack.manifest.optics_config();
    let model = PupilPsf::new(
        optics,
        opts.sampling(stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &opts.noll,
    )?;
    let sys_names = fit_parameter_names(&opts.noll);
    let free: Vec<usize> = result
        .names
        .iter()
        .filter_map(|n| sys_names.iter().position(|s| s == n))
        .collect();
    let mut truth_flat = truth.to_vec();
    truth_flat.push(truth_defocus_scale);
    let active: Vec<usize> = stack
        .frames
        .iter()
        .enumerate()
        .filter(|(_, f)| !result.excluded.iter().any(|(e, _)| *e == f.file))
        .map(|(i, _)| i)
        .collect();
    let theta0 = result.values.clone();
    let mut theta0 = theta0;
    for (k, &i) in free.iter().enumerate() {
        theta0[k] = truth_flat[i];
    }
    let scale = vec![1.0; theta0.len()];
    let problem = StackProblem {
        model,
        stack: stack.clone(),
        free,
        sys0: truth.clone(),
        defocus_scale0: truth_defocus_scale,
        theta0,
        scale,
        active,
    };
    let p = DVector::zeros(problem.n_params());
    let ne = problem.normal_equations(&p, true)?;
    let cov = ne.jtj.try_inverse().ok_or_else(|| {
        FitError::NotIdentifiable("Fisher information at the truth is singular".into())
    })?;
    Ok((0..cov.nrows()).map(|i| cov[(i, i)].sqrt()).collect())
}
