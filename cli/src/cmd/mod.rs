//! One file per subcommand.
pub mod bench_slm;
pub mod lut;
pub mod pattern;
pub mod register;
pub mod slm_io;
