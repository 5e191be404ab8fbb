//! `cosim`: check a scenario, run it in-process or as separate processes over zenoh, and
//! read what a run recorded. This file only parses the command line and dispatches: each
//! subcommand lives in its own module under `cli/`.

mod cli;

use clap::{Parser, Subcommand};
use cli::{campaign, certs, check, compare, fmu, replay, report, run, sweep, trace};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "cosim",
    version,
    about = "Path-following co-simulation (Moe et al., ACC 2014)"
)]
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
        /// Print the scenario with its `extends` chain merged (what the nodes run and the
        /// recorder keeps), after checking it parses.
        #[arg(long)]
        resolved: bool,
    },
    /// Run a scenario.
    Run(run::RunArgs),
    /// Summarise a recorded run (MCAP): errors, losses, events; export its trace and plots.
    Report(report::ReportArgs),
    /// Join a run as its trace sink (node `trace`) and write its trace and summary; for
    /// nodes started by hand (start the plant with `--require trace`).
    Trace(trace::TraceArgs),
    /// Run a zenoh router (until Ctrl-C): nodes on several hosts connect to it, in client
    /// mode every message goes through it. Default listen endpoint tcp/0.0.0.0:7447.
    Router {
        #[command(flatten)]
        zenoh: bus::ZenohArgs,
    },
    /// Runs side by side (e.g. the Moe law against ILOS and ALOS): one table of metrics and
    /// overlay figures. Each input is a scenario (run in-process) or a recorded run (MCAP).
    Compare(compare::CompareArgs),
    /// Feed a node's logged inputs into today's library and compare its outputs with the logged
    /// ones: the first divergent step and the largest difference per field. Exit 1 beyond the
    /// tolerance (default 0: bit for bit).
    Replay(replay::ReplayArgs),
    /// Many runs of a base scenario over axes of its keys, on every core: one row per run
    /// (runs.csv), percentiles and success rate per grid point (summary.csv), figures.
    /// `--shard I/N` runs one slice; `cosim sweep merge` joins the slices.
    Sweep(sweep::SweepArgs),
    /// A generated fault campaign: N random mixtures of the fault catalogue from one seed,
    /// each run between real processes and checked against every invariant (ends cleanly,
    /// trace = in-memory run or, with process faults, = a second run; recording complete,
    /// every fault counted, no process left).
    /// Mixtures that break one are kept as scenario files in OUT/violations/. Exit 1 if any.
    Campaign(campaign::CampaignArgs),
    /// Make a certificate authority and one certificate per node for mutual TLS
    /// (`--tls-certs DIR` on every node). Keeps an existing CA in DIR.
    Certs(certs::CertsArgs),
    /// FMI co-simulation: `cosim fmu export <plant|observer|controller> --scenario S --out
    /// F.fmu` packs a node as an FMI 2.0 co-simulation FMU; `cosim fmu check F.fmu --role R`
    /// checks a foreign FMU for a role before a run (docs/fmi.md).
    Fmu(fmu::FmuArgs),
}

fn main() -> ExitCode {
    let result = match Cli::parse().command {
        Cmd::Check { scenario, resolved } => check::run(&scenario, resolved),
        Cmd::Run(args) => run::run(&args),
        Cmd::Trace(args) => trace::run(&args),
        Cmd::Report(args) => report::run(&args),
        Cmd::Router { zenoh } => {
            cosim::router::serve(&zenoh, bus::stop_flag()).map(|()| ExitCode::SUCCESS)
        }
        Cmd::Compare(args) => compare::run(&args),
        Cmd::Sweep(args) => sweep::run(&args),
        Cmd::Campaign(args) => campaign::run(&args),
        Cmd::Replay(args) => replay::run(&args),
        Cmd::Certs(args) => certs::run(&args),
        Cmd::Fmu(args) => fmu::run(&args),
    };
    cli::exit_code(result)
}
