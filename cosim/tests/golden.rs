//! Golden traces of the corrected paper loop (ERRATA E3 feed-forward): the in-process trace
//! CSV of each shipped paper scenario, byte for byte, as a SHA-256 digest in
//! `scenarios/golden/<name>.sha256` (with its row count). The distributed and in-memory runs
//! equal the in-process one byte for byte (tests/tests/distributed.rs), so a feature that is
//! switched off must leave these digests as they are. After a deliberate change of the
//! numbers, `COSIM_BLESS=1 cargo test --release -p cosim --test golden` rewrites them.

#![allow(clippy::unwrap_used)]

use cosim::record::TRACE_HEADER;
use scenario::Scenario;
use sha2::{Digest, Sha256};

fn trace_csv(name: &str) -> (String, usize) {
    let path = format!("{}/../scenarios/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    let s = Scenario::from_file(std::path::Path::new(&path)).unwrap();
    let mut csv = String::from(TRACE_HEADER);
    csv.push('\n');
    let mut rows = 0;
    cosim::inprocess::run(&s, |r, _| {
        csv.push_str(&r.csv_row());
        csv.push('\n');
        rows += 1;
        true
    })
    .unwrap();
    (csv, rows)
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[test]
fn paper_scenarios_give_their_golden_traces() {
    let bless = std::env::var_os("COSIM_BLESS").is_some();
    for name in ["paper-line", "paper-circle", "waypoints"] {
        let (csv, rows) = trace_csv(name);
        let got = format!("{}  {rows} rows\n", hex(&Sha256::digest(csv.as_bytes())));
        let file = format!(
            "{}/../scenarios/golden/{name}.sha256",
            env!("CARGO_MANIFEST_DIR")
        );
        if bless {
            std::fs::write(&file, &got).unwrap();
            continue;
        }
        let want = std::fs::read_to_string(&file).unwrap_or_default();
        assert_eq!(
            got, want,
            "{name}: the in-process trace is not the golden one ({file}); if the change of the numbers is meant, bless it: COSIM_BLESS=1 cargo test --release -p cosim --test golden"
        );
    }
}
