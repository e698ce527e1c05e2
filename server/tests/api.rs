//! The HTTP API over a real listener: status codes and JSON errors, trajectory formats, the map in
//! JSON and PLY, ATE against af_common's metrics, ground-truth upload and its authorisation, metrics,
//! and the OpenAPI document against the router.

mod common;

use std::collections::BTreeSet;
use std::sync::Arc;

use af_common::metrics::{self, EvalOptions};
use af_common::tum::{self, Trajectory};
use af_server::api::{self, ApiHandle, ApiState, LiveSource};
use af_server::ingest::{FleetView, IngestHealth, RobotView, Stats};
use common::*;
use nalgebra::Isometry3;
use serde_json::Value;

fn start(name: &str, token: Option<&str>) -> (ApiHandle, ApiState) {
    let dir = temp_dir(name);
    let store = dir.join("store.sqlite");
    write_store(&store);
    let state = ApiState::new(&store, truth(), token.map(str::to_string));
    state.snapshots().publish(snapshot());
    let handle = api::spawn(api::bind("127.0.0.1:0").unwrap(), state.clone()).unwrap();
    (handle, state)
}

fn error_of(r: &Response) -> (String, String) {
    let v = r.json();
    (v["error"].as_str().unwrap().to_string(), v["detail"].as_str().unwrap().to_string())
}

fn pose_of(v: &Value) -> Isometry3<f64> {
    let t: Vec<f64> = v["t"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let q: Vec<f64> = v["q"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    Isometry3::from_parts(
        nalgebra::Translation3::new(t[0], t[1], t[2]),
        nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[3], q[0], q[1], q[2])),
    )
}

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>, tol: f64) -> bool {
    (a.translation.vector - b.translation.vector).norm() < tol && a.rotation.angle_to(&b.rotation) < tol
}

#[test]
fn status_codes_and_json_errors() {
    let (h, _) = start("codes", Some(TOKEN));
    let addr = h.local_addr();
    let r = get(addr, "/healthz");
    assert_eq!(r.status, 200);
    assert_eq!(r.json()["keyframes"], 63);

    let r = get(addr, "/api/v1/robots");
    assert_eq!(r.status, 200);
    let v = r.json();
    let ids: Vec<&str> = v["robots"].as_array().unwrap().iter().map(|r| r["id"].as_str().unwrap()).collect();
    // Stored (a, b, c) and mapped (d); never the unknown-robot bucket of the counters.
    assert_eq!(ids, ["a", "b", "c", "d"]);
    let a = &v["robots"][0];
    assert_eq!(a["keyframes"], 33);
    assert_eq!(a["epochs"].as_array().unwrap().len(), 2);
    assert_eq!(a["epochs"][0]["merged_map"]["label"], "a:0");
    assert_eq!(a["epochs"][1]["merged_map"], Value::Null, "epoch 1 is not mapped yet");
    assert_eq!(a["status"], "disconnected");
    assert_eq!(a["link"]["rejected"], 2);
    assert_eq!(v["robots"][1]["epochs"][0]["merged_map"]["label"], "a:0");
    assert_eq!(v["robots"][2]["status"], "connected", "c's presence is in the store");
    assert_eq!(v["robots"][3]["merged_map"]["label"], "d:0");

    for path in [
        "/api/v1/robots/zz",
        "/api/v1/robots/zz/trajectory",
        "/api/v1/robots/zz/groundtruth",
        "/api/v1/map?robot=a,zz",
        "/api/v1/map?merged=q:3",
        "/api/v1/nothing",
        "/api/v1/robots/c/groundtruth",
    ] {
        let r = get(addr, path);
        assert_eq!(r.status, 404, "{path}");
        assert!(!error_of(&r).1.is_empty(), "{path}");
    }
    for path in [
        "/api/v1/robots/a/trajectory?frame=up",
        "/api/v1/robots/a/trajectory?format=csv",
        "/api/v1/robots/a/trajectory?epoch=-1",
        "/api/v1/robots/a/trajectory?color=red",
        "/api/v1/map?voxel=-0.1",
        "/api/v1/map?voxel=abc",
        "/api/v1/map?max_points=0",
        "/api/v1/map?merged=nocolon",
        "/api/v1/ate?align=affine",
        "/api/v1/ate?max_diff=-1",
        "/api/v1/loops?x=1",
    ] {
        let r = get(addr, path);
        assert_eq!(r.status, 400, "{path}");
        let (code, detail) = error_of(&r);
        assert_eq!(code, "bad_request", "{path}");
        assert!(!detail.is_empty());
    }
    let r = request(addr, "POST", "/api/v1/robots", &[], b"");
    assert_eq!(r.status, 405);
    assert_eq!(error_of(&r).0, "method_not_allowed");
    h.shutdown().unwrap();
}

