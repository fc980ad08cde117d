//! Contrast autofocus (CDAF) on a scene folder: the paper's spatially-varying contrast search
//! on the simulated camera of the prototype, with the depth RMSE against the scene's true depth
//! and the all-in-focus PSNR against the oracle (the noiseless render focused at every pixel's
//! true depth) after each iteration.
//!
//! ```text
//! cargo run --release -p svaf-autofocus --example cdaf_scene -- [SCENE_DIR] [--variant 3|2]
//!     [--segments N] [--iterations N]
//! ```
//!
//! * `SCENE_DIR`: a folder with `texture.png` and `diopter.png` (`Scene::load`); default the
//!   first frame of the shipped sequence, `measurements/sequence_moving_square/000` (a
//!   textured square at 3 D over a background at 1 D, 256x192).
//! * `--variant`: 3 captures per iteration, or 2 with the centre capture reused (default 3).
//! * `--segments N`: superpixels (default 100); `--iterations N`: iterations (default 5).
use std::path::PathBuf;
use svaf_autofocus::cdaf::{self, CdafParams, Variant};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig, SimulatedCamera};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

struct Args {
    scene: PathBuf,
    variant: Variant,
    segments: usize,
    iterations: usize,
}

fn parse() -> Result<Args, String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut a = Args {
        scene: root.join("measurements/sequence_moving_square/000"),
        variant: Variant::ThreeCapture,
        segments: 100,
        iterations: CdafParams::default().iterations,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match arg.as_str() {
            "--variant" => {
                a.variant = match value("--variant")?.as_str() {
                    "3" => Variant::ThreeCapture,
                    "2" => Variant::TwoCapture,
                    v => return Err(format!("--variant: 3 or 2, got {v}")),
                }
            }
            "--segments" => {
                a.segments = value("--segments")?
                    .parse()
                    .map_err(|e| format!("--segments: {e}"))?
            }
            "--iterations" => {
                a.iterations = value("--iterations")?
                    .parse()
                    .map_err(|e| format!("--iterations: {e}"))?
            }
            "-h" | "--help" => return Err(String::new()),
            s if s.starts_with("--") => return Err(format!("unknown flag {s}")),
            s => a.scene = PathBuf::from(s),
        }
    }
    Ok(a)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a = match parse() {
        Ok(a) => a,
        Err(e) => {
            eprintln!(
                "{e}\nusage: cdaf_scene [SCENE_DIR] [--variant 3|2] [--segments N] [--iterations N]"
            );
            std::process::exit(2);
        }
    };
    let scene = Scene::load(&a.scene)?;
    let truth = scene.depth_d.clone();
    let (w, h) = truth.size();
    // The prototype's camera: geometric kernel, nominal calibration (focus offset 2 D),
    // detector noise on (seed 7).
    let optics = OpticsConfig::prototype();
    let mut cam = SimulatedCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            noise: Some(NoiseModel::default()),
            seed: 7,
            ..SimConfig::default()
        },
    )?;
    let oracle = cam.render(&truth, PupilPart::Full)?;
    let params = CdafParams {
        variant: a.variant,
        n_segments: a.segments,
        iterations: a.iterations,
        ..CdafParams::default()
    };
    println!(
        "{}: {w}x{h}; {:?}, {} superpixels, {} iterations",
        a.scene.display(),
        a.variant,
        a.segments,
        a.iterations
    );
    let t0 = std::time::Instant::now();
    let out = cdaf::run(&mut cam, &params)?;
    let secs = t0.elapsed().as_secs_f64();
    println!("iteration  captures  depth RMSE (D)  AIF PSNR (dB)  AIF SSIM");
    for (i, r) in cdaf::accuracy(&out, &truth, &oracle).iter().enumerate() {
        println!(
            "{:9}  {:8}  {:14.3}  {:13.2}  {:8.3}",
            i + 1,
            r.captures,
            r.depth_rmse_d,
            r.aif_psnr_db,
            r.aif_ssim
        );
    }
    println!(
        "{} captures in {secs:.2} s; final depth RMSE {:.3} D",
        out.captures,
        svaf_autofocus::metrics::rmse(&out.depth_d, &truth)
    );
    Ok(())
}
