//! `svaf-calib fit-study`: recovery and honesty of the uncertainties over many simulated seeds.

use super::fit::FitModelArgs;
use anyhow::{Context, Result};
use clap::Args;
use indicatif::ProgressBar;
use std::path::PathBuf;
use svaf_calib::fit::study::run_study;

#[derive(Args, Debug)]
pub struct FitStudyArgs {
    /// Truth file (as for `simulate`).
    #[arg(long)]
    pub truth: PathBuf,
    /// Number of seeds.
    #[arg(long, default_value_t = 50)]
    pub seeds: u64,
    #[command(flatten)]
    pub model: FitModelArgs,
    /// CSV of every seed and parameter.
    #[arg(long, default_value = "fit_study.csv")]
    pub csv: PathBuf,
    /// Overwrite the CSV.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: FitStudyArgs) -> Result<()> {
    super::bounds::count_in("--seeds", args.seeds as usize, 1, 100_000)?;
    args.model.check()?;
    let text = std::fs::read_to_string(&args.truth)
        .with_context(|| format!("reading {}", args.truth.display()))?;
    let staged = svaf_calib::publish::Outputs::prepare_apart(
        std::slice::from_ref(&args.csv),
        args.force,
        &[&args.truth],
    )?;
    anyhow::ensure!(
        args.model.zernike.trim() != "auto",
        "--zernike auto is not supported by fit-study: name the terms, e.g. --zernike 5-11"
    );
    let opts = args.model.options(60)?;
    let scratch = svaf_calib::publish::cleanup::ScratchDir::new("svaf-fit-study")?;
    let work = scratch.path().join("work");
    let seeds: Vec<u64> = (1..=args.seeds).collect();
    let bar = ProgressBar::new(args.seeds);
    let res = run_study(&text, &seeds, &opts, &work, &|k| bar.set_position(k as u64))?;
    bar.finish_and_clear();
    drop(scratch);
    let mut csv = String::from("seed,parameter,value,sigma,truth,crb,chi2_dof,seconds\n");
    for o in &res {
        for i in 0..o.names.len() {
            csv.push_str(&format!(
                "{},{},{:e},{:e},{:e},{:e},{:.4},{:.3}\n",
                o.seed,
                o.names[i],
                o.value[i],
                o.sigma[i],
                o.truth[i],
                o.crb[i],
                o.chi2_dof,
                o.seconds
            ));
        }
    }
    staged.publish(vec![(args.csv.clone(), csv.into_bytes())], &[])?;
    let names = res[0].names.clone();
    println!(
        "{} seeds; median chi2/dof {:.3}; median fit time {:.2} s",
        res.len(),
        median(res.iter().map(|o| o.chi2_dof).collect()),
        median(res.iter().map(|o| o.seconds).collect())
    );
    println!(
        "{:>22} {:>12} {:>14} {:>14} {:>14}",
        "parameter", "within 2 sigma", "median sigma/CRB", "max sigma/CRB", "std(err)/CRB"
    );
    for (i, n) in names.iter().enumerate() {
        let within = res
            .iter()
            .filter(|o| ((o.value[i] - o.truth[i]) / o.sigma[i]).abs() <= 2.0)
            .count() as f64
            / res.len() as f64;
        let ratios: Vec<f64> = res.iter().map(|o| o.sigma[i] / o.crb[i]).collect();
        let max = ratios.iter().cloned().fold(0.0, f64::max);
        let errs: Vec<f64> = res
            .iter()
            .map(|o| (o.value[i] - o.truth[i]) / o.crb[i])
            .collect();
        let m = errs.iter().sum::<f64>() / errs.len() as f64;
        let sd = (errs.iter().map(|e| (e - m).powi(2)).sum::<f64>()
            / (errs.len().max(2) - 1) as f64)
            .sqrt();
        println!(
            "{:>22} {:>11.0}% {:>14.3} {:>14.3} {:>14.3}",
            n,
            within * 100.0,
            median(ratios),
            max,
            sd
        );
    }
    println!("wrote {}", args.csv.display());
    Ok(())
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}
