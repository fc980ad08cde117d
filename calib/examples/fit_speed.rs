//! The benchmark fit (`svaf-calib bench --filter fit_psf_stack`) on a folder, with its result:
//! `cargo run --release -p svaf-calib --example fit_speed -- DIR [repeats] [fft_factor] [out.json]`
//! prints the wall time of every repeat and their median, and writes the fitted names, values
//! and sigmas as JSON so that two builds can be compared parameter by parameter (in sigma).
//! `SVAF_FIT_REFERENCE=1` runs the slow twin `fit_stack_reference` (plain Levenberg-Marquardt,
//! a full Jacobian of the fit's model at every accepted point) instead.
use std::sync::Arc;
use std::time::Instant;
use svaf_calib::fit::{fit_stack, fit_stack_reference, prepare, FitOptions};

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = std::path::PathBuf::from(args.next().expect("DIR"));
    let repeats: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(3);
    let fft_factor: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(3);
    let out = args.next();
    // The benchmark's options (cli/src/cmd/bench.rs, bench_fit).
    let opts = FitOptions {
        pupil_n: 128,
        crop: 64,
        noll: (5..=19).collect(),
        max_iters: 60,
        fft_factor,
        ..Default::default()
    };
    let stack = prepare(&dir, &opts).unwrap();
    if let Some(k) = std::env::var("SVAF_KERNEL_REPS")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        kernels(&stack, &opts, k);
        return;
    }
    let fit = if std::env::var("SVAF_FIT_REFERENCE").is_ok_and(|v| v == "1") {
        fit_stack_reference
    } else {
        fit_stack
    };
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let r = fit(stack.clone(), &opts, Arc::new(|_, _| {})).unwrap();
        let s = t.elapsed().as_secs_f64();
        eprintln!(
            "fit {s:.3} s, iterations {}, chi2/dof {:.4}, {}",
            r.iterations, r.chi2_dof, r.termination
        );
        times.push(s);
        last = Some(r);
    }
    times.sort_by(|a, b| a.total_cmp(b));
    println!(
        "median {:.3} s over {}",
        times[times.len() / 2],
        times.len()
    );
    if let (Some(path), Some(r)) = (out, last) {
        let j = serde_json::json!({
            "names": r.names,
            "values": r.values,
            "sigma": r.sigma,
            "chi2_dof": r.chi2_dof,
            "iterations": r.iterations,
            "chord_steps": r.calibration.fit["chord_steps"],
            "coarse_assemblies": r.calibration.fit["coarse_assemblies"],
        });
        std::fs::write(path, serde_json::to_string(&j).unwrap()).unwrap();
    }
}

/// Minimum and median wall time (ms) of the fit's kernels over `k` runs each
/// (`SVAF_KERNEL_REPS=k`): the start (one forward per frame), one assembly of the normal
/// equations with the Fisher information (one Jacobian per frame), one adjoint gradient and
/// one cost, all at the start.
fn kernels(stack: &svaf_calib::fit::PreparedStack, opts: &FitOptions, k: usize) {
    let time = |name: &str, f: &mut dyn FnMut()| {
        let mut t: Vec<f64> = (0..k.max(1))
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect();
        t.sort_by(|a, b| a.total_cmp(b));
        println!(
            "{name}: min {:.1} ms, median {:.1} ms",
            t[0],
            t[t.len() / 2]
        );
    };
    time("start", &mut || {
        svaf_calib::fit::start(stack, opts).unwrap();
    });
    let pr = svaf_calib::fit::stack_problem_at_start(stack, opts).unwrap();
    let p0 = nalgebra::DVector::zeros(pr.n_params());
    time("normal equations + Fisher", &mut || {
        pr.normal_equations_and_fisher(&p0).unwrap();
    });
    time("adjoint gradient", &mut || {
        pr.adjoint_gradient(&p0).unwrap();
    });
    time("cost", &mut || {
        pr.cost_of(&p0).unwrap();
    });
}
