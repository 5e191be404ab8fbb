//! What the fault layer costs when no fault is configured: the paper circle's node loops
//! taking turns on one thread over the in-memory transport (the fastest lockstep there is, so the layer's share
//! is largest there), with every node's transport wrapped in the fault layer (no faults) and
//! without a layer at all, 12 runs each in rotating order; then the same with a fault configured
//! that never acts on a message (its window is past the end of the run) and with the 10 %
//! drop of the catalogue. Prints a table.
//!
//! `cargo bench --profile release -p cosim --bench faults`

#![allow(clippy::unwrap_used)]

use anyhow::Result;
use protocol::{RunId, ScenarioText};
use scenario::Scenario;

fn load(rel: &str, extra: &str) -> Result<(Scenario, ScenarioText)> {
    let path = format!("{}/../scenarios/{rel}", env!("CARGO_MANIFEST_DIR"));
    let toml = scenario::Source::read(std::path::Path::new(&path))?.toml + extra;
    let s = Scenario::from_toml(&toml, &path)?;
    Ok((s, ScenarioText { origin: path, toml }))
}

fn steps_per_s(s: &Scenario, t: &ScenarioText, layer: bool, i: usize) -> Result<f64> {
    let opts = cosim::memory::Options {
        run_id: RunId::new(&format!("bench-faults-{}-{i}", std::process::id()))?,
        record: None,
        quiet: true,
    };
    let out = cosim::memory::run_with(s, t, &opts, layer)?;
    Ok(out.records.len() as f64 / out.stepping_wall_s)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() -> Result<()> {
    const RUNS: usize = 12;
    let (plain, text) = load("paper-circle.toml", "")?;
    let (inactive, itext) = load(
        "paper-circle.toml",
        "\n[[faults]]\nkind = \"drop\"\nstart = 799.0\nend = 900.0\ntopic = \"controller/command\"\nprobability = 0.0\n",
    )?;
    let (drop, dtext) = load("faults/drop-10.toml", "")?;
    let cases: [(&Scenario, &ScenarioText, bool); 4] = [
        (&plain, &text, false),
        (&plain, &text, true),
        (&inactive, &itext, true),
        (&drop, &dtext, true),
    ];
    let mut rates: [Vec<f64>; 4] = Default::default();
    for i in 0..RUNS {
        // Rotate the order each round: on a shared machine the position in a round matters.
        for j in 0..cases.len() {
            let c = (i + j) % cases.len();
            let (s, t, layer) = cases[c];
            rates[c].push(steps_per_s(s, t, layer, i * cases.len() + j)?);
        }
    }
    let [a, b, c, d] = rates.map(median);
    println!("| in-memory lockstep, paper circle (median of {RUNS}, order rotating) | steps/s | vs no layer |");
    println!("|---|---:|---:|");
    println!("| no fault layer | {a:.0} | — |");
    println!(
        "| fault layer, no faults configured | {b:.0} | {:+.1} % |",
        100.0 * (b / a - 1.0)
    );
    println!(
        "| fault layer, one fault that never acts | {c:.0} | {:+.1} % |",
        100.0 * (c / a - 1.0)
    );
    println!(
        "| fault layer, 10 % drop on every link | {d:.0} | {:+.1} % |",
        100.0 * (d / a - 1.0)
    );
    Ok(())
}
