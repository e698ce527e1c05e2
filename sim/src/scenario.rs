//! Scenario files (`configs/scenarios/*.toml`): the room, its furniture and textures, robot types, robots with
//! their paths and sound sources, and people.
//!
//! World frame: the room's corner at the origin, x and y along the walls, z up, the floor at z = 0 and the room
//! spanning `[0, size]` on each axis. Yaw angles are world angles counter-clockwise from +x, in degrees.
//! Body (`base`) frames follow af-common: x forward, y left, z up, origin on the floor under the body's centre.
//!
//! Every table rejects unknown keys, and [`Validate`] names the offending key for anything serde cannot check:
//! references to undefined materials or types, furniture outside the room, paths through furniture or walls,
//! bodies that collide with each other, sound intervals outside the scenario.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use af_common::config::{self, DeviceConfig, Footprint, Validate, is_valid_id};
use serde::Deserialize;

use crate::SimError;
use crate::trajectory::{MotionLimits, Trajectory, Waypoint};

fn default_seed() -> u64 {
    1
}
fn default_frame_rate() -> f64 {
    30.0
}

/// A scenario file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Scenario name; also the fleet name in the generated fleet.toml.
    pub name: String,
    /// Length of the recording, seconds.
    pub duration: f64,
    /// Seed used when the command line gives none.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Device configuration mounted on every robot, relative to the scenario file.
    pub device: PathBuf,
    /// Camera frame rate, Hz.
    #[serde(default = "default_frame_rate")]
    pub frame_rate: f64,
    #[serde(default)]
    pub render: RenderConfig,
    #[serde(default)]
    pub depth_noise: DepthNoiseConfig,
    #[serde(default)]
    pub audio: AudioConfig,
    pub room: RoomConfig,
    pub materials: BTreeMap<String, MaterialConfig>,
    #[serde(default)]
    pub furniture: Vec<FurnitureConfig>,
    #[serde(default, rename = "poster")]
    pub posters: Vec<PosterConfig>,
    #[serde(default, rename = "light")]
    pub lights: Vec<LightConfig>,
    pub robot_types: BTreeMap<String, RobotTypeConfig>,
    #[serde(rename = "robot")]
    pub robots: Vec<RobotSpec>,
    #[serde(default, rename = "person")]
    pub people: Vec<PersonSpec>,
}

/// Camera image formation.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderConfig {
    /// Threads that render the rows of one frame.
    pub threads: usize,
    /// Colour samples per pixel along each axis (1 = one ray per pixel; 2 = 4 rays, anti-aliased edges).
    pub supersample: u32,
    /// Largest side of a baked texture, texels (a power of two). Patterns get texels of about 4 mm over their
    /// tile and posters about 2 mm (at most half this size), so smaller textures only cost sharpness up close.
    pub texture_size: u32,
    /// Light reaching every surface regardless of the lamps, as a fraction of white.
    pub ambient: f64,
    /// Gain from scene radiance to the 8-bit image.
    pub exposure: f64,
    /// Relative darkening at the image corners (cos^4-like fall-off scaled to this amount).
    pub vignetting: f64,
    /// Standard deviation of signal-independent image noise, 8-bit levels.
    pub read_noise: f64,
    /// Shot noise: variance added per 8-bit level of signal.
    pub shot_noise: f64,
    /// Optical blur, Gaussian sigma in pixels (0 = none).
    pub blur: f64,
}

impl Default for RenderConfig {
    fn default() -> Self {
        Self {
            threads: 2,
            supersample: 1,
            texture_size: 1024,
            ambient: 0.3,
            exposure: 1.0,
            vignetting: 0.12,
            read_noise: 1.2,
            shot_noise: 0.02,
            blur: 0.5,
        }
    }
}

/// Depth sensor errors, after the time-of-flight Azure Kinect's: noise growing with range, quantisation to
/// the raw unit, and missing returns at grazing angles, at depth discontinuities and beyond the range.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthNoiseConfig {
    /// sigma(z) = sigma_base_mm + sigma_quad_mm * (z - sigma_ref_m)^2, in millimetres.
    pub sigma_base_mm: f64,
    pub sigma_quad_mm: f64,
    pub sigma_ref_m: f64,
    /// Incidence angle (from the surface normal) where returns start to drop out, degrees.
    pub grazing_start_deg: f64,
    /// Incidence angle beyond which no return comes back, degrees.
    pub grazing_end_deg: f64,
    /// Relative depth jump to a neighbouring pixel that counts as a discontinuity.
    pub edge_jump: f64,
    /// Probability that a pixel on a discontinuity has no depth (mixed returns are rejected).
    pub edge_dropout: f64,
    /// Probability that any pixel has no depth.
    pub dropout: f64,
}

impl Default for DepthNoiseConfig {
    fn default() -> Self {
        Self {
            sigma_base_mm: 1.5,
            sigma_quad_mm: 2.5,
            sigma_ref_m: 0.5,
            grazing_start_deg: 75.0,
            grazing_end_deg: 87.0,
            edge_jump: 0.04,
            edge_dropout: 0.5,
            dropout: 0.001,
        }
    }
}

