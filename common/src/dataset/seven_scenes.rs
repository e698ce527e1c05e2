//! Adapter for the Microsoft 7-Scenes folder layout.
//!
//! A sequence folder holds `frame-NNNNNN.color.jpg`, `frame-NNNNNN.depth.png` (millimetres, 0 and 65535
//! invalid) and `frame-NNNNNN.pose.txt` (4x4 camera-to-world matrix, i.e. `T_world_cam`) per frame, plus
//! `camera-intrinsics.txt` (3x3 matrix). There are no timestamps: the Kinect ran at 30 Hz, so frame `i` is at
//! `i / 30` s. There is no `calibration.toml`; one is synthesised from the intrinsics.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};

use super::text::{parse_matrix, read_text};
use super::{DatasetError, FrameInfo, image_io};
use crate::config::{Calibration, CameraIntrinsics, DepthConfig, Footprint, PoseConfig, RobotConfig, is_valid_id};

/// Frame rate of the 7-Scenes Kinect recordings.
pub const FPS: f64 = 30.0;

pub(crate) const INTRINSICS: &str = "camera-intrinsics.txt";

/// Frame index parsed from a colour image's name, `frame-NNNNNN.color.jpg` (or `.png`).
fn color_index(name: &str) -> Option<usize> {
    let rest = name.strip_prefix("frame-")?;
    let digits = rest.strip_suffix(".color.jpg").or_else(|| rest.strip_suffix(".color.png"))?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Colour images of the folder, sorted by frame index.
fn color_frames(dir: &Path) -> Result<Vec<(usize, PathBuf)>, DatasetError> {
    let io = |source| DatasetError::Io { path: dir.to_path_buf(), source };
    let mut frames = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        if let Some(i) = entry.file_name().to_str().and_then(color_index) {
            frames.push((i, entry.path()));
        }
    }
    frames.sort();
    if let Some(w) = frames.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(DatasetError::Layout {
            dir: dir.to_path_buf(),
            reason: format!("frame {} has both a .jpg and a .png colour image", w[0].0),
        });
    }
    Ok(frames)
}

/// Whether `dir` looks like a 7-Scenes sequence (intrinsics file plus at least one colour frame).
pub(crate) fn detect(dir: &Path) -> bool {
    dir.join(INTRINSICS).is_file() && color_frames(dir).is_ok_and(|f| !f.is_empty())
}

/// Reads the 3x3 intrinsic matrix; skew must be zero (a pinhole camera as the rest of the system assumes).
fn read_intrinsics(path: &Path) -> Result<(f64, f64, f64, f64), DatasetError> {
    let k = parse_matrix::<3, 3>(&read_text(path)?, path)?;
    let bad = |reason: &str| DatasetError::Invalid { path: path.to_path_buf(), reason: reason.to_string() };
    if k[0][1].abs() > 1e-9 || k[1][0].abs() > 1e-9 || k[2] != [0.0, 0.0, 1.0] {
        return Err(bad("not a pinhole matrix [fx 0 cx; 0 fy cy; 0 0 1]"));
    }
    if !(k[0][0] > 0.0 && k[1][1] > 0.0) {
        return Err(bad("focal lengths must be positive"));
    }
    Ok((k[0][0], k[1][1], k[0][2], k[1][2]))
}

/// Reads a 4x4 rigid transform. The rotation block must be nearly orthonormal; it is then replaced by the
/// nearest rotation so that products of many poses stay rigid.
pub(crate) fn read_pose(path: &Path) -> Result<Isometry3<f64>, DatasetError> {
    let m = parse_matrix::<4, 4>(&read_text(path)?, path)?;
    let bad = |reason: String| DatasetError::Invalid { path: path.to_path_buf(), reason };
    if (0..4).any(|c| (m[3][c] - if c == 3 { 1.0 } else { 0.0 }).abs() > 1e-6) {
        return Err(bad(format!("last row must be 0 0 0 1, found {:?}", m[3])));
    }
    let r = Matrix3::from_fn(|i, j| m[i][j]);
    let ortho = (r.transpose() * r - Matrix3::identity()).abs().max();
    // 7-Scenes' KinectFusion poses were accumulated in float32 and stray up to 2.4e-4 from orthonormal
    // (redkitchen frames 0-499); 1e-3 admits that and still rejects anything that is not a rotation.
    if ortho > 1e-3 || r.determinant() < 0.0 {
        return Err(bad(format!("rotation block is not a rotation (|R^T R - I| = {ortho:.2e})")));
    }
    let rot = Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity());
    Ok(Isometry3::from_parts(Translation3::new(m[0][3], m[1][3], m[2][3]), UnitQuaternion::from_rotation_matrix(&rot)))
}

