//! Settings of the fleet link's zenoh sessions, shared by the server and the agents.
//!
//! af-common has no zenoh dependency, so [`ZenohConfig`] only describes what to set; each side turns
//! [`ZenohConfig::settings`] into a `zenoh::Config` with one `insert_json5` per pair, on top of an optional
//! zenoh JSON5 file (`file`) for anything this table does not cover (TLS, access control, a zenohd mesh).
//! The keys of this table always win over the file, because they are what the link's guarantees rest
//! on: multicast scouting off and explicit endpoints.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The role a session plays in the zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohMode {
    /// The server: routes between agents and listens for them, so no separate zenohd is needed.
    Router,
    /// An agent: one connection to a router, re-established by zenoh whenever it drops.
    Client,
}

impl ZenohMode {
    pub fn name(self) -> &'static str {
        match self {
            ZenohMode::Router => "router",
            ZenohMode::Client => "client",
        }
    }
}

/// How hard an SQLite commit waits for the disk (`synchronous` in WAL mode): the server's store and the
/// agents' outboxes. Written `"full"` or `"normal"` in TOML.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Durability {
    /// fsync at every commit: what was committed survives a power cut.
    #[default]
    Full,
    /// fsync at checkpoints only: survives a killed process, may lose the last commits on a power cut.
    Normal,
}

impl Durability {
    /// The value of SQLite's `synchronous` pragma.
    pub fn sqlite_synchronous(self) -> &'static str {
        match self {
            Durability::Full => "FULL",
            Durability::Normal => "NORMAL",
        }
    }
}

/// The `[zenoh]` table of `configs/server.toml` and `configs/agent.toml`; see the comments there for
/// what each key does on each side.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447` (server); agents normally listen on none.
    pub listen: Vec<String>,
    /// Endpoints to connect to: the server's (agents) or other routers' (a server in a mesh).
    pub connect: Vec<String>,
    /// UDP multicast scouting. Off by default: endpoints are explicit, and scouting would let a session
    /// join whatever zenoh network happens to share the LAN.
    pub multicast_scouting: bool,
    /// Gossip scouting between routers and peers (routers in a mesh learn each other's endpoints).
    pub gossip: bool,
    /// First wait before retrying a failed or lost connection, milliseconds.
    pub retry_initial_ms: u64,
    /// Longest wait between connection retries, milliseconds; the wait doubles from `retry_initial_ms`.
    pub retry_max_ms: u64,
    /// How long one attempt to open the session waits for its connect endpoints, milliseconds. An agent
    /// that cannot reach the server keeps queueing keyframes and tries again; it never gives up.
    pub open_timeout_ms: u64,
    /// Optional zenoh JSON5 configuration file applied first (relative paths are relative to the
    /// directory the process runs in); the keys above override it.
    pub file: Option<PathBuf>,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        ZenohConfig {
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: false,
            gossip: false,
            retry_initial_ms: 250,
            retry_max_ms: 1000,
            open_timeout_ms: 2000,
            file: None,
        }
    }
}

impl ZenohConfig {
    /// Checks the table for `mode`; the error names the key (`zenoh.<key>`) and the reason.
    pub fn check(&self, mode: ZenohMode) -> Result<(), (String, String)> {
        for (key, list) in [("zenoh.listen", &self.listen), ("zenoh.connect", &self.connect)] {
            for e in list {
                // Only the TCP transport is compiled in; anything else would fail later with a vaguer error.
                let ok = e.strip_prefix("tcp/").is_some_and(|addr| {
                    addr.rsplit_once(':').is_some_and(|(h, p)| {
                        !h.is_empty() && p.split(['?', '#']).next().is_some_and(|p| p.parse::<u16>().is_ok())
                    })
                });
                if !ok {
                    return Err((key.into(), format!("{e:?} is not a tcp/<host>:<port> endpoint")));
                }
            }
        }
        match mode {
            ZenohMode::Router if self.listen.is_empty() => {
                return Err(("zenoh.listen".into(), "the server must listen on at least one endpoint".into()));
            }
            ZenohMode::Client if self.connect.is_empty() && !self.multicast_scouting => {
                return Err((
                    "zenoh.connect".into(),
                    "an agent needs the server's endpoint (or multicast_scouting = true)".into(),
                ));
            }
            _ => {}
        }
        if self.retry_initial_ms == 0 || self.retry_max_ms < self.retry_initial_ms {
            return Err(("zenoh.retry_max_ms".into(), "need 0 < retry_initial_ms <= retry_max_ms".into()));
        }
        if self.open_timeout_ms == 0 {
            return Err(("zenoh.open_timeout_ms".into(), "must be positive".into()));
        }
        Ok(())
    }

