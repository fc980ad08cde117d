//! The named sections of `svaf-calib evaluate`: studies that regenerate the files under
//! `measurements/studies/` (and the shipped sample data), each in its own file. None runs
//! unless `--sections` names it; each writes its files into `--out` (under the same
//! no-overwrite rule as the suite) and gets a short entry in `report.md`.
//!
//! | name | file | regenerates | full run |
//! | --- | --- | --- | --- |
//! | `pdaf-study` | `study_pdaf.rs` | `measurements/studies/pdaf_study.md` | about 2 min |
//! | `cdaf-study` | `study_cdaf.rs` | the "Full study output" tables of `measurements/studies/cdaf_study.md`, `autofocus/docs/cdaf_accuracy.png` | about 1 min |
//! | `cdaf-robot` | `study_cdaf_robot.rs` | "Where the robot error is" in `measurements/studies/cdaf_study.md` | about 1 min |
//! | `dotgrid-study` | `study_dotgrid.rs` | `measurements/studies/dotgrid_study_*.txt` | 3 s per seed and noise model |
//! | `far-start` | `study_far_start.rs` | `measurements/studies/far_start.md` | about 2 min |
//! | `sample-data` | `sample_data.rs` | `measurements/replay_step_edge`, `replay_dual_pixel`, `sequence_moving_square` (images within a few counts) | seconds |
//!
//! With `--quick` each study runs a reduced case list (tiny, for tests): its numbers are not
//! those of the committed files.

use super::{StudyFn, StudyOut};
use clap::Args;
use std::path::PathBuf;

/// `writeln!` into a `String`, which cannot fail.
macro_rules! out {
    ($o:expr) => {
        $o.push('\n')
    };
    ($o:expr, $($arg:tt)*) => {{
        use std::fmt::Write as _;
        let _ = writeln!($o, $($arg)*);
    }};
}
pub(crate) use out;

/// The named sections, in the order they run.
pub const STUDIES: [(&str, StudyFn); 6] = [
    ("pdaf-study", super::study_pdaf::run),
    ("cdaf-study", super::study_cdaf::run),
    ("cdaf-robot", super::study_cdaf_robot::run),
    ("dotgrid-study", super::study_dotgrid::run),
    ("far-start", super::study_far_start::run),
    ("sample-data", super::sample_data::run),
];

/// The first element only in quick mode, else all.
pub fn pick<T: Clone>(quick: bool, v: &[T]) -> Vec<T> {
    if quick {
        v[..1.min(v.len())].to_vec()
    } else {
        v.to_vec()
    }
}

