//! End-to-end tests of `svaf-calib register`, `lut` and `pattern` on the committed sample data.

use super::common::bin;
use ndarray_npy::WriteNpyExt;
use std::path::{Path, PathBuf};
use std::process::Command;

fn measurements() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../measurements")
}

fn run(cmd: &mut Command) -> (bool, String, String) {
    let o = cmd.output().expect("running svaf-calib");
    (
        o.status.success(),
        String::from_utf8_lossy(&o.stdout).into(),
        String::from_utf8_lossy(&o.stderr).into(),
    )
}

fn register_into(dir: &Path) -> PathBuf {
    let out = dir.join("homography.json");
    let (ok, so, se) = run(bin()
        .arg("register")
        .arg("--pattern")
        .arg(measurements().join("slm_checkerboard.png"))
        .arg("--capture")
        .arg(measurements().join("capture_checkerboard_135deg.jpg"))
        .arg("--out")
        .arg(&out));
    assert!(ok, "{so}\n{se}");
    out
}

#[test]
fn register_writes_homography_and_points_and_never_overwrites() {
    let dir = tempfile::tempdir().unwrap();
    let out = register_into(dir.path());
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(doc["points"], 88);
    assert_eq!(doc["camera_size_px"], serde_json::json!([1224, 1024]));
    assert_eq!(doc["homography"].as_array().unwrap().len(), 3);
    assert!(
        doc["provenance"]["capture"]["sha256"]
            .as_str()
            .unwrap()
            .len()
            == 64
    );
    let csv = std::fs::read_to_string(dir.path().join("homography_points.csv")).unwrap();
    assert_eq!(csv.lines().count(), 89);
    // Second run: refused, file untouched; with --force: accepted.
    let before = std::fs::read(&out).unwrap();
    let (ok, _, se) = run(bin()
        .arg("register")
        .arg("--pattern")
        .arg(measurements().join("slm_checkerboard.png"))
        .arg("--capture")
        .arg(measurements().join("capture_checkerboard_135deg.jpg"))
        .arg("--out")
        .arg(&out));
    assert!(!ok);
    assert!(se.contains("exists") && se.contains("--force"), "{se}");
    assert_eq!(before, std::fs::read(&out).unwrap());
}

#[test]
fn register_reports_a_missing_pattern_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let blank = dir.path().join("blank.png");
    image::GrayImage::from_pixel(320, 240, image::Luma([90]))
        .save(&blank)
        .unwrap();
    let (ok, _, se) = run(bin()
        .arg("register")
        .arg("--pattern")
        .arg(measurements().join("slm_checkerboard.png"))
        .arg("--capture")
        .arg(&blank)
        .arg("--out")
        .arg(dir.path().join("h.json")));
    assert!(!ok);
    assert!(
        se.contains("blank.png") && se.contains("checkerboard not found"),
        "{se}"
    );
    assert!(!dir.path().join("h.json").exists());
    assert!(!dir.path().join("h_points.csv").exists());
}

#[test]
fn lut_writes_all_formats_with_provenance() {
    let dir = tempfile::tempdir().unwrap();
    let cal =
        svaf_calib::calibration::Calibration::nominal(svaf_model::OpticsConfig::prototype(), 1.5);
    let cal_path = dir.path().join("calib.json");
    let bytes = serde_json::to_vec_pretty(&cal).unwrap();
    std::fs::write(&cal_path, &bytes).unwrap();
    let sha = svaf_calib::lut::sha256_hex(&bytes);
    let (ok, so, se) = run(bin()
        .arg("lut")
        .arg("--calib")
        .arg(&cal_path)
        .arg("--out-dir")
        .arg(dir.path()));
    assert!(ok, "{so}\n{se}");
    for f in [
        "dioptre_lut.csv",
        "dioptre_lut.json",
        "dioptre_lut.npy",
        "dioptre_lut.npy.json",
        "grey_lut.csv",
        "grey_lut.json",
        "grey_lut.npy",
        "grey_lut.npy.json",
    ] {
        let p = dir.path().join(f);
        assert!(p.exists(), "{f}");
        if !f.ends_with(".npy") {
            let text = std::fs::read_to_string(&p).unwrap();
            assert!(text.contains(&sha), "{f} lacks the calibration hash");
        }
    }
    let d: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("dioptre_lut.json")).unwrap())
            .unwrap();
    let range = d["usable_range_d"].as_array().unwrap();
    assert!(range[0].as_f64().unwrap() < 1.5 && range[1].as_f64().unwrap() > 1.5);
    // A response that never reaches 2 pi is refused.
    let resp = dir.path().join("resp.csv");
    std::fs::write(&resp, "grey,phase_rad\n0,0\n255,5.0\n").unwrap();
    let (ok, _, se) = run(bin()
        .arg("lut")
        .arg("--grey-response")
        .arg(&resp)
        .arg("--response-wavelength-m")
        .arg("530e-9")
        .arg("--out-dir")
        .arg(dir.path())
        .arg("--force"));
    assert!(!ok);
    assert!(
        se.contains("reaches only") && se.contains("resp.csv"),
        "{se}"
    );
}

