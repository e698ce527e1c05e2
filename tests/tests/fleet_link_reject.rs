//! Bad messages on the fleet link — malformed, truncated, oversized, wrong version, wrong robot, wrong
//! kind, bad keys, out-of-sequence and conflicting resends — are rejected and counted by reason, while
//! the server keeps storing a well-behaved agent's stream and the bad robot's valid keyframes.
//!
//! These are the checks behind the access control: the raw client holds the server's certificate, the
//! one identity the router lets publish anywhere under the fleet prefix, so that every message reaches
//! the ingest code as it would from a peer the access control trusts.

use std::time::Duration;

use af_agent::link::synthetic::World;
use af_agent::link::{AgentConfig, Link};
use af_common::keyexpr::{Channel, robot_key};
use af_common::link::{ZenohConfig, ZenohMode};
use af_common::protocol::{self, Envelope, Limits, Payload, Pose};
use af_server::ingest::{Server, ServerConfig, stats, zenoh_config};
use af_server::store::Store;
use af_tests::fleet_link::FleetPki;
use af_tests::fleet_link::{TempDir, endpoint, free_port, poll};
use zenoh::Wait;

const FLEET: &str = "reject";

fn server_config(dir: &TempDir, pki: &FleetPki, port: u16) -> ServerConfig {
    let mut c = pki.server_config(port, &dir.join("store.sqlite"));
    // Small enough that a 2000-feature keyframe (78 kB) is oversized.
    c.limits.max_message_bytes = 64 * 1024;
    c
}

fn encode(robot: &str, epoch: u32, seq: u64, payload: Payload) -> Vec<u8> {
    Envelope { robot: robot.into(), epoch, seq, payload }.encode(&Limits::default()).unwrap()
}

