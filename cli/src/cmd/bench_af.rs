//! Autofocus benchmarks for `svaf-calib bench` / `svaf-calib autofocus bench`.
//!
//! Each entry is `(kernel, size, median_ms)` over several runs, release build expected:
//! * `sim capture (geometric)`: one 1024x1024 capture of the robot scene (synthetic step edge
//!   if `../shared/data/scenes/robot` is not found), uniform focus 2 D, noise on;
//! * `slic (K=1000, m=10, 3 iter)`: SLIC on 1224x1024 RGB (robot texture mirrored to 1224 px);
//! * `cdaf 2-capture (5 iter)`: the whole search on a 256x256 step-edge scene.

use std::path::Path;
use std::time::Instant;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::superpixel::Slic;
use svaf_autofocus::{cdaf, scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn median_ms(n: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..n)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(|a, b| a.partial_cmp(b).expect("finite time"));
    t[n / 2]
}

fn robot_dir() -> Option<&'static Path> {
    [
        "../shared/data/scenes/robot",
        "../../shared/data/scenes/robot",
    ]
    .into_iter()
    .map(Path::new)
    .find(|p| p.join("texture.png").exists())
}

fn camera(scene: Scene) -> SimulatedCamera<GeometricKernel> {
    let optics = OpticsConfig::prototype();
    SimulatedCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig::default(),
    )
    .expect("benchmark camera")
}

/// Run the autofocus benchmarks: `(kernel, size, median_ms)`.
pub fn bench_autofocus() -> Vec<(String, String, f64)> {
    let mut out = Vec::new();
    let robot = robot_dir().and_then(|d| Scene::load(d).ok());
    let scene = robot
        .clone()
        .unwrap_or_else(|| scenes::step_edge(1024, 1024, 0.5, 3.0, 1));
    let (w, h) = scene.texture.size();
    let mut cam = camera(scene);
    let focus = GreyImage::filled(w, h, 2.0);
    let ms = median_ms(5, || {
        cam.capture(&focus).expect("capture");
    });
    let name = if robot.is_some() { "robot" } else { "step" };
    out.push((
        format!("sim capture (geometric, {name})"),
        format!("{w}x{h}"),
        ms,
    ));
    let rgb = match robot_dir().and_then(|d| image::open(d.join("texture.png")).ok()) {
        Some(t) => {
            let t = t.to_rgb8();
            let w0 = t.width();
            image::RgbImage::from_fn(1224, t.height(), |x, y| {
                *t.get_pixel(if x < w0 { x } else { 2 * w0 - 2 - x }, y)
            })
        }
        None => {
            let g = scenes::texture(1224, 1024, 3);
            image::RgbImage::from_fn(1224, 1024, |x, y| {
                let v = (g.get(x as usize, y as usize) * 255.0) as u8;
                image::Rgb([v, v, v])
            })
        }
    };
    let slic = Slic {
        n_segments: 1000,
        compactness: 10.0,
        max_iter: 3,
        ..Slic::default()
    };
    let ms = median_ms(7, || {
        std::hint::black_box(slic.segment_rgb8(&rgb));
    });
    out.push((
        "slic (K=1000, m=10, 3 iter)".into(),
        format!("{}x{}", rgb.width(), rgb.height()),
        ms,
    ));
    let ms = median_ms(3, || {
        let mut cam = camera(scenes::step_edge(256, 256, 0.8, 3.1, 2));
        let p = cdaf::CdafParams {
            variant: cdaf::Variant::TwoCapture,
            n_segments: 100,
            ..Default::default()
        };
        std::hint::black_box(cdaf::run(&mut cam, &p).expect("cdaf"));
    });
    out.push(("cdaf 2-capture (5 iter)".into(), "256x256".into(), ms));
    out
}
