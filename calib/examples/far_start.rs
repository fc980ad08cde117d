//! Convergence from far starts on the shipped sample stack: the manifest's nominal C0 scaled.
use std::sync::Arc;
use svaf_calib::fit::{fit_stack, prepare, FitOptions};

fn main() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/psf_stack");
    let opts = FitOptions::default();
    let base = prepare(&dir, &opts).unwrap();
    for f in [0.7, 0.85, 1.0, 1.15, 1.3] {
        let mut s = base.clone();
        s.manifest.optics.c0_m2 *= f;
        let t = std::time::Instant::now();
        match fit_stack(s, &opts, Arc::new(|_, _| {})) {
            Ok(r) => {
                let g = |n: &str| {
                    r.names
                        .iter()
                        .position(|x| x == n)
                        .map(|k| (r.values[k], r.sigma[k]))
                };
                println!(
                    "c0 x{f}: c0 {:?} off {:?} gain {:?} chi2/dof {:.3} iters {} {:.2}s {}",
                    g("c0_m2"),
                    g("focus_offset_d"),
                    g("focus_gain_d_per_cpx"),
                    r.chi2_dof,
                    r.iterations,
                    t.elapsed().as_secs_f64(),
                    r.termination
                );
            }
            Err(e) => println!("c0 x{f}: error {e}"),
        }
    }
}