/// Settings of the named sections (they change nothing in sections 1-6).
#[derive(Debug, Clone, Args)]
#[command(next_help_heading = "Named sections (studies)")]
pub struct StudyArgs {
    /// pdaf-study: only these parts (static, segments, dynamic, failure, robot, probe); default
    /// all.
    #[arg(long, value_delimiter = ',')]
    pub pdaf_parts: Vec<String>,
    /// pdaf-study: superpixel count of the small scenes.
    #[arg(long, default_value_t = 48)]
    pub pdaf_segments: usize,
    /// pdaf-study: `PdafParams::seam_step_d` (0 turns the focus seams off); default the
    /// loop's.
    #[arg(long)]
    pub pdaf_seam_step: Option<f64>,
    /// pdaf-study: `PdafParams::quadrant_row_step` (1 reads the quadrant slopes on every row).
    #[arg(long)]
    pub pdaf_quadrant_row_step: Option<usize>,
    /// pdaf-study: `PdafParams::edge_fill_guard_d` (0 turns the fill guard off).
    #[arg(long)]
    pub pdaf_fill_guard: Option<f64>,
    /// pdaf-study: turn the simulator's coverage normalisation off.
    #[arg(long)]
    pub pdaf_no_coverage_norm: bool,
    /// cdaf-study, cdaf-robot: `CdafParams::presmooth_px_per_d`; default the search's.
    #[arg(long)]
    pub cdaf_presmooth: Option<f64>,
    /// cdaf-study, cdaf-robot: `CdafParams::resegment`.
    #[arg(long)]
    pub cdaf_resegment: Option<bool>,
    /// cdaf-study, cdaf-robot: `CdafParams::keep_minority_frac`.
    #[arg(long)]
    pub cdaf_minority: Option<f64>,
    /// cdaf-study, cdaf-robot: focus measure (tenengrad, laplacian, normalized-variance).
    #[arg(long)]
    pub cdaf_measure: Option<String>,
    /// cdaf-robot: superpixel count.
    #[arg(long, default_value_t = 600)]
    pub cdaf_segments: usize,
    /// cdaf-robot: captures per iteration (3, or 2 with the centre capture reused).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u8).range(2..=3))]
    pub cdaf_variant: u8,
    /// cdaf-robot: detector noise seed.
    #[arg(long, default_value_t = 7)]
    pub cdaf_seed: u64,
    /// cdaf-robot: `CdafParams::refine`.
    #[arg(long)]
    pub cdaf_refine: Option<bool>,
    /// cdaf-robot: `CdafParams::iterations`.
    #[arg(long)]
    pub cdaf_iterations: Option<usize>,
    /// cdaf-robot: `CdafParams::compactness`.
    #[arg(long)]
    pub cdaf_compactness: Option<f32>,
    /// cdaf-robot: skip the focal-stack ceiling (81 uniform captures).
    #[arg(long)]
    pub cdaf_no_stack: bool,
    /// dotgrid-study: number of seeds.
    #[arg(long, default_value_t = 20)]
    pub dotgrid_seeds: u64,
    /// dotgrid-study: first seed.
    #[arg(long, default_value_t = 1)]
    pub dotgrid_first_seed: u64,
    /// dotgrid-study: FFT factor of the simulation.
    #[arg(long, default_value_t = 8)]
    pub dotgrid_render_fft: usize,
    /// dotgrid-study: FFT factor of the fit.
    #[arg(long, default_value_t = 6)]
    pub dotgrid_fit_fft: usize,
    /// dotgrid-study: photons per dot and frame.
    #[arg(long, default_value_t = 1e5)]
    pub dotgrid_photons: f64,
    /// dotgrid-study: noise models, each fitted to every seed with its own table: a number of
    /// rounds of model-based weights (`DotGridOptions::reweight`), with the suffix `i` to treat
    /// the shared dark frame's noise as independent per frame (`correlated_dark = false`).
    #[arg(long, value_delimiter = ',', default_value = "2")]
    pub dotgrid_noise: Vec<String>,
    /// far-start: the PSF stack folder (its truth is `--truth`).
    #[arg(long, default_value = "measurements/psf_stack")]
    pub psf_stack: PathBuf,
}

/// `--sections` split into the numbered sections and the named ones (in the order given).
///
/// Errors: a number outside 1-6 or an unknown name.
pub fn parse_sections(sections: &[String]) -> anyhow::Result<(Vec<usize>, Vec<(String, StudyFn)>)> {
    let mut numbers = Vec::new();
    let mut named = Vec::new();
    for s in sections.iter().map(|s| s.trim()) {
        if let Ok(n) = s.parse::<usize>() {
            anyhow::ensure!(
                (1..=6).contains(&n),
                "--sections: expected numbers 1-6, got {n}"
            );
            numbers.push(n);
        } else if let Some((_, fun)) = STUDIES.iter().find(|(n, _)| *n == s) {
            named.push((s.to_string(), *fun));
        } else {
            let names: Vec<&str> = STUDIES.iter().map(|(n, _)| *n).collect();
            anyhow::bail!(
                "--sections: expected numbers 1-6 or names ({}), got {s}",
                names.join(", ")
            );
        }
    }
    Ok((numbers, named))
}

/// The report's entry for named section `name`: title, intro, its files (a folder's files
/// counted under the folder's name) and its time.
pub fn report_entry(name: &str, o: &StudyOut) -> String {
    let mut names: Vec<(String, usize)> = Vec::new();
    for (f, _) in &o.files {
        let top = match f.split_once('/') {
            Some((d, _)) => format!("{d}/"),
            None => f.clone(),
        };
        match names.iter_mut().find(|(n, _)| *n == top) {
            Some((_, c)) => *c += 1,
            None => names.push((top, 1)),
        }
    }
    let names: Vec<String> = names
        .into_iter()
        .map(|(n, c)| {
            if n.ends_with('/') {
                format!("`{n}` ({c} files)")
            } else {
                format!("`{n}`")
            }
        })
        .collect();
    format!(
        "## {name}. {}\n\n{}\n\nFiles: {}.\n\n(section time {:.1} s)\n\n",
        o.title,
        o.intro,
        names.join(", "),
        o.seconds
    )
}
