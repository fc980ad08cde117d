//! The corpus's input-file cases: manifests, truths, JSON documents and images, each a shipped
//! sample with one thing wrong.

use super::{append, copy, edit_json, mkdir, set_line, truncate, write, Case, Setup};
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
fn calibration(dst: &'static str) -> Setup {
    let cal =
        svaf_calib::calibration::Calibration::nominal(svaf_model::OpticsConfig::prototype(), 2.0);
    write(dst, serde_json::to_vec_pretty(&cal).unwrap())
}

/// A valid grey LUT document.
fn grey_lut(dst: &'static str) -> Setup {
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
fn npy_claiming(dst: &'static str, rows: u64, cols: u64) -> Setup {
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
    v.extend(replays());
    v.extend(slm());
    v.extend(misc());
    v
}

/// `simulate`: one key of the shipped truth out of range.
fn simulate() -> Vec<Case> {
    let keys: &[(&str, &[&str])] = &[
        ("photons", &["inf", "nan", "-1e5", "1e300", "0"]),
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
    let mut out = vec![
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

/// CDAF and PDAF replay folders with one thing wrong, and scenes with nothing to measure.
fn replays() -> Vec<Case> {
    let cdaf = |name: &str, code: i32, phrase: &str, s: Vec<Setup>| {
        let mut c = Case::new(
            format!("cdaf {name}"),
            &[
                "autofocus",
                "cdaf",
                "--replay",
                "{T}/replay",
                "--out",
                "{T}/af",
            ],
            code,
            phrase,
        )
        .with(copy("replay_step_edge", "replay"));
        for x in s {
            c = c.with(x);
        }
        c
    };
    let m = "replay/manifest.json";
    let mut out = vec![
        cdaf(
            "misspelled working_range_d",
            1,
            "working_rnge_d",
            vec![edit_json(m, |v| {
                let r = v["working_range_d"].take();
                v.as_object_mut().unwrap().remove("working_range_d");
                v["working_rnge_d"] = r;
            })],
        ),
        cdaf(
            "unknown capture key",
            1,
            "unknown field",
            vec![edit_json(m, |v| v["captures"][0]["exposure"] = json!(1))],
        ),
        cdaf(
            "schema_version 99",
            1,
            "schema_version",
            vec![edit_json(m, |v| v["schema_version"] = json!(99))],
        ),
        cdaf(
            "dual-pixel schema",
            1,
            "schema",
            vec![edit_json(m, |v| {
                v["schema"] = json!("svaf-replay-dual-pixel")
            })],
        ),
        cdaf(
            "schema a number",
            1,
            "schema",
            vec![edit_json(m, |v| v["schema"] = json!(7))],
        ),
        cdaf(
            "no captures",
            1,
            "0 captures",
            vec![edit_json(m, |v| v["captures"] = json!([]))],
        ),
        cdaf(
            "swapped range",
            1,
            "working_range_d",
            vec![edit_json(m, |v| v["working_range_d"] = json!([4.0, 0.0]))],
        ),
        cdaf(
            "focus null",
            1,
            "invalid type: null",
            vec![edit_json(m, |v| v["captures"][0]["focus_d"] = json!(null))],
        ),
        cdaf(
            "missing capture",
            1,
            "capture_999.png",
            vec![edit_json(m, |v| {
                v["captures"][0]["file"] = json!("capture_999.png")
            })],
        ),
        cdaf(
            "capture is a directory",
            1,
            "is a directory",
            vec![
                mkdir("replay/cdir.png"),
                edit_json(m, |v| v["captures"][0]["file"] = json!("cdir.png")),
            ],
        ),
        cdaf(
            "truncated capture",
            1,
            "capture_000.png",
            vec![truncate("replay/capture_000.png", 100)],
        ),
        cdaf(
            "text capture",
            1,
            "capture_000.png",
            vec![write("replay/capture_000.png", "text")],
        ),
        cdaf(
            "manifest not JSON",
            1,
            "manifest.json",
            vec![write(m, "{ not json")],
        ),
        cdaf(
            "manifest an array",
            1,
            "manifest.json",
            vec![write(m, "[1, 2, 3]")],
        ),
        cdaf("manifest empty", 1, "manifest.json", vec![write(m, "")]),
        cdaf(
            "all-black scene",
            3,
            "measured nothing",
            vec![blacken_all("replay", "capture_")],
        ),
    ];
    out.push(
        Case::new(
            "cdaf replay is a file",
            &[
                "autofocus",
                "cdaf",
                "--replay",
                "{T}/file",
                "--out",
                "{T}/af",
            ],
            1,
            "is a file",
        )
        .with(write("file", "x")),
    );
    out.push(Case::new(
        "cdaf replay missing",
        &[
            "autofocus",
            "cdaf",
            "--replay",
            "{T}/nowhere",
            "--out",
            "{T}/af",
        ],
        1,
        "nowhere",
    ));
    out.push(
        Case::new(
            "cdaf measure bogus",
            &[
                "autofocus",
                "cdaf",
                "--replay",
                "{T}/replay",
                "--out",
                "{T}/af",
                "--measure",
                "bogus",
            ],
            1,
            "bogus",
        )
        .with(copy("replay_step_edge", "replay")),
    );
    out.push(
        Case::new(
            "cdaf captures per iteration 5",
            &[
                "autofocus",
                "cdaf",
                "--replay",
                "{T}/replay",
                "--out",
                "{T}/af",
                "--captures-per-iteration",
                "5",
            ],
            2,
            "--captures-per-iteration",
        )
        .with(copy("replay_step_edge", "replay")),
    );
    let pdaf = |name: &str, code: i32, phrase: &str, s: Vec<Setup>| {
        let mut c = Case::new(
            format!("pdaf {name}"),
            &[
                "autofocus",
                "pdaf",
                "--replay",
                "{T}/replay",
                "--out",
                "{T}/af",
            ],
            code,
            phrase,
        )
        .with(copy("replay_dual_pixel", "replay"));
        for x in s {
            c = c.with(x);
        }
        c
    };
    out.extend([
        pdaf(
            "misspelled view_gain",
            1,
            "view_gainn",
            vec![edit_json(m, |v| {
                v.as_object_mut().unwrap().remove("view_gain");
                v["view_gainn"] = json!(0.5);
            })],
        ),
        pdaf(
            "schema_version 99",
            1,
            "schema_version",
            vec![edit_json(m, |v| v["schema_version"] = json!(99))],
        ),
        pdaf(
            "focal-stack schema",
            1,
            "schema",
            vec![edit_json(m, |v| v["schema"] = json!("svaf-replay"))],
        ),
        pdaf(
            "view_gain 2",
            1,
            "view_gain",
            vec![edit_json(m, |v| v["view_gain"] = json!(2.0))],
        ),
        pdaf(
            "no pairs",
            1,
            "0 pairs",
            vec![edit_json(m, |v| v["pairs"] = json!([]))],
        ),
        pdaf(
            "truth extra key",
            1,
            "unknown field",
            vec![edit_json(m, |v| v["truth_depth"]["units"] = json!("D"))],
        ),
        pdaf(
            "missing left view",
            1,
            "nothere.png",
            vec![edit_json(m, |v| {
                v["pairs"][0]["left"] = json!("nothere.png")
            })],
        ),
        pdaf(
            "truncated right view",
            1,
            "pair_00_f0.00_right.png",
            vec![truncate("replay/pair_00_f0.00_right.png", 120)],
        ),
        pdaf(
            "all-black scene",
            3,
            "measured nothing",
            vec![blacken_all("replay", "pair_")],
        ),
    ]);
    out
}

fn blacken_all(dir: &'static str, prefix: &'static str) -> Setup {
    super::blacken(dir, prefix)
}

/// `pattern`, `lut`, `aperture --calib`: the JSON documents and focus maps.
fn slm() -> Vec<Case> {
    let pat = |name: &str, extra: &[&str], phrase: &str, s: Vec<Setup>| {
        let mut args = vec![
            "pattern",
            "--homography",
            "{T}/h.json",
            "--out",
            "{T}/pattern.png",
        ];
        if !extra.contains(&"--focus") && !extra.contains(&"--tilt-shift") {
            args.extend(["--tilt-shift", "0,0,1,60,0,2,0,40,1"]);
        }
        args.extend(extra);
        let mut c =
            Case::new(format!("pattern {name}"), &args, 1, phrase).with(homography("h.json"));
        for x in s {
            c = c.with(x);
        }
        c
    };
    let h = "h.json";
    let mut out = vec![
        pat(
            "--range-d 100,200",
            &["--range-d", "100,200"],
            "--range-d 100,200",
            vec![],
        ),
        pat("--range-d 4,1", &["--range-d", "4,1"], "swapped", vec![]),
        pat("--range-d 1,1", &["--range-d", "1,1"], "lo < hi", vec![]),
        pat(
            "--range-d NaN,1",
            &["--range-d", "NaN,1"],
            "--range-d",
            vec![],
        ),
        pat(
            "--range-d one value",
            &["--range-d", "1"],
            "2 values",
            vec![],
        ),
        pat(
            "--tilt-shift NaN",
            &["--tilt-shift", "NaN,0,1,60,0,2,0,40,1"],
            "--tilt-shift",
            vec![],
        ),
        pat(
            "slm_size_px 200000",
            &[],
            "slm_size_px",
            vec![edit_json(h, |v| v["slm_size_px"] = json!([200000, 200000]))],
        ),
        pat(
            "slm_size_px 40000",
            &[],
            "slm_size_px",
            vec![edit_json(h, |v| v["slm_size_px"] = json!([40000, 40000]))],
        ),
        pat(
            "slm_size_px 0",
            &[],
            "slm_size_px",
            vec![edit_json(h, |v| v["slm_size_px"] = json!([0, 10]))],
        ),
        pat(
            "camera_size_px 0",
            &[],
            "camera_size_px",
            vec![edit_json(h, |v| v["camera_size_px"] = json!([0, 0]))],
        ),
        pat(
            "homography schema_version 99",
            &[],
            "schema_version",
            vec![edit_json(h, |v| v["schema_version"] = json!(99))],
        ),
        pat(
            "homography no schema_version",
            &[],
            "schema_version",
            vec![edit_json(h, |v| {
                v.as_object_mut().unwrap().remove("schema_version");
            })],
        ),
        pat(
            "homography wrong schema",
            &[],
            "svaf-replay",
            vec![edit_json(h, |v| v["schema"] = json!("svaf-replay"))],
        ),
        pat(
            "homography no schema",
            &[],
            "schema",
            vec![edit_json(h, |v| {
                v.as_object_mut().unwrap().remove("schema");
            })],
        ),
        pat(
            "homography unknown key",
            &[],
            "unknown field `skew`",
            vec![edit_json(h, |v| v["skew"] = json!(0))],
        ),
        pat(
            "homography missing field",
            &[],
            "rms_px",
            vec![edit_json(h, |v| {
                v.as_object_mut().unwrap().remove("rms_px");
            })],
        ),
        pat(
            "homography matrix null",
            &[],
            "homography",
            vec![edit_json(h, |v| v["homography"][0][0] = json!(null))],
        ),
        pat("homography not JSON", &[], "h.json", vec![write(h, "{")]),
        pat("homography empty", &[], "h.json", vec![write(h, "")]),
        pat(
            "homography a directory",
            &[],
            "is a directory",
            vec![Box::new(|t| {
                std::fs::remove_file(t.join("h.json")).unwrap();
                std::fs::create_dir(t.join("h.json")).unwrap();
            })],
        ),
        pat(
            "grey lut wrong schema",
            &["--grey-lut", "{T}/g.json"],
            "schema",
            vec![
                grey_lut("g.json"),
                edit_json("g.json", |v| v["schema"] = json!("svaf-dioptre-lut")),
            ],
        ),
        pat(
            "grey lut unknown key",
            &["--grey-lut", "{T}/g.json"],
            "unknown field",
            vec![
                grey_lut("g.json"),
                edit_json("g.json", |v| v["note"] = json!("x")),
            ],
        ),
        pat(
            "grey lut short table",
            &["--grey-lut", "{T}/g.json"],
            "phase_to_grey",
            vec![
                grey_lut("g.json"),
                edit_json("g.json", |v| v["phase_to_grey"] = json!([0, 1, 2])),
            ],
        ),
        pat(
            "focus map .npy claiming 100000x100000",
            &["--focus", "{T}/f.npy"],
            "f.npy",
            vec![npy_claiming("f.npy", 100_000, 100_000)],
        ),
        pat(
            "focus map a directory",
            &["--focus", "{T}/fdir"],
            "is a directory",
            vec![mkdir("fdir")],
        ),
        pat(
            "focus map missing",
            &["--focus", "{T}/nomap.png"],
            "nomap.png",
            vec![],
        ),
        pat(
            "8-bit focus map without --map-scale-d",
            &["--focus", "{M}/scenes/robot/texture.png"],
            "--map-scale-d",
            vec![],
        ),
    ];
    let cal = "calib.json";
    let lut = |name: &str, phrase: &str, s: Vec<Setup>| {
        let mut c = Case::new(
            format!("lut {name}"),
            &["lut", "--calib", "{T}/calib.json", "--out-dir", "{T}/lut"],
            1,
            phrase,
        )
        .with(calibration(cal));
        for x in s {
            c = c.with(x);
        }
        c
    };
    out.extend([
        lut(
            "calib schema_version 99",
            "schema_version",
            vec![edit_json(cal, |v| v["schema_version"] = json!(99))],
        ),
        lut(
            "calib wrong schema",
            "svaf-homography",
            vec![edit_json(cal, |v| v["schema"] = json!("svaf-homography"))],
        ),
        lut("calib is a homography", "schema", vec![homography(cal)]),
        lut(
            "calib unknown key",
            "unknown field `notes`",
            vec![edit_json(cal, |v| v["notes"] = json!("x"))],
        ),
        lut(
            "calib unknown optics key",
            "unknown field `f_number`",
            vec![edit_json(cal, |v| v["optics"]["f_number"] = json!(6.8))],
        ),
        lut(
            "calib unknown parameter",
            "unknown field `c1_m2`",
            vec![edit_json(cal, |v| {
                v["parameters"]["c1_m2"] = json!({"value": 1.0, "sigma": 0.0})
            })],
        ),
        lut(
            "calib negative wavelength",
            "optics",
            vec![edit_json(cal, |v| {
                v["optics"]["wavelength_m"] = json!(-5.3e-7)
            })],
        ),
        lut(
            "calib not JSON",
            "calib.json",
            vec![write(cal, "calibration")],
        ),
        lut("calib truncated", "calib.json", vec![truncate(cal, 40)]),
        lut(
            "calib a directory",
            "is a directory",
            vec![Box::new(|t| {
                std::fs::remove_file(t.join("calib.json")).unwrap();
                std::fs::create_dir(t.join("calib.json")).unwrap();
            })],
        ),
        lut(
            "calib poor fit",
            "fit.quality",
            vec![edit_json(cal, |v| {
                v["fit"] = json!({"quality": "not_converged"})
            })],
        ),
    ]);
    out.push(Case::new(
        "lut calib missing",
        &["lut", "--calib", "{T}/none.json", "--out-dir", "{T}/lut"],
        1,
        "none.json",
    ));
    out.push(
        Case::new(
            "lut grey response without wavelength",
            &[
                "lut",
                "--grey-response",
                "{T}/r.csv",
                "--out-dir",
                "{T}/lut",
            ],
            1,
            "--response-wavelength-m",
        )
        .with(write("r.csv", "grey,phase_rad\n0,0\n255,6.2\n")),
    );
    out.push(
        Case::new(
            "aperture calib wrong schema",
            &[
                "aperture",
                "--calib",
                "{T}/calib.json",
                "--plot",
                "{T}/a.png",
            ],
            1,
            "schema",
        )
        .with(calibration(cal))
        .with(edit_json(cal, |v| v["schema"] = json!("other"))),
    );
    out
}

/// `register`, `manifest`, `evaluate` and argument errors of the rest.
fn misc() -> Vec<Case> {
    let reg = |name: &str, capture: &str, phrase: &str, s: Vec<Setup>| {
        let mut c = Case::new(
            format!("register {name}"),
            &[
                "register",
                "--pattern",
                "{M}/slm_checkerboard.png",
                "--capture",
                capture,
                "--out",
                "{T}/h.json",
            ],
            1,
            phrase,
        );
        for x in s {
            c = c.with(x);
        }
        c
    };
    let mut out = vec![
        reg(
            "truncated JPEG",
            "{T}/c.jpg",
            "truncated JPEG",
            vec![
                copy("capture_checkerboard_135deg.jpg", "c.jpg"),
                truncate("c.jpg", 30_000),
            ],
        ),
        reg("capture missing", "{T}/none.jpg", "none.jpg", vec![]),
        reg(
            "capture a directory",
            "{T}/cdir",
            "cdir",
            vec![mkdir("cdir")],
        ),
        reg(
            "capture text",
            "{T}/c.jpg",
            "c.jpg",
            vec![write("c.jpg", "no image")],
        ),
        reg(
            "capture empty",
            "{T}/c.png",
            "c.png",
            vec![write("c.png", "")],
        ),
    ];
    out.push(Case::new(
        "register orientation bogus",
        &[
            "register",
            "--pattern",
            "{M}/slm_checkerboard.png",
            "--capture",
            "{M}/capture_checkerboard_135deg.jpg",
            "--orientation",
            "sideways",
            "--out",
            "{T}/h.json",
        ],
        2,
        "--orientation",
    ));
    // `manifest`: a header (the shipped manifest without its frames) and a frame table.
    let header = |t: &std::path::Path| {
        let text =
            std::fs::read_to_string(super::measurements().join("psf_stack/manifest.toml")).unwrap();
        let head = text.split("[[frame]]").next().unwrap();
        std::fs::write(t.join("h.toml"), head).unwrap();
        std::fs::create_dir_all(t.join("d")).unwrap();
        std::fs::copy(
            super::measurements().join("psf_stack/f000.png"),
            t.join("d/f000.png"),
        )
        .unwrap();
    };
    let man = |name: &str, phrase: &str, csv: &'static str, s: Vec<Setup>| {
        let mut c = Case::new(
            format!("manifest {name}"),
            &[
                "manifest",
                "{T}/d",
                "--header",
                "{T}/h.toml",
                "--frames",
                "{T}/f.csv",
            ],
            1,
            phrase,
        )
        .with(Box::new(header))
        .with(write("f.csv", csv));
        for x in s {
            c = c.with(x);
        }
        c
    };
    let good = "file,object_diopter,ramp_cycles_per_px\nf000.png,1.0,0.0\n";
    out.extend([
        man("NaN diopter", "object_diopter", "file,object_diopter,ramp_cycles_per_px\nf000.png,NaN,0.0\n", vec![]),
        man("missing column", "ramp_cycles_per_px", "file,object_diopter\nf000.png,1.0\n", vec![]),
        man("missing file", "f999.png", "file,object_diopter,ramp_cycles_per_px\nf999.png,1.0,0.0\n", vec![]),
        man("header unknown key", "unknown field", good, vec![append("h.toml", "\n[lens]\nmake = \"x\"\n")]),
        man("header bit_depth 99", "bit_depth", good, vec![set_line("h.toml", "bit_depth", "bit_depth = 99".into())]),
        man("header with frames", "frame", good, vec![append("h.toml", "\n[[frame]]\nfile = \"f000.png\"\nobject_diopter = 1.0\nramp_cycles_per_px = 0.0\n")]),
        man("header not TOML", "h.toml", good, vec![write("h.toml", "= = =")]),
        man("frames table empty", "f.csv", "", vec![]),
    ]);
    out.push(Case::new(
        "evaluate sections bogus",
        &["evaluate", "--out", "{T}/ev", "--sections", "bogus"],
        1,
        "bogus",
    ));
    out.push(Case::new(
        "evaluate robot missing",
        &[
            "evaluate",
            "--out",
            "{T}/ev",
            "--quick",
            "--sections",
            "1",
            "--robot",
            "{T}/norobot",
        ],
        1,
        "norobot",
    ));
    out.push(Case::new("no subcommand", &[], 2, "Usage"));
    out.push(Case::new(
        "unknown subcommand",
        &["calibrate"],
        2,
        "calibrate",
    ));
    out.push(Case::new("psf without --out", &["psf"], 2, "--out"));
    out
}
