//! rosbag2 recordings in MCAP storage (the default since ROS 2 Iron) as datasets.
//!
//! `--dataset` names either a `.mcap` file or a bag folder (`metadata.yaml` and its one `.mcap` file). The
//! container is read with the `mcap` crate and the messages (CDR) with the `cdr` crate through serde. Which
//! topic carries what is a [`TopicMap`] (`configs/ros2-topics.toml`; the defaults are the Azure Kinect ROS
//! driver's names):
//! - colour: `sensor_msgs/msg/Image`, `rgb8`, `bgr8` or `bgra8`;
//! - depth registered to colour: `sensor_msgs/msg/Image`, `16UC1` (millimetres) or `32FC1` (metres);
//! - camera info: `sensor_msgs/msg/CameraInfo` of the colour camera; the first message gives the intrinsics
//!   (`k`) and the image size;
//! - ground truth (optional): `geometry_msgs/msg/PoseStamped`, `T_world_cam` of the colour camera.
//!
//! Every stamp is the message header's (`sec + nanosec * 1e-9`), not the recording time. Colour and depth are
//! associated as for TUM RGB-D ([`super::tum_rgbd::associate`]). Images are decoded on demand: opening indexes
//! every colour and depth message by its chunk, and a frame re-reads its chunks from the memory-mapped file.
//!
//! Not read: sqlite3 storage (convert with `ros2 bag convert`), `CompressedImage`, audio and `/tf_static` (SSL
//! is off for bags), split bags of several files.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use image::RgbImage;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::{DatasetError, DepthImage, FrameInfo, image_io, pose_at, seven_scenes, tum_rgbd};
use crate::config::{Calibration, Validate};
use crate::tum::Trajectory;

/// Which topics of a bag carry what (`configs/ros2-topics.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TopicMap {
    /// Colour images, `sensor_msgs/msg/Image`.
    pub color: String,
    /// Depth images registered to the colour camera, `sensor_msgs/msg/Image`.
    pub depth: String,
    /// The colour camera's `sensor_msgs/msg/CameraInfo`.
    pub camera_info: String,
    /// Multi-channel audio. Not read yet: bags replay without SSL.
    pub audio: String,
    /// Ground truth `geometry_msgs/msg/PoseStamped` of the colour camera; empty: none.
    pub ground_truth: String,
}

impl Default for TopicMap {
    fn default() -> Self {
        Self {
            color: "/rgb/image_raw".into(),
            depth: "/depth_to_rgb/image_raw".into(),
            camera_info: "/rgb/camera_info".into(),
            audio: "/audio/audio_stamped".into(),
            ground_truth: String::new(),
        }
    }
}

impl Validate for TopicMap {
    fn validate(&self) -> Result<(), (String, String)> {
        for (key, topic, required) in [
            ("color", &self.color, true),
            ("depth", &self.depth, true),
            ("camera_info", &self.camera_info, true),
            ("audio", &self.audio, false),
            ("ground_truth", &self.ground_truth, false),
        ] {
            if topic.is_empty() && !required {
                continue;
            }
            if !topic.starts_with('/') || topic.contains(char::is_whitespace) {
                return Err((key.to_string(), format!("{topic:?} is not a ROS topic name (/name/...)")));
            }
        }
        Ok(())
    }
}

/// Whether `path` is a bag: a `.mcap` file, or a folder with `metadata.yaml`.
pub(crate) fn detect(path: &Path) -> bool {
    (path.is_file() && path.extension().is_some_and(|e| e == "mcap" || e == "db3"))
        || (path.is_dir() && path.join("metadata.yaml").is_file())
}

// CDR message types (ROS 2 Humble and later). Fields in declaration order, as CDR lays them out.
#[derive(Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Deserialize)]
struct Header {
    stamp: Time,
    #[allow(dead_code)]
    frame_id: String,
}

impl Header {
    fn seconds(&self) -> f64 {
        self.stamp.sec as f64 + self.stamp.nanosec as f64 * 1e-9
    }
}

/// The start of `sensor_msgs/msg/Image`, without the pixels (indexing needs only this).
#[derive(Deserialize)]
struct ImageHead {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
}

#[derive(Deserialize)]
struct Image {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data: serde_bytes::ByteBuf,
}

#[derive(Deserialize)]
struct CameraInfo {
    #[allow(dead_code)]
    header: Header,
    height: u32,
    width: u32,
    #[allow(dead_code)]
    distortion_model: String,
    #[allow(dead_code)]
    d: Vec<f64>,
    k: [f64; 9],
}

