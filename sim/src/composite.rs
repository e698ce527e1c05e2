//! Real-frame composites: a simulated walking, talking body rendered into real RGB-D frames (7-Scenes), with
//! the ground truth the simulator's own datasets carry (issue 17: masks measured on real imagery).
//!
//! The real sequence supplies colour, depth and the camera poses `T_world_cam` (its "world" is KinectFusion's
//! frame, whatever way up that is). Added on top:
//!
//! - **Gravity and the level frame.** 7-Scenes has no gravity, and a hand-held camera is pitched down at
//!   counters and tables, so the cameras' mean down axis is only a prior. Gravity is the mean normal of the
//!   horizontal surfaces in the real depth (counter tops, the table, the floor; every 10th frame, found by
//!   narrowing a cone around the prior), and the floor is the lowest horizontal surface with real support. The
//!   *level frame* has its origin on the floor under the first camera, z up, x the first camera's optical axis
//!   made horizontal, y left. It is also the robot's **base frame** at the start (the camera's starting pose
//!   levelled, on the floor like a robot's base), so `robot.t_base_cam` in `calibration.toml` is the first
//!   camera's pose in it: its height (`--floor-below` overrides the measured one) and a pitch and roll, no yaw.
//!   Real points 0.15-1.9 m above the floor mark occupied floor cells, where the mover never stands.
//! - **The mover.** A person-sized box (0.5 m wide, 0.3 m deep, 1.7 m tall; a box rather than a cylinder so its
//!   broad faces keep their texture sharp for ORB), textured with a seeded high-contrast pattern, walking at
//!   about 0.55 m/s on the floor. Its path is fixed in the world and planned with the simulator's trajectory
//!   planner through waypoints that lead the camera: each waypoint is where the camera will look about two
//!   seconds later, 1.5-2.1 m ahead and alternately left and right of the optical axis (moved to the nearest
//!   unoccupied spot 1.2-2.5 m from the camera), so the body crosses the view again and again. Counters and the
//!   table in front of it hide its lower part, as they would a person's. Seeds vary the
//!   distances, the swings, the texture and the speech.
//! - **Compositing.** Per pixel, the mover is ray-cast from the frame's camera pose; where it is nearer than the
//!   real depth (or the real depth is invalid) its colour and its depth z replace the real ones and the oracle
//!   mask is 255. Every other pixel keeps the real colour and depth exactly (7-Scenes' 65535 "invalid" becomes
//!   the layout's 0). Raw 7-Scenes colour and depth are not registered pixel to pixel; the mover is drawn at the
//!   same pixels in both, so its own colour and depth agree while the real background stays as misregistered
//!   as it was (a few pixels at edges), which the odometry saw before too.
//! - **Sound.** The mover's voice (the shipped speech clips, placed by the simulator's recorded-speech
//!   generator) comes from its mouth; the device's cooling fan, just behind the array, is the ego noise. Both go
//!   through the simulator's room acoustics (image sources, diffuse tail, moving source and array), then its
//!   diffuse background and microphone self-noise. The kitchen's walls are unknown, so the acoustic room is a
//!   shoebox aligned with the level frame around everything the sequence spans, with a 1.2 m margin and
//!   the simulator's default reverberation time. The array is the device file's (Azure Kinect) at its
//!   `T_cam_mic` on the real camera's poses.

use std::path::{Path, PathBuf};
use std::time::Instant;

use af_common::config::{
    Calibration, CameraIntrinsics, DeviceConfig, FleetConfig, FleetRobot, Footprint, MicArrayConfig, PoseConfig,
    RobotConfig,
};
use af_common::dataset::{Dataset, DatasetWriter, FrameRange, OpenOptions, SourceRow, write_fleet_config};
use af_common::se3;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;

use crate::SimError;
use crate::audio::acoustics::{self, PairGeometry, Room};
use crate::audio::signals::{self, Host, SpeechBank};
use crate::audio::{digitise, interleave_full_scale};
use crate::generate::{FrameOut, bar, source_row, write_frame};
use crate::geometry::{self, Shape};
use crate::render::Frame;
use crate::rng::{self, Purpose};
use crate::scenario::{AudioConfig, MaterialConfig, Pattern, SourceConfig, SourceKind};
use crate::texture::{self, Texture};
use crate::trajectory::{MotionLimits, Trajectory, Waypoint};

