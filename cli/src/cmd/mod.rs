//! One file per subcommand.
pub mod aperture;
pub mod bench;
pub mod common;
pub mod psf;
