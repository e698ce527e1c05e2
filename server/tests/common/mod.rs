//! Shared fixture of the API tests: a store written through its public API, a hand-built mapping
//! snapshot, ground truth, and a minimal HTTP/1.1 client.
#![allow(dead_code)]

use std::collections::HashMap;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

use af_common::config::{CameraIntrinsics, Footprint};
use af_common::link::Durability;
use af_common::protocol::{Envelope, Feature, Hello, Keyframe, Limits, OdometryEdge, Payload};
use af_common::tum::Trajectory;
use af_map::snapshot::{
    GraphStats, KeyframeKey, KeyframePose, LoopInfo, LoopStatus, MapId, MapInfo, MapPoint, RobotInfo, Snapshot,
};
use af_server::eval::GroundTruth;
use af_server::store::{NewKeyframe, Store};
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};

pub const TOKEN: &str = "s3cret-token";
pub const KEYFRAMES: u64 = 30;

/// A fresh folder under the target dir's tmp (or the system's).
pub fn temp_dir(name: &str) -> PathBuf {
    let base = option_env!("CARGO_TARGET_TMPDIR").map(PathBuf::from).unwrap_or_else(std::env::temp_dir);
    let dir = base.join(format!("af-api-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn iso(t: [f64; 3], yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw))
}

/// Ground truth `T_world_cam` of robot `a` or `b` at time index `k` (4 per second).
pub fn gt_pose(robot: &str, k: usize) -> (f64, Isometry3<f64>) {
    let s = k as f64 * 0.25;
    match robot {
        "a" => {
            let th = 0.05 * k as f64;
            (100.0 + s, iso([2.0 * th.cos(), 2.0 * th.sin(), 0.3 + 0.05 * (3.0 * th).sin()], th + 1.57))
        }
        _ => {
            let k = k as f64;
            (100.0 + s + 0.125, iso([-1.0 + 0.05 * k, 1.0 + 0.3 * (0.1 * k).sin(), 0.3 + 0.05 * (0.2 * k).cos()], 0.2))
        }
    }
}

pub fn ground_truth(robot: &str) -> Trajectory {
    let (stamps, poses) = (0..(2 * KEYFRAMES as usize + 4)).map(|k| gt_pose(robot, k)).unzip();
    Trajectory::from_parts(stamps, poses).unwrap()
}

/// Where each robot's odom frame truly is in the ground-truth world.
pub fn t_gtworld_odom(robot: &str) -> Isometry3<f64> {
    match robot {
        "a" => iso([0.5, -0.2, 0.1], 0.3),
        _ => iso([-1.5, 0.7, 0.0], -0.8),
    }
}

/// The estimate the agent sends: ground truth with a deterministic error, in its odom frame.
pub fn t_odom_cam(robot: &str, seq: u64) -> (f64, Isometry3<f64>) {
    let (stamp, gt) = gt_pose(robot, 2 * seq as usize);
    let i = seq as f64 + if robot == "a" { 0.0 } else { 0.4 };
    let noise = Isometry3::translation(0.03 * (1.3 * i).sin(), 0.02 * (0.7 * i).cos(), 0.015 * (2.1 * i).sin());
    (stamp, t_gtworld_odom(robot).inverse() * noise * gt)
}

/// The mapper's estimate of each map's odom frame in the merged map `a:0` (whose world is a's odom
/// frame), slightly off the truth.
pub fn t_world_odom(robot: &str) -> Isometry3<f64> {
    match robot {
        "a" => Isometry3::identity(),
        _ => iso([0.01, -0.02, 0.0], 0.005) * t_gtworld_odom("a").inverse() * t_gtworld_odom("b"),
    }
}

fn camera() -> CameraIntrinsics {
    CameraIntrinsics { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }
}

fn keyframe(robot: &str, seq: u64) -> Keyframe {
    let (stamp, t) = t_odom_cam(robot, seq);
    Keyframe {
        stamp,
        t_odom_cam: t,
        odometry: (seq > 0).then(|| OdometryEdge {
            prev_seq: seq - 1,
            t_prev_cur: t_odom_cam(robot, seq - 1).1.inverse() * t,
            information: Matrix6::identity() * 100.0,
        }),
        camera: camera(),
        masked_fraction: 0.1,
        features: (0..8)
            .map(|i| Feature {
                x: 50.0 + 60.0 * i as f32,
                y: 240.0,
                octave: 0,
                angle: 10.0,
                depth: Some(2.0),
                descriptor: [i as u8; 32],
            })
            .collect(),
    }
}

fn hello(kind: &str) -> Hello {
    Hello {
        robot_type: kind.into(),
        footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
        t_base_cam: Isometry3::translation(0.1, 0.0, 0.5),
        camera: camera(),
        device: "test".into(),
        microphones: 7,
        software_version: "0".into(),
        oldest_unacked: None,
    }
}

/// Robots `a` and `b` with keyframes in epoch 0 (and `a` three more in epoch 1, not yet mapped), `c`
/// announced and connected but without keyframes; link counters with rejections.
pub fn write_store(path: &Path) {
    let mut store = Store::open(path, Durability::Normal).unwrap();
    let mut b = store.batch().unwrap();
    for robot in ["a", "b", "c"] {
        let m = Envelope { robot: robot.into(), epoch: 0, seq: 0, payload: Payload::Hello(hello("spark")) }
            .encode(&Limits::default())
            .unwrap();
        b.set_hello(robot, &m, 1_000).unwrap();
    }
    b.set_presence("c", true, 2_000).unwrap();
    for robot in ["a", "b"] {
        for seq in 0..KEYFRAMES {
            let kf = keyframe(robot, seq);
            let m = Envelope { robot: robot.into(), epoch: 0, seq, payload: Payload::Keyframe(kf.clone()) }
                .encode(&Limits::default())
                .unwrap();
            b.insert_keyframe(&NewKeyframe { robot, epoch: 0, seq, keyframe: &kf, message: &m, received_ms: 1_500 })
                .unwrap();
        }
    }
    for seq in 0..3 {
        let mut kf = keyframe("a", seq);
        kf.stamp += 1000.0;
        kf.odometry = None;
        let m = Envelope { robot: "a".into(), epoch: 1, seq, payload: Payload::Keyframe(kf.clone()) }
            .encode(&Limits::default())
            .unwrap();
        b.insert_keyframe(&NewKeyframe { robot: "a", epoch: 1, seq, keyframe: &kf, message: &m, received_ms: 1_600 })
            .unwrap();
    }
    b.add_counter("a", "received", 50, 50_000).unwrap();
    b.add_counter("a", "stored", 33, 40_000).unwrap();
    b.add_counter("a", "rejected:truncated", 2, 120).unwrap();
    b.add_counter("b", "stored", 30, 36_000).unwrap();
    b.add_counter("*", "rejected:bad_key", 1, 10).unwrap();
    b.commit().unwrap();
}

pub fn key(robot: &str, epoch: u32, seq: u64) -> KeyframeKey {
    KeyframeKey { robot: robot.into(), epoch, seq }
}

/// The optimised pose the snapshot holds: the stream pose moved a little, so the two sources differ.
pub fn optimised(robot: &str, seq: u64, t_world_odom: &Isometry3<f64>) -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, 0.01 * (seq as f64 * 0.5).sin()) * t_world_odom * t_odom_cam(robot, seq).1
}

