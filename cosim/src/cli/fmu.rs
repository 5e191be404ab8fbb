//! `cosim fmu export`: our plant, observer or controller as an FMI 2.0 co-simulation FMU
//! (`docs/fmi.md`).

use anyhow::{Context, Result};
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
    /// Check a foreign FMU for a node role before a run, without loading its code: that it
    /// is an FMI 2.0 co-simulation FMU with a binary for this machine, and that every mapped
    /// variable exists with the right causality, type and unit. No --input and --output: the
    /// variables named as our fields (`measurement.psi`) are mapped by name.
    Check {
        /// The .fmu file.
        fmu: PathBuf,
        /// plant, observer or controller.
        #[arg(long)]
        role: String,
        /// An FMU input and the field it reads (repeatable): `psi=measurement.psi`.
        #[arg(long, value_name = "VAR=FIELD")]
        input: Vec<String>,
        /// An FMU output and the field it writes (repeatable): `delta=command.rudder`.
        #[arg(long, value_name = "VAR=FIELD")]
        output: Vec<String>,
        /// The run's step h, s.
        #[arg(long, default_value_t = 0.05)]
        h: f64,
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
    match &args.command {
        FmuCmd::Export {
            role,
            scenario,
            out,
            library,
        } => export(role, scenario, out, library.as_deref()),
        FmuCmd::Check {
            fmu,
            role,
            input,
            output,
            h,
        } => check(fmu, role, input, output, *h),
    }
}

fn role_of(role: &str, what: &str) -> Result<Role> {
    Role::parse(role)
        .ok_or_else(|| anyhow::anyhow!("no role {role:?}: {what} plant, observer or controller"))
}

/// `VAR=FIELD` pairs.
fn pairs(list: &[String], flag: &str) -> Result<Vec<(String, String)>> {
    list.iter()
        .map(|p| cosim_fmu::mapping::parse_pair(p).map_err(|e| anyhow::anyhow!("--{flag} {e}")))
        .collect()
}

fn check(fmu: &Path, role: &str, input: &[String], output: &[String], h: f64) -> Result<ExitCode> {
    let r = role_of(role, "check it as")?;
    let mapping = cosim_fmu::mapping::Mapping {
        inputs: pairs(input, "input")?,
        outputs: pairs(output, "output")?,
        parameters: Vec::new(),
    };
    let i = cosim_fmu_import::inspect(fmu, r, &mapping, h)?;
    say!(
        "{} as the {}: {} inputs and {} outputs mapped, {} FMU step(s) per h = {h} s, library {}",
        fmu.display(),
        r.name(),
        i.checked.inputs.len(),
        i.checked.outputs.len(),
        i.checked.substeps,
        i.library
    )?;
    Ok(ExitCode::SUCCESS)
}

fn export(role: &str, scenario: &Path, out: &Path, library: Option<&Path>) -> Result<ExitCode> {
    let r = role_of(role, "export")?;
    let source = scenario::Source::read(scenario)?;
    let library = match library {
        Some(l) => l.to_path_buf(),
        None => default_library()?,
    };
    let bytes = std::fs::read(&library).with_context(|| {
        format!(
            "cannot read the FMU library {} (build it with `cargo build --workspace`, in the profile of this cosim, or give --library)",
            library.display()
        )
    })?;
    // The scenario's file name, not its path: the FMU travels to other machines.
    let origin = scenario.file_name().map_or_else(
        || scenario.display().to_string(),
        |n| n.to_string_lossy().into_owned(),
    );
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
