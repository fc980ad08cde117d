//! # svaf-autofocus: simulated camera and spatially-varying autofocus
//!
//! The Split-Lohmann camera can focus every pixel at its own depth (`docs/physics.md`). This
//! crate holds
//! what the autofocus loops need around that:
//!
//! * [`camera`]: the [`Camera`] trait (focus map in, capture out, captures counted);
//!   [`simulator`] renders a scene through per-pixel PSFs ([`kernel`], [`geometric_kernel`]) with
//!   layered occlusion and detector noise; [`replay`] plays back a folder of captures.
//! * [`superpixel`]: SLIC superpixels ([`superpixel::slic::Slic`]) and boundary recall.
//! * [`focus`]: contrast measures per region ([`focus::Tenengrad`], ...), chosen by name.
//! * [`cdaf`]: the paper's spatially-varying contrast search (3 captures per iteration, or 2 with
//!   the centre capture reused), with depth, confidence and all-in-focus outputs.
//! * Phase detection: [`dual_pixel`] renders the two half-pupil views; [`disparity`] estimates a
//!   signed disparity with a confidence per region ([`disparity::Pyramid`], with the exhaustive
//!   [`disparity::BruteForce`] as its twin); [`regions`] cuts the capture into SLIC superpixels
//!   merged by brightness and disparity; [`pdaf`] runs the single-shot loop (capture, regions,
//!   disparity, focus update through the calibrated disparity gain, SLM pattern) with
//!   [`pdaf::run`] on one scene, [`pdaf::track`] over frames of a moving one (optionally leading
//!   the focus by a motion prediction; [`pdaf::track_with_latency`] with the pipeline's
//!   delay), and [`pdaf::PdafLoop::update`] as the real-time step;
//!   [`replay_dual_pixel`] plays back recorded pairs, and [`sequence`] reads a moving scene as
//!   a folder of frames.
//! * [`scenes`] (synthetic test scenes) and [`metrics`] (PSNR, SSIM, RMSE).
//!
//! Conventions: SI units (metres, dioptres), `(x, y) = (col, row)`, images row-major `f32`.
//!
//! ```
//! use svaf_autofocus::{cdaf, scenes, simulator, Camera};
//! use svaf_autofocus::geometric_kernel::GeometricKernel;
//! use svaf_calib::calibration::Calibration;
//! use svaf_model::OpticsConfig;
//!
//! let scene = scenes::step_edge(48, 32, 1.0, 3.0, 7);
//! let calib = Calibration::nominal(OpticsConfig::prototype(), 2.0);
//! let kernel = GeometricKernel::new(OpticsConfig::prototype());
//! let mut cam =
//!     simulator::SimulatedCamera::new(scene, kernel, &calib, Default::default()).unwrap();
//! let params = cdaf::CdafParams { iterations: 2, n_segments: 12, ..Default::default() };
//! let out = cdaf::run(&mut cam, &params).unwrap();
//! assert_eq!(out.captures, cam.captures());
//! assert_eq!(out.depth_d.size(), (48, 32));
//! ```
//!
//! The phase-detection loop on a dual-pixel camera, two captures of a plane at 2.6 D from a
//! start at 2 D:
//!
//! ```
//! use svaf_autofocus::{pdaf, scenes};
//! use svaf_autofocus::dual_pixel::DualPixelCamera;
//! use svaf_autofocus::geometric_kernel::GeometricKernel;
//! use svaf_autofocus::simulator::SimConfig;
//! use svaf_calib::calibration::Calibration;
//! use svaf_model::OpticsConfig;
//!
//! let optics = OpticsConfig::prototype();
//! let calib = Calibration::nominal(optics, 2.0);
//! let scene = scenes::tilted_plane(96, 64, 2.6, 2.6, 3);
//! let config = SimConfig { dual_pixel: true, ..Default::default() };
//! let mut cam = DualPixelCamera::new(scene, GeometricKernel::new(optics), &calib, config).unwrap();
//! let gain = pdaf::DisparityGain::from_calibration(&calib).unwrap();
//! let mut params = pdaf::PdafParams { max_captures: 2, start_focus_d: Some(2.0), ..Default::default() };
//! params.regions.n_segments = 12;
//! let out = pdaf::run(&mut cam, gain, &params, None).unwrap();
//! let err = out.depth_d.data.iter().map(|&d| (d - 2.6).abs()).fold(0.0f32, f32::max);
//! assert!(err < 0.2, "largest error {err} D");
//! ```
pub mod baselines;
pub mod camera;
pub mod cdaf;
pub mod conv;
pub mod disparity;
pub mod dual_pixel;
pub mod error;
pub mod focus;
pub mod geometric_kernel;
pub mod image;
pub mod kernel;
pub mod metrics;
pub mod model_kernel;
pub mod mtf;
pub mod pdaf;
pub mod regions;
pub mod replay;
pub mod replay_dual_pixel;
pub mod replay_frames;
mod replay_manifest;
pub mod scenes;
pub mod sequence;
pub mod simulator;
pub mod superpixel;

pub use camera::{Camera, Capture};
pub use error::{AfError, Result};
pub use image::GreyImage;
