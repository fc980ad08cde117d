//! CLI tests of `svaf-calib autofocus cdaf`: outputs, atomicity, and clear errors on bad input.

use super::common::{bin, run_ok};
use std::path::Path;
use svaf_autofocus::{scenes, GreyImage};

/// Write a scene folder: texture.png (8-bit sRGB grey) and diopter.png (8-bit, value/255*4 D).
fn write_scene(dir: &Path, tex: &GreyImage, depth: &GreyImage) {
    std::fs::create_dir_all(dir).unwrap();
    let t = image::GrayImage::from_fn(tex.width as u32, tex.height as u32, |x, y| {
        let v = svaf_autofocus::image::linear_to_srgb(tex.get(x as usize, y as usize));
        image::Luma([(v * 255.0).round() as u8])
    });
    t.save(dir.join("texture.png")).unwrap();
    let d = image::GrayImage::from_fn(depth.width as u32, depth.height as u32, |x, y| {
        image::Luma([(depth.get(x as usize, y as usize) / 4.0 * 255.0).round() as u8])
    });
    d.save(dir.join("diopter.png")).unwrap();
}

fn run_err(args: &[&str]) -> String {
    let o = bin().args(args).output().unwrap();
    assert!(!o.status.success(), "{args:?} should fail");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn cdaf_on_a_scene_writes_all_outputs_and_respects_force() {
    let t = tempfile::tempdir().unwrap();
    let s = scenes::step_edge(96, 64, 1.0, 3.0, 2);
    let sd = t.path().join("scene");
    write_scene(&sd, &s.texture, &s.depth_d);
    let out = t.path().join("out");
    let (sd, outs) = (sd.to_str().unwrap(), out.to_str().unwrap());
    let args = [
        "autofocus",
        "cdaf",
        "--scene",
        sd,
        "--out",
        outs,
        "--segments",
        "30",
        "--iterations",
        "3",
        "--captures-per-iteration",
        "2",
    ];
    let stdout = run_ok(&args);
    assert!(stdout.contains("7 captures"), "{stdout}");
    for f in [
        "depth.png",
        "depth.json",
        "depth.npy",
        "confidence.npy",
        "confidence.png",
        "all_in_focus.png",
        "depth_color.png",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("depth.json")).unwrap()).unwrap();
    assert_eq!(meta["captures"], 7);
    // The colour map's range is recorded and its bar sits right of the 96-px map.
    let r = &meta["depth_color_png"]["range_d"];
    assert!(r[0].as_f64().unwrap() < r[1].as_f64().unwrap(), "{r}");
    let color = image::open(out.join("depth_color.png")).unwrap();
    assert!(color.width() > 96 && color.height() == 64);
    // With a truth the summary names the gross-error share, and prints a line per iteration.
    assert!(meta["accuracy"]["gross_error_share"].as_f64().is_some());
    assert!(
        stdout.contains("gross errors") && stdout.contains("cdaf iteration 3"),
        "{stdout}"
    );
    let scale = meta["depth_png"]["scale_d_per_count"].as_f64().unwrap();
    let offset = meta["depth_png"]["offset_d"].as_f64().unwrap();
    // The 16-bit PNG and the .npy agree through the recorded scale.
    let png = image::open(out.join("depth.png")).unwrap().to_luma16();
    let npy: ndarray::Array2<f32> = ndarray_npy::read_npy(out.join("depth.npy")).unwrap();
    assert_eq!(npy.dim(), (64, 96));
    let (x, y) = (10u32, 30u32);
    let from_png = offset + png.get_pixel(x, y)[0] as f64 * scale;
    assert!((from_png - npy[[y as usize, x as usize]] as f64).abs() <= scale);
    // Left half far, right half near.
    assert!(
        npy[[32, 10]] < 2.0 && npy[[32, 85]] > 2.0,
        "{} {}",
        npy[[32, 10]],
        npy[[32, 85]]
    );
    // No overwrite without --force; with it, fine. No staging folders left behind.
    let e = run_err(&args);
    assert!(e.contains("--force"), "{e}");
    // --force replaces the command's own files only: an unrelated file in --out survives.
    std::fs::write(out.join("notes.txt"), b"mine").unwrap();
    let mut forced = args.to_vec();
    forced.push("--force");
    run_ok(&forced);
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    assert!(out.join("depth.png").is_file());
    assert_ne!(std::fs::read(out.join("depth.json")).unwrap().len(), 0);
    // An --out that is, or contains, an input is refused before any work, and the input stays.
    for bad_out in [sd.to_string(), t.path().to_str().unwrap().to_string()] {
        let mut a = args.to_vec();
        a[5] = &bad_out;
        a.push("--force");
        let e = run_err(&a);
        assert!(e.contains("input") && e.contains("scene"), "{e}");
        assert!(Path::new(sd).join("texture.png").is_file());
        assert!(Path::new(sd).join("diopter.png").is_file());
    }
    assert_eq!(std::fs::read(out.join("notes.txt")).unwrap(), b"mine");
    let leftovers: Vec<_> = std::fs::read_dir(t.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty());
}

