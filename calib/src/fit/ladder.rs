//! Model selection: fit a ladder of models of growing complexity and keep the cheapest that the
//! data support, by the Bayesian information criterion.
//!
//! Rungs (all the level-2 pupil model; the geometric level has no Jacobian path yet):
//! `defocus` (no Zernike terms: only the focus map, C0, the plate rotation and the CP1 radius),
//! `z5-8` (plus astigmatism and coma), `z5-11` (plus trefoil and primary spherical), `z5-22`
//! (all terms up to radial order 6). For each rung `BIC = chi2 + k ln N` with `k` fitted
//! parameters and `N` unmasked pixels (`chi2` is `-2 ln L` up to a constant for the Gaussian
//! approximation of the noise used by the fit); the rung with the lowest BIC is chosen, and
//! `delta_bic` of the others is the evidence against them (above 10: very strong).

use super::{fit_stack, FitError, FitOptions, FitResult, PreparedStack, Progress};

/// One rung: a name and its Zernike terms.
#[derive(Debug, Clone)]
pub struct Rung {
    pub name: String,
    pub noll: Vec<usize>,
}

/// The default ladder.
pub fn default_ladder() -> Vec<Rung> {
    vec![
        Rung {
            name: "defocus".into(),
            noll: vec![],
        },
        Rung {
            name: "z5-8".into(),
            noll: (5..=8).collect(),
        },
        Rung {
            name: "z5-11".into(),
            noll: (5..=11).collect(),
        },
        Rung {
            name: "z5-22".into(),
            noll: (5..=22).collect(),
        },
    ]
}

/// A fitted rung with its evidence.
#[derive(Debug, Clone)]
pub struct RungFit {
    pub rung: Rung,
    pub n_params: usize,
    pub n_pixels: usize,
    pub chi2: f64,
    pub bic: f64,
    pub result: FitResult,
}

/// Fit every rung; returns the fits and the index of the chosen one (lowest BIC).
pub fn fit_ladder(
    stack: &PreparedStack,
    base: &FitOptions,
    rungs: &[Rung],
    progress: Progress,
) -> Result<(Vec<RungFit>, usize), FitError> {
    let mut fits = Vec::new();
    for rung in rungs {
        let opts = FitOptions {
            noll: rung.noll.clone(),
            ..base.clone()
        };
        let result = fit_stack(stack.clone(), &opts, progress.clone())?;
        let n_pixels: usize = stack
            .frames
            .iter()
            .filter(|f| !result.excluded.iter().any(|(e, _)| *e == f.file))
            .map(|f| f.weights.iter().filter(|w| **w > 0.0).count())
            .sum();
        let n_params = result.names.len();
        let dof = (n_pixels as f64 - n_params as f64).max(1.0);
        let chi2 = result.chi2_dof * dof;
        let bic = chi2 + n_params as f64 * (n_pixels as f64).ln();
        fits.push(RungFit {
            rung: rung.clone(),
            n_params,
            n_pixels,
            chi2,
            bic,
            result,
        });
    }
    let best = fits
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.bic.partial_cmp(&b.1.bic).unwrap())
        .map(|(i, _)| i)
        .ok_or_else(|| FitError::NotIdentifiable("empty model ladder".into()))?;
    Ok((fits, best))
}
