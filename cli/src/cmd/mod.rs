//! One file per subcommand.
pub mod aperture;
pub mod autofocus;
pub mod bench;
pub mod bench_af;
pub mod bench_pdaf;
pub mod bench_slm;
pub mod bench_stages;
pub mod bounds;
pub mod common;
pub mod depth_color;
pub mod evaluate;
pub mod fit;
pub mod fit_dotgrid;
pub mod fit_study;
pub mod lut;
pub mod manifest;
pub mod pattern;
pub mod pdaf;
pub mod psf;
pub mod register;
pub mod simulate;
pub mod slm_io;

/// An autofocus run that completed but measured nothing (no texture or contrast anywhere): its
/// outputs are written with the status in their summary, and the command exits with
/// [`MeasuredNothing::EXIT_CODE`].
#[derive(Debug)]
pub struct MeasuredNothing(pub String);

impl MeasuredNothing {
    /// The exit code of such a run (1 is an error before or during the work, 2 a usage error).
    pub const EXIT_CODE: i32 = 3;
}

impl std::fmt::Display for MeasuredNothing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for MeasuredNothing {}
