//! Simulated dot grids with known truth (`kind = "dot_grid"`): many point sources per image.
//!
//! A grid of `grid.dots = [nx, ny]` dots, `grid.spacing_px` apart and centred on the image, each
//! moved by a seeded uniform jitter of up to `grid.jitter_px` in x and y (sub-pixel positions).
//! Every dot is the level-2 PSF of the true system parameters with its own Zernike vector: the
//! static `truth.zernike` plus the `[field]` terms at the dot's normalised field position
//! (`fit::field`, Seidel terms). Each dot is rendered on a `grid.render_crop` square crop
//! (default 64) around it, at `fft_n = grid.render_fft_factor * pupil_n` (default 8), and added into the image with `detector.photons` electrons; the sky
//! background and the detector (Poisson, read noise, dark offset, gain, quantisation,
//! saturation, hot pixels) are those of the PSF-stack simulator. Frames are every depth of
//! `stack.depths_d` at every ramp of `stack.ramps_cpx`; all frames share the dot positions
//! (`source = 0`). Written: the frames, `dark.png`, `truth.toml` (the input plus the dot
//! positions as comments), `truth_dots.json` (positions and field coordinates) and, last,
//! `manifest.toml`.

use crate::fit::field::{dot_zernike, FieldFrame, FieldModel, Seidel};
use crate::io;
use crate::manifest::FrameEntry;
use crate::simulate::{SimulateError, Truth};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use std::path::Path;
use svaf_model::{Frame, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams, View};

/// `[grid]`: the dots' layout.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridSpec {
    /// Dots along x (columns) and y (rows).
    pub dots: [usize; 2],
    /// Distance between neighbouring dots, pixels.
    pub spacing_px: f64,
    /// Each dot moves by a uniform offset in [-jitter, jitter] per axis, pixels.
    #[serde(default = "half")]
    pub jitter_px: f64,
    /// Crop each dot is rendered on (pixels, square); light beyond it is lost.
    #[serde(default)]
    pub render_crop: Option<usize>,
    /// DFT length of the rendering model as a multiple of `stack.pupil_n` (default 8: the
    /// sensor-plane intensity oversampled well past the fit's, see `fit::dotgrid`).
    #[serde(default)]
    pub render_fft_factor: Option<usize>,
    /// Seed of the detector noise (default: `detector.seed`, which also draws the jitter): set
    /// it to draw new noise on the same dot positions.
    #[serde(default)]
    pub noise_seed: Option<u64>,
}

fn half() -> f64 {
    0.5
}

/// `[field]`: true field terms, waves at the design wavelength (names as in `fit::field`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldTruth {
    #[serde(default)]
    pub z4_h2: f64,
    #[serde(default)]
    pub z5_2hxhy: f64,
    #[serde(default)]
    pub z6_hx2_hy2: f64,
    #[serde(default)]
    pub z7_hy: f64,
    #[serde(default)]
    pub z8_hx: f64,
}

impl FieldTruth {
    /// Coefficients in the order of [`Seidel`]'s names.
    pub fn coefs(&self) -> Vec<f64> {
        vec![
            self.z4_h2,
            self.z5_2hxhy,
            self.z6_hx2_hy2,
            self.z7_hy,
            self.z8_hx,
        ]
    }
}

/// The true dot positions (image pixels, x = column) of a dot-grid truth, as the simulator
/// draws them (same seed, same order).
pub fn dot_positions(truth: &Truth) -> Result<Vec<[f64; 2]>, SimulateError> {
    let g = grid(truth)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(truth.detector.seed);
    let n = truth.stack.image_size as f64;
    let c = (n - 1.0) / 2.0;
    let mut out = Vec::new();
    for iy in 0..g.dots[1] {
        for ix in 0..g.dots[0] {
            let x = c + (ix as f64 - (g.dots[0] as f64 - 1.0) / 2.0) * g.spacing_px;
            let y = c + (iy as f64 - (g.dots[1] as f64 - 1.0) / 2.0) * g.spacing_px;
            let j = g.jitter_px.abs();
            let (jx, jy) = if j > 0.0 {
                (rng.gen_range(-j..j), rng.gen_range(-j..j))
            } else {
                (0.0, 0.0)
            };
            out.push([x + jx, y + jy]);
        }
    }
    Ok(out)
}

