//! Model selection: fit a ladder of models of growing complexity and keep the cheapest that the
//! data support, by the Bayesian information criterion.
//!
//! Rungs: `geometric` ([`fit_geometric`]: level 1, ray optics, a uniform disk over the clipped
//! aperture; fitted derivative-free on the variable-projection cost, no uncertainty; it is the
//! cheapest model and the baseline the others must beat), then the level-2 pupil model with
//! `defocus` (no Zernike terms: only the focus map, C0, the plate rotation and the CP1 radius),
//! `z5-8` (plus astigmatism and coma), `z5-11` (plus trefoil and primary spherical), `z5-22`
//! (all terms up to radial order 6). For each rung `BIC = chi2 + k ln N` with `k` fitted
//! parameters and `N` unmasked pixels (`chi2` is `-2 ln L` up to a constant for the Gaussian
//! approximation of the noise used by the fit); the rung with the lowest BIC is chosen, and
//! `delta_bic` of the others is the evidence against them (above 10: very strong).

use super::{
    build_problem, fit_stack, global, start, FitError, FitOptions, FitResult, PreparedStack,
    Progress,
};
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::psf::geometric::GeometricPsf;
use svaf_model::{SamplingSpec, Spectrum};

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

/// The geometric rung: level 1 fitted to the same frames.
#[derive(Debug, Clone)]
pub struct GeometricFit {
    /// Fitted parameters (system, then source positions), physical units.
    pub names: Vec<String>,
    pub values: Vec<f64>,
    pub n_params: usize,
    pub n_pixels: usize,
    pub chi2: f64,
    pub chi2_dof: f64,
    pub bic: f64,
    pub evaluations: u64,
    pub seconds: f64,
    pub termination: String,
}

/// Fit the geometric (ray-optics) model: the focus map, C0, the plate rotation, the CP1
/// radius and the source positions by BOBYQA on the variable-projection cost, from the same
/// start as the pupil rungs. Its BIC is comparable with theirs (same pixels, same weights).
pub fn fit_geometric(
    stack: &PreparedStack,
    base: &FitOptions,
    progress: Progress,
) -> Result<GeometricFit, FitError> {
    let t0 = std::time::Instant::now();
    let opts = FitOptions {
        noll: Vec::new(),
        ..base.clone()
    };
    let st = start(stack, &opts)?;
    let problem = build_problem(stack, &opts, &st, (0..N_SYSTEM_SCALARS).collect())?;
    let optics = stack.manifest.optics_config();
    // Rays: a 64 x 64 grid over the stop is enough for a disk of uniform irradiance at the
    // crop's pixel scale, and a quarter of the pupil rungs' cost per frame.
    let geo = GeometricPsf::new(
        optics,
        SamplingSpec::new(opts.pupil_n.min(64), stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &[],
    )?;
    let proj = global::Projected::with_model(&problem, &geo);
    let p0 = nalgebra::DVector::zeros(problem.n_params());
    let out = global::bobyqa_with(&proj, &p0, 50.0, opts.max_evals.min(1000), &|e, c| {
        progress(e, c)
    });
    let (_, cost) = proj.expand(&out.p.as_slice()[..proj.n()])?;
    let n_pixels: usize = problem
        .active
        .iter()
        .map(|&a| stack.frames[a].weights.iter().filter(|w| **w > 0.0).count())
        .sum();
    let n_params = problem.n_params();
    let chi2 = 2.0 * cost;
    let theta = problem.theta(&out.p);
    let names = problem.names();
    let nq = proj.n();
    Ok(GeometricFit {
        names: names[..nq].to_vec(),
        values: theta[..nq].to_vec(),
        n_params,
        n_pixels,
        chi2,
        chi2_dof: chi2 / (n_pixels as f64 - n_params as f64).max(1.0),
        bic: chi2 + n_params as f64 * (n_pixels as f64).ln(),
        evaluations: out.evaluations,
        seconds: t0.elapsed().as_secs_f64(),
        termination: out.termination,
    })
}
