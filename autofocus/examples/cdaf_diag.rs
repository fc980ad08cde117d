//! Where the CDAF depth error is: robot scene error broken down by true depth, texture, distance
//! to depth edges (in units of blur reach), per iteration; and a focal-stack ceiling (uniform
//! captures every 0.05 D, per-superpixel argmax of the measure) that separates what the measure
//! and the physics give from what the search loses.
//!
//! ```text
//! cargo run --release -p svaf-autofocus --example cdaf_diag -- ROBOT_DIR [SEGMENTS] [MEASURE] [3|2] [stack]
//! ```
use std::path::Path;
use svaf_autofocus::cdaf::{self, CdafParams, Variant};
use svaf_autofocus::focus::by_name;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::image::GreyImage;
use svaf_autofocus::kernel::{BlurKernel, PupilPart};
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig, SimulatedCamera};
use svaf_autofocus::Camera;
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn stats(est: &GreyImage, truth: &GreyImage, mask: &[bool]) -> (f64, f64, f64) {
    let (mut s2, mut s1, mut n) = (0.0, 0.0, 0usize);
    for i in 0..mask.len() {
        if mask[i] {
            let e = (est.data[i] - truth.data[i]) as f64;
            s2 += e * e;
            s1 += e;
            n += 1;
        }
    }
    let n_f = n.max(1) as f64;
    ((s2 / n_f).sqrt(), s1 / n_f, n as f64 / mask.len() as f64)
}

