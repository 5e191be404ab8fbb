//! Robustness of every decode entry point and of the scenario parser against arbitrary input:
//! random bytes, mutated valid envelopes of every topic, random text and mutated scenario
//! files. Each input runs under `catch_unwind`; the only acceptable outcomes are `Ok` or a
//! typed error. Seeded, so a run can be repeated.

use protocol::{
    decode, decode_header, encode, Data, Envelope, Message, ScenarioText, Topic, WIRE_VERSION,
};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// SplitMix64: small, seedable, good enough to pick mutations.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next_u64() % n.max(1) as u64) as usize
    }
}

/// What a fuzz run saw.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Tally {
    pub inputs: u64,
    pub accepted: u64,
    pub rejected: u64,
    pub panics: u64,
    /// Inputs rejected with an error that breaks its own rules (a multi-line message).
    pub bad_errors: u64,
    /// The first input that panicked (or gave a bad error), for the report.
    pub first_panic: Option<String>,
}

/// How one input went.
enum Verdict {
    Accepted,
    Rejected,
    BadError,
}

impl Tally {
    fn run(&mut self, what: impl FnOnce() -> Verdict, describe: impl FnOnce() -> String) {
        self.inputs += 1;
        match catch_unwind(AssertUnwindSafe(what)) {
            Ok(Verdict::Accepted) => self.accepted += 1,
            Ok(Verdict::Rejected) => self.rejected += 1,
            Ok(Verdict::BadError) => {
                self.bad_errors += 1;
                self.first_panic.get_or_insert_with(describe);
            }
            Err(_) => {
                self.panics += 1;
                self.first_panic.get_or_insert_with(describe);
            }
        }
    }
}

/// The bytes of a valid envelope around `body`, with a random header.
fn envelope<M: Message>(rng: &mut Rng, body: M) -> Vec<u8> {
    let env = Envelope {
        wire_version: WIRE_VERSION,
        run_id: "fuzz".to_string(),
        seq: rng.next_u64() % 100_000,
        step: rng.next_u64() % 100_000,
        t: (rng.next_u64() % 1000) as f64 * 0.05,
        wall_ns: rng.next_u64(),
        sender: rng.next_u64(),
        body,
    };
    // Unsealed: `decoders` mutates the postcard bytes and then seals them (most of the time),
    // so that the decoder behind the checksum sees the mutations too.
    encode(&env).unwrap_or_default()
}

/// A valid envelope of some topic's body.
fn valid(rng: &mut Rng) -> Vec<u8> {
    use protocol::*;
    match rng.below(9) {
        0 => envelope(rng, Measurement::default()),
        1 => envelope(rng, Truth::default()),
        2 => envelope(rng, Estimate::default()),
        3 => envelope(rng, Command::default()),
        4 => envelope(rng, Guidance::default()),
        5 => envelope(rng, StopRequest {}),
        6 => {
            let body = EndOfRun {
                steps: rng.next_u64(),
                deadline_misses: rng.next_u64(),
                recorder_wait_ms: rng.next_u64(),
                reason: EndReason::Completed,
            };
            envelope(rng, body)
        }
        7 => {
            let body = Event {
                about: None,
                kind: EventKind::Fault,
                node: protocol::Node::Plant,
                detail: "x".repeat(rng.below(64)),
                fault: Some(protocol::FaultNote {
                    index: rng.next_u64() as u32,
                    kind: "drop".into(),
                    topic: Some(protocol::Topic::Command),
                    from: Some(protocol::Node::Controller),
                    to: protocol::Node::Plant,
                }),
            };
            envelope(rng, body)
        }
        _ => {
            let body = Done {
                published: vec![KeyCount {
                    key: "plant/measurement".into(),
                    messages: rng.next_u64(),
                }],
                faults: rng.next_u64(),
            };
            envelope(rng, body)
        }
    }
}

/// Flip, cut, extend, splice or overwrite bytes.
fn mutate(rng: &mut Rng, mut b: Vec<u8>) -> Vec<u8> {
    for _ in 0..1 + rng.below(4) {
        match rng.below(6) {
            0 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] ^= 1 << rng.below(8);
            }
            1 if !b.is_empty() => b.truncate(rng.below(b.len())),
            2 => b.extend((0..rng.below(16)).map(|_| rng.next_u64() as u8)),
            3 if !b.is_empty() => {
                let i = rng.below(b.len());
                b[i] = [0x00, 0x7F, 0x80, 0xFF][rng.below(4)];
            }
            4 if !b.is_empty() => {
                // A huge varint where a length or number was.
                let i = rng.below(b.len());
                b.splice(i..i, [0xFF; 10]);
            }
            _ => {
                let n = rng.below(b.len().max(1));
                b.insert(n, rng.next_u64() as u8);
            }
        }
    }
    b
}

