//! Levenberg-Marquardt as an argmin [`Solver`] (argmin ships none).
//!
//! # Method
//! For a weighted least-squares cost `C(p) = 1/2 |r(p)|^2` the problem supplies the normal
//! equations `J^T J` and `J^T r` at `p` ([`NormalEquations`], assembled by the problem so that a
//! large Jacobian never has to exist in memory). A step solves
//! `(J^T J + lambda diag(J^T J)) delta = -J^T r` (Marquardt's scaling, invariant to the units of the
//! parameters) by Cholesky; it is accepted when the cost falls, and `lambda` shrinks by
//! `down`; otherwise `lambda` grows by `up` and the step is retried from the same point, up to
//! `max_retries` times. A trial point where the cost cannot be evaluated (an error from the
//! problem, e.g. a sampling guard) counts as a failed step.
//!
//! # Termination
//! - `abs_tol`: an accepted step whose cost decrease is below `abs_tol` while the quadratic model
//!   predicted it well (gain ratio above 1/2) and the damping is small (`lambda <= 1e-2`). For a
//!   weighted least-squares cost in chi^2 units (`C = chi^2 / 2`) such a step moved the parameters
//!   by about `sqrt(2 abs_tol)` standard errors, and the error left after it is of second order
//!   in that: with the default `0.05` (a 0.3-sigma step) the remaining error is far below a
//!   hundredth of a sigma, so further iterations would only chase noise. The normal equations are
//!   then not re-assembled at the accepted point (the caller evaluates what it needs there), which
//!   saves one Jacobian per fit. `abs_tol = 0` switches the rule off for costs in other units.
//! - Relative cost decrease below `ftol` over an accepted step, or a step below `xtol` relative to
//!   the parameters.
//! - No acceptable step after `max_retries` increases of `lambda`.
//!
//! # Warm start
//! [`LevenbergMarquardt::with_initial`] hands the solver normal equations the caller already has
//! at the starting point (e.g. from an identifiability check), saving the first assembly.

use argmin::core::{
    CostFunction, Error, IterState, Jacobian, Problem, Solver, State, TerminationReason,
    TerminationStatus, KV,
};
use nalgebra::{DMatrix, DVector};

/// Normal equations at a point: `J^T J`, `J^T r` and the cost `1/2 |r|^2`.
#[derive(Debug, Clone)]
pub struct NormalEquations {
    pub jtj: DMatrix<f64>,
    pub jtr: DVector<f64>,
    pub cost: f64,
}

/// The solver state type.
pub type LmState = IterState<DVector<f64>, (), (), (), (), f64>;

/// Levenberg-Marquardt with Marquardt scaling.
#[derive(Debug, Clone)]
pub struct LevenbergMarquardt {
    pub lambda: f64,
    pub up: f64,
    pub down: f64,
    pub max_retries: usize,
    pub ftol: f64,
    pub xtol: f64,
    /// Absolute cost decrease below which a well-predicted step ends the fit (see the module docs).
    pub abs_tol: f64,
    converged: Option<TerminationReason>,
    normal: Option<NormalEquations>,
}

impl Default for LevenbergMarquardt {
    fn default() -> Self {
        Self {
            lambda: 1e-3,
            up: 4.0,
            down: 3.0,
            max_retries: 12,
            ftol: 1e-10,
            xtol: 1e-10,
            abs_tol: 0.05,
            converged: None,
            normal: None,
        }
    }
}

impl LevenbergMarquardt {
    /// Start from normal equations already assembled at the initial parameters.
    pub fn with_initial(mut self, ne: NormalEquations) -> Self {
        self.normal = Some(ne);
        self
    }
}

