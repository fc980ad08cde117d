//! Dot-grid noise model. Weights: fitting with weights from the data (`1 / (d / g + sigma^2)`,
//! Neyman's chi2) biases every fitted level low by about one variance-to-level ratio (about 1 ADU
//! on the 3-photon sky here); refitting with weights from the model (`DotGridOptions::reweight`)
//! removes it, and `reweight_by_model` keeps masked pixels masked and gives the model's inverse
//! variance. Shared dark: the cost and normal equations with the dark frame's noise shared by
//! the frames that subtract it (Sherman-Morrison per pixel) match a dense reference that inverts
//! each pixel's covariance matrix.

use nalgebra::{DMatrix, DVector};
use std::path::PathBuf;
use std::sync::Arc;
use svaf_calib::fit::dotgrid::{
    fit_dot_grid, prepare_dot_grid, reweight_by_model, DotGridOptions, GridProblem,
};
use svaf_calib::fit::field::{FieldModel, Seidel};
use svaf_calib::simulate::{simulate, Truth};
use svaf_model::SystemParams;

/// `background_photons` of the truth below (gain 1 e-/ADU: ADU after dark subtraction).
const SKY: f64 = 3.0;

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
render_fft_factor = 4
[detector]
photons = 1e5
background_photons = 3.0
read_noise_e = 2.0
dark_offset_adu = 50.0
hot_pixels = 1
seed = 3
[stack]
depths_d = [1.8, 1.93, 2.07, 2.2]
ramps_cpx = [-0.015, 0.0, 0.015]
image_size = 144
pupil_n = 64
"#;

fn opts(reweight: usize) -> DotGridOptions {
    DotGridOptions {
        pupil_n: 64,
        fft_factor: 4,
        crop: 32,
        noll: vec![5, 6, 7, 8],
        max_iters: 30,
        reweight,
        ..Default::default()
    }
}