#[test]
fn healthz_fails_without_a_store() {
    let dir = temp_dir("nostore");
    let state = ApiState::new(dir.join("missing.sqlite"), Default::default(), None);
    let h = api::spawn(api::bind("127.0.0.1:0").unwrap(), state).unwrap();
    assert_eq!(get(h.local_addr(), "/healthz").status, 503);
    let r = get(h.local_addr(), "/api/v1/robots");
    assert_eq!((r.status, error_of(&r).0.as_str()), (503, "store_unavailable"));
}

#[test]
fn trajectory_json_and_tum_agree_and_place_the_stream_in_the_world() {
    let (h, _) = start("trajectory", None);
    let addr = h.local_addr();
    let j = get(addr, "/api/v1/robots/b/trajectory?source=stream").json();
    assert_eq!((j["frame"].as_str(), j["source"].as_str()), (Some("world"), Some("stream")));
    let d = get(addr, "/api/v1/robots/b/trajectory").json();
    assert_eq!(d["source"].as_str(), Some("optimised"), "the default is the SLAM estimate");
    let poses = j["poses"].as_array().unwrap();
    assert_eq!(poses.len(), KEYFRAMES as usize);
    let r = get(addr, "/api/v1/robots/b/trajectory?format=tum&source=stream");
    assert_eq!(r.status, 200);
    let t = tum::parse_tum(&r.text()).unwrap();
    assert_eq!(t.len(), poses.len());
    for (seq, (p, (stamp, q))) in poses.iter().zip(t.iter()).enumerate() {
        assert_eq!(p["stamp"].as_f64().unwrap(), stamp);
        let expect = t_world_odom("b") * t_odom_cam("b", seq as u64).1;
        assert!(close(&pose_of(p), &expect, 1e-12), "seq {seq}");
        assert!(close(q, &expect, 1e-12), "TUM seq {seq}");
    }

    // a's epoch 1 is not in the snapshot: no world pose, but listed; in odom it is there.
    let j = get(addr, "/api/v1/robots/a/trajectory?source=stream").json();
    assert_eq!(j["unplaced_epochs"], serde_json::json!([1]));
    assert_eq!(j["poses"].as_array().unwrap().len(), KEYFRAMES as usize);
    let j = get(addr, "/api/v1/robots/a/trajectory?frame=odom&source=stream").json();
    let poses = j["poses"].as_array().unwrap();
    assert_eq!(poses.len(), KEYFRAMES as usize + 3);
    assert!(close(&pose_of(&poses[5]), &t_odom_cam("a", 5).1, 1e-12));
    let j = get(addr, "/api/v1/robots/a/trajectory?frame=odom&epoch=1&format=tum&source=stream").text();
    assert_eq!(tum::parse_tum(&j).unwrap().len(), 3);

    // The optimised source is the snapshot's keyframe poses.
    let j = get(addr, "/api/v1/robots/b/trajectory?source=optimised").json();
    assert_eq!(j["source"], "optimised");
    let p = &j["poses"].as_array().unwrap()[7];
    assert!(close(&pose_of(p), &optimised("b", 7, &t_world_odom("b")), 1e-12));
    assert!(!close(&pose_of(p), &(t_world_odom("b") * t_odom_cam("b", 7).1), 1e-4));

    // d has no stored poses: the snapshot's keyframes stand in.
    let j = get(addr, "/api/v1/robots/d/trajectory?source=stream").json();
    assert_eq!(j["source"], "snapshot_keyframes");
    assert_eq!(j["poses"].as_array().unwrap().len(), 5);
    // c has neither: an empty trajectory, not an error.
    let j = get(addr, "/api/v1/robots/c/trajectory?source=stream").json();
    assert!(j["poses"].as_array().unwrap().is_empty());
}

