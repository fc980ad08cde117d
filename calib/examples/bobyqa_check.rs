//! BOBYQA against Levenberg-Marquardt on simulated stacks (the `fit_stack` test's truth, Noll 5
//! and 8 fitted): per seed, the system parameters' distance from LM's in LM's sigma, chi2/dof,
//! evaluations and the stop reason.
//!
//! `cargo run --release -p svaf-calib --example bobyqa_check -- [seeds...]` (default: 23).
use std::sync::Arc;
use svaf_calib::fit::{fit_stack, prepare, FitOptions, SolverKind};
use svaf_calib::simulate::{simulate, Truth};

fn main() {
    let truth_text = include_str!("../tests/it/fit_stack.rs");
    // The test's TRUTH constant, between its raw-string delimiters.
    let start = truth_text.find("r#\"\nkind").expect("TRUTH") + 3;
    let end = start + truth_text[start..].find("\"#;").expect("TRUTH end");
    let text = &truth_text[start..end];
    let seeds: Vec<u64> = std::env::args()
        .skip(1)
        .map(|s| s.parse().expect("seed"))
        .collect();
    let seeds = if seeds.is_empty() { vec![23] } else { seeds };
    let opts = FitOptions {
        pupil_n: 80,
        crop: 40,
        noll: vec![5, 8],
        max_iters: 60,
        ..Default::default()
    };
    for seed in seeds {
        let t = text.replace("SEED", &seed.to_string());
        let dir = std::env::temp_dir().join(format!("svaf-bq-{seed}-{}", std::process::id()));
        let tpath = dir.with_extension("toml");
        std::fs::write(&tpath, &t).unwrap();
        simulate(&Truth::load(&tpath).unwrap(), &t, &dir, false).unwrap();
        let stack = prepare(&dir, &opts).unwrap();
        let t0 = std::time::Instant::now();
        let lm = fit_stack(stack.clone(), &opts, Arc::new(|_, _| {})).unwrap();
        let t_lm = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        let bo = fit_stack(
            stack,
            &FitOptions {
                solver: SolverKind::NloptBobyqa,
                ..opts.clone()
            },
            Arc::new(|_, _| {}),
        )
        .unwrap();
        let t_bo = t0.elapsed().as_secs_f64();
        let z: Vec<String> = lm
            .names
            .iter()
            .enumerate()
            .filter(|(_, n)| !n.contains(".amplitude") && !n.contains(".background"))
            .map(|(k, n)| {
                let kb = bo.names.iter().position(|m| m == n).unwrap();
                format!("{n} {:+.2}", (bo.values[kb] - lm.values[k]) / lm.sigma[k])
            })
            .collect();
        println!(
            "seed {seed}: LM chi2/dof {:.5} ({t_lm:.1} s), BOBYQA {:.5} ({} evals, {}, {t_bo:.1} s); BOBYQA - LM in LM sigma: {}",
            lm.chi2_dof,
            bo.chi2_dof,
            bo.iterations,
            bo.termination,
            z.join(", ")
        );
        let _ = std::fs::remove_dir_all(&dir);
        let _ = std::fs::remove_file(&tpath);
    }
}