fn simulate_grid(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("svaf-dgweights-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let truth: Truth = toml::from_str(TRUTH).unwrap();
    simulate(&truth, TRUTH, &dir, false).unwrap();
    dir
}

/// Mean fitted background over the observations and its standard error (from the scatter).
fn mean_background(bg: &[f64]) -> (f64, f64) {
    let n = bg.len() as f64;
    let m = bg.iter().sum::<f64>() / n;
    let var = bg.iter().map(|b| (b - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (var / n).sqrt())
}

#[test]
fn model_weights_remove_the_data_weight_bias_of_the_background() {
    let dir = simulate_grid("bg");
    let grid = prepare_dot_grid(&dir, &opts(0)).unwrap();
    let data = fit_dot_grid(grid.clone(), &opts(0), Arc::new(|_, _| {})).unwrap();
    let model = fit_dot_grid(grid, &opts(2), Arc::new(|_, _| {})).unwrap();
    let (m0, se0) = mean_background(&data.unpacked.bg);
    let (m2, se2) = mean_background(&model.unpacked.bg);
    eprintln!(
        "mean background over {} observations: data weights {m0:.3} +- {se0:.3}, model weights {m2:.3} +- {se2:.3} (truth {SKY}); chi2/dof {:.4} / {:.4}",
        data.unpacked.bg.len(),
        data.chi2_dof,
        model.chi2_dof
    );
    // Data weights: low by about var / level = (3 + 2 * 2^2) / (3 + 2 * 2^2) = 1 ADU.
    assert!(m0 < SKY - 0.5, "data weights: {m0} +- {se0}");
    // Model weights: the truth within 4 standard errors (plus 0.02 ADU of quantisation slack).
    assert!(
        (m2 - SKY).abs() < 4.0 * se2 + 0.02,
        "model weights: {m2} +- {se2}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
#[allow(clippy::needless_range_loop)]
fn reweight_by_model_is_the_models_inverse_variance_and_keeps_masks() {
    let dir = simulate_grid("rw");
    let o = opts(1);
    let mut grid = prepare_dot_grid(&dir, &o).unwrap();
    // Masks as the preparation makes them (hot or saturated pixels), on two observations.
    grid.obs[0].weights[37] = 0.0;
    grid.obs[5].weights[500] = 0.0;
    let optics = grid.manifest.optics_config();
    let noll = o.model_noll();
    let sys0 = SystemParams::nominal(&optics, 2.0, noll.len());
    let free_sys: Vec<usize> = (0..5).collect();
    let problem = GridProblem::new(
        grid.clone(),
        &o,
        sys0,
        vec![0.0; Seidel.len()],
        free_sys,
        (0..Seidel.len()).collect(),
    )
    .unwrap();
    let p = DVector::from_fn(problem.n_params(), |i, _| 0.2 * ((i as f64) * 0.3).cos());
    let masked0: usize = grid
        .obs
        .iter()
        .map(|ob| ob.weights.iter().filter(|w| **w == 0.0).count())
        .sum();
    reweight_by_model(&mut grid, &problem, &p).unwrap();
    let u = problem.unpack(&p);
    let mut masked = 0;
    for (o_idx, (ob, before)) in grid.obs.iter().zip(&problem.grid.obs).enumerate() {
        let m = problem.model_obs(&u, o_idx).unwrap();
        for px in 0..m.len() {
            if before.weights[px] == 0.0 {
                assert_eq!(ob.weights[px], 0.0);
                masked += 1;
            } else {
                let want = 1.0 / (m[px].max(0.0) + grid.read_var - grid.dark_var);
                assert!((ob.weights[px] - want).abs() <= 1e-12 * want);
            }
        }
    }
    assert_eq!(masked, masked0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn shared_dark_cost_and_normal_equations_match_a_dense_covariance_inverse() {
    let dir = simulate_grid("dense");
    let o = opts(0);
    let mut grid = prepare_dot_grid(&dir, &o).unwrap();
    assert!(grid.dark_var > 0.0 && grid.frame_dark.iter().all(|d| d.is_some()));
    // Two dots (24 observations) keep the dense reference small; one masked pixel.
    grid.obs.retain(|ob| ob.dot < 2);
    grid.obs[3].weights[40] = 0.0;
    let optics = grid.manifest.optics_config();
    let noll = o.model_noll();
    let sys0 = SystemParams::nominal(&optics, 2.0, noll.len());
    let problem = GridProblem::new(
        grid.clone(),
        &o,
        sys0,
        vec![0.02; Seidel.len()],
        (0..5).collect(),
        (0..Seidel.len()).collect(),
    )
    .unwrap();
    let np = problem.n_params();
    let p = DVector::from_fn(np, |i, _| 0.1 * ((i as f64) * 0.9).sin());
    let u = problem.unpack(&p);
    // Dense reference: per dot and dark, per pixel, C = diag(1 / w) + c 1 1^T over the unmasked
    // observations, inverted by LU.
    let mut jtj = DMatrix::<f64>::zeros(np, np);
    let mut jtr = DVector::<f64>::zeros(np);
    let mut cost = 0.0;
    let mut cost_indep = 0.0;
    type ObsJacobian = (Vec<f64>, Vec<(usize, Vec<f64>)>);
    let jacs: Vec<ObsJacobian> = (0..grid.obs.len())
        .map(|ob| {
            problem
                .obs_jacobian(&u, ob, &mut Default::default())
                .unwrap()
        })
        .collect();
    let npx = grid.crop * grid.crop;
    for dot in 0..2 {
        for dark in 0..1 {
            let members: Vec<usize> = (0..grid.obs.len())
                .filter(|&k| {
                    grid.obs[k].dot == dot && grid.frame_dark[grid.obs[k].frame] == Some(dark)
                })
                .collect();
            assert_eq!(members.len(), 12);
            for px in 0..npx {
                let live: Vec<usize> = members
                    .iter()
                    .copied()
                    .filter(|&k| grid.obs[k].weights[px] > 0.0)
                    .collect();
                let n = live.len();
                let c = DMatrix::from_fn(n, n, |a, b| {
                    grid.dark_var
                        + if a == b {
                            1.0 / grid.obs[live[a]].weights[px]
                        } else {
                            0.0
                        }
                });
                let ci = c.try_inverse().unwrap();
                let r =
                    DVector::from_fn(n, |a, _| jacs[live[a]].0[px] - grid.obs[live[a]].counts[px]);
                let mut j = DMatrix::<f64>::zeros(n, np);
                for (a, &k) in live.iter().enumerate() {
                    for (g, col) in &jacs[k].1 {
                        j[(a, *g)] = col[px];
                    }
                    cost_indep += 0.5 * grid.obs[k].weights[px] * r[a] * r[a];
                }
                cost += 0.5 * (r.transpose() * &ci * &r)[(0, 0)];
                jtr += j.transpose() * &ci * &r;
                jtj += j.transpose() * &ci * &j;
            }
        }
    }
    let ne = problem.normal_equations(&p, false).unwrap();
    let c_fast = problem.cost_of(&p).unwrap();
    eprintln!(
        "cost {cost:.6} (independent noise: {cost_indep:.6}), fast {c_fast:.6} / {:.6}",
        ne.cost
    );
    assert!(
        (cost - cost_indep).abs() > 1e-3 * cost,
        "the shared dark should matter"
    );
    assert!(
        (c_fast - cost).abs() < 1e-9 * cost,
        "cost_of {c_fast} vs {cost}"
    );
    assert!(
        (ne.cost - cost).abs() < 1e-9 * cost,
        "normal_equations cost {} vs {cost}",
        ne.cost
    );
    let gmax = jtr.iter().map(|v| v.abs()).fold(0.0, f64::max);
    let gerr = (&ne.jtr - &jtr).iter().map(|v| v.abs()).fold(0.0, f64::max);
    assert!(
        gerr < 1e-9 * gmax,
        "J^T C^-1 r: max error {gerr:e} of {gmax:e}"
    );
    for a in 0..np {
        for b in 0..np {
            let scale = (jtj[(a, a)] * jtj[(b, b)]).sqrt().max(1e-300);
            assert!(
                (ne.jtj[(a, b)] - jtj[(a, b)]).abs() < 1e-9 * scale,
                "J^T C^-1 J [{a}, {b}]: {} vs {}",
                ne.jtj[(a, b)],
                jtj[(a, b)]
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
}
