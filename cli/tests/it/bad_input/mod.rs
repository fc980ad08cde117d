//! The bad-input corpus: table-driven cases over every subcommand, each with the inputs it
//! writes into its own temporary folder (built from the shipped samples under `measurements/`),
//! the command line, the expected exit code, a phrase the message must contain, and the check
//! that every file present before the run is still there, byte for byte, afterwards. Every case
//! must fail up front; all failing cases are reported at once.

mod cases;
mod cases_af;
mod cases_data;
mod cases_slm;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// Builds part of a case's input folder.
pub type Setup = Box<dyn Fn(&Path) + Send + Sync>;

/// One bad input.
pub struct Case {
    pub name: String,
    /// Command-line arguments; `{T}` is the case's folder, `{M}` the shipped `measurements/`.
    pub args: Vec<String>,
    pub setup: Vec<Setup>,
    /// Expected exit code: 1 a refused input, 2 a usage error (clap), 3 measured nothing.
    pub code: i32,
    /// A phrase the standard error must contain.
    pub phrase: String,
}

impl Case {
    pub fn new(name: impl Into<String>, args: &[&str], code: i32, phrase: &str) -> Self {
        Self {
            name: name.into(),
            args: args.iter().map(|s| s.to_string()).collect(),
            setup: Vec::new(),
            code,
            phrase: phrase.into(),
        }
    }

    pub fn with(mut self, s: Setup) -> Self {
        self.setup.push(s);
        self
    }
}

/// The shipped samples.
pub fn measurements() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements")
}

/// Copy `measurements/src` (a file or a folder, not recursive below one level) to `dst`.
pub fn copy(src: &'static str, dst: &'static str) -> Setup {
    Box::new(move |t| {
        let from = measurements().join(src);
        let to = t.join(dst);
        if from.is_dir() {
            std::fs::create_dir_all(&to).unwrap();
            for e in std::fs::read_dir(&from).unwrap() {
                let e = e.unwrap();
                if e.path().is_file() {
                    std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
                }
            }
        } else {
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(from, to).unwrap();
        }
    })
}

/// Write `bytes` to `dst`.
pub fn write(dst: &'static str, bytes: impl Into<Vec<u8>>) -> Setup {
    let bytes = bytes.into();
    Box::new(move |t| {
        let to = t.join(dst);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::write(to, &bytes).unwrap();
    })
}

/// Create the folder `dst`.
pub fn mkdir(dst: &'static str) -> Setup {
    Box::new(move |t| std::fs::create_dir_all(t.join(dst)).unwrap())
}

/// Replace the first line of `dst` that starts with `key` by `line` (the case's input must have
/// such a line; a missing one is a bug of the corpus).
pub fn set_line(dst: &'static str, key: &'static str, line: String) -> Setup {
    Box::new(move |t| {
        let p = t.join(dst);
        let text = std::fs::read_to_string(&p).unwrap();
        let mut done = false;
        let out: Vec<String> = text
            .lines()
            .map(|l| {
                if !done && l.trim_start().starts_with(key) {
                    done = true;
                    line.clone()
                } else {
                    l.to_string()
                }
            })
            .collect();
        assert!(done, "corpus bug: no line `{key}` in {}", p.display());
        std::fs::write(&p, out.join("\n") + "\n").unwrap();
    })
}

/// Append `text` to `dst`.
pub fn append(dst: &'static str, text: &'static str) -> Setup {
    Box::new(move |t| {
        use std::io::Write;
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(t.join(dst))
            .unwrap();
        f.write_all(text.as_bytes()).unwrap();
    })
}

/// Edit the JSON document `dst` in place.
pub fn edit_json(
    dst: &'static str,
    f: impl Fn(&mut serde_json::Value) + Send + Sync + 'static,
) -> Setup {
    Box::new(move |t| {
        let p = t.join(dst);
        let mut v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
        f(&mut v);
        std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
    })
}

/// Keep the first `n` bytes of `dst`.
pub fn truncate(dst: &'static str, n: usize) -> Setup {
    Box::new(move |t| {
        let p = t.join(dst);
        let b = std::fs::read(&p).unwrap();
        std::fs::write(&p, &b[..n.min(b.len())]).unwrap();
    })
}

