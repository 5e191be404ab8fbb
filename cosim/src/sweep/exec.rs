//! Running a sweep's runs: each one in-process (no faults) or in memory through the fault
//! layer (message faults), on worker threads that take the next run as they finish one. A run
//! that fails — a scenario the point makes invalid, a diverged state, an error, a panic — is
//! a row with its status and reason; it never stops the sweep.

use super::table::{Row, METRICS};
use super::Sweep;
use crate::metrics::{current_error, y_bf, TimeToPath};
use crate::record::StepRecord;
use protocol::{EventKind, RunId, ScenarioText};
use scenario::{assumptions, Scenario};
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// The metrics of one run, accumulated step by step (no trace kept).
///
/// With the definitions of [`crate::metrics`]: y_e is the signed distance of the plant's true
/// position to the nearest path point, the same for every guidance law (as `cosim compare`).
pub struct Accumulator {
    path: vessel::Path,
    /// Start of the last 100 s, s.
    last_from: f64,
    max_cross_track_m: f64,
    steps: u64,
    to_path: TimeToPath,
    sum_sq_last: f64,
    n_last: u64,
    max_last: f64,
    saturated: u64,
    rudder_travel: f64,
    prev_rudder: Option<f64>,
    current_error: Option<f64>,
    /// Previous true position, and the sum and count of the along-track speed over the last
    /// 100 s.
    prev_pos: Option<(f64, f64, f64)>,
    along_sum: f64,
    n_along: u64,
    /// Why the run was stopped early.
    pub diverged: Option<String>,
}

impl Accumulator {
    pub fn new(s: &Scenario, max_cross_track_m: f64) -> Result<Accumulator, vessel::PathError> {
        Ok(Accumulator {
            path: vessel::Path::new(&s.path)?,
            last_from: s.duration - 100.0 - 1e-9,
            max_cross_track_m,
            steps: 0,
            to_path: TimeToPath::default(),
            sum_sq_last: 0.0,
            n_last: 0,
            max_last: 0.0,
            saturated: 0,
            rudder_travel: 0.0,
            prev_rudder: None,
            current_error: None,
            prev_pos: None,
            along_sum: 0.0,
            n_along: 0,
            diverged: None,
        })
    }

    /// Add a step: its record, the true position and the true current. False: stop, the
    /// state diverged (see [`Self::diverged`]).
    pub fn add(&mut self, r: &StepRecord, (x, y): (f64, f64), current: (f64, f64)) -> bool {
        self.steps += 1;
        let finite = [
            x,
            y,
            r.estimate.vx_hat,
            r.estimate.vy_hat,
            r.command.thrust,
            r.command.rudder,
        ]
        .iter()
        .all(|v| v.is_finite());
        if !finite {
            self.diverged = Some(format!("non-finite state at t = {:.2} s", r.t));
            return false;
        }
        // y_e ([`crate::metrics::y_e`]), with the nearest point kept for the along-track speed.
        let s_near = self.path.project(x, y);
        let y_e = y_bf(&self.path, s_near, (x, y));
        if y_e.is_nan() || y_e.abs() > self.max_cross_track_m {
            self.diverged = Some(format!(
                "|y_e| = {:.1} m at t = {:.2} s is past limits.max_cross_track_m = {} m",
                y_e.abs(),
                r.t,
                self.max_cross_track_m
            ));
            return false;
        }
        self.to_path.add(r.t, y_e);
        if let (Some((px, py, pt)), true) = (self.prev_pos, r.t >= self.last_from) {
            // The ground velocity's component along the path's tangent, m/s.
            let dt = r.t - pt;
            if dt > 0.0 {
                let p = self.path.at(s_near);
                self.along_sum += ((x - px) * p.psi_f.cos() + (y - py) * p.psi_f.sin()) / dt;
                self.n_along += 1;
            }
        }
        self.prev_pos = Some((x, y, r.t));
        if r.t >= self.last_from {
            self.sum_sq_last += y_e * y_e;
            self.n_last += 1;
            self.max_last = self.max_last.max(y_e.abs());
        }
        if r.command.thrust_saturated || r.command.rudder_saturated {
            self.saturated += 1;
        }
        if let Some(prev) = self.prev_rudder {
            self.rudder_travel += (r.command.rudder - prev).abs();
        }
        self.prev_rudder = Some(r.command.rudder);
        self.current_error = Some(current_error(
            (r.estimate.vx_hat, r.estimate.vy_hat),
            current,
        ));
        true
    }

    /// The metrics in the order of [`METRICS`], with the fault events and deadline misses.
    pub fn finish(&self, fault_events: u64, deadline_misses: u64) -> Vec<Option<f64>> {
        let rms = (self.n_last > 0).then(|| (self.sum_sq_last / self.n_last as f64).sqrt());
        let max = (self.n_last > 0).then_some(self.max_last);
        let v = vec![
            Some(self.steps as f64),
            self.to_path.value(),
            rms,
            max,
            self.current_error,
            (self.n_along > 0).then(|| self.along_sum / self.n_along as f64),
            Some(self.saturated as f64),
            Some(self.rudder_travel),
            Some(fault_events as f64),
            Some(deadline_misses as f64),
        ];
        debug_assert_eq!(v.len(), METRICS.len());
        v
    }
}

