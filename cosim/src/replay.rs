//! `cosim replay FILE.mcap --node controller|observer`: regression-test a node library against
//! a recorded run. The node's logged inputs are fed, step by step, into today's library (built
//! from the scenario attached to the log, optionally with changed gains), and its outputs are
//! compared with the logged ones: the first divergent step and the largest difference per field.
//!
//! The log holds what each node *sent*. A run without faults therefore replays its nodes'
//! inputs exactly. Under receiver-side faults (the fault layer acts on the receiving node, after
//! the recorder) the inputs a node saw are not all in the log: the replay then shows where the
//! faults begin.

use anyhow::{bail, Context, Result};
use protocol::{Envelope, Estimate, Measurement};
use recorder::RecordedRun;
use scenario::Scenario;
use std::collections::BTreeMap;

/// Which node to replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReplayNode {
    Controller,
    Observer,
}

/// One output field's comparison.
#[derive(Debug, Clone, serde::Serialize)]
pub struct FieldDiff {
    pub field: String,
    /// Largest |replayed − logged|.
    pub max_abs: f64,
    /// The step of that largest difference.
    pub at_step: u64,
}

/// The result of a replay.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Replay {
    pub node: String,
    pub steps: u64,
    /// The first step whose output differs by more than the tolerance (`None`: none).
    pub first_divergent_step: Option<u64>,
    /// Per output field, in a fixed order.
    pub fields: Vec<FieldDiff>,
}

fn by_step<T: Copy>(items: &[Envelope<T>]) -> BTreeMap<u64, T> {
    items.iter().map(|e| (e.step, e.body)).collect()
}

/// `k_psi=0.05` style overrides of the controller's or observer's gains.
pub fn apply_overrides(s: &mut Scenario, sets: &[String]) -> Result<()> {
    for set in sets {
        let (key, value) = set
            .split_once('=')
            .with_context(|| format!("--set {set}: expected KEY=VALUE, e.g. k_psi=0.05"))?;
        let v: f64 = value
            .trim()
            .parse()
            .with_context(|| format!("--set {set}: {value} is not a number"))?;
        let slot = match key.trim() {
            "k_ur" => &mut s.k_ur,
            "k_psi" => &mut s.k_psi,
            "k_r" => &mut s.k_r,
            "delta" => &mut s.delta,
            "k_x1" => &mut s.k_x1,
            "k_y1" => &mut s.k_y1,
            "k_x2" => &mut s.k_x2,
            "k_y2" => &mut s.k_y2,
            other => bail!(
                "--set {other}: not a gain this replay can change (k_ur, k_psi, k_r, delta, k_x1, k_y1, k_x2, k_y2)"
            ),
        };
        *slot = v;
    }
    Ok(())
}

struct Tally {
    names: Vec<&'static str>,
    max: Vec<(f64, u64)>,
    first: Option<u64>,
    tolerance: f64,
}

impl Tally {
    fn new(names: Vec<&'static str>, tolerance: f64) -> Tally {
        let max = vec![(0.0, 0); names.len()];
        Tally {
            names,
            max,
            first: None,
            tolerance,
        }
    }

    /// Compare one step's outputs. Tolerance 0: bit for bit (NaN equals NaN).
    fn add(&mut self, step: u64, got: &[f64], want: &[f64]) {
        let mut diverged = false;
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            let same_bits = g.to_bits() == w.to_bits();
            let d = if same_bits { 0.0 } else { (g - w).abs() };
            let d = if d.is_nan() { f64::INFINITY } else { d };
            if d > self.max[i].0 {
                self.max[i] = (d, step);
            }
            diverged |= if self.tolerance == 0.0 {
                !same_bits
            } else {
                d > self.tolerance
            };
        }
        if diverged && self.first.is_none() {
            self.first = Some(step);
        }
    }

    fn finish(self, node: &str, steps: u64) -> Replay {
        Replay {
            node: node.to_string(),
            steps,
            first_divergent_step: self.first,
            fields: self
                .names
                .iter()
                .zip(self.max)
                .map(|(n, (d, at))| FieldDiff {
                    field: n.to_string(),
                    max_abs: d,
                    at_step: at,
                })
                .collect(),
        }
    }
}

