//! Column profile of the PDAF depth estimate across a step edge (diagnostic):
//! `cargo run --release -p svaf-autofocus --example pdaf_edge_diag -- [start_d] [captures] [segments]`.
//! Prints, per capture, the mean estimate and confidence in 8-px column bins, then the final
//! regions along the middle row and their floor (each region at its true mean or plane,
//! [`svaf_autofocus::metrics::region_oracle_sq`]). `segments` defaults to 48, whose 32-px
//! SLIC grid puts a boundary on the edge at x = 128 (see the study's superpixel section). `MATCH=1`: one
//! more capture under the final map, and every region's box, focus span (lowest..highest
//! pixel), needed correction, reading, confidence and match ratio; `SURF_CONST=1`: a constant
//! focus per region instead of the quadrant-sloped plane (`SURF_PLANAR=1`: the neighbours'
//! plane); `CONTRAST=1`: every region's contrast (mean squared Laplacian,
//! noiseless) when it alone moves to its true depth (or 1 D off, when already there), over
//! its contrast under the final map. `EDGE_PROBE=k` (with `EDGE_GAIN`, `EDGE_STEP`) turns on
//! the edge probe after update `k`. `ESTIMATOR=brute-force`, `SEAM_STEP` (0: no focus seams),
//! `SEAM_SHARE`: the estimator and the focus-seam settings ([`PdafParams::seam_step_d`]).
//! `FILL_GUARD=d`: [`PdafParams::edge_fill_guard_d`] (0: off).
//! `RESEG_AT=k,..`: segment capture `k` (from 1) anew ([`PdafLoop::resegment_next`]).
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams};
use svaf_autofocus::simulator::NoiseModel;
use svaf_autofocus::Camera;
use svaf_autofocus::{metrics, scenes};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// The moving square's first frame (`DIAG_SQUARE`), else the step edge (`EDGE_D=far,near`).
fn make_scene(square: bool) -> svaf_autofocus::simulator::Scene {
    if square {
        svaf_autofocus::pdaf::moving_square(256, 192, 0, 64, 40.0, 0.0, 1.0, 3.0, 7)
    } else {
        let d: Vec<f32> = std::env::var("EDGE_D")
            .unwrap_or_else(|_| "0.8,3.1".into())
            .split(',')
            .map(|v| v.parse().unwrap())
            .collect();
        scenes::step_edge(256, 192, d[0], d[1], 5)
    }
}

