//! Fit a measured PSF stack from Rust: prepare the folder (dark subtraction, crops, noise
//! weights), fit the pupil model by Levenberg-Marquardt from the coarse start, and print each
//! system parameter with its uncertainty and, when a truth file is given, its error in sigma.
//!
//! ```text
//! cargo run --release -p svaf-calib --example fit_psf_stack -- [STACK_DIR] [TRUTH_TOML]
//!     [--zernike LO-HI] [--no-truth]
//! ```
//!
//! * `STACK_DIR`: a PSF stack folder (`manifest.json`, frames, dark); default the shipped
//!   simulated sample `measurements/psf_stack` (27 frames, 64x64).
//! * `TRUTH_TOML`: the truth it was simulated from; default `measurements/psf_stack_truth.toml`
//!   (`--no-truth` for a real stack).
//! * `--zernike LO-HI`: the Noll terms fitted (default 5-11).
//!
//! The same fit with the model ladder, plots and a calibration file is `svaf-calib fit`.
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::Arc;
use svaf_calib::fit::{fit_stack, prepare, FitOptions};
use svaf_calib::simulate::Truth;
use svaf_model::SystemParams;

struct Args {
    stack: PathBuf,
    truth: Option<PathBuf>,
    noll: Vec<usize>,
}

fn parse() -> Result<Args, String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut a = Args {
        stack: root.join("measurements/psf_stack"),
        truth: Some(root.join("measurements/psf_stack_truth.toml")),
        noll: (5..=11).collect(),
    };
    let mut positional = 0;
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        match arg.as_str() {
            "--zernike" => {
                let v = it.next().ok_or("--zernike needs LO-HI")?;
                let (lo, hi) = v
                    .split_once('-')
                    .ok_or(format!("--zernike: LO-HI, got {v}"))?;
                let lo: usize = lo.parse().map_err(|e| format!("--zernike: {e}"))?;
                let hi: usize = hi.parse().map_err(|e| format!("--zernike: {e}"))?;
                a.noll = (lo..=hi).collect();
            }
            "--no-truth" => a.truth = None,
            "-h" | "--help" => return Err(String::new()),
            s if s.starts_with("--") => return Err(format!("unknown flag {s}")),
            s => {
                match positional {
                    0 => a.stack = PathBuf::from(s),
                    1 => a.truth = Some(PathBuf::from(s)),
                    _ => return Err(format!("unexpected argument {s}")),
                }
                positional += 1;
            }
        }
    }
    Ok(a)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!(
                "{e}\nusage: fit_psf_stack [STACK_DIR] [TRUTH_TOML] [--zernike LO-HI] [--no-truth]"
            );
            std::process::exit(2);
        }
    };
    // The truth's system parameters by name (Zernike terms not in the truth are zero).
    let truth: HashMap<String, f64> = match &a.truth {
        Some(path) => {
            let (sys, noll) = Truth::load(path)?.system()?;
            SystemParams::names(&noll)
                .into_iter()
                .zip(sys.to_vec())
                .collect()
        }
        None => HashMap::new(),
    };
    let opts = FitOptions {
        noll: a.noll.clone(),
        ..FitOptions::default()
    };
    let stack = prepare(&a.stack, &opts)?;
    println!(
        "{}: {} frames, {}x{} crops; Noll {}-{}",
        a.stack.display(),
        stack.frames.len(),
        opts.crop,
        opts.crop,
        a.noll.first().unwrap_or(&0),
        a.noll.last().unwrap_or(&0)
    );
    let r = fit_stack(stack, &opts, Arc::new(|_, _| {}))?;
    println!(
        "chi2/dof {:.3}, {} iterations ({}), {:.2} s",
        r.chi2_dof, r.iterations, r.termination, r.seconds
    );
    println!(
        "{:>22} {:>14} {:>12} {:>12} {:>9}",
        "parameter", "value", "sigma", "truth", "err/sigma"
    );
    for (k, name) in r.names.iter().enumerate() {
        // Per-frame amplitudes and backgrounds are nuisance parameters.
        if name.contains(".amplitude") || name.contains(".background") {
            continue;
        }
        let t = truth
            .get(name)
            .copied()
            .or_else(|| (!truth.is_empty() && name.starts_with("zernike[")).then_some(0.0));
        let (ts, zs) = match t {
            Some(t) => (
                format!("{t:.6}"),
                format!("{:+.2}", (r.values[k] - t) / r.sigma[k]),
            ),
            None => ("-".into(), "-".into()),
        };
        println!(
            "{name:>22} {:>14.6} {:>12.2e} {ts:>12} {zs:>9}",
            r.values[k], r.sigma[k]
        );
    }
    Ok(())
}
