//! Simulated Split-Lohmann camera: a scene (texture + dioptre map) seen through per-pixel focus.
//!
//! # Model
//! * The SLM is conjugate to the sensor (`docs/physics.md#the-optical-layout`): light arriving
//!   at sensor pixel `q`
//!   crossed the SLM where it sets `q`'s focus `F(q)`. So the focus is taken at the
//!   **destination**: a scene pixel at depth `D` reaches `q` through the [`BlurKernel`] for
//!   defocus `D - F(q)` and the ramp `nu_px = (F(q) - focus_offset_d) / focus_gain_d_per_cpx`
//!   (calibration map, `docs/physics.md#object-depth-and-the-ramp-to-dioptre-map`): the aperture
//!   shape and the lateral tilt follow the ramp.
//!   A defocused near object therefore bleeds over an in-focus background, as in a real lens.
//!   (Taking the focus at the source instead leaves a dark or doubled column in each
//!   dual-pixel view wherever the focus changes, which PDAF reads as a disparity of the
//!   stripe's width; a test guards against it, `docs/notes/simulator-destination-focus.md`.)
//! * Occlusion: scene pixels are grouped into depth layers (`depth_step_d`), destination pixels
//!   into focus bins (`focus_step_d`, each rendered at its mean focus). For every (layer, bin)
//!   pair within reach, the layer's `texture * alpha` and `alpha` are blurred by the pair's
//!   kernel over windows covering the bin (its bounding box, or runs of 64-px tiles where it
//!   is sparse) and kept at the bin's pixels only; layers are composited back to front (far =
//!   low dioptres first): `I <- I (1 - A_l) + C_l`. Light leaving the sensor is lost; outside
//!   the scene is black. A uniform focus is one bin and one group per layer (a plain layered
//!   render); a spatially varying focus costs about one group per (layer, bin, window):
//!   measured on the 1024x1024 robot, 0.19-0.26 s uniform, ~1.0 s focused at every pixel's
//!   own depth or on a 40-value block map.
//! * Convolution: per group, on its sources' bounding box, direct sum or FFT by estimated cost. With
//!   [`SimConfig::multires_radius_px`] set, a group whose blur radius exceeds it is blurred at a
//!   coarser resolution (block averages, the kernel's exact block-to-block transfer, bilinear
//!   upsampling): large blurs are smooth, and tests bound the error against full resolution.
//! * Detector: signal `v * full_well_e` electrons, Poisson shot noise (normal approximation above
//!   50 e-), Gaussian read noise, quantisation to `bits`; returned as DN / (2^bits - 1). Noise is
//!   seeded by `(seed, capture index, row)`, so runs repeat exactly.
//! * Dual pixel: with [`SimConfig::dual_pixel`] the left and right half-pupil views are rendered
//!   and the full image is their sum (as on a dual-pixel sensor).
//!
//! # Failure behaviour
//! Texture and depth of different sizes, non-finite values, depths outside the working range,
//! a focus map of the wrong size or a focus needing a ramp beyond `max_ramp_cycles_per_px` are
//! errors naming the field, expected and got.

use crate::camera::{Camera, Capture};
use crate::conv::{convolve_direct, FftConvolver, Patch};
use crate::error::{out_of_range, AfError, Result};
use crate::image::GreyImage;
use crate::kernel::{BlurKernel, Kernel, PupilPart};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal, Poisson};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use svaf_calib::calibration::Calibration;

/// A scene: linear grey texture and depth (dioptres) of the same size.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Linear intensity in [0, 1].
    pub texture: GreyImage,
    /// Depth in dioptres (1/m), per pixel.
    pub depth_d: GreyImage,
}

impl Scene {
    /// A scene from a texture and a depth map; errors if their sizes differ or a value is not
    /// finite.
    pub fn new(texture: GreyImage, depth_d: GreyImage) -> Result<Self> {
        texture.check_same_size(&depth_d, "scene depth map vs texture")?;
        if let Some(v) = depth_d.data.iter().find(|v| !v.is_finite()) {
            return Err(out_of_range("depth_d", "finite dioptres", v));
        }
        if let Some(v) = texture.data.iter().find(|v| !v.is_finite()) {
            return Err(out_of_range("texture", "finite intensities", v));
        }
        Ok(Self { texture, depth_d })
    }

    /// Load `DIR/texture.png` (sRGB, linearised to grey) and `DIR/diopter.png` (8-bit or
    /// 16-bit, `value / max * 4` dioptres, the shared-data convention).
    pub fn load(dir: &Path) -> Result<Self> {
        let texture = crate::image::load_linear_grey(&dir.join("texture.png"))?;
        let dpath = dir.join("diopter.png");
        if !dpath.exists() {
            return Err(AfError::Io {
                path: dpath,
                source: std::io::Error::new(std::io::ErrorKind::NotFound, "file not found"),
            });
        }
        let dimg = image::open(&dpath).map_err(|source| AfError::Image {
            path: dpath.clone(),
            source,
        })?;
        let d16 = dimg.to_luma16();
        let depth = GreyImage::from_fn(d16.width() as usize, d16.height() as usize, |x, y| {
            d16.get_pixel(x as u32, y as u32)[0] as f32 / 65535.0 * 4.0
        });
        if texture.size() != depth.size() {
            return Err(AfError::SizeMismatch {
                what: format!("scene {}: diopter.png vs texture.png", dir.display()),
                expected: format!("{}x{}", texture.width, texture.height),
                got: format!("{}x{}", depth.width, depth.height),
            });
        }
        Self::new(texture, depth)
    }

    /// Check every depth lies in `[lo, hi]` dioptres.
    pub fn check_depth_range(&self, lo: f64, hi: f64) -> Result<()> {
        let (mn, mx) = self
            .depth_d
            .data
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        if (mn as f64) < lo - 1e-6 || (mx as f64) > hi + 1e-6 {
            return Err(out_of_range(
                "scene depth_d",
                format!("depths within the working range [{lo}, {hi}] D"),
                format!("[{mn}, {mx}] D"),
            ));
        }
        Ok(())
    }
}

/// Detector noise and quantisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NoiseModel {
    /// Electrons at full scale (value 1.0).
    pub full_well_e: f64,
    /// Read noise, electrons RMS.
    pub read_noise_e: f64,
    /// ADC bits.
    pub bits: u32,
}

impl Default for NoiseModel {
    fn default() -> Self {
        Self {
            full_well_e: 10_000.0,
            read_noise_e: 3.0,
            bits: 10,
        }
    }
}

/// Simulator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimConfig {
    /// Depth layer thickness, dioptres.
    pub depth_step_d: f64,
    /// Focus bin width within a layer, dioptres.
    pub focus_step_d: f64,
    /// Detector noise; `None` gives noiseless, unquantised captures.
    pub noise: Option<NoiseModel>,
    /// Noise seed.
    pub seed: u64,
    /// Also render the dual-pixel views.
    pub dual_pixel: bool,
    /// Blur radius (px) above which a group is blurred at reduced resolution; `None` = always
    /// full resolution.
    pub multires_radius_px: Option<f64>,
    /// Largest ramp the SLM can show, cycles per SLM pixel (period 4 px: 0.25).
    pub max_ramp_cycles_per_px: f64,
    /// Working range of the autofocus search, dioptres.
    pub working_range_d: (f64, f64),
    /// What lies beyond the field of view.
    pub border: Border,
    /// Divide the composite by the accumulated layer coverage `1 - prod(1 - A_l)`: a blurred
    /// layer then does not darken where a nearer layer hides the scene behind it (the layered
    /// scene has no hidden surfaces; this assumes they look like the visible ones on average).
    /// Off gives the plain layered "over" composite (and a plain convolution for one layer).
    pub normalize_coverage: bool,
    /// Dim each pixel by the kernel's throughput at its ramp (the clipped aperture passes less
    /// light: about 0.8 at the ends of a 4 D range). Off by default: the contrast measures
    /// compare captures at different ramps and would then favour the rest state.
    pub apply_throughput: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            depth_step_d: 0.1,
            focus_step_d: 0.02,
            noise: Some(NoiseModel::default()),
            seed: 1,
            dual_pixel: false,
            multires_radius_px: Some(12.0),
            max_ramp_cycles_per_px: 0.25,
            working_range_d: (0.0, 4.0),
            border: Border::Reflect { max_margin_px: 64 },
            normalize_coverage: true,
            apply_throughput: false,
        }
    }
}

