//! The server's live view of the fleet: who is connected, when each robot was last heard, its latest
//! pose and announcement, and the corrections the pose graph has published. The fleet state that peers
//! mask each other with is built from it.

use std::collections::BTreeMap;

use af_common::protocol::{Correction, FleetState, Hello, Pose, RobotState};
use nalgebra::Isometry3;

use crate::store::RobotRecord;

/// What the server knows about one robot right now.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotView {
    /// Its liveliness token is present.
    pub connected: bool,
    /// Milliseconds since the Unix epoch of its last message or liveliness change.
    pub last_seen_ms: i64,
    /// When `connected` last changed.
    pub presence_ms: Option<i64>,
    pub hello: Option<Hello>,
    /// Latest pose by (epoch, frame index): `(epoch, frame, pose)`.
    pub pose: Option<(u32, u64, Pose)>,
    /// The correction last set for it, the one with the highest graph version.
    pub correction: Option<Correction>,
}

impl RobotView {
    /// Where the robot's base is in the world: its latest pose through its epoch's correction.
    /// `T_world_base = T_world_odom * T_odom_cam * T_cam_base`.
    pub fn t_world_base(&self) -> Option<Isometry3<f64>> {
        let (epoch, _, pose) = self.pose.as_ref()?;
        let hello = self.hello.as_ref()?;
        let c = self.correction.as_ref()?.epochs.iter().find(|c| c.epoch == *epoch)?;
        Some(c.t_world_odom * pose.t_odom_cam * hello.t_base_cam.inverse())
    }
}

/// Every robot the server has heard of, by id.
#[derive(Debug, Clone, Default)]
pub struct FleetView {
    pub robots: BTreeMap<String, RobotView>,
    /// Highest graph version of any correction set so far.
    pub graph_version: u64,
    /// Robots whose pose changed since the store last saved it, with the message as received.
    pub(crate) unsaved_poses: BTreeMap<String, Vec<u8>>,
}

impl FleetView {
    /// Starts from the store (everyone disconnected until their liveliness is seen again).
    pub fn from_records(records: Vec<RobotRecord>) -> FleetView {
        let robots = records
            .into_iter()
            .map(|r| {
                let view = RobotView {
                    connected: false,
                    last_seen_ms: r.last_seen_ms,
                    presence_ms: r.presence_ms,
                    hello: r.hello,
                    pose: r.pose,
                    correction: None,
                };
                (r.robot, view)
            })
            .collect();
        FleetView { robots, graph_version: 0, unsaved_poses: BTreeMap::new() }
    }

    pub fn robot_mut(&mut self, robot: &str) -> &mut RobotView {
        self.robots.entry(robot.to_string()).or_default()
    }

    pub fn seen(&mut self, robot: &str, now_ms: i64) {
        let r = self.robot_mut(robot);
        r.last_seen_ms = r.last_seen_ms.max(now_ms);
    }

    /// Keeps the pose if it is newer than the one held (latest wins; stale or reordered ones are
    /// dropped). Returns whether it was kept.
    pub fn offer_pose(&mut self, robot: &str, epoch: u32, frame: u64, pose: Pose, message: &[u8]) -> bool {
        let r = self.robot_mut(robot);
        if r.pose.as_ref().is_some_and(|(e, f, _)| (*e, *f) >= (epoch, frame)) {
            return false;
        }
        r.pose = Some((epoch, frame, pose));
        self.unsaved_poses.insert(robot.to_string(), message.to_vec());
        true
    }

    /// Keeps a correction unless one with a higher graph version is already held.
    pub fn set_correction(&mut self, robot: &str, correction: Correction) -> bool {
        let r = self.robot_mut(robot);
        if r.correction.as_ref().is_some_and(|c| c.graph_version > correction.graph_version) {
            return false;
        }
        let version = correction.graph_version;
        r.correction = Some(correction);
        self.graph_version = self.graph_version.max(version);
        true
    }

    /// The fleet state: every robot that announced its footprint and sent a pose.
    pub fn fleet_state(&self) -> FleetState {
        let robots = self
            .robots
            .iter()
            .filter_map(|(id, r)| {
                let hello = r.hello.as_ref()?;
                let (epoch, _, pose) = r.pose.as_ref()?;
                Some(RobotState {
                    robot: id.clone(),
                    epoch: *epoch,
                    stamp: pose.stamp,
                    t_world_base: r.t_world_base(),
                    footprint: hello.footprint,
                    connected: r.connected,
                })
            })
            .collect();
        FleetState { graph_version: self.graph_version, robots }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use af_common::config::{CameraIntrinsics, Footprint};
    use af_common::protocol::EpochCorrection;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    fn hello() -> Hello {
        Hello {
            robot_type: "spark".into(),
            footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
            t_base_cam: Isometry3::from_parts(Translation3::new(0.1, 0.0, 0.5), UnitQuaternion::identity()),
            camera: CameraIntrinsics { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 },
            device: "test".into(),
            microphones: 0,
            software_version: "0".into(),
            oldest_unacked: None,
        }
    }

    #[test]
    fn latest_pose_wins_and_world_pose_composes() {
        let mut v = FleetView::default();
        let pose = |x: f64| Pose {
            stamp: x,
            t_odom_cam: Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::identity()),
        };
        assert!(v.offer_pose("a", 0, 5, pose(5.0), b"5"));
        assert!(!v.offer_pose("a", 0, 4, pose(4.0), b"4"));
        assert!(v.offer_pose("a", 1, 0, pose(1.0), b"1"));
        assert_eq!(v.robots["a"].pose.as_ref().unwrap().0, 1);
        // Without a footprint the robot is not in the fleet state.
        assert!(v.fleet_state().robots.is_empty());
        v.robot_mut("a").hello = Some(hello());
        let s = v.fleet_state();
        assert_eq!(s.robots.len(), 1);
        assert_eq!(s.robots[0].t_world_base, None);
        let t_world_odom = Isometry3::from_parts(
            Translation3::new(0.0, 2.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.5),
        );
        let c = Correction { graph_version: 3, epochs: vec![EpochCorrection { epoch: 1, t_world_odom }] };
        assert!(v.set_correction("a", c.clone()));
        assert!(!v.set_correction("a", Correction { graph_version: 2, epochs: vec![] }));
        let s = v.fleet_state();
        assert_eq!(s.graph_version, 3);
        let t = s.robots[0].t_world_base.unwrap();
        let expect = t_world_odom * pose(1.0).t_odom_cam * hello().t_base_cam.inverse();
        assert!((t.translation.vector - expect.translation.vector).norm() < 1e-12);
        // The camera is where the composed base pose puts it.
        let cam = t * hello().t_base_cam;
        assert!((cam.translation.vector - (t_world_odom * pose(1.0).t_odom_cam).translation.vector).norm() < 1e-12);
    }
}
