//! Strict reading of the JSON documents the tools exchange (`homography.json`, `calib.json`, the
//! grey LUT, the replay manifests): the document must be an object whose `schema` is the expected
//! name and whose `schema_version` is one this crate reads, checked first (so a document of
//! another kind is named as such, not reported as missing a field); then every key must be known
//! (the structs are `deny_unknown_fields`), as for the TOML manifests.

use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};

/// Largest JSON document read, bytes (the largest the tools write is a few MB).
pub const MAX_DOCUMENT_BYTES: u64 = 256 << 20;

/// A JSON document that is not what it should be.
#[derive(Debug, thiserror::Error)]
pub enum JsonError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not JSON: {message}")]
    Syntax { path: PathBuf, message: String },
    #[error("{path}: key `{key}` = {got}: expected {expected}")]
    Key {
        path: PathBuf,
        key: String,
        expected: String,
        got: String,
    },
    #[error("{path}: {message} (schema \"{schema}\")")]
    Fields {
        path: PathBuf,
        schema: String,
        message: String,
    },
}

impl JsonError {
    /// The key the error is about (`(document)` when it is about the whole document).
    pub fn key(&self) -> &str {
        match self {
            JsonError::Key { key, .. } => key,
            _ => "(document)",
        }
    }
}

/// Read `path` and parse it with [`parse`].
pub fn read<T: DeserializeOwned>(
    path: &Path,
    schema: &str,
    versions: &[u32],
) -> Result<T, JsonError> {
    parse(path, &read_bytes(path)?, schema, versions)
}

/// The bytes of the document `path`: refused when it is a folder or larger than
/// [`MAX_DOCUMENT_BYTES`].
pub fn read_bytes(path: &Path) -> Result<Vec<u8>, JsonError> {
    let read_err = |source| JsonError::Read {
        path: path.to_path_buf(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(read_err)?;
    if meta.is_dir() {
        return Err(JsonError::Read {
            path: path.to_path_buf(),
            source: std::io::Error::other("is a directory, not a file"),
        });
    }
    if meta.len() > MAX_DOCUMENT_BYTES {
        return Err(JsonError::Syntax {
            path: path.to_path_buf(),
            message: format!(
                "{} bytes, more than the {MAX_DOCUMENT_BYTES} bytes a document may have",
                meta.len()
            ),
        });
    }
    std::fs::read(path).map_err(read_err)
}

/// A [`JsonError::Key`] on `path`.
pub fn key_error(
    path: &Path,
    key: &str,
    expected: impl Into<String>,
    got: impl ToString,
) -> JsonError {
    JsonError::Key {
        path: path.to_path_buf(),
        key: key.into(),
        expected: expected.into(),
        got: got.to_string(),
    }
}

/// Parse `bytes` (the document `path`) as a `T` of `schema` in one of `versions`; `versions`
/// empty means the document carries no `schema_version` (absent is then required, too).
///
/// Order of the checks: JSON syntax, an object, `schema` (required), `schema_version` (required
/// when `versions` is not empty), then the fields of `T`.
pub fn parse<T: DeserializeOwned>(
    path: &Path,
    bytes: &[u8],
    schema: &str,
    versions: &[u32],
) -> Result<T, JsonError> {
    let value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| JsonError::Syntax {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    check_header(path, &value, schema, versions, true)?;
    serde_json::from_value(value).map_err(|e| JsonError::Fields {
        path: path.to_path_buf(),
        schema: schema.into(),
        message: e.to_string(),
    })
}

/// Check `value` is an object with `schema` = `schema` (required when `schema_required`, else
/// absent is accepted) and, when `versions` is not empty, `schema_version` in `versions`
/// (absent is accepted only when `schema_required` is false: version 1 then).
pub fn check_header(
    path: &Path,
    value: &serde_json::Value,
    schema: &str,
    versions: &[u32],
    schema_required: bool,
) -> Result<(), JsonError> {
    let key_err = |key: &str, expected: String, got: String| JsonError::Key {
        path: path.to_path_buf(),
        key: key.into(),
        expected,
        got,
    };
    let Some(obj) = value.as_object() else {
        return Err(key_err(
            "(document)",
            format!("a JSON object with \"schema\": \"{schema}\""),
            kind_of(value),
        ));
    };
    match obj.get("schema") {
        Some(serde_json::Value::String(s)) if s == schema => {}
        None if !schema_required => {}
        Some(other) => {
            return Err(key_err(
                "schema",
                format!("\"{schema}\" (the document is of another kind)"),
                other.to_string(),
            ))
        }
        None => {
            return Err(key_err(
                "schema",
                format!("\"{schema}\""),
                "no `schema` key (not a document of this kind)".into(),
            ))
        }
    }
    if versions.is_empty() {
        return Ok(());
    }
    let want = versions
        .iter()
        .map(|v| v.to_string())
        .collect::<Vec<_>>()
        .join(" or ");
    match obj.get("schema_version") {
        None if !schema_required => Ok(()),
        Some(v)
            if v.as_u64()
                .is_some_and(|n| versions.iter().any(|&k| k as u64 == n)) =>
        {
            Ok(())
        }
        Some(v) => Err(key_err(
            "schema_version",
            format!("{want} (the versions this build reads)"),
            v.to_string(),
        )),
        None => Err(key_err(
            "schema_version",
            want,
            "no `schema_version` key".into(),
        )),
    }
}

fn kind_of(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Null => "null",
        serde_json::Value::Bool(_) => "a boolean",
        serde_json::Value::Number(_) => "a number",
        serde_json::Value::String(_) => "a string",
        serde_json::Value::Array(_) => "an array",
        serde_json::Value::Object(_) => "an object",
    }
    .into()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct Doc {
        schema: String,
        schema_version: u32,
        x: f64,
    }

    fn p(text: &str) -> Result<Doc, JsonError> {
        parse(Path::new("d.json"), text.as_bytes(), "svaf-doc", &[1])
    }

    #[test]
    fn schema_is_checked_before_the_fields() {
        let e = p(r#"{"schema": "svaf-other", "y": 1}"#).unwrap_err();
        assert_eq!(e.key(), "schema", "{e}");
        let e = p(r#"{"y": 1}"#).unwrap_err();
        assert_eq!(e.key(), "schema", "{e}");
        let e = p(r#"{"schema": "svaf-doc", "schema_version": 99, "x": 1}"#).unwrap_err();
        assert_eq!(e.key(), "schema_version", "{e}");
        assert!(e.to_string().contains("99"), "{e}");
    }

    #[test]
    fn unknown_keys_are_refused() {
        let e = p(r#"{"schema": "svaf-doc", "schema_version": 1, "x": 1, "xx": 2}"#).unwrap_err();
        assert!(e.to_string().contains("unknown field `xx`"), "{e}");
        assert!(p(r#"{"schema": "svaf-doc", "schema_version": 1, "x": 1}"#).is_ok());
        let e = p("[1, 2]").unwrap_err();
        assert!(e.to_string().contains("an array"), "{e}");
    }
}
