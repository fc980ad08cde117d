//! Phase-detection autofocus (PDAF) on a scene folder: the simulated dual-pixel camera of the
//! prototype captures the scene, the loop estimates the disparity per region and refocuses
//! every pixel, and the depth RMSE against the scene's true depth is printed per capture.
//!
//! ```text
//! cargo run --release -p svaf-autofocus --example pdaf_scene -- [SCENE_DIR] [--start D]
//!     [--captures N] [--segments N] [--image-optimal]
//! ```
//!
//! * `SCENE_DIR`: a folder with `texture.png` and `diopter.png` (`Scene::load`); default the
//!   first frame of the shipped sequence, `measurements/sequence_moving_square/000` (a
//!   textured square at 3 D over a background at 1 D, 256x192).
//! * `--start D`: the first capture's uniform focus (dioptres, default 2).
//! * `--captures N`: captures (default 4); `--segments N`: superpixels (default 60).
//! * `--image-optimal`: also the RMSE against the image-optimal focus
//!   (`metrics::image_optimal_focus`: the focus each pixel's image wants, which near depth
//!   edges is not the true depth; 81 noiseless renders, a few seconds more).
use std::path::PathBuf;
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::pdaf::{self, DisparityGain, PdafParams};
use svaf_autofocus::simulator::{NoiseModel, Scene};
use svaf_autofocus::{metrics, Camera};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

struct Args {
    scene: PathBuf,
    start: f64,
    captures: usize,
    segments: usize,
    image_optimal: bool,
}

fn parse() -> Result<Args, String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut a = Args {
        scene: root.join("measurements/sequence_moving_square/000"),
        start: 2.0,
        captures: 4,
        segments: 60,
        image_optimal: false,
    };
    let mut it = std::env::args().skip(1);
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match arg.as_str() {
            "--start" => {
                a.start = value("--start")?
                    .parse()
                    .map_err(|e| format!("--start: {e}"))?
            }
            "--captures" => {
                a.captures = value("--captures")?
                    .parse()
                    .map_err(|e| format!("--captures: {e}"))?
            }
            "--segments" => {
                a.segments = value("--segments")?
                    .parse()
                    .map_err(|e| format!("--segments: {e}"))?
            }
            "--image-optimal" => a.image_optimal = true,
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
            eprintln!("{e}\nusage: pdaf_scene [SCENE_DIR] [--start D] [--captures N] [--segments N] [--image-optimal]");
            std::process::exit(2);
        }
    };
    let scene = Scene::load(&a.scene)?;
    let truth = scene.depth_d.clone();
    let (w, h) = truth.size();
    // The prototype's dual-pixel camera: geometric kernel, nominal calibration (focus offset
    // 2 D), detector noise on.
    let mut cam = DualPixelCamera::prototype(scene.clone(), Some(NoiseModel::default()), 1)?;
    let calib = Calibration::nominal(OpticsConfig::prototype(), 2.0);
    let gain = DisparityGain::from_calibration(&calib)?;
    let mut params = PdafParams {
        start_focus_d: Some(a.start),
        max_captures: a.captures,
        tolerance_d: 0.0,
        ..PdafParams::default()
    };
    params.regions.n_segments = a.segments;
    println!(
        "{}: {w}x{h}, true depth {:.2}-{:.2} D; start {} D, {} superpixels",
        a.scene.display(),
        truth.data.iter().copied().fold(f32::INFINITY, f32::min),
        truth.data.iter().copied().fold(f32::NEG_INFINITY, f32::max),
        a.start,
        a.segments
    );
    let t0 = std::time::Instant::now();
    let out = pdaf::run(&mut cam, gain, &params, None)?;
    let secs = t0.elapsed().as_secs_f64();
    let away = metrics::away_from_depth_edges(&truth, 0.3, 16);
    println!("capture  depth RMSE (D)  away from edges (D)  confident");
    for s in &out.history {
        println!(
            "{:7}  {:14.3}  {:19.3}  {:8.0} %",
            s.captures,
            metrics::rmse(&s.depth_d, &truth),
            metrics::rmse_masked(&s.depth_d, &truth, Some(&away)),
            100.0 * s.confident_fraction
        );
    }
    println!(
        "{:?} after {} captures ({secs:.2} s): depth RMSE {:.3} D",
        out.status,
        cam.captures(),
        metrics::rmse(&out.depth_d, &truth)
    );
    if a.image_optimal {
        let o = metrics::image_optimal_focus(&scene, 4, 0.05)?;
        println!(
            "image-optimal focus F*: {:.3} D RMS from the truth; the loop's map is {:.3} D from F*",
            metrics::rmse(&o.focus_d, &o.truth_d),
            metrics::rmse(&out.depth_d, &o.focus_d)
        );
    }
    Ok(())
}
