//! JSON mirrors of the postcard channels, for Foxglove (which cannot decode postcard), with
//! JSON schemas generated from the protocol types.

use protocol::topics::{BodyVisitor, EnvelopeVisitor};
use protocol::{Data, Envelope, Message, Topic};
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

/// Foxglove mirror topic of a data topic.
pub fn mirror_topic(topic: Topic) -> &'static str {
    match topic {
        Topic::Measurement => "/plant/measurement",
        Topic::Truth => "/plant/truth",
        Topic::End => "/plant/end",
        Topic::Estimate => "/observer/estimate",
        Topic::Command => "/controller/command",
        Topic::Guidance => "/controller/guidance",
        Topic::Stop => "/launcher/stop",
        Topic::Event => "/events",
        Topic::Done => "/nodes/done",
        Topic::Checkpoint => "/plant/checkpoint",
        Topic::Receipts => "/nodes/receipts",
    }
}

/// Classify a key suffix (after `cosim/<run>/`) with the key expressions of `protocol`.
pub fn topic_of_suffix(suffix: &str) -> Option<Topic> {
    Topic::parse_suffix(suffix).map(|(t, _)| t)
}

struct TypeName;
impl BodyVisitor for TypeName {
    type Output = String;
    fn visit<M: Message>(self, _: Topic) -> String {
        let full = std::any::type_name::<M>();
        format!("protocol::{}", full.rsplit("::").next().unwrap_or(full))
    }
}

/// Rust type of a topic's body, e.g. `protocol::Measurement`.
pub fn type_name(topic: Topic) -> String {
    topic.visit_body(TypeName)
}

struct Schema;
impl BodyVisitor for Schema {
    type Output = serde_json::Value;
    fn visit<M: Message>(self, _: Topic) -> serde_json::Value {
        serde_json::to_value(schemars::schema_for!(Stamped<M>)).unwrap_or(serde_json::Value::Null)
    }
}

/// JSON schema of a topic's mirror message (generated with schemars).
pub fn json_schema(topic: Topic) -> serde_json::Value {
    topic.visit_body(Schema)
}

struct Json;
impl EnvelopeVisitor for Json {
    type Output = Vec<u8>;
    fn visit<M: Message>(self, env: &Envelope<M>) -> Vec<u8> {
        serde_json::to_vec(&Stamped {
            step: env.step,
            t: env.t,
            body: &env.body,
        })
        .unwrap_or_default()
    }
}

/// Decode a raw payload of a topic (once) into the message and its mirror.
pub fn mirror(topic: Topic, payload: &[u8]) -> Result<(Data, Decoded), protocol::CodecError> {
    let data = Data::decode(topic, payload)?;
    let (_, seq, step, t) = data.header();
    let header = protocol::decode_header(payload)?;
    let (wall_ns, sender) = (header.wall_ns, header.sender);
    let json = data.visit(Json);
    Ok((
        data,
        Decoded {
            step,
            t,
            wall_ns,
            seq,
            sender,
            json,
        },
    ))
}

/// A decoded raw message.
#[derive(Debug, Clone)]
pub struct Decoded {
    pub step: u64,
    pub t: f64,
    pub wall_ns: u64,
    pub seq: u64,
    /// Whose numbering `seq` is (`Envelope::sender`).
    pub sender: u64,
    pub json: Vec<u8>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{Measurement, WIRE_VERSION};

    #[test]
    fn measurement_mirror_has_the_documented_fields() {
        let env = Envelope {
            wire_version: WIRE_VERSION,
            run_id: "r".into(),
            seq: 3,
            step: 3,
            t: 0.15,
            wall_ns: 9,
            sender: 1,
            body: Measurement {
                x: 1.0,
                y: 2.0,
                psi: 0.5,
                u_r: 5.0,
                v_r: 0.1,
                r: 0.01,
            },
        };
        let (_, d) = mirror(Topic::Measurement, &env.to_bytes().unwrap()).unwrap();
        let v: serde_json::Value = serde_json::from_slice(&d.json).unwrap();
        let keys: Vec<&str> = v.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys, ["psi", "r", "step", "t", "u_r", "v_r", "x", "y"]);
        assert_eq!((d.step, d.seq, d.wall_ns), (3, 3, 9));
        let schema = json_schema(Topic::Measurement);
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
            ("done/controller", "/nodes/done"),
        ] {
            assert_eq!(topic_of_suffix(suffix).map(mirror_topic), Some(topic));
        }
        assert_eq!(topic_of_suffix("plant/other"), None);
        assert_eq!(type_name(Topic::End), "protocol::EndOfRun");
    }
}
