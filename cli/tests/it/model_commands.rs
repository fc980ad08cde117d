//! CLI tests of the model subcommands: `aperture`, `psf`, `bench`.

use super::common::bin;
use std::path::PathBuf;

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("svaf-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn aperture_reports_rest_f_number_and_the_76_percent_ramp() {
    let d = tmpdir("aperture");
    let plot = d.join("a.png");
    let out = bin()
        .args(["aperture", "--plot"])
        .arg(&plot)
        .arg("--mask-dir")
        .arg(d.join("masks"))
        .args(["--mask-size", "32", "--steps", "5"])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("rest f/6.80"), "{text}");
    let line = text
        .lines()
        .find(|l| l.contains("throughput falls to 76 %"))
        .expect("76 % line");
    // The ramp printed there reproduces 76 % through the library.
    let nu: f64 = line
        .split("= ")
        .nth(1)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let o = svaf_model::OpticsConfig::prototype();
    let t = svaf_model::aperture::throughput(&o, o.plate_aperture_radius_m, nu);
    assert!((t - 0.76).abs() < 1e-3, "{t}");
    assert!(plot.exists());
    assert_eq!(std::fs::read_dir(d.join("masks")).unwrap().count(), 5);
    // No overwrite without --force, and a non-zero exit naming the file.
    let again = bin()
        .args(["aperture", "--plot"])
        .arg(&plot)
        .output()
        .unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
}

#[test]
fn psf_writes_a_through_focus_stack_and_refuses_bad_input() {
    let d = tmpdir("psf");
    let out = bin()
        .args([
            "psf",
            "--pupil-n",
            "48",
            "--crop",
            "32",
            "--through-focus",
            "1.8:2.2:3",
            "--zernike",
            "5=0.1",
            "--out",
        ])
        .arg(d.join("s.npy"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(d.join("s.npy")).unwrap();
    assert!(String::from_utf8_lossy(&bytes[..128]).contains("(3, 32, 32)"));
    let bad = bin()
        .args([
            "psf",
            "--pupil-n",
            "48",
            "--crop",
            "32",
            "--stop-radius-mm",
            "-1",
            "--out",
        ])
        .arg(d.join("b.png"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--stop-radius-mm"));
    assert!(!d.join("b.png").exists());
    let alias = bin()
        .args([
            "psf",
            "--pupil-n",
            "32",
            "--crop",
            "16",
            "--object-d",
            "4",
            "--out",
        ])
        .arg(d.join("c.png"))
        .output()
        .unwrap();
    assert!(!alias.status.success());
    assert!(
        String::from_utf8_lossy(&alias.stderr).contains("alias"),
        "{}",
        String::from_utf8_lossy(&alias.stderr)
    );
}

#[test]
fn a_closed_stdout_pipe_does_not_panic_and_the_outputs_are_written() {
    // The reader goes away before the command prints (as with `| head -0`): the command must
    // still write its figure and exit 0, with no panic message.
    let t = tempfile::tempdir().unwrap();
    let plot = t.path().join("a.png");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_svaf-calib"))
        .arg("aperture")
        .arg("--plot")
        .arg(&plot)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(plot.is_file());
}

#[test]
fn aperture_with_a_calibration_uses_its_fitted_values() {
    // A calibration with CP1's radius 10 % small, a focus offset of 1 D and a gain of 11 D per
    // cycle/px must give the table the same optics flags give.
    let t = tempfile::tempdir().unwrap();
    let mut cal =
        svaf_calib::calibration::Calibration::nominal(svaf_model::OpticsConfig::prototype(), 1.0);
    cal.parameters.cp1_radius_m = svaf_calib::calibration::Estimate::exact(5.625e-3);
    let gain = 11.0;
    cal.parameters.focus_gain_d_per_cpx = svaf_calib::calibration::Estimate::exact(gain);
    let path = t.path().join("calib.json");
    std::fs::write(&path, serde_json::to_vec(&cal).unwrap()).unwrap();
    let table = |args: &[&str], plot: &str| {
        let out = bin()
            .arg("aperture")
            .args(args)
            .arg("--plot")
            .arg(t.path().join(plot))
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    };
    let with_cal = table(&["--calib", path.to_str().unwrap()], "a.png");
    // The same overlap from the flags; the dioptre column differs only by the gain.
    let flags = table(
        &[
            "--plate-aperture-radius-mm",
            "5.625",
            "--focus-offset-d",
            "1.0",
        ],
        "b.png",
    );
    let rows = |s: &str| -> Vec<Vec<f64>> {
        s.lines()
            .filter_map(|l| {
                let v: Vec<f64> = l
                    .split_whitespace()
                    .filter_map(|w| w.parse().ok())
                    .collect();
                (v.len() == 8).then_some(v)
            })
            .collect()
    };
    let (a, b) = (rows(&with_cal), rows(&flags));
    assert_eq!(a.len(), 11, "{with_cal}");
    assert_eq!(a.len(), b.len());
    for (ra, rb) in a.iter().zip(&b) {
        assert!((ra[1] - (1.0 + gain * ra[0])).abs() < 1e-3, "{ra:?}");
        for k in [0, 2, 3, 4, 5, 6, 7] {
            assert_eq!(ra[k], rb[k], "column {k}: {ra:?} vs {rb:?}");
        }
    }
    assert!(with_cal.contains("R1 5.625 mm"), "{with_cal}");
}
