//! Attacks on the fleet link that must fail, each graded from what the server stored, what its live view
//! shows and what the victims received, never from what the attacker's own session reports:
//! - a client without a certificate, with one from another CA, with an expired one of the fleet's CA:
//!   refused at the handshake (no router session, nothing stored);
//! - a certificate of the fleet CA whose robot is not in the roster (a robot removed from it): connects,
//!   but may do nothing;
//! - robot alpha's certificate publishing keyframes, a hello and a liveliness token as robot bravo: the
//!   server stores and shows nothing for bravo;
//! - alpha's certificate publishing an ack, a correction and a fleet state under the server's keys for
//!   robot charlie: neither charlie's agent nor a subscriber holding charlie's certificate ever gets them;
//! - alpha's certificate subscribing to the whole fleet or to charlie's keyframes: receives nothing.
//!
//! Positive controls in the same run show each denial is the access control's doing: alpha's and
//! charlie's own agents stream and are stored, alpha's raw session reaches the server on its own pose
//! key, and the subscriber with charlie's certificate does receive the server's real messages.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use af_agent::link::synthetic::World;
use af_agent::link::{Link, zenoh_config};
use af_common::keyexpr::{Channel, Key, robot_key};
use af_common::link::{TlsFiles, ZenohConfig, ZenohMode};
use af_common::protocol::{
    Ack, AckWatermark, Correction, Envelope, EpochCorrection, FleetState, Limits, Payload, RobotState,
};
use af_server::certs::{FleetCa, Validity};
use af_server::ingest::{Server, stats};
use af_server::store::Store;
use af_tests::fleet_link::{FleetPki, TempDir, endpoint, free_port, poll};
use nalgebra::Isometry3;
use zenoh::Wait;

const FLEET: &str = "secure";
const KEYFRAMES: u64 = 10;

fn encode(robot: &str, seq: u64, payload: Payload) -> Vec<u8> {
    Envelope { robot: robot.into(), epoch: 0, seq, payload }.encode(&Limits::default()).unwrap()
}

/// A raw zenoh client with `tls` (any of it may be missing) that trusts `ca`.
fn client_config(port: u16, ca: &Path, tls: &TlsFiles) -> zenoh::Config {
    let z = ZenohConfig { connect: vec![endpoint(port)], open_timeout_ms: 3000, ..Default::default() };
    let mut c = zenoh_config(&z, ZenohMode::Client).unwrap();
    let set = |c: &mut zenoh::Config, key: &str, path: &Option<std::path::PathBuf>| {
        if let Some(p) = path {
            c.insert_json5(key, &format!("{:?}", p.display().to_string())).unwrap();
        }
    };
    set(&mut c, "transport/link/tls/root_ca_certificate", &Some(ca.to_path_buf()));
    set(&mut c, "transport/link/tls/connect_certificate", &tls.certificate);
    set(&mut c, "transport/link/tls/connect_private_key", &tls.private_key);
    // Without a certificate of its own the client offers none, so that refusing it is the server's doing.
    c.insert_json5("transport/link/tls/enable_mtls", &tls.certificate.is_some().to_string()).unwrap();
    c
}

/// Opens a session; `Some` only if it also reached the router.
fn open(config: zenoh::Config) -> Option<zenoh::Session> {
    let session = zenoh::open(config).wait().ok()?;
    let connected = poll(Duration::from_secs(3), || session.info().routers_zid().wait().next().map(|_| ())).is_some();
    if connected {
        Some(session)
    } else {
        let _ = session.close().wait();
        None
    }
}

/// Whether `session` knows a subscriber matching `key`, i.e. whether a put on it leaves the session for
/// the router (zenoh drops it in the session otherwise), so that a refusal is the router's.
fn sends(session: &zenoh::Session, key: &str) -> bool {
    let Ok(p) = session.declare_publisher(key.to_string()).wait() else { return false };
    poll(Duration::from_secs(10), || p.matching_status().wait().ok()?.matching().then_some(())).is_some()
}

