//! `cosim compare`: runs of one path side by side.

use super::{load, write_out};
use anyhow::{Context, Result};
use scenario::Scenario;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct CompareArgs {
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

/// One input: a recorded run, or a scenario run in-process now.
fn load_run(file: &Path) -> Result<(Scenario, cosim::compare::Run)> {
    let name = file
        .file_stem()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| file.display().to_string());
    if file.extension().is_some_and(|e| e == "mcap") {
        let rec = cosim::report::open(file)?;
        let run = cosim::compare::Run {
            name,
            truth: rec.true_positions(),
            final_current: rec.final_true_current(),
            rows: rec.records,
        };
        return Ok((rec.scenario, run));
    }
    let s = load(file)?;
    if let Some((node, _)) = s.nodes.iter().next() {
        anyhow::bail!(
            "{}: its {node} is an FMU ([nodes.{node}]), which runs in a process of its own: record the run (`cosim run {} --out RUN.mcap`) and compare RUN.mcap",
            file.display(),
            file.display()
        );
    }
    let (mut rows, mut truth, mut final_current) = (Vec::new(), Vec::new(), None);
    cosim::inprocess::run(&s, |r, t| {
        rows.push(*r);
        truth.push((t.x, t.y));
        final_current = Some((t.current_x, t.current_y));
        true
    })
    .with_context(|| format!("run {}", file.display()))?;
    let run = cosim::compare::Run {
        name,
        rows,
        truth,
        final_current,
    };
    Ok((s, run))
}

pub fn run(args: &CompareArgs) -> Result<ExitCode> {
    let mut runs = Vec::new();
    let mut all = Vec::new();
    let mut first: Option<Scenario> = None;
    for file in &args.runs {
        let (scenario, run) = load_run(file)?;
        if let Some(f) = &first {
            if f.path != scenario.path {
                anyhow::bail!(
                    "{}: another path than {} — compare runs on one path",
                    file.display(),
                    args.runs[0].display()
                );
            }
        }
        all.push(cosim::compare::metrics(&run, &scenario)?);
        first.get_or_insert(scenario);
        runs.push(run);
    }
    if args.json {
        say!("{}", serde_json::to_string_pretty(&all)?)?;
    } else {
        write_out(&cosim::compare::table(&all))?;
    }
    if let (Some(dir), Some(s)) = (&args.plots, &first) {
        for f in cosim::plots::write_compare(dir, s, &runs)? {
            bus::eline!("wrote {}", f.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
