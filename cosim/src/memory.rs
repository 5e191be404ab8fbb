//! The in-memory run: the same node loops as the distributed run (`plant_node::run`, …), over
//! a [`MemoryNetwork`] instead of zenoh, taking turns on this thread ([`bus::coop`]: each loop
//! a coroutine, given its turns while this thread, the trace sink, waits). No sockets, no
//! processes, no thread hand-overs: the transport seam's proof that a node loop does not care
//! what carries its messages, and a lockstep trace byte-identical to the other two modes.

use crate::children::Loops;
use crate::run::{collect, Outcome};
use anyhow::Result;
use bus::{Bus, MemoryNetwork};
use controller::Controller;
use plant::Plant;
use protocol::{Node, RunId, ScenarioText};
use scenario::Scenario;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

/// Options of an in-memory run.
#[derive(Debug, Clone)]
pub struct Options {
    pub run_id: RunId,
    /// Record the run into this MCAP file (the recorder node's loop among the others).
    pub record: Option<PathBuf>,
    pub quiet: bool,
}

/// Run a scenario with every node's loop over the in-memory transport, taking turns on this
/// thread.
pub fn run(scenario: &Scenario, text: &ScenarioText, opts: &Options) -> Result<Outcome> {
    run_with(scenario, text, opts, true)
}

/// [`run`], with each node's transport wrapped in the fault layer or not (`fault_layer`
/// false: the scenario's faults do not act; for the benchmark of the layer's cost).
pub fn run_with(
    scenario: &Scenario,
    text: &ScenarioText,
    opts: &Options,
    fault_layer: bool,
) -> Result<Outcome> {
    let start = |net: &MemoryNetwork, run: &RunId, node: Node, scenario: &Scenario| {
        let t = Box::new(net.transport());
        let mut bus = if fault_layer {
            Bus::new(t, run.clone(), node)
        } else {
            Bus::without_fault_layer(t, run.clone(), node)
        };
        bus.install_faults(&scenario.faults, scenario.h);
        bus
    };
    let net = MemoryNetwork::new();
    let run = &opts.run_id;
    let stop = AtomicBool::new(false);
    let full = opts.record.is_none();
    let mut sink = start(&net, run, Node::Trace, scenario);
    crate::distributed::subscribe_sink(&mut sink, full)?;
    sink.serve_scenario(text)?;
    sink.declare_alive()?;

    let mut loops = Loops::new()?;
    let mut required = vec![Node::Plant, Node::Observer, Node::Controller, Node::Trace];

    if let Some(out) = &opts.record {
        required.push(Node::Recorder);
        let mut bus = start(&net, run, Node::Recorder, scenario);
        recorder_node::subscribe(&mut bus)?;
        let ropts = recorder_node::Options::of(scenario, text, run, out.clone(), None)?;
        loops.spawn(Node::Recorder, move || {
            recorder_node::run(bus, ropts, Arc::new(AtomicBool::new(false)))
                .map(|_| ())
                .map_err(|e| e.to_string())
        })?;
    }

    let mut bus = start(&net, run, Node::Observer, scenario);
    observer_node::subscribe(&mut bus)?;
    let config = scenario.observer();
    let oopts = bus::Follow::of(scenario);
    loops.spawn(Node::Observer, move || {
        observer_node::run(bus, config, &oopts)
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?;

    let mut bus = start(&net, run, Node::Controller, scenario);
    controller_node::subscribe(&mut bus)?;
    let controller = Controller::new(&scenario.controller())?;
    let copts = controller_node::Options {
        follow: bus::Follow::of(scenario),
        debug_delay: Duration::ZERO,
        debug_delay_every: 1,
        outages: scenario.faults.outages(),
    };
    loops.spawn(Node::Controller, move || {
        controller_node::run(bus, controller, &copts)
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?;

    let mut bus = start(&net, run, Node::Plant, scenario);
    plant_node::subscribe(&mut bus)?;
    let plant = Plant::new(&scenario.plant());
    let popts = plant_node::Options::of(scenario, required, None);
    loops.spawn(Node::Plant, move || {
        plant_node::run(bus, plant, &popts)
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?;

    let mut outcome = collect(sink, scenario, &mut loops, &stop, opts.quiet, full)?;
    if let Some(path) = &opts.record {
        crate::recorded::take_log(&mut outcome, path, &scenario.faults.outages(), false)?;
    }
    Ok(outcome)
}
