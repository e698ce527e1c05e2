//! Evaluation of the fleet's trajectories against ground truth: the ATE table the HTTP API serves
//! (`GET /api/v1/ate`) and the demo prints.
//!
//! # Trajectories
//! A robot's trajectory in the world is built from one of two [`PoseSource`]s:
//! - `Stream`: the poses the agent sent (the store's keyframe poses `T_odom_cam`), each placed in the
//!   world through its epoch's `T_world_odom` from the mapping [`Snapshot`]. This is what the robot
//!   itself would report after the server's correction. When the store holds none of the robot's
//!   poses, the snapshot's keyframes (as the agent sent them) stand in.
//! - `Optimised`: the snapshot's optimised keyframe poses `T_world_cam`.
//!
//! Epochs that are in no map of the snapshot yet have no world pose; they are listed as unplaced.
//! Different merged maps have different world frames, so every pose carries the merged map it is in.
//!
//! # ATE
//! Metrics are [`af_common::metrics`]'s (evo's APE, translation part; association by timestamp).
//! - Per robot: the robot's poses in the merged map that holds most of them, against its ground truth,
//!   with its own alignment ([`af_common::metrics::ate`]).
//! - Joint, per merged map: every robot's poses in that map are associated with that robot's own ground
//!   truth, then all pairs together get one alignment. A wrong relative placement of two robots (a bad
//!   merge) shows up here while each robot's own ATE stays small.
//! - Fleet: the joint figure when every evaluated robot is in one and the same merged map.

use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

use af_common::align::Sim3;
use af_common::config::FleetConfig;
use af_common::dataset::{Dataset, FLEET_FILE, GROUND_TRUTH_FILE};
use af_common::metrics::{self, Alignment, ErrorStats, EvalOptions, MetricsError};
use af_common::tum::{self, Trajectory};
use af_map::snapshot::{MapId, MapInfo, Snapshot};
use nalgebra::Isometry3;

use crate::store::{PoseRecord, Store, StoreError};

/// Errors of the evaluation inputs.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Config(#[from] af_common::config::ConfigError),
    #[error("ground truth of robot {robot}: {source}")]
    GroundTruth {
        robot: String,
        #[source]
        source: tum::TumError,
    },
    #[error("ground truth of robot {robot}: {source}")]
    Dataset {
        robot: String,
        #[source]
        source: af_common::dataset::DatasetError,
    },
    #[error("trajectory of robot {robot}: {source}")]
    Trajectory {
        robot: String,
        #[source]
        source: tum::TrajectoryError,
    },
}

/// Which frame trajectory poses are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Frame {
    /// The robot's merged map's world frame.
    #[default]
    World,
    /// Each pose in its own epoch's odom frame.
    Odom,
}

impl Frame {
    pub fn as_str(self) -> &'static str {
        match self {
            Frame::World => "world",
            Frame::Odom => "odom",
        }
    }
}

impl std::str::FromStr for Frame {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "world" => Ok(Frame::World),
            "odom" => Ok(Frame::Odom),
            _ => Err(format!("unknown frame `{s}` (expected world or odom)")),
        }
    }
}

/// Where trajectory poses come from; see the module docs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PoseSource {
    Stream,
    /// The default: what the SLAM system estimates.
    #[default]
    Optimised,
}

impl PoseSource {
    pub fn as_str(self) -> &'static str {
        match self {
            PoseSource::Stream => "stream",
            PoseSource::Optimised => "optimised",
        }
    }
}

impl std::str::FromStr for PoseSource {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "stream" => Ok(PoseSource::Stream),
            "optimised" | "optimized" => Ok(PoseSource::Optimised),
            _ => Err(format!("unknown source `{s}` (expected stream or optimised)")),
        }
    }
}

/// One pose of a robot trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryPose {
    pub epoch: u32,
    pub seq: u64,
    pub stamp: f64,
    /// `T_world_cam` (frame world) or `T_odom_cam` (frame odom).
    pub pose: Isometry3<f64>,
    /// The merged map the epoch belongs to, if it is in the snapshot.
    pub merged: Option<MapId>,
}

/// A robot's trajectory as the API serves it.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotTrajectory {
    pub robot: String,
    pub frame: Frame,
    /// The source the poses actually came from (`stream` falls back to the snapshot's keyframes).
    pub source: &'static str,
    /// By stamp (stable), so it converts to a TUM trajectory.
    pub poses: Vec<TrajectoryPose>,
    /// Epochs with poses but no map in the snapshot (frame world only: they have no world pose).
    pub unplaced_epochs: Vec<u32>,
}

