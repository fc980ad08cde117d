use super::*;
use crate::dual_pixel::DualPixelCamera;
use crate::geometric_kernel::GeometricKernel;
use crate::simulator::SimConfig;
use svaf_calib::calibration::Calibration;
use svaf_model::OpticsConfig;

/// Three flat pairs with distinct left/right levels per focus (0, 1, 2 D).
fn flat_pairs(w: usize, h: usize) -> Vec<DualPixelPair> {
    (0..3)
        .map(|i| DualPixelPair {
            focus_d: i as f64,
            left: GreyImage::filled(w, h, 0.05 + 0.1 * i as f32),
            right: GreyImage::filled(w, h, 0.08 + 0.1 * i as f32),
        })
        .collect()
}

fn write(dir: &Path, m: &str) {
    std::fs::write(dir.join("manifest.json"), m).unwrap();
}

#[test]
fn round_trip_of_simulated_pairs_and_nearest_focus() {
    let (w, h) = (48, 32);
    let optics = OpticsConfig::prototype();
    let scene = crate::scenes::step_edge(w, h, 1.0, 3.0, 4);
    let truth = scene.depth_d.clone();
    let mut cam = DualPixelCamera::new(
        scene,
        GeometricKernel::new(optics),
        &Calibration::nominal(optics, 2.0),
        SimConfig {
            noise: None,
            ..SimConfig::default()
        },
    )
    .unwrap();
    let pairs: Vec<DualPixelPair> = [0.0, 1.5, 3.0]
        .iter()
        .map(|&f| {
            let c = cam.capture(&GreyImage::filled(w, h, f as f32)).unwrap();
            DualPixelPair {
                focus_d: f,
                left: c.left.unwrap(),
                right: c.right.unwrap(),
            }
        })
        .collect();
    let t = tempfile::tempdir().unwrap();
    for bits in [BitDepth::Sixteen, BitDepth::Eight] {
        let d = t.path().join(format!("dp{bits:?}"));
        write_replay_dual_pixel(&d, &pairs, Some((0.0, 4.0)), Some(&truth), bits).unwrap();
        let mut rep = DualPixelReplay::open(&d).unwrap();
        assert_eq!(rep.size(), (w, h));
        assert_eq!(rep.working_range_d(), (0.0, 4.0));
        // Views come back at half scale within the quantisation of the sRGB code.
        let tol = if bits == BitDepth::Eight { 4e-3 } else { 1e-4 };
        for (a, b) in rep.pairs.iter().zip(&pairs) {
            assert_eq!(a.focus_d, b.focus_d);
            for (x, y) in a.left.data.iter().zip(&b.left.data) {
                assert!((x - y).abs() <= tol, "{bits:?}: {x} vs {y}");
            }
            for (x, y) in a.right.data.iter().zip(&b.right.data) {
                assert!((x - y).abs() <= tol, "{bits:?}: {x} vs {y}");
            }
        }
        let td = rep.truth_depth_d.as_ref().unwrap();
        assert!(crate::metrics::rmse(td, &truth) < 1e-4);
        // Columns < 16 ask for 0.6 D (nearest 0), 16..32 for 2.4 D (nearest 3, not 1.5),
        // the rest for 2.25 D (tie between 1.5 and 3: the lower).
        let map = GreyImage::from_fn(w, h, |x, _| match x {
            0..=15 => 0.6,
            16..=31 => 2.4,
            _ => 2.25,
        });
        let c = rep.capture(&map).unwrap();
        let (l, r) = (c.left.unwrap(), c.right.unwrap());
        for (x, want) in [(3usize, 0usize), (20, 2), (40, 1)] {
            let p = &rep.pairs[want];
            assert_eq!(l.get(x, 5), p.left.get(x, 5));
            assert_eq!(r.get(x, 5), p.right.get(x, 5));
            assert_eq!(c.image.get(x, 5), p.left.get(x, 5) + p.right.get(x, 5));
        }
        assert_eq!(rep.captures(), 1);
        rep.capture(&map).unwrap();
        assert_eq!(rep.captures(), 2);
        // Wrong-size and non-finite maps are refused.
        assert!(matches!(
            rep.capture(&GreyImage::filled(w + 1, h, 1.0)),
            Err(AfError::SizeMismatch { .. })
        ));
        assert!(matches!(
            rep.capture(&GreyImage::filled(w, h, f32::NAN)),
            Err(AfError::OutOfRange { .. })
        ));
    }
}

