//! The one codec: postcard, behind a versioned [`Envelope`], followed by a CRC-32.
//!
//! On the wire a message is `postcard(Envelope<T>) ++ crc32(postcard bytes)` (4 bytes, little
//! endian, the IEEE polynomial of zlib and Ethernet). postcard has no integrity check of its
//! own: a flipped bit in a float still decodes, to a wrong value. The checksum makes every
//! corrupted message a [`CodecError::Checksum`] instead (a burst of up to 32 flipped bits is
//! always caught, anything else but one in 2³² times).
//!
//! **Field order and enum variant order are part of the wire format.** postcard writes
//! fields in declaration order without names and enum variants by index, so reordering
//! fields, inserting a field anywhere but at the end of a struct, or reordering variants
//! changes the bytes on the wire. Any such change must bump [`WIRE_VERSION`].

use serde::{de::DeserializeOwned, Deserialize, Serialize};

/// Version of the wire format carried in every envelope. Bump on any layout change.
/// 5: `Event.node` is a `Node`, and a `fault` event carries a typed `FaultNote`.
/// 6: the `receipts/<node>` topic ([`crate::Receipts`]), and `Event.about`.
pub const WIRE_VERSION: u16 = 6;

/// Bytes of the CRC-32 trailer after the postcard envelope.
pub const CHECKSUM_LEN: usize = 4;

/// Header carried by every message that crosses the network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Envelope<T> {
    /// [`WIRE_VERSION`] of the sender.
    pub wire_version: u16,
    /// Run id; two runs never share it.
    pub run_id: String,
    /// Per sender and per key expression sequence number, starting at 0, +1 per message.
    pub seq: u64,
    /// Control step index k (t_k = k h).
    pub step: u64,
    /// Simulation time t_k of the step, s.
    pub t: f64,
    /// Sender's wall clock when the message was published, ns since the Unix epoch.
    /// Informational only (MCAP publish time); never enters the computation.
    pub wall_ns: u64,
    /// Whose numbering `seq` is: the incarnation id of the process that started it (a
    /// restarted observer or controller starts its own at 0; a plant that went on from a
    /// checkpoint keeps its predecessor's). A recorder counts losses per sender.
    pub sender: u64,
    /// The message itself.
    pub body: T,
}

impl<T: Serialize> Envelope<T> {
    /// The bytes on the wire: postcard envelope and its CRC-32.
    pub fn to_bytes(&self) -> Result<Vec<u8>, CodecError> {
        let mut bytes = encode(self)?;
        seal(&mut bytes);
        Ok(bytes)
    }
}

/// Append the CRC-32 of `bytes` (a postcard envelope) to them.
pub fn seal(bytes: &mut Vec<u8>) {
    let crc = crc32fast::hash(bytes);
    bytes.extend_from_slice(&crc.to_le_bytes());
}

/// The postcard envelope inside wire bytes, if their CRC-32 trailer matches. `type_name`
/// names the type for an error, and is called only then (making it costs more than the
/// check).
pub fn unseal(bytes: &[u8], type_name: impl Fn() -> String) -> Result<&[u8], CodecError> {
    let Some(n) = bytes.len().checked_sub(CHECKSUM_LEN) else {
        return Err(CodecError::Malformed {
            type_name: type_name(),
            len: bytes.len(),
            reason: format!("shorter than the {CHECKSUM_LEN}-byte checksum"),
        });
    };
    let (body, trailer) = bytes.split_at(n);
    let got = u32::from_le_bytes([trailer[0], trailer[1], trailer[2], trailer[3]]);
    let expected = crc32fast::hash(body);
    if got != expected {
        return Err(CodecError::Checksum {
            type_name: type_name(),
            len: bytes.len(),
            expected,
            got,
        });
    }
    Ok(body)
}

/// Length of the header at the start of wire bytes (the body follows it).
pub fn header_len(bytes: &[u8]) -> Result<usize, CodecError> {
    take_header(bytes).map(|(_, len)| len)
}

/// The header at the start of `bytes` and its length.
fn take_header(bytes: &[u8]) -> Result<(Header, usize), CodecError> {
    postcard::take_from_bytes::<Header>(bytes)
        .map(|(h, rest)| (h, bytes.len() - rest.len()))
        .map_err(|e| CodecError::Malformed {
            type_name: "Header".into(),
            len: bytes.len(),
            reason: e.to_string(),
        })
}

