//! The subcommands of `cosim`, one module each, and what they share: standard output that
//! may be a pipe closed early (`cosim report run.mcap | head`), the exit code of an error,
//! and the run summary's outputs.

use anyhow::{Context, Result};
use cosim::record::{write_atomic, StepRecord, TraceWriter};
use cosim::summary::{Summary, SummaryBuilder};
use scenario::Scenario;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// `println!` that returns an error instead of panicking when standard output is closed:
/// `say!(...)?`.
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::cli::write_out(&format!("{}\n", format_args!($($arg)*)))
    };
}

pub mod campaign;
pub mod certs;
pub mod check;
pub mod compare;
pub mod fmu;
pub mod replay;
pub mod report;
pub mod run;
pub mod sweep;
pub mod trace;

/// Standard output was closed by its reader (`| head`): the command stops quietly, as Unix
/// tools do.
#[derive(Debug, thiserror::Error)]
#[error("standard output was closed")]
pub struct StdoutClosed;

/// Write `text` to standard output, now.
pub fn write_out(text: &str) -> Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Err(StdoutClosed.into()),
        Err(e) => Err(anyhow::Error::new(e).context("cannot write to standard output")),
    }
}

/// The process's exit: an error in one line on standard error, exit 1 for a run that
/// failed (like one whose nodes exited with an error), 2 for anything else; a closed
/// standard output exits quietly with 141 (128 + SIGPIPE, what a shell shows for a tool
/// that a closed pipe ended).
pub fn exit_code(result: Result<ExitCode>) -> ExitCode {
    match result {
        Ok(code) => code,
        Err(e) if e.is::<StdoutClosed>() => ExitCode::from(141),
        Err(e) => {
            // One line: the outermost context and its causes.
            bus::eline!("error: {e:#}");
            if e.is::<cosim::run::RunFailed>() {
                ExitCode::from(1)
            } else {
                ExitCode::from(2)
            }
        }
    }
}

/// What a run writes besides its recording (`cosim run`, `cosim trace`).
#[derive(clap::Args)]
pub struct Outputs {
    /// Write one CSV row per control step.
    #[arg(long, value_name = "FILE.csv")]
    pub trace: Option<PathBuf>,
    /// Write the run summary as JSON.
    #[arg(long, value_name = "FILE.json")]
    pub summary_json: Option<PathBuf>,
    /// No progress line.
    #[arg(long, short)]
    pub quiet: bool,
}

pub fn load(path: &Path) -> Result<Scenario> {
    Ok(Scenario::from_file(path)?)
}

/// Start a trace file (written under a temporary name until it is finished).
pub fn open_trace(path: Option<&Path>) -> Result<Option<TraceWriter>> {
    path.map(|p| {
        TraceWriter::create(p).with_context(|| format!("cannot write the trace {}", p.display()))
    })
    .transpose()
}

/// Feed records to the summary and the trace.
pub fn add_records(
    mut summary: SummaryBuilder,
    records: &[StepRecord],
    trace: &mut Option<TraceWriter>,
    wall_s: f64,
    deadline_misses: u64,
) -> Result<Summary> {
    for r in records {
        summary.add(r);
        if let Some(t) = trace.as_mut() {
            t.write(r).context("cannot write the trace")?;
        }
    }
    Ok(summary.finish(wall_s, deadline_misses))
}

/// Finish the trace, write the summary JSON and print the summary.
/// Say what the trace sink fetched from the publishers' caches, and warn of the holes it
/// could not fill (their rows hold the values before them, or are left out).
pub fn report_repair(outcome: &cosim::run::Outcome) {
    if outcome.recovered > 0 {
        bus::eline!(
            "trace sink: {} messages of the loop that did not arrive live were fetched from the publishers' caches",
            outcome.recovered
        );
    }
    if !outcome.holes.is_empty() {
        let holes: Vec<String> = outcome
            .holes
            .iter()
            .map(|(key, n)| format!("{key} {n}"))
            .collect();
        bus::eline!(
            "warning: trace sink: messages of the loop never arrived and no cache gave them back ({}): their rows are left out of the trace, or hold the estimate before them",
            holes.join(", ")
        );
    }
}

pub fn finish_outputs(
    summary_json: Option<&Path>,
    trace: Option<TraceWriter>,
    summary: &Summary,
) -> Result<()> {
    if let Some(t) = trace {
        t.finish().context("cannot finish the trace")?;
    }
    if let Some(p) = summary_json {
        let json = serde_json::to_string_pretty(summary)?;
        write_atomic(p, json.as_bytes())
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    write_out(&summary_text(summary))
}

/// The summary's three lines.
fn summary_text(s: &Summary) -> String {
    let on_path = s
        .time_to_path_s
        .map(|t| format!("{t:.2} s"))
        .unwrap_or_else(|| "never".into());
    format!(
        "{} ({}): {} steps, {:.1} s simulated in {:.3} s wall ({:.0} steps/s)\n  final x_b/f = {:.4} m, y_b/f = {:.4} m, u_r = {:.4} m/s; on the path (|y_b/f| < 1 m) from {on_path}\n  RMS y_b/f over the last 100 s = {:.4} m; V̂ = ({:.4}, {:.4}) m/s, |V̂ − V_c| = {:.4} m/s; saturated steps {}, deadline misses {}\n",
        s.scenario,
        s.mode,
        s.steps,
        s.sim_time_s,
        s.wall_time_s,
        s.steps_per_s,
        s.final_x_bf,
        s.final_y_bf,
        s.final_u_r,
        s.rms_y_bf_last_100s,
        s.final_vx_hat,
        s.final_vy_hat,
        s.final_current_error,
        s.saturated_steps,
        s.deadline_misses
    )
}
