//! Routes and handlers. Every handler runs its store reads on tokio's blocking pool through its own
//! read-only connection, and reads the snapshot once, so one answer is consistent in itself.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt::Write as _;
use std::time::{SystemTime, UNIX_EPOCH};

use af_common::metrics::Alignment;
use af_common::ply::{self, PlyFormat, PlyScalar, PointCloud};
use af_common::tum;
use af_map::snapshot::{KeyframeKey, LoopStatus, MapId, Snapshot};
use axum::Router;
use axum::body::Bytes;
use axum::extract::rejection::{BytesRejection, QueryRejection};
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use nalgebra::Isometry3;
use serde_json::{Value, json};

use super::{ApiError, ApiState, openapi};
use crate::eval::{self, Frame, PoseSource, map_label};
use crate::ingest::{FleetView, Stats, stats};
use crate::store::Store;

const INDEX_HTML: &str = include_str!("viewer/index.html");
const VIEWER_JS: &str = include_str!("viewer/viewer.js");
const VIEWER_CSS: &str = include_str!("viewer/viewer.css");

/// The API's routes (also listed, with their parameters, in [`openapi::document`]).
pub fn router(state: ApiState) -> Router {
    let limit = state.max_upload_bytes;
    Router::new()
        .route("/", get(|| async { ([(header::CONTENT_TYPE, "text/html; charset=utf-8")], INDEX_HTML) }))
        .route("/viewer.js", get(|| async { ([(header::CONTENT_TYPE, "text/javascript; charset=utf-8")], VIEWER_JS) }))
        .route("/viewer.css", get(|| async { ([(header::CONTENT_TYPE, "text/css; charset=utf-8")], VIEWER_CSS) }))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .route("/api/v1/openapi.json", get(|| async { axum::Json(openapi::document()) }))
        .route("/api/v1/robots", get(robots))
        .route("/api/v1/robots/{id}", get(robot))
        .route("/api/v1/robots/{id}/trajectory", get(trajectory))
        .route(
            "/api/v1/robots/{id}/groundtruth",
            get(ground_truth).put(put_ground_truth).layer(DefaultBodyLimit::max(limit)),
        )
        .route("/api/v1/map", get(map))
        .route("/api/v1/loops", get(loops))
        .route("/api/v1/graph", get(graph))
        .route("/api/v1/ate", get(ate))
        .fallback(|| async { ApiError::not_found("no such route") })
        .method_not_allowed_fallback(|| async {
            ApiError::new(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed", "method not allowed on this route")
        })
        .with_state(state)
}

type ApiResult = Result<Response, ApiError>;

/// Runs `f` on the blocking pool (store reads, evaluation).
async fn blocking(state: ApiState, f: impl FnOnce(&ApiState) -> ApiResult + Send + 'static) -> ApiResult {
    tokio::task::spawn_blocking(move || f(&state)).await.map_err(ApiError::internal)?
}

/// Query parameters, taken one by one; whatever is left is refused.
struct Params(HashMap<String, String>);

impl Params {
    fn new(q: Result<Query<HashMap<String, String>>, QueryRejection>) -> Result<Params, ApiError> {
        q.map(|Query(m)| Params(m)).map_err(|e| ApiError::bad_request(format!("query string: {e}")))
    }

    fn take(&mut self, name: &str) -> Option<String> {
        self.0.remove(name)
    }

    fn parse<T: std::str::FromStr>(&mut self, name: &str, default: T) -> Result<T, ApiError>
    where
        T::Err: std::fmt::Display,
    {
        match self.take(name) {
            None => Ok(default),
            Some(v) => v.parse().map_err(|e| ApiError::bad_request(format!("parameter {name}: {e}"))),
        }
    }

    fn choice(&mut self, name: &str, allowed: &[&'static str]) -> Result<&'static str, ApiError> {
        match self.take(name) {
            None => Ok(allowed[0]),
            Some(v) => allowed.iter().find(|a| **a == v).copied().ok_or_else(|| {
                ApiError::bad_request(format!("parameter {name}: `{v}` is not one of {}", allowed.join(", ")))
            }),
        }
    }

    fn finish(self) -> Result<(), ApiError> {
        let mut left: Vec<_> = self.0.into_keys().collect();
        if left.is_empty() {
            return Ok(());
        }
        left.sort();
        Err(ApiError::bad_request(format!("unknown parameter(s): {}", left.join(", "))))
    }
}

fn now_ms() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as i64)
}

fn pose_json(t: &Isometry3<f64>) -> Value {
    let v = &t.translation.vector;
    let q = t.rotation.quaternion();
    json!({ "t": [v.x, v.y, v.z], "q": [q.i, q.j, q.k, q.w] })
}

fn map_json(m: &MapId) -> Value {
    json!({ "robot": m.robot, "epoch": m.epoch, "label": map_label(m) })
}

fn parse_map_label(s: &str) -> Option<MapId> {
    let (robot, epoch) = s.rsplit_once(':')?;
    Some(MapId { robot: robot.to_string(), epoch: epoch.parse().ok()? })
}

fn json_response(v: Value) -> ApiResult {
    Ok(axum::Json(v).into_response())
}

fn text_response(content_type: &'static str, body: String) -> ApiResult {
    Ok(([(header::CONTENT_TYPE, content_type)], body).into_response())
}

/// What one request sees: store, snapshot, live view and counters.
struct View {
    store: Store,
    snapshot: std::sync::Arc<Snapshot>,
    live: Option<FleetView>,
}

impl View {
    fn open(state: &ApiState) -> Result<View, ApiError> {
        let store = Store::open_read_only(state.store_path())?;
        Ok(View { store, snapshot: state.snapshots.get(), live: state.live.as_ref().map(|l| l.fleet_view()) })
    }

    /// Every robot the server knows of: stored, live, mapped, or in the fleet file.
    fn known_robots(&self, state: &ApiState) -> Result<BTreeSet<String>, ApiError> {
        let mut ids: BTreeSet<String> = self.store.robots()?.into_iter().map(|r| r.robot).collect();
        ids.extend(self.store.all_epochs()?.into_iter().map(|(r, _)| r));
        if let Some(l) = &self.live {
            ids.extend(l.robots.keys().cloned());
        }
        ids.extend(self.snapshot.robots.iter().map(|r| r.robot.clone()));
        ids.extend(self.snapshot.maps.iter().map(|m| m.id.robot.clone()));
        ids.extend(state.ground_truth().fleet_robots);
        ids.remove(stats::UNKNOWN_ROBOT);
        Ok(ids)
    }

    fn require_robot(&self, state: &ApiState, robot: &str) -> Result<(), ApiError> {
        if self.known_robots(state)?.contains(robot) { Ok(()) } else { Err(ApiError::unknown_robot(robot)) }
    }
}

fn counters(state: &ApiState, store: &Store) -> Result<Stats, ApiError> {
    Ok(match &state.live {
        Some(l) => l.stats(),
        None => Stats::from_records(&store.counters()?),
    })
}

/// Health: the store answers a read, and (on a running server) the ingest thread runs and its last
/// transaction committed. 200 with `"status": "ok"` when both hold, 503 with the failing part otherwise,
/// so a container healthcheck reports a server whose ingest stopped or whose store refuses writes.
async fn healthz(State(state): State<ApiState>) -> Response {
    let ingest = state.live.as_ref().and_then(|l| l.ingest_health());
    let path = state.store_path().to_path_buf();
    let store = tokio::task::spawn_blocking(move || Store::open_read_only(&path)?.keyframe_count(None))
        .await
        .map_err(ApiError::internal)
        .and_then(|r| r.map_err(ApiError::from));
    let ingest_ok = ingest.as_ref().is_none_or(|h| h.ok());
    let mut body = json!({
        "live": state.live.is_some(),
        "graph_version": state.snapshots.get().graph_version,
        "ingest": ingest.as_ref().map(|h| json!({
            "ok": ingest_ok,
            "running": h.running,
            "last_commit_ms": h.last_commit_ms,
            "consecutive_failures": h.consecutive_failures,
            "last_error": h.last_error,
        })),
    });
    let store_ok = match store {
        Ok(keyframes) => {
            body["keyframes"] = json!(keyframes);
            body["store"] = json!({ "ok": true, "keyframes": keyframes });
            true
        }
        Err(e) => {
            body["store"] = json!({ "ok": false, "error": e.code, "detail": e.detail });
            body["error"] = json!(e.code);
            body["detail"] = json!(e.detail);
            false
        }
    };
    let healthy = store_ok && ingest_ok;
    body["status"] = json!(if healthy { "ok" } else { "unavailable" });
    let code = if healthy { StatusCode::OK } else { StatusCode::SERVICE_UNAVAILABLE };
    (code, axum::Json(body)).into_response()
}

fn robot_json(view: &View, state: &ApiState, stats: &Stats, id: &str) -> Result<Value, ApiError> {
    let record = view.store.robots()?.into_iter().find(|r| r.robot == id);
    let live = view.live.as_ref().and_then(|l| l.robots.get(id));
    let maps = eval::map_index(&view.snapshot);
    let epochs = view.store.epochs(id)?;
    let mut epoch_ids: BTreeSet<u32> = epochs.iter().map(|e| e.epoch).collect();
    epoch_ids.extend(view.snapshot.maps.iter().filter(|m| m.id.robot == id).map(|m| m.id.epoch));
    let epochs_json: Vec<Value> = epoch_ids
        .iter()
        .map(|&epoch| {
            let e = epochs.iter().find(|e| e.epoch == epoch);
            let m = maps.get(&(id, epoch));
            json!({
                "epoch": epoch,
                "keyframes": e.map_or(0, |e| e.keyframes),
                "first_stamp": e.and_then(|e| e.first_stamp),
                "last_stamp": e.and_then(|e| e.last_stamp),
                "merged_map": m.map(|m| map_json(&m.merged)),
                "t_world_odom": m.map(|m| pose_json(&m.t_world_odom)),
            })
        })
        .collect();
    let connected = live.map(|l| l.connected).or(record.as_ref().map(|r| r.connected));
    let status = match connected {
        Some(true) => "connected",
        Some(false) => "disconnected",
        None if !epochs.is_empty() => "disconnected",
        None => "never_seen",
    };
    let last_seen_ms = live.map(|l| l.last_seen_ms).or(record.as_ref().map(|r| r.last_seen_ms)).filter(|&t| t > 0);
    let pose = live.and_then(|l| l.pose.clone()).or(record.as_ref().and_then(|r| r.pose.clone()));
    let hello = live.and_then(|l| l.hello.clone()).or(record.as_ref().and_then(|r| r.hello.clone()));
    let latest_pose = pose.map(|(epoch, frame, p)| {
        let world = maps.get(&(id, epoch)).map(|m| m.t_world_odom * p.t_odom_cam);
        json!({
            "epoch": epoch,
            "frame": frame,
            "stamp": p.stamp,
            "t_odom_cam": pose_json(&p.t_odom_cam),
            "t_world_cam": world.as_ref().map(pose_json),
        })
    });
    let latest_epoch = epoch_ids.iter().next_back().copied();
    let merged = latest_epoch.and_then(|e| maps.get(&(id, e))).map(|m| map_json(&m.merged));
    let truth = state.ground_truth();
    let gt = truth.trajectories.get(id).map(|t| json!({ "poses": t.len(), "source": truth.sources.get(id) }));
    let c = |name: &str| stats.get(id, name);
    Ok(json!({
        "id": id,
        "status": status,
        "connected": connected.unwrap_or(false),
        "last_seen_ms": last_seen_ms,
        "robot_type": hello.as_ref().map(|h| h.robot_type.clone()),
        "keyframes": view.store.keyframe_count(Some(id))?,
        "epochs": epochs_json,
        "merged_map": merged,
        "latest_pose": latest_pose,
        "ground_truth": gt,
        "link": {
            "received": c(stats::RECEIVED).messages,
            "received_bytes": c(stats::RECEIVED).bytes,
            "stored": c(stats::STORED).messages,
            "duplicate": c(stats::DUPLICATE).messages,
            "out_of_order": c(stats::OUT_OF_ORDER).messages,
            "rejected": stats.rejected_total(id).messages,
        },
    }))
}

async fn robots(State(state): State<ApiState>, q: Result<Query<HashMap<String, String>>, QueryRejection>) -> ApiResult {
    Params::new(q)?.finish()?;
    blocking(state, |state| {
        let view = View::open(state)?;
        let stats = counters(state, &view.store)?;
        let robots = view
            .known_robots(state)?
            .iter()
            .map(|id| robot_json(&view, state, &stats, id))
            .collect::<Result<Vec<_>, _>>()?;
        json_response(json!({
            "server_time_ms": now_ms(),
            "graph_version": view.snapshot.graph_version,
            "robots": robots,
        }))
    })
    .await
}

async fn robot(
    State(state): State<ApiState>,
    Path(id): Path<String>,
    q: Result<Query<HashMap<String, String>>, QueryRejection>,
) -> ApiResult {
    Params::new(q)?.finish()?;
    blocking(state, move |state| {
        let view = View::open(state)?;
        view.require_robot(state, &id)?;
        let stats = counters(state, &view.store)?;
        json_response(robot_json(&view, state, &stats, &id)?)
    })
    .await
}

fn tum_text(header: &str, t: &tum::Trajectory) -> String {
    let mut s = String::new();
    for line in header.lines() {
        let _ = writeln!(s, "# {line}");
    }
    s + &tum::format_tum(t)
}

async fn trajectory(
    State(state): State<ApiState>,
    Path(id): Path<String>,
    q: Result<Query<HashMap<String, String>>, QueryRejection>,
) -> ApiResult {
    let mut p = Params::new(q)?;
    let format = p.choice("format", &["json", "tum"])?;
    let frame: Frame = p.parse("frame", Frame::World)?;
    let source: PoseSource = p.parse("source", PoseSource::Optimised)?;
    let epoch: Option<u32> = match p.take("epoch") {
        None => None,
        Some(e) => Some(e.parse().map_err(|e| ApiError::bad_request(format!("parameter epoch: {e}")))?),
    };
    p.finish()?;
    blocking(state, move |state| {
        let view = View::open(state)?;
        view.require_robot(state, &id)?;
        let records = view.store.trajectory(&id, epoch)?;
        let mut t = eval::robot_trajectory(&id, &records, &view.snapshot, frame, source);
        if let Some(e) = epoch {
            t.poses.retain(|p| p.epoch == e);
        }
        if format == "tum" {
            let tum = t.to_tum().map_err(ApiError::internal)?;
            let header = format!(
                "robot {id} frame {} source {} graph_version {}\nT_{}_cam",
                frame.as_str(),
                t.source,
                view.snapshot.graph_version,
                frame.as_str()
            );
            return text_response("text/plain; charset=utf-8", tum_text(&header, &tum));
        }
        let poses: Vec<Value> = t
            .poses
            .iter()
            .map(|p| {
                let v = &p.pose.translation.vector;
                let q = p.pose.rotation.quaternion();
                json!({
                    "stamp": p.stamp,
                    "epoch": p.epoch,
                    "seq": p.seq,
                    "t": [v.x, v.y, v.z],
                    "q": [q.i, q.j, q.k, q.w],
                    "merged_map": p.merged.as_ref().map(map_label),
                })
            })
            .collect();
        json_response(json!({
            "robot": id,
            "frame": frame.as_str(),
            "source": t.source,
            "graph_version": view.snapshot.graph_version,
            "unplaced_epochs": t.unplaced_epochs,
            "poses": poses,
        }))
    })
    .await
}

async fn ground_truth(
    State(state): State<ApiState>,
    Path(id): Path<String>,
    q: Result<Query<HashMap<String, String>>, QueryRejection>,
) -> ApiResult {
    let mut p = Params::new(q)?;
    let format = p.choice("format", &["json", "tum"])?;
    p.finish()?;
    blocking(state, move |state| {
        let view = View::open(state)?;
        view.require_robot(state, &id)?;
        let truth = state.ground_truth();
        let Some(t) = truth.trajectories.get(&id) else {
            return Err(ApiError::new(
                StatusCode::NOT_FOUND,
                "no_ground_truth",
                format!("no ground truth for robot `{id}`"),
            ));
        };
        let source = truth.sources.get(&id).cloned().unwrap_or_default();
        if format == "tum" {
            return text_response(
                "text/plain; charset=utf-8",
                tum_text(&format!("robot {id} ground truth from {source}"), t),
            );
        }
        let poses: Vec<Value> = t
            .iter()
            .map(|(stamp, p)| {
                let v = &p.translation.vector;
                let q = p.rotation.quaternion();
                json!({ "stamp": stamp, "t": [v.x, v.y, v.z], "q": [q.i, q.j, q.k, q.w] })
            })
            .collect();
        json_response(json!({ "robot": id, "source": source, "poses": poses }))
    })
    .await
}

/// Checks `Authorization: Bearer <token>` against the configured token.
fn authorize(state: &ApiState, headers: &HeaderMap) -> Result<(), ApiError> {
    let Some(expected) = &state.token else {
        return Err(ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden",
            "uploads are disabled: the server configuration sets no [api] token",
        ));
    };
    let presented = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")))
        .map(str::trim);
    let Some(presented) = presented else {
        return Err(ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", "missing `Authorization: Bearer <token>`"));
    };
    // Compare every byte so the time taken does not tell how much of the token matched.
    let (a, b) = (presented.as_bytes(), expected.as_bytes());
    let same = a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0;
    if same { Ok(()) } else { Err(ApiError::new(StatusCode::FORBIDDEN, "forbidden", "wrong token")) }
}

async fn put_ground_truth(
    State(state): State<ApiState>,
    Path(id): Path<String>,
    headers: HeaderMap,
    q: Result<Query<HashMap<String, String>>, QueryRejection>,
    body: Result<Bytes, BytesRejection>,
) -> ApiResult {
    authorize(&state, &headers)?;
    Params::new(q)?.finish()?;
    let body = body.map_err(|e| ApiError::new(e.status(), "bad_body", e.body_text()))?;
    blocking(state, move |state| {
        let view = View::open(state)?;
        view.require_robot(state, &id)?;
        let t = tum::read_tum_from(&body[..], None).map_err(|e| ApiError {
            status: StatusCode::BAD_REQUEST,
            code: "bad_tum",
            detail: e.to_string(),
            line: e.line(),
        })?;
        let reply = json!({
            "robot": id,
            "poses": t.len(),
            "first_stamp": t.stamps().first(),
            "last_stamp": t.stamps().last(),
        });
        state.set_ground_truth(&id, t, "upload".into());
        json_response(reply)
    })
    .await
}

/// Snapshot points after filtering and re-downsampling, with compact map and robot tables.
struct MapPoints {
    merged_maps: Vec<MapId>,
    robots: Vec<String>,
    /// `(merged index, robot index, position)`.
    points: Vec<(usize, usize, [f64; 3])>,
    total: usize,
}

fn map_points(
    snapshot: &Snapshot,
    robots: Option<&BTreeSet<String>>,
    merged: Option<&MapId>,
    voxel: Option<f64>,
) -> MapPoints {
    let mut merged_maps: Vec<MapId> = Vec::new();
    let mut robot_names: Vec<String> = Vec::new();
    let mut selected = Vec::new();
    for p in &snapshot.points {
        // Indices from a snapshot that does not hold them are skipped, not trusted.
        let (Some(m), Some(r)) = (snapshot.maps.get(p.merged as usize), snapshot.robots.get(p.robot as usize)) else {
            continue;
        };
        if robots.is_some_and(|set| !set.contains(&r.robot)) || merged.is_some_and(|id| *id != m.id) {
            continue;
        }
        selected.push((m.id.clone(), r.robot.clone(), p.p));
    }
    let mut points = Vec::new();
    match voxel {
        None => {
            for (m, r, p) in selected {
                let mi = index(&mut merged_maps, m);
                let ri = index(&mut robot_names, r);
                points.push((mi, ri, p));
            }
        }
        Some(v) => {
            // One point per (merged map, robot, voxel): the centroid, so re-downsampling never moves
            // the map by more than half a voxel.
            let mut cells: BTreeMap<(MapId, String, [i64; 3]), ([f64; 3], usize)> = BTreeMap::new();
            for (m, r, p) in selected {
                let cell = [(p[0] / v).floor() as i64, (p[1] / v).floor() as i64, (p[2] / v).floor() as i64];
                let e = cells.entry((m, r, cell)).or_insert(([0.0; 3], 0));
                for k in 0..3 {
                    e.0[k] += p[k];
                }
                e.1 += 1;
            }
            for ((m, r, _), (sum, n)) in cells {
                let mi = index(&mut merged_maps, m);
                let ri = index(&mut robot_names, r);
                let n = n as f64;
                points.push((mi, ri, [sum[0] / n, sum[1] / n, sum[2] / n]));
            }
        }
    }
    let total = points.len();
    MapPoints { merged_maps, robots: robot_names, points, total }
}

/// Position of `x` in `v`, appended if absent.
fn index<T: PartialEq>(v: &mut Vec<T>, x: T) -> usize {
    match v.iter().position(|y| *y == x) {
        Some(i) => i,
        None => {
            v.push(x);
            v.len() - 1
        }
    }
}

async fn map(State(state): State<ApiState>, q: Result<Query<HashMap<String, String>>, QueryRejection>) -> ApiResult {
    let mut p = Params::new(q)?;
    let format = p.choice("format", &["json", "ply"])?;
    let voxel = match p.take("voxel") {
        None => None,
        Some(v) => match v.parse::<f64>() {
            Ok(v) if v.is_finite() && v > 0.0 => Some(v),
            _ => {
                return Err(ApiError::bad_request(format!(
                    "parameter voxel: `{v}` is not a positive number of metres"
                )));
            }
        },
    };
    let robots: Option<BTreeSet<String>> =
        p.take("robot").map(|r| r.split(',').filter(|s| !s.is_empty()).map(str::to_string).collect());
    let merged = match p.take("merged") {
        None => None,
        Some(m) => Some(
            parse_map_label(&m)
                .ok_or_else(|| ApiError::bad_request(format!("parameter merged: `{m}` is not `robot:epoch`")))?,
        ),
    };
    let max_points: Option<usize> = match p.take("max_points") {
        None => None,
        Some(n) => match n.parse::<usize>() {
            Ok(n) if n > 0 => Some(n),
            _ => return Err(ApiError::bad_request(format!("parameter max_points: `{n}` is not a positive integer"))),
        },
    };
    let encoding = p.choice("encoding", &["binary", "ascii"])?;
    p.finish()?;
    blocking(state, move |state| {
        let view = View::open(state)?;
        if let Some(set) = &robots {
            let known = view.known_robots(state)?;
            if let Some(r) = set.iter().find(|r| !known.contains(*r)) {
                return Err(ApiError::unknown_robot(r));
            }
        }
        if let Some(m) = &merged
            && !view.snapshot.maps.iter().any(|x| x.merged == *m)
        {
            return Err(ApiError::not_found(format!("no merged map `{}`", map_label(m))));
        }
        let mut mp = map_points(&view.snapshot, robots.as_ref(), merged.as_ref(), voxel);
        if let Some(max) = max_points
            && mp.points.len() > max
        {
            // Every k-th point: deterministic, and spread over the whole map since points are in
            // (map, robot, voxel) order.
            let k = mp.points.len().div_ceil(max);
            mp.points = mp.points.into_iter().step_by(k).collect();
        }
        if format == "ply" {
            let cloud = PointCloud {
                points: mp.points.iter().map(|p| p.2).collect(),
                colors: Some(mp.points.iter().map(|p| af_common::ply::robot_color(p.1)).collect()),
            };
            let mut out = Vec::new();
            let enc = if encoding == "ascii" { PlyFormat::Ascii } else { PlyFormat::BinaryLittleEndian };
            ply::write_ply(&mut out, &cloud, enc, PlyScalar::Float).map_err(ApiError::internal)?;
            return Ok((
                [
                    (header::CONTENT_TYPE, "application/octet-stream"),
                    (header::CONTENT_DISPOSITION, "attachment; filename=\"map.ply\""),
                ],
                out,
            )
                .into_response());
        }
        // Coordinates in float precision: ample for a map and half the text.
        let xyz: Vec<[f32; 3]> = mp.points.iter().map(|p| [p.2[0] as f32, p.2[1] as f32, p.2[2] as f32]).collect();
        json_response(json!({
            "graph_version": view.snapshot.graph_version,
            "voxel": voxel,
            "total": mp.total,
            "count": xyz.len(),
            "merged_maps": mp.merged_maps.iter().map(map_label).collect::<Vec<_>>(),
            "robots": mp.robots,
            "points": xyz,
            "merged": mp.points.iter().map(|p| p.0).collect::<Vec<_>>(),
            "robot": mp.points.iter().map(|p| p.1).collect::<Vec<_>>(),
        }))
    })
    .await
}

const LOOP_STATUSES: [LoopStatus; 4] =
    [LoopStatus::Accepted, LoopStatus::Pending, LoopStatus::RejectedConsistency, LoopStatus::RejectedGraph];

async fn loops(State(state): State<ApiState>, q: Result<Query<HashMap<String, String>>, QueryRejection>) -> ApiResult {
    Params::new(q)?.finish()?;
    let s = state.snapshots.get();
    let maps = eval::map_index(&s);
    let keyframe = |k: &KeyframeKey| s.keyframes.binary_search_by(|x| x.key.cmp(k)).ok().map(|i| &s.keyframes[i]);
    let merged_of = |k: &KeyframeKey| maps.get(&(k.robot.as_str(), k.epoch)).map(|m| m.merged.clone());
    let loops: Vec<Value> = s
        .loops
        .iter()
        .map(|l| {
            let (mf, mt) = (merged_of(&l.from), merged_of(&l.to));
            // Positions only when both ends are in one world frame, so a drawn line means something.
            let same = mf.is_some() && mf == mt;
            let pos = |k: &KeyframeKey| {
                keyframe(k).filter(|_| same).map(|k| {
                    let v = k.t_world_cam.translation.vector;
                    json!([v.x, v.y, v.z])
                })
            };
            json!({
                "from": l.from,
                "to": l.to,
                "inter_robot": l.inter_robot,
                "status": l.status.as_str(),
                "inliers": l.inliers,
                "t_from_to": pose_json(&l.t_from_to),
                "merged_map": if same { mf.as_ref().map(map_label) } else { None },
                "from_position": pos(&l.from),
                "to_position": pos(&l.to),
            })
        })
        .collect();
    json_response(json!({ "graph_version": s.graph_version, "loops": loops }))
}

async fn graph(State(state): State<ApiState>, q: Result<Query<HashMap<String, String>>, QueryRejection>) -> ApiResult {
    Params::new(q)?.finish()?;
    let s = state.snapshots.get();
    let mut merged: BTreeMap<MapId, (Vec<Value>, BTreeSet<String>, usize)> = BTreeMap::new();
    for m in &s.maps {
        let e = merged.entry(m.merged.clone()).or_default();
        e.0.push(map_json(&m.id));
        e.1.insert(m.id.robot.clone());
        e.2 += m.keyframes;
    }
    let mut by_status = serde_json::Map::new();
    for st in LOOP_STATUSES {
        by_status.insert(st.as_str().into(), s.loops.iter().filter(|l| l.status == st).count().into());
    }
    json_response(json!({
        "graph_version": s.graph_version,
        "stats": s.stats,
        "keyframes": s.keyframes.len(),
        "points": s.points.len(),
        "loops": by_status,
        "maps": s.maps.iter().map(|m| json!({
            "id": map_json(&m.id),
            "merged": map_json(&m.merged),
            "t_world_odom": pose_json(&m.t_world_odom),
            "keyframes": m.keyframes,
        })).collect::<Vec<_>>(),
        "merged_maps": merged.iter().map(|(id, (maps, robots, kf))| json!({
            "id": map_json(id),
            "maps": maps,
            "robots": robots,
            "keyframes": kf,
        })).collect::<Vec<_>>(),
    }))
}

async fn ate(State(state): State<ApiState>, q: Result<Query<HashMap<String, String>>, QueryRejection>) -> ApiResult {
    let mut p = Params::new(q)?;
    let align: Alignment = p.parse("align", Alignment::Se3)?;
    let max_diff: f64 = p.parse("max_diff", af_common::tum::DEFAULT_MAX_DIFF)?;
    if !(max_diff.is_finite() && max_diff >= 0.0) {
        return Err(ApiError::bad_request("parameter max_diff: must be a finite number of seconds >= 0"));
    }
    let source: PoseSource = p.parse("source", PoseSource::Optimised)?;
    let format = p.choice("format", &["json", "text"])?;
    p.finish()?;
    blocking(state, move |state| {
        let view = View::open(state)?;
        let opts = af_common::metrics::EvalOptions { align, max_diff, ..Default::default() };
        let robots = view.known_robots(state)?;
        let table = eval::store_ate_table(&view.store, &view.snapshot, &state.ground_truth(), robots, source, &opts)?;
        if format == "text" {
            return text_response("text/plain; charset=utf-8", table.to_string());
        }
        let mut v = serde_json::to_value(&table).map_err(ApiError::internal)?;
        v["graph_version"] = view.snapshot.graph_version.into();
        v["source"] = source.as_str().into();
        json_response(v)
    })
    .await
}

fn escape_label(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

async fn metrics(State(state): State<ApiState>) -> ApiResult {
    blocking(state, |state| {
        let store = Store::open_read_only(state.store_path())?;
        let stats = counters(state, &store)?;
        let s = state.snapshots.get();
        let mut out = String::new();
        let family = |out: &mut String, name: &str, kind: &str, help: &str| {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}");
        };
        family(&mut out, "af_keyframes_stored", "gauge", "Keyframes in the store, by robot.");
        let mut robots: BTreeSet<String> = store.all_epochs()?.into_iter().map(|(r, _)| r).collect();
        robots.extend(store.robots()?.into_iter().map(|r| r.robot));
        for r in &robots {
            let _ = writeln!(
                out,
                "af_keyframes_stored{{robot=\"{}\"}} {}",
                escape_label(r),
                store.keyframe_count(Some(r))?
            );
        }
        family(
            &mut out,
            "af_link_messages_total",
            "counter",
            "Fleet-link messages by robot and counter (received, stored, duplicate, ...).",
        );
        let records = stats.records();
        for c in records.iter().filter(|c| !c.counter.starts_with("rejected:")) {
            let _ = writeln!(
                out,
                "af_link_messages_total{{robot=\"{}\",counter=\"{}\"}} {}",
                escape_label(&c.robot),
                escape_label(&c.counter),
                c.messages
            );
        }
        family(&mut out, "af_link_bytes_total", "counter", "Fleet-link message bytes by robot and counter.");
        for c in records.iter().filter(|c| !c.counter.starts_with("rejected:")) {
            let _ = writeln!(
                out,
                "af_link_bytes_total{{robot=\"{}\",counter=\"{}\"}} {}",
                escape_label(&c.robot),
                escape_label(&c.counter),
                c.bytes
            );
        }
        family(&mut out, "af_link_rejected_total", "counter", "Fleet-link messages rejected, by robot and reason.");
        for c in records.iter().filter(|c| c.counter.starts_with("rejected:")) {
            let reason = c.counter.trim_start_matches("rejected:");
            let _ = writeln!(
                out,
                "af_link_rejected_total{{robot=\"{}\",reason=\"{}\"}} {}",
                escape_label(&c.robot),
                escape_label(reason),
                c.messages
            );
        }
        if let Some(live) = &state.live {
            let view = live.fleet_view();
            family(&mut out, "af_robots_connected", "gauge", "Robots whose liveliness token is present.");
            let _ = writeln!(out, "af_robots_connected {}", view.robots.values().filter(|r| r.connected).count());
        }
        family(&mut out, "af_loops", "gauge", "Loop closures in the current map, by status.");
        for st in LOOP_STATUSES {
            let _ = writeln!(
                out,
                "af_loops{{status=\"{}\"}} {}",
                st.as_str(),
                s.loops.iter().filter(|l| l.status == st).count()
            );
        }
        let g = &s.stats;
        let gauges: [(&str, &str, f64); 8] = [
            ("af_graph_version", "Graph version of the current map snapshot.", s.graph_version as f64),
            ("af_graph_nodes", "Pose-graph nodes.", g.nodes as f64),
            ("af_graph_edges", "Pose-graph edges.", g.edges as f64),
            ("af_graph_chi2", "Pose-graph chi2 after the last optimisation.", g.chi2),
            ("af_graph_last_optimise_seconds", "Duration of the last optimisation.", g.last_optimise_ms / 1000.0),
            ("af_graph_last_iterations", "Iterations of the last optimisation.", g.last_iterations as f64),
            ("af_map_points", "Points in the merged maps.", s.points.len() as f64),
            (
                "af_merged_maps",
                "Merged maps (connected sets of robot epochs).",
                s.maps.iter().map(|m| &m.merged).collect::<BTreeSet<_>>().len() as f64,
            ),
        ];
        for (name, help, v) in gauges {
            family(&mut out, name, "gauge", help);
            let _ = writeln!(out, "{name} {v}");
        }
        let totals: [(&str, &str, u64); 3] = [
            ("af_graph_optimisations_total", "Pose-graph optimisations run.", g.optimisations),
            ("af_place_candidates_total", "Loop candidates proposed by place recognition.", g.candidates),
            ("af_place_verified_total", "Loop candidates that passed geometric verification.", g.verified),
        ];
        for (name, help, v) in totals {
            family(&mut out, name, "counter", help);
            let _ = writeln!(out, "{name} {v}");
        }
        text_response("text/plain; version=0.0.4; charset=utf-8", out)
    })
    .await
}
