//! One agent's link is cut for 10 s (a TCP proxy between it and the server closes its connection and
//! refuses new ones) while another agent keeps streaming directly. The cut agent keeps queueing into its
//! outbox, the server sees it disconnect and reconnect, and once the link is back its outbox drains:
//! nothing is lost, nothing is stored twice, the other agent never noticed.

use std::path::Path;
use std::time::{Duration, Instant};

use af_server::store::Store;
use af_tests::fleet_link::{AgentRun, FleetPki, Proxy, TempDir, free_port, poll, start_agent, start_server};

const EXE: &str = env!("CARGO_BIN_EXE_af-fleet-node");
const KEYFRAMES: u64 = 300;

#[test]
fn link_cut_for_10_s_then_the_outbox_drains() {
    let dir = TempDir::new("cut");
    let port = free_port();
    let store = dir.join("store.sqlite");
    let pki = FleetPki::make(dir.path(), "cut", &["mike", "november"]);
    let server = start_server(Path::new(EXE), &pki, port, &store);
    let proxy = Proxy::start(port);
    let count = |robot: &str| Store::open_read_only(&store).and_then(|s| s.keyframe_count(Some(robot))).unwrap_or(0);
    let connected = |robot: &str| {
        Store::open_read_only(&store)
            .and_then(|s| s.robots())
            .ok()
            .and_then(|rs| rs.into_iter().find(|r| r.robot == robot))
            .map(|r| r.connected)
    };

    let run = |robot: &'static str, port: u16, outbox: &Path| {
        start_agent(
            Path::new(EXE),
            &AgentRun {
                robot,
                pki: &pki,
                port,
                outbox,
                keyframes: KEYFRAMES,
                features: 500,
                rate: 20.0,
                drain_timeout_s: 60.0,
            },
        )
    };
    let (cut_outbox, direct_outbox) = (dir.join("outbox-cut.sqlite"), dir.join("outbox-direct.sqlite"));
    let mut cut_agent = run("mike", proxy.port, &cut_outbox);
    let mut direct = run("november", port, &direct_outbox);

    assert!(poll(Duration::from_secs(20), || (count("mike") >= 20).then_some(())).is_some(), "mike streams");
    assert_eq!(connected("mike"), Some(true));
    proxy.cut();
    let cut_at = Instant::now();
    // The server notices the agent is gone (its liveliness token disappears with the session).
    assert!(
        poll(Duration::from_secs(8), || (connected("mike") == Some(false)).then_some(())).is_some(),
        "the server still thinks the cut agent is connected"
    );
    // Whatever was in flight settles; from then on nothing of the cut agent arrives.
    std::thread::sleep(Duration::from_millis(500));
    let (mike_cut, november_cut) = (count("mike"), count("november"));
    std::thread::sleep(Duration::from_secs(10).saturating_sub(cut_at.elapsed()));
    let (mike_later, november_later) = (count("mike"), count("november"));
    assert_eq!(mike_cut, mike_later, "nothing gets through a cut link");
    assert!(
        november_later >= november_cut + 100,
        "the direct agent kept streaming: {november_cut} -> {november_later}"
    );
    assert!(mike_later < KEYFRAMES / 2, "the cut came early in the stream: {mike_later}");
    proxy.restore();

    assert!(
        poll(Duration::from_secs(10), || (connected("mike") == Some(true)).then_some(())).is_some(),
        "the cut agent did not reconnect"
    );
    for a in [&mut cut_agent, &mut direct] {
        let status = a.wait(Duration::from_secs(60));
        assert!(status.success(), "{} failed: {status}", a.name);
        let out = a.output();
        assert!(out.iter().any(|l| l.contains("outbox drained")), "{out:?}");
    }
    let status = server.terminate(Duration::from_secs(20));
    assert!(status.success(), "server exit: {status}");

    let s = Store::open_read_only(&store).unwrap();
    for r in ["mike", "november"] {
        let expect: Vec<(u32, u64)> = (0..KEYFRAMES).map(|q| (0, q)).collect();
        assert_eq!(s.keyframe_ids(r).unwrap(), expect, "robot {r}");
    }
}
