//! # svaf-model: the Split-Lohmann optical model
//!
//! Physics only, no I/O. See `shared/design/optics.md` for the conventions.
pub mod config;
pub mod error;
pub mod slm;

pub use config::OpticsConfig;
pub use error::ModelError;
