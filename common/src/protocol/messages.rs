//! The payload types and the checks both ends apply to them.

use nalgebra::{Isometry3, Matrix6, Vector3};

use super::{Limits, WireError};
use crate::config::{CameraIntrinsics, Footprint, is_valid_id};
use crate::keyexpr::clip;

/// A keyframe's id within its robot. Orders by epoch, then seq.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct KeyframeId {
    pub epoch: u32,
    pub seq: u64,
}

/// An agent announcing itself, on connecting and again whenever its session restarts. The envelope's
/// `(epoch, seq)` is the id the agent's next new keyframe will get.
#[derive(Debug, Clone, PartialEq)]
pub struct Hello {
    /// Robot type, e.g. `spark`; selects the SSL region width.
    pub robot_type: String,
    pub footprint: Footprint,
    /// Pose of the camera in the robot's base frame; the server needs it to turn the camera poses it
    /// receives into the base poses of the fleet state that peers mask with.
    pub t_base_cam: Isometry3<f64>,
    /// Intrinsics of the (undistorted) image the keyframes' keypoints are in.
    pub camera: CameraIntrinsics,
    /// Device name, e.g. `Azure Kinect DK`.
    pub device: String,
    /// Number of microphones used for sound source localisation; 0 when SSL is off.
    pub microphones: u8,
    /// Agent software version.
    pub software_version: String,
    /// Oldest keyframe in the agent's outbox not yet acknowledged, which it resends from; `None` when the
    /// outbox holds nothing unacknowledged.
    pub oldest_unacked: Option<KeyframeId>,
}

/// The odometry constraint between a keyframe and an earlier keyframe of the same robot and epoch.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryEdge {
    /// Seq of the earlier keyframe (normally the previous one).
    pub prev_seq: u64,
    /// Measured pose of this keyframe's camera in the earlier keyframe's camera frame.
    pub t_prev_cur: Isometry3<f64>,
    /// Information matrix of the measurement in g2o's ordering (translation, then rotation); symmetric
    /// positive definite. Only its upper triangle goes on the wire (21 f64, row by row).
    pub information: Matrix6<f64>,
}

/// A keypoint with its ORB descriptor and depth.
///
/// # On the wire
/// Each feature is a fixed [`FEATURE_WIRE_BYTES`](super::FEATURE_WIRE_BYTES)-byte record:
///
/// | bytes  | content                                                                             |
/// |--------|-------------------------------------------------------------------------------------|
/// | 0..32  | descriptor                                                                          |
/// | 32..34 | `x` as i16 little-endian in quarter pixels                                          |
/// | 34..36 | `y` likewise                                                                        |
/// | 36     | `angle` in 1/256 turns                                                              |
/// | 37..39 | u16 little-endian: `octave` in the top 3 bits, depth code in the low 13 (0 = none)   |
///
/// Why this and not f32 points: a 1000-feature keyframe must stay under 40 kB, and the descriptors
/// alone take 32 kB, which leaves 8 bytes per feature for everything else. A 3D point as three f32 would
/// take 12 and bring a keyframe to about 53 kB, yet two of its three numbers repeat the keypoint: a point
/// seen at pixel `(x, y)` with depth `z` is `z K^-1 (x, y, 1)`, so the wire carries the depth only and
/// [`Feature::point_cam`] rebuilds the point from the keyframe's intrinsics. The quantisation errors are
/// below what the sensors and ORB resolve:
/// - pixels: at most 1/8 px (ORB finds corners on the integer grid of each pyramid level), i.e. 1 mm
///   laterally at 5 m for a 600 px focal length; range [`PIXEL_MIN`](super::PIXEL_MIN) to
///   [`PIXEL_MAX`](super::PIXEL_MAX), enough for undistorted 4096-pixel-wide images;
/// - depth: logarithmic over [`DEPTH_MIN`](super::DEPTH_MIN)..[`DEPTH_MAX`](super::DEPTH_MAX) in 8191
///   steps, at most 0.043 % of the depth (0.4 mm at 1 m, 2 mm at 5 m), whereas the Azure Kinect's
///   systematic depth error alone is up to 11 mm + 0.1 % of the distance and Kinect v1 noise grows with
///   the square of the depth;
/// - angle: at most 0.71 degrees (ORB-SLAM's rotation-consistency check uses 12-degree bins);
/// - octave: 0 to [`MAX_OCTAVE`](super::MAX_OCTAVE) (ORB's usual 8 pyramid levels).
///
/// A point that bundle adjustment moved off its keypoint's ray keeps its depth but lands on the ray; the
/// difference is its reprojection error (a pixel or two, millimetres at these depths). The keypoint
/// response is not sent: the server neither matches nor weighs with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    /// Keypoint position in pixels in the undistorted image described by the keyframe's intrinsics.
    pub x: f32,
    pub y: f32,
    /// Pyramid level the keypoint was detected on.
    pub octave: u8,
    /// Keypoint orientation in degrees, OpenCV's convention; wrapped into [0, 360) on the wire.
    pub angle: f32,
    /// Depth (camera z) of the keypoint's 3D point in metres, `None` when the sensor gave none.
    pub depth: Option<f32>,
    /// 256-bit ORB descriptor.
    pub descriptor: [u8; 32],
}