/// Room acoustics and the microphones' electronics.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AudioConfig {
    /// Output sample rate, Hz (the SSL rate).
    pub sample_rate: u32,
    /// Reverberation time of the room, seconds; the walls' absorption follows from Sabine's formula.
    pub rt60: f64,
    /// Speed of sound, m/s.
    pub speed_of_sound: f64,
    /// Reflections arriving within this time (from emission) are image sources, recomputed every block;
    /// later ones form a diffuse tail decaying with rt60. Milliseconds.
    pub early_ms: f64,
    /// Hop between impulse-response updates for moving sources and arrays, samples (window = 2 hops).
    pub block: usize,
    /// Sound pressure level (dB re 20 uPa) of a sine that reaches digital full scale.
    pub full_scale_db_spl: f64,
    /// Self-noise of each microphone, white, dB SPL.
    pub sensor_noise_db_spl: f64,
    /// Diffuse background noise of the room (ventilation, pink spectrum), dB SPL.
    pub ambient_db_spl: f64,
    /// Whether a robot hears its own sources (motor noise on its own array).
    pub ego_noise: bool,
    /// Folder of mono speech WAVs for speech sources, relative to the scenario file; default
    /// `audio/speech` in the data folder (AF_DATA), else speech is synthesised.
    pub speech_dir: Option<PathBuf>,
}

impl Default for AudioConfig {
    fn default() -> Self {
        Self {
            sample_rate: 16000,
            rt60: 0.5,
            speed_of_sound: 343.0,
            early_ms: 60.0,
            block: 256,
            full_scale_db_spl: 110.0,
            sensor_noise_db_spl: 30.0,
            ambient_db_spl: 35.0,
            ego_noise: true,
            speech_dir: None,
        }
    }
}

/// The room: a box with walls, floor and ceiling. It is also the shoebox of the acoustic model.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoomConfig {
    /// Extent along x, y, z in metres.
    pub size: [f64; 3],
    /// Materials of the walls at x = 0, x = size_x, y = 0, y = size_y.
    pub walls: [String; 4],
    pub floor: String,
    pub ceiling: String,
}

/// Texture patterns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pattern {
    /// One colour with fine grain.
    Solid,
    /// Multi-octave value noise between colours 0 and 1, with blotches of colour 2 if given.
    Noise,
    /// Squares of side `scale` in colours 0 and 1.
    Checker,
    /// Square tiles of side `scale` in random palette colours, grout in the last colour.
    Tiles,
    /// Running-bond bricks `scale` long and `scale`/3 high, mortar in the last colour.
    Bricks,
    /// Wood planks `scale` wide with grain and seams.
    Planks,
    /// Random shapes and text lines over colour 0 (for posters: one picture per face).
    Poster,
    /// A picture from `image` (a PNG/JPEG file, or a folder to pick from), stretched over the face.
    Image,
}

/// A material.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaterialConfig {
    pub pattern: Pattern,
    /// Palette, sRGB components in [0, 1]. How many are used depends on the pattern.
    pub colors: Vec<[f64; 3]>,
    /// Main feature size of the pattern, metres.
    #[serde(default = "default_scale")]
    pub scale: f64,
    /// Contrast of the fine grain laid over every pattern, 0 to 1.
    #[serde(default = "default_detail")]
    pub detail: f64,
    /// Metres covered by one repeat of the baked texture.
    #[serde(default = "default_tile")]
    pub tile: f64,
    /// Image file or folder for `pattern = "image"`, relative to the scenario file.
    #[serde(default)]
    pub image: Option<PathBuf>,
}

fn default_scale() -> f64 {
    0.25
}
fn default_detail() -> f64 {
    0.3
}
fn default_tile() -> f64 {
    4.0
}

/// Solid shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ShapeKind {
    /// A box of `size` (x, y, z).
    #[default]
    Box,
    /// A vertical cylinder: `size` = [diameter, diameter, height].
    Cylinder,
    /// A sphere: `size` = [diameter, diameter, diameter].
    Sphere,
}

/// A piece of furniture (static, also a visual obstacle; it does not change the room acoustics).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FurnitureConfig {
    pub name: String,
    #[serde(default)]
    pub shape: ShapeKind,
    pub size: [f64; 3],
    /// Centre of the bottom face: x, y, and its height z above the floor.
    pub position: [f64; 3],
    #[serde(default)]
    pub yaw_deg: f64,
    pub material: String,
    /// Material of the top face, default `material`.
    #[serde(default)]
    pub top_material: Option<String>,
}

/// Which wall.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WallSide {
    X0,
    X1,
    Y0,
    Y1,
}

/// A poster on a wall (a 1 cm thick panel).
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PosterConfig {
    pub wall: WallSide,
    /// Centre: position along the wall (y for x-walls, x for y-walls) and height, metres.
    pub center: [f64; 2],
    /// Width and height, metres.
    pub size: [f64; 2],
    /// Material; by default a generated poster with its own random layout and palette.
    #[serde(default)]
    pub material: Option<String>,
}

/// A ceiling lamp: a point light shining downwards with a cosine lobe, without shadows.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightConfig {
    pub position: [f64; 3],
    /// Irradiance on a surface 1 m straight below the lamp, as a fraction of white.
    pub intensity: f64,
}

