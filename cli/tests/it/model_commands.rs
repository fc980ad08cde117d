//! CLI tests of the model subcommands: `aperture`, `psf`, `bench`.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_svaf-calib"))
}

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
    assert!(String::from_utf8_lossy(&bad.stderr).contains("stop_radius_m"));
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
