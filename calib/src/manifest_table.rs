//! Writing `manifest.toml` from a table of frames, so nobody writes a hundred `[[frame]]` blocks
//! by hand.
//!
//! The header is a TOML file with everything but the frames (`kind`, `[optics]`, `[camera]`,
//! `[slm]`, as in `measurements/README.md`); the table is a CSV file with a header row naming its
//! columns. `file`, `object_diopter` and `ramp_cycles_per_px` are required; `page`, `source` and
//! `dark` are optional, and an empty cell leaves that key out. Lines starting with `#` and blank
//! lines are skipped; cells are separated by commas and may not contain commas themselves.
//!
//! The result is validated exactly as [`Manifest::load`] validates a folder (ranges, files that
//! exist), against the folder the manifest will live in.

use crate::manifest::{FrameEntry, Manifest, ManifestError};
use std::path::Path;

/// The columns a frame table may have, in the order they are written.
pub const COLUMNS: [&str; 6] = [
    "file",
    "object_diopter",
    "ramp_cycles_per_px",
    "page",
    "source",
    "dark",
];

/// Build and validate a manifest for the measurement folder `dir` from the header TOML text
/// (read from `header_path`) and the frame table CSV text (read from `table_path`).
///
/// # Errors
/// [`ManifestError::Parse`] for a header that is not a manifest without frames, or a table row
/// that cannot be read (naming the table, line and column); [`ManifestError::Value`] for every
/// check [`Manifest::load`] makes.
pub fn manifest_from_table(
    dir: &Path,
    header_path: &Path,
    header: &str,
    table_path: &Path,
    table: &str,
) -> Result<Manifest, ManifestError> {
    let mut value: toml::Table = toml::from_str(header).map_err(|e| ManifestError::Parse {
        path: header_path.to_path_buf(),
        message: e.to_string(),
    })?;
    if value.contains_key("frame") {
        return Err(ManifestError::Value {
            path: header_path.to_path_buf(),
            key: "frame".into(),
            got: "[[frame]] entries".into(),
            expected: "a header without frames (they come from the table)".into(),
        });
    }
    value.insert("frame".into(), toml::Value::Array(Vec::new()));
    let mut manifest: Manifest =
        toml::Value::Table(value)
            .try_into()
            .map_err(|e: toml::de::Error| ManifestError::Parse {
                path: header_path.to_path_buf(),
                message: e.to_string(),
            })?;
    manifest.frames = read_table(table_path, table)?;
    manifest.validate_in(dir, &dir.join("manifest.toml"))?;
    Ok(manifest)
}

