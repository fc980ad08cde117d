//! `svaf-calib manifest`: write a measurement folder's `manifest.toml` from a header and a frame
//! table.

use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use svaf_calib::manifest_table::manifest_from_table;

#[derive(Args, Debug)]
pub struct ManifestArgs {
    /// The measurement folder: the images live here and `manifest.toml` is written here.
    pub dir: PathBuf,
    /// TOML with `kind`, `[optics]`, `[camera]` and `[slm]` (no frames; measurements/README.md).
    #[arg(long)]
    pub header: PathBuf,
    /// CSV frame table with a header row: file, object_diopter, ramp_cycles_per_px and
    /// optionally page, source, dark.
    #[arg(long)]
    pub frames: PathBuf,
    /// Replace an existing manifest.toml.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: ManifestArgs) -> Result<()> {
    let out = args.dir.join("manifest.toml");
    let staged = svaf_calib::publish::Outputs::prepare_apart(
        std::slice::from_ref(&out),
        args.force,
        &[&args.header, &args.frames],
    )?;
    let header = std::fs::read_to_string(&args.header)
        .with_context(|| format!("{}: cannot read the header", args.header.display()))?;
    let table = std::fs::read_to_string(&args.frames)
        .with_context(|| format!("{}: cannot read the frame table", args.frames.display()))?;
    let manifest = manifest_from_table(&args.dir, &args.header, &header, &args.frames, &table)?;
    let text = toml::to_string_pretty(&manifest).context("serialising the manifest")?;
    staged.publish(vec![(out.clone(), text.into_bytes())], &[])?;
    println!("wrote {} ({} frames)", out.display(), manifest.frames.len());
    Ok(())
}
