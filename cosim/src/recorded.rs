//! A run's trace taken from its recording (`--trace-from-sink` off): the recorder held every
//! data topic, so its file is what crossed the network.

use std::path::Path;

/// Take the trace from the recording at `path` instead of the sink (the recorder held every
/// data topic): its complete rows and the steps whose applied actuators the plant clipped.
/// The recording must be finished. With `check_only` the sink's rows stay (the recording is
/// only checked to be finished).
pub fn take_log(
    outcome: &mut crate::run::Outcome,
    path: &Path,
    outages: &[scenario::Outage],
    check_only: bool,
) -> anyhow::Result<()> {
    // The recorder subscribed like any other node: its file is what crossed the network.
    let recorded = recorder::RecordedRun::open(path)?;
    if !recorded.finished {
        return Err(crate::run::RunFailed(format!(
            "the recorder did not finish {}: the run failed ({}); `cosim report` reads what it wrote",
            path.display(),
            crate::children::status_report(&outcome.children)
        ))
        .into());
    }
    if check_only {
        return Ok(());
    }
    outcome.records = analysis::record::records_from_log(&recorded, outages);
    outcome.final_current = recorded
        .truths
        .last()
        .map(|t| (t.body.current_x, t.body.current_y));
    outcome.plant_saturated_steps = recorded
        .truths
        .iter()
        .filter(|t| t.body.thrust_saturated || t.body.rudder_saturated)
        .count() as u64;
    Ok(())
}
