//! Preparation of a PSF stack (module docs, step 1): read the manifest and images, subtract
//! darks, mask saturated and hot pixels, estimate the read noise, find the sources, cut a crop
//! per source and weight every pixel by its inverse variance.

use super::FitError;
use super::FitOptions;
use crate::manifest::{FrameEntry, GreyImage, Kind, Manifest};
use std::collections::BTreeMap;
use std::path::Path;
use svaf_model::{Frame, View};

/// One frame, ready to fit.
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    pub file: String,
    pub frame: Frame,
    pub source: usize,
    /// Crop origin in the image (column, row).
    pub origin: [usize; 2],
    /// Dark-subtracted counts on the crop (ADU), row-major.
    pub counts: Vec<f64>,
    /// Inverse variances (0 = masked).
    pub weights: Vec<f64>,
    pub background0: f64,
    pub flux0: f64,
    pub sharpness: f64,
    pub masked: usize,
    /// Read-noise variance of the dark-subtracted counts, ADU^2.
    pub read_var: f64,
}

/// The prepared measurement.
#[derive(Debug, Clone)]
pub struct PreparedStack {
    pub manifest: Manifest,
    pub frames: Vec<PreparedFrame>,
    pub crop: usize,
    pub n_sources: usize,
    pub read_noise_adu: f64,
    /// Source position estimates (image coordinates, x = column).
    pub sources0: Vec<[f64; 2]>,
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        0.0
    } else {
        v[v.len() / 2]
    }
}

fn border(img: &GreyImage, width: usize) -> Vec<f64> {
    let mut out = Vec::new();
    for r in 0..img.rows {
        for c in 0..img.cols {
            if r < width || c < width || r + width >= img.rows || c + width >= img.cols {
                out.push(img.data[r * img.cols + c]);
            }
        }
    }
    out
}

/// Distinct object depths (dioptres, to 1e-9 D) among the frames `active` (indices into
/// `stack.frames`).
pub fn distinct_depths(stack: &PreparedStack, active: &[usize]) -> usize {
    let mut d: Vec<f64> = active
        .iter()
        .map(|&a| stack.frames[a].frame.object_d)
        .collect();
    d.sort_by(f64::total_cmp);
    d.dedup_by(|a, b| (*a - *b).abs() < 1e-9);
    d.len()
}

/// Read, dark-subtract, mask, crop and weight every frame of a PSF stack.
pub fn prepare(dir: &Path, opts: &FitOptions) -> Result<PreparedStack, FitError> {
    opts.check_sizes()?;
    let manifest = Manifest::load(dir)?;
    if manifest.kind != Kind::PsfStack {
        return Err(FitError::Data {
            path: dir.join("manifest.toml"),
            what: "kind".into(),
            expected: "\"psf_stack\" (dot grids are not fitted yet)".into(),
            got: "\"dot_grid\"".into(),
        });
    }
    let full = manifest.camera.full_scale_adu();
    let gain = manifest.camera.gain_e_per_adu.unwrap_or(1.0);
    let mut depths: Vec<f64> = manifest.frames.iter().map(|f| f.object_diopter).collect();
    depths.sort_by(|a, b| a.total_cmp(b));
    depths.dedup();
    if depths.len() < 2 {
        return Err(FitError::Data {
            path: dir.join("manifest.toml"),
            what: "frame[*].object_diopter".into(),
            expected: "at least two different depths (with one depth the ramp-to-dioptre map is not identifiable)".into(),
            got: format!("the single depth {} D", depths[0]),
        });
    }
    let (src_of, n_sources) = source_ids(&manifest);
    let (raws, darks, rows, cols) = read_images(dir, &manifest)?;
    let read_noise = read_noise(&darks, &raws);
    let crop = opts.crop.min(rows).min(cols);
    let mut pre = Vec::new();
    for ((f, img), &src) in manifest.frames.iter().zip(&raws).zip(&src_of) {
        let dark = f.dark.as_ref().map(|d| &darks[d]);
        pre.push(clean_frame(
            &dir.join(&f.file),
            f,
            src,
            img,
            dark,
            full,
            read_noise,
        )?);
    }
    let sources0 = source_positions(&pre, n_sources, rows, cols);
    let src_flux = source_fluxes(&pre, n_sources);
    let mut frames = Vec::new();
    for p in pre {
        frames.push(cut_frame(
            p, &sources0, &src_flux, crop, rows, cols, gain, read_noise,
        ));
    }
    Ok(PreparedStack {
        manifest,
        frames,
        crop,
        n_sources,
        read_noise_adu: read_noise,
        sources0,
    })
}

