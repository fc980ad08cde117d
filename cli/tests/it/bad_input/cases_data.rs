//! The corpus's input-file cases: manifests, truths, JSON documents and images, each a shipped
//! sample with one thing wrong.

use super::{append, copy, mkdir, set_line, truncate, write, Case, Setup};
use serde_json::json;

/// A valid `homography.json` for a 64x48 camera and SLM.
pub fn homography(dst: &'static str) -> Setup {
    write(
        dst,
        serde_json::to_vec_pretty(&json!({
            "schema": "svaf-homography", "schema_version": 1,
            "homography": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            "rms_px": 0.1, "points": 12, "mirrored": false,
            "camera_size_px": [64, 48], "slm_size_px": [64, 48]
        }))
        .unwrap(),
    )
}

/// A valid nominal `calib.json`.
pub fn calibration(dst: &'static str) -> Setup {
    let cal =
        svaf_calib::calibration::Calibration::nominal(svaf_model::OpticsConfig::prototype(), 2.0);
    write(dst, serde_json::to_vec_pretty(&cal).unwrap())
}

/// A valid grey LUT document.
pub fn grey_lut(dst: &'static str) -> Setup {
    let resp = svaf_calib::lut::PhaseResponse::linear(256.0, 530e-9).unwrap();
    let prov = svaf_calib::lut::Provenance {
        calibration_sha256: "nominal".into(),
        calibration_path: None,
        wavelength_m: 530e-9,
        tool: "test".into(),
    };
    let g = svaf_calib::lut::GreyLut::build(&resp, prov).unwrap();
    write(dst, serde_json::to_vec_pretty(&g).unwrap())
}

/// A `.npy` header claiming `rows x cols` f8 values, with almost no data after it.
pub fn npy_claiming(dst: &'static str, rows: u64, cols: u64) -> Setup {
    let mut header =
        format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    b.extend((header.len() as u16).to_le_bytes());
    b.extend(header.as_bytes());
    b.extend([0u8; 800]);
    write(dst, b)
}

pub fn all() -> Vec<Case> {
    let mut v = Vec::new();
    v.extend(simulate());
    v.extend(fit());
    v.extend(fit_flags());
    v.extend(super::cases_af::all());
    v.extend(super::cases_slm::all());
    v
}

/// `simulate`: one key of the shipped truth out of range.
fn simulate() -> Vec<Case> {
    let keys: &[(&str, &[&str])] = &[
        ("photons", &["inf", "nan", "-1e5", "1e300", "-inf"]),
        ("background_photons", &["-1", "inf", "1e300"]),
        ("read_noise_e", &["-5", "inf", "nan"]),
        ("dark_offset_adu", &["-1", "1e9"]),
        ("gain_e_per_adu", &["0", "-1", "inf"]),
        ("hot_pixels", &["1000000000"]),
        ("image_size", &["0", "4", "100000"]),
        ("pupil_n", &["0", "100000"]),
        ("render_fft_factor", &["0", "1", "1000"]),
        ("depths_d", &["[]", "[nan]", "[1e9]"]),
        ("ramps_cpx", &["[]", "[0.9]", "[-inf]"]),
        ("bit_depth", &["0", "17", "99"]),
        ("c0_m2", &["-1", "nan"]),
        ("focus_offset_d", &["inf"]),
        ("cp1_radius_m", &["0"]),
    ];
    let mut out = Vec::new();
    for (key, bad) in keys {
        for b in *bad {
            let line = format!("{key} = {b}");
            out.push(
                Case::new(
                    format!("simulate {line}"),
                    &[
                        "simulate",
                        "--truth",
                        "{T}/truth.toml",
                        "--out",
                        "{T}/sim",
                        "--force",
                    ],
                    1,
                    key,
                )
                .with(copy("psf_stack_truth.toml", "truth.toml"))
                .with(write("sim/manifest.toml", "an earlier manifest"))
                .with(set_line("truth.toml", key, line)),
            );
        }
    }
    let sim = |name: &str, phrase: &str, s: Setup| {
        Case::new(
            format!("simulate {name}"),
            &["simulate", "--truth", "{T}/truth.toml", "--out", "{T}/sim"],
            1,
            phrase,
        )
        .with(copy("psf_stack_truth.toml", "truth.toml"))
        .with(s)
    };
    out.push(sim(
        "unknown key",
        "unknown field `extra`",
        append("truth.toml", "\n[extra]\nphoton = 1\n"),
    ));
    out.push(sim(
        "misspelled key",
        "photonz",
        set_line("truth.toml", "photons", "photonz = 1e5".into()),
    ));
    out.push(sim(
        "bad kind",
        "kind",
        set_line("truth.toml", "kind", "kind = \"bogus\"".into()),
    ));
    out.push(sim("truncated", "truth.toml", truncate("truth.toml", 300)));
    out.push(sim(
        "not toml",
        "truth.toml",
        write("truth.toml", "\u{0}\u{1}binary"),
    ));
    out.push(
        Case::new(
            "simulate truth is a directory",
            &["simulate", "--truth", "{T}/tdir", "--out", "{T}/sim"],
            1,
            "tdir",
        )
        .with(mkdir("tdir")),
    );
    out.push(
        Case::new(
            "simulate dot grid render_fft_factor 0",
            &["simulate", "--truth", "{T}/truth.toml", "--out", "{T}/sim"],
            1,
            "grid.render_fft_factor",
        )
        .with(copy("dot_grid_truth.toml", "truth.toml"))
        .with(set_line(
            "truth.toml",
            "[grid]",
            "[grid]\nrender_fft_factor = 0".into(),
        )),
    );
    out
}

