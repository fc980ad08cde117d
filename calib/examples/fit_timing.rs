//! Where a fit's time goes: `cargo run --release -p svaf-calib --example fit_timing -- DIR [z_max]`
//! prints the elapsed time and cost after every solver iteration.
use std::sync::Arc;
use std::time::Instant;
use svaf_calib::fit::{fit_stack, prepare, FitOptions};

fn main() {
    let mut args = std::env::args().skip(1);
    let dir = std::path::PathBuf::from(args.next().expect("DIR"));
    let zmax: usize = args.next().map(|s| s.parse().unwrap()).unwrap_or(19);
    let opts = FitOptions {
        noll: (5..=zmax).collect(),
        ..Default::default()
    };
    if std::env::var_os("SVAF_PHASES").is_some() {
        phases(&dir, &opts);
        return;
    }
    let t = Instant::now();
    let stack = prepare(&dir, &opts).unwrap();
    eprintln!("prepare {:.3}s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let r = fit_stack(
        stack,
        &opts,
        Arc::new(move |i, c| {
            eprintln!("iter {i} cost {c:.6} at {:.3}s", t.elapsed().as_secs_f64())
        }),
    )
    .unwrap();
    eprintln!(
        "total {:.3}s iterations {} chi2/dof {:.4} {}",
        t.elapsed().as_secs_f64(),
        r.iterations,
        r.chi2_dof,
        r.termination
    );
}

/// Phase timings of the set-up (run with `SVAF_PHASES=1`).
#[allow(dead_code)]
fn phases(dir: &std::path::Path, opts: &FitOptions) {
    let stack = prepare(dir, opts).unwrap();
    let t = Instant::now();
    let st = svaf_calib::fit::start(&stack, opts).unwrap();
    eprintln!("start {:.3}s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let n = svaf_model::params::N_SYSTEM_SCALARS + opts.noll.len();
    let pr = svaf_calib::fit::build_problem(&stack, opts, &st, (0..n).collect()).unwrap();
    eprintln!("build {:.3}s", t.elapsed().as_secs_f64());
    let p0 = nalgebra::DVector::zeros(pr.n_params());
    for _ in 0..2 {
        let t = Instant::now();
        let _ = pr.normal_equations(&p0, false).unwrap();
        eprintln!("normal equations {:.3}s", t.elapsed().as_secs_f64());
    }
    let t = Instant::now();
    let _ = pr.cost_of(&p0).unwrap();
    eprintln!("cost {:.3}s", t.elapsed().as_secs_f64());
}