#[test]
fn map_json_ply_voxel_and_robot_filter() {
    let (h, _) = start("map", None);
    let addr = h.local_addr();
    let all = get(addr, "/api/v1/map").json();
    let n = snapshot().points.len();
    assert_eq!(all["count"].as_u64().unwrap() as usize, n);
    let r = get(addr, "/api/v1/map?format=ply&merged=a:0");
    assert_eq!(r.status, 200);
    let cloud = af_common::ply::read_ply(&r.body[..]).unwrap();
    let a0 = get(addr, "/api/v1/map?merged=a:0").json();
    assert_eq!(cloud.len(), a0["count"].as_u64().unwrap() as usize);
    assert_eq!(cloud.len(), 4 * 2 * KEYFRAMES as usize);
    for (p, q) in cloud.points.iter().zip(a0["points"].as_array().unwrap()) {
        for k in 0..3 {
            assert!((p[k] - q[k].as_f64().unwrap()).abs() < 1e-5);
        }
    }
    let colors = cloud.colors.clone().unwrap();
    assert_eq!(colors.iter().collect::<BTreeSet<_>>().len(), 2, "one colour per robot");
    let ascii = get(addr, "/api/v1/map?format=ply&encoding=ascii&merged=a:0");
    assert_eq!(af_common::ply::read_ply(&ascii.body[..]).unwrap().len(), cloud.len());

    // The four points of a cluster span 3 cm: a 10 cm voxel keeps at most two per cluster (a voxel
    // border may split one), each at its points' centroid.
    let v = get(addr, "/api/v1/map?merged=a:0&robot=a&voxel=0.1").json();
    let count = v["count"].as_u64().unwrap() as usize;
    assert!(count >= KEYFRAMES as usize && count < 2 * KEYFRAMES as usize, "{count}");
    assert_eq!(v["robots"], serde_json::json!(["a"]));
    let fine = get(addr, "/api/v1/map?merged=a:0&robot=a&voxel=0.001").json();
    assert_eq!(fine["count"].as_u64().unwrap(), 4 * KEYFRAMES, "a finer voxel keeps every point");
    let sub = get(addr, "/api/v1/map?max_points=50").json();
    assert!(sub["count"].as_u64().unwrap() <= 50);
    assert_eq!(sub["total"].as_u64().unwrap() as usize, n);
}

#[test]
fn ate_equals_af_common_metrics_and_joint_alignment_sees_a_bad_merge() {
    let (h, state) = start("ate", None);
    let addr = h.local_addr();
    let v = get(addr, "/api/v1/ate?source=stream").json();
    let opts = EvalOptions::default();
    for (i, robot) in ["a", "b"].iter().enumerate() {
        let row = &v["rows"][i];
        assert_eq!(row["robot"], *robot);
        let est: Trajectory = Trajectory::from_parts(
            (0..KEYFRAMES).map(|s| t_odom_cam(robot, s).0).collect(),
            (0..KEYFRAMES).map(|s| t_world_odom(robot) * t_odom_cam(robot, s).1).collect(),
        )
        .unwrap();
        let e = metrics::ate(&ground_truth(robot), &est, &opts).unwrap();
        for k in ["rmse", "mean", "median", "std", "min", "max"] {
            let got = row["stats"][k].as_f64().unwrap();
            let want = serde_json::to_value(e.stats).unwrap()[k].as_f64().unwrap();
            assert!((got - want).abs() < 1e-12, "{robot} {k}: {got} vs {want}");
        }
        assert_eq!(row["stats"]["pairs"].as_u64().unwrap() as usize, e.stats.pairs);
        assert_eq!(e.stats.pairs, KEYFRAMES as usize);
        // The injected error is centimetres.
        assert!(e.stats.rmse > 0.005 && e.stats.rmse < 0.05, "{}", e.stats.rmse);
    }
    // c has no ground truth and no poses: left out; d has poses but no ground truth: a row saying so.
    let rows: Vec<&str> = v["rows"].as_array().unwrap().iter().map(|r| r["robot"].as_str().unwrap()).collect();
    assert_eq!(rows, ["a", "b", "d"]);
    assert_eq!(v["rows"][2]["error"], "no ground truth");
    let joint = &v["merged"][0];
    assert_eq!(joint["robots"], serde_json::json!(["a", "b"]));
    assert_eq!(v["fleet"], *joint);
    let good_joint = joint["stats"]["rmse"].as_f64().unwrap();
    assert!(good_joint < 0.1, "{good_joint}");

    // Merge b half a metre off: each robot's own ATE does not move, the joint one does.
    let bad = nalgebra::Isometry3::translation(0.5, 0.0, 0.0) * t_world_odom("b");
    state.snapshots().publish(snapshot_with(bad, true));
    let w = get(addr, "/api/v1/ate?source=stream").json();
    for i in 0..2 {
        let (x, y) = (w["rows"][i]["stats"]["rmse"].as_f64().unwrap(), v["rows"][i]["stats"]["rmse"].as_f64().unwrap());
        assert!((x - y).abs() < 1e-9, "row {i}: {x} vs {y}");
    }
    let bad_joint = w["fleet"]["stats"]["rmse"].as_f64().unwrap();
    assert!(bad_joint > 0.2 && bad_joint > 4.0 * good_joint, "{bad_joint} vs {good_joint}");

    // b in a merged map of its own: two joint rows and no fleet figure.
    state.snapshots().publish(snapshot_with(t_world_odom("b"), false));
    let w = get(addr, "/api/v1/ate?source=stream").json();
    assert_eq!(w["merged"].as_array().unwrap().len(), 2);
    assert_eq!(w["fleet"], Value::Null);
    assert!(w["fleet_note"].as_str().unwrap().contains("2 merged maps"));
    // One robot's joint row is exactly its own ATE.
    assert_eq!(w["merged"][1]["stats"], w["rows"][1]["stats"]);

    let text = get(addr, "/api/v1/ate?format=text").text();
    assert!(text.contains("rmse") && text.lines().count() >= 6, "{text}");
    let sim3 = get(addr, "/api/v1/ate?align=sim3").json();
    assert_eq!(sim3["align"], "sim3");
}