impl RobotTrajectory {
    /// The poses as a TUM trajectory (all of them, whatever their merged map).
    pub fn to_tum(&self) -> Result<Trajectory, EvalError> {
        self.tum_of(|_| true)
    }

    /// The poses in one merged map.
    pub fn in_merged(&self, merged: &MapId) -> Result<Trajectory, EvalError> {
        self.tum_of(|p| p.merged.as_ref() == Some(merged))
    }

    fn tum_of(&self, keep: impl Fn(&TrajectoryPose) -> bool) -> Result<Trajectory, EvalError> {
        let (stamps, poses) = self.poses.iter().filter(|p| keep(p)).map(|p| (p.stamp, p.pose)).unzip();
        Trajectory::from_parts(stamps, poses)
            .map_err(|source| EvalError::Trajectory { robot: self.robot.clone(), source })
    }

    /// Pose counts per merged map, largest first (ties by map id).
    pub fn merged_counts(&self) -> Vec<(MapId, usize)> {
        let mut counts: BTreeMap<MapId, usize> = BTreeMap::new();
        for p in &self.poses {
            if let Some(m) = &p.merged {
                *counts.entry(m.clone()).or_default() += 1;
            }
        }
        let mut v: Vec<_> = counts.into_iter().collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then_with(|| a.0.cmp(&b.0)));
        v
    }
}

/// The snapshot's maps by `(robot, epoch)`.
pub fn map_index(snapshot: &Snapshot) -> HashMap<(&str, u32), &MapInfo> {
    snapshot.maps.iter().map(|m| ((m.id.robot.as_str(), m.id.epoch), m)).collect()
}

/// A robot's trajectory from its stored poses (`records`, from [`Store::trajectory`](crate::store::Store::trajectory))
/// and the snapshot; see the module docs.
pub fn robot_trajectory(
    robot: &str,
    records: &[PoseRecord],
    snapshot: &Snapshot,
    frame: Frame,
    source: PoseSource,
) -> RobotTrajectory {
    let maps = map_index(snapshot);
    let map_of = |epoch: u32| maps.get(&(robot, epoch)).copied();
    let mut poses = Vec::new();
    let mut unplaced = BTreeSet::new();
    let used;
    let stream: Vec<(u32, u64, f64, Isometry3<f64>)> = if source == PoseSource::Stream && !records.is_empty() {
        used = "stream";
        records.iter().map(|r| (r.epoch, r.seq, r.stamp, r.t_odom_cam)).collect()
    } else if source == PoseSource::Stream {
        used = "snapshot_keyframes";
        snapshot
            .keyframes
            .iter()
            .filter(|k| k.key.robot == robot)
            .map(|k| (k.key.epoch, k.key.seq, k.stamp, k.t_odom_cam))
            .collect()
    } else {
        used = "optimised";
        Vec::new()
    };
    if source == PoseSource::Stream {
        for (epoch, seq, stamp, t_odom_cam) in stream {
            let map = map_of(epoch);
            let pose = match (frame, map) {
                (Frame::Odom, _) => t_odom_cam,
                (Frame::World, Some(m)) => m.t_world_odom * t_odom_cam,
                (Frame::World, None) => {
                    unplaced.insert(epoch);
                    continue;
                }
            };
            poses.push(TrajectoryPose { epoch, seq, stamp, pose, merged: map.map(|m| m.merged.clone()) });
        }
    } else {
        for k in snapshot.keyframes.iter().filter(|k| k.key.robot == robot) {
            let map = map_of(k.key.epoch);
            let pose = match (frame, map) {
                (Frame::World, _) => k.t_world_cam,
                // The optimised pose seen from its own odom frame: how far the optimisation moved it
                // relative to where the agent thinks it is.
                (Frame::Odom, Some(m)) => m.t_world_odom.inverse() * k.t_world_cam,
                (Frame::Odom, None) => k.t_odom_cam,
            };
            poses.push(TrajectoryPose {
                epoch: k.key.epoch,
                seq: k.key.seq,
                stamp: k.stamp,
                pose,
                merged: map.map(|m| m.merged.clone()),
            });
        }
    }
    poses.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
    RobotTrajectory {
        robot: robot.to_string(),
        frame,
        source: used,
        poses,
        unplaced_epochs: unplaced.into_iter().collect(),
    }
}

/// Ground-truth trajectories `T_world_cam` by robot, with where each came from.
#[derive(Debug, Clone, Default)]
pub struct GroundTruth {
    pub trajectories: BTreeMap<String, Trajectory>,
    /// A file path, or `upload`.
    pub sources: BTreeMap<String, String>,
    /// Robots of the fleet file (with or without ground truth).
    pub fleet_robots: Vec<String>,
}

