//! File output that loses nothing: atomic writes, no overwrite without `force`, and the image and
//! array formats the toolkit writes (16-bit PNG, 16-bit TIFF, `.npy`, JSON).
//!
//! Every write goes through [`crate::publish`]: staged beside the destination and renamed into
//! place, so a failure never leaves a partial file and a reader never sees one. An existing
//! destination is an error unless `force` is set.

use std::path::{Path, PathBuf};

/// Errors of file output and input; each names the path.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    #[error("{path}: already exists (pass --force to overwrite)")]
    Exists { path: PathBuf },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: cannot decode: {message}; supported: {supported}")]
    Decode {
        path: PathBuf,
        message: String,
        supported: String,
    },
    #[error(transparent)]
    Publish(#[from] crate::publish::PublishError),
    #[error("{path}: cannot decode image: {source}")]
    ImageDecode {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: cannot encode image: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("{path}: unsupported extension `{got}`, expected one of {expected}")]
    Extension {
        path: PathBuf,
        got: String,
        expected: String,
    },
    #[error("{path}: {what}: expected {expected}, got {got}")]
    Invalid {
        path: PathBuf,
        what: String,
        expected: String,
        got: String,
    },
}

/// Refuse to overwrite `path` unless `force`.
pub fn check_writable(path: &Path, force: bool) -> Result<(), IoError> {
    if !force && path.exists() {
        return Err(IoError::Exists {
            path: path.to_path_buf(),
        });
    }
    Ok(())
}

/// Write `bytes` to `path` all or nothing ([`crate::publish::write_one`]); a missing folder is
/// created.
pub fn write_atomic(path: &Path, bytes: &[u8], force: bool) -> Result<(), IoError> {
    Ok(crate::publish::write_one(path, bytes.to_vec(), force)?)
}

/// Serialise `value` as pretty JSON and write it atomically.
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T, force: bool) -> Result<(), IoError> {
    let mut s = serde_json::to_string_pretty(value).map_err(|e| IoError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e),
    })?;
    s.push('\n');
    write_atomic(path, s.as_bytes(), force)
}

/// `.npy` bytes (little-endian f64, C order) of an array of `shape`, via `ndarray-npy`.
pub fn npy_bytes(shape: &[usize], data: &[f64]) -> Vec<u8> {
    use ndarray_npy::WriteNpyExt;
    let arr = ndarray::ArrayD::from_shape_vec(ndarray::IxDyn(shape), data.to_vec())
        .expect("npy_bytes: shape does not match the data length");
    let mut out = Vec::new();
    arr.write_npy(&mut out)
        .expect("writing to a Vec cannot fail");
    out
}

/// Encode a 16-bit grey image (`rows x cols`, row-major) as PNG or TIFF by `path`'s extension.
pub fn gray16_bytes(
    path: &Path,
    rows: usize,
    cols: usize,
    data: &[u16],
) -> Result<Vec<u8>, IoError> {
    let ext = extension(path);
    let format = match ext.as_str() {
        "png" => image::ImageFormat::Png,
        "tif" | "tiff" => image::ImageFormat::Tiff,
        _ => {
            return Err(IoError::Extension {
                path: path.to_path_buf(),
                got: ext,
                expected: ".png, .tif, .tiff".into(),
            })
        }
    };
    let img = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_raw(
        cols as u32,
        rows as u32,
        data.to_vec(),
    )
    .ok_or_else(|| IoError::Invalid {
        path: path.to_path_buf(),
        what: "pixel count".into(),
        expected: format!("{}", rows * cols),
        got: format!("{}", data.len()),
    })?;
    let mut buf = std::io::Cursor::new(Vec::new());
    img.write_to(&mut buf, format)
        .map_err(|source| IoError::Image {
            path: path.to_path_buf(),
            source,
        })?;
    Ok(buf.into_inner())
}

/// Lower-case extension of `path` ("" if none).
pub fn extension(path: &Path) -> String {
    path.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Encode a real array as an image or `.npy` by `path`'s extension: `.npy` keeps f64 values;
/// `.png`/`.tif` store `round(value / scale)` as 16-bit (clipped to 0..65535), `scale` by
/// default the peak over 65535. Returns the bytes and the scale used.
pub fn array_bytes(
    path: &Path,
    rows: usize,
    cols: usize,
    data: &[f64],
    scale: Option<f64>,
) -> Result<(Vec<u8>, f64), IoError> {
    if extension(path) == "npy" {
        return Ok((npy_bytes(&[rows, cols], data), 1.0));
    }
    let max = data.iter().cloned().fold(0.0f64, f64::max);
    let scale = scale.unwrap_or(if max > 0.0 { max / 65535.0 } else { 1.0 });
    let q: Vec<u16> = data
        .iter()
        .map(|v| (v / scale).round().clamp(0.0, 65535.0) as u16)
        .collect();
    Ok((gray16_bytes(path, rows, cols, &q)?, scale))
}

/// Write a real array as an image or `.npy` by extension ([`array_bytes`]) all or nothing.
/// Returns the scale used.
pub fn write_array(
    path: &Path,
    rows: usize,
    cols: usize,
    data: &[f64],
    scale: Option<f64>,
    force: bool,
) -> Result<f64, IoError> {
    let (bytes, scale) = array_bytes(path, rows, cols, data, scale)?;
    write_atomic(path, &bytes, force)?;
    Ok(scale)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::fs;

    #[test]
    fn atomic_write_refuses_overwrite_and_leaves_no_temp() {
        let dir = std::env::temp_dir().join(format!("svaf-io-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let p = dir.join("a.json");
        write_atomic(&p, b"1", false).unwrap();
        assert!(matches!(
            write_atomic(&p, b"2", false),
            Err(IoError::Publish(
                crate::publish::PublishError::Exists { .. }
            ))
        ));
        assert_eq!(fs::read(&p).unwrap(), b"1");
        write_atomic(&p, b"2", true).unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"2");
        let names: Vec<_> = fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names.len(), 1, "{names:?}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn npy_header_is_aligned_and_parsable() {
        let b = npy_bytes(&[2, 3], &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let hlen = u16::from_le_bytes([b[8], b[9]]) as usize;
        assert_eq!((10 + hlen) % 64, 0);
        let header = std::str::from_utf8(&b[10..10 + hlen]).unwrap();
        assert!(header.contains("'shape': (2, 3)"));
        assert_eq!(b.len(), 10 + hlen + 48);
        assert_eq!(
            f64::from_le_bytes(b[10 + hlen..18 + hlen].try_into().unwrap()),
            1.0
        );
    }
}
