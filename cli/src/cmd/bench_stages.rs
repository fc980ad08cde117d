//! Stage rows of `svaf-calib bench`: what the whole-kernel rows of `bench_af.rs` and
//! `bench_pdaf.rs` are made of. Each row is `(kernel, size, median_ms)`, release build expected:
//! * `sim capture (geometric, NAME, uniform 0.5 D)` and `(.., oracle focus)`: the 1024x1024
//!   robot (or the synthetic step edge) captured far from the calibration's 2 D and focused at
//!   every pixel's own depth (a spatially varying focus costs about one render per layer and
//!   focus bin), median of 5;
//! * `slic stage: lab conversion`, `slic stage: one round (assign + update)` (the difference of
//!   segmentations at 10 and 1 iterations, / 9) and `slic stage: connectivity`, on the SLIC
//!   benchmark image (robot texture mirrored to 1224x1024; K = 1000, m = 10), median of 15;
//! * `disparity pyramid (plain | uniform focus seams | seam on every block)`: the pyramid
//!   estimator on a 1224x1024 textured pair shifted per 48-px block (about 550 blocks,
//!   +-112 px), without focus seams, with a uniform focus map (no seam), and with a focus map
//!   whose blocks differ by 0.3 D (a seam on every block border), median of 15;
//! * `pdaf estimate (regions | quadrants, every row | quadrants, means of 4 rows | whole
//!   image)`: the disparity estimate of one PDAF step on the bench's pair (`bench_pdaf.rs`):
//!   on the loop's regions after two updates, on their quadrants near the regions' disparity
//!   (`FocalSurface::Quadrants` on every row, and on the views' means of 4 rows, the default
//!   `PdafParams::quadrant_row_step`), and on one region covering the image; median of 15.

use super::bench::median_ms;
use anyhow::{Context, Result};
use svaf_autofocus::disparity::{self, DisparityEstimator, DisparityParams, FocusSeams, Pyramid};
use svaf_autofocus::dual_pixel::DualPixelCamera;
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::pdaf::{DisparityGain, PdafLoop, PdafParams};
use svaf_autofocus::simulator::{SimConfig, SimulatedCamera};
use svaf_autofocus::superpixel::slic::{enforce_connectivity, LabImage};
use svaf_autofocus::superpixel::{Segmentation, Slic};
use svaf_autofocus::{scenes, Camera, GreyImage};
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// One row: kernel, size/notes, median ms.
pub type Row = (String, String, f64);

/// Simulator rows on `cam` (the benchmark camera of `bench_af.rs`, scene `name`; see the
/// module notes).
pub fn bench_sim(cam: &mut SimulatedCamera<GeometricKernel>, name: &str) -> Vec<Row> {
    let (w, h) = cam.size();
    let oracle = cam.scene.depth_d.clone();
    let mut out = Vec::new();
    for (what, focus) in [
        ("uniform 0.5 D", GreyImage::filled(w, h, 0.5)),
        ("oracle focus", oracle),
    ] {
        let ms = median_ms(5, || {
            cam.capture(&focus).expect("benchmark capture");
        });
        out.push((
            format!("sim capture (geometric, {name}, {what})"),
            format!("{w}x{h}"),
            ms,
        ));
    }
    out
}

