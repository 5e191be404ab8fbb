//! Command-line options and start-up shared by the node binaries.

use crate::{Bus, BusError, ZenohArgs};
use protocol::{Node, RunId, ScenarioText};
use scenario::Scenario;
use std::path::PathBuf;
use std::time::Duration;

/// Options every node binary takes.
#[derive(Debug, Clone, clap::Args)]
pub struct NodeArgs {
    /// Run id: every key expression of the run is under `cosim/<run-id>/`.
    #[arg(long, default_value = "default")]
    pub run_id: String,
    /// Scenario file. Without it the node fetches the scenario from the run's queryable
    /// `cosim/<run-id>/scenario` (served by the launcher, or by a plant given the file).
    #[arg(long, value_name = "FILE.toml")]
    pub scenario: Option<PathBuf>,
    /// How long to wait for the scenario from the network, s.
    #[arg(long, default_value_t = 10.0, value_name = "SECONDS")]
    pub scenario_timeout: f64,
    /// This process replaces one the scenario restarts: it joins the running simulation at
    /// step K (the launcher passes it; inputs of earlier steps are not for it).
    #[arg(long, value_name = "K", conflicts_with = "rejoin")]
    pub rejoin_step: Option<u64>,
    /// This process replaces one that failed (the launcher's restart policy): it joins the
    /// running simulation at the first step it sees.
    #[arg(long)]
    pub rejoin: bool,
    /// The run is paced to wall time × RTF (default 1.0) instead of lockstep. The plant
    /// keeps that pace; a restarted node needs to know it, because only in lockstep does the
    /// plant hold the run until every peer routes to the new process.
    #[arg(long, value_name = "RTF", num_args = 0..=1, default_missing_value = "1.0")]
    pub realtime: Option<f64>,
    /// Debug: fail at step K (to exercise the restart policy and `on_node_loss`).
    #[arg(long, value_name = "K", hide = true)]
    pub debug_crash_at_step: Option<u64>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// Errors at node start-up.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    RunId(#[from] protocol::keys::BadRunId),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Scenario(#[from] scenario::ScenarioError),
}

impl NodeArgs {
    pub fn run_id(&self) -> Result<RunId, StartError> {
        Ok(RunId::new(&self.run_id)?)
    }

    /// Open the bus for `node`.
    pub fn open(&self, node: Node) -> Result<Bus, StartError> {
        Ok(Bus::open(&self.zenoh, self.run_id()?, node)?)
    }

    /// The scenario text: from the file if given, else from the network.
    pub fn scenario_text(&self, bus: &mut Bus) -> Result<ScenarioText, StartError> {
        match &self.scenario {
            Some(path) => {
                // With its `extends` chain resolved: the text stands alone.
                let source = scenario::Source::read(path)?;
                Ok(ScenarioText {
                    origin: source.origin,
                    toml: source.toml,
                })
            }
            None => Ok(bus.fetch_scenario(Duration::from_secs_f64(self.scenario_timeout))?),
        }
    }

    /// Parse a scenario text.
    pub fn parse(text: &ScenarioText) -> Result<Scenario, StartError> {
        Ok(Scenario::from_toml(&text.toml, &text.origin)?)
    }
}