/// Per frame its source (manifest ids; a frame without one gets its own), renumbered from 0 in
/// the order of first appearance; and the number of sources.
fn source_ids(manifest: &Manifest) -> (Vec<usize>, usize) {
    let mut ids: BTreeMap<Option<u32>, usize> = BTreeMap::new();
    let mut src_of = Vec::new();
    for (i, f) in manifest.frames.iter().enumerate() {
        let key = f.source.map(Some).unwrap_or(None);
        let idx = if key.is_some() {
            let n = ids.len();
            *ids.entry(key).or_insert(n)
        } else {
            ids.len() + i + 1_000_000
        };
        src_of.push(idx);
    }
    let mut remap: BTreeMap<usize, usize> = BTreeMap::new();
    for s in &mut src_of {
        let n = remap.len();
        *s = *remap.entry(*s).or_insert(n);
    }
    (src_of, remap.len())
}

/// The frames' images (finite, all of one size) and the dark frames by file name, with the
/// image size (rows, cols).
#[allow(clippy::type_complexity)]
fn read_images(
    dir: &Path,
    manifest: &Manifest,
) -> Result<(Vec<GreyImage>, BTreeMap<String, GreyImage>, usize, usize), FitError> {
    let mut raws = Vec::new();
    let mut darks: BTreeMap<String, GreyImage> = BTreeMap::new();
    let mut shape = None;
    for (i, f) in manifest.frames.iter().enumerate() {
        let path = dir.join(&f.file);
        let img = manifest.read_frame(dir, i)?;
        if img.data.iter().any(|v| !v.is_finite()) {
            return Err(FitError::Data {
                path,
                what: "pixel values".into(),
                expected: "finite numbers".into(),
                got: "NaN or infinity".into(),
            });
        }
        match shape {
            None => shape = Some((img.rows, img.cols, f.file.clone())),
            Some((r, c, ref first)) if (r, c) != (img.rows, img.cols) => {
                return Err(FitError::Data {
                    path,
                    what: "image size".into(),
                    expected: format!("{c}x{r} like {first}"),
                    got: format!("{}x{}", img.cols, img.rows),
                })
            }
            _ => {}
        }
        if let Some(d) = &f.dark {
            if !darks.contains_key(d) {
                let dimg = manifest.read_dark(dir, d)?;
                if (dimg.rows, dimg.cols) != (img.rows, img.cols) {
                    return Err(FitError::Data {
                        path: dir.join(d),
                        what: "dark frame size".into(),
                        expected: format!("{}x{}", img.cols, img.rows),
                        got: format!("{}x{}", dimg.cols, dimg.rows),
                    });
                }
                darks.insert(d.clone(), dimg);
            }
        }
        raws.push(img);
    }
    let (rows, cols, _) = shape.expect("at least one frame");
    Ok((raws, darks, rows, cols))
}

/// Read noise (ADU, at least 0.5): the clipped standard deviation of the first dark frame, or
/// of the first frame's border.
fn read_noise(darks: &BTreeMap<String, GreyImage>, raws: &[GreyImage]) -> f64 {
    let mut devs = Vec::new();
    let samples: Vec<f64> = match darks.values().next() {
        Some(d) => d.data.clone(),
        None => border(&raws[0], 4),
    };
    let mut s = samples.clone();
    let med = median(&mut s);
    for v in &samples {
        devs.push((v - med).abs());
    }
    // Clipped standard deviation (the MAD of integer-valued data is too coarse), which
    // already includes the quantisation noise of the dark frame.
    let clip = 5.0 * 1.4826 * median(&mut devs) + 3.0;
    let kept: Vec<f64> = samples
        .iter()
        .copied()
        .filter(|v| (v - med).abs() <= clip)
        .collect();
    let mean = kept.iter().sum::<f64>() / kept.len().max(1) as f64;
    let var = kept.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (kept.len().max(2) - 1) as f64;
    var.sqrt().max(0.5)
}

