//! The fit's start (module docs, step 2) and the problem built there: the coarse focus map from
//! the data, the frames the sampling can model at the start, and the parameter scales.

use super::packing::{self, fit_parameter_names};
use super::{FitError, FitOptions, PreparedFrame, PreparedStack, StackProblem, StartKind};
use rayon::prelude::*;
use svaf_model::params::N_SYSTEM_SCALARS;
use svaf_model::{ModelError, PsfModel, PupilPsf, Spectrum, SystemParams};

/// Coarse focus map from the data: per ramp, the depth of best sharpness (parabola-refined),
/// then a least-squares line. Returns (offset, gain, per-ramp best focus).
pub fn coarse_start(stack: &PreparedStack, nominal_gain: f64) -> (f64, f64, Vec<(f64, f64)>) {
    let samples: Vec<(f64, f64, f64)> = stack
        .frames
        .iter()
        .map(|f| (f.frame.ramp_cycles_per_px, f.frame.object_d, f.sharpness))
        .collect();
    focus_line(&samples, nominal_gain)
}

/// The focus map from `(ramp, object depth, sharpness)` samples: per ramp the depth of best
/// sharpness (a parabola through the sharpest depth and its neighbours), then a least-squares
/// line `depth = offset + gain * ramp` through those. With a single ramp the gain is
/// `nominal_gain`. Returns (offset, gain, per-ramp best focus). Shared by the PSF-stack and the
/// dot-grid starts.
pub fn focus_line(samples: &[(f64, f64, f64)], nominal_gain: f64) -> (f64, f64, Vec<(f64, f64)>) {
    let mut ramps: Vec<f64> = samples.iter().map(|s| s.0).collect();
    ramps.sort_by(|a, b| a.total_cmp(b));
    ramps.dedup();
    let mut best = Vec::new();
    for &nu in &ramps {
        let mut pts: Vec<(f64, f64)> = samples
            .iter()
            .filter(|s| s.0 == nu)
            .map(|s| (s.1, s.2))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let Some((k, _)) = pts
            .iter()
            .enumerate()
            .max_by(|a, b| a.1 .1.total_cmp(&b.1 .1))
        else {
            continue;
        };
        let mut d = pts[k].0;
        if k > 0 && k + 1 < pts.len() {
            let (x0, y0) = pts[k - 1];
            let (x1, y1) = pts[k];
            let (x2, y2) = pts[k + 1];
            let den = (x0 - x1) * (x0 - x2) * (x1 - x2);
            let a = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1)) / den;
            let b = (x2 * x2 * (y0 - y1) + x1 * x1 * (y2 - y0) + x0 * x0 * (y1 - y2)) / den;
            if a < 0.0 {
                d = (-b / (2.0 * a)).clamp(x0, x2);
            }
        }
        best.push((nu, d));
    }
    if best.len() >= 2 {
        let n = best.len() as f64;
        let mx = best.iter().map(|p| p.0).sum::<f64>() / n;
        let my = best.iter().map(|p| p.1).sum::<f64>() / n;
        let sxy: f64 = best.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let sxx: f64 = best.iter().map(|p| (p.0 - mx).powi(2)).sum();
        let gain = if sxx > 0.0 { sxy / sxx } else { nominal_gain };
        (my - gain * mx, gain, best)
    } else {
        let (nu, d) = best.first().copied().unwrap_or((0.0, 0.0));
        (d - nominal_gain * nu, nominal_gain, best)
    }
}

/// The fit's starting point: coarse system parameters, the frames in use (and those excluded,
/// with the reason) and the parameter scales.
pub struct Start {
    pub sys0: SystemParams,
    /// The object-space defocus scale at the start (1: the nominal objective).
    pub defocus_scale0: f64,
    pub active: Vec<usize>,
    pub excluded: Vec<(String, String)>,
    pub(crate) sys_scale: Vec<f64>,
    /// The cost of the active frames at the start (the problem's `p = 0`), from the sampling
    /// guard's forward passes, when known.
    pub(crate) cost0: Option<f64>,
}

impl Start {
    /// The cost (`chi^2 / 2`) of the active frames at this start, when it was computed with it
    /// (by [`start`] and [`start_at`], from the sampling guard's forward passes).
    pub fn cost(&self) -> Option<f64> {
        self.cost0
    }
}

/// Compute the starting point of a fit (see the module docs, step 2).
pub fn start(stack: &PreparedStack, opts: &FitOptions) -> Result<Start, FitError> {
    let optics = stack.manifest.optics_config();
    let nominal_gain = stack
        .manifest
        .optics
        .focus_gain_d_per_cpx
        .unwrap_or(optics.nominal_focus_gain_d_per_cpx());
    let (off0, gain0) = match opts.start {
        StartKind::Coarse => {
            let (o, g, _) = coarse_start(stack, nominal_gain);
            (o, g)
        }
        StartKind::Nominal | StartKind::Global => (
            stack.manifest.optics.focus_offset_d.unwrap_or(0.0),
            nominal_gain,
        ),
    };
    let mut sys0 = SystemParams::nominal(&optics, off0, opts.noll.len());
    sys0.focus_gain_d_per_cpx = gain0;
    start_at(stack, opts, sys0)
}

