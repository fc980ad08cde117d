//! SIGINT/SIGTERM during a writing command: the process exits 130/143 once its staging folder
//! exists, no staging or scratch folder remains, and the earlier outputs (and unrelated files)
//! are byte for byte as they were.

use super::common::bin;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Every file under `dir` (relative path -> bytes); empty if `dir` does not exist.
fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(base: &Path, d: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(base, &p, out);
            } else {
                let rel = p.strip_prefix(base).unwrap().to_string_lossy().into_owned();
                out.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    let mut out = BTreeMap::new();
    if dir.is_dir() {
        walk(dir, dir, &mut out);
    }
    out
}

/// Names in `dir` that are staging folders.
fn staging_in(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.contains(".svaf-staging-"))
                .collect()
        })
        .unwrap_or_default()
}

/// Scratch folders of process `pid` in the system temporary folder.
fn scratch_of(pid: u32) -> Vec<String> {
    let tag = format!("-{pid}-");
    std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("svaf") && n.contains(&tag))
        .collect()
}

/// Run `svaf-calib args`, send `signal` (`INT` or `TERM`) shortly after a staging folder
/// appears in `watch`, and return the exit code, stderr and the process id.
fn interrupt(args: &[&str], watch: &Path, signal: &str) -> (Option<i32>, String, u32) {
    interrupt_when(args, signal, &|_| !staging_in(watch).is_empty())
}

/// Run `svaf-calib args` and send `signal` 150 ms after `ready(pid)` holds.
fn interrupt_when(
    args: &[&str],
    signal: &str,
    ready: &dyn Fn(u32) -> bool,
) -> (Option<i32>, String, u32) {
    let mut child = bin()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    let pid = child.id();
    while !ready(pid) {
        if let Some(status) = child.try_wait().unwrap() {
            panic!("{args:?} ended ({status}) before it was ready to interrupt");
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "never ready");
        std::thread::sleep(Duration::from_millis(2));
    }
    // Into the work (every command here runs for a second or more after its check).
    std::thread::sleep(Duration::from_millis(150));
    assert!(
        child.try_wait().unwrap().is_none(),
        "{args:?} ended too soon"
    );
    let sent = std::process::Command::new("kill")
        .args([format!("-{signal}"), pid.to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let out = child.wait_with_output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        pid,
    )
}

/// An output folder holding an earlier run's `files` and an unrelated file.
fn earlier_outputs(dir: &Path, files: &[&str]) -> BTreeMap<String, Vec<u8>> {
    std::fs::create_dir_all(dir).unwrap();
    for f in files {
        std::fs::write(dir.join(f), format!("earlier {f}")).unwrap();
    }
    std::fs::write(dir.join("notes.txt"), b"not an output").unwrap();
    snapshot(dir)
}

/// The common assertions after an interrupt.
fn check_clean(
    (code, stderr, pid): (Option<i32>, String, u32),
    expected_code: i32,
    out: &Path,
    before: &BTreeMap<String, Vec<u8>>,
) {
    assert_eq!(code, Some(expected_code), "{stderr}");
    assert!(stderr.contains("interrupted"), "{stderr}");
    assert_eq!(&snapshot(out), before, "outputs changed");
    assert!(staging_in(out).is_empty(), "{:?}", staging_in(out));
    if let Some(parent) = out.parent() {
        assert!(staging_in(parent).is_empty(), "{:?}", staging_in(parent));
    }
    assert!(scratch_of(pid).is_empty(), "{:?}", scratch_of(pid));
}

#[test]
fn interrupted_simulate_leaves_earlier_outputs_and_no_new_folder() {
    let t = tempfile::tempdir().unwrap();
    let truth = repo().join("measurements/dot_grid_truth.toml");
    let truth = truth.to_str().unwrap();
    // Into an earlier output folder, with --force.
    let out = t.path().join("sim");
    let before = earlier_outputs(&out, &["manifest.toml", "f000.png", "dark.png"]);
    let o = out.to_str().unwrap();
    let r = interrupt(
        &["simulate", "--truth", truth, "--out", o, "--force"],
        &out,
        "INT",
    );
    check_clean(r, 130, &out, &before);
    // Into a new folder: nothing appears.
    let fresh = t.path().join("fresh");
    let f = fresh.to_str().unwrap();
    let r = interrupt(
        &["simulate", "--truth", truth, "--out", f],
        t.path(),
        "TERM",
    );
    check_clean(r, 143, &fresh, &BTreeMap::new());
    assert!(!fresh.exists());
}

#[test]
fn interrupted_fit_keeps_the_earlier_calibration_and_figure() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("calib");
    let before = earlier_outputs(&out, &["calib.json", "residuals.png"]);
    let stack = repo().join("measurements/psf_stack");
    let r = interrupt(
        &[
            "fit",
            stack.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--force",
        ],
        &out,
        "INT",
    );
    check_clean(r, 130, &out, &before);
}

#[test]
fn interrupted_psf_stack_writes_no_frame() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("psf");
    let before = earlier_outputs(&out, &["s_000.png", "s_001.png"]);
    let target = out.join("s.png");
    let r = interrupt(
        &[
            "psf",
            "--pupil-n",
            "1024",
            "--through-focus",
            "1:3:200",
            "--out",
            target.to_str().unwrap(),
            "--force",
        ],
        &out,
        "INT",
    );
    check_clean(r, 130, &out, &before);
}

#[test]
fn interrupted_evaluate_removes_its_scratch_folders() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("eval");
    let before = earlier_outputs(&out, &["report.md"]);
    let truth = repo().join("measurements/psf_stack_truth.toml");
    // Interrupted while a section's scratch folder exists.
    let r = interrupt_when(
        &[
            "evaluate",
            "--quick",
            "--sections",
            "2",
            "--truth",
            truth.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--force",
        ],
        "TERM",
        &|pid| !staging_in(&out).is_empty() && !scratch_of(pid).is_empty(),
    );
    check_clean(r, 143, &out, &before);
}

#[test]
fn interrupted_autofocus_keeps_the_earlier_depth_maps() {
    let t = tempfile::tempdir().unwrap();
    let out = t.path().join("af");
    let before = earlier_outputs(&out, &["depth.png", "depth.json", "depth.npy"]);
    let scene = repo().join("measurements/scenes/robot");
    let r = interrupt(
        &[
            "autofocus",
            "cdaf",
            "--scene",
            scene.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--force",
        ],
        &out,
        "INT",
    );
    check_clean(r, 130, &out, &before);
}