/// SLIC stage rows on `rgb` (see the module notes).
pub fn bench_slic_stages(rgb: &image::RgbImage) -> Vec<Row> {
    let n = 15;
    let slic = Slic {
        n_segments: 1000,
        compactness: 10.0,
        max_iter: 10,
        ..Slic::default()
    };
    let one = Slic {
        max_iter: 1,
        ..slic
    };
    let raw = Slic {
        enforce_connectivity: false,
        ..slic
    };
    let lab = LabImage::from_rgb8(rgb);
    let size = format!("{}x{}", rgb.width(), rgb.height());
    let t_lab = median_ms(n, || {
        std::hint::black_box(LabImage::from_rgb8(rgb));
    });
    let t_1 = median_ms(n, || {
        std::hint::black_box(one.segment_lab(&lab));
    });
    let t_10 = median_ms(n, || {
        std::hint::black_box(slic.segment_lab(&lab));
    });
    let labels = raw.segment_lab(&lab).labels;
    let (w, h) = (lab.width, lab.height);
    let min = (0.5 * (w * h) as f32 / 1015.0) as usize;
    let t_conn = median_ms(n, || {
        std::hint::black_box(enforce_connectivity(&labels, w, h, min));
    });
    vec![
        ("slic stage: lab conversion".into(), size.clone(), t_lab),
        (
            "slic stage: one round (assign + update)".into(),
            format!("{size}, (10 iter - 1 iter) / 9"),
            (t_10 - t_1) / 9.0,
        ),
        ("slic stage: connectivity".into(), size, t_conn),
    ]
}

/// Focus-seam rows of the pyramid estimator (see the module notes).
pub fn bench_seams() -> Result<Vec<Row>> {
    let (w, h, bs) = (1224usize, 1024usize, 48usize);
    let tex = scenes::texture(w, h, 3);
    let nx = w.div_ceil(bs);
    let label = |x: usize, y: usize| (y / bs * nx + x / bs) as u32;
    let seg = Segmentation {
        width: w,
        height: h,
        labels: (0..w * h).map(|i| label(i % w, i / w)).collect(),
        n_labels: nx * h.div_ceil(bs),
    };
    let shift = |l: u32| (l as i64 * 7 % 31) - 15;
    let right = GreyImage::from_fn(w, h, |x, y| {
        let xs = (x as i64 - shift(label(x, y))).clamp(0, w as i64 - 1) as usize;
        tex.get(xs, y)
    });
    let p = DisparityParams {
        max_disparity_px: 112,
        noise_sigma: Some(0.01),
        ..Default::default()
    };
    let uniform = GreyImage::filled(w, h, 1.5);
    let blocks = GreyImage::from_fn(w, h, |x, y| 0.3 * (label(x, y) % 7) as f32);
    let seams = |f| FocusSeams {
        focus_d: f,
        step_d: 0.15,
        min_share: 0.25,
    };
    let size = format!("{w}x{h}, {} blocks of {bs} px, +-112 px", seg.n_labels);
    let mut out = Vec::new();
    for (what, s) in [
        ("plain", None),
        ("uniform focus seams", Some(seams(&uniform))),
        ("seam on every block", Some(seams(&blocks))),
    ] {
        Pyramid.estimate_with(&tex, &right, &seg, s.as_ref(), &p)?;
        let ms = median_ms(15, || {
            let e = Pyramid.estimate_with(&tex, &right, &seg, s.as_ref(), &p);
            std::hint::black_box(e.expect("benchmark estimate"));
        });
        out.push((format!("disparity pyramid ({what})"), size.clone(), ms));
    }
    Ok(out)
}