/// Decode `inputs` byte strings through every entry point.
pub fn decoders(seed: u64, inputs: u64) -> Tally {
    let mut rng = Rng::new(seed);
    let mut tally = Tally::default();
    for _ in 0..inputs {
        let bytes = match rng.below(4) {
            0 => (0..rng.below(200)).map(|_| rng.next_u64() as u8).collect(),
            1 => {
                // A valid message corrupted after sealing: the checksum must catch it.
                let mut v = valid(&mut rng);
                protocol::seal(&mut v);
                mutate(&mut rng, v)
            }
            _ => {
                let v = valid(&mut rng);
                let mut m = mutate(&mut rng, v);
                protocol::seal(&mut m);
                m
            }
        };
        let topic = Topic::ALL[rng.below(Topic::ALL.len())];
        let b = bytes.clone();
        tally.run(
            move || {
                let a = Data::decode(topic, &b).is_ok();
                let h = decode_header(&b).is_ok();
                let s = decode::<ScenarioText>(&b).is_ok();
                if a || h || s {
                    Verdict::Accepted
                } else {
                    Verdict::Rejected
                }
            },
            || format!("{topic:?} {bytes:?}"),
        );
    }
    tally
}

/// Parse `inputs` texts as scenarios: random text and mutated scenario files.
pub fn scenarios(seed: u64, inputs: u64, files: &[String]) -> Tally {
    let mut rng = Rng::new(seed);
    let mut tally = Tally::default();
    const PIECES: &[&str] = &[
        "=",
        "[",
        "]",
        "[[faults]]",
        "\"",
        "'''",
        "\n",
        "#",
        "1e309",
        "-0",
        "nan",
        "inf",
        "0x1F",
        "true",
        "{",
        "}",
        ",",
        "kind = \"circle\"",
        "duration = 1e-300",
        "h = 0",
        "ψ",
        "\u{0}",
        "[path]",
        "points = [[0,0]]",
        "preset = \"\"",
        "m23 = 1e300",
    ];
    for _ in 0..inputs {
        let text = if files.is_empty() || rng.below(5) == 0 {
            (0..rng.below(40))
                .map(|_| PIECES[rng.below(PIECES.len())])
                .collect::<Vec<_>>()
                .join(" ")
        } else {
            let base = &files[rng.below(files.len())];
            let mut lines: Vec<String> = base.lines().map(str::to_string).collect();
            for _ in 0..1 + rng.below(3) {
                if lines.is_empty() {
                    break;
                }
                let i = rng.below(lines.len());
                match rng.below(5) {
                    0 => {
                        lines.remove(i);
                    }
                    1 => {
                        let l = lines[i].clone();
                        lines.insert(i, l);
                    }
                    2 => {
                        // Replace a value.
                        if let Some((k, _)) = lines[i].split_once('=') {
                            lines[i] = format!("{k}= {}", PIECES[rng.below(PIECES.len())]);
                        }
                    }
                    3 => lines.insert(i, PIECES[rng.below(PIECES.len())].to_string()),
                    _ => {
                        let mut b = lines[i].clone().into_bytes();
                        if !b.is_empty() {
                            let j = rng.below(b.len());
                            b[j] = b[j].wrapping_add(1 + rng.below(50) as u8);
                        }
                        lines[i] = String::from_utf8_lossy(&b).into_owned();
                    }
                }
            }
            lines.join("\n")
        };
        let t = text.clone();
        tally.run(
            move || match scenario::Scenario::from_toml(&t, "fuzz.toml") {
                // A scenario that parses must also split and pass or fail its checks cleanly.
                Ok(s) => {
                    let _ = (s.plant(), s.observer(), s.controller(), s.steps());
                    let _ = scenario::assumptions::evaluate(&s);
                    Verdict::Accepted
                }
                // Errors are one line naming file, line and key.
                Err(e) if e.to_string().contains('\n') => Verdict::BadError,
                Err(_) => Verdict::Rejected,
            },
            || text,
        );
    }
    tally
}
