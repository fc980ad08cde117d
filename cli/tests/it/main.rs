//! The crate's integration tests, one test executable: one module per topic.

mod autofocus;
mod bad_input;
mod common;
mod evaluate;
mod fit_commands;
mod fit_dotgrid_cli;
mod formats;
mod interrupts;
mod model_commands;
mod outputs;
mod pdaf_cli;
mod slm_cli;
