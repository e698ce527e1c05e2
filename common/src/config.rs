//! Configuration types shared by the agent, the server and the simulator.
//!
//! Every file is TOML and every table rejects unknown keys, so a misspelt key is an error that names it
//! instead of a silently ignored setting. The documented examples are under `configs/`:
//! `configs/azure_kinect.toml` ([`DeviceConfig`]), a dataset's `calibration.toml` ([`Calibration`]) and a
//! fleet's `fleet.toml` ([`FleetConfig`]).
//!
//! Frames: `cam` is the colour camera (x right, y down, z forward); `mic` is the microphone array (x, y in
//! the array plane, z up); `base` is the robot body (x forward, y left, z up, origin on the floor under the
//! robot's centre). Poses are `T_a_b`: they map points of frame `b` into frame `a`.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Errors from reading or checking a configuration file.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// TOML syntax errors, unknown keys and wrong types; the message names the key and the line.
    #[error("{path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: {key}: {reason}")]
    Invalid { path: PathBuf, key: String, reason: String },
}

/// Reads and parses a TOML file, then runs the type's own checks.
pub fn load<T: for<'de> Deserialize<'de> + Validate>(path: impl AsRef<Path>) -> Result<T, ConfigError> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io { path: path.to_path_buf(), source })?;
    parse(&text, path)
}

/// Parses TOML text; `origin` is only used in error messages.
pub fn parse<T: for<'de> Deserialize<'de> + Validate>(text: &str, origin: &Path) -> Result<T, ConfigError> {
    let value: T = toml::from_str(text).map_err(|e| ConfigError::Parse {
        path: origin.to_path_buf(),
        message: e.to_string().trim_end().to_string(),
    })?;
    value.validate().map_err(|(key, reason)| ConfigError::Invalid { path: origin.to_path_buf(), key, reason })?;
    Ok(value)
}

/// Semantic checks that serde cannot express. Returns the offending key and the reason.
pub trait Validate {
    fn validate(&self) -> Result<(), (String, String)>;
}

fn check(ok: bool, key: &str, reason: impl Into<String>) -> Result<(), (String, String)> {
    if ok { Ok(()) } else { Err((key.to_string(), reason.into())) }
}

/// A rigid transform as written in TOML: translation in metres and a unit quaternion `[x, y, z, w]`
/// (normalised on use; it must not be zero).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub translation: [f64; 3],
    /// Quaternion in `[x, y, z, w]` order, as in TUM files.
    pub rotation: [f64; 4],
}

impl PoseConfig {
    pub fn identity() -> Self {
        Self { translation: [0.0; 3], rotation: [0.0, 0.0, 0.0, 1.0] }
    }

    pub fn from_isometry(t: &Isometry3<f64>) -> Self {
        let q = t.rotation.quaternion();
        Self { translation: [t.translation.x, t.translation.y, t.translation.z], rotation: [q.i, q.j, q.k, q.w] }
    }

    pub fn to_isometry(&self) -> Isometry3<f64> {
        let [x, y, z, w] = self.rotation;
        Isometry3::from_parts(
            Translation3::from(Vector3::from(self.translation)),
            UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
        )
    }

    fn validate(&self, key: &str) -> Result<(), (String, String)> {
        let finite = self.translation.iter().chain(&self.rotation).all(|v| v.is_finite());
        check(finite, key, "non-finite number")?;
        let n = self.rotation.iter().map(|v| v * v).sum::<f64>().sqrt();
        check(n > 1e-9, &format!("{key}.rotation"), "zero quaternion")
    }
}

/// Pinhole intrinsics of the colour camera, in pixels, for images of `width` x `height`.
/// Depth images are registered to the colour camera, so they share these intrinsics.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraIntrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl CameraIntrinsics {
    fn validate(&self, key: &str) -> Result<(), (String, String)> {
        check(self.width > 0 && self.height > 0, key, "width and height must be positive")?;
        check(
            self.fx.is_finite() && self.fy.is_finite() && self.fx > 0.0 && self.fy > 0.0,
            &format!("{key}.fx"),
            "focal lengths must be positive",
        )?;
        check(self.cx.is_finite() && self.cy.is_finite(), &format!("{key}.cx"), "principal point must be finite")
    }

    /// Horizontal field of view in radians.
    pub fn hfov(&self) -> f64 {
        2.0 * (self.width as f64 / (2.0 * self.fx)).atan()
    }
}