/// How the device sits on a robot.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraMount {
    /// Height of the colour camera's optical centre above the floor, metres.
    pub height: f64,
    /// Offset forward (base x) from the base origin, metres.
    #[serde(default)]
    pub forward: f64,
    /// Offset left (base y), metres.
    #[serde(default)]
    pub left: f64,
    /// Downward tilt of the optical axis, degrees.
    #[serde(default)]
    pub pitch_deg: f64,
}

/// A visual part of a body, in its base frame.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PartConfig {
    #[serde(default)]
    pub shape: ShapeKind,
    pub size: [f64; 3],
    /// Centre of the part in the base frame, metres.
    pub center: [f64; 3],
    #[serde(default)]
    pub yaw_deg: f64,
    /// Default: the type's material.
    #[serde(default)]
    pub material: Option<String>,
}

/// A robot type: body, camera mount, motion limits and the sounds every robot of the type makes.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotTypeConfig {
    /// Body box for peer masking (written to calibration.toml and fleet.toml).
    pub footprint: Footprint,
    pub camera: CameraMount,
    /// Default material of the parts.
    pub material: String,
    /// Visual parts; by default the footprint box.
    #[serde(default)]
    pub parts: Vec<PartConfig>,
    pub max_speed: f64,
    pub max_accel: f64,
    pub max_yaw_rate_deg: f64,
    #[serde(default = "default_lateral")]
    pub max_lateral_accel: f64,
    /// Camera shake while driving (pitch and roll amplitude at top speed), degrees.
    #[serde(default = "default_vibration")]
    pub vibration_deg: f64,
    #[serde(default)]
    pub sources: Vec<SourceConfig>,
}

fn default_lateral() -> f64 {
    0.5
}
fn default_vibration() -> f64 {
    0.15
}

/// A robot of the scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Robot id: dataset folder name and fleet id.
    pub id: String,
    #[serde(rename = "type")]
    pub kind: String,
    /// Path: `[x, y]`, `[x, y, wait_s]` or `[x, y, wait_s, yaw_deg]` (turn in place to yaw_deg during the wait).
    pub waypoints: Vec<Vec<f64>>,
    /// When the robot starts moving, seconds.
    #[serde(default)]
    pub start_time: f64,
    /// Lower top speed than the type's, m/s.
    #[serde(default)]
    pub max_speed: Option<f64>,
    /// Sources in addition to the type's.
    #[serde(default)]
    pub sources: Vec<SourceConfig>,
}

/// A walking person.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PersonSpec {
    pub name: String,
    #[serde(default = "default_height")]
    pub height: f64,
    /// Half the shoulder width, metres.
    #[serde(default = "default_radius")]
    pub radius: f64,
    /// Clothes.
    pub material: String,
    /// Head and hands, default `material`.
    #[serde(default)]
    pub skin_material: Option<String>,
    pub waypoints: Vec<Vec<f64>>,
    #[serde(default)]
    pub start_time: f64,
    /// Walking speed, m/s.
    #[serde(default = "default_walk")]
    pub speed: f64,
    #[serde(default)]
    pub sources: Vec<SourceConfig>,
}

fn default_height() -> f64 {
    1.75
}
fn default_radius() -> f64 {
    0.22
}
fn default_walk() -> f64 {
    1.1
}

/// Kinds of sound.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SourceKind {
    /// Drive motors and gears: harmonics of a rotation rate that follows the host's speed, plus broadband noise.
    Motor,
    /// Cooling fan: blade-passing harmonics over broadband noise, constant.
    Fan,
    /// Beeper: tone bursts (`frequency`, `period`, `on_time`).
    Beep,
    /// Speech: utterances from the speech folder, or synthesised (voice pitch `frequency`).
    Speech,
    /// Pink noise.
    Noise,
    /// A mono WAV file, looped (`file`).
    Wav,
}

/// A sound source attached to a robot or a person.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceConfig {
    /// Name, unique per host; the CSV names the source `<host>.<name>`.
    pub name: String,
    pub kind: SourceKind,
    /// Position in the host's base frame, metres. Default: robots the footprint centre, people the mouth.
    #[serde(default)]
    pub offset: Option<[f64; 3]>,
    /// RMS sound pressure level at 1 m while on, dB SPL.
    pub level_db: f64,
    /// On intervals `[start, end]` in seconds; empty = on all the time.
    #[serde(default)]
    pub intervals: Vec<[f64; 2]>,
    /// Motor: rotation harmonic at top speed; fan: blade-passing frequency; beep: tone; speech: synthetic
    /// voice pitch. Hz.
    #[serde(default)]
    pub frequency: Option<f64>,
    /// Beep: seconds between beep starts.
    #[serde(default)]
    pub period: Option<f64>,
    /// Beep: length of one beep, seconds.
    #[serde(default)]
    pub on_time: Option<f64>,
    /// Wav: the file, relative to the scenario file, or to the data folder (AF_DATA) if not found there.
    #[serde(default)]
    pub file: Option<PathBuf>,
}

type Check = Result<(), (String, String)>;

fn check(ok: bool, key: impl Into<String>, reason: impl Into<String>) -> Check {
    if ok { Ok(()) } else { Err((key.into(), reason.into())) }
}

fn finite_pos(v: &[f64]) -> bool {
    v.iter().all(|x| x.is_finite() && *x > 0.0)
}

