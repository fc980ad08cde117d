//! `svaf-calib evaluate`: a fixed, seeded suite of six questions (`docs/evaluation.md`), one
//! file per section:
//!
//! | section | file | question |
//! | --- | --- | --- |
//! | 1 | `aif.rs` | all-in-focus quality against the number of photos (PDAF, CDAF, focal stack, focal sweep, small aperture) |
//! | 2 | `calibration.rs` | calibration fit time against parameter error, per model rung and solver, with the Cramer-Rao floor |
//! | 3 | `af_speed.rs` | autofocus compute time against accuracy for each method and setting |
//! | 4 | `failure.rs` | failure maps (noise x texture contrast x depth range) and calibration convergence against start distance |
//! | 5 | `resolution.rs` | MTF of the all-in-focus images on a sine bar target at three depths |
//! | 6 | `parsimony.rs` | the cheapest focal surface and the cheapest PSF level within 0.5 dB |
//!
//! The methods compared in sections 1, 3-5 are listed once in `methods.rs`.
//!
//! Named sections (`--sections pdaf-study,...`, none by default) regenerate the studies under
//! `measurements/studies/` and the shipped sample data; `studies.rs` lists them.
//!
//! # Outputs and failure behaviour
//! Every chart (PNG), table (CSV) and `report.md` is built in memory; only when the whole suite
//! has succeeded are the files written, each atomically ([`svaf_calib::io::write_atomic`]). An
//! existing file is never replaced without `--force` (checked for every file before the first
//! write), so a failed run leaves nothing. Other files in `--out` are left alone.
//!
//! Every table in `report.md` is the CSV file of the same name, cell for cell (the test checks
//! this), and every finding is generated from those numbers.

mod af_speed;
mod aif;
mod calibration;
mod charts;
mod failure;
mod methods;
mod parsimony;
mod resolution;
mod sample_data;
mod studies;
mod study_cdaf;
mod study_cdaf_chart;
mod study_cdaf_quality;
mod study_cdaf_robot;
mod study_cdaf_stack;
mod study_dotgrid;
mod study_far_start;
mod study_pdaf;
mod study_pdaf_more;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

/// Arguments of `svaf-calib evaluate`.
#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace existing files of the same names.
    #[arg(long)]
    pub force: bool,
    /// Tiny images and few seeds: under a minute (for tests).
    #[arg(long)]
    pub quick: bool,
    /// Scene folder of the robot scene (texture.png + diopter.png) [default: the repository's
    /// measurements/scenes/robot].
    #[arg(long)]
    pub robot: Option<PathBuf>,
    /// Truth file of the calibration study (section 2).
    #[arg(long, default_value = "measurements/psf_stack_truth.toml")]
    pub truth: PathBuf,
    /// Run only these sections (comma-separated numbers 1-6 and names); default 1-6. The
    /// named sections run only when named: pdaf-study (writes pdaf_study.md, regenerates
    /// measurements/studies/pdaf_study.md, about 2 min), cdaf-study (cdaf_study_tables.md and
    /// cdaf_accuracy.png: the tables of measurements/studies/cdaf_study.md and
    /// autofocus/docs/cdaf_accuracy.png, about 1 min), cdaf-robot (cdaf_robot_errors.md: where
    /// the robot's CDAF error is, in measurements/studies/cdaf_study.md, about 1 min),
    /// dotgrid-study (dotgrid_study.txt: measurements/studies/dotgrid_study_*.txt, 3 s per seed
    /// and noise model), far-start (far_start.md: measurements/studies/far_start.md, about 2
    /// min), sample-data (replay_step_edge/, replay_dual_pixel/, sequence_moving_square/:
    /// the shipped samples under measurements/, seconds).
    #[arg(long, value_delimiter = ',')]
    pub sections: Vec<String>,
    #[command(flatten)]
    pub studies: studies::StudyArgs,
}

/// Settings shared by the sections.
pub struct Ctx {
    pub quick: bool,
    pub robot: PathBuf,
    pub truth: PathBuf,
    /// Settings of the named sections.
    pub studies: studies::StudyArgs,
    bar: ProgressBar,
    section: u64,
}

impl Ctx {
    /// Report progress within the current section (`frac` in [0, 1]).
    pub fn progress(&self, frac: f64, what: &str) {
        self.bar
            .set_position(self.section * 1000 + (frac.clamp(0.0, 1.0) * 1000.0) as u64);
        self.bar.set_message(what.to_string());
    }
}

/// A table: written as `name.csv` and shown in the report, cell for cell.
#[derive(Debug, Clone)]
pub struct Table {
    pub name: String,
    pub header: Vec<String>,
    pub rows: Vec<Vec<String>>,
}

impl Table {
    pub fn new(name: &str, header: &[&str]) -> Self {
        Self {
            name: name.into(),
            header: header.iter().map(|s| s.to_string()).collect(),
            rows: vec![],
        }
    }
    /// Add a row; a comma inside a cell becomes a semicolon (the CSV is unquoted).
    pub fn push(&mut self, row: Vec<String>) {
        debug_assert_eq!(row.len(), self.header.len());
        self.rows
            .push(row.into_iter().map(|c| c.replace(',', ";")).collect());
    }
    pub fn csv(&self) -> String {
        let mut s = self.header.join(",");
        s.push('\n');
        for r in &self.rows {
            s.push_str(&r.join(","));
            s.push('\n');
        }
        s
    }
    pub fn markdown(&self) -> String {
        let mut s = format!("| {} |\n", self.header.join(" | "));
        s.push_str(&format!("|{}\n", " --- |".repeat(self.header.len())));
        for r in &self.rows {
            s.push_str(&format!("| {} |\n", r.join(" | ")));
        }
        s
    }
}

