//! What the plant knows of its peers between steps: which left and how the scenario takes
//! it, which may still reconnect and since when, which came back and are waited for before
//! the next step. A pure record per node ([`Peers`]: one [`Peer`] each), told the liveliness
//! changes the bus reports; the plant's node turns its answers into events and errors.

use protocol::Node;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How the scenario takes a peer's leaving.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Leaving {
    /// A planned outage (`[[faults]]` kill or restart) of the node: it comes back when the
    /// scenario says, nothing else is due.
    pub planned: bool,
    /// The supervisor restarts it (`restart = "on-failure"`) and the run is in lockstep:
    /// the plant waits for the new process before its next step.
    pub restarted: bool,
    /// Whether the run goes on without it.
    pub tolerated: Tolerated,
}

/// Whether the run goes on without a peer that left unplanned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tolerated {
    /// No: the run fails.
    No,
    /// For good (`[supervisor]`).
    ForGood,
    /// While it may reconnect (`[runtime] reconnect_timeout`).
    Reconnect,
}

/// What a peer's leaving changed, for the node's event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Left {
    /// Nothing to tell (planned, not tolerated, or already lost).
    Quiet,
    /// Lost now: the run goes on without it ([`Tolerated::ForGood`]).
    ForGood,
    /// Lost now: the run waits for it to reconnect ([`Tolerated::Reconnect`]).
    Reconnecting,
}

/// What the plant knows of one peer.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Peer {
    /// Its old process has left (what a planned restart waits for, besides the new one).
    pub departed: bool,
    /// Left unplanned, tolerated, and not back.
    pub lost: bool,
    /// Came back (or is restarted) after it left: the plant waits for the mesh before its
    /// next step.
    pub back: bool,
    /// Left and may reconnect: since when (the run fails past `reconnect_timeout`).
    pub gone_since: Option<Instant>,
}

/// The plant's record of its peers.
#[derive(Debug, Clone, Default)]
pub struct Peers {
    peers: BTreeMap<Node, Peer>,
}

impl Peers {
    /// What is known of `node` (a peer never heard of is all `false`).
    pub fn get(&self, node: Node) -> Peer {
        self.peers.get(&node).copied().unwrap_or_default()
    }

    fn entry(&mut self, node: Node) -> &mut Peer {
        self.peers.entry(node).or_default()
    }

    /// `node`'s (last) process left at `now`, taken as `how` says.
    pub fn left(&mut self, node: Node, how: Leaving, now: Instant) -> Left {
        let p = self.entry(node);
        p.departed = true;
        if how.planned {
            return Left::Quiet;
        }
        if how.restarted {
            p.back = true;
        }
        if how.tolerated == Tolerated::No || p.lost {
            return Left::Quiet;
        }
        p.lost = true;
        if how.tolerated == Tolerated::ForGood {
            Left::ForGood
        } else {
            p.gone_since = Some(now);
            Left::Reconnecting
        }
    }

    /// A process of `node` came. A peer that was lost, or is restarted, is back: the plant
    /// waits for the mesh before its next step ([`Peers::returned`]).
    pub fn came(&mut self, node: Node) {
        let p = self.entry(node);
        p.gone_since = None;
        let returning = std::mem::take(&mut p.lost) || p.back;
        if returning {
            p.back = true;
            p.departed = false;
        }
    }

    /// Is `node` lost (left unplanned, tolerated, not back)?
    pub fn is_lost(&self, node: Node) -> bool {
        self.get(node).lost
    }

    /// Is `node` lost or back but not rejoined yet (its input of this step will not come)?
    pub fn is_away(&self, node: Node) -> bool {
        let p = self.get(node);
        p.lost || p.back
    }

    /// Has the old process of `node` left?
    pub fn has_departed(&self, node: Node) -> bool {
        self.get(node).departed
    }

    /// A peer gone longer than `reconnect` at `now`: the run fails.
    pub fn overdue(&self, now: Instant, reconnect: Duration) -> Option<Node> {
        self.peers
            .iter()
            .find(|(_, p)| {
                p.gone_since
                    .is_some_and(|t| now.duration_since(t) > reconnect)
            })
            .map(|(&n, _)| n)
    }

    /// The peers back and waited for before the next step.
    pub fn returned(&self) -> Vec<Node> {
        self.peers
            .iter()
            .filter(|(_, p)| p.back)
            .map(|(&n, _)| n)
            .collect()
    }

    /// The nodes `due` back from a planned outage and the ones `returned` have rejoined:
    /// nothing is waited for of them any more.
    pub fn rejoined(&mut self, due: &[Node], returned: &[Node]) {
        for &n in due {
            self.entry(n).departed = false;
        }
        for &n in returned {
            self.entry(n).back = false;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Node::{Controller, Observer, Recorder};

    const RECONNECT: Leaving = Leaving {
        planned: false,
        restarted: false,
        tolerated: Tolerated::Reconnect,
    };

    #[test]
    fn a_planned_outage_only_marks_the_old_process_gone() {
        let mut p = Peers::default();
        let how = Leaving {
            planned: true,
            restarted: true,
            tolerated: Tolerated::Reconnect,
        };
        assert_eq!(p.left(Controller, how, Instant::now()), Left::Quiet);
        assert_eq!(
            p.get(Controller),
            Peer {
                departed: true,
                ..Peer::default()
            }
        );
        // Its new process: the departure stays until the plant saw it rejoin.
        p.came(Controller);
        assert!(p.has_departed(Controller) && !p.is_away(Controller));
        p.rejoined(&[Controller], &[]);
        assert_eq!(p.get(Controller), Peer::default());
    }

    #[test]
    fn a_tolerated_peer_is_lost_once_then_back_until_it_rejoined() {
        let mut p = Peers::default();
        let t0 = Instant::now();
        assert_eq!(p.left(Observer, RECONNECT, t0), Left::Reconnecting);
        assert!(p.is_lost(Observer) && p.is_away(Observer));
        // Told twice (its link and its process): one loss.
        assert_eq!(p.left(Observer, RECONNECT, t0), Left::Quiet);
        let late = t0 + Duration::from_secs(4);
        assert_eq!(p.overdue(late, Duration::from_secs(3)), Some(Observer));
        assert_eq!(p.overdue(late, Duration::from_secs(5)), None);
        p.came(Observer);
        assert!(!p.is_lost(Observer) && p.is_away(Observer));
        assert_eq!(p.returned(), [Observer]);
        assert_eq!(p.overdue(late, Duration::ZERO), None);
        p.rejoined(&[], &[Observer]);
        assert!(!p.is_away(Observer) && p.returned().is_empty());
        // Lost for good: no clock.
        let for_good = Leaving {
            tolerated: Tolerated::ForGood,
            ..RECONNECT
        };
        assert_eq!(p.left(Recorder, for_good, t0), Left::ForGood);
        assert_eq!(p.get(Recorder).gone_since, None);
    }

    #[test]
    fn a_restarted_peer_is_waited_for_even_when_the_run_fails_without_it() {
        let mut p = Peers::default();
        let how = Leaving {
            planned: false,
            restarted: true,
            tolerated: Tolerated::No,
        };
        assert_eq!(p.left(Controller, how, Instant::now()), Left::Quiet);
        assert!(p.is_away(Controller) && !p.is_lost(Controller));
        assert_eq!(p.returned(), [Controller]);
        p.came(Controller);
        assert!(
            !p.has_departed(Controller),
            "back: its departure is done with"
        );
        assert_eq!(p.returned(), [Controller]);
    }
}
