//! Wire protocol of the fleet link: a versioned envelope around six message kinds, postcard-encoded.
//!
//! # Envelope
//! Every message is the postcard encoding of
//!
//! | field     | postcard type  | bytes  | meaning                                                  |
//! |-----------|----------------|--------|----------------------------------------------------------|
//! | `magic`   | `[u8; 4]`      | 4      | [`MAGIC`], `b"AFWP"`                                     |
//! | `version` | `u16` varint   | 1      | [`SCHEMA_VERSION`]; only this version is accepted        |
//! | `kind`    | `u8`           | 1      | [`MessageKind`] tag                                      |
//! | `robot`   | string         | 1+len  | a valid id ([`is_valid_id`]), see the table below        |
//! | `epoch`   | `u32` varint   | 1-5    | see the table below                                      |
//! | `seq`     | `u64` varint   | 1-10   | see the table below                                      |
//! | `payload` | byte string    | n+len  | the kind's payload, itself postcard (layouts below)      |
//!
//! Magic and version come first and keep their encoding in every version, so a receiver can always tell a
//! message from another schema version from garbage. The payload is length-prefixed, so the header can be
//! checked (robot against the key expression, kind against the channel) before the payload is decoded.
//!
//! What `robot`, `epoch` and `seq` mean depends on the kind:
//!
//! | kind         | `robot`                | `epoch`                    | `seq`                                    |
//! |--------------|------------------------|----------------------------|------------------------------------------|
//! | `Hello`      | the sender             | epoch of the next keyframe | seq of the agent's next new keyframe     |
//! | `Keyframe`   | the sender             | the keyframe's epoch       | the keyframe's seq: 0, 1, 2... per epoch |
//! | `Pose`       | the sender             | epoch of its odom frame    | frame index within the epoch             |
//! | `Ack`        | the robot acknowledged | 0                          | server publication counter               |
//! | `Correction` | the robot corrected    | 0                          | server publication counter               |
//! | `FleetState` | the fleet name         | 0                          | server publication counter               |
//!
//! Keyframe ids `(robot, epoch, seq)` are unique; an agent starts a new epoch (a new odom frame) when it
//! loses track. Server counters restart with the server, so receivers order server messages by their
//! payload (watermarks only grow; corrections and fleet states carry the persistent graph version).
//!
//! # Payloads
//! - [`Hello`]: robot type, footprint, `T_base_cam`, camera intrinsics, device name, microphone count,
//!   software version (strings at most [`Limits::max_string_len`] bytes), oldest unacknowledged keyframe.
//! - [`Keyframe`]: stamp, `T_odom_cam`, optional odometry edge (previous seq, `T_prev_cur`, the 21 upper-
//!   triangular entries of the 6x6 information), camera intrinsics, masked fraction, and the features as
//!   one byte string of [`FEATURE_WIRE_BYTES`]-byte records (see [`Feature`] for the record layout and the
//!   quantisation, which is what keeps a 1000-feature keyframe under 40 kB).
//! - [`Pose`]: stamp and `T_odom_cam`, about 90 bytes in all.
//! - [`Ack`]: per epoch, the watermark below which every keyframe is stored.
//! - [`Correction`]: graph version and `T_world_odom` for every epoch of the robot that is in the world
//!   frame.
//! - [`FleetState`]: graph version and, per robot, its latest epoch, stamp, `T_world_base` (when merged),
//!   footprint and whether it is connected.
//!
//! Poses are 3 f64 of translation then a unit quaternion as 4 f64 `(x, y, z, w)`, as in TUM files.
//!
//! # Decoding safety
//! [`decode`] and [`decode_header`] never panic and never allocate according to an unchecked length: the
//! message size is checked against [`Limits::max_message_bytes`] first; strings and byte strings are
//! borrowed from the input (postcard checks their length against the remaining bytes) and checked
//! against the limits before they are copied; every list length is checked against its limit and against
//! the remaining bytes divided by the smallest encoding of one element before anything is reserved.
//! Numbers are checked (finite, unit quaternions, positive definite information, ranges) and ids are
//! validated; any leftover byte is an error.

pub mod log;
mod messages;
mod wire;

pub use messages::{
    Ack, AckWatermark, Correction, EpochCorrection, Feature, FleetState, Hello, Keyframe, KeyframeId, OdometryEdge,
    Pose, RobotState,
};
pub use wire::{
    ANGLE_STEP_DEG, DEPTH_MAX, DEPTH_MIN, FEATURE_WIRE_BYTES, MAX_OCTAVE, PIXEL_MAX, PIXEL_MIN, PIXEL_STEP,
};

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::config::is_valid_id;
use crate::keyexpr::{Channel, Key, clip};