/// What a section contributes.
#[derive(Default)]
pub struct SectionOut {
    pub title: String,
    pub intro: String,
    /// (file name, PNG bytes, caption)
    pub charts: Vec<(String, Vec<u8>, String)>,
    /// Shown in the report and written as CSV.
    pub tables: Vec<Table>,
    /// Written as CSV only (raw numbers).
    pub raw: Vec<Table>,
    pub findings: Vec<String>,
    pub seconds: f64,
}

/// Format with `d` decimals (finite values only; the report must not show NaN).
pub fn f(v: f64, d: usize) -> String {
    if v.is_finite() {
        format!("{v:.d$}")
    } else if v == f64::INFINITY {
        "inf".into()
    } else {
        "nan".into()
    }
}

pub fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

type SectionFn = fn(&Ctx) -> Result<SectionOut>;

/// What a named section contributes: files written as they are (paths relative to `--out`)
/// and a short entry in the report.
pub struct StudyOut {
    pub title: String,
    pub intro: String,
    /// (path relative to `--out`, bytes)
    pub files: Vec<(String, Vec<u8>)>,
    pub seconds: f64,
}

type StudyFn = fn(&Ctx) -> Result<StudyOut>;

pub fn run(a: EvaluateArgs) -> Result<()> {
    let t0 = Instant::now();
    let all: [(usize, SectionFn); 6] = [
        (1, aif::run),
        (2, calibration::run),
        (3, af_speed::run),
        (4, failure::run),
        (5, resolution::run),
        (6, parsimony::run),
    ];
    let (numbers, named) = studies::parse_sections(&a.sections)?;
    let chosen: Vec<(usize, SectionFn)> = all
        .iter()
        .filter(|(n, _)| a.sections.is_empty() || numbers.contains(n))
        .cloned()
        .collect();
    // Fail before the work if the report would be refused at the end.
    svaf_calib::io::check_writable(&a.out.join("report.md"), a.force)?;
    let bar = ProgressBar::new(1000 * (chosen.len() + named.len()) as u64);
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] section {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    let mut ctx = Ctx {
        quick: a.quick,
        robot: a
            .robot
            .clone()
            .or_else(super::common::robot_dir)
            .unwrap_or_else(|| PathBuf::from("measurements/scenes/robot")),
        truth: a.truth.clone(),
        studies: a.studies.clone(),
        bar,
        section: 0,
    };
    let mut outs = Vec::new();
    for (k, (n, fun)) in chosen.iter().enumerate() {
        ctx.section = k as u64;
        ctx.progress(0.0, &format!("{n}"));
        let t = Instant::now();
        let mut o = fun(&ctx).with_context(|| format!("evaluation section {n}"))?;
        o.seconds = t.elapsed().as_secs_f64();
        ctx.bar.println(format!("section {n}: {:.1} s", o.seconds));
        outs.push((*n, o));
    }
    let mut study_outs = Vec::new();
    for (k, (name, fun)) in named.iter().enumerate() {
        ctx.section = (chosen.len() + k) as u64;
        ctx.progress(0.0, name);
        let t = Instant::now();
        let mut o = fun(&ctx).with_context(|| format!("evaluation section {name}"))?;
        o.seconds = t.elapsed().as_secs_f64();
        ctx.bar
            .println(format!("section {name}: {:.1} s", o.seconds));
        study_outs.push((name.clone(), o));
    }
    ctx.bar.finish_and_clear();
    let total = t0.elapsed().as_secs_f64();
    // Assemble every file in memory.
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let mut md = String::new();
    md.push_str("# svaf evaluation report\n\n");
    md.push_str(&format!(
        "Generated by `svaf-calib evaluate{}` (seeded, deterministic up to timings) in {:.0} s. \
         Every table below is the CSV file named above it; every finding is computed from \
         those numbers. Images are simulated with the layered simulator (geometric kernel, \
         prototype optics, full well 10 000 e-, read noise 3 e-, 10 bits) unless a section says \
         otherwise; the oracle is the noiseless capture focused at every pixel's true depth.\n\n",
        if a.quick { " --quick" } else { "" },
        total
    ));
    for (n, o) in &outs {
        md.push_str(&format!("## {n}. {}\n\n{}\n\n", o.title, o.intro));
        for (name, png, caption) in &o.charts {
            md.push_str(&format!("![{caption}]({name})\n\n"));
            files.push((name.clone(), png.clone()));
        }
        for t in &o.tables {
            md.push_str(&format!("Table `{}.csv`:\n\n{}\n", t.name, t.markdown()));
            files.push((format!("{}.csv", t.name), t.csv().into_bytes()));
        }
        for t in &o.raw {
            files.push((format!("{}.csv", t.name), t.csv().into_bytes()));
        }
        if !o.raw.is_empty() {
            let names: Vec<String> = o.raw.iter().map(|t| format!("`{}.csv`", t.name)).collect();
            md.push_str(&format!("Raw numbers: {}.\n\n", names.join(", ")));
        }
        md.push_str("**Findings.**\n\n");
        for l in &o.findings {
            md.push_str(&format!("- {l}\n"));
        }
        md.push_str(&format!("\n(section time {:.1} s)\n\n", o.seconds));
    }
    for (name, o) in study_outs {
        md.push_str(&studies::report_entry(&name, &o));
        files.extend(o.files);
    }
    files.push(("report.md".into(), md.into_bytes()));
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    for (name, _) in &files {
        svaf_calib::io::check_writable(&a.out.join(name), a.force)?;
    }
    for (name, bytes) in &files {
        svaf_calib::io::write_atomic(&a.out.join(name), bytes, a.force)?;
    }
    println!(
        "evaluate: {} sections, {} files in {} ({total:.1} s)",
        outs.len() + named.len(),
        files.len(),
        a.out.display()
    );
    Ok(())
}
