//! `plant`: the simulated ship as its own process, and the clock of the run.
//!
//! Waits until every required node is up and they all see each other, publishes
//! measurement k, applies command k over [t_k, t_k+1] and publishes measurement k+1 (see the
//! step protocol in the `protocol` crate). In real-time mode it paces steps to the wall clock
//! and holds the last command when a new one misses its deadline. At the end it publishes
//! `EndOfRun`.

use anyhow::{bail, Result};
use bus::{Bus, Incoming, NodeArgs};
use clap::Parser;
use plant::Plant;
use protocol::{Command, EndOfRun, EndReason, EventKind, Node, Topic};
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "plant",
    version,
    about = "3-DOF vessel plant node (Moe et al. 2014, eqs. 2-3)"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Nodes that must be up before the run starts, besides observer and controller
    /// (e.g. `trace`, `recorder`). Repeatable or comma-separated.
    #[arg(long, value_delimiter = ',', value_name = "NODE")]
    require: Vec<String>,
    /// Pace the run to wall time × RTF (default 1.0) instead of lockstep.
    #[arg(long, value_name = "RTF", num_args = 0..=1, default_missing_value = "1.0")]
    realtime: Option<f64>,
    /// Override the scenario's peer timeout, s.
    #[arg(long, value_name = "SECONDS")]
    peer_timeout: Option<f64>,
}

fn main() -> ExitCode {
    bus::exit_code("plant", run(Args::parse()))
}

/// What ended the wait for a command.
enum Wait {
    Command(Command),
    Deadline,
    Stop,
}

struct Loop {
    bus: Bus,
    required: Vec<Node>,
    step_timeout: Duration,
}

impl Loop {
    /// Wait for command k until `deadline` (real time) or the step timeout (lockstep).
    fn wait_command(&mut self, k: u64, deadline: Option<Instant>) -> Result<Wait> {
        let timeout_at = deadline.unwrap_or_else(|| Instant::now() + self.step_timeout);
        loop {
            let now = Instant::now();
            if now >= timeout_at {
                if deadline.is_some() {
                    return Ok(Wait::Deadline);
                }
                bail!(
                    "no command for step {k} within {:.1} s on {}: is the controller running with run id `{}`?",
                    self.step_timeout.as_secs_f64(),
                    Topic::Command.key(self.bus.run_id()),
                    self.bus.run_id()
                );
            }
            let Some(item) = self.bus.recv_timeout(timeout_at - now) else {
                continue;
            };
            match item {
                Incoming::Data {
                    topic: Topic::Command,
                    payload,
                } => {
                    let Some(env) = self.bus.decode::<Command>(Topic::Command, &payload) else {
                        continue;
                    };
                    if env.step == k {
                        return Ok(Wait::Command(env.body));
                    }
                    if env.step < k {
                        self.bus.event(
                            EventKind::StaleMessage,
                            k,
                            env.t,
                            format!(
                                "command {} arrived during step {k} and was discarded",
                                env.step
                            ),
                        )?;
                    }
                }
                Incoming::Data {
                    topic: Topic::Stop, ..
                } => return Ok(Wait::Stop),
                Incoming::Liveliness { key, alive } => {
                    if let Some((node, false)) = self.bus.note_liveliness(&key, alive)? {
                        if self.required.contains(&node) {
                            let t = k as f64;
                            let _ =
                                self.bus
                                    .event(EventKind::NodeLeft, k, t, format!("{node} left"));
                            bail!("{node} left the run at step {k} (its liveliness token {} disappeared)", self.bus.run_id().alive(node));
                        }
                    }
                }
                _ => {}
            }
        }
    }
}

fn run(args: Args) -> Result<ExitCode> {
    let mut required = vec![Node::Plant, Node::Observer, Node::Controller];
    for name in &args.require {
        let node = Node::from_name(name).ok_or_else(|| {
            anyhow::anyhow!("--require {name}: unknown node (use trace or recorder)")
        })?;
        if !required.contains(&node) {
            required.push(node);
        }
    }
    if let Some(rtf) = args.realtime {
        if !(rtf.is_finite() && rtf > 0.0) {
            bail!("--realtime {rtf}: the real-time factor must be > 0");
        }
    }
    let mut bus = args.node.open(Node::Plant)?;
    bus.subscribe(Topic::Command)?;
    bus.subscribe(Topic::Stop)?;
    bus.watch_liveliness()?;
    for t in [Topic::Measurement, Topic::Truth, Topic::End] {
        bus.advertise(t)?;
    }
    let text = args.node.scenario_text(&bus)?;
    let scenario = NodeArgs::parse(&text)?;
    if args.node.scenario.is_some() {
        bus.serve_scenario(&text)?;
    }
    bus.declare_alive()?;
    let peer_timeout = args.peer_timeout.unwrap_or(scenario.peer_timeout);
    bus.wait_for_mesh(&required, Duration::from_secs_f64(peer_timeout), |_| {})?;

    let mut lp = Loop {
        bus,
        required,
        step_timeout: Duration::from_secs_f64(scenario.step_timeout),
    };
    let mut plant = Plant::new(&scenario);
    let n = scenario.steps();
    let h = scenario.h;
    let mut last = Command::default();
    let mut misses = 0u64;
    let mut reason = EndReason::Completed;
    let mut published = 0u64;
    let start = Instant::now();
    let mut outcome = Ok(());
    for k in 0..=n {
        let t = k as f64 * h;
        // Measurement first: it is on the critical path of the step.
        lp.bus
            .publish(Topic::Measurement, k, t, &plant.measurement())?;
        lp.bus.publish(Topic::Truth, k, t, &plant.truth())?;
        published += 1;
        if k == n {
            break;
        }
        let deadline = args
            .realtime
            .map(|rtf| start + Duration::from_secs_f64((k + 1) as f64 * h / rtf));
        let (command, held) = match lp.wait_command(k, deadline) {
            Ok(Wait::Command(c)) => (c, false),
            Ok(Wait::Deadline) => {
                misses += 1;
                lp.bus.event(
                    EventKind::DeadlineMiss,
                    k,
                    t,
                    format!("command {k} missed its deadline; holding command of an earlier step"),
                )?;
                (last, true)
            }
            Ok(Wait::Stop) => {
                reason = EndReason::Stopped;
                break;
            }
            Err(e) => {
                reason = EndReason::Failed;
                outcome = Err(e);
                break;
            }
        };
        plant.advance(&command, held);
        last = command;
        if let Some(d) = deadline {
            // Pace: measurement k+1 goes out at its wall time.
            let now = Instant::now();
            if d > now {
                std::thread::sleep(d - now);
            }
        }
    }
    let end = EndOfRun {
        steps: published,
        deadline_misses: misses,
        reason,
    };
    lp.bus.publish(
        Topic::End,
        published,
        (published.max(1) - 1) as f64 * h,
        &end,
    )?;
    // Give the last messages time to leave before the session closes.
    std::thread::sleep(Duration::from_millis(100));
    lp.bus.close();
    outcome?;
    eprintln!(
        "plant: {} measurements, {misses} deadline misses, {:?}",
        published, reason
    );
    Ok(ExitCode::SUCCESS)
}