impl Feature {
    /// The feature's 3D point in the camera frame, from its pixel, depth and the intrinsics.
    pub fn point_cam(&self, camera: &CameraIntrinsics) -> Option<Vector3<f64>> {
        let z = f64::from(self.depth?);
        Some(Vector3::new(
            (f64::from(self.x) - camera.cx) / camera.fx * z,
            (f64::from(self.y) - camera.cy) / camera.fy * z,
            z,
        ))
    }
}

/// A keyframe: the unit of the reliable stream. Its id is the envelope's `(robot, epoch, seq)`.
///
/// No dense point cloud travels with it. The merged map is built from the features' points (about 1000
/// per keyframe, hundreds of keyframes per robot), which is what the server's alignment, loop closure
/// and map output need; a cloud worth having for a denser picture would double or triple a keyframe and
/// every byte of a keyframe goes through the durable outbox, which has to drain quickly after a link
/// loss. A dense map, if one is ever wanted, belongs on its own best-effort channel.
#[derive(Debug, Clone, PartialEq)]
pub struct Keyframe {
    /// Capture time of the image, seconds on the robot's sensor clock.
    pub stamp: f64,
    pub t_odom_cam: Isometry3<f64>,
    /// Odometry constraint to an earlier keyframe of the epoch; `None` for an epoch's first keyframe.
    pub odometry: Option<OdometryEdge>,
    /// Pinhole intrinsics of the keypoints' (undistorted) image. Sent with every keyframe so a stored
    /// keyframe is self-contained (40 bytes).
    pub camera: CameraIntrinsics,
    /// Fraction of the image masked out (dynamic sound sources and peer robots) before feature detection.
    pub masked_fraction: f32,
    pub features: Vec<Feature>,
}

impl Keyframe {
    /// The 3D point of feature `i` in the camera frame (see [`Feature::point_cam`]).
    pub fn point_cam(&self, i: usize) -> Option<Vector3<f64>> {
        self.features.get(i)?.point_cam(&self.camera)
    }
}

/// The latest odometry pose of an agent, sent every frame; receivers keep the newest (by envelope epoch
/// and seq) and drop older ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub stamp: f64,
    pub t_odom_cam: Isometry3<f64>,
}

/// The server's acknowledgement to one robot: per epoch, every keyframe below the watermark is stored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ack {
    /// In strictly increasing epoch order.
    pub watermarks: Vec<AckWatermark>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AckWatermark {
    pub epoch: u32,
    /// Lowest seq of the epoch the server has not stored: seqs `0..next_seq` are all stored.
    pub next_seq: u64,
}

/// Where the server's pose graph currently puts a robot's odom frames in the world.
#[derive(Debug, Clone, PartialEq)]
pub struct Correction {
    /// Version of the pose-graph solution these come from; it only grows, across server restarts too, so
    /// a receiver keeps the correction with the highest version.
    pub graph_version: u64,
    /// Every epoch of the robot that is in the world frame, in strictly increasing epoch order. Epochs
    /// not yet merged are absent.
    pub epochs: Vec<EpochCorrection>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpochCorrection {
    pub epoch: u32,
    pub t_world_odom: Isometry3<f64>,
}

/// Every robot's latest pose in the world, so that peers can mask each other without hearing them.
#[derive(Debug, Clone, PartialEq)]
pub struct FleetState {
    /// Version of the pose-graph solution the world poses come from.
    pub graph_version: u64,
    /// One entry per robot, in strictly increasing id order.
    pub robots: Vec<RobotState>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    pub robot: String,
    /// Epoch of the robot's latest pose.
    pub epoch: u32,
    /// Stamp of the robot's latest pose, seconds on its sensor clock.
    pub stamp: f64,
    /// Pose of the robot's base in the world; `None` while its current epoch is not merged into the
    /// world frame.
    pub t_world_base: Option<Isometry3<f64>>,
    /// The box to mask, in the base frame.
    pub footprint: Footprint,
    /// Whether the robot's liveliness token is present.
    pub connected: bool,
}

fn finite(field: &'static str, values: &[f64]) -> Result<(), WireError> {
    if values.iter().all(|v| v.is_finite()) { Ok(()) } else { Err(WireError::NonFinite { field }) }
}

fn invalid(field: &'static str, reason: &str) -> WireError {
    WireError::Invalid { field, reason: reason.to_string() }
}

pub(super) fn check_pose(field: &'static str, t: &Isometry3<f64>) -> Result<(), WireError> {
    let q = t.rotation.quaternion();
    finite(field, t.translation.vector.as_slice())?;
    finite(field, q.coords.as_slice())?;
    if (q.norm() - 1.0).abs() > 1e-6 {
        return Err(invalid(field, "rotation is not a unit quaternion"));
    }
    Ok(())
}

fn check_string(field: &'static str, s: &str, limits: &Limits) -> Result<(), WireError> {
    if s.len() > limits.max_string_len {
        return Err(WireError::StringTooLong { field, len: s.len(), max: limits.max_string_len });
    }
    if s.is_empty() || s.chars().any(char::is_control) {
        return Err(invalid(field, "must be non-empty without control characters"));
    }
    Ok(())
}

fn check_footprint(field: &'static str, f: &Footprint) -> Result<(), WireError> {
    finite(field, &f.size)?;
    finite(field, &f.center.unwrap_or_default())?;
    if f.size.iter().any(|v| *v <= 0.0) {
        return Err(invalid(field, "every side must be positive"));
    }
    Ok(())
}

fn check_camera(field: &'static str, c: &CameraIntrinsics) -> Result<(), WireError> {
    finite(field, &[c.fx, c.fy, c.cx, c.cy])?;
    if c.width == 0 || c.height == 0 || c.fx <= 0.0 || c.fy <= 0.0 {
        return Err(invalid(field, "needs a positive image size and focal lengths"));
    }
    Ok(())
}

fn check_count(what: &'static str, count: usize, max: usize) -> Result<(), WireError> {
    if count > max { Err(WireError::TooMany { what, count: count as u64, max }) } else { Ok(()) }
}

fn check_increasing<K: Ord>(field: &'static str, keys: impl Iterator<Item = K>) -> Result<(), WireError> {
    let mut prev = None;
    for k in keys {
        if prev.as_ref().is_some_and(|p| *p >= k) {
            return Err(invalid(field, "must be in strictly increasing order without duplicates"));
        }
        prev = Some(k);
    }
    Ok(())
}

impl Hello {
    pub(super) fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_string("hello.robot_type", &self.robot_type, limits)?;
        check_string("hello.device", &self.device, limits)?;
        check_string("hello.software_version", &self.software_version, limits)?;
        check_footprint("hello.footprint", &self.footprint)?;
        check_pose("hello.t_base_cam", &self.t_base_cam)?;
        check_camera("hello.camera", &self.camera)
    }
}

