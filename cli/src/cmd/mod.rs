//! One file per subcommand.
pub mod aperture;
pub mod autofocus;
pub mod bench;
pub mod bench_af;
pub mod bench_slm;
pub mod common;
pub mod evaluate;
pub mod fit;
pub mod fit_dotgrid;
pub mod fit_study;
pub mod lut;
pub mod pdaf;
pub mod pattern;
pub mod psf;
pub mod register;
pub mod simulate;
pub mod slm_io;