/// Depth sensing range and encoding.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthConfig {
    /// Raw 16-bit value per metre: 1000 for millimetres (Azure Kinect, 7-Scenes), 5000 for TUM RGB-D.
    pub scale: f64,
    /// Nearest valid depth in metres.
    pub min: f64,
    /// Farthest valid depth in metres.
    pub max: f64,
}

impl DepthConfig {
    fn validate(&self, key: &str) -> Result<(), (String, String)> {
        check(self.scale.is_finite() && self.scale > 0.0, &format!("{key}.scale"), "must be positive")?;
        check(
            self.min >= 0.0 && self.max > self.min && self.max.is_finite(),
            &format!("{key}.max"),
            "need 0 <= min < max",
        )
    }
}

/// A planar microphone array.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MicArrayConfig {
    /// Native sample rate of the device in Hz (audio is resampled to the SSL rate).
    pub sample_rate: u32,
    /// Microphone positions in metres in the mic frame, indexed by microphone number.
    pub positions: Vec<[f64; 3]>,
    /// `channels[c]` is the microphone recorded on channel `c` of the audio stream. Defaults to
    /// `0, 1, ..., M-1`.
    #[serde(default)]
    pub channels: Vec<usize>,
}

impl MicArrayConfig {
    /// Microphone positions in channel order, which is the order SSL consumes them in.
    pub fn positions_in_channel_order(&self) -> Vec<[f64; 3]> {
        if self.channels.is_empty() {
            self.positions.clone()
        } else {
            self.channels.iter().map(|&m| self.positions[m]).collect()
        }
    }

    fn validate(&self, key: &str) -> Result<(), (String, String)> {
        check(self.sample_rate > 0, &format!("{key}.sample_rate"), "must be positive")?;
        check(self.positions.len() >= 2, &format!("{key}.positions"), "need at least 2 microphones")?;
        check(
            self.positions.iter().flatten().all(|v| v.is_finite()),
            &format!("{key}.positions"),
            "non-finite coordinate",
        )?;
        // SSL assumes elevation 0 and a far field in the array plane: a non-planar array would bias every azimuth.
        check(
            self.positions.iter().all(|p| (p[2] - self.positions[0][2]).abs() < 1e-6),
            &format!("{key}.positions"),
            "the array must be planar (equal z for every microphone)",
        )?;
        if !self.channels.is_empty() {
            let m = self.positions.len();
            let mut seen = vec![false; m];
            for &c in &self.channels {
                check(c < m, &format!("{key}.channels"), format!("microphone {c} does not exist"))?;
                check(!seen[c], &format!("{key}.channels"), format!("microphone {c} listed twice"))?;
                seen[c] = true;
            }
            check(self.channels.len() == m, &format!("{key}.channels"), "must list every microphone once")?;
        }
        Ok(())
    }
}

/// An RGB-D camera with a microphone array (`configs/azure_kinect.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DeviceConfig {
    pub name: String,
    pub camera: CameraIntrinsics,
    pub depth: DepthConfig,
    pub microphones: MicArrayConfig,
    /// Pose of the mic frame in the camera frame.
    #[serde(rename = "T_cam_mic")]
    pub t_cam_mic: PoseConfig,
}

impl Validate for DeviceConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        check(!self.name.is_empty(), "name", "must not be empty")?;
        self.camera.validate("camera")?;
        self.depth.validate("depth")?;
        self.microphones.validate("microphones")?;
        self.t_cam_mic.validate("T_cam_mic")
    }
}

