//! The output discipline seen from the command line: every output path checked before the
//! work, a refused run changes nothing, `--force` replaces only the command's own files.

use super::common::{bin, run_ok};
use std::path::Path;
use std::time::{Duration, Instant};

fn repo() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run_err(args: &[&str]) -> String {
    let o = bin().args(args).output().unwrap();
    assert!(!o.status.success(), "{args:?} succeeded");
    assert_eq!(o.status.code(), Some(1), "{args:?}");
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Names in `dir`, sorted.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_dot_grid_fit_refuses_an_uncreatable_out_before_the_work() {
    let t = tempfile::tempdir().unwrap();
    let blocker = t.path().join("plain");
    std::fs::write(&blocker, b"a file").unwrap();
    let out = blocker.join("calib");
    let grid = repo().join("measurements/dot_grid");
    let t0 = Instant::now();
    let e = run_err(&[
        "fit",
        grid.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    // The fit itself takes seconds; the refusal comes before it.
    assert!(t0.elapsed() < Duration::from_secs(2), "{:?}", t0.elapsed());
    assert!(
        e.contains("plain") && e.contains("expected a folder"),
        "{e}"
    );
    assert_eq!(names(t.path()), ["plain"]);
}

#[test]
fn fit_refuses_an_out_that_is_or_contains_its_measurement_folder() {
    let t = tempfile::tempdir().unwrap();
    let m = t.path().join("m");
    std::fs::create_dir(&m).unwrap();
    std::fs::write(m.join("manifest.toml"), b"not read").unwrap();
    for out in [&m, t.path()] {
        let e = run_err(&[
            "fit",
            m.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--force",
        ]);
        assert!(e.contains("apart from the inputs"), "{e}");
    }
    assert_eq!(names(&m), ["manifest.toml"]);
}

#[test]
fn a_psf_stack_with_one_existing_frame_writes_no_frame() {
    let t = tempfile::tempdir().unwrap();
    std::fs::write(t.path().join("s_002.png"), b"earlier").unwrap();
    let out = t.path().join("s.png");
    let args = [
        "psf",
        "--through-focus",
        "1.8:2.2:5",
        "--pupil-n",
        "32",
        "--crop",
        "16",
    ];
    let mut a = args.to_vec();
    a.extend(["--out", out.to_str().unwrap()]);
    let e = run_err(&a);
    assert!(e.contains("s_002.png") && e.contains("--force"), "{e}");
    assert_eq!(names(t.path()), ["s_002.png"]);
    a.push("--force");
    run_ok(&a);
    let expected: Vec<String> = (0..5).map(|i| format!("s_{i:03}.png")).collect();
    assert_eq!(names(t.path()), expected);
    assert_ne!(
        std::fs::read(t.path().join("s_002.png")).unwrap(),
        b"earlier"
    );
}

#[test]
fn lut_with_a_folder_in_place_of_an_output_replaces_nothing() {
    let t = tempfile::tempdir().unwrap();
    let d = t.path().to_str().unwrap();
    run_ok(&["lut", "--out-dir", d, "--samples", "11"]);
    let files = names(t.path());
    assert_eq!(files.len(), 8, "{files:?}");
    let before: Vec<Vec<u8>> = files
        .iter()
        .map(|f| std::fs::read(t.path().join(f)).unwrap())
        .collect();
    std::fs::remove_file(t.path().join("grey_lut.npy")).unwrap();
    std::fs::create_dir(t.path().join("grey_lut.npy")).unwrap();
    let e = run_err(&["lut", "--out-dir", d, "--samples", "21", "--force"]);
    assert!(
        e.contains("grey_lut.npy") && e.contains("found a folder"),
        "{e}"
    );
    for (f, b) in files.iter().zip(&before) {
        if f != "grey_lut.npy" {
            assert_eq!(&std::fs::read(t.path().join(f)).unwrap(), b, "{f} changed");
        }
    }
    assert_eq!(names(t.path()), files, "staging left behind");
}

#[test]
fn aperture_leaves_unrelated_files_beside_its_plot() {
    let t = tempfile::tempdir().unwrap();
    let bystander = t.path().join("aperture.tmp.png");
    std::fs::write(&bystander, b"mine").unwrap();
    let plot = t.path().join("aperture.png");
    let masks = t.path().join("masks");
    let args = [
        "aperture",
        "--steps",
        "3",
        "--mask-size",
        "16",
        "--plot",
        plot.to_str().unwrap(),
        "--mask-dir",
        masks.to_str().unwrap(),
    ];
    run_ok(&args);
    assert_eq!(std::fs::read(&bystander).unwrap(), b"mine");
    assert_eq!(names(&masks).len(), 3);
    // Without --force an existing plot refuses the run before any mask is written.
    std::fs::remove_dir_all(&masks).unwrap();
    let e = run_err(&args);
    assert!(e.contains("aperture.png") && e.contains("--force"), "{e}");
    assert!(!masks.exists());
    assert_eq!(names(t.path()), ["aperture.png", "aperture.tmp.png"]);
}

#[test]
fn manifest_refuses_to_write_over_its_own_header() {
    let t = tempfile::tempdir().unwrap();
    let header = t.path().join("manifest.toml");
    std::fs::write(&header, b"kind = \"psf_stack\"\n").unwrap();
    let frames = t.path().join("frames.csv");
    std::fs::write(&frames, b"file,object_diopter,ramp_cycles_per_px\n").unwrap();
    let e = run_err(&[
        "manifest",
        t.path().to_str().unwrap(),
        "--header",
        header.to_str().unwrap(),
        "--frames",
        frames.to_str().unwrap(),
        "--force",
    ]);
    assert!(e.contains("apart from the inputs"), "{e}");
    assert_eq!(std::fs::read(&header).unwrap(), b"kind = \"psf_stack\"\n");
}