#[test]
fn committed_sample_opens_with_its_truth() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/replay_dual_pixel");
    let rep = DualPixelReplay::open(&dir).unwrap();
    assert_eq!(rep.size(), (256, 192));
    assert_eq!(rep.working_range_d(), (0.0, 4.0));
    let foci: Vec<f64> = rep.pairs.iter().map(|p| p.focus_d).collect();
    assert_eq!(foci, (0..=8).map(|i| 0.5 * i as f64).collect::<Vec<_>>());
    // The generator's scene: step edge, 0.8 D left of column 128, 3.1 D right of it.
    let want = crate::scenes::step_edge(256, 192, 0.8, 3.1, 5).depth_d;
    let truth = rep.truth_depth_d.as_ref().unwrap();
    assert!(crate::metrics::rmse(truth, &want) < 1e-4);
    // Views hold half the light: within [0, 0.5], image mean near the texture's.
    for p in &rep.pairs {
        for v in p.left.data.iter().chain(&p.right.data) {
            assert!((0.0..=0.5).contains(v), "{v}");
        }
        let mean = (p.left.mean() + p.right.mean()) as f32;
        let tex = crate::scenes::step_edge(256, 192, 0.8, 3.1, 5)
            .texture
            .mean() as f32;
        assert!((mean - tex).abs() < 0.05, "{mean} vs {tex}");
    }
}

#[test]
fn writing_is_byte_identical() {
    let t = tempfile::tempdir().unwrap();
    let p = flat_pairs(8, 6);
    let truth = GreyImage::filled(8, 6, 1.25);
    for n in ["a", "b"] {
        write_replay_dual_pixel(&t.path().join(n), &p, None, Some(&truth), BitDepth::Eight)
            .unwrap();
    }
    for f in ["manifest.json", "pair_01_f1.00_left.png", "truth_depth.png"] {
        assert_eq!(
            std::fs::read(t.path().join("a").join(f)).unwrap(),
            std::fs::read(t.path().join("b").join(f)).unwrap(),
            "{f}"
        );
    }
    // The existing folder is not overwritten.
    assert!(matches!(
        write_replay_dual_pixel(&t.path().join("a"), &p, None, None, BitDepth::Eight),
        Err(AfError::Io { .. })
    ));
    // Default range is the span of the foci; RGB views are read as their luma.
    let d = t.path().join("a");
    let rgb = image::RgbImage::from_pixel(8, 6, image::Rgb([200, 100, 50]));
    rgb.save(d.join("pair_00_f0.00_left.png")).unwrap();
    let rep = DualPixelReplay::open(&d).unwrap();
    assert_eq!(rep.working_range_d(), (0.0, 2.0));
    let want = 0.5 * crate::image::rgb_to_linear_grey(&rgb).get(0, 0);
    assert!((rep.pairs[0].left.get(3, 3) - want).abs() < 1e-6);
}

