//! Settings of the fleet link's zenoh sessions, shared by the server and the agents.
//!
//! af-common has no zenoh dependency, so [`ZenohConfig`] only describes what to set; each side turns
//! [`ZenohConfig::settings`] into a `zenoh::Config` with one `insert_json5` per pair, on top of an optional
//! zenoh JSON5 file (`file`) for anything this table does not cover (a zenohd mesh, tuning).
//! The keys of this table always win over the file, because they are what the link's guarantees rest
//! on: multicast scouting off, explicit endpoints, mutual TLS with the fleet's certificates.
//!
//! The link is secure by default: endpoints are `tls/` with mutual authentication, every robot and the
//! server holding a certificate from the fleet CA whose common name is its identity, and the server's
//! router enforcing [`access_control`] from its roster. Plain `tcp/` endpoints are refused unless the
//! table says `insecure = true`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::keyexpr::{Channel, KeyExprError, robot_key};

/// Common name of the server's certificate; the access control grants it the server's keys. A robot
/// can therefore never be called this.
pub const SERVER_CERT_NAME: &str = "af-server";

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
    /// Allows plain `tcp/` endpoints: no encryption, no identity, no access control on them.
    pub insecure: bool,
    /// The fleet certificates used by `tls/` endpoints.
    pub tls: TlsFiles,
}

/// The `[zenoh.tls]` table: PEM files made by `af-server fleet certs`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TlsFiles {
    /// The fleet CA's certificate: the only issuer whose certificates the peer may present.
    pub ca_certificate: Option<PathBuf>,
    /// This node's certificate (common name: the robot id, or `af-server`).
    pub certificate: Option<PathBuf>,
    /// This node's private key (PKCS#8 PEM).
    pub private_key: Option<PathBuf>,
}

/// File names in a folder made by `af-server fleet certs`.
pub const CA_CERT_FILE: &str = "ca.crt";
pub const CA_KEY_FILE: &str = "ca.key";

impl TlsFiles {
    /// The server's files in a certificate folder.
    pub fn for_server(dir: &Path) -> TlsFiles {
        TlsFiles::named(dir, "server")
    }

    /// Robot `id`'s files in a certificate folder.
    pub fn for_robot(dir: &Path, id: &str) -> TlsFiles {
        TlsFiles::named(dir, &format!("robot-{id}"))
    }

    fn named(dir: &Path, stem: &str) -> TlsFiles {
        TlsFiles {
            ca_certificate: Some(dir.join(CA_CERT_FILE)),
            certificate: Some(dir.join(format!("{stem}.crt"))),
            private_key: Some(dir.join(format!("{stem}.key"))),
        }
    }

    /// The paths with `{robot}` replaced by `robot` (one agent configuration for every robot).
    pub fn with_robot(&self, robot: &str) -> TlsFiles {
        let sub =
            |p: &Option<PathBuf>| p.as_ref().map(|p| PathBuf::from(p.to_string_lossy().replace("{robot}", robot)));
        TlsFiles {
            ca_certificate: sub(&self.ca_certificate),
            certificate: sub(&self.certificate),
            private_key: sub(&self.private_key),
        }
    }
}

/// Why the access control could not be built from a roster.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AccessControlError {
    #[error(transparent)]
    Key(#[from] KeyExprError),
    #[error("robot id {0:?} is the server's certificate name; a robot cannot be called that")]
    ReservedName(String),
}

/// The transport of a checked endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Proto {
    Tcp,
    Tls,
}

/// `tcp/<host>:<port>` or `tls/<host>:<port>`, with optional zenoh metadata after `?` or `#`.
fn endpoint_proto(e: &str) -> Option<Proto> {
    let (proto, addr) = if let Some(a) = e.strip_prefix("tcp/") {
        (Proto::Tcp, a)
    } else if let Some(a) = e.strip_prefix("tls/") {
        (Proto::Tls, a)
    } else {
        return None;
    };
    let ok = addr
        .rsplit_once(':')
        .is_some_and(|(h, p)| !h.is_empty() && p.split(['?', '#']).next().is_some_and(|p| p.parse::<u16>().is_ok()));
    ok.then_some(proto)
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
            insecure: false,
            tls: TlsFiles::default(),
        }
    }
}