fn row(name: &str, est: &GreyImage, truth: &GreyImage, mask: &[bool]) {
    let (r, b, f) = stats(est, truth, mask);
    let (mut s2, mut n) = (0.0, 0usize);
    for i in 0..mask.len() {
        if mask[i] {
            let e = (est.data[i] - truth.data[i]) as f64;
            s2 += e * e;
            n += 1;
        }
    }
    let tot: f64 = est
        .data
        .iter()
        .zip(&truth.data)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum();
    println!(
        "| {name} | {:.1} % | {r:.3} | {b:+.3} | {:.1} % |",
        100.0 * f,
        100.0 * s2 / tot.max(1e-30)
    );
    let _ = n;
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let segments: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(600);
    let measure = args.get(3).cloned().unwrap_or_else(|| "tenengrad".into());
    let variant = match args.get(4).map(|s| s.as_str()) {
        Some("2") => Variant::TwoCapture,
        _ => Variant::ThreeCapture,
    };
    let do_stack = args.get(5).map(|s| s == "stack").unwrap_or(false);
    let scene = Scene::load(Path::new(&dir)).expect("scene");
    let truth = scene.depth_d.clone();
    let tex = scene.texture.clone();
    let (w, h) = truth.size();
    let n = w * h;
    let optics = OpticsConfig::prototype();
    let kernel = GeometricKernel::new(optics);
    let px_per_d = kernel.blur_radius_px(1.0);
    let mut cam = SimulatedCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            noise: Some(NoiseModel::default()),
            seed: std::env::var("CDAF_SEED")
                .ok()
                .and_then(|v| v.parse().ok())
                .unwrap_or(7),
            ..SimConfig::default()
        },
    )
    .expect("camera");
    let p = CdafParams {
        variant,
        n_segments: segments,
        measure: measure.parse().expect("a focus measure name"),
        ..CdafParams::default()
    };
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
    let mut p = p;
    if let Some(v) = env("CDAF_REFINE") {
        p.refine = v != 0.0;
    }
    if let Some(v) = env("CDAF_PRESMOOTH") {
        p.presmooth_px_per_d = v;
    }
    if let Some(v) = env("CDAF_ITER") {
        p.iterations = v as usize;
    }
    if let Some(v) = env("CDAF_RESEG") {
        p.resegment = v != 0.0;
    }
    if let Some(v) = env("CDAF_MINORITY") {
        p.keep_minority_frac = v;
    }
    if let Some(v) = env("CDAF_COMPACT") {
        p.compactness = v as f32;
    }
    eprintln!("{p:?}");
    let t0 = std::time::Instant::now();
    let out = cdaf::run(&mut cam, &p).expect("cdaf");
    eprintln!("cdaf {:.1} s", t0.elapsed().as_secs_f64());
    println!("blur radius {px_per_d:.2} px/D; {segments} segments, {measure}, {variant:?}");

    // Masks.
    let all = vec![true; n];
    let bins: Vec<(String, Vec<bool>)> = (0..4)
        .map(|b| {
            (
                format!("true depth {b}-{} D", b + 1),
                truth
                    .data
                    .iter()
                    .map(|&d| (d as usize).min(3) == b)
                    .collect(),
            )
        })
        .collect();
    let local_std = |r: usize| -> Vec<f32> {
        cdaf::local_std(&tex, r)
            .into_iter()
            .map(|s| s as f32)
            .collect()
    };
    let sd = local_std(4);
    let reach = cdaf::edge_reach_mask(&truth, px_per_d, 1.0);
    println!();
    println!("| pixels | share | RMSE (D) | bias (D) | share of squared error |");
    println!("| --- | --- | --- | --- | --- |");
    for (name, est) in [
        ("final (filled)", &out.depth_d),
        ("final (searched, unfilled)", &out.searched_depth_d),
    ] {
        println!("| **{name}** | | | | |");
        row("all", est, &truth, &all);
        for (nm, m) in &bins {
            row(nm, est, &truth, m);
        }
        for t in [0.002f32, 0.005, 0.01, 0.02] {
            let m: Vec<bool> = sd.iter().map(|&s| s < t).collect();
            row(&format!("texture std(9x9) < {t}"), est, &truth, &m);
        }
        let m: Vec<bool> = reach.clone();
        row("within blur reach of a depth edge", est, &truth, &m);
        let m: Vec<bool> = reach
            .iter()
            .zip(&sd)
            .map(|(&r, &s)| !r && s >= 0.005)
            .collect();
        row("textured (std >= 0.005) and off edges", est, &truth, &m);
        let conf: Vec<bool> = out.confidence.data.iter().map(|&c| c >= 0.1).collect();
        row("confidence >= 0.1", est, &truth, &conf);
        let nconf: Vec<bool> = conf.iter().map(|c| !c).collect();
        row("confidence < 0.1", est, &truth, &nconf);
    }
    // Segmentation-quantisation floor: each final superpixel at its median true depth.
    let seg = &out.segmentation;
    let mut per: Vec<Vec<f32>> = vec![Vec::new(); seg.n_labels];
    for i in 0..n {
        per[seg.labels[i] as usize].push(truth.data[i]);
    }
    let med: Vec<f64> = per
        .iter_mut()
        .map(|v| {
            v.sort_by(|a, b| a.total_cmp(b));
            v.get(v.len() / 2).copied().unwrap_or(0.0) as f64
        })
        .collect();
    let floor = cdaf::focus_map(seg, &med);
    println!();
    println!(
        "segmentation floor (final superpixels at their median true depth): RMSE {:.3} D",
        svaf_autofocus::metrics::rmse(&floor, &truth)
    );
    println!();
    println!("| iteration | captures | RMSE all | RMSE off-edge textured | RMSE near (>= 3 D) |");
    println!("| --- | --- | --- | --- | --- |");
    let good: Vec<bool> = reach
        .iter()
        .zip(&sd)
        .map(|(&r, &s)| !r && s >= 0.005)
        .collect();
    for (i, r) in out.history.iter().enumerate() {
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} |",
            i + 1,
            r.captures,
            stats(&r.depth_d, &truth, &all).0,
            stats(&r.depth_d, &truth, &good).0,
            stats(&r.depth_d, &truth, &bins[3].1).0
        );
    }
    let meas = cdaf::measurable_mask(&tex, &truth, px_per_d, 0.005);
    let (mut gross, mut nm, mut s2) = (0usize, 0usize, 0.0f64);
    for i in 0..n {
        if meas[i] {
            nm += 1;
            let e = (out.depth_d.data[i] - truth.data[i]).abs() as f64;
            if e > 0.5 {
                gross += 1;
            } else {
                s2 += e * e;
            }
        }
    }
    println!(
        "measurable pixels {:.1} %: RMSE {:.3} D, gross (> 0.5 D) {:.1} %, RMSE of the rest {:.3} D",
        100.0 * nm as f64 / n as f64,
        stats(&out.depth_d, &truth, &meas).0,
        100.0 * gross as f64 / nm.max(1) as f64,
        (s2 / (nm - gross).max(1) as f64).sqrt()
    );
    println!();
    println!("| iteration | 0-1 D | 1-2 D | 2-3 D | 3-4 D | within blur reach | off reach |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    let off: Vec<bool> = reach.iter().map(|r| !r).collect();
    for (i, r) in out.history.iter().enumerate() {
        let e: Vec<String> = bins
            .iter()
            .map(|(_, m)| m)
            .chain([&reach, &off])
            .map(|m| format!("{:.3}", stats(&r.depth_d, &truth, m).0))
            .collect();
        println!("| {} | {} |", i + 1, e.join(" | "));
    }
    // Pixels whose error grew by > 0.5 D from one iteration to the next: count and bounding box.
    for k in 1..out.history.len() {
        let (a, b) = (&out.history[k - 1].depth_d, &out.history[k].depth_d);
        let (mut cnt, mut x0, mut y0, mut x1, mut y1) = (0usize, w, h, 0usize, 0usize);
        let mut td = Vec::new();
        for i in 0..n {
            let ea = (a.data[i] - truth.data[i]).abs();
            let eb = (b.data[i] - truth.data[i]).abs();
            if eb - ea > 0.5 {
                cnt += 1;
                let (x, y) = (i % w, i / w);
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x);
                y1 = y1.max(y);
                td.push(truth.data[i]);
            }
        }
        td.sort_by(|p, q| p.total_cmp(q));
        println!(
            "iteration {} -> {}: {cnt} px ({:.2} %) got > 0.5 D worse, bbox ({x0},{y0})-({x1},{y1}), median true depth {:.2} D",
            k,
            k + 1,
            100.0 * cnt as f64 / n as f64,
            td.get(td.len() / 2).copied().unwrap_or(0.0)
        );
    }
    if !do_stack {
        return;
    }
    // Focal-stack ceiling on the final segmentation.
    let m = by_name(&measure).unwrap();
    let foci: Vec<f64> = (0..=80).map(|k| k as f64 * 0.05).collect();
    let mut best = vec![(f64::MIN, 0.0f64); seg.n_labels];
    let mut best_px = vec![(f32::MIN, 0.0f32); n];
    let mut curves0: Vec<Vec<f64>> = Vec::new();
    let mut curves3: Vec<Vec<f64>> = Vec::new();
    let t0 = std::time::Instant::now();
    for &f in &foci {
        let img = cam
            .capture(&GreyImage::filled(w, h, f as f32))
            .unwrap()
            .image;
        let s = m.region_scores(&img, seg);
        curves0.push(s.clone());
        curves3.push(m.region_scores(&cdaf::box_blur(&img, 3), seg));
        for l in 0..seg.n_labels {
            if s[l] > best[l].0 {
                best[l] = (s[l], f);
            }
        }
        // Per-pixel: tenengrad in a 15x15 window.
        let e = svaf_autofocus::baselines::focal_stack::laplacian_energy(&img);
        let e = cdaf::box_blur(&e, 7);
        for i in 0..n {
            if e.data[i] > best_px[i].0 {
                best_px[i] = (e.data[i], f as f32);
            }
        }
    }
    eprintln!("stack {:.1} s", t0.elapsed().as_secs_f64());
    let dff = cdaf::focus_map(seg, &best.iter().map(|b| b.1).collect::<Vec<_>>());
    let dff_px = GreyImage {
        width: w,
        height: h,
        data: best_px.iter().map(|b| b.1).collect(),
    };
    println!();
    println!("focal stack 81 x 0.05 D, argmax per final superpixel ({measure}) and per pixel (Laplacian energy, 15x15):");
    println!("| pixels | share | RMSE (D) | bias (D) | share of squared error |");
    println!("| --- | --- | --- | --- | --- |");
    for (name, est) in [("stack per superpixel", &dff), ("stack per pixel", &dff_px)] {
        println!("| **{name}** | | | | |");
        row("all", est, &truth, &all);
        for (nm, mm) in &bins {
            row(nm, est, &truth, mm);
        }
        row("within blur reach of a depth edge", est, &truth, &reach);
        row("textured (std >= 0.005) and off edges", est, &truth, &good);
    }
    // First-iteration choice among 1, 2, 3 D (uniform captures) per final superpixel.
    println!();
    println!("first-step choice among 1/2/3 D per final superpixel (uniform captures):");
    println!("| superpixels (median true depth) | n | smoothing r | chose 1 | chose 2 | chose 3 | full-curve argmax RMSE (D) |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    for (lo_d, hi_d) in [(0.0, 1.5), (1.5, 2.5), (2.5, 3.0), (3.0, 4.1)] {
        let ls: Vec<usize> = (0..seg.n_labels)
            .filter(|&l| med[l] >= lo_d && med[l] < hi_d)
            .collect();
        for (r, c) in [(0, &curves0), (3, &curves3)] {
            let mut cnt = [0usize; 3];
            let mut e2 = 0.0;
            for &l in &ls {
                let s1 = c[20][l];
                let s2 = c[40][l];
                let s3 = c[60][l];
                let k = if s1 > s2 && s1 >= s3 {
                    0
                } else if s3 > s2 && s3 > s1 {
                    2
                } else {
                    1
                };
                cnt[k] += 1;
                let am = (0..c.len())
                    .max_by(|&a, &b| c[a][l].total_cmp(&c[b][l]))
                    .unwrap();
                e2 += (foci[am] - med[l]).powi(2);
            }
            println!(
                "| {lo_d}-{hi_d} D | {} | {r} | {} | {} | {} | {:.3} |",
                ls.len(),
                cnt[0],
                cnt[1],
                cnt[2],
                (e2 / ls.len().max(1) as f64).sqrt()
            );
        }
    }
    // A few near superpixels' curves (every 0.25 D).
    let near: Vec<usize> = (0..seg.n_labels)
        .filter(|&l| med[l] >= 3.3)
        .take(6)
        .collect();
    for &l in &near {
        let c0: Vec<String> = (0..=16)
            .map(|k| format!("{:.2e}", curves0[k * 5][l]))
            .collect();
        let c3: Vec<String> = (0..=16)
            .map(|k| format!("{:.2e}", curves3[k * 5][l]))
            .collect();
        println!(
            "label {l} median {:.2} D size {}: r0 {}",
            med[l],
            per[l].len(),
            c0.join(" ")
        );
        println!("    r3 {}", c3.join(" "));
    }
    let _ = PupilPart::Full;
}
