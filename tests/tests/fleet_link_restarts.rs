//! Processes killed mid-stream (SIGKILL, no clean shutdown) and restarted: first the server, then an
//! agent. Nothing acknowledged is lost, nothing is stored twice, and every robot's keyframes end up
//! complete and in order; the counters saved with the keyframes agree with them across the crash.

use std::path::Path;
use std::time::Duration;

use af_server::ingest::stats;
use af_server::store::Store;
use af_tests::fleet_link::{AgentRun, FleetPki, Proc, TempDir, free_port, poll, start_agent, start_server};

const EXE: &str = env!("CARGO_BIN_EXE_af-fleet-node");
const KEYFRAMES: u64 = 500;

fn count(store: &Path, robot: &str) -> u64 {
    Store::open_read_only(store).and_then(|s| s.keyframe_count(Some(robot))).unwrap_or(0)
}

fn agent(dir: &TempDir, pki: &FleetPki, robot: &str, port: u16) -> Proc {
    let outbox = dir.join(&format!("outbox-{robot}.sqlite"));
    start_agent(
        Path::new(EXE),
        &AgentRun {
            robot,
            pki,
            port,
            outbox: &outbox,
            keyframes: KEYFRAMES,
            features: 500,
            rate: 100.0,
            drain_timeout_s: 60.0,
        },
    )
}

#[test]
fn server_and_agent_killed_mid_stream_lose_and_duplicate_nothing() {
    let dir = TempDir::new("restarts");
    let port = free_port();
    let store = dir.join("store.sqlite");
    let pki = FleetPki::make(dir.path(), "restarts", &["kilo", "lima"]);
    let server = start_server(Path::new(EXE), &pki, port, &store);
    let mut a = agent(&dir, &pki, "kilo", port);
    let b = agent(&dir, &pki, "lima", port);

    // Kill the server while both stream (about a fifth in), keep it down for a while, restart it on the
    // same port and store.
    assert!(poll(Duration::from_secs(30), || (count(&store, "kilo") >= 100).then_some(())).is_some());
    server.kill();
    let at_kill = (count(&store, "kilo"), count(&store, "lima"));
    std::thread::sleep(Duration::from_millis(1500));
    let server = start_server(Path::new(EXE), &pki, port, &store);
    let after_restart = (count(&store, "kilo"), count(&store, "lima"));
    // Nothing committed before the kill is lost. (Agents resend as soon as the link is back, so the
    // restarted server may already have stored more by the time it says it is ready.)
    assert!(
        after_restart.0 >= at_kill.0 && after_restart.1 >= at_kill.1,
        "the store lost committed keyframes: {at_kill:?} at the kill, {after_restart:?} after the restart"
    );
    assert!(at_kill.0 < KEYFRAMES && at_kill.1 < KEYFRAMES, "the kill came mid-stream: {at_kill:?}");

    // Then kill one agent mid-stream and restart it on the same outbox: it resends what was not
    // acknowledged and carries on after the last keyframe it had queued.
    assert!(poll(Duration::from_secs(30), || (count(&store, "lima") >= at_kill.1 + 50).then_some(())).is_some());
    b.kill();
    let mut b = agent(&dir, &pki, "lima", port);

    for p in [&mut a, &mut b] {
        let status = p.wait(Duration::from_secs(90));
        assert!(status.success(), "{} failed: {status}", p.name);
    }
    let out = b.output();
    assert!(out.iter().any(|l| l.contains("resumes at seq")), "{out:?}");
    let status = server.terminate(Duration::from_secs(20));
    assert!(status.success(), "server exit: {status}");

    let s = Store::open_read_only(&store).unwrap();
    let counters = s.counters().unwrap();
    let get = |robot: &str, name: &str| {
        counters.iter().find(|c| c.robot == robot && c.counter == name).map_or(0, |c| c.messages)
    };
    for r in ["kilo", "lima"] {
        let ids = s.keyframe_ids(r).unwrap();
        let expect: Vec<(u32, u64)> = (0..KEYFRAMES).map(|q| (0, q)).collect();
        assert_eq!(ids, expect, "robot {r}: all keyframes, once each, in order");
        assert!(s.gaps(Some(r)).unwrap().is_empty());
        // Saved in the same transactions as the keyframes, the counter survived the kill exactly.
        assert_eq!(get(r, stats::STORED), KEYFRAMES, "robot {r}");
        assert!(counters.iter().all(|c| !(c.robot == r && c.counter.starts_with("rejected:"))), "{counters:?}");
    }
}
