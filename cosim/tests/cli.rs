//! The `cosim` command line: check output, bad scenarios, and no partial outputs.

#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::Command;

fn cosim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cosim"))
}

fn scenario(name: &str) -> PathBuf {
    PathBuf::from(format!(
        "{}/../scenarios/{name}.toml",
        env!("CARGO_MANIFEST_DIR")
    ))
}

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cosim-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn check_reports_x_and_y_of_the_paper() {
    let out = cosim()
        .arg("check")
        .arg(scenario("paper-line"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(0));
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("X(U_rd) = -2.8480 m/s"), "{text}");
    assert!(text.contains("Y(U_rd) = -0.3774 1/s"), "{text}");
    assert_eq!(text.matches("ok   Assumption").count(), 6, "{text}");
}

/// Every scenario of a subfolder extends one of the paper's and writes only what differs;
/// `cosim check --resolved` prints a text that stands alone and reads as the same scenario
/// as the file; a bad value in a file of the chain is named at its own file and line.
#[test]
fn check_resolved_prints_the_merged_scenario_of_every_extending_file() {
    let root = scenario("x").parent().unwrap().to_path_buf();
    let mut extending = 0;
    for dir in std::fs::read_dir(&root).unwrap() {
        let dir = dir.unwrap().path();
        if !dir.is_dir() {
            continue;
        }
        for f in std::fs::read_dir(&dir).unwrap() {
            let f = f.unwrap().path();
            if f.extension().is_none_or(|e| e != "toml") {
                continue;
            }
            let own = std::fs::read_to_string(&f).unwrap();
            assert!(
                own.contains("extends = \"../paper-"),
                "{} does not extend a paper scenario",
                f.display()
            );
            extending += 1;
            let out = cosim()
                .args(["check", "--resolved"])
                .arg(&f)
                .output()
                .unwrap();
            assert_eq!(
                out.status.code(),
                Some(0),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            let text = String::from_utf8(out.stdout).unwrap();
            assert!(!text.contains("extends ="), "{text}");
            let resolved = scenario::Scenario::from_toml(&text, "resolved").unwrap();
            let file = scenario::Scenario::from_file(&f).unwrap();
            assert_eq!(resolved, file, "{}", f.display());
            assert_eq!(resolved.faults, file.faults, "{}", f.display());
        }
    }
    assert!(extending >= 40, "{extending} extending scenarios");
    // A bad inherited value is named where it is written.
    let dir = temp_dir("resolved");
    let base = std::fs::read_to_string(scenario("paper-line"))
        .unwrap()
        .replace("k_r = 0.1", "k_r = -0.1");
    std::fs::write(dir.join("base.toml"), &base).unwrap();
    std::fs::create_dir_all(dir.join("sub")).unwrap();
    let child = dir.join("sub/child.toml");
    std::fs::write(&child, "extends = \"../base.toml\"\nname = \"child\"\n").unwrap();
    let out = cosim()
        .args(["check", "--resolved"])
        .arg(&child)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    let line = base.lines().position(|l| l.starts_with("k_r")).unwrap() + 1;
    assert!(
        err.contains(&format!("base.toml:{line}: key `controller.k_r`: must be")),
        "{err}"
    );
    assert!(out.stdout.is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Run `cosim run` on a modified paper scenario; return (exit code, stderr, files left).
fn run_broken(
    tag: &str,
    edit: impl Fn(String) -> String,
    in_process: bool,
) -> (Option<i32>, String, usize) {
    let dir = temp_dir(tag);
    let text = edit(std::fs::read_to_string(scenario("paper-circle")).unwrap());
    let file = dir.join("broken.toml");
    std::fs::write(&file, text).unwrap();
    let mut cmd = cosim();
    cmd.arg("run")
        .arg(&file)
        .arg("--trace")
        .arg(dir.join("t.csv"));
    cmd.arg("--summary-json")
        .arg(dir.join("s.json"))
        .arg("--quiet");
    if in_process {
        cmd.arg("--in-process");
    }
    let out = cmd.output().unwrap();
    let left = std::fs::read_dir(&dir).unwrap().count() - 1; // minus the scenario itself
    let _ = std::fs::remove_dir_all(&dir);
    (
        out.status.code(),
        String::from_utf8(out.stderr).unwrap(),
        left,
    )
}

#[test]
fn typo_in_a_key_is_one_line_naming_file_line_and_key() {
    for in_process in [true, false] {
        let (code, err, left) = run_broken(
            "typo",
            |t| t.replace("k_psi = 0.04", "k_psii = 0.04"),
            in_process,
        );
        assert_eq!(code, Some(2), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(err.starts_with("error: "), "{err}");
        assert!(
            err.contains("broken.toml:47: key `k_psii`: unknown field `k_psii`"),
            "{err}"
        );
        assert_eq!(left, 0, "no output files");
    }
}

#[test]
fn impossible_speed_names_the_assumption() {
    for in_process in [true, false] {
        let (code, err, left) =
            run_broken("urd", |t| t.replace("u_rd = 5.0", "u_rd = 3.0"), in_process);
        assert_eq!(code, Some(2), "{err}");
        assert_eq!(
            err.trim_end(),
            "error: V_max = 4 m/s violates Assumption 7: needs V_max < 3.0 m/s"
        );
        assert_eq!(left, 0);
    }
}

#[test]
fn bad_value_names_the_key() {
    let (code, err, left) = run_broken("neg", |t| t.replace("h = 0.05", "h = -0.05"), true);
    assert_eq!(code, Some(2));
    assert!(
        err.contains("broken.toml:12: key `time.h`: must be a finite number > 0, got -0.05"),
        "{err}"
    );
    assert_eq!(left, 0);
}

#[test]
fn check_fails_on_a_violated_assumption() {
    let dir = temp_dir("check");
    let file = dir.join("d.toml");
    let text = std::fs::read_to_string(scenario("paper-circle"))
        .unwrap()
        .replace("delta = 50.0", "delta = 5.0");
    std::fs::write(&file, text).unwrap();
    let out = cosim().arg("check").arg(&file).output().unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8(out.stderr).unwrap();
    assert_eq!(
        err.trim_end(),
        "error: Δ = 5 m violates Assumption 9: needs Δ > 12.0 m"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// `cosim … | head`: standard output closed by its reader. The command stops quietly with
/// 141 (what a shell shows for a tool a closed pipe ended), panics not, and what it wrote to
/// files before is complete.
#[test]
fn a_closed_standard_output_ends_the_command_quietly() {
    // The exit code and standard error of `cosim ARGS` writing into a pipe without reader.
    let closed = |args: &[&std::ffi::OsStr]| {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = cosim().args(args).stdout(writer).output().unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let line = scenario("paper-line");
    assert_eq!(
        closed(&["check".as_ref(), line.as_os_str()]),
        (Some(141), String::new())
    );
    let dir = temp_dir("closed-stdout");
    let trace = dir.join("trace.csv");
    let run = ["run", "--in-process", "--quiet", "--trace"].map(std::ffi::OsStr::new);
    let args: Vec<&std::ffi::OsStr> = run
        .into_iter()
        .chain([trace.as_os_str(), line.as_os_str()])
        .collect();
    assert_eq!(closed(&args), (Some(141), String::new()));
    // The paper line: 800 s at h = 0.05 s, a header and one row per step 0 … 16 000.
    let rows = std::fs::read_to_string(&trace).unwrap().lines().count();
    assert_eq!(rows, 1 + 16_001);
    let _ = std::fs::remove_dir_all(&dir);
}