fn grid(truth: &Truth) -> Result<&GridSpec, SimulateError> {
    truth.grid.as_ref().ok_or_else(|| SimulateError::Truth {
        path: "truth.toml".into(),
        message: "kind = \"dot_grid\" needs a [grid] section (dots, spacing_px)".into(),
    })
}

/// The model Noll list of a dot grid: the truth's static terms and the field terms' (4..8).
pub fn model_noll(static_noll: &[usize]) -> Vec<usize> {
    let mut v: Vec<usize> = static_noll.to_vec();
    v.extend(Seidel.noll());
    v.sort_unstable();
    v.dedup();
    v
}

/// Simulate a dot-grid measurement folder (see the module docs). Returns the number of frames.
pub fn simulate_dot_grid(
    truth: &Truth,
    truth_text: &str,
    out: &Path,
    force: bool,
) -> Result<usize, SimulateError> {
    let g = grid(truth)?;
    let bad = |message: String| SimulateError::Truth {
        path: "truth.toml".into(),
        message,
    };
    if g.dots[0] == 0 || g.dots[1] == 0 {
        return Err(bad(format!(
            "grid.dots = {:?}: expected at least one dot each way",
            g.dots
        )));
    }
    if !(g.spacing_px.is_finite() && g.spacing_px > 0.0) {
        return Err(bad(format!(
            "grid.spacing_px = {}: expected a positive number",
            g.spacing_px
        )));
    }
    let outputs = crate::simulate::prepare_outputs(truth, out, "truth_dots.json", force)?;
    let m = truth.manifest();
    let optics = truth.render_optics()?;
    let (sys, static_noll) = truth.system()?;
    let noll = model_noll(&static_noll);
    let static_w: Vec<f64> = noll
        .iter()
        .map(|j| {
            static_noll
                .iter()
                .position(|k| k == j)
                .map(|p| sys.zernike_waves[p])
                .unwrap_or(0.0)
        })
        .collect();
    let n = truth.stack.image_size;
    let rc = g.render_crop.unwrap_or(64);
    let model = PupilPsf::new(
        optics,
        SamplingSpec {
            pupil_n: truth.stack.pupil_n,
            fft_n: g.render_fft_factor.unwrap_or(8).max(2) * truth.stack.pupil_n,
            crop_rows: rc,
            crop_cols: rc,
        },
        Spectrum::mono(optics.wavelength_m),
        &noll,
    )?;
    let dots = dot_positions(truth)?;
    for (i, d) in dots.iter().enumerate() {
        if d[0] < 0.0 || d[1] < 0.0 || d[0] > n as f64 - 1.0 || d[1] > n as f64 - 1.0 {
            return Err(bad(format!(
                "dot {i} at ({:.1}, {:.1}) lies outside the {n}x{n} image: reduce grid.dots or grid.spacing_px",
                d[0], d[1]
            )));
        }
    }
    let ff = FieldFrame::of_image(n, n);
    let coef = truth.field.clone().unwrap_or_default().coefs();
    // Dots' systems and crop placement.
    let placed: Vec<(SystemParams, [i64; 2], [f64; 2])> = dots
        .iter()
        .map(|&d| {
            let z = dot_zernike(&Seidel, &noll, &static_w, &coef, ff.h(d));
            let mut s = sys.clone();
            s.zernike_waves = z;
            let o = [
                (d[0] - (rc as f64 - 1.0) / 2.0).round() as i64,
                (d[1] - (rc as f64 - 1.0) / 2.0).round() as i64,
            ];
            (s, o, [d[0] - o[0] as f64, d[1] - o[1] as f64])
        })
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
        g.noise_seed.unwrap_or(truth.detector.seed) ^ 0x5eed_d075,
    );
    let d = &truth.detector;
    let det = crate::simulate::Digitiser::new(truth, n * n, &mut rng).map_err(bad)?;
    let digitise = |e: &[f64], rng: &mut rand_chacha::ChaCha8Rng| det.digitise(e, rng);
    let mut files: Vec<(String, Vec<u8>)> = Vec::new();
    let dark = digitise(&vec![0.0; n * n], &mut rng);
    files.push((
        "dark.png".into(),
        io::gray16_bytes(Path::new("dark.png"), n, n, &dark)?,
    ));
    let mut manifest = m;
    let mut idx = 0;
    for &ramp in &truth.stack.ramps_cpx {
        for &depth in &truth.stack.depths_d {
            let frame = Frame {
                object_d: depth,
                ramp_cycles_per_px: ramp,
                view: View::Full,
            };
            let mut e = vec![d.background_photons; n * n];
            add_dots(&mut e, n, &model, &placed, &frame, rc, d.photons)?;
            let img = digitise(&e, &mut rng);
            let name = format!("f{idx:03}.png");
            files.push((
                name.clone(),
                io::gray16_bytes(Path::new(&name), n, n, &img)?,
            ));
            manifest.frames.push(FrameEntry {
                page: None,
                file: name,
                object_diopter: depth,
                ramp_cycles_per_px: ramp,
                source: Some(0),
                dark: Some("dark.png".into()),
            });
            idx += 1;
        }
    }
    files.extend(truth_dots_files(truth_text, &dots, &ff));
    crate::simulate::publish_folder(outputs, out, files, &manifest)?;
    Ok(idx)
}

