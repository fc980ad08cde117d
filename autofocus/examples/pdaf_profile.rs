//! Where one PDAF iteration's time goes, finer than `svaf-calib bench --filter pdaf`.
//!
//! `cargo run --release -p svaf-autofocus --example pdaf_profile [-- robot_dir [repeats]]`.
//! Renders the robot pair at a uniform 2 D (1024x1024 here, not mirrored to 1224 like the
//! bench) and prints the minimum ms (over `repeats`; robust to the machine's load) of the
//! disparity estimate on the loop's regions, on their quadrants near the regions' disparity
//! (`FocalSurface::Quadrants`, every row, then the views' means of 2 and of 4 rows and the
//! estimate on them; 4 is the default), the whole-image estimate, a first-frame
//! [`PdafLoop::update`] (a fresh loop), one segmenting anew (a moving scene,
//! [`PdafLoop::resegment_next`]) and one of a static scene on kept regions, with the quadrant
//! slopes (`QUADRANT_ROW_STEP=k` sets [`PdafParams::quadrant_row_step`]). With `LOOP=track`,
//! `LOOP=static` or `LOOP=moving` it runs the benchmark's own frame (tracking, a static scene
//! with the quadrant slopes, segmented anew) in a loop instead (`bench_loop`; `repeats`
//! updates, for a profiler).

use std::time::Instant;
use svaf_autofocus::disparity::{self, DisparityParams};
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams, StageTimes};
use svaf_autofocus::simulator::{Scene, SimConfig};
use svaf_autofocus::superpixel::Segmentation;
use svaf_autofocus::{Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

fn min_ms(n: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut v: Vec<f64> = (0..n)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    v.sort_by(|a, b| a.total_cmp(b));
    // The minimum: this 2-core machine is shared, and the minimum is what the code costs.
    v[0]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = args
        .get(1)
        .cloned()
        .unwrap_or_else(|| "../shared/data/scenes/robot".into());
    let n: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(15);
    let scene = Scene::load(std::path::Path::new(&dir)).expect("robot scene");
    if let Ok(mode) = std::env::var("LOOP") {
        bench_loop(&scene, &mode, n);
        return;
    }
    let (w, h) = scene.texture.size();
    let (mut cam, calib) = camera(scene);
    let cap = cam.capture(&GreyImage::filled(w, h, 2.0)).unwrap();
    let gain = DisparityGain::from_calibration(&calib).unwrap();
    let params = PdafParams {
        quadrant_row_step: std::env::var("QUADRANT_ROW_STEP")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(PdafParams::default().quadrant_row_step),
        ..PdafParams::default()
    };
    let mut lp = PdafLoop::new((w, h), cam.working_range_d(), gain, params).unwrap();
    lp.update(&cap).unwrap();
    lp.update(&cap).unwrap();
    let seg = lp.regions().expect("kept regions").clone();
    let (l, r) = (cap.left.clone().unwrap(), cap.right.clone().unwrap());
    let dp = DisparityParams {
        noise_sigma: Some(0.01),
        ..lp.params.disparity
    };
    let est = disparity::by_name("pyramid").unwrap();
    let one = Segmentation {
        width: w,
        height: h,
        labels: vec![0; w * h],
        n_labels: 1,
    };
    println!(
        "{w}x{h}, {} regions, {} threads",
        seg.n_labels,
        rayon::current_num_threads()
    );
    println!(
        "estimate (regions)      {:8.2} ms",
        min_ms(n, || {
            est.estimate(&l, &r, &seg, &dp).unwrap();
        })
    );
    // The regions' quadrants (split at each region's centroid), as `FocalSurface::Quadrants`
    // measures slopes: searched near their region's disparity.
    let quads = quadrants(&seg);
    let near: Vec<f64> = {
        let e = est.estimate(&l, &r, &seg, &dp).unwrap();
        (0..quads.n_labels).map(|q| e[q / 4].disparity_px).collect()
    };
    println!(
        "estimate (quadrants near their regions', every row) {:8.2} ms",
        min_ms(n, || {
            est.estimate_near(&l, &r, &quads, None, &near, &dp).unwrap();
        })
    );
    // The views' means of `s` rows, into reused buffers as the loop does, and the estimate on
    // them (labels of each block's first row): the default `PdafParams::quadrant_row_step`
    // (4) and session 15's 2.
    let (mut ls, mut rs) = (GreyImage::filled(0, 0, 0.0), GreyImage::filled(0, 0, 0.0));
    for s in [2usize, 4] {
        let quads_s = Segmentation {
            width: w,
            height: h.div_ceil(s),
            labels: (0..w * h.div_ceil(s))
                .map(|i| quads.labels[(i / w) * s * w + i % w])
                .collect(),
            n_labels: quads.n_labels,
        };
        let dps = DisparityParams {
            noise_sigma: dp.noise_sigma.map(|v| v / (s as f64).sqrt()),
            ..dp
        };
        println!(
            "means of {s} rows of the views {:8.2} ms",
            min_ms(n, || {
                l.row_means_into(s, &mut ls);
                r.row_means_into(s, &mut rs);
            })
        );
        println!(
            "estimate (quadrants near their regions', means of {s} rows) {:8.2} ms",
            min_ms(n, || {
                est.estimate_near(&ls, &rs, &quads_s, None, &near, &dps)
                    .unwrap();
            })
        );
    }
    println!(
        "estimate (whole image)  {:8.2} ms",
        min_ms(n, || {
            est.estimate(&l, &r, &one, &dp).unwrap();
        })
    );
    let mut first = Vec::new();
    println!(
        "update (first frame)    {:8.2} ms",
        min_ms(n, || {
            let mut fresh =
                PdafLoop::new((w, h), cam.working_range_d(), gain, PdafParams::default()).unwrap();
            first.push(fresh.update(&cap).unwrap().times);
        })
    );
    print_stage_minima(&first);
    let mut moving = Vec::new();
    println!(
        "update (moving scene)   {:8.2} ms",
        min_ms(n, || {
            lp.resegment_next();
            moving.push(lp.update(&cap).unwrap().times);
        })
    );
    print_stage_minima(&moving);
    let mut stages = Vec::new();
    println!(
        "update (static scene)   {:8.2} ms",
        min_ms(n, || {
            stages.push(lp.update(&cap).unwrap().times);
        })
    );
    print_stage_minima(&stages);
}

/// The noise-on dual-pixel camera of the prototype optics and its nominal calibration.
fn camera(scene: Scene) -> (DualPixelCamera<GeometricKernel>, Calibration) {
    let optics = OpticsConfig::prototype();
    let calib = Calibration::nominal(optics, 2.0);
    let cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &calib,
        SimConfig::default(),
    )
    .expect("camera");
    (cam, calib)
}

