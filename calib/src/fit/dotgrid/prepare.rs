//! Preparation of a dot grid (module docs, step 1): read the manifest and images, subtract
//! darks, mask saturated and hot pixels, estimate the read noise, detect the dots on the sum of
//! all frames and cut one region of interest per dot and frame.

use super::DotGridOptions;
use crate::fit::field::FieldFrame;
use crate::fit::FitError;
use crate::manifest::{GreyImage, Kind, Manifest};
use std::collections::BTreeMap;
use std::path::Path;
use svaf_model::{Frame, View};

/// A detection must reach this fraction of the brightest dot's (smoothed, summed) peak.
pub const MIN_PEAK_FRACTION: f64 = 0.1;

/// One (frame, dot) observation.
#[derive(Debug, Clone)]
pub struct Observation {
    pub frame: usize,
    pub dot: usize,
    /// Dark-subtracted counts on the dot's ROI (ADU), row-major.
    pub counts: Vec<f64>,
    /// Inverse variances (0 = masked).
    pub weights: Vec<f64>,
    pub background0: f64,
    pub flux0: f64,
    pub sharpness: f64,
}

/// A detected dot.
#[derive(Debug, Clone, Copy)]
pub struct Dot {
    /// Position estimate, image pixels (x = column).
    pub xy0: [f64; 2],
    /// ROI origin (column, row).
    pub origin: [usize; 2],
}

/// A prepared dot-grid measurement.
#[derive(Debug, Clone)]
pub struct PreparedGrid {
    pub manifest: Manifest,
    pub files: Vec<String>,
    pub frames: Vec<Frame>,
    pub dots: Vec<Dot>,
    pub obs: Vec<Observation>,
    pub crop: usize,
    /// Image size (cols, rows).
    pub image_px: (usize, usize),
    pub field_frame: FieldFrame,
    pub read_noise_adu: f64,
    /// Read-noise variance of the dark-subtracted counts, ADU^2 (the frame's and, with darks,
    /// the dark's).
    pub read_var: f64,
    /// The part of `read_var` that is the dark frame's read noise, ADU^2: shared by every frame
    /// that subtracts the same dark (module docs, "Noise"); 0 without darks or with
    /// `correlated_dark = false`.
    pub dark_var: f64,
    /// Per frame, the index of the dark frame it subtracts (`None`: no dark).
    pub frame_dark: Vec<Option<usize>>,
    /// Dots found per frame (ROI peak above the threshold).
    pub dots_found: Vec<usize>,
}

