//! `cosim`: check a scenario, run it in-process or as separate processes over zenoh.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use controller::assumptions;
use cosim::metrics::{Summary, SummaryBuilder};
use cosim::progress::Progress;
use cosim::record::{write_atomic, TraceWriter};
use protocol::Scenario;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "cosim", version, about = "Path-following co-simulation (Moe et al., ACC 2014)")]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Print X(U_rd), Y(U_rd), κ_max and every assumption with its margin.
    Check {
        /// Scenario file (TOML).
        scenario: PathBuf,
    },
    /// Run a scenario.
    Run(RunArgs),
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// Run plant, observer and controller in this process instead of as separate processes.
    #[arg(long)]
    in_process: bool,
    /// Write one CSV row per control step.
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    /// Write the run summary as JSON.
    #[arg(long, value_name = "FILE.json")]
    summary_json: Option<PathBuf>,
    /// No progress line.
    #[arg(long, short)]
    quiet: bool,
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            // One line: the outermost context and its causes.
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Cmd::Check { scenario } => check(&scenario),
        Cmd::Run(args) => run_scenario(&args),
    }
}

fn load(path: &std::path::Path) -> Result<Scenario> {
    Ok(Scenario::from_file(path)?)
}

fn check(path: &std::path::Path) -> Result<ExitCode> {
    let s = load(path)?;
    let r = assumptions::evaluate(&s)?;
    println!("scenario {} ({})", s.name, path.display());
    println!("X(U_rd) = {:.4} m/s at U_rd = {} m/s", r.x_urd, s.u_rd);
    println!("Y(U_rd) = {:.4} 1/s", r.y_urd);
    println!("κ_max   = {:.6} 1/m", r.kappa_max);
    let mut ok = true;
    for c in &r.checks {
        let status = if c.holds { "ok  " } else { "FAIL" };
        ok &= c.holds;
        println!(
            "{status} {:<13} {:>8} = {:<10.6} {} {:<10.6} margin {:+.6} {}",
            c.assumption,
            c.quantity,
            c.value,
            c.op,
            c.bound,
            c.margin(),
            c.unit
        );
    }
    if let Some(c) = r.first_violation() {
        eprintln!("error: {}", c.violation());
    }
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::from(1) })
}

fn run_scenario(args: &RunArgs) -> Result<ExitCode> {
    let s = load(&args.scenario)?;
    assumptions::require(&s)?;
    if !args.in_process {
        anyhow::bail!("the distributed runtime is not built yet: add --in-process");
    }
    let start = Instant::now();
    let mut trace = match &args.trace {
        Some(p) => Some(TraceWriter::create(p).with_context(|| format!("cannot write the trace {}", p.display()))?),
        None => None,
    };
    let mut summary = SummaryBuilder::new(&s, "in-process");
    let mut progress = Progress::new(s.duration, args.quiet);
    let mut io_error = None;
    cosim::inprocess::run(&s, |rec, _truth| {
        summary.add(rec);
        progress.update(rec.t, rec.step + 1);
        if let Some(t) = trace.as_mut() {
            if let Err(e) = t.write(rec) {
                io_error = Some(e);
                return false;
            }
        }
        true
    })?;
    progress.finish();
    if let Some(e) = io_error {
        if let Some(t) = trace {
            t.abandon();
        }
        return Err(e).context("cannot write the trace");
    }
    let summary = summary.finish(start.elapsed().as_secs_f64(), 0);
    finish_outputs(args, trace, &summary)?;
    Ok(ExitCode::SUCCESS)
}

fn finish_outputs(args: &RunArgs, trace: Option<TraceWriter>, summary: &Summary) -> Result<()> {
    if let Some(t) = trace {
        t.finish().context("cannot finish the trace")?;
    }
    if let Some(p) = &args.summary_json {
        let json = serde_json::to_string_pretty(summary)?;
        write_atomic(p, json.as_bytes()).with_context(|| format!("cannot write {}", p.display()))?;
    }
    print_summary(summary);
    Ok(())
}

fn print_summary(s: &Summary) {
    println!(
        "{} ({}): {} steps, {:.1} s simulated in {:.3} s wall ({:.0} steps/s)",
        s.scenario, s.mode, s.steps, s.sim_time_s, s.wall_time_s, s.steps_per_s
    );
    let on_path = s
        .time_to_path_s
        .map(|t| format!("{t:.2} s"))
        .unwrap_or_else(|| "never".into());
    println!(
        "  final x_b/f = {:.4} m, y_b/f = {:.4} m, u_r = {:.4} m/s; on the path (|y_b/f| < 1 m) from {on_path}",
        s.final_x_bf, s.final_y_bf, s.final_u_r
    );
    println!(
        "  RMS y_b/f over the last 100 s = {:.4} m; V̂ = ({:.4}, {:.4}) m/s, |V̂ − V_c| = {:.4} m/s; saturated steps {}, deadline misses {}",
        s.rms_y_bf_last_100s, s.final_vx_hat, s.final_vy_hat, s.final_current_error, s.saturated_steps, s.deadline_misses
    );
}
