//! What a node knows of its run's liveliness tokens (`protocol::keys::Token`): who is alive,
//! which process each one is, who sees whom; and the tokens the node itself must declare or
//! withdraw in answer (its own `link/` and `seen/` tokens, so that the tokens always say what
//! it sees now). Pure: the [`crate::Bus`] feeds it the token changes and carries out its
//! answers on the transport.

use protocol::keys::Token;
use protocol::Node;
use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

/// A token this node must declare (`true`) or withdraw (`false`) in answer to a change.
pub type Answer = (Token, bool);

/// How a token changed who is alive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Presence {
    /// `node` came (the token of its first process appeared) or left (its last one's went).
    Node { node: Node, alive: bool },
    /// A process of another node left while a newer one of it is already there: a restart,
    /// whose new process was seen before its old one had gone.
    Replaced { node: Node },
}

#[derive(Debug)]
pub struct Ledger {
    me: Node,
    incarnation: u64,
    /// Tokens seen alive (other nodes', and this node's own as they come back).
    seen: BTreeSet<Token>,
    /// Nodes seen alive at some point of this run (this one included).
    ever_alive: BTreeSet<Node>,
    /// When each node's last process token disappeared (while it stays away).
    left_at: BTreeMap<Node, Instant>,
}

impl Ledger {
    /// The ledger of process `incarnation` of `me`.
    pub fn new(me: Node, incarnation: u64) -> Ledger {
        Ledger {
            me,
            incarnation,
            seen: BTreeSet::new(),
            ever_alive: BTreeSet::new(),
            left_at: BTreeMap::new(),
        }
    }

    /// Note a token appearing or disappearing. Returns how it changed who is alive, and the
    /// tokens to declare or withdraw: a node seen (again) gets this node's
    /// `link/<me>/<node>`, its process a `seen/<me>/<node>/<id>`; when it disappears (it
    /// left, or the link to it broke) they are withdrawn.
    ///
    /// A node is alive while the token of one of its processes (`incarnation/<node>/<id>`)
    /// is: two processes of one node (a restart's old and new one) share the `alive/<node>`
    /// key, and the new one's token may be seen before the old one's has gone, so that key
    /// alone would say the node left when only its old process did.
    pub fn note(&mut self, token: Token, alive: bool) -> (Option<Presence>, Vec<Answer>) {
        let Token::Incarnation(node, id) = token else {
            if alive {
                self.seen.insert(token);
            } else {
                self.seen.remove(&token);
            }
            return (None, Vec::new());
        };
        let before = self.is_alive(node);
        let changed = if alive {
            self.seen.insert(token)
        } else {
            self.seen.remove(&token)
        };
        let after = self.is_alive(node);
        let mut answers = Vec::new();
        // This node's own `seen/` and `link/` tokens follow the other nodes' process
        // tokens: declared for each process token seen, and for a node while one is.
        if node != self.me && changed {
            answers.push((Token::Seen(self.me, node, id), alive));
        }
        if before == after {
            // An old process left and a newer one is there: a restart. (The newest one
            // leaving while an older token lingers, its session not yet expired, is not told:
            // the node leaves when that token goes.)
            let replaced = changed
                && !alive
                && node != self.me
                && self.incarnation_of(node).is_some_and(|newest| newest > id);
            return (replaced.then_some(Presence::Replaced { node }), answers);
        }
        if after {
            self.ever_alive.insert(node);
            self.left_at.remove(&node);
        } else {
            self.left_at.entry(node).or_insert_with(Instant::now);
        }
        if node != self.me {
            answers.push((Token::Link(self.me, node), after));
        }
        (Some(Presence::Node { node, alive: after }), answers)
    }

    /// Is `node` alive as far as this node knows (is one of its processes)?
    pub fn is_alive(&self, node: Node) -> bool {
        self.seen
            .range(Token::Incarnation(node, 0)..=Token::Incarnation(node, u64::MAX))
            .next()
            .is_some()
    }

    /// This process's incarnation (its start time: a restarted node is a new one).
    pub fn incarnation(&self) -> u64 {
        self.incarnation
    }

    /// The incarnation id of `node`'s process alive now, as far as this node knows (the
    /// newest, should the predecessor's token not have gone yet).
    pub fn incarnation_of(&self, node: Node) -> Option<u64> {
        if node == self.me {
            return Some(self.incarnation);
        }
        self.seen
            .iter()
            .filter_map(|t| match t {
                Token::Incarnation(n, id) if *n == node => Some(*id),
                _ => None,
            })
            .max()
    }