/// First four bytes of every message.
pub const MAGIC: [u8; 4] = *b"AFWP";

/// Schema version this build writes and accepts. Bump it on any change of a payload layout.
pub const SCHEMA_VERSION: u16 = 1;

/// The kind of payload an envelope carries, with its one-byte tag on the wire (0 is never used).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    Hello = 1,
    Keyframe = 2,
    Pose = 3,
    Ack = 4,
    Correction = 5,
    FleetState = 6,
}

impl MessageKind {
    pub const ALL: [MessageKind; 6] = [
        MessageKind::Hello,
        MessageKind::Keyframe,
        MessageKind::Pose,
        MessageKind::Ack,
        MessageKind::Correction,
        MessageKind::FleetState,
    ];

    pub fn tag(self) -> u8 {
        self as u8
    }

    pub fn from_tag(tag: u8) -> Option<MessageKind> {
        Self::ALL.into_iter().find(|k| k.tag() == tag)
    }

    pub fn name(self) -> &'static str {
        match self {
            MessageKind::Hello => "hello",
            MessageKind::Keyframe => "keyframe",
            MessageKind::Pose => "pose",
            MessageKind::Ack => "ack",
            MessageKind::Correction => "correction",
            MessageKind::FleetState => "fleet state",
        }
    }

    /// The channel this kind is published on.
    pub fn channel(self) -> Channel {
        match self {
            MessageKind::Hello => Channel::Hello,
            MessageKind::Keyframe => Channel::Keyframe,
            MessageKind::Pose => Channel::Pose,
            MessageKind::Ack => Channel::Ack,
            MessageKind::Correction => Channel::Correction,
            MessageKind::FleetState => Channel::Fleet,
        }
    }

    /// Whether the server publishes this kind; the others come from agents.
    pub fn is_server(self) -> bool {
        matches!(self, MessageKind::Ack | MessageKind::Correction | MessageKind::FleetState)
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Bounds a receiver enforces before it allocates anything for a message. Usable as a TOML table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// Largest accepted message in bytes, envelope included.
    pub max_message_bytes: usize,
    /// Most features in one keyframe.
    pub max_features: usize,
    /// Most robots in one fleet state.
    pub max_fleet_robots: usize,
    /// Most epochs in one acknowledgement or correction.
    pub max_epochs: usize,
    /// Longest free-text string (robot type, device name, software version) in bytes.
    pub max_string_len: usize,
}

impl Default for Limits {
    /// Room for 4000 features per keyframe (about 156 kB) and 1024 robots, well under the 512 KiB cap.
    fn default() -> Self {
        Limits {
            max_message_bytes: 512 * 1024,
            max_features: 4000,
            max_fleet_robots: 1024,
            max_epochs: 4096,
            max_string_len: 128,
        }
    }
}