/// Robots `a` and `b` merged into `a:0` (`b`'s map at `t_world_odom_b`), robot `d` alone in `d:0` with
/// keyframes only in the snapshot; points, three loops.
pub fn snapshot_with(t_world_odom_b: Isometry3<f64>, b_merged_with_a: bool) -> Snapshot {
    let a0 = MapId { robot: "a".into(), epoch: 0 };
    let b0 = MapId { robot: "b".into(), epoch: 0 };
    let d0 = MapId { robot: "d".into(), epoch: 0 };
    let b_merged = if b_merged_with_a { a0.clone() } else { b0.clone() };
    let maps = vec![
        MapInfo { id: a0.clone(), merged: a0.clone(), t_world_odom: t_world_odom("a"), keyframes: KEYFRAMES as usize },
        MapInfo { id: b0.clone(), merged: b_merged, t_world_odom: t_world_odom_b, keyframes: KEYFRAMES as usize },
        MapInfo { id: d0.clone(), merged: d0.clone(), t_world_odom: Isometry3::identity(), keyframes: 5 },
    ];
    let mut keyframes = Vec::new();
    for (robot, t) in [("a", t_world_odom("a")), ("b", t_world_odom_b)] {
        for seq in 0..KEYFRAMES {
            let (stamp, t_odom_cam) = t_odom_cam(robot, seq);
            keyframes.push(KeyframePose {
                key: key(robot, 0, seq),
                stamp,
                t_odom_cam,
                t_world_cam: optimised(robot, seq, &t),
            });
        }
    }
    for seq in 0..5 {
        let t = iso([seq as f64, 0.0, 0.0], 0.0);
        keyframes.push(KeyframePose { key: key("d", 0, seq), stamp: 50.0 + seq as f64, t_odom_cam: t, t_world_cam: t });
    }
    let robot = |id: &str| RobotInfo {
        robot: id.into(),
        robot_type: "spark".into(),
        footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
        t_base_cam: Isometry3::identity(),
    };
    let mut points = Vec::new();
    // Clusters of four points 1 cm apart around each keyframe, 1 m in front of it.
    for k in keyframes.iter().filter(|k| k.key.robot != "d") {
        let merged = if k.key.robot == "a" || b_merged_with_a { 0 } else { 1 };
        let r = if k.key.robot == "a" { 0 } else { 1 };
        let c = k.t_world_cam * nalgebra::Point3::new(0.0, 0.0, 1.0);
        for j in 0..4 {
            points.push(MapPoint { merged, p: [c.x + 0.01 * j as f64, c.y, c.z], robot: r });
        }
    }
    for seq in 0..5 {
        points.push(MapPoint { merged: 2, p: [seq as f64, 1.0, 0.0], robot: 2 });
    }
    let loop_info = |from: KeyframeKey, to: KeyframeKey, status| LoopInfo {
        inter_robot: from.robot != to.robot,
        from,
        to,
        t_from_to: Isometry3::translation(0.1, 0.0, 0.0),
        inliers: 80,
        view_consistency: 0.5,
        status,
    };
    Snapshot {
        graph_version: 7,
        robots: vec![robot("a"), robot("b"), robot("d")],
        maps,
        keyframes,
        loops: vec![
            loop_info(key("a", 0, 25), key("a", 0, 2), LoopStatus::Accepted),
            loop_info(key("b", 0, 10), key("a", 0, 12), LoopStatus::Accepted),
            loop_info(key("b", 0, 20), key("a", 0, 20), LoopStatus::Pending),
        ],
        stats: GraphStats {
            nodes: 65,
            edges: 62,
            odometry_edges: 59,
            loop_edges: 3,
            chi2: 1.25,
            optimisations: 3,
            last_optimise_ms: 12.5,
            last_iterations: 6,
            candidates: 20,
            verified: 4,
        },
        points,
    }
}