/// The 7-Scenes sequence the composite is made from by default, under the data folder (`AF_DATA`).
pub const DEFAULT_FRAMES: &str = "rgbd/7scenes-redkitchen-a";
/// Raw depth that 7-Scenes uses for "no measurement" besides 0.
const INVALID_7SCENES: u16 = u16::MAX;
/// Height of the first camera above the floor when neither given nor measured: a hand-held camera at chest
/// height.
pub const DEFAULT_CAMERA_HEIGHT: f64 = 1.4;
/// Size of the mover: width (across its heading), depth (along it) and height, metres.
pub const MOVER_SIZE: [f64; 3] = [0.5, 0.3, 1.7];
/// Walking speed, m/s.
pub const WALK_SPEED: f64 = 0.55;
/// Mouth in the mover's body frame (origin at the box centre, x its heading, z up): near the top, at the front.
pub const MOUTH: [f64; 3] = [0.12, 0.0, 0.7];
/// The device's cooling fan in the camera frame: behind the array (cam -z), inside the hand-held device.
pub const FAN_IN_CAM: [f64; 3] = [0.0, -0.01, -0.16];
/// Ground truth of the mover in the robot folder: TUM trajectory of `T_world_body` (the box centre, x its
/// heading, z up) at the frame stamps. Not part of the dataset format; readers ignore it.
pub const MOVER_FILE: &str = "mover.txt";
/// Name of the voice in `sources.csv`.
pub const VOICE: &str = "mover.voice";

/// How the mover uses its voice.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MoverMode {
    /// Talking most of the time: utterances with their natural gaps, in spans of 4-8 s between 0.6-1.2 s breaks
    /// (audible at 78-85 % of the frames for seeds 1-10 on frames 0-499).
    Talking,
    /// Never a sound: only the odometry's and the masks' own cues can find it.
    Silent,
    /// Talking in 1.5-3.5 s stretches separated by 1.5-3 s pauses (audible at 54 % of the frames, seed 1).
    Pausing,
}

/// What to composite.
#[derive(Debug, Clone)]
pub struct CompositeOptions {
    /// The 7-Scenes sequence folder.
    pub frames: PathBuf,
    /// Only these frames of it.
    pub range: Option<FrameRange>,
    pub seed: u64,
    pub mode: MoverMode,
    /// Device file for the microphone array and `T_cam_mic` (configs/azure_kinect.toml).
    pub device: PathBuf,
    /// Folder of speech WAVs (configs/scenarios/speech).
    pub speech: PathBuf,
    /// Robot id of the output (folder name and fleet id).
    pub robot_id: String,
    /// Distance of the floor below the first camera, metres; `None`: measured from the depth.
    pub floor_below: Option<f64>,
    pub threads: usize,
    pub progress: bool,
}

impl CompositeOptions {
    /// Defaults for everything but the inputs.
    pub fn new(frames: PathBuf, device: PathBuf, speech: PathBuf) -> Self {
        Self {
            frames,
            range: None,
            seed: 1,
            mode: MoverMode::Talking,
            device,
            speech,
            robot_id: "kitchen".into(),
            floor_below: None,
            threads: 2,
            progress: false,
        }
    }
}

/// What was composited.
#[derive(Debug, Clone)]
pub struct CompositeSummary {
    pub frames: usize,
    /// Height of the first camera above the floor, metres, and whether it was measured from the depth.
    pub camera_height: f64,
    /// Angle between the gravity used and the cameras' mean down axis, degrees.
    pub gravity_vs_cameras_deg: f64,
    /// Mean and largest fraction of the image covered by the visible mover.
    pub mean_dynamic: f64,
    pub max_dynamic: f64,
    /// Frames where the mover covers at least 5 % of the image (the frames `--score-masks` scores).
    pub dynamic_frames: usize,
    /// Fraction of frames at which the voice is audible.
    pub audible_fraction: f64,
    /// Distance from the camera to the mover's centre: least and largest over the frames where it is visible.
    pub visible_distance: Option<(f64, f64)>,
    pub clipped_samples: usize,
    pub seconds: f64,
}

/// The walking body: its path in the level frame and how it looks.
pub struct Mover {
    /// Level frame in the world (origin on the floor, z up).
    pub t_world_level: Isometry3<f64>,
    /// Path on the floor of the level frame; its time 0 is the first frame's stamp `t0`.
    pub trajectory: Trajectory,
    pub t0: f64,
    pub texture: Texture,
    /// Brightness of the body in the kitchen's light.
    pub gain: f64,
}

impl Mover {
    pub fn shape() -> Shape {
        Shape::Box { half: [MOVER_SIZE[1] / 2.0, MOVER_SIZE[0] / 2.0, MOVER_SIZE[2] / 2.0] }
    }

    /// Pose of the body frame (the box centre, x along the heading, z up) in the world at time `t`.
    pub fn t_world_body(&self, t: f64) -> Isometry3<f64> {
        let s = self.trajectory.state(t - self.t0);
        let t_level_body = Isometry3::from_parts(
            Translation3::new(s.x, s.y, MOVER_SIZE[2] / 2.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), s.yaw),
        );
        self.t_world_level * t_level_body
    }

    pub fn mouth(&self, t: f64) -> Point3<f64> {
        self.t_world_body(t) * Point3::from(MOUTH)
    }
}

/// Camera poses of a sequence at any time, interpolated between frames (held before the first and after the
/// last).
pub struct CameraPath {
    stamps: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
}

impl CameraPath {
    pub fn new(stamps: Vec<f64>, poses: Vec<Isometry3<f64>>) -> Self {
        Self { stamps, poses }
    }