#[test]
fn ground_truth_upload_needs_the_token_and_reports_the_bad_line() {
    let (h, state) = start("upload", Some(TOKEN));
    let addr = h.local_addr();
    let body = tum::format_tum(&ground_truth("a"));
    let put = |headers: &[(&str, &str)], body: &str| {
        request(addr, "PUT", "/api/v1/robots/c/groundtruth", headers, body.as_bytes())
    };
    let r = put(&[], &body);
    assert_eq!(r.status, 401);
    assert_eq!(error_of(&r).0, "unauthorized");
    assert!(r.headers["www-authenticate"].starts_with("Bearer"));
    let r = put(&[("Authorization", "Bearer wrong")], &body);
    assert_eq!(r.status, 403);
    let auth = format!("Bearer {TOKEN}");
    let auth = [("Authorization", auth.as_str())];
    let bad = "# header\n1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 1\n";
    let r = put(&auth, bad);
    assert_eq!(r.status, 400);
    let v = r.json();
    assert_eq!(v["error"], "bad_tum");
    assert_eq!(v["line"], 3);
    assert!(v["detail"].as_str().unwrap().contains(":3:"), "{v}");
    let r = put(&auth, "1.0 0 0 0 0 0 0 1\nx 0 0 0 0 0 0 1\n");
    assert_eq!(r.json()["line"], 2);
    assert_eq!(state.ground_truth().trajectories.get("c"), None, "a refused upload changes nothing");
    let r = request(addr, "PUT", "/api/v1/robots/zz/groundtruth", &auth, body.as_bytes());
    assert_eq!(r.status, 404);

    let r = put(&auth, &body);
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.json()["poses"].as_u64().unwrap() as usize, ground_truth("a").len());
    let back = tum::parse_tum(&get(addr, "/api/v1/robots/c/groundtruth?format=tum").text()).unwrap();
    assert_eq!(back, tum::parse_tum(&body).unwrap());
    let j = get(addr, "/api/v1/robots/c/groundtruth").json();
    assert_eq!(j["source"], "upload");
    let robots = get(addr, "/api/v1/robots").json();
    assert_eq!(robots["robots"][2]["ground_truth"]["poses"].as_u64().unwrap() as usize, back.len());

    // Ground truth of a at 1.5 times the size (no rigid alignment can absorb that) moves a's ATE
    // from centimetres to decimetres.
    let big = ground_truth("a");
    let big = Trajectory::from_parts(
        big.stamps().to_vec(),
        big.poses().iter().map(|p| Isometry3::from_parts((p.translation.vector * 1.5).into(), p.rotation)).collect(),
    )
    .unwrap();
    let r = request(addr, "PUT", "/api/v1/robots/a/groundtruth", &auth, tum::format_tum(&big).as_bytes());
    assert_eq!(r.status, 200);
    let v = get(addr, "/api/v1/ate").json();
    assert!(v["rows"][0]["stats"]["rmse"].as_f64().unwrap() > 0.3);

    // Without a configured token uploads are refused outright.
    let (h2, _) = start("upload-off", None);
    let r = request(h2.local_addr(), "PUT", "/api/v1/robots/a/groundtruth", &auth, body.as_bytes());
    assert_eq!(r.status, 403);
}