/// A body's rectangle on the floor at one instant: centre, half sizes, yaw.
#[derive(Debug, Clone, Copy)]
pub struct FloorBox {
    pub center: [f64; 2],
    pub half: [f64; 2],
    pub yaw: f64,
}

impl FloorBox {
    fn corners(&self) -> [[f64; 2]; 4] {
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        let mut out = [[0.0; 2]; 4];
        for (k, (sx, sy)) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)].iter().enumerate() {
            let (x, y) = (sx * self.half[0], sy * self.half[1]);
            out[k] = [self.center[0] + c * x - s * y, self.center[1] + s * x + c * y];
        }
        out
    }

    /// Separating-axis test of two rectangles.
    pub fn overlaps(&self, o: &FloorBox) -> bool {
        let (a, b) = (self.corners(), o.corners());
        for yaw in [self.yaw, self.yaw + std::f64::consts::FRAC_PI_2, o.yaw, o.yaw + std::f64::consts::FRAC_PI_2] {
            let axis = [yaw.cos(), yaw.sin()];
            let proj = |p: &[[f64; 2]; 4]| {
                p.iter()
                    .map(|q| q[0] * axis[0] + q[1] * axis[1])
                    .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)))
            };
            let ((a0, a1), (b0, b1)) = (proj(&a), proj(&b));
            if a1 < b0 || b1 < a0 {
                return false;
            }
        }
        true
    }

    fn inside_room(&self, size: [f64; 3]) -> bool {
        self.corners().iter().all(|p| p[0] > 0.0 && p[1] > 0.0 && p[0] < size[0] && p[1] < size[1])
    }
}

/// Parses `[x, y]`, `[x, y, wait]` or `[x, y, wait, yaw_deg]` waypoints.
pub fn parse_waypoints(raw: &[Vec<f64>], key: &str) -> Result<Vec<Waypoint>, (String, String)> {
    check(!raw.is_empty(), key, "needs at least one waypoint")?;
    raw.iter()
        .enumerate()
        .map(|(i, w)| {
            let k = format!("{key}[{i}]");
            check((2..=4).contains(&w.len()), &k, "a waypoint is [x, y], [x, y, wait_s] or [x, y, wait_s, yaw_deg]")?;
            check(w.iter().all(|v| v.is_finite()), &k, "non-finite number")?;
            let wait = w.get(2).copied().unwrap_or(0.0);
            check(wait >= 0.0, &k, "wait must not be negative")?;
            Ok(Waypoint { pos: [w[0], w[1]], wait, yaw: w.get(3).map(|d| d.to_radians()) })
        })
        .collect()
}

/// A moving body of the scenario, for the geometric checks and the world.
#[derive(Debug, Clone)]
pub struct BodyPlan {
    /// `robot[i]` or `person[i]`, for messages.
    pub key: String,
    pub name: String,
    pub trajectory: Trajectory,
    /// Floor rectangle in the base frame: centre offset and half sizes.
    pub floor_center: [f64; 2],
    pub floor_half: [f64; 2],
    pub height: f64,
}

impl BodyPlan {
    pub fn floor_box(&self, t: f64) -> FloorBox {
        let s = self.trajectory.state(t);
        let (c, sn) = (s.yaw.cos(), s.yaw.sin());
        let (ox, oy) = (self.floor_center[0], self.floor_center[1]);
        FloorBox { center: [s.x + c * ox - sn * oy, s.y + sn * ox + c * oy], half: self.floor_half, yaw: s.yaw }
    }
}

impl Scenario {
    /// Motion limits of robot `i`.
    pub fn robot_limits(&self, i: usize) -> Option<MotionLimits> {
        let r = &self.robots[i];
        let t = self.robot_types.get(&r.kind)?;
        Some(MotionLimits {
            max_speed: r.max_speed.unwrap_or(t.max_speed).min(t.max_speed),
            max_accel: t.max_accel,
            max_lateral_accel: t.max_lateral_accel,
            max_yaw_rate: t.max_yaw_rate_deg.to_radians(),
        })
    }

    pub fn person_limits(p: &PersonSpec) -> MotionLimits {
        MotionLimits { max_speed: p.speed, max_accel: 0.8, max_lateral_accel: 1.0, max_yaw_rate: 200f64.to_radians() }
    }

    /// Plans every robot's and person's trajectory.
    pub fn plan_bodies(&self) -> Result<Vec<BodyPlan>, (String, String)> {
        let mut out = Vec::new();
        for (i, r) in self.robots.iter().enumerate() {
            let key = format!("robot[{i}]");
            let ty = self
                .robot_types
                .get(&r.kind)
                .ok_or_else(|| (format!("{key}.type"), format!("unknown robot type {:?}", r.kind)))?;
            let limits =
                self.robot_limits(i).ok_or_else(|| (format!("{key}.type"), "unknown robot type".to_string()))?;
            let w = parse_waypoints(&r.waypoints, &format!("{key}.waypoints"))?;
            let trajectory =
                Trajectory::plan(&w, &limits, r.start_time).map_err(|e| (format!("{key}.waypoints"), e))?;
            let c = ty.footprint.center();
            out.push(BodyPlan {
                key,
                name: r.id.clone(),
                trajectory,
                floor_center: [c[0], c[1]],
                floor_half: [ty.footprint.size[0] / 2.0, ty.footprint.size[1] / 2.0],
                height: c[2] + ty.footprint.size[2] / 2.0,
            });
        }
        for (i, p) in self.people.iter().enumerate() {
            let key = format!("person[{i}]");
            let w = parse_waypoints(&p.waypoints, &format!("{key}.waypoints"))?;
            let trajectory = Trajectory::plan(&w, &Self::person_limits(p), p.start_time)
                .map_err(|e| (format!("{key}.waypoints"), e))?;
            out.push(BodyPlan {
                key,
                name: p.name.clone(),
                trajectory,
                floor_center: [0.0, 0.0],
                floor_half: [p.radius * 0.6, p.radius],
                height: p.height,
            });
        }
        Ok(out)
    }