impl PreparedGrid {
    /// Variance (ADU^2) of a dark-subtracted pixel of expected level `level_adu` that is not
    /// shared with other frames: photon noise and the frame's own read noise.
    pub fn independent_var(&self, level_adu: f64) -> f64 {
        let gain = self.manifest.camera.gain_e_per_adu.unwrap_or(1.0);
        level_adu.max(0.0) / gain + self.read_var - self.dark_var
    }
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Robust (median, sigma) of a sample: the median and 1.4826 MAD.
fn robust(v: &[f64]) -> (f64, f64) {
    let mut s = v.to_vec();
    let m = median(&mut s);
    let mut d: Vec<f64> = v.iter().map(|x| (x - m).abs()).collect();
    (m, 1.4826 * median(&mut d))
}

/// 5x5 box mean (edges: the available pixels).
fn box5(data: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    let mut out = vec![0.0; data.len()];
    for r in 0..rows {
        for c in 0..cols {
            let (mut s, mut n) = (0.0, 0.0);
            for rr in r.saturating_sub(2)..(r + 3).min(rows) {
                for cc in c.saturating_sub(2)..(c + 3).min(cols) {
                    s += data[rr * cols + cc];
                    n += 1.0;
                }
            }
            out[r * cols + c] = s / n;
        }
    }
    out
}

fn bad_data(path: &Path, what: &str, expected: String, got: String) -> FitError {
    FitError::Data {
        path: path.to_path_buf(),
        what: what.into(),
        expected,
        got,
    }
}

/// Read, dark-subtract, mask, detect dots, cut ROIs and weight every frame of a dot grid.
pub fn prepare_dot_grid(dir: &Path, opts: &DotGridOptions) -> Result<PreparedGrid, FitError> {
    let manifest = Manifest::load(dir)?;
    let mpath = dir.join("manifest.toml");
    if manifest.kind != Kind::DotGrid {
        return Err(bad_data(
            &mpath,
            "kind",
            "\"dot_grid\"".into(),
            "\"psf_stack\" (fit it with the PSF-stack fit)".into(),
        ));
    }
    if opts.noll.contains(&4) {
        return Err(bad_data(
            &mpath,
            "static Zernike terms",
            "Noll indices other than 4 (the focus map carries defocus)".into(),
            format!("{:?}", opts.noll),
        ));
    }
    let mut depths: Vec<f64> = manifest.frames.iter().map(|f| f.object_diopter).collect();
    depths.sort_by(|a, b| a.total_cmp(b));
    depths.dedup();
    if depths.len() < 2 {
        return Err(bad_data(
            &mpath,
            "frame[*].object_diopter",
            "at least two different depths (with one depth the ramp-to-dioptre map is not identifiable)".into(),
            format!("the single depth {} D", depths[0]),
        ));
    }
    let full = manifest.camera.full_scale_adu();
    let gain = manifest.camera.gain_e_per_adu.unwrap_or(1.0);
    let (raws, darks) = read_images(dir, &manifest)?;
    let (rows, cols) = (raws[0].rows, raws[0].cols);
    let crop = opts.crop.min(rows).min(cols);
    let read_noise = read_noise(&darks, &raws);
    let any_dark = manifest.frames.iter().any(|f| f.dark.is_some());
    let read_var = read_noise * read_noise * if any_dark { 2.0 } else { 1.0 };
    let dark_var = if any_dark && opts.correlated_dark {
        read_noise * read_noise
    } else {
        0.0
    };
    let dark_names: Vec<&String> = darks.keys().collect();
    let frame_dark: Vec<Option<usize>> = manifest
        .frames
        .iter()
        .map(|f| {
            f.dark
                .as_ref()
                .map(|d| dark_names.iter().position(|n| *n == d).expect("dark read"))
        })
        .collect();
    let (counts_all, masks) = subtract_and_mask(dir, &manifest, &raws, &darks, full, read_noise)?;
    let dots = detect_dots(
        &mpath,
        &manifest,
        opts,
        &counts_all,
        &masks,
        rows,
        cols,
        crop,
    )?;
    let noise = RoiNoise {
        gain,
        read_var,
        dark_var,
    };
    let (obs, dots_found) = observations(
        dir,
        &manifest,
        opts,
        &dots,
        &counts_all,
        &masks,
        (rows, cols, crop),
        noise,
    )?;
    let frames = manifest
        .frames
        .iter()
        .map(|f| Frame {
            object_d: f.object_diopter,
            ramp_cycles_per_px: f.ramp_cycles_per_px,
            view: View::Full,
        })
        .collect();
    Ok(PreparedGrid {
        files: manifest.frames.iter().map(|f| f.file.clone()).collect(),
        manifest,
        frames,
        dots,
        obs,
        crop,
        image_px: (cols, rows),
        field_frame: FieldFrame::of_image(cols, rows),
        read_noise_adu: read_noise,
        read_var,
        dark_var,
        frame_dark,
        dots_found,
    })
}

/// The frames' images (finite, all of one size) and the dark frames by file name.
fn read_images(
    dir: &Path,
    manifest: &Manifest,
) -> Result<(Vec<GreyImage>, BTreeMap<String, GreyImage>), FitError> {
    let mut raws: Vec<GreyImage> = Vec::new();
    let mut darks: BTreeMap<String, GreyImage> = BTreeMap::new();
    for (i, f) in manifest.frames.iter().enumerate() {
        let path = dir.join(&f.file);
        let img = manifest.read_frame(dir, i)?;
        if img.data.iter().any(|v| !v.is_finite()) {
            return Err(bad_data(
                &path,
                "pixel values",
                "finite numbers".into(),
                "NaN or infinity".into(),
            ));
        }
        if let Some(first) = raws.first() {
            if (first.rows, first.cols) != (img.rows, img.cols) {
                return Err(bad_data(
                    &path,
                    "image size",
                    format!(
                        "{}x{} like {}",
                        first.cols, first.rows, manifest.frames[0].file
                    ),
                    format!("{}x{}", img.cols, img.rows),
                ));
            }
        }
        if let Some(d) = &f.dark {
            if !darks.contains_key(d) {
                let dimg = manifest.read_dark(dir, d)?;
                if (dimg.rows, dimg.cols) != (img.rows, img.cols) {
                    return Err(bad_data(
                        &dir.join(d),
                        "dark frame size",
                        format!("{}x{}", img.cols, img.rows),
                        format!("{}x{}", dimg.cols, dimg.rows),
                    ));
                }
                darks.insert(d.clone(), dimg);
            }
        }
        raws.push(img);
    }
    Ok((raws, darks))
}

/// Read noise (ADU, at least 0.5): clipped standard deviation of a dark frame (or of the first
/// frame's lower half).
fn read_noise(darks: &BTreeMap<String, GreyImage>, raws: &[GreyImage]) -> f64 {
    let samples: Vec<f64> = match darks.values().next() {
        Some(d) => d.data.clone(),
        None => {
            let mut s = raws[0].data.clone();
            s.sort_by(|a, b| a.total_cmp(b));
            s.truncate(s.len() / 2);
            s
        }
    };
    let (med, sig) = robust(&samples);
    let clip = 5.0 * sig + 3.0;
    let kept: Vec<f64> = samples
        .iter()
        .copied()
        .filter(|v| (v - med).abs() <= clip)
        .collect();
    let mean = kept.iter().sum::<f64>() / kept.len().max(1) as f64;
    let var = kept.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (kept.len().max(2) - 1) as f64;
    var.sqrt().max(0.5)
}

/// Per frame the dark-subtracted counts and the mask of saturated and hot pixels.
#[allow(clippy::type_complexity)]
fn subtract_and_mask(
    dir: &Path,
    manifest: &Manifest,
    raws: &[GreyImage],
    darks: &BTreeMap<String, GreyImage>,
    full: f64,
    read_noise: f64,
) -> Result<(Vec<Vec<f64>>, Vec<Vec<bool>>), FitError> {
    let (rows, cols) = (raws[0].rows, raws[0].cols);
    let mut counts_all: Vec<Vec<f64>> = Vec::new();
    let mut masks: Vec<Vec<bool>> = Vec::new();
    for (f, img) in manifest.frames.iter().zip(raws) {
        let path = dir.join(&f.file);
        let dark = f.dark.as_ref().map(|d| &darks[d]);
        let mut counts = Vec::with_capacity(img.data.len());
        let mut mask = vec![false; img.data.len()];
        for (i, &v) in img.data.iter().enumerate() {
            mask[i] = v >= full;
            counts.push(v - dark.map(|d| d.data[i]).unwrap_or(0.0));
        }
        if mask.iter().all(|m| *m) {
            return Err(bad_data(
                &path,
                "saturation",
                "some unsaturated pixels".into(),
                format!("every pixel at full scale {full}"),
            ));
        }
        for r in 1..rows.saturating_sub(1) {
            for c in 1..cols.saturating_sub(1) {
                let i = r * cols + c;
                let mut max_nb = f64::MIN;
                for dr in [-1i64, 0, 1] {
                    for dc in [-1i64, 0, 1] {
                        if dr != 0 || dc != 0 {
                            let j = ((r as i64 + dr) as usize) * cols + (c as i64 + dc) as usize;
                            max_nb = max_nb.max(counts[j]);
                        }
                    }
                }
                if counts[i] > 3.0 * max_nb.max(0.0) + 10.0 * read_noise {
                    mask[i] = true;
                }
            }
        }
        counts_all.push(counts);
        masks.push(mask);
    }
    Ok((counts_all, masks))
}

/// Detect the dots on the sum of the background-subtracted frames (module docs, step 1), in
/// row-major order, each with its ROI origin.
#[allow(clippy::too_many_arguments)]
fn detect_dots(
    mpath: &Path,
    manifest: &Manifest,
    opts: &DotGridOptions,
    counts_all: &[Vec<f64>],
    masks: &[Vec<bool>],
    rows: usize,
    cols: usize,
    crop: usize,
) -> Result<Vec<Dot>, FitError> {
    // Per-frame background (dots cover a small part of the image) and the summed image.
    let bgs: Vec<f64> = counts_all.iter().map(|c| robust(c).0).collect();
    let mut sum = vec![0.0; rows * cols];
    for ((c, m), bg) in counts_all.iter().zip(masks).zip(&bgs) {
        for i in 0..sum.len() {
            if !m[i] {
                sum[i] += c[i] - bg;
            }
        }
    }
    let smooth = box5(&sum, rows, cols);
    let (s_med, s_sig) = robust(&smooth);
    let thr = s_med + opts.threshold_sigma * s_sig.max(1e-9);
    let mut cands: Vec<(f64, usize, usize)> = Vec::new();
    for r in 1..rows.saturating_sub(1) {
        for c in 1..cols.saturating_sub(1) {
            let v = smooth[r * cols + c];
            if v <= thr {
                continue;
            }
            let mut is_max = true;
            'nb: for dr in [-1i64, 0, 1] {
                for dc in [-1i64, 0, 1] {
                    let j = ((r as i64 + dr) as usize) * cols + (c as i64 + dc) as usize;
                    if (dr != 0 || dc != 0) && smooth[j] > v {
                        is_max = false;
                        break 'nb;
                    }
                }
            }
            if is_max {
                cands.push((v, r, c));
            }
        }
    }
    cands.sort_by(|a, b| b.0.total_cmp(&a.0));
    // Suppression within a whole crop (neighbouring dots must be a crop apart anyway, and the
    // rings of defocused discs make weak maxima up to a blur radius away), and at least
    // `MIN_PEAK_FRACTION` of the brightest dot.
    let nms = (crop as f64).max(3.0);
    let floor = cands
        .first()
        .map(|c| MIN_PEAK_FRACTION * (c.0 - s_med))
        .unwrap_or(0.0);
    let mut peaks: Vec<(usize, usize)> = Vec::new();
    for &(v, r, c) in &cands {
        if v - s_med < floor {
            break;
        }
        if peaks.iter().all(|&(pr, pc)| {
            let (dr, dc) = (pr as f64 - r as f64, pc as f64 - c as f64);
            dr * dr + dc * dc > nms * nms
        }) {
            peaks.push((r, c));
        }
    }
    if peaks.is_empty() {
        return Err(bad_data(
            mpath,
            "dots",
            format!(
                "at least one dot {} sigma ({:.1} ADU after a 5x5 mean) above the background in the sum of the {} frames ({} ...)",
                opts.threshold_sigma,
                thr - s_med,
                manifest.frames.len(),
                manifest.frames[0].file
            ),
            "0 dots found".into(),
        ));
    }
    // Sub-pixel centroid over a 7x7 window of the (unsmoothed) sum, row-major dot order.
    peaks.sort_by_key(|&(r, c)| (r / crop.max(1), c));
    let mut dots = Vec::new();
    for &(r, c) in &peaks {
        let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
        for rr in r.saturating_sub(3)..(r + 4).min(rows) {
            for cc in c.saturating_sub(3)..(c + 4).min(cols) {
                let v = sum[rr * cols + cc].max(0.0);
                sx += v * cc as f64;
                sy += v * rr as f64;
                sw += v;
            }
        }
        let xy0 = if sw > 0.0 {
            [sx / sw, sy / sw]
        } else {
            [c as f64, r as f64]
        };
        let ox = ((xy0[0] - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(cols - crop);
        let oy = ((xy0[1] - (crop as f64 - 1.0) / 2.0).round().max(0.0) as usize).min(rows - crop);
        dots.push(Dot {
            xy0,
            origin: [ox, oy],
        });
    }
    Ok(dots)
}

/// The noise model of a ROI pixel: camera gain (e-/ADU), the read-noise variance of the
/// dark-subtracted counts and its shared (dark) part, ADU^2.
#[derive(Debug, Clone, Copy)]
struct RoiNoise {
    gain: f64,
    read_var: f64,
    dark_var: f64,
}

/// Every (frame, dot) observation, weighted by `1 / (d / g + read_var - dark_var)` (0 where
/// masked), and per frame the number of dots found above its noise (at least one, or an error).
#[allow(clippy::too_many_arguments)]
fn observations(
    dir: &Path,
    manifest: &Manifest,
    opts: &DotGridOptions,
    dots: &[Dot],
    counts_all: &[Vec<f64>],
    masks: &[Vec<bool>],
    (rows, cols, crop): (usize, usize, usize),
    noise: RoiNoise,
) -> Result<(Vec<Observation>, Vec<usize>), FitError> {
    let RoiNoise {
        gain,
        read_var,
        dark_var,
    } = noise;
    let mut obs = Vec::new();
    let mut dots_found = Vec::new();
    for (fi, (f, (counts, mask))) in manifest
        .frames
        .iter()
        .zip(counts_all.iter().zip(masks))
        .enumerate()
    {
        let sm = box5(counts, rows, cols);
        let (fm, fs) = robust(&sm);
        let mut found = 0;
        for (di, d) in dots.iter().enumerate() {
            let mut cc = Vec::with_capacity(crop * crop);
            let mut w = Vec::with_capacity(crop * crop);
            let mut edge = Vec::new();
            let mut peak_s = f64::MIN;
            for r in 0..crop {
                for c in 0..crop {
                    let i = (r + d.origin[1]) * cols + c + d.origin[0];
                    let v = counts[i];
                    cc.push(v);
                    w.push(if mask[i] {
                        0.0
                    } else {
                        1.0 / (v.max(0.0) / gain + read_var - dark_var)
                    });
                    if !mask[i] && (r < 2 || c < 2 || r + 2 >= crop || c + 2 >= crop) {
                        edge.push(v);
                    }
                    peak_s = peak_s.max(sm[i]);
                }
            }
            if peak_s > fm + opts.threshold_sigma * fs.max(1e-9) {
                found += 1;
            }
            let bg0 = median(&mut edge);
            let (mut s1, mut s2, mut nn) = (0.0, 0.0, 0.0);
            for (v, wt) in cc.iter().zip(&w) {
                if *wt > 0.0 {
                    let d = (v - bg0).max(0.0);
                    s1 += d;
                    s2 += d * d;
                    nn += 1.0;
                }
            }
            obs.push(Observation {
                frame: fi,
                dot: di,
                counts: cc,
                weights: w,
                background0: bg0,
                flux0: s1.max(1.0),
                sharpness: nn * s2 / (s1 * s1).max(1e-300),
            });
        }
        if found == 0 {
            return Err(bad_data(
                &dir.join(&f.file),
                "dots",
                format!(
                    "at least one of the {} dots {} sigma above this frame's background",
                    dots.len(),
                    opts.threshold_sigma
                ),
                "0 dots found".into(),
            ));
        }
        dots_found.push(found);
    }
    Ok((obs, dots_found))
}