/// Replay `node` of the run in `log` against scenario `s` (the log's, possibly changed).
pub fn replay(log: &RecordedRun, s: &Scenario, node: ReplayNode, tolerance: f64) -> Result<Replay> {
    let measurements: BTreeMap<u64, Measurement> = by_step(&log.measurements);
    let estimates: BTreeMap<u64, Estimate> = by_step(&log.estimates);
    if measurements.is_empty() {
        bail!("the log has no measurements to replay");
    }
    match node {
        ReplayNode::Controller => {
            let commands = by_step(&log.commands);
            let guidance = by_step(&log.guidance);
            let mut c = controller::Controller::new(&s.controller())?;
            let mut t = Tally::new(
                vec![
                    "command.thrust",
                    "command.rudder",
                    "command.tau_u",
                    "command.tau_r",
                    "guidance.s",
                    "guidance.s_dot",
                    "guidance.y_bf",
                    "guidance.psi_d",
                    "guidance.psi_d_dot",
                    "guidance.psi_d_ddot",
                ],
                tolerance,
            );
            let mut steps = 0;
            for (&k, m) in &measurements {
                let (Some(e), Some(want_c), Some(want_g)) =
                    (estimates.get(&k), commands.get(&k), guidance.get(&k))
                else {
                    continue;
                };
                let (g, cmd) = c.step(m, e);
                t.add(
                    k,
                    &[
                        cmd.thrust,
                        cmd.rudder,
                        cmd.tau_u,
                        cmd.tau_r,
                        g.s,
                        g.s_dot,
                        g.y_bf,
                        g.psi_d,
                        g.psi_d_dot,
                        g.psi_d_ddot,
                    ],
                    &[
                        want_c.thrust,
                        want_c.rudder,
                        want_c.tau_u,
                        want_c.tau_r,
                        want_g.s,
                        want_g.s_dot,
                        want_g.y_bf,
                        want_g.psi_d,
                        want_g.psi_d_dot,
                        want_g.psi_d_ddot,
                    ],
                );
                steps += 1;
            }
            Ok(t.finish("controller", steps))
        }
        ReplayNode::Observer => {
            let first = measurements.values().next().copied().unwrap_or_default();
            let mut o = observer::Observer::start(&s.observer(), &first);
            let mut t = Tally::new(
                vec![
                    "estimate.x_hat",
                    "estimate.y_hat",
                    "estimate.vx_hat",
                    "estimate.vy_hat",
                    "estimate.vx_hat_dot",
                    "estimate.vy_hat_dot",
                ],
                tolerance,
            );
            let mut steps = 0;
            for (&k, m) in &measurements {
                // Estimate k was computed from measurements up to k − 1.
                let got = o.estimate();
                if let Some(want) = estimates.get(&k) {
                    t.add(
                        k,
                        &[
                            got.x_hat,
                            got.y_hat,
                            got.vx_hat,
                            got.vy_hat,
                            got.vx_hat_dot,
                            got.vy_hat_dot,
                        ],
                        &[
                            want.x_hat,
                            want.y_hat,
                            want.vx_hat,
                            want.vy_hat,
                            want.vx_hat_dot,
                            want.vy_hat_dot,
                        ],
                    );
                    steps += 1;
                }
                o.update(m);
            }
            Ok(t.finish("observer", steps))
        }
    }
}

/// The replay as a table.
pub fn table(r: &Replay) -> String {
    let mut out = format!(
        "replay of the {} over {} steps: {}\n| field | max |replayed − logged| | at step |\n|---|---:|---:|\n",
        r.node,
        r.steps,
        match r.first_divergent_step {
            None => "no divergence".to_string(),
            Some(k) => format!("first divergent step {k}"),
        }
    );
    for f in &r.fields {
        out.push_str(&format!(
            "| {} | {:.3e} | {} |\n",
            f.field, f.max_abs, f.at_step
        ));
    }
    out
}
