//! `controller`: guidance, update law and the surge/yaw controllers as their own process.
//!
//! On measurement k and estimate k it publishes guidance k and command k (see the step
//! protocol in the `protocol` crate). If it falls behind in real-time mode it jumps to the
//! newest step it has both inputs for. Exits 0 when the plant ends the run.

use anyhow::{bail, Result};
use bus::{Incoming, NodeArgs};
use clap::Parser;
use controller::Controller;
use protocol::{EndOfRun, Estimate, EventKind, Measurement, Node, Topic};
use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "controller",
    version,
    about = "Path-following controller node (Moe et al. 2014, eqs. 8-14)"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
    /// Debug: sleep this long before publishing a command (to provoke deadline misses).
    #[arg(long, default_value_t = 0.0, value_name = "MS")]
    debug_delay_ms: f64,
    /// Debug: apply --debug-delay-ms to every N-th step only.
    #[arg(long, default_value_t = 1, value_name = "N")]
    debug_delay_every: u64,
}

fn main() -> ExitCode {
    bus::exit_code("controller", run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let mut bus = args.node.open(Node::Controller)?;
    bus.subscribe(Topic::Measurement)?;
    bus.subscribe(Topic::Estimate)?;
    bus.subscribe(Topic::End)?;
    bus.watch_liveliness()?;
    bus.advertise(Topic::Command)?;
    bus.advertise(Topic::Guidance)?;
    let text = args.node.scenario_text(&bus)?;
    let scenario = NodeArgs::parse(&text)?;
    controller::assumptions::require(&scenario)?;
    let mut controller = Controller::new(&scenario)?;
    bus.declare_alive()?;

    let mut measurements: BTreeMap<u64, (f64, Measurement)> = BTreeMap::new();
    let mut estimates: BTreeMap<u64, Estimate> = BTreeMap::new();
    let mut next = 0u64;
    let mut deadline =
        Instant::now() + Duration::from_secs_f64(scenario.peer_timeout + scenario.step_timeout);
    let mut plant = bus::PlantWatch::default();
    let mut end: Option<EndOfRun> = None;
    loop {
        plant.check(next)?;
        if Instant::now() > deadline {
            bail!(
                "no input for {:.1} s (waiting for measurement and estimate of step {next} on {} and {}): are the plant and observer running with run id `{}`?",
                scenario.step_timeout,
                Topic::Measurement.key(bus.run_id()),
                Topic::Estimate.key(bus.run_id()),
                bus.run_id()
            );
        }
        // Take one item (waiting), then everything already queued, before deciding.
        let mut item = bus.recv_timeout(Duration::from_millis(100));
        while let Some(it) = item {
            match it {
                Incoming::Liveliness { key, alive } => plant.note(&mut bus, &key, alive)?,
                Incoming::Data {
                    topic: Topic::Measurement,
                    payload,
                } => {
                    if let Some(env) = bus.decode::<Measurement>(Topic::Measurement, &payload) {
                        if env.step >= next {
                            measurements.insert(env.step, (env.t, env.body));
                        }
                    }
                }
                Incoming::Data {
                    topic: Topic::Estimate,
                    payload,
                } => {
                    if let Some(env) = bus.decode::<Estimate>(Topic::Estimate, &payload) {
                        if env.step >= next {
                            estimates.insert(env.step, env.body);
                        }
                    }
                }
                Incoming::Data {
                    topic: Topic::End,
                    payload,
                } => {
                    if let Some(env) = bus.decode::<EndOfRun>(Topic::End, &payload) {
                        end = Some(env.body);
                    }
                }
                _ => {}
            }
            item = bus.recv_timeout(Duration::ZERO);
        }
        // The newest step with both inputs.
        let ready = measurements
            .keys()
            .rev()
            .find(|k| estimates.contains_key(k))
            .copied();
        let Some(k) = ready else {
            // The plant ended the run and every measurement it sent has been answered.
            if let Some(e) = &end {
                let code = bus::end_exit_code(e);
                bus.close();
                return Ok(code);
            }
            continue;
        };
        if k > next {
            controller.coast(k - next);
            bus.event(
                EventKind::StaleMessage,
                k,
                k as f64 * scenario.h,
                format!("controller skipped steps {next}..{k} to catch up"),
            )?;
        }
        let (t, m) = measurements[&k];
        let e = estimates[&k];
        let (guidance, command) = controller.step(&m, &e);
        if args.debug_delay_ms > 0.0 && k % args.debug_delay_every.max(1) == 0 {
            std::thread::sleep(Duration::from_secs_f64(args.debug_delay_ms / 1000.0));
        }
        // Command first: the plant waits for it.
        bus.publish(Topic::Command, k, t, &command)?;
        bus.publish(Topic::Guidance, k, t, &guidance)?;
        next = k + 1;
        measurements = measurements.split_off(&next);
        estimates = estimates.split_off(&next);
        deadline = Instant::now() + Duration::from_secs_f64(scenario.step_timeout);
    }
}
