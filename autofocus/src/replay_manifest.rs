//! What the replay cameras ([`crate::replay`], [`crate::replay_dual_pixel`]) share of their
//! folder format: reading `DIR/manifest.json`, the checks of its fields and named files (all
//! before any image is decoded), the nearest recorded focus, and writing a folder through a
//! staging folder renamed into place.

use crate::error::{AfError, Result};
use std::path::{Path, PathBuf};
use svaf_calib::publish::NewFolder;

/// The default format version (1).
pub(crate) fn one() -> u32 {
    1
}

/// A manifest error naming `field`, what was expected and what was got.
pub(crate) fn manifest_err(
    mpath: &Path,
    field: &str,
    expected: &str,
    got: impl ToString,
) -> AfError {
    AfError::Manifest {
        path: mpath.to_path_buf(),
        field: field.into(),
        expected: expected.into(),
        got: got.to_string(),
    }
}

/// Check the header of the manifest `mpath` first: `value` is a JSON object whose `schema`
/// (when present) is `schema` and whose `schema_version` (when present) is 1.
pub(crate) fn check_header(mpath: &Path, value: &serde_json::Value, schema: &str) -> Result<()> {
    svaf_calib::json::check_header(mpath, value, schema, &[1], false).map_err(|e| match e {
        svaf_calib::json::JsonError::Key {
            key, expected, got, ..
        } => manifest_err(mpath, &key, &expected, got),
        other => manifest_err(mpath, "(document)", "a JSON object", other),
    })
}

/// The path and text of `dir/manifest.json`.
///
/// Errors: `dir` is not a folder ([`AfError::Io`]), it has no manifest
/// ([`AfError::EmptyReplay`]), the manifest cannot be read ([`AfError::Io`]).
pub(crate) fn read_manifest(dir: &Path) -> Result<(PathBuf, String)> {
    if !dir.is_dir() {
        let why = if dir.exists() {
            "is a file, not a replay folder"
        } else {
            "no such folder"
        };
        return Err(AfError::Io {
            path: dir.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, why),
        });
    }
    let mpath = dir.join("manifest.json");
    if !mpath.exists() {
        let n = std::fs::read_dir(dir).map(|r| r.count()).unwrap_or(0);
        return Err(AfError::EmptyReplay {
            path: dir.to_path_buf(),
            got: format!("no manifest.json ({n} other entries)"),
        });
    }
    let text = std::fs::read_to_string(&mpath).map_err(|source| AfError::Io {
        path: mpath.clone(),
        source,
    })?;
    Ok((mpath, text))
}

/// Every file the manifest `mpath` names exists, else [`AfError::MissingFile`] for the first
/// that does not.
pub(crate) fn check_files<'a>(
    mpath: &Path,
    paths: impl IntoIterator<Item = &'a PathBuf>,
) -> Result<()> {
    for p in paths {
        if p.is_dir() {
            return Err(AfError::Io {
                path: p.clone(),
                source: std::io::Error::other(format!(
                    "is a directory, not an image file (named by {})",
                    mpath.display()
                )),
            });
        }
        if !p.is_file() {
            return Err(AfError::MissingFile {
                manifest: mpath.to_path_buf(),
                path: p.clone(),
            });
        }
    }
    Ok(())
}

/// A finite focus (dioptres), else a manifest error naming `field`.
pub(crate) fn check_focus(mpath: &Path, field: &str, focus_d: f64) -> Result<()> {
    if !focus_d.is_finite() {
        return Err(manifest_err(
            mpath,
            field,
            "a finite focus in dioptres",
            focus_d,
        ));
    }
    Ok(())
}

/// The manifest's `working_range_d`: `Some((lo, hi))` when given with finite `lo < hi`, `None`
/// when absent; a manifest error naming the field, with `expected`, otherwise.
pub(crate) fn check_range(
    mpath: &Path,
    range: Option<(f64, f64)>,
    expected: &str,
) -> Result<Option<(f64, f64)>> {
    match range {
        Some((lo, hi)) if lo.is_finite() && hi.is_finite() && lo < hi => Ok(Some((lo, hi))),
        Some((lo, hi)) => Err(manifest_err(
            mpath,
            "working_range_d",
            expected,
            format!("[{lo}, {hi}]"),
        )),
        None => Ok(None),
    }
}

/// Index of the recorded focus nearest `focus_d` among `n`, `focus(i)` the `i`-th (ascending;
/// ties to the lower focus).
pub(crate) fn nearest(n: usize, focus: impl Fn(usize) -> f64, focus_d: f64) -> usize {
    let mut best = 0;
    for i in 0..n {
        if (focus(i) - focus_d).abs() < (focus(best) - focus_d).abs() {
            best = i;
        }
    }
    best
}

/// An [`AfError::Io`] on `path`.
pub(crate) fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> AfError {
    let path = path.to_path_buf();
    move |source| AfError::Io { path, source }
}

/// Start writing the replay folder `dir`, which must not exist ([`AfError::Io`] otherwise):
/// a staging folder beside it ([`svaf_calib::publish::NewFolder`]).
pub(crate) fn begin_write(dir: &Path) -> Result<NewFolder> {
    NewFolder::begin(dir).map_err(|e| publish_err(dir, e))
}

/// Write the manifest `text` into the staged folder and move it to `dir`.
pub(crate) fn finish_write(tmp: NewFolder, dir: &Path, text: &str) -> Result<()> {
    let mp = tmp.path().join("manifest.json");
    std::fs::write(&mp, text).map_err(io_err(&mp))?;
    tmp.finish().map_err(|e| publish_err(dir, e))
}

/// A publication error as [`AfError::Io`] on `path` (its message names the cause).
pub(crate) fn publish_err(path: &Path, e: svaf_calib::publish::PublishError) -> AfError {
    AfError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    }
}
