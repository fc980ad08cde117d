//! Accuracy study on simulated data: many seeds of the same truth, each simulated, fitted and
//! compared with the truth and the Cramer-Rao bound (`svaf-calib fit-study`).

use super::{fit_stack, prepare, FitError, FitOptions};
use crate::simulate::{simulate, Truth};
use std::sync::Arc;

/// One seed's outcome for the system parameters.
#[derive(Debug, Clone)]
pub struct SeedOutcome {
    pub seed: u64,
    pub names: Vec<String>,
    pub value: Vec<f64>,
    pub sigma: Vec<f64>,
    pub truth: Vec<f64>,
    pub crb: Vec<f64>,
    pub chi2_dof: f64,
    pub seconds: f64,
}

/// Run the study for `seeds` seeds (the truth's `detector.seed` is replaced by each seed).
/// `work` is a scratch folder (created, and emptied of what the study writes).
pub fn run_study(
    truth_text: &str,
    seeds: &[u64],
    opts: &FitOptions,
    work: &std::path::Path,
    progress: &dyn Fn(usize),
) -> Result<Vec<SeedOutcome>, FitError> {
    let mut out = Vec::new();
    for (k, &seed) in seeds.iter().enumerate() {
        let mut truth: Truth = toml::from_str(truth_text).map_err(|e| FitError::Data {
            path: "truth".into(),
            what: "truth file".into(),
            expected: "a valid truth.toml".into(),
            got: e.to_string(),
        })?;
        truth.detector.seed = seed;
        let dir = work.join(format!("seed{seed}"));
        simulate(&truth, truth_text, &dir, true).map_err(|e| FitError::Data {
            path: dir.clone(),
            what: "simulation".into(),
            expected: "a simulated stack".into(),
            got: e.to_string(),
        })?;
        let stack = prepare(&dir, opts)?;
        let res = fit_stack(stack.clone(), opts, Arc::new(|_, _| {}))?;
        let (mut tsys, noll) = truth.system().map_err(|e| FitError::Data {
            path: "truth".into(),
            what: "truth".into(),
            expected: "valid parameters".into(),
            got: e.to_string(),
        })?;
        tsys.zernike_waves = opts
            .noll
            .iter()
            .map(|j| {
                noll.iter()
                    .position(|x| x == j)
                    .map(|p| tsys.zernike_waves[p])
                    .unwrap_or(0.0)
            })
            .collect();
        let truth_scale = truth.object_defocus_scale();
        let crb = super::cramer_rao_scaled(&stack, opts, &res, &tsys, truth_scale)?;
        let names_all = super::fit_parameter_names(&opts.noll);
        let mut flat = tsys.to_vec();
        flat.push(truth_scale);
        let mut o = SeedOutcome {
            seed,
            names: vec![],
            value: vec![],
            sigma: vec![],
            truth: vec![],
            crb: vec![],
            chi2_dof: res.chi2_dof,
            seconds: res.seconds,
        };
        for (i, n) in res.names.iter().enumerate() {
            if let Some(j) = names_all.iter().position(|m| m == n) {
                o.names.push(n.clone());
                o.value.push(res.values[i]);
                o.sigma.push(res.sigma[i]);
                o.truth.push(flat[j]);
                o.crb.push(crb[i]);
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
        out.push(o);
        progress(k + 1);
    }
    Ok(out)
}
