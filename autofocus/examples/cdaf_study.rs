//! CDAF accuracy study: robot + synthetic scenes, 3- and 2-capture variants, against an oracle
//! focused at every pixel's true depth; a noise sweep; a grating whose contrast is not unimodal.
//!
//! ```text
//! cargo run --release -p svaf-autofocus --example cdaf_study [ROBOT_DIR] [CHART_PNG]
//! ```
//! Prints markdown tables; writes the chart (default `autofocus/docs/cdaf_accuracy.png`).
use plotters::prelude::*;
use std::path::Path;
use svaf_autofocus::cdaf::{self, Accuracy, CdafParams, Variant};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::{BlurKernel, PupilPart};
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::{metrics, scenes, Camera};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// Defaults, with exploration overrides from the environment (`CDAF_PRESMOOTH`, `CDAF_RESEG`,
/// `CDAF_MINORITY`, `CDAF_MEASURE`); the published tables use none.
fn base_params() -> CdafParams {
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let mut p = CdafParams::default();
    if let Some(v) = env("CDAF_PRESMOOTH") {
        p.presmooth_px_per_d = v;
    }
    if let Some(v) = env("CDAF_RESEG") {
        p.resegment = v != 0.0;
    }
    if let Some(v) = env("CDAF_MINORITY") {
        p.keep_minority_frac = v;
    }
    if let Ok(m) = std::env::var("CDAF_MEASURE") {
        p.measure = m.parse().expect("CDAF_MEASURE: a focus measure name");
    }
    p
}

/// Texture standard deviation (9x9 box) below which a pixel counts as textureless.
const MIN_TEXTURE_STD: f64 = 0.005;

fn camera(scene: Scene, noise: Option<NoiseModel>, seed: u64) -> SimulatedCamera<GeometricKernel> {
    let optics = OpticsConfig::prototype();
    SimulatedCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            noise,
            seed,
            ..SimConfig::default()
        },
    )
    .expect("camera")
}

struct Run {
    scene: String,
    variant: Variant,
    acc: Vec<Accuracy>,
    /// Per iteration: depth RMSE over the measurable pixels ([`cdaf::measurable_mask`]).
    rmse_measurable: Vec<f64>,
    measurable_share: f64,
    rmse_confident: f64,
}

