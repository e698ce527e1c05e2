//! The server's mapping: keyframe store, place-recognition database and the one shared pose graph of the
//! fleet.
//!
//! # Maps and merged maps
//! A map is the odom frame of one robot epoch ([`MapId`]). Maps known to share a frame form a merged map
//! (union-find); its id is the smallest `MapId` of the set. Its world frame is
//! - the fleet's world when it holds a robot whose start is known (`known` in [`Mapper::add_robot`]): the
//!   first keyframe of every such map is held at `T_world_odom * T_odom_cam`;
//! - otherwise the odom frame of its smallest map: that map's first keyframe is held at its odom pose.
//!
//! Every keyframe is a node of one [`PoseGraph3`] (poses `T_world_cam` in its merged map's world), linked
//! to the previous keyframe of its epoch by the agent's odometry edge, a known inlier. When the edge's
//! target is not stored (lost, or arriving later), the keyframe is linked to the epoch's latest earlier
//! keyframe through the agent's odom poses with the fallback information of [`crate::config::GraphConfig`]
//! ([`AddReport::odometry_fallback`]), so one missing keyframe does not cut off the rest of the epoch.
//!
//! # Loops
//! Each new keyframe queries the [`Database`]; candidates are verified geometrically ([`crate::verify`]).
//! A verified loop between keyframes of
//! - one merged map goes into the pose graph at once; the robust optimisation (GNC-TLS, odometry known
//!   inliers) decides, and loops it rejects get [`LoopStatus::RejectedGraph`];
//! - two merged maps A and B stays [`LoopStatus::Pending`]: one loop alone could be perceptual aliasing,
//!   which verification cannot tell from a revisit (a repeated pattern is geometrically perfect). Each
//!   loop implies a transform `T_A_B`; when a second loop between the same two merged maps is independent
//!   (its places, the inlier centroids, at least `merge.min_independent_distance` from the first's in both
//!   maps) and implies the same transform within the tolerances of [`MergeConfig`] (evaluated at the
//!   loops' places and widened with the distance between them, for drift), the maps merge: B's poses are
//!   moved into A's world with the newer loop's transform (or A into B's when B holds the fleet world or
//!   the smaller map), and every pending loop now inside one merged map is re-checked against the moved
//!   poses with the same tolerances: consistent ones go into the graph as `Accepted`, the others become
//!   [`LoopStatus::RejectedConsistency`]. Later loops then refine the relative placement in the graph.
//!
//! # Incremental optimisation
//! Re-judging every loop with GNC on every [`Mapper::optimise`] costs a full graduated schedule over the
//! whole graph (tens of linearisations); at thousands of keyframes that dominates. So the robust solve is
//! incremental: loops judged by an earlier solve keep their decision (inliers are held as known inliers,
//! rejected loops are switched off by a negligible kernel) and only the loop edges added since the last
//! solve are judged: a warm-started solve of at most `graph.incremental_iterations` linearisations (the
//! graph converges over successive calls), after which the new edges are inliers when each one's squared
//! error is within `graph.gnc_threshold` (GNC's own early exit), and GNC judges them (only them)
//! otherwise. The warm-started solve does not factorise the graph either while it can avoid it: the
//! optimiser holds the Cholesky factor of an earlier solve and borders it with the keyframes and edges
//! added since ([`af_graph::Optimizer`], "Extending the held factor"; `graph.incremental_extension` bounds the
//! border), so a new keyframe with its loops costs triangular solves, not a symbolic analysis and a
//! factorisation of thousands of poses. The full GNC, re-judging every
//! loop from scratch, still runs
//! - when `max(graph.full_gnc_every, graph.full_gnc_fraction * loop edges)` loop edges were added since the
//!   last full GNC (its cost grows with the graph, so its period does too);
//! - when a held decision disagrees with the incremental solution (a held inlier's squared error above
//!   `graph.gnc_threshold`, or a rejected loop's within it): new evidence contradicts an old decision;
//! - when a merged map would be held together only by rejected loops (the full GNC then fixes a gauge
//!   per part; the negligible kernel would leave the part nearly free).
//!
//! # Corrections
//! `T_world_odom` of a map is taken at its latest keyframe, `T_world_cam * T_odom_cam^-1`: after an
//! optimisation the odom frame is no longer rigidly placed, and the latest keyframe is where the robot is.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;
use std::time::Instant;

use af_common::config::CameraIntrinsics;
use af_common::protocol::{Hello, Keyframe, KeyframeId};
use af_common::se3;
use af_graph::{Edge, GncOptions, GraphError, Kernel, NodeKey, Optimizer, OptimizerOptions, PoseGraph3};
use nalgebra::{Isometry3, Matrix6, Point3, Vector3};
use serde::Serialize;

use crate::config::{MapperConfig, MergeConfig};
use crate::database::Database;
use crate::snapshot::{
    GraphStats, KeyframeKey, KeyframePose, LoopInfo, LoopStatus, MapId, MapInfo, MapPoint, RobotInfo, Snapshot,
};
use crate::verify::{Rejection, View, verify, view_consistency};
use crate::vocab::{BowVector, Descriptor, Vocabulary};

