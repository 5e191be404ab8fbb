//! The shape of the workspace, read from cargo itself: the node libraries and the recorder
//! library are free of the runtime (no zenoh, tokio or clap in what building them pulls in),
//! and no node library depends on another.

#![allow(clippy::unwrap_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

const PURE: &[&str] = &[
    "protocol",
    "vessel",
    "scenario",
    "plant",
    "observer",
    "controller",
    "recorder",
    "analysis",
    "cosim-fmu",
    "cosim-fmu-export",
    "cosim-fmu-import",
];
const NODE_LIBS: &[&str] = &["plant", "observer", "controller", "recorder"];
const RUNTIME: &[&str] = &["zenoh", "tokio", "clap"];

fn cargo() -> Command {
    let mut c = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    c
}

/// This machine's target triple (cargo metadata would otherwise want every platform's crates).
fn host() -> String {
    let rustc = std::env::var("RUSTC").unwrap_or_else(|_| "rustc".into());
    let out = Command::new(rustc).arg("-vV").output().unwrap();
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .find_map(|l| l.strip_prefix("host: "))
        .unwrap()
        .to_string()
}

/// Run cargo with `args`; its standard output.
fn cargo_output(args: &[&str]) -> Vec<u8> {
    let out = cargo().args(args).output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

fn metadata() -> serde_json::Value {
    let host = host();
    let out = cargo_output(&[
        "metadata",
        "--format-version",
        "1",
        "--offline",
        "--filter-platform",
        &host,
    ]);
    serde_json::from_slice(&out).unwrap()
}

fn is_runtime(name: &str) -> bool {
    RUNTIME.iter().any(|r| {
        name == *r || name.starts_with(&format!("{r}-")) || name.starts_with(&format!("{r}_"))
    })
}

/// Every package reached from `root` in cargo's resolve graph over normal and build
/// dependencies (features as resolved for the whole workspace: an upper bound).
fn reachable(meta: &serde_json::Value, root: &str) -> BTreeSet<String> {
    let nodes: BTreeMap<&str, &serde_json::Value> = meta["resolve"]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| (n["id"].as_str().unwrap(), n))
        .collect();
    let name_of: BTreeMap<&str, &str> = meta["packages"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| (p["id"].as_str().unwrap(), p["name"].as_str().unwrap()))
        .collect();
    let root_id = *name_of
        .iter()
        .find(|(_, n)| **n == root)
        .map(|(id, _)| id)
        .unwrap();
    let mut seen = BTreeSet::new();
    let mut stack = vec![root_id];
    while let Some(id) = stack.pop() {
        if !seen.insert(id) {
            continue;
        }
        for dep in nodes[id]["deps"].as_array().unwrap() {
            let normal = dep["dep_kinds"]
                .as_array()
                .unwrap()
                .iter()
                .any(|k| k["kind"].is_null() || k["kind"] == "build");
            if normal {
                stack.push(dep["pkg"].as_str().unwrap());
            }
        }
    }
    seen.into_iter().map(|id| name_of[id].to_string()).collect()
}

#[test]
fn node_libraries_do_not_depend_on_each_other() {
    let meta = metadata();
    for pkg in meta["packages"].as_array().unwrap() {
        let name = pkg["name"].as_str().unwrap();
        if !NODE_LIBS.contains(&name) {
            continue;
        }
        let deps: Vec<&str> = pkg["dependencies"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|d| d["kind"].is_null())
            .map(|d| d["name"].as_str().unwrap())
            .collect();
        for other in NODE_LIBS.iter().chain(&["bus", "cosim"]) {
            assert!(
                *other == name || !deps.contains(other),
                "{name} depends on {other}: node libraries share `vessel` and `protocol` only"
            );
        }
        assert!(
            !deps.iter().any(|d| d.ends_with("-node")),
            "{name} depends on a node package: {deps:?}"
        );
    }
    // The controller library cannot name the scenario (and so the true current).
    let ctrl = reachable(&meta, "controller");
    assert!(!ctrl.contains("scenario"), "{ctrl:?}");
    assert!(!reachable(&meta, "observer").contains("scenario"));
    assert!(!reachable(&meta, "plant").contains("scenario"));
}

#[test]
fn pure_libraries_pull_in_no_runtime() {
    let meta = metadata();
    for lib in [
        "protocol",
        "vessel",
        "plant",
        "observer",
        "controller",
        "scenario",
    ] {
        let bad: Vec<String> = reachable(&meta, lib)
            .into_iter()
            .filter(|n| is_runtime(n))
            .collect();
        assert!(bad.is_empty(), "{lib} pulls in {bad:?}");
    }
    // Per package, with features resolved for that package alone (what `cargo build -p`
    // builds): this is where the recorder's foxglove dependency shows it has no server.
    for lib in PURE {
        let out = cargo_output(&[
            "tree",
            "-p",
            lib,
            "-e",
            "normal,build",
            "--prefix",
            "none",
            "-f",
            "{p}",
            "--offline",
        ]);
        let text = String::from_utf8_lossy(&out);
        let names: BTreeSet<&str> = text
            .lines()
            .filter_map(|l| l.split_whitespace().next())
            .collect();
        assert!(names.contains(lib), "{lib}: {text}");
        let bad: Vec<&&str> = names.iter().filter(|n| is_runtime(n)).collect();
        assert!(bad.is_empty(), "`cargo tree -p {lib}` shows {bad:?}");
    }
    // The check can fail: the runtime crates do show under the node packages.
    let node = reachable(&meta, "plant-node");
    assert!(node.contains("zenoh") && node.contains("clap"), "{node:?}");
}

/// The Rust files under `dir` (not target folders), relative to `root`.
fn sources(root: &std::path::Path, dir: &std::path::Path, out: &mut Vec<String>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if p.is_dir() {
            if name != "target" && !name.starts_with('.') {
                sources(root, &p, out);
            }
        } else if name.ends_with(".rs") {
            out.push(p.strip_prefix(root).unwrap().display().to_string());
        }
    }
}

/// The workspace denies unsafe code; the two crates that must have it allow it, each in its
/// root file: FMI's C entry points (`fmi/export`, called by a master) and the FMU importer
/// (`fmi/import`, calling into an FMU); and the bus's cooperative scheduler allows one block
/// (`bus/src/coop.rs`: a loop's wait reaches the coroutine's yielder through a pointer). No
/// other file does.
#[test]
fn only_the_fmi_c_crates_and_the_scheduler_allow_unsafe_code() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = Vec::new();
    sources(&root, &root, &mut files);
    assert!(files.len() > 50, "{files:?}");
    let needle = concat!("allow(", "unsafe_code)");
    let allowing: Vec<&String> = files
        .iter()
        .filter(|f| {
            std::fs::read_to_string(root.join(f))
                .unwrap()
                .contains(needle)
        })
        .collect();
    let mut allowing: Vec<&str> = allowing.iter().map(|s| s.as_str()).collect();
    allowing.sort_unstable();
    assert_eq!(
        allowing,
        [
            "bus/src/coop.rs",
            "fmi/export/src/lib.rs",
            "fmi/import/src/lib.rs"
        ]
    );
}
