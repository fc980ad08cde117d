//! The dot grid's start and identifiability (module docs, steps 2 and 4): the coarse focus map,
//! the observations the sampling can model, the field terms the geometry supports and the null
//! directions of the Fisher information.

use super::{DotGridOptions, GridProblem, PreparedGrid};
use crate::fit::field::{FieldModel, Seidel};
use crate::fit::lm::NormalEquations;
use crate::fit::FitError;
use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::{ModelError, SystemParams};

/// Fewer dots than this: no field term is identifiable.
pub const MIN_DOTS_FOR_FIELD: usize = 4;
/// A field term whose basis has a smaller standard deviation over the dots (normalised field
/// units, `|h| <= 1` on the sensor) is not identifiable: the grid covers too small a field.
pub const MIN_FIELD_SPREAD: f64 = 0.05;

/// Coarse focus map: per ramp the depth of best mean sharpness over the dots (parabola), then a
/// line. Returns (offset, gain).
pub fn coarse_map(grid: &PreparedGrid, nominal_gain: f64) -> (f64, f64) {
    let nf = grid.frames.len();
    let mut sharp = vec![0.0; nf];
    let mut n = vec![0.0f64; nf];
    for o in &grid.obs {
        sharp[o.frame] += o.sharpness;
        n[o.frame] += 1.0;
    }
    let samples: Vec<(f64, f64, f64)> = (0..nf)
        .map(|i| {
            (
                grid.frames[i].ramp_cycles_per_px,
                grid.frames[i].object_d,
                sharp[i] / n[i].max(1.0),
            )
        })
        .collect();
    let (offset, gain, _) = crate::fit::focus_line(&samples, nominal_gain);
    (offset, gain)
}

/// Field terms that the grid's geometry cannot identify: (term index, reason).
pub fn field_geometry_check(grid: &PreparedGrid) -> Vec<(usize, String)> {
    let nd = grid.dots.len();
    let names = Seidel.names();
    if nd < MIN_DOTS_FOR_FIELD {
        return (0..names.len())
            .map(|t| {
                (
                    t,
                    format!("{nd} dot(s) found; field terms need at least {MIN_DOTS_FOR_FIELD}"),
                )
            })
            .collect();
    }
    let hs: Vec<[f64; 2]> = grid
        .dots
        .iter()
        .map(|d| grid.field_frame.h(d.xy0))
        .collect();
    let mut out = Vec::new();
    for t in 0..names.len() {
        let b: Vec<f64> = hs.iter().map(|&h| Seidel.basis(h)[t].0).collect();
        let m = b.iter().sum::<f64>() / nd as f64;
        let sd = (b.iter().map(|x| (x - m).powi(2)).sum::<f64>() / nd as f64).sqrt();
        if sd < MIN_FIELD_SPREAD {
            out.push((
                t,
                format!(
                    "its field basis varies by {sd:.3} (std over the {nd} dots) < {MIN_FIELD_SPREAD}: the dots cover too small a field"
                ),
            ));
        }
    }
    out
}

/// Indices (among the first `n_check` parameters) along near-null directions of the scaled
/// Fisher information (the PSF stack's rule).
fn null_directions(ne: &NormalEquations, n_check: usize) -> Vec<usize> {
    let n = ne.jtj.nrows();
    let d: Vec<f64> = (0..n).map(|i| ne.jtj[(i, i)].max(1e-300).sqrt()).collect();
    let corr = DMatrix::from_fn(n, n, |i, j| ne.jtj[(i, j)] / (d[i] * d[j]));
    let dmax = (0..n).map(|k| ne.jtj[(k, k)]).fold(0.0, f64::max);
    let mut drop: Vec<usize> = (0..n_check)
        .filter(|&i| ne.jtj[(i, i)] <= 1e-20 * dmax)
        .collect();
    loop {
        let keep: Vec<usize> = (0..n).filter(|i| !drop.contains(i)).collect();
        let sub = DMatrix::from_fn(keep.len(), keep.len(), |a, b| corr[(keep[a], keep[b])]);
        let eig = sub.symmetric_eigen();
        let Some((kmin, &lmin)) = eig
            .eigenvalues
            .iter()
            .enumerate()
            .min_by(|a, b| a.1.total_cmp(b.1))
        else {
            break;
        };
        if lmin > 1e-9 {
            break;
        }
        let v = eig.eigenvectors.column(kmin);
        let Some((a, _)) = keep
            .iter()
            .enumerate()
            .filter(|(_, &g)| g < n_check)
            .max_by(|x, y| v[x.0].abs().total_cmp(&v[y.0].abs()))
        else {
            break;
        };
        drop.push(keep[a]);
    }
    drop
}