#[test]
fn loops_graph_and_metrics() {
    let (h, _) = start("metrics", None);
    let addr = h.local_addr();
    let l = get(addr, "/api/v1/loops").json();
    let loops = l["loops"].as_array().unwrap();
    assert_eq!(loops.len(), 3);
    assert_eq!(loops[1]["status"], "accepted");
    assert_eq!(loops[2]["status"], "pending");
    assert!(loops[1]["inter_robot"].as_bool().unwrap());
    let from = &loops[1]["from_position"];
    let expect = optimised("b", 10, &t_world_odom("b")).translation.vector;
    assert!((from[0].as_f64().unwrap() - expect.x).abs() < 1e-12);
    let g = get(addr, "/api/v1/graph").json();
    assert_eq!(g["graph_version"], 7);
    assert_eq!(g["stats"]["nodes"], 65);
    assert_eq!(g["loops"]["accepted"], 2);
    assert_eq!(g["merged_maps"].as_array().unwrap().len(), 2);
    assert_eq!(g["merged_maps"][0]["robots"], serde_json::json!(["a", "b"]));

    let r = get(addr, "/metrics");
    assert_eq!(r.status, 200);
    assert!(r.headers["content-type"].starts_with("text/plain"));
    let m = r.text();
    for line in [
        "af_keyframes_stored{robot=\"a\"} 33",
        "af_keyframes_stored{robot=\"b\"} 30",
        "af_link_rejected_total{robot=\"a\",reason=\"truncated\"} 2",
        "af_link_rejected_total{robot=\"*\",reason=\"bad_key\"} 1",
        "af_link_bytes_total{robot=\"a\",counter=\"received\"} 50000",
        "af_loops{status=\"accepted\"} 2",
        "af_loops{status=\"pending\"} 1",
        "af_graph_version 7",
        "af_graph_last_optimise_seconds 0.0125",
        "af_graph_optimisations_total 3",
    ] {
        assert!(m.lines().any(|l| l == line), "missing `{line}` in\n{m}");
    }
    // Every sample belongs to a declared family.
    let families: BTreeSet<&str> =
        m.lines().filter_map(|l| l.strip_prefix("# TYPE ")).map(|l| l.split(' ').next().unwrap()).collect();
    for l in m.lines().filter(|l| !l.starts_with('#')) {
        let name = l.split(['{', ' ']).next().unwrap();
        assert!(families.contains(name), "{l}");
    }
}

struct Live;

impl LiveSource for Live {
    fn fleet_view(&self) -> FleetView {
        let mut v = FleetView::default();
        v.robots.insert("a".into(), RobotView { connected: true, last_seen_ms: 123_456, ..Default::default() });
        v.robots.insert("e".into(), RobotView { connected: true, last_seen_ms: 5, ..Default::default() });
        v
    }
    fn stats(&self) -> Stats {
        let mut s = Stats::default();
        s.add("a", "rejected:oversized", 4, 4_000_000);
        s
    }
}

#[test]
fn live_source_overrides_the_stored_status_and_counters() {
    let dir = temp_dir("live");
    let store = dir.join("store.sqlite");
    write_store(&store);
    let state = ApiState::new(&store, truth(), None).with_live(Arc::new(Live));
    let h = api::spawn(api::bind("127.0.0.1:0").unwrap(), state).unwrap();
    let v = get(h.local_addr(), "/api/v1/robots").json();
    let a = &v["robots"][0];
    assert_eq!((a["status"].as_str(), a["last_seen_ms"].as_i64()), (Some("connected"), Some(123_456)));
    assert_eq!(a["link"]["rejected"], 4);
    assert!(v["robots"].as_array().unwrap().iter().any(|r| r["id"] == "e"), "a robot only the link knows");
    let m = get(h.local_addr(), "/metrics").text();
    assert!(m.contains("af_link_rejected_total{robot=\"a\",reason=\"oversized\"} 4"), "{m}");
    assert!(m.contains("af_robots_connected 2"), "{m}");
}

