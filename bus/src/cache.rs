//! A node's publication cache: the last [`CACHE_DEPTH`] envelopes it published on each key,
//! exactly as they went out, served on `cosim/<run>/cache/<node>` ([`protocol::CacheRequest`]
//! → [`protocol::CacheReply`]).
//!
//! Publishers use `CongestionControl::Drop` (see the `zenoh_transport` module): a copy towards
//! a destination whose queue stayed full is dropped, and a transport closed by its lease drops
//! what it still held. What the loop lost it rides out (the plant holds, the observer
//! predicts); what a recorder lost it asks for here, by sequence number, once the link is up
//! again, so that a recording is complete after a partition heals.

use bytes::Bytes;
use protocol::{CacheReply, CacheRequest, Topic};
use std::collections::{BTreeMap, VecDeque};

/// Envelopes kept per key: 6 000, i.e. 300 s of run at the paper's h = 0.05 s (one message
/// per key per step). Older ones are gone: a gap older than that stays missing, and the
/// recorder's counts say so.
pub const CACHE_DEPTH: usize = 6000;

/// The last `depth` envelopes published per topic.
#[derive(Debug)]
pub struct PublicationCache {
    depth: usize,
    /// Per topic: (sequence number, step, envelope).
    keys: BTreeMap<Topic, VecDeque<(u64, u64, Bytes)>>,
    /// Whose numbering it holds, when not the answering process's own (a plant that went on
    /// from a checkpoint).
    pub numbering: Option<u64>,
}

impl PublicationCache {
    pub fn new(depth: usize) -> PublicationCache {
        PublicationCache {
            depth: depth.max(1),
            keys: BTreeMap::new(),
            numbering: None,
        }
    }

    /// Keep the envelope `payload` of step `step` published with sequence number `seq` on
    /// `topic` (sequence numbers of a topic ascend by one). The newest `seq` kept again
    /// replaces its envelope: a put that failed leaves its number to the next message.
    /// The cache shares the bytes with the frame that went out (no copy).
    pub fn keep(&mut self, topic: Topic, seq: u64, step: u64, payload: &Bytes) {
        let q = self.keys.entry(topic).or_default();
        if let Some((_, k, buf)) = q.back_mut().filter(|(s, _, _)| *s == seq) {
            *k = step;
            *buf = payload.clone();
            return;
        }
        if q.len() == self.depth {
            q.pop_front();
        }
        q.push_back((seq, step, payload.clone()));
    }

    /// The answer to `req` from the process `incarnation`.
    pub fn answer(&self, req: &CacheRequest, incarnation: u64) -> CacheReply {
        let incarnation = self.numbering.unwrap_or(incarnation);
        let q = Topic::parse_suffix(&req.key).and_then(|(t, _)| self.keys.get(&t));
        let Some(q) = q else {
            return CacheReply {
                incarnation,
                frames: Vec::new(),
                oldest: None,
            };
        };
        let oldest = q.front().map(|(s, _, _)| *s);
        let mut frames: Vec<Vec<u8>> = req
            .seqs
            .iter()
            .filter_map(|&seq| {
                let first = oldest?;
                // Consecutive sequence numbers: the entry's index is its distance to the oldest.
                let (s, _, p) = q.get(usize::try_from(seq.checked_sub(first)?).ok()?)?;
                (*s == seq).then(|| p.to_vec())
            })
            .collect();
        if let Some(from) = req.from_step {
            frames.extend(
                q.iter()
                    .filter(|(s, k, _)| *k >= from && !req.seqs.contains(s))
                    .map(|(_, _, p)| p.to_vec()),
            );
        }
        CacheReply {
            incarnation,
            frames,
            oldest,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(seqs: &[u64]) -> CacheRequest {
        CacheRequest {
            key: "controller/command".into(),
            seqs: seqs.to_vec(),
            from_step: None,
        }
    }

    #[test]
    fn answers_what_it_holds_and_says_what_is_gone() {
        let mut c = PublicationCache::new(3);
        for seq in 0..5u64 {
            c.keep(Topic::Command, seq, seq, &Bytes::from(vec![seq as u8; 4]));
        }
        let r = c.answer(&req(&[0, 1, 2, 4, 9]), 7);
        assert_eq!(r.incarnation, 7);
        assert_eq!(r.oldest, Some(2), "depth 3 keeps 2, 3, 4");
        assert_eq!(r.frames, vec![vec![2u8; 4], vec![4u8; 4]]);
        let other = CacheRequest {
            key: "plant/measurement".into(),
            seqs: vec![0],
            from_step: None,
        };
        let r = c.answer(&other, 7);
        assert_eq!((r.frames.len(), r.oldest), (0, None));
        let r = c.answer(
            &CacheRequest {
                key: "no/such/key".into(),
                seqs: vec![0],
                from_step: None,
            },
            7,
        );
        assert_eq!((r.frames.len(), r.oldest), (0, None));
    }

    /// `from_step` adds every envelope of that step or later, oldest first, once (a number
    /// also asked for is not repeated).
    #[test]
    fn from_step_answers_the_steps_from_there_in_order() {
        let mut c = PublicationCache::new(10);
        // Steps 0, 2, 4, …: one envelope every other step.
        for seq in 0..6u64 {
            c.keep(Topic::Command, seq, 2 * seq, &Bytes::from(vec![seq as u8]));
        }
        let r = c.answer(
            &CacheRequest {
                key: "controller/command".into(),
                seqs: vec![1, 4],
                from_step: Some(5),
            },
            1,
        );
        assert_eq!(r.frames, vec![vec![1u8], vec![4], vec![3], vec![5]]);
        let r = c.answer(
            &CacheRequest {
                from_step: Some(11),
                ..req(&[])
            },
            1,
        );
        assert!(r.frames.is_empty());
    }

    /// A put that failed leaves its sequence number to the next message: that one replaces
    /// it, and the numbers stay consecutive (the index of an entry is its distance to the
    /// oldest).
    #[test]
    fn a_number_kept_again_replaces_the_failed_one() {
        let mut c = PublicationCache::new(4);
        c.keep(Topic::Command, 0, 0, &Bytes::from_static(b"a"));
        c.keep(Topic::Command, 1, 1, &Bytes::from_static(b"failed"));
        c.keep(Topic::Command, 1, 1, &Bytes::from_static(b"b"));
        c.keep(Topic::Command, 2, 2, &Bytes::from_static(b"c"));
        let r = c.answer(&req(&[0, 1, 2]), 1);
        assert_eq!(r.frames, vec![b"a".to_vec(), b"b".to_vec(), b"c".to_vec()]);
        assert_eq!(r.oldest, Some(0));
    }
}