/// A dark-subtracted, masked frame before cropping.
struct Cleaned<'a> {
    f: &'a FrameEntry,
    src: usize,
    /// Dark-subtracted counts of the whole image.
    counts: Vec<f64>,
    /// Saturated and hot pixels.
    masked: Vec<bool>,
    /// Median of the border.
    bg: f64,
    /// Background-subtracted sum (at least 1).
    flux: f64,
    sharpness: f64,
}

/// Dark-subtract frame `f` (image `img`, file `path`), mask its saturated and hot pixels and
/// measure its background, flux and sharpness.
fn clean_frame<'a>(
    path: &Path,
    f: &'a FrameEntry,
    src: usize,
    img: &GreyImage,
    dark: Option<&GreyImage>,
    full: f64,
    read_noise: f64,
) -> Result<Cleaned<'a>, FitError> {
    let (rows, cols) = (img.rows, img.cols);
    let mut counts = Vec::with_capacity(img.data.len());
    let mut masked_px = vec![false; img.data.len()];
    for (i, &v) in img.data.iter().enumerate() {
        if v >= full {
            masked_px[i] = true;
        }
        counts.push(v - dark.map(|d| d.data[i]).unwrap_or(0.0));
    }
    if masked_px.iter().all(|m| *m) {
        return Err(FitError::Data {
            path: path.to_path_buf(),
            what: "saturation".into(),
            expected: "some unsaturated pixels".into(),
            got: format!("every pixel at full scale {full}"),
        });
    }
    // Hot pixels: far above every neighbour.
    for r in 1..rows - 1 {
        for c in 1..cols - 1 {
            let i = r * cols + c;
            let mut nb = [0.0; 8];
            let mut k = 0;
            for dr in [-1i64, 0, 1] {
                for dc in [-1i64, 0, 1] {
                    if dr != 0 || dc != 0 {
                        nb[k] =
                            counts[((r as i64 + dr) as usize) * cols + (c as i64 + dc) as usize];
                        k += 1;
                    }
                }
            }
            let max_nb = nb.iter().cloned().fold(f64::MIN, f64::max);
            if counts[i] > 3.0 * max_nb.max(0.0) + 10.0 * read_noise {
                masked_px[i] = true;
            }
        }
    }
    let mut b = border(
        &GreyImage {
            rows,
            cols,
            data: counts.clone(),
        },
        3,
    );
    let bg = median(&mut b);
    let peak = counts
        .iter()
        .zip(&masked_px)
        .filter(|(_, m)| !**m)
        .map(|(v, _)| v - bg)
        .fold(f64::MIN, f64::max);
    if peak < 5.0 * read_noise {
        return Err(FitError::Data {
            path: path.to_path_buf(),
            what: "source".into(),
            expected: format!(
                "a point source at least 5 sigma ({:.1} ADU) above the background",
                5.0 * read_noise
            ),
            got: format!("a peak of {peak:.1} ADU"),
        });
    }
    let flux: f64 = counts
        .iter()
        .zip(&masked_px)
        .filter(|(_, m)| !**m)
        .map(|(v, _)| v - bg)
        .sum();
    // Sharpness: the normalised second moment N sum d^2 / (sum d)^2 (1 for a flat image, N
    // for a single bright pixel); it needs no background estimate, so a blur that fills the
    // image does not fool it.
    let (s1, s2, nn) = counts
        .iter()
        .zip(&masked_px)
        .filter(|(_, m)| !**m)
        .fold((0.0, 0.0, 0.0), |(a, b, n), (v, _)| {
            (a + v.max(0.0), b + v.max(0.0).powi(2), n + 1.0)
        });
    Ok(Cleaned {
        f,
        src,
        counts,
        masked: masked_px,
        bg,
        flux: flux.max(1.0),
        sharpness: nn * s2 / (s1 * s1).max(1e-300),
    })
}

