//! Throughput of `cosim sweep` against one run at a time, measured in one bench run on the
//! shipped current sweep (sweeps/current.toml, 1 116 runs of the paper line, 800 s each).
//! `cargo bench --profile release -p cosim --bench sweep`. Target: the sweep on every core
//! reaches ≥ 1.8 × the single-run in-process step rate.
//!
//! - single run: the sweep's runs one after the other on one thread, each the bare closed
//!   loop (`inprocess::run`, no metrics: what one in-process run costs);
//! - sweep, 1 thread: the sweep's own work (scenario text, checks, loop, metrics, rows) on
//!   one worker;
//! - sweep, all cores: the whole sweep on one worker per core.
//!
//! The first two run every 4th run of the sweep (279 runs), the last all of them.

#![allow(clippy::unwrap_used)]

use cosim::sweep::{exec, Sweep};
use std::hint::black_box;
use std::time::Instant;

fn main() {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../sweeps/current.toml");
    let sweep = Sweep::from_file(std::path::Path::new(file)).unwrap();
    let all: Vec<u64> = (0..sweep.runs()).collect();
    let sample: Vec<u64> = all.iter().copied().step_by(4).collect();
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    println!(
        "sweep {}: {} runs, {} cores; single run and 1 thread over every 4th run ({} runs)",
        sweep.name,
        sweep.runs(),
        cores,
        sample.len()
    );
    println!("| what | runs | steps | wall s | runs/s | steps/s | × single run |");
    println!("|---|---:|---:|---:|---:|---:|---:|");
    let t = Instant::now();
    let mut steps = 0u64;
    for &run in &sample {
        let text = sweep
            .scenario_text(run / sweep.seeds, run % sweep.seeds)
            .unwrap();
        let s = scenario::Scenario::from_toml(&text, "bench").unwrap();
        steps += cosim::inprocess::run(&s, |r, t| {
            black_box((r, t));
            true
        })
        .unwrap();
    }
    let single_wall = t.elapsed().as_secs_f64();
    let single = steps as f64 / single_wall;
    let row = |name: &str, runs: usize, steps: f64, wall: f64| {
        println!(
            "| {name} | {runs} | {steps:.0} | {wall:.2} | {:.1} | {:.0} | {:.2} |",
            runs as f64 / wall,
            steps / wall,
            steps / wall / single
        );
    };
    row(
        "single run (bare loop), one after another",
        sample.len(),
        steps as f64,
        single_wall,
    );
    for (name, runs, threads) in [
        ("sweep, 1 thread", &sample, 1),
        ("sweep, all cores", &all, cores),
    ] {
        let t = Instant::now();
        let rows = exec::run_all(&sweep, runs, threads, &|_| {});
        let wall = t.elapsed().as_secs_f64();
        let steps: f64 = rows.iter().filter_map(|r| r.metric("steps")).sum();
        row(name, rows.len(), steps, wall);
    }
}
