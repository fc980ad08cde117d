//! The corpus's SLM and tool cases: patterns, LUTs, registration, manifests and evaluation.

use super::cases_data::{calibration, grey_lut, homography, npy_claiming};
use super::{append, copy, edit_json, mkdir, set_line, truncate, write, Case, Setup};
use serde_json::json;

pub fn all() -> Vec<Case> {
    let mut v = slm();
    v.extend(lut_cases());
    v.extend(misc());
    v.extend(manifest_cases());
    v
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
    let out = vec![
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
    out
}

/// `lut` and `aperture --calib`: the calibration document with one thing wrong.
fn lut_cases() -> Vec<Case> {
    let mut out = Vec::new();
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
    out
}

/// `manifest`: a header and a frame table with one thing wrong.
fn manifest_cases() -> Vec<Case> {
    let mut out = Vec::new();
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