/// `fit`: the shipped PSF stack with one manifest key or frame wrong, and bad model flags.
fn fit() -> Vec<Case> {
    let fit = |name: &str, phrase: &str, s: Vec<Setup>| {
        let mut c = Case::new(
            format!("fit {name}"),
            &["fit", "{T}/stack", "--out", "{T}/out", "--zernike", "none"],
            1,
            phrase,
        )
        .with(copy("psf_stack", "stack"));
        for x in s {
            c = c.with(x);
        }
        c
    };
    let m = "stack/manifest.toml";
    let out = vec![
        fit(
            "bit_depth 8 on 16-bit data",
            "bit_depth",
            vec![set_line(m, "bit_depth", "bit_depth = 8".into())],
        ),
        fit(
            "bit_depth 0",
            "bit_depth",
            vec![set_line(m, "bit_depth", "bit_depth = 0".into())],
        ),
        fit(
            "bit_depth 99",
            "bit_depth",
            vec![set_line(m, "bit_depth", "bit_depth = 99".into())],
        ),
        fit(
            "unknown manifest key",
            "unknown field",
            vec![set_line(
                m,
                "kind",
                "kind = \"psf_stack\"\nexposure = 3".into(),
            )],
        ),
        fit(
            "bad kind",
            "kind",
            vec![set_line(m, "kind", "kind = \"psf_stak\"".into())],
        ),
        fit(
            "nan diopter",
            "object_diopter",
            vec![set_line(m, "object_diopter", "object_diopter = nan".into())],
        ),
        fit(
            "nan ramp",
            "ramp_cycles_per_px",
            vec![set_line(
                m,
                "ramp_cycles_per_px",
                "ramp_cycles_per_px = inf".into(),
            )],
        ),
        fit(
            "negative pitch",
            "pixel_pitch_um",
            vec![set_line(
                m,
                "pixel_pitch_um",
                "pixel_pitch_um = -3.72".into(),
            )],
        ),
        fit(
            "nan wavelength",
            "wavelength_nm",
            vec![set_line(m, "wavelength_nm", "wavelength_nm = nan".into())],
        ),
        fit(
            "missing frame",
            "no such file",
            vec![set_line(m, "file", "file = \"f999.png\"".into())],
        ),
        fit(
            "frame is a directory",
            "is a directory",
            vec![
                mkdir("stack/fdir.png"),
                set_line(m, "file", "file = \"fdir.png\"".into()),
            ],
        ),
        fit(
            "truncated frame",
            "f000.png",
            vec![truncate("stack/f000.png", 200)],
        ),
        fit("empty frame", "f000.png", vec![write("stack/f000.png", "")]),
        fit(
            "text frame",
            "cannot decode",
            vec![write("stack/f000.png", "not an image at all, just text")],
        ),
        fit(
            ".npy claiming 100000x100000",
            "f000.npy",
            vec![
                npy_claiming("stack/f000.npy", 100_000, 100_000),
                set_line(m, "file", "file = \"f000.npy\"".into()),
            ],
        ),
        fit(
            ".npy claiming more data than it holds",
            "f000.npy",
            vec![
                npy_claiming("stack/f000.npy", 64, 64),
                set_line(m, "file", "file = \"f000.npy\"".into()),
            ],
        ),
        fit(
            "manifest truncated",
            "manifest.toml",
            vec![truncate(m, 150)],
        ),
        fit(
            "manifest missing",
            "manifest.toml",
            vec![
                write("stack/manifest.toml.bak", ""),
                Box::new(|t| std::fs::remove_file(t.join("stack/manifest.toml")).unwrap()),
            ],
        ),
        fit(
            "dark missing",
            "dark",
            vec![set_line(m, "dark", "dark = \"nodark.png\"".into())],
        ),
    ];
    out
}

/// `fit`: bad model flags, and the dot grid.
fn fit_flags() -> Vec<Case> {
    let mut out = Vec::new();
    for (z, phrase) in [
        ("99-1", "99-1"),
        ("0", "Noll index 0"),
        ("5-99999", "99999"),
        ("5,5", "twice"),
        ("x", "--zernike"),
        ("5-", "--zernike"),
    ] {
        out.push(
            Case::new(
                format!("fit --zernike {z}"),
                &["fit", "{T}/stack", "--out", "{T}/out", "--zernike", z],
                1,
                phrase,
            )
            .with(copy("psf_stack", "stack")),
        );
    }
    for (name, path, phrase) in [
        ("missing", "{T}/none.toml", "none.toml"),
        ("a directory", "{T}/stack", "stack"),
    ] {
        out.push(
            Case::new(
                format!("fit --truth {name}"),
                &["fit", "{T}/stack", "--out", "{T}/out", "--truth", path],
                1,
                phrase,
            )
            .with(copy("psf_stack", "stack")),
        );
    }
    for (flag, v) in [("--solver", "bogus"), ("--start", "bogus")] {
        out.push(
            Case::new(
                format!("fit {flag} {v}"),
                &["fit", "{T}/stack", "--out", "{T}/out", flag, v],
                1,
                flag,
            )
            .with(copy("psf_stack", "stack")),
        );
    }
    out.push(
        Case::new(
            "fit dot grid --grid-pupil-n 100000",
            &[
                "fit",
                "{T}/grid",
                "--out",
                "{T}/out",
                "--grid-pupil-n",
                "100000",
            ],
            1,
            "--grid-pupil-n",
        )
        .with(copy("dot_grid", "grid")),
    );
    out.push(
        Case::new(
            "fit dot grid bit_depth 8",
            &["fit", "{T}/grid", "--out", "{T}/out"],
            1,
            "bit_depth",
        )
        .with(copy("dot_grid", "grid"))
        .with(set_line(
            "grid/manifest.toml",
            "bit_depth",
            "bit_depth = 8".into(),
        )),
    );
    out
}