/// Robot id from the folder name, mapped into the id alphabet (key expressions reject other characters).
fn robot_id(dir: &Path) -> String {
    let name = dir
        .canonicalize()
        .ok()
        .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
        .unwrap_or_default();
    folder_id(&name).unwrap_or_else(|| "7scenes".to_string())
}

/// `name` mapped into the robot-id alphabet and cut to its length limit; `None` if nothing is left.
pub(crate) fn folder_id(name: &str) -> Option<String> {
    let id: String = name
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() || c == '_' || c == '-' { c } else { '_' })
        .take(32)
        .collect();
    is_valid_id(&id).then_some(id)
}

/// The calibration a 7-Scenes folder implies: its intrinsics, millimetre depth, no microphones, and a hand-held
/// Kinect v1 as the "robot".
fn calibration(dir: &Path, size: (u32, u32), k: (f64, f64, f64, f64)) -> Calibration {
    handheld_kinect(robot_id(dir), size, k, 1000.0)
}

/// A hand-held Kinect v1 (7-Scenes, TUM RGB-D) as the "robot": a box the size of the sensor centred on the
/// camera, base axes x forward, y left, z up; intrinsics `k = (fx, fy, cx, cy)`, `scale` raw depth units per
/// metre, no microphones.
pub(crate) fn handheld_kinect(id: String, size: (u32, u32), k: (f64, f64, f64, f64), scale: f64) -> Calibration {
    // cam (x right, y down, z forward) -> base (x forward, y left, z up): base x = cam z, y = -cam x, z = -cam y.
    let r_base_cam = Rotation3::from_matrix_unchecked(Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0));
    let t_base_cam = Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_rotation_matrix(&r_base_cam));
    Calibration {
        robot: RobotConfig {
            id,
            kind: "handheld".to_string(),
            footprint: Footprint { size: [0.07, 0.28, 0.07], center: Some([0.0, 0.0, 0.0]) },
            t_base_cam: PoseConfig::from_isometry(&t_base_cam),
        },
        camera: CameraIntrinsics { width: size.0, height: size.1, fx: k.0, fy: k.1, cx: k.2, cy: k.3 },
        // Kinect v1 depth: reliable from about 0.4 m; nothing past ~8 m is real (7-Scenes' millimetres could
        // encode 65.5 m, TUM's 1/5000 m 13.1 m).
        depth: DepthConfig { scale, min: 0.4, max: 8.0 },
        microphones: None,
        t_cam_mic: None,
    }
}

pub(crate) struct Opened {
    pub calibration: Calibration,
    pub frames: Vec<FrameInfo>,
}

pub(crate) fn open(dir: &Path) -> Result<Opened, DatasetError> {
    let colors = color_frames(dir)?;
    let Some((_, first)) = colors.first() else {
        return Err(DatasetError::Layout { dir: dir.to_path_buf(), reason: "no frame-NNNNNN.color.jpg files".into() });
    };
    let size = image_io::image_size(first)?;
    let k = read_intrinsics(&dir.join(INTRINSICS))?;
    let mut frames = Vec::with_capacity(colors.len());
    for (index, (i, rgb_path)) in colors.into_iter().enumerate() {
        let sibling = |suffix: &str| -> Result<PathBuf, DatasetError> {
            let p = dir.join(format!("frame-{i:06}.{suffix}"));
            if p.is_file() {
                Ok(p)
            } else {
                Err(DatasetError::MissingFile {
                    path: p,
                    reason: format!("7-Scenes frame {i} has a colour image but no {suffix}"),
                })
            }
        };
        let depth_path = sibling("depth.png")?;
        let pose = read_pose(&sibling("pose.txt")?)?;
        let stamp = i as f64 / FPS;
        frames.push(FrameInfo {
            index,
            stamp,
            depth_stamp: stamp,
            rgb_path,
            depth_path,
            mask_path: None,
            t_world_cam: Some(pose),
        });
    }
    Ok(Opened { calibration: calibration(dir, size, k), frames })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn names_are_parsed_strictly() {
        assert_eq!(color_index("frame-000012.color.jpg"), Some(12));
        assert_eq!(color_index("frame-000012.color.png"), Some(12));
        assert_eq!(color_index("frame-000012.depth.png"), None);
        assert_eq!(color_index("frame-.color.jpg"), None);
        assert_eq!(color_index("frame-12a.color.jpg"), None);
    }

    #[test]
    fn synthesised_base_frame_has_the_documented_axes() {
        let c = calibration(Path::new("/nonexistent/x"), (640, 480), (585.0, 585.0, 320.0, 240.0));
        let t = c.robot.t_base_cam.to_isometry();
        assert!((t.rotation * Vector3::z() - Vector3::x()).norm() < 1e-12, "cam forward is base x");
        assert!((t.rotation * Vector3::y() + Vector3::z()).norm() < 1e-12, "cam down is base -z");
        use crate::config::Validate;
        c.validate().unwrap();
    }
}
