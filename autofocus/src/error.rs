//! Typed errors of the autofocus crate.
//!
//! Every variant names what was wrong (a file, a field), what was expected and what was got, so
//! the CLI can print it without further context. Library code never prints.

use std::path::PathBuf;

/// Error of the simulator, the cameras, the superpixels or the autofocus loops.
#[derive(Debug, thiserror::Error)]
pub enum AfError {
    /// Two arrays that must agree in size do not.
    #[error("size mismatch for {what}: expected {expected}, got {got}")]
    SizeMismatch {
        what: String,
        expected: String,
        got: String,
    },
    /// A parameter or a value outside its valid range.
    #[error("`{field}` is out of range: expected {expected}, got {got}")]
    OutOfRange {
        field: String,
        expected: String,
        got: String,
    },
    /// A calibration parameter the camera needs is not identified.
    #[error("calibration parameter `{field}` is not identified: expected a value, got `identifiable: false`")]
    NotIdentified { field: String },
    /// Reading or writing a file failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Decoding or encoding an image failed.
    #[error("image error on {path}: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    /// A manifest (replay folder) is malformed.
    #[error("bad manifest {path}: field `{field}`: expected {expected}, got {got}")]
    Manifest {
        path: PathBuf,
        field: String,
        expected: String,
        got: String,
    },
    /// A replay folder holds no captures.
    #[error("replay folder {path} is empty: expected a manifest.json naming at least one capture, got {got}")]
    EmptyReplay { path: PathBuf, got: String },
    /// A frame named by a manifest cannot be read (format, page, size), `field` the key naming it.
    #[error("manifest {manifest}: `{field}`: {source}")]
    Frame {
        manifest: PathBuf,
        field: String,
        #[source]
        source: Box<svaf_calib::io::IoError>,
    },
    /// A file named by a manifest does not exist.
    #[error("manifest {manifest} names {path}, which does not exist")]
    MissingFile { manifest: PathBuf, path: PathBuf },
}

/// Shorthand result type.
pub type Result<T> = std::result::Result<T, AfError>;

pub(crate) fn out_of_range(
    field: &str,
    expected: impl Into<String>,
    got: impl ToString,
) -> AfError {
    AfError::OutOfRange {
        field: field.to_string(),
        expected: expected.into(),
        got: got.to_string(),
    }
}