pub use analysis::sweep::status;

/// Run one run of the sweep (never panics: a panic is caught into its row).
pub fn run_one(sweep: &Sweep, run: u64) -> Row {
    let mut row = Row::new(sweep, run);
    let (point, replicate) = (row.point, row.replicate);
    let result = catch_unwind(AssertUnwindSafe(|| simulate(sweep, point, replicate, run)));
    match result {
        Ok(Ok(sim)) => {
            row.metrics = sim.metrics;
            row.assumption = sim.assumption;
            if let Some((status, reason)) = sim.failure {
                row.status = status.into();
                row.reason = reason;
            }
        }
        Ok(Err((status, reason))) => {
            row.status = status.into();
            row.reason = reason;
        }
        Err(panic) => {
            row.status = status::PANIC.into();
            row.reason = panic
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_else(|| "a panic without a message".into());
        }
    }
    row.success = sweep.succeeded(&row);
    row
}

struct Simulated {
    metrics: Vec<Option<f64>>,
    assumption: String,
    failure: Option<(&'static str, String)>,
}

fn simulate(
    sweep: &Sweep,
    point: u64,
    replicate: u64,
    run: u64,
) -> Result<Simulated, (&'static str, String)> {
    let text = sweep
        .scenario_text(point, replicate)
        .map_err(|m| (status::INVALID, m))?;
    let origin = format!("{} run {run}", sweep.name);
    let s = Scenario::from_toml(&text, &origin).map_err(|e| (status::INVALID, e.to_string()))?;
    let assumption = match assumptions::evaluate(&s) {
        Ok(r) => r
            .first_violation()
            .map(|c| c.violation())
            .unwrap_or_default(),
        Err(e) => return Err((status::INVALID, e.to_string())),
    };
    let mut acc = Accumulator::new(&s, sweep.max_cross_track_m)
        .map_err(|e| (status::INVALID, e.to_string()))?;
    let mut failure = None;
    let (faults, misses) = if s.faults.is_empty() {
        crate::inprocess::run(&s, |rec, truth| {
            acc.add(rec, (truth.x, truth.y), (truth.current_x, truth.current_y))
        })
        .map_err(|e| (status::INVALID, e.to_string()))?;
        (0, 0)
    } else {
        if !s.faults.process_faults().is_empty() {
            return Err((
                status::INVALID,
                "process faults (kill, pause, restart) need separate processes: a sweep runs message faults only".into(),
            ));
        }
        let opts = crate::memory::Options {
            run_id: RunId::new(&format!("sweep-{run}"))
                .map_err(|e| (status::ERROR, e.to_string()))?,
            record: None,
            quiet: true,
        };
        let text = ScenarioText { origin, toml: text };
        let outcome =
            crate::memory::run(&s, &text, &opts).map_err(|e| (status::ERROR, format!("{e:#}")))?;
        let current = outcome.final_current.unwrap_or((s.current_x, s.current_y));
        for r in &outcome.records {
            let pos = outcome
                .truth_positions
                .get(&r.step)
                .copied()
                .unwrap_or((r.measurement.x, r.measurement.y));
            if !acc.add(r, pos, current) {
                break;
            }
        }
        match &outcome.end {
            Some(end) if end.reason == protocol::EndReason::Completed => {}
            Some(end) => {
                failure = Some((
                    status::ERROR,
                    format!("the run ended {:?} after {} steps", end.reason, end.steps),
                ))
            }
            None => failure = Some((status::ERROR, "the run gave no end of run".into())),
        }
        (
            outcome.events.get(&EventKind::Fault).copied().unwrap_or(0),
            outcome.end.as_ref().map_or(0, |e| e.deadline_misses),
        )
    };
    if let Some(d) = &acc.diverged {
        failure = Some((status::DIVERGED, d.clone()));
    }
    Ok(Simulated {
        metrics: acc.finish(faults, misses),
        assumption,
        failure,
    })
}

/// Run `runs` on `threads` worker threads; `done(n)` is called after each run with the
/// number finished. Rows come back in the order of `runs`.
pub fn run_all(
    sweep: &Sweep,
    runs: &[u64],
    threads: usize,
    done: &(dyn Fn(usize) + Sync),
) -> Vec<Row> {
    let next = AtomicUsize::new(0);
    let finished = AtomicUsize::new(0);
    let slots: Mutex<Vec<Option<Row>>> = Mutex::new(vec![None; runs.len()]);
    std::thread::scope(|scope| {
        for _ in 0..threads.max(1) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&run) = runs.get(i) else { break };
                let row = run_one(sweep, run);
                if let Ok(mut s) = slots.lock() {
                    s[i] = Some(row);
                }
                done(finished.fetch_add(1, Ordering::Relaxed) + 1);
            });
        }
    });
    slots
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_iter()
        .zip(runs)
        .map(|(r, &run)| r.unwrap_or_else(|| Row::lost(sweep, run)))
        .collect()
}
