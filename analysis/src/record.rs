//! One row per control step, and the trace CSV written from it. Both runners (in-process
//! and distributed) fill [`StepRecord`]s and write them with the same [`TraceWriter`], so
//! their files can be compared byte for byte.

use protocol::{Command, Envelope, Estimate, Guidance, Measurement};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Everything known about control step k.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecord {
    pub step: u64,
    /// t_k, s.
    pub t: f64,
    pub measurement: Measurement,
    pub estimate: Estimate,
    pub guidance: Guidance,
    pub command: Command,
}

/// Trace CSV header.
pub const TRACE_HEADER: &str =
    "t,x,y,psi,u_r,v_r,r,x_hat,y_hat,vx_hat,vy_hat,s,x_bf,y_bf,psi_d,thrust,rudder";

impl StepRecord {
    /// One CSV row; floats in Rust's shortest round-trip form.
    pub fn csv_row(&self) -> String {
        let m = &self.measurement;
        let e = &self.estimate;
        let g = &self.guidance;
        let c = &self.command;
        format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            self.t,
            m.x,
            m.y,
            m.psi,
            m.u_r,
            m.v_r,
            m.r,
            e.x_hat,
            e.y_hat,
            e.vx_hat,
            e.vy_hat,
            g.s,
            g.x_bf,
            g.y_bf,
            g.psi_d,
            c.thrust,
            c.rudder
        )
    }
}

/// Writes a trace to a temporary file beside the target and renames it into place on
/// [`TraceWriter::finish`], so a failed run leaves no partial trace behind.
pub struct TraceWriter {
    out: std::io::BufWriter<std::fs::File>,
    tmp: PathBuf,
    target: PathBuf,
}

impl TraceWriter {
    pub fn create(target: &Path) -> std::io::Result<TraceWriter> {
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "trace.csv".into());
        let tmp = target.with_file_name(format!(".{name}.partial"));
        let mut out = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        writeln!(out, "{TRACE_HEADER}")?;
        Ok(TraceWriter {
            out,
            tmp,
            target: target.to_path_buf(),
        })
    }

    pub fn write(&mut self, r: &StepRecord) -> std::io::Result<()> {
        writeln!(self.out, "{}", r.csv_row())
    }

    pub fn finish(mut self) -> std::io::Result<()> {
        self.out.flush()?;
        std::fs::rename(&self.tmp, &self.target)
    }

    /// Drop the partial file (a failed run).
    pub fn abandon(self) {
        let tmp = self.tmp.clone();
        drop(self);
        let _ = std::fs::remove_file(tmp);
    }
}

/// Write a file atomically (temp file + rename).
pub fn write_atomic(target: &Path, contents: &[u8]) -> std::io::Result<()> {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = target.with_file_name(format!(".{name}.partial"));
    std::fs::write(&tmp, contents)?;
    std::fs::rename(tmp, target)
}

/// Per step, the newest process's envelope: a restarted node's first one and its
/// predecessor's last can share a step (a killed observer that lived on through its outage
/// computed the estimate of its successor's rejoin step too); numberings grow with the
/// process's start. Of one process, the later in `items` wins.
pub fn newest_by_step_env<T>(items: &[Envelope<T>]) -> BTreeMap<u64, &Envelope<T>> {
    let mut m: BTreeMap<u64, &Envelope<T>> = BTreeMap::new();
    for e in items {
        match m.get(&e.step) {
            Some(had) if had.sender > e.sender => {}
            _ => {
                m.insert(e.step, e);
            }
        }
    }
    m
}

/// [`newest_by_step_env`], the bodies.
pub fn newest_by_step<T: Copy>(items: &[Envelope<T>]) -> BTreeMap<u64, T> {
    newest_by_step_env(items)
        .into_iter()
        .map(|(k, e)| (k, e.body))
        .collect()
}

/// The complete rows of a recorded run (steps with measurement, estimate, guidance and
/// command), in step order: the same records a live trace sink assembles ([`assemble`]).
pub fn records_from_log(
    run: &recorder::RecordedRun,
    outages: &[scenario::Outage],
) -> Vec<StepRecord> {
    assemble(
        &newest_by_step_env(&run.measurements)
            .into_iter()
            .map(|(k, e)| (k, (e.t, e.body)))
            .collect(),
        &newest_by_step(&run.estimates),
        &newest_by_step(&run.guidance),
        &newest_by_step(&run.commands),
        outages,
    )
}

/// The complete rows from what arrived per step, in step order (the one assembly of the
/// trace sink and of a recorded run).
///
/// `outages`: nodes the scenario kills or restarts; while one is down its columns hold what it
/// published last before (as its receivers do: what it managed to send after that step
/// depends on when it died, and nobody used it). Where the controller answered a step without
/// an estimate of it (it held its last: an observer that died unplanned), the estimate column
/// holds the last one before.
pub fn assemble(
    measurements: &BTreeMap<u64, (f64, Measurement)>,
    estimates: &BTreeMap<u64, Estimate>,
    guidance: &BTreeMap<u64, Guidance>,
    commands: &BTreeMap<u64, Command>,
    outages: &[scenario::Outage],
) -> Vec<StepRecord> {
    use scenario::Outage;
    let (obs, ctl) = (protocol::Node::Observer, protocol::Node::Controller);
    let estimate = |k: u64| {
        let src = Outage::source_step(outages, obs, k)?;
        estimates.get(&src).copied().or_else(|| {
            (guidance.contains_key(&k) && commands.contains_key(&k))
                .then(|| estimates.range(..src).next_back().map(|(_, e)| *e))
                .flatten()
        })
    };
    measurements
        .iter()
        .filter_map(|(&k, &(t, measurement))| {
            Some(StepRecord {
                step: k,
                t,
                measurement,
                estimate: estimate(k)?,
                guidance: *guidance.get(&Outage::source_step(outages, ctl, k)?)?,
                command: *commands.get(&Outage::source_step(outages, ctl, k)?)?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Per step the newest process's envelope, whatever the order in the file; of one
    /// process the later one.
    #[test]
    fn newest_by_step_prefers_the_newer_process_then_the_later_message() {
        let e = |sender, step, x_hat| Envelope {
            wire_version: protocol::WIRE_VERSION,
            run_id: "r".into(),
            seq: 0,
            step,
            t: 0.0,
            wall_ns: 0,
            sender,
            body: Estimate {
                x_hat,
                ..Estimate::default()
            },
        };
        let items = [
            e(1, 0, 1.0),
            e(7, 1, 7.0),
            e(1, 1, 1.0),
            e(1, 2, 1.5),
            e(1, 2, 2.5),
        ];
        let x: Vec<(u64, f64)> = newest_by_step(&items)
            .into_iter()
            .map(|(k, v)| (k, v.x_hat))
            .collect();
        assert_eq!(x, vec![(0, 1.0), (1, 7.0), (2, 2.5)]);
    }
}