/// Overwrite every PNG in folder `dst` whose name starts with `prefix` by a black image of the
/// same size (8-bit grey).
pub fn blacken(dst: &'static str, prefix: &'static str) -> Setup {
    Box::new(move |t| {
        for e in std::fs::read_dir(t.join(dst)).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if name.starts_with(prefix) && name.ends_with(".png") {
                let (w, h) = image::image_dimensions(&p).unwrap();
                image::GrayImage::new(w, h).save(&p).unwrap();
            }
        }
    })
}

/// Every file under `dir` with its bytes.
fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.clone(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// Run one case; `Err` says what went wrong.
fn run_case(c: &Case) -> Result<Duration, String> {
    let dir = tempfile::tempdir().unwrap();
    let t = dir.path();
    for s in &c.setup {
        s(t);
    }
    let before = snapshot(t);
    let m = measurements();
    let args: Vec<String> = c
        .args
        .iter()
        .map(|a| {
            a.replace("{T}", &t.display().to_string())
                .replace("{M}", &m.display().to_string())
        })
        .collect();
    let start = Instant::now();
    let mut child = super::common::bin()
        .args(&args)
        .current_dir(t)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // A case must fail up front: 60 s is a hang.
    let limit = Duration::from_secs(60);
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return Err(format!("still running after {limit:?}: killed"));
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let out = child.wait_with_output().unwrap();
    let took = start.elapsed();
    let stderr = String::from_utf8_lossy(&out.stderr);
    let mut problems = Vec::new();
    match out.status.code() {
        Some(code) if code == c.code => {}
        other => problems.push(format!("exit {other:?}, expected {}", c.code)),
    }
    if !stderr.contains(&c.phrase) {
        problems.push(format!("stderr lacks {:?}", c.phrase));
    }
    if stderr.contains("panicked") {
        problems.push("panicked".into());
    }
    for (p, bytes) in &before {
        match std::fs::read(p) {
            Ok(now) if &now == bytes => {}
            Ok(_) => problems.push(format!("{} changed", p.display())),
            Err(_) => problems.push(format!("{} is gone", p.display())),
        }
    }
    if problems.is_empty() {
        Ok(took)
    } else {
        Err(format!(
            "{}\n    args: {}\n    stderr: {}",
            problems.join("; "),
            args.join(" "),
            stderr.trim().replace('\n', "\n            ")
        ))
    }
}

#[test]
fn every_bad_input_is_refused_up_front_with_its_reason() {
    let cases = cases::all();
    assert!(cases.len() >= 200, "only {} cases", cases.len());
    let mut names = std::collections::HashSet::new();
    for c in &cases {
        assert!(
            names.insert(c.name.clone()),
            "duplicate case name {}",
            c.name
        );
    }
    let t0 = Instant::now();
    // Two workers: the cases are independent processes in their own folders.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let results: Vec<(usize, Result<Duration, String>)> = std::thread::scope(|s| {
        let workers: Vec<_> = (0..2)
            .map(|_| {
                s.spawn(|| {
                    let mut out = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if i >= cases.len() {
                            break out;
                        }
                        out.push((i, run_case(&cases[i])));
                    }
                })
            })
            .collect();
        workers
            .into_iter()
            .flat_map(|w| w.join().unwrap())
            .collect()
    });
    let mut failures: Vec<String> = results
        .iter()
        .filter_map(|(i, r)| r.as_ref().err().map(|e| format!("{}: {e}", cases[*i].name)))
        .collect();
    failures.sort();
    let slowest = results
        .iter()
        .filter_map(|(i, r)| r.as_ref().ok().map(|d| (*d, &cases[*i].name)))
        .max();
    eprintln!(
        "bad-input corpus: {} cases in {:.1} s (slowest {:?})",
        cases.len(),
        t0.elapsed().as_secs_f64(),
        slowest
    );
    assert!(
        failures.is_empty(),
        "{} of {} bad-input cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
}
