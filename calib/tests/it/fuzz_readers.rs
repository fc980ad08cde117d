//! Property-based fuzzing of the readers of user files: the manifest TOML, the JSON documents
//! (homography, calibration, grey LUT) and the frame reader (PNG, TIFF, `.npy`), each fed a
//! shipped or freshly written valid file with random bytes replaced and a random truncation.
//! A reader must return (`Ok` or a typed error), never panic, abort or hang. Fixed seeds and a
//! bounded case count keep the run to seconds and a failure reproducible.

use proptest::prelude::*;
use std::path::{Path, PathBuf};
use svaf_calib::frames::{read_frame, FrameRead};

fn measurements() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements")
}

/// Up to `n` byte replacements (position as a share of the length, value) and a kept share.
fn mutation(n: usize) -> impl Strategy<Value = (Vec<(f64, u8)>, f64)> {
    (
        proptest::collection::vec((0.0f64..1.0, any::<u8>()), 0..n),
        prop_oneof![3 => Just(1.0f64), 1 => 0.0f64..1.0],
    )
}

/// `base` with the replacements applied (positions within the first `span` bytes) and cut to
/// the kept share.
fn mutate(base: &[u8], m: &(Vec<(f64, u8)>, f64), span: usize) -> Vec<u8> {
    let mut b = base.to_vec();
    let span = span.min(b.len()).max(1);
    for &(at, v) in &m.0 {
        let i = ((at * span as f64) as usize).min(span - 1);
        if i < b.len() {
            b[i] = v;
        }
    }
    let keep = (m.1 * b.len() as f64).round() as usize;
    b.truncate(keep.max(if m.1 < 1.0 { 0 } else { b.len() }));
    b
}

fn npy_bytes(rows: usize, cols: usize) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend((header.len() as u16).to_le_bytes());
    b.extend(header.as_bytes());
    for i in 0..rows * cols {
        b.extend((i as f64).to_le_bytes());
    }
    b
}

fn tiff_bytes() -> Vec<u8> {
    let img = image::ImageBuffer::<image::Luma<u16>, _>::from_fn(16, 12, |x, y| {
        image::Luma([(x * 1000 + y) as u16])
    });
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Tiff).unwrap();
    out.into_inner()
}

fn config(cases: u32, seed: u64) -> ProptestConfig {
    ProptestConfig {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(seed),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

/// Read `bytes` as a frame file named `name` in `dir`; the result is ignored, a panic fails.
fn read_as(dir: &Path, name: &str, bytes: &[u8]) {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    let how = FrameRead {
        bit_depth: 16,
        ..Default::default()
    };
    let _ = read_frame(&p, &how);
}

#[test]
fn frame_reader_survives_mutated_png_tiff_and_npy() {
    let dir = tempfile::tempdir().unwrap();
    let png = std::fs::read(measurements().join("psf_stack/f000.png")).unwrap();
    let tiff = tiff_bytes();
    let npy = npy_bytes(8, 8);
    let mut runner = proptest::test_runner::TestRunner::new(config(256, 0x5eed_f4a3));
    runner
        .run(
            &(0usize..3, mutation(12), any::<bool>()),
            |(kind, m, head)| {
                let (base, name) = match kind {
                    0 => (&png, "f.png"),
                    1 => (&tiff, "f.tif"),
                    _ => (&npy, "f.npy"),
                };
                // Half the cases hit the header, where sizes and offsets live.
                let span = if head { 128 } else { base.len() };
                read_as(dir.path(), name, &mutate(base, &m, span));
                Ok(())
            },
        )
        .unwrap();
}

#[test]
fn manifest_loader_survives_mutated_toml() {
    let dir = tempfile::tempdir().unwrap();
    let src = measurements().join("psf_stack");
    for e in std::fs::read_dir(&src).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, dir.path().join(p.file_name().unwrap())).unwrap();
    }
    let base = std::fs::read(src.join("manifest.toml")).unwrap();
    let mut runner = proptest::test_runner::TestRunner::new(config(128, 0x5eed_7011));
    runner
        .run(&(mutation(6), any::<bool>()), |(m, head)| {
            let span = if head { 400 } else { base.len() };
            std::fs::write(dir.path().join("manifest.toml"), mutate(&base, &m, span)).unwrap();
            if let Ok(man) = svaf_calib::manifest::Manifest::load(dir.path()) {
                // A manifest that loads must name frames that read or fail cleanly.
                for i in 0..man.frames.len().min(3) {
                    let _ = man.read_frame(dir.path(), i);
                }
            }
            Ok(())
        })
        .unwrap();
}

#[test]
fn json_readers_survive_mutated_documents() {
    let dir = tempfile::tempdir().unwrap();
    let h = serde_json::to_vec_pretty(&serde_json::json!({
        "schema": "svaf-homography", "schema_version": 1,
        "homography": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "rms_px": 0.1, "points": 12, "mirrored": false,
        "camera_size_px": [64, 48], "slm_size_px": [64, 48]
    }))
    .unwrap();
    let cal = serde_json::to_vec_pretty(&svaf_calib::calibration::Calibration::nominal(
        svaf_model::OpticsConfig::prototype(),
        2.0,
    ))
    .unwrap();
    let docs = [h, cal];
    let mut runner = proptest::test_runner::TestRunner::new(config(256, 0x5eed_150e));
    runner
        .run(&(0usize..2, mutation(6)), |(kind, m)| {
            let base = &docs[kind];
            let p = dir.path().join("doc.json");
            std::fs::write(&p, mutate(base, &m, base.len())).unwrap();
            match kind {
                0 => {
                    if let Ok(h) = svaf_calib::register::HomographyFile::load(&p) {
                        prop_assert!(h.slm_size_px.0 <= svaf_calib::register::MAX_SIDE_PX);
                    }
                }
                _ => {
                    if let Ok((c, _)) = svaf_calib::calibration::Calibration::load(&p) {
                        prop_assert!(c.optics.validate().is_ok());
                    }
                }
            }
            Ok(())
        })
        .unwrap();
}
