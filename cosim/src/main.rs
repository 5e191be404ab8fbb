//! `cosim`: check a scenario, run it in-process or as separate processes over zenoh.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use cosim::metrics::{Summary, SummaryBuilder};
use cosim::progress::Progress;
use cosim::record::{write_atomic, TraceWriter};
use scenario::{assumptions, Scenario};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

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
    },
    /// Run a scenario.
    Run(RunArgs),
    /// Summarise a recorded run (MCAP): errors, losses, events; export its trace and plots.
    Report(ReportArgs),
    /// Join a run as its trace sink (node `trace`) and write its trace and summary; for
    /// nodes started by hand (start the plant with `--require trace`).
    Trace(TraceArgs),
    /// Run a zenoh router (until Ctrl-C): nodes on several hosts connect to it, in client
    /// mode every message goes through it. Default listen endpoint tcp/0.0.0.0:7447.
    Router {
        #[command(flatten)]
        zenoh: bus::ZenohArgs,
    },
    /// Runs side by side (e.g. the Moe law against ILOS and ALOS): one table of metrics and
    /// overlay figures. Each input is a scenario (run in-process) or a recorded run (MCAP).
    Compare(CompareArgs),
    /// Feed a node's logged inputs into today's library and compare its outputs with the logged
    /// ones: the first divergent step and the largest difference per field. Exit 1 beyond the
    /// tolerance (default 0: bit for bit).
    Replay(ReplayArgs),
    /// Many runs of a base scenario over axes of its keys, on every core: one row per run
    /// (runs.csv), percentiles and success rate per grid point (summary.csv), figures.
    /// `--shard I/N` runs one slice; `cosim sweep merge` joins the slices.
    Sweep(SweepArgs),
    /// A generated fault campaign: N random mixtures of the fault catalogue from one seed,
    /// each run between real processes and checked against every invariant (ends cleanly,
    /// trace = in-memory run or, with process faults, = a second run; recording complete,
    /// every fault counted, no process left).
    /// Mixtures that break one are kept as scenario files in OUT/violations/. Exit 1 if any.
    Campaign(CampaignArgs),
    /// Make a certificate authority and one certificate per node for mutual TLS
    /// (`--tls-certs DIR` on every node). Keeps an existing CA in DIR.
    Certs(CertsArgs),
}

#[derive(clap::Args)]
struct CompareArgs {
    /// Scenario files (.toml, run in-process) or recorded runs (.mcap), on one path.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Write compare-track.png, compare-cross-track.png and compare-rudder.png here.
    #[arg(long, value_name = "DIR")]
    plots: Option<PathBuf>,
    /// Print the metrics as JSON instead of the table.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct ReplayArgs {
    /// The recorded run (MCAP).
    file: PathBuf,
    /// The node to replay.
    #[arg(long, value_parser = ["controller", "observer"])]
    node: String,
    /// Largest difference allowed per output, in its unit (0: bit for bit).
    #[arg(long, default_value_t = 0.0)]
    tolerance: f64,
    /// Replay with a changed gain, e.g. `--set k_psi=0.05` (repeatable): where does today's
    /// choice depart from the recorded run?
    #[arg(long, value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Print the result as JSON.
    #[arg(long)]
    json: bool,
    /// Feed the node what was sent (the logged messages into the library as they are)
    /// instead of what it received through the recorded scenario's fault plan.
    #[arg(long)]
    no_faults: bool,
}

#[derive(clap::Args)]
struct CampaignArgs {
    /// Mixtures to draw and run.
    n: u64,
    /// Seed of the draws: the same seed gives the same mixtures.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run mixtures FROM … FROM + N − 1 of the seed (to split a long campaign).
    #[arg(long, default_value_t = 0)]
    from: u64,
    /// Output folder (default runs/campaign-<seed>).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Keep the traces and recordings of the mixtures that broke nothing.
    #[arg(long)]
    keep: bool,
}

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
struct SweepArgs {
    #[command(subcommand)]
    merge: Option<SweepCmd>,
    /// The sweep file (TOML; see sweeps/README.md).
    #[arg(required = true)]
    file: Option<PathBuf>,
    /// Output folder (default runs/sweeps/<name>, and …/shard-I-of-N for a shard).
    #[arg(long, value_name = "DIR")]
    out: Option<PathBuf>,
    /// Run only slice I of N (runs with index mod N = I − 1), for a cluster's job array;
    /// join the slices with `cosim sweep merge`.
    #[arg(long, value_name = "I/N")]
    shard: Option<String>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    threads: Option<usize>,
    /// No progress bar.
    #[arg(long, short)]
    quiet: bool,
}