/// Add `photons` times the PSF of every placed dot (`(system, crop origin, centre in the crop)`,
/// crops `rc` square) into the `n x n` exposure `e`; what falls off the image is dropped.
fn add_dots(
    e: &mut [f64],
    n: usize,
    model: &PupilPsf,
    placed: &[(SystemParams, [i64; 2], [f64; 2])],
    frame: &Frame,
    rc: usize,
    photons: f64,
) -> Result<(), SimulateError> {
    for (s, o, c) in placed {
        let psf = model.forward(s, frame, *c, &mut Default::default())?;
        for r in 0..rc {
            let y = o[1] + r as i64;
            if y < 0 || y >= n as i64 {
                continue;
            }
            for col in 0..rc {
                let x = o[0] + col as i64;
                if x < 0 || x >= n as i64 {
                    continue;
                }
                e[y as usize * n + x as usize] += photons * psf[r * rc + col];
            }
        }
    }
    Ok(())
}

/// `truth.toml` (the input plus the dot positions as comments) and `truth_dots.json`
/// (positions and field coordinates), as (name, bytes).
fn truth_dots_files(
    truth_text: &str,
    dots: &[[f64; 2]],
    ff: &FieldFrame,
) -> Vec<(String, Vec<u8>)> {
    let mut truth_out = truth_text.to_string();
    truth_out.push_str(
        "\n# written by svaf-calib simulate: the dot positions actually used (x, y) px\n",
    );
    for (i, p) in dots.iter().enumerate() {
        truth_out.push_str(&format!("# dot {i}: [{:.6}, {:.6}]\n", p[0], p[1]));
    }
    let json = crate::simulate::json_bytes(&serde_json::json!({
        "dots_xy_px": dots,
        "field_h": dots.iter().map(|&p| ff.h(p)).collect::<Vec<_>>(),
        "field_centre_px": ff.centre_px,
        "field_h_max_px": ff.h_max_px,
    }));
    vec![
        ("truth.toml".into(), truth_out.into_bytes()),
        ("truth_dots.json".into(), json),
    ]
}
