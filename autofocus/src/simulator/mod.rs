//! Simulated Split-Lohmann camera: a scene (texture + dioptre map) seen through per-pixel focus.
//!
//! # Model
//! * The SLM is conjugate to the sensor (`docs/physics.md#the-optical-layout`): light arriving
//!   at sensor pixel `q`
//!   crossed the SLM where it sets `q`'s focus `F(q)`. So the focus is taken at the
//!   **destination**: a scene pixel at depth `D` reaches `q` through the
//!   [`crate::kernel::BlurKernel`] for defocus `D - F(q)` and the ramp
//!   `nu_px = (F(q) - focus_offset_d) / focus_gain_d_per_cpx`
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
//!
//! # Files
//! | file | holds |
//! | --- | --- |
//! | `scene.rs` | [`Scene`]: texture and depth, loading, range check |
//! | `config.rs` | [`SimConfig`], [`Border`] |
//! | `noise.rs` | [`NoiseModel`], [`apply_noise`] |
//! | `camera.rs` | [`SimulatedCamera`]: construction, focus-map checks, the [`crate::Camera`] implementation |
//! | `groups.rs` | focus bins, their windows, depth layers, and the (layer, bin, window) groups |
//! | `render.rs` | the layered render: blurring groups (scatter or FFT) and compositing |
//! | `coarse.rs` | blurs at reduced resolution (block kernel, bilinear upsampling) |

mod camera;
mod coarse;
mod config;
mod groups;
mod noise;
mod render;
mod scene;
#[cfg(test)]
mod tests;

pub use camera::SimulatedCamera;
pub use config::{Border, SimConfig};
pub use noise::{apply_noise, NoiseModel};
pub use scene::Scene;
