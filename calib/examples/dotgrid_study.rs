//! Dot-grid accuracy study: simulate a 3x3 grid over many seeds, fit it, and report per
//! parameter the fraction within 2 sigma of the truth and sigma / Cramer-Rao bound.
//!
//! `cargo run --release -p svaf-calib --example dotgrid_study -- SEEDS RENDER_FFT FIT_FFT
//! [FIRST_SEED [PHOTONS [NOISE]]]` (defaults 20, 8, 6, 1, 1e5, 2: SEEDS seeds from FIRST_SEED
//! on, PHOTONS per dot and frame). NOISE is a comma list of noise models, each fitted to
//! every seed with its own table: a number of rounds of model-based weights
//! (`DotGridOptions::reweight`), with the suffix `i` to treat the shared dark frame's noise as
//! independent per frame (`correlated_dark = false`); `0i` is the fit before issue 3's fix, `2` the
//! default. The truth is
//! `calib/tests/fit_dotgrid.rs`'s small grid. Besides the fraction within 2 sigma it prints the
//! scatter of the estimates over seeds against the mean reported sigma (`std(err) / mean
//! sigma`, with its standard error `1 / sqrt(2 (n - 1))` relative): above 1 beyond that, the
//! sigma is under-estimated.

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

#[allow(clippy::needless_range_loop)]
fn main() {
    let a: Vec<String> = std::env::args().collect();
    let seeds: u64 = a.get(1).map(|s| s.parse().unwrap()).unwrap_or(20);
    let render: usize = a.get(2).map(|s| s.parse().unwrap()).unwrap_or(8);
    let fit_fft: usize = a.get(3).map(|s| s.parse().unwrap()).unwrap_or(6);
    let first: u64 = a.get(4).map(|s| s.parse().unwrap()).unwrap_or(1);
    let photons: f64 = a.get(5).map(|s| s.parse().unwrap()).unwrap_or(1e5);
    let noise: Vec<String> = a
        .get(6)
        .map(|s| s.split(',').map(|x| x.to_string()).collect())
        .unwrap_or(vec!["2".into()]);
    let base = DotGridOptions {
        pupil_n: 64,
        fft_factor: fit_fft,
        crop: 32,
        noll: vec![5, 6, 7, 8],
        max_iters: 30,
        ..Default::default()
    };
    // Per weighting, parameter and seed: (err / sigma, sigma / CRB, err, sigma).
    type Rows = Vec<(String, Vec<(f64, f64, f64, f64)>)>;
    let mut all_rows: Vec<Rows> = vec![Vec::new(); noise.len()];
    let mut all_secs = vec![Vec::new(); noise.len()];
    let mut all_chi = vec![Vec::new(); noise.len()];
    for seed in first..first + seeds {
        let text = TRUTH
            .replace("SEED", &seed.to_string())
            .replace("RENDER", &render.to_string())
            .replace("PHOTONS", &format!("{photons:?}"));
        let dir = std::env::temp_dir().join(format!("svaf-dgstudy-{seed}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let truth: Truth = toml::from_str(&text).unwrap();
        simulate(&truth, &text, &dir, false).unwrap();
        for (wi, label) in noise.iter().enumerate() {
            let opts = DotGridOptions {
                reweight: label.trim_end_matches('i').parse().unwrap(),
                correlated_dark: !label.ends_with('i'),
                ..base.clone()
            };
            let grid = prepare_dot_grid(&dir, &opts).unwrap();
            let rows = &mut all_rows[wi];
            let res = fit_dot_grid(grid.clone(), &opts, Arc::new(|_, _| {})).unwrap();
            let (sys, noll) = truth.system().unwrap();
            let field = truth.field.clone().unwrap().coefs();
            let crb = cramer_rao_grid(&opts, &res, &sys, &noll, &field).unwrap();
            let mn = opts.model_noll();
            let sn = SystemParams::names(&mn);
            let fnames = Seidel.names();
            let n = res.free_sys.len() + res.free_field.len();
            for k in 0..n {
                let name = &res.names[k];
                let tv = if let Some(t) = name.strip_prefix("field.") {
                    field[fnames.iter().position(|x| *x == t).unwrap()]
                } else {
                    let i = sn.iter().position(|x| x == name).unwrap();
                    if i < 5 {
                        sys.to_vec()[i]
                    } else {
                        noll.iter()
                            .position(|x| *x == mn[i - 5])
                            .map(|p| sys.zernike_waves[p])
                            .unwrap_or(0.0)
                    }
                };
                let e = (
                    (res.values[k] - tv) / res.sigma[k],
                    res.sigma[k] / crb[k],
                    res.values[k] - tv,
                    res.sigma[k],
                );
                match rows.iter_mut().find(|r| r.0 == *name) {
                    Some(r) => r.1.push(e),
                    None => rows.push((name.clone(), vec![e])),
                }
            }
            all_secs[wi].push(res.seconds);
            all_chi[wi].push(res.chi2_dof);
            let g = res.names.iter().position(|n| n == "focus_gain_d_per_cpx");
            eprintln!(
            "seed {seed} noise {label}: {:.2} s, {} iterations, chi2/dof {:.4}, gain err/sigma {:+.2}",
            res.seconds,
            res.iterations,
            res.chi2_dof,
            g.map(|k| rows.iter().find(|r| r.0 == res.names[k]).unwrap().1.last().unwrap().0)
                .unwrap_or(f64::NAN)
        );
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
    for (wi, label) in noise.iter().enumerate() {
        let (rows, secs, chi) = (&all_rows[wi], &mut all_secs[wi], &mut all_chi[wi]);
        secs.sort_by(|a, b| a.total_cmp(b));
        chi.sort_by(|a, b| a.total_cmp(b));
        println!(
        "{seeds} seeds from {first}, {photons:e} photons, render fft {render}x, fit fft {fit_fft}x, noise model {label}; median fit {:.2} s, median chi2/dof {:.3}",
        secs[secs.len() / 2],
        chi[chi.len() / 2]
    );
        println!("| parameter | within 2 sigma | mean err/sigma | std err/sigma | std(err) / mean sigma | median sigma/CRB | max sigma/CRB |");
        println!("| --- | --- | --- | --- | --- | --- | --- |");
        for (name, v) in rows {
            let within = v.iter().filter(|e| e.0.abs() < 2.0).count() as f64 / v.len() as f64;
            let mean = v.iter().map(|e| e.0).sum::<f64>() / v.len() as f64;
            let sd = (v.iter().map(|e| (e.0 - mean).powi(2)).sum::<f64>()
                / (v.len().max(2) - 1) as f64)
                .sqrt();
            let nv = v.len() as f64;
            let mean_err = v.iter().map(|e| e.2).sum::<f64>() / nv;
            let sd_err = (v.iter().map(|e| (e.2 - mean_err).powi(2)).sum::<f64>()
                / (nv - 1.0).max(1.0))
            .sqrt();
            let mean_sigma = v.iter().map(|e| e.3).sum::<f64>() / nv;
            let scatter = sd_err / mean_sigma;
            let scatter_se = scatter / (2.0 * (nv - 1.0).max(1.0)).sqrt();
            let mut r: Vec<f64> = v.iter().map(|e| e.1).collect();
            r.sort_by(|a, b| a.total_cmp(b));
            println!(
            "| {name} | {:.0} % | {mean:+.2} | {sd:.2} | {scatter:.2} +- {scatter_se:.2} | {:.3} | {:.3} |",
            100.0 * within,
            r[r.len() / 2],
            r[r.len() - 1]
        );
        }
    }
}
