//! The crate's integration tests, one test executable: one module per topic.

mod pattern;
mod register;
