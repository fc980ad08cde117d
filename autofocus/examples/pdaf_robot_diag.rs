//! Where the PDAF depth error on the robot scene comes from (diagnostic):
//! `cargo run --release -p svaf-autofocus --example pdaf_robot_diag -- [robot_dir] [start_d] [captures] [n_segments]`.
//! After each capture: RMSE and mean error by distance from depth edges, by true depth, by
//! local texture (standard deviation of the scene texture in a 9x9 window) and, beyond 64 px
//! from an edge, by region confidence; and the floor of a constant focus per region (each at
//! its mean true depth), overall and by distance from edges. `start_d` may be `truth` (start
//! from the true depth map: is it a fixed point?); `SURF_CONST=1` uses a constant focus per
//! region instead of the planar surface. `REGIONS=1`: after each capture, the worst interior
//! confident regions (needed against applied correction) and the share of pixels moved the
//! wrong way; `PROBE=1`: under the final map, what those regions read noiselessly (pyramid and
//! brute force) and with noise; `REGION=k`: region `k`'s box and raw estimates each capture
//! (`CURVE=1`: and its cost by shift, with the pixels left inside the image); `EDGE_PROBE=k`
//! (with `EDGE_GAIN`, `EDGE_STEP`): the edge probe after update `k`. `RESEG_AT=k,..`: segment
//! capture `k` (from 1) anew ([`PdafLoop::resegment_next`]).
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
    let probe_scene = scene.clone();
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
    // Edge probe ([`PdafParams::edge_probe_after`]): `EDGE_PROBE=k`, `EDGE_GAIN`, `EDGE_STEP`.
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    if let Some(k) = env("EDGE_PROBE") {
        p.edge_probe_after = k as usize;
    }
    if let Some(g) = env("EDGE_GAIN") {
        p.edge_probe_gain = g;
    }
    if let Some(d) = env("EDGE_STEP") {
        p.edge_probe_step_d = d;
    }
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
    let show_regions = std::env::var("REGIONS").is_ok();
    let mut quiet = DualPixelCamera::prototype(probe_scene.clone(), None, 0).unwrap();
    let mut last = None;
    let reseg: Vec<usize> = std::env::var("RESEG_AT")
        .map(|v| v.split(',').filter_map(|k| k.parse().ok()).collect())
        .unwrap_or_default();
    for c in 0..caps {
        if reseg.contains(&(c + 1)) {
            lp.resegment_next();
        }
        let old = lp.focus_d.clone();
        let s = lp.step(&mut cam).unwrap();
        last = Some(s.clone());
        // (Region ids are per segmentation: the coarse first one has fewer.)
        if let Some(id) = std::env::var("REGION")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&id| id < s.regions.n_labels)
        {
            // One region under the focus this step measured with: bounding box and raw estimate.
            let seg = &s.regions;
            let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
            for (i, &l) in seg.labels.iter().enumerate() {
                if l as usize == id {
                    x0 = x0.min(i % w);
                    x1 = x1.max(i % w);
                    y0 = y0.min(i / w);
                    y1 = y1.max(i / w);
                }
            }
            let cap = quiet.capture(&old).unwrap();
            let dp = svaf_autofocus::disparity::DisparityParams {
                max_disparity_px: lp.params.disparity.max_disparity_px,
                ..Default::default()
            };
            for name in ["pyramid", "brute-force"] {
                let e = svaf_autofocus::disparity::by_name(name)
                    .unwrap()
                    .estimate(
                        cap.left.as_ref().unwrap(),
                        cap.right.as_ref().unwrap(),
                        seg,
                        &dp,
                    )
                    .unwrap();
                println!(
                    "  region {id} x {x0}..{x1} y {y0}..{y1}: {name} {:?}",
                    e[id]
                );
            }
            if std::env::var("CURVE").is_ok() {
                // The region's plain mean cost over the pixels whose partner is inside, by shift.
                let (l, r) = (cap.left.as_ref().unwrap(), cap.right.as_ref().unwrap());
                let m = dp.max_disparity_px as i64;
                let mut line = String::new();
                for d in (-m..=m).step_by(4) {
                    let (mut sq, mut n) = (0.0f64, 0usize);
                    for (i, &lab) in seg.labels.iter().enumerate() {
                        let (x, y) = ((i % w) as i64, i / w);
                        if lab as usize != id || x + d < 0 || x + d >= w as i64 {
                            continue;
                        }
                        let e = (l.get(x as usize, y) - r.get((x + d) as usize, y)) as f64;
                        sq += e * e;
                        n += 1;
                    }
                    if n > 0 {
                        line += &format!(" {d}:{:.1e}/{n}", sq / n as f64);
                    }
                }
                println!("    cost/overlap:{line}");
            }
        }
        if show_regions {
            print_interior_regions(
                &s,
                &old,
                &truth,
                &masks[masks.len() - 2].1,
                &masks[masks.len() - 1].1,
            );
        }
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
        // By the region's flags: what the loop says it could not measure.
        {
            let fl = s.flags();
            for (name, pick) in [
                ("unflagged", 0u8),
                ("low texture", svaf_autofocus::pdaf::flags::LOW_TEXTURE),
                ("saturated", svaf_autofocus::pdaf::flags::SATURATED),
                ("coarse", svaf_autofocus::pdaf::flags::COARSE),
                ("beyond linear", svaf_autofocus::pdaf::flags::BEYOND_LINEAR),
                ("oscillating", svaf_autofocus::pdaf::flags::OSCILLATING),
            ] {
                let (mut sq, mut n) = (0.0f64, 0usize);
                for i in 0..w * h {
                    let hit = if pick == 0 {
                        fl[i] == 0
                    } else {
                        fl[i] & pick != 0
                    };
                    if hit {
                        sq += ((s.depth_d.data[i] - truth.data[i]) as f64).powi(2);
                        n += 1;
                    }
                }
                println!(
                    "  flags {name:>13}: share {:5.1} %  rmse {:.3}  of total sq {:5.1} %",
                    100.0 * n as f64 / (w * h) as f64,
                    (sq / n.max(1) as f64).sqrt(),
                    100.0 * sq / tot
                );
            }
        }
        // The floor of a constant focus per region: each region at its mean true depth.
        let (sq, _) = metrics::region_oracle_sq(&s.regions, &truth);
        println!(
            "  floor of these regions (each at its mean true depth): rmse {:.3}",
            metrics::rms_of_sq(&sq, None)
        );
        for (name, m) in &masks {
            println!(
                "    floor {name:>12}: rmse {:.3}",
                metrics::rms_of_sq(&sq, Some(m))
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
    if std::env::var("PROBE").is_ok() {
        let s = last.expect("a capture");
        probe_final(
            &s,
            &lp,
            &mut quiet,
            probe_scene,
            &truth,
            &masks[masks.len() - 2].1,
            &masks[masks.len() - 1].1,
        );
    }
}

/// Interior (beyond 64 px from depth edges), confident regions, worst first: the correction
/// the step needed (truth - old focus) against the one it applied (new - old).
fn print_interior_regions(
    s: &svaf_autofocus::pdaf::Step,
    old: &svaf_autofocus::image::GreyImage,
    truth: &svaf_autofocus::image::GreyImage,
    m64: &[bool],
    m128: &[bool],
) {
    let seg = &s.regions;
    let n = seg.n_labels;
    let mut acc = vec![[0.0f64; 6]; n]; // n, truth, truth^2, old, new, interior
    for (i, &l) in seg.labels.iter().enumerate() {
        let a = &mut acc[l as usize];
        let t = truth.data[i] as f64;
        a[0] += 1.0;
        a[1] += t;
        a[2] += t * t;
        a[3] += old.data[i] as f64;
        a[4] += s.depth_d.data[i] as f64;
        a[5] += (m64[i] || m128[i]) as u8 as f64;
    }
    let mut rows: Vec<(usize, [f64; 6])> = (0..n)
        .map(|r| {
            let a = acc[r];
            let c = a[0].max(1.0);
            let t = a[1] / c;
            (
                r,
                [
                    c,
                    t,
                    (a[2] / c - t * t).max(0.0).sqrt(),
                    a[3] / c,
                    a[4] / c,
                    a[5] / c,
                ],
            )
        })
        .filter(|(r, a)| a[5] > 0.9 && s.region_confidence[*r] >= 0.7f32)
        .collect();
    // All regions: how many pixels moved the wrong way, or overshot by more than 0.3 D.
    let (mut wrong, mut over, mut tot) = (0.0f64, 0.0f64, 0.0f64);
    for a in &acc {
        let c = a[0].max(1.0);
        let (need, applied) = (a[1] / c - a[3] / c, a[4] / c - a[3] / c);
        tot += a[0];
        if need * applied < 0.0 && applied.abs() > 0.2 {
            wrong += a[0];
        } else if (applied - need).abs() > 0.3 && applied.abs() > need.abs() {
            over += a[0];
        }
    }
    println!(
        "  regions moved the wrong way by > 0.2 D: {:.1} % of pixels; overshot by > 0.3 D: {:.1} %",
        100.0 * wrong / tot,
        100.0 * over / tot
    );
    rows.sort_by(|x, y| {
        let k = |a: &[f64; 6]| (a[1] - a[4]).abs() * a[0].sqrt();
        k(&y.1).total_cmp(&k(&x.1))
    });
    println!(
        "  interior confident regions, worst: id n_px truth(std) old new needed applied conf flags"
    );
    for (r, a) in rows.iter().take(12) {
        println!(
            "    {r:4} {:6} {:.3}({:.3}) {:.3} {:.3} {:+.3} {:+.3} {:.2} {:02x}",
            a[0] as usize,
            a[1],
            a[2],
            a[3],
            a[4],
            a[1] - a[3],
            a[4] - a[3],
            s.region_confidence[*r],
            s.region_flags[*r]
        );
    }
}

/// Under the loop's final focus map and regions: what the worst interior confident regions
/// read (pyramid and brute force, noiseless on `quiet`, and noisy) against what they need.
fn probe_final(
    s: &svaf_autofocus::pdaf::Step,
    lp: &PdafLoop,
    quiet: &mut DualPixelCamera<svaf_autofocus::geometric_kernel::GeometricKernel>,
    scene: Scene,
    truth: &svaf_autofocus::image::GreyImage,
    m64: &[bool],
    m128: &[bool],
) {
    use svaf_autofocus::disparity::{self, DisparityParams};
    let seg = &s.regions;
    let focus = lp.focus_d.clone();
    let mt = svaf_autofocus::regions::mean_per_region(seg, truth);
    let mf = svaf_autofocus::regions::mean_per_region(seg, &focus);
    let mut inside = vec![0usize; seg.n_labels];
    let mut cnt = vec![0usize; seg.n_labels];
    for (i, &l) in seg.labels.iter().enumerate() {
        inside[l as usize] += (m64[i] || m128[i]) as usize;
        cnt[l as usize] += 1;
    }
    let mut noisy = DualPixelCamera::prototype(scene, Some(NoiseModel::default()), 7).unwrap();
    let gain =
        DisparityGain::from_calibration(&Calibration::nominal(OpticsConfig::prototype(), 2.0))
            .unwrap();
    let dp = DisparityParams {
        max_disparity_px: 40,
        ..DisparityParams::default()
    };
    let cq = quiet.capture(&focus).unwrap();
    let cn = noisy.capture(&focus).unwrap();
    let mut reads = Vec::new();
    for (est, cap) in [("pyramid", &cq), ("brute-force", &cq), ("pyramid", &cn)] {
        let e = disparity::by_name(est).unwrap();
        reads.push(
            e.estimate(
                cap.left.as_ref().unwrap(),
                cap.right.as_ref().unwrap(),
                seg,
                &dp,
            )
            .unwrap(),
        );
    }
    let mut rows: Vec<usize> = (0..seg.n_labels)
        .filter(|&r| inside[r] as f64 > 0.9 * cnt[r] as f64 && s.region_confidence[r] >= 0.7f32)
        .collect();
    rows.sort_by(|&a, &b| {
        let k = |r: usize| (mt[r] - mf[r]).abs() * (cnt[r] as f64).sqrt();
        k(b).total_cmp(&k(a))
    });
    println!("probe under the final map: id n_px needed | read D (conf): pyr quiet, brute quiet, pyr noisy");
    for &r in rows.iter().take(15) {
        let g = gain.px_per_d_at_focus(mf[r]);
        let mut line = format!("  {r:4} {:6} {:+.3} |", cnt[r], mt[r] - mf[r]);
        for e in &reads {
            line += &format!(" {:+.3} ({:.2})", e[r].disparity_px / g, e[r].confidence);
        }
        println!("{line}");
    }
}