/// A simulated camera: a [`Scene`], a [`BlurKernel`] and the calibration's ramp-to-focus map.
pub struct SimulatedCamera<K: BlurKernel> {
    /// The scene.
    pub scene: Scene,
    /// The PSF model.
    pub kernel: K,
    /// Settings.
    pub config: SimConfig,
    focus_offset_d: f64,
    focus_gain_d_per_cpx: f64,
    captures: usize,
    fft: FftConvolver,
    /// The scene extended by `margin` pixels on every side (see [`Border`]).
    work: Scene,
    margin: usize,
    scratch: std::sync::Mutex<Option<Scratch>>,
}

/// Reusable layer colour, layer alpha and coverage buffers.
type Scratch = (Vec<f32>, Vec<f32>, Vec<f32>);

/// What lies beyond the sensor's field of view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Border {
    /// Nothing (black): light leaving the field is lost and none comes in; a plain convolution
    /// with zero padding. Image borders darken under blur.
    Black,
    /// The scene continues mirrored, for `margin_px` pixels at most (enough for the blur of the
    /// whole working range, capped): no artificial dark border under blur.
    Reflect {
        /// Largest margin, pixels.
        max_margin_px: usize,
    },
}

/// Mirror index `i` (may be outside) into `0..n`, period `2n`.
fn mirror(i: i64, n: usize) -> usize {
    let n = n as i64;
    let p = i.rem_euclid(2 * n);
    (if p < n { p } else { 2 * n - 1 - p }) as usize
}

fn pad_reflect(img: &GreyImage, m: usize) -> GreyImage {
    let (w, h) = img.size();
    GreyImage::from_fn(w + 2 * m, h + 2 * m, |x, y| {
        img.get(
            mirror(x as i64 - m as i64, w),
            mirror(y as i64 - m as i64, h),
        )
    })
}

fn pad_replicate(img: &GreyImage, m: usize) -> GreyImage {
    let (w, h) = img.size();
    GreyImage::from_fn(w + 2 * m, h + 2 * m, |x, y| {
        let xx = (x as i64 - m as i64).clamp(0, w as i64 - 1) as usize;
        let yy = (y as i64 - m as i64).clamp(0, h as i64 - 1) as usize;
        img.get(xx, yy)
    })
}

impl<K: BlurKernel> std::fmt::Debug for SimulatedCamera<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimulatedCamera")
            .field("size", &self.scene.texture.size())
            .field("config", &self.config)
            .field("captures", &self.captures)
            .finish()
    }
}

