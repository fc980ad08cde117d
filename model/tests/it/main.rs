//! The crate's integration tests, one test executable: one module per topic.

mod jax_reference;
mod psf_models;
mod relay_chain;