/// Source positions from the sharpest frame of each source: the centroid of the pixels above
/// 20 % of its peak (the image centre for a source without frames).
fn source_positions(pre: &[Cleaned], n_sources: usize, rows: usize, cols: usize) -> Vec<[f64; 2]> {
    let mut sources0 = vec![[(cols as f64 - 1.0) / 2.0, (rows as f64 - 1.0) / 2.0]; n_sources];
    for (s, xy) in sources0.iter_mut().enumerate() {
        let best = pre
            .iter()
            .filter(|p| p.src == s)
            .max_by(|a, b| a.sharpness.total_cmp(&b.sharpness));
        if let Some(Cleaned {
            counts, masked, bg, ..
        }) = best
        {
            let peak = counts.iter().map(|v| v - bg).fold(f64::MIN, f64::max);
            let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
            for r in 0..rows {
                for c in 0..cols {
                    let i = r * cols + c;
                    let v = counts[i] - bg;
                    if !masked[i] && v > 0.2 * peak {
                        sx += v * c as f64;
                        sy += v * r as f64;
                        sw += v;
                    }
                }
            }
            *xy = [sx / sw, sy / sw];
        }
    }
    sources0
}

/// Per source the mean flux of its sharpest third of frames.
///
/// A blur larger than the image loses light over its edges and inflates the border
/// background; every frame of a source starts from the flux of its sharpest frames instead
/// (where its own is below half of that, [`cut_frame`]), and from the lower decile of the frame
/// as background.
fn source_fluxes(pre: &[Cleaned], n_sources: usize) -> Vec<f64> {
    let mut src_flux = vec![0.0; n_sources];
    for (s, sf) in src_flux.iter_mut().enumerate() {
        let mut v: Vec<(f64, f64)> = pre
            .iter()
            .filter(|p| p.src == s)
            .map(|p| (p.sharpness, p.flux))
            .collect();
        v.sort_by(|a, b| b.0.total_cmp(&a.0));
        let top: Vec<f64> = v.iter().take(v.len().div_ceil(3)).map(|p| p.1).collect();
        *sf = top.iter().sum::<f64>() / top.len().max(1) as f64;
    }
    src_flux
}

/// Cut frame `p`'s crop around its source and weight every pixel by `1 / (d / g + sigma^2)`
/// (0 where masked).
#[allow(clippy::too_many_arguments)]
fn cut_frame(
    p: Cleaned,
    sources0: &[[f64; 2]],
    src_flux: &[f64],
    crop: usize,
    rows: usize,
    cols: usize,
    gain: f64,
    read_noise: f64,
) -> PreparedFrame {
    let Cleaned {
        f,
        src,
        counts,
        masked,
        bg,
        flux,
        sharpness: sharp,
    } = p;
    let mut sorted = counts.clone();
    sorted.sort_by(|a, b| a.total_cmp(b));
    let low = sorted[sorted.len() / 10];
    let bg = bg.min(low.max(0.0));
    let flux = if flux < 0.5 * src_flux[src] {
        src_flux[src]
    } else {
        flux
    };
    let [sx, sy] = sources0[src];
    let c0 = ((sx - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(cols - crop);
    let r0 = ((sy - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(rows - crop);
    // Read-noise variance: the frame's, plus the dark frame's when one was subtracted.
    let read_var = read_noise * read_noise * if f.dark.is_some() { 2.0 } else { 1.0 };
    let mut cc = Vec::with_capacity(crop * crop);
    let mut w = Vec::with_capacity(crop * crop);
    let mut nmask = 0;
    for r in 0..crop {
        for c in 0..crop {
            let i = (r + r0) * cols + c + c0;
            let v = counts[i];
            cc.push(v);
            if masked[i] {
                w.push(0.0);
                nmask += 1;
            } else {
                w.push(1.0 / (v.max(0.0) / gain + read_var));
            }
        }
    }
    PreparedFrame {
        file: f.file.clone(),
        frame: Frame {
            object_d: f.object_diopter,
            ramp_cycles_per_px: f.ramp_cycles_per_px,
            view: View::Full,
        },
        source: src,
        origin: [c0, r0],
        counts: cc,
        weights: w,
        background0: bg,
        flux0: flux,
        sharpness: sharp,
        masked: nmask,
        read_var,
    }
}