impl OdometryEdge {
    fn validate(&self) -> Result<(), WireError> {
        check_pose("keyframe.odometry.t_prev_cur", &self.t_prev_cur)?;
        let field = "keyframe.odometry.information";
        finite(field, self.information.as_slice())?;
        let m = &self.information;
        let scale = m.amax();
        if (m - m.transpose()).amax() > 1e-9 * scale {
            return Err(invalid(field, "not symmetric"));
        }
        if m.cholesky().is_none() {
            return Err(invalid(field, "not positive definite"));
        }
        Ok(())
    }
}

impl Keyframe {
    /// Feature values are checked where they are quantised, in the encoder; decoded ones are in range
    /// by construction.
    pub(super) fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        finite("keyframe.stamp", &[self.stamp])?;
        check_pose("keyframe.t_odom_cam", &self.t_odom_cam)?;
        if let Some(o) = &self.odometry {
            o.validate()?;
        }
        check_camera("keyframe.camera", &self.camera)?;
        let m = self.masked_fraction;
        if !m.is_finite() {
            return Err(WireError::NonFinite { field: "keyframe.masked_fraction" });
        }
        if !(0.0..=1.0).contains(&m) {
            return Err(invalid("keyframe.masked_fraction", "must be in [0, 1]"));
        }
        check_count("keyframe.features", self.features.len(), limits.max_features)
    }
}

impl Pose {
    pub(super) fn validate(&self) -> Result<(), WireError> {
        finite("pose.stamp", &[self.stamp])?;
        check_pose("pose.t_odom_cam", &self.t_odom_cam)
    }
}

impl Ack {
    pub(super) fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_count("ack.watermarks", self.watermarks.len(), limits.max_epochs)?;
        check_increasing("ack.watermarks", self.watermarks.iter().map(|w| w.epoch))
    }
}

impl Correction {
    pub(super) fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_count("correction.epochs", self.epochs.len(), limits.max_epochs)?;
        check_increasing("correction.epochs", self.epochs.iter().map(|e| e.epoch))?;
        self.epochs.iter().try_for_each(|e| check_pose("correction.t_world_odom", &e.t_world_odom))
    }
}

impl FleetState {
    pub(super) fn validate(&self, limits: &Limits) -> Result<(), WireError> {
        check_count("fleet.robots", self.robots.len(), limits.max_fleet_robots)?;
        for r in &self.robots {
            if !is_valid_id(&r.robot) {
                return Err(WireError::InvalidId { field: "fleet.robots.robot", id: clip(&r.robot) });
            }
            finite("fleet.robots.stamp", &[r.stamp])?;
            if let Some(t) = &r.t_world_base {
                check_pose("fleet.robots.t_world_base", t)?;
            }
            check_footprint("fleet.robots.footprint", &r.footprint)?;
        }
        check_increasing("fleet.robots", self.robots.iter().map(|r| r.robot.as_str()))
    }
}