impl<O> Solver<O, LmState> for LevenbergMarquardt
where
    O: CostFunction<Param = DVector<f64>, Output = f64>
        + Jacobian<Param = DVector<f64>, Jacobian = NormalEquations>,
{
    fn name(&self) -> &str {
        "Levenberg-Marquardt"
    }

    fn init(
        &mut self,
        problem: &mut Problem<O>,
        state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let p = state
            .get_param()
            .cloned()
            .ok_or_else(|| Error::msg("LevenbergMarquardt needs an initial parameter vector"))?;
        let ne = match self.normal.take() {
            Some(ne) if ne.jtr.len() == p.len() => ne,
            _ => problem.jacobian(&p)?,
        };
        let cost = ne.cost;
        self.normal = Some(ne);
        Ok((state.param(p).cost(cost), None))
    }

    fn next_iter(
        &mut self,
        problem: &mut Problem<O>,
        state: LmState,
    ) -> Result<(LmState, Option<KV>), Error> {
        let p = state
            .get_param()
            .cloned()
            .ok_or_else(|| Error::msg("no parameter"))?;
        let ne = self
            .normal
            .take()
            .ok_or_else(|| Error::msg("no normal equations"))?;
        let cost0 = ne.cost;
        let n = p.len();
        for _ in 0..=self.max_retries {
            let mut a = ne.jtj.clone();
            for i in 0..n {
                a[(i, i)] += self.lambda * ne.jtj[(i, i)].max(1e-300);
            }
            let Some(chol) = a.cholesky() else {
                self.lambda *= self.up;
                continue;
            };
            let delta = chol.solve(&(-&ne.jtr));
            let trial = &p + &delta;
            match problem.cost(&trial) {
                Ok(c) if c.is_finite() && c < cost0 => {
                    // Decrease predicted by the quadratic model: -(g.d + d.A.d / 2).
                    let predicted = -(ne.jtr.dot(&delta) + 0.5 * delta.dot(&(&ne.jtj * &delta)));
                    let actual = cost0 - c;
                    let lambda_used = self.lambda;
                    self.lambda = (self.lambda / self.down).max(1e-12);
                    let rel_f = actual / cost0.max(1e-300);
                    let rel_x = delta.norm() / p.norm().max(1e-300);
                    let settled = actual < self.abs_tol
                        && lambda_used <= 1e-2
                        && predicted > 0.0
                        && actual > 0.5 * predicted;
                    if rel_f < self.ftol || rel_x < self.xtol || settled {
                        self.converged = Some(TerminationReason::SolverConverged);
                    }
                    let mut kv = KV::new();
                    kv.insert("lambda", self.lambda.into());
                    if self.converged.is_some() {
                        return Ok((state.param(trial).cost(c), Some(kv)));
                    }
                    self.normal = Some(problem.jacobian(&trial)?);
                    return Ok((state.param(trial).cost(c), Some(kv)));
                }
                _ => self.lambda *= self.up,
            }
        }
        self.converged = Some(TerminationReason::SolverExit(
            "no step lowers the cost".into(),
        ));
        self.normal = Some(ne);
        Ok((state.param(p).cost(cost0), None))
    }

    fn terminate(&mut self, _state: &LmState) -> TerminationStatus {
        match &self.converged {
            Some(r) => TerminationStatus::Terminated(r.clone()),
            None => TerminationStatus::NotTerminated,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use argmin::core::Executor;

    /// Rosenbrock as least squares: r = (10 (y - x^2), 1 - x).
    struct Rosen;
    impl CostFunction for Rosen {
        type Param = DVector<f64>;
        type Output = f64;
        fn cost(&self, p: &DVector<f64>) -> Result<f64, Error> {
            let r = [10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]];
            Ok(0.5 * (r[0] * r[0] + r[1] * r[1]))
        }
    }
    impl Jacobian for Rosen {
        type Param = DVector<f64>;
        type Jacobian = NormalEquations;
        fn jacobian(&self, p: &DVector<f64>) -> Result<NormalEquations, Error> {
            let r = DVector::from_vec(vec![10.0 * (p[1] - p[0] * p[0]), 1.0 - p[0]]);
            let j = DMatrix::from_row_slice(2, 2, &[-20.0 * p[0], 10.0, -1.0, 0.0]);
            Ok(NormalEquations {
                jtj: j.transpose() * &j,
                jtr: j.transpose() * &r,
                cost: 0.5 * r.norm_squared(),
            })
        }
    }

    #[test]
    fn solves_rosenbrock_from_a_far_start() {
        let lm = LevenbergMarquardt {
            abs_tol: 0.0,
            ..Default::default()
        };
        let res = Executor::new(Rosen, lm)
            .configure(|s| s.param(DVector::from_vec(vec![-1.2, 1.0])).max_iters(200))
            .run()
            .unwrap();
        let p = res.state.get_best_param().unwrap();
        assert!(
            (p[0] - 1.0).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6,
            "{p}"
        );
    }
}
