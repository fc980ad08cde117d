//! CLI tests of dot grids: `simulate` a small grid, `fit` it end to end (calib.json with field
//! terms, residual figure, refusal to overwrite), and a grid without dots (clear error, no
//! output).

use super::common::bin;
use std::path::Path;

/// The shipped dot-grid truth, shrunk to a 3x3 grid on 144x144 frames at pupil 64.
fn small_truth(dir: &Path, photons: f64) -> std::path::PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../measurements/dot_grid_truth.toml");
    let t = std::fs::read_to_string(src)
        .unwrap()
        .replace("dots = [4, 4]", "dots = [3, 3]")
        .replace("spacing_px = 60.0", "spacing_px = 48.0")
        .replace(
            "render_crop = 64",
            "render_crop = 40\nrender_fft_factor = 4",
        )
        .replace("image_size = 256", "image_size = 144")
        .replace("pupil_n = 96", "pupil_n = 64")
        .replace("photons = 100000.0", &format!("photons = {photons:.1}"))
        .replace(
            "depths_d = [1.75, 1.875, 2.0, 2.125, 2.25]",
            "depths_d = [1.8, 1.93, 2.07, 2.2]",
        )
        .replace(
            "ramps_cpx = [-0.03, 0.0, 0.03]",
            "ramps_cpx = [-0.015, 0.0, 0.015]",
        );
    assert!(t.contains("dots = [3, 3]") && t.contains("image_size = 144"));
    std::fs::create_dir_all(dir).unwrap();
    let p = dir.join("truth.toml");
    std::fs::write(&p, t).unwrap();
    p
}

#[test]
fn simulate_and_fit_a_dot_grid_end_to_end() {
    let work = std::env::temp_dir().join(format!("svaf-dgcli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&work);
    let truth = small_truth(&work, 1e5);
    let data = work.join("grid");
    let out = bin()
        .args(["simulate", "--truth"])
        .arg(&truth)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let res = work.join("calib");
    let fit = |force: bool| {
        let mut c = bin();
        c.arg("fit")
            .arg(&data)
            .arg("--out")
            .arg(&res)
            .arg("--truth")
            .arg(data.join("truth.toml"))
            .args([
                "--zernike",
                "5-11",
                "--grid-crop",
                "32",
                "--grid-pupil-n",
                "64",
            ])
            .args(["--grid-fft-factor", "4", "--max-iters", "20"]);
        if force {
            c.arg("--force");
        }
        c.output().unwrap()
    };
    let out = fit(false);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("9 dots") && stdout.contains("field.z4_h2"),
        "{stdout}"
    );
    let cal: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(res.join("calib.json")).unwrap()).unwrap();
    let ft = &cal["field_terms"];
    for k in ["z4_h2", "z5_2hxhy", "z6_hx2_hy2", "z7_hy", "z8_hx"] {
        let e = &ft["zernike_field_waves"][k];
        assert!(
            e["value"].is_f64() && e["sigma"].as_f64().unwrap() > 0.0,
            "{k}: {e}"
        );
    }
    assert!(ft["field_curvature_d_per_px2"]["value"].is_f64());
    assert_eq!(ft["sensor_size_px"], serde_json::json!([144, 144]));
    assert_eq!(cal["fit"]["kind"], "dot_grid");
    // The truth holds Noll 11: with 5-11 the model is adequate (5-8 gives chi2/dof near 4).
    assert_eq!(
        cal["fit"]["quality"], "ok",
        "{}",
        cal["fit"]["quality_checks"]
    );
    assert!(cal["fit"]["cramer_rao_sigma"].is_array());
    assert!(image::open(res.join("residuals.png")).unwrap().width() >= 800);
    // The field map of the fitted field terms.
    assert!(image::open(res.join("field_map.png")).unwrap().width() >= 800);
    // A second run refuses to overwrite without --force.
    let out = fit(false);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("calib.json"));
    let _ = std::fs::remove_dir_all(&work);
}

#[test]
fn a_dot_grid_without_dots_is_refused_without_output() {
    let work = std::env::temp_dir().join(format!("svaf-dgcli-dark-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&work);
    let truth = small_truth(&work, 0.0);
    let data = work.join("grid");
    let out = bin()
        .args(["simulate", "--truth"])
        .arg(&truth)
        .arg("--out")
        .arg(&data)
        .output()
        .unwrap();
    assert!(out.status.success());
    let res = work.join("calib");
    let out = bin()
        .arg("fit")
        .arg(&data)
        .arg("--out")
        .arg(&res)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("manifest.toml") && err.contains("0 dots found"),
        "{err}"
    );
    assert!(!res.join("calib.json").exists());
    let _ = std::fs::remove_dir_all(&work);
}
