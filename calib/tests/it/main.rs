//! The crate's integration tests, one test executable: one module per topic.

mod fit_dotgrid;
mod fit_dotgrid_noise;
mod fit_shortcuts;
mod fit_stack;
mod fuzz_readers;