impl<K: BlurKernel> SimulatedCamera<K> {
    /// A camera for `scene`, using `calib`'s focus offset and gain.
    ///
    /// Errors: [`AfError::NotIdentified`] if the calibration lacks the map,
    /// [`AfError::OutOfRange`] for scene depths outside `config.working_range_d`.
    pub fn new(scene: Scene, kernel: K, calib: &Calibration, config: SimConfig) -> Result<Self> {
        let focus_offset_d =
            calib
                .parameters
                .focus_offset_d
                .value()
                .ok_or_else(|| AfError::NotIdentified {
                    field: "focus_offset_d".into(),
                })?;
        let focus_gain_d_per_cpx =
            calib
                .parameters
                .focus_gain_d_per_cpx
                .value()
                .ok_or_else(|| AfError::NotIdentified {
                    field: "focus_gain_d_per_cpx".into(),
                })?;
        if focus_gain_d_per_cpx == 0.0 || !focus_gain_d_per_cpx.is_finite() {
            return Err(out_of_range(
                "focus_gain_d_per_cpx",
                "a finite non-zero gain",
                focus_gain_d_per_cpx,
            ));
        }
        for (name, v) in [
            ("depth_step_d", config.depth_step_d),
            ("focus_step_d", config.focus_step_d),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(out_of_range(name, "> 0", v));
            }
        }
        let (lo, hi) = config.working_range_d;
        scene.check_depth_range(lo, hi)?;
        let margin = match config.border {
            Border::Black => 0,
            Border::Reflect { max_margin_px } => {
                (kernel.blur_radius_px(hi - lo).ceil() as usize + 2).min(max_margin_px)
            }
        };
        let work = if margin == 0 {
            scene.clone()
        } else {
            Scene {
                texture: pad_reflect(&scene.texture, margin),
                depth_d: pad_reflect(&scene.depth_d, margin),
            }
        };
        Ok(Self {
            work,
            margin,
            scratch: std::sync::Mutex::new(None),
            scene,
            kernel,
            config,
            focus_offset_d,
            focus_gain_d_per_cpx,
            captures: 0,
            fft: FftConvolver::new(),
        })
    }

    /// Ramp (cycles per SLM pixel) that realises focus `focus_d`.
    pub fn ramp_for_focus(&self, focus_d: f64) -> f64 {
        (focus_d - self.focus_offset_d) / self.focus_gain_d_per_cpx
    }

    /// The noiseless image for `focus_map_d` seen through `part` of the pupil.
    pub fn render(&self, focus_map_d: &GreyImage, part: PupilPart) -> Result<GreyImage> {
        self.check_focus_map(focus_map_d)?;
        let m = self.margin;
        let focus_p = if m == 0 {
            focus_map_d.clone()
        } else {
            pad_replicate(focus_map_d, m)
        };
        let full = self.render_work(&focus_p, part)?;
        if m == 0 {
            return Ok(full);
        }
        let (w, h) = self.scene.texture.size();
        Ok(full.crop(m, m, w, h))
    }

    /// Render the (padded) working scene with a focus map of its size.
    fn render_work(&self, focus_map_d: &GreyImage, part: PupilPart) -> Result<GreyImage> {
        let (w, h) = self.work.texture.size();
        let (groups, kernels, bins) = self.gather_groups(focus_map_d, part);
        let mut out = vec![0.0f32; w * h];
        // Layer accumulators (kept zeroed between layers) and the accumulated coverage, for
        // normalising away the light missing behind occluders; reused across captures.
        let (mut cl, mut al, mut cov) = self
            .scratch
            .lock()
            .expect("scratch poisoned")
            .take()
            .filter(|(c, _, _)| c.len() == w * h)
            .unwrap_or_else(|| {
                (
                    vec![0.0f32; w * h],
                    vec![0.0f32; w * h],
                    vec![0.0f32; w * h],
                )
            });
        cov.iter_mut().for_each(|v| *v = 0.0);
        let mut start = 0;
        while start < groups.len() {
            let layer = groups[start].layer;
            let mut end = start;
            while end < groups.len() && groups[end].layer == layer {
                end += 1;
            }
            let results: Vec<Blurred> = groups[start..end]
                .par_iter()
                .zip(&kernels[start..end])
                .map(|(g, k)| self.blur_group(g, k))
                .collect();
            let mut patches: Vec<(Patch, Dest)> = Vec::new();
            let mut scatters: Vec<(&Group, Kernel)> = Vec::new();
            for (g, r) in groups[start..end].iter().zip(results) {
                match r {
                    Blurred::Patch(p) => patches.push((p, g.dest)),
                    Blurred::Scatter(k) => {
                        // Its footprint, as an (empty) patch, for the layer's bounding box.
                        patches.push((
                            Patch {
                                x0: g.x0 as i64 + k.min_dx,
                                y0: g.y0 as i64 + k.min_dy,
                                width: g.x1 - g.x0 + k.width,
                                height: g.y1 - g.y0 + k.height,
                                a: Vec::new(),
                                b: Vec::new(),
                            },
                            g.dest,
                        ));
                        scatters.push((g, k));
                    }
                }
            }
            self.scatter_direct(&scatters, &bins, &mut cl, &mut al);
            // Accumulate the layer (rows in parallel) at each patch's destination pixels only,
            // then composite it over what lies behind.
            let (mut bx0, mut by0, mut bx1, mut by1) = (w as i64, h as i64, 0i64, 0i64);
            for (p, d) in &patches {
                let x0 = p.x0.max(0).max(d.x0 as i64);
                let y0 = p.y0.max(0).max(d.y0 as i64);
                let x1 = (p.x0 + p.width as i64).min(w as i64).min(d.x1 as i64 + 1);
                let y1 = (p.y0 + p.height as i64).min(h as i64).min(d.y1 as i64 + 1);
                if x0 < x1 && y0 < y1 {
                    bx0 = bx0.min(x0);
                    by0 = by0.min(y0);
                    bx1 = bx1.max(x1);
                    by1 = by1.max(y1);
                }
            }
            cl.par_chunks_mut(w)
                .zip(al.par_chunks_mut(w))
                .zip(bins.par_chunks(w))
                .enumerate()
                .for_each(|(y, ((crow, arow), brow))| {
                    let yi = y as i64;
                    for (p, d) in &patches {
                        if p.a.is_empty()
                            || yi < p.y0
                            || yi >= p.y0 + p.height as i64
                            || y < d.y0
                            || y > d.y1
                        {
                            continue;
                        }
                        let x0 = p.x0.max(0).max(d.x0 as i64);
                        let x1 = (p.x0 + p.width as i64).min(w as i64).min(d.x1 as i64 + 1);
                        if x0 >= x1 {
                            continue;
                        }
                        let pr = ((yi - p.y0) as usize) * p.width;
                        let s0 = pr + (x0 - p.x0) as usize;
                        let n = (x1 - x0) as usize;
                        let (x0, x1) = (x0 as usize, x1 as usize);
                        for ((((c, a), &pa), &pb), &b) in crow[x0..x1]
                            .iter_mut()
                            .zip(arow[x0..x1].iter_mut())
                            .zip(&p.a[s0..s0 + n])
                            .zip(&p.b[s0..s0 + n])
                            .zip(&brow[x0..x1])
                        {
                            if b == d.bin {
                                *c += pa;
                                *a += pb;
                            }
                        }
                    }
                });
            if bx0 < bx1 {
                let (bx0, bx1) = (bx0 as usize, bx1 as usize);
                let rows = by0 as usize * w..by1 as usize * w;
                out[rows.clone()]
                    .par_chunks_mut(w)
                    .zip(cov[rows.clone()].par_chunks_mut(w))
                    .zip(cl[rows.clone()].par_chunks_mut(w))
                    .zip(al[rows].par_chunks_mut(w))
                    .for_each(|(((o, t), c), a)| {
                        for x in bx0..bx1 {
                            let ax = a[x].min(1.0);
                            o[x] = o[x] * (1.0 - ax) + c[x];
                            t[x] = t[x] * (1.0 - ax) + ax;
                            c[x] = 0.0;
                            a[x] = 0.0;
                        }
                    });
            }
            start = end;
        }
        if self.config.normalize_coverage {
            out.par_iter_mut().zip(&cov).for_each(|(o, &t)| {
                if t > 1e-6 {
                    *o /= t;
                }
            });
        }
        if part != PupilPart::Full {
            // Each half of the (x-symmetric) aperture passes half of the light.
            out.par_iter_mut().for_each(|o| *o *= 0.5);
        }
        *self.scratch.lock().expect("scratch poisoned") = Some((cl, al, cov));
        GreyImage::from_vec(w, h, out)
    }

    fn check_focus_map(&self, focus_map_d: &GreyImage) -> Result<()> {
        self.scene
            .texture
            .check_same_size(focus_map_d, "focus map vs sensor")?;
        let max = self.config.max_ramp_cycles_per_px;
        for &f in &focus_map_d.data {
            let nu = self.ramp_for_focus(f as f64);
            if !f.is_finite() || nu.abs() > max + 1e-9 {
                return Err(out_of_range(
                    "focus_map_d",
                    format!(
                        "finite focus with |ramp| <= {max} cycles/px ([{:.3}, {:.3}] D)",
                        self.focus_offset_d - max * self.focus_gain_d_per_cpx.abs(),
                        self.focus_offset_d + max * self.focus_gain_d_per_cpx.abs()
                    ),
                    format!("{f} D (ramp {nu:.4} cycles/px)"),
                ));
            }
        }
        Ok(())
    }

    /// Gather groups, sorted far to near, with their kernels, and the destination bin of every
    /// working pixel.
    ///
    /// The SLM is conjugate to the sensor (`docs/physics.md#the-optical-layout`): the focus that
    /// blurs the light
    /// arriving at pixel `q` is the focus map at `q`, whatever pixel it came from. Destination
    /// pixels are binned by focus (`focus_step_d`); each bin is covered by windows (its bounding
    /// box, or runs of [`TILE`]-pixel tiles where it is sparse). A group is (depth layer, bin,
    /// window): the layer's pixels that the kernel for (layer depth, bin focus) can carry into
    /// the window, blurred with that kernel and kept only at the window's pixels of that bin.
    fn gather_groups(
        &self,
        focus: &GreyImage,
        part: PupilPart,
    ) -> (Vec<Group>, Vec<Arc<Prepared>>, Vec<u32>) {
        let (w, h) = self.work.texture.size();
        let ds = self.config.depth_step_d;
        let fs = self.config.focus_step_d;
        let (ntx, nty) = (w.div_ceil(TILE), h.div_ceil(TILE));
        // Destination bins.
        struct Bin {
            sum_f: f64,
            n: usize,
            bbox: (usize, usize, usize, usize),
            tiles: Vec<bool>,
        }
        // Bins in order of first appearance, then sorted by focus. Focus maps are piecewise
        // constant: a bin is searched for only where the focus changes.
        let mut seen: Vec<(i64, Bin)> = Vec::new();
        let mut raw = vec![0u32; w * h];
        let mut last: Option<(i64, usize)> = None;
        for (i, &f) in focus.data.iter().enumerate() {
            let key = (f as f64 / fs).round() as i64;
            let id = match last {
                Some((k, id)) if k == key => id,
                _ => {
                    let id = seen.iter().position(|(k, _)| *k == key).unwrap_or_else(|| {
                        seen.push((
                            key,
                            Bin {
                                sum_f: 0.0,
                                n: 0,
                                bbox: (usize::MAX, usize::MAX, 0, 0),
                                tiles: vec![false; ntx * nty],
                            },
                        ));
                        seen.len() - 1
                    });
                    last = Some((key, id));
                    id
                }
            };
            raw[i] = id as u32;
            let b = &mut seen[id].1;
            let (x, y) = (i % w, i / w);
            b.sum_f += f as f64;
            b.n += 1;
            b.bbox = (
                b.bbox.0.min(x),
                b.bbox.1.min(y),
                b.bbox.2.max(x),
                b.bbox.3.max(y),
            );
            b.tiles[(y / TILE) * ntx + x / TILE] = true;
        }
        let mut order: Vec<usize> = (0..seen.len()).collect();
        order.sort_by_key(|&i| seen[i].0);
        let mut renumber = vec![0u32; seen.len()];
        for (new, &old) in order.iter().enumerate() {
            renumber[old] = new as u32;
        }
        let bins: Vec<u32> = raw.iter().map(|&id| renumber[id as usize]).collect();
        drop(raw);
        let mut slots: Vec<Option<Bin>> = seen.into_iter().map(|(_, b)| Some(b)).collect();
        let keys: Vec<Bin> = order
            .iter()
            .map(|&i| slots[i].take().expect("each bin once"))
            .collect();
        // Windows per bin.
        let mut bin_focus = Vec::new();
        let mut windows: Vec<Vec<Dest>> = Vec::new();
        for (bi, b) in keys.iter().enumerate() {
            let bin = bi as u32;
            bin_focus.push(b.sum_f / b.n as f64);
            let (x0, y0, x1, y1) = b.bbox;
            let (tx0, ty0, tx1, ty1) = (x0 / TILE, y0 / TILE, x1 / TILE, y1 / TILE);
            let occupied = b.tiles.iter().filter(|&&t| t).count();
            let span = (tx1 - tx0 + 1) * (ty1 - ty0 + 1);
            let mut ws = Vec::new();
            if 2 * occupied >= span {
                ws.push(Dest {
                    bin,
                    x0,
                    y0,
                    x1,
                    y1,
                });
            } else {
                for ty in ty0..=ty1 {
                    let mut tx = tx0;
                    while tx <= tx1 {
                        if !b.tiles[ty * ntx + tx] {
                            tx += 1;
                            continue;
                        }
                        let run0 = tx;
                        while tx <= tx1 && b.tiles[ty * ntx + tx] {
                            tx += 1;
                        }
                        ws.push(Dest {
                            bin,
                            x0: (run0 * TILE).max(x0),
                            y0: (ty * TILE).max(y0),
                            x1: (tx * TILE - 1).min(x1),
                            y1: ((ty + 1) * TILE - 1).min(y1),
                        });
                    }
                }
            }
            windows.push(ws);
        }
        // Depth layers (pixel indices ascending, so row ranges are slices).
        struct Layer {
            key: i64,
            pixels: Vec<u32>,
            sum_d: f64,
            bbox: (usize, usize, usize, usize),
        }
        let mut layers: BTreeMap<i64, Layer> = BTreeMap::new();
        for (i, &d) in self.work.depth_d.data.iter().enumerate() {
            let key = (d as f64 / ds).round() as i64;
            let l = layers.entry(key).or_insert_with(|| Layer {
                key,
                pixels: Vec::new(),
                sum_d: 0.0,
                bbox: (usize::MAX, usize::MAX, 0, 0),
            });
            let (x, y) = (i % w, i / w);
            l.pixels.push(i as u32);
            l.sum_d += d as f64;
            l.bbox = (
                l.bbox.0.min(x),
                l.bbox.1.min(y),
                l.bbox.2.max(x),
                l.bbox.3.max(y),
            );
        }
        // Per-bin offset of an in-focus kernel (the tilt), to bound a kernel's reach cheaply.
        let tilt_reach: Vec<f64> = bin_focus
            .iter()
            .map(|&f| {
                self.kernel
                    .kernel(0.0, self.ramp_for_focus(f), PupilPart::Full)
                    .reach() as f64
            })
            .collect();
        let bin_bbox: Vec<(usize, usize, usize, usize)> = keys.iter().map(|b| b.bbox).collect();
        let pairs: Vec<(&Layer, usize)> = layers
            .values()
            .flat_map(|l| (0..bin_focus.len()).map(move |b| (l, b)))
            .filter(|&(l, b)| {
                let depth = l.sum_d / l.pixels.len() as f64;
                let r = (self.kernel.blur_radius_px(depth - bin_focus[b]) + tilt_reach[b] + 3.0)
                    .ceil() as usize;
                let (bx0, by0, bx1, by1) = bin_bbox[b];
                let (lx0, ly0, lx1, ly1) = l.bbox;
                lx0 <= bx1 + r && bx0 <= lx1 + r && ly0 <= by1 + r && by0 <= ly1 + r
            })
            .collect();
        let made: Vec<Vec<(Group, Arc<Prepared>)>> = pairs
            .par_iter()
            .map(|&(l, b)| {
                let n = l.pixels.len() as f64;
                let depth = l.sum_d / n;
                let f_b = bin_focus[b];
                let mut k = self
                    .kernel
                    .kernel(depth - f_b, self.ramp_for_focus(f_b), part);
                if part != PupilPart::Full {
                    // A half-pupil view: occlusion is the fraction of *its* rays an occluder
                    // blocks, so the layer's alpha is blurred by the half kernel at unit sum;
                    // the view's half of the light is applied once at the end of `render_work`.
                    let sum: f32 = k.data.iter().sum();
                    if sum > 0.0 {
                        k.data.iter_mut().for_each(|v| *v /= sum);
                    }
                }
                let max_dx = k.min_dx + k.width as i64 - 1;
                let max_dy = k.min_dy + k.height as i64 - 1;
                let (min_dx, min_dy) = (k.min_dx, k.min_dy);
                let prep = Arc::new(self.prepare(k, depth - f_b));
                let mut out = Vec::new();
                for d in &windows[b] {
                    // Sources that can reach the window.
                    let sx0 = (d.x0 as i64 - max_dx).max(l.bbox.0 as i64);
                    let sx1 = (d.x1 as i64 - min_dx).min(l.bbox.2 as i64);
                    let sy0 = (d.y0 as i64 - max_dy).max(l.bbox.1 as i64);
                    let sy1 = (d.y1 as i64 - min_dy).min(l.bbox.3 as i64);
                    if sx0 > sx1 || sy0 > sy1 {
                        continue;
                    }
                    let i0 = l
                        .pixels
                        .partition_point(|&p| (p as usize) < sy0 as usize * w);
                    let i1 = l
                        .pixels
                        .partition_point(|&p| (p as usize) < (sy1 as usize + 1) * w);
                    let mut g = Group::new(l.key, *d);
                    for &p in &l.pixels[i0..i1] {
                        let x = (p as usize % w) as i64;
                        if x >= sx0 && x <= sx1 {
                            g.push(p as usize, w, depth, f_b);
                        }
                    }
                    if !g.pixels.is_empty() {
                        out.push((g, prep.clone()));
                    }
                }
                out
            })
            .collect();
        let (groups, kernels) = made.into_iter().flatten().unzip();
        (groups, kernels, bins)
    }

    /// A pair's kernel and, when its blur is large, its block-to-block kernel at 1/f
    /// resolution (shared by the pair's windows).
    fn prepare(&self, kernel: Kernel, defocus_d: f64) -> Prepared {
        let radius = self.kernel.blur_radius_px(defocus_d);
        let mut coarse = None;
        if let Some(r0) = self.config.multires_radius_px {
            if radius > r0 {
                let mut f = 1usize;
                while radius / (2 * f) as f64 > r0 / 2.0 && f < 64 {
                    f *= 2;
                }
                if f > 1 {
                    coarse = Some((f, block_kernel(&kernel, f)));
                }
            }
        }
        Prepared { kernel, coarse }
    }

    fn blur_group(&self, g: &Group, prep: &Prepared) -> Blurred {
        let (w, _) = self.work.texture.size();
        let n = g.pixels.len() as f64;
        let focus = g.sum_focus / n;
        let gain = self.gain(focus);
        let tex = &self.work.texture.data;
        if let Some((f, lk)) = &prep.coarse {
            return Blurred::Patch(self.blur_coarse(g, lk, *f));
        }
        let kernel = &prep.kernel;
        let pw = g.x1 - g.x0 + 1;
        let ph = g.y1 - g.y0 + 1;
        if !self.use_fft(g.pixels.len(), pw, ph, kernel) {
            return Blurred::Scatter(kernel.clone());
        }
        let mut a = vec![0.0f32; pw * ph];
        let mut b = vec![0.0f32; pw * ph];
        for &i in &g.pixels {
            let (x, y) = (i as usize % w, i as usize / w);
            let o = (y - g.y0) * pw + (x - g.x0);
            a[o] = tex[i as usize] * gain;
            b[o] = 1.0;
        }
        Blurred::Patch(
            self.fft
                .convolve(&a, &b, pw, ph, g.x0 as i64, g.y0 as i64, kernel),
        )
    }

    /// Direct scatter of sparse groups into the layer buffers, output rows in parallel bands.
    fn scatter_direct(
        &self,
        scatters: &[(&Group, Kernel)],
        bins: &[u32],
        cl: &mut [f32],
        al: &mut [f32],
    ) {
        if scatters.is_empty() {
            return;
        }
        let (w, h) = self.work.texture.size();
        let tex = &self.work.texture.data;
        const BAND: usize = 16;
        cl.par_chunks_mut(BAND * w)
            .zip(al.par_chunks_mut(BAND * w))
            .enumerate()
            .for_each(|(bi, (cb, ab))| {
                let r0 = (bi * BAND) as i64;
                let r1 = (r0 + (cb.len() / w) as i64).min(h as i64);
                for (g, k) in scatters {
                    let max_dy = k.min_dy + k.height as i64 - 1;
                    // Source rows whose footprint meets [r0, r1).
                    let s0 = (r0 - max_dy).max(0) as usize;
                    let s1 = (r1 - k.min_dy).clamp(0, h as i64) as usize;
                    if s0 >= s1 {
                        continue;
                    }
                    let gain = self.gain(g.sum_focus / g.pixels.len() as f64);
                    let i0 = g.pixels.partition_point(|&p| (p as usize) < s0 * w);
                    let i1 = g.pixels.partition_point(|&p| (p as usize) < s1 * w);
                    for &p in &g.pixels[i0..i1] {
                        let (x, y) = ((p as usize % w) as i64, (p as usize / w) as i64);
                        let t = tex[p as usize] * gain;
                        let d = &g.dest;
                        for j in 0..k.height {
                            let ty = y + k.min_dy + j as i64;
                            if ty < r0 || ty >= r1 || ty < d.y0 as i64 || ty > d.y1 as i64 {
                                continue;
                            }
                            let tx0 = x + k.min_dx;
                            let i_lo = (d.x0 as i64 - tx0).max(0) as usize;
                            let i_hi =
                                ((d.x1 as i64 + 1 - tx0).min(k.width as i64)).max(0) as usize;
                            if i_lo >= i_hi {
                                continue;
                            }
                            let krow = &k.data[j * k.width + i_lo..j * k.width + i_hi];
                            let o = (ty - r0) as usize * w + (tx0 + i_lo as i64) as usize;
                            let n = i_hi - i_lo;
                            let go = ty as usize * w + (tx0 + i_lo as i64) as usize;
                            for (((c, a), &kv), &b) in cb[o..o + n]
                                .iter_mut()
                                .zip(ab[o..o + n].iter_mut())
                                .zip(krow)
                                .zip(&bins[go..go + n])
                            {
                                if b == d.bin {
                                    *c += t * kv;
                                    *a += kv;
                                }
                            }
                        }
                    }
                }
            });
    }

    /// Brightness factor of a group under focus `focus_d` (throughput, when applied).
    fn gain(&self, focus_d: f64) -> f32 {
        if self.config.apply_throughput {
            self.kernel.throughput(self.ramp_for_focus(focus_d)) as f32
        } else {
            1.0
        }
    }

    /// Whether an FFT beats a direct sum over `nonzero` source pixels.
    fn use_fft(&self, nonzero: usize, pw: usize, ph: usize, k: &Kernel) -> bool {
        let direct_cost = nonzero as f64 * (k.width * k.height) as f64;
        let nx = crate::conv::fft_size(pw + k.width - 1) as f64;
        let ny = crate::conv::fft_size(ph + k.height - 1) as f64;
        let fft_cost = 6.0 * nx * ny * (nx * ny).log2().max(1.0);
        direct_cost >= fft_cost
    }

    #[allow(clippy::too_many_arguments)]
    fn blur_patch(
        &self,
        a: &[f32],
        b: &[f32],
        pw: usize,
        ph: usize,
        x0: i64,
        y0: i64,
        k: &Kernel,
        nonzero: usize,
    ) -> Patch {
        if !self.use_fft(nonzero, pw, ph, k) {
            convolve_direct(a, b, pw, ph, x0, y0, k)
        } else {
            self.fft.convolve(a, b, pw, ph, x0, y0, k)
        }
    }

    /// Blur at 1/f resolution (f a power of two): block means, the block-to-block kernel `lk`
    /// ([`block_kernel`]), bilinear up.
    fn blur_coarse(&self, g: &Group, lk: &Kernel, f: usize) -> Patch {
        let (w, _) = self.work.texture.size();
        let tex = &self.work.texture.data;
        let gain = {
            let n = g.pixels.len() as f64;
            self.gain(g.sum_focus / n)
        };
        let fi = f as i64;
        let (x0, y0) = (g.x0 as i64, g.y0 as i64);
        let bx0 = x0.div_euclid(fi);
        let by0 = y0.div_euclid(fi);
        let bx1 = (g.x1 as i64).div_euclid(fi);
        let by1 = (g.y1 as i64).div_euclid(fi);
        let lw = (bx1 - bx0 + 1) as usize;
        let lh = (by1 - by0 + 1) as usize;
        let mut la = vec![0.0f32; lw * lh];
        let mut lb = vec![0.0f32; lw * lh];
        let inv = 1.0 / (f * f) as f32;
        let mut nonzero = 0usize;
        for &i in &g.pixels {
            let (x, y) = ((i as usize % w) as i64, (i as usize / w) as i64);
            let o = (y.div_euclid(fi) - by0) as usize * lw + (x.div_euclid(fi) - bx0) as usize;
            la[o] += tex[i as usize] * gain * inv;
            lb[o] += inv;
        }
        for v in &lb {
            if *v > 0.0 {
                nonzero += 1;
            }
        }
        let low = self.blur_patch(&la, &lb, lw, lh, bx0, by0, lk, nonzero);
        upsample_bilinear(&low, f)
    }
}

