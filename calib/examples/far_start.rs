//! Convergence from far starts on the shipped sample stack: the manifest's nominal C0, focus
//! offset and gain set to every corner of +-30 % / +-1 D / +-20 % around the truth
//! (`measurements/psf_stack_truth.toml`), fitted with each start strategy.
//!
//! `cargo run --release -p svaf-calib --example far_start` prints one row per corner and start.
use std::sync::Arc;
use svaf_calib::fit::{fit_stack, prepare, FitOptions, StartKind};

fn main() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = root.join("measurements/psf_stack");
    let truth = svaf_calib::simulate::Truth::load(&root.join("measurements/psf_stack_truth.toml"))
        .expect("truth");
    let (tsys, _) = truth.system().expect("truth system");
    let base_opts = FitOptions {
        noll: (5..=11).collect(),
        max_evals: 500,
        ..Default::default()
    };
    let base = prepare(&dir, &base_opts).expect("sample stack");
    println!("| start | C0 | offset | gain | converged | chi2/dof | C0 err/sigma | offset err/sigma | gain err/sigma | iterations | time s |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (start, label) in [
        (StartKind::Coarse, "coarse"),
        (StartKind::Nominal, "nominal"),
        (StartKind::Global, "global"),
    ] {
        for fc in [0.7, 1.3] {
            for doff in [-1.0, 1.0] {
                for fg in [0.8, 1.2] {
                    let mut s = base.clone();
                    s.manifest.optics.c0_m2 = tsys.c0_m2 * fc;
                    s.manifest.optics.focus_offset_d = Some(tsys.focus_offset_d + doff);
                    s.manifest.optics.focus_gain_d_per_cpx = Some(tsys.focus_gain_d_per_cpx * fg);
                    let opts = FitOptions {
                        start,
                        ..base_opts.clone()
                    };
                    let t = std::time::Instant::now();
                    let r = match fit_stack(s, &opts, Arc::new(|_, _| {})) {
                        Ok(r) => r,
                        Err(e) => {
                            println!("| {label} | x{fc} | {doff:+} D | x{fg} | error: {e} |");
                            continue;
                        }
                    };
                    let z = |n: &str, t: f64| {
                        let k = r.names.iter().position(|x| x == n).expect(n);
                        (r.values[k] - t) / r.sigma[k]
                    };
                    let zs = [
                        z("c0_m2", tsys.c0_m2),
                        z("focus_offset_d", tsys.focus_offset_d),
                        z("focus_gain_d_per_cpx", tsys.focus_gain_d_per_cpx),
                    ];
                    let ok = r.chi2_dof < 1.2 && zs.iter().all(|z| z.abs() < 3.0);
                    println!(
                        "| {label} | x{fc} | {doff:+} D | x{fg} | {} | {:.3} | {:+.2} | {:+.2} | {:+.2} | {} | {:.2} |",
                        if ok { "yes" } else { "no" },
                        r.chi2_dof,
                        zs[0],
                        zs[1],
                        zs[2],
                        r.iterations,
                        t.elapsed().as_secs_f64()
                    );
                }
            }
        }
    }
}
