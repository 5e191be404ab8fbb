//! `observer`: the current observer (6) as its own process.
//!
//! Subscribes to the plant's measurements, publishes the estimate for step 0 (its initial
//! state) and, on measurement k, the estimate for step k+1 (see the step protocol in the
//! `protocol` crate). Exits 0 when the plant ends the run.

use anyhow::{bail, Result};
use bus::{Incoming, NodeArgs};
use clap::Parser;
use observer::Observer;
use protocol::{EndOfRun, EventKind, Measurement, Node, Topic};
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(
    name = "observer",
    version,
    about = "Ocean current observer node (Moe et al. 2014, eq. 6)"
)]
struct Args {
    #[command(flatten)]
    node: NodeArgs,
}

fn main() -> ExitCode {
    bus::exit_code("observer", run(Args::parse()))
}

fn run(args: Args) -> Result<ExitCode> {
    let mut bus = args.node.open(Node::Observer)?;
    bus.subscribe(Topic::Measurement)?;
    bus.subscribe(Topic::End)?;
    bus.watch_liveliness()?;
    bus.advertise(Topic::Estimate)?;
    let text = args.node.scenario_text(&bus)?;
    let scenario = NodeArgs::parse(&text)?;
    bus.declare_alive()?;

    let mut observer = Observer::new(&scenario);
    let n = scenario.steps();
    let mut expected = 0u64;
    // Before the first measurement the plant may still be waiting for its peers.
    let mut deadline =
        Instant::now() + Duration::from_secs_f64(scenario.peer_timeout + scenario.step_timeout);
    let mut plant = bus::PlantWatch::default();
    loop {
        plant.check(expected)?;
        if Instant::now() > deadline {
            bail!(
                "no measurement for {:.1} s (waiting for step {expected} on {}): is the plant running with run id `{}`?",
                scenario.step_timeout,
                Topic::Measurement.key(bus.run_id()),
                bus.run_id()
            );
        }
        let Some(item) = bus.recv_timeout(Duration::from_millis(100)) else {
            continue;
        };
        match item {
            Incoming::Liveliness { key, alive } => plant.note(&mut bus, &key, alive)?,
            Incoming::Data {
                topic: Topic::Measurement,
                payload,
            } => {
                let Some(env) = bus.decode::<Measurement>(Topic::Measurement, &payload) else {
                    continue;
                };
                let k = env.step;
                if k < expected {
                    bus.event(
                        EventKind::StaleMessage,
                        k,
                        env.t,
                        format!("measurement {k} after {expected}"),
                    )?;
                    continue;
                }
                if k == 0 {
                    bus.publish(Topic::Estimate, 0, env.t, &observer.estimate())?;
                }
                if k < n {
                    observer.update(&env.body);
                    let t_next = (k + 1) as f64 * scenario.h;
                    bus.publish(Topic::Estimate, k + 1, t_next, &observer.estimate())?;
                }
                expected = k + 1;
                deadline = Instant::now() + Duration::from_secs_f64(scenario.step_timeout);
            }
            Incoming::Data {
                topic: Topic::End,
                payload,
            } => {
                if let Some(env) = bus.decode::<EndOfRun>(Topic::End, &payload) {
                    bus.close();
                    return Ok(bus::end_exit_code(&env.body));
                }
            }
            _ => {}
        }
    }
}
