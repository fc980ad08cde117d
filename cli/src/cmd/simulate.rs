//! `svaf-calib simulate`: a measurement folder from known parameters.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use svaf_calib::simulate::{simulate, Truth};

#[derive(Args, Debug)]
pub struct SimulateArgs {
    /// Truth file (format: measurements/README.md).
    #[arg(long)]
    pub truth: PathBuf,
    /// Output measurement folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Overwrite an existing folder's files.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: SimulateArgs) -> Result<()> {
    let text = std::fs::read_to_string(&args.truth)
        .with_context(|| format!("reading {}", args.truth.display()))?;
    let truth = Truth::load(&args.truth)?;
    let n = simulate(&truth, &text, &args.out, args.force)?;
    println!(
        "wrote {n} frames, a dark frame, manifest.toml and truth.toml to {}",
        args.out.display()
    );
    Ok(())
}
