//! `svaf-calib evaluate --quick`: every table in report.md is its CSV cell for cell, every
//! number is finite, the section-1 summary agrees with its raw CSV, charts are valid PNGs, and
//! an existing report is not replaced without --force.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(out: &Path, force: bool) -> std::process::Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_svaf-calib"));
    c.arg("evaluate")
        .arg("--quick")
        .arg("--out")
        .arg(out)
        .arg("--robot")
        .arg(root().join("measurements/scenes/robot"))
        .arg("--truth")
        .arg(root().join("measurements/psf_stack_truth.toml"));
    if force {
        c.arg("--force");
    }
    c.output().expect("run svaf-calib")
}

fn parse_csv(text: &str) -> Vec<Vec<String>> {
    text.lines()
        .filter(|l| !l.is_empty())
        .map(|l| l.split(',').map(|c| c.trim().to_string()).collect())
        .collect()
}

/// The markdown tables of the report, keyed by the CSV named in the line above each.
fn report_tables(md: &str) -> HashMap<String, Vec<Vec<String>>> {
    let mut out = HashMap::new();
    let lines: Vec<&str> = md.lines().collect();
    let mut i = 0;
    while i < lines.len() {
        if let Some(rest) = lines[i].strip_prefix("Table `") {
            let name = rest.split('`').next().unwrap().to_string();
            let mut j = i + 1;
            while j < lines.len() && !lines[j].starts_with('|') {
                j += 1;
            }
            let mut rows = vec![];
            while j < lines.len() && lines[j].starts_with('|') {
                let cells: Vec<String> = lines[j]
                    .trim()
                    .trim_start_matches('|')
                    .trim_end_matches('|')
                    .split('|')
                    .map(|c| c.trim().to_string())
                    .collect();
                if !cells.iter().all(|c| c == "---") {
                    rows.push(cells);
                }
                j += 1;
            }
            out.insert(name, rows);
            i = j;
        } else {
            i += 1;
        }
    }
    out
}

fn is_number(s: &str) -> bool {
    s.parse::<f64>().is_ok() || s == "inf" || s == "nan"
}

#[test]
#[ignore = "slow: the whole quick evaluation end to end; .ci/run runs it"]
fn quick_report_matches_its_csvs_and_is_finite() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let o = run(&out, false);
    assert!(
        o.status.success(),
        "evaluate failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for n in 1..=6 {
        assert!(md.contains(&format!("\n## {n}. ")), "section {n} missing");
    }
    assert!(!md.to_lowercase().contains("nan"), "a NaN in the report");
    let tables = report_tables(&md);
    assert!(tables.len() >= 7, "tables: {:?}", tables.keys());
    let mut numbers = 0;
    for (name, rows) in &tables {
        let csv = parse_csv(&std::fs::read_to_string(out.join(name)).unwrap());
        assert_eq!(rows, &csv, "{name}: report table differs from the CSV");
        assert!(csv.len() >= 2, "{name}: no rows");
        for (r, row) in csv.iter().enumerate().skip(1) {
            assert_eq!(row.len(), csv[0].len(), "{name} row {r}: ragged");
            for (c, cell) in row.iter().enumerate() {
                if is_number(cell) {
                    let v: f64 = if cell == "inf" {
                        f64::INFINITY
                    } else {
                        cell.parse().unwrap()
                    };
                    // The only infinite value allowed: a PSNR of identical images.
                    assert!(
                        v.is_finite() || (v == f64::INFINITY && csv[0][c].contains("psnr")),
                        "{name} row {r} col {}: {cell}",
                        csv[0][c]
                    );
                    numbers += 1;
                }
            }
        }
    }
    assert!(numbers > 100, "only {numbers} numbers");
    // Section 1: the summary's per-scene PSNR is the raw table's (one seed in --quick), and the
    // mean column is their mean.
    let summary = parse_csv(&std::fs::read_to_string(out.join("aif_summary.csv")).unwrap());
    let raw = parse_csv(&std::fs::read_to_string(out.join("aif_by_scene.csv")).unwrap());
    let h = &summary[0];
    let scene_cols: Vec<(usize, String)> = h
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.strip_prefix("psnr_db ").map(|s| (i, s.to_string())))
        .collect();
    assert!(scene_cols.len() >= 3, "at least three scenes");
    for row in &summary[1..] {
        let (fam, cap) = (&row[0], &row[1]);
        let mut acc = 0.0;
        for (i, scene) in &scene_cols {
            let v: f64 = row[*i].parse().unwrap();
            acc += v;
            let want: Vec<f64> = raw[1..]
                .iter()
                .filter(|r| &r[0] == scene && &r[2] == fam && &r[3] == cap)
                .map(|r| r[4].parse().unwrap())
                .collect();
            assert_eq!(want.len(), 1, "{fam} {cap} {scene}");
            assert!(
                (v - want[0]).abs() < 0.006,
                "{fam} {cap} {scene}: {v} vs {}",
                want[0]
            );
        }
        let mean: f64 = row[2].parse().unwrap();
        assert!(
            (mean - acc / scene_cols.len() as f64).abs() < 0.011,
            "{fam} {cap}: mean {mean}"
        );
    }
    // Section 1 has every method family, PDAF included.
    for fam in [
        "PDAF",
        "CDAF 3-capture",
        "CDAF 2-capture",
        "focal stack",
        "focal sweep",
        "small aperture",
    ] {
        assert!(summary.iter().any(|r| r[0] == fam), "{fam} missing");
    }
    // Charts referenced by the report exist and decode.
    let mut charts = 0;
    for l in md.lines().filter(|l| l.starts_with("![")) {
        let file = l.split("](").nth(1).unwrap().trim_end_matches(')');
        let img = image::open(out.join(file)).unwrap();
        assert!(img.width() > 100 && img.height() > 100);
        charts += 1;
    }
    assert!(charts >= 6, "{charts} charts");
    // No overwrite without --force; nothing changed.
    let before = std::fs::read(out.join("report.md")).unwrap();
    let o = run(&out, false);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("report.md"));
    assert_eq!(std::fs::read(out.join("report.md")).unwrap(), before);
}