#[test]
fn bad_messages_are_rejected_and_counted_while_the_server_serves_the_others() {
    let dir = TempDir::new("reject");
    let port = free_port();
    let pki = FleetPki::make(dir.path(), FLEET, &["good", "bad", "poser"]);
    let server = Server::start(&server_config(&dir, &pki, port)).unwrap();

    // A well-behaved agent streams throughout.
    let world = World::new(3);
    let mut good = world.robot("good", 400);
    let agent_config: AgentConfig = pki.agent_config("good", port, &dir.join("outbox-good.sqlite"));
    let link = Link::start(agent_config, good.hello()).unwrap();
    for seq in 0..20 {
        link.send_keyframe(0, seq, &good.keyframe(seq).keyframe).unwrap();
    }

    // A raw zenoh client sends what a broken or hostile agent could.
    let raw_cfg = ZenohConfig { connect: vec![endpoint(port)], tls: pki.server_tls(), ..Default::default() };
    let raw = zenoh::open(zenoh_config(&raw_cfg, ZenohMode::Client).unwrap()).wait().unwrap();
    assert!(poll(Duration::from_secs(10), || raw.info().routers_zid().wait().next().map(|_| ())).is_some());
    let key = robot_key(FLEET, "bad", Channel::Keyframe).unwrap();
    // A session sends a publication only once it knows a matching subscriber: wait for the server's.
    for k in [key.clone(), robot_key(FLEET, "poser", Channel::Pose).unwrap()] {
        let probe = raw.declare_publisher(k).wait().unwrap();
        let known = poll(Duration::from_secs(10), || probe.matching_status().wait().ok()?.matching().then_some(()));
        assert!(known.is_some(), "the raw client never learned the server's subscriptions");
    }
    let mut bad = world.robot("bad", 400);
    let valid = |seq: u64, bad: &mut af_agent::link::synthetic::SyntheticRobot<'_>| {
        encode("bad", 0, seq, Payload::Keyframe(bad.keyframe(seq).keyframe))
    };
    let kf0 = valid(0, &mut bad);
    let header = protocol::decode_header(&kf0, &Limits::default()).unwrap();
    let payload_at = kf0.len() - header.payload_len();

    let mut sent: Vec<(&str, Vec<u8>)> = Vec::new();
    // Garbage, and a message of another protocol.
    sent.push(("bad_magic", b"GET / HTTP/1.1\r\n\r\n".to_vec()));
    // Truncated: the first half of a valid keyframe.
    sent.push(("truncated", kf0[..kf0.len() / 2].to_vec()));
    // Malformed: the odometry option tag (after the stamp and the pose, 64 bytes into the payload) is
    // neither 0 nor 1.
    let mut m = kf0.clone();
    m[payload_at + 64] = 7;
    sent.push(("malformed", m));
    // A byte after the payload.
    let mut m = kf0.clone();
    m.push(0);
    sent.push(("trailing_bytes", m));
    // Wrong version: the varint right after the magic.
    let mut m = kf0.clone();
    m[4] = 9;
    sent.push(("unsupported_version", m));
    // Oversized for this server: 2000 features.
    let big = world.robot("bad", 2000).keyframe(0).keyframe;
    sent.push(("oversized", encode("bad", 0, 0, Payload::Keyframe(big))));
    // Wrong robot: robot "good"'s keyframe published under "bad"'s key.
    sent.push(("robot_mismatch", encode("good", 0, 100, Payload::Keyframe(good.keyframe(100).keyframe))));
    // Wrong kind: a pose on the keyframe channel.
    let pose = Pose { stamp: 1.0, t_odom_cam: nalgebra::Isometry3::identity() };
    sent.push(("kind_mismatch", encode("bad", 0, 0, Payload::Pose(pose))));
    for (_, bytes) in &sent {
        raw.put(&key, bytes.clone()).wait().unwrap();
    }
    // A key naming no valid robot, and garbage on the pose channel.
    raw.put(format!("af/{FLEET}/robot/bad.robot/keyframe"), kf0.clone()).wait().unwrap();
    raw.put(robot_key(FLEET, "poser", Channel::Pose).unwrap(), vec![1, 2, 3]).wait().unwrap();

    // Sequencing: seq 2 before 0 and 1 is out of order; then 0, 1 are stored; a different message as seq 1
    // is a conflict; an exact resend is a duplicate; a keyframe whose stamp does not advance is refused.
    let kf1 = valid(1, &mut bad);
    let kf2 = valid(2, &mut bad);
    let mut kf1_other = bad.keyframe(1).keyframe;
    kf1_other.masked_fraction = 0.9;
    let kf1_other = encode("bad", 0, 1, Payload::Keyframe(kf1_other));
    let mut kf3_stale = bad.keyframe(3).keyframe;
    kf3_stale.stamp = bad.stamp(2);
    let kf3_stale = encode("bad", 0, 3, Payload::Keyframe(kf3_stale));
    for bytes in [&kf2, &kf0, &kf1, &kf1_other, &kf1, &kf2, &kf3_stale, &kf2] {
        raw.put(&key, bytes.clone()).wait().unwrap();
    }
    // A new epoch below the robot's latest is refused once a later one exists.
    let first_of_epoch = |seq: u64, bad: &mut af_agent::link::synthetic::SyntheticRobot<'_>| {
        let mut k = bad.keyframe(seq).keyframe;
        k.odometry = None;
        k
    };
    raw.put(&key, encode("bad", 5, 0, Payload::Keyframe(first_of_epoch(10, &mut bad)))).wait().unwrap();
    raw.put(&key, encode("bad", 4, 0, Payload::Keyframe(first_of_epoch(11, &mut bad)))).wait().unwrap();

    // The good agent carries on.
    for seq in 20..40 {
        link.send_keyframe(0, seq, &good.keyframe(seq).keyframe).unwrap();
    }
    assert!(link.wait_drained(Duration::from_secs(30)), "the good agent's outbox did not drain: {:?}", link.status());

    let expected_rejections = [
        "bad_magic",
        "truncated",
        "malformed",
        "trailing_bytes",
        "unsupported_version",
        "oversized",
        "robot_mismatch",
        "kind_mismatch",
        "conflict",
        "stamp_regressed",
        "epoch_regressed",
    ];
    let settled = poll(Duration::from_secs(15), || {
        let s = server.stats();
        let all = expected_rejections.iter().all(|r| s.get("bad", &stats::rejected(r)).messages == 1);
        (all && s.get("bad", stats::STORED).messages == 4).then_some(s)
    });
    let s = settled.unwrap_or_else(|| panic!("counters did not settle: {:?}", server.stats().records()));
    // Each bad message is counted once, under its reason, and nothing else is rejected.
    assert_eq!(s.rejected_total("bad").messages, expected_rejections.len() as u64, "{:?}", s.robot("bad"));
    assert_eq!(s.get("bad", stats::OUT_OF_ORDER).messages, 1);
    assert_eq!(s.get("bad", stats::DUPLICATE).messages, 2, "kf1 resent, kf2 resent after being stored");
    assert_eq!(s.get(stats::UNKNOWN_ROBOT, &stats::rejected("bad_key")).messages, 1);
    assert_eq!(s.get(stats::UNKNOWN_ROBOT, stats::RECEIVED).bytes, kf0.len() as u64);
    // Poses are checked as carefully (on zenoh's thread, not the ingest thread).
    let pose_rejected = poll(Duration::from_secs(5), || {
        let s = server.stats();
        (s.get("poser", "rejected:truncated").messages == 1 && s.get("poser", "received:pose").messages == 1)
            .then_some(())
    });
    assert!(pose_rejected.is_some(), "the garbage pose was not counted: {:?}", server.stats().robot("poser"));
    // Bytes are counted too.
    assert_eq!(s.get("bad", stats::rejected("oversized").as_str()).bytes, sent[5].1.len() as u64);
    let good_stats = s.robot("good");
    assert_eq!(good_stats.get(stats::STORED).map(|c| c.messages), Some(40), "{good_stats:?}");
    assert_eq!(s.rejected_total("good").messages, 0);

    link.close();
    let _ = raw.close().wait();
    server.shutdown().unwrap();
    let store = Store::open_read_only(dir.join("store.sqlite")).unwrap();
    assert_eq!(store.keyframe_ids("bad").unwrap(), vec![(0, 0), (0, 1), (0, 2), (5, 0)]);
    assert_eq!(store.keyframe_ids("good").unwrap(), (0..40).map(|q| (0, q)).collect::<Vec<_>>());
    // The stored seq 1 is the first one received, not the conflicting resend.
    assert_eq!(
        store.keyframe("bad", 0, 1).unwrap().unwrap().keyframe.masked_fraction,
        bad.keyframe(1).keyframe.masked_fraction
    );
    // Counters were saved with the batches.
    let saved = store.counters().unwrap();
    let saved_conflicts =
        saved.iter().find(|c| c.robot == "bad" && c.counter == "rejected:conflict").map(|c| c.messages);
    assert_eq!(saved_conflicts, Some(1));
}
