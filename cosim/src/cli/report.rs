//! `cosim report`: what a recorded run did, with its trace and figures.

use super::{add_records, open_trace, write_out};
use anyhow::{Context, Result};
use cosim::summary::SummaryBuilder;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct ReportArgs {
    /// The log.
    file: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Write PNG figures (track, errors, surge, heading, current, thrust, rudder) here.
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Write the trace CSV (same format as `cosim run --trace`) from the recorded messages.
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
}

pub fn run(args: &ReportArgs) -> Result<ExitCode> {
    let rec = cosim::report::open(&args.file)?;
    let report = cosim::report::build(&rec);
    let mut trace = open_trace(args.trace.as_deref())?;
    add_records(
        SummaryBuilder::new(&rec.scenario, "recorded"),
        &rec.records,
        &mut trace,
        0.0,
        0,
    )?;
    if let Some(t) = trace {
        t.finish().context("cannot finish the trace")?;
    }
    if let Some(dir) = &args.plots {
        let truths: Vec<protocol::Truth> = rec.log.truths.iter().map(|e| e.body).collect();
        let files = cosim::plots::write_all(dir, &rec.scenario, &rec.records, &truths)?;
        if !args.json {
            say!("wrote {} figures into {}", files.len(), dir.display())?;
        }
    }
    if args.json {
        say!("{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        write_out(&cosim::report::render(&report))?;
    }
    Ok(ExitCode::SUCCESS)
}