/// Every file under `dir`, relative to it, sorted.
fn tree(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

#[test]
fn sample_data_section_regenerates_the_shipped_folders() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("samples");
    let o = Command::new(env!("CARGO_BIN_EXE_svaf-calib"))
        .args(["evaluate", "--sections", "sample-data", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "evaluate failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## sample-data. "), "{md}");
    assert!(!md.contains("## 1. "), "sections 1-6 ran: {md}");
    for name in [
        "replay_step_edge",
        "replay_dual_pixel",
        "sequence_moving_square",
    ] {
        let (ours, shipped) = (out.join(name), root().join("measurements").join(name));
        let files = tree(&ours);
        assert_eq!(files, tree(&shipped), "{name}: file lists differ");
        for f in files {
            let (x, y) = (
                std::fs::read(ours.join(&f)).unwrap(),
                std::fs::read(shipped.join(&f)).unwrap(),
            );
            if x == y {
                continue;
            }
            // The replays' images were rendered before later rounding-level changes of the
            // simulator: the same size, every value within one count of an 8-bit file or
            // 8 counts of a 16-bit one (1.2e-4 of full scale).
            assert!(
                name != "sequence_moving_square" && f.extension().is_some_and(|e| e == "png"),
                "{name}/{} differs from the shipped file",
                f.display()
            );
            let (a, b) = (
                image::load_from_memory(&x).unwrap().into_luma16(),
                image::load_from_memory(&y).unwrap().into_luma16(),
            );
            assert_eq!(a.dimensions(), b.dimensions(), "{name}/{}", f.display());
            // The tolerance in 16-bit units.
            let count = if image::load_from_memory(&y)
                .unwrap()
                .color()
                .bytes_per_pixel()
                == 1
            {
                257
            } else {
                8
            };
            let worst = a
                .pixels()
                .zip(b.pixels())
                .map(|(p, q)| (p[0] as i32 - q[0] as i32).abs())
                .max()
                .unwrap();
            assert!(worst <= count, "{name}/{}: {worst} apart", f.display());
        }
    }
}

#[test]
fn an_unknown_section_name_is_refused_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_svaf-calib"))
        .args(["evaluate", "--sections", "no-such-study", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("no-such-study") && err.contains("pdaf-study"),
        "{err}"
    );
    assert!(!dir.path().join("x").exists());
}
