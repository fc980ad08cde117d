//! Is the true depth the best focus for the image next to a depth edge? (diagnostic):
//! `cargo run --release -p svaf-autofocus --example pdaf_image_optimal_focus -- [robot_dir|step] [start_d] [captures]`.
//!
//! The simulator gathers at the destination pixel: a pixel's value depends on the focus at that
//! pixel alone (a piecewise focus reproduces the uniform renders exactly; checked here again on
//! the composite below). So noiseless uniform renders at focus `F_k` (0.05 D steps over the
//! working range) give every pixel's value under any focus map on that grid, and the focus that
//! serves the image best at `p` can be read off them: `F*(p)` minimises the mean squared error
//! against a reference over the `(2r + 1)^2` window around `p` (`R=r`, default 4). The
//! reference is each pixel imaged in focus without its neighbours' light: the texture as a
//! flat scene at the pixel's true depth, rendered focused there (the same PSF and throughput as
//! the oracle, so away from edges `F*` is the truth). The scene's depth is first rounded to the
//! simulator's 0.1 D layers, which it renders at their mean depth anyway (by at most 0.05 D on
//! the robot; the step edge is already on them), so the truth is one of the foci. Within blur
//! reach of a depth edge a defocused neighbour's light spreads over `p`, and `F*` may leave the
//! truth.
//!
//! Then the PDAF loop runs (noisy camera, defaults, from `start_d`, `captures` updates), and
//! per band of distance from a depth edge (a jump above 0.3 D) the example prints: the RMS and
//! mean of `F* - truth` (positive: nearer), of the loop's final map against the truth and
//! against `F*`, and the PSNR against the reference of the noiseless renders under the truth
//! (the oracle), under `F*` and under the loop's final map (what a next capture would show). `step` runs the 256x192
//! 0.8 | 3.1 D step edge of `pdaf_edge_diag` (`EDGE_D=far,near`) instead of the robot.
//! `SAVE=dir` writes `image_optimal_focus.png` there: the truth, `F*` and the loop's map side
//! by side (0-4 D, black to white), then the loop's map minus `F*` (grey 0, white +1 D).
//! `LIST=k`: the loop's last regions by class (confident and more than 1 D from the truth,
//! unconfident, the rest) with their shares of the squared error, and the `k` regions that add
//! most to the error against `F*`, each with its mean focus after every update.
//! `EDGE_PROBE=k` turns the edge probe on after update `k` ([`PdafParams::edge_probe_after`]);
//! `FILL_GUARD=d` sets [`PdafParams::edge_fill_guard_d`] (0: off).
//! `DILATE=r1,r2,..`: the PSNR of the truth and of the loop's map each dilated toward the near
//! side (a grey maximum over the `(2r + 1)^2` square).
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::kernel::PupilPart;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams};
use svaf_autofocus::simulator::{NoiseModel, Scene, SimConfig};
use svaf_autofocus::{metrics, scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// Mean of `v` over the `(2r + 1)^2` window around each pixel, clipped to the image.
fn box_mean(v: &[f64], w: usize, h: usize, r: usize) -> Vec<f64> {
    let mut rows = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = v[y * w + a..=y * w + b].iter().sum::<f64>() / (b - a + 1) as f64;
        }
    }
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out[y * w + x] = (a..=b).map(|yy| rows[yy * w + x]).sum::<f64>() / (b - a + 1) as f64;
        }
    }
    out
}

/// Grey dilation (the nearest focus, the largest dioptre) over the `(2r + 1)^2` window.
fn max_filter(img: &GreyImage, r: usize) -> GreyImage {
    let (w, h) = img.size();
    let mut rows = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let (a, b) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = img.data[y * w + a..=y * w + b]
                .iter()
                .copied()
                .fold(f32::MIN, f32::max);
        }
    }
    GreyImage::from_fn(w, h, |x, y| {
        let (a, b) = (y.saturating_sub(r), (y + r).min(h - 1));
        (a..=b).map(|yy| rows[yy * w + x]).fold(f32::MIN, f32::max)
    })
}

/// PSNR (peak 1) over the mask.
fn psnr_masked(a: &GreyImage, b: &GreyImage, m: &[bool]) -> f64 {
    -20.0 * metrics::rmse_masked(a, b, Some(m)).log10()
}