    pub fn t_world_cam(&self, t: f64) -> Isometry3<f64> {
        let (s, p) = (&self.stamps, &self.poses);
        let k = s.partition_point(|&x| x <= t);
        if k == 0 {
            return p[0];
        }
        if k >= s.len() {
            return p[s.len() - 1];
        }
        se3::interpolate(&p[k - 1], &p[k], (t - s[k - 1]) / (s[k] - s[k - 1]))
    }
}

/// The normalised mean of the cameras' down axes: a hand-held camera's rough idea of "down" (it is pitched
/// down at counters and tables, so this is only the prior for [`Survey::measure`]).
pub fn mean_down(poses: &[Isometry3<f64>]) -> Option<Vector3<f64>> {
    let sum: Vector3<f64> = poses.iter().map(|p| p.rotation * Vector3::y()).sum();
    sum.try_normalize(1e-6)
}

/// Cells of the occupancy grid, metres.
const CELL: f64 = 0.1;

/// What the real depth says about the kitchen: gravity, the floor, and where something stands.
#[derive(Debug, Clone)]
pub struct Survey {
    /// Gravity in the world frame.
    pub down: Vector3<f64>,
    /// Height of the floor along `-down` (world coordinates), if the depth shows one.
    pub floor: Option<f64>,
    /// Points between 0.15 and 1.9 m above the floor, as world points (for the occupancy grid).
    obstacles: Vec<Vector3<f64>>,
}

impl Survey {
    /// Back-projects every 10th frame's depth (every 4th pixel) into the world. Gravity is the mean normal of
    /// the horizontal surfaces (counter tops, table, floor), found by narrowing a cone around the cameras'
    /// mean down axis; the floor is the lowest horizontal surface with real support.
    pub fn measure(
        cam: &CameraIntrinsics,
        scale: f64,
        poses: &[Isometry3<f64>],
        depths: &mut dyn FnMut(usize) -> Result<Option<Vec<u16>>, SimError>,
    ) -> Result<Option<Self>, SimError> {
        let Some(prior) = mean_down(poses) else {
            return Ok(None);
        };
        let (w, h) = (cam.width as usize, cam.height as usize);
        let step = 4;
        let mut samples: Vec<(Vector3<f64>, Vector3<f64>)> = Vec::new();
        for k in (0..poses.len()).step_by(10) {
            let Some(d) = depths(k)? else { continue };
            let point = |x: usize, y: usize| -> Option<Vector3<f64>> {
                let r = d[y * w + x];
                if r == 0 || r == INVALID_7SCENES {
                    return None;
                }
                let z = r as f64 / scale;
                Some(Vector3::new((x as f64 - cam.cx) / cam.fx * z, (y as f64 - cam.cy) / cam.fy * z, z))
            };
            for y in (0..h - step).step_by(step) {
                for x in (0..w - step).step_by(step) {
                    let (Some(p), Some(pr), Some(pd)) = (point(x, y), point(x + step, y), point(x, y + step)) else {
                        continue;
                    };
                    // Across a depth edge the cross product is no surface normal.
                    if (pr.z - p.z).abs() > 0.04 * p.z || (pd.z - p.z).abs() > 0.04 * p.z {
                        continue;
                    }
                    let Some(n) = (pr - p).cross(&(pd - p)).try_normalize(1e-12) else { continue };
                    samples.push(((poses[k] * Point3::from(p)).coords, poses[k].rotation * n));
                }
            }
        }
        if samples.is_empty() {
            return Ok(None);
        }
        let mut up = -prior;
        for cone in [35f64, 15.0, 7.0, 4.0] {
            let c = cone.to_radians().cos();
            let sum: Vector3<f64> =
                samples.iter().map(|(_, n)| if n.dot(&up) < 0.0 { -n } else { *n }).filter(|n| n.dot(&up) > c).sum();
            match sum.try_normalize(1e-9) {
                Some(u) => up = u,
                None => return Ok(None),
            }
        }
        // Heights of horizontal surface points, in 3 cm bins.
        let c = 5f64.to_radians().cos();
        let heights: Vec<f64> = samples.iter().filter(|(_, n)| n.dot(&up).abs() > c).map(|(p, _)| p.dot(&up)).collect();
        let bin = 0.03;
        let floor = if heights.is_empty() {
            None
        } else {
            let lo = heights.iter().cloned().fold(f64::INFINITY, f64::min);
            let nb = ((heights.iter().cloned().fold(f64::NEG_INFINITY, f64::max) - lo) / bin) as usize + 1;
            let mut counts = vec![0usize; nb];
            for hgt in &heights {
                counts[((hgt - lo) / bin) as usize] += 1;
            }
            let need = (heights.len() / 50).max(50);
            counts.iter().position(|&n| n >= need).map(|i| lo + (i as f64 + 0.5) * bin)
        };
        let obstacles = match floor {
            Some(f) => samples
                .iter()
                .map(|(p, _)| *p)
                .filter(|p| {
                    let above = p.dot(&up) - f;
                    (0.15..1.9).contains(&above)
                })
                .collect(),
            None => Vec::new(),
        };
        Ok(Some(Self { down: -up, floor, obstacles }))
    }

