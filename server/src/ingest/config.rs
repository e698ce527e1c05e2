//! `configs/server.toml`: the server's configuration. Tables of later server parts (mapping, API) join
//! [`ServerConfig`] next to the link's.

use af_common::config::{Validate, is_valid_id};
use af_common::link::{ZenohConfig, ZenohMode};
use af_common::protocol::Limits;
use serde::{Deserialize, Serialize};

use crate::api::ApiConfig;
use crate::store::StoreConfig;

/// The whole server configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServerConfig {
    /// Fleet name: the key-expression prefix `af/<fleet>/` the server serves.
    pub fleet: String,
    pub zenoh: ZenohConfig,
    pub store: StoreConfig,
    #[serde(default)]
    pub ingest: IngestConfig,
    /// Bounds every received message is checked against before anything is allocated for it.
    #[serde(default)]
    pub limits: Limits,
    /// HTTP API and viewer.
    #[serde(default)]
    pub api: ApiConfig,
}

/// The `[ingest]` table: batching and publication rates.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestConfig {
    /// Messages waiting for the ingest thread; when full, zenoh's receive path waits, which pushes back
    /// on the agents (their keyframe publications block) instead of dropping.
    pub queue: usize,
    /// Most messages stored in one transaction (one fsync).
    pub batch_messages: usize,
    /// Most message bytes stored in one transaction.
    pub batch_bytes: usize,
    /// Longest time between commits while counters, poses or presence changed, milliseconds.
    pub flush_interval_ms: u64,
    /// Fleet-state publications per second (peers mask each other with it).
    pub fleet_state_hz: f64,
    /// Corrections and acknowledgements are republished this often (milliseconds) to connected robots,
    /// since a publication made while an agent's link was down is not replayed by zenoh.
    pub republish_interval_ms: u64,
}

impl Default for IngestConfig {
    fn default() -> Self {
        IngestConfig {
            queue: 1024,
            batch_messages: 256,
            batch_bytes: 16 << 20,
            flush_interval_ms: 1000,
            fleet_state_hz: 10.0,
            republish_interval_ms: 2000,
        }
    }
}

fn check(ok: bool, key: &str, reason: &str) -> Result<(), (String, String)> {
    if ok { Ok(()) } else { Err((key.to_string(), reason.to_string())) }
}

impl Validate for ServerConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        check(is_valid_id(&self.fleet), "fleet", "must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'")?;
        self.zenoh.check(ZenohMode::Router)?;
        check(!self.store.path.as_os_str().is_empty(), "store.path", "must not be empty")?;
        let i = &self.ingest;
        check(i.queue > 0, "ingest.queue", "must be positive")?;
        check(i.batch_messages > 0, "ingest.batch_messages", "must be positive")?;
        check(
            i.batch_bytes >= self.limits.max_message_bytes,
            "ingest.batch_bytes",
            "must hold one message of limits.max_message_bytes",
        )?;
        check(i.flush_interval_ms > 0, "ingest.flush_interval_ms", "must be positive")?;
        check(
            i.fleet_state_hz.is_finite() && i.fleet_state_hz > 0.0 && i.fleet_state_hz <= 1000.0,
            "ingest.fleet_state_hz",
            "must be in (0, 1000]",
        )?;
        check(i.republish_interval_ms > 0, "ingest.republish_interval_ms", "must be positive")?;
        let l = &self.limits;
        check(l.max_message_bytes >= 1024, "limits.max_message_bytes", "must be at least 1024")?;
        check(l.max_epochs > 0, "limits.max_epochs", "must be positive")?;
        self.api.check()
    }
}
