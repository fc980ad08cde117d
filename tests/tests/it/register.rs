//! Registration on the real prototype capture and on synthetic captures with known homographies.

use nalgebra::Matrix3;
use std::path::PathBuf;
use svaf_calib::register::{
    self, gray::GrayF32, homography::apply, synth::SynthCapture, RegisterConfig, RegisterError,
};

fn measurements() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../measurements")
}

fn pattern() -> GrayF32 {
    GrayF32::from_image(&image::open(measurements().join("slm_checkerboard.png")).unwrap())
}

/// RMS over the pattern's corners of `|H_est(H_true^-1(p)) - p|`: the homography's own error,
/// independent of the detection noise of any one corner.
fn truth_rms(est: &Matrix3<f64>, truth: &Matrix3<f64>, slm_pts: &[(f64, f64)]) -> f64 {
    let inv = truth.try_inverse().unwrap();
    let s: f64 = slm_pts
        .iter()
        .map(|p| {
            let q = apply(&inv, p.0, p.1);
            let e = apply(est, q.0, q.1);
            (e.0 - p.0).powi(2) + (e.1 - p.1).powi(2)
        })
        .sum();
    (s / slm_pts.len() as f64).sqrt()
}

#[test]
fn real_capture_all_88_corners() {
    let pat = pattern();
    let cap = GrayF32::from_image(
        &image::open(measurements().join("capture_checkerboard_135deg.jpg")).unwrap(),
    );
    let reg = register::register(
        &pat,
        &cap,
        &RegisterConfig::default(),
        ("pattern", "capture"),
    )
    .unwrap();
    println!(
        "real capture: {} inliers of {} correspondences, rms {:.3} SLM px, mirrored {}",
        reg.points,
        reg.correspondences.len(),
        reg.rms_px,
        reg.mirrored
    );
    assert_eq!(reg.pattern_corners, 88);
    assert_eq!(reg.correspondences.len(), 88);
    assert_eq!(reg.points, 88);
    // The prototype's camera sees the SLM mirrored (a vertical flip).
    assert!(reg.mirrored);
    assert!(reg.homography[(1, 1)] < 0.0 && reg.homography[(0, 0)] > 0.0);
    // A plain homography cannot absorb the prototype lens's distortion: a few SLM pixels remain.
    assert!(reg.rms_px < 6.0, "rms {}", reg.rms_px);
    // Every SLM corner appears exactly once.
    let mut keys: Vec<_> = reg
        .correspondences
        .iter()
        .map(|c| (c.slm_x as i64, c.slm_y as i64))
        .collect();
    keys.sort();
    keys.dedup();
    assert_eq!(keys.len(), 88);
}

fn synthetic_case(h: Matrix3<f64>, seed: u64) -> (register::Registration, f64, usize) {
    synthetic_case_with(SynthCapture::prototype_like(h, seed))
}

fn synthetic_case_with(sc: SynthCapture) -> (register::Registration, f64, usize) {
    let h = sc.h_cam_to_slm;
    let pat = pattern();
    let pv = register::analyse_pattern(&pat, "pattern").unwrap();
    let cap = GrayF32::from_image(&sc.render(&pat));
    let cfg = RegisterConfig::default();
    let cv = register::analyse_capture(&cap, "synthetic", &cfg, 88).unwrap();
    let reg = register::register_views(&pv, &cv, &cfg).unwrap();
    // Truth error over the corners that are inside the camera frame.
    let inv = h.try_inverse().unwrap();
    let visible: Vec<(f64, f64)> = pv
        .lattice
        .nodes
        .iter()
        .map(|n| (n.x, n.y))
        .filter(|p| {
            let q = apply(&inv, p.0, p.1);
            q.0 > 0.0 && q.1 > 0.0 && q.0 < 1223.0 && q.1 < 1023.0
        })
        .collect();
    let t = truth_rms(&reg.homography, &h, &visible);
    (reg, t, visible.len())
}

