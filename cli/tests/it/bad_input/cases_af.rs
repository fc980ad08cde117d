//! The corpus's autofocus cases: CDAF and PDAF replay folders with one thing wrong, and scenes
//! with nothing to measure.

use super::{copy, edit_json, mkdir, truncate, write, Case, Setup};
use serde_json::json;

pub fn all() -> Vec<Case> {
    let mut v = replays();
    v.extend(pdaf());
    for (cmd, flag) in [
        ("cdaf", "--scene"),
        ("pdaf", "--scene"),
        ("pdaf", "--sequence"),
    ] {
        v.push(Case::new(
            format!("{cmd} {flag} missing"),
            &["autofocus", cmd, flag, "{T}/noscene", "--out", "{T}/af"],
            1,
            "noscene",
        ));
    }
    v.push(
        Case::new(
            "cdaf --scene without its depth map",
            &[
                "autofocus",
                "cdaf",
                "--scene",
                "{T}/scene",
                "--out",
                "{T}/af",
            ],
            1,
            "diopter.png",
        )
        .with(copy("scenes/robot/texture.png", "scene/texture.png")),
    );
    v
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
            "`captures[0].exposure`",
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
    out
}

/// PDAF replay folders with one thing wrong, and a black scene.
fn pdaf() -> Vec<Case> {
    let m = "replay/manifest.json";
    let mut out = Vec::new();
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
            "`truth_depth.units`",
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