/// A (layer, bin) pair's kernels, shared by its windows.
struct Prepared {
    kernel: Kernel,
    /// Reduction factor and block-to-block kernel, for large blurs.
    coarse: Option<(usize, Kernel)>,
}

/// Block-to-block kernel at 1/f resolution: the light a block of `f x f` source pixels (each
/// carrying its block mean) sends to each target block, averaged over the source position `t`
/// in its block. A fine offset `d` moves `t + d` into block `floor(d / f)` for `f - d mod f`
/// of the `f` phases and into the next block for the rest, per axis: each tap feeds at most
/// four blocks, O(kernel area).
fn block_kernel(k: &Kernel, f: usize) -> Kernel {
    let fi = f as i64;
    let kmin_x = k.min_dx.div_euclid(fi);
    let kmin_y = k.min_dy.div_euclid(fi);
    let kmax_x = (k.min_dx + k.width as i64 - 1 + fi - 1).div_euclid(fi);
    let kmax_y = (k.min_dy + k.height as i64 - 1 + fi - 1).div_euclid(fi);
    let kw = (kmax_x - kmin_x + 1) as usize;
    let kh = (kmax_y - kmin_y + 1) as usize;
    let mut kd = vec![0.0f32; kw * kh];
    let inv = 1.0 / (f * f) as f32;
    for j in 0..k.height {
        let dy = k.min_dy + j as i64;
        let by = (dy.div_euclid(fi) - kmin_y) as usize;
        let ry = dy.rem_euclid(fi);
        let wy = [(fi - ry) as f32, ry as f32];
        for i in 0..k.width {
            let v = k.data[j * k.width + i];
            if v == 0.0 {
                continue;
            }
            let dx = k.min_dx + i as i64;
            let bx = (dx.div_euclid(fi) - kmin_x) as usize;
            let rx = dx.rem_euclid(fi);
            let wx = [(fi - rx) as f32, rx as f32];
            let vv = v * inv;
            for (a, &wa) in wy.iter().enumerate() {
                if wa == 0.0 {
                    continue;
                }
                let row = (by + a) * kw + bx;
                for (b, &wb) in wx.iter().enumerate() {
                    if wb != 0.0 {
                        kd[row + b] += vv * wa * wb;
                    }
                }
            }
        }
    }
    Kernel {
        width: kw,
        height: kh,
        min_dx: kmin_x,
        min_dy: kmin_y,
        data: kd,
    }
}