impl GroundTruth {
    /// Reads the ground truth of every robot of a fleet: `path` is a fleet root folder or its
    /// `fleet.toml`; each robot's `folder` holds `groundtruth.txt` (TUM), or for a folder in another
    /// layout (7-Scenes) the dataset reader's per-frame poses. Robots without a folder or without
    /// ground truth are left out (and listed in `fleet_robots`).
    pub fn from_fleet(path: &Path) -> Result<GroundTruth, EvalError> {
        let file = if path.is_dir() { path.join(FLEET_FILE) } else { path.to_path_buf() };
        let root = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let config: FleetConfig = af_common::config::load(&file)?;
        let mut gt =
            GroundTruth { fleet_robots: config.robots.iter().map(|r| r.id.clone()).collect(), ..Default::default() };
        for r in &config.robots {
            let Some(folder) = &r.folder else { continue };
            let dir: PathBuf = root.join(folder);
            let tum_file = dir.join(GROUND_TRUTH_FILE);
            if tum_file.is_file() {
                let t = tum::read_tum(&tum_file)
                    .map_err(|source| EvalError::GroundTruth { robot: r.id.clone(), source })?;
                gt.insert(&r.id, t, tum_file.display().to_string());
            } else if dir.is_dir() {
                let d = Dataset::open(&dir).map_err(|source| EvalError::Dataset { robot: r.id.clone(), source })?;
                if d.has_ground_truth() {
                    gt.insert(&r.id, d.ground_truth(), dir.display().to_string());
                }
            }
        }
        Ok(gt)
    }

    pub fn insert(&mut self, robot: &str, trajectory: Trajectory, source: String) {
        self.trajectories.insert(robot.to_string(), trajectory);
        self.sources.insert(robot.to_string(), source);
    }
}

/// One robot's row of the ATE table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AteRow {
    pub robot: String,
    /// Where its poses came from (see [`RobotTrajectory::source`]).
    pub source: &'static str,
    /// The merged map the evaluated poses are in.
    pub merged: Option<MapId>,
    /// Poses evaluated, and poses left out because they are in another merged map.
    pub poses: usize,
    pub excluded: usize,
    pub ground_truth_poses: usize,
    pub stats: Option<ErrorStats>,
    /// `S_gt_est` of this robot's alignment.
    #[serde(serialize_with = "ser_sim3_opt")]
    pub alignment: Option<Sim3>,
    /// Why there are no statistics (no ground truth, no poses, no matching stamps...).
    pub error: Option<String>,
}

/// One joint alignment over several robots.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct JointRow {
    pub merged: MapId,
    /// Robots with associated pairs in it.
    pub robots: Vec<String>,
    pub stats: Option<ErrorStats>,
    #[serde(serialize_with = "ser_sim3_opt")]
    pub alignment: Option<Sim3>,
    pub error: Option<String>,
}

/// The whole ATE table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct AteTable {
    pub align: &'static str,
    pub max_diff: f64,
    pub rows: Vec<AteRow>,
    /// One per merged map holding evaluated poses.
    pub merged: Vec<JointRow>,
    /// The joint figure over the whole fleet, when every evaluated robot is in one merged map.
    pub fleet: Option<JointRow>,
    /// Why there is no fleet figure.
    pub fleet_note: Option<String>,
}

fn ser_sim3_opt<S: serde::Serializer>(s: &Option<Sim3>, ser: S) -> Result<S::Ok, S::Error> {
    use serde::Serialize;
    s.as_ref().map(sim3_json).serialize(ser)
}

/// `{ "rotation": [qx, qy, qz, qw], "translation": [x, y, z], "scale": s }`: `p_gt = s R p_est + t`.
pub fn sim3_json(s: &Sim3) -> serde_json::Value {
    let q = nalgebra::UnitQuaternion::from_rotation_matrix(&s.rotation);
    let q = q.quaternion();
    serde_json::json!({
        "rotation": [q.i, q.j, q.k, q.w],
        "translation": [s.translation.x, s.translation.y, s.translation.z],
        "scale": s.scale,
    })
}

/// Joint ATE of several (ground truth, estimate) pairs ([`metrics::joint_ate`]): its statistics and
/// the one alignment.
pub fn joint_ate(parts: &[(&Trajectory, &Trajectory)], opts: &EvalOptions) -> Result<(ErrorStats, Sim3), MetricsError> {
    metrics::joint_ate(parts, opts).map(|e| (e.stats, e.alignment))
}

