//! # svaf-autofocus: simulated camera and spatially-varying autofocus
//!
//! The Split-Lohmann camera can focus every pixel at its own depth (optics.md). This crate holds
//! what the autofocus loops need around that:
//!
//! * [`camera`]: the [`Camera`] trait (focus map in, capture out, captures counted);
//!   [`simulator`] renders a scene through per-pixel PSFs ([`kernel`], [`geometric_kernel`]) with
//!   layered occlusion and detector noise; [`replay`] plays back a folder of captures.
//! * [`superpixel`]: SLIC superpixels ([`superpixel::slic::Slic`]) and boundary recall.
//! * [`focus`]: contrast measures per region ([`focus::Tenengrad`], ...), chosen by name.
//! * [`cdaf`]: the paper's spatially-varying contrast search (3 captures per iteration, or 2 with
//!   the centre capture reused), with depth, confidence and all-in-focus outputs.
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
pub mod scenes;
pub mod simulator;
pub mod superpixel;

pub use camera::{Camera, Capture};
pub use error::{AfError, Result};
pub use image::GreyImage;