/// Bilinear upsampling of a block-mean patch by `f`; block `Q` is sampled at full-resolution
/// position `Q f + (f - 1) / 2`, zero outside. Separable: columns first, then rows.
fn upsample_bilinear(low: &Patch, f: usize) -> Patch {
    let fi = f as i64;
    let (lw, lh) = (low.width, low.height);
    let w = lw * f;
    let h = lh * f;
    let half = (f as f64 - 1.0) / 2.0;
    // Taps along one axis: (index0, weight0, weight1) with index0 in -1..n-1.
    let taps = |n_out: usize| -> Vec<(i64, f32, f32)> {
        (0..n_out)
            .map(|o| {
                let l = (o as f64 - half) / f as f64;
                let i0 = l.floor() as i64;
                let fr = (l - i0 as f64) as f32;
                (i0, 1.0 - fr, fr)
            })
            .collect()
    };
    let tx = taps(w);
    let ty = taps(h);
    let up_x = |ch: &[f32]| -> Vec<f32> {
        let mut out = vec![0.0f32; lh * w];
        out.par_chunks_mut(w).enumerate().for_each(|(r, row)| {
            let src = &ch[r * lw..(r + 1) * lw];
            for (o, &(i0, w0, w1)) in row.iter_mut().zip(&tx) {
                let a = if i0 >= 0 { src[i0 as usize] } else { 0.0 };
                let b = if i0 + 1 < lw as i64 {
                    src[(i0 + 1) as usize]
                } else {
                    0.0
                };
                *o = w0 * a + w1 * b;
            }
        });
        out
    };
    let up_y = |mid: &[f32]| -> Vec<f32> {
        let mut out = vec![0.0f32; h * w];
        out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let (i0, w0, w1) = ty[y];
            if i0 >= 0 {
                let s = &mid[i0 as usize * w..(i0 as usize + 1) * w];
                row.iter_mut().zip(s).for_each(|(o, &v)| *o = w0 * v);
            }
            if i0 + 1 < lh as i64 {
                let s = &mid[(i0 + 1) as usize * w..(i0 + 2) as usize * w];
                row.iter_mut().zip(s).for_each(|(o, &v)| *o += w1 * v);
            }
        });
        out
    };
    let a = up_y(&up_x(&low.a));
    let b = up_y(&up_x(&low.b));
    Patch {
        x0: low.x0 * fi,
        y0: low.y0 * fi,
        width: w,
        height: h,
        a,
        b,
    }
}