#[derive(Deserialize)]
struct Point {
    x: f64,
    y: f64,
    z: f64,
}

#[derive(Deserialize)]
struct QuaternionMsg {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
}

#[derive(Deserialize)]
struct PoseStamped {
    header: Header,
    position: Point,
    orientation: QuaternionMsg,
}

/// Where a message is: its chunk, its channel and its rank among that channel's messages in the chunk.
#[derive(Debug, Clone, Copy)]
struct MessageRef {
    chunk: usize,
    channel: u16,
    nth: usize,
}

/// The opened bag file and where each frame's colour and depth messages are.
pub(crate) struct Bag {
    path: PathBuf,
    map: memmap2::Mmap,
    summary: mcap::Summary,
    /// Per frame of the full sequence: colour and depth.
    refs: Vec<(MessageRef, MessageRef)>,
}

impl std::fmt::Debug for Bag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Bag").field("path", &self.path).field("frames", &self.refs.len()).finish()
    }
}

fn invalid(path: &Path, reason: impl Into<String>) -> DatasetError {
    DatasetError::Invalid { path: path.to_path_buf(), reason: reason.into() }
}

/// The `.mcap` file of `path` (a file, or a bag folder).
fn mcap_file(path: &Path) -> Result<PathBuf, DatasetError> {
    if path.is_file() {
        if path.extension().is_some_and(|e| e == "db3") {
            return Err(invalid(
                path,
                "sqlite3 bag storage is not supported: convert it with `ros2 bag convert` to MCAP",
            ));
        }
        return Ok(path.to_path_buf());
    }
    let meta = path.join("metadata.yaml");
    let text = std::fs::read_to_string(&meta).map_err(|source| DatasetError::Io { path: meta.clone(), source })?;
    let storage = text.lines().find_map(|l| l.trim().strip_prefix("storage_identifier:")).map(|s| s.trim().to_string());
    match storage.as_deref() {
        Some("mcap") => {}
        Some(other) => {
            return Err(invalid(
                &meta,
                format!("storage_identifier {other}: only mcap bags are read (`ros2 bag convert` makes one)"),
            ));
        }
        None => return Err(invalid(&meta, "no storage_identifier: not a rosbag2 metadata file")),
    }
    let io = |source| DatasetError::Io { path: path.to_path_buf(), source };
    let mut files: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    match files.as_slice() {
        [one] => Ok(one.clone()),
        [] => Err(DatasetError::MissingFile { path: path.join("*.mcap"), reason: "the bag's storage file".into() }),
        _ => Err(invalid(path, format!("{} .mcap files: split bags are not supported", files.len()))),
    }
}

fn cdr_err(path: &Path, topic: &str, e: impl std::fmt::Display) -> DatasetError {
    invalid(path, format!("{topic}: cannot decode the CDR message: {e}"))
}

fn check_encoding(path: &Path, topic: &str, encoding: &str, what: &str, allowed: &[&str]) -> Result<(), DatasetError> {
    if allowed.contains(&encoding) {
        Ok(())
    } else {
        Err(invalid(
            path,
            format!("{topic}: {what} image encoding {encoding:?} is not supported (expected {})", allowed.join(", ")),
        ))
    }
}

const COLOR_ENCODINGS: [&str; 3] = ["rgb8", "bgr8", "bgra8"];
const DEPTH_ENCODINGS: [&str; 3] = ["16UC1", "mono16", "32FC1"];

pub(crate) struct Opened {
    pub calibration: Calibration,
    pub frames: Vec<FrameInfo>,
    pub bag: Bag,
    pub notes: Vec<String>,
}

