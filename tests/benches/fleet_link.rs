//! Fleet-link figures (run with `cargo bench -p af-tests --bench fleet_link`):
//! - bytes per keyframe at 1000 features (target at most 40 kB), against a plain f32 layout;
//! - sustained ingest in keyframes per second from 20 simulated agents (target at least 200/s): 20
//!   agent links (their own zenoh client sessions and durable outboxes) stream into one server (router
//!   session, SQLite store with an fsync per commit) in this process, all on this machine's cores.
//!   Baseline in the same run: the store alone, fed the same messages without zenoh or outboxes, so the
//!   ratio shows what the link costs on top of validation and storage.
//! - the same end to end twice, over plain TCP (`insecure`) and over mutual TLS with the access control
//!   (the shipped default), each with a fresh store, and the time for all agents' sessions to connect.
//!
//! Options (environment): AF_BENCH_AGENTS (20), AF_BENCH_KEYFRAMES per agent (150), AF_BENCH_FEATURES (1000).

use std::time::{Duration, Instant};

use af_agent::link::synthetic::World;
use af_agent::link::{AgentConfig, Link};
use af_common::protocol::{self, Envelope, Keyframe, Limits, Payload};
use af_server::ingest::Server;
use af_server::store::{NewKeyframe, Store};
use af_tests::fleet_link::{FleetPki, TempDir, free_port, plain_endpoint};

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

fn main() {
    // `cargo bench` passes `--bench`; this harness has no options of its own.
    let agents = env_or("AF_BENCH_AGENTS", 20);
    let per_agent = env_or("AF_BENCH_KEYFRAMES", 150) as u64;
    let features = env_or("AF_BENCH_FEATURES", 1000);
    let world = World::new(11);
    let limits = Limits::default();

    // --- Bytes per keyframe ---
    let mut r = world.robot("sizer", 1000);
    let sizes: Vec<usize> = (0..20)
        .map(|seq| {
            let kf = r.keyframe(seq).keyframe;
            Envelope { robot: "sizer".into(), epoch: 0, seq, payload: Payload::Keyframe(kf) }
                .encode(&limits)
                .unwrap()
                .len()
        })
        .collect();
    let mean = sizes.iter().sum::<usize>() as f64 / sizes.len() as f64;
    let max = *sizes.iter().max().unwrap();
    // A plain layout: descriptor, keypoint x, y, angle as f32, octave, 3D point as 3 f32 = 57 bytes.
    let plain = 1000.0 * 57.0 + (mean - 1000.0 * protocol::FEATURE_WIRE_BYTES as f64);
    println!("keyframe size at 1000 features: mean {mean:.0} B, max {max} B (target <= 40000 B)");
    println!("  plain f32 layout would be {plain:.0} B; wire/plain = {:.3}", mean / plain);

    // Pre-generate every agent's keyframes so the timed part is the link, not the generator.
    let names: Vec<String> = (0..agents).map(|i| format!("bench{i:02}")).collect();
    let streams: Vec<Vec<Keyframe>> = names
        .iter()
        .map(|n| {
            let mut r = world.robot(n, features);
            (0..per_agent).map(|s| r.keyframe(s).keyframe).collect()
        })
        .collect();
    let total = agents as u64 * per_agent;

    // --- Baseline: the store alone (decode, validate, insert in batches of 256, fsync per commit) ---
    let dir = TempDir::new("bench-link");
    let messages: Vec<(String, u64, Vec<u8>)> = (0..per_agent)
        .flat_map(|seq| names.iter().zip(&streams).map(move |(n, s)| (n.clone(), seq, s[seq as usize].clone())))
        .map(|(n, seq, kf)| {
            let bytes =
                Envelope { robot: n.clone(), epoch: 0, seq, payload: Payload::Keyframe(kf) }.encode(&limits).unwrap();
            (n, seq, bytes)
        })
        .collect();
    let mut store = Store::open(dir.join("baseline.sqlite"), af_common::link::Durability::Full).unwrap();
    let t = Instant::now();
    for chunk in messages.chunks(256) {
        let mut b = store.batch().unwrap();
        for (robot, seq, bytes) in chunk {
            let env = protocol::decode(bytes, &limits).unwrap();
            let Payload::Keyframe(kf) = &env.payload else { unreachable!() };
            b.insert_keyframe(&NewKeyframe {
                robot,
                epoch: 0,
                seq: *seq,
                keyframe: kf,
                message: bytes,
                received_ms: 0,
            })
            .unwrap();
        }
        b.commit().unwrap();
    }
    let baseline = total as f64 / t.elapsed().as_secs_f64();
    println!("store alone: {total} keyframes at {baseline:.0} keyframes/s");

    let names_ref: Vec<&str> = names.iter().map(String::as_str).collect();
    let pki = FleetPki::make(&dir.join("pki"), "bench", &names_ref);
    let mut rates = Vec::new();
    for tls in [false, true] {
        let store = dir.join(if tls { "server-tls.sqlite" } else { "server-tcp.sqlite" });
        let rate = end_to_end(&pki, &names, &streams, &world, features, &store, tls);
        rates.push(rate);
        println!("  end to end / store alone = {:.3}", rate / baseline);
    }
    println!("TLS / plain TCP = {:.3}", rates[1] / rates[0]);
}