enum Blurred {
    /// A convolved patch to add to the layer.
    Patch(Patch),
    /// Scatter the group's pixels directly with this kernel.
    Scatter(Kernel),
}

/// Side of the tiles that cover a sparse destination bin, pixels.
const TILE: usize = 64;

/// Where a group's blurred light is kept: pixels of destination bin `bin` inside the window
/// `x0..=x1, y0..=y1` (working-image pixels).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Dest {
    bin: u32,
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

struct Group {
    layer: i64,
    dest: Dest,
    pixels: Vec<u32>,
    sum_depth: f64,
    sum_focus: f64,
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

impl Group {
    fn new(layer: i64, dest: Dest) -> Self {
        Self {
            layer,
            dest,
            pixels: Vec::new(),
            sum_depth: 0.0,
            sum_focus: 0.0,
            x0: usize::MAX,
            y0: usize::MAX,
            x1: 0,
            y1: 0,
        }
    }
    fn push(&mut self, i: usize, w: usize, d: f64, f: f64) {
        let (x, y) = (i % w, i / w);
        self.pixels.push(i as u32);
        self.sum_depth += d;
        self.sum_focus += f;
        self.x0 = self.x0.min(x);
        self.y0 = self.y0.min(y);
        self.x1 = self.x1.max(x);
        self.y1 = self.y1.max(y);
    }
}

/// Apply detector noise and quantisation in place; `stream` separates captures and views.
pub fn apply_noise(img: &mut GreyImage, noise: &NoiseModel, seed: u64, stream: u64) {
    let w = img.width;
    let full = noise.full_well_e;
    let max_dn = ((1u64 << noise.bits) - 1) as f64;
    let read = Normal::new(0.0, noise.read_noise_e.max(0.0)).expect("read noise");
    let read_var = noise.read_noise_e.powi(2);
    img.data.par_chunks_mut(w).enumerate().for_each(|(row, r)| {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(
            seed ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ ((row as u64) << 1),
        );
        let unit = Normal::new(0.0, 1.0).expect("unit normal");
        for v in r.iter_mut() {
            let lambda = (*v as f64).max(0.0) * full;
            let e = if lambda < 50.0 {
                let shot = if lambda <= 0.0 {
                    0.0
                } else {
                    Poisson::new(lambda).expect("poisson").sample(&mut rng)
                };
                shot + read.sample(&mut rng)
            } else {
                // Normal approximation of the shot noise plus the read noise: one draw.
                lambda + (lambda + read_var).sqrt() * unit.sample(&mut rng)
            };
            let dn = (e / full * max_dn).round().clamp(0.0, max_dn);
            *v = (dn / max_dn) as f32;
        }
    });
}

impl<K: BlurKernel> Camera for SimulatedCamera<K> {
    fn size(&self) -> (usize, usize) {
        self.scene.texture.size()
    }

    fn working_range_d(&self) -> (f64, f64) {
        self.config.working_range_d
    }

    fn capture(&mut self, focus_map_d: &GreyImage) -> Result<Capture> {
        let index = self.captures as u64;
        let seed = self.config.seed;
        let cap = if self.config.dual_pixel {
            let mut left = self.render(focus_map_d, PupilPart::Left)?;
            let mut right = self.render(focus_map_d, PupilPart::Right)?;
            if let Some(n) = &self.config.noise {
                let half = NoiseModel {
                    full_well_e: n.full_well_e * 0.5,
                    ..*n
                };
                // Views hold half the light each; scale to the half well, noise, scale back.
                for (img, s) in [(&mut left, 1u64), (&mut right, 2u64)] {
                    img.data.iter_mut().for_each(|v| *v *= 2.0);
                    apply_noise(img, &half, seed, index * 4 + s);
                    img.data.iter_mut().for_each(|v| *v *= 0.5);
                }
            }
            let image = GreyImage {
                width: left.width,
                height: left.height,
                data: left
                    .data
                    .iter()
                    .zip(&right.data)
                    .map(|(l, r)| l + r)
                    .collect(),
            };
            Capture {
                image,
                left: Some(left),
                right: Some(right),
                realised_focus_d: None,
            }
        } else {
            let mut image = self.render(focus_map_d, PupilPart::Full)?;
            if let Some(n) = &self.config.noise {
                apply_noise(&mut image, n, seed, index * 4);
            }
            Capture {
                image,
                left: None,
                right: None,
                realised_focus_d: None,
            }
        };
        self.captures += 1;
        Ok(cap)
    }