/// The ATE table of `trajectories` (frame world) against `truth`; see the module docs. Robots without
/// ground truth get a row with an error and take no part in the joint figures.
pub fn ate_table(trajectories: &[RobotTrajectory], truth: &GroundTruth, opts: &EvalOptions) -> AteTable {
    let mut rows = Vec::new();
    // Per merged map: (robot, gt, estimate in that map).
    let mut joint: BTreeMap<MapId, Vec<(String, &Trajectory, Trajectory)>> = BTreeMap::new();
    let mut evaluated_in: BTreeMap<String, BTreeSet<MapId>> = BTreeMap::new();
    for t in trajectories {
        let gt = truth.trajectories.get(&t.robot);
        let counts = t.merged_counts();
        let total: usize = counts.iter().map(|c| c.1).sum();
        let mut row = AteRow {
            robot: t.robot.clone(),
            source: t.source,
            merged: counts.first().map(|c| c.0.clone()),
            poses: counts.first().map_or(0, |c| c.1),
            excluded: total - counts.first().map_or(0, |c| c.1),
            ground_truth_poses: gt.map_or(0, Trajectory::len),
            stats: None,
            alignment: None,
            error: None,
        };
        let Some(gt) = gt else {
            row.error = Some("no ground truth".into());
            rows.push(row);
            continue;
        };
        let Some(main) = row.merged.clone() else {
            row.error = Some("no poses in any merged map".into());
            rows.push(row);
            continue;
        };
        for (merged, _) in &counts {
            match t.in_merged(merged) {
                Ok(est) => {
                    evaluated_in.entry(t.robot.clone()).or_default().insert(merged.clone());
                    joint.entry(merged.clone()).or_default().push((t.robot.clone(), gt, est));
                }
                Err(e) => row.error = Some(e.to_string()),
            }
        }
        match t.in_merged(&main) {
            Ok(est) => match metrics::ate(gt, &est, opts) {
                Ok(ev) => {
                    row.stats = Some(ev.stats);
                    row.alignment = Some(ev.alignment);
                }
                Err(e) => row.error = Some(e.to_string()),
            },
            Err(e) => row.error = Some(e.to_string()),
        }
        rows.push(row);
    }
    let mut merged_rows = Vec::new();
    for (merged, parts) in &joint {
        let pairs: Vec<(&Trajectory, &Trajectory)> = parts.iter().map(|(_, g, e)| (*g, e)).collect();
        let robots = parts.iter().map(|p| p.0.clone()).collect();
        let (stats, alignment, error) = match joint_ate(&pairs, opts) {
            Ok((s, a)) => (Some(s), Some(a), None),
            Err(e) => (None, None, Some(e.to_string())),
        };
        merged_rows.push(JointRow { merged: merged.clone(), robots, stats, alignment, error });
    }
    let all_maps: BTreeSet<&MapId> = evaluated_in.values().flatten().collect();
    let (fleet, fleet_note) = match all_maps.len() {
        0 => (None, Some("no robot with ground truth has poses in a merged map".to_string())),
        1 => (merged_rows.first().cloned(), None),
        n => (None, Some(format!("the robots are in {n} merged maps, not one"))),
    };
    AteTable { align: opts.align.as_str(), max_diff: opts.max_diff, rows, merged: merged_rows, fleet, fleet_note }
}

/// The ATE table of `robots` from the store's poses and the snapshot (what `GET /api/v1/ate` serves;
/// the demo prints it). Robots with neither poses nor ground truth are left out.
pub fn store_ate_table(
    store: &Store,
    snapshot: &Snapshot,
    truth: &GroundTruth,
    robots: impl IntoIterator<Item = String>,
    source: PoseSource,
    opts: &EvalOptions,
) -> Result<AteTable, StoreError> {
    let mut trajectories = Vec::new();
    for id in robots {
        let records = store.trajectory(&id, None)?;
        let t = robot_trajectory(&id, &records, snapshot, Frame::World, source);
        if !t.poses.is_empty() || truth.trajectories.contains_key(&id) {
            trajectories.push(t);
        }
    }
    Ok(ate_table(&trajectories, truth, opts))
}

/// `robot:epoch`, how maps are named in tables and the viewer.
pub fn map_label(m: &MapId) -> String {
    format!("{}:{}", m.robot, m.epoch)
}