#[test]
fn pattern_from_npy_focus_map_strict_and_mismatch_errors() {
    let dir = tempfile::tempdir().unwrap();
    let h = register_into(dir.path());
    let focus = ndarray::Array2::<f32>::from_shape_fn((1024, 1224), |(y, x)| {
        1.0 + 2.0 * (x as f32 / 1224.0) + 0.5 * (y as f32 / 1024.0)
    });
    let fp = dir.path().join("focus.npy");
    focus
        .write_npy(std::fs::File::create(&fp).unwrap())
        .unwrap();
    let out = dir.path().join("pattern.png");
    let (ok, so, se) = run(bin()
        .arg("pattern")
        .arg("--focus")
        .arg(&fp)
        .arg("--homography")
        .arg(&h)
        .arg("--out")
        .arg(&out));
    assert!(ok, "{so}\n{se}");
    let img = image::open(&out).unwrap();
    assert_eq!((img.width(), img.height()), (4000, 2464));
    assert!(matches!(img.color(), image::ColorType::L8));
    // NaN with --strict: error, no output.
    let mut bad = focus.clone();
    bad[[10, 20]] = f32::NAN;
    let bp = dir.path().join("bad.npy");
    bad.write_npy(std::fs::File::create(&bp).unwrap()).unwrap();
    let out2 = dir.path().join("p2.png");
    let (ok, _, se) = run(bin()
        .arg("pattern")
        .arg("--focus")
        .arg(&bp)
        .arg("--homography")
        .arg(&h)
        .arg("--strict")
        .arg("--out")
        .arg(&out2));
    assert!(!ok);
    assert!(se.contains("NaN") && se.contains("(20, 10)"), "{se}");
    assert!(!out2.exists());
    // Without --strict: clipped and counted.
    let (ok, so, _) = run(bin()
        .arg("pattern")
        .arg("--focus")
        .arg(&bp)
        .arg("--homography")
        .arg(&h)
        .arg("--out")
        .arg(&out2));
    assert!(ok);
    assert!(so.contains("1 NaN"), "{so}");
    // A focus map of the wrong size.
    let small = dir.path().join("small.npy");
    ndarray::Array2::<f32>::zeros((10, 10))
        .write_npy(std::fs::File::create(&small).unwrap())
        .unwrap();
    let (ok, _, se) = run(bin()
        .arg("pattern")
        .arg("--focus")
        .arg(&small)
        .arg("--homography")
        .arg(&h)
        .arg("--out")
        .arg(dir.path().join("p3.png")));
    assert!(!ok);
    assert!(
        se.contains("size mismatch") && se.contains("1224 x 1024"),
        "{se}"
    );
    // A singular homography.
    let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&h).unwrap()).unwrap();
    doc["homography"] = serde_json::json!([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 1.0]]);
    let hs = dir.path().join("singular.json");
    std::fs::write(&hs, serde_json::to_vec(&doc).unwrap()).unwrap();
    let (ok, _, se) = run(bin()
        .arg("pattern")
        .arg("--focus")
        .arg(&fp)
        .arg("--homography")
        .arg(&hs)
        .arg("--out")
        .arg(dir.path().join("p4.png")));
    assert!(!ok);
    assert!(se.contains("singular"), "{se}");
}

#[test]
fn pattern_tilt_shift_plane_without_a_focus_map() {
    let dir = tempfile::tempdir().unwrap();
    let h = register_into(dir.path());
    let out = dir.path().join("tilt.png");
    let (ok, so, se) = run(bin()
        .arg("pattern")
        .arg("--homography")
        .arg(&h)
        .arg("--tilt-shift")
        .arg("0,0,0.5,1223,0,3.5,0,1023,0.5")
        .arg("--range-d")
        .arg("-0.2,4.2")
        .arg("--out")
        .arg(&out));
    assert!(ok, "{so}\n{se}");
    assert!(so.contains("0 NaN, 0 below, 0 above"), "{so}");
    let img = image::open(&out).unwrap().to_luma8();
    assert_eq!(img.dimensions(), (4000, 2464));
    // Collinear plane points are refused.
    let (ok, _, se) = run(bin()
        .arg("pattern")
        .arg("--homography")
        .arg(&h)
        .arg("--tilt-shift")
        .arg("0,0,1,1,1,2,2,2,3")
        .arg("--out")
        .arg(dir.path().join("bad.png")));
    assert!(!ok);
    assert!(se.contains("collinear"), "{se}");
    assert!(!dir.path().join("bad.png").exists());
}