#[derive(Subcommand)]
enum SweepCmd {
    /// Join the outputs of every shard of a sweep into the whole sweep's outputs (equal, byte
    /// for byte, to one unsharded run).
    Merge {
        /// Output folder of the whole sweep.
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// The shards' output folders.
        #[arg(required = true)]
        shards: Vec<PathBuf>,
    },
}

#[derive(clap::Args)]
struct CertsArgs {
    /// Folder to write ca.pem, ca.key and <node>.pem, <node>.key into.
    dir: PathBuf,
    /// Comma-separated names: each becomes a certificate's common name (what access control
    /// matches) and its file name.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "plant,observer,controller,recorder,trace,router"
    )]
    nodes: Vec<String>,
    /// Addresses or host names the certificates are valid for, besides localhost and
    /// 127.0.0.1: every address others dial (repeatable, or comma-separated).
    #[arg(long, value_delimiter = ',', value_name = "ADDR")]
    san: Vec<String>,
    /// Common name of a new CA.
    #[arg(long, default_value = "cosim CA")]
    ca_name: String,
}

#[derive(clap::Args)]
struct ReportArgs {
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

#[derive(clap::Args)]
struct TraceArgs {
    /// Run id of the run to join.
    #[arg(long)]
    run_id: String,
    /// Scenario file (default: fetched from the run's queryable).
    #[arg(long, value_name = "FILE.toml")]
    scenario: Option<PathBuf>,
    /// Write one CSV row per control step.
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    /// Write the run summary as JSON.
    #[arg(long, value_name = "FILE.json")]
    summary_json: Option<PathBuf>,
    /// No progress line.
    #[arg(long, short)]
    quiet: bool,
    #[command(flatten)]
    zenoh: bus::ZenohArgs,
}

#[derive(clap::Args)]
struct RunArgs {
    /// Scenario file (TOML).
    scenario: PathBuf,
    /// Run plant, observer and controller in one loop in this process instead of as
    /// separate processes.
    #[arg(long, conflicts_with = "in_memory")]
    in_process: bool,
    /// Run the node loops on threads of this process over the in-memory transport (the same
    /// code as the separate processes, without zenoh).
    #[arg(long)]
    in_memory: bool,
    /// Write one CSV row per control step.
    #[arg(long, value_name = "FILE.csv")]
    trace: Option<PathBuf>,
    /// Write the run summary as JSON.
    #[arg(long, value_name = "FILE.json")]
    summary_json: Option<PathBuf>,
    /// No progress line.
    #[arg(long, short)]
    quiet: bool,
    /// Run id (default: derived from the scenario name, process id and time).
    #[arg(long)]
    run_id: Option<String>,
    /// Pace the run to wall time × RTF (default 1.0) instead of lockstep.
    #[arg(long, value_name = "RTF", num_args = 0..=1, default_missing_value = "1.0")]
    realtime: Option<f64>,
    /// Folder with the plant, observer and controller binaries (default: next to cosim).
    #[arg(long, value_name = "DIR")]
    bin_dir: Option<PathBuf>,
    /// Record every message into this MCAP file (default: runs/<scenario>-<time>.mcap).
    #[arg(long, value_name = "FILE.mcap")]
    out: Option<PathBuf>,
    /// Do not start the recorder.
    #[arg(long, conflicts_with = "out")]
    no_record: bool,
    /// With a recording, write the trace sink's rows instead of the recording's (what
    /// `cosim campaign` compares; the recording can miss the in-flight tail of a process
    /// killed while the recorder lagged).
    #[arg(long, hide = true)]
    trace_from_sink: bool,
    /// Serve the Foxglove channels live over WebSocket while recording (default port 8765).
    #[arg(long, value_name = "PORT", num_args = 0..=1, default_missing_value = "8765")]
    live: Option<u16>,
    /// Debug: the controller sleeps this long before each command (provokes deadline misses).
    #[arg(long, value_name = "MS", hide = true)]
    debug_controller_delay_ms: Option<f64>,
    /// Debug: apply the controller delay to every N-th step only.
    #[arg(long, value_name = "N", hide = true)]
    debug_controller_delay_every: Option<u64>,
    /// Debug: NODE (observer or controller) fails at step K, e.g. `controller@6000` (to
    /// exercise `[supervisor]`). Repeatable.
    #[arg(long, value_name = "NODE@K", hide = true)]
    debug_crash: Vec<String>,
    #[command(flatten)]
    zenoh: bus::ZenohArgs,
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(code) => code,
        Err(e) => {
            // One line: the outermost context and its causes.
            eprintln!("error: {e:#}");
            // A run that failed is 1, like one whose nodes exited with an error.
            if e.downcast_ref::<cosim::run::RunFailed>().is_some() {
                ExitCode::from(1)
            } else {
                ExitCode::from(2)
            }
        }
    }
}

fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Cmd::Check { scenario } => check(&scenario),
        Cmd::Run(args) => run_scenario(&args),
        Cmd::Trace(args) => trace_only(&args),
        Cmd::Report(args) => report(&args),
        Cmd::Router { zenoh } => {
            cosim::router::serve(&zenoh, bus::stop_flag())?;
            Ok(ExitCode::SUCCESS)
        }
        Cmd::Compare(args) => compare(&args),
        Cmd::Sweep(args) => sweep(&args),
        Cmd::Campaign(args) => campaign(&args),
        Cmd::Replay(args) => {
            let (_, mut s, _, log) = cosim::report::build(&args.file)?;
            cosim::replay::apply_overrides(&mut s, &args.set)?;
            let node = if args.node == "observer" {
                cosim::replay::ReplayNode::Observer
            } else {
                cosim::replay::ReplayNode::Controller
            };
            let feed = if args.no_faults {
                cosim::replay::Feed::Sent
            } else {
                cosim::replay::Feed::Received
            };
            let r = cosim::replay::replay(&log, &s, node, args.tolerance, feed)?;
            if args.json {
                println!("{}", serde_json::to_string_pretty(&r)?);
            } else {
                print!("{}", cosim::replay::table(&r));
            }
            Ok(if r.first_divergent_step.is_none() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Cmd::Certs(args) => {
            let issued = cosim::certs::issue(&args.dir, &args.nodes, &args.san, &args.ca_name)?;
            println!(
                "{} {}",
                if issued.created_ca {
                    "new CA"
                } else {
                    "kept CA"
                },
                issued.ca.display()
            );
            for n in &issued.nodes {
                println!("certificate {}", n.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn compare(args: &CompareArgs) -> Result<ExitCode> {
    let mut runs = Vec::new();
    let mut all = Vec::new();
    let mut first: Option<Scenario> = None;
    for file in &args.runs {
        let name = file
            .file_stem()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| file.display().to_string());
        let (scenario, rows, truth) = if file.extension().is_some_and(|e| e == "mcap") {
            let (_, s, rows, log) = cosim::report::build(file)?;
            let by_step: std::collections::BTreeMap<u64, (f64, f64)> = log
                .truths
                .iter()
                .map(|t| (t.step, (t.body.x, t.body.y)))
                .collect();
            let truth: Vec<(f64, f64)> = rows
                .iter()
                .filter_map(|r| by_step.get(&r.step).copied())
                .collect();
            (s, rows, truth)
        } else {
            let s = load(file)?;
            let (mut rows, mut truth) = (Vec::new(), Vec::new());
            cosim::inprocess::run(&s, |r, t| {
                rows.push(*r);
                truth.push((t.x, t.y));
                true
            })
            .with_context(|| format!("run {}", file.display()))?;
            (s, rows, truth)
        };
        if let Some(f) = &first {
            if f.path != scenario.path {
                anyhow::bail!(
                    "{}: another path than {} — compare runs on one path",
                    file.display(),
                    args.runs[0].display()
                );
            }
        }
        let run = cosim::compare::Run { name, rows, truth };
        all.push(cosim::compare::metrics(&run, &scenario)?);
        first.get_or_insert(scenario);
        runs.push(run);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&all)?);
    } else {
        print!("{}", cosim::compare::table(&all));
    }
    if let (Some(dir), Some(s)) = (&args.plots, &first) {
        for f in cosim::plots::write_compare(dir, s, &runs)? {
            eprintln!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn sweep(args: &SweepArgs) -> Result<ExitCode> {
    use cosim::sweep::{exec, table, Sweep};
    if let Some(SweepCmd::Merge { out, shards }) = &args.merge {
        let (sweep, rows) = table::merge(shards)?;
        let written = table::write(out, &sweep, &rows, None)?;
        println!(
            "merged {} shards of sweep {}: {} runs",
            shards.len(),
            sweep.name,
            rows.len()
        );
        print_sweep_result(&sweep, &rows, &written);
        return Ok(ExitCode::SUCCESS);
    }
    let Some(file) = &args.file else {
        anyhow::bail!("give a sweep file, or `cosim sweep merge --out DIR SHARD_DIRS…`");
    };
    let sweep = Sweep::from_file(file)?;
    let shard = args
        .shard
        .as_deref()
        .map(table::parse_shard)
        .transpose()
        .map_err(anyhow::Error::msg)?;
    let out = args.out.clone().unwrap_or_else(|| {
        let base = PathBuf::from("runs/sweeps").join(&sweep.name);
        match shard {
            Some([i, n]) => base.join(format!("shard-{i}-of-{n}")),
            None => base,
        }
    });
    let runs = table::shard_runs(&sweep, shard);
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let bar = cosim::progress::Bar::new(runs.len(), args.quiet);
    // A panic in a run is caught into its row; its message goes there, not to the terminal.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let start = Instant::now();
    let rows = exec::run_all(&sweep, &runs, threads, &|n| bar.update(n));
    let wall = start.elapsed().as_secs_f64();
    std::panic::set_hook(hook);
    bar.finish();
    let written = table::write(&out, &sweep, &rows, shard)?;
    let steps: f64 = rows.iter().filter_map(|r| r.metric("steps")).sum();
    println!(
        "sweep {}{}: {} runs ({} points × {} seeds{}) in {wall:.1} s on {threads} threads: {:.1} runs/s, {:.0} steps/s",
        sweep.name,
        shard.map(|[i, n]| format!(" shard {i}/{n}")).unwrap_or_default(),
        rows.len(),
        sweep.points(),
        sweep.seeds,
        if shard.is_some() {
            format!(", of {} runs", sweep.runs())
        } else {
            String::new()
        },
        rows.len() as f64 / wall.max(1e-9),
        steps / wall.max(1e-9)
    );
    print_sweep_result(&sweep, &rows, &written);
    if shard.is_some() {
        println!("  (a shard: `cosim sweep merge --out DIR` with every shard's folder gives the summary and figures)");
    }
    Ok(ExitCode::SUCCESS)
}

fn print_sweep_result(
    sweep: &cosim::sweep::Sweep,
    rows: &[cosim::sweep::table::Row],
    written: &cosim::sweep::table::Written,
) {
    let mut by_status: std::collections::BTreeMap<&str, (usize, &str)> = Default::default();
    for r in rows {
        let e = by_status
            .entry(r.status.as_str())
            .or_insert((0, r.reason.as_str()));
        e.0 += 1;
    }
    for (status, (n, example)) in &by_status {
        if example.is_empty() {
            println!("  {status}: {n} runs");
        } else {
            println!("  {status}: {n} runs (e.g. {example})");
        }
    }
    let ok = rows.iter().filter(|r| r.success).count();
    println!(
        "  success ({}): {ok} of {} runs ({:.1} %)",
        sweep.criterion(),
        rows.len(),
        100.0 * ok as f64 / rows.len().max(1) as f64
    );
    for f in &written.files {
        println!("  wrote {}", f.display());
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
    println!("law     = {}", s.law.name());
    for c in &r.checks {
        let status = match (c.applies, c.holds) {
            (false, _) => "n/a ",
            (true, true) => "ok  ",
            (true, false) => "FAIL",
        };
        ok &= c.holds || !c.applies;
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
    if r.checks.iter().any(|c| !c.applies) {
        println!(
            "n/a: Assumptions 9 and 10 bound Δ and κ for the Moe et al. law; law = \"{}\" is not analysed by them (shown for reference)",
            s.law.name()
        );
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn run_scenario(args: &RunArgs) -> Result<ExitCode> {
    let s = load(&args.scenario)?;
    assumptions::require(&s)?;
    if !args.in_process {
        return run_distributed(args, &s);
    }
    if args.realtime.is_some() {
        anyhow::bail!("--realtime paces the distributed run; drop --in-process or --realtime");
    }
    if !s.faults.is_empty() {
        anyhow::bail!(
            "{}: its [[faults]] act between the nodes, and --in-process has none (one loop, no messages): drop --in-process (separate processes) or use --in-memory (threads)",
            args.scenario.display()
        );
    }
    let start = Instant::now();
    let mut trace = open_trace(args.trace.as_deref())?;
    let mut summary = SummaryBuilder::new(&s, "in-process");
    let mut progress = Progress::new(s.duration, args.quiet);
    let mut io_error = None;
    cosim::inprocess::run(&s, |rec, truth| {
        summary.add(rec);
        summary.true_current(Some((truth.current_x, truth.current_y)));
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
    finish_outputs(args.summary_json.as_deref(), trace, &summary)?;
    Ok(ExitCode::SUCCESS)
}

fn default_run_id(s: &Scenario) -> String {
    let name: String = s
        .name
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .take(32)
        .collect();
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    format!("{name}-{secs}-{}", std::process::id())
}

fn campaign(args: &CampaignArgs) -> Result<ExitCode> {
    use cosim::campaign::{run_one, Invariant, Options};
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/campaign-{}", args.seed)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let opts = Options {
        cosim: std::env::current_exe().context("where is this cosim binary?")?,
        out: out.clone(),
        base: include_str!("../../scenarios/paper-circle.toml").to_string(),
        seed: args.seed,
        keep: args.keep,
    };
    let mut broken: std::collections::BTreeMap<Invariant, u64> = Default::default();
    let (mut bad, mut process, mut wall) = (0u64, 0u64, 0.0);
    for index in args.from..args.from + args.n {
        let o = run_one(&opts, index)?;
        wall += o.wall_s;
        process += u64::from(o.process);
        let what = o.kinds.join(", ");
        if o.broken.is_empty() {
            println!("mixture {index}: ok ({what}) {:.1} s", o.wall_s);
        } else {
            bad += 1;
            println!("mixture {index}: BROKEN ({what}) {:.1} s", o.wall_s);
            for (inv, why) in &o.broken {
                println!("  {}: {why}", inv.name());
                *broken.entry(*inv).or_insert(0) += 1;
            }
            println!(
                "  kept: {}",
                out.join("violations")
                    .join(format!("mixture-{index}.toml"))
                    .display()
            );
        }
    }
    println!(
        "campaign seed {} mixtures {}..{}: {} run ({process} with a process fault) in {wall:.0} s; {bad} broke an invariant",
        args.seed,
        args.from,
        args.from + args.n,
        args.n
    );
    for (inv, n) in &broken {
        println!("  {}: {n}", inv.name());
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn run_distributed(args: &RunArgs, s: &Scenario) -> Result<ExitCode> {
    use cosim::{children, distributed};
    if args.in_memory && args.realtime.is_some() {
        anyhow::bail!("--realtime paces the distributed run; drop --in-memory or --realtime");
    }
    if args.in_memory && !s.faults.process_faults().is_empty() {
        anyhow::bail!(
            "{}: its kill and pause faults act on processes, and --in-memory runs the nodes as threads: drop --in-memory",
            args.scenario.display()
        );
    }
    if args.in_memory && args.live.is_some() {
        anyhow::bail!("--live serves a recorder process's channels: drop --in-memory or --live");
    }
    if let Some(rtf) = args.realtime {
        if !(rtf.is_finite() && rtf > 0.0) {
            anyhow::bail!("--realtime {rtf}: the real-time factor must be > 0");
        }
    }
    let run_id = protocol::RunId::new(&args.run_id.clone().unwrap_or_else(|| default_run_id(s)))?;
    let text = protocol::ScenarioText {
        origin: args.scenario.display().to_string(),
        toml: std::fs::read_to_string(&args.scenario)
            .with_context(|| format!("cannot read {}", args.scenario.display()))?,
    };
    let mut controller_args = Vec::new();
    if let Some(ms) = args.debug_controller_delay_ms {
        controller_args.extend(["--debug-delay-ms".to_string(), ms.to_string()]);
    }
    if let Some(n) = args.debug_controller_delay_every {
        controller_args.extend(["--debug-delay-every".to_string(), n.to_string()]);
    }
    let mut observer_args = Vec::new();
    let mut plant_args = Vec::new();
    for spec in &args.debug_crash {
        let (node, step) = spec
            .split_once('@')
            .and_then(|(n, k)| Some((n, k.parse::<u64>().ok()?)))
            .ok_or_else(|| {
                anyhow::anyhow!("--debug-crash {spec}: use NODE@STEP, e.g. controller@6000")
            })?;
        let crash = ["--debug-crash-at-step".to_string(), step.to_string()];
        match node {
            "controller" => controller_args.extend(crash),
            "observer" => observer_args.extend(crash),
            "plant" => plant_args.extend(crash),
            other => anyhow::bail!(
                "--debug-crash {spec}: {other:?} is not plant, observer or controller"
            ),
        }
    }
    let record = if args.no_record {
        if args.live.is_some() {
            anyhow::bail!("--live serves the recorder's channels: drop --no-record");
        }
        None
    } else {
        Some(match &args.out {
            Some(p) => p.clone(),
            None => {
                std::fs::create_dir_all("runs").context("cannot create the folder runs/")?;
                let secs = std::time::SystemTime::now()
                    .duration_since(std::time::UNIX_EPOCH)
                    .map(|d| d.as_secs())
                    .unwrap_or(0);
                PathBuf::from(format!("runs/{}-{secs}.mcap", s.name))
            }
        })
    };
    let opts = distributed::Options {
        bin_dir: args
            .bin_dir
            .clone()
            .unwrap_or_else(children::default_bin_dir),
        run_id,
        realtime: args.realtime,
        zenoh: args.zenoh.clone(),
        controller_args,
        observer_args,
        plant_args,
        record: record.clone(),
        live: args.live,
        quiet: args.quiet,
        trace_from_sink: args.trace_from_sink,
    };
    // Fail before anything starts if a binary is missing.
    let needed: &[&str] = if record.is_some() {
        &["plant", "observer", "controller", "recorder"]
    } else {
        &["plant", "observer", "controller"]
    };
    if !args.in_memory {
        for n in needed {
            children::node_binary(&opts.bin_dir, n)?;
        }
    }
    let mut trace = open_trace(args.trace.as_deref())?;
    let start = Instant::now();
    let result = if args.in_memory {
        let mopts = cosim::memory::Options {
            run_id: opts.run_id.clone(),
            record: record.clone(),
            quiet: args.quiet,
        };
        cosim::memory::run(s, &text, &mopts)
    } else {
        distributed::run(s, &text, &opts)
    };
    let outcome = match result {
        Ok(o) => o,
        Err(e) => {
            if let Some(t) = trace {
                t.abandon();
            }
            return Err(e);
        }
    };
    let wall = start.elapsed().as_secs_f64();
    let mut summary = SummaryBuilder::new(
        s,
        if args.in_memory {
            "in-memory-lockstep"
        } else if args.realtime.is_some() {
            "distributed-realtime"
        } else {
            "distributed-lockstep"
        },
    );
    let misses = outcome.end.as_ref().map(|e| e.deadline_misses).unwrap_or(0);
    summary.true_current(outcome.final_current);
    let summary = add_records(summary, &outcome.records, &mut trace, wall, misses)?;
    eprintln!(
        "run {}: {}",
        opts.run_id,
        children::status_report(&outcome.children)
    );
    if !outcome.events.is_empty() {
        let ev: Vec<String> = outcome
            .events
            .iter()
            .map(|(k, n)| format!("{} {n}", k.name()))
            .collect();
        eprintln!("events: {}", ev.join(", "));
    }
    finish_outputs(args.summary_json.as_deref(), trace, &summary)?;
    if let Some(r) = &record {
        println!(
            "  recorded to {} (open it in Foxglove; `cosim report {}` summarises it)",
            r.display(),
            r.display()
        );
    }
    if !outcome.without_done.is_empty() {
        let names: Vec<&str> = outcome.without_done.iter().map(|n| n.name()).collect();
        eprintln!(
            "warning: no final tally (Done) from {}: their last messages may be missing",
            names.join(", ")
        );
    }
    let all_ok = outcome
        .children
        .iter()
        .all(|(_, s)| s.as_ref().is_some_and(|s| s.success));
    Ok(if outcome.interrupted {
        ExitCode::from(130)
    } else if all_ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn report(args: &ReportArgs) -> Result<ExitCode> {
    let (report, scenario, records, run) = cosim::report::build(&args.file)?;
    let mut trace = open_trace(args.trace.as_deref())?;
    add_records(
        SummaryBuilder::new(&scenario, "recorded"),
        &records,
        &mut trace,
        0.0,
        0,
    )?;
    if let Some(t) = trace {
        t.finish().context("cannot finish the trace")?;
    }
    if let Some(dir) = &args.plots {
        let truths: Vec<protocol::Truth> = run.truths.iter().map(|e| e.body).collect();
        let files = cosim::plots::write_all(dir, &scenario, &records, &truths)?;
        if !args.json {
            println!("wrote {} figures into {}", files.len(), dir.display());
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        cosim::report::print(&report);
    }
    Ok(ExitCode::SUCCESS)
}

fn trace_only(args: &TraceArgs) -> Result<ExitCode> {
    let run_id = protocol::RunId::new(&args.run_id)?;
    let scenario = match &args.scenario {
        Some(p) => Some(load(p)?),
        None => None,
    };
    let start = Instant::now();
    let (s, outcome) =
        cosim::distributed::sink_only(scenario.as_ref(), &run_id, &args.zenoh, args.quiet)?;
    let mut trace = open_trace(args.trace.as_deref())?;
    let mut summary = SummaryBuilder::new(&s, "distributed-trace-sink");
    summary.true_current(outcome.final_current);
    let misses = outcome.end.as_ref().map(|e| e.deadline_misses).unwrap_or(0);
    let wall = start.elapsed().as_secs_f64();
    let summary = add_records(summary, &outcome.records, &mut trace, wall, misses)?;
    finish_outputs(args.summary_json.as_deref(), trace, &summary)?;
    Ok(ExitCode::SUCCESS)
}

/// Start a trace file (written under a temporary name until it is finished).
fn open_trace(path: Option<&std::path::Path>) -> Result<Option<TraceWriter>> {
    path.map(|p| {
        TraceWriter::create(p).with_context(|| format!("cannot write the trace {}", p.display()))
    })
    .transpose()
}

/// Feed records to the summary and the trace.
fn add_records(
    mut summary: SummaryBuilder,
    records: &[cosim::record::StepRecord],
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

fn finish_outputs(
    summary_json: Option<&std::path::Path>,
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
