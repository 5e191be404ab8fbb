//! JSON mirrors of the postcard channels, for Foxglove (which cannot decode postcard), with
//! JSON schemas generated from the protocol types.

use protocol::Topic;
use protocol::{
    decode_envelope, Command, EndOfRun, Estimate, Event, Guidance, Measurement, StopRequest, Truth,
};
use schemars::JsonSchema;
use serde::Serialize;

/// A message body with its step and simulation time, as written on a mirror channel.
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct Stamped<T> {
    /// Control step k.
    pub step: u64,
    /// Simulation time t_k, s.
    pub t: f64,
    #[serde(flatten)]
    pub body: T,
}

/// What kind of data a key expression carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Kind {
    Measurement,
    Truth,
    End,
    Estimate,
    Command,
    Guidance,
    Stop,
    Event,
}

impl Kind {
    /// The kind of a data topic.
    pub fn of_topic(topic: Topic) -> Kind {
        match topic {
            Topic::Measurement => Kind::Measurement,
            Topic::Truth => Kind::Truth,
            Topic::End => Kind::End,
            Topic::Estimate => Kind::Estimate,
            Topic::Command => Kind::Command,
            Topic::Guidance => Kind::Guidance,
            Topic::Stop => Kind::Stop,
        }
    }

    /// Classify a key suffix (after `cosim/<run>/`), using the key expressions of
    /// `protocol::keys`.
    pub fn of_suffix(suffix: &str) -> Option<Kind> {
        if suffix
            .strip_prefix(protocol::keys::EVENTS)
            .is_some_and(|rest| rest.starts_with('/'))
        {
            return Some(Kind::Event);
        }
        Topic::ALL
            .into_iter()
            .find(|t| t.suffix() == suffix)
            .map(Kind::of_topic)
    }

    /// Foxglove mirror topic.
    pub fn mirror_topic(self) -> &'static str {
        match self {
            Kind::Measurement => "/plant/measurement",
            Kind::Truth => "/plant/truth",
            Kind::End => "/plant/end",
            Kind::Estimate => "/observer/estimate",
            Kind::Command => "/controller/command",
            Kind::Guidance => "/controller/guidance",
            Kind::Stop => "/launcher/stop",
            Kind::Event => "/events",
        }
    }

    /// Rust type of the body.
    pub fn type_name(self) -> &'static str {
        match self {
            Kind::Measurement => "protocol::Measurement",
            Kind::Truth => "protocol::Truth",
            Kind::End => "protocol::EndOfRun",
            Kind::Estimate => "protocol::Estimate",
            Kind::Command => "protocol::Command",
            Kind::Guidance => "protocol::Guidance",
            Kind::Stop => "protocol::StopRequest",
            Kind::Event => "protocol::Event",
        }
    }

    /// JSON schema of the mirror message (generated with schemars).
    pub fn json_schema(self) -> serde_json::Value {
        let schema = match self {
            Kind::Measurement => schemars::schema_for!(Stamped<Measurement>),
            Kind::Truth => schemars::schema_for!(Stamped<Truth>),
            Kind::End => schemars::schema_for!(Stamped<EndOfRun>),
            Kind::Estimate => schemars::schema_for!(Stamped<Estimate>),
            Kind::Command => schemars::schema_for!(Stamped<Command>),
            Kind::Guidance => schemars::schema_for!(Stamped<Guidance>),
            Kind::Stop => schemars::schema_for!(Stamped<StopMirror>),
            Kind::Event => schemars::schema_for!(Stamped<Event>),
        };
        serde_json::to_value(schema).unwrap_or(serde_json::Value::Null)
    }

    /// Decode a raw payload; returns (step, t, wall_ns, JSON mirror bytes).
    pub fn mirror(self, payload: &[u8]) -> Result<Decoded, protocol::CodecError> {
        fn go<T: serde::de::DeserializeOwned + Serialize>(
            payload: &[u8],
        ) -> Result<Decoded, protocol::CodecError> {
            let env = decode_envelope::<T>(payload)?;
            let json = serde_json::to_vec(&Stamped {
                step: env.step,
                t: env.t,
                body: env.body,
            })
            .unwrap_or_default();
            Ok(Decoded {
                step: env.step,
                t: env.t,
                wall_ns: env.wall_ns,
                seq: env.seq,
                json,
            })
        }
        match self {
            Kind::Measurement => go::<Measurement>(payload),
            Kind::Truth => go::<Truth>(payload),
            Kind::End => go::<EndOfRun>(payload),
            Kind::Estimate => go::<Estimate>(payload),
            Kind::Command => go::<Command>(payload),
            Kind::Guidance => go::<Guidance>(payload),
            Kind::Stop => {
                let env = decode_envelope::<StopRequest>(payload)?;
                Ok(Decoded {
                    step: env.step,
                    t: env.t,
                    wall_ns: env.wall_ns,
                    seq: env.seq,
                    json: serde_json::to_vec(&Stamped {
                        step: env.step,
                        t: env.t,
                        body: StopMirror {},
                    })
                    .unwrap_or_default(),
                })
            }
            Kind::Event => go::<Event>(payload),
        }
    }
}

/// JSON form of a stop request (an empty object).
#[derive(Debug, Clone, Serialize, JsonSchema)]
pub struct StopMirror {}

/// A decoded raw message.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub step: u64,
    pub t: f64,
    pub wall_ns: u64,
    pub seq: u64,
    pub json: Vec<u8>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{encode, Envelope, WIRE_VERSION};

    #[test]
    fn measurement_mirror_has_the_documented_fields() {
        let env = Envelope {
            wire_version: WIRE_VERSION,
            run_id: "r".into(),
            seq: 3,
            step: 3,
            t: 0.15,
            wall_ns: 9,
            body: Measurement {
                x: 1.0,
                y: 2.0,
                psi: 0.5,
                u_r: 5.0,
                v_r: 0.1,
                r: 0.01,
            },
        };
        let d = Kind::Measurement.mirror(&encode(&env).unwrap()).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&d.json).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, ["psi", "r", "step", "t", "u_r", "v_r", "x", "y"]);
        assert_eq!((d.step, d.seq, d.wall_ns), (3, 3, 9));
        let schema = Kind::Measurement.json_schema();
        let props: Vec<&str> = schema["properties"]
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        assert_eq!(props, keys, "schema and message name the same fields");
    }

    #[test]
    fn every_protocol_suffix_has_a_mirror() {
        for (suffix, topic) in [
            ("plant/measurement", "/plant/measurement"),
            ("plant/truth", "/plant/truth"),
            ("observer/estimate", "/observer/estimate"),
            ("controller/command", "/controller/command"),
            ("controller/guidance", "/controller/guidance"),
            ("events/plant", "/events"),
            ("plant/end", "/plant/end"),
        ] {
            assert_eq!(Kind::of_suffix(suffix).map(Kind::mirror_topic), Some(topic));
        }
        assert_eq!(Kind::of_suffix("plant/other"), None);
    }
}
