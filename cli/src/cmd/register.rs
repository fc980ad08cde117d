//! `svaf-calib register`: camera-to-SLM homography from a photographed checkerboard.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;
use svaf_calib::lut::sha256_hex;
use svaf_calib::publish::Outputs;
use svaf_calib::register::{self, gray::GrayF32, HomographyFile, RegisterConfig};

#[derive(Args, Debug)]
pub struct RegisterArgs {
    /// The pattern shown on the SLM (a digital checkerboard with three marker dots).
    #[arg(long)]
    pub pattern: PathBuf,
    /// The photograph of it through the lens.
    #[arg(long)]
    pub capture: PathBuf,
    /// Output homography document.
    #[arg(long, default_value = "homography.json")]
    pub out: PathBuf,
    /// Output CSV of the correspondences (default: `<out stem>_points.csv`).
    #[arg(long)]
    pub points: Option<PathBuf>,
    /// Orientation of the markers: auto (by inlier count), direct or mirrored.
    #[arg(long, default_value = "auto", value_parser = ["auto", "direct", "mirrored"])]
    pub orientation: String,
    /// RANSAC inlier threshold in SLM pixels (default: a tenth of a square).
    #[arg(long)]
    pub threshold_px: Option<f64>,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: RegisterArgs) -> Result<()> {
    let points = args.points.clone().unwrap_or_else(|| {
        let stem = args
            .out
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_else(|| "homography".into());
        args.out.with_file_name(format!("{stem}_points.csv"))
    });
    anyhow::ensure!(
        points != args.out,
        "--points {}: expected a file apart from --out",
        points.display()
    );
    let staged = Outputs::prepare_apart(
        &[args.out.clone(), points.clone()],
        args.force,
        &[&args.pattern, &args.capture],
    )?;
    let read = |p: &PathBuf| -> Result<(image::DynamicImage, String)> {
        let bytes = std::fs::read(p).with_context(|| format!("reading `{}`", p.display()))?;
        if image::guess_format(&bytes).ok() == Some(image::ImageFormat::Jpeg) {
            // The JPEG decoder fills a truncated scan with grey; a capture must decode whole.
            let end = bytes
                .iter()
                .rposition(|&b| b != 0 && b != b' ' && b != b'\n' && b != b'\r')
                .unwrap_or(0);
            if end < 1 || bytes[end - 1] != 0xFF || bytes[end] != 0xD9 {
                bail!(
                    "decoding image `{}`: truncated JPEG (no end-of-image marker after {} bytes): \
                     expected a complete capture",
                    p.display(),
                    bytes.len()
                );
            }
        }
        let img = image::load_from_memory(&bytes)
            .with_context(|| format!("decoding image `{}`", p.display()))?;
        Ok((img, sha256_hex(&bytes)))
    };
    if let Some(t) = args.threshold_px {
        super::bounds::finite_above("--threshold-px", t, 0.0, 1e4, " SLM px")?;
    }
    let (pat_img, pat_sha) = read(&args.pattern)?;
    let (cap_img, cap_sha) = read(&args.capture)?;
    let pat = GrayF32::from_image(&pat_img);
    let cap = GrayF32::from_image(&cap_img);
    let cfg = RegisterConfig {
        ransac_threshold_px: args.threshold_px,
        mirrored: match args.orientation.as_str() {
            "direct" => Some(false),
            "mirrored" => Some(true),
            _ => None,
        },
        ..RegisterConfig::default()
    };
    let pname = args.pattern.display().to_string();
    let cname = args.capture.display().to_string();
    let reg = register::register(&pat, &cap, &cfg, (&pname, &cname))
        .context("registering the capture against the pattern")?;
    let mut doc = HomographyFile::new(&reg, (cap.width, cap.height), (pat.width, pat.height));
    doc.provenance = serde_json::json!({
        "pattern": {"path": pname, "sha256": pat_sha},
        "capture": {"path": cname, "sha256": cap_sha},
        "pattern_corners": reg.pattern_corners,
        "capture_corners": reg.capture_corners,
        "tool": format!("svaf-calib {}", env!("CARGO_PKG_VERSION")),
    });
    let json = serde_json::to_vec_pretty(&doc)?;
    staged.publish(
        vec![
            (args.out.clone(), json),
            (
                points.clone(),
                register::correspondences_csv(&reg).into_bytes(),
            ),
        ],
        &[],
    )?;
    println!(
        "registered {} of {} pattern corners ({} found in the capture), rms {:.3} SLM px, {}",
        reg.points,
        reg.pattern_corners,
        reg.capture_corners,
        reg.rms_px,
        if reg.mirrored { "mirrored" } else { "direct" }
    );
    println!("wrote {} and {}", args.out.display(), points.display());
    Ok(())
}
