//! What the mapping exposes to the rest of the server (HTTP API, fleet state, corrections): a consistent
//! copy of the shared map at one graph version, cheap to clone behind an `Arc`.

use af_common::config::Footprint;
use af_common::protocol::KeyframeId;
use nalgebra::Isometry3;
use serde::Serialize;

/// A map is one robot epoch: the odom frame of `(robot, epoch)`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct MapId {
    pub robot: String,
    pub epoch: u32,
}

/// A keyframe of a robot, globally.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub struct KeyframeKey {
    pub robot: String,
    pub epoch: u32,
    pub seq: u64,
}

impl KeyframeKey {
    pub fn id(&self) -> KeyframeId {
        KeyframeId { epoch: self.epoch, seq: self.seq }
    }
    pub fn map(&self) -> MapId {
        MapId { robot: self.robot.clone(), epoch: self.epoch }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MapInfo {
    pub id: MapId,
    /// Which merged map (connected set of maps sharing one world frame) this map belongs to: the
    /// smallest `MapId` of the set, so the id is stable as long as the set only grows.
    pub merged: MapId,
    /// Pose of this map's odom frame in the merged map's world frame.
    pub t_world_odom: Isometry3<f64>,
    pub keyframes: usize,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyframePose {
    pub key: KeyframeKey,
    pub stamp: f64,
    /// As the agent sent it.
    pub t_odom_cam: Isometry3<f64>,
    /// Optimised, in its merged map's world frame.
    pub t_world_cam: Isometry3<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum LoopStatus {
    /// In the pose graph and not rejected by the robust optimisation.
    Accepted,
    /// Verified geometrically but waiting for a consistent second loop before it may merge two maps.
    Pending,
    /// Inconsistent with the other loops between the same maps (pairwise consistency test).
    RejectedConsistency,
    /// Rejected as an outlier by graduated non-convexity in the shared pose graph.
    RejectedGraph,
}

impl LoopStatus {
    /// The name used in JSON, CSV and metrics labels (the serde name).
    pub fn as_str(self) -> &'static str {
        match self {
            LoopStatus::Accepted => "accepted",
            LoopStatus::Pending => "pending",
            LoopStatus::RejectedConsistency => "rejected_consistency",
            LoopStatus::RejectedGraph => "rejected_graph",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopInfo {
    /// The newer keyframe (the query) and the older one (the match).
    pub from: KeyframeKey,
    pub to: KeyframeKey,
    /// Measured pose of `to`'s camera in `from`'s camera frame.
    pub t_from_to: Isometry3<f64>,
    pub inliers: usize,
    /// Share of the points either keyframe predicts in the other's view (through `t_from_to`) that the
    /// other re-observes (see `af_map::verify::view_consistency`); low for a repeated pattern.
    pub view_consistency: f64,
    /// Within one robot (possibly across its epochs) or between two robots.
    pub inter_robot: bool,
    pub status: LoopStatus,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct GraphStats {
    pub nodes: usize,
    pub edges: usize,
    pub odometry_edges: usize,
    pub loop_edges: usize,
    /// g2o-style chi2 after the last optimisation.
    pub chi2: f64,
    pub optimisations: u64,
    pub last_optimise_ms: f64,
    pub last_iterations: usize,
    /// Candidates proposed by place recognition, and how many passed geometric verification.
    pub candidates: u64,
    pub verified: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RobotInfo {
    pub robot: String,
    pub robot_type: String,
    pub footprint: Footprint,
    pub t_base_cam: Isometry3<f64>,
}

/// A consistent copy of the shared map.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Snapshot {
    /// Grows with every optimisation (and persists across restarts when the caller stores it).
    pub graph_version: u64,
    pub robots: Vec<RobotInfo>,
    /// Every map, in `MapId` order.
    pub maps: Vec<MapInfo>,
    /// Every keyframe, in `KeyframeKey` order.
    pub keyframes: Vec<KeyframePose>,
    pub loops: Vec<LoopInfo>,
    pub stats: GraphStats,
    /// The merged maps' points (keyframe feature points through the optimised poses), voxel-downsampled
    /// at the mapper's configured voxel size, in `(merged map, robot, voxel)` order.
    pub points: Vec<MapPoint>,
}

/// A point of the merged map, in its merged map's world frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct MapPoint {
    /// Index into `Snapshot::maps` of the merged map's id map (the frame `p` is in).
    pub merged: u32,
    pub p: [f64; 3],
    /// Index into `Snapshot::robots` of the robot that observed it.
    pub robot: u16,
}
