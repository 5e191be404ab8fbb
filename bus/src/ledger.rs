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

#[derive(Debug)]
pub struct Ledger {
    me: Node,
    incarnation: u64,
    /// Tokens seen alive (other nodes', and this node's own as they come back).
    seen: BTreeSet<Token>,
    /// Nodes seen alive at some point of this run (this one included).
    ever_alive: BTreeSet<Node>,
    /// When each node's `alive` token disappeared (while it stays away).
    left_at: BTreeMap<Node, Instant>,
    /// The nodes this node declared a `link/<me>/<node>` token for.
    linked: BTreeSet<Node>,
    /// The processes this node declared a `seen/<me>/<node>/<id>` token for.
    sees: BTreeSet<(Node, u64)>,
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
            linked: BTreeSet::new(),
            sees: BTreeSet::new(),
        }
    }

    /// Note a token appearing or disappearing. Returns the node whose `alive` token changed
    /// (and how), and the tokens to declare or withdraw: a node seen (again) gets this node's
    /// `link/<me>/<node>`, its process a `seen/<me>/<node>/<id>`; when it disappears (it
    /// left, or the link to it broke) they are withdrawn.
    pub fn note(&mut self, token: Token, alive: bool) -> (Option<(Node, bool)>, Vec<Answer>) {
        if alive {
            self.seen.insert(token);
        } else {
            self.seen.remove(&token);
        }
        let mut answers = Vec::new();
        match token {
            Token::Incarnation(other, id) if other != self.me => {
                let changed = if alive {
                    self.sees.insert((other, id))
                } else {
                    self.sees.remove(&(other, id))
                };
                if changed {
                    answers.push((Token::Seen(self.me, other, id), alive));
                }
            }
            Token::Alive(other) => {
                if alive {
                    self.ever_alive.insert(other);
                    self.left_at.remove(&other);
                } else {
                    self.left_at.entry(other).or_insert_with(Instant::now);
                }
                if other != self.me {
                    let changed = if alive {
                        self.linked.insert(other)
                    } else {
                        self.linked.remove(&other)
                    };
                    if changed {
                        answers.push((Token::Link(self.me, other), alive));
                    }
                }
                return (Some((other, alive)), answers);
            }
            _ => {}
        }
        (None, answers)
    }

    /// Is `node` alive as far as this node knows?
    pub fn is_alive(&self, node: Node) -> bool {
        self.seen.contains(&Token::Alive(node))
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
            self.sees.contains(&(b, id))
        } else {
            self.seen.contains(&Token::Seen(a, b, id))
        }
    }

    /// Does `a` see `b` alive (its `link/<a>/<b>`, or this node's own view)?
    pub fn linked(&self, a: Node, b: Node) -> bool {
        if a == self.me {
            self.linked.contains(&b)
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

    /// How long `node` has been gone (its `alive` token disappeared and did not come back).
    pub fn gone_for(&self, node: Node) -> Option<Duration> {
        self.left_at.get(&node).map(Instant::elapsed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Node::{Controller, Observer, Plant};

    #[test]
    fn a_node_seen_gets_a_link_token_withdrawn_when_it_goes() {
        let mut l = Ledger::new(Plant, 1);
        assert!(!l.is_alive(Observer));
        let (change, answers) = l.note(Token::Alive(Observer), true);
        assert_eq!(change, Some((Observer, true)));
        assert_eq!(answers, [(Token::Link(Plant, Observer), true)]);
        assert!(l.is_alive(Observer) && l.linked(Plant, Observer));
        // Seen again: nothing new to declare.
        assert_eq!(l.note(Token::Alive(Observer), true).1, []);
        let (change, answers) = l.note(Token::Alive(Observer), false);
        assert_eq!(change, Some((Observer, false)));
        assert_eq!(answers, [(Token::Link(Plant, Observer), false)]);
        assert!(!l.is_alive(Observer) && !l.linked(Plant, Observer));
        assert!(l.gone_for(Observer).is_some());
        assert_eq!(l.nodes_seen().collect::<Vec<_>>(), [Observer]);
        // Back: no longer gone.
        l.note(Token::Alive(Observer), true);
        assert!(l.gone_for(Observer).is_none());
        // Its own token is no link.
        let (change, answers) = l.note(Token::Alive(Plant), true);
        assert_eq!((change, answers), (Some((Plant, true)), vec![]));
    }

    #[test]
    fn a_process_seen_gets_a_seen_token_and_the_newest_is_the_one_alive() {
        let mut l = Ledger::new(Plant, 1);
        assert_eq!(
            l.note(Token::Incarnation(Controller, 5), true).1,
            [(Token::Seen(Plant, Controller, 5), true)]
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
        l.note(Token::Alive(Observer), true);
        l.note(Token::Alive(Controller), true);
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