fn read_table(path: &Path, text: &str) -> Result<Vec<FrameEntry>, ManifestError> {
    let parse_err = |line: usize, message: String| ManifestError::Parse {
        path: path.to_path_buf(),
        message: format!("line {line}: {message}"),
    };
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'));
    let (hline, head) = rows
        .next()
        .ok_or_else(|| parse_err(1, "no header row (expected columns: file, object_diopter, ramp_cycles_per_px[, page, source, dark])".into()))?;
    let names: Vec<&str> = head.split(',').map(str::trim).collect();
    for n in &names {
        if !COLUMNS.contains(n) {
            return Err(parse_err(
                hline,
                format!(
                    "unknown column `{n}`: expected some of {}",
                    COLUMNS.join(", ")
                ),
            ));
        }
    }
    let col = |name: &str| names.iter().position(|n| *n == name);
    let (Some(cf), Some(cd), Some(cr)) = (
        col("file"),
        col("object_diopter"),
        col("ramp_cycles_per_px"),
    ) else {
        return Err(parse_err(
            hline,
            "the header row must name the columns file, object_diopter and ramp_cycles_per_px"
                .into(),
        ));
    };
    let mut frames = Vec::new();
    for (line, row) in rows {
        let cells: Vec<&str> = row.split(',').map(str::trim).collect();
        if cells.len() != names.len() {
            return Err(parse_err(
                line,
                format!(
                    "{} cells, expected {} (as the header row)",
                    cells.len(),
                    names.len()
                ),
            ));
        }
        let cell = |c: Option<usize>| c.map(|c| cells[c]).filter(|s| !s.is_empty());
        let number = |name: &str, c: usize| -> Result<f64, ManifestError> {
            cells[c].parse::<f64>().map_err(|_| {
                parse_err(
                    line,
                    format!("column `{name}` = `{}`: expected a number", cells[c]),
                )
            })
        };
        let index = |name: &str| -> Result<Option<u32>, ManifestError> {
            cell(col(name))
                .map(|s| {
                    s.parse::<u32>().map_err(|_| {
                        parse_err(
                            line,
                            format!("column `{name}` = `{s}`: expected a non-negative integer"),
                        )
                    })
                })
                .transpose()
        };
        let file = cell(Some(cf))
            .ok_or_else(|| parse_err(line, "column `file` is empty".into()))?
            .to_string();
        frames.push(FrameEntry {
            file,
            page: index("page")?,
            object_diopter: number("object_diopter", cd)?,
            ramp_cycles_per_px: number("ramp_cycles_per_px", cr)?,
            source: index("source")?,
            dark: cell(col("dark")).map(str::to_string),
        });
    }
    Ok(frames)
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "kind = \"psf_stack\"\n[optics]\nwavelength_nm = 530.0\nrelay_focal_mm = 85.0\n\
        objective_focal_mm = 40.0\nc0_m2 = 0.019\nstop_radius_mm = 6.25\nplate_aperture_radius_mm = 6.25\n\
        [camera]\npixel_pitch_um = 3.72\nbit_depth = 12\n[slm]\npixel_pitch_um = 3.74\n";

    fn folder(tag: &str, files: &[&str]) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("svaf-mtable-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        for f in files {
            std::fs::write(d.join(f), b"x").unwrap();
        }
        d
    }

    #[test]
    fn a_table_becomes_a_manifest_that_loads_back_the_same() {
        let d = folder("ok", &["a.png", "stack.tif", "dark.png"]);
        let table = "# frames\nfile,object_diopter,ramp_cycles_per_px,page,source,dark\n\
                     a.png,0.5,-0.1,,,\nstack.tif,1.5,0.05,0,3,dark.png\nstack.tif, 2.5 ,0.1,1,3,dark.png\n";
        let m = manifest_from_table(&d, Path::new("h.toml"), HEADER, Path::new("t.csv"), table)
            .unwrap();
        assert_eq!(m.frames.len(), 3);
        assert_eq!(m.frames[2].page, Some(1));
        assert_eq!(m.frames[2].object_diopter, 2.5);
        assert_eq!(m.frames[0].dark, None);
        std::fs::write(d.join("manifest.toml"), toml::to_string_pretty(&m).unwrap()).unwrap();
        let back = Manifest::load(&d).unwrap();
        assert_eq!(back.frames.len(), 3);
        assert_eq!(back.frames[1].source, Some(3));
        assert_eq!(back.frames[1].page, Some(0));
        assert_eq!(back.camera.bit_depth, 12);
    }

    #[test]
    fn bad_tables_name_the_line_and_column() {
        let d = folder("bad", &["a.png"]);
        let run = |t: &str| {
            manifest_from_table(&d, Path::new("h.toml"), HEADER, Path::new("t.csv"), t)
                .unwrap_err()
                .to_string()
        };
        let e = run("file,object_diopter\na.png,1\n");
        assert!(
            e.contains("t.csv") && e.contains("ramp_cycles_per_px"),
            "{e}"
        );
        let e = run("file,object_diopter,ramp_cycles_per_px\na.png,near,0.1\n");
        assert!(
            e.contains("line 2") && e.contains("object_diopter") && e.contains("near"),
            "{e}"
        );
        let e = run("file,object_diopter,ramp_cycles_per_px,depth\n");
        assert!(e.contains("unknown column `depth`"), "{e}");
        let e = run("file,object_diopter,ramp_cycles_per_px\nmissing.png,1,0.1\n");
        assert!(
            e.contains("frame[0].file") && e.contains("missing.png"),
            "{e}"
        );
        let e = run("file,object_diopter,ramp_cycles_per_px\na.png,1,0.9\n");
        assert!(e.contains("frame[0].ramp_cycles_per_px"), "{e}");
        let e = manifest_from_table(
            &d,
            Path::new("h.toml"),
            "kind = 3\n",
            Path::new("t.csv"),
            "file,object_diopter,ramp_cycles_per_px\n",
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("h.toml"), "{e}");
    }
}