#[derive(Debug, thiserror::Error)]
pub enum MapError {
    #[error("unknown robot {0:?} (no hello yet)")]
    UnknownRobot(String),
    #[error("robot {robot:?}: keyframe ({epoch}, {seq}) already stored")]
    DuplicateKeyframe { robot: String, epoch: u32, seq: u64 },
    #[error("robot {robot:?}: keyframe ({epoch}, {seq}): {reason}")]
    InvalidKeyframe { robot: String, epoch: u32, seq: u64, reason: String },
    #[error("bad vocabulary: {0}")]
    BadVocabulary(String),
    #[error("too many robots for the pose graph's keys")]
    TooManyRobots,
    #[error("pose graph: {0}")]
    Graph(#[from] GraphError),
}

/// What one [`Mapper::add_keyframe`] did.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct AddReport {
    /// Place-recognition candidates proposed and verified.
    pub candidates: usize,
    pub verified: usize,
    /// Verification failures by reason.
    pub rejections: Vec<Rejection>,
    /// The keyframe's odometry edge pointed at a keyframe that is not stored (lost, or not yet arrived);
    /// it was linked to the epoch's latest earlier keyframe through the odom poses instead.
    pub odometry_fallback: bool,
    /// Indices into the mapper's loops of the loops this keyframe closed.
    pub loops: Vec<usize>,
    /// Merges this keyframe caused: the two merged maps' ids before the merge.
    pub merges: Vec<(MapId, MapId)>,
    /// Pending loops a merge resolved (now `Accepted` or `RejectedConsistency`).
    pub resolved: Vec<usize>,
}

/// What one [`Mapper::optimise`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct OptimiseReport {
    pub graph_version: u64,
    pub iterations: usize,
    pub chi2: f64,
    /// Loops newly rejected and newly re-admitted by the robust solve.
    pub rejected: Vec<usize>,
    pub readmitted: Vec<usize>,
    /// Whether every loop was re-judged (the full GNC, see the module docs) rather than only the new ones.
    pub full_gnc: bool,
    pub time_ms: f64,
}

/// Where a map's odom frame is in its merged map's world.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapCorrection {
    pub epoch: u32,
    pub merged: MapId,
    pub t_world_odom: Isometry3<f64>,
}

/// `(merged map index, robot index, voxel)` of a snapshot point.
type VoxelKey = (u32, u16, [i64; 3]);

struct Kf {
    key: KeyframeKey,
    node: NodeKey,
    map: usize,
    position: u32,
    stamp: f64,
    t_odom_cam: Isometry3<f64>,
    /// Features with a point, for verification and the map points.
    descriptors: Vec<Descriptor>,
    points: Vec<Vector3<f64>>,
    nodes: Vec<u32>,
    bow: BowVector,
    camera: CameraIntrinsics,
}

struct Map {
    id: MapId,
    keyframes: Vec<usize>,
    by_seq: BTreeMap<u64, usize>,
    known: Option<Isometry3<f64>>,
}

struct Robot {
    info: RobotInfo,
    index: u32,
    known: Option<Isometry3<f64>>,
    maps: BTreeMap<u32, usize>,
}

struct Loop {
    from: usize,
    to: usize,
    t_from_to: Isometry3<f64>,
    information: Matrix6<f64>,
    inliers: usize,
    /// Inlier centroid in the `from` and `to` camera frames.
    centroid_from: Vector3<f64>,
    centroid_to: Vector3<f64>,
    /// RMS distance of the inliers from their centroid.
    extent: f64,
    /// [`crate::verify::ViewConsistency::ratio`] of the loop's two keyframes.
    view_consistency: f64,
    status: LoopStatus,
    edge: Option<usize>,
    /// Its edge's inlier decision was made by a graph solve (see "Incremental optimisation").
    judged: bool,
}

/// The mapping state (see the module docs).
pub struct Mapper {
    config: MapperConfig,
    vocab: Arc<Vocabulary>,
    db: Database,
    graph: PoseGraph3,
    optimizer: Optimizer<6>,
    robots: BTreeMap<String, Robot>,
    maps: Vec<Map>,
    /// Union-find over maps.
    parent: Vec<usize>,
    keyframes: Vec<Kf>,
    loops: Vec<Loop>,
    /// Indices of the loops with status `Pending`, oldest first.
    pending: Vec<usize>,
    stats: GraphStats,
    graph_version: u64,
    loop_edges: usize,
    /// Loop edges added since the last full GNC.
    since_full_gnc: usize,
}

impl Mapper {
    pub fn new(config: MapperConfig, vocab: Arc<Vocabulary>) -> Result<Mapper, MapError> {
        if vocab.num_words() == 0 {
            return Err(MapError::BadVocabulary("it has no words".into()));
        }
        if config.verify.match_level > vocab.levels() {
            return Err(MapError::BadVocabulary(format!(
                "verify.match_level = {} but the vocabulary has {} levels",
                config.verify.match_level,
                vocab.levels()
            )));
        }
        let options = OptimizerOptions {
            max_iterations: config.graph.max_iterations,
            max_extension: config.graph.incremental_extension,
            ..Default::default()
        };
        Ok(Mapper {
            db: Database::new(config.database.clone(), vocab.num_words()),
            config,
            vocab,
            graph: PoseGraph3::new(),
            optimizer: Optimizer::new(options),
            robots: BTreeMap::new(),
            maps: Vec::new(),
            parent: Vec::new(),
            keyframes: Vec::new(),
            loops: Vec::new(),
            pending: Vec::new(),
            stats: GraphStats::default(),
            graph_version: 0,
            loop_edges: 0,
            since_full_gnc: 0,
        })
    }

    pub fn config(&self) -> &MapperConfig {
        &self.config
    }

    /// Changes `graph.incremental_extension` (0: factorise on every optimisation), e.g. to compare both.
    pub fn set_incremental_extension(&mut self, nodes: usize) {
        self.config.graph.incremental_extension = nodes;
        self.optimizer.options.max_extension = nodes;
    }

