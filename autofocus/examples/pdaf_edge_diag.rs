//! Column profile of the PDAF depth estimate across a step edge (diagnostic):
//! `cargo run --release -p svaf-autofocus --example pdaf_edge_diag -- [start_d] [captures] [segments]`.
//! Prints, per capture, the mean estimate and confidence in 8-px column bins.
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams};
use svaf_autofocus::simulator::NoiseModel;
use svaf_autofocus::Camera;
use svaf_autofocus::{metrics, scenes};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn main() {
    let mut a = std::env::args().skip(1);
    let start: f64 = a.next().map(|s| s.parse().unwrap()).unwrap_or(2.0);
    let caps: usize = a.next().map(|s| s.parse().unwrap()).unwrap_or(4);
    let nseg: usize = a.next().map(|s| s.parse().unwrap()).unwrap_or(48);
    let optics = OpticsConfig::prototype();
    let cal = Calibration::nominal(optics, 2.0);
    let square = std::env::var("DIAG_SQUARE").is_ok();
    let scene = if square {
        svaf_autofocus::pdaf::moving_square(256, 192, 0, 64, 40.0, 0.0, 1.0, 3.0, 7)
    } else {
        let d: Vec<f32> = std::env::var("EDGE_D")
            .unwrap_or_else(|_| "0.8,3.1".into())
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        scenes::step_edge(256, 192, d[0], d[1], 5)
    };
    let truth = scene.depth_d.clone();
    let mut cam = DualPixelCamera::prototype(scene, Some(NoiseModel::default()), 1).unwrap();
    let mut p = PdafParams {
        tolerance_d: 0.0,
        max_captures: caps,
        start_focus_d: Some(start),
        ..PdafParams::default()
    };
    p.regions.n_segments = nseg;
    p.regions.merge = std::env::var("NOMERGE").is_err();
    let mut lp = PdafLoop::new(
        cam.size(),
        cam.working_range_d(),
        DisparityGain::from_calibration(&cal).unwrap(),
        p.clone(),
    )
    .unwrap();
    let history: Vec<_> = (0..caps).map(|_| lp.step(&mut cam).unwrap()).collect();
    let (w, h) = truth.size();
    if let Some(seg) = lp.last_regions() {
        // Regions along the middle row: label, x extent, and the share of its pixels left of
        // the edge.
        let y = h / 2;
        let mut l = String::new();
        for b in 0..w / 8 {
            l += &format!("{:5}", seg.labels[y * w + b * 8 + 4]);
        }
        println!("  label {l}");
        let mut seen = std::collections::BTreeSet::new();
        for x in 0..w {
            let lab = seg.labels[y * w + x];
            if seen.insert(lab) {
                let (mut n, mut nl, mut x0, mut x1) = (0, 0, w, 0);
                for (i, &q) in seg.labels.iter().enumerate() {
                    if q == lab {
                        n += 1;
                        nl += ((i % w) < w / 2) as usize;
                        x0 = x0.min(i % w);
                        x1 = x1.max(i % w);
                    }
                }
                println!(
                    "  region {lab}: x {x0}..{x1}, {n} px, {:.0} % left of the edge",
                    100.0 * nl as f64 / n as f64
                );
            }
        }
    }
    for s in &history {
        println!(
            "capture {} rmse {:.3} regions {} confident {:.2}",
            s.captures,
            metrics::rmse(&s.depth_d, &truth),
            s.n_regions,
            s.confident_fraction
        );
        if square {
            let (mut si, mut ni, mut so, mut no) = (0.0, 0, 0.0, 0);
            for (d, t) in s.depth_d.data.iter().zip(&truth.data) {
                if *t > 2.0 {
                    si += *d as f64;
                    ni += 1;
                } else {
                    so += *d as f64;
                    no += 1;
                }
            }
            println!(
                "  square mean {:.2}, background mean {:.2}",
                si / ni as f64,
                so / no as f64
            );
        }
        let conf = s.confidence();
        let mut line_d = String::new();
        let mut line_c = String::new();
        for b in 0..w / 8 {
            let (mut sd, mut sc) = (0.0, 0.0);
            for y in 0..h {
                for x in b * 8..b * 8 + 8 {
                    sd += s.depth_d.get(x, y) as f64;
                    sc += conf.get(x, y) as f64;
                }
            }
            let n = (8 * h) as f64;
            line_d += &format!("{:5.2}", sd / n);
            line_c += &format!("{:5.2}", sc / n);
        }
        println!("  depth {line_d}");
        println!("  conf  {line_c}");
    }
}
