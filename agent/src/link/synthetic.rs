//! Deterministic synthetic keyframes for streaming tests and benchmarks, before (or without) real
//! odometry.
//!
//! A 12 x 9 x 3 m room with textured walls, floor and ceiling: about 14 000 landmarks, each a 3D point
//! with its own ORB-like descriptor. Each robot drives an ellipse around the room (radius, phase,
//! direction and camera height depend on its id), looking ahead with a slow sideways sweep, so it comes
//! back to places it has seen, and so do other robots: the keyframes carry what place recognition and
//! map merging need. A keyframe observes the landmarks in its view (pixel noise 0.5 px, Kinect-like
//! depth noise growing with the square of the depth, a few descriptor bits flipped, some depths
//! missing), topped up with unmatched clutter features when fewer are visible than asked for. Its pose
//! `T_odom_cam` drifts like odometry: each step is the true motion composed with a small random error,
//! and the odometry edge carries that step with its information.
//!
//! Everything is a function of the seed and the robot id, so an agent restarted half-way regenerates
//! exactly the keyframes it would have produced.
//!
//! World frame: z up, the room spans `[0, 12] x [0, 9] x [0, 3]`. Camera: x right, y down, z forward.

use af_common::config::{CameraIntrinsics, Footprint};
use af_common::protocol::{Feature, Hello, Keyframe, OdometryEdge, Pose};
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

const ROOM: [f64; 3] = [12.0, 9.0, 3.0];
/// Landmarks per square metre on walls, floor and ceiling.
const WALL_DENSITY: f64 = 60.0;
const FLOOR_DENSITY: f64 = 30.0;
/// Odometry error per keyframe step: translation (m) and rotation (rad) standard deviations.
const SIGMA_T: f64 = 0.004;
const SIGMA_R: f64 = 0.0015;
/// Keyframes per second and camera frames per second of the simulated robot.
pub const KEYFRAME_HZ: f64 = 2.0;
pub const FRAME_HZ: f64 = 30.0;

/// The camera the keyframes are taken with (640 x 480, 525 px focal length, like a Kinect's).
pub fn camera() -> CameraIntrinsics {
    CameraIntrinsics { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }
}

/// Pose of the camera in the base frame of the simulated robots: 0.1 m ahead of the base centre, 1 m up
/// minus the robot's camera-height offset, looking forward (base x) with image x to the right (base -y).
fn t_base_cam(height: f64) -> Isometry3<f64> {
    // Columns are the camera axes in base coordinates: x_cam = -y_base, y_cam = -z_base, z_cam = x_base.
    let r = Rotation3::from_matrix_unchecked(Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0));
    Isometry3::from_parts(Translation3::new(0.1, 0.0, height), UnitQuaternion::from_rotation_matrix(&r))
}

struct Landmark {
    p: Point3<f64>,
    descriptor: [u8; 32],
    angle: f32,
}

/// The shared room; build it once and make robots from it.
pub struct World {
    landmarks: Vec<Landmark>,
    seed: u64,
}

/// A stable 64-bit hash of a string (FNV-1a), so robot-dependent choices do not depend on Rust's
/// randomised hasher.
fn fnv(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x1000_0000_01b3))
}

