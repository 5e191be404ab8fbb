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

    /// The scenario, and its text: from the file if given (its `extends` chain resolved,
    /// so the text stands alone; an error names the file of the chain that wrote the bad
    /// value), else from the network.
    pub fn scenario(&self, bus: &mut Bus) -> Result<(ScenarioText, Scenario), StartError> {
        match &self.scenario {
            Some(path) => {
                let source = scenario::Source::read(path)?;
                let s = source.parse()?;
                Ok((source.into(), s))
            }
            None => {
                let text = bus.fetch_scenario(Duration::from_secs_f64(self.scenario_timeout))?;
                let s = Scenario::from_toml(&text.toml, &text.origin)?;
                Ok((text, s))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        node: NodeArgs,
    }

    /// A node given a scenario file that extends a base: it runs the resolved text, and a
    /// bad value it inherits is named at the base's file and line, not at a line of the
    /// merged text.
    #[test]
    fn a_scenario_file_is_read_with_its_chain() {
        let dir = std::env::temp_dir().join(format!("bus-node-chain-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-line.toml");
        let base = std::fs::read_to_string(paper).unwrap();
        std::fs::write(dir.join("base.toml"), &base).unwrap();
        let child = dir.join("child.toml");
        std::fs::write(&child, "extends = \"base.toml\"\nname = \"child\"\n").unwrap();
        let cli = Cli::try_parse_from(["node", "--scenario", child.to_str().unwrap()]).unwrap();
        let net = crate::MemoryNetwork::new();
        let run = RunId::new("chain").unwrap();
        let mut bus = Bus::new(Box::new(net.transport()), run, Node::Plant);
        let (text, s) = cli.node.scenario(&mut bus).unwrap();
        assert_eq!(s.name, "child");
        assert!(!text.toml.contains("extends ="), "{}", text.toml);
        assert_eq!(Scenario::from_toml(&text.toml, "resolved").unwrap(), s);
        std::fs::write(
            dir.join("base.toml"),
            base.replace("k_r = 0.1", "k_r = -0.1"),
        )
        .unwrap();
        let e = cli.node.scenario(&mut bus).unwrap_err().to_string();
        let line = base.lines().position(|l| l.starts_with("k_r")).unwrap() + 1;
        assert!(
            e.contains(&format!("base.toml:{line}: key `controller.k_r`")),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
