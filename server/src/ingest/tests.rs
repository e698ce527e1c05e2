use std::path::Path;

use super::*;

fn repo_file(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

#[test]
fn shipped_config_loads_and_builds_a_router_config() {
    let c: ServerConfig = af_common::config::load(repo_file("configs/server.toml")).unwrap();
    assert_eq!(c.fleet, "demo");
    // Secure by default, on loopback.
    assert_eq!(c.zenoh.listen, vec!["tls/127.0.0.1:7447".to_string()]);
    assert!(!c.zenoh.insecure);
    assert!(!c.zenoh.multicast_scouting);
    assert_eq!(c.limits, Limits::default());
    assert_eq!(c.ingest, IngestConfig::default());
    let z = zenoh_config(&c.zenoh, ZenohMode::Router).unwrap();
    let text = format!("{z}");
    assert!(text.contains("router"), "{text}");
    assert!(text.contains("certs/server.key"), "{text}");
}

#[test]
fn tls_router_needs_a_roster_and_builds_its_access_control() {
    let mut c: ServerConfig = af_common::config::load(repo_file("configs/server.toml")).unwrap();
    assert!(matches!(router_config(&c), Err(IngestError::Roster(_))));
    let dir = std::env::temp_dir().join(format!("af-roster-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("fleet.toml");
    let roster = "name = \"demo\"\n[[robot]]\nid = \"r1\"\ntype = \"t\"\nfootprint = { size = [0.5, 0.5, 0.5] }\n";
    std::fs::write(&file, roster).unwrap();
    c.api.fleet = Some(file.clone());
    // zenoh parses the generated section itself: a malformed one would fail here.
    let z = router_config(&c).unwrap();
    let text = format!("{z}");
    assert!(text.contains("af/demo/robot/r1/keyframe") && text.contains("\"r1\""), "{text}");
    // A roster of another fleet is refused, and so is a plain-TCP router without insecure = true.
    c.fleet = "other".into();
    assert!(matches!(router_config(&c), Err(IngestError::Roster(_))));
    c.zenoh.listen = vec!["tcp/127.0.0.1:7447".into()];
    assert_eq!(c.zenoh.check(ZenohMode::Router).unwrap_err().0, "zenoh.listen");
    c.zenoh.insecure = true;
    c.api.fleet = None;
    assert!(router_config(&c).is_ok(), "insecure: no access control, so no roster needed");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unknown_and_bad_keys_are_named() {
    let text = std::fs::read_to_string(repo_file("configs/server.toml")).unwrap();
    let bad = text.replace("batch_messages =", "batch_msgs =");
    let e = af_common::config::parse::<ServerConfig>(&bad, Path::new("s.toml")).unwrap_err().to_string();
    assert!(e.contains("batch_msgs"), "{e}");
    let bad = text.replace("listen = [\"tls/127.0.0.1:7447\"]", "listen = [\"quic/0.0.0.0:7447\"]");
    let e = af_common::config::parse::<ServerConfig>(&bad, Path::new("s.toml")).unwrap_err().to_string();
    assert!(e.contains("zenoh.listen"), "{e}");
    let bad = text.replace("listen = [\"tls/127.0.0.1:7447\"]", "listen = [\"tcp/127.0.0.1:7447\"]");
    let e = af_common::config::parse::<ServerConfig>(&bad, Path::new("s.toml")).unwrap_err().to_string();
    assert!(e.contains("zenoh.listen") && e.contains("insecure"), "{e}");
    let ok = bad.replace("insecure = false", "insecure = true");
    assert!(af_common::config::parse::<ServerConfig>(&ok, Path::new("s.toml")).is_ok());
    let bad = text.replace("fleet = \"demo\"", "fleet = \"de/mo\"");
    let e = af_common::config::parse::<ServerConfig>(&bad, Path::new("s.toml")).unwrap_err().to_string();
    assert!(e.contains("fleet"), "{e}");
}

#[test]
fn commit_signal_wakes_waiters() {
    let s = CommitSignal::default();
    assert_eq!(s.wait_after(0, Duration::from_millis(10)), 0);
    let s2 = s.clone();
    let t = std::thread::spawn(move || s2.wait_after(0, Duration::from_secs(10)));
    std::thread::sleep(Duration::from_millis(20));
    s.publish(5);
    assert_eq!(t.join().unwrap(), 5);
    s.publish(3);
    assert_eq!(s.latest(), 5, "ids only grow");
}

#[test]
fn token_file_is_read_trimmed_and_checked_like_the_token() {
    let dir = std::env::temp_dir().join(format!("af-token-file-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("api-token");
    std::fs::write(&file, "s3cret-token\n").unwrap();
    let text = std::fs::read_to_string(repo_file("configs/server.toml")).unwrap();
    let with_file = text.replace("# token_file = \"secrets/api-token\"", &format!("token_file = {:?}", file.display()));
    let mut c: ServerConfig = af_common::config::parse(&with_file, Path::new("s.toml")).unwrap();
    c.api.read_token_file().unwrap();
    assert_eq!((c.api.token.as_deref(), c.api.token_file.as_ref()), (Some("s3cret-token"), None));
    // Both at once is refused; so is a token file holding a space.
    let both = with_file.replace("# token = \"change-me\"", "token = \"change-me\"");
    let e = af_common::config::parse::<ServerConfig>(&both, Path::new("s.toml")).unwrap_err().to_string();
    assert!(e.contains("api.token_file"), "{e}");
    std::fs::write(&file, "two words\n").unwrap();
    let mut c: ServerConfig = af_common::config::parse(&with_file, Path::new("s.toml")).unwrap();
    c.api.read_token_file().unwrap();
    assert!(af_common::config::Validate::validate(&c).is_err(), "a token with a space");
    c.api.token_file = Some(dir.join("missing"));
    assert!(c.api.read_token_file().is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}
