//! Key expressions of the fleet link, as plain strings (af-common does not depend on zenoh).
//!
//! Every key lives under the fleet prefix `af/<fleet>/`:
//!
//! | key                                  | published by | payload                                   |
//! |--------------------------------------|--------------|-------------------------------------------|
//! | `af/<fleet>/robot/<id>/hello`        | agent        | [`Hello`](crate::protocol::Hello)         |
//! | `af/<fleet>/robot/<id>/keyframe`     | agent        | [`Keyframe`](crate::protocol::Keyframe)   |
//! | `af/<fleet>/robot/<id>/pose`         | agent        | [`Pose`](crate::protocol::Pose)           |
//! | `af/<fleet>/robot/<id>/alive`        | agent        | none: a liveliness token                  |
//! | `af/<fleet>/server/ack/<id>`         | server       | [`Ack`](crate::protocol::Ack)             |
//! | `af/<fleet>/server/correction/<id>`  | server       | [`Correction`](crate::protocol::Correction) |
//! | `af/<fleet>/server/fleet`            | server       | [`FleetState`](crate::protocol::FleetState) |
//!
//! Fleet names and robot ids follow [`is_valid_id`] (`[A-Za-z0-9_-]{1,32}`), so a chunk can never contain
//! `/`, `*`, `$` or any other character zenoh gives a meaning to, and a parsed key always names exactly one
//! robot. The server subscribes with [`subscription`], which puts `*` (exactly one chunk) where the robot id
//! goes.

use std::fmt;

use crate::config::is_valid_id;

/// First chunk of every key expression of the system.
pub const ROOT: &str = "af";

/// What a key expression carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    /// Agent announces itself (`robot/<id>/hello`).
    Hello,
    /// Agent keyframes, reliable through the outbox (`robot/<id>/keyframe`).
    Keyframe,
    /// Agent pose stream, latest wins (`robot/<id>/pose`).
    Pose,
    /// Agent liveliness token (`robot/<id>/alive`).
    Alive,
    /// Server acknowledgements to one robot (`server/ack/<id>`).
    Ack,
    /// Server map corrections to one robot (`server/correction/<id>`).
    Correction,
    /// Server fleet state to everyone (`server/fleet`).
    Fleet,
}

impl Channel {
    pub const ALL: [Channel; 7] = [
        Channel::Hello,
        Channel::Keyframe,
        Channel::Pose,
        Channel::Alive,
        Channel::Ack,
        Channel::Correction,
        Channel::Fleet,
    ];

    /// The chunk naming this channel in a key expression.
    pub fn name(self) -> &'static str {
        match self {
            Channel::Hello => "hello",
            Channel::Keyframe => "keyframe",
            Channel::Pose => "pose",
            Channel::Alive => "alive",
            Channel::Ack => "ack",
            Channel::Correction => "correction",
            Channel::Fleet => "fleet",
        }
    }

    /// Whether agents publish on this channel (under `robot/<id>/`); the others are the server's.
    pub fn is_agent(self) -> bool {
        matches!(self, Channel::Hello | Channel::Keyframe | Channel::Pose | Channel::Alive)
    }

    /// Whether the key names a robot; only the fleet state is fleet-wide.
    pub fn has_robot(self) -> bool {
        self != Channel::Fleet
    }

    fn agent_from_name(name: &str) -> Option<Channel> {
        [Channel::Hello, Channel::Keyframe, Channel::Pose, Channel::Alive].into_iter().find(|c| c.name() == name)
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Why a key expression could not be built or parsed. Offending input is cut to 80 characters, since
/// it may come from the network.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyExprError {
    #[error("invalid fleet name {0:?}: must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'")]
    InvalidFleet(String),
    #[error("invalid robot id {0:?}: must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'")]
    InvalidRobot(String),
    #[error("channel {0} is fleet-wide and has no robot")]
    NoRobotOnChannel(Channel),
    #[error("not an AcousticFusion key expression: {0:?}")]
    Unrecognised(String),
}

/// Strings from the network go into error messages; cutting them keeps those messages small.
pub(crate) fn clip(s: &str) -> String {
    match s.char_indices().nth(80) {
        Some((i, _)) => format!("{}...", &s[..i]),
        None => s.to_string(),
    }
}

fn check_fleet(fleet: &str) -> Result<(), KeyExprError> {
    if is_valid_id(fleet) { Ok(()) } else { Err(KeyExprError::InvalidFleet(clip(fleet))) }
}

fn check_robot(robot: &str) -> Result<(), KeyExprError> {
    if is_valid_id(robot) { Ok(()) } else { Err(KeyExprError::InvalidRobot(clip(robot))) }
}

/// A concrete (wildcard-free) key expression of the fleet link. Its fields are checked on construction,
/// so holding a `Key` means the fleet and robot are valid ids and the robot is present exactly when the
/// channel has one.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Key {
    fleet: String,
    robot: Option<String>,
    channel: Channel,
}