/// Opens the bag at `path` with topic map `topics`.
pub(crate) fn open(path: &Path, max_dt: f64, topics: &TopicMap) -> Result<Opened, DatasetError> {
    let file = mcap_file(path)?;
    let f = std::fs::File::open(&file).map_err(|source| DatasetError::Io { path: file.clone(), source })?;
    // SAFETY: the file is only read; a recording that another process truncates while we replay it would make
    // the mapping fault, which is the same hazard as any reader of a live file, and bags are finished files.
    let map = unsafe { memmap2::Mmap::map(&f) }.map_err(|source| DatasetError::Io { path: file.clone(), source })?;
    let truncated = |e: &dyn std::fmt::Display| {
        invalid(
            &file,
            format!(
                "not a complete MCAP file ({e}): truncated or corrupt (was the recording interrupted? `mcap recover` \
                 rebuilds its index)"
            ),
        )
    };
    let summary = match mcap::Summary::read(&map) {
        Ok(Some(s)) => s,
        Ok(None) => return Err(truncated(&"no summary section")),
        Err(e) => return Err(truncated(&e)),
    };
    if summary.chunk_indexes.is_empty() {
        return Err(invalid(&file, "MCAP file without chunk indexes: record it chunked (rosbag2's default)"));
    }
    let channel_of = |key: &str, topic: &str, types: &[&str]| -> Result<u16, DatasetError> {
        let found = summary.channels.values().find(|c| c.topic == topic);
        let Some(c) = found else {
            let mut have: Vec<String> = summary
                .channels
                .values()
                .map(|c| format!("{} ({})", c.topic, c.schema.as_ref().map_or("?", |s| s.name.as_str())))
                .collect();
            have.sort();
            return Err(invalid(
                &file,
                format!(
                    "topic {topic} ({key} in the topic map) is not in the bag; it has {}. Set `{key}` in the topic \
                     map (--topics, configs/ros2-topics.toml)",
                    have.join(", ")
                ),
            ));
        };
        let ty = c.schema.as_ref().map_or("", |s| s.name.as_str());
        if !types.contains(&ty) {
            return Err(invalid(&file, format!("{topic}: message type {ty:?}, expected {}", types.join(" or "))));
        }
        if c.message_encoding != "cdr" {
            return Err(invalid(&file, format!("{topic}: message encoding {:?}, expected cdr", c.message_encoding)));
        }
        Ok(c.id)
    };
    let image_types = ["sensor_msgs/msg/Image"];
    let color_id = channel_of("color", &topics.color, &image_types)?;
    let depth_id = channel_of("depth", &topics.depth, &image_types)?;
    let info_id = channel_of("camera_info", &topics.camera_info, &["sensor_msgs/msg/CameraInfo"])?;
    let gt_id = if topics.ground_truth.is_empty() {
        None
    } else {
        Some(channel_of("ground_truth", &topics.ground_truth, &["geometry_msgs/msg/PoseStamped"])?)
    };

    // One pass over the chunks in file order: stamps of every colour and depth message, the first camera info,
    // the ground truth.
    let mut order: Vec<usize> = (0..summary.chunk_indexes.len()).collect();
    order.sort_by_key(|&i| summary.chunk_indexes[i].chunk_start_offset);
    let mut color: Vec<(f64, MessageRef)> = Vec::new();
    let mut depth: Vec<(f64, MessageRef)> = Vec::new();
    let mut info: Option<CameraInfo> = None;
    let mut gt: Vec<(f64, Isometry3<f64>)> = Vec::new();
    let (mut color_head, mut depth_enc): (Option<(u32, u32, String)>, Option<String>) = (None, None);
    for &ci in &order {
        let mut nth: BTreeMap<u16, usize> = BTreeMap::new();
        let messages = summary.stream_chunk(&map, &summary.chunk_indexes[ci]).map_err(|e| truncated(&e))?;
        for m in messages {
            let m = m.map_err(|e| truncated(&e))?;
            let id = m.channel.id;
            let k = nth.entry(id).or_insert(0);
            let r = MessageRef { chunk: ci, channel: id, nth: *k };
            *k += 1;
            if id == color_id || id == depth_id {
                let topic = if id == color_id { &topics.color } else { &topics.depth };
                let head: ImageHead = cdr::deserialize(&m.data).map_err(|e| cdr_err(&file, topic, e))?;
                if id == color_id {
                    if color_head.is_none() {
                        check_encoding(&file, topic, &head.encoding, "colour", &COLOR_ENCODINGS)?;
                        color_head = Some((head.width, head.height, head.encoding.clone()));
                    }
                    color.push((head.header.seconds(), r));
                } else {
                    if depth_enc.is_none() {
                        check_encoding(&file, topic, &head.encoding, "depth", &DEPTH_ENCODINGS)?;
                        depth_enc = Some(head.encoding.clone());
                    }
                    depth.push((head.header.seconds(), r));
                }
            } else if id == info_id && info.is_none() {
                info = Some(cdr::deserialize(&m.data).map_err(|e| cdr_err(&file, &topics.camera_info, e))?);
            } else if Some(id) == gt_id {
                let p: PoseStamped = cdr::deserialize(&m.data).map_err(|e| cdr_err(&file, &topics.ground_truth, e))?;
                let q = Quaternion::new(p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z);
                if q.norm() < 1e-9 {
                    return Err(invalid(&file, format!("{}: zero quaternion", topics.ground_truth)));
                }
                let t = Translation3::new(p.position.x, p.position.y, p.position.z);
                gt.push((p.header.seconds(), Isometry3::from_parts(t, UnitQuaternion::from_quaternion(q))));
            }
        }
    }
    let Some(info) = info else {
        return Err(invalid(&file, format!("{}: no CameraInfo message", topics.camera_info)));
    };
    if color.is_empty() || depth.is_empty() {
        let t = if color.is_empty() { &topics.color } else { &topics.depth };
        return Err(invalid(&file, format!("{t}: no messages")));
    }
    let (w, h, _) = color_head.unwrap_or_default();
    if (info.width, info.height) != (w, h) {
        return Err(invalid(
            &file,
            format!(
                "{} says {}x{} but {} images are {w}x{h}",
                topics.camera_info, info.width, info.height, topics.color
            ),
        ));
    }
    let k = info.k;
    if !(k[0] > 0.0 && k[4] > 0.0) {
        return Err(invalid(&file, format!("{}: no intrinsics (k = {k:?})", topics.camera_info)));
    }
    // Header stamps in time order (a driver's messages may be logged out of order).
    color.sort_by(|a, b| a.0.total_cmp(&b.0));
    depth.sort_by(|a, b| a.0.total_cmp(&b.0));
    gt.sort_by(|a, b| a.0.total_cmp(&b.0));
    let pairs = tum_rgbd::associate(
        &color.iter().map(|c| c.0).collect::<Vec<_>>(),
        &depth.iter().map(|d| d.0).collect::<Vec<_>>(),
        0.0,
        max_dt,
    );
    if pairs.is_empty() {
        return Err(invalid(
            &file,
            format!("no {} image within {max_dt} s of any {} image (header stamps)", topics.depth, topics.color),
        ));
    }
    let ground_truth = if gt.is_empty() {
        None
    } else {
        let (s, p): (Vec<f64>, Vec<Isometry3<f64>>) = gt.into_iter().unzip();
        Some(Trajectory::from_parts(s, p).map_err(|e| invalid(&file, format!("{}: {e}", topics.ground_truth)))?)
    };
    let frames: Vec<FrameInfo> = pairs
        .iter()
        .enumerate()
        .map(|(index, &(i, j))| FrameInfo {
            index,
            stamp: color[i].0,
            depth_stamp: depth[j].0,
            rgb_path: file.clone(),
            depth_path: file.clone(),
            mask_path: None,
            t_world_cam: ground_truth.as_ref().and_then(|g| pose_at(g, color[i].0, max_dt)),
        })
        .collect();
    let refs = pairs.iter().map(|&(i, j)| (color[i].1, depth[j].1)).collect();
    let stem = file.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let id = seven_scenes::folder_id(&stem).unwrap_or_else(|| "rosbag".to_string());
    let calibration = seven_scenes::handheld_kinect(id, (w, h), (k[0], k[4], k[2], k[5]), 1000.0);
    let mut notes = vec![format!(
        "rosbag2: {} frames from {} and {} (depth {}), intrinsics from {} (fx {} fy {} cx {} cy {}); depth range \
         0.4-8 m; no audio read (SSL off)",
        frames.len(),
        topics.color,
        topics.depth,
        depth_enc.unwrap_or_default(),
        topics.camera_info,
        k[0],
        k[4],
        k[2],
        k[5]
    )];
    if pairs.len() < color.len() {
        notes.push(format!(
            "rosbag2: {} of {} colour images have no depth image within {max_dt} s and are skipped",
            color.len() - pairs.len(),
            color.len()
        ));
    }
    let bag = Bag { path: file, map, summary, refs };
    Ok(Opened { calibration, frames, bag, notes })
}