    fn furniture_box(f: &FurnitureConfig) -> FloorBox {
        FloorBox {
            center: [f.position[0], f.position[1]],
            half: [f.size[0] / 2.0, f.size[1] / 2.0],
            yaw: f.yaw_deg.to_radians(),
        }
    }

    fn check_material(&self, name: &str, key: &str) -> Check {
        check(self.materials.contains_key(name), key, format!("unknown material {name:?}"))
    }

    fn check_source(&self, s: &SourceConfig, key: &str, names: &mut Vec<String>) -> Check {
        check(is_valid_id(&s.name), format!("{key}.name"), "must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'")?;
        check(!names.contains(&s.name), format!("{key}.name"), format!("duplicate source name {}", s.name))?;
        names.push(s.name.clone());
        check(
            s.level_db.is_finite() && (0.0..=130.0).contains(&s.level_db),
            format!("{key}.level_db"),
            "must be 0 to 130 dB SPL",
        )?;
        if let Some(o) = s.offset {
            check(o.iter().all(|v| v.is_finite()), format!("{key}.offset"), "non-finite coordinate")?;
        }
        let mut last = f64::MIN;
        for (j, iv) in s.intervals.iter().enumerate() {
            let k = format!("{key}.intervals[{j}]");
            check(iv[0].is_finite() && iv[1].is_finite() && iv[0] < iv[1], &k, "need start < end")?;
            check(
                iv[0] >= 0.0 && iv[1] <= self.duration + 1e-9,
                &k,
                format!("must lie within [0, duration = {}]", self.duration),
            )?;
            check(iv[0] >= last, &k, "intervals must be sorted and must not overlap")?;
            last = iv[1];
        }
        let uses = |field: bool, name: &str, kinds: &[SourceKind]| -> Check {
            check(!field || kinds.contains(&s.kind), format!("{key}.{name}"), format!("not used by kind {:?}", s.kind))
        };
        use SourceKind::*;
        uses(s.frequency.is_some(), "frequency", &[Motor, Fan, Beep, Speech])?;
        uses(s.period.is_some(), "period", &[Beep])?;
        uses(s.on_time.is_some(), "on_time", &[Beep])?;
        uses(s.file.is_some(), "file", &[Wav])?;
        if let Some(f) = s.frequency {
            check(f.is_finite() && f > 20.0 && f < 7000.0, format!("{key}.frequency"), "must be 20 Hz to 7 kHz")?;
        }
        if let (Some(p), Some(o)) = (s.period, s.on_time) {
            check(o > 0.0 && o < p, format!("{key}.on_time"), "need 0 < on_time < period")?;
        }
        if let Some(p) = s.period {
            check(p.is_finite() && p > 0.0, format!("{key}.period"), "must be positive")?;
        }
        check(s.kind != Wav || s.file.is_some(), format!("{key}.file"), "kind wav needs a file")?;
        Ok(())
    }
}

