//! `svaf-calib fit DIR` for `kind = "dot_grid"`: the dot-grid calibration with field terms.

use super::fit::{parse_noll, FitArgs};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::sync::Arc;
use svaf_calib::calibration::Estimate;
use svaf_calib::fit::dotgrid::{cramer_rao_grid, fit_dot_grid, prepare_dot_grid, DotGridOptions};
use svaf_calib::fit::field::{FieldModel, Seidel};
use svaf_calib::simulate::Truth;
use svaf_model::SystemParams;

/// Options from the command line (`--zernike auto` = static Noll 5-11).
pub fn options(args: &FitArgs) -> Result<DotGridOptions> {
    let z = args.model.zernike.trim();
    Ok(DotGridOptions {
        pupil_n: args.grid_pupil_n,
        fft_factor: args.grid_fft_factor,
        crop: args.grid_crop,
        noll: if z == "auto" {
            (5..=11).collect()
        } else {
            parse_noll(z)?
        },
        field: !args.no_field,
        max_iters: args.max_iters,
        quality_limits: svaf_calib::fit::quality::QualityLimits {
            max_chi2_dof: super::fit::max_chi2_dof(args.max_chi2_dof)?,
            ..Default::default()
        },
        ..Default::default()
    })
}

/// The dot-grid fit's field map, beside `calib.json` and the residual sheet.
pub const FIELD_MAP: &str = "field_map.png";

pub fn run(args: &FitArgs, staged: svaf_calib::publish::Outputs) -> Result<()> {
    if args.solver != "lm" {
        anyhow::bail!(
            "--solver {}: dot grids are fitted with `lm` only (Levenberg-Marquardt)",
            args.solver
        );
    }
    let calib_path = args.out.join(super::fit::OUTPUTS[0]);
    let map_path = args.out.join(FIELD_MAP);
    let opts = options(args)?;
    if opts.field {
        svaf_calib::io::check_writable(&map_path, args.force)?;
    }
    let grid = prepare_dot_grid(&args.dir, &opts)
        .with_context(|| format!("preparing {}", args.dir.display()))?;
    println!(
        "{}: dot grid, {} frames, {} dots ({} observations), ROI {}x{}, read noise {:.2} ADU",
        args.dir.display(),
        grid.frames.len(),
        grid.dots.len(),
        grid.obs.len(),
        grid.crop,
        grid.crop,
        grid.read_noise_adu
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
    let res = fit_dot_grid(grid.clone(), &opts, progress)?;
    bar.finish_and_clear();
    let truth = match &args.truth {
        Some(p) => {
            let t = Truth::load(p)?;
            let (sys, noll) = t.system()?;
            let field = t.field.clone().unwrap_or_default().coefs();
            Some((sys, noll, field))
        }
        None => None,
    };
    let crb = match &truth {
        Some((s, noll, f)) => Some(cramer_rao_grid(&opts, &res, s, noll, f)?),
        None => None,
    };
    println!(
        "{} after {} iterations ({}), {:.2} s; chi2/dof = {:.3}",
        res.calibration.model, res.iterations, res.termination, res.seconds, res.chi2_dof
    );
    for (o, why) in &res.excluded {
        println!("  excluded {o}: {why}");
    }
    for (n, why) in &res.not_identifiable {
        println!("  {n}: not identifiable ({why})");
    }
    println!(
        "{:>22} {:>14} {:>12} {:>14} {:>9} {:>12}",
        "parameter", "value", "sigma", "truth", "err/sigma", "CRB"
    );
    let model_noll = opts.model_noll();
    let sys_names = SystemParams::names(&model_noll);
    let fnames = Seidel.names();
    let n_show = res.free_sys.len() + res.free_field.len();
    for k in 0..n_show {
        let name = &res.names[k];
        let tv = truth.as_ref().map(|(s, noll, f)| {
            if let Some(t) = name.strip_prefix("field.") {
                f[fnames.iter().position(|n| *n == t).unwrap()]
            } else {
                let i = sys_names.iter().position(|n| n == name).unwrap();
                if i < 5 {
                    s.to_vec()[i]
                } else {
                    let j = model_noll[i - 5];
                    noll.iter()
                        .position(|x| *x == j)
                        .map(|p| s.zernike_waves[p])
                        .unwrap_or(0.0)
                }
            }
        });
        let (ts, es) = match tv {
            Some(tv) => (
                format!("{tv:.6e}"),
                format!("{:+.2}", (res.values[k] - tv) / res.sigma[k]),
            ),
            None => (String::new(), String::new()),
        };
        let cs = crb
            .as_ref()
            .map(|c| format!("{:.3e}", c[k]))
            .unwrap_or_default();
        println!(
            "{:>22} {:>14.6e} {:>12.3e} {:>14} {:>9} {:>12}",
            name, res.values[k], res.sigma[k], ts, es, cs
        );
    }
    if let Some(Estimate::Value { value, sigma }) =
        res.calibration.field_terms.field_curvature_d_per_px2
    {
        let r = res.calibration.field_terms.field_radius_px.unwrap_or(1.0);
        println!(
            "field curvature: {value:.3e} +- {sigma:.1e} D/px^2 ({:+.4} D at the corner, {r:.1} px from the centre)",
            value * r * r
        );
    }
    if let (Some(o), Some(g)) = (
        res.calibration.parameters.focus_offset_d.value(),
        res.calibration.parameters.focus_gain_d_per_cpx.value(),
    ) {
        println!("ramp-to-dioptre map at the field centre: D = {o:.4} + {g:.4} * nu");
    }
    let tiles = crate::figures::grid_tiles(&res.grid, &opts, &res)?;
    let title = format!(
        "{}: the centre and edge dots, sharpest, middle and most blurred",
        args.dir.display()
    );
    let pages = crate::figures::sheet::render(&title, &tiles)?;
    let mut extra = Vec::new();
    if opts.field {
        let map = crate::figures::field_map::render(&res.grid, &opts, &res)?;
        extra.push((map_path, map));
    }
    let mut cal = res.calibration.clone();
    if let Some(c) = &crb {
        cal.fit["cramer_rao_sigma"] = serde_json::json!(c[..n_show].to_vec());
    }
    let written = super::fit::publish(staged, args, &cal, pages, extra)?;
    println!("wrote {}", crate::figures::describe_pages(&written));
    super::fit::judge(&res.quality, &calib_path, args.accept_poor_fit)
}
