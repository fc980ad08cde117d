//! Simulated measurements with known truth: `svaf-calib simulate --truth truth.toml --out DIR`.
//!
//! Each frame is the level-2 PSF of the true parameters at the frame's depth and ramp, placed at a
//! sub-pixel source position, scaled to `photons`, plus a sky background, then the detector:
//! Poisson photon noise, Gaussian read noise, a dark offset, conversion by the gain, quantisation to
//! `bit_depth`, saturation at full scale and optional hot pixels. The folder gets the images, a
//! dark frame, `manifest.toml` (with the *nominal* optics, the fit's starting point) and
//! `truth.toml` (a copy of the input, the exact truth).
//!
//! Dot grids (`kind = "dot_grid"`, many sources per image) are simulated by
//! [`crate::simulate_dotgrid`].

use crate::io::{self, IoError};
use crate::manifest::{CameraSection, FrameEntry, Kind, Manifest, OpticsSection, SlmSection};
use crate::publish::Outputs;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal, Poisson};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use svaf_model::{Frame, PsfModel, PupilPsf, SamplingSpec, Spectrum, SystemParams, View};

/// True system parameters.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TruthParams {
    pub c0_m2: f64,
    pub focus_offset_d: f64,
    pub focus_gain_d_per_cpx: f64,
    #[serde(default)]
    pub plate_rotation_rad: f64,
    pub cp1_radius_m: f64,
    /// Noll index -> waves at the design wavelength.
    #[serde(default)]
    pub zernike: BTreeMap<String, f64>,
    /// The bench's true objective focal length, millimetres, when it is not the nominal
    /// `[optics] objective_focal_mm` (which the manifest keeps): the frames are rendered with
    /// the object-space defocus scale `(f_obj / f0)^2` of this value. `focus_offset_d` and
    /// `focus_gain_d_per_cpx` stay in true object dioptres. Must lie within 0.5-2x the nominal.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub objective_focal_mm: Option<f64>,
}

/// Detector model.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Detector {
    /// Photons (electrons) in an unclipped rest-state PSF.
    pub photons: f64,
    /// Background photons per pixel.
    #[serde(default)]
    pub background_photons: f64,
    pub read_noise_e: f64,
    #[serde(default)]
    pub dark_offset_adu: f64,
    #[serde(default = "one")]
    pub gain_e_per_adu: f64,
    #[serde(default)]
    pub hot_pixels: usize,
    pub seed: u64,
}

fn one() -> f64 {
    1.0
}

/// The frames to take.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StackSpec {
    pub depths_d: Vec<f64>,
    pub ramps_cpx: Vec<f64>,
    /// Square image size, pixels.
    pub image_size: usize,
    /// Source position (x = column, y = row) in pixels; default: centre plus a seeded sub-pixel
    /// offset.
    #[serde(default)]
    pub source_xy_px: Option<[f64; 2]>,
    /// Pupil samples of the rendering model.
    #[serde(default = "default_pupil")]
    pub pupil_n: usize,
    /// DFT length of the rendering model as a multiple of `pupil_n` (default 2, the fit's own
    /// default; render finer than the fit, e.g. 8, to test a fit without the "inverse crime" of
    /// simulating with the fitted model's own sampling).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render_fft_factor: Option<usize>,
}

fn default_pupil() -> usize {
    128
}