/// The starting point at given system parameters: the frames the sampling can represent there
/// (the others excluded, with the reason) and the parameter scales.
pub fn start_at(
    stack: &PreparedStack,
    opts: &FitOptions,
    sys0: SystemParams,
) -> Result<Start, FitError> {
    let optics = stack.manifest.optics_config();
    let model = PupilPsf::new(
        optics,
        opts.sampling(stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &opts.noll,
    )?;
    // Exclude frames the sampling cannot represent at the start.
    let mut active = Vec::new();
    let mut excluded = Vec::new();
    // Each frame's cost there too, as `StackProblem::cost_of` sums it at `p = 0`.
    let guards: Vec<Result<f64, ModelError>> = stack
        .frames
        .par_iter()
        .map_init(Default::default, |ws, f| {
            let s = stack.sources0[f.source];
            let centre = [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64];
            let psf = model.forward(&sys0, &f.frame, centre, ws)?;
            Ok(psf
                .iter()
                .map(|p| f.flux0 * p + f.background0)
                .zip(&f.counts)
                .zip(&f.weights)
                .map(|((m, d), w)| 0.5 * w * (m - d).powi(2))
                .sum())
        })
        .collect();
    let mut cost0 = 0.0;
    for (i, (f, g)) in stack.frames.iter().zip(guards).enumerate() {
        match g {
            Ok(c) => {
                active.push(i);
                cost0 += c;
            }
            Err(e @ ModelError::Aliasing { .. }) => excluded.push((f.file.clone(), e.to_string())),
            Err(e) => return Err(e.into()),
        }
    }
    if active.len() < 2 {
        return Err(FitError::NotIdentifiable(format!(
            "only {} frame(s) can be modelled at pupil_n = {}; raise --pupil-n (excluded: {:?})",
            active.len(),
            opts.pupil_n,
            excluded
        )));
    }
    let sys_scale = system_scales(opts, &sys0);
    Ok(Start {
        sys0,
        defocus_scale0: 1.0,
        active,
        excluded,
        sys_scale,
        cost0: Some(cost0),
    })
}

/// The scales of the flat fit parameters at `sys0` (`theta = theta0 + scale p`): 10 % of
/// C0, the CP1 radius and the gain, 0.1 D in the offset, 0.01 rad, 0.05 waves, and 0.01 in the
/// object-space defocus scale.
pub(crate) fn system_scales(opts: &FitOptions, sys0: &SystemParams) -> Vec<f64> {
    let mut flat = sys0.to_vec();
    flat.push(1.0);
    fit_parameter_names(&opts.noll)
        .iter()
        .zip(&flat)
        .map(|(n, v)| packing::system_scale(n, *v))
        .collect()
}

/// The least-squares problem at `start` with the system parameters `free` fitted.
pub fn build_problem(
    stack: &PreparedStack,
    opts: &FitOptions,
    start: &Start,
    free: Vec<usize>,
) -> Result<StackProblem, FitError> {
    let optics = stack.manifest.optics_config();
    let mut sys_flat = start.sys0.to_vec();
    sys_flat.push(start.defocus_scale0);
    let mut theta0 = packing::gather(&sys_flat, &free);
    let mut scale = packing::gather(&start.sys_scale, &free);
    for s in &stack.sources0 {
        packing::push_position(&mut theta0, &mut scale, s);
    }
    for &a in &start.active {
        let f: &PreparedFrame = &stack.frames[a];
        packing::push_level(
            &mut theta0,
            &mut scale,
            f.flux0,
            f.background0,
            stack.read_noise_adu,
        );
    }
    Ok(StackProblem {
        model: PupilPsf::new(
            optics,
            opts.sampling(stack.crop),
            Spectrum::mono(optics.wavelength_m),
            &opts.noll,
        )?,
        stack: stack.clone(),
        free,
        sys0: start.sys0.clone(),
        defocus_scale0: start.defocus_scale0,
        theta0,
        scale,
        active: start.active.clone(),
    })
}

/// The problem at the fit's start with every system parameter and the object-space defocus
/// scale free (for tests and tools).
pub fn stack_problem_at_start(
    stack: &PreparedStack,
    opts: &FitOptions,
) -> Result<StackProblem, FitError> {
    let st = start(stack, opts)?;
    build_problem(
        stack,
        opts,
        &st,
        (0..=N_SYSTEM_SCALARS + opts.noll.len()).collect(),
    )
}
