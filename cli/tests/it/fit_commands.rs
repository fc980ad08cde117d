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
    let again = run(false);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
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