    fn captures(&self) -> usize {
        self.captures
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometric_kernel::GeometricKernel;
    use rand::{Rng, SeedableRng};
    use svaf_model::OpticsConfig;

    fn calib() -> Calibration {
        Calibration::nominal(OpticsConfig::prototype(), 2.0)
    }

    fn cam(scene: Scene, multires: Option<f64>) -> SimulatedCamera<GeometricKernel> {
        let cfg = SimConfig {
            noise: None,
            multires_radius_px: multires,
            border: Border::Black,
            normalize_coverage: false,
            ..SimConfig::default()
        };
        SimulatedCamera::new(
            scene,
            GeometricKernel::new(OpticsConfig::prototype()),
            &calib(),
            cfg,
        )
        .unwrap()
    }

    fn random_texture(w: usize, h: usize, seed: u64) -> GreyImage {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        GreyImage::from_fn(w, h, |_, _| rng.gen::<f32>())
    }

    #[test]
    fn point_scene_reproduces_the_kernel() {
        let (w, h) = (64, 64);
        let mut tex = GreyImage::filled(w, h, 0.0);
        *tex.get_mut(30, 33) = 1.0;
        let scene = Scene::new(tex, GreyImage::filled(w, h, 2.5)).unwrap();
        let c = cam(scene, None);
        let focus = GreyImage::filled(w, h, 1.4);
        let img = c.render(&focus, PupilPart::Full).unwrap();
        let k = c
            .kernel
            .kernel(2.5 - 1.4, c.ramp_for_focus(1.4), PupilPart::Full);
        assert!(
            k.width > 20,
            "kernel should be a large blur, got width {}",
            k.width
        );
        let mut err = 0.0f32;
        for y in 0..h {
            for x in 0..w {
                let want = k.at(x as i64 - 30, y as i64 - 33);
                err = err.max((img.get(x, y) - want).abs());
            }
        }
        assert!(err < 1e-5, "max error {err}");
    }

    /// Plain gather convolution with zero boundary, the obviously-correct twin.
    fn naive_convolution(tex: &GreyImage, k: &Kernel) -> GreyImage {
        GreyImage::from_fn(tex.width, tex.height, |qx, qy| {
            let mut s = 0.0f64;
            for py in 0..tex.height {
                for px in 0..tex.width {
                    let kv = k.at(qx as i64 - px as i64, qy as i64 - py as i64);
                    s += kv as f64 * tex.get(px, py) as f64;
                }
            }
            s as f32
        })
    }

    #[test]
    fn flat_scene_equals_plain_convolution() {
        let (w, h) = (48, 40);
        let tex = random_texture(w, h, 3);
        let scene = Scene::new(tex.clone(), GreyImage::filled(w, h, 3.0)).unwrap();
        let c = cam(scene, None);
        let focus = GreyImage::filled(w, h, 2.6);
        let img = c.render(&focus, PupilPart::Full).unwrap();
        let k = c.kernel.kernel(0.4, c.ramp_for_focus(2.6), PupilPart::Full);
        let want = naive_convolution(&tex, &k);
        let err = img
            .data
            .iter()
            .zip(&want.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 1e-4, "max error {err}");
    }

    #[test]
    fn coarse_blur_is_close_to_full_resolution() {
        let (w, h) = (96, 96);
        let tex = random_texture(w, h, 4);
        let scene = Scene::new(tex, GreyImage::filled(w, h, 3.5)).unwrap();
        let focus = GreyImage::filled(w, h, 2.0);
        let full = cam(scene.clone(), None)
            .render(&focus, PupilPart::Full)
            .unwrap();
        let coarse = cam(scene, Some(12.0))
            .render(&focus, PupilPart::Full)
            .unwrap();
        let rms = (full
            .data
            .iter()
            .zip(&coarse.data)
            .map(|(a, b)| ((a - b) as f64).powi(2))
            .sum::<f64>()
            / (w * h) as f64)
            .sqrt();
        let mean = full.mean();
        assert!(rms < 0.01 * mean, "rms {rms} vs mean {mean}");
    }

    #[test]
    fn in_focus_pixels_stay_sharp_next_to_defocused_ones() {
        // Gather physics (docs/physics.md#the-optical-layout): a pixel's focus blurs all light
        // arriving there. The
        // far side, focused at 1 D, is sharp beyond the reach of the near side's 0.5 D blur; the
        // defocused near object's light bleeds over the background within that reach (as in a
        // real lens); the near side, focused at 1.5 D and opaque, is sharp up to the edge.
        let (w, h) = (112, 48);
        let tex = random_texture(w, h, 5);
        let edge = 56;
        let (d_far, d_near) = (1.0f32, 1.5f32);
        let depth = GreyImage::from_fn(w, h, |x, _| if x < edge { d_far } else { d_near });
        let scene = Scene::new(tex.clone(), depth.clone()).unwrap();
        let c = cam(scene, Some(12.0));
        // Spatially varying focus: every pixel at its own depth.
        let img = c.render(&depth, PupilPart::Full).unwrap();
        // References: the whole scene at one depth, focused there.
        let reference = |d: f32| {
            cam(
                Scene::new(tex.clone(), GreyImage::filled(w, h, d)).unwrap(),
                None,
            )
            .render(&GreyImage::filled(w, h, d), PupilPart::Full)
            .unwrap()
        };
        let (near, far) = (reference(d_near), reference(d_far));
        let reach = c
            .kernel
            .kernel(
                (d_near - d_far) as f64,
                c.ramp_for_focus(d_far as f64),
                PupilPart::Full,
            )
            .reach();
        assert!(reach > 8 && reach + 12 < edge, "reach {reach}");
        let (mut err, mut bleed, mut nb) = (0.0f32, 0.0f64, 0usize);
        for y in 4..h - 4 {
            for x in 0..w {
                if x + reach + 1 < edge {
                    err = err.max((img.get(x, y) - far.get(x, y)).abs());
                } else if x > edge + 3 {
                    err = err.max((img.get(x, y) - near.get(x, y)).abs());
                } else if x + 2 < edge && x + reach / 2 >= edge {
                    bleed += (img.get(x, y) - far.get(x, y)).abs() as f64;
                    nb += 1;
                }
            }
        }
        assert!(err < 1e-4, "max error {err}");
        assert!(
            bleed / nb as f64 > 1e-3,
            "no bleeding: {}",
            bleed / nb as f64
        );
        // And those references are sharp: a delta up to the tilt, variance near the texture's.
        let var = |im: &GreyImage| {
            let m = im.mean();
            im.data.iter().map(|&v| (v as f64 - m).powi(2)).sum::<f64>() / im.data.len() as f64
        };
        let inner = |im: &GreyImage| im.crop(4, 8, edge - reach - 6, h - 16);
        assert!(
            var(&inner(&img)) > 0.45 * var(&inner(&tex)),
            "{} vs {} reach {reach}",
            var(&inner(&img)),
            var(&inner(&tex))
        );
        // Focusing everything at 1 D blurs the near half.
        let blurred = c
            .render(&GreyImage::filled(w, h, d_far), PupilPart::Full)
            .unwrap();
        let right = |im: &GreyImage| im.crop(edge + 8, 8, w - edge - 12, h - 16);
        assert!(var(&right(&blurred)) < 0.1 * var(&right(&tex)));
    }

    /// The block-to-block kernel by brute force over every source phase (the slow twin).
    fn block_kernel_naive(k: &Kernel, f: usize) -> Kernel {
        let fi = f as i64;
        let mut out = block_kernel(k, f);
        out.data.iter_mut().for_each(|v| *v = 0.0);
        let inv = 1.0 / (f * f) as f32;
        for j in 0..k.height {
            for i in 0..k.width {
                let (dx, dy) = (k.min_dx + i as i64, k.min_dy + j as i64);
                let v = k.data[j * k.width + i] * inv;
                for ty in 0..fi {
                    for tx in 0..fi {
                        let by = (ty + dy).div_euclid(fi) - out.min_dy;
                        let bx = (tx + dx).div_euclid(fi) - out.min_dx;
                        out.data[by as usize * out.width + bx as usize] += v;
                    }
                }
            }
        }
        out
    }

    #[test]
    fn block_kernel_matches_brute_force() {
        let c = cam(
            Scene::new(random_texture(8, 8, 1), GreyImage::filled(8, 8, 2.0)).unwrap(),
            None,
        );
        for &(defocus, ramp, f) in &[(1.3, 0.1, 4usize), (-0.8, -0.2, 2), (2.5, 0.0, 8)] {
            for part in [PupilPart::Full, PupilPart::Left] {
                let k = c.kernel.kernel(defocus, ramp, part);
                let (a, b) = (block_kernel(&k, f), block_kernel_naive(&k, f));
                assert_eq!(
                    (a.width, a.height, a.min_dx, a.min_dy),
                    (b.width, b.height, b.min_dx, b.min_dy)
                );
                let err = a
                    .data
                    .iter()
                    .zip(&b.data)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0f32, f32::max);
                assert!(err < 1e-7, "{defocus} {ramp} {f}: {err}");
                assert!((a.sum() - k.sum()).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn piecewise_focus_on_a_plane_has_no_seams() {
        // The scatter model (focus taken at the source) left a dark or doubled column in each
        // dual-pixel view wherever the focus changed: the half kernels of the two sides move
        // their light in opposite directions. Gathering at the destination leaves every pixel
        // equal to the uniform-focus render of its own focus.
        let (w, h) = (96, 40);
        let tex = random_texture(w, h, 8);
        let scene = Scene::new(tex, GreyImage::filled(w, h, 1.3)).unwrap();
        let c = cam(scene, None);
        let stripes = GreyImage::from_fn(w, h, |x, _| if (x / 24) % 2 == 0 { 1.35 } else { 1.25 });
        for part in [PupilPart::Full, PupilPart::Left, PupilPart::Right] {
            let img = c.render(&stripes, part).unwrap();
            let a = c.render(&GreyImage::filled(w, h, 1.35), part).unwrap();
            let b = c.render(&GreyImage::filled(w, h, 1.25), part).unwrap();
            let mut err = 0.0f32;
            for y in 0..h {
                for x in 0..w {
                    let want = if (x / 24) % 2 == 0 {
                        a.get(x, y)
                    } else {
                        b.get(x, y)
                    };
                    err = err.max((img.get(x, y) - want).abs());
                }
            }
            assert!(err < 1e-5, "{part:?}: max error {err}");
        }
    }

    #[test]
    fn reflect_border_keeps_a_flat_scene_flat() {
        let (w, h) = (40, 30);
        let scene = Scene::new(GreyImage::filled(w, h, 0.5), GreyImage::filled(w, h, 3.0)).unwrap();
        let cfg = SimConfig {
            noise: None,
            ..SimConfig::default()
        };
        let k = GeometricKernel::new(OpticsConfig::prototype());
        let c = SimulatedCamera::new(scene.clone(), k, &calib(), cfg).unwrap();
        let img = c
            .render(&GreyImage::filled(w, h, 2.5), PupilPart::Full)
            .unwrap();
        let err = img
            .data
            .iter()
            .map(|v| (v - 0.5).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 1e-3, "reflect border: {err}");
        // With a black border (and no normalisation) the corners darken.
        let c = cam(scene, None);
        let img = c
            .render(&GreyImage::filled(w, h, 2.5), PupilPart::Full)
            .unwrap();
        assert!(img.get(0, 0) < 0.4);
    }

    #[test]
    fn throughput_dims_extreme_ramps_when_applied() {
        let (w, h) = (48, 32);
        let scene = Scene::new(GreyImage::filled(w, h, 0.5), GreyImage::filled(w, h, 3.0)).unwrap();
        let k = GeometricKernel::new(OpticsConfig::prototype());
        let cfg = SimConfig {
            noise: None,
            apply_throughput: true,
            ..SimConfig::default()
        };
        let c = SimulatedCamera::new(scene, k, &calib(), cfg).unwrap();
        for f in [2.0, 3.5, 0.5] {
            let img = c
                .render(&GreyImage::filled(w, h, f), PupilPart::Full)
                .unwrap();
            let want = 0.5 * k.throughput(c.ramp_for_focus(f as f64));
            let got = img.crop(8, 8, 32, 16).mean();
            assert!((got - want).abs() < 1e-3, "focus {f}: {got} vs {want}");
        }
        assert!(k.throughput(c.ramp_for_focus(3.5)) < 0.95);
    }

    #[test]
    fn dual_pixel_views_sum_to_the_full_image_and_split_with_defocus() {
        let (w, h) = (40, 40);
        let mut tex = GreyImage::filled(w, h, 0.0);
        *tex.get_mut(20, 20) = 1.0;
        let c = cam(Scene::new(tex, GreyImage::filled(w, h, 2.3)).unwrap(), None);
        let focus = GreyImage::filled(w, h, 2.0);
        let full = c.render(&focus, PupilPart::Full).unwrap();
        let l = c.render(&focus, PupilPart::Left).unwrap();
        let r = c.render(&focus, PupilPart::Right).unwrap();
        let err = full
            .data
            .iter()
            .zip(l.data.iter().zip(&r.data))
            .map(|(f, (a, b))| (f - a - b).abs())
            .fold(0.0f32, f32::max);
        assert!(err < 1e-5, "{err}");
        let cx = |im: &GreyImage| {
            let (mut s, mut n) = (0.0, 0.0);
            for y in 0..h {
                for x in 0..w {
                    s += x as f64 * im.get(x, y) as f64;
                    n += im.get(x, y) as f64;
                }
            }
            s / n
        };
        assert!(cx(&l) < 19.0 && cx(&r) > 21.0, "{} {}", cx(&l), cx(&r));
    }

    #[test]
    fn dual_pixel_views_hold_half_the_light_with_coverage_normalisation() {
        // The default configuration (coverage normalisation, mirrored border) on a textured
        // two-depth scene: each view holds half of the image, the views sum to the full-pupil
        // image, and an occluder hides the background in each view as in the full image.
        let (w, h) = (48, 48);
        let mut tex = GreyImage::filled(w, h, 0.0);
        let mut depth = GreyImage::filled(w, h, 1.5);
        for y in 0..h {
            for x in 0..w {
                *tex.get_mut(x, y) = 0.3 + 0.2 * (((x * 7 + y * 3) % 11) as f32 / 11.0);
                if x >= 24 {
                    *depth.get_mut(x, y) = 2.8;
                }
            }
        }
        let scene = Scene::new(tex, depth).unwrap();
        let c = SimulatedCamera::new(
            scene,
            GeometricKernel::new(OpticsConfig::prototype()),
            &calib(),
            SimConfig {
                noise: None,
                ..SimConfig::default()
            },
        )
        .unwrap();
        let focus = GreyImage::filled(w, h, 2.0);
        let full = c.render(&focus, PupilPart::Full).unwrap();
        let l = c.render(&focus, PupilPart::Left).unwrap();
        let r = c.render(&focus, PupilPart::Right).unwrap();
        let mean =
            |im: &GreyImage| im.data.iter().map(|v| *v as f64).sum::<f64>() / im.data.len() as f64;
        assert!(
            (mean(&l) / mean(&full) - 0.5).abs() < 0.02,
            "{} vs {}",
            mean(&l),
            mean(&full)
        );
        assert!(
            (mean(&r) / mean(&full) - 0.5).abs() < 0.02,
            "{} vs {}",
            mean(&r),
            mean(&full)
        );
        let worst = full
            .data
            .iter()
            .zip(l.data.iter().zip(&r.data))
            .map(|(f, (a, b))| ((f - a - b) / f).abs())
            .fold(0.0f32, f32::max);
        assert!(worst < 0.05, "views sum to the full image within {worst}");
    }

    #[test]
    fn noise_has_the_expected_statistics_and_quantisation() {
        let mut img = GreyImage::filled(200, 100, 0.5);
        let n = NoiseModel::default();
        apply_noise(&mut img, &n, 9, 0);
        let m = img.mean();
        let sd = (img
            .data
            .iter()
            .map(|&v| (v as f64 - m).powi(2))
            .sum::<f64>()
            / img.data.len() as f64)
            .sqrt();
        let want = (0.5 * n.full_well_e + n.read_noise_e.powi(2)).sqrt() / n.full_well_e;
        assert!((m - 0.5).abs() < 1e-3, "mean {m}");
        // Quantisation (step 1/1023) adds step^2/12 of variance.
        let q = 1.0 / 1023.0;
        let want = (want * want + q * q / 12.0).sqrt();
        assert!((sd / want - 1.0).abs() < 0.05, "sd {sd} vs {want}");
        for &v in &img.data {
            let dn = v as f64 * 1023.0;
            assert!((dn - dn.round()).abs() < 1e-3);
        }
    }

    #[test]
    fn bad_input_is_rejected() {
        let e = Scene::new(GreyImage::filled(4, 4, 0.0), GreyImage::filled(4, 5, 1.0)).unwrap_err();
        assert!(matches!(e, AfError::SizeMismatch { .. }), "{e}");
        let s = Scene::new(GreyImage::filled(4, 4, 0.0), GreyImage::filled(4, 4, 4.5)).unwrap();
        let e = SimulatedCamera::new(
            s,
            GeometricKernel::new(OpticsConfig::prototype()),
            &calib(),
            SimConfig::default(),
        )
        .unwrap_err();
        assert!(matches!(e, AfError::OutOfRange { .. }), "{e}");
        let mut c = cam(
            Scene::new(GreyImage::filled(4, 4, 0.0), GreyImage::filled(4, 4, 1.0)).unwrap(),
            None,
        );
        assert!(c.capture(&GreyImage::filled(5, 4, 1.0)).is_err());
        assert!(c.capture(&GreyImage::filled(4, 4, 9.0)).is_err());
        assert_eq!(c.captures(), 0);
        c.capture(&GreyImage::filled(4, 4, 1.0)).unwrap();
        assert_eq!(c.captures(), 1);
    }
}
