//! Figures of a fit: the residual contact sheet ([`sheet`]) of a PSF stack or a dot grid, and
//! the field map of a dot grid's field terms ([`field_map`]).

pub mod field_map;
pub mod sheet;

use anyhow::Result;
use sheet::Tile;
use std::path::{Path, PathBuf};
use svaf_calib::fit::dotgrid::{DotGridOptions, DotGridResult, GridProblem, PreparedGrid};
use svaf_calib::fit::{FitOptions, FitResult, PreparedStack};
use svaf_model::{PsfModel, PupilPsf, Spectrum};

/// Tiles of every frame the stack fit used, in manifest order, with the model at the fitted
/// values (the fit's own sampling and object-space defocus scale) and σ from the fit's pixel
/// weights (`1 / sqrt(weight)`), so a tile's χ² per pixel is on the fit's own scale.
pub fn stack_tiles(stack: &PreparedStack, res: &FitResult, opts: &FitOptions) -> Result<Vec<Tile>> {
    let optics = stack.manifest.optics_config();
    let model = PupilPsf::new(
        optics,
        opts.sampling(stack.crop),
        Spectrum::mono(optics.wavelength_m),
        &opts.noll,
    )?;
    let active = (0..stack.frames.len())
        .filter(|&i| !res.excluded.iter().any(|(f, _)| *f == stack.frames[i].file));
    let mut tiles = Vec::new();
    for (a, fi) in active.enumerate() {
        let f = &stack.frames[fi];
        let s = res.unpacked.sources[f.source];
        let centre = [s[0] - f.origin[0] as f64, s[1] - f.origin[1] as f64];
        // The model at the fitted object-space defocus scale (`StackProblem::model_frame_of`).
        let frame = svaf_model::Frame {
            object_d: f.frame.object_d * res.unpacked.object_defocus_scale,
            ..f.frame
        };
        let psf = model.forward(
            &res.unpacked.model_sys,
            &frame,
            centre,
            &mut Default::default(),
        )?;
        let m: Vec<f64> = psf
            .iter()
            .map(|p| res.unpacked.amp[a] * p + res.unpacked.bg[a])
            .collect();
        let sigma = f.weights.iter().map(|w| sigma_of_weight(*w)).collect();
        tiles.push(Tile {
            label: format!(
                "{}  {:.3} D  {:+.4} c/px",
                f.file, f.frame.object_d, f.frame.ramp_cycles_per_px
            ),
            n: stack.crop,
            measured: f.counts.clone(),
            model: m,
            sigma,
        });
    }
    Ok(tiles)
}

/// Tiles of the dot nearest the field centre and the dot farthest from it, each at its sharpest,
/// a middle and its most blurred observation; σ from the observations' weights.
pub fn grid_tiles(
    grid: &PreparedGrid,
    opts: &DotGridOptions,
    res: &DotGridResult,
) -> Result<Vec<Tile>> {
    let problem = GridProblem::new(
        grid.clone(),
        opts,
        res.unpacked.sys.clone(),
        res.unpacked.field.clone(),
        Vec::new(),
        Vec::new(),
    )?;
    let ff = grid.field_frame;
    let r2 = |d: usize| {
        let h = ff.h(res.unpacked.dots[d]);
        h[0] * h[0] + h[1] * h[1]
    };
    let nd = grid.dots.len();
    let centre = (0..nd).min_by(|a, b| r2(*a).total_cmp(&r2(*b))).unwrap();
    let edge = (0..nd).max_by(|a, b| r2(*a).total_cmp(&r2(*b))).unwrap();
    let mut tiles = Vec::new();
    for d in [centre, edge] {
        let mut os: Vec<usize> = (0..grid.obs.len())
            .filter(|&o| grid.obs[o].dot == d)
            .collect();
        os.sort_by(|a, b| grid.obs[*b].sharpness.total_cmp(&grid.obs[*a].sharpness));
        let mut picks = vec![os[0], os[os.len() / 2], os[os.len() - 1]];
        picks.dedup();
        for o in picks {
            let ob = &grid.obs[o];
            let frame = &grid.frames[ob.frame];
            let xy = res.unpacked.dots[d];
            tiles.push(Tile {
                label: format!(
                    "dot {d} ({:.0}, {:.0})  {}  {:.3} D  {:+.4} c/px",
                    xy[0], xy[1], grid.files[ob.frame], frame.object_d, frame.ramp_cycles_per_px
                ),
                n: grid.crop,
                measured: ob.counts.clone(),
                model: problem.model_obs(&res.unpacked, o)?,
                sigma: ob.weights.iter().map(|w| sigma_of_weight(*w)).collect(),
            });
        }
    }
    Ok(tiles)
}

/// `1 / sqrt(w)` of an inverse-variance weight; NaN (masked) for a weight of 0.
fn sigma_of_weight(w: f64) -> f64 {
    if w > 0.0 {
        w.sqrt().recip()
    } else {
        f64::NAN
    }
}

/// The path of page `k` (0-based) of a figure whose first page is `first`: `NAME.png`, then
/// `NAME-2.png`, `NAME-3.png`, ...
pub fn page_path(first: &Path, k: usize) -> PathBuf {
    if k == 0 {
        return first.to_path_buf();
    }
    let stem = first
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "figure".into());
    first.with_file_name(format!("{stem}-{}.png", k + 1))
}

/// Write the pages of a figure (`page_path` names), each atomically; returns the paths.
pub fn write_pages(first: &Path, pages: &[Vec<u8>], force: bool) -> Result<Vec<PathBuf>> {
    let paths: Vec<PathBuf> = (0..pages.len()).map(|k| page_path(first, k)).collect();
    for p in &paths {
        svaf_calib::io::check_writable(p, force)?;
    }
    for (p, bytes) in paths.iter().zip(pages) {
        svaf_calib::io::write_atomic(p, bytes, force)?;
    }
    Ok(paths)
}

/// `a, b and c` of the paths.
pub fn describe_pages(paths: &[PathBuf]) -> String {
    let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
    match names.len() {
        0 => String::new(),
        1 => names[0].clone(),
        k => format!("{} and {}", names[..k - 1].join(", "), names[k - 1]),
    }
}