/// The envelope without its body: the fields every message starts with, readable without
/// knowing the body's type (a fault layer or a recorder reads the step from it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub wire_version: u16,
    pub run_id: String,
    pub seq: u64,
    pub step: u64,
    pub t: f64,
    pub wall_ns: u64,
    pub sender: u64,
}

/// Decode the header of an envelope (the body is left unread).
pub fn decode_header(bytes: &[u8]) -> Result<Header, CodecError> {
    take_header(bytes).map(|(h, _)| h)
}

/// Wall clock in ns since the Unix epoch (the envelope's `wall_ns`; 0 if the clock is before
/// the epoch).
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// Why bytes could not be decoded (or a message not encoded).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CodecError {
    /// postcard rejected the bytes.
    #[error("malformed {type_name} message ({len} bytes): {reason}")]
    Malformed {
        type_name: String,
        len: usize,
        reason: String,
    },
    /// The message decoded but bytes were left over.
    #[error("malformed {type_name} message: {trailing} trailing bytes after a {len}-byte message")]
    TrailingBytes {
        type_name: String,
        len: usize,
        trailing: usize,
    },
    /// The bytes do not match their checksum: corrupted on the way.
    #[error("corrupt {type_name} message ({len} bytes): CRC-32 {got:#010x} in the message, {expected:#010x} computed")]
    Checksum {
        type_name: String,
        len: usize,
        expected: u32,
        got: u32,
    },
    /// The sender speaks another wire version.
    #[error("wire version {got} on a {type_name} message, this build speaks {WIRE_VERSION}: run the same build on every node")]
    Version { type_name: String, got: u16 },
    /// Encoding failed (cannot happen for the protocol's own types).
    #[error("cannot encode {type_name}: {reason}")]
    Encode { type_name: String, reason: String },
}

fn short_name<T>() -> String {
    // "protocol::wire::Envelope<protocol::messages::Measurement>" -> "Envelope<Measurement>"
    let full = std::any::type_name::<T>();
    let mut out = String::with_capacity(full.len());
    let mut token = String::new();
    for ch in full.chars().chain(std::iter::once('\0')) {
        if ch.is_alphanumeric() || ch == '_' || ch == ':' {
            token.push(ch);
        } else {
            out.push_str(token.rsplit("::").next().unwrap_or(&token));
            token.clear();
            if ch != '\0' {
                out.push(ch);
            }
        }
    }
    out
}

/// Encode a message with postcard.
/// The bytes are allocated once, at their size and room for the checksum ([`seal`]): a
/// buffer grown as the serializer writes was a fifth of the in-memory loops' time.
pub fn encode<T: Serialize>(msg: &T) -> Result<Vec<u8>, CodecError> {
    let failed = |e: postcard::Error| CodecError::Encode {
        type_name: short_name::<T>(),
        reason: e.to_string(),
    };
    let size = postcard::experimental::serialized_size(msg).map_err(failed)?;
    postcard::to_extend(msg, Vec::with_capacity(size + CHECKSUM_LEN)).map_err(failed)
}

/// Decode a message with postcard; trailing bytes are an error.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CodecError> {
    let (msg, rest) = postcard::take_from_bytes::<T>(bytes).map_err(|e| CodecError::Malformed {
        type_name: short_name::<T>(),
        len: bytes.len(),
        reason: e.to_string(),
    })?;
    if !rest.is_empty() {
        return Err(CodecError::TrailingBytes {
            type_name: short_name::<T>(),
            len: bytes.len() - rest.len(),
            trailing: rest.len(),
        });
    }
    Ok(msg)
}