/// Each region of `seg` cut at its centroid into labels `4 r + (x >= cx) + 2 (y >= cy)`.
fn quadrants(seg: &Segmentation) -> Segmentation {
    let (w, n) = (seg.width, seg.n_labels);
    let mut acc = vec![[0.0f64; 3]; n];
    for (i, &l) in seg.labels.iter().enumerate() {
        let a = &mut acc[l as usize];
        a[0] += (i % w) as f64;
        a[1] += (i / w) as f64;
        a[2] += 1.0;
    }
    let labels = seg
        .labels
        .iter()
        .enumerate()
        .map(|(i, &l)| {
            let a = acc[l as usize];
            let (x, y) = ((i % w) as f64, (i / w) as f64);
            4 * l + (x * a[2] >= a[0]) as u32 + 2 * (y * a[2] >= a[1]) as u32
        })
        .collect();
    Segmentation {
        labels,
        n_labels: 4 * n,
        ..seg.clone()
    }
}

/// Reflect index `i` into `0..n`.
fn fold(i: usize, n: usize) -> usize {
    let p = 2 * n.max(2) - 2;
    let j = i % p;
    if j < n {
        j
    } else {
        p - j
    }
}

/// `LOOP=track|static|moving`: the benchmark's frame (`svaf-calib bench --filter pdaf`: the
/// robot mirrored to 1224x1024, a uniform 2 D, the prototype pattern generator attached)
/// updated `n` times: tracking ([`PdafLoop::set_tracking`]: the neighbours' slopes), a static
/// scene (the quadrant slopes), or with the regions dropped before every update
/// ([`PdafLoop::resegment_next`]). Prints the median and minimum wall ms and each stage's
/// median. For a profiler (`perf record -g --call-graph dwarf`), which found session 8's
/// single-threaded per-pixel passes (`docs/notes/pdaf-real-time.md`).
fn bench_loop(robot: &Scene, mode: &str, n: usize) {
    let moving = mode == "moving";
    let (w, h) = (1224, 1024);
    let mirror = |img: &GreyImage| {
        GreyImage::from_fn(w, h, |x, y| {
            img.get(fold(x, img.width), fold(y, img.height))
        })
    };
    let scene = Scene::new(mirror(&robot.texture), mirror(&robot.depth_d)).expect("scene");
    let (mut cam, calib) = camera(scene);
    let cap = cam.capture(&GreyImage::filled(w, h, 2.0)).expect("capture");
    let gain = DisparityGain::from_calibration(&calib).expect("gain");
    let gen = svaf_calib::pattern::bench::prototype_generator();
    let mut lp = PdafLoop::new((w, h), cam.working_range_d(), gain, PdafParams::default())
        .expect("loop")
        .with_pattern(gen);
    lp.update(&cap).expect("first frame");
    // The bench's tracking rows: no quadrant estimate (what `pdaf::track` runs per frame).
    lp.set_tracking(mode == "track");
    let (mut wall, mut st) = (Vec::new(), Vec::new());
    for _ in 0..n.max(1) {
        if moving {
            lp.resegment_next();
        }
        let t = Instant::now();
        let s = lp.update(&cap).expect("update");
        wall.push(t.elapsed().as_secs_f64() * 1e3);
        st.push(s.times);
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    };
    let min = wall.iter().copied().fold(f64::INFINITY, f64::min);
    let m = |f: fn(&StageTimes) -> f64| median(st.iter().map(f).collect());
    println!(
        "{} x{}: wall median {:.2} ms (min {min:.2}); stage medians: regions {:.2}, estimate \
         {:.2}, merge {:.2}, update {:.2}, pattern {:.2} ms",
        mode,
        wall.len(),
        median(wall.clone()),
        m(|t| t.regions_ms),
        m(|t| t.estimate_ms),
        m(|t| t.merge_ms),
        m(|t| t.update_ms),
        m(|t| t.pattern_ms)
    );
}

/// Each stage's minimum over the timed updates.
fn print_stage_minima(stages: &[svaf_autofocus::pdaf::StageTimes]) {
    let m = |f: fn(&svaf_autofocus::pdaf::StageTimes) -> f64| {
        stages.iter().map(f).fold(f64::INFINITY, f64::min)
    };
    println!(
        "  stage minima: regions {:.2}, estimate {:.2}, merge {:.2}, update {:.2}, pattern {:.2} ms",
        m(|t| t.regions_ms),
        m(|t| t.estimate_ms),
        m(|t| t.merge_ms),
        m(|t| t.update_ms),
        m(|t| t.pattern_ms)
    );
}