#[test]
fn synthetic_mirrored_view_within_0_3_px() {
    // Modelled on the real registration: a vertical flip, ~0.37 camera px per SLM px.
    let h = Matrix3::new(
        2.735, 0.0016, 265.6, -0.011, -2.734, 2619.0, 8e-7, 2.7e-6, 1.0,
    );
    let (reg, t, _) = synthetic_case(h, 1);
    println!(
        "synthetic mirrored: truth rms {t:.3}, reported rms {:.3}, points {}",
        reg.rms_px, reg.points
    );
    assert!(reg.mirrored);
    assert_eq!(reg.points, 88);
    assert!(t < 0.3, "truth rms {t}");
}

#[test]
fn synthetic_rotated_perspective_view_within_0_3_px() {
    // Not inverted this time (bright squares stay bright), stronger blur, less vignetting.
    let h = Matrix3::new(2.9, -0.2, 200.0, 0.1, 2.8, -150.0, -2e-5, 4e-5, 1.0);
    let sc = SynthCapture {
        levels: (0.25, 0.6),
        blur_sigma_px: 4.0,
        vignetting: 0.3,
        ..SynthCapture::prototype_like(h, 2)
    };
    let (reg, t, _) = synthetic_case_with(sc);
    println!(
        "synthetic direct: truth rms {t:.3}, reported rms {:.3}, points {}",
        reg.rms_px, reg.points
    );
    assert!(!reg.mirrored);
    assert_eq!(reg.points, 88);
    assert!(t < 0.3, "truth rms {t}");
}

#[test]
fn synthetic_partly_visible_board() {
    // Zoomed in (0.5 camera px per SLM px) on the marker region: only part of the board is seen.
    let h = Matrix3::new(2.0, 0.05, 800.0, 0.03, 2.0, 250.0, 1e-5, 0.0, 1.0);
    let (reg, t, visible) = synthetic_case(h, 3);
    println!(
        "partly visible: {} of 88 ({visible} in frame), truth rms {t:.3}",
        reg.points
    );
    assert!(reg.points < 88 && reg.points >= 20, "{}", reg.points);
    assert!(reg.points + 12 >= visible, "{} of {visible}", reg.points);
    assert!(t < 0.3, "truth rms {t}");
}

#[test]
fn blank_capture_is_a_clear_error() {
    let pat = pattern();
    let cap = GrayF32::new(300, 200, 0.4);
    let err =
        register::register(&pat, &cap, &RegisterConfig::default(), ("p", "blank.png")).unwrap_err();
    match &err {
        RegisterError::PatternNotFound {
            image, grid_points, ..
        } => {
            assert_eq!(image, "blank.png");
            assert_eq!(*grid_points, 0);
        }
        e => panic!("unexpected {e}"),
    }
    assert!(err.to_string().contains("corner candidates"));
}

#[test]
fn capture_without_markers_says_where_it_looked() {
    let mut pat = pattern();
    let h = Matrix3::new(
        2.735, 0.0016, 265.6, -0.011, -2.734, 2619.0, 8e-7, 2.7e-6, 1.0,
    );
    // Paint the dots away in the pattern before "photographing" it.
    let pv = register::analyse_pattern(&pat, "pattern").unwrap();
    let map = pv.lattice.index_map();
    for (k, _) in &pv.dots.dots {
        let (a, b) = (map[k], map[&(k.0 + 1, k.1 + 1)]);
        let (x0, x1) = (a.0.min(b.0) as usize + 3, a.0.max(b.0) as usize - 3);
        let (y0, y1) = (a.1.min(b.1) as usize + 3, a.1.max(b.1) as usize - 3);
        let v = pat.at(x0, y0);
        for y in y0..y1 {
            for x in x0..x1 {
                pat.data[y * pat.width + x] = v;
            }
        }
    }
    let cap = GrayF32::from_image(&SynthCapture::prototype_like(h, 4).render(&pat));
    let err =
        register::analyse_capture(&cap, "nodots.jpg", &RegisterConfig::default(), 88).unwrap_err();
    match &err {
        RegisterError::MarkersNotFound {
            got,
            grid_points,
            location,
            ..
        } => {
            assert_eq!(*got, 0);
            assert!(*grid_points >= 88);
            assert!(location.contains("x "));
        }
        e => panic!("unexpected {e}"),
    }
}