    /// Occupied cells of the level frame's floor (`t_level_world`), `CELL` metres each.
    fn occupancy(&self, t_level_world: &Isometry3<f64>) -> std::collections::HashSet<(i64, i64)> {
        self.obstacles
            .iter()
            .map(|p| {
                let q = t_level_world * Point3::from(*p);
                (crate::floor_i64(q.x / CELL), crate::floor_i64(q.y / CELL))
            })
            .collect()
    }
}

/// Whether a body of radius `radius` can stand at `pos` (level frame) without touching an occupied cell.
fn clear(occupied: &std::collections::HashSet<(i64, i64)>, pos: [f64; 2], radius: f64) -> bool {
    let r = (radius / CELL).ceil() as i64;
    let (cx, cy) = (crate::floor_i64(pos[0] / CELL), crate::floor_i64(pos[1] / CELL));
    for dx in -r..=r {
        for dy in -r..=r {
            let centre = [(cx + dx) as f64 * CELL + CELL / 2.0, (cy + dy) as f64 * CELL + CELL / 2.0];
            if (centre[0] - pos[0]).hypot(centre[1] - pos[1]) <= radius + CELL * 0.71
                && occupied.contains(&(cx + dx, cy + dy))
            {
                return false;
            }
        }
    }
    true
}

/// The level frame (module docs): origin `floor_below` under the first camera along `down`, z up, x the first
/// camera's optical axis made horizontal.
pub fn level_frame(first: &Isometry3<f64>, down: &Vector3<f64>, floor_below: f64) -> Option<Isometry3<f64>> {
    let z = -down;
    let fwd = first.rotation * Vector3::z();
    let x = (fwd - z * fwd.dot(&z)).try_normalize(1e-6)?;
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let origin = first.translation.vector + down * floor_below;
    Some(Isometry3::from_parts(Translation3::from(origin), UnitQuaternion::from_rotation_matrix(&r)))
}

/// Plans the mover's path in the level frame (module docs) for cameras `t_level_cam` at `stamps`.
fn plan_path(
    stamps: &[f64],
    t_level_cam: &[Isometry3<f64>],
    occupied: &std::collections::HashSet<(i64, i64)>,
    seed: u64,
) -> Result<Trajectory, String> {
    let t0 = stamps[0];
    let duration = stamps[stamps.len() - 1] - t0;
    // The camera's horizontal position and viewing direction, averaged over a second of hand motion.
    let view = |tau: f64| -> ([f64; 2], [f64; 2]) {
        let (mut c, mut f) = (Vector3::zeros(), Vector3::zeros());
        let mut n = 0.0;
        for (s, p) in stamps.iter().zip(t_level_cam) {
            if (s - t0 - tau).abs() <= 0.5 {
                c += p.translation.vector;
                f += p.rotation * Vector3::z();
                n += 1.0;
            }
        }
        if n == 0.0 {
            let k = stamps.partition_point(|&s| s - t0 < tau).min(stamps.len() - 1);
            c = t_level_cam[k].translation.vector;
            f = t_level_cam[k].rotation * Vector3::z();
            n = 1.0;
        }
        let h = (f.x.hypot(f.y)).max(1e-9);
        ([c.x / n, c.y / n], [f.x / h, f.y / h])
    };
    let mut r = rng::stream(seed, Purpose::Layout, 0x17c0, 0);
    let lead = rng::uniform_in(&mut r, 1.6, 2.4);
    let mut side = if rng::uniform(&mut r) < 0.5 { 1.0 } else { -1.0 };
    // The wanted spot, moved to the nearest place where the depth shows nothing standing (counters, the
    // table, walls) and still 1.2-2.5 m from the camera; unchanged when there is none.
    let point = |tau: f64, ahead: f64, across: f64| {
        let (c, f) = view(tau);
        // Left of the viewing direction, in the horizontal plane.
        let l = [-f[1], f[0]];
        let want = [c[0] + ahead * f[0] + across * l[0], c[1] + ahead * f[1] + across * l[1]];
        let ok = |p: [f64; 2]| {
            let d = (p[0] - c[0]).hypot(p[1] - c[1]);
            (1.2..=2.5).contains(&d) && clear(occupied, p, 0.5 * MOVER_SIZE[0])
        };
        if ok(want) {
            return want;
        }
        for ring in 1..=8 {
            let rad = 0.1 * ring as f64;
            for k in 0..16 {
                let a = k as f64 * std::f64::consts::TAU / 16.0;
                let p = [want[0] + rad * a.cos(), want[1] + rad * a.sin()];
                if ok(p) {
                    return p;
                }
            }
        }
        want
    };
    let wp = |pos: [f64; 2]| Waypoint { pos, wait: 0.0, yaw: None };
    // Enter from outside the view (the image spans about +-0.55 m per metre ahead).
    let mut tau = 0.0;
    let mut cur = point(0.0, rng::uniform_in(&mut r, 1.6, 2.0), side * rng::uniform_in(&mut r, 1.1, 1.4));
    let mut waypoints = vec![wp(cur)];
    while tau < duration + 2.0 {
        side = -side;
        let ahead = rng::uniform_in(&mut r, 1.5, 2.1);
        let across = side * rng::uniform_in(&mut r, 0.35, 0.8);
        let next = point(tau + lead, ahead, across);
        let len = (next[0] - cur[0]).hypot(next[1] - cur[1]);
        if len < 0.4 {
            tau += lead;
            continue;
        }
        tau += len / WALK_SPEED;
        waypoints.push(wp(next));
        cur = next;
    }
    let limits = MotionLimits {
        max_speed: WALK_SPEED,
        max_accel: 0.6,
        max_lateral_accel: 0.5,
        max_yaw_rate: 120f64.to_radians(),
    };
    Trajectory::plan(&waypoints, &limits, 0.0)
}