/// The `pdaf estimate` rows (filters `pdaf`, `autofocus`) and the `disparity pyramid` rows
/// (`disparity`, `autofocus`) for `svaf-calib bench`; a case that cannot run is one row saying
/// so.
pub fn bench_estimates(want: &dyn Fn(&str) -> bool) -> Vec<Row> {
    let mut out = Vec::new();
    let not_run =
        |what: &str, e: anyhow::Error| (format!("{what} (not run)"), format!("{e:#}"), f64::NAN);
    if want("pdaf") || want("autofocus") {
        match bench_pdaf_estimate() {
            Ok(rows) => out.extend(rows),
            Err(e) => out.push(not_run("pdaf estimate", e)),
        }
    }
    if want("disparity") || want("autofocus") {
        match bench_seams() {
            Ok(rows) => out.extend(rows),
            Err(e) => out.push(not_run("disparity pyramid", e)),
        }
    }
    out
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

/// PDAF disparity-estimate rows (see the module notes).
pub fn bench_pdaf_estimate() -> Result<Vec<Row>> {
    let (scene, name) = super::bench_pdaf::scene();
    let (w, h) = scene.texture.size();
    let optics = OpticsConfig::prototype();
    let calib = Calibration::nominal(optics, 2.0);
    let mut cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &calib,
        SimConfig::default(),
    )?;
    let cap = cam.capture(&GreyImage::filled(w, h, 2.0))?;
    let gain = DisparityGain::from_calibration(&calib)?;
    let mut lp = PdafLoop::new((w, h), cam.working_range_d(), gain, PdafParams::default())?;
    lp.update(&cap)?;
    lp.update(&cap)?;
    let seg = lp.regions().context("kept regions")?.clone();
    let (l, r) = (
        cap.left.clone().context("left view")?,
        cap.right.clone().context("right view")?,
    );
    let dp = DisparityParams {
        noise_sigma: Some(0.01),
        ..lp.params.disparity
    };
    let est = disparity::by_name("pyramid")?;
    let quads = quadrants(&seg);
    let near: Vec<f64> = {
        let e = est.estimate(&l, &r, &seg, &dp)?;
        (0..quads.n_labels).map(|q| e[q / 4].disparity_px).collect()
    };
    // The views' means of 4 rows and the quadrants' labels on them (each block's first row).
    let s = 4usize;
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
    let (ls, rs) = (l.row_means(s).into_owned(), r.row_means(s).into_owned());
    let one = Segmentation {
        width: w,
        height: h,
        labels: vec![0; w * h],
        n_labels: 1,
    };
    let n = 15;
    let ok = |e: svaf_autofocus::Result<Vec<disparity::RegionDisparity>>| {
        std::hint::black_box(e.expect("benchmark estimate"));
    };
    let size = format!("{w}x{h} {name}, {} regions", seg.n_labels);
    Ok(vec![
        (
            "pdaf estimate (regions)".into(),
            size.clone(),
            median_ms(n, || ok(est.estimate(&l, &r, &seg, &dp))),
        ),
        (
            "pdaf estimate (quadrants, every row)".into(),
            size.clone(),
            median_ms(
                n,
                || ok(est.estimate_near(&l, &r, &quads, None, &near, &dp)),
            ),
        ),
        (
            "pdaf estimate (quadrants, means of 4 rows)".into(),
            size.clone(),
            median_ms(n, || {
                ok(est.estimate_near(&ls, &rs, &quads_s, None, &near, &dps))
            }),
        ),
        (
            "pdaf estimate (whole image)".into(),
            size,
            median_ms(n, || ok(est.estimate(&l, &r, &one, &dp))),
        ),
    ])
}

/// The fit's kernels on a prepared stack at the start, median ms over `repeats`: the start
/// (one forward per frame), one assembly of the normal equations with the Fisher information
/// (one Jacobian per frame), one adjoint gradient and one cost.
pub fn bench_fit_kernels(
    stack: &svaf_calib::fit::PreparedStack,
    opts: &svaf_calib::fit::FitOptions,
    repeats: usize,
) -> Result<Vec<(String, f64)>> {
    let mut out = Vec::new();
    out.push((
        "start".to_string(),
        median_ms(repeats, || {
            svaf_calib::fit::start(stack, opts).expect("benchmark start");
        }),
    ));
    let pr = svaf_calib::fit::stack_problem_at_start(stack, opts)?;
    let p0 = nalgebra::DVector::zeros(pr.n_params());
    out.push((
        "normal_equations_fisher".to_string(),
        median_ms(repeats, || {
            pr.normal_equations_and_fisher(&p0)
                .expect("benchmark normal equations");
        }),
    ));
    out.push((
        "adjoint_gradient".to_string(),
        median_ms(repeats, || {
            pr.adjoint_gradient(&p0).expect("benchmark gradient");
        }),
    ));
    out.push((
        "cost".to_string(),
        median_ms(repeats, || {
            pr.cost_of(&p0).expect("benchmark cost");
        }),
    ));
    Ok(out)
}
