//! `--sections dotgrid-study`: dot-grid accuracy over many seeds. Simulates a 3x3 grid per seed
//! (the small grid of `calib/tests/fit_dotgrid.rs`), fits it with each noise model, and writes
//! `dotgrid_study.txt`: per noise model and parameter, the share within 2 sigma of the truth,
//! the mean and spread of err/sigma, the scatter of the estimates over seeds against the mean
//! reported sigma (`std(err) / mean sigma`, with its standard error `1 / sqrt(2 (n - 1))`
//! relative: above 1 beyond that, the sigma is under-estimated) and sigma / Cramer-Rao bound.
//! The committed runs are `measurements/studies/dotgrid_study_*.txt`, each named after its
//! settings (`--dotgrid-seeds`, `--dotgrid-first-seed`, `--dotgrid-render-fft`,
//! `--dotgrid-fit-fft`, `--dotgrid-photons`, `--dotgrid-noise`).

use super::studies::{out, StudyArgs};
use super::{Ctx, StudyOut};
use anyhow::{anyhow, Context, Result};
use std::sync::Arc;
use svaf_calib::fit::dotgrid::{cramer_rao_grid, fit_dot_grid, prepare_dot_grid, DotGridOptions};
use svaf_calib::fit::field::{FieldModel, Seidel};
use svaf_calib::simulate::{simulate, Truth};
use svaf_model::SystemParams;

const TRUTH: &str = r#"
kind = "dot_grid"
[optics]
wavelength_nm = 530.0
relay_focal_mm = 85.0
objective_focal_mm = 40.0
c0_m2 = 0.019337
stop_radius_mm = 6.25
plate_aperture_radius_mm = 6.25
[camera]
pixel_pitch_um = 3.72
bit_depth = 16
[slm]
pixel_pitch_um = 3.74
[truth]
c0_m2 = 0.0199
focus_offset_d = 2.0
focus_gain_d_per_cpx = 11.6
plate_rotation_rad = 0.02
cp1_radius_m = 0.0061
zernike = { "5" = 0.03, "8" = 0.02 }
[field]
z4_h2 = 0.3
z5_2hxhy = 0.06
z6_hx2_hy2 = 0.08
z7_hy = 0.05
z8_hx = -0.04
[grid]
dots = [3, 3]
spacing_px = 48.0
jitter_px = 0.5
render_crop = 40
render_fft_factor = RENDER
[detector]
photons = PHOTONS
background_photons = 3.0
read_noise_e = 2.0
dark_offset_adu = 50.0
hot_pixels = 1
seed = SEED
[stack]
depths_d = [1.8, 1.93, 2.07, 2.2]
ramps_cpx = [-0.015, 0.0, 0.015]
image_size = 144
pupil_n = 64
"#;

/// Per parameter and seed: (err / sigma, sigma / CRB, err, sigma).
type Rows = Vec<(String, Vec<(f64, f64, f64, f64)>)>;

/// One noise model's results over the seeds.
#[derive(Default, Clone)]
struct Model {
    rows: Rows,
    secs: Vec<f64>,
    chi: Vec<f64>,
}

/// The truth of parameter `name` (a system scalar, a Zernike term or a field coefficient).
fn truth_value(
    name: &str,
    sys: &SystemParams,
    noll: &[usize],
    model_noll: &[usize],
    field: &[f64],
) -> Result<f64> {
    if let Some(t) = name.strip_prefix("field.") {
        let k = Seidel.names().iter().position(|x| *x == t);
        return k.map(|k| field[k]).context("field term");
    }
    let sn = SystemParams::names(model_noll);
    let i = sn
        .iter()
        .position(|x| x == name)
        .with_context(|| format!("parameter {name}"))?;
    Ok(if i < 5 {
        sys.to_vec()[i]
    } else {
        noll.iter()
            .position(|x| *x == model_noll[i - 5])
            .map(|p| sys.zernike_waves[p])
            .unwrap_or(0.0)
    })
}

/// Fit one simulated folder with one noise model and add its rows.
fn fit_one(
    dir: &std::path::Path,
    truth: &Truth,
    opts: &DotGridOptions,
    m: &mut Model,
) -> Result<()> {
    let grid = prepare_dot_grid(dir, opts)?;
    let res = fit_dot_grid(grid, opts, Arc::new(|_, _| {}))?;
    let (sys, noll) = truth.system()?;
    let field = truth.field.clone().context("the truth's field")?.coefs();
    let crb = cramer_rao_grid(opts, &res, &sys, &noll, &field)?;
    let mn = opts.model_noll();
    for k in 0..res.free_sys.len() + res.free_field.len() {
        let name = &res.names[k];
        let tv = truth_value(name, &sys, &noll, &mn, &field)?;
        let e = (
            (res.values[k] - tv) / res.sigma[k],
            res.sigma[k] / crb[k],
            res.values[k] - tv,
            res.sigma[k],
        );
        match m.rows.iter_mut().find(|r| r.0 == *name) {
            Some(r) => r.1.push(e),
            None => m.rows.push((name.clone(), vec![e])),
        }
    }
    m.secs.push(res.seconds);
    m.chi.push(res.chi2_dof);
    Ok(())
}

