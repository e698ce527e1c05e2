//! `configs/agent.toml`: the agent's fleet-link configuration.

use std::path::PathBuf;

use af_common::config::{Validate, is_valid_id};
use af_common::link::{Durability, ZenohConfig, ZenohMode};
use af_common::protocol::Limits;
use serde::{Deserialize, Serialize};

/// The agent's link configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    /// Fleet name, the key-expression prefix; must match the server's.
    pub fleet: String,
    /// This robot's id, unique in the fleet.
    pub robot: String,
    pub zenoh: ZenohConfig,
    pub outbox: OutboxConfig,
    #[serde(default)]
    pub link: LinkConfig,
    /// The server's limits: keyframes are checked against them before they are queued, so nothing the
    /// server would reject ever sits in the outbox.
    #[serde(default)]
    pub limits: Limits,
}

/// The `[outbox]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutboxConfig {
    /// SQLite file of keyframes not yet acknowledged; `{robot}` is replaced by the robot id.
    pub path: PathBuf,
    /// `"full"`: a queued keyframe survives a power cut; `"normal"`: survives a killed agent.
    #[serde(default)]
    pub synchronous: Durability,
}

/// The `[link]` table: sending and resending.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkConfig {
    /// Keyframes sent and not yet acknowledged at most.
    pub window: usize,
    /// Without acknowledgement progress for this long (milliseconds), unacknowledged keyframes are sent
    /// again from the oldest.
    pub resend_timeout_ms: u64,
    /// Hello (announcement and resynchronisation) interval while connected, milliseconds.
    pub hello_interval_ms: u64,
    /// How often the link checks whether it is connected to a router, milliseconds.
    pub poll_interval_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig { window: 32, resend_timeout_ms: 1000, hello_interval_ms: 2000, poll_interval_ms: 50 }
    }
}

impl AgentConfig {
    /// The outbox path with `{robot}` replaced.
    pub fn outbox_path(&self) -> PathBuf {
        PathBuf::from(self.outbox.path.to_string_lossy().replace("{robot}", &self.robot))
    }
}

fn check(ok: bool, key: &str, reason: &str) -> Result<(), (String, String)> {
    if ok { Ok(()) } else { Err((key.to_string(), reason.to_string())) }
}

const ID_RULE: &str = "must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'";

impl Validate for AgentConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        check(is_valid_id(&self.fleet), "fleet", ID_RULE)?;
        check(is_valid_id(&self.robot), "robot", ID_RULE)?;
        self.zenoh.check(ZenohMode::Client)?;
        check(!self.outbox.path.as_os_str().is_empty(), "outbox.path", "must not be empty")?;
        let l = &self.link;
        check(l.window > 0, "link.window", "must be positive")?;
        check(l.resend_timeout_ms > 0, "link.resend_timeout_ms", "must be positive")?;
        check(l.hello_interval_ms > 0, "link.hello_interval_ms", "must be positive")?;
        check(l.poll_interval_ms > 0, "link.poll_interval_ms", "must be positive")?;
        check(self.limits.max_message_bytes >= 1024, "limits.max_message_bytes", "must be at least 1024")
    }
}
