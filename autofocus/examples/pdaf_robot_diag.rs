//! Where the PDAF depth error on the robot scene comes from (diagnostic):
//! `cargo run --release -p svaf-autofocus --example pdaf_robot_diag -- [robot_dir] [start_d] [captures] [n_segments]`.
//! After each capture: RMSE and mean error by distance from depth edges, by true depth, by
//! local texture (standard deviation of the scene texture in a 9x9 window) and, beyond 64 px
//! from an edge, by region confidence; and the floor of a constant focus per region (each at
//! its mean true depth), overall and by distance from edges. `start_d` may be `truth` (start
//! from the true depth map: is it a fixed point?); `SURF_CONST=1` uses a constant focus per
//! region instead of the planar surface.
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams};
use svaf_autofocus::simulator::{NoiseModel, Scene};
use svaf_autofocus::{metrics, Camera};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn main() {
    let mut a = std::env::args().skip(1);
    let dir = a
        .next()
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    // `truth`: start from the true depth map (is it a fixed point of the loop?).
    let start_arg = a.next().unwrap_or_else(|| "2".into());
    let from_truth = start_arg == "truth";
    let start: f64 = if from_truth {
        2.0
    } else {
        start_arg.parse().unwrap()
    };
    let caps: usize = a.next().map(|s| s.parse().unwrap()).unwrap_or(4);
    let n_segments: usize = a.next().map(|s| s.parse().unwrap()).unwrap_or(600);
    let scene = Scene::load(std::path::Path::new(&dir)).expect("robot scene");
    let optics = OpticsConfig::prototype();
    let cal = Calibration::nominal(optics, 2.0);
    let truth = scene.depth_d.clone();
    let tex = scene.texture.clone();
    let (w, h) = truth.size();
    let mut cam = DualPixelCamera::prototype(scene, Some(NoiseModel::default()), 1).unwrap();
    let mut p = PdafParams {
        tolerance_d: 0.0,
        start_focus_d: Some(start),
        ..PdafParams::default()
    };
    p.regions.n_segments = n_segments;
    if std::env::var("SURF_CONST").is_ok() {
        p.surface = svaf_autofocus::pdaf::FocalSurface::Constant;
    }
    let mut lp = PdafLoop::new(
        cam.size(),
        cam.working_range_d(),
        DisparityGain::from_calibration(&cal).unwrap(),
        p,
    )
    .unwrap();
    if from_truth {
        lp.focus_d.data.copy_from_slice(&truth.data);
    }
    // Distance classes from depth edges.
    let masks: Vec<(String, Vec<bool>)> = {
        let m8 = metrics::away_from_depth_edges(&truth, 0.3, 8);
        let m16 = metrics::away_from_depth_edges(&truth, 0.3, 16);
        let m32 = metrics::away_from_depth_edges(&truth, 0.3, 32);
        let m64 = metrics::away_from_depth_edges(&truth, 0.3, 64);
        let m128 = metrics::away_from_depth_edges(&truth, 0.3, 128);
        let n = w * h;
        vec![
            ("edge <8px".into(), (0..n).map(|i| !m8[i]).collect()),
            (
                "edge 8-16".into(),
                (0..n).map(|i| m8[i] && !m16[i]).collect(),
            ),
            (
                "edge 16-32".into(),
                (0..n).map(|i| m16[i] && !m32[i]).collect(),
            ),
            (
                "edge 32-64".into(),
                (0..n).map(|i| m32[i] && !m64[i]).collect(),
            ),
            (
                "edge 64-128".into(),
                (0..n).map(|i| m64[i] && !m128[i]).collect(),
            ),
            ("edge >128".into(), m128.clone()),
        ]
    };
    let depth_masks: Vec<(String, Vec<bool>)> = (0..4)
        .map(|k| {
            (
                format!("true {k}-{} D", k + 1),
                truth
                    .data
                    .iter()
                    .map(|&d| d >= k as f32 && (d < (k + 1) as f32 || k == 3))
                    .collect(),
            )
        })
        .collect();
    let std9 = svaf_autofocus::cdaf::local_std(&tex, 4);
    let tex_masks: Vec<(String, Vec<bool>)> =
        [(0.0, 0.005), (0.005, 0.02), (0.02, 0.05), (0.05, 1.0)]
            .iter()
            .map(|&(lo, hi)| {
                (
                    format!("tex std {lo}-{hi}"),
                    std9.iter().map(|&s| s >= lo && s < hi).collect(),
                )
            })
            .collect();
    for _ in 0..caps {
        let s = lp.step(&mut cam).unwrap();
        let tot: f64 = s
            .depth_d
            .data
            .iter()
            .zip(&truth.data)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum();
        println!(
            "capture {} rmse {:.3} regions {} confident {:.2}",
            s.captures,
            metrics::rmse(&s.depth_d, &truth),
            s.n_regions,
            s.confident_fraction
        );
        // The floor of a constant focus per region: each region at its mean true depth.
        let seg = &s.regions;
        let means = svaf_autofocus::regions::mean_per_region(seg, &truth);
        let sq: Vec<f64> = seg
            .labels
            .iter()
            .zip(&truth.data)
            .map(|(&l, &d)| (d as f64 - means[l as usize]).powi(2))
            .collect();
        let floor = (sq.iter().sum::<f64>() / (w * h) as f64).sqrt();
        println!("  floor of these regions (each at its mean true depth): rmse {floor:.3}");
        for (name, m) in &masks {
            let (sq, n) = sq
                .iter()
                .zip(m)
                .filter(|(_, &k)| k)
                .fold((0.0f64, 0usize), |(s, n), (&e, _)| (s + e, n + 1));
            println!(
                "    floor {name:>12}: rmse {:.3}",
                (sq / n.max(1) as f64).sqrt()
            );
        }
        // Far from edges (beyond 64 px), by the region's confidence this capture.
        let conf = s.confidence();
        let m64 = &masks[masks.len() - 2].1;
        let m128 = &masks[masks.len() - 1].1;
        let conf_masks: Vec<(String, Vec<bool>)> = [(0.0, 0.3), (0.3, 0.7), (0.7, 1.01)]
            .iter()
            .map(|&(lo, hi)| {
                (
                    format!(">64px conf {lo}-{hi}"),
                    (0..w * h)
                        .map(|i| (m64[i] || m128[i]) && conf.data[i] >= lo && conf.data[i] < hi)
                        .collect(),
                )
            })
            .collect();
        for (name, m) in masks
            .iter()
            .chain(&depth_masks)
            .chain(&tex_masks)
            .chain(&conf_masks)
        {
            let (mut sq, mut sum, mut n) = (0.0f64, 0.0f64, 0usize);
            for (i, _) in m.iter().enumerate().filter(|(_, &k)| k) {
                let e = (s.depth_d.data[i] - truth.data[i]) as f64;
                sq += e * e;
                sum += e;
                n += 1;
            }
            let nn = n.max(1) as f64;
            println!(
                "  {name:>18}: share {:5.1} %  rmse {:.3}  bias {:+.3}  of total sq {:5.1} %",
                100.0 * n as f64 / (w * h) as f64,
                (sq / nn).sqrt(),
                sum / nn,
                100.0 * sq / tot
            );
        }
    }
}
