//! CLI tests of the lab file formats: a PSF stack repacked as one multi-page TIFF with a frame
//! table goes through `svaf-calib manifest` and `fit`; a stack file without pages, and data above
//! the declared bit depth, are refused before any output.

use super::common::bin;
use std::path::{Path, PathBuf};

fn sample() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/psf_stack")
}

/// The shipped stack as `stack.tif` (one page per frame, in manifest order), `dark.png`, a header
/// TOML and a frame table CSV with (or without) the page column.
fn repack(tag: &str, with_pages: bool) -> (PathBuf, PathBuf, PathBuf) {
    let d = std::env::temp_dir().join(format!("svaf-formats-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let m = svaf_calib::manifest::Manifest::load(&sample()).unwrap();
    let f = std::fs::File::create(d.join("stack.tif")).unwrap();
    let mut enc = tiff::encoder::TiffEncoder::new(f).unwrap();
    for fr in &m.frames {
        let img = image::open(sample().join(&fr.file)).unwrap().to_luma16();
        enc.write_image::<tiff::encoder::colortype::Gray16>(
            img.width(),
            img.height(),
            img.as_raw(),
        )
        .unwrap();
    }
    std::fs::copy(sample().join("dark.png"), d.join("dark.png")).unwrap();
    let text = std::fs::read_to_string(sample().join("manifest.toml")).unwrap();
    let header: String = text.split("[[frame]]").next().unwrap().to_string();
    let header_path = d.join("header.toml");
    std::fs::write(&header_path, header).unwrap();
    let mut csv = String::from(if with_pages {
        "file,page,object_diopter,ramp_cycles_per_px,source,dark\n"
    } else {
        "file,object_diopter,ramp_cycles_per_px,source,dark\n"
    });
    for (i, fr) in m.frames.iter().enumerate() {
        let page = if with_pages {
            format!("{i},")
        } else {
            String::new()
        };
        csv += &format!(
            "stack.tif,{page}{},{},{},{}\n",
            fr.object_diopter,
            fr.ramp_cycles_per_px,
            fr.source.map(|s| s.to_string()).unwrap_or_default(),
            fr.dark.clone().unwrap_or_default()
        );
    }
    let csv_path = d.join("frames.csv");
    std::fs::write(&csv_path, csv).unwrap();
    (d, header_path, csv_path)
}

fn manifest_cmd(d: &Path, h: &Path, f: &Path) -> std::process::Output {
    bin()
        .arg("manifest")
        .arg(d)
        .arg("--header")
        .arg(h)
        .arg("--frames")
        .arg(f)
        .output()
        .unwrap()
}

fn fit(d: &Path, out: &Path) -> std::process::Output {
    bin()
        .arg("fit")
        .arg(d)
        .arg("--out")
        .arg(out)
        .args(["--pupil-n", "128", "--zernike", "5-11", "--max-iters", "30"])
        .arg("--truth")
        .arg(sample().join("truth.toml"))
        .output()
        .unwrap()
}

#[test]
fn a_multi_page_tiff_stack_with_a_frame_table_fits_like_the_png_frames() {
    let (d, h, f) = repack("pages", true);
    let o = manifest_cmd(&d, &h, &f);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let again = manifest_cmd(&d, &h, &f);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("already exists"));
    let out = d.join("calib");
    let o = fit(&d, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cal: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("calib.json")).unwrap()).unwrap();
    let gain = &cal["parameters"]["focus_gain_d_per_cpx"];
    let (g, s) = (
        gain["value"].as_f64().unwrap(),
        gain["sigma"].as_f64().unwrap(),
    );
    // The sample's truth is 11.6 D per cycle/px.
    assert!((g - 11.6).abs() < 5.0 * s + 1e-3, "{g} +- {s}");
    assert_eq!(cal["fit"]["quality"], "ok");
}

#[test]
fn a_stack_file_without_pages_and_data_above_the_bit_depth_are_refused() {
    let (d, h, f) = repack("nopages", false);
    let o = manifest_cmd(&d, &h, &f);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = d.join("calib");
    let o = fit(&d, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("stack.tif") && err.contains("27 pages"),
        "{err}"
    );
    assert!(!out.exists());

    // The shipped 16-bit frames declared as 12-bit data: refused, with the likely cause.
    let (d, _, _) = repack("bits", true);
    let text = std::fs::read_to_string(&h)
        .unwrap()
        .replace("bit_depth = 16", "bit_depth = 12");
    std::fs::write(d.join("header.toml"), text).unwrap();
    let o = manifest_cmd(&d, &d.join("header.toml"), &d.join("frames.csv"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = fit(&d, &out);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("4095") && err.contains("camera.bit_depth"),
        "{err}"
    );
    assert!(!out.exists());
}
