//! `svaf-calib fit DIR` for `kind = "dot_grid"`: the dot-grid calibration with field terms.

use super::fit::{parse_noll, FitArgs};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::sync::Arc;
use svaf_calib::calibration::Estimate;
use svaf_calib::fit::dotgrid::{
    cramer_rao_grid, fit_dot_grid, prepare_dot_grid, DotGridOptions, DotGridResult, GridProblem,
    PreparedGrid,
};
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

pub fn run(args: &FitArgs, staged: svaf_calib::publish::Outputs) -> Result<()> {
    if args.solver != "lm" {
        anyhow::bail!(
            "--solver {}: dot grids are fitted with `lm` only (Levenberg-Marquardt)",
            args.solver
        );
    }
    let calib_path = args.out.join(super::fit::OUTPUTS[0]);
    let fig_path = args.out.join(super::fit::OUTPUTS[1]);
    let opts = options(args)?;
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
    let figure = residual_figure(&res.grid, &opts, &res)?;
    let mut cal = res.calibration.clone();
    if let Some(c) = &crb {
        cal.fit["cramer_rao_sigma"] = serde_json::json!(c[..n_show].to_vec());
    }
    super::fit::publish(staged, args, &cal, figure)?;
    println!("wrote {} and {}", calib_path.display(), fig_path.display());
    super::fit::judge(&res.quality, &calib_path, args.accept_poor_fit)
}

/// measured | model | residual for the sharpest, a middle and the most blurred observation of
/// the dot nearest the field centre and of the dot farthest from it, as PNG bytes.
fn residual_figure(
    grid: &PreparedGrid,
    opts: &DotGridOptions,
    res: &DotGridResult,
) -> Result<Vec<u8>> {
    let problem = GridProblem::new(
        grid.clone(),
        opts,
        res.unpacked.sys.clone(),
        res.unpacked.field.clone(),
        Vec::new(),
        Vec::new(),
    )?;
    let mut u = res.unpacked.clone();
    u.field = res.unpacked.field.clone();
    let ff = grid.field_frame;
    let r2 = |d: usize| {
        let h = ff.h(res.unpacked.dots[d]);
        h[0] * h[0] + h[1] * h[1]
    };
    let nd = grid.dots.len();
    let centre = (0..nd).min_by(|a, b| r2(*a).total_cmp(&r2(*b))).unwrap();
    let edge = (0..nd).max_by(|a, b| r2(*a).total_cmp(&r2(*b))).unwrap();
    let mut picks = Vec::new();
    for d in [centre, edge] {
        let mut os: Vec<usize> = (0..grid.obs.len())
            .filter(|&o| grid.obs[o].dot == d)
            .collect();
        os.sort_by(|a, b| grid.obs[*b].sharpness.total_cmp(&grid.obs[*a].sharpness));
        for k in [0, os.len() / 2, os.len() - 1] {
            picks.push(os[k]);
        }
    }
    let n = grid.crop;
    let gap = 4;
    let w = 3 * n + 2 * gap;
    let h = picks.len() * n + (picks.len() - 1) * gap;
    let mut img = image::GrayImage::from_pixel(w as u32, h as u32, image::Luma([255]));
    for (row, &o) in picks.iter().enumerate() {
        let ob = &grid.obs[o];
        let m = problem.model_obs(&u, o)?;
        let peak = ob.counts.iter().cloned().fold(1e-9, f64::max);
        for r in 0..n {
            for c in 0..n {
                let i = r * n + c;
                let y = (row * (n + gap) + r) as u32;
                let v = |x: f64| (x / peak * 255.0).clamp(0.0, 255.0) as u8;
                img.put_pixel(c as u32, y, image::Luma([v(ob.counts[i])]));
                img.put_pixel((n + gap + c) as u32, y, image::Luma([v(m[i])]));
                let resid =
                    ((ob.counts[i] - m[i]) / (0.2 * peak) * 127.5 + 127.5).clamp(0.0, 255.0) as u8;
                img.put_pixel((2 * (n + gap) + c) as u32, y, image::Luma([resid]));
            }
        }
    }
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, image::ImageFormat::Png)
        .context("encoding the residual figure")?;
    Ok(buf.into_inner())
}
