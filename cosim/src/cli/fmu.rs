//! `cosim fmu export`: our plant, observer or controller as an FMI 2.0 co-simulation FMU
//! (`docs/fmi.md`).

use anyhow::{bail, Context, Result};
use cosim_fmu::package::{package, platform};
use cosim_fmu::Role;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(clap::Args)]
pub struct FmuArgs {
    #[command(subcommand)]
    command: FmuCmd,
}

#[derive(clap::Subcommand)]
enum FmuCmd {
    /// Pack a node as an FMU: its scenario keys are its parameters, its messages' fields its
    /// inputs and outputs (`measurement.psi`, `command.rudder`, …: the same names on the
    /// FMU that writes a field and the ones that read it).
    Export {
        /// plant, observer or controller.
        role: String,
        /// The scenario whose values the parameters start from (its `extends` chain is
        /// merged into the FMU).
        #[arg(long)]
        scenario: PathBuf,
        /// The .fmu file to write.
        #[arg(long)]
        out: PathBuf,
        /// The shared library of the `cosim-fmu-export` crate (default: beside this
        /// program, where `cargo build --release --workspace` puts it).
        #[arg(long, value_name = "FILE")]
        library: Option<PathBuf>,
    },
}

/// The FMU library beside the running `cosim`.
fn default_library() -> Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find this program's folder")?;
    let (_, suffix) = platform().unwrap_or(("", ".so"));
    let name = if suffix == ".dll" {
        "cosim_fmu_export.dll".to_string()
    } else {
        format!("libcosim_fmu_export{suffix}")
    };
    Ok(exe.parent().unwrap_or(Path::new(".")).join(name))
}

pub fn run(args: &FmuArgs) -> Result<ExitCode> {
    let FmuCmd::Export {
        role,
        scenario,
        out,
        library,
    } = &args.command;
    let Some(r) = Role::parse(role) else {
        bail!("no role {role:?}: export plant, observer or controller");
    };
    let source = scenario::Source::read(scenario)?;
    let library = match library {
        Some(l) => l.clone(),
        None => default_library()?,
    };
    let bytes = std::fs::read(&library).with_context(|| {
        format!(
            "cannot read the FMU library {} (build it with `cargo build --release --workspace`, or give --library)",
            library.display()
        )
    })?;
    let origin = scenario.display().to_string();
    let exported = package(r, &source.toml, &origin, &bytes)?;
    cosim::record::write_atomic(out, &exported.bytes)
        .with_context(|| format!("cannot write {}", out.display()))?;
    let (p, i, o) = exported.counts;
    say!(
        "{} FMU {}: {p} parameters, {i} inputs, {o} outputs, GUID {}",
        r.name(),
        out.display(),
        exported.guid
    )?;
    Ok(ExitCode::SUCCESS)
}
