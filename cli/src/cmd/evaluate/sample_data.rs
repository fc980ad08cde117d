//! `--sections sample-data`: the shipped sample data, written under `--out` with the committed
//! folders' names. The sequence, the manifests and the dual-pixel truth are byte-identical to
//! the committed files; the replays' images are within one count of them (8-bit views; 4 of
//! 65535 for the 16-bit captures), which were rendered before later rounding-level changes of
//! the simulator (`cli/tests/it/evaluate.rs` checks both):
//! * `replay_step_edge/`: 64x48, 9 noiseless captures at 0, 0.5, .., 4 D of the step edge
//!   `scenes::step_edge(64, 48, 1.0, 3.0, 5)` by the geometric simulator, 16-bit PNG
//!   ([`svaf_autofocus::replay::write_replay`]);
//! * `replay_dual_pixel/`: 256x192, 9 dual-pixel pairs at the same foci of
//!   `scenes::step_edge(256, 192, 0.8, 3.1, 5)` (noise on, seed 7), 8-bit sRGB PNG views and
//!   the true depth ([`svaf_autofocus::replay_dual_pixel::write_replay_dual_pixel`]);
//! * `sequence_moving_square/`: 6 frames of `pdaf::moving_square(256, 192, t, 64, 40.0, 6.0,
//!   1.0, 3.0, 7)` ([`svaf_autofocus::sequence::write_sequence`]).
//!
//! Each folder is written by its library writer into a temporary folder and read back, so the
//! suite's no-overwrite rule and atomic writes apply to every file.

use super::{Ctx, StudyOut};
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::pdaf::moving_square;
use svaf_autofocus::replay_dual_pixel::{write_replay_dual_pixel, BitDepth, DualPixelPair};
use svaf_autofocus::simulator::{NoiseModel, SimConfig, SimulatedCamera};
use svaf_autofocus::{scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn replay_step_edge(out: &Path) -> Result<()> {
    let (w, h) = (64, 48);
    let optics = OpticsConfig::prototype();
    let cam = SimulatedCamera::new(
        scenes::step_edge(w, h, 1.0, 3.0, 5),
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        // The shipped folders are rendered without the throughput's dimming.
        SimConfig {
            apply_throughput: false,
            ..SimConfig::default()
        },
    )?;
    let mut stack: Vec<(f64, GreyImage)> = Vec::new();
    for i in 0..=8 {
        let f = i as f64 * 0.5;
        let img = cam.render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)?;
        stack.push((f, img));
    }
    svaf_autofocus::replay::write_replay(out, &stack, Some((0.0, 4.0)))?;
    Ok(())
}

fn replay_dual_pixel(out: &Path) -> Result<()> {
    let (w, h) = (256, 192);
    let optics = OpticsConfig::prototype();
    let scene = scenes::step_edge(w, h, 0.8, 3.1, 5);
    let truth = scene.depth_d.clone();
    let mut cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            noise: Some(NoiseModel::default()),
            seed: 7,
            apply_throughput: false,
            ..SimConfig::default()
        },
    )?;
    let mut pairs = Vec::new();
    for i in 0..=8 {
        let f = i as f64 * 0.5;
        let c = cam.capture(&GreyImage::filled(w, h, f as f32))?;
        pairs.push(DualPixelPair {
            focus_d: f,
            left: c.left.context("left view")?,
            right: c.right.context("right view")?,
        });
    }
    write_replay_dual_pixel(out, &pairs, Some((0.0, 4.0)), Some(&truth), BitDepth::Eight)?;
    Ok(())
}

fn sequence_moving_square(out: &Path) -> Result<()> {
    let frames: Vec<_> = (0..6)
        .map(|t| moving_square(256, 192, t, 64, 40.0, 6.0, 1.0, 3.0, 7))
        .collect();
    svaf_autofocus::sequence::write_sequence(out, &frames)?;
    Ok(())
}

/// Every file under `dir` as (path relative to `base`, bytes), sorted by path.
fn read_tree(base: &Path, dir: &Path, files: &mut Vec<(String, Vec<u8>)>) -> Result<()> {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<_>>()?;
    entries.sort();
    for p in entries {
        if p.is_dir() {
            read_tree(base, &p, files)?;
        } else {
            let rel = p.strip_prefix(base)?.to_string_lossy().replace('\\', "/");
            files.push((rel, std::fs::read(&p)?));
        }
    }
    Ok(())
}

/// Write the three samples (see the module notes).
pub fn run(ctx: &Ctx) -> Result<StudyOut> {
    let scratch = svaf_calib::publish::cleanup::ScratchDir::new("svaf-sample-data")?;
    let tmp = scratch.path();
    let result = (|| -> Result<Vec<(String, Vec<u8>)>> {
        let samples: [(&str, fn(&Path) -> Result<()>); 3] = [
            ("replay_step_edge", replay_step_edge),
            ("replay_dual_pixel", replay_dual_pixel),
            ("sequence_moving_square", sequence_moving_square),
        ];
        for (k, (name, make)) in samples.iter().enumerate() {
            ctx.progress(k as f64 / 3.0, &format!("sample-data: {name}"));
            make(&tmp.join(name)).with_context(|| format!("writing {name}"))?;
        }
        let mut files = Vec::new();
        read_tree(tmp, tmp, &mut files)?;
        Ok(files)
    })();
    drop(scratch);
    Ok(StudyOut {
        title: "Sample data".into(),
        intro: "The shipped samples `measurements/replay_step_edge`, \
                `measurements/replay_dual_pixel` and `measurements/sequence_moving_square`, \
                regenerated (images within a few counts of the committed ones)."
            .into(),
        files: result?,
        seconds: 0.0,
    })
}
