//! Disparity estimators against known shifts and each other, the model gain against the
//! half-pupil kernels, the sign convention against the simulator, the dual-pixel views and
//! the regions.

use crate::{dual_camera, gain};
use svaf_autofocus::disparity::{BruteForce, DisparityEstimator, DisparityParams, Pyramid};
use svaf_autofocus::geometric_kernel::GeometricKernel;
use svaf_autofocus::kernel::{BlurKernel, PupilPart};
use svaf_autofocus::regions::{self, RegionParams};
use svaf_autofocus::simulator::Scene;
use svaf_autofocus::superpixel::Segmentation;
use svaf_autofocus::{scenes, Camera, GreyImage};
use svaf_model::OpticsConfig;

fn grid(w: usize, h: usize, bw: usize, bh: usize) -> Segmentation {
    let nx = w.div_ceil(bw);
    Segmentation {
        width: w,
        height: h,
        labels: (0..w * h)
            .map(|i| ((i / w) / bh * nx + (i % w) / bw) as u32)
            .collect(),
        n_labels: nx * h.div_ceil(bh),
    }
}

/// A band-limited texture evaluated exactly at any x: sum of sinusoids below 0.35 cycles/px.
fn bandlimited(x: f64, y: f64) -> f32 {
    let waves = [
        (0.031, 0.017, 0.3),
        (0.083, -0.041, 1.1),
        (0.147, 0.061, 2.0),
        (0.211, -0.013, 0.7),
        (0.053, 0.112, 2.9),
        (0.29, 0.07, 4.1),
    ];
    let v: f64 = waves
        .iter()
        .map(|&(fx, fy, ph)| (std::f64::consts::TAU * (fx * x + fy * y) + ph).cos())
        .sum();
    (0.5 + 0.05 * v) as f32
}

#[test]
fn known_subpixel_shifts_are_recovered() {
    // Each 48x40 block has its own shift; right(x + d) = left(x) exactly (analytic texture).
    let (w, h) = (192, 120);
    let seg = grid(w, h, 48, 40);
    let shifts: Vec<f64> = (0..seg.n_labels)
        .map(|i| -7.0 + 1.37 * i as f64 + 0.11 * (i % 3) as f64)
        .collect();
    let left = GreyImage::from_fn(w, h, |x, y| {
        let d = shifts[seg.labels[y * w + x] as usize];
        bandlimited(x as f64 + 0.5 * d, y as f64)
    });
    let right = GreyImage::from_fn(w, h, |x, y| {
        let d = shifts[seg.labels[y * w + x] as usize];
        bandlimited(x as f64 - 0.5 * d, y as f64)
    });
    let p = DisparityParams {
        max_disparity_px: 16,
        noise_sigma: Some(0.002),
        ..Default::default()
    };
    for est in [&BruteForce as &dyn DisparityEstimator, &Pyramid] {
        let e = est.estimate(&left, &right, &seg, &p).unwrap();
        let se: f64 = e
            .iter()
            .zip(&shifts)
            .map(|(e, s)| (e.disparity_px - s).powi(2))
            .sum::<f64>();
        let rmse = (se / shifts.len() as f64).sqrt();
        assert!(rmse <= 0.1, "{}: sub-pixel RMSE {rmse:.3} px", est.name());
        assert!(e.iter().all(|e| e.confidence > 0.9));
    }
}

#[test]
fn pyramid_equals_brute_force_on_a_simulated_capture() {
    let scene = scenes::step_edge(128, 64, 1.4, 2.6, 3);
    let mut cam = dual_camera(scene, true);
    let cap = cam.capture(&GreyImage::filled(128, 64, 2.0)).unwrap();
    let (l, r) = (cap.left.unwrap(), cap.right.unwrap());
    let seg = grid(128, 64, 32, 32);
    let p = DisparityParams {
        max_disparity_px: 40,
        ..Default::default()
    };
    let a = BruteForce.estimate(&l, &r, &seg, &p).unwrap();
    let b = Pyramid.estimate(&l, &r, &seg, &p).unwrap();
    for (x, y) in a.iter().zip(&b) {
        assert!(
            (x.disparity_px - y.disparity_px).abs() < 1e-3,
            "{x:?} vs {y:?}"
        );
        assert!((x.confidence - y.confidence).abs() < 1e-3);
    }
}

#[test]
fn gain_matches_the_centroids_of_the_half_pupil_kernels() {
    let g = gain();
    let k = GeometricKernel::new(OpticsConfig::prototype());
    for &ramp in &[0.0, 0.08, -0.15, 0.2] {
        let defocus = 1.0;
        let l = k.kernel(defocus, ramp, PupilPart::Left).centroid().0;
        let r = k.kernel(defocus, ramp, PupilPart::Right).centroid().0;
        let numeric = (r - l) / defocus;
        let model = g.px_per_d(ramp);
        assert!(
            (numeric - model).abs() < 0.01 * model,
            "ramp {ramp}: kernels {numeric:.3} px/D vs model {model:.3} px/D"
        );
    }
    // The clipped aperture lowers the gain away from rest.
    assert!(g.px_per_d(0.2) < g.px_per_d(0.0));
}

#[test]
fn sign_convention_matches_the_simulator() {
    // Object nearer than the focus (D > F): the right view moves right (positive disparity).
    let (w, h) = (96, 64);
    for &(depth, focus) in &[(2.4f32, 2.0f32), (1.5, 2.0)] {
        let scene = Scene::new(scenes::texture(w, h, 4), GreyImage::filled(w, h, depth)).unwrap();
        let mut cam = dual_camera(scene, false);
        let cap = cam.capture(&GreyImage::filled(w, h, focus)).unwrap();
        let seg = grid(w, h, 96, 64);
        let p = DisparityParams {
            max_disparity_px: 24,
            ..Default::default()
        };
        let e = Pyramid
            .estimate(
                cap.left.as_ref().unwrap(),
                cap.right.as_ref().unwrap(),
                &seg,
                &p,
            )
            .unwrap();
        let want = gain().px_per_d_at_focus(focus as f64) * (depth - focus) as f64;
        assert!(
            (e[0].disparity_px - want).abs() < 0.05 * want.abs() + 0.2,
            "D {depth} F {focus}: {} px vs {want:.2} px",
            e[0].disparity_px
        );
    }
}

#[test]
fn dual_pixel_views_sum_to_the_image_and_carry_half_the_light() {
    let scene = scenes::step_edge(64, 48, 1.0, 3.0, 2);
    let cam = dual_camera(scene, false);
    let f = GreyImage::filled(64, 48, 2.0);
    let l = cam.render(&f, PupilPart::Left).unwrap();
    let r = cam.render(&f, PupilPart::Right).unwrap();
    let full = cam.render(&f, PupilPart::Full).unwrap();
    let ratio = (l.mean() + r.mean()) / full.mean();
    assert!((ratio - 1.0).abs() < 0.02, "{ratio}");
    assert!((l.mean() / r.mean() - 1.0).abs() < 0.02);
}

#[test]
fn regions_follow_the_capture() {
    let img = scenes::texture(64, 48, 1);
    let seg = regions::superpixels(
        &img,
        &RegionParams {
            n_segments: 10,
            ..Default::default()
        },
    );
    assert!(seg.n_labels >= 4);
}