impl Bag {
    fn message(&self, r: MessageRef) -> Result<Vec<u8>, DatasetError> {
        let bad = |e: &dyn std::fmt::Display| invalid(&self.path, format!("cannot read a message again: {e}"));
        let messages =
            self.summary.stream_chunk(&self.map, &self.summary.chunk_indexes[r.chunk]).map_err(|e| bad(&e))?;
        let mut k = 0;
        for m in messages {
            let m = m.map_err(|e| bad(&e))?;
            if m.channel.id == r.channel {
                if k == r.nth {
                    return Ok(m.data.into_owned());
                }
                k += 1;
            }
        }
        Err(bad(&"message not found in its chunk"))
    }

    fn image(&self, r: MessageRef, size: (u32, u32)) -> Result<Image, DatasetError> {
        let data = self.message(r)?;
        let img: Image = cdr::deserialize(&data).map_err(|e| invalid(&self.path, format!("image message: {e}")))?;
        if (img.width, img.height) != size {
            return Err(DatasetError::Image {
                path: self.path.clone(),
                reason: format!(
                    "image at {:.6} s is {}x{}, calibration says {}x{}",
                    img.header.seconds(),
                    img.width,
                    img.height,
                    size.0,
                    size.1
                ),
            });
        }
        Ok(img)
    }