    /// `(key, JSON5 value)` pairs for `zenoh::Config::insert_json5`, in the order to apply them.
    pub fn settings(&self, mode: ZenohMode) -> Vec<(&'static str, String)> {
        let list = |v: &[String]| {
            let quoted: Vec<String> = v.iter().map(|e| format!("{e:?}")).collect();
            format!("[{}]", quoted.join(","))
        };
        let retry = format!(
            "{{period_init_ms:{},period_max_ms:{},period_increase_factor:2}}",
            self.retry_initial_ms, self.retry_max_ms
        );
        vec![
            ("mode", format!("{:?}", mode.name())),
            ("listen/endpoints", list(&self.listen)),
            // A server that cannot bind its port must fail at start, not retry in the background.
            ("listen/exit_on_failure", "true".into()),
            ("connect/endpoints", list(&self.connect)),
            ("connect/timeout_ms", self.open_timeout_ms.to_string()),
            // A router retries its mesh peers in the background; an agent's open fails after the timeout
            // and the link retries it (a blocked open could not be cancelled on shutdown).
            ("connect/exit_on_failure", (mode == ZenohMode::Client).to_string()),
            ("connect/retry", retry),
            ("scouting/multicast/enabled", self.multicast_scouting.to_string()),
            ("scouting/gossip/enabled", self.gossip.to_string()),
            // Key expressions are the link's only addressing; zenoh's timestamps are not used.
            ("timestamping/enabled", "false".into()),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_checked() {
        let mut z = ZenohConfig { listen: vec!["tcp/0.0.0.0:7447".into()], ..Default::default() };
        assert!(z.check(ZenohMode::Router).is_ok());
        assert_eq!(z.check(ZenohMode::Client).unwrap_err().0, "zenoh.connect");
        z.connect = vec!["udp/1.2.3.4:7447".into()];
        assert_eq!(z.check(ZenohMode::Router).unwrap_err().0, "zenoh.connect");
        z.connect = vec!["tcp/[::1]:7447".into(), "tcp/localhost:7447#iface=lo".into()];
        assert!(z.check(ZenohMode::Client).is_ok());
        z.connect = vec!["tcp/localhost".into()];
        assert!(z.check(ZenohMode::Client).is_err());
        z.connect = vec!["tcp/localhost:99999".into()];
        assert!(z.check(ZenohMode::Client).is_err());
    }

    #[test]
    fn settings_are_json5() {
        let z = ZenohConfig { connect: vec!["tcp/127.0.0.1:7447".into()], ..Default::default() };
        let s = z.settings(ZenohMode::Client);
        let get = |k: &str| s.iter().find(|(key, _)| *key == k).map(|(_, v)| v.as_str());
        assert_eq!(get("mode"), Some("\"client\""));
        assert_eq!(get("connect/endpoints"), Some("[\"tcp/127.0.0.1:7447\"]"));
        assert_eq!(get("listen/endpoints"), Some("[]"));
        assert_eq!(get("scouting/multicast/enabled"), Some("false"));
        assert_eq!(get("connect/exit_on_failure"), Some("true"));
    }
}