/// Drop the observations the sampling cannot represent at the start `(sys0, field0)` (the
/// pupil grid's guard) from `grid`, as for the stack; returns them, named, with the reason.
///
/// Errors: no observation left ([`FitError::NotIdentifiable`]), the model's other errors.
pub(super) fn exclude_unmodellable(
    grid: &mut PreparedGrid,
    opts: &DotGridOptions,
    sys0: &SystemParams,
    field0: &[f64],
) -> Result<Vec<(String, String)>, FitError> {
    let mut excluded: Vec<(String, String)> = Vec::new();
    let probe = GridProblem::new(
        grid.clone(),
        opts,
        sys0.clone(),
        field0.to_vec(),
        Vec::new(),
        Vec::new(),
    )?;
    let u0 = probe.unpack(&DVector::zeros(probe.n_params()));
    let status: Vec<Result<(), ModelError>> = (0..grid.obs.len())
        .into_par_iter()
        .map(|o| probe.model_obs(&u0, o).map(|_| ()))
        .collect();
    let mut keep = Vec::new();
    for (o, st) in status.into_iter().enumerate() {
        match st {
            Ok(()) => keep.push(o),
            Err(e @ ModelError::Aliasing { .. }) => {
                let ob = &grid.obs[o];
                excluded.push((
                    format!("{}/dot[{}]", grid.files[ob.frame], ob.dot),
                    e.to_string(),
                ));
            }
            Err(e) => return Err(e.into()),
        }
    }
    if keep.is_empty() {
        return Err(FitError::NotIdentifiable(format!(
            "no observation can be modelled at pupil_n = {}; raise --grid-pupil-n (excluded: {:?})",
            opts.pupil_n, excluded
        )));
    }
    let obs = std::mem::take(&mut grid.obs);
    grid.obs = obs
        .into_iter()
        .enumerate()
        .filter(|(o, _)| keep.contains(o))
        .map(|(_, ob)| ob)
        .collect();
    Ok(excluded)
}

/// The parameters a dot grid fits, and those it holds with the reason.
pub(super) struct FreeSets {
    /// Fitted system parameters (indices into the flat system vector over the model's Noll
    /// list).
    pub sys: Vec<usize>,
    /// Fitted field terms (indices into [`Seidel`]'s names).
    pub field: Vec<usize>,
    /// Parameters held fixed, with the reason.
    pub not_identifiable: Vec<(String, String)>,
}

/// Which system parameters and field terms to fit (module docs, step 4): every system
/// parameter but static Z4, the field terms the grid's geometry supports, less the null
/// directions of the Fisher information at the start `(sys0, field0)`.
pub(super) fn free_sets(
    grid: &PreparedGrid,
    opts: &DotGridOptions,
    sys0: &SystemParams,
    field0: &[f64],
) -> Result<FreeSets, FitError> {
    let noll = opts.model_noll();
    let sys_names = SystemParams::names(&noll);
    let fnames = Seidel.names();
    // Static Z4 is never fitted (the map carries defocus); it is not "not identifiable" either.
    let static_ok =
        |i: usize| i < N_SYSTEM_SCALARS || opts.noll.contains(&noll[i - N_SYSTEM_SCALARS]);
    let all_sys: Vec<usize> = (0..sys_names.len()).filter(|&i| static_ok(i)).collect();
    let mut not_identifiable: Vec<(String, String)> = Vec::new();
    let mut free_field: Vec<usize> = Vec::new();
    if opts.field {
        let geo = field_geometry_check(grid);
        for (t, name) in fnames.iter().enumerate() {
            match geo.iter().find(|g| g.0 == t) {
                Some((_, why)) => not_identifiable.push((format!("field.{name}"), why.clone())),
                None => free_field.push(t),
            }
        }
    }
    // Fisher null directions at the start.
    let probe = GridProblem::new(
        grid.clone(),
        opts,
        sys0.clone(),
        field0.to_vec(),
        all_sys.clone(),
        free_field.clone(),
    )?;
    let ne0 = probe.normal_equations(&DVector::zeros(probe.n_params()), false)?;
    let n_check = all_sys.len() + free_field.len();
    let dropped = null_directions(&ne0, n_check);
    let mut free_sys = Vec::new();
    for (k, &i) in all_sys.iter().enumerate() {
        if dropped.contains(&k) {
            not_identifiable.push((
                sys_names[i].clone(),
                "a null direction of the Fisher information (held at its nominal value)".into(),
            ));
        } else {
            free_sys.push(i);
        }
    }
    let mut ff = Vec::new();
    for (k, &t) in free_field.iter().enumerate() {
        if dropped.contains(&(all_sys.len() + k)) {
            not_identifiable.push((
                format!("field.{}", fnames[t]),
                "a null direction of the Fisher information (held at zero)".into(),
            ));
        } else {
            ff.push(t);
        }
    }
    Ok(FreeSets {
        sys: free_sys,
        field: ff,
        not_identifiable,
    })
}
