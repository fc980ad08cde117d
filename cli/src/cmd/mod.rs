//! One file per subcommand.
pub mod aperture;
pub mod autofocus;
pub mod bench;
pub mod bench_af;
pub mod common;
pub mod fit;
pub mod fit_study;
pub mod psf;
pub mod simulate;
