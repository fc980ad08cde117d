//! Autofocus benchmarks for `svaf-calib bench` / `svaf-calib autofocus bench`.
//!
//! Each entry is `(kernel, size, median_ms)` over several runs, release build expected:
//! * `sim capture (geometric)`: one 1024x1024 capture of the robot scene (synthetic step edge
//!   if `measurements/scenes/robot` is not found), uniform focus 2 D, noise on;
//! * `slic (K=1000, m=10, 10 iter)` and `(.., 3 iter)`: SLIC on 1224x1024 RGB (robot texture
//!   mirrored to 1224 px), boundary recall against the depth map's jumps > 0.1 D (2 px tolerance);
//! * `skimage slic (K=1000, m=10, 10 iter)`: scikit-image's `slic` on the same image in the same
//!   run (`autofocus/benches/slic_skimage.py`, its own median of 3), with its boundary recall by
//!   the same Rust code and the time ratio. The Python is `$SVAF_SKIMAGE_PYTHON`, else the first
//!   of `.venv-skimage/bin/python`, `/tmp/skenv/bin/python`, `python3` that imports skimage;
//!   without one the row says so;
//! * `cdaf 2-capture (5 iter)`: the whole search on a 256x256 step-edge scene;
//! * the simulator's and SLIC's stage rows of `bench_stages.rs` (far and spatially varying
//!   focus; Lab conversion, one round, connectivity).

use std::time::Instant;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::simulator::{Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::superpixel::{boundary::jumps, boundary_recall, Segmentation, Slic};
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
    t.sort_by(|a, b| a.total_cmp(b));
    t[n / 2]
}

use super::common::robot_dir;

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
    let robot = robot_dir().and_then(|d| Scene::load(&d).ok());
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
    out.extend(super::bench_stages::bench_sim(&mut cam, name));
    let robot_rgb = robot_dir().and_then(|d| {
        let t = image::open(d.join("texture.png")).ok()?.to_rgb8();
        let dep = image::open(d.join("diopter.png")).ok()?.to_luma8();
        Some((t, dep))
    });
    let (rgb, truth) = match robot_rgb {
        Some((t, dep)) => {
            let rgb = mirror_to(&t, 1224);
            let dep_rgb = image::RgbImage::from_fn(dep.width(), dep.height(), |x, y| {
                let v = dep.get_pixel(x, y)[0];
                image::Rgb([v, v, v])
            });
            let dep = mirror_to(&dep_rgb, 1224);
            // The robot's diopter.png: 8-bit, 0..255 = 0..4 D.
            let depth_d: Vec<f32> = dep.pixels().map(|p| p.0[0] as f32 / 255.0 * 4.0).collect();
            let truth = jumps(&depth_d, dep.width() as usize, dep.height() as usize, 0.1);
            (rgb, Some(truth))
        }
        None => {
            let g = scenes::texture(1224, 1024, 3);
            let rgb = image::RgbImage::from_fn(1224, 1024, |x, y| {
                let v = (g.get(x as usize, y as usize) * 255.0) as u8;
                image::Rgb([v, v, v])
            });
            (rgb, None)
        }
    };
    let size = format!("{}x{}", rgb.width(), rgb.height());
    let recall = |seg: &Segmentation| -> String {
        match &truth {
            Some(t) => match boundary_recall(seg, t, 2) {
                Some(r) => format!("{r:.4}"),
                None => "n/a (no boundaries)".into(),
            },
            None => "n/a (no robot scene)".into(),
        }
    };
    let mut svaf_10 = None;
    for iters in [10usize, 3] {
        let slic = Slic {
            n_segments: 1000,
            compactness: 10.0,
            max_iter: iters,
            ..Slic::default()
        };
        let mut seg = None;
        let ms = median_ms(7, || {
            seg = Some(std::hint::black_box(slic.segment_rgb8(&rgb)));
        });
        let seg = seg.expect("segmentation");
        let r = recall(&seg);
        if iters == 10 {
            svaf_10 = Some((ms, r.clone()));
        }
        out.push((
            format!("slic (K=1000, m=10, {iters} iter)"),
            format!("{size}, {} labels, recall {r}", seg.n_labels),
            ms,
        ));
    }
    out.extend(super::bench_stages::bench_slic_stages(&rgb));
    match skimage_slic(&rgb, 10) {
        Ok((sk_ms, labels)) => {
            let sseg = Segmentation::compact(labels, rgb.width() as usize, rgb.height() as usize);
            let (ms10, r10) = svaf_10.expect("10-iteration run");
            let rs = recall(&sseg);
            let diff = match (r10.parse::<f64>(), rs.parse::<f64>()) {
                (Ok(a), Ok(b)) => format!(", recall svaf vs skimage {:+.2} %", (a - b) / b * 100.0),
                _ => String::new(),
            };
            out.push((
                "skimage slic (K=1000, m=10, 10 iter)".into(),
                format!(
                    "{size}, {} labels, recall {rs}; svaf time = 1/{:.1}{diff}",
                    sseg.n_labels,
                    sk_ms / ms10
                ),
                sk_ms,
            ));
        }
        Err(e) => out.push(("skimage slic (not run)".into(), format!("{e:#}"), f64::NAN)),
    }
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

fn mirror_to(img: &image::RgbImage, w: u32) -> image::RgbImage {
    let w0 = img.width();
    image::RgbImage::from_fn(w, img.height(), |x, y| {
        *img.get_pixel(if x < w0 { x } else { 2 * w0 - 2 - x }, y)
    })
}

/// The Python that runs the scikit-image comparison (see the module notes).
fn skimage_python() -> anyhow::Result<std::path::PathBuf> {
    super::common::find_python(
        "SVAF_SKIMAGE_PYTHON",
        &[".venv-skimage/bin/python", "/tmp/skenv/bin/python"],
        "skimage, numpy",
        "e.g. python3 -m venv .venv-skimage && .venv-skimage/bin/pip install scikit-image",
    )
}

/// scikit-image's `slic` on `rgb` (median ms of its script's repeats, labels row-major).
fn skimage_slic(rgb: &image::RgbImage, max_iter: usize) -> anyhow::Result<(f64, Vec<u32>)> {
    use anyhow::Context;
    let py = skimage_python()?;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../autofocus/benches/slic_skimage.py"
    );
    super::common::run_peer_script(
        &py,
        script,
        "slic",
        |dir| {
            rgb.save(dir.join("input.png"))?;
            let params = serde_json::json!({"n_segments": 1000, "compactness": 10.0,
                "max_iter": max_iter, "repeats": 3});
            std::fs::write(dir.join("params.json"), params.to_string())?;
            Ok(())
        },
        |dir| {
            let timing: serde_json::Value =
                serde_json::from_str(&std::fs::read_to_string(dir.join("skimage_timing.json"))?)?;
            let ms = timing["median_ms"]
                .as_f64()
                .context("skimage_timing.json: median_ms")?;
            let arr: ndarray::Array2<u32> = ndarray_npy::read_npy(dir.join("skimage_labels.npy"))?;
            Ok((ms, arr.iter().copied().collect()))
        },
    )
}
