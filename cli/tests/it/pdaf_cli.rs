//! CLI tests of `svaf-calib autofocus pdaf`: the shipped dual-pixel replay sample, a small
//! simulated scene, outputs and their consistency, no overwrite without `--force`, and clear
//! errors (nothing left behind) on a missing replay file and on a focal-stack replay folder.

use super::common::{bin, run_ok};
use std::path::{Path, PathBuf};
use svaf_autofocus::{scenes, GreyImage};

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/replay_dual_pixel")
}

fn run_err(args: &[&str]) -> String {
    let o = bin().args(args).output().unwrap();
    assert!(!o.status.success(), "{args:?} should fail");
    assert_eq!(o.status.code(), Some(1), "{args:?}");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

const OUTPUTS: [&str; 7] = [
    "depth.png",
    "depth.json",
    "depth.npy",
    "confidence.npy",
    "confidence.png",
    "all_in_focus.png",
    "depth_color.png",
];

/// Check the outputs of one run: files, finite table, 16-bit depth against the `.npy`.
fn check_outputs(out: &Path, size: (usize, usize)) -> serde_json::Value {
    for f in OUTPUTS {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("depth.json")).unwrap()).unwrap();
    let hist = meta["history"].as_array().unwrap();
    let captures = meta["captures"].as_u64().unwrap() as usize;
    assert!(captures >= 1);
    assert_eq!(hist.len(), captures, "one row per capture");
    for (i, r) in hist.iter().enumerate() {
        assert_eq!(r["captures"].as_u64().unwrap() as usize, i + 1);
        let conf = r["confident_fraction"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&conf));
        if conf > 0.0 {
            assert!(r["rms_update_d"].as_f64().unwrap().is_finite());
        }
        for k in ["regions", "estimate", "merge", "update", "pattern", "total"] {
            let t = r["times_ms"][k].as_f64().unwrap();
            assert!(t.is_finite() && t >= 0.0, "{k}: {t}");
        }
        for k in ["low_texture", "saturated", "beyond_linear", "oscillating"] {
            let v = r["flag_fraction"][k].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&v), "{k}: {v}");
        }
        assert!(r["depth_rmse_d"].as_f64().unwrap().is_finite());
    }
    let status = meta["status"].as_str().unwrap();
    assert!(
        ["Converged", "MaxCaptures", "NoTexture", "Oscillating"].contains(&status),
        "{status}"
    );
    assert_eq!(hist.last().unwrap()["status"], status);
    let rmse = meta["accuracy"]["depth_rmse_d"].as_f64().unwrap();
    assert!(rmse.is_finite() && rmse >= 0.0);
    // The final row's RMSE is the run's.
    assert!((hist.last().unwrap()["depth_rmse_d"].as_f64().unwrap() - rmse).abs() < 1e-9);
    let arr: ndarray::Array2<f32> = ndarray_npy::read_npy(out.join("depth.npy")).unwrap();
    assert_eq!(arr.dim(), (size.1, size.0));
    assert!(arr.iter().all(|v| v.is_finite()));
    let scale = meta["depth_png"]["scale_d_per_count"].as_f64().unwrap();
    let offset = meta["depth_png"]["offset_d"].as_f64().unwrap();
    let png = image::open(out.join("depth.png")).unwrap().to_luma16();
    assert_eq!((png.width() as usize, png.height() as usize), size);
    for (y, x) in [
        (0usize, 0usize),
        (size.1 / 2, size.0 / 3),
        (size.1 - 1, size.0 - 1),
    ] {
        let d = offset + png.get_pixel(x as u32, y as u32)[0] as f64 * scale;
        assert!((d - arr[[y, x]] as f64).abs() <= scale, "({x}, {y})");
    }
    meta
}