impl fmt::Display for AteTable {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "ATE in metres (alignment {}, association within {} s)", self.align, self.max_diff)?;
        writeln!(
            f,
            "{:<24} {:<14} {:>6} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
            "robot", "merged map", "pairs", "rmse", "mean", "median", "std", "min", "max"
        )?;
        let line =
            |f: &mut fmt::Formatter<'_>, name: &str, map: &str, s: &Option<ErrorStats>, err: &Option<String>| match s {
                Some(s) => writeln!(
                    f,
                    "{name:<24} {map:<14} {:>6} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4} {:>8.4}",
                    s.pairs, s.rmse, s.mean, s.median, s.std, s.min, s.max
                ),
                None => writeln!(f, "{name:<24} {map:<14} {}", err.as_deref().unwrap_or("-")),
            };
        for r in &self.rows {
            let map = r.merged.as_ref().map(map_label).unwrap_or_else(|| "-".into());
            line(f, &r.robot, &map, &r.stats, &r.error)?;
        }
        for j in &self.merged {
            line(f, &format!("joint {}", j.robots.join(",")), &map_label(&j.merged), &j.stats, &j.error)?;
        }
        match (&self.fleet, &self.fleet_note) {
            (Some(j), _) => line(f, "fleet", &map_label(&j.merged), &j.stats, &j.error),
            (None, Some(note)) => writeln!(f, "{:<24} {note}", "fleet"),
            (None, None) => Ok(()),
        }
    }
}

/// Options for [`ate_table`] with the given alignment and evo's default association.
pub fn eval_options(align: Alignment) -> EvalOptions {
    EvalOptions { align, ..EvalOptions::default() }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn trajectory(n: usize, f: impl Fn(f64) -> [f64; 3]) -> Trajectory {
        let (stamps, poses) = (0..n)
            .map(|i| {
                let s = i as f64 * 0.1;
                let p = f(s);
                (s, Isometry3::from_parts(Translation3::new(p[0], p[1], p[2]), UnitQuaternion::identity()))
            })
            .unzip();
        Trajectory::from_parts(stamps, poses).unwrap()
    }

    #[test]
    fn joint_ate_of_one_pair_is_metrics_ate_and_sees_a_relative_offset() {
        let gt = trajectory(50, |s| [s.cos(), s.sin(), 0.1 * s]);
        let est = trajectory(50, |s| [s.cos() + 0.01 * (7.0 * s).sin(), s.sin(), 0.1 * s + 0.02 * (3.0 * s).cos()]);
        let opts = EvalOptions::default();
        let (stats, _) = joint_ate(&[(&gt, &est)], &opts).unwrap();
        assert_eq!(stats, metrics::ate(&gt, &est, &opts).unwrap().stats);
        // A second robot moved 1 m relative to the first: one alignment cannot fit both.
        let gt2 = trajectory(50, |s| [2.0 + s, 0.5 * s * s, 0.0]);
        let est2 = trajectory(50, |s| [3.0 + s, 0.5 * s * s, 0.0]);
        let (joint, _) = joint_ate(&[(&gt, &est), (&gt2, &est2)], &opts).unwrap();
        assert!(metrics::ate(&gt2, &est2, &opts).unwrap().stats.rmse < 1e-9);
        assert!(joint.rmse > 0.3, "{}", joint.rmse);
        assert_eq!(joint.pairs, 100);
        assert!(matches!(joint_ate(&[], &opts), Err(MetricsError::NoMatches { .. })));
    }

    #[test]
    fn ground_truth_comes_from_the_fleet_folders() {
        let dir = std::env::temp_dir().join(format!("af-eval-fleet-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("a")).unwrap();
        let gt = trajectory(5, |s| [s, 0.0, 0.0]);
        tum::write_tum(dir.join("a").join(GROUND_TRUTH_FILE), &gt).unwrap();
        let robot = |id: &str, folder: &str| {
            format!("[[robot]]\nid = \"{id}\"\ntype = \"spark\"\nfootprint = {{ size = [0.5, 0.4, 0.6] }}\n{folder}\n")
        };
        let text = format!("name = \"t\"\n{}{}", robot("a", "folder = \"a\""), robot("b", ""));
        std::fs::write(dir.join(FLEET_FILE), text).unwrap();
        let truth = GroundTruth::from_fleet(&dir).unwrap();
        assert_eq!(truth.fleet_robots, ["a", "b"]);
        assert_eq!(truth.trajectories.keys().collect::<Vec<_>>(), ["a"]);
        assert_eq!(truth.trajectories["a"], tum::read_tum(dir.join("a").join(GROUND_TRUTH_FILE)).unwrap());
        // A malformed file names the robot and the line.
        std::fs::write(dir.join("a").join(GROUND_TRUTH_FILE), "0 0 0 0 0 0 0 1\n1 0 0\n").unwrap();
        let e = GroundTruth::from_fleet(&dir.join(FLEET_FILE)).unwrap_err().to_string();
        assert!(e.contains("robot a") && e.contains(":2:"), "{e}");
    }
}
