//! Three agent processes stream 500 keyframes each to a server process over zenoh on 127.0.0.1: every
//! keyframe is stored exactly once, in seq order per robot, with the content the agent generated, and
//! the server tracked each agent's liveliness.

use std::path::Path;
use std::time::Duration;

use af_agent::link::synthetic::World;
use af_common::protocol::{self, Envelope, Limits, Payload};
use af_server::ingest::stats;
use af_server::store::Store;
use af_tests::fleet_link::{AgentRun, FleetPki, TempDir, free_port, poll, start_agent, start_server};

const EXE: &str = env!("CARGO_BIN_EXE_af-fleet-node");
const ROBOTS: [&str; 3] = ["alpha", "bravo", "charlie"];
const KEYFRAMES: u64 = 500;
const FEATURES: usize = 600;

#[test]
fn three_agents_stream_500_keyframes_each_exactly_once_in_order() {
    let dir = TempDir::new("three-agents");
    let port = free_port();
    let store_path = dir.join("store.sqlite");
    let pki = FleetPki::make(dir.path(), "three", &ROBOTS);
    let server = start_server(Path::new(EXE), &pki, port, &store_path);

    let mut agents: Vec<_> = ROBOTS
        .iter()
        .map(|r| {
            let outbox = dir.join(&format!("outbox-{r}.sqlite"));
            start_agent(
                Path::new(EXE),
                &AgentRun {
                    robot: r,
                    pki: &pki,
                    port,
                    outbox: &outbox,
                    keyframes: KEYFRAMES,
                    features: FEATURES,
                    rate: 0.0,
                    drain_timeout_s: 60.0,
                },
            )
        })
        .collect();

    // While they stream, the server sees all three connected (liveliness, saved at its next commit).
    let connected = poll(Duration::from_secs(20), || {
        let store = Store::open_read_only(&store_path).ok()?;
        let robots = store.robots().ok()?;
        (robots.iter().filter(|r| r.connected).count() == 3).then_some(())
    });
    assert!(connected.is_some(), "the server did not see three connected agents");

    for a in &mut agents {
        let status = a.wait(Duration::from_secs(90));
        assert!(status.success(), "{} failed: {status}", a.name);
        let out = a.output();
        assert!(out.iter().any(|l| l.contains("outbox drained")), "{}: {out:?}", a.name);
    }
    // Liveliness tokens go with the agents' sessions.
    let gone = poll(Duration::from_secs(10), || {
        let robots = Store::open_read_only(&store_path).ok()?.robots().ok()?;
        robots.iter().all(|r| !r.connected).then_some(())
    });
    assert!(gone.is_some(), "the server still shows agents connected after they left");
    let status = server.terminate(Duration::from_secs(20));
    assert!(status.success(), "server exit: {status}");

    let store = Store::open_read_only(&store_path).unwrap();
    assert_eq!(store.keyframe_count(None).unwrap(), 3 * KEYFRAMES);
    let world = World::new(1);
    for r in ROBOTS {
        // Exactly once, in order: ingest order is seq order, without repeats or holes.
        let ids = store.keyframe_ids(r).unwrap();
        let expect: Vec<(u32, u64)> = (0..KEYFRAMES).map(|s| (0, s)).collect();
        assert_eq!(ids, expect, "robot {r}");
        let epochs = store.epochs(r).unwrap();
        assert_eq!(epochs.len(), 1);
        assert_eq!((epochs[0].next_seq, epochs[0].keyframes), (KEYFRAMES, KEYFRAMES));
        assert!(store.gaps(Some(r)).unwrap().is_empty());
        // The stored keyframes are the generated ones, as the wire quantises them.
        let mut generator = world.robot(r, FEATURES);
        for seq in [0, 1, 250, KEYFRAMES - 1] {
            let sent = Envelope {
                robot: r.into(),
                epoch: 0,
                seq,
                payload: Payload::Keyframe(generator.keyframe(seq).keyframe),
            };
            let expect = protocol::decode(&sent.encode(&Limits::default()).unwrap(), &Limits::default()).unwrap();
            let Payload::Keyframe(expect) = expect.payload else { unreachable!() };
            assert_eq!(store.keyframe(r, 0, seq).unwrap().unwrap().keyframe, expect, "robot {r} seq {seq}");
        }
        // The robot announced itself.
        let rec = store.robots().unwrap().into_iter().find(|x| x.robot == r).unwrap();
        assert_eq!(rec.hello.unwrap().robot_type, "spark");
        assert!(rec.pose.is_some(), "robot {r} pose stream");
    }
    // The counters agree with the store: every keyframe message is stored, a duplicate or out of order.
    let counters = store.counters().unwrap();
    let get = |robot: &str, name: &str| {
        counters.iter().find(|c| c.robot == robot && c.counter == name).map_or(0, |c| c.messages)
    };
    for r in ROBOTS {
        assert_eq!(get(r, stats::STORED), KEYFRAMES, "robot {r}");
        let received = get(r, "received:keyframe");
        assert_eq!(
            received,
            get(r, stats::STORED) + get(r, stats::DUPLICATE) + get(r, stats::OUT_OF_ORDER),
            "robot {r}"
        );
        assert!(
            counters.iter().all(|c| !(c.robot == r && c.counter.starts_with("rejected:"))),
            "robot {r}: {counters:?}"
        );
        let bytes = counters.iter().find(|c| c.robot == r && c.counter == stats::STORED).unwrap().bytes;
        assert!(bytes > KEYFRAMES * 20_000, "robot {r}: {bytes} bytes stored");
    }
}