#[test]
fn pdaf_on_the_shipped_replay_writes_outputs_pattern_and_respects_force() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("out");
    let (s, o) = (sample(), out.to_str().unwrap().to_string());
    let s = s.to_str().unwrap();
    let args = [
        "autofocus",
        "pdaf",
        "--replay",
        s,
        "--out",
        &o,
        "--segments",
        "60",
        "--max-captures",
        "3",
        "--pattern",
    ];
    let stdout = run_ok(&args);
    assert!(stdout.contains("rms_upd_D"), "{stdout}");
    assert!(stdout.contains("depth RMSE"), "{stdout}");
    let meta = check_outputs(&out, (256, 192));
    assert_eq!(meta["source"]["pairs"], 9);
    assert_eq!(meta["estimator"], "pyramid");
    let pat = image::open(out.join("pattern.png")).unwrap();
    assert_eq!((pat.width(), pat.height()), (4000, 2464));
    // The pattern varies (the focus map is not uniform after the first step).
    let px = pat.to_luma8();
    assert!(px.pixels().any(|p| p[0] != px.get_pixel(2000, 1232)[0]));
    // Pattern time is measured when a pattern is written.
    assert!(meta["history"][0]["times_ms"]["pattern"].as_f64().unwrap() > 0.0);

    // No overwrite without --force; the old outputs stay.
    let before = std::fs::read(out.join("depth.json")).unwrap();
    let e = run_err(&args);
    assert!(e.contains("--force"), "{e}");
    assert_eq!(std::fs::read(out.join("depth.json")).unwrap(), before);
    let mut forced = args.to_vec();
    forced.retain(|a| *a != "--pattern");
    forced.extend(["--force", "--estimator", "brute-force"]);
    run_ok(&forced);
    let meta = check_outputs(&out, (256, 192));
    assert_eq!(meta["estimator"], "brute-force");
    assert!(
        !out.join("pattern.png").exists(),
        "--force removes the old run's pattern, which this run did not write"
    );
}

/// Write a scene folder: texture.png (8-bit sRGB grey) and diopter.png (16-bit, value/65535*4 D).
fn write_scene(dir: &Path, tex: &GreyImage, depth: &GreyImage) {
    std::fs::create_dir_all(dir).unwrap();
    let t = image::GrayImage::from_fn(tex.width as u32, tex.height as u32, |x, y| {
        let v = svaf_autofocus::image::linear_to_srgb(tex.get(x as usize, y as usize));
        image::Luma([(v * 255.0).round() as u8])
    });
    t.save(dir.join("texture.png")).unwrap();
    let d = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(
        depth.width as u32,
        depth.height as u32,
        |x, y| image::Luma([(depth.get(x as usize, y as usize) / 4.0 * 65535.0).round() as u16]),
    );
    d.save(dir.join("diopter.png")).unwrap();
}

/// `autofocus pdaf` on scene folder `sd` into `o` with `segments` superpixels, at most
/// `captures` captures, from a uniform 2 D.
fn scene_args<'a>(sd: &'a str, o: &'a str, segments: &'a str, captures: &'a str) -> Vec<&'a str> {
    vec![
        "autofocus",
        "pdaf",
        "--scene",
        sd,
        "--out",
        o,
        "--segments",
        segments,
        "--max-captures",
        captures,
        "--start-focus-d",
        "2.0",
    ]
}

#[test]
fn pdaf_on_a_simulated_scene_reports_the_error_against_its_depth() {
    let t = tempfile::tempdir().unwrap();
    let (w, h) = (128, 96);
    let s = scenes::tilted_plane(w, h, 1.6, 2.6, 3);
    let sd = t.path().join("scene");
    write_scene(&sd, &s.texture, &s.depth_d);
    let out = t.path().join("out");
    let (sd, o) = (sd.to_str().unwrap(), out.to_str().unwrap());
    let mut args = scene_args(sd, o, "24", "2");
    args.extend(["--tolerance-d", "0.001", "--seed", "3"]);
    run_ok(&args);
    let meta = check_outputs(&out, (w, h));
    assert_eq!(meta["source"]["seed"], 3);
    assert_eq!(meta["start_focus_d"], 2.0);
    assert_eq!(meta["surface"], "quadrants");
    assert!(meta["captures"].as_u64().unwrap() <= 2);
    // The estimate is closer to the truth than the start (uniform 2 D), measured the same way.
    let start_rmse = (s
        .depth_d
        .data
        .iter()
        .map(|&d| (d as f64 - 2.0).powi(2))
        .sum::<f64>()
        / (w * h) as f64)
        .sqrt();
    let rmse = meta["accuracy"]["depth_rmse_d"].as_f64().unwrap();
    assert!(rmse < start_rmse, "{rmse} vs start {start_rmse}");
    // The surface is chosen on the command line and recorded; a constant focus per region
    // leaves the slant inside each region (the library's planar-versus-constant test).
    let out_c = t.path().join("out_c");
    let mut args_c = args.clone();
    args_c[5] = out_c.to_str().unwrap();
    args_c.extend(["--surface", "constant"]);
    run_ok(&args_c);
    let meta_c = check_outputs(&out_c, (w, h));
    assert_eq!(meta_c["surface"], "constant");
    let rmse_c = meta_c["accuracy"]["depth_rmse_d"].as_f64().unwrap();
    assert!(rmse_c > rmse, "constant {rmse_c} vs quadrants {rmse}");
    // A start focus outside the working range is refused before any output.
    let out2 = t.path().join("out2");
    let mut bad = args.to_vec();
    bad[5] = out2.to_str().unwrap();
    bad[11] = "9.0";
    let e = run_err(&bad);
    assert!(e.contains("start_focus_d"), "{e}");
    assert!(!out2.exists());
}