/// The table of one noise model.
fn table(o: &mut String, a: &StudyArgs, label: &str, m: &Model) {
    let (mut secs, mut chi) = (m.secs.clone(), m.chi.clone());
    secs.sort_by(|a, b| a.total_cmp(b));
    chi.sort_by(|a, b| a.total_cmp(b));
    let (seeds, first, photons) = (a.dotgrid_seeds, a.dotgrid_first_seed, a.dotgrid_photons);
    let (render, fit_fft) = (a.dotgrid_render_fft, a.dotgrid_fit_fft);
    out!(
        o,
        "{seeds} seeds from {first}, {photons:e} photons, render fft {render}x, fit fft {fit_fft}x, noise model {label}; median fit {:.2} s, median chi2/dof {:.3}",
        secs[secs.len() / 2],
        chi[chi.len() / 2]
    );
    out!(o, "| parameter | within 2 sigma | mean err/sigma | std err/sigma | std(err) / mean sigma | median sigma/CRB | max sigma/CRB |");
    out!(o, "| --- | --- | --- | --- | --- | --- | --- |");
    for (name, v) in &m.rows {
        let nv = v.len() as f64;
        let within = v.iter().filter(|e| e.0.abs() < 2.0).count() as f64 / nv;
        let mean = v.iter().map(|e| e.0).sum::<f64>() / nv;
        let sd = (v.iter().map(|e| (e.0 - mean).powi(2)).sum::<f64>()
            / (v.len().max(2) - 1) as f64)
            .sqrt();
        let mean_err = v.iter().map(|e| e.2).sum::<f64>() / nv;
        let sd_err =
            (v.iter().map(|e| (e.2 - mean_err).powi(2)).sum::<f64>() / (nv - 1.0).max(1.0)).sqrt();
        let mean_sigma = v.iter().map(|e| e.3).sum::<f64>() / nv;
        let scatter = sd_err / mean_sigma;
        let scatter_se = scatter / (2.0 * (nv - 1.0).max(1.0)).sqrt();
        let mut r: Vec<f64> = v.iter().map(|e| e.1).collect();
        r.sort_by(|a, b| a.total_cmp(b));
        out!(
            o,
            "| {name} | {:.0} % | {mean:+.2} | {sd:.2} | {scatter:.2} +- {scatter_se:.2} | {:.3} | {:.3} |",
            100.0 * within,
            r[r.len() / 2],
            r[r.len() - 1]
        );
    }
}

/// Run the study (see the module notes).
pub fn run(ctx: &Ctx) -> Result<StudyOut> {
    let mut a = ctx.studies.clone();
    if ctx.quick {
        a.dotgrid_seeds = a.dotgrid_seeds.min(1);
    }
    anyhow::ensure!(a.dotgrid_seeds >= 1, "--dotgrid-seeds: at least 1");
    let mut models = Vec::new();
    for label in &a.dotgrid_noise {
        let rounds: usize = label
            .trim_end_matches('i')
            .parse()
            .map_err(|_| anyhow!("--dotgrid-noise: expected N or Ni, got {label}"))?;
        let opts = DotGridOptions {
            pupil_n: 64,
            fft_factor: a.dotgrid_fit_fft,
            crop: 32,
            noll: vec![5, 6, 7, 8],
            max_iters: 30,
            reweight: rounds,
            correlated_dark: !label.ends_with('i'),
            ..Default::default()
        };
        models.push((label.clone(), opts, Model::default()));
    }
    let first = a.dotgrid_first_seed;
    for seed in first..first + a.dotgrid_seeds {
        ctx.progress(
            (seed - first) as f64 / a.dotgrid_seeds as f64,
            &format!("dotgrid-study: seed {seed}"),
        );
        let text = TRUTH
            .replace("SEED", &seed.to_string())
            .replace("RENDER", &a.dotgrid_render_fft.to_string())
            .replace("PHOTONS", &format!("{:?}", a.dotgrid_photons));
        let scratch = svaf_calib::publish::cleanup::ScratchDir::new("svaf-dgstudy")?;
        let dir = scratch.path().join(format!("seed{seed}"));
        let truth: Truth = toml::from_str(&text)?;
        let result = (|| -> Result<()> {
            simulate(&truth, &text, &dir, false)?;
            for (_, opts, m) in models.iter_mut() {
                fit_one(&dir, &truth, opts, m)?;
            }
            Ok(())
        })();
        drop(scratch);
        result.with_context(|| format!("dot grid seed {seed}"))?;
    }
    let mut o = String::new();
    for (label, _, m) in &models {
        table(&mut o, &a, label, m);
    }
    Ok(StudyOut {
        title: "Dot-grid accuracy over seeds".into(),
        intro: format!(
            "{} seeds from {}, {:e} photons, render FFT {}x, fit FFT {}x, noise models {}; \
             the committed runs are `measurements/studies/dotgrid_study_*.txt`.",
            a.dotgrid_seeds,
            a.dotgrid_first_seed,
            a.dotgrid_photons,
            a.dotgrid_render_fft,
            a.dotgrid_fit_fft,
            a.dotgrid_noise.join(", ")
        ),
        files: vec![("dotgrid_study.txt".into(), o.into_bytes())],
        seconds: 0.0,
    })
}
