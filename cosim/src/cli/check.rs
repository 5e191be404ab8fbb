//! `cosim check`: the scenario's assumptions with their margins, or (`--resolved`) the
//! scenario with its `extends` chain merged.

use super::load;
use anyhow::Result;
use scenario::assumptions;
use std::path::Path;
use std::process::ExitCode;

pub fn run(path: &Path, resolved: bool) -> Result<ExitCode> {
    if resolved {
        let source = scenario::Source::read(path)?;
        source.parse()?;
        super::write_out(&source.toml)?;
        return Ok(ExitCode::SUCCESS);
    }
    let s = load(path)?;
    let r = assumptions::evaluate(&s)?;
    say!("scenario {} ({})", s.name, path.display())?;
    say!("X(U_rd) = {:.4} m/s at U_rd = {} m/s", r.x_urd, s.u_rd)?;
    say!("Y(U_rd) = {:.4} 1/s", r.y_urd)?;
    say!("κ_max   = {:.6} 1/m", r.kappa_max)?;
    let mut ok = true;
    say!("law     = {}", s.law.name())?;
    for c in &r.checks {
        let status = match (c.applies, c.holds) {
            (false, _) => "n/a ",
            (true, true) => "ok  ",
            (true, false) => "FAIL",
        };
        ok &= c.holds || !c.applies;
        say!(
            "{status} {:<13} {:>8} = {:<10.6} {} {:<10.6} margin {:+.6} {}",
            c.assumption,
            c.quantity,
            c.value,
            c.op,
            c.bound,
            c.margin(),
            c.unit
        )?;
    }
    if let Some(c) = r.first_violation() {
        bus::eline!("error: {}", c.violation());
    }
    if r.checks.iter().any(|c| !c.applies) {
        say!(
            "n/a: Assumptions 9 and 10 bound Δ and κ for the Moe et al. law; law = \"{}\" is not analysed by them (shown for reference)",
            s.law.name()
        )?;
    }
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
