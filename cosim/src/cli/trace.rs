//! `cosim trace`: join a run started by hand as its trace sink.

use super::{add_records, finish_outputs, load, open_trace};
use anyhow::Result;
use cosim::summary::SummaryBuilder;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
pub struct TraceArgs {
    /// Run id of the run to join.
    #[arg(long)]
    run_id: String,
    /// Scenario file (default: fetched from the run's queryable).
    #[arg(long, value_name = "FILE.toml")]
    scenario: Option<PathBuf>,
    #[command(flatten)]
    outputs: super::Outputs,
    #[command(flatten)]
    zenoh: bus::ZenohArgs,
}

pub fn run(args: &TraceArgs) -> Result<ExitCode> {
    let run_id = protocol::RunId::new(&args.run_id)?;
    let scenario = match &args.scenario {
        Some(p) => Some(load(p)?),
        None => None,
    };
    let start = Instant::now();
    let (s, outcome) =
        cosim::distributed::sink_only(scenario.as_ref(), &run_id, &args.zenoh, args.outputs.quiet)?;
    super::report_repair(&outcome);
    let mut trace = open_trace(args.outputs.trace.as_deref())?;
    let mut summary = SummaryBuilder::new(&s, "distributed-trace-sink");
    summary.true_current(outcome.final_current);
    let misses = outcome.end.as_ref().map(|e| e.deadline_misses).unwrap_or(0);
    let wall = start.elapsed().as_secs_f64();
    let summary = add_records(summary, &outcome.records, &mut trace, wall, misses)?;
    finish_outputs(args.outputs.summary_json.as_deref(), trace, &summary)?;
    Ok(ExitCode::SUCCESS)
}