#[test]
fn openapi_lists_every_route_and_every_listed_route_answers() {
    let (h, _) = start("openapi", Some(TOKEN));
    let addr = h.local_addr();
    let doc = get(addr, "/api/v1/openapi.json").json();
    assert_eq!(doc["openapi"].as_str().unwrap().split('.').next(), Some("3"));
    let listed: BTreeSet<(String, String)> = doc["paths"]
        .as_object()
        .unwrap()
        .iter()
        .flat_map(|(p, ops)| ops.as_object().unwrap().keys().map(move |m| (m.clone(), p.clone())))
        .collect();
    // What the router serves (see api::router).
    let routes = [
        ("get", "/"),
        ("get", "/viewer.js"),
        ("get", "/viewer.css"),
        ("get", "/healthz"),
        ("get", "/metrics"),
        ("get", "/api/v1/openapi.json"),
        ("get", "/api/v1/robots"),
        ("get", "/api/v1/robots/{id}"),
        ("get", "/api/v1/robots/{id}/trajectory"),
        ("get", "/api/v1/robots/{id}/groundtruth"),
        ("put", "/api/v1/robots/{id}/groundtruth"),
        ("get", "/api/v1/map"),
        ("get", "/api/v1/loops"),
        ("get", "/api/v1/graph"),
        ("get", "/api/v1/ate"),
    ];
    let routes: BTreeSet<(String, String)> = routes.iter().map(|(m, p)| (m.to_string(), p.to_string())).collect();
    assert_eq!(listed, routes);
    let auth = format!("Bearer {TOKEN}");
    for (method, template) in &listed {
        let path = template.replace("{id}", "a");
        let body = if method == "put" { tum::format_tum(&ground_truth("a")) } else { String::new() };
        let r = request(addr, &method.to_uppercase(), &path, &[("Authorization", &auth)], body.as_bytes());
        assert_eq!(r.status, 200, "{method} {path}: {}", r.text());
        let op = &doc["paths"][template][method];
        assert!(op["responses"].get("200").is_some(), "{method} {path}");
        // Every declared query parameter is accepted.
        let params = op["parameters"].as_array().cloned().unwrap_or_default();
        for p in params.iter().filter(|p| p["in"] == "query") {
            let name = p["name"].as_str().unwrap();
            let value = match (&p["schema"]["default"], &p["schema"]["type"]) {
                _ if name == "epoch" => "0".into(),
                _ if name == "robot" => "a".into(),
                _ if name == "merged" => "a:0".into(),
                (Value::String(s), _) => s.clone(),
                (Value::Number(n), _) => n.to_string(),
                (_, t) if t == "integer" => "1".into(),
                (_, t) if t == "number" => "0.5".into(),
                _ => panic!("no test value for parameter {name}"),
            };
            let url = format!("{path}?{name}={value}");
            let r = request(addr, &method.to_uppercase(), &url, &[("Authorization", &auth)], body.as_bytes());
            assert_eq!(r.status, 200, "{method} {url}: {}", r.text());
        }
    }
}

/// A link whose ingest reports `health`.
struct Ingest(IngestHealth);

impl LiveSource for Ingest {
    fn fleet_view(&self) -> FleetView {
        FleetView::default()
    }
    fn stats(&self) -> Stats {
        Stats::default()
    }
    fn ingest_health(&self) -> Option<IngestHealth> {
        Some(self.0.clone())
    }
}

#[test]
fn healthz_reports_whether_ingest_runs_and_commits() {
    let dir = temp_dir("health");
    let store = dir.join("store.sqlite");
    write_store(&store);
    let healthy = IngestHealth { running: true, last_commit_ms: Some(42), consecutive_failures: 0, last_error: None };
    let failing = IngestHealth {
        consecutive_failures: 3,
        last_error: Some("database or disk is full".into()),
        ..healthy.clone()
    };
    let stopped = IngestHealth { running: false, ..healthy.clone() };
    for (health, status) in [(healthy, 200), (failing, 503), (stopped, 503)] {
        let state = ApiState::new(&store, truth(), None).with_live(Arc::new(Ingest(health.clone())));
        let h = api::spawn(api::bind("127.0.0.1:0").unwrap(), state).unwrap();
        let r = get(h.local_addr(), "/healthz");
        assert_eq!(r.status, status, "{health:?}");
        let v = r.json();
        assert_eq!(v["store"]["ok"], true, "the store is fine in every case");
        assert_eq!(v["store"]["keyframes"], 63);
        assert_eq!(v["ingest"]["ok"], status == 200);
        assert_eq!(v["ingest"]["running"], health.running);
        assert_eq!(v["ingest"]["consecutive_failures"], health.consecutive_failures);
        assert_eq!(v["status"], if status == 200 { "ok" } else { "unavailable" });
        h.shutdown().unwrap();
    }
}