fn rng(seed: u64, a: u64, b: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ a.rotate_left(17) ^ b.wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

fn gaussian(r: &mut ChaCha8Rng) -> f64 {
    // Box-Muller; 1 - u keeps the logarithm finite.
    let u: f64 = r.random();
    let v: f64 = r.random();
    (-2.0 * (1.0 - u).ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

impl World {
    pub fn new(seed: u64) -> World {
        let mut r = rng(seed, 1, 0);
        let mut landmarks = Vec::new();
        let [lx, ly, lz] = ROOM;
        // (origin, u axis, v axis, extent u, extent v, density)
        let surfaces = [
            (Vector3::zeros(), Vector3::x(), Vector3::z(), lx, lz, WALL_DENSITY),
            (Vector3::new(0.0, ly, 0.0), Vector3::x(), Vector3::z(), lx, lz, WALL_DENSITY),
            (Vector3::zeros(), Vector3::y(), Vector3::z(), ly, lz, WALL_DENSITY),
            (Vector3::new(lx, 0.0, 0.0), Vector3::y(), Vector3::z(), ly, lz, WALL_DENSITY),
            (Vector3::zeros(), Vector3::x(), Vector3::y(), lx, ly, FLOOR_DENSITY),
            (Vector3::new(0.0, 0.0, lz), Vector3::x(), Vector3::y(), lx, ly, FLOOR_DENSITY),
        ];
        for (o, u, v, eu, ev, density) in surfaces {
            let n = (eu * ev * density) as usize;
            for _ in 0..n {
                let p = o + u * (r.random::<f64>() * eu) + v * (r.random::<f64>() * ev);
                let mut descriptor = [0u8; 32];
                r.fill(&mut descriptor[..]);
                landmarks.push(Landmark { p: Point3::from(p), descriptor, angle: r.random::<f32>() * 360.0 });
            }
        }
        World { landmarks, seed }
    }

    pub fn landmarks(&self) -> usize {
        self.landmarks.len()
    }

    /// A robot driving in this world.
    pub fn robot(&self, robot: &str, features: usize) -> SyntheticRobot<'_> {
        let h = fnv(robot);
        let mut r = rng(self.seed, h, 2);
        let path = Path {
            radius: [3.0 + 1.0 * r.random::<f64>(), 2.2 + 0.8 * r.random::<f64>()],
            phase: r.random::<f64>() * std::f64::consts::TAU,
            direction: if r.random::<bool>() { 1.0 } else { -1.0 },
            height: 0.8 + 0.5 * r.random::<f64>(),
            sweep: 0.25 + 0.2 * r.random::<f64>(),
        };
        SyntheticRobot { world: self, id: robot.to_string(), hash: h, features, path, odom: Vec::new() }
    }
}

/// The ellipse a robot drives around the room centre.
#[derive(Debug, Clone, Copy)]
struct Path {
    radius: [f64; 2],
    phase: f64,
    direction: f64,
    height: f64,
    /// Amplitude (rad) of the sideways look.
    sweep: f64,
}

/// Metres driven between keyframes.
const STEP_M: f64 = 0.3;

impl Path {
    /// Ground-truth camera pose after `s` keyframe steps (fractional between keyframes).
    fn t_world_cam(&self, s: f64) -> Isometry3<f64> {
        let [a, b] = self.radius;
        // Approximate perimeter (Ramanujan) turns the arc length into the angle.
        let h = ((a - b) / (a + b)).powi(2);
        let perimeter = std::f64::consts::PI * (a + b) * (1.0 + 3.0 * h / (10.0 + (4.0 - 3.0 * h).sqrt()));
        let theta = self.phase + self.direction * std::f64::consts::TAU * s * STEP_M / perimeter;
        let c = Vector3::new(ROOM[0] / 2.0, ROOM[1] / 2.0, 0.0);
        let pos = c + Vector3::new(a * theta.cos(), b * theta.sin(), self.height);
        let tangent = Vector3::new(-a * theta.sin(), b * theta.cos(), 0.0) * self.direction;
        let yaw = tangent.y.atan2(tangent.x) + self.sweep * (s * 0.21).sin();
        let t_world_base = Isometry3::from_parts(
            Translation3::new(pos.x, pos.y, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
        );
        t_world_base * t_base_cam(self.height)
    }
}

/// One generated keyframe with its ground truth.
#[derive(Debug, Clone)]
pub struct SyntheticKeyframe {
    pub keyframe: Keyframe,
    /// True pose of the camera in the world.
    pub t_world_cam: Isometry3<f64>,
    /// How many features observe a landmark (the rest is clutter).
    pub matched: usize,
}

/// A simulated robot: keyframe `seq` of its single epoch, its poses, its announcement.
pub struct SyntheticRobot<'w> {
    world: &'w World,
    id: String,
    hash: u64,
    features: usize,
    path: Path,
    /// Odometry poses computed so far (index = seq).
    odom: Vec<Isometry3<f64>>,
}

fn small_motion(r: &mut ChaCha8Rng) -> Isometry3<f64> {
    let t = Vector3::new(gaussian(r), gaussian(r), gaussian(r)) * SIGMA_T;
    let w = Vector3::new(gaussian(r), gaussian(r), gaussian(r)) * SIGMA_R;
    Isometry3::from_parts(Translation3::from(t), UnitQuaternion::from_scaled_axis(w))
}

impl SyntheticRobot<'_> {
    pub fn id(&self) -> &str {
        &self.id
    }

    /// What the robot announces: type, footprint (a 0.5 x 0.4 x 0.6 m box), camera and its mount.
    pub fn hello(&self) -> Hello {
        Hello {
            robot_type: "spark".into(),
            footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
            t_base_cam: t_base_cam(self.path.height),
            camera: camera(),
            device: "synthetic".into(),
            microphones: 0,
            software_version: env!("CARGO_PKG_VERSION").into(),
            oldest_unacked: None,
        }
    }

    /// Ground-truth camera pose at keyframe `seq`.
    pub fn t_world_cam(&self, seq: u64) -> Isometry3<f64> {
        self.path.t_world_cam(seq as f64)
    }

    /// The odometry step from keyframe `seq - 1` to `seq`: the true motion with a small error.
    fn odometry_step(&self, seq: u64) -> Isometry3<f64> {
        let truth = self.t_world_cam(seq - 1).inverse() * self.t_world_cam(seq);
        truth * small_motion(&mut rng(self.world.seed, self.hash, 1_000_000 + seq))
    }

    /// `T_odom_cam` at keyframe `seq`; the odom frame is the camera frame of keyframe 0.
    pub fn t_odom_cam(&mut self, seq: u64) -> Isometry3<f64> {
        while self.odom.len() as u64 <= seq {
            let k = self.odom.len() as u64;
            let next = if k == 0 { Isometry3::identity() } else { self.odom[k as usize - 1] * self.odometry_step(k) };
            self.odom.push(next);
        }
        self.odom[seq as usize]
    }

    /// Where the odom frame is in the world: the true pose of keyframe 0's camera.
    pub fn t_world_odom(&self) -> Isometry3<f64> {
        self.t_world_cam(0)
    }

    /// Capture time of keyframe `seq`.
    pub fn stamp(&self, seq: u64) -> f64 {
        1000.0 + seq as f64 / KEYFRAME_HZ
    }

    /// The camera pose stream at `frame` (30 frames per second): odometry of the last keyframe plus
    /// the true motion since.
    pub fn pose(&mut self, frame: u64) -> Pose {
        let per_kf = FRAME_HZ / KEYFRAME_HZ;
        let s = frame as f64 / per_kf;
        let k = s.floor() as u64;
        let since = self.t_world_cam(k).inverse() * self.path.t_world_cam(s);
        Pose { stamp: 1000.0 + frame as f64 / FRAME_HZ, t_odom_cam: self.t_odom_cam(k) * since }
    }

    /// Keyframe `seq`.
    pub fn keyframe(&mut self, seq: u64) -> SyntheticKeyframe {
        let t_world_cam = self.t_world_cam(seq);
        let t_odom_cam = self.t_odom_cam(seq);
        let odometry = (seq > 0).then(|| {
            let t_prev_cur = self.odom[seq as usize - 1].inverse() * t_odom_cam;
            let mut information = Matrix6::zeros();
            for i in 0..3 {
                information[(i, i)] = 1.0 / (SIGMA_T * SIGMA_T);
                information[(i + 3, i + 3)] = 1.0 / (SIGMA_R * SIGMA_R);
            }
            OdometryEdge { prev_seq: seq - 1, t_prev_cur, information }
        });
        let cam = camera();
        let mut r = rng(self.world.seed, self.hash, seq);
        let t_cam_world = t_world_cam.inverse();
        let mut visible: Vec<Feature> = Vec::new();
        for l in &self.world.landmarks {
            let p = t_cam_world * l.p;
            if !(0.3..8.0).contains(&p.z) {
                continue;
            }
            let x = cam.fx * p.x / p.z + cam.cx;
            let y = cam.fy * p.y / p.z + cam.cy;
            if !(8.0..cam.width as f64 - 8.0).contains(&x) || !(8.0..cam.height as f64 - 8.0).contains(&y) {
                continue;
            }
            visible.push(Feature {
                x: x as f32,
                y: y as f32,
                octave: 0,
                angle: l.angle,
                depth: Some(p.z as f32),
                descriptor: l.descriptor,
            });
        }
        // A deterministic subset when more are visible than asked for (partial Fisher-Yates).
        let n = visible.len().min(self.features);
        for i in 0..n {
            let j = r.random_range(i..visible.len());
            visible.swap(i, j);
        }
        visible.truncate(n);
        let matched = visible.len();
        for f in &mut visible {
            f.x = (f64::from(f.x) + 0.5 * gaussian(&mut r)).clamp(0.0, cam.width as f64 - 1.0) as f32;
            f.y = (f64::from(f.y) + 0.5 * gaussian(&mut r)).clamp(0.0, cam.height as f64 - 1.0) as f32;
            let z = f64::from(f.depth.unwrap_or(1.0));
            // Farther points are found on coarser pyramid levels.
            f.octave = ((z / 1.2).log(1.2).max(0.0) as u8 + r.random_range(0..2)).min(7);
            f.angle = (f64::from(f.angle) + 3.0 * gaussian(&mut r)).rem_euclid(360.0) as f32;
            f.depth = if r.random_bool(0.05) {
                None
            } else {
                Some((z + 0.0015 * z * z * gaussian(&mut r)).clamp(0.11, 99.0) as f32)
            };
            for _ in 0..6 {
                let bit = r.random_range(0..256usize);
                f.descriptor[bit / 8] ^= 1 << (bit % 8);
            }
        }
        while visible.len() < self.features {
            let mut descriptor = [0u8; 32];
            r.fill(&mut descriptor[..]);
            visible.push(Feature {
                x: r.random_range(0.0..cam.width as f32 - 1.0),
                y: r.random_range(0.0..cam.height as f32 - 1.0),
                octave: r.random_range(0..8),
                angle: r.random_range(0.0..360.0),
                depth: r.random_bool(0.8).then(|| r.random_range(0.5..4.0)),
                descriptor,
            });
        }
        let keyframe = Keyframe {
            stamp: self.stamp(seq),
            t_odom_cam,
            odometry,
            camera: cam,
            masked_fraction: (0.15 + 0.15 * (seq as f64 * 0.37).sin()) as f32,
            features: visible,
        };
        SyntheticKeyframe { keyframe, t_world_cam, matched }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use af_common::protocol::{Envelope, Limits, Payload};

    #[test]
    fn keyframes_are_deterministic_and_observe_the_room() {
        let world = World::new(7);
        assert!(world.landmarks() > 10_000);
        let mut a = world.robot("alpha", 1000);
        let k5 = a.keyframe(5);
        let mut a2 = world.robot("alpha", 1000);
        assert_eq!(a2.keyframe(5).keyframe, k5.keyframe, "same seed, robot and seq give the same keyframe");
        assert_ne!(world.robot("beta", 1000).keyframe(5).keyframe, k5.keyframe);
        assert_eq!(k5.keyframe.features.len(), 1000);
        assert!(k5.matched > 600, "most features observe landmarks: {}", k5.matched);
        // Every observed feature back-projects near its landmark's position in the camera: the depth and
        // pixel carry the geometry.
        let cam = camera();
        let mut checked = 0;
        for f in &k5.keyframe.features[..k5.matched] {
            let Some(p) = f.point_cam(&cam) else { continue };
            let p_world = k5.t_world_cam * Point3::from(p);
            // Five standard deviations of the depth noise, plus the pixel noise and quantisation.
            let tol = 5.0 * 0.0015 * p.z * p.z + 0.01;
            let on_surface = [p_world.x, p_world.x - 12.0, p_world.y, p_world.y - 9.0, p_world.z, p_world.z - 3.0]
                .iter()
                .any(|d| d.abs() < tol);
            assert!(on_surface, "{p_world:?}");
            checked += 1;
        }
        assert!(checked > 500);
        // Odometry drifts slowly: after 100 steps (30 m) the error is centimetres to decimetres.
        let drift = (a.t_world_odom() * a.t_odom_cam(100)).translation.vector - a.t_world_cam(100).translation.vector;
        assert!(drift.norm() < 0.5 && drift.norm() > 1e-4, "drift {}", drift.norm());
        // The edge is consistent with the poses.
        let k6 = a.keyframe(6).keyframe;
        let e = k6.odometry.unwrap();
        assert!(
            ((k5.keyframe.t_odom_cam * e.t_prev_cur).translation.vector - k6.t_odom_cam.translation.vector).norm()
                < 1e-9
        );
        // The robot moves STEP_M between keyframes.
        let step = (a.t_world_cam(6).translation.vector - a.t_world_cam(5).translation.vector).norm();
        assert!((step - STEP_M).abs() < 0.05, "{step}");
    }

    #[test]
    fn keyframes_encode_within_the_budget() {
        let world = World::new(1);
        let mut r = world.robot("r1", 1000);
        for seq in [0, 1, 50] {
            let k = r.keyframe(seq).keyframe;
            let bytes = Envelope { robot: "r1".into(), epoch: 0, seq, payload: Payload::Keyframe(k) }
                .encode(&Limits::default())
                .unwrap();
            assert!(bytes.len() <= 40_000, "{} bytes", bytes.len());
        }
        let hello = r.hello();
        Envelope { robot: "r1".into(), epoch: 0, seq: 0, payload: Payload::Hello(hello.clone()) }
            .encode(&Limits::default())
            .unwrap();
        // The camera looks forward: base x is camera z.
        let fwd = hello.t_base_cam.rotation * Vector3::z();
        assert!((fwd - Vector3::x()).norm() < 1e-12);
        let p = r.pose(45);
        assert!((p.stamp - 1001.5).abs() < 1e-9);
        // Frame 45 is keyframe 3 (15 frames per keyframe): same pose.
        assert!((p.t_odom_cam.translation.vector - r.t_odom_cam(3).translation.vector).norm() < 1e-9);
    }
}