fn study(name: &str, scene: Scene, segments: usize, variant: Variant) -> Run {
    let truth = scene.depth_d.clone();
    let mut cam = camera(scene, Some(NoiseModel::default()), 7);
    let oracle = cam.render(&truth, PupilPart::Full).expect("oracle");
    let p = CdafParams {
        variant,
        n_segments: segments,
        ..base_params()
    };
    let t0 = std::time::Instant::now();
    let out = cdaf::run(&mut cam, &p).expect("cdaf");
    eprintln!("{name} {variant:?}: {:.1} s", t0.elapsed().as_secs_f64());
    let acc = cdaf::accuracy(&out, &truth, &oracle);
    let mask: Vec<bool> = out.confidence.data.iter().map(|&c| c >= 0.1).collect();
    let px_per_d = cam.kernel.blur_radius_px(1.0);
    let meas = cdaf::measurable_mask(&cam.scene.texture, &truth, px_per_d, MIN_TEXTURE_STD);
    let rmse_measurable = out
        .history
        .iter()
        .map(|r| metrics::rmse_masked(&r.depth_d, &truth, Some(&meas)))
        .collect();
    Run {
        scene: name.into(),
        variant,
        acc,
        rmse_measurable,
        measurable_share: meas.iter().filter(|&&m| m).count() as f64 / meas.len() as f64,
        rmse_confident: metrics::rmse_masked(&out.depth_d, &truth, Some(&mask)),
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let robot_dir = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let chart = args
        .get(2)
        .cloned()
        .unwrap_or_else(|| "autofocus/docs/cdaf_accuracy.png".into());
    let mut list: Vec<(String, Scene, usize)> = Vec::new();
    match Scene::load(Path::new(&robot_dir)) {
        Ok(s) => list.push(("robot 1024x1024".into(), s, 600)),
        Err(e) => eprintln!("robot scene not loaded: {e}"),
    }
    list.push((
        "tilted plane 512x384 (1-3 D)".into(),
        scenes::tilted_plane(512, 384, 1.0, 3.0, 11),
        300,
    ));
    list.push((
        "step edge 512x384 (0.8 / 3.1 D)".into(),
        scenes::step_edge(512, 384, 0.8, 3.1, 12),
        300,
    ));
    list.push((
        "textureless 384x384".into(),
        scenes::textureless(384, 384, 13).0,
        250,
    ));
    let mut runs = Vec::new();
    for (name, scene, k) in &list {
        for v in [Variant::ThreeCapture, Variant::TwoCapture] {
            runs.push(study(name, scene.clone(), *k, v));
        }
    }
    // Oracle noise floor: a noisy capture at the true depth against the noiseless one.
    println!(
        "| scene | variant | iteration | captures | depth RMSE (D) | measurable RMSE (D) | AIF PSNR (dB) | AIF SSIM |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for r in &runs {
        for (i, a) in r.acc.iter().enumerate() {
            println!(
                "| {} | {} | {} | {} | {:.3} | {:.3} | {:.2} | {:.3} |",
                r.scene,
                if r.variant == Variant::ThreeCapture {
                    "3-capture"
                } else {
                    "2-capture"
                },
                i + 1,
                a.captures,
                a.depth_rmse_d,
                r.rmse_measurable[i],
                a.aif_psnr_db,
                a.aif_ssim
            );
        }
    }
    println!();
    println!("| scene | variant | final depth RMSE, confident pixels (D) | measurable pixels |");
    println!("| --- | --- | --- | --- |");
    for r in &runs {
        println!(
            "| {} | {:?} | {:.3} | {:.1} % |",
            r.scene,
            r.variant,
            r.rmse_confident,
            100.0 * r.measurable_share
        );
    }
    for (name, scene, _) in &list {
        let truth = scene.depth_d.clone();
        let mut cam = camera(scene.clone(), Some(NoiseModel::default()), 99);
        let clean = cam.render(&truth, PupilPart::Full).unwrap();
        let noisy = cam.capture(&truth).unwrap().image;
        println!(
            "oracle noise floor {name}: PSNR {:.2} dB, SSIM {:.3}",
            metrics::psnr(&noisy, &clean, 1.0),
            metrics::ssim(&noisy, &clean, 1.0)
        );
    }
    // Noise sweep: step edge and tilted plane (256x192, 100 superpixels), both variants.
    println!();
    println!("| scene | full well (e-) | read noise (e-) | variant | captures | final depth RMSE (D) | measurable RMSE (D) | AIF PSNR (dB) |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (sname, make) in [
        (
            "step edge 256x192",
            Box::new(|| scenes::step_edge(256, 192, 0.8, 3.1, 21)) as Box<dyn Fn() -> Scene>,
        ),
        (
            "tilted plane 256x192",
            Box::new(|| scenes::tilted_plane(256, 192, 1.0, 3.0, 22)),
        ),
    ] {
        for fw in [100_000.0, 10_000.0, 1_000.0, 300.0, 100.0, 30.0, 10.0] {
            for variant in [Variant::ThreeCapture, Variant::TwoCapture] {
                let scene = make();
                let truth = scene.depth_d.clone();
                let noise = NoiseModel {
                    full_well_e: fw,
                    read_noise_e: 3.0,
                    bits: 10,
                };
                let mut cam = camera(scene, Some(noise), 3);
                let oracle = cam.render(&truth, PupilPart::Full).unwrap();
                let p = CdafParams {
                    variant,
                    n_segments: 100,
                    ..base_params()
                };
                let out = cdaf::run(&mut cam, &p).unwrap();
                let a = cdaf::accuracy(&out, &truth, &oracle);
                let l = a.last().unwrap();
                let meas = cdaf::measurable_mask(
                    &cam.scene.texture,
                    &truth,
                    cam.kernel.blur_radius_px(1.0),
                    MIN_TEXTURE_STD,
                );
                println!(
                    "| {sname} | {fw} | 3 | {} | {} | {:.3} | {:.3} | {:.2} |",
                    if variant == Variant::ThreeCapture {
                        "3-capture"
                    } else {
                        "2-capture"
                    },
                    l.captures,
                    l.depth_rmse_d,
                    metrics::rmse_masked(&out.depth_d, &truth, Some(&meas)),
                    l.aif_psnr_db
                );
            }
        }
    }
    // Grating: contrast is not unimodal in focus.
    println!();
    println!("| grating period (px) | true depth (D) | estimate (D, median) | error (D) |");
    println!("| --- | --- | --- | --- |");
    for period in [4.0f32, 8.0, 16.0] {
        let scene = scenes::grating(256, 128, period, 1.6);
        let mut cam = camera(scene, Some(NoiseModel::default()), 5);
        let out = cdaf::run(
            &mut cam,
            &CdafParams {
                n_segments: 60,
                ..base_params()
            },
        )
        .unwrap();
        let mut d = out.depth_d.data.clone();
        d.sort_by(|a, b| a.total_cmp(b));
        let med = d[d.len() / 2];
        println!("| {period} | 1.6 | {med:.3} | {:+.3} |", med - 1.6);
    }
    if let Err(e) = draw(&chart, &runs) {
        eprintln!("chart not written: {e}");
    } else {
        eprintln!("chart: {chart}");
    }
}

fn draw(path: &str, runs: &[Run]) -> Result<(), Box<dyn std::error::Error>> {
    let font = std::fs::read("/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf")?;
    plotters::style::register_font(
        "sans-serif",
        FontStyle::Normal,
        Box::leak(font.into_boxed_slice()),
    )
    .map_err(|_| "font")?;
    if let Some(d) = Path::new(path).parent() {
        std::fs::create_dir_all(d)?;
    }
    let root = BitMapBackend::new(path, (1200, 500)).into_drawing_area();
    root.fill(&WHITE)?;
    let (l, r) = root.split_horizontally(600);
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    let max_caps = runs
        .iter()
        .flat_map(|r| r.acc.iter().map(|a| a.captures))
        .max()
        .unwrap_or(15) as f64
        + 1.0;
    let max_rmse = runs
        .iter()
        .flat_map(|r| r.acc.iter().map(|a| a.depth_rmse_d))
        .fold(0.0, f64::max)
        * 1.1;
    let mut c = ChartBuilder::on(&l)
        .caption("depth RMSE vs captures", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max_caps, 0.0..max_rmse)?;
    c.configure_mesh()
        .x_desc("captures")
        .y_desc("RMSE (D)")
        .draw()?;
    let scenes: Vec<String> = {
        let mut s: Vec<String> = runs.iter().map(|r| r.scene.clone()).collect();
        s.dedup();
        s
    };
    for run in runs {
        let ci = scenes.iter().position(|s| *s == run.scene).unwrap_or(0);
        let col = colours[ci % colours.len()];
        let style = if run.variant == Variant::ThreeCapture {
            col.stroke_width(2)
        } else {
            col.mix(0.5).stroke_width(2)
        };
        let pts: Vec<(f64, f64)> = run
            .acc
            .iter()
            .map(|a| (a.captures as f64, a.depth_rmse_d))
            .collect();
        c.draw_series(LineSeries::new(pts.clone(), style))?
            .label(format!(
                "{} {}",
                run.scene,
                if run.variant == Variant::ThreeCapture {
                    "3-cap"
                } else {
                    "2-cap"
                }
            ))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], style));
        c.draw_series(pts.iter().map(|&p| Circle::new(p, 3, style.filled())))?;
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .label_font(("sans-serif", 11))
        .draw()?;
    let (pmin, pmax) = runs
        .iter()
        .flat_map(|r| r.acc.iter().map(|a| a.aif_psnr_db))
        .fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    let mut c = ChartBuilder::on(&r)
        .caption("all-in-focus PSNR vs oracle", ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..max_caps, (pmin - 1.0)..(pmax + 1.0))?;
    c.configure_mesh()
        .x_desc("captures")
        .y_desc("PSNR (dB)")
        .draw()?;
    for run in runs {
        let ci = scenes.iter().position(|s| *s == run.scene).unwrap_or(0);
        let col = colours[ci % colours.len()];
        let style = if run.variant == Variant::ThreeCapture {
            col.stroke_width(2)
        } else {
            col.mix(0.5).stroke_width(2)
        };
        let pts: Vec<(f64, f64)> = run
            .acc
            .iter()
            .map(|a| (a.captures as f64, a.aif_psnr_db))
            .collect();
        c.draw_series(LineSeries::new(pts.clone(), style))?;
        c.draw_series(pts.iter().map(|&p| Circle::new(p, 3, style.filled())))?;
    }
    root.present()?;
    Ok(())
}