/// The mover's texture: a seeded high-contrast pattern with corners at several scales.
fn mover_texture(seed: u64) -> Result<Texture, SimError> {
    let mut r = rng::stream(seed, Purpose::Texture, 0x17c1, 0);
    let pattern = [Pattern::Checker, Pattern::Tiles, Pattern::Bricks][(r.next_u32() % 3) as usize];
    let dark =
        [rng::uniform_in(&mut r, 0.02, 0.2), rng::uniform_in(&mut r, 0.02, 0.2), rng::uniform_in(&mut r, 0.02, 0.2)];
    let hue = |r: &mut rand_chacha::ChaCha8Rng| {
        [rng::uniform_in(r, 0.3, 1.0), rng::uniform_in(r, 0.3, 1.0), rng::uniform_in(r, 0.3, 1.0)]
    };
    let colors = match pattern {
        Pattern::Checker => vec![hue(&mut r), dark],
        _ => vec![hue(&mut r), hue(&mut r), hue(&mut r), [0.9, 0.9, 0.88], dark],
    };
    let m = MaterialConfig {
        pattern,
        colors,
        scale: rng::uniform_in(&mut r, 0.07, 0.12),
        detail: 0.5,
        tile: 1.0,
        image: None,
    };
    texture::bake(&m, 512, seed, 0x17c1, None, Path::new("."))
}

/// The voice's on intervals over `duration` seconds for `mode` (empty: on throughout).
fn voice_intervals(mode: MoverMode, duration: f64, seed: u64) -> Vec<[f64; 2]> {
    let mut r = rng::stream(seed, Purpose::Signal, 0x17c2, 0);
    let (on, off) = match mode {
        MoverMode::Silent => return Vec::new(),
        // Utterances already leave 0.25-0.7 s gaps between them; short breaks bring speech to about 75 %.
        MoverMode::Talking => ((4.0, 8.0), (0.6, 1.2)),
        MoverMode::Pausing => ((1.5, 3.5), (1.5, 3.0)),
    };
    let mut out = Vec::new();
    let mut t = rng::uniform_in(&mut r, 0.0, 0.5);
    while t < duration {
        let end = (t + rng::uniform_in(&mut r, on.0, on.1)).min(duration);
        out.push([t, end]);
        t = end + rng::uniform_in(&mut r, off.0, off.1);
    }
    out
}

/// One frame: the real images with the mover composited in. `rgb` is 8-bit RGB, `depth` raw millimetres of the
/// input (0 or 65535 invalid). Returns the frame at the input's depth scale (`scale` raw units per metre).
pub fn composite_frame(
    cam: &CameraIntrinsics,
    scale: f64,
    t_world_cam: &Isometry3<f64>,
    t_world_body: &Isometry3<f64>,
    mover: &Mover,
    rgb: &[u8],
    depth: &[u16],
    threads: usize,
) -> Frame {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let t_body_cam = t_world_body.inverse() * t_world_cam;
    let o = t_body_cam.translation.vector;
    let shape = Mover::shape();
    let rows: Vec<usize> = (0..h).collect();
    let rendered = crate::par::map(&rows, threads, |_, &y| {
        let mut out = Vec::with_capacity(w);
        for x in 0..w {
            let i = y * w + x;
            let ray = Vector3::new((x as f64 - cam.cx) / cam.fx, (y as f64 - cam.cy) / cam.fy, 1.0);
            let norm = ray.norm();
            let d = t_body_cam.rotation * (ray / norm);
            let hit = geometry::intersect(&shape, &o, &d, 1e-6).map(|hit| {
                let z = hit.t / norm;
                (z, hit)
            });
            let real = depth[i];
            let real_valid = real != 0 && real != INVALID_7SCENES;
            let pixel = match hit {
                Some((z, hit)) if !real_valid || z * scale < real as f64 => {
                    let cos = hit.normal.dot(&d).abs();
                    let footprint = z / cam.fx / cos.max(0.2);
                    let offset = hit.face as f64 * 0.37;
                    let c = mover.texture.sample(hit.uv[0] + offset, hit.uv[1], footprint);
                    let shade = mover.gain * (0.5 + 0.5 * cos);
                    let q = |v: f32| (v as f64 * shade * 255.0).round().clamp(0.0, 255.0) as u8;
                    let raw = (z * scale).round().clamp(1.0, u16::MAX as f64 - 1.0) as u16;
                    Some(([q(c[0]), q(c[1]), q(c[2])], raw))
                }
                _ => None,
            };
            out.push(pixel);
        }
        out
    });
    let mut frame = Frame {
        width: w,
        height: h,
        rgb: rgb.to_vec(),
        depth: depth.iter().map(|&d| if d == INVALID_7SCENES { 0 } else { d }).collect(),
        mask: vec![0; w * h],
        depth_clean: Vec::new(),
    };
    for (y, row) in rendered.into_iter().enumerate() {
        for (x, p) in row.into_iter().enumerate() {
            if let Some((c, raw)) = p {
                let i = y * w + x;
                frame.rgb[3 * i..3 * i + 3].copy_from_slice(&c);
                frame.depth[i] = raw;
                frame.mask[i] = 255;
            }
        }
    }
    frame
}