    /// Does `a` see the process of `b` alive now (not an earlier one)?
    pub fn sees_incarnation(&self, a: Node, b: Node) -> bool {
        let Some(id) = self.incarnation_of(b) else {
            return false;
        };
        if a == self.me {
            // Its own view: it declared `seen/` for every process token it holds.
            b != self.me && self.seen.contains(&Token::Incarnation(b, id))
        } else {
            self.seen.contains(&Token::Seen(a, b, id))
        }
    }

    /// Does `a` see `b` alive (its `link/<a>/<b>`, or this node's own view)?
    pub fn linked(&self, a: Node, b: Node) -> bool {
        if a == self.me {
            b != self.me && self.is_alive(b)
        } else {
            self.seen.contains(&Token::Link(a, b))
        }
    }

    /// Links missing for a full mesh among `nodes` (pairs `a → b` where a has not seen b).
    pub fn missing_links(&self, nodes: &[Node]) -> Vec<(Node, Node)> {
        let mut missing = Vec::new();
        for &a in nodes {
            for &b in nodes {
                if a != b && !self.linked(a, b) {
                    missing.push((a, b));
                }
            }
        }
        missing
    }

    /// Nodes seen alive at some point of this run (this one included).
    pub fn nodes_seen(&self) -> impl Iterator<Item = Node> + '_ {
        self.ever_alive.iter().copied()
    }

    /// How long `node` has been gone (its last process left and none came back).
    pub fn gone_for(&self, node: Node) -> Option<Duration> {
        self.left_at.get(&node).map(Instant::elapsed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Node::{Controller, Observer, Plant, Recorder};

    #[test]
    fn a_node_seen_gets_a_link_token_withdrawn_when_it_goes() {
        let mut l = Ledger::new(Plant, 1);
        assert!(!l.is_alive(Observer));
        let (change, answers) = l.note(Token::Incarnation(Observer, 4), true);
        assert_eq!(
            change,
            Some(Presence::Node {
                node: Observer,
                alive: true
            })
        );
        assert_eq!(
            answers,
            [
                (Token::Seen(Plant, Observer, 4), true),
                (Token::Link(Plant, Observer), true)
            ]
        );
        assert!(l.is_alive(Observer) && l.linked(Plant, Observer));
        // Seen again: nothing new to declare. The `alive/` key says nothing by itself.
        assert_eq!(
            l.note(Token::Incarnation(Observer, 4), true),
            (None, vec![])
        );
        assert_eq!(l.note(Token::Alive(Observer), false), (None, vec![]));
        assert!(l.is_alive(Observer));
        let (change, answers) = l.note(Token::Incarnation(Observer, 4), false);
        assert_eq!(
            change,
            Some(Presence::Node {
                node: Observer,
                alive: false
            })
        );
        assert_eq!(
            answers,
            [
                (Token::Seen(Plant, Observer, 4), false),
                (Token::Link(Plant, Observer), false)
            ]
        );
        assert!(!l.is_alive(Observer) && !l.linked(Plant, Observer));
        assert!(l.gone_for(Observer).is_some());
        assert_eq!(l.nodes_seen().collect::<Vec<_>>(), [Observer]);
        // A delete of a token never seen changes nothing.
        assert_eq!(
            l.note(Token::Incarnation(Observer, 3), false),
            (None, vec![])
        );
        // Back: no longer gone.
        l.note(Token::Incarnation(Observer, 4), true);
        assert!(l.gone_for(Observer).is_none());
        // Its own token is no link.
        let (change, answers) = l.note(Token::Incarnation(Plant, 1), true);
        assert_eq!(
            change,
            Some(Presence::Node {
                node: Plant,
                alive: true
            })
        );
        assert_eq!(answers, []);
    }

    /// A restart's two processes, whichever order their tokens are seen in: the node is never
    /// taken for gone while one of them is there, and the old one's leaving is told.
    #[test]
    fn a_restart_keeps_the_node_alive_whichever_token_comes_first() {
        // The new process's token first: no gap, the old one's leaving is a replacement.
        let mut l = Ledger::new(Recorder, 1);
        l.note(Token::Incarnation(Plant, 5), true);
        let (change, answers) = l.note(Token::Incarnation(Plant, 9), true);
        assert_eq!(change, None);
        assert_eq!(answers, [(Token::Seen(Recorder, Plant, 9), true)]);
        let (change, answers) = l.note(Token::Incarnation(Plant, 5), false);
        assert_eq!(change, Some(Presence::Replaced { node: Plant }));
        assert_eq!(answers, [(Token::Seen(Recorder, Plant, 5), false)]);
        assert!(l.is_alive(Plant) && l.linked(Recorder, Plant) && l.gone_for(Plant).is_none());
        assert_eq!(l.incarnation_of(Plant), Some(9));
        // The old one's token first: the node left and came back.
        let mut l = Ledger::new(Recorder, 1);
        l.note(Token::Incarnation(Plant, 5), true);
        let (change, _) = l.note(Token::Incarnation(Plant, 5), false);
        assert_eq!(
            change,
            Some(Presence::Node {
                node: Plant,
                alive: false
            })
        );
        assert!(!l.linked(Recorder, Plant));
        let (change, answers) = l.note(Token::Incarnation(Plant, 9), true);
        assert_eq!(
            change,
            Some(Presence::Node {
                node: Plant,
                alive: true
            })
        );
        assert!(answers.contains(&(Token::Link(Recorder, Plant), true)));
        assert!(l.is_alive(Plant) && l.linked(Recorder, Plant));
        // The newest process leaving while an older token lingers (its session not expired
        // yet) is no restart: the node leaves when that token goes.
        l.note(Token::Incarnation(Plant, 12), true);
        assert_eq!(l.note(Token::Incarnation(Plant, 12), false).0, None);
        // This node's own predecessor leaving is no news of a peer.
        let mut l = Ledger::new(Plant, 9);
        l.note(Token::Incarnation(Plant, 9), true);
        l.note(Token::Incarnation(Plant, 5), true);
        assert_eq!(l.note(Token::Incarnation(Plant, 5), false), (None, vec![]));
    }

    #[test]
    fn a_process_seen_gets_a_seen_token_and_the_newest_is_the_one_alive() {
        let mut l = Ledger::new(Plant, 1);
        assert_eq!(
            l.note(Token::Incarnation(Controller, 5), true).1,
            [
                (Token::Seen(Plant, Controller, 5), true),
                (Token::Link(Plant, Controller), true)
            ]
        );
        assert_eq!(l.incarnation_of(Controller), Some(5));
        assert_eq!(l.incarnation_of(Plant), Some(1));
        assert!(l.sees_incarnation(Plant, Controller));
        // A restarted controller (a newer process) before the old token went.
        l.note(Token::Incarnation(Controller, 9), true);
        assert_eq!(l.incarnation_of(Controller), Some(9));
        assert!(l.sees_incarnation(Plant, Controller));
        assert_eq!(
            l.note(Token::Incarnation(Controller, 5), false).1,
            [(Token::Seen(Plant, Controller, 5), false)]
        );
        // The observer's view of the new process comes with its own token.
        assert!(!l.sees_incarnation(Observer, Controller));
        l.note(Token::Seen(Observer, Controller, 5), true);
        assert!(!l.sees_incarnation(Observer, Controller), "an old process");
        l.note(Token::Seen(Observer, Controller, 9), true);
        assert!(l.sees_incarnation(Observer, Controller));
        // Its own incarnation needs no seen token.
        assert_eq!(l.note(Token::Incarnation(Plant, 1), true).1, []);
    }

    #[test]
    fn the_mesh_is_complete_once_every_pair_sees_each_other() {
        let mut l = Ledger::new(Plant, 1);
        let nodes = [Plant, Observer, Controller];
        assert_eq!(l.missing_links(&nodes).len(), 6);
        l.note(Token::Incarnation(Observer, 2), true);
        l.note(Token::Incarnation(Controller, 3), true);
        l.note(Token::Link(Observer, Plant), true);
        l.note(Token::Link(Observer, Controller), true);
        l.note(Token::Link(Controller, Plant), true);
        assert_eq!(l.missing_links(&nodes), [(Controller, Observer)]);
        l.note(Token::Link(Controller, Observer), true);
        assert!(l.missing_links(&nodes).is_empty());
        l.note(Token::Link(Controller, Observer), false);
        assert_eq!(l.missing_links(&nodes), [(Controller, Observer)]);
    }
}