    /// Continues the version count (e.g. from a store after a restart).
    pub fn set_graph_version(&mut self, version: u64) {
        self.graph_version = self.graph_version.max(version);
    }

    /// Registers a robot, or updates its description when it says hello again. `known` is `T_world_odom`
    /// of its epoch 0 when the fleet configuration gives its start (it is then in the fleet's world from
    /// the start); it is only taken on the first hello.
    pub fn add_robot(&mut self, robot: &str, hello: &Hello, known: Option<Isometry3<f64>>) -> Result<(), MapError> {
        let info = RobotInfo {
            robot: robot.to_string(),
            robot_type: hello.robot_type.clone(),
            footprint: hello.footprint,
            t_base_cam: hello.t_base_cam,
        };
        if let Some(r) = self.robots.get_mut(robot) {
            r.info = info;
            return Ok(());
        }
        let index = u32::try_from(self.robots.len()).map_err(|_| MapError::TooManyRobots)?;
        self.robots.insert(robot.to_string(), Robot { info, index, known, maps: BTreeMap::new() });
        Ok(())
    }

    fn root(&self, mut m: usize) -> usize {
        while self.parent[m] != m {
            m = self.parent[m];
        }
        m
    }

    fn members(&self, root: usize) -> Vec<usize> {
        (0..self.maps.len()).filter(|&m| self.root(m) == root).collect()
    }

    fn set_known(&self, root: usize) -> bool {
        self.members(root).iter().any(|&m| self.maps[m].known.is_some())
    }

    /// Smallest `MapId` of a set.
    fn merged_id(&self, root: usize) -> usize {
        let mut members = self.members(root);
        members.sort_by(|&a, &b| self.maps[a].id.cmp(&self.maps[b].id));
        members[0]
    }

    /// Holds the right first keyframes of a set fixed (see the module docs).
    fn refresh_gauge(&mut self, root: usize) -> Result<(), MapError> {
        let members = self.members(root);
        let known = members.iter().any(|&m| self.maps[m].known.is_some());
        let smallest = self.merged_id(root);
        for &m in &members {
            let Some(&first) = self.maps[m].keyframes.first() else {
                continue;
            };
            let fixed = if known { self.maps[m].known.is_some() } else { m == smallest };
            self.graph.set_fixed(self.keyframes[first].node, fixed)?;
        }
        Ok(())
    }

    fn pose(&self, kf: usize) -> Isometry3<f64> {
        self.graph.pose(self.keyframes[kf].node).copied().unwrap_or_else(Isometry3::identity)
    }

    /// `T_world_odom` of a map at its latest keyframe (identity, or its known start, before any).
    fn t_world_odom(&self, m: usize) -> Isometry3<f64> {
        match self.maps[m].keyframes.last() {
            Some(&k) => self.pose(k) * self.keyframes[k].t_odom_cam.inverse(),
            None => self.maps[m].known.unwrap_or_else(Isometry3::identity),
        }
    }