impl ZenohConfig {
    /// Checks the table for `mode`; the error names the key (`zenoh.<key>`) and the reason.
    pub fn check(&self, mode: ZenohMode) -> Result<(), (String, String)> {
        for (key, list) in [("zenoh.listen", &self.listen), ("zenoh.connect", &self.connect)] {
            for e in list {
                // Only TCP and TLS are compiled in; anything else would fail later with a vaguer error.
                match endpoint_proto(e) {
                    None => {
                        return Err((key.into(), format!("{e:?} is not a tls/<host>:<port> endpoint")));
                    }
                    Some(Proto::Tcp) if !self.insecure => {
                        return Err((
                            key.into(),
                            format!(
                                "{e:?} is plain TCP (no encryption, no identity, no access control): use \
                                 tls/<host>:<port>, or set zenoh.insecure = true to accept that"
                            ),
                        ));
                    }
                    Some(_) => {}
                }
            }
        }
        if self.uses_tls() {
            for (key, file) in [
                ("zenoh.tls.ca_certificate", &self.tls.ca_certificate),
                ("zenoh.tls.certificate", &self.tls.certificate),
                ("zenoh.tls.private_key", &self.tls.private_key),
            ] {
                if file.as_ref().is_none_or(|f| f.as_os_str().is_empty()) {
                    return Err((
                        key.into(),
                        "tls/ endpoints need the fleet CA, this node's certificate and its key \
                         (af-server fleet certs makes them)"
                            .into(),
                    ));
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

    /// Whether any endpoint is `tls/`.
    pub fn uses_tls(&self) -> bool {
        self.listen.iter().chain(&self.connect).any(|e| endpoint_proto(e) == Some(Proto::Tls))
    }

    /// The plain `tcp/` endpoints in use (only possible with `insecure = true`).
    pub fn plaintext_endpoints(&self) -> Vec<&str> {
        self.listen.iter().chain(&self.connect).filter(|e| e.starts_with("tcp/")).map(String::as_str).collect()
    }

    /// The warning a binary prints when the link runs without protection, or `None` when it is all TLS.
    pub fn insecure_warning(&self) -> Option<String> {
        let plain = self.plaintext_endpoints();
        if plain.is_empty() {
            return None;
        }
        Some(format!(
            "WARNING: INSECURE FLEET LINK (zenoh.insecure = true): {} carry plaintext without identity or \
             access control; anyone who reaches them can read the fleet's data and act as any robot or as \
             the server. Use tls/ endpoints with the fleet's certificates.",
            plain.join(", ")
        ))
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
        let mut settings = vec![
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
        ];
        if let (Some(ca), Some(cert), Some(key)) =
            (&self.tls.ca_certificate, &self.tls.certificate, &self.tls.private_key)
        {
            let path = |p: &PathBuf| json_string(&p.to_string_lossy());
            // The same identity on both sides of a link: a server listens for robots and may connect to
            // other routers of a mesh; an agent only connects.
            settings.extend([
                ("transport/link/tls/root_ca_certificate", path(ca)),
                ("transport/link/tls/listen_certificate", path(cert)),
                ("transport/link/tls/listen_private_key", path(key)),
                ("transport/link/tls/connect_certificate", path(cert)),
                ("transport/link/tls/connect_private_key", path(key)),
                // Mutual: the router learns the robot's identity (its certificate's common name) from the
                // handshake, which is what the access control is keyed on.
                ("transport/link/tls/enable_mtls", "true".into()),
                ("transport/link/tls/verify_name_on_connect", "true".into()),
                ("transport/link/tls/close_link_on_expiration", "true".into()),
            ]);
        }
        settings
    }
}

/// A JSON string literal (also valid JSON5).
fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if (c as u32) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", c as u32);
            }
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| json_string(s)).collect();
    format!("[{}]", quoted.join(","))
}

/// One allow rule of the access control.
fn acl_rule(id: &str, messages: &[String], flow: &str, keys: &[String]) -> String {
    format!(
        "{{id:{},messages:{},flows:[{}],permission:\"allow\",key_exprs:{}}}",
        json_string(id),
        json_list(messages),
        json_string(flow),
        json_list(keys)
    )
}

fn strings(v: &[&str]) -> Vec<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// zenoh's `access_control` section (JSON5) for the server's router: default deny, one subject per
/// certificate common name.
///
/// - robot `<id>` (certificate CN `<id>`) may put only its own `hello`, `keyframe` and `pose`, declare only
///   its own liveliness token `alive`, and subscribe only to its own `ack` and `correction` and to the
///   fleet state; the router forwards it no data but that, only the names of the subscriptions declared
///   under the fleet prefix.
/// - the server's certificate ([`SERVER_CERT_NAME`], a router of a mesh) may do anything under the fleet
///   prefix.
/// - any other certificate, one of a robot removed from the roster included, may do nothing.
///
/// The server's own session is local to the router and so is not subject to it.
pub fn access_control(fleet: &str, robots: &[String]) -> Result<String, AccessControlError> {
    if let Some(r) = robots.iter().find(|r| r.as_str() == SERVER_CERT_NAME) {
        return Err(AccessControlError::ReservedName(r.clone()));
    }
    let all: Vec<String> = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "reply",
        "declare_queryable",
        "liveliness_token",
        "liveliness_query",
        "declare_liveliness_subscriber",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let fleet_prefix = format!("{}/{fleet}/**", crate::keyexpr::ROOT);
    let mut rules = Vec::new();
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    rules.push(acl_rule("server-in", &all, "ingress", std::slice::from_ref(&fleet_prefix)));
    rules.push(acl_rule("server-out", &all, "egress", std::slice::from_ref(&fleet_prefix)));
    subjects.push(format!("{{id:\"server\",cert_common_names:[{}]}}", json_string(SERVER_CERT_NAME)));
    policies.push("{rules:[\"server-in\",\"server-out\"],subjects:[\"server\"]}".to_string());

    // Robots learn every subscription declared under the fleet prefix (key names only, no data): a
    // zenoh session sends a publication to the router only when it knows of a matching subscriber, so
    // without this an agent would not send at all, and a forgery would stop in the forger's own session
    // instead of at the router, where these rules are enforced whatever the client does.
    rules.push(acl_rule(
        "robots-learn-subscriptions",
        &strings(&["declare_subscriber", "declare_liveliness_subscriber"]),
        "egress",
        std::slice::from_ref(&fleet_prefix),
    ));
    for (i, robot) in robots.iter().enumerate() {
        let own = [Channel::Hello, Channel::Keyframe, Channel::Pose]
            .into_iter()
            .map(|c| robot_key(fleet, robot, c))
            .collect::<Result<Vec<_>, _>>()?;
        let alive = vec![robot_key(fleet, robot, Channel::Alive)?];
        let from_server = vec![
            robot_key(fleet, robot, Channel::Ack)?,
            robot_key(fleet, robot, Channel::Correction)?,
            crate::keyexpr::Key::fleet_state(fleet)?.to_string(),
        ];
        // Rule ids from the position, not the id, so they are unique whatever the ids look like.
        let r = |what: &str| format!("robot{i}-{what}");
        rules.push(acl_rule(&r("put"), &strings(&["put"]), "ingress", &own));
        rules.push(acl_rule(&r("token"), &strings(&["liveliness_token"]), "ingress", &alive));
        rules.push(acl_rule(&r("subscribe"), &strings(&["declare_subscriber"]), "ingress", &from_server));
        rules.push(acl_rule(&r("receive"), &strings(&["put"]), "egress", &from_server));
        subjects.push(format!("{{id:{},cert_common_names:[{}]}}", json_string(&r("cert")), json_string(robot)));
        policies.push(format!(
            "{{rules:{},subjects:[{}]}}",
            json_list(&[r("put"), r("token"), r("subscribe"), r("receive"), "robots-learn-subscriptions".into(),]),
            json_string(&r("cert"))
        ));
    }
    Ok(format!(
        "{{enabled:true,default_permission:\"deny\",rules:[{}],subjects:[{}],policies:[{}]}}",
        rules.join(","),
        subjects.join(","),
        policies.join(",")
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tls() -> TlsFiles {
        TlsFiles {
            ca_certificate: Some("certs/ca.crt".into()),
            certificate: Some("certs/robot-a.crt".into()),
            private_key: Some("certs/robot-a.key".into()),
        }
    }

    #[test]
    fn endpoints_are_checked() {
        let mut z = ZenohConfig { listen: vec!["tls/0.0.0.0:7447".into()], tls: tls(), ..Default::default() };
        assert!(z.check(ZenohMode::Router).is_ok());
        assert_eq!(z.check(ZenohMode::Client).unwrap_err().0, "zenoh.connect");
        z.connect = vec!["udp/1.2.3.4:7447".into()];
        assert_eq!(z.check(ZenohMode::Router).unwrap_err().0, "zenoh.connect");
        z.connect = vec!["tls/[::1]:7447".into(), "tls/localhost:7447#iface=lo".into()];
        assert!(z.check(ZenohMode::Client).is_ok());
        z.connect = vec!["tls/localhost".into()];
        assert!(z.check(ZenohMode::Client).is_err());
        z.connect = vec!["tls/localhost:99999".into()];
        assert!(z.check(ZenohMode::Client).is_err());
    }

    #[test]
    fn plain_tcp_needs_the_insecure_key_and_says_so() {
        let mut z = ZenohConfig { connect: vec!["tcp/127.0.0.1:7447".into()], ..Default::default() };
        let (key, reason) = z.check(ZenohMode::Client).unwrap_err();
        assert_eq!(key, "zenoh.connect");
        assert!(reason.contains("insecure"), "{reason}");
        z.insecure = true;
        assert!(z.check(ZenohMode::Client).is_ok());
        let warning = z.insecure_warning().unwrap();
        assert!(warning.contains("INSECURE") && warning.contains("tcp/127.0.0.1:7447"), "{warning}");
        // No certificates needed without tls/, and no TLS settings made.
        assert!(!z.settings(ZenohMode::Client).iter().any(|(k, _)| k.starts_with("transport/link/tls")));
        z.connect = vec!["tls/127.0.0.1:7447".into()];
        assert_eq!(z.insecure_warning(), None);
    }

    #[test]
    fn tls_endpoints_need_every_file() {
        for missing in 0..3 {
            let mut files = tls();
            match missing {
                0 => files.ca_certificate = None,
                1 => files.certificate = None,
                _ => files.private_key = Some(PathBuf::new()),
            }
            let z = ZenohConfig { connect: vec!["tls/127.0.0.1:7447".into()], tls: files, ..Default::default() };
            let (key, _) = z.check(ZenohMode::Client).unwrap_err();
            assert!(key.starts_with("zenoh.tls."), "{key}");
        }
    }

    #[test]
    fn settings_are_json5() {
        let z = ZenohConfig { connect: vec!["tls/127.0.0.1:7447".into()], tls: tls(), ..Default::default() };
        let s = z.settings(ZenohMode::Client);
        let get = |k: &str| s.iter().find(|(key, _)| *key == k).map(|(_, v)| v.as_str());
        assert_eq!(get("mode"), Some("\"client\""));
        assert_eq!(get("connect/endpoints"), Some("[\"tls/127.0.0.1:7447\"]"));
        assert_eq!(get("listen/endpoints"), Some("[]"));
        assert_eq!(get("scouting/multicast/enabled"), Some("false"));
        assert_eq!(get("connect/exit_on_failure"), Some("true"));
        assert_eq!(get("transport/link/tls/enable_mtls"), Some("true"));
        assert_eq!(get("transport/link/tls/root_ca_certificate"), Some("\"certs/ca.crt\""));
        assert_eq!(get("transport/link/tls/connect_private_key"), Some("\"certs/robot-a.key\""));
        assert_eq!(json_string("a\"b\\c\n"), "\"a\\\"b\\\\c\\u000a\"");
    }

    #[test]
    fn access_control_names_each_robot_and_only_its_keys() {
        let acl = access_control("demo", &["r1".to_string(), "r-2".to_string()]).unwrap();
        assert!(acl.starts_with("{enabled:true,default_permission:\"deny\""), "{acl}");
        for needle in [
            "cert_common_names:[\"af-server\"]",
            "cert_common_names:[\"r1\"]",
            "cert_common_names:[\"r-2\"]",
            "\"af/demo/robot/r1/keyframe\"",
            "\"af/demo/robot/r-2/alive\"",
            "\"af/demo/server/ack/r-2\"",
            "\"af/demo/server/fleet\"",
        ] {
            assert!(acl.contains(needle), "{needle} missing from {acl}");
        }
        // No rule names another robot's keys or a wildcard below the fleet prefix; the only wildcard
        // is the fleet prefix itself, for the server and for declarations forwarded to robots.
        assert!(!acl.contains("af/demo/robot/*") && !acl.contains("af/demo/server/*"));
        assert_eq!(acl.matches("\"af/demo/**\"").count(), 3, "{acl}");
        assert!(access_control("demo", &["bad/id".to_string()]).is_err());
        assert_eq!(
            access_control("demo", &[SERVER_CERT_NAME.to_string()]),
            Err(AccessControlError::ReservedName(SERVER_CERT_NAME.into()))
        );
    }
}
