//! The followers' policy: how a node that follows the plant (observer, controller) sees the
//! run ([`Follow`]), how long it waits for a vanished plant ([`PlantWatch`]), and its exit
//! code when the plant ends the run. Not the bus's: the bus carries messages, this is what
//! a node does with the plant's.

use crate::{Bus, BusError, NodeArgs};
use protocol::Node;
use std::time::{Duration, Instant};

/// For the nodes that follow the plant (observer, controller): notices the plant's
/// liveliness token disappearing and gives its end of run a grace period to arrive, since the
/// token and the last data travel on different queues.
#[derive(Debug)]
pub struct PlantWatch {
    gone: Option<Instant>,
    grace: Duration,
}

impl Default for PlantWatch {
    fn default() -> Self {
        PlantWatch::new(PlantWatch::GRACE)
    }
}

impl PlantWatch {
    /// Grace period for the end of run after the plant's token disappeared.
    pub const GRACE: Duration = Duration::from_secs(2);

    /// A watch that waits `grace` (at least [`PlantWatch::GRACE`]) for a vanished plant: to
    /// come back over a reconnected link, or for its end of run.
    pub fn new(grace: Duration) -> PlantWatch {
        PlantWatch {
            gone: None,
            grace: grace.max(PlantWatch::GRACE),
        }
    }

    /// Note a liveliness change.
    pub fn note(&mut self, node: Node, alive: bool) {
        if node == Node::Plant {
            if alive {
                // Back (a reconnected link).
                self.gone = None;
            } else {
                self.gone.get_or_insert_with(Instant::now);
            }
        }
    }

    /// Fail once the plant has been gone longer than the grace period.
    pub fn check(&self, step: u64) -> Result<(), BusError> {
        match self.gone {
            Some(t) if t.elapsed() > self.grace => Err(BusError::PlantLeft { step }),
            _ => Ok(()),
        }
    }
}

/// The run as a node that follows the plant (observer, controller) sees it.
#[derive(Debug, Clone)]
pub struct Follow {
    /// N: the run has steps k = 0 … N (inputs for later steps are ignored).
    pub steps: u64,
    /// Control sample time h, s.
    pub h: f64,
    /// How long to wait for the first input (the plant may still wait for its peers).
    pub start_timeout: Duration,
    /// How long to wait for the next input.
    pub step_timeout: Duration,
    /// How long to wait for the sinks after the last message.
    pub linger: Duration,
    /// The first step this node takes part in: 0, or the step a restarted node rejoins at.
    pub start_step: u64,
    /// A node restarted after a failure: it joins at the first step it sees.
    pub rejoin: bool,
    /// Lockstep (not real time): at the step a restarted node rejoins at, the plant waits
    /// until every peer has seen the new process, so everything published from that step on
    /// is routed to it.
    pub lockstep: bool,
    /// Debug: fail at this step (not in a rejoined process).
    pub crash_at: Option<u64>,
    /// `[supervisor]`: the run goes on when the observer dies (the controller degrades).
    pub tolerate_observer_loss: bool,
    /// How long a vanished plant may take to come back (`[runtime] reconnect_timeout`).
    pub reconnect: Duration,
}

impl Follow {
    /// With a node's command-line options (rejoin, debug crash).
    pub fn with_args(self, args: &NodeArgs) -> Follow {
        Follow {
            start_step: args.rejoin_step.unwrap_or(0),
            rejoin: args.rejoin,
            lockstep: args.realtime.is_none(),
            crash_at: args
                .debug_crash_at_step
                .filter(|_| !args.rejoin && args.rejoin_step.is_none()),
            ..self
        }
    }
}

impl Follow {
    /// From a scenario: its steps, h and timeouts; the first input may take the peer
    /// timeout on top of a step's.
    pub fn of(s: &scenario::Scenario) -> Follow {
        let reconnect = Duration::from_secs_f64(s.plant_grace());
        // No input during a partition is not a dead plant while it may still come back.
        let step_timeout = Duration::from_secs_f64(s.step_timeout).max(reconnect);
        Follow {
            steps: s.steps(),
            h: s.h,
            start_timeout: Duration::from_secs_f64(s.peer_timeout) + step_timeout,
            step_timeout,
            linger: Bus::SINK_LINGER,
            start_step: 0,
            rejoin: false,
            lockstep: true,
            crash_at: None,
            tolerate_observer_loss: s.faults.supervision.tolerates(Node::Observer),
            reconnect,
        }
    }
}

/// Exit code of a node when the plant ends the run: 1 if the run failed, else 0.
pub fn end_exit_code(end: &protocol::EndOfRun) -> std::process::ExitCode {
    if end.reason == protocol::EndReason::Failed {
        std::process::ExitCode::from(1)
    } else {
        std::process::ExitCode::SUCCESS
    }
}
