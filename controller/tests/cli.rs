//! The `controller` binary's command line: help, and clear errors on bad input.

#![allow(clippy::unwrap_used)]

use std::process::Command;

fn controller() -> Command {
    Command::new(env!("CARGO_BIN_EXE_controller"))
}

#[test]
fn help_lists_the_zenoh_options() {
    let out = controller().arg("--help").output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in [
        "--run-id",
        "--scenario",
        "--connect",
        "--listen",
        "--zenoh-config",
        "--multicast-scouting",
    ] {
        assert!(text.contains(flag), "{flag} missing from:\n{text}");
    }
}

#[test]
fn bad_run_id_is_named() {
    let out = controller()
        .args(["--run-id", "a/b", "--scenario", "x.toml"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(err.trim_end(), "controller: error: run id \"a/b\" is not usable: use 1 to 64 characters from A-Z a-z 0-9 _ -");
}

#[test]
fn missing_scenario_file_is_named() {
    let out = controller()
        .args([
            "--run-id",
            "cli-missing",
            "--scenario",
            "/nonexistent/s.toml",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.starts_with("controller: error: /nonexistent/s.toml: cannot read the scenario file"),
        "{err}"
    );
}
