//! One file per subcommand.
pub mod aperture;
pub mod bench;
pub mod common;
pub mod fit;
pub mod psf;
pub mod simulate;
