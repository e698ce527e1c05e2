//! A synthetic fleet, the generator of the mapping tests, the criterion bench, the `synthetic_fleet_logs`
//! example and [`crate::bench`]: a world of 3D landmarks with random ORB descriptors (optionally with an
//! aliasing copy of one patch), robots walking polylines with drifting odometry, and the RGB-D keyframes
//! ([`Keyframe`], [`Hello`]) they would send, observing the landmarks with pixel, depth and descriptor
//! noise, dropouts and clutter. Deterministic for a given seed.

use af_common::config::{CameraIntrinsics, Footprint};
use af_common::protocol::{Feature, Hello, Keyframe, KeyframeId, OdometryEdge};
use af_common::se3;
use nalgebra::{Isometry3, Matrix3, Matrix6, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub type Desc = [u8; 32];

pub fn camera() -> CameraIntrinsics {
    CameraIntrinsics { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }
}

pub fn random_descriptor(rng: &mut impl Rng) -> Desc {
    std::array::from_fn(|_| rng.random::<u8>())
}

pub fn perturb(d: &Desc, flip: f64, rng: &mut impl Rng) -> Desc {
    let mut out = *d;
    for byte in out.iter_mut() {
        for bit in 0..8 {
            if rng.random_bool(flip) {
                *byte ^= 1 << bit;
            }
        }
    }
    out
}

pub fn gauss(rng: &mut impl Rng) -> f64 {
    // Box-Muller.
    let u1: f64 = rng.random_range(1e-12..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

pub struct World {
    pub points: Vec<Vector3<f64>>,
    pub descriptors: Vec<Desc>,
    /// Indices of the aliasing copy's landmarks.
    pub copy: std::ops::Range<usize>,
}

/// Landmarks uniformly in a box, and a copy of the landmarks within `patch_radius` of `patch_from`
/// (same descriptors) moved by `patch_offset`.
pub fn world(
    seed: u64,
    lo: [f64; 3],
    hi: [f64; 3],
    count: usize,
    patch: Option<(Vector3<f64>, f64, Vector3<f64>)>,
) -> World {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut points = Vec::with_capacity(count);
    let mut descriptors = Vec::with_capacity(count);
    for _ in 0..count {
        points.push(Vector3::from_fn(|i, _| rng.random_range(lo[i]..hi[i])));
        descriptors.push(random_descriptor(&mut rng));
    }
    let start = points.len();
    if let Some((centre, radius, offset)) = patch {
        for i in 0..count {
            if (points[i] - centre).norm() <= radius {
                points.push(points[i] + offset);
                descriptors.push(descriptors[i]);
            }
        }
    }
    let end = points.len();
    World { points, descriptors, copy: start..end }
}

/// `T_world_cam` of a camera at `p` (height included) looking horizontally along heading `yaw` (world z up).
pub fn camera_pose(p: Vector3<f64>, yaw: f64) -> Isometry3<f64> {
    let (s, c) = yaw.sin_cos();
    let r = Matrix3::new(s, 0.0, c, -c, 0.0, s, 0.0, -1.0, 0.0);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Isometry3::from_parts(Translation3::from(p), rot)
}

/// Ground-truth keyframe poses along a polyline at `height`: one every `step` metres, and in-place
/// turns at the corners in steps of at most `turn_step` radians.
pub fn path(waypoints: &[[f64; 2]], height: f64, step: f64, turn_step: f64) -> Vec<Isometry3<f64>> {
    let mut out = Vec::new();
    let mut yaw_prev: Option<f64> = None;
    for w in waypoints.windows(2) {
        let a = Vector3::new(w[0][0], w[0][1], height);
        let b = Vector3::new(w[1][0], w[1][1], height);
        let d = b - a;
        let yaw = d.y.atan2(d.x);
        if let Some(y0) = yaw_prev {
            let mut delta = yaw - y0;
            while delta > std::f64::consts::PI {
                delta -= 2.0 * std::f64::consts::PI;
            }
            while delta < -std::f64::consts::PI {
                delta += 2.0 * std::f64::consts::PI;
            }
            let n = (delta.abs() / turn_step).ceil() as usize;
            for i in 1..n {
                out.push(camera_pose(a, y0 + delta * i as f64 / n as f64));
            }
        }
        let n = (d.norm() / step).round().max(1.0) as usize;
        for i in 0..n {
            out.push(camera_pose(a + d * (i as f64 / n as f64), yaw));
        }
        yaw_prev = Some(yaw);
    }
    if let (Some(last), Some(yaw)) = (waypoints.last(), yaw_prev) {
        out.push(camera_pose(Vector3::new(last[0], last[1], height), yaw));
    }
    out
}

pub struct Run {
    pub robot: String,
    pub hello: Hello,
    /// Ground truth `T_world_cam` per keyframe.
    pub gt: Vec<Isometry3<f64>>,
    pub keyframes: Vec<(KeyframeId, Keyframe)>,
}

pub struct Noise {
    /// Odometry noise per keyframe: metres and radians (standard deviations).
    pub odom_translation: f64,
    pub odom_rotation: f64,
    pub pixel: f64,
    /// Depth noise `a + b z^2`.
    pub depth_a: f64,
    pub depth_b: f64,
    pub bit_flip: f64,
    /// Observations lost.
    pub dropout: f64,
    /// Extra features with random descriptors (clutter).
    pub clutter: usize,
    pub max_features: usize,
}

impl Default for Noise {
    fn default() -> Self {
        Self {
            odom_translation: 0.01,
            odom_rotation: 0.4f64.to_radians(),
            pixel: 0.5,
            depth_a: 0.002,
            depth_b: 0.0015,
            bit_flip: 0.02,
            dropout: 0.1,
            clutter: 50,
            max_features: 1000,
        }
    }
}

pub fn hello() -> Hello {
    Hello {
        robot_type: "spark".into(),
        footprint: Footprint { size: [0.5, 0.4, 0.8], center: None },
        t_base_cam: Isometry3::identity(),
        camera: camera(),
        device: "synthetic".into(),
        microphones: 0,
        software_version: "test".into(),
        oldest_unacked: None,
    }
}

/// Keyframes of one robot: the odom frame is its first camera frame; odometry drifts.
pub fn simulate(
    robot: &str,
    world: &World,
    gt: Vec<Isometry3<f64>>,
    stamp0: f64,
    dt: f64,
    noise: &Noise,
    seed: u64,
) -> Run {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cam = camera();
    let mut keyframes = Vec::with_capacity(gt.len());
    let mut t_odom_cam = Isometry3::identity();
    let mut info = Matrix6::zeros();
    for i in 0..3 {
        info[(i, i)] = 1.0 / noise.odom_translation.powi(2);
        info[(i + 3, i + 3)] = 1.0 / noise.odom_rotation.powi(2);
    }
    for (k, pose) in gt.iter().enumerate() {
        let odometry = if k == 0 {
            None
        } else {
            let rel = gt[k - 1].inv_mul(pose);
            let xi = Vector6::from_fn(|i, _| {
                gauss(&mut rng) * if i < 3 { noise.odom_translation } else { noise.odom_rotation }
            });
            let measured = rel * se3::se3_exp(&xi);
            t_odom_cam *= measured;
            Some(OdometryEdge { prev_seq: k as u64 - 1, t_prev_cur: measured, information: info })
        };
        let inv = pose.inverse();
        let mut features = Vec::new();
        for (p, d) in world.points.iter().zip(&world.descriptors) {
            let pc = inv.transform_point(&(*p).into());
            if pc.z < 0.3 || pc.z > 6.0 {
                continue;
            }
            let u = cam.fx * pc.x / pc.z + cam.cx + gauss(&mut rng) * noise.pixel;
            let v = cam.fy * pc.y / pc.z + cam.cy + gauss(&mut rng) * noise.pixel;
            if u < 0.0 || v < 0.0 || u >= cam.width as f64 || v >= cam.height as f64 || rng.random_bool(noise.dropout) {
                continue;
            }
            let z = pc.z + gauss(&mut rng) * (noise.depth_a + noise.depth_b * pc.z * pc.z);
            features.push(Feature {
                x: u as f32,
                y: v as f32,
                octave: 0,
                angle: 0.0,
                depth: Some(z as f32),
                descriptor: perturb(d, noise.bit_flip, &mut rng),
            });
        }
        for _ in 0..noise.clutter {
            features.push(Feature {
                x: rng.random_range(0.0..cam.width as f32),
                y: rng.random_range(0.0..cam.height as f32),
                octave: 0,
                angle: 0.0,
                depth: Some(rng.random_range(0.5..5.0)),
                descriptor: random_descriptor(&mut rng),
            });
        }
        // Keep the strongest `max_features`: here a random subset.
        while features.len() > noise.max_features {
            let j = rng.random_range(0..features.len());
            features.swap_remove(j);
        }
        keyframes.push((
            KeyframeId { epoch: 0, seq: k as u64 },
            Keyframe {
                stamp: stamp0 + dt * k as f64,
                t_odom_cam,
                odometry,
                camera: cam,
                masked_fraction: 0.0,
                features,
            },
        ));
    }
    Run { robot: robot.to_string(), hello: hello(), gt, keyframes }
}

/// Every run's keyframes in stamp order: `(run index, keyframe index)`.
pub fn interleave(runs: &[Run]) -> Vec<(usize, usize)> {
    let mut order: Vec<(f64, usize, usize)> = Vec::new();
    for (r, run) in runs.iter().enumerate() {
        for (k, (_, kf)) in run.keyframes.iter().enumerate() {
            order.push((kf.stamp, r, k));
        }
    }
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    order.into_iter().map(|(_, r, k)| (r, k)).collect()
}

/// Translation and rotation error (metres, degrees) between two relative poses.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inv_mul(b);
    (d.translation.vector.norm(), se3::so3_angle(&d.rotation).to_degrees())
}

/// The world: landmarks around two 8 x 6 m rectangles side by side, and a copy of the landmarks within
/// 1.5 m of (9.5, 0, 1.2) (seen when approaching the corner (8, 0) heading +x) moved to (17.5, 6, 1.2), which
/// robot c approaches the same way along its top side.
fn fleet_world(seed: u64) -> World {
    world(
        42 + seed,
        [-4.0, -4.0, 0.0],
        [20.0, 10.0, 2.5],
        20_000,
        Some((Vector3::new(9.5, 0.0, 1.2), 1.5, Vector3::new(8.0, 6.0, 0.0))),
    )
}

fn fleet_runs(w: &World, seed: u64) -> Vec<Run> {
    let step = 0.3;
    let turn = 15f64.to_radians();
    let noise = Noise::default();
    // a: one and a half laps of the left rectangle; b: the same rectangle from another corner; c: the right
    // rectangle clockwise, sharing the side x = 8 (heading +y) with both. c starts 10 s earlier, so it sees
    // the copy of the patch before a reaches the shared side: the look-alike loops arrive before any merge.
    let a =
        path(&[[0.0, 0.0], [8.0, 0.0], [8.0, 6.0], [0.0, 6.0], [0.0, 0.0], [8.0, 0.0], [8.0, 3.0]], 1.0, step, turn);
    let b = path(&[[8.0, 6.0], [0.0, 6.0], [0.0, 0.0], [8.0, 0.0], [8.0, 6.0], [4.0, 6.0]], 1.0, step, turn);
    let c =
        path(&[[8.0, 0.0], [8.0, 6.0], [16.0, 6.0], [16.0, 0.0], [8.0, 0.0], [8.0, 6.0], [12.0, 6.0]], 1.0, step, turn);
    vec![
        simulate("a", w, a, 0.0, 0.5, &noise, 1 + 10 * seed),
        simulate("b", w, b, 0.17, 0.5, &noise, 2 + 10 * seed),
        simulate("c", w, c, -10.0, 0.5, &noise, 3 + 10 * seed),
    ]
}

/// The mapping tests' fleet: three robots through the world of [`fleet_world`] (see [`fleet_runs`]).
pub fn aliasing_fleet(seed: u64) -> Vec<Run> {
    fleet_runs(&fleet_world(seed), seed)
}
