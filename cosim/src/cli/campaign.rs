//! `cosim campaign`: random mixtures of the fault catalogue, each checked against every
//! invariant.

use anyhow::{Context, Result};
use cosim::campaign::{run_one, Invariant, Options};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct CampaignArgs {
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

pub fn run(args: &CampaignArgs) -> Result<ExitCode> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from(format!("runs/campaign-{}", args.seed)));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create {}", out.display()))?;
    let opts = Options {
        cosim: std::env::current_exe().context("where is this cosim binary?")?,
        out: out.clone(),
        base: include_str!("../../../scenarios/paper-circle.toml").to_string(),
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
            say!("mixture {index}: ok ({what}) {:.1} s", o.wall_s)?;
        } else {
            bad += 1;
            say!("mixture {index}: BROKEN ({what}) {:.1} s", o.wall_s)?;
            for (inv, why) in &o.broken {
                say!("  {}: {why}", inv.name())?;
                *broken.entry(*inv).or_insert(0) += 1;
            }
            say!(
                "  kept: {}",
                out.join("violations")
                    .join(format!("mixture-{index}.toml"))
                    .display()
            )?;
        }
    }
    say!(
        "campaign seed {} mixtures {}..{}: {} run ({process} with a process fault) in {wall:.0} s; {bad} broke an invariant",
        args.seed,
        args.from,
        args.from + args.n,
        args.n
    )?;
    for (inv, n) in &broken {
        say!("  {}: {n}", inv.name())?;
    }
    Ok(if bad == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
