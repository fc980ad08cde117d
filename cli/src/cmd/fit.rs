//! `svaf-calib fit`: calibrate the model from a measured PSF stack (dot grids: `fit_dotgrid`).

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::sync::Arc;
use svaf_calib::calibration::Estimate;
use svaf_calib::fit::ladder::{
    default_ladder, fit_geometric, fit_ladder, holdout_ladder, GeometricFit, RungFit,
};
use svaf_calib::fit::{
    cramer_rao_scaled, fit_stack, prepare, FitOptions, FitResult, PreparedStack,
};
use svaf_calib::simulate::Truth;
use svaf_model::SystemParams;

#[derive(Args, Debug)]
pub struct FitArgs {
    /// Measurement folder with manifest.toml.
    pub dir: PathBuf,
    /// Output folder (calib.json, residuals.png).
    #[arg(long, default_value = "calib")]
    pub out: PathBuf,
    #[command(flatten)]
    pub model: FitModelArgs,
    /// Iteration limit.
    #[arg(long, default_value_t = 60)]
    pub max_iters: u64,
    /// Solver: `lm` (Levenberg-Marquardt, forward-mode Jacobian), `lbfgs` (argmin's L-BFGS on
    /// the adjoint gradient), `nlopt-lbfgs` (NLopt's L-BFGS on the same gradient) or
    /// `nlopt-bobyqa` (NLopt's derivative-free BOBYQA on the variable-projection cost).
    #[arg(long, default_value = "lm")]
    pub solver: String,
    /// Start: `coarse` (focus map from the data's sharpness, the rest nominal), `nominal` (the
    /// manifest's nominal values only) or `global` (nominal, then NLopt's MLSL over C0, focus
    /// offset and gain).
    #[arg(long, default_value = "coarse")]
    pub start: String,
    /// Evaluation budget of the global start and of BOBYQA.
    #[arg(long, default_value_t = 3000)]
    pub max_evals: u32,
    /// With `--zernike auto`: validate the ladder on held-out frames, this many folds (each
    /// rung refitted on the other folds, warm-started, and scored on the fold it did not see);
    /// 0 = BIC only.
    #[arg(long, default_value_t = 0)]
    pub holdout_folds: usize,
    /// Known truth (a simulator's truth.toml): also print errors and the Cramer-Rao bound.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
    /// chi2/dof above which the fit is judged `model_inadequate` (a correct model fits near 1).
    #[arg(long, default_value_t = svaf_calib::fit::quality::DEFAULT_MAX_CHI2_DOF)]
    pub max_chi2_dof: f64,
    /// Hold the object-space defocus scale at 1 (the manifest's objective focal length taken as
    /// exact). By default it is fitted whenever the stack spans at least 3 object depths.
    #[arg(long)]
    pub hold_object_defocus_scale: bool,
    /// Exit 0 even when the fit fails its quality checks (`fit.quality` still says so, and the
    /// later commands still refuse the calibration without their own `--accept-poor-fit`).
    #[arg(long)]
    pub accept_poor_fit: bool,
    /// Dot grids: ROI size per dot, pixels.
    #[arg(long, default_value_t = 48)]
    pub grid_crop: usize,
    /// Dot grids: pupil samples of the model.
    #[arg(long, default_value_t = 96)]
    pub grid_pupil_n: usize,
    /// Dot grids: DFT length as a multiple of the pupil samples (2 misfits the coma of the
    /// shipped sample by up to 9 sigma; see calib/src/fit/dotgrid.rs).
    #[arg(long, default_value_t = 4)]
    pub grid_fft_factor: usize,
    /// Dot grids: fit no field terms (static aberrations only).
    #[arg(long)]
    pub no_field: bool,
}

/// The fitted model: Zernike terms and sampling (shared by `fit` and `fit-study`).
#[derive(Args, Debug, Clone)]
pub struct FitModelArgs {
    /// Zernike terms to fit: `auto` (fit the model ladder none / 5-8 / 5-11 / 5-22 and keep the
    /// lowest BIC), or Noll indices, comma-separated or a range `A-B` (`none` for none).
    #[arg(long, default_value = "auto")]
    pub zernike: String,
    /// Pupil samples of the model (DFT twice that).
    #[arg(long, default_value_t = 128)]
    pub pupil_n: usize,
    /// Crop size in pixels.
    #[arg(long, default_value_t = 64)]
    pub crop: usize,
    /// DFT length as a multiple of the pupil samples (2 = the intensity's Nyquist rate). The
    /// default 3 fits data rendered at 8x without bias (docs/calibration.md); 2 is about 1.8x
    /// faster and biases the focus gain and coma by up to 2 sigma.
    #[arg(long, default_value_t = 3)]
    pub fft_factor: usize,
}