impl Key {
    /// A per-robot key: an agent channel (`af/<fleet>/robot/<id>/<channel>`) or a server channel addressed
    /// to that robot (`af/<fleet>/server/<channel>/<id>`).
    pub fn robot(fleet: &str, robot: &str, channel: Channel) -> Result<Key, KeyExprError> {
        check_fleet(fleet)?;
        check_robot(robot)?;
        if !channel.has_robot() {
            return Err(KeyExprError::NoRobotOnChannel(channel));
        }
        Ok(Key { fleet: fleet.to_string(), robot: Some(robot.to_string()), channel })
    }

    /// The fleet state key `af/<fleet>/server/fleet`.
    pub fn fleet_state(fleet: &str) -> Result<Key, KeyExprError> {
        check_fleet(fleet)?;
        Ok(Key { fleet: fleet.to_string(), robot: None, channel: Channel::Fleet })
    }

    /// Parses a concrete key expression. Anything that is not exactly one of the forms in the module
    /// documentation is rejected: other prefixes, unknown channels, extra or empty chunks, wildcards.
    pub fn parse(s: &str) -> Result<Key, KeyExprError> {
        let bad = || KeyExprError::Unrecognised(clip(s));
        let mut chunks = s.split('/');
        let mut next = || chunks.next();
        if next() != Some(ROOT) {
            return Err(bad());
        }
        let fleet = next().ok_or_else(bad)?;
        let key = match (next(), next(), next(), next()) {
            (Some("robot"), Some(robot), Some(channel), None) => {
                let channel = Channel::agent_from_name(channel).ok_or_else(bad)?;
                Key::robot(fleet, robot, channel)?
            }
            (Some("server"), Some("ack"), Some(robot), None) => Key::robot(fleet, robot, Channel::Ack)?,
            (Some("server"), Some("correction"), Some(robot), None) => Key::robot(fleet, robot, Channel::Correction)?,
            (Some("server"), Some("fleet"), None, None) => Key::fleet_state(fleet)?,
            // The last `None` of each form above is what rejects a trailing chunk.
            _ => return Err(bad()),
        };
        Ok(key)
    }

    pub fn fleet(&self) -> &str {
        &self.fleet
    }

    /// The robot the key names: the publisher of an agent channel, the addressee of `ack` and
    /// `correction`; `None` for the fleet state.
    pub fn robot_id(&self) -> Option<&str> {
        self.robot.as_deref()
    }

    pub fn channel(&self) -> Channel {
        self.channel
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_key(f, &self.fleet, self.robot.as_deref().unwrap_or(""), self.channel)
    }
}

fn write_key(f: &mut impl fmt::Write, fleet: &str, robot: &str, channel: Channel) -> fmt::Result {
    match channel {
        Channel::Fleet => write!(f, "{ROOT}/{fleet}/server/fleet"),
        c if c.is_agent() => write!(f, "{ROOT}/{fleet}/robot/{robot}/{c}"),
        c => write!(f, "{ROOT}/{fleet}/server/{c}/{robot}"),
    }
}

/// The key expression matching `channel` for every robot of the fleet, with `*` as the robot chunk
/// (e.g. `af/<fleet>/robot/*/keyframe`, `af/<fleet>/server/ack/*`). For the fleet-wide channel it is the
/// concrete key.
pub fn subscription(fleet: &str, channel: Channel) -> Result<String, KeyExprError> {
    check_fleet(fleet)?;
    let mut s = String::new();
    // Writing to a String cannot fail.
    let _ = write_key(&mut s, fleet, "*", channel);
    Ok(s)
}

/// Key expression of one robot's channel (shorthand for [`Key::robot`] followed by `to_string`).
pub fn robot_key(fleet: &str, robot: &str, channel: Channel) -> Result<String, KeyExprError> {
    Key::robot(fleet, robot, channel).map(|k| k.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forms_match_the_design() {
        let k = |c| robot_key("lab", "spark1", c).unwrap();
        assert_eq!(k(Channel::Keyframe), "af/lab/robot/spark1/keyframe");
        assert_eq!(k(Channel::Pose), "af/lab/robot/spark1/pose");
        assert_eq!(k(Channel::Alive), "af/lab/robot/spark1/alive");
        assert_eq!(k(Channel::Hello), "af/lab/robot/spark1/hello");
        assert_eq!(k(Channel::Ack), "af/lab/server/ack/spark1");
        assert_eq!(k(Channel::Correction), "af/lab/server/correction/spark1");
        assert_eq!(Key::fleet_state("lab").unwrap().to_string(), "af/lab/server/fleet");
        assert_eq!(subscription("lab", Channel::Keyframe).unwrap(), "af/lab/robot/*/keyframe");
        assert_eq!(subscription("lab", Channel::Correction).unwrap(), "af/lab/server/correction/*");
        assert_eq!(subscription("lab", Channel::Fleet).unwrap(), "af/lab/server/fleet");
        assert_eq!(robot_key("lab", "a", Channel::Fleet), Err(KeyExprError::NoRobotOnChannel(Channel::Fleet)));
    }
}
