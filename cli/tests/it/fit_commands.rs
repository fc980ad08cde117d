//! CLI tests of `simulate` and `fit`: the shipped sample, and bad input (clear error naming the
//! file and key, non-zero exit, no output).

use super::common::bin;
use std::path::{Path, PathBuf};

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/psf_stack")
}

fn copy_sample(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("svaf-fitcli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    for e in std::fs::read_dir(sample()).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), d.join(e.file_name())).unwrap();
    }
    d
}

fn fit_fails(dir: &Path, needles: &[&str]) {
    let out_dir = dir.join("out");
    let out = bin()
        .arg("fit")
        .arg(dir)
        .arg("--out")
        .arg(&out_dir)
        .args(["--pupil-n", "96", "--zernike", "5"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {err}");
    for n in needles {
        assert!(err.contains(n), "stderr should mention `{n}`: {err}");
    }
    assert!(!out_dir.join("calib.json").exists(), "no output on error");
}

fn edit_manifest(dir: &Path, f: impl Fn(String) -> String) {
    let p = dir.join("manifest.toml");
    let s = std::fs::read_to_string(&p).unwrap();
    std::fs::write(&p, f(s)).unwrap();
}

#[test]
fn bad_measurements_are_refused_with_the_file_and_key() {
    let d = copy_sample("missing");
    std::fs::remove_file(d.join("f003.png")).unwrap();
    fit_fails(&d, &["manifest.toml", "frame[3].file", "f003.png"]);

    let d = copy_sample("nokey");
    edit_manifest(&d, |s| s.replace("bit_depth = 16\n", ""));
    fit_fails(&d, &["manifest.toml", "bit_depth"]);

    let d = copy_sample("range");
    edit_manifest(&d, |s| {
        s.replacen(
            "ramp_cycles_per_px = 0.0\n",
            "ramp_cycles_per_px = 0.9\n",
            1,
        )
    });
    fit_fails(&d, &["ramp_cycles_per_px", "0.9"]);

    let d = copy_sample("size");
    image::GrayImage::new(10, 12)
        .save(d.join("f005.png"))
        .unwrap();
    fit_fails(&d, &["f005.png", "image size"]);

    let d = copy_sample("saturated");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(64, 64, image::Luma([65535]))
        .save(d.join("f002.png"))
        .unwrap();
    fit_fails(&d, &["f002.png", "saturat"]);

    let d = copy_sample("nosource");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(64, 64, image::Luma([100]))
        .save(d.join("f004.png"))
        .unwrap();
    fit_fails(&d, &["f004.png", "source"]);

    let d = copy_sample("onedepth");
    edit_manifest(&d, |s| {
        s.lines()
            .map(|l| {
                if l.starts_with("object_diopter") {
                    "object_diopter = 2.0".to_string()
                } else {
                    l.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join("\n")
    });
    fit_fails(&d, &["object_diopter", "not identifiable"]);
}

#[test]
fn fit_of_the_sample_writes_calib_json_and_refuses_to_overwrite() {
    let d = std::env::temp_dir().join(format!("svaf-fitcli-ok-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let run = |force: bool| {
        let mut c = bin();
        c.arg("fit").arg(sample()).arg("--out").arg(&d).args([
            "--pupil-n",
            "128",
            "--zernike",
            "5-11",
            "--max-iters",
            "30",
        ]);
        c.arg("--truth").arg(sample().join("truth.toml"));
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let out = run(false);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let cal: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("calib.json")).unwrap()).unwrap();
    assert_eq!(cal["schema_version"], 1);
    let gain = cal["parameters"]["focus_gain_d_per_cpx"]["value"]
        .as_f64()
        .unwrap();
    let sigma = cal["parameters"]["focus_gain_d_per_cpx"]["sigma"]
        .as_f64()
        .unwrap();
    // The sample's truth is 11.6 D per cycle/px.
    assert!(
        (gain - 11.6).abs() < 5.0 * sigma + 1e-3,
        "{gain} +- {sigma}"
    );
    assert!(cal["parameters"]["zernike"]["5"]["value"].is_number());
    assert_eq!(cal["fit"]["quality"], "ok");
    // The residual contact sheet: every frame, pages at least 800 px wide.
    let sheet = image::open(d.join("residuals.png")).unwrap();
    assert!(sheet.width() >= 800, "sheet {} px wide", sheet.width());
    let wrote = String::from_utf8_lossy(&out.stdout);
    assert!(wrote.contains("residuals.png"), "{wrote}");
    psf_of_the_calibration_equals_psf_of_its_values(&d, &cal);
    let again = run(false);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
}

/// `psf --calib calib.json` renders what `psf` renders with the file's values given as flags.
fn psf_of_the_calibration_equals_psf_of_its_values(d: &Path, cal: &serde_json::Value) {
    let common = [
        "--ramp",
        "0.05",
        "--object-d",
        "2.3",
        "--pupil-n",
        "64",
        "--crop",
        "32",
    ];
    let a = d.join("psf_calib.npy");
    let out = bin()
        .arg("psf")
        .arg("--calib")
        .arg(d.join("calib.json"))
        .args(common)
        .arg("--out")
        .arg(&a)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let p = &cal["parameters"];
    let v = |x: &serde_json::Value| x["value"].as_f64().unwrap();
    let o = &cal["optics"];
    let zernike: Vec<String> = p["zernike"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, e)| format!("{k}={}", v(e)))
        .collect();
    let b = d.join("psf_flags.npy");
    let flags = [
        ("--wavelength-nm", o["wavelength_m"].as_f64().unwrap() * 1e9),
        (
            "--relay-focal-mm",
            o["relay_focal_m"].as_f64().unwrap() * 1e3,
        ),
        (
            "--objective-focal-mm",
            o["objective_focal_m"].as_f64().unwrap() * 1e3,
        ),
        (
            "--stop-radius-mm",
            o["stop_radius_m"].as_f64().unwrap() * 1e3,
        ),
        ("--plate-aperture-radius-mm", v(&p["cp1_radius_m"]) * 1e3),
        (
            "--pixel-pitch-um",
            o["camera_pitch_m"].as_f64().unwrap() * 1e6,
        ),
        ("--slm-pitch-um", o["slm_pitch_m"].as_f64().unwrap() * 1e6),
        ("--c0-m2", v(&p["c0_m2"])),
        ("--focus-offset-d", v(&p["focus_offset_d"])),
        ("--focus-gain", v(&p["focus_gain_d_per_cpx"])),
        ("--plate-rotation-rad", v(&p["plate_rotation_rad"])),
    ];
    let mut c = bin();
    c.arg("psf")
        .args(common)
        .arg("--zernike")
        .arg(zernike.join(","));
    for (k, x) in flags {
        c.arg(k).arg(format!("{x:e}"));
    }
    let out = c.arg("--out").arg(&b).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let a: ndarray::Array2<f64> = ndarray_npy::read_npy(&a).unwrap();
    let b: ndarray::Array2<f64> = ndarray_npy::read_npy(&b).unwrap();
    let peak = a.iter().cloned().fold(0.0, f64::max);
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    assert!(
        peak > 0.0 && worst <= 1e-9 * peak,
        "{worst:e} of peak {peak:e}"
    );
}

#[test]
fn a_fit_that_fails_its_checks_exits_non_zero_and_later_commands_refuse_it() {
    let d = std::env::temp_dir().join(format!("svaf-fitcli-poor-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    let fit = |accept: bool, out: &Path| {
        let mut c = bin();
        c.arg("fit").arg(sample()).arg("--out").arg(out);
        c.args(["--pupil-n", "96", "--zernike", "5-11", "--max-iters", "1"]);
        if accept {
            c.arg("--accept-poor-fit");
        }
        c.output().unwrap()
    };
    let out = fit(false, &d.join("fit"));
    let err = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        !out.status.success(),
        "a fit cut off at 1 iteration must fail: {stdout}"
    );
    assert!(
        err.contains("quality checks") && err.contains("not_converged"),
        "{err}"
    );
    assert!(
        stdout.contains("--max-iters"),
        "the hint names what to try: {stdout}"
    );
    let calib = d.join("fit/calib.json");
    let cal: serde_json::Value = serde_json::from_slice(&std::fs::read(&calib).unwrap()).unwrap();
    assert_eq!(cal["fit"]["quality"], "not_converged");
    assert_eq!(cal["fit"]["quality_checks"]["converged"], false);
    let lut = |accept: bool, out: &str| {
        let mut c = bin();
        c.arg("lut")
            .arg("--calib")
            .arg(&calib)
            .arg("--out-dir")
            .arg(d.join(out));
        if accept {
            c.arg("--accept-poor-fit");
        }
        c.output().unwrap()
    };
    std::fs::create_dir_all(d.join("lut")).unwrap();
    let refused = lut(false, "lut");
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success());
    assert!(
        err.contains("calib.json")
            && err.contains("fit.quality")
            && err.contains("--accept-poor-fit"),
        "{err}"
    );
    assert_eq!(
        std::fs::read_dir(d.join("lut")).unwrap().count(),
        0,
        "nothing written when refused"
    );
    let accepted = lut(true, "lut");
    // A missing --out-dir is created.
    assert!(lut(true, "lut_new").status.success());
    assert!(d.join("lut_new/dioptre_lut.csv").is_file());
    assert!(
        accepted.status.success(),
        "{}",
        String::from_utf8_lossy(&accepted.stderr)
    );
    assert!(fit(true, &d.join("fit2")).status.success());
    let bad = bin()
        .arg("fit")
        .arg(sample())
        .arg("--out")
        .arg(d.join("fit3"))
        .args(["--max-chi2-dof", "0.5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--max-chi2-dof"));
    assert!(!d.join("fit3").exists());
    std::fs::remove_dir_all(&d).unwrap();
}
