//! Probe of one dot-grid seed's focus-gain estimate (issue 3 coverage diagnosis): fit as
//! `dotgrid_study` does, then (1) cut the cost along the gain (other parameters held at the
//! optimum) from -2 to +2 sigma and compare it with the quadratic `t^2 / 2 * sigma^2 F_gg`
//! (ripples mean a non-smooth model), and (2) restart LM from the truth (system and field;
//! nuisances at the fit) on the same weights and compare the optimum's cost and gain.
//!
//! `cargo run --release -p svaf-calib --example dotgrid_gain_probe -- SEED [PHOTONS [NOISE_SEEDS]]`:
//! with NOISE_SEEDS = n > 0, instead fit the same dot positions (SEED) with n noise draws
//! (`grid.noise_seed` 1000..1000 + n) and print the gain's mean and spread in sigma.

use argmin::core::{Executor, State};
use nalgebra::DVector;
use std::sync::Arc;
use svaf_calib::fit::dotgrid::{fit_dot_grid, prepare_dot_grid, DotGridOptions, GridProblem};
use svaf_calib::fit::lm::LevenbergMarquardt;
use svaf_calib::simulate::{simulate, Truth};

fn main() {
    let a: Vec<String> = std::env::args().collect();
    let seed: u64 = a.get(1).map(|s| s.parse().unwrap()).unwrap_or(144);
    let photons: f64 = a.get(2).map(|s| s.parse().unwrap()).unwrap_or(1e5);
    let noise_seeds: u64 = a.get(3).map(|s| s.parse().unwrap()).unwrap_or(0);
    let study = include_str!("dotgrid_study.rs");
    let t0 = study.find("kind = \"dot_grid\"").unwrap();
    let t1 = study[t0..].find("\"#;").unwrap() + t0;
    let text = study[t0..t1]
        .replace("SEED", &seed.to_string())
        .replace("RENDER", "8")
        .replace("PHOTONS", &format!("{photons:?}"));
    let opts = DotGridOptions {
        pupil_n: 64,
        fft_factor: 4,
        crop: 32,
        noll: vec![5, 6, 7, 8],
        max_iters: 30,
        ..Default::default()
    };
    if noise_seeds > 0 {
        let mut e = Vec::new();
        for ns in 1000..1000 + noise_seeds {
            let text = text.replace("[detector]", &format!("noise_seed = {ns}\n[detector]"));
            let dir = std::env::temp_dir()
                .join(format!("svaf-dgprobe-{seed}-{ns}-{}", std::process::id()));
            let _ = std::fs::remove_dir_all(&dir);
            let truth: Truth = toml::from_str(&text).unwrap();
            simulate(&truth, &text, &dir, false).unwrap();
            let grid = prepare_dot_grid(&dir, &opts).unwrap();
            let res = fit_dot_grid(grid, &opts, Arc::new(|_, _| {})).unwrap();
            let kg = res
                .names
                .iter()
                .position(|n| n == "focus_gain_d_per_cpx")
                .unwrap();
            let (sys, _) = truth.system().unwrap();
            let z = (res.values[kg] - sys.focus_gain_d_per_cpx) / res.sigma[kg];
            eprintln!("seed {seed} noise {ns}: gain err {z:+.2} sigma");
            e.push(z);
            let _ = std::fs::remove_dir_all(&dir);
        }
        let n = e.len() as f64;
        let m = e.iter().sum::<f64>() / n;
        let sd = (e.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0).max(1.0)).sqrt();
        println!(
            "seed {seed} positions, {} noise draws: gain err/sigma mean {m:+.2} +- {:.2}, std {sd:.2} +- {:.2}",
            e.len(),
            sd / n.sqrt(),
            sd / (2.0 * (n - 1.0).max(1.0)).sqrt()
        );
        return;
    }
    let dir = std::env::temp_dir().join(format!("svaf-dgprobe-{seed}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let truth: Truth = toml::from_str(&text).unwrap();
    simulate(&truth, &text, &dir, false).unwrap();
    let grid = prepare_dot_grid(&dir, &opts).unwrap();
    let res = fit_dot_grid(grid, &opts, Arc::new(|_, _| {})).unwrap();
    let (sys, _) = truth.system().unwrap();
    let kg = res
        .names
        .iter()
        .position(|n| n == "focus_gain_d_per_cpx")
        .unwrap();
    let g_true = sys.focus_gain_d_per_cpx;
    println!(
        "seed {seed}: gain {:.6} +- {:.6}, truth {g_true}, err {:+.2} sigma, chi2 {:.2}, {} iterations ({})",
        res.values[kg],
        res.sigma[kg],
        (res.values[kg] - g_true) / res.sigma[kg],
        res.chi2,
        res.iterations,
        res.termination
    );
    // The fitted problem on the final weights, parameters at the optimum.
    let mut pr = GridProblem::new(
        res.grid.clone(),
        &opts,
        res.unpacked.sys.clone(),
        res.unpacked.field.clone(),
        res.free_sys.clone(),
        res.free_field.clone(),
    )
    .unwrap();
    pr.theta0 = res.values.clone();
    let np = pr.n_params();
    let zero = DVector::zeros(np);
    let c0 = pr.cost_of(&zero).unwrap();
    let ne = pr.normal_equations(&zero, true).unwrap();
    let s = res.sigma[kg] / pr.scale[kg]; // sigma in scaled units
    let fgg = ne.jtj[(kg, kg)];
    println!("cost cut along the gain (others fixed): t [sigma], 2 dcost, quadratic 2 dcost");
    for i in -8..=8 {
        let t = i as f64 * 0.25;
        let mut p = zero.clone();
        p[kg] = t * s;
        let c = pr.cost_of(&p).unwrap();
        let q = (t * s).powi(2) * fgg;
        println!("{t:+.2} {:+.4} {:+.4}", 2.0 * (c - c0), q);
    }
    // Restart from the truth for the system and field parameters.
    let flat = sys.to_vec();
    let nfs = res.free_sys.len();
    let mut pt = GridProblem::new(
        res.grid.clone(),
        &opts,
        res.unpacked.sys.clone(),
        res.unpacked.field.clone(),
        res.free_sys.clone(),
        res.free_field.clone(),
    )
    .unwrap();
    pt.theta0 = res.values.clone();
    for (k, &i) in res.free_sys.iter().enumerate() {
        if i < 5 {
            pt.theta0[k] = flat[i];
        }
    }
    let field = truth.field.clone().unwrap().coefs();
    for (k, &t) in res.free_field.iter().enumerate() {
        pt.theta0[nfs + k] = field[t];
    }
    let start_cost = pt.cost_of(&zero).unwrap();
    let th0 = pt.theta0.clone();
    let scale = pt.scale.clone();
    let out = Executor::new(pt, LevenbergMarquardt::default())
        .configure(|st| st.param(zero.clone()).max_iters(60))
        .run()
        .unwrap();
    let p = out.state.get_best_param().unwrap().clone();
    let g2 = th0[kg] + scale[kg] * p[kg];
    println!(
        "from the truth: start cost - fit cost {:+.3}, optimum cost - fit cost {:+.4}, gain {g2:.6} ({:+.3} sigma from the fit), {} iterations ({:?})",
        start_cost - c0,
        out.state.get_best_cost() - c0,
        (g2 - res.values[kg]) / res.sigma[kg],
        out.state.get_iter(),
        out.state.get_termination_reason()
    );
    let _ = std::fs::remove_dir_all(&dir);
}