/// Why a message could not be encoded or was rejected. Every decoding failure is one of these, never a
/// panic. [`WireError::reason`] gives a stable short label for counters.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("message of {len} bytes exceeds the limit of {max}")]
    Oversized { len: usize, max: usize },
    #[error("bad magic {found:02x?}, expected {MAGIC:02x?}")]
    BadMagic { found: [u8; 4] },
    #[error("unsupported schema version {found} (this build speaks version {SCHEMA_VERSION})")]
    UnsupportedVersion { found: u16 },
    #[error("unknown message kind tag {0}")]
    UnknownKind(u8),
    #[error("truncated message: {what} is incomplete")]
    Truncated { what: &'static str },
    #[error("malformed {what}: {reason}")]
    Malformed { what: &'static str, reason: &'static str },
    #[error("{what}: {count} entries exceed the limit of {max}")]
    TooMany { what: &'static str, count: u64, max: usize },
    #[error("{field}: string of {len} bytes exceeds the limit of {max}")]
    StringTooLong { field: &'static str, len: usize, max: usize },
    #[error("{field}: non-finite number")]
    NonFinite { field: &'static str },
    #[error("{field}: invalid id {id:?} (must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-')")]
    InvalidId { field: &'static str, id: String },
    #[error("{field}: {reason}")]
    Invalid { field: &'static str, reason: String },
    #[error("{field}: {value} is outside the encodable range")]
    OutOfRange { field: &'static str, value: f64 },
    #[error("expected a {expected} message on this key, got a {found} message")]
    KindMismatch { expected: MessageKind, found: MessageKind },
    #[error("envelope names {found:?} but the key expression names {expected:?}")]
    RobotMismatch { expected: String, found: String },
    #[error("{count} trailing bytes after the {what}")]
    TrailingBytes { what: &'static str, count: usize },
}

impl WireError {
    /// Short stable label, e.g. for a `rejected{reason=...}` counter.
    pub fn reason(&self) -> &'static str {
        match self {
            WireError::Oversized { .. } => "oversized",
            WireError::BadMagic { .. } => "bad_magic",
            WireError::UnsupportedVersion { .. } => "unsupported_version",
            WireError::UnknownKind(_) => "unknown_kind",
            WireError::Truncated { .. } => "truncated",
            WireError::Malformed { .. } => "malformed",
            WireError::TooMany { .. } => "too_many",
            WireError::StringTooLong { .. } => "string_too_long",
            WireError::NonFinite { .. } => "non_finite",
            WireError::InvalidId { .. } => "invalid_id",
            WireError::Invalid { .. } => "invalid",
            WireError::OutOfRange { .. } => "out_of_range",
            WireError::KindMismatch { .. } => "kind_mismatch",
            WireError::RobotMismatch { .. } => "robot_mismatch",
            WireError::TrailingBytes { .. } => "trailing_bytes",
        }
    }
}

/// A message's payload, one variant per [`MessageKind`].
// A keyframe's fixed part is about 500 bytes (its features are on the heap); boxing it would buy nothing
// for messages that are decoded once and moved a handful of times.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Payload {
    Hello(Hello),
    Keyframe(Keyframe),
    Pose(Pose),
    Ack(Ack),
    Correction(Correction),
    FleetState(FleetState),
}

impl Payload {
    pub fn kind(&self) -> MessageKind {
        match self {
            Payload::Hello(_) => MessageKind::Hello,
            Payload::Keyframe(_) => MessageKind::Keyframe,
            Payload::Pose(_) => MessageKind::Pose,
            Payload::Ack(_) => MessageKind::Ack,
            Payload::Correction(_) => MessageKind::Correction,
            Payload::FleetState(_) => MessageKind::FleetState,
        }
    }
}

/// A decoded or to-be-encoded message. See the module documentation for what `robot`, `epoch` and `seq`
/// mean for each kind.
#[derive(Debug, Clone, PartialEq)]
pub struct Envelope {
    pub robot: String,
    pub epoch: u32,
    pub seq: u64,
    pub payload: Payload,
}

impl Envelope {
    pub fn kind(&self) -> MessageKind {
        self.payload.kind()
    }

    /// The keyframe id `(epoch, seq)` of a keyframe message.
    pub fn keyframe_id(&self) -> KeyframeId {
        KeyframeId { epoch: self.epoch, seq: self.seq }
    }

    /// Checks everything a receiver with these limits would check, so what encodes also decodes there.
    pub fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        if !is_valid_id(&self.robot) {
            return Err(WireError::InvalidId { field: "robot", id: clip(&self.robot) });
        }
        if self.kind().is_server() && self.epoch != 0 {
            return Err(WireError::Invalid { field: "epoch", reason: "must be 0 in server messages".into() });
        }
        match &self.payload {
            Payload::Hello(h) => {
                h.validate(limits)?;
                if h.oldest_unacked.is_some_and(|o| o > self.keyframe_id()) {
                    return Err(WireError::Invalid {
                        field: "hello.oldest_unacked",
                        reason: "is after the next keyframe id (envelope epoch, seq)".into(),
                    });
                }
            }
            Payload::Keyframe(k) => {
                k.validate(limits)?;
                if k.odometry.as_ref().is_some_and(|o| o.prev_seq >= self.seq) {
                    return Err(WireError::Invalid {
                        field: "keyframe.odometry.prev_seq",
                        reason: "must be smaller than the keyframe's seq".into(),
                    });
                }
            }
            Payload::Pose(p) => p.validate()?,
            Payload::Ack(a) => a.validate(limits)?,
            Payload::Correction(c) => c.validate(limits)?,
            Payload::FleetState(f) => f.validate(limits)?,
        }
        Ok(())
    }

    /// Validates against `limits` (the receiver's, so an agent learns of a message the server would
    /// reject before sending it) and encodes. Keyframe features are quantised; see [`Feature`].
    pub fn encode(&self, limits: &Limits) -> Result<Vec<u8>, WireError> {
        self.validate(limits)?;
        let payload = wire::encode_payload(&self.payload)?;
        let bytes = postcard::to_stdvec(&(
            MAGIC,
            SCHEMA_VERSION,
            self.kind().tag(),
            self.robot.as_str(),
            self.epoch,
            self.seq,
            wire::Bytes(&payload),
        ))
        .map_err(|_| WireError::Invalid { field: "envelope", reason: "postcard serialisation failed".into() })?;
        if bytes.len() > limits.max_message_bytes {
            return Err(WireError::Oversized { len: bytes.len(), max: limits.max_message_bytes });
        }
        Ok(bytes)
    }

    /// Checks the envelope against the key expression it arrived on; see [`check_key`].
    pub fn check_key(&self, key: &Key) -> Result<(), WireError> {
        check_key(key, &self.robot, self.kind())
    }
}

/// The envelope of a message with its payload still encoded, borrowed from the input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Header<'a> {
    pub kind: MessageKind,
    pub robot: &'a str,
    pub epoch: u32,
    pub seq: u64,
    payload: &'a [u8],
}

impl<'a> Header<'a> {
    /// Size of the encoded payload in bytes.
    pub fn payload_len(&self) -> usize {
        self.payload.len()
    }

    /// Checks the envelope against the key expression it arrived on; see [`check_key`].
    pub fn check_key(&self, key: &Key) -> Result<(), WireError> {
        check_key(key, self.robot, self.kind)
    }

    /// Decodes and validates the payload.
    pub fn decode(&self, limits: &Limits) -> Result<Envelope, WireError> {
        let payload = wire::decode_payload(self.kind, self.payload, limits)?;
        let envelope = Envelope { robot: self.robot.to_string(), epoch: self.epoch, seq: self.seq, payload };
        envelope.validate(limits)?;
        Ok(envelope)
    }
}

/// Decodes the envelope only: size, magic, version, kind, robot id, and that the payload fills the rest
/// of the message exactly. Nothing is allocated.
pub fn decode_header<'a>(bytes: &'a [u8], limits: &Limits) -> Result<Header<'a>, WireError> {
    if bytes.len() > limits.max_message_bytes {
        return Err(WireError::Oversized { len: bytes.len(), max: limits.max_message_bytes });
    }
    let Some((magic, rest)) = bytes.split_first_chunk::<4>() else {
        return Err(WireError::Truncated { what: "magic" });
    };
    if *magic != MAGIC {
        return Err(WireError::BadMagic { found: *magic });
    }
    let mut cur = wire::Cursor::new(rest);
    let version: u16 = cur.take("version")?;
    if version != SCHEMA_VERSION {
        return Err(WireError::UnsupportedVersion { found: version });
    }
    let tag: u8 = cur.take("kind")?;
    let kind = MessageKind::from_tag(tag).ok_or(WireError::UnknownKind(tag))?;
    let robot: &str = cur.take("robot")?;
    if !is_valid_id(robot) {
        return Err(WireError::InvalidId { field: "robot", id: clip(robot) });
    }
    let epoch: u32 = cur.take("epoch")?;
    let seq: u64 = cur.take("seq")?;
    let payload: wire::Bytes = cur.take("payload")?;
    cur.finish("envelope")?;
    Ok(Header { kind, robot, epoch, seq, payload: payload.0 })
}

/// Decodes and validates a whole message.
pub fn decode(bytes: &[u8], limits: &Limits) -> Result<Envelope, WireError> {
    decode_header(bytes, limits)?.decode(limits)
}

/// Checks that a message fits the key expression it arrived on: its kind is the channel's, and its
/// envelope robot is the key's robot chunk (the sender on agent channels, the addressee on `ack` and
/// `correction`) or, on the fleet state channel, the key's fleet. This is what stops one agent from
/// publishing as another under its own key, or on another robot's key under its own name.
pub fn check_key(key: &Key, robot: &str, kind: MessageKind) -> Result<(), WireError> {
    let expected = match key.channel() {
        Channel::Hello => MessageKind::Hello,
        Channel::Keyframe => MessageKind::Keyframe,
        Channel::Pose => MessageKind::Pose,
        Channel::Ack => MessageKind::Ack,
        Channel::Correction => MessageKind::Correction,
        Channel::Fleet => MessageKind::FleetState,
        Channel::Alive => {
            return Err(WireError::Invalid { field: "key", reason: "liveliness keys carry no messages".into() });
        }
    };
    if kind != expected {
        return Err(WireError::KindMismatch { expected, found: kind });
    }
    let owner = key.robot_id().unwrap_or(key.fleet());
    if robot != owner {
        return Err(WireError::RobotMismatch { expected: owner.to_string(), found: clip(robot) });
    }
    Ok(())
}