/// 20 agents -> zenoh -> server -> store -> acks -> outboxes drained; returns keyframes per second.
fn end_to_end(
    pki: &FleetPki,
    names: &[String],
    streams: &[Vec<Keyframe>],
    world: &World,
    features: usize,
    store: &std::path::Path,
    tls: bool,
) -> f64 {
    let port = free_port();
    let dir = store.parent().unwrap_or(std::path::Path::new(".")).to_path_buf();
    let mut sc = pki.server_config(port, store);
    if !tls {
        sc.zenoh.listen = vec![plain_endpoint(port)];
        sc.zenoh.insecure = true;
    }
    let server = Server::start(&sc).unwrap();
    let tag = if tls { "tls" } else { "tcp" };
    let t_connect = Instant::now();
    let links: Vec<Link> = names
        .iter()
        .map(|n| {
            let mut c: AgentConfig = pki.agent_config(n, port, &dir.join(format!("outbox-{tag}-{n}.sqlite")));
            if !tls {
                c.zenoh.connect = vec![plain_endpoint(port)];
                c.zenoh.insecure = true;
            }
            Link::start(c, world.robot(n, features).hello()).unwrap()
        })
        .collect();
    // Let every session connect first: the figure is sustained ingest, not connection set-up.
    while !links.iter().all(|l| l.status().connected) && t_connect.elapsed() < Duration::from_secs(20) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let connect_s = t_connect.elapsed().as_secs_f64();
    assert!(links.iter().all(|l| l.status().connected), "{tag}: not every agent connected within 20 s");
    let t = Instant::now();
    // Each agent queues its keyframes from its own thread, as fast as its outbox takes them.
    std::thread::scope(|scope| {
        for (link, stream) in links.iter().zip(streams) {
            scope.spawn(move || {
                for (seq, kf) in stream.iter().enumerate() {
                    link.send_keyframe(0, seq as u64, kf).unwrap();
                }
            });
        }
    });
    let queued = t.elapsed().as_secs_f64();
    for l in &links {
        assert!(l.wait_drained(Duration::from_secs(300)), "{} did not drain: {:?}", l.robot(), l.status());
    }
    let elapsed = t.elapsed().as_secs_f64();
    let total: u64 = streams.iter().map(|s| s.len() as u64).sum();
    let rate = total as f64 / elapsed;
    let stats = server.stats();
    let stored: u64 = names.iter().map(|n| stats.get(n, "stored").messages).sum();
    let dups: u64 = names.iter().map(|n| stats.get(n, "duplicate").messages).sum();
    let sent: u64 = links.iter().map(|l| l.status().sent).sum();
    assert_eq!(stored, total, "every keyframe stored once");
    let agents = names.len();
    let per_agent = streams.first().map_or(0, |s| s.len());
    println!(
        "end to end over {}, {agents} agents x {per_agent} keyframes of {features} features: {total} keyframes in \
         {elapsed:.2} s = {rate:.0} keyframes/s (target >= 200); {agents} sessions connected in {connect_s:.2} s; \
         queued in {queued:.2} s; {sent} sent, {dups} duplicates",
        if tls { "mutual TLS + access control" } else { "plain TCP (insecure)" }
    );
    for l in links {
        l.close();
    }
    server.shutdown().unwrap();
    rate
}
