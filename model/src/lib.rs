//! # svaf-model: the Split-Lohmann optical model
//!
//! Physics only, no I/O. See `docs/physics.md` for the physics and the conventions.
pub mod aperture;
pub mod config;
pub mod error;
pub mod slm;

pub use config::OpticsConfig;
pub use error::ModelError;
pub mod fastmath;
pub mod fft2;
pub mod params;
pub mod sampling;
pub mod simd;
pub mod zernike;
pub use params::{Frame, FrameParams, Spectrum, SystemParams, View};
pub use sampling::SamplingSpec;
pub mod loss;
pub mod psf;
pub use loss::{FrameData, LossKind};
pub use psf::pupil::PupilPsf;
pub use psf::PsfModel;