#[test]
fn bad_folders_are_clear_errors() {
    let t = tempfile::tempdir().unwrap();
    let root = t.path();
    // Not a folder.
    let e = DualPixelReplay::open(&root.join("nope")).unwrap_err();
    assert!(matches!(e, AfError::Io { .. }), "{e}");
    // No manifest.
    let e = DualPixelReplay::open(root).unwrap_err();
    assert!(matches!(e, AfError::EmptyReplay { .. }), "{e}");
    // Malformed JSON, no pairs, zero pairs.
    write(root, "{");
    let e = DualPixelReplay::open(root).unwrap_err();
    assert!(matches!(e, AfError::Manifest { .. }), "{e}");
    write(root, r#"{"working_range_d": [0, 4]}"#);
    let e = DualPixelReplay::open(root).unwrap_err();
    assert!(
        matches!(e, AfError::Manifest { .. }) && e.to_string().contains("pairs"),
        "{e}"
    );
    write(root, r#"{"pairs": []}"#);
    let e = DualPixelReplay::open(root).unwrap_err();
    assert!(matches!(e, AfError::EmptyReplay { .. }), "{e}");
    // A focal-stack manifest is named as such.
    write(
        root,
        r#"{"schema": "svaf-replay", "captures": [{"file": "a.png", "focus_d": 1}]}"#,
    );
    let e = DualPixelReplay::open(root).unwrap_err();
    assert!(
        matches!(&e, AfError::Manifest { field, .. } if field == "schema")
            && e.to_string().contains("focal stack"),
        "{e}"
    );
    write(root, r#"{"schema": "other", "pairs": []}"#);
    let e = DualPixelReplay::open(root).unwrap_err();
    assert!(
        matches!(&e, AfError::Manifest { field, .. } if field == "schema"),
        "{e}"
    );
    // Missing files name the file.
    let d = root.join("ok");
    write_replay_dual_pixel(&d, &flat_pairs(8, 6), None, None, BitDepth::Eight).unwrap();
    let good = std::fs::read_to_string(d.join("manifest.json")).unwrap();
    let m: DualPixelManifest = serde_json::from_str(&good).unwrap();
    let edit = |f: &dyn Fn(&mut DualPixelManifest)| {
        let mut m = m.clone();
        f(&mut m);
        write(&d, &serde_json::to_string(&m).unwrap());
        DualPixelReplay::open(&d).unwrap_err()
    };
    let e = edit(&|m| m.pairs[1].right = Some("gone.png".into()));
    assert!(
        matches!(e, AfError::MissingFile { .. }) && e.to_string().contains("gone.png"),
        "{e}"
    );
    let e = edit(&|m| {
        m.truth_depth = Some(TruthDepth {
            file: "no_truth.png".into(),
            offset_d: 0.0,
            scale_d_per_count: 1e-3,
        })
    });
    assert!(e.to_string().contains("no_truth.png"), "{e}");
    // Bad fields name the field.
    let field_of = |e: AfError| match e {
        AfError::Manifest { field, .. } => field,
        other => panic!("expected a manifest error, got {other}"),
    };
    assert_eq!(
        field_of(edit(&|m| m.working_range_d = Some((3.0, 1.0)))),
        "working_range_d"
    );
    assert_eq!(field_of(edit(&|m| m.view_gain = 0.0)), "view_gain");
    assert_eq!(field_of(edit(&|m| m.schema_version = 2)), "schema_version");
    write(
        &d,
        &good.replacen("\"focus_d\": 1.0", "\"focus_d\": \"near\"", 1),
    );
    assert!(matches!(
        DualPixelReplay::open(&d).unwrap_err(),
        AfError::Manifest { .. }
    ));
    // One focus and no range: the range is needed.
    assert_eq!(
        field_of(edit(&|m| {
            m.pairs.truncate(1);
            m.working_range_d = None;
        })),
        "working_range_d"
    );
    // Size mismatch: right vs left of one pair, and a pair vs the first.
    write(&d, &good);
    let small = image::GrayImage::from_pixel(7, 6, image::Luma([90]));
    small.save(d.join("pair_01_f1.00_right.png")).unwrap();
    let e = DualPixelReplay::open(&d).unwrap_err();
    assert!(
        matches!(&e, AfError::SizeMismatch { what, .. }
            if what.contains("pairs[1].right") && what.contains("pair_01_f1.00_right.png")),
        "{e}"
    );
    small.save(d.join("pair_01_f1.00_left.png")).unwrap();
    let e = DualPixelReplay::open(&d).unwrap_err();
    assert!(
        matches!(&e, AfError::SizeMismatch { what, .. }
            if what.contains("pairs[1].left") && what.contains("pairs[0].left")),
        "{e}"
    );
    // Undecodable image.
    std::fs::write(d.join("pair_01_f1.00_left.png"), b"not a png").unwrap();
    let e = DualPixelReplay::open(&d).unwrap_err();
    assert!(
        matches!(&e, AfError::Frame { field, .. } if field == "pairs[1].left")
            && e.to_string().contains("pair_01_f1.00_left.png"),
        "{e}"
    );
    // Truth: wrong size, wrong type, bad scale.
    let d2 = root.join("ok2");
    let truth = GreyImage::filled(8, 6, 1.0);
    write_replay_dual_pixel(&d2, &flat_pairs(8, 6), None, Some(&truth), BitDepth::Eight).unwrap();
    image::GrayImage::from_pixel(8, 5, image::Luma([9]))
        .save(d2.join("truth_depth.png"))
        .unwrap();
    let e = DualPixelReplay::open(&d2).unwrap_err();
    assert!(
        matches!(&e, AfError::SizeMismatch { what, .. } if what.contains("truth_depth")),
        "{e}"
    );
    image::RgbImage::from_pixel(8, 6, image::Rgb([9, 9, 9]))
        .save(d2.join("truth_depth.png"))
        .unwrap();
    let e = DualPixelReplay::open(&d2).unwrap_err();
    assert!(
        matches!(&e, AfError::Manifest { field, .. } if field == "truth_depth.file"),
        "{e}"
    );
    let text = std::fs::read_to_string(d2.join("manifest.json")).unwrap();
    let mut m2: DualPixelManifest = serde_json::from_str(&text).unwrap();
    m2.truth_depth.as_mut().unwrap().scale_d_per_count = -1.0;
    write(&d2, &serde_json::to_string(&m2).unwrap());
    let e = DualPixelReplay::open(&d2).unwrap_err();
    assert!(
        matches!(&e, AfError::Manifest { field, .. } if field == "truth_depth.scale_d_per_count"),
        "{e}"
    );
}