fn main() {
    let mut a = std::env::args().skip(1);
    let start: f64 = a.next().map(|s| s.parse().unwrap()).unwrap_or(2.0);
    let caps: usize = a.next().map(|s| s.parse().unwrap()).unwrap_or(4);
    let nseg: usize = a.next().map(|s| s.parse().unwrap()).unwrap_or(48);
    let optics = OpticsConfig::prototype();
    let cal = Calibration::nominal(optics, 2.0);
    let square = std::env::var("DIAG_SQUARE").is_ok();
    let scene = make_scene(square);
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
    if let Ok(e) = std::env::var("ESTIMATOR") {
        p.estimator = e.parse().unwrap();
    }
    let env = |k: &str| std::env::var(k).ok().map(|v| v.parse::<f64>().unwrap());
    p.seam_step_d = env("SEAM_STEP").unwrap_or(p.seam_step_d);
    p.seam_min_share = env("SEAM_SHARE").unwrap_or(p.seam_min_share);
    if std::env::var("SURF_CONST").is_ok() {
        p.surface = svaf_autofocus::pdaf::FocalSurface::Constant;
    }
    if std::env::var("SURF_PLANAR").is_ok() {
        p.surface = svaf_autofocus::pdaf::FocalSurface::Planar;
    }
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
    if let Some(d) = env("FILL_GUARD") {
        p.edge_fill_guard_d = d;
    }
    let mut lp = PdafLoop::new(
        cam.size(),
        cam.working_range_d(),
        DisparityGain::from_calibration(&cal).unwrap(),
        p.clone(),
    )
    .unwrap();
    // `RESEG_AT=k,..`: segment capture k (1-based) anew.
    let reseg: Vec<usize> = std::env::var("RESEG_AT")
        .map(|v| v.split(',').filter_map(|k| k.parse().ok()).collect())
        .unwrap_or_default();
    let history: Vec<_> = (0..caps)
        .map(|c| {
            if reseg.contains(&(c + 1)) {
                lp.resegment_next();
            }
            lp.step(&mut cam).unwrap()
        })
        .collect();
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
    if let Some(seg) = lp.last_regions() {
        // The floor of the final regions: each at its own true surface.
        let (c, pl) = metrics::region_oracle_sq(seg, &truth);
        println!(
            "  floor of the final regions: constant {:.3} D, plane {:.3} D",
            metrics::rms_of_sq(&c, None),
            metrics::rms_of_sq(&pl, None)
        );
    }
    if std::env::var("MATCH").is_ok() {
        // One more capture under the final map: each region's estimate and match ratio, against
        // the correction it needs.
        let seg = lp.last_regions().expect("regions").clone();
        let cap = cam.capture(&lp.focus_d).unwrap();
        let dp = svaf_autofocus::disparity::DisparityParams {
            max_disparity_px: lp.params.disparity.max_disparity_px,
            ..Default::default()
        };
        let e = svaf_autofocus::disparity::by_name("pyramid")
            .unwrap()
            .estimate(
                cap.left.as_ref().unwrap(),
                cap.right.as_ref().unwrap(),
                &seg,
                &dp,
            )
            .unwrap();
        let mt = svaf_autofocus::regions::mean_per_region(&seg, &truth);
        let mf = svaf_autofocus::regions::mean_per_region(&seg, &lp.focus_d);
        let gain = DisparityGain::from_calibration(&cal).unwrap();
        let mut bbox = vec![(usize::MAX, usize::MAX, 0usize, 0usize); seg.n_labels];
        for (i, &l) in seg.labels.iter().enumerate() {
            let b = &mut bbox[l as usize];
            let (x, y) = (i % w, i / w);
            *b = (b.0.min(x), b.1.min(y), b.2.max(x), b.3.max(y));
        }
        let mut span = vec![(f32::MAX, f32::MIN); seg.n_labels];
        for (i, &l) in seg.labels.iter().enumerate() {
            let s = &mut span[l as usize];
            *s = (s.0.min(lp.focus_d.data[i]), s.1.max(lp.focus_d.data[i]));
        }
        for (r, e) in e.iter().enumerate() {
            print!(
                "  x {:3}..{:3} y {:3}..{:3} F {:.2}..{:.2}",
                bbox[r].0, bbox[r].2, bbox[r].1, bbox[r].3, span[r].0, span[r].1
            );
            println!(
                "  region {r:3}: focus {:.2} truth {:.2} needed {:+.2} D | reads {:+.2} D conf {:.2} match_ratio {:.1}",
                mf[r],
                mt[r],
                mt[r] - mf[r],
                e.disparity_px / gain.px_per_d_at_focus(mf[r]),
                e.confidence,
                e.match_ratio
            );
        }
    }
    if std::env::var("CONTRAST").is_ok() {
        // Would contrast tell the right focus of the regions PDAF leaves far off? For each
        // region: its mean squared Laplacian (noiseless capture) under the final map, and with
        // only that region moved to its true mean depth.
        use svaf_autofocus::kernel::PupilPart;
        let seg = lp.last_regions().expect("regions").clone();
        let quiet = DualPixelCamera::prototype(make_scene(square), None, 0).unwrap();
        let lap = |img: &svaf_autofocus::GreyImage, r: usize| -> f64 {
            let (mut s, mut n) = (0.0f64, 0usize);
            for y in 1..h - 1 {
                for x in 1..w - 1 {
                    if seg.labels[y * w + x] as usize != r {
                        continue;
                    }
                    let c = img.get(x, y) as f64;
                    let l = 4.0 * c
                        - img.get(x - 1, y) as f64
                        - img.get(x + 1, y) as f64
                        - img.get(x, y - 1) as f64
                        - img.get(x, y + 1) as f64;
                    s += l * l;
                    n += 1;
                }
            }
            s / n.max(1) as f64
        };
        let render = |f: &svaf_autofocus::GreyImage| {
            let l = quiet.render(f, PupilPart::Left).unwrap();
            let r = quiet.render(f, PupilPart::Right).unwrap();
            svaf_autofocus::GreyImage::from_fn(w, h, |x, y| l.get(x, y) + r.get(x, y))
        };
        let base = render(&lp.focus_d);
        let mt = svaf_autofocus::regions::mean_per_region(&seg, &truth);
        let mf = svaf_autofocus::regions::mean_per_region(&seg, &lp.focus_d);
        for r in 0..seg.n_labels {
            let alt_f = if (mt[r] - mf[r]).abs() > 0.3 {
                mt[r]
            } else {
                mf[r] + 1.0
            };
            let mut f = lp.focus_d.clone();
            for (i, &l) in seg.labels.iter().enumerate() {
                if l as usize == r {
                    f.data[i] = alt_f as f32;
                }
            }
            let alt = render(&f);
            println!(
                "  contrast region {r:3}: focus {:.2} truth {:.2} | at {:.2}: contrast x{:.2}",
                mf[r],
                mt[r],
                alt_f,
                lap(&alt, r) / lap(&base, r).max(1e-30)
            );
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