/// A robot's body as a box in its base frame, used to mask it in its peers' images.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Footprint {
    /// Length (x), width (y) and height (z) in metres.
    pub size: [f64; 3],
    /// Centre of the box in the base frame, metres. Default: on the floor, centred (`[0, 0, size_z / 2]`).
    #[serde(default)]
    pub center: Option<[f64; 3]>,
}

impl Footprint {
    pub fn center(&self) -> [f64; 3] {
        self.center.unwrap_or([0.0, 0.0, self.size[2] / 2.0])
    }

    fn validate(&self, key: &str) -> Result<(), (String, String)> {
        check(
            self.size.iter().all(|v| v.is_finite() && *v > 0.0),
            &format!("{key}.size"),
            "every side must be positive",
        )?;
        check(
            self.center.is_none_or(|c| c.iter().all(|v| v.is_finite())),
            &format!("{key}.center"),
            "non-finite coordinate",
        )
    }
}

/// Who a dataset's robot is and how its camera sits on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// Fleet-unique robot id (a short name such as `spark1`; used in key expressions).
    pub id: String,
    /// Robot type, e.g. `spark` or `manipulator`; selects the SSL region width.
    #[serde(rename = "type")]
    pub kind: String,
    pub footprint: Footprint,
    /// Pose of the camera in the base frame.
    #[serde(rename = "T_base_cam")]
    pub t_base_cam: PoseConfig,
}

impl RobotConfig {
    fn validate(&self, key: &str) -> Result<(), (String, String)> {
        check(is_valid_id(&self.id), &format!("{key}.id"), ID_RULE)?;
        check(!self.kind.is_empty(), &format!("{key}.type"), "must not be empty")?;
        self.footprint.validate(&format!("{key}.footprint"))?;
        self.t_base_cam.validate(&format!("{key}.T_base_cam"))
    }
}

const ID_RULE: &str = "must be 1-32 characters of a-z, A-Z, 0-9, '_' or '-'";

/// Robot and fleet ids become key-expression chunks and file names, so they are restricted to a safe set.
pub fn is_valid_id(id: &str) -> bool {
    (1..=32).contains(&id.len()) && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
}

/// A dataset robot folder's `calibration.toml`: the device as mounted on one robot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    pub robot: RobotConfig,
    pub camera: CameraIntrinsics,
    pub depth: DepthConfig,
    /// Absent for sequences without audio (TUM, 7-Scenes): SSL is then off.
    #[serde(default)]
    pub microphones: Option<MicArrayConfig>,
    #[serde(rename = "T_cam_mic", default)]
    pub t_cam_mic: Option<PoseConfig>,
}

impl Validate for Calibration {
    fn validate(&self) -> Result<(), (String, String)> {
        self.robot.validate("robot")?;
        self.camera.validate("camera")?;
        self.depth.validate("depth")?;
        if let Some(m) = &self.microphones {
            m.validate("microphones")?;
            check(self.t_cam_mic.is_some(), "T_cam_mic", "required when microphones are given")?;
        }
        if let Some(t) = &self.t_cam_mic {
            t.validate("T_cam_mic")?;
        }
        Ok(())
    }
}

/// One robot of a fleet (`fleet.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetRobot {
    pub id: String,
    #[serde(rename = "type")]
    pub kind: String,
    pub footprint: Footprint,
    /// Dataset folder of this robot, relative to the fleet file's folder (replay and evaluation only).
    #[serde(default)]
    pub folder: Option<PathBuf>,
    /// Known start pose of the robot's first camera frame in the world, `T_world_cam` at its first frame.
    /// Robots with known starts are merged from the start; the others are merged by loop closure.
    #[serde(default)]
    pub start: Option<PoseConfig>,
}

/// A fleet: its name (the key-expression prefix) and its robots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetConfig {
    pub name: String,
    /// Whether the `start` poses are given to the server (`true`) or only kept for evaluation (`false`).
    #[serde(default)]
    pub known_starts: bool,
    #[serde(rename = "robot")]
    pub robots: Vec<FleetRobot>,
}