pub fn snapshot() -> Snapshot {
    snapshot_with(t_world_odom("b"), true)
}

/// Ground truth of `a` and `b`, as loaded from a fleet.
pub fn truth() -> GroundTruth {
    let mut gt = GroundTruth::default();
    for r in ["a", "b"] {
        gt.insert(r, ground_truth(r), format!("fixture {r}"));
    }
    gt
}

pub struct Response {
    pub status: u16,
    pub headers: HashMap<String, String>,
    pub body: Vec<u8>,
}

impl Response {
    pub fn json(&self) -> serde_json::Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }
    pub fn text(&self) -> String {
        String::from_utf8(self.body.clone()).unwrap()
    }
}

/// One HTTP/1.1 request on a fresh connection.
pub fn request(addr: SocketAddr, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Response {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let mut head =
        format!("{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n", body.len());
    for (k, v) in headers {
        head += &format!("{k}: {v}\r\n");
    }
    head += "\r\n";
    s.write_all(head.as_bytes()).unwrap();
    s.write_all(body).unwrap();
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).unwrap();
    let split = raw.windows(4).position(|w| w == b"\r\n\r\n").expect("no header end");
    let head = String::from_utf8_lossy(&raw[..split]).into_owned();
    let mut lines = head.split("\r\n");
    let status: u16 = lines.next().unwrap().split(' ').nth(1).unwrap().parse().unwrap();
    let headers: HashMap<String, String> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let mut body = raw[split + 4..].to_vec();
    if headers.get("transfer-encoding").is_some_and(|t| t.contains("chunked")) {
        let mut out = Vec::new();
        let mut rest = &body[..];
        loop {
            let end = rest.windows(2).position(|w| w == b"\r\n").unwrap();
            let n = usize::from_str_radix(std::str::from_utf8(&rest[..end]).unwrap().trim(), 16).unwrap();
            if n == 0 {
                break;
            }
            out.extend_from_slice(&rest[end + 2..end + 2 + n]);
            rest = &rest[end + 2 + n + 2..];
        }
        body = out;
    }
    Response { status, headers, body }
}

pub fn get(addr: SocketAddr, path: &str) -> Response {
    request(addr, "GET", path, &[], b"")
}