/// The whole `truth.toml`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Truth {
    pub kind: Kind,
    pub optics: OpticsSection,
    pub camera: CameraSection,
    pub slm: SlmSection,
    pub truth: TruthParams,
    pub detector: Detector,
    pub stack: StackSpec,
    /// Dot grids only (`kind = "dot_grid"`): the dots' layout.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grid: Option<crate::simulate_dotgrid::GridSpec>,
    /// Dot grids only: the true field terms (waves; see `fit::field`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<crate::simulate_dotgrid::FieldTruth>,
}

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimulateError {
    #[error("{path}: {message}")]
    Truth { path: String, message: String },
    #[error(transparent)]
    Model(#[from] svaf_model::ModelError),
    #[error(transparent)]
    Io(#[from] IoError),
}

impl Truth {
    /// Read `truth.toml`.
    pub fn load(path: &Path) -> Result<Self, SimulateError> {
        let text = std::fs::read_to_string(path).map_err(|e| SimulateError::Truth {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        let t: Truth = toml::from_str(&text).map_err(|e| SimulateError::Truth {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        t.validate().map_err(|e| match e {
            SimulateError::Truth { message, .. } => SimulateError::Truth {
                path: path.display().to_string(),
                message,
            },
            other => other,
        })?;
        Ok(t)
    }

    /// Check every number of the truth against its physical or practical limit, and the
    /// rendering's sizes against the memory budget ([`crate::budget`]), before any work; an
    /// error names the key, the range and the value.
    pub fn validate(&self) -> Result<(), SimulateError> {
        crate::simulate_checks::validate(self).map_err(|message| SimulateError::Truth {
            path: "truth.toml".into(),
            message,
        })
    }

    /// Noll indices and coefficients of the true aberrations, sorted.
    pub fn zernike(&self) -> Result<(Vec<usize>, Vec<f64>), SimulateError> {
        let mut v: Vec<(usize, f64)> = Vec::new();
        for (k, c) in &self.truth.zernike {
            let j: usize = k.parse().map_err(|_| SimulateError::Truth {
                path: "truth.toml".into(),
                message: format!(
                    "truth.zernike key `{k}`: expected a Noll index (whole number >= 1)"
                ),
            })?;
            v.push((j, *c));
        }
        v.sort_by_key(|p| p.0);
        Ok((
            v.iter().map(|p| p.0).collect(),
            v.iter().map(|p| p.1).collect(),
        ))
    }

    /// The true system parameters and their Noll list.
    pub fn system(&self) -> Result<(SystemParams, Vec<usize>), SimulateError> {
        let (noll, z) = self.zernike()?;
        Ok((
            SystemParams {
                c0_m2: self.truth.c0_m2,
                focus_offset_d: self.truth.focus_offset_d,
                focus_gain_d_per_cpx: self.truth.focus_gain_d_per_cpx,
                plate_rotation_rad: self.truth.plate_rotation_rad,
                cp1_radius_m: self.truth.cp1_radius_m,
                zernike_waves: z,
            },
            noll,
        ))
    }

    /// The true object-space defocus scale `(f_true / f_nominal)^2` (1 without
    /// `[truth] objective_focal_mm`).
    pub fn object_defocus_scale(&self) -> f64 {
        self.truth
            .objective_focal_mm
            .map(|f| (f / self.optics.objective_focal_mm).powi(2))
            .unwrap_or(1.0)
    }

    /// The optics the frames are rendered with: the manifest's nominal figures, with the true
    /// objective focal length when `[truth] objective_focal_mm` is given.
    pub fn render_optics(&self) -> Result<svaf_model::OpticsConfig, SimulateError> {
        let mut optics = self.manifest().optics_config();
        if let Some(f_mm) = self.truth.objective_focal_mm {
            let nominal = self.optics.objective_focal_mm;
            if !(f_mm.is_finite() && f_mm >= 0.5 * nominal && f_mm <= 2.0 * nominal) {
                return Err(SimulateError::Truth {
                    path: "truth.toml".into(),
                    message: format!(
                        "truth.objective_focal_mm: expected a value within 0.5-2x the nominal \
                         optics.objective_focal_mm = {nominal}, got {f_mm}"
                    ),
                });
            }
            optics.objective_focal_m = f_mm * 1e-3;
        }
        Ok(optics)
    }

    /// The manifest the simulator writes: the nominal `[optics]`, and `[camera]` with the
    /// detector's `gain_e_per_adu` when `[camera]` does not state its own (the fit's noise model
    /// needs it: without it the shot noise is taken at 1 e-/ADU and, for a gain g, the sigma
    /// come out about sqrt(g) too large).
    pub(crate) fn manifest(&self) -> Manifest {
        let mut camera = self.camera.clone();
        camera.gain_e_per_adu = camera.gain_e_per_adu.or(Some(self.detector.gain_e_per_adu));
        Manifest {
            kind: self.kind,
            optics: self.optics.clone(),
            camera,
            slm: self.slm.clone(),
            frames: Vec::new(),
        }
    }
}

/// Simulate the measurement folder `out` from `truth` (read from `truth_path`, copied verbatim).
/// Every file is checked before the rendering and the folder is published as one set
/// ([`crate::publish`]); an existing file of the set is replaced only with `force`.
pub fn simulate(
    truth: &Truth,
    truth_text: &str,
    out: &Path,
    force: bool,
) -> Result<usize, SimulateError> {
    truth.validate()?;
    if truth.kind == Kind::DotGrid {
        return crate::simulate_dotgrid::simulate_dot_grid(truth, truth_text, out, force);
    }
    let outputs = prepare_outputs(truth, out, "truth_source.json", force)?;
    let m = truth.manifest();
    let optics = truth.render_optics()?;
    let (sys, noll) = truth.system()?;
    let n = truth.stack.image_size;
    let model = PupilPsf::new(
        optics,
        SamplingSpec {
            fft_n: truth.stack.render_fft_factor.unwrap_or(2).max(2) * truth.stack.pupil_n,
            ..SamplingSpec::new(truth.stack.pupil_n, n)
        },
        Spectrum::mono(optics.wavelength_m),
        &noll,
    )?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(truth.detector.seed);
    let centre = (n as f64 - 1.0) / 2.0;
    let src = truth.stack.source_xy_px.unwrap_or([
        centre + rng.gen_range(-0.5..0.5),
        centre + rng.gen_range(-0.5..0.5),
    ]);
    let d = &truth.detector;
    let det = Digitiser::new(truth, n * n, &mut rng).map_err(|message| SimulateError::Truth {
        path: "truth.toml".into(),
        message,
    })?;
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
            let psf = model.forward(&sys, &frame, src, &mut Default::default())?;
            let e: Vec<f64> = psf
                .iter()
                .map(|p| d.photons * p + d.background_photons)
                .collect();
            let img = digitise(&e, &mut rng);
            let name = format!("f{idx:03}.png");
            files.push((
                name.clone(),
                io::gray16_bytes(Path::new(&name), n, n, &img)?,
            ));
            manifest.frames.push(FrameEntry {
                file: name,
                page: None,
                object_diopter: depth,
                ramp_cycles_per_px: ramp,
                source: Some(0),
                dark: Some("dark.png".into()),
            });
            idx += 1;
        }
    }
    let mut truth_out = truth_text.to_string();
    truth_out.push_str(&format!(
        "\n# written by svaf-calib simulate: the source position actually used\n# source_xy_px = [{:.6}, {:.6}]\n",
        src[0], src[1]
    ));
    files.push(("truth.toml".into(), truth_out.into_bytes()));
    files.push((
        "truth_source.json".into(),
        json_bytes(&serde_json::json!({"source_xy_px": src})),
    ));
    publish_folder(outputs, out, files, &manifest)?;
    Ok(idx)
}

/// Check the files a simulation writes into `out` (frames, dark, truth copy, `extra`, manifest)
/// before any rendering ([`crate::publish`]).
pub(crate) fn prepare_outputs(
    truth: &Truth,
    out: &Path,
    extra: &str,
    force: bool,
) -> Result<Outputs, SimulateError> {
    let n_frames = truth.stack.ramps_cpx.len() * truth.stack.depths_d.len();
    let mut names: Vec<String> = (0..n_frames).map(|i| format!("f{i:03}.png")).collect();
    names.extend(["dark.png", "truth.toml", extra, "manifest.toml"].map(String::from));
    let dests: Vec<PathBuf> = names.iter().map(|n| out.join(n)).collect();
    if out.is_file() {
        return Err(IoError::Invalid {
            path: out.to_path_buf(),
            what: "output".into(),
            expected: "a folder (new, or an earlier simulation with --force)".into(),
            got: "a file".into(),
        }
        .into());
    }
    Ok(Outputs::prepare(&dests, force).map_err(IoError::from)?)
}

/// Publish a simulation's `files` (name, bytes) and its `manifest` into `out` as one set.
pub(crate) fn publish_folder(
    outputs: Outputs,
    out: &Path,
    mut files: Vec<(String, Vec<u8>)>,
    manifest: &Manifest,
) -> Result<(), SimulateError> {
    let text = toml::to_string_pretty(manifest).map_err(|e| SimulateError::Truth {
        path: out.join("manifest.toml").display().to_string(),
        message: e.to_string(),
    })?;
    files.push(("manifest.toml".into(), text.into_bytes()));
    let files = files.into_iter().map(|(n, b)| (out.join(n), b)).collect();
    outputs.publish(files, &[]).map_err(IoError::from)?;
    Ok(())
}

/// Pretty JSON with a final newline.
pub(crate) fn json_bytes(v: &serde_json::Value) -> Vec<u8> {
    let mut s = serde_json::to_string_pretty(v).unwrap_or_default();
    s.push('\n');
    s.into_bytes()
}

/// The detector of both simulators: Poisson photon noise, Gaussian read noise, gain, dark offset,
/// hot pixels (stuck at full scale), rounding to the bit depth and saturation.
pub(crate) struct Digitiser<'a> {
    d: &'a Detector,
    full: f64,
    read: Normal<f64>,
    hot: Vec<usize>,
}

impl<'a> Digitiser<'a> {
    /// The detector of `truth` for images of `n_pixels` pixels; hot pixels drawn from `rng`.
    /// `Err` names the bad `detector` key.
    pub(crate) fn new(
        truth: &'a Truth,
        n_pixels: usize,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Self, String> {
        let d = &truth.detector;
        let read = Normal::new(0.0, d.read_noise_e.max(0.0))
            .map_err(|e| format!("detector.read_noise_e: {e}"))?;
        let hot = (0..d.hot_pixels)
            .map(|_| rng.gen_range(0..n_pixels))
            .collect();
        Ok(Self {
            d,
            full: ((1u64 << truth.camera.bit_depth) - 1) as f64,
            read,
            hot,
        })
    }

    /// Counts (ADU) of an image of mean `electrons` per pixel.
    pub(crate) fn digitise(
        &self,
        electrons: &[f64],
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Vec<u16> {
        electrons
            .iter()
            .enumerate()
            .map(|(i, &mean)| {
                let photons = if mean > 0.0 {
                    Poisson::new(mean).unwrap().sample(rng)
                } else {
                    0.0
                };
                let mut adu = (photons + self.read.sample(rng)) / self.d.gain_e_per_adu
                    + self.d.dark_offset_adu;
                if self.hot.contains(&i) {
                    adu = self.full;
                }
                adu.round().clamp(0.0, self.full) as u16
            })
            .collect()
    }
}