impl Validate for FleetConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        check(is_valid_id(&self.name), "name", ID_RULE)?;
        check(!self.robots.is_empty(), "robot", "a fleet needs at least one robot")?;
        for (i, r) in self.robots.iter().enumerate() {
            let key = format!("robot[{i}]");
            check(is_valid_id(&r.id), &format!("{key}.id"), ID_RULE)?;
            check(
                self.robots[..i].iter().all(|o| o.id != r.id),
                &format!("{key}.id"),
                format!("duplicate robot id {}", r.id),
            )?;
            r.footprint.validate(&format!("{key}.footprint"))?;
            if let Some(s) = &r.start {
                s.validate(&format!("{key}.start"))?;
            }
            check(
                !self.known_starts || r.start.is_some(),
                &format!("{key}.start"),
                "known_starts = true needs a start pose for every robot",
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn repo_file(rel: &str) -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
    }

    #[test]
    fn azure_kinect_config_loads() {
        let d: DeviceConfig = load(repo_file("configs/azure_kinect.toml")).unwrap();
        assert_eq!(d.microphones.positions.len(), 7);
        let p = d.microphones.positions_in_channel_order();
        // Six microphones on a 40 mm circle around the centre one.
        for q in &p[1..] {
            let r = (q[0] * q[0] + q[1] * q[1]).sqrt();
            assert!((r - 0.04).abs() < 1e-9, "radius {r}");
        }
        let hfov = d.camera.hfov().to_degrees();
        assert!((85.0..95.0).contains(&hfov), "hfov {hfov}");
        // The array centre is 7.4 cm from the optical centre (paper).
        let t = d.t_cam_mic.to_isometry();
        assert!((t.translation.vector.norm() - 0.074).abs() < 1e-3);
        // Mic x (forward) is camera z, mic z (up) is camera -y.
        let fwd = t.rotation * Vector3::x();
        let up = t.rotation * Vector3::z();
        assert!((fwd - Vector3::z()).norm() < 1e-9 && (up + Vector3::y()).norm() < 1e-9);
    }

    #[test]
    fn unknown_key_is_named() {
        let text =
            std::fs::read_to_string(repo_file("configs/azure_kinect.toml")).unwrap().replace("fx =", "focal_x =");
        let e = parse::<DeviceConfig>(&text, Path::new("dev.toml")).unwrap_err().to_string();
        assert!(e.contains("focal_x") && e.contains("dev.toml"), "{e}");
    }

    #[test]
    fn bad_channel_order_is_rejected() {
        let text = std::fs::read_to_string(repo_file("configs/azure_kinect.toml")).unwrap();
        let text = text.replace("channels = [0, 1, 2, 3, 4, 5, 6]", "channels = [0, 1, 2, 3, 4, 5, 5]");
        let e = parse::<DeviceConfig>(&text, Path::new("dev.toml")).unwrap_err().to_string();
        assert!(e.contains("microphones.channels") && e.contains("twice"), "{e}");
    }

    #[test]
    fn fleet_rejects_duplicates_and_missing_starts() {
        let robot = |id: &str| FleetRobot {
            id: id.into(),
            kind: "spark".into(),
            footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
            folder: None,
            start: None,
        };
        let mut f = FleetConfig { name: "demo".into(), known_starts: false, robots: vec![robot("a"), robot("a")] };
        assert_eq!(f.validate().unwrap_err().0, "robot[1].id");
        f.robots[1].id = "b".into();
        assert!(f.validate().is_ok());
        f.known_starts = true;
        assert_eq!(f.validate().unwrap_err().0, "robot[0].start");
        // Round trip through TOML.
        f.known_starts = false;
        let text = toml::to_string(&f).unwrap();
        let g: FleetConfig = parse(&text, Path::new("fleet.toml")).unwrap();
        assert_eq!(f, g);
    }

    #[test]
    fn ids_are_restricted() {
        assert!(is_valid_id("spark_1-a"));
        assert!(!is_valid_id(""));
        assert!(!is_valid_id("a/b"));
        assert!(!is_valid_id("robot*"));
        assert!(!is_valid_id(&"x".repeat(33)));
    }
}