    /// Colour and depth (metres) of frame `index` of the full sequence.
    pub(crate) fn frame(&self, index: usize, size: (u32, u32)) -> Result<(RgbImage, DepthImage), DatasetError> {
        let (cr, dr) = self.refs[index];
        let (w, h) = (size.0 as usize, size.1 as usize);
        let short =
            |what: &str| DatasetError::Image { path: self.path.clone(), reason: format!("{what}: data too short") };
        let c = self.image(cr, size)?;
        let bpp = match c.encoding.as_str() {
            "rgb8" | "bgr8" => 3,
            "bgra8" => 4,
            other => return Err(invalid(&self.path, format!("colour image encoding {other:?} is not supported"))),
        };
        let step = c.step as usize;
        if step < w * bpp || c.data.len() < step * h {
            return Err(short("colour image"));
        }
        let mut rgb = Vec::with_capacity(w * h * 3);
        for row in c.data.chunks_exact(step).take(h) {
            for px in row[..w * bpp].chunks_exact(bpp) {
                if c.encoding == "rgb8" {
                    rgb.extend_from_slice(&px[..3]);
                } else {
                    rgb.extend_from_slice(&[px[2], px[1], px[0]]);
                }
            }
        }
        let rgb = RgbImage::from_raw(size.0, size.1, rgb).ok_or_else(|| short("colour image"))?;
        let d = self.image(dr, size)?;
        let step = d.step as usize;
        let little = d.is_bigendian == 0;
        let depth = match d.encoding.as_str() {
            "16UC1" | "mono16" => {
                if step < w * 2 || d.data.len() < step * h {
                    return Err(short("depth image"));
                }
                let mut raw = Vec::with_capacity(w * h);
                for row in d.data.chunks_exact(step).take(h) {
                    raw.extend(row[..w * 2].chunks_exact(2).map(|b| {
                        if little { u16::from_le_bytes([b[0], b[1]]) } else { u16::from_be_bytes([b[0], b[1]]) }
                    }));
                }
                let raw = image_io::Depth16::from_raw(size.0, size.1, raw).ok_or_else(|| short("depth image"))?;
                DepthImage::from_raw(&raw, 1000.0, None)
            }
            "32FC1" => {
                if step < w * 4 || d.data.len() < step * h {
                    return Err(short("depth image"));
                }
                let mut m = Vec::with_capacity(w * h);
                for row in d.data.chunks_exact(step).take(h) {
                    m.extend(row[..w * 4].chunks_exact(4).map(|b| {
                        let b = [b[0], b[1], b[2], b[3]];
                        let v = if little { f32::from_le_bytes(b) } else { f32::from_be_bytes(b) };
                        if v.is_finite() && v > 0.0 { v } else { 0.0 }
                    }));
                }
                DepthImage::from_vec(size.0, size.1, m).ok_or_else(|| short("depth image"))?
            }
            other => return Err(invalid(&self.path, format!("depth image encoding {other:?} is not supported"))),
        };
        Ok((rgb, depth))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_documented_topic_map_is_the_default_and_unknown_keys_are_refused() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/ros2-topics.toml");
        let map: TopicMap = crate::config::load(&path).unwrap();
        assert_eq!(map, TopicMap::default());
        let e = crate::config::parse::<TopicMap>("colour = \"/x\"\n", Path::new("t.toml")).unwrap_err();
        assert!(e.to_string().contains("colour"), "{e}");
        let e = crate::config::parse::<TopicMap>("depth = \"depth\"\n", Path::new("t.toml")).unwrap_err();
        assert!(e.to_string().contains("depth") && e.to_string().contains("not a ROS topic"), "{e}");
    }
}