/// Decode wire bytes (envelope and checksum) and check the wire version and the checksum.
pub fn decode_envelope<T: DeserializeOwned>(bytes: &[u8]) -> Result<Envelope<T>, CodecError> {
    // The version is the first field: peek at it first so that a message of another
    // version gets the version error rather than a confusing layout error.
    if let Ok((version, _)) = postcard::take_from_bytes::<u16>(bytes) {
        if version != WIRE_VERSION {
            return Err(CodecError::Version {
                type_name: short_name::<T>(),
                got: version,
            });
        }
    }
    decode::<Envelope<T>>(unseal(bytes, short_name::<Envelope<T>>)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{Command, Measurement};
    use proptest::prelude::*;

    fn env<T>(body: T, seq: u64) -> Envelope<T> {
        Envelope {
            wire_version: WIRE_VERSION,
            run_id: "r1".into(),
            seq,
            step: seq,
            t: seq as f64 * 0.05,
            wall_ns: 7,
            sender: 1,
            body,
        }
    }

    proptest! {
        #[test]
        fn measurement_round_trips(x in any::<f64>(), y in -1e6f64..1e6, psi in -10f64..10.0,
                                   u_r in -10f64..10.0, v_r in -5f64..5.0, r in -1f64..1.0, seq in any::<u64>()) {
            let m = env(Measurement { x, y, psi, u_r, v_r, r }, seq);
            let bytes = m.to_bytes().unwrap();
            let back: Envelope<Measurement> = decode_envelope(&bytes).unwrap();
            // Compare bit patterns so NaN round trips count too.
            prop_assert_eq!(back.body.x.to_bits(), x.to_bits());
            prop_assert_eq!(back.seq, seq);
            prop_assert_eq!(back.to_bytes().unwrap(), bytes);
        }

        #[test]
        fn garbage_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode_envelope::<Command>(&bytes);
        }
    }

    #[test]
    fn header_is_the_prefix_of_every_envelope() {
        let e = env(Measurement::default(), 11);
        let h = decode_header(&e.to_bytes().unwrap()).unwrap();
        assert_eq!((h.seq, h.step, h.run_id.as_str()), (11, 11, "r1"));
        assert!(decode_header(&[1, 2]).is_err());
    }

    #[test]
    fn every_single_bit_flip_is_a_checksum_error() {
        let bytes = env(
            Measurement {
                x: 1.5,
                y: -2.0,
                psi: 0.3,
                u_r: 5.0,
                v_r: 0.1,
                r: 0.01,
            },
            9,
        )
        .to_bytes()
        .unwrap();
        let mut caught = 0;
        for bit in 0..bytes.len() * 8 {
            let mut b = bytes.clone();
            b[bit / 8] ^= 1 << (bit % 8);
            match decode_envelope::<Measurement>(&b) {
                Err(CodecError::Checksum { .. } | CodecError::Version { .. }) => caught += 1,
                other => panic!("bit {bit}: {other:?}"),
            }
        }
        assert_eq!(caught, bytes.len() * 8);
    }

    #[test]
    fn header_len_is_where_the_body_starts() {
        let e = env(Measurement::default(), 300);
        let bytes = e.to_bytes().unwrap();
        let n = header_len(&bytes).unwrap();
        let body = encode(&Measurement::default()).unwrap();
        assert_eq!(&bytes[n..bytes.len() - CHECKSUM_LEN], body.as_slice());
    }

    #[test]
    fn trailing_bytes_are_rejected() {
        let mut bytes = encode(&env(Measurement::default(), 3)).unwrap();
        bytes.push(0);
        seal(&mut bytes);
        let err = decode_envelope::<Measurement>(&bytes).unwrap_err();
        assert!(
            matches!(err, CodecError::TrailingBytes { trailing: 1, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("1 trailing bytes"));
    }

    #[test]
    fn truncated_bytes_are_rejected_with_type_name() {
        let mut bytes = encode(&env(Measurement::default(), 3)).unwrap();
        bytes.truncate(bytes.len() - 3);
        seal(&mut bytes);
        let err = decode_envelope::<Measurement>(&bytes).unwrap_err();
        assert!(err.to_string().starts_with("malformed Envelope<"), "{err}");
        // Cut without a new checksum: the checksum catches it first.
        let bytes = env(Measurement::default(), 3).to_bytes().unwrap();
        let err = decode_envelope::<Measurement>(&bytes[..bytes.len() - 3]).unwrap_err();
        assert!(matches!(err, CodecError::Checksum { .. }), "{err}");
        let err = decode_envelope::<Measurement>(&bytes[..2]).unwrap_err();
        assert!(
            err.to_string().contains("shorter than the 4-byte checksum"),
            "{err}"
        );
    }

    #[test]
    fn other_wire_version_is_named() {
        let mut m = env(Measurement::default(), 0);
        m.wire_version = WIRE_VERSION + 1;
        let bytes = m.to_bytes().unwrap();
        let err = decode_envelope::<Measurement>(&bytes).unwrap_err();
        assert_eq!(
            err,
            CodecError::Version {
                type_name: short_name::<Measurement>(),
                got: WIRE_VERSION + 1
            }
        );
    }
}