/// A sound source moving with the mover or the device, heard by the array on the real camera path; positions
/// in the acoustic room's frame.
struct Geometry<'a> {
    t0: f64,
    t_room_world: Isometry3<f64>,
    cameras: &'a CameraPath,
    t_cam_mic: Isometry3<f64>,
    mics: &'a [Point3<f64>],
    source: &'a (dyn Fn(f64) -> Point3<f64> + Sync),
}

impl PairGeometry for Geometry<'_> {
    fn source(&self, t: f64) -> Point3<f64> {
        self.t_room_world * (self.source)(self.t0 + t)
    }
    fn mics(&self, t: f64) -> Vec<Point3<f64>> {
        let t_room_mic = self.t_room_world * self.cameras.t_world_cam(self.t0 + t) * self.t_cam_mic;
        self.mics.iter().map(|p| t_room_mic * p).collect()
    }
}

fn invalid(path: &Path, message: impl Into<String>) -> SimError {
    SimError::Write { path: path.to_path_buf(), message: message.into() }
}

/// Composites the mover into the sequence and writes a one-robot fleet root `out` (`fleet.toml` and
/// `out/<robot_id>/` in the af-sim layout).
pub fn composite(opts: &CompositeOptions, out: &Path) -> Result<CompositeSummary, SimError> {
    let started = Instant::now();
    let device: DeviceConfig = af_common::config::load(&opts.device)?;
    let open = OpenOptions { frames: opts.range, ..OpenOptions::default() };
    let ds = Dataset::open_with(&opts.frames, &open)?;
    if ds.layout() != af_common::dataset::Layout::SevenScenes {
        return Err(invalid(
            &opts.frames,
            format!("a 7-Scenes sequence is needed, this is a {} folder", ds.layout().as_str()),
        ));
    }
    if let Some(h) = opts.floor_below
        && !(h.is_finite() && (0.5..=2.5).contains(&h))
    {
        return Err(invalid(&opts.frames, format!("--floor-below {h} m is not a hand-held camera's height")));
    }
    let cal_in = ds.calibration().clone();
    let cam = cal_in.camera;
    let scale = cal_in.depth.scale;
    let mut stamps = Vec::with_capacity(ds.len());
    let mut poses = Vec::with_capacity(ds.len());
    for f in ds.frames() {
        let Some(p) = f.t_world_cam else {
            return Err(invalid(&f.rgb_path, "frame has no pose"));
        };
        stamps.push(f.stamp);
        poses.push(p);
    }
    if stamps.len() < 2 {
        return Err(invalid(&opts.frames, "needs at least two frames"));
    }
    let infos = ds.frames();
    let mut depth_of = |k: usize| -> Result<Option<Vec<u16>>, SimError> {
        let path = &infos[k].depth_path;
        match image::open(path).map_err(|e| invalid(path, e.to_string()))? {
            image::DynamicImage::ImageLuma16(d) if (d.width(), d.height()) == (cam.width, cam.height) => {
                Ok(Some(d.into_raw()))
            }
            _ => Err(invalid(path, format!("depth is not a {}x{} 16-bit grey PNG", cam.width, cam.height))),
        }
    };
    let survey = Survey::measure(&cam, scale, &poses, &mut depth_of)?;
    let down = match &survey {
        Some(s) => s.down,
        None => mean_down(&poses).ok_or_else(|| invalid(&opts.frames, "camera poses give no down direction"))?,
    };
    // The camera's height: given, else measured from the floor, else a hand-held camera's usual height.
    let camera_height = opts
        .floor_below
        .or_else(|| survey.as_ref().and_then(|s| s.floor).map(|f| -poses[0].translation.vector.dot(&down) - f))
        .filter(|h| h.is_finite() && (0.5..=2.5).contains(h))
        .unwrap_or(DEFAULT_CAMERA_HEIGHT);
    let t_world_level = level_frame(&poses[0], &down, camera_height)
        .ok_or_else(|| invalid(&opts.frames, "the first camera looks straight up or down"))?;
    let t_level_world = t_world_level.inverse();
    let t_level_cam: Vec<Isometry3<f64>> = poses.iter().map(|p| t_level_world * p).collect();
    let occupied = survey.as_ref().map(|s| s.occupancy(&t_level_world)).unwrap_or_default();
    let trajectory = plan_path(&stamps, &t_level_cam, &occupied, opts.seed).map_err(|m| invalid(&opts.frames, m))?;
    let mut gr = rng::stream(opts.seed, Purpose::Texture, 0x17c3, 0);
    let mover = Mover {
        t_world_level,
        trajectory,
        t0: stamps[0],
        texture: mover_texture(opts.seed)?,
        gain: rng::uniform_in(&mut gr, 0.75, 1.0),
    };
    let cameras = CameraPath::new(stamps.clone(), poses.clone());

    // Sound first: the sources file needs to know when the voice is audible.
    let a = AudioConfig::default();
    let fs = a.sample_rate as f64;
    let t0 = stamps[0];
    let duration = stamps[stamps.len() - 1] - t0 + 1.0 / af_common::dataset::seven_scenes::FPS;
    let n = (duration * fs).ceil() as usize;
    let voice = SourceConfig {
        name: "voice".into(),
        kind: SourceKind::Speech,
        offset: None,
        level_db: 62.0,
        intervals: voice_intervals(opts.mode, duration, opts.seed),
        frequency: None,
        period: None,
        on_time: None,
        file: None,
    };
    let fan = SourceConfig {
        name: "fan".into(),
        kind: SourceKind::Fan,
        offset: None,
        level_db: 36.0,
        intervals: Vec::new(),
        frequency: Some(190.0),
        period: None,
        on_time: None,
        file: None,
    };
    let bank = SpeechBank::load(&opts.speech, a.sample_rate)?;
    if bank.utterances.is_empty() {
        return Err(SimError::Audio { path: opts.speech.clone(), message: "no speech WAV files".into() });
    }
    let still = |_: f64| 0.0;
    let host = Host { speed: &still };
    let make_signal = |cfg: &SourceConfig, index: u64| {
        signals::generate(cfg, index, n, fs, opts.seed, &host, &bank)
            .map_err(|message| SimError::Audio { path: opts.speech.clone(), message })
    };
    let voice_signal = if opts.mode == MoverMode::Silent { vec![0.0; n] } else { make_signal(&voice, 0)? };
    let fan_signal = make_signal(&fan, 1)?;

    // The acoustic room: a shoebox in the level frame around the cameras and the mover's path.
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    let mut top: f64 = 0.0;
    let mut grow = |p: Vector3<f64>| {
        for k in 0..2 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
        top = top.max(p.z);
    };
    for p in &t_level_cam {
        grow(p.translation.vector);
    }
    let mut tau = 0.0;
    while tau <= duration {
        let s = mover.trajectory.state(tau);
        grow(Vector3::new(s.x, s.y, MOVER_SIZE[2]));
        tau += 0.1;
    }
    let margin = 1.2;
    let size = [hi[0] - lo[0] + 2.0 * margin, hi[1] - lo[1] + 2.0 * margin, (top + 0.8).max(2.5)];
    let t_room_level = Isometry3::translation(margin - lo[0], margin - lo[1], 0.0);
    let t_room_world = t_room_level * t_level_world;
    let room = Room::new(size, a.rt60, a.speed_of_sound, fs, a.early_ms * 1e-3);
    let mics: Vec<Point3<f64>> =
        device.microphones.positions_in_channel_order().into_iter().map(Point3::from).collect();
    let rel: Vec<Vector3<f64>> = mics.iter().map(|p| p.coords).collect();
    let t_cam_mic = device.t_cam_mic.to_isometry();
    let mouth = |t: f64| mover.mouth(t);
    let fan_at = |t: f64| cameras.t_world_cam(t) * Point3::from(FAN_IN_CAM);
    let sources: [(&(dyn Fn(f64) -> Point3<f64> + Sync), &Vec<f64>); 2] =
        [(&mouth, &voice_signal), (&fan_at, &fan_signal)];
    let audio_bar = bar(opts.progress, 2, "audio");
    let parts = crate::par::map(&sources, opts.threads, |i, (src, signal)| {
        let g = Geometry { t0, t_room_world, cameras: &cameras, t_cam_mic, mics: &mics, source: *src };
        let tail = room.tail(&rel, opts.seed, 0x17c0 + i as u64);
        let p = acoustics::propagate(&room, a.block, signal, &g, &tail);
        audio_bar.inc(1);
        p
    });
    audio_bar.finish_and_clear();
    let mut pressure = vec![vec![0.0f64; n]; mics.len()];
    for part in parts {
        for (o, p) in pressure.iter_mut().zip(part) {
            for (a, b) in o.iter_mut().zip(p) {
                *a += b as f64;
            }
        }
    }
    digitise(&mut pressure, &rel, &a, opts.seed, 0);
    let (interleaved, clipped) = interleave_full_scale(&pressure);

    let calibration = Calibration {
        robot: RobotConfig {
            id: opts.robot_id.clone(),
            kind: "handheld".into(),
            // The hand-held device itself (Kinect-sized), on the camera: only peers would use it.
            footprint: Footprint { size: [0.07, 0.28, 0.07], center: Some([0.0, 0.0, camera_height]) },
            t_base_cam: PoseConfig::from_isometry(&t_level_cam[0]),
        },
        camera: cam,
        depth: cal_in.depth,
        microphones: Some(MicArrayConfig { sample_rate: a.sample_rate, ..device.microphones.clone() }),
        t_cam_mic: Some(device.t_cam_mic),
    };
    std::fs::create_dir_all(out).map_err(|source| SimError::Io { path: out.to_path_buf(), source })?;
    let mut writer = DatasetWriter::create(out.join(&opts.robot_id), &calibration)?;
    let frames_bar = bar(opts.progress, ds.len() as u64, "frames");
    let mut fractions = Vec::with_capacity(ds.len());
    let mut audible = 0usize;
    let mut distance: Option<(f64, f64)> = None;
    let mut mover_track = af_common::tum::Trajectory::new();
    for (k, info) in ds.frames().iter().enumerate() {
        let read_err = |message: String| invalid(&info.rgb_path, message);
        let rgb = image::open(&info.rgb_path).map_err(|e| read_err(e.to_string()))?.into_rgb8();
        let depth_img = image::open(&info.depth_path).map_err(|e| invalid(&info.depth_path, e.to_string()))?;
        let image::DynamicImage::ImageLuma16(depth) = depth_img else {
            return Err(invalid(&info.depth_path, "depth is not a 16-bit grey PNG"));
        };
        if (rgb.width(), rgb.height()) != (cam.width, cam.height)
            || (depth.width(), depth.height()) != (cam.width, cam.height)
        {
            return Err(read_err(format!("images are not {}x{}", cam.width, cam.height)));
        }
        let t = stamps[k];
        let t_world_body = mover.t_world_body(t);
        mover_track.push(t, t_world_body).map_err(|e| read_err(e.to_string()))?;
        let frame =
            composite_frame(&cam, scale, &poses[k], &t_world_body, &mover, rgb.as_raw(), depth.as_raw(), opts.threads);
        let fraction = frame.dynamic_fraction();
        if fraction > 0.0 {
            let d = (poses[k].translation.vector - t_world_body.translation.vector).norm();
            distance = Some(distance.map_or((d, d), |(a, b)| (a.min(d), b.max(d))));
        }
        fractions.push(fraction);
        let mut rows: Vec<SourceRow> = Vec::new();
        if opts.mode != MoverMode::Silent && signals::audible(&voice_signal, &voice, fs, t - t0) {
            audible += 1;
            let t_mic_world = (poses[k] * t_cam_mic).inverse();
            rows.push(source_row(t, VOICE, &mover.mouth(t), &t_mic_world, &poses[k].inverse(), &cam));
        }
        write_frame(&mut writer, FrameOut { stamp: t, frame, t_world_cam: poses[k], sources: rows }, scale)?;
        frames_bar.inc(1);
    }
    frames_bar.finish_and_clear();
    writer.write_audio(t0, &interleaved)?;
    let dir = writer.finish()?;
    af_common::tum::write_tum(dir.join(MOVER_FILE), &mover_track)
        .map_err(|e| SimError::Dataset(af_common::dataset::DatasetError::Trajectory(e)))?;
    write_fleet_config(
        out,
        &FleetConfig {
            name: opts.robot_id.clone(),
            known_starts: false,
            robots: vec![FleetRobot {
                id: opts.robot_id.clone(),
                kind: calibration.robot.kind.clone(),
                footprint: calibration.robot.footprint,
                folder: Some(opts.robot_id.clone().into()),
                start: Some(PoseConfig::from_isometry(&poses[0])),
            }],
        },
    )?;
    let count = fractions.len().max(1) as f64;
    let prior = mean_down(&poses).unwrap_or(down);
    Ok(CompositeSummary {
        frames: fractions.len(),
        camera_height,
        gravity_vs_cameras_deg: prior.dot(&down).clamp(-1.0, 1.0).acos().to_degrees(),
        mean_dynamic: fractions.iter().sum::<f64>() / count,
        max_dynamic: fractions.iter().cloned().fold(0.0, f64::max),
        dynamic_frames: fractions.iter().filter(|&&f| f >= 0.05).count(),
        audible_fraction: audible as f64 / count,
        visible_distance: distance,
        clipped_samples: clipped,
        seconds: started.elapsed().as_secs_f64(),
    })
}
