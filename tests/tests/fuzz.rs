//! A short run of the fuzz targets in CI (the full million is `scripts/fuzz`): no input
//! panics any decode entry point or the scenario parser.

#![allow(clippy::unwrap_used)]

use cosim_tests::fuzz;

#[test]
fn arbitrary_bytes_never_panic_a_decoder() {
    let t = fuzz::decoders(7, 20_000);
    assert_eq!(t.panics, 0, "{:?}", t.first_panic);
    assert_eq!(t.inputs, 20_000);
    // The mutations keep some inputs valid and break many (a quarter is random bytes, a
    // quarter is damaged after sealing, which the checksum rejects; the rest is damaged and
    // sealed again, so the decoders behind the checksum see it, and its header often still
    // reads): both paths are exercised.
    assert!(t.accepted > 100 && t.rejected > 8_000, "{t:?}");
}

#[test]
fn arbitrary_text_never_panics_the_scenario_parser() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios");
    let files: Vec<String> = [
        "paper-circle",
        "paper-line",
        "waypoints",
        "faults/bad-day",
        "faults/restart-controller",
    ]
    .iter()
    .map(|n| {
        scenario::Source::read(std::path::Path::new(&format!("{dir}/{n}.toml")))
            .unwrap()
            .toml
    })
    .collect();
    let t = fuzz::scenarios(7, 5_000, &files);
    assert_eq!((t.panics, t.bad_errors), (0, 0), "{:?}", t.first_panic);
    assert!(t.accepted > 50 && t.rejected > 1_000, "{t:?}");
}
