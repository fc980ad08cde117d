//! Helpers shared by the CLI test modules.

use std::process::Command;

/// The `svaf-calib` binary under test.
pub fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_svaf-calib"))
}

/// Run `svaf-calib args`, require success, and return its stdout.
pub fn run_ok(args: &[&str]) -> String {
    let o = bin().args(args).output().unwrap();
    assert!(
        o.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A `calib.json` `fit` block has every common key (`svaf_calib::fit::COMMON_FIT_KEYS`), and
/// its correlation matrix is square over `parameter_names` with a unit diagonal.
pub fn assert_common_fit_block(cal: &serde_json::Value, kind: &str) {
    let fit = &cal["fit"];
    for k in svaf_calib::fit::COMMON_FIT_KEYS {
        assert!(
            !fit[k].is_null(),
            "fit.{k} missing from the {kind} fit block"
        );
    }
    assert_eq!(fit["kind"], kind);
    let n = fit["parameter_names"].as_array().unwrap().len();
    let corr = fit["correlation"].as_array().unwrap();
    assert!(
        n > 0 && corr.len() == n,
        "{} rows for {n} names",
        corr.len()
    );
    for (i, row) in corr.iter().enumerate() {
        let row = row.as_array().unwrap();
        assert_eq!(row.len(), n);
        assert!((row[i].as_f64().unwrap() - 1.0).abs() < 1e-9);
        assert!(row.iter().all(|c| c.as_f64().unwrap().abs() <= 1.0 + 1e-9));
    }
}