/// RMS and mean of `a - b` over the mask.
fn diff(a: &GreyImage, b: &GreyImage, m: &[bool]) -> (f64, f64) {
    let (s, n) = a
        .data
        .iter()
        .zip(&b.data)
        .zip(m)
        .filter(|(_, &k)| k)
        .fold((0.0f64, 0usize), |(s, n), ((x, y), _)| {
            (s + (x - y) as f64, n + 1)
        });
    (metrics::rmse_masked(a, b, Some(m)), s / n.max(1) as f64)
}

fn main() {
    let mut a = std::env::args().skip(1);
    let which = a
        .next()
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let start: f64 = a.next().map(|s| s.parse().unwrap()).unwrap_or(2.0);
    let caps: usize = a.next().map(|s| s.parse().unwrap()).unwrap_or(4);
    let r: usize = std::env::var("R")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(4);
    let (scene, n_segments) = if which == "step" {
        let d: Vec<f32> = std::env::var("EDGE_D")
            .unwrap_or_else(|_| "0.8,3.1".into())
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        (scenes::step_edge(256, 192, d[0], d[1], 5), 48)
    } else {
        (
            Scene::load(std::path::Path::new(&which)).expect("robot scene"),
            PdafParams::default().regions.n_segments,
        )
    };
    // The depth on the simulator's 0.1 D layers (each layer renders at its pixels' mean depth;
    // on that grid the mean is the layer's own value), so that the truth is one of the stack's
    // foci and a flat scene at a pixel's depth renders its layer exactly.
    let mut scene = scene;
    let ds = SimConfig::default().depth_step_d;
    scene
        .depth_d
        .data
        .iter_mut()
        .for_each(|d| *d = ((*d as f64 / ds).round() * ds) as f32);
    let truth = scene.depth_d.clone();
    let tex = scene.texture.clone();
    let (w, h) = truth.size();
    let quiet = DualPixelCamera::prototype(scene.clone(), None, 0).unwrap();
    let (lo, hi) = quiet.working_range_d();
    // The focal stack and each pixel's windowed error at every focus.
    let steps = ((hi - lo) / 0.05).round() as usize;
    let foci: Vec<f64> = (0..=steps).map(|k| lo + k as f64 * 0.05).collect();
    // The reference: each pixel as a flat scene at its true depth images it in focus (the
    // same PSF and throughput, no neighbour's light): the render of the texture at uniform depth
    // and focus `F_k`, for the `F_k` nearest the pixel's depth.
    let nearest = |d: f32| (((d as f64 - lo) / 0.05).round().max(0.0) as usize).min(steps);
    let mut reference = GreyImage::filled(w, h, 0.0);
    let mut need = vec![false; foci.len()];
    truth.data.iter().for_each(|&d| need[nearest(d)] = true);
    for (k, &f) in foci.iter().enumerate().filter(|(k, _)| need[*k]) {
        let flat = Scene::new(tex.clone(), GreyImage::filled(w, h, f as f32)).unwrap();
        let img = DualPixelCamera::prototype(flat, None, 0)
            .unwrap()
            .render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)
            .unwrap();
        for (i, &d) in truth.data.iter().enumerate() {
            if nearest(d) == k {
                reference.data[i] = img.data[i];
            }
        }
    }
    // Per pixel: the least windowed error, its focus index, and the stack's value there.
    let mut best = vec![(f64::INFINITY, 0usize); w * h];
    let mut composite = GreyImage::filled(w, h, 0.0);
    for (k, &f) in foci.iter().enumerate() {
        let img = quiet
            .render(&GreyImage::filled(w, h, f as f32), PupilPart::Full)
            .unwrap();
        let sq: Vec<f64> = img
            .data
            .iter()
            .zip(&reference.data)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .collect();
        // Clipped at the image border (not `cdaf::box_blur`'s replicated one), as measured.
        for (i, e) in box_mean(&sq, w, h, r).into_iter().enumerate() {
            if e < best[i].0 {
                best[i] = (e, k);
                composite.data[i] = img.data[i];
            }
        }
    }
    let fstar = GreyImage {
        width: w,
        height: h,
        data: best.iter().map(|b| foci[b.1] as f32).collect(),
    };
    let direct = quiet.render(&fstar, PupilPart::Full).unwrap();
    let gather_err = composite
        .data
        .iter()
        .zip(&direct.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    println!(
        "{w}x{h}, {} foci {lo:.2}..{hi:.2} D, window {}x{}; the composite of the stack against \
         a render under F*: max |difference| {gather_err:.2e} (the destination gather)",
        foci.len(),
        2 * r + 1,
        2 * r + 1
    );
    // The loop.
    let optics = OpticsConfig::prototype();
    let cal = Calibration::nominal(optics, 2.0);
    let mut cam = DualPixelCamera::prototype(scene, Some(NoiseModel::default()), 1).unwrap();
    let mut p = PdafParams {
        tolerance_d: 0.0,
        start_focus_d: Some(start),
        max_captures: caps,
        ..PdafParams::default()
    };
    p.regions.n_segments = n_segments;
    if let Some(d) = std::env::var("FILL_GUARD")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        p.edge_fill_guard_d = d;
    }
    if let Some(k) = std::env::var("EDGE_PROBE")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        p.edge_probe_after = k;
    }
    let mut lp = PdafLoop::new(
        cam.size(),
        cam.working_range_d(),
        DisparityGain::from_calibration(&cal).unwrap(),
        p,
    )
    .unwrap();
    let mut last = None;
    let mut maps = Vec::new();
    for _ in 0..caps {
        last = Some(lp.step(&mut cam).unwrap());
        maps.push(lp.focus_d.clone());
    }
    let last = last.expect("at least one capture");
    let loop_map = lp.focus_d.clone();
    let oracle = quiet.render(&truth, PupilPart::Full).unwrap();
    let under_loop = quiet.render(&loop_map, PupilPart::Full).unwrap();
    println!(
        "loop from {start} D, {caps} captures: depth RMSE {:.3} D\n",
        metrics::rmse(&loop_map, &truth)
    );
    if let Ok(dir) = std::env::var("SAVE") {
        // Side by side, 0-4 D as black-white: the truth, F*, the loop's map, and the loop's
        // error against F* (grey 0; white +1 D nearer, black -1 D).
        let panels: [Box<dyn Fn(usize) -> f32>; 4] = [
            Box::new(|i| truth.data[i] / 4.0),
            Box::new(|i| fstar.data[i] / 4.0),
            Box::new(|i| loop_map.data[i] / 4.0),
            Box::new(|i| 0.5 + 0.5 * (loop_map.data[i] - fstar.data[i])),
        ];
        let img = image::GrayImage::from_fn(4 * w as u32, h as u32, |x, y| {
            let (k, x) = (x as usize / w, x as usize % w);
            image::Luma([(panels[k](y as usize * w + x).clamp(0.0, 1.0) * 255.0) as u8])
        });
        let path = std::path::Path::new(&dir).join("image_optimal_focus.png");
        img.save(&path).expect("png");
        println!("wrote {}", path.display());
    }
    if let Some(k) = std::env::var("LIST")
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
    {
        // The regions that add most to the squared error against F* after the last update.
        let seg = &last.regions;
        let nl = seg.n_labels;
        let (mut sq, mut sq_t, mut cnt) = (vec![0.0f64; nl], vec![0.0f64; nl], vec![0usize; nl]);
        let (mut st, mut sf, mut sl) = (vec![0.0f64; nl], vec![0.0f64; nl], vec![0.0f64; nl]);
        let mut bbox = vec![(usize::MAX, usize::MAX, 0usize, 0usize); nl];
        for (i, &l) in seg.labels.iter().enumerate() {
            let l = l as usize;
            let (x, y) = (i % w, i / w);
            sq[l] += ((loop_map.data[i] - fstar.data[i]) as f64).powi(2);
            sq_t[l] += ((loop_map.data[i] - truth.data[i]) as f64).powi(2);
            cnt[l] += 1;
            st[l] += truth.data[i] as f64;
            sf[l] += fstar.data[i] as f64;
            sl[l] += loop_map.data[i] as f64;
            let b = &mut bbox[l];
            *b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y));
        }
        let total: f64 = sq.iter().sum();
        // Classes: confident and more than 1 D from the truth on average (confidently wrong),
        // unconfident, the rest; each one's share of the pixels and of the squared error
        // against the truth and against F*.
        let total_t: f64 = sq_t.iter().sum();
        let class = |l: usize| {
            let c = cnt[l].max(1) as f64;
            if last.region_confidence[l] < lp.params.confidence_threshold as f32 {
                1
            } else if (sl[l] / c - st[l] / c).abs() > 1.0 {
                0
            } else {
                2
            }
        };
        for (k, name) in ["confident, > 1 D off", "unconfident", "the rest"]
            .iter()
            .enumerate()
        {
            let ls: Vec<usize> = (0..nl).filter(|&l| class(l) == k).collect();
            let px: usize = ls.iter().map(|&l| cnt[l]).sum();
            println!(
                "  {name}: {} regions, {:.1} % of the pixels, {:.1} % of the squared error against the truth, {:.1} % against F*",
                ls.len(),
                100.0 * px as f64 / (w * h) as f64,
                100.0 * ls.iter().map(|&l| sq_t[l]).sum::<f64>() / total_t,
                100.0 * ls.iter().map(|&l| sq[l]).sum::<f64>() / total,
            );
        }
        let mut order: Vec<usize> = (0..nl).collect();
        order.sort_by(|&a, &b| sq[b].total_cmp(&sq[a]));
        println!("\nregions by their share of the squared error against F* ({nl} regions):");
        for &l in order.iter().take(k) {
            let c = cnt[l].max(1) as f64;

            let b = bbox[l];
            println!(
                "  region {l:4}: x {}..{} y {}..{}, {} px, {:.1} % of the error against F* ({:.1} % against the truth); mean truth {:.2} F* {:.2} loop {:.2} D; conf {:.2} flags {:#04x}",
                b.0,
                b.2,
                b.1,
                b.3,
                cnt[l],
                100.0 * sq[l] / total,
                100.0 * sq_t[l] / sq_t.iter().sum::<f64>(),
                st[l] / c,
                sf[l] / c,
                sl[l] / c,
                last.region_confidence[l],
                last.region_flags[l]
            );
            let hist: Vec<String> = maps
                .iter()
                .map(|m| {
                    let s: f64 = seg
                        .labels
                        .iter()
                        .zip(&m.data)
                        .filter(|(&q, _)| q as usize == l)
                        .map(|(_, &f)| f as f64)
                        .sum();
                    format!("{:.2}", s / c)
                })
                .collect();
            println!("    its mean focus after each update: {}", hist.join(" "));
        }
    }
    if let Ok(v) = std::env::var("DILATE") {
        // Each map dilated towards the near side by r px: its PSNR against the reference.
        for r in v.split(',').filter_map(|r| r.parse::<usize>().ok()) {
            let t = quiet
                .render(&max_filter(&truth, r), PupilPart::Full)
                .unwrap();
            let l = quiet
                .render(&max_filter(&loop_map, r), PupilPart::Full)
                .unwrap();
            let all = vec![true; w * h];
            println!(
                "dilated by {r} px: truth {:.2} dB, loop {:.2} dB",
                psnr_masked(&t, &reference, &all),
                psnr_masked(&l, &reference, &all)
            );
        }
    }
    let n = w * h;
    let away = |m: usize| metrics::away_from_depth_edges(&truth, 0.3, m);
    let (m8, m16, m32, m64) = (away(8), away(16), away(32), away(64));
    let bands: Vec<(&str, Vec<bool>)> = vec![
        ("all", vec![true; n]),
        ("edge <8px", (0..n).map(|i| !m8[i]).collect()),
        ("edge 8-16", (0..n).map(|i| m8[i] && !m16[i]).collect()),
        ("edge 16-32", (0..n).map(|i| m16[i] && !m32[i]).collect()),
        ("edge 32-64", (0..n).map(|i| m32[i] && !m64[i]).collect()),
        ("edge >64", m64.clone()),
    ];
    println!(
        "| pixels | share | F* - truth: RMS / mean (D) | loop - truth: RMS / mean (D) | loop - F*: RMS (D) | PSNR vs the flat reference: truth / F* / loop (dB) |"
    );
    println!("| --- | --- | --- | --- | --- | --- |");
    for (name, m) in &bands {
        let share = m.iter().filter(|&&k| k).count() as f64 / n as f64;
        if share == 0.0 {
            continue;
        }
        let (fs, fsb) = diff(&fstar, &truth, m);
        let (lt, ltb) = diff(&loop_map, &truth, m);
        let (lf, _) = diff(&loop_map, &fstar, m);
        println!(
            "| {name} | {:.1} % | {fs:.3} / {fsb:+.3} | {lt:.3} / {ltb:+.3} | {lf:.3} | {:.2} / {:.2} / {:.2} |",
            share * 100.0,
            psnr_masked(&oracle, &reference, m),
            psnr_masked(&direct, &reference, m),
            psnr_masked(&under_loop, &reference, m),
        );
    }
}