fn stored(store: &Path, robot: &str) -> u64 {
    Store::open_read_only(store).and_then(|s| s.keyframe_count(Some(robot))).unwrap_or(0)
}

#[test]
fn attacks_on_the_tls_link_fail() {
    let dir = TempDir::new("tls-attacks");
    let port = free_port();
    let store = dir.join("store.sqlite");
    let pki = FleetPki::make(dir.path(), FLEET, &["alpha", "bravo", "charlie"]);
    let mut sc = pki.server_config(port, &store);
    sc.ingest.republish_interval_ms = 300;
    let server = Server::start(&sc).unwrap();
    let ca = pki.dir.join("ca.crt");
    let world = World::new(21);

    // The legitimate agents alpha and charlie stream over TLS and are stored.
    let start = |robot: &str| {
        let c = pki.agent_config(robot, port, &dir.join(&format!("outbox-{robot}.sqlite")));
        Link::start(c, world.robot(robot, 200).hello()).unwrap()
    };
    let alpha = start("alpha");
    let charlie = start("charlie");
    let mut ra = world.robot("alpha", 200);
    let mut rc = world.robot("charlie", 200);
    for seq in 0..KEYFRAMES {
        alpha.send_keyframe(0, seq, &ra.keyframe(seq).keyframe).unwrap();
        charlie.send_keyframe(0, seq, &rc.keyframe(seq).keyframe).unwrap();
    }
    assert!(alpha.wait_drained(Duration::from_secs(30)), "alpha over TLS: {:?}", alpha.status());
    assert!(charlie.wait_drained(Duration::from_secs(30)), "charlie over TLS: {:?}", charlie.status());
    assert_eq!((stored(&store, "alpha"), stored(&store, "charlie")), (KEYFRAMES, KEYFRAMES));

    // --- Refused at the handshake ---
    let mut bravo = world.robot("bravo", 200);
    let bravo_kf = encode("bravo", 0, Payload::Keyframe(bravo.keyframe(0).keyframe));
    let bravo_key = robot_key(FLEET, "bravo", Channel::Keyframe).unwrap();
    // No certificate at all.
    let none = TlsFiles { ca_certificate: Some(ca.clone()), certificate: None, private_key: None };
    assert!(open(client_config(port, &ca, &none)).is_none(), "a client without a certificate got a session");
    // bravo's id in a certificate of another CA (trusting the real CA, so only the server can refuse it).
    let foreign = FleetPki::make(&dir.join("foreign"), FLEET, &["bravo"]);
    assert!(
        open(client_config(port, &ca, &foreign.robot_tls("bravo"))).is_none(),
        "a certificate from another CA got a session"
    );
    // bravo's id in a certificate of the fleet's CA that expired yesterday.
    let expired_dir = dir.join("expired");
    std::fs::create_dir_all(&expired_dir).unwrap();
    let (fleet_ca, created) = FleetCa::load_or_create(&pki.dir, FLEET, Validity::days(1)).unwrap();
    assert!(!created, "the fleet CA is reused");
    let expired = TlsFiles::for_robot(&expired_dir, "bravo");
    fleet_ca.issue(&expired, "bravo", &[], false, Validity { from_days: -30, until_days: -1 }).unwrap();
    assert!(open(client_config(port, &ca, &expired)).is_none(), "an expired certificate got a session");
    // The same CA's certificate, valid, for a robot not (or no longer) in the roster: connects, may do
    // nothing.
    let removed = TlsFiles::for_robot(&expired_dir, "delta");
    fleet_ca.issue(&removed, "delta", &[], false, Validity::days(30)).unwrap();
    let delta = open(client_config(port, &ca, &removed)).expect("a valid certificate of the fleet CA connects");
    let mut d = world.robot("delta", 200);
    delta
        .put(
            robot_key(FLEET, "delta", Channel::Keyframe).unwrap(),
            encode("delta", 0, Payload::Keyframe(d.keyframe(0).keyframe)),
        )
        .wait()
        .unwrap();
    delta
        .put(robot_key(FLEET, "delta", Channel::Hello).unwrap(), encode("delta", 0, Payload::Hello(d.hello())))
        .wait()
        .unwrap();
    delta.put(&bravo_key, bravo_kf.clone()).wait().unwrap();

    // --- alpha's certificate, valid and in the roster, used against others ---
    let mallory = open(client_config(port, &ca, &pki.robot_tls("alpha"))).expect("alpha's certificate connects");
    // Eavesdropping, from a session of its own (a session delivers its own publications to its own
    // subscribers without the router): the whole fleet, and charlie's keyframes.
    let snoop = open(client_config(port, &ca, &pki.robot_tls("alpha"))).expect("alpha's certificate connects");
    let overheard: Arc<Mutex<Vec<String>>> = Arc::default();
    let mut eavesdroppers = Vec::new();
    for ke in [format!("af/{FLEET}/**"), robot_key(FLEET, "charlie", Channel::Keyframe).unwrap()] {
        let o = overheard.clone();
        eavesdroppers.push(
            snoop
                .declare_subscriber(ke)
                .callback(move |s| o.lock().unwrap().push(s.key_expr().to_string()))
                .wait()
                .unwrap(),
        );
    }
    // A subscriber with charlie's own certificate: what charlie's side of the link receives.
    let victim = open(client_config(port, &ca, &pki.robot_tls("charlie"))).expect("charlie's certificate connects");
    let received: Arc<Mutex<Vec<(String, Vec<u8>)>>> = Arc::default();
    let mut victim_subs = Vec::new();
    let server_keys = [
        robot_key(FLEET, "charlie", Channel::Ack).unwrap(),
        robot_key(FLEET, "charlie", Channel::Correction).unwrap(),
        Key::fleet_state(FLEET).unwrap().to_string(),
    ];
    for ke in &server_keys {
        let r = received.clone();
        victim_subs.push(
            victim
                .declare_subscriber(ke.clone())
                .callback(move |s| r.lock().unwrap().push((s.key_expr().to_string(), s.payload().to_bytes().to_vec())))
                .wait()
                .unwrap(),
        );
    }
    std::thread::sleep(Duration::from_millis(500));

    // Every attack below leaves the attacker's session: the router is what must refuse it.
    for key in [bravo_key.clone(), robot_key(FLEET, "bravo", Channel::Hello).unwrap()].iter().chain(&server_keys) {
        assert!(sends(&mallory, key), "alpha's session would not even send on {key}");
    }
    // Impersonation: keyframes, a hello and a liveliness token as bravo.
    let _bravo_token = mallory.liveliness().declare_token(robot_key(FLEET, "bravo", Channel::Alive).unwrap()).wait();
    mallory
        .put(robot_key(FLEET, "bravo", Channel::Hello).unwrap(), encode("bravo", 0, Payload::Hello(bravo.hello())))
        .wait()
        .unwrap();
    for seq in 0..3 {
        mallory.put(&bravo_key, encode("bravo", seq, Payload::Keyframe(bravo.keyframe(seq).keyframe))).wait().unwrap();
    }
    // Forgeries under the server's keys: an ack far ahead, a correction and a fleet state at the highest
    // graph version (which could never be replaced) with a huge robot "ghost".
    let forged_ack =
        encode("charlie", 0, Payload::Ack(Ack { watermarks: vec![AckWatermark { epoch: 0, next_seq: 1_000_000 }] }));
    let forged_correction = encode(
        "charlie",
        0,
        Payload::Correction(Correction {
            graph_version: u64::MAX,
            epochs: vec![EpochCorrection { epoch: 0, t_world_odom: Isometry3::translation(1000.0, 0.0, 0.0) }],
        }),
    );
    let forged_fleet = encode(
        FLEET,
        0,
        Payload::FleetState(FleetState {
            graph_version: u64::MAX,
            robots: vec![RobotState {
                robot: "ghost".into(),
                epoch: 0,
                stamp: 1.0,
                t_world_base: Some(Isometry3::identity()),
                footprint: af_common::config::Footprint { size: [1000.0, 1000.0, 1000.0], center: None },
                connected: true,
            }],
        }),
    );
    let forgeries = [forged_ack.clone(), forged_correction.clone(), forged_fleet.clone()];
    for _ in 0..5 {
        for (ke, bytes) in server_keys.iter().zip(&forgeries) {
            mallory.put(ke, bytes.clone()).wait().unwrap();
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // Control: alpha's own pose key does reach the server from this very session.
    mallory
        .put(robot_key(FLEET, "alpha", Channel::Pose).unwrap(), encode("alpha", 777, Payload::Pose(ra.pose(777))))
        .wait()
        .unwrap();
    let pose_seen = poll(Duration::from_secs(10), || {
        server.fleet_view().robots.get("alpha")?.pose.as_ref().filter(|p| p.1 == 777).map(|_| ())
    });
    assert!(pose_seen.is_some(), "control: alpha's raw session must reach the server on its own keys");

    // charlie streams more while the attacker listens; the server's acks and fleet state reach the victim.
    for seq in KEYFRAMES..2 * KEYFRAMES {
        charlie.send_keyframe(0, seq, &rc.keyframe(seq).keyframe).unwrap();
    }
    assert!(charlie.wait_drained(Duration::from_secs(30)), "charlie: {:?}", charlie.status());
    let real_server_traffic = poll(Duration::from_secs(10), || {
        let r = received.lock().unwrap();
        let ack = r.iter().any(|(k, _)| *k == server_keys[0]);
        let fleet = r.iter().any(|(k, _)| *k == server_keys[2]);
        (ack && fleet).then_some(())
    });
    assert!(real_server_traffic.is_some(), "control: charlie's certificate receives the server's acks and fleet state");
    std::thread::sleep(Duration::from_millis(1000));

    // --- Ground truth ---
    // Nothing of bravo, delta stored, counted or shown; the server never even received them.
    let s = server.stats();
    for robot in ["bravo", "delta"] {
        assert_eq!(stored(&store, robot), 0, "{robot}'s keyframes were stored");
        assert!(s.robot(robot).is_empty(), "{robot} reached the ingest: {:?}", s.robot(robot));
        assert!(!server.fleet_view().robots.contains_key(robot), "{robot} shows in the fleet view");
    }
    assert_eq!(s.get(stats::UNKNOWN_ROBOT, stats::RECEIVED).messages, 0);
    // The victim never received a forgery; charlie's agent kept the server's truth.
    let r = received.lock().unwrap().clone();
    for (k, bytes) in &r {
        assert!(!forgeries.contains(bytes), "charlie received a forged message on {k}");
    }
    assert_eq!(charlie.correction(), None, "charlie took a forged correction");
    let fs = charlie.fleet_state().expect("charlie has the server's fleet state");
    assert!(fs.graph_version < u64::MAX && fs.robots.iter().all(|r| r.robot != "ghost"), "forged fleet state: {fs:?}");
    let status = charlie.status();
    assert_eq!(stored(&store, "charlie"), 2 * KEYFRAMES);
    assert_eq!(
        (status.pending.keyframes, status.acknowledged),
        (0, 2 * KEYFRAMES),
        "charlie's outbox follows the real acks only"
    );
    // The eavesdropper heard nothing at all.
    assert!(overheard.lock().unwrap().is_empty(), "alpha's certificate overheard {:?}", overheard.lock().unwrap());

    drop(eavesdroppers);
    drop(victim_subs);
    for s in [mallory, snoop, victim, delta] {
        let _ = s.close().wait();
    }
    alpha.close();
    charlie.close();
    server.shutdown().unwrap();
}