/// No staging folders or outputs left in `parent` besides `keep`.
fn assert_clean(parent: &Path, keep: &[&str]) {
    let left: Vec<String> = std::fs::read_dir(parent)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| !keep.contains(&n.as_str()))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn pdaf_errors_on_a_missing_replay_file_and_on_a_focal_stack() {
    let t = tempfile::tempdir().unwrap();
    // A copy of the sample with one view deleted.
    let rep = t.path().join("rep");
    std::fs::create_dir_all(&rep).unwrap();
    for e in std::fs::read_dir(sample()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), rep.join(e.file_name())).unwrap();
    }
    std::fs::remove_file(rep.join("pair_04_f2.00_right.png")).unwrap();
    let out = t.path().join("out");
    let e = run_err(&[
        "autofocus",
        "pdaf",
        "--replay",
        rep.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("opening dual-pixel replay folder"), "{e}");
    assert!(e.contains("pair_04_f2.00_right.png"), "{e}");
    assert!(e.contains("caused by"), "whole chain: {e}");
    assert_clean(t.path(), &["rep"]);
    // The focal stack of the CDAF replay has no dual-pixel views.
    let stack = Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/replay_step_edge");
    let e = run_err(&[
        "autofocus",
        "pdaf",
        "--replay",
        stack.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("schema") && e.contains("focal stack"), "{e}");
    assert_clean(t.path(), &["rep"]);
    // A missing calibration file.
    let e = run_err(&[
        "autofocus",
        "pdaf",
        "--replay",
        sample().to_str().unwrap(),
        "--calib",
        t.path().join("nope.json").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(e.contains("nope.json"), "{e}");
    assert_clean(t.path(), &["rep"]);
}

#[test]
fn pdaf_follows_an_approaching_plane_and_reports_each_frame() {
    // A plane approaching at 0.2 D/frame: without prediction each frame's focus is a step
    // behind; with `--motion-prediction-gain 1` it meets the plane once the change repeats
    // (the library test `motion_prediction_removes_the_lag_on_a_plane_moving_in_depth_only`).
    let t = tempfile::tempdir().unwrap();
    let s = scenes::tilted_plane(192, 128, 1.2, 1.2, 6);
    let sd = t.path().join("scene");
    write_scene(&sd, &s.texture, &s.depth_d);
    let sd = sd.to_str().unwrap();
    let run_late = |gain: &str, latency: &str| -> Vec<f64> {
        let out = t.path().join(format!("out{gain}-{latency}"));
        let o = out.to_str().unwrap();
        let mut args = scene_args(sd, o, "48", "3");
        args.extend(["--frames", "5", "--approach-d-per-frame", "0.2"]);
        args.extend([
            "--motion-prediction-gain",
            gain,
            "--latency-frames",
            latency,
        ]);
        let stdout = run_ok(&args);
        assert!(stdout.contains("focus_rmse_D"), "{stdout}");
        let meta = check_outputs(&out, (192, 128));
        assert_eq!(meta["tracking"]["frames"], 5);
        assert_eq!(meta["tracking"]["latency_frames"].to_string(), latency);
        let rows = meta["frames"].as_array().unwrap();
        assert_eq!(rows.len(), 5);
        rows.iter()
            .enumerate()
            .map(|(i, r)| {
                assert_eq!(r["frame"].as_u64().unwrap() as usize, i + 1);
                r["focus_rmse_d"].as_f64().unwrap()
            })
            .collect()
    };
    let run = |gain: &str| run_late(gain, "1");
    let (lag, pred) = (run("0"), run("1"));
    assert!(lag[2..].iter().all(|&e| e > 0.15), "without: {lag:?}");
    assert!(
        pred[3..].iter().all(|&e| e < 0.08),
        "with: {pred:?} (without {lag:?})"
    );
    // The estimate shown two frames later: two steps behind.
    let late = run_late("0", "2");
    for (a, b) in late[2..].iter().zip(&lag[2..]) {
        assert!(*a > b + 0.1, "latency 2: {late:?} against 1: {lag:?}");
    }

    // A gain out of range: an error naming the field, before any capture, nothing written.
    let bad = t.path().join("bad");
    let e = run_err(&[
        "autofocus",
        "pdaf",
        "--scene",
        sd,
        "--out",
        bad.to_str().unwrap(),
        "--frames",
        "2",
        "--motion-prediction-gain",
        "3",
    ]);
    assert!(e.contains("motion_prediction_gain"), "{e}");
    assert!(!bad.exists());
    // No latency is refused before any capture.
    let e = run_err(&[
        "autofocus",
        "pdaf",
        "--scene",
        sd,
        "--out",
        bad.to_str().unwrap(),
        "--frames",
        "2",
        "--latency-frames",
        "0",
    ]);
    assert!(e.contains("--latency-frames"), "{e}");
    assert!(!bad.exists());
    // A negative seam step and a quadrant row step of 0 are refused before any capture,
    // naming the field.
    for (flag, value, field, expected) in [
        ("--seam-step-d", "-0.1", "seam_step_d", ">= 0"),
        ("--quadrant-row-step", "0", "quadrant_row_step", ">= 1"),
    ] {
        let e = run_err(&[
            "autofocus",
            "pdaf",
            "--replay",
            sample().to_str().unwrap(),
            "--out",
            bad.to_str().unwrap(),
            flag,
            value,
        ]);
        assert!(e.contains(field) && e.contains(expected), "{flag}: {e}");
        assert!(!bad.exists());
    }
    // Frames need a simulated scene (a replay cannot move).
    let r = t.path().join("r");
    let e = run_err(&[
        "autofocus",
        "pdaf",
        "--replay",
        sample().to_str().unwrap(),
        "--out",
        r.to_str().unwrap(),
        "--frames",
        "2",
    ]);
    assert!(e.contains("--frames") && e.contains("--scene"), "{e}");
    assert!(!r.exists());
}

fn sequence_sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/sequence_moving_square")
}

#[test]
fn pdaf_follows_the_shipped_moving_sequence_frame_by_frame() {
    let t = tempfile::tempdir().unwrap();
    let seq = sequence_sample();
    let out = t.path().join("out");
    let stdout = run_ok(&[
        "autofocus",
        "pdaf",
        "--sequence",
        seq.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--max-captures",
        "4",
        "--start-focus-d",
        "2.0",
    ]);
    assert!(stdout.contains("focus_rmse_D"), "{stdout}");
    let meta = check_outputs(&out, (256, 192));
    assert_eq!(meta["source"]["frames"], 6);
    assert_eq!(meta["tracking"]["frames"], 5);
    let rows = meta["frames"].as_array().unwrap();
    assert_eq!(rows.len(), 5);
    let err: Vec<f64> = rows
        .iter()
        .map(|r| r["focus_rmse_d"].as_f64().unwrap())
        .collect();
    assert!(err.iter().all(|e| e.is_finite()), "{err:?}");
    // The focus follows the square: the last frame's focus error is below the error the run's
    // own map (converged on frame 0) has against the last frame's depth.
    let depth: ndarray::Array2<f32> = ndarray_npy::read_npy(out.join("depth.npy")).unwrap();
    let last = svaf_autofocus::simulator::Scene::load(&seq.join("005")).unwrap();
    let still = (depth
        .iter()
        .zip(&last.depth_d.data)
        .map(|(a, b)| ((a - b) as f64).powi(2))
        .sum::<f64>()
        / depth.len() as f64)
        .sqrt();
    assert!(
        err[4] < still,
        "frame 5: {} vs standing still {still}",
        err[4]
    );

    // A frame without its depth, then a frame of another size: errors naming the frame's file
    // before any capture, nothing written.
    let bad = t.path().join("seq");
    for e in std::fs::read_dir(&seq).unwrap() {
        let e = e.unwrap();
        if e.path().is_dir() {
            let d = bad.join(e.file_name());
            std::fs::create_dir_all(&d).unwrap();
            for f in ["texture.png", "diopter.png"] {
                std::fs::copy(e.path().join(f), d.join(f)).unwrap();
            }
        }
    }
    std::fs::remove_file(bad.join("003").join("diopter.png")).unwrap();
    let o2 = t.path().join("out2");
    let args = [
        "autofocus",
        "pdaf",
        "--sequence",
        bad.to_str().unwrap(),
        "--out",
        o2.to_str().unwrap(),
    ];
    let e = run_err(&args);
    assert!(e.contains("003") && e.contains("diopter.png"), "{e}");
    assert!(e.contains("opening scene sequence"), "{e}");
    std::fs::copy(
        bad.join("002").join("diopter.png"),
        bad.join("003").join("diopter.png"),
    )
    .unwrap();
    image::GrayImage::new(10, 10)
        .save(bad.join("002").join("texture.png"))
        .unwrap();
    let e = run_err(&args);
    assert!(
        e.contains("002") && e.contains("256x192") && e.contains("10x10"),
        "{e}"
    );
    assert_clean(t.path(), &["out", "seq"]);
    // A sequence does not move again: `--frames` with it is refused by the parser.
    let o = bin().args(args).args(["--frames", "3"]).output().unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--frames"));
    assert!(!o2.exists());
}
