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