    /// Adds a keyframe: its node and odometry edge, then place recognition, verification and loop
    /// acceptance (see the module docs). The graph is not optimised here; call [`Mapper::optimise`].
    pub fn add_keyframe(&mut self, robot: &str, id: KeyframeId, keyframe: &Keyframe) -> Result<AddReport, MapError> {
        let r = self.robots.get(robot).ok_or_else(|| MapError::UnknownRobot(robot.to_string()))?;
        let invalid = |reason: String| MapError::InvalidKeyframe {
            robot: robot.to_string(),
            epoch: id.epoch,
            seq: id.seq,
            reason,
        };
        let t = &keyframe.t_odom_cam;
        if !(t.translation.vector.iter().all(|v| v.is_finite()) && t.rotation.coords.iter().all(|v| v.is_finite())) {
            return Err(invalid("non-finite pose".into()));
        }
        let existing = r.maps.get(&id.epoch).copied();
        if let Some(m) = existing
            && self.maps[m].by_seq.contains_key(&id.seq)
        {
            return Err(MapError::DuplicateKeyframe { robot: robot.to_string(), epoch: id.epoch, seq: id.seq });
        }
        if let Some(o) = &keyframe.odometry
            && o.prev_seq >= id.seq
        {
            return Err(invalid(format!("odometry edge to seq {}, not an earlier keyframe", o.prev_seq)));
        }
        // The odometry edge as sent, or, when its target never arrived (or none was sent mid-epoch), a link
        // to the epoch's latest earlier keyframe through the odom poses with the fallback information: one
        // lost keyframe must not cut the rest of the epoch off.
        let measured = keyframe.odometry.as_ref().and_then(|o| {
            let p = existing.and_then(|m| self.maps[m].by_seq.get(&o.prev_seq).copied())?;
            Some((p, o.t_prev_cur, o.information))
        });
        let odometry_fallback = measured.is_none() && keyframe.odometry.is_some();
        let prev = match measured {
            Some(x) => Some(x),
            None => existing.and_then(|m| self.maps[m].by_seq.range(..id.seq).next_back().map(|(_, &p)| p)).map(|p| {
                let g = &self.config.graph;
                let mut info = Matrix6::zeros();
                for i in 0..3 {
                    info[(i, i)] = 1.0 / g.fallback_odometry_translation.powi(2);
                    info[(i + 3, i + 3)] = 1.0 / g.fallback_odometry_rotation_deg.to_radians().powi(2);
                }
                (p, self.keyframes[p].t_odom_cam.inv_mul(t), info)
            }),
        };
        let robot_index = r.index;
        let robot_known = if id.epoch == 0 { r.known } else { None };

        // The map, created on its first keyframe.
        let m = match existing {
            Some(m) => m,
            None => {
                let m = self.maps.len();
                self.maps.push(Map {
                    id: MapId { robot: robot.to_string(), epoch: id.epoch },
                    keyframes: Vec::new(),
                    by_seq: BTreeMap::new(),
                    known: robot_known,
                });
                self.parent.push(m);
                // Maps with known starts share the fleet world from the start.
                if robot_known.is_some()
                    && let Some(other) = (0..m).find(|&o| self.maps[o].known.is_some())
                {
                    let root = self.root(other);
                    self.parent[m] = root;
                }
                if let Some(rb) = self.robots.get_mut(robot) {
                    rb.maps.insert(id.epoch, m);
                }
                m
            }
        };

        // Features.
        let all: Vec<Descriptor> = keyframe.features.iter().map(|f| f.descriptor).collect();
        let (bow, all_nodes) = self.vocab.transform_with_nodes(&all, self.config.verify.match_level);
        let mut descriptors = Vec::new();
        let mut points = Vec::new();
        let mut nodes = Vec::new();
        for (i, f) in keyframe.features.iter().enumerate() {
            if let Some(p) = f.point_cam(&keyframe.camera)
                && p.iter().all(|v| v.is_finite())
                && p.z > 0.0
            {
                descriptors.push(f.descriptor);
                points.push(p);
                nodes.push(all_nodes[i]);
            }
        }

        // Node and odometry edge.
        let node = NodeKey::new(robot_index, id.epoch, id.seq);
        let initial = match &prev {
            Some((p, rel, _)) => self.pose(*p) * rel,
            None => self.t_world_odom(m) * t,
        };
        self.graph.add_node(node, initial)?;
        if let Some((p, rel, info)) = prev {
            let mut edge = Edge::new(self.keyframes[p].node, node, rel, info);
            edge.known_inlier = true;
            if let Err(e) = self.graph.add_edge(edge) {
                return Err(invalid(format!("odometry edge: {e}")));
            }
        }
        let k = self.keyframes.len();
        let position = self.maps[m].keyframes.len() as u32;
        let prev_bow = self.maps[m].keyframes.last().map(|&p| self.keyframes[p].bow.clone());
        self.keyframes.push(Kf {
            key: KeyframeKey { robot: robot.to_string(), epoch: id.epoch, seq: id.seq },
            node,
            map: m,
            position,
            stamp: keyframe.stamp,
            t_odom_cam: *t,
            descriptors,
            points,
            nodes,
            bow,
            camera: keyframe.camera,
        });
        self.maps[m].keyframes.push(k);
        self.maps[m].by_seq.insert(id.seq, k);
        if position == 0 {
            let root = self.root(m);
            self.refresh_gauge(root)?;
        }

        // Place recognition and verification.
        let mut report = AddReport { odometry_fallback, ..Default::default() };
        let candidates = self.db.query(m as u32, position, &self.keyframes[k].bow, prev_bow.as_ref());
        report.candidates = candidates.len();
        self.stats.candidates += candidates.len() as u64;
        for c in candidates {
            let cand = c.id as usize;
            match self.verify_pair(k, cand) {
                Ok(v) => {
                    let view = self.view_consistency(k, cand, &v.t_query_cand);
                    report.verified += 1;
                    self.stats.verified += 1;
                    let l = self.loops.len();
                    self.loops.push(Loop {
                        from: k,
                        to: cand,
                        t_from_to: v.t_query_cand,
                        information: v.information,
                        inliers: v.inliers,
                        centroid_from: v.centroid_query,
                        centroid_to: v.t_query_cand.inverse_transform_point(&Point3::from(v.centroid_query)).coords,
                        extent: v.extent,
                        view_consistency: view,
                        status: LoopStatus::Pending,
                        edge: None,
                        judged: false,
                    });
                    report.loops.push(l);
                    self.accept(l, &mut report)?;
                }
                Err(reason) => report.rejections.push(reason),
            }
        }
        let bow = self.keyframes[k].bow.clone();
        self.db.add(k as u32, m as u32, position, &bow);
        Ok(report)
    }

    fn verify_pair(&self, query: usize, cand: usize) -> Result<crate::verify::Verified, Rejection> {
        let q = &self.keyframes[query];
        let c = &self.keyframes[cand];
        let map = &self.maps[c.map];
        let n = self.config.verify.neighbours as usize;
        let pos = c.position as usize;
        let lo = pos.saturating_sub(n);
        let hi = (pos + n).min(map.keyframes.len().saturating_sub(1));
        let t_odom_c_inv = c.t_odom_cam.inverse();
        let views: Vec<(Isometry3<f64>, View)> = (lo..=hi)
            .map(|p| {
                let nb = &self.keyframes[map.keyframes[p]];
                (
                    t_odom_c_inv * nb.t_odom_cam,
                    View { descriptors: &nb.descriptors, points: &nb.points, nodes: Some(&nb.nodes) },
                )
            })
            .collect();
        let qv = View { descriptors: &q.descriptors, points: &q.points, nodes: Some(&q.nodes) };
        let seed = (query as u64) << 32 | cand as u64;
        verify(&qv, &views, &self.config.verify, seed)
    }

