//! `cosim sweep`: many runs over axes of a base scenario's keys, and the merge of shards.

use anyhow::Result;
use clap::Subcommand;
use cosim::sweep::{exec, table, Sweep};
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct SweepArgs {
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

pub fn run(args: &SweepArgs) -> Result<ExitCode> {
    if let Some(SweepCmd::Merge { out, shards }) = &args.merge {
        let (sweep, rows) = table::merge(shards)?;
        let written = table::write(out, &sweep, &rows, None)?;
        say!(
            "merged {} shards of sweep {}: {} runs",
            shards.len(),
            sweep.name,
            rows.len()
        )?;
        print_sweep_result(&sweep, &rows, &written)?;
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
    say!(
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
    )?;
    print_sweep_result(&sweep, &rows, &written)?;
    if shard.is_some() {
        say!("  (a shard: `cosim sweep merge --out DIR` with every shard's folder gives the summary and figures)")?;
    }
    Ok(ExitCode::SUCCESS)
}

fn print_sweep_result(
    sweep: &cosim::sweep::Sweep,
    rows: &[cosim::sweep::table::Row],
    written: &cosim::sweep::table::Written,
) -> Result<()> {
    let mut by_status: std::collections::BTreeMap<&str, (usize, &str)> = Default::default();
    for r in rows {
        let e = by_status
            .entry(r.status.as_str())
            .or_insert((0, r.reason.as_str()));
        e.0 += 1;
    }
    for (status, (n, example)) in &by_status {
        if example.is_empty() {
            say!("  {status}: {n} runs")?;
        } else {
            say!("  {status}: {n} runs (e.g. {example})")?;
        }
    }
    let ok = rows.iter().filter(|r| r.success).count();
    say!(
        "  success ({}): {ok} of {} runs ({:.1} %)",
        sweep.criterion(),
        rows.len(),
        100.0 * ok as f64 / rows.len().max(1) as f64
    )?;
    for f in &written.files {
        say!("  wrote {}", f.display())?;
    }
    Ok(())
}