impl Validate for Scenario {
    fn validate(&self) -> Check {
        check(is_valid_id(&self.name), "name", "must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'")?;
        check(
            self.duration.is_finite() && self.duration > 0.0 && self.duration <= 3600.0,
            "duration",
            "must be in (0, 3600] s",
        )?;
        check(
            self.frame_rate.is_finite() && self.frame_rate > 0.0 && self.frame_rate <= 120.0,
            "frame_rate",
            "must be in (0, 120] Hz",
        )?;

        let r = &self.render;
        check((1..=64).contains(&r.threads), "render.threads", "must be 1 to 64")?;
        check((1..=4).contains(&r.supersample), "render.supersample", "must be 1 to 4")?;
        check(
            r.texture_size.is_power_of_two() && (16..=4096).contains(&r.texture_size),
            "render.texture_size",
            "must be a power of two from 16 to 4096",
        )?;
        for (k, v) in [
            ("ambient", r.ambient),
            ("exposure", r.exposure),
            ("read_noise", r.read_noise),
            ("shot_noise", r.shot_noise),
            ("blur", r.blur),
        ] {
            check(v.is_finite() && v >= 0.0, format!("render.{k}"), "must be a non-negative number")?;
        }
        check(r.blur <= 2.0, "render.blur", "at most 2 pixels")?;
        check((0.0..=1.0).contains(&r.vignetting), "render.vignetting", "must be 0 to 1")?;

        let d = &self.depth_noise;
        for (k, v) in [
            ("sigma_base_mm", d.sigma_base_mm),
            ("sigma_quad_mm", d.sigma_quad_mm),
            ("sigma_ref_m", d.sigma_ref_m),
            ("edge_jump", d.edge_jump),
        ] {
            check(v.is_finite() && v >= 0.0, format!("depth_noise.{k}"), "must be a non-negative number")?;
        }
        for (k, v) in [("edge_dropout", d.edge_dropout), ("dropout", d.dropout)] {
            check((0.0..=1.0).contains(&v), format!("depth_noise.{k}"), "a probability, 0 to 1")?;
        }
        check(
            d.grazing_start_deg >= 0.0 && d.grazing_start_deg < d.grazing_end_deg && d.grazing_end_deg <= 90.0,
            "depth_noise.grazing_end_deg",
            "need 0 <= grazing_start_deg < grazing_end_deg <= 90",
        )?;

        let a = &self.audio;
        check((8000..=48000).contains(&a.sample_rate), "audio.sample_rate", "must be 8000 to 48000 Hz")?;
        check(
            a.speed_of_sound.is_finite() && (300.0..400.0).contains(&a.speed_of_sound),
            "audio.speed_of_sound",
            "must be 300 to 400 m/s",
        )?;
        check(
            a.early_ms.is_finite() && (10.0..=500.0).contains(&a.early_ms),
            "audio.early_ms",
            "must be 10 to 500 ms",
        )?;
        check(
            (32..=4096).contains(&a.block) && a.block.is_power_of_two(),
            "audio.block",
            "must be a power of two from 32 to 4096",
        )?;
        for (k, v) in [
            ("full_scale_db_spl", a.full_scale_db_spl),
            ("sensor_noise_db_spl", a.sensor_noise_db_spl),
            ("ambient_db_spl", a.ambient_db_spl),
        ] {
            check(v.is_finite() && (0.0..=140.0).contains(&v), format!("audio.{k}"), "must be 0 to 140 dB SPL")?;
        }

        let size = self.room.size;
        check(
            size.iter().all(|v| v.is_finite() && *v >= 1.0 && *v <= 100.0),
            "room.size",
            "every side must be 1 to 100 m",
        )?;
        let (vol, area) =
            (size[0] * size[1] * size[2], 2.0 * (size[0] * size[1] + size[0] * size[2] + size[1] * size[2]));
        let rt_min = 0.161 * vol / area;
        check(
            a.rt60.is_finite() && a.rt60 > rt_min && a.rt60 <= 5.0,
            "audio.rt60",
            format!("must be in ({rt_min:.3}, 5] s for this room (Sabine absorption must stay below 1)"),
        )?;
        let diag = (size[0] * size[0] + size[1] * size[1] + size[2] * size[2]).sqrt();
        let early_min = 1000.0 * diag / a.speed_of_sound + 10.0;
        check(
            a.early_ms >= early_min,
            "audio.early_ms",
            format!(
                "must be at least {early_min:.0} ms here: the direct path across the room's diagonal must arrive before the tail"
            ),
        )?;
        for (i, m) in self.room.walls.iter().enumerate() {
            self.check_material(m, &format!("room.walls[{i}]"))?;
        }
        self.check_material(&self.room.floor, "room.floor")?;
        self.check_material(&self.room.ceiling, "room.ceiling")?;

        for (name, m) in &self.materials {
            let key = format!("materials.{name}");
            let need = match m.pattern {
                Pattern::Solid | Pattern::Image => 1,
                Pattern::Tiles | Pattern::Bricks => 2,
                _ => 2,
            };
            check(
                m.colors.len() >= need,
                format!("{key}.colors"),
                format!("pattern {:?} needs at least {need} colours", m.pattern),
            )?;
            check(
                m.colors.iter().flatten().all(|c| (0.0..=1.0).contains(c)),
                format!("{key}.colors"),
                "components must be 0 to 1",
            )?;
            check(
                m.scale.is_finite() && m.scale > 0.005 && m.scale <= m.tile,
                format!("{key}.scale"),
                "must be 5 mm to tile",
            )?;
            check(m.tile.is_finite() && m.tile > 0.0 && m.tile <= 50.0, format!("{key}.tile"), "must be in (0, 50] m")?;
            check((0.0..=1.0).contains(&m.detail), format!("{key}.detail"), "must be 0 to 1")?;
            check(
                (m.pattern == Pattern::Image) == m.image.is_some(),
                format!("{key}.image"),
                "required for, and only for, pattern = \"image\"",
            )?;
        }

        for (i, f) in self.furniture.iter().enumerate() {
            let key = format!("furniture[{i}]");
            check(finite_pos(&f.size), format!("{key}.size"), "every side must be positive")?;
            check(
                f.position.iter().all(|v| v.is_finite()) && f.position[2] >= 0.0,
                format!("{key}.position"),
                "finite, with z >= 0",
            )?;
            check(
                f.shape != ShapeKind::Cylinder || (f.size[0] - f.size[1]).abs() < 1e-9,
                format!("{key}.size"),
                "a cylinder needs size[0] == size[1] (the diameter)",
            )?;
            check(f.shape != ShapeKind::Sphere, format!("{key}.shape"), "furniture is a box or a cylinder")?;
            check(Self::furniture_box(f).inside_room(size), format!("{key}.position"), "must lie inside the room")?;
            check(f.position[2] + f.size[2] <= size[2], format!("{key}.size"), "higher than the ceiling")?;
            self.check_material(&f.material, &format!("{key}.material"))?;
            if let Some(m) = &f.top_material {
                self.check_material(m, &format!("{key}.top_material"))?;
            }
        }
        for (i, p) in self.posters.iter().enumerate() {
            let key = format!("poster[{i}]");
            check(finite_pos(&p.size), format!("{key}.size"), "width and height must be positive")?;
            let along = match p.wall {
                WallSide::X0 | WallSide::X1 => size[1],
                WallSide::Y0 | WallSide::Y1 => size[0],
            };
            check(
                p.center[0] - p.size[0] / 2.0 >= 0.0
                    && p.center[0] + p.size[0] / 2.0 <= along
                    && p.center[1] - p.size[1] / 2.0 >= 0.0
                    && p.center[1] + p.size[1] / 2.0 <= size[2],
                format!("{key}.center"),
                "the poster must lie within its wall",
            )?;
            if let Some(m) = &p.material {
                self.check_material(m, &format!("{key}.material"))?;
            }
        }
        for (i, l) in self.lights.iter().enumerate() {
            let key = format!("light[{i}]");
            check(
                l.position.iter().zip(size).all(|(p, s)| p.is_finite() && *p > 0.0 && *p < s),
                format!("{key}.position"),
                "must lie inside the room",
            )?;
            check(l.intensity.is_finite() && l.intensity >= 0.0, format!("{key}.intensity"), "must be non-negative")?;
        }
        check(
            !self.lights.is_empty() || self.render.ambient > 0.0,
            "light",
            "the scene needs a lamp or ambient light",
        )?;

        for (name, t) in &self.robot_types {
            let key = format!("robot_types.{name}");
            check(!name.is_empty(), &key, "empty type name")?;
            check(finite_pos(&t.footprint.size), format!("{key}.footprint.size"), "every side must be positive")?;
            check(
                t.footprint.center.is_none_or(|c| c.iter().all(|v| v.is_finite())),
                format!("{key}.footprint.center"),
                "non-finite coordinate",
            )?;
            check(
                t.camera.height.is_finite() && t.camera.height > 0.05 && t.camera.height < size[2],
                format!("{key}.camera.height"),
                "must be between 5 cm and the ceiling",
            )?;
            check(t.camera.pitch_deg.abs() < 60.0, format!("{key}.camera.pitch_deg"), "must be within +-60 degrees")?;
            check(
                t.camera.forward.is_finite() && t.camera.left.is_finite(),
                format!("{key}.camera"),
                "non-finite offset",
            )?;
            self.check_material(&t.material, &format!("{key}.material"))?;
            for (j, p) in t.parts.iter().enumerate() {
                let k = format!("{key}.parts[{j}]");
                check(finite_pos(&p.size), format!("{k}.size"), "every side must be positive")?;
                check(p.center.iter().all(|v| v.is_finite()), format!("{k}.center"), "non-finite coordinate")?;
                check(
                    p.shape != ShapeKind::Cylinder || (p.size[0] - p.size[1]).abs() < 1e-9,
                    format!("{k}.size"),
                    "a cylinder needs size[0] == size[1]",
                )?;
                if let Some(m) = &p.material {
                    self.check_material(m, &format!("{k}.material"))?;
                }
            }
            for (k, v) in [
                ("max_speed", t.max_speed),
                ("max_accel", t.max_accel),
                ("max_yaw_rate_deg", t.max_yaw_rate_deg),
                ("max_lateral_accel", t.max_lateral_accel),
            ] {
                check(v.is_finite() && v > 0.0, format!("{key}.{k}"), "must be positive")?;
            }
            check(t.max_speed <= 3.0, format!("{key}.max_speed"), "at most 3 m/s indoors")?;
            check(
                t.vibration_deg.is_finite() && (0.0..=5.0).contains(&t.vibration_deg),
                format!("{key}.vibration_deg"),
                "must be 0 to 5 degrees",
            )?;
            let mut names = Vec::new();
            for (j, s) in t.sources.iter().enumerate() {
                self.check_source(s, &format!("{key}.sources[{j}]"), &mut names)?;
            }
        }

        check(!self.robots.is_empty(), "robot", "a scenario needs at least one robot")?;
        let mut hosts: Vec<&str> = Vec::new();
        for (i, r) in self.robots.iter().enumerate() {
            let key = format!("robot[{i}]");
            check(is_valid_id(&r.id), format!("{key}.id"), "must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'")?;
            check(!hosts.contains(&r.id.as_str()), format!("{key}.id"), format!("duplicate name {}", r.id))?;
            hosts.push(&r.id);
            let ty = self
                .robot_types
                .get(&r.kind)
                .ok_or_else(|| (format!("{key}.type"), format!("unknown robot type {:?}", r.kind)))?;
            check(
                r.start_time.is_finite() && r.start_time >= 0.0,
                format!("{key}.start_time"),
                "must be non-negative",
            )?;
            if let Some(v) = r.max_speed {
                check(v.is_finite() && v > 0.0, format!("{key}.max_speed"), "must be positive")?;
            }
            let mut names: Vec<String> = ty.sources.iter().map(|s| s.name.clone()).collect();
            for (j, s) in r.sources.iter().enumerate() {
                self.check_source(s, &format!("{key}.sources[{j}]"), &mut names)?;
            }
        }
        for (i, p) in self.people.iter().enumerate() {
            let key = format!("person[{i}]");
            check(is_valid_id(&p.name), format!("{key}.name"), "must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'")?;
            check(!hosts.contains(&p.name.as_str()), format!("{key}.name"), format!("duplicate name {}", p.name))?;
            hosts.push(&p.name);
            check(
                p.height.is_finite() && (0.5..=2.2).contains(&p.height) && p.height < size[2],
                format!("{key}.height"),
                "must be 0.5 to 2.2 m and below the ceiling",
            )?;
            check(
                p.radius.is_finite() && (0.1..=0.4).contains(&p.radius),
                format!("{key}.radius"),
                "must be 0.1 to 0.4 m",
            )?;
            check(
                p.speed.is_finite() && p.speed > 0.0 && p.speed <= 2.5,
                format!("{key}.speed"),
                "must be in (0, 2.5] m/s",
            )?;
            check(
                p.start_time.is_finite() && p.start_time >= 0.0,
                format!("{key}.start_time"),
                "must be non-negative",
            )?;
            self.check_material(&p.material, &format!("{key}.material"))?;
            if let Some(m) = &p.skin_material {
                self.check_material(m, &format!("{key}.skin_material"))?;
            }
            let mut names = Vec::new();
            for (j, s) in p.sources.iter().enumerate() {
                self.check_source(s, &format!("{key}.sources[{j}]"), &mut names)?;
            }
        }

        // Geometry over time: bodies stay in the room, off the furniture and off each other.
        let bodies = self.plan_bodies()?;
        let furniture: Vec<(usize, FloorBox)> = self.furniture.iter().map(Self::furniture_box).enumerate().collect();
        let steps = (self.duration / 0.05).ceil() as usize;
        for k in 0..=steps {
            let t = (k as f64 * 0.05).min(self.duration);
            let boxes: Vec<FloorBox> = bodies.iter().map(|b| b.floor_box(t)).collect();
            for (b, fb) in bodies.iter().zip(&boxes) {
                check(
                    fb.inside_room(size),
                    format!("{}.waypoints", b.key),
                    format!(
                        "{} leaves the room at t = {t:.2} s (x {:.2}, y {:.2})",
                        b.name, fb.center[0], fb.center[1]
                    ),
                )?;
                for (j, f) in &furniture {
                    let fz = &self.furniture[*j];
                    if fz.position[2] < b.height && fb.overlaps(f) {
                        return Err((
                            format!("{}.waypoints", b.key),
                            format!(
                                "{} runs into furniture {:?} at t = {t:.2} s (x {:.2}, y {:.2})",
                                b.name, fz.name, fb.center[0], fb.center[1]
                            ),
                        ));
                    }
                }
            }
            for i in 0..bodies.len() {
                for j in 0..i {
                    if boxes[i].overlaps(&boxes[j]) {
                        return Err((
                            format!("{}.waypoints", bodies[i].key),
                            format!("{} collides with {} at t = {t:.2} s", bodies[i].name, bodies[j].name),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

/// A scenario with its device and the folder its relative paths start from.
#[derive(Debug, Clone)]
pub struct LoadedScenario {
    pub scenario: Scenario,
    pub device: DeviceConfig,
    /// Folder of the scenario file.
    pub base_dir: PathBuf,
    pub path: PathBuf,
}

impl LoadedScenario {
    /// Reads, parses and checks a scenario file and the device file it names.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, SimError> {
        let path = path.as_ref().to_path_buf();
        let scenario: Scenario = config::load(&path)?;
        let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_parts(scenario, base_dir, path)
    }

    /// Parses scenario text as if it were the file `path` (relative paths start from its folder).
    pub fn parse(text: &str, path: impl AsRef<Path>) -> Result<Self, SimError> {
        let path = path.as_ref().to_path_buf();
        let scenario: Scenario = config::parse(text, &path)?;
        let base_dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        Self::from_parts(scenario, base_dir, path)
    }

    fn from_parts(scenario: Scenario, base_dir: PathBuf, path: PathBuf) -> Result<Self, SimError> {
        let device: DeviceConfig = config::load(base_dir.join(&scenario.device))?;
        let invalid = |key: &str, reason: String| {
            SimError::Config(config::ConfigError::Invalid { path: path.clone(), key: key.into(), reason })
        };
        for (name, t) in &scenario.robot_types {
            let key = format!("robot_types.{name}.camera.height");
            if t.camera.height + 0.03 > scenario.room.size[2] {
                return Err(invalid(&key, "camera above the ceiling".into()));
            }
        }
        if device.microphones.positions.is_empty() {
            return Err(invalid("device", "the device has no microphones".into()));
        }
        Ok(Self { scenario, device, base_dir, path })
    }

    /// Resolves a path given in the scenario: absolute, relative to the scenario file, or else relative to
    /// the data folder.
    pub fn resolve(&self, p: &Path) -> Option<PathBuf> {
        if p.is_absolute() {
            return p.exists().then(|| p.to_path_buf());
        }
        let local = self.base_dir.join(p);
        if local.exists() {
            return Some(local);
        }
        af_common::data::locate(p)
    }
}