impl FitModelArgs {
    /// Fit options with `max_iters` iterations.
    pub fn options(&self, max_iters: u64) -> Result<FitOptions> {
        Ok(FitOptions {
            pupil_n: self.pupil_n,
            crop: self.crop,
            noll: parse_noll(&self.zernike)?,
            max_iters,
            fft_factor: self.fft_factor,
            ..Default::default()
        })
    }
}

/// Parse `5-11` or `5,7,11`.
pub fn parse_noll(s: &str) -> Result<Vec<usize>> {
    if s.trim().is_empty() || s.trim() == "none" {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for tok in s.split(',') {
        if let Some((a, b)) = tok.split_once('-') {
            let (a, b): (usize, usize) = (
                a.trim().parse().context("--zernike range start")?,
                b.trim().parse().context("--zernike range end")?,
            );
            out.extend(a..=b);
        } else {
            out.push(
                tok.trim()
                    .parse()
                    .with_context(|| format!("--zernike: `{tok}` is not a Noll index"))?,
            );
        }
    }
    Ok(out)
}

pub fn run(args: FitArgs) -> Result<()> {
    if let Ok(m) = svaf_calib::manifest::Manifest::load(&args.dir) {
        if m.kind == svaf_calib::manifest::Kind::DotGrid {
            return super::fit_dotgrid::run(&args);
        }
    }
    let solver = match args.solver.as_str() {
        "lm" => svaf_calib::fit::SolverKind::LevenbergMarquardt,
        "lbfgs" => svaf_calib::fit::SolverKind::Lbfgs,
        "nlopt-lbfgs" => svaf_calib::fit::SolverKind::NloptLbfgs,
        "nlopt-bobyqa" => svaf_calib::fit::SolverKind::NloptBobyqa,
        other => anyhow::bail!(
            "--solver: `{other}` is not available; expected `lm`, `lbfgs`, `nlopt-lbfgs` or `nlopt-bobyqa`"
        ),
    };
    let start = match args.start.as_str() {
        "coarse" => svaf_calib::fit::StartKind::Coarse,
        "nominal" => svaf_calib::fit::StartKind::Nominal,
        "global" => svaf_calib::fit::StartKind::Global,
        other => anyhow::bail!(
            "--start: `{other}` is not available; expected `coarse`, `nominal` or `global`"
        ),
    };
    let calib_path = args.out.join("calib.json");
    let fig_path = args.out.join("residuals.png");
    svaf_calib::io::check_writable(&calib_path, args.force)?;
    svaf_calib::io::check_writable(&fig_path, args.force)?;
    let auto = args.model.zernike.trim() == "auto";
    let mut opts = if auto {
        FitOptions {
            pupil_n: args.model.pupil_n,
            crop: args.model.crop,
            noll: Vec::new(),
            max_iters: args.max_iters,
            fft_factor: args.model.fft_factor,
            ..Default::default()
        }
    } else {
        args.model.options(args.max_iters)?
    };
    opts.solver = solver;
    opts.start = start;
    opts.max_evals = args.max_evals;
    opts.quality_limits.max_chi2_dof = max_chi2_dof(args.max_chi2_dof)?;
    opts.fit_object_defocus_scale = !args.hold_object_defocus_scale;
    let stack =
        prepare(&args.dir, &opts).with_context(|| format!("preparing {}", args.dir.display()))?;
    println!(
        "{}: {} frames, {} source(s), crop {}x{}, read noise {:.2} ADU",
        args.dir.display(),
        stack.frames.len(),
        stack.n_sources,
        stack.crop,
        stack.crop,
        stack.read_noise_adu
    );
    let bar = ProgressBar::new(args.max_iters);
    bar.set_style(
        ProgressStyle::with_template("fit {bar:30} {pos}/{len} iterations  cost {msg}").unwrap(),
    );
    let b2 = bar.clone();
    let progress: svaf_calib::fit::Progress = Arc::new(move |it, cost| {
        b2.set_position(it);
        b2.set_message(format!("{cost:.6e}"));
    });
    let mut selection = serde_json::Value::Null;
    let res = if auto {
        let (res, sel) = fit_auto(&args, &stack, &mut opts, progress, &bar)?;
        selection = sel;
        res
    } else {
        let r = fit_stack(stack.clone(), &opts, progress)?;
        bar.finish_and_clear();
        r
    };
    let truth_file = args.truth.as_deref().map(Truth::load).transpose()?;
    let truth_scale = truth_file
        .as_ref()
        .map_or(1.0, |t| t.object_defocus_scale());
    let truth = truth_file.as_ref().map(|t| t.system()).transpose()?;
    let crb = crb_at_truth(&stack, &opts, &res, truth.as_ref(), truth_scale)?;
    print_fit(
        &args,
        &res,
        &opts,
        truth.as_ref(),
        crb.as_deref(),
        truth_scale,
    );
    // Residual contact sheet: measured | model | residual (σ) for every frame used.
    let tiles = crate::figures::stack_tiles(&stack, &res, &opts)?;
    let title = format!(
        "{}: {} of {} frames, χ²/dof {:.3}",
        args.dir.display(),
        tiles.len(),
        stack.frames.len(),
        res.chi2_dof
    );
    let pages = crate::figures::sheet::render(&title, &tiles)?;
    let fig_paths = crate::figures::write_pages(&fig_path, &pages, args.force)?;
    let mut cal = res.calibration.clone();
    if !selection.is_null() {
        cal.fit["model_selection"] = selection;
    }
    if let Some(c) = &crb {
        cal.fit["cramer_rao_sigma"] = serde_json::json!(c);
    }
    svaf_calib::io::write_json(&calib_path, &cal, args.force)?;
    let mut written = vec![calib_path.clone()];
    written.extend(fig_paths);
    println!("wrote {}", crate::figures::describe_pages(&written));
    judge(&res.quality, &calib_path, args.accept_poor_fit)
}

/// `--zernike auto`: fit the geometric model and the model ladder, print the ladder table (and
/// the held-out table with `--holdout-folds`), set `opts.noll` to the chosen rung's terms and
/// return its fit with the `model_selection` record for calib.json.
fn fit_auto(
    args: &FitArgs,
    stack: &PreparedStack,
    opts: &mut FitOptions,
    progress: svaf_calib::fit::Progress,
    bar: &ProgressBar,
) -> Result<(FitResult, serde_json::Value)> {
    let rungs = default_ladder();
    let geo = fit_geometric(stack, opts, progress.clone())?;
    let (fits, best) = fit_ladder(stack, opts, &rungs, progress)?;
    bar.finish_and_clear();
    print_ladder(&geo, &fits, best);
    let holdout = if args.holdout_folds > 0 {
        holdout_report(stack, opts, &fits, best, args.holdout_folds)?
    } else {
        serde_json::Value::Null
    };
    let mut selection = serde_json::json!({
        "criterion": "BIC = chi2 + k ln N",
        "chosen": fits[best].rung.name,
        "geometric": {
            "model": "geometric", "k": geo.n_params, "n_pixels": geo.n_pixels,
            "chi2": geo.chi2, "chi2_per_dof": geo.chi2_dof, "bic": geo.bic,
            "delta_bic": geo.bic - fits[best].bic, "seconds": geo.seconds,
            "evaluations": geo.evaluations,
            "parameters": geo.names.iter().zip(&geo.values).map(|(n, v)| (n.clone(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
        },
        "rungs": fits.iter().map(|f| serde_json::json!({
            "model": f.rung.name, "noll": f.rung.noll, "k": f.n_params, "n_pixels": f.n_pixels,
            "chi2": f.chi2, "chi2_per_dof": f.result.chi2_dof, "bic": f.bic,
            "delta_bic": f.bic - fits[best].bic, "seconds": f.result.seconds,
        })).collect::<Vec<_>>(),
    });
    if !holdout.is_null() {
        selection["holdout"] = holdout;
    }
    opts.noll = fits[best].rung.noll.clone();
    let res = fits.into_iter().nth(best).expect("chosen rung").result;
    Ok((res, selection))
}

/// Print the model ladder: the geometric model, then each pupil rung, BIC against the chosen.
fn print_ladder(geo: &GeometricFit, fits: &[RungFit], best: usize) {
    println!(
        "model ladder (BIC = chi2 + k ln N; lowest wins, delta above 10 is very strong evidence):"
    );
    println!(
        "{:>10} {:>6} {:>14} {:>10} {:>14} {:>12} {:>8}",
        "model", "k", "chi2", "chi2/dof", "BIC", "delta BIC", "time s"
    );
    println!(
        "{:>10} {:>6} {:>14.1} {:>10.3} {:>14.1} {:>12.1} {:>8.2}{}",
        "geometric",
        geo.n_params,
        geo.chi2,
        geo.chi2_dof,
        geo.bic,
        geo.bic - fits[best].bic,
        geo.seconds,
        if geo.bic < fits[best].bic {
            "  <- lowest BIC: rays suffice here; calib.json holds the best pupil rung"
        } else {
            ""
        }
    );
    for (i, f) in fits.iter().enumerate() {
        println!(
            "{:>10} {:>6} {:>14.1} {:>10.3} {:>14.1} {:>12.1} {:>8.2}{}",
            f.rung.name,
            f.n_params,
            f.chi2,
            f.result.chi2_dof,
            f.bic,
            f.bic - fits[best].bic,
            f.result.seconds,
            if i == best { "  <- chosen" } else { "" }
        );
    }
}

/// Validate the fitted ladder on `folds` held-out folds: print the held-out table and how its
/// choice compares with BIC's (`best`), and return the `holdout` record.
fn holdout_report(
    stack: &PreparedStack,
    opts: &FitOptions,
    fits: &[RungFit],
    best: usize,
    folds: usize,
) -> Result<serde_json::Value> {
    let hb = ProgressBar::new(fits.len() as u64);
    hb.set_style(
        ProgressStyle::with_template("held-out refits {bar:30} {pos}/{len} rungs").unwrap(),
    );
    let h = holdout_ladder(stack, opts, fits, folds, &|r| hb.set_position(r as u64))?;
    hb.finish_and_clear();
    println!(
        "held-out frames ({} folds; each rung refitted without a fold, then predicting it; \
         delta against the lowest, +- its standard error over frames):",
        h.folds
    );
    println!(
        "{:>10} {:>8} {:>14} {:>10} {:>22} {:>8}",
        "model", "frames", "held-out chi2", "chi2/dof", "delta chi2", "time s"
    );
    for (i, (f, r)) in fits.iter().zip(&h.rungs).enumerate() {
        let (d, se) = h.delta_vs_best[i];
        println!(
            "{:>10} {:>8} {:>14.1} {:>10.4} {:>22} {:>8.2}{}",
            f.rung.name,
            r.n_frames,
            r.chi2,
            r.chi2_dof,
            format!("{d:+.1} +- {se:.1}"),
            r.seconds,
            if i == h.best { "  <- lowest" } else { "" }
        );
    }
    let agrees = h.best == best;
    println!(
        "held-out choice: {}; BIC choice: {} ({})",
        fits[h.best].rung.name,
        fits[best].rung.name,
        if agrees {
            "they agree".to_string()
        } else if h.supports(best, 2.0) {
            "BIC's choice is within 2 standard errors of the held-out lowest".to_string()
        } else {
            "they disagree beyond 2 standard errors; calib.json keeps BIC's choice".to_string()
        }
    );
    Ok(serde_json::json!({
        "folds": h.folds,
        "assignment": "per source, frames sorted by (ramp, depth), frame r in fold r mod folds",
        "refit": "Levenberg-Marquardt on the other folds, warm-started from the rung's full fit; held-out frames' amplitude and background by weighted least squares",
        "chosen": fits[h.best].rung.name,
        "agrees_with_bic": agrees,
        "bic_choice_within_2se": h.supports(best, 2.0),
        "rungs": fits.iter().zip(&h.rungs).zip(&h.delta_vs_best).map(|((f, r), (d, se))| serde_json::json!({
            "model": f.rung.name, "frames": r.n_frames, "n_pixels": r.n_pixels,
            "chi2": r.chi2, "chi2_per_dof": r.chi2_dof,
            "delta_chi2_vs_lowest": d, "delta_chi2_se": se,
            "iterations": r.iterations, "seconds": r.seconds,
        })).collect::<Vec<_>>(),
    }))
}

/// The Cramer-Rao bound at the known truth (`None` without one), the truth expressed on the
/// fitted Noll list.
fn crb_at_truth(
    stack: &PreparedStack,
    opts: &FitOptions,
    res: &FitResult,
    truth: Option<&(SystemParams, Vec<usize>)>,
    truth_scale: f64,
) -> Result<Option<Vec<f64>>> {
    Ok(match truth {
        Some((t, noll)) if *noll == opts.noll => {
            Some(cramer_rao_scaled(stack, opts, res, t, truth_scale)?)
        }
        Some((t, noll)) => {
            // Express the truth on the fitted Noll list (missing terms are zero).
            let mut tz = t.clone();
            tz.zernike_waves = opts
                .noll
                .iter()
                .map(|j| {
                    noll.iter()
                        .position(|k| k == j)
                        .map(|p| t.zernike_waves[p])
                        .unwrap_or(0.0)
                })
                .collect();
            Some(cramer_rao_scaled(stack, opts, res, &tz, truth_scale)?)
        }
        None => None,
    })
}

/// Print the fit summary, the exclusions and held parameters, the parameter table (with the
/// truth, error in sigmas and the Cramer-Rao bound when known) and the ramp-to-dioptre map.
fn print_fit(
    args: &FitArgs,
    res: &FitResult,
    opts: &FitOptions,
    truth: Option<&(SystemParams, Vec<usize>)>,
    crb: Option<&[f64]>,
    truth_scale: f64,
) {
    println!(
        "{} after {} iterations ({}), {:.2} s; chi2/dof = {:.3}; {} frames used",
        res.calibration.model,
        res.iterations,
        res.termination,
        res.seconds,
        res.chi2_dof,
        res.calibration.fit["frames_used"]
    );
    for (f, why) in &res.excluded {
        println!("  excluded {f}: {why}");
    }
    for n in &res.not_identifiable {
        if n == svaf_calib::fit::OBJECT_DEFOCUS_SCALE && args.hold_object_defocus_scale {
            println!("  {n}: held at 1 (--hold-object-defocus-scale)");
        } else {
            println!("  {n}: not identifiable from these data (held at its nominal value)");
        }
    }
    println!(
        "{:>22} {:>14} {:>12} {:>14} {:>9} {:>12}",
        "parameter", "value", "sigma", "truth", "err/sigma", "CRB"
    );
    let sys_names = svaf_calib::fit::fit_parameter_names(&opts.noll);
    for (k, name) in res.names.iter().enumerate() {
        let Some(i) = sys_names.iter().position(|n| n == name) else {
            continue;
        };
        let (tv, es, cr) = match (truth, crb) {
            (Some((t, noll)), Some(c)) => {
                let flat = t.to_vec();
                let tv = if name == svaf_calib::fit::OBJECT_DEFOCUS_SCALE {
                    truth_scale
                } else if i < 5 {
                    flat[i]
                } else {
                    let j = opts.noll[i - 5];
                    noll.iter()
                        .position(|x| *x == j)
                        .map(|p| t.zernike_waves[p])
                        .unwrap_or(0.0)
                };
                (
                    format!("{tv:.6e}"),
                    format!("{:+.2}", (res.values[k] - tv) / res.sigma[k]),
                    format!("{:.3e}", c[k]),
                )
            }
            _ => (String::new(), String::new(), String::new()),
        };
        println!(
            "{:>22} {:>14.6e} {:>12.3e} {:>14} {:>9} {:>12}",
            name, res.values[k], res.sigma[k], tv, es, cr
        );
    }
    if let Estimate::Value { value, sigma } = res.calibration.parameters.focus_gain_d_per_cpx {
        println!(
            "ramp-to-dioptre map: D = {:.4} + {value:.4} * nu  (gain sigma {sigma:.2e})",
            res.calibration.focus_d(0.0).unwrap_or(f64::NAN)
        );
    }
}

/// `--max-chi2-dof`, checked: a finite number of at least 1.
pub fn max_chi2_dof(v: f64) -> Result<f64> {
    if !(v.is_finite() && v >= 1.0) {
        anyhow::bail!("--max-chi2-dof: expected a finite number >= 1, got {v}");
    }
    Ok(v)
}

/// Print the verdict; an error (non-zero exit) when it is not `ok` unless `accept`.
pub fn judge(
    q: &svaf_calib::fit::quality::QualityReport,
    calib_path: &std::path::Path,
    accept: bool,
) -> Result<()> {
    if q.sigma_inflation > 1.0 {
        println!(
            "sigma inflated by sqrt(chi2/dof) = {:.3} (fit.sigma_inflation)",
            q.sigma_inflation
        );
    }
    if q.is_ok() {
        println!(
            "fit quality: ok (chi2/dof {:.3} <= {})",
            q.chi2_dof, q.max_chi2_dof
        );
        return Ok(());
    }
    println!("fit quality: {}", q.quality);
    for f in &q.failures {
        println!("  {}: {}", f.check, f.detail);
        println!("    try: {}", f.hint);
    }
    if accept {
        println!(
            "accepted with --accept-poor-fit; lut, pattern and autofocus refuse {} unless given \
             --accept-poor-fit too",
            calib_path.display()
        );
        return Ok(());
    }
    anyhow::bail!(
        "{}: the fit failed its quality checks (fit.quality = \"{}\"); the file is written for \
         inspection, and --accept-poor-fit accepts it",
        calib_path.display(),
        q.quality
    )
}