#[test]
fn mismatched_scene_is_a_clear_error_without_outputs() {
    let t = tempfile::tempdir().unwrap();
    let sd = t.path().join("scene");
    write_scene(
        &sd,
        &GreyImage::filled(40, 30, 0.5),
        &GreyImage::filled(41, 30, 1.0),
    );
    let out = t.path().join("out");
    let e = run_err(&[
        "autofocus",
        "cdaf",
        "--scene",
        sd.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        e.contains("size mismatch") && e.contains("40x30") && e.contains("41x30"),
        "{e}"
    );
    assert!(!out.exists());
}

#[test]
fn bad_replay_folders_are_clear_errors_without_outputs() {
    let t = tempfile::tempdir().unwrap();
    let rd = t.path().join("replay");
    std::fs::create_dir_all(&rd).unwrap();
    let out = t.path().join("out");
    let args = |r: &Path| {
        vec![
            "autofocus".to_string(),
            "cdaf".into(),
            "--replay".into(),
            r.to_str().unwrap().into(),
            "--out".into(),
            out.to_str().unwrap().into(),
        ]
    };
    let a = args(&rd);
    let e = run_err(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("empty"), "{e}");
    std::fs::write(
        rd.join("manifest.json"),
        r#"{"captures": [{"file": "missing_0.png", "focus_d": 1.0}]}"#,
    )
    .unwrap();
    let e = run_err(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(
        e.contains("missing_0.png") && e.contains("does not exist"),
        "{e}"
    );
    assert!(!out.exists());
}

#[test]
fn cdaf_runs_on_a_replayed_focal_stack() {
    let t = tempfile::tempdir().unwrap();
    // Render a small focal stack with the simulator and replay it.
    let s = scenes::step_edge(64, 48, 1.0, 3.0, 5);
    let optics = svaf_model::OpticsConfig::prototype();
    let cam = svaf_autofocus::simulator::SimulatedCamera::new(
        s,
        svaf_autofocus::geometric_kernel::GeometricKernel::new(optics),
        &svaf_calib::calibration::Calibration::nominal(optics, 2.0),
        Default::default(),
    )
    .unwrap();
    let stack: Vec<(f64, GreyImage)> = (0..=16)
        .map(|i| {
            let f = i as f64 * 0.25;
            let img = cam
                .render(
                    &GreyImage::filled(64, 48, f as f32),
                    svaf_autofocus::kernel::PupilPart::Full,
                )
                .unwrap();
            (f, img)
        })
        .collect();
    let rd = t.path().join("replay");
    svaf_autofocus::replay::write_replay(&rd, &stack, Some((0.0, 4.0))).unwrap();
    let out = t.path().join("out");
    run_ok(&[
        "autofocus",
        "cdaf",
        "--replay",
        rd.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--segments",
        "24",
        "--iterations",
        "3",
        "--measure",
        "normalized-variance",
    ]);
    let npy: ndarray::Array2<f32> = ndarray_npy::read_npy(out.join("depth.npy")).unwrap();
    assert!(
        npy[[24, 6]] < 2.0 && npy[[24, 58]] > 2.0,
        "{} {}",
        npy[[24, 6]],
        npy[[24, 58]]
    );
}
