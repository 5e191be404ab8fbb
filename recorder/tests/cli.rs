//! The `recorder` binary's command line: help, and clear errors on bad input.

#![allow(clippy::unwrap_used)]

use std::process::Command;

fn recorder() -> Command {
    Command::new(env!("CARGO_BIN_EXE_recorder"))
}

#[test]
fn help_lists_the_output_and_live_options() {
    let out = recorder().arg("--help").output().unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in ["--out", "--live", "--run-id", "--connect", "--zenoh-config"] {
        assert!(text.contains(flag), "{flag} missing from:\n{text}");
    }
}

#[test]
fn output_file_is_required() {
    let out = recorder().args(["--run-id", "x"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--out <FILE.mcap>"), "{err}");
}

#[test]
fn unwritable_output_is_named() {
    let scenario = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/paper-circle.toml"
    );
    let out = recorder()
        .args([
            "--run-id",
            "cli-rec",
            "--scenario",
            scenario,
            "--out",
            "/nonexistent-dir/x.mcap",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(
        err.starts_with("recorder: error: cannot create /nonexistent-dir/x.mcap:")
            && err.contains("check that the folder exists"),
        "{err}"
    );
}