    /// A keyframe's view first (identity), then its temporal neighbours' moved into its camera frame
    /// through the odometry.
    fn with_neighbours(&self, k: usize) -> Vec<(Isometry3<f64>, View<'_>)> {
        let kf = &self.keyframes[k];
        let map = &self.maps[kf.map];
        let n = self.config.verify.neighbours as usize;
        let pos = kf.position as usize;
        let lo = pos.saturating_sub(n);
        let hi = (pos + n).min(map.keyframes.len().saturating_sub(1));
        let inv = kf.t_odom_cam.inverse();
        fn view(x: &Kf) -> View<'_> {
            View { descriptors: &x.descriptors, points: &x.points, nodes: None }
        }
        let mut out = vec![(Isometry3::identity(), view(kf))];
        for p in lo..=hi {
            if p == pos {
                continue;
            }
            let nb = &self.keyframes[map.keyframes[p]];
            out.push((inv * nb.t_odom_cam, view(nb)));
        }
        out
    }

    /// The view-consistency ratio of a verified `T_query_cand` (see [`crate::verify::view_consistency`]).
    fn view_consistency(&self, query: usize, cand: usize, t_query_cand: &Isometry3<f64>) -> f64 {
        let (qv, cv) = (self.with_neighbours(query), self.with_neighbours(cand));
        view_consistency(
            (&qv, &self.keyframes[query].camera),
            (&cv, &self.keyframes[cand].camera),
            t_query_cand,
            &self.config.verify,
        )
        .ratio
    }

    fn add_loop_edge(&mut self, l: usize) -> Result<(), MapError> {
        let lp = &self.loops[l];
        let edge = Edge::new(self.keyframes[lp.from].node, self.keyframes[lp.to].node, lp.t_from_to, lp.information);
        let e = self.graph.add_edge(edge)?;
        self.loops[l].edge = Some(e);
        self.loops[l].status = LoopStatus::Accepted;
        self.loop_edges += 1;
        self.since_full_gnc += 1;
        Ok(())
    }

    /// `T_{set(from)}_{set(to)}` implied by a loop and the current poses.
    fn implied(&self, l: usize) -> Isometry3<f64> {
        let lp = &self.loops[l];
        self.pose(lp.from) * lp.t_from_to * self.pose(lp.to).inverse()
    }

    /// A loop's place in the worlds of the merged maps `(a, b)`, oriented so `a` is `root_a`.
    fn places(&self, l: usize, root_a: usize) -> (Vector3<f64>, Vector3<f64>, Isometry3<f64>) {
        let lp = &self.loops[l];
        let pf = self.pose(lp.from).transform_point(&Point3::from(lp.centroid_from)).coords;
        let pt = self.pose(lp.to).transform_point(&Point3::from(lp.centroid_to)).coords;
        let t = self.implied(l);
        if self.root(self.keyframes[lp.from].map) == root_a { (pf, pt, t) } else { (pt, pf, t.inverse()) }
    }

    fn tolerances(&self, d: f64) -> (f64, f64) {
        let c: &MergeConfig = &self.config.merge;
        (
            c.translation_tolerance + c.translation_tolerance_per_m * d,
            (c.rotation_tolerance_deg + c.rotation_tolerance_deg_per_m * d).to_radians(),
        )
    }

    /// Whether two transforms `T_A_B` agree at the B-side places `xs` within tolerance for distance `d`.
    fn agree(&self, t1: &Isometry3<f64>, t2: &Isometry3<f64>, xs: &[Vector3<f64>], d: f64) -> bool {
        let (tt, tr) = self.tolerances(d);
        let dt = xs
            .iter()
            .map(|x| (t1.transform_point(&Point3::from(*x)) - t2.transform_point(&Point3::from(*x))).norm())
            .fold(0.0, f64::max);
        let dr = se3::so3_angle(&(t1.rotation.inverse() * t2.rotation));
        dt <= tt && dr <= tr
    }

    fn accept(&mut self, l: usize, report: &mut AddReport) -> Result<(), MapError> {
        let ra = self.root(self.keyframes[self.loops[l].from].map);
        let rb = self.root(self.keyframes[self.loops[l].to].map);
        if ra == rb {
            return self.add_loop_edge(l);
        }
        let (la, lb, tl) = self.places(l, ra);
        let merge = &self.config.merge;
        let (min_ind, factor, single) =
            (merge.min_independent_distance, merge.independence_extent_factor, merge.single_place_view_consistency);
        let mut partner = None;
        let mut pending_here = Vec::new();
        for &p in &self.pending {
            let pa = self.root(self.keyframes[self.loops[p].from].map);
            let pb = self.root(self.keyframes[self.loops[p].to].map);
            if !((pa == ra && pb == rb) || (pa == rb && pb == ra)) {
                continue;
            }
            pending_here.push(p);
            let (qa, qb, tp) = self.places(p, ra);
            let (da, db) = ((la - qa).norm(), (lb - qb).norm());
            let needed = min_ind.max(factor * (self.loops[l].extent + self.loops[p].extent));
            let (ll, lp) = (&self.loops[l], &self.loops[p]);
            if single <= 1.0
                && ll.view_consistency.min(lp.view_consistency) >= single
                && ll.from != lp.from
                && ll.to != lp.to
                && self.agree(&tl, &tp, &[lb, qb], 0.0)
            {
                partner = Some(p);
                break;
            }
            if da < needed || db < needed {
                continue;
            }
            if self.agree(&tl, &tp, &[lb, qb], da.max(db)) {
                partner = Some(p);
                break;
            }
        }
        let Some(p) = partner else {
            // Bounded memory for a pair that keeps producing look-alikes.
            if pending_here.len() >= self.config.merge.max_pending {
                let oldest = pending_here[0];
                self.loops[oldest].status = LoopStatus::RejectedConsistency;
                self.pending.retain(|&q| q != oldest);
            }
            self.pending.push(l);
            return Ok(());
        };
        let before = (self.maps[self.merged_id(ra)].id.clone(), self.maps[self.merged_id(rb)].id.clone());
        self.merge(ra, rb, &tl)?;
        report.merges.push(before);
        // Re-check every pending loop now inside one merged map against the moved poses.
        let root = self.root(ra);
        let anchors = [l, p];
        let anchor_places: Vec<Vector3<f64>> = anchors.iter().map(|&a| self.places(a, root).0).collect();
        let mut still_pending = Vec::with_capacity(self.pending.len());
        let candidates: Vec<usize> = self.pending.iter().copied().chain([l]).collect();
        for q in candidates {
            let qa = self.root(self.keyframes[self.loops[q].from].map);
            let qb = self.root(self.keyframes[self.loops[q].to].map);
            if qa != root || qb != root {
                still_pending.push(q);
                continue;
            }
            let (xa, xb, t) = self.places(q, root);
            let d = anchor_places.iter().map(|a| (a - xa).norm()).fold(f64::INFINITY, f64::min);
            let ok = anchors.contains(&q) || self.agree(&t, &Isometry3::identity(), &[xb], d);
            if ok {
                self.add_loop_edge(q)?;
            } else {
                self.loops[q].status = LoopStatus::RejectedConsistency;
            }
            if q != l {
                report.resolved.push(q);
            }
        }
        self.pending = still_pending;
        Ok(())
    }

    /// Merges the sets of roots `ra` and `rb`, `t_a_b` mapping B's world into A's.
    fn merge(&mut self, ra: usize, rb: usize, t_a_b: &Isometry3<f64>) -> Result<(), MapError> {
        let (ka, kb) = (self.set_known(ra), self.set_known(rb));
        let smaller_a = self.maps[self.merged_id(ra)].id < self.maps[self.merged_id(rb)].id;
        // The kept set keeps its world.
        let (keep, moved, t_keep_moved) =
            if ka || (!kb && smaller_a) { (ra, rb, *t_a_b) } else { (rb, ra, t_a_b.inverse()) };
        let moved_maps = self.members(moved);
        for &m in &moved_maps {
            for i in 0..self.maps[m].keyframes.len() {
                let k = self.maps[m].keyframes[i];
                let p = t_keep_moved * self.pose(k);
                self.graph.set_pose(self.keyframes[k].node, p)?;
            }
        }
        self.parent[moved] = keep;
        for &m in &moved_maps {
            if let Some(&first) = self.maps[m].keyframes.first() {
                self.graph.set_fixed(self.keyframes[first].node, false)?;
            }
        }
        self.refresh_gauge(keep)
    }

    /// Optimises the pose graph from the current poses (warm start). With loop edges the solve is
    /// GNC-TLS with the odometry as known inliers, incremental as the module docs describe; loops it
    /// rejects become `RejectedGraph`, loops it takes back become `Accepted` again.
    pub fn optimise(&mut self) -> Result<OptimiseReport, MapError> {
        self.optimise_with(false)
    }

    /// [`Mapper::optimise`] re-judging every loop (the full GNC), whatever the incremental scheme would do.
    pub fn optimise_full(&mut self) -> Result<OptimiseReport, MapError> {
        self.optimise_with(true)
    }

    fn optimise_with(&mut self, force_full: bool) -> Result<OptimiseReport, MapError> {
        let start = Instant::now();
        let mut report = OptimiseReport {
            graph_version: 0,
            iterations: 0,
            chi2: 0.0,
            rejected: Vec::new(),
            readmitted: Vec::new(),
            full_gnc: false,
            time_ms: 0.0,
        };
        if self.loop_edges > 0 {
            let mut full = force_full
                || self.since_full_gnc as f64
                    >= (self.config.graph.full_gnc_every as f64)
                        .max(self.config.graph.full_gnc_fraction * self.loop_edges as f64)
                || !self.held_connected();
            let mut weights = None;
            if !full {
                let (w, iterations, consistent) = self.optimise_incremental()?;
                report.iterations += iterations;
                if consistent {
                    weights = Some(w);
                } else {
                    full = true;
                }
            }
            if full {
                let gnc = GncOptions { threshold: Some(self.config.graph.gnc_threshold), ..Default::default() };
                let r = self.optimizer.optimize_gnc(&mut self.graph, &gnc)?;
                report.iterations += r.iterations;
                weights = Some(r.weights);
                self.since_full_gnc = 0;
            }
            report.full_gnc = full;
            let weights = weights.unwrap_or_default();
            for l in 0..self.loops.len() {
                let Some(e) = self.loops[l].edge else {
                    continue;
                };
                self.loops[l].judged = true;
                let inlier = weights.get(e).is_some_and(|&w| w > 0.0);
                match (self.loops[l].status, inlier) {
                    (LoopStatus::Accepted, false) => {
                        self.loops[l].status = LoopStatus::RejectedGraph;
                        report.rejected.push(l);
                    }
                    (LoopStatus::RejectedGraph, true) => {
                        self.loops[l].status = LoopStatus::Accepted;
                        report.readmitted.push(l);
                    }
                    _ => {}
                }
            }
        } else {
            let r = self.optimizer.optimize(&mut self.graph)?;
            report.iterations = r.iterations;
        }
        // chi2 over the edges the solution keeps (rejected loops are not part of it).
        let rejected: std::collections::HashSet<usize> =
            self.loops.iter().filter(|l| l.status == LoopStatus::RejectedGraph).filter_map(|l| l.edge).collect();
        report.chi2 = (0..self.graph.num_edges())
            .filter(|e| !rejected.contains(e))
            .map(|e| self.graph.edge_chi2(e, af_graph::ErrorModel::G2o))
            .sum();
        self.graph_version += 1;
        report.graph_version = self.graph_version;
        report.time_ms = start.elapsed().as_secs_f64() * 1e3;
        self.stats.chi2 = report.chi2;
        self.stats.optimisations += 1;
        self.stats.last_optimise_ms = report.time_ms;
        self.stats.last_iterations = report.iterations;
        Ok(report)
    }

    /// The incremental robust solve: judged loops keep their decision, GNC judges the new loop edges.
    /// Returns per-edge weights (1 inlier, 0 rejected), linearisations, and whether the solution agrees
    /// with every held decision.
    fn optimise_incremental(&mut self) -> Result<(Vec<f64>, usize, bool), MapError> {
        // A kernel this narrow gives a rejected loop (squared error >= the threshold) a weight below
        // 1e-12 / threshold: switched off, while the sparsity pattern (and its factorisation) is kept.
        const OFF: Kernel = Kernel::Cauchy { c2: 1e-12 };
        let held: Vec<(usize, bool)> = self
            .loops
            .iter()
            .filter(|l| l.judged)
            .filter_map(|l| l.edge.map(|e| (e, l.status == LoopStatus::Accepted)))
            .collect();
        let new: Vec<usize> = self.loops.iter().filter(|l| !l.judged).filter_map(|l| l.edge).collect();
        for &(e, inlier) in &held {
            self.graph.set_edge_known_inlier(e, true);
            if !inlier {
                self.graph.set_edge_kernel(e, OFF);
            }
        }
        let solved = solve_incremental(
            &mut self.optimizer,
            &mut self.graph,
            &new,
            self.config.graph.gnc_threshold,
            self.config.graph.incremental_iterations,
        );
        for &(e, _) in &held {
            self.graph.set_edge_known_inlier(e, false);
            self.graph.set_edge_kernel(e, Kernel::None);
        }
        let (mut weights, iterations) = solved?;
        let model = self.optimizer.options.error_model;
        let c2 = self.config.graph.gnc_threshold;
        let mut consistent = true;
        for &(e, inlier) in &held {
            let s = self.graph.edge_chi2(e, model);
            consistent &= if inlier { s <= c2 } else { s > c2 };
            weights[e] = if inlier { 1.0 } else { 0.0 };
        }
        Ok((weights, iterations, consistent))
    }

    /// Whether every merged map is connected by odometry and the loops held as inliers (rejected loops
    /// do not hold a part in place in the incremental solve).
    fn held_connected(&self) -> bool {
        let mut parent: Vec<usize> = (0..self.maps.len()).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        for l in &self.loops {
            if l.edge.is_some() && (l.status == LoopStatus::Accepted || !l.judged) {
                let (a, b) = (self.keyframes[l.from].map, self.keyframes[l.to].map);
                let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
                parent[ra] = rb;
            }
        }
        // Maps of known starts are held by their fixed first keyframes: a part holding one is placed.
        let mut placed = vec![false; self.maps.len()];
        for m in 0..self.maps.len() {
            if self.maps[m].known.is_some() {
                let part = find(&mut parent, m);
                placed[part] = true;
            }
        }
        let mut part_of_set: HashMap<usize, usize> = HashMap::new();
        for m in 0..self.maps.len() {
            if self.maps[m].keyframes.is_empty() || self.maps[m].known.is_some() {
                continue;
            }
            let part = find(&mut parent, m);
            if self.set_known(self.root(m)) {
                if !placed[part] {
                    return false;
                }
            } else if *part_of_set.entry(self.root(m)).or_insert(part) != part {
                return false;
            }
        }
        true
    }

    pub fn graph_version(&self) -> u64 {
        self.graph_version
    }

    /// The place-recognition database (every stored keyframe, by its index in arrival order).
    pub fn database(&self) -> &Database {
        &self.db
    }

    pub fn graph(&self) -> &PoseGraph3 {
        &self.graph
    }

    pub fn num_keyframes(&self) -> usize {
        self.keyframes.len()
    }

    /// The merged map a map belongs to (its smallest `MapId`), if the map exists.
    pub fn merged_of(&self, map: &MapId) -> Option<MapId> {
        let m = self.maps.iter().position(|x| x.id == *map)?;
        Some(self.maps[self.merged_id(self.root(m))].id.clone())
    }

    /// The merged maps, each as its sorted maps (first = its id), sorted.
    pub fn merged_maps(&self) -> Vec<Vec<MapId>> {
        let mut sets: BTreeMap<usize, Vec<MapId>> = BTreeMap::new();
        for m in 0..self.maps.len() {
            sets.entry(self.root(m)).or_default().push(self.maps[m].id.clone());
        }
        let mut out: Vec<Vec<MapId>> = sets
            .into_values()
            .map(|mut v| {
                v.sort();
                v
            })
            .collect();
        out.sort();
        out
    }

    fn loop_info(&self, l: &Loop) -> LoopInfo {
        let (f, t) = (&self.keyframes[l.from], &self.keyframes[l.to]);
        LoopInfo {
            from: f.key.clone(),
            to: t.key.clone(),
            t_from_to: l.t_from_to,
            inliers: l.inliers,
            view_consistency: l.view_consistency,
            inter_robot: f.key.robot != t.key.robot,
            status: l.status,
        }
    }

    /// Every loop found so far, in the order found (the indices of [`AddReport::loops`]).
    pub fn loops(&self) -> Vec<LoopInfo> {
        self.loops.iter().map(|l| self.loop_info(l)).collect()
    }

    /// `T_world_odom` per robot and epoch, for the maps merged with at least one other map or placed in
    /// the fleet world by a known start; lone maps have no world to be corrected into.
    pub fn corrections(&self) -> BTreeMap<String, Vec<MapCorrection>> {
        let mut out: BTreeMap<String, Vec<MapCorrection>> = BTreeMap::new();
        for (name, r) in &self.robots {
            for (&epoch, &m) in &r.maps {
                let root = self.root(m);
                if self.members(root).len() < 2 && self.maps[m].known.is_none() {
                    continue;
                }
                out.entry(name.clone()).or_default().push(MapCorrection {
                    epoch,
                    merged: self.maps[self.merged_id(root)].id.clone(),
                    t_world_odom: self.t_world_odom(m),
                });
            }
        }
        out
    }

    /// A consistent copy of the map at the current graph version.
    pub fn snapshot(&self) -> Snapshot {
        let robots: Vec<RobotInfo> = self.robots.values().map(|r| r.info.clone()).collect();
        let mut order: Vec<usize> = (0..self.maps.len()).collect();
        order.sort_by(|&a, &b| self.maps[a].id.cmp(&self.maps[b].id));
        let index_of: HashMap<usize, u32> = order.iter().enumerate().map(|(i, &m)| (m, i as u32)).collect();
        let maps: Vec<MapInfo> = order
            .iter()
            .map(|&m| MapInfo {
                id: self.maps[m].id.clone(),
                merged: self.maps[self.merged_id(self.root(m))].id.clone(),
                t_world_odom: self.t_world_odom(m),
                keyframes: self.maps[m].keyframes.len(),
            })
            .collect();
        let mut keyframes: Vec<KeyframePose> = self
            .keyframes
            .iter()
            .enumerate()
            .map(|(k, kf)| KeyframePose {
                key: kf.key.clone(),
                stamp: kf.stamp,
                t_odom_cam: kf.t_odom_cam,
                t_world_cam: self.pose(k),
            })
            .collect();
        keyframes.sort_by(|a, b| a.key.cmp(&b.key));
        // Voxel centroids per (merged map, robot, voxel).
        let voxel = self.config.points.voxel_size;
        let max_depth = self.config.points.max_depth;
        let robot_index: HashMap<&str, u16> =
            self.robots.keys().enumerate().map(|(i, r)| (r.as_str(), i as u16)).collect();
        let mut cells: BTreeMap<VoxelKey, (Vector3<f64>, u32)> = BTreeMap::new();
        for (k, kf) in self.keyframes.iter().enumerate() {
            let merged = index_of[&self.merged_id(self.root(kf.map))];
            let robot = robot_index.get(kf.key.robot.as_str()).copied().unwrap_or(0);
            let pose = self.pose(k);
            for p in &kf.points {
                if p.z > max_depth {
                    continue;
                }
                let w = pose.transform_point(&Point3::from(*p)).coords;
                let cell = [(w.x / voxel).floor() as i64, (w.y / voxel).floor() as i64, (w.z / voxel).floor() as i64];
                let e = cells.entry((merged, robot, cell)).or_insert((Vector3::zeros(), 0));
                e.0 += w;
                e.1 += 1;
            }
        }
        let points = cells
            .into_iter()
            .map(|((merged, robot, _), (sum, n))| {
                let c = sum / f64::from(n);
                MapPoint { merged, p: [c.x, c.y, c.z], robot }
            })
            .collect();
        let mut stats = self.stats.clone();
        stats.nodes = self.graph.num_nodes();
        stats.edges = self.graph.num_edges();
        stats.loop_edges = self.loop_edges;
        stats.odometry_edges = self.graph.num_edges() - self.loop_edges;
        Snapshot { graph_version: self.graph_version, robots, maps, keyframes, loops: self.loops(), stats, points }
    }
}

/// The solve of [`Mapper::optimise`]'s incremental path, decided loops already held: a warm-started
/// solve of at most `iterations` linearisations, after which the new loop edges are accepted when every
/// one's squared error is within `c2` (GNC's own early exit after its least-squares start, reached here
/// with fewer iterations, so an outlier has less chance to bend the graph towards it); otherwise GNC
/// judges the new edges. Returns per-edge weights and linearisations.
fn solve_incremental(
    optimizer: &mut Optimizer<6>,
    graph: &mut PoseGraph3,
    new: &[usize],
    c2: f64,
    iterations: usize,
) -> Result<(Vec<f64>, usize), GraphError> {
    let saved = optimizer.options.max_iterations;
    optimizer.options.max_iterations = iterations;
    let quick = optimizer.optimize(graph);
    optimizer.options.max_iterations = saved;
    let done = quick?.iterations;
    let model = optimizer.options.error_model;
    if new.iter().all(|&e| graph.edge_chi2(e, model) <= c2) {
        return Ok((vec![1.0; graph.num_edges()], done));
    }
    let gnc = GncOptions { threshold: Some(c2), ..Default::default() };
    let r = optimizer.optimize_gnc(graph, &gnc)?;
    Ok((r.weights, done + r.iterations))
}
