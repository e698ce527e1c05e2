//! RGB-D(+audio) datasets: the per-robot folder af-sim writes and af-agent replays, the 7-Scenes and TUM RGB-D
//! layouts, and fleets of robots.
//!
//! # The AcousticFusion layout (one folder per robot)
//! - `calibration.toml` ([`Calibration`]): intrinsics, depth scale, microphones, `T_cam_mic`, robot id.
//! - `rgb/NNNNNN.png` (8-bit RGB) and `depth/NNNNNN.png` (16-bit grey, raw = metres * `depth.scale`,
//!   0 = no measurement), listed in `rgb.txt` and `depth.txt`: `#` comments, then `timestamp path` per line,
//!   paths relative to the folder, timestamps strictly increasing.
//! - `groundtruth.txt` (optional): TUM trajectory of `T_world_cam`.
//! - `audio.wav` + `audio.txt` (optional, together): M-channel PCM, M = the calibration's microphone count,
//!   at the calibration's `microphones.sample_rate`; `audio.txt` holds the time of the first sample in seconds
//!   on the image clock. Without audio, SSL is off.
//! - `masks/NNNNNN.png` + `masks.txt` (optional ground truth): 8-bit grey, 255 = dynamic-object pixel,
//!   0 = static, listed as `timestamp path`.
//! - `sources.csv` (optional ground truth): header `time_s,source,azimuth_deg,distance_m,in_view`, one row
//!   per active sound source per frame; azimuth in the mic frame, counter-clockwise from +x, in (-180, 180].
//!
//! # Other layouts
//! - Microsoft 7-Scenes ([`seven_scenes`]): `frame-NNNNNN.{color.jpg,depth.png,pose.txt}`, 30 Hz.
//! - TUM RGB-D ([`tum_rgbd`]): `rgb.txt`, `depth.txt`, optional `groundtruth.txt`, depth 5000 per metre, no
//!   calibration file (intrinsics from [`TumOptions`]). A TUM folder with a `calibration.toml` added is read
//!   as our layout, which it then is.
//! - rosbag2 in MCAP storage ([`rosbag`]): a `.mcap` file or a bag folder with `metadata.yaml`; which topics
//!   carry colour, depth, camera info and ground truth is a [`TopicMap`] (`configs/ros2-topics.toml`).
//!
//! A fleet root holds `fleet.toml` ([`FleetConfig`]) and the robot folders it lists.
//!
//! # Reading
//! [`Dataset::open`] detects the layout ([`Layout`]), checks every file the lists name exists, associates
//! colour and depth by nearest timestamp (within [`OpenOptions::max_dt`], one-to-one; for TUM RGB-D exactly as
//! TUM's `associate.py`, [`tum_rgbd::associate`]), and attaches ground-truth poses. [`Dataset::notes`] says
//! what the user should know about how a folder was read (a guessed camera, skipped frames). Images are decoded on demand by [`Dataset::frame`], which checks their type and size.
//!
//! Depth is handed out in metres as `f32` ([`DepthImage`]), with 0.0 for "no measurement": every consumer
//! wants metres, and 0 (rather than NaN) keeps comparisons and sorting well-defined while still failing any
//! `d > min` test. The calibration's `depth.min`/`depth.max` are not applied here; that is the consumer's
//! sensor model.
//!
//! # Writing
//! [`DatasetWriter`] writes the same layout, so the format lives in this module only.

mod image_io;
pub mod rosbag;
pub mod seven_scenes;
mod text;
pub mod tum_rgbd;
mod writer;

use std::ops::Range;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use image::{GrayImage, RgbImage};
use nalgebra::Isometry3;

use crate::config::{self, Calibration, ConfigError, FleetConfig, FleetRobot};
use crate::tum::{self, Trajectory, TumError};

pub use rosbag::TopicMap;
pub use tum_rgbd::{TumCamera, TumOptions};
pub use writer::{DatasetWriter, write_fleet_config};

/// Default maximum time difference (s) between associated colour, depth, mask and ground-truth stamps, as the
/// TUM RGB-D tools use.
pub const DEFAULT_MAX_DT: f64 = 0.02;

pub const CALIBRATION_FILE: &str = "calibration.toml";
pub const RGB_LIST: &str = "rgb.txt";
pub const DEPTH_LIST: &str = "depth.txt";
pub const GROUND_TRUTH_FILE: &str = "groundtruth.txt";
pub const AUDIO_FILE: &str = "audio.wav";
pub const AUDIO_START_FILE: &str = "audio.txt";
pub const MASK_LIST: &str = "masks.txt";
pub const SOURCES_FILE: &str = "sources.csv";
pub const FLEET_FILE: &str = "fleet.toml";

/// Errors from reading or writing datasets. Every variant names the file, and the line where there is one.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Trajectory(#[from] TumError),
    /// A malformed line of a text file (image lists, `audio.txt`, `sources.csv`, 7-Scenes matrices).
    #[error("{}:{line}: {reason}", path.display())]
    Line { path: PathBuf, line: usize, reason: String },
    #[error("{}: missing ({reason})", path.display())]
    MissingFile { path: PathBuf, reason: String },
    /// An image that cannot be decoded or has the wrong type or size.
    #[error("{}: {reason}", path.display())]
    Image { path: PathBuf, reason: String },
    /// A file that parses but contradicts the rest of the dataset (e.g. audio channels vs. calibration).
    #[error("{}: {reason}", path.display())]
    Invalid { path: PathBuf, reason: String },
    /// The folder is not a dataset, or the open options do not fit it (frame range, robot id, max_dt).
    #[error("{}: {reason}", dir.display())]
    Layout { dir: PathBuf, reason: String },
    #[error("frame {index} out of range: the dataset has {len} frames")]
    FrameIndex { index: usize, len: usize },
}

/// Which folder layout a dataset uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// The layout described in the module docs (what af-sim writes).
    AcousticFusion,
    /// Microsoft 7-Scenes: `frame-NNNNNN.{color.jpg,depth.png,pose.txt}` and `camera-intrinsics.txt`.
    SevenScenes,
    /// TUM RGB-D: `rgb.txt` and `depth.txt` without `calibration.toml`.
    TumRgbd,
    /// A rosbag2 recording in MCAP storage: a `.mcap` file or a bag folder with `metadata.yaml`.
    Rosbag2,
}

impl Layout {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::AcousticFusion => "AcousticFusion",
            Self::SevenScenes => "7-Scenes",
            Self::TumRgbd => "TUM RGB-D",
            Self::Rosbag2 => "rosbag2",
        }
    }
}

/// A contiguous selection of frames, as indices into the dataset's full associated frame sequence. Parsed
/// from `A-B` (inclusive, "frames 0-499") or `A-` (from A to the end).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameRange {
    pub start: usize,
    /// Exclusive end; `None` runs to the last frame.
    pub end: Option<usize>,
}

impl FrameRange {
    /// The half-open range `start..end`.
    pub fn new(range: Range<usize>) -> Self {
        Self { start: range.start, end: Some(range.end) }
    }

    fn resolve(&self, len: usize) -> Result<Range<usize>, String> {
        let end = self.end.unwrap_or(len);
        if end > len {
            return Err(format!("frame range ends at {end} but the sequence has {len} frames"));
        }
        if self.start >= end {
            return Err(format!("frame range {}..{end} is empty", self.start));
        }
        Ok(self.start..end)
    }
}

impl FromStr for FrameRange {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("bad frame range {s:?} (expected A-B, inclusive, or A-)");
        let (a, b) = s.trim().split_once('-').ok_or_else(bad)?;
        let start: usize = a.trim().parse().map_err(|_| bad())?;
        let end = match b.trim() {
            "" => None,
            b => {
                let last: usize = b.parse().map_err(|_| bad())?;
                if last < start {
                    return Err(bad());
                }
                Some(last + 1)
            }
        };
        Ok(Self { start, end })
    }
}

/// How to open a dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct OpenOptions {
    /// Maximum |t_a - t_b| in seconds when associating colour with depth, and frames with masks and
    /// ground truth.
    pub max_dt: f64,
    /// Keep only these frames (e.g. to split one sequence into two pseudo-robots).
    pub frames: Option<FrameRange>,
    /// Replaces the calibration's robot id (pseudo-robots cut from one sequence need distinct ids).
    pub robot_id: Option<String>,
    /// Where a TUM RGB-D folder's intrinsics come from; must be empty for the other layouts, which carry
    /// their own.
    pub tum: TumOptions,
    /// Which topics of a rosbag2 recording carry what (`configs/ros2-topics.toml`); `None`: the defaults, the
    /// Azure Kinect ROS driver's topics.
    pub topics: Option<PathBuf>,
}

impl Default for OpenOptions {
    fn default() -> Self {
        Self { max_dt: DEFAULT_MAX_DT, frames: None, robot_id: None, tum: TumOptions::default(), topics: None }
    }
}

/// What is known about a frame without decoding its images.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameInfo {
    /// Position in the full associated sequence (not in the selected range), so pseudo-robots cut from one
    /// sequence keep the sequence's numbering.
    pub index: usize,
    /// Colour image time in seconds; the frame's time.
    pub stamp: f64,
    /// Time of the associated depth image.
    pub depth_stamp: f64,
    pub rgb_path: PathBuf,
    pub depth_path: PathBuf,
    /// Ground-truth dynamic-object mask associated with this frame, if the dataset has masks.
    pub mask_path: Option<PathBuf>,
    /// Ground-truth camera pose at `stamp`, if known.
    pub t_world_cam: Option<Isometry3<f64>>,
}

/// A depth image in metres, row-major; 0.0 marks pixels without a measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl DepthImage {
    /// An image without any measurement.
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, data: vec![0.0; width as usize * height as usize] }
    }

    /// Wraps row-major metres; `None` if the length is not `width * height`.
    pub fn from_vec(width: u32, height: u32, data: Vec<f32>) -> Option<Self> {
        (data.len() == width as usize * height as usize).then_some(Self { width, height, data })
    }

    /// Depth at column `x`, row `y` (panics outside the image, like slice indexing).
    pub fn get(&self, x: u32, y: u32) -> f32 {
        self.data[y as usize * self.width as usize + x as usize]
    }

    pub fn set(&mut self, x: u32, y: u32, metres: f32) {
        let w = self.width as usize;
        self.data[y as usize * w + x as usize] = metres;
    }

    /// Number of pixels with a measurement.
    pub fn valid_count(&self) -> usize {
        self.data.iter().filter(|&&d| d > 0.0).count()
    }

    /// Converts raw sensor units: `raw / scale`, with 0 and `invalid` (7-Scenes' 65535) mapped to 0.0.
    pub(crate) fn from_raw(raw: &image_io::Depth16, scale: f64, invalid: Option<u16>) -> Self {
        let inv = 1.0 / scale;
        let data = raw
            .as_raw()
            .iter()
            .map(|&r| if r == 0 || Some(r) == invalid { 0.0 } else { (r as f64 * inv) as f32 })
            .collect();
        Self { width: raw.width(), height: raw.height(), data }
    }

    /// Quantises to raw units, `round(metres * scale)`. Values without a representation (non-finite, not
    /// positive, rounding to 0 or beyond 65535) become 0, as a real sensor reports no measurement.
    pub(crate) fn to_raw(&self, scale: f64) -> image_io::Depth16 {
        let raw = self
            .data
            .iter()
            .map(|&m| {
                let r = (m as f64 * scale).round();
                if r.is_finite() && r >= 1.0 && r <= u16::MAX as f64 { r as u16 } else { 0 }
            })
            .collect();
        // Lengths match by construction of DepthImage.
        image_io::Depth16::from_raw(self.width, self.height, raw).unwrap_or_else(|| image_io::Depth16::new(0, 0))
    }
}

/// One decoded RGB-D frame.
#[derive(Debug, Clone)]
pub struct RgbdFrame {
    /// Position in the full sequence (see [`FrameInfo::index`]).
    pub index: usize,
    pub stamp: f64,
    pub depth_stamp: f64,
    pub rgb: RgbImage,
    pub depth: DepthImage,
    pub t_world_cam: Option<Isometry3<f64>>,
}

/// The dataset's audio recording (header only; SSL reads the samples).
#[derive(Debug, Clone, PartialEq)]
pub struct AudioTrack {
    pub path: PathBuf,
    /// Time of the first sample in seconds on the image clock.
    pub start: f64,
    pub channels: u16,
    pub sample_rate: u32,
    pub bits_per_sample: u16,
    /// IEEE float samples (else integer PCM).
    pub float: bool,
    /// Samples per channel.
    pub frames: u32,
}

impl AudioTrack {
    pub fn duration(&self) -> f64 {
        self.frames as f64 / self.sample_rate as f64
    }

    /// Time just after the last sample.
    pub fn end(&self) -> f64 {
        self.start + self.duration()
    }
}

/// One row of `sources.csv`: an active sound source seen from the robot at `time`.
#[derive(Debug, Clone, PartialEq)]
pub struct SourceRow {
    pub time: f64,
    pub source: String,
    /// Azimuth in the mic frame, counter-clockwise from +x, degrees in (-180, 180].
    pub azimuth_deg: f64,
    pub distance_m: f64,
    /// Whether the source is inside the camera's field of view.
    pub in_view: bool,
}

/// An opened robot dataset.
#[derive(Debug, Clone)]
pub struct Dataset {
    dir: PathBuf,
    layout: Layout,
    calibration: Calibration,
    /// Selected frames, in time order.
    frames: Vec<FrameInfo>,
    sequence_len: usize,
    /// A raw depth value that means "no measurement" besides 0.
    depth_invalid: Option<u16>,
    audio: Option<AudioTrack>,
    sources: Option<Vec<SourceRow>>,
    /// What the user should know about how the dataset was read (e.g. a guessed camera).
    notes: Vec<String>,
    /// The recording, for a rosbag2 dataset (its frames are messages, not files).
    bag: Option<std::sync::Arc<rosbag::Bag>>,
}

impl Dataset {
    /// Opens the dataset in `dir` with default options.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DatasetError> {
        Self::open_with(dir, &OpenOptions::default())
    }

    pub fn open_with(dir: impl AsRef<Path>, options: &OpenOptions) -> Result<Self, DatasetError> {
        let dir = dir.as_ref();
        if !(options.max_dt.is_finite() && options.max_dt >= 0.0) {
            return Err(DatasetError::Layout {
                dir: dir.to_path_buf(),
                reason: format!("bad max_dt {}", options.max_dt),
            });
        }
        let layout = Self::detect(dir)?;
        if layout != Layout::TumRgbd && !options.tum.is_empty() {
            return Err(DatasetError::Layout {
                dir: dir.to_path_buf(),
                reason: format!(
                    "--calibration and --camera apply to TUM RGB-D folders only; this is a {} folder, which \
                     carries its own calibration",
                    layout.as_str()
                ),
            });
        }
        if layout != Layout::Rosbag2 && options.topics.is_some() {
            return Err(DatasetError::Layout {
                dir: dir.to_path_buf(),
                reason: format!("--topics applies to rosbag2 recordings only; this is a {} folder", layout.as_str()),
            });
        }
        let mut ds = match layout {
            Layout::AcousticFusion => Self::open_native(dir, options.max_dt)?,
            Layout::SevenScenes => {
                let o = seven_scenes::open(dir)?;
                Self {
                    dir: dir.to_path_buf(),
                    layout: Layout::SevenScenes,
                    calibration: o.calibration,
                    sequence_len: o.frames.len(),
                    frames: o.frames,
                    depth_invalid: Some(u16::MAX),
                    audio: None,
                    sources: None,
                    notes: Vec::new(),
                    bag: None,
                }
            }
            Layout::TumRgbd => {
                let o = tum_rgbd::open(dir, options.max_dt, &options.tum)?;
                Self {
                    dir: dir.to_path_buf(),
                    layout: Layout::TumRgbd,
                    calibration: o.calibration,
                    sequence_len: o.frames.len(),
                    frames: o.frames,
                    depth_invalid: None,
                    audio: None,
                    sources: None,
                    notes: o.notes,
                    bag: None,
                }
            }
            Layout::Rosbag2 => {
                let topics: TopicMap = match &options.topics {
                    Some(p) => config::load(p)?,
                    None => TopicMap::default(),
                };
                let o = rosbag::open(dir, options.max_dt, &topics)?;
                Self {
                    dir: dir.to_path_buf(),
                    layout: Layout::Rosbag2,
                    calibration: o.calibration,
                    sequence_len: o.frames.len(),
                    frames: o.frames,
                    depth_invalid: None,
                    audio: None,
                    sources: None,
                    notes: o.notes,
                    bag: Some(std::sync::Arc::new(o.bag)),
                }
            }
        };
        if let Some(range) = &options.frames {
            let r = range
                .resolve(ds.sequence_len)
                .map_err(|reason| DatasetError::Layout { dir: dir.to_path_buf(), reason })?;
            ds.frames = ds.frames.drain(r).collect();
        }
        if let Some(id) = &options.robot_id {
            if !config::is_valid_id(id) {
                return Err(DatasetError::Layout { dir: dir.to_path_buf(), reason: format!("bad robot id {id:?}") });
            }
            ds.calibration.robot.id = id.clone();
        }
        Ok(ds)
    }

    /// Which layout `dir` holds, or an error saying what was looked for.
    pub fn detect(dir: &Path) -> Result<Layout, DatasetError> {
        if rosbag::detect(dir) {
            return Ok(Layout::Rosbag2);
        }
        if !dir.is_dir() {
            return Err(DatasetError::Layout { dir: dir.to_path_buf(), reason: "not a directory".into() });
        }
        if dir.join(CALIBRATION_FILE).is_file() {
            return Ok(Layout::AcousticFusion);
        }
        if seven_scenes::detect(dir) {
            return Ok(Layout::SevenScenes);
        }
        if tum_rgbd::detect(dir) {
            return Ok(Layout::TumRgbd);
        }
        let hint = if dir.join(RGB_LIST).is_file() {
            format!(
                "{RGB_LIST} found but no {DEPTH_LIST} (TUM RGB-D layout) and no {CALIBRATION_FILE} (AcousticFusion \
                 layout)"
            )
        } else {
            format!(
                "not a dataset: no {CALIBRATION_FILE} (AcousticFusion layout), no {} with \
                 frame-NNNNNN.color.jpg (7-Scenes layout) and no {RGB_LIST} + {DEPTH_LIST} (TUM RGB-D layout)",
                seven_scenes::INTRINSICS
            )
        };
        Err(DatasetError::Layout { dir: dir.to_path_buf(), reason: hint })
    }

    fn open_native(dir: &Path, max_dt: f64) -> Result<Self, DatasetError> {
        let calibration: Calibration = config::load(dir.join(CALIBRATION_FILE))?;
        let rgb = text::read_list(dir, RGB_LIST)?;
        let depth = text::read_list(dir, DEPTH_LIST)?;
        if rgb.is_empty() {
            return Err(DatasetError::Invalid { path: dir.join(RGB_LIST), reason: "lists no images".into() });
        }
        let stamps = |l: &[text::ListEntry]| l.iter().map(|e| e.stamp).collect::<Vec<_>>();
        let pairs = associate_unique(&stamps(&rgb), &stamps(&depth), max_dt);
        if pairs.is_empty() {
            return Err(DatasetError::Invalid {
                path: dir.join(DEPTH_LIST),
                reason: format!("no depth image within {max_dt} s of any colour image in {RGB_LIST}"),
            });
        }
        let gt = read_ground_truth(dir)?;
        let mut frames = paired_frames(dir, &rgb, &depth, &pairs, gt.as_ref(), max_dt);
        if dir.join(MASK_LIST).is_file() {
            let masks = text::read_list(dir, MASK_LIST)?;
            for (f, m) in associate_unique(&stamps_of(&frames), &stamps(&masks), max_dt) {
                frames[f].mask_path = Some(dir.join(&masks[m].rel));
            }
        }
        let audio = read_audio(dir, &calibration)?;
        let sources_path = dir.join(SOURCES_FILE);
        let sources = if sources_path.is_file() {
            Some(text::parse_sources(&text::read_text(&sources_path)?, &sources_path)?)
        } else {
            None
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            layout: Layout::AcousticFusion,
            calibration,
            sequence_len: frames.len(),
            frames,
            depth_invalid: None,
            audio,
            sources,
            notes: Vec::new(),
            bag: None,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// How the dataset was read, for the user: the TUM camera and where its intrinsics came from, frames
    /// without a depth image or ground truth. Empty for our own layout and 7-Scenes.
    pub fn notes(&self) -> &[String] {
        &self.notes
    }

    /// The calibration (read, or synthesised for 7-Scenes and TUM RGB-D), with the robot id override applied.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    pub fn robot_id(&self) -> &str {
        &self.calibration.robot.id
    }

    /// Number of selected frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Frames of the whole associated sequence, before any range selection.
    pub fn sequence_len(&self) -> usize {
        self.sequence_len
    }

    /// The selected frames' metadata, in time order.
    pub fn frames(&self) -> &[FrameInfo] {
        &self.frames
    }

    pub fn frame_info(&self, i: usize) -> Result<&FrameInfo, DatasetError> {
        self.frames.get(i).ok_or(DatasetError::FrameIndex { index: i, len: self.frames.len() })
    }

    /// Decodes selected frame `i` (0-based within the selection), checking image types and sizes.
    pub fn frame(&self, i: usize) -> Result<RgbdFrame, DatasetError> {
        let info = self.frame_info(i)?;
        let size = (self.calibration.camera.width, self.calibration.camera.height);
        if let Some(bag) = &self.bag {
            let (rgb, depth) = bag.frame(info.index, size)?;
            return Ok(RgbdFrame {
                index: info.index,
                stamp: info.stamp,
                depth_stamp: info.depth_stamp,
                rgb,
                depth,
                t_world_cam: info.t_world_cam,
            });
        }
        let rgb = image_io::load_rgb(&info.rgb_path, size)?;
        let raw = image_io::load_depth_raw(&info.depth_path, size)?;
        Ok(RgbdFrame {
            index: info.index,
            stamp: info.stamp,
            depth_stamp: info.depth_stamp,
            rgb,
            depth: DepthImage::from_raw(&raw, self.calibration.depth.scale, self.depth_invalid),
            t_world_cam: info.t_world_cam,
        })
    }

    /// Ground-truth mask of selected frame `i` (255 = dynamic object), if the dataset has one for it.
    pub fn mask(&self, i: usize) -> Result<Option<GrayImage>, DatasetError> {
        let size = (self.calibration.camera.width, self.calibration.camera.height);
        match &self.frame_info(i)?.mask_path {
            Some(p) => image_io::load_mask(p, size).map(Some),
            None => Ok(None),
        }
    }

    /// Whether any selected frame has a ground-truth pose.
    pub fn has_ground_truth(&self) -> bool {
        self.frames.iter().any(|f| f.t_world_cam.is_some())
    }

    /// Ground-truth poses at the selected frames' stamps (frames without one are left out).
    pub fn ground_truth(&self) -> Trajectory {
        let mut t = Trajectory::new();
        for f in &self.frames {
            if let Some(p) = f.t_world_cam {
                // Frame stamps are strictly increasing and poses finite, so push cannot fail.
                let _ = t.push(f.stamp, p);
            }
        }
        t
    }

    /// The audio recording, if any (its channel count and rate were checked against the calibration).
    pub fn audio(&self) -> Option<&AudioTrack> {
        self.audio.as_ref()
    }

    /// All rows of `sources.csv`, if the dataset has it (for the whole sequence, not only the selection).
    pub fn sources(&self) -> Option<&[SourceRow]> {
        self.sources.as_deref()
    }

    /// Rows of `sources.csv` at the row time nearest `t`, if within `max_dt`; empty when no source was active.
    pub fn sources_at(&self, t: f64, max_dt: f64) -> &[SourceRow] {
        let Some(rows) = self.sources.as_deref() else {
            return &[];
        };
        let k = rows.partition_point(|r| r.time < t);
        let nearest = [k.checked_sub(1), (k < rows.len()).then_some(k)]
            .into_iter()
            .flatten()
            .map(|i| rows[i].time)
            .filter(|&rt| (rt - t).abs() <= max_dt)
            .min_by(|a, b| (a - t).abs().total_cmp(&(b - t).abs()));
        match nearest {
            Some(rt) => {
                let lo = rows.partition_point(|r| r.time < rt);
                let hi = rows.partition_point(|r| r.time <= rt);
                &rows[lo..hi]
            }
            None => &[],
        }
    }
}

fn stamps_of(frames: &[FrameInfo]) -> Vec<f64> {
    frames.iter().map(|f| f.stamp).collect()
}

/// Nearest-stamp association within `max_dt` (the shared rule of [`tum::matching_time_indices`]), made
/// one-to-one: when two stamps of `a` pick the same stamp of `b`, only the closer keeps it (earlier on a tie),
/// as TUM's `associate.py` does, so a replay never shows one depth image twice. Pairs in the order of `a`.
fn associate_unique(a: &[f64], b: &[f64], max_dt: f64) -> Vec<(usize, usize)> {
    let pairs = tum::matching_time_indices(a, b, max_dt, 0.0);
    // `b` is strictly increasing and `a` too, so pairs sharing a `j` are adjacent.
    let mut out: Vec<(usize, usize)> = Vec::with_capacity(pairs.len());
    for (i, j) in pairs {
        if let Some(last) = out.last_mut()
            && last.1 == j
        {
            if (a[i] - b[j]).abs() < (a[last.0] - b[j]).abs() {
                *last = (i, j);
            }
            continue;
        }
        out.push((i, j));
    }
    out
}

/// Ground-truth pose at `t`: interpolated between the bracketing samples when they are at most `2 * max_dt`
/// apart (a 100 Hz mocap stream), else the nearest sample within `max_dt`, else none (a gap in the
/// ground truth).
/// `groundtruth.txt` of a list-based layout (ours, TUM RGB-D), if the folder has one.
fn read_ground_truth(dir: &Path) -> Result<Option<Trajectory>, DatasetError> {
    let path = dir.join(GROUND_TRUTH_FILE);
    Ok(if path.is_file() { Some(tum::read_tum(&path)?) } else { None })
}

/// The frames of associated colour/depth list entries `(rgb index, depth index)`, posed from the ground truth
/// at the colour stamps where it has a pose within `max_dt`.
fn paired_frames(
    dir: &Path,
    rgb: &[text::ListEntry],
    depth: &[text::ListEntry],
    pairs: &[(usize, usize)],
    gt: Option<&Trajectory>,
    max_dt: f64,
) -> Vec<FrameInfo> {
    pairs
        .iter()
        .enumerate()
        .map(|(index, &(i, j))| FrameInfo {
            index,
            stamp: rgb[i].stamp,
            depth_stamp: depth[j].stamp,
            rgb_path: dir.join(&rgb[i].rel),
            depth_path: dir.join(&depth[j].rel),
            mask_path: None,
            t_world_cam: gt.and_then(|g| pose_at(g, rgb[i].stamp, max_dt)),
        })
        .collect()
}

fn pose_at(gt: &Trajectory, t: f64, max_dt: f64) -> Option<Isometry3<f64>> {
    let (s, p) = (gt.stamps(), gt.poses());
    let k = s.partition_point(|&x| x < t);
    if k < s.len() && s[k] == t {
        return Some(p[k]);
    }
    if k > 0 && k < s.len() && s[k] - s[k - 1] <= 2.0 * max_dt {
        let u = (t - s[k - 1]) / (s[k] - s[k - 1]);
        return Some(crate::se3::interpolate(&p[k - 1], &p[k], u));
    }
    [k.checked_sub(1), (k < s.len()).then_some(k)]
        .into_iter()
        .flatten()
        .filter(|&i| (s[i] - t).abs() <= max_dt)
        .min_by(|&a, &b| (s[a] - t).abs().total_cmp(&(s[b] - t).abs()))
        .map(|i| p[i])
}

/// Reads the WAV header and `audio.txt`, and checks both against the calibration.
fn read_audio(dir: &Path, calibration: &Calibration) -> Result<Option<AudioTrack>, DatasetError> {
    let wav = dir.join(AUDIO_FILE);
    let start_path = dir.join(AUDIO_START_FILE);
    match (wav.is_file(), start_path.is_file()) {
        (false, false) => return Ok(None),
        (true, false) => {
            return Err(DatasetError::MissingFile {
                path: start_path,
                reason: format!("{AUDIO_FILE} needs its start time"),
            });
        }
        (false, true) => {
            return Err(DatasetError::MissingFile { path: wav, reason: format!("{AUDIO_START_FILE} exists") });
        }
        (true, true) => {}
    }
    let invalid = |reason: String| DatasetError::Invalid { path: wav.clone(), reason };
    let Some(mics) = &calibration.microphones else {
        return Err(invalid(format!("audio present but {CALIBRATION_FILE} has no [microphones]")));
    };
    let start = text::parse_audio_start(&text::read_text(&start_path)?, &start_path)?;
    let reader = hound::WavReader::open(&wav).map_err(|e| invalid(format!("cannot read WAV header: {e}")))?;
    let spec = reader.spec();
    if spec.channels as usize != mics.positions.len() {
        return Err(invalid(format!(
            "{} channels, but {CALIBRATION_FILE} lists {} microphones",
            spec.channels,
            mics.positions.len()
        )));
    }
    if spec.sample_rate != mics.sample_rate {
        return Err(invalid(format!(
            "sample rate {} Hz, but {CALIBRATION_FILE} says microphones.sample_rate = {}",
            spec.sample_rate, mics.sample_rate
        )));
    }
    Ok(Some(AudioTrack {
        path: wav.clone(),
        start,
        channels: spec.channels,
        sample_rate: spec.sample_rate,
        bits_per_sample: spec.bits_per_sample,
        float: spec.sample_format == hound::SampleFormat::Float,
        frames: reader.duration(),
    }))
}

/// A robot of a fleet with its dataset.
#[derive(Debug, Clone)]
pub struct FleetMember {
    pub robot: FleetRobot,
    pub dataset: Dataset,
}

/// A fleet root: `fleet.toml` and the robots' datasets.
#[derive(Debug, Clone)]
pub struct Fleet {
    pub root: PathBuf,
    pub config: FleetConfig,
    pub robots: Vec<FleetMember>,
}

impl Fleet {
    /// Opens `path`, a fleet root folder or its `fleet.toml`, and every robot's dataset.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, DatasetError> {
        Self::open_with(path, DEFAULT_MAX_DT)
    }

    /// Like [`Fleet::open`] with association tolerance `max_dt` for every robot.
    ///
    /// The fleet file is the authority on who the robots are: a robot's `calibration.toml` must agree with
    /// it on id, type and footprint (a disagreement means the folder belongs to another robot). A 7-Scenes or
    /// TUM RGB-D folder has no robot identity of its own, so it takes the fleet's.
    pub fn open_with(path: impl AsRef<Path>, max_dt: f64) -> Result<Self, DatasetError> {
        let path = path.as_ref();
        let file = if path.is_dir() { path.join(FLEET_FILE) } else { path.to_path_buf() };
        let root = file.parent().map(Path::to_path_buf).unwrap_or_default();
        let config: FleetConfig = config::load(&file)?;
        let mut robots = Vec::with_capacity(config.robots.len());
        for (i, robot) in config.robots.iter().enumerate() {
            let Some(folder) = &robot.folder else {
                return Err(DatasetError::Invalid {
                    path: file.clone(),
                    reason: format!("robot[{i}] ({}) has no folder: replay needs its dataset", robot.id),
                });
            };
            let options = OpenOptions { max_dt, ..OpenOptions::default() };
            let mut dataset = Dataset::open_with(root.join(folder), &options)?;
            match dataset.layout {
                // Neither has a robot identity of its own (a TUM folder in a fleet uses its guessed camera).
                Layout::SevenScenes | Layout::TumRgbd | Layout::Rosbag2 => {
                    let r = &mut dataset.calibration.robot;
                    r.id = robot.id.clone();
                    r.kind = robot.kind.clone();
                    r.footprint = robot.footprint;
                }
                Layout::AcousticFusion => {
                    let r = &dataset.calibration.robot;
                    let mismatch = if r.id != robot.id {
                        Some(format!("robot.id = {:?}", r.id))
                    } else if r.kind != robot.kind {
                        Some(format!("robot.type = {:?}", r.kind))
                    } else if r.footprint != robot.footprint {
                        Some(format!("robot.footprint = {:?}", r.footprint))
                    } else {
                        None
                    };
                    if let Some(m) = mismatch {
                        return Err(DatasetError::Invalid {
                            path: dataset.dir.join(CALIBRATION_FILE),
                            reason: format!("{m} disagrees with robot[{i}] ({}) of {}", robot.id, file.display()),
                        });
                    }
                }
            }
            robots.push(FleetMember { robot: robot.clone(), dataset });
        }
        Ok(Self { root, config, robots })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn frame_ranges_parse_inclusive() {
        assert_eq!("0-499".parse::<FrameRange>().unwrap(), FrameRange::new(0..500));
        assert_eq!("250-".parse::<FrameRange>().unwrap(), FrameRange { start: 250, end: None });
        assert!("5-4".parse::<FrameRange>().is_err());
        assert!("x-4".parse::<FrameRange>().is_err());
        assert!("7".parse::<FrameRange>().is_err());
        assert_eq!(FrameRange { start: 250, end: None }.resolve(500).unwrap(), 250..500);
        assert!(FrameRange::new(0..501).resolve(500).is_err());
        assert!(FrameRange::new(500..500).resolve(500).is_err());
    }

    #[test]
    fn association_is_one_to_one_and_nearest() {
        // Colour at 30 Hz, depth at 15 Hz: odd colour frames are within 0.04 s of a depth image too, but each depth
        // image goes to its nearest colour frame only.
        let rgb: Vec<f64> = (0..6).map(|i| i as f64 / 30.0).collect();
        let depth: Vec<f64> = (0..3).map(|i| i as f64 / 15.0 + 0.001).collect();
        let p = associate_unique(&rgb, &depth, 0.04);
        assert_eq!(p, vec![(0, 0), (2, 1), (4, 2)]);
        // Beyond max_dt nothing matches.
        assert!(associate_unique(&[0.0], &[0.05], 0.02).is_empty());
    }

    #[test]
    fn ground_truth_is_interpolated_inside_dense_streams_only() {
        let pose = |x: f64| Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), UnitQuaternion::identity());
        let gt = Trajectory::from_parts(vec![0.0, 0.01, 0.5], vec![pose(0.0), pose(1.0), pose(5.0)]).unwrap();
        let at = |t| pose_at(&gt, t, 0.02).map(|p| p.translation.x);
        assert_eq!(at(0.01), Some(1.0));
        assert!((at(0.0025).unwrap() - 0.25).abs() < 1e-12);
        // In the gap: nearest within max_dt, else nothing.
        assert_eq!(at(0.025), Some(1.0));
        assert_eq!(at(0.2), None);
        assert_eq!(at(0.49), Some(5.0));
        assert_eq!(at(-0.03), None);
    }

    #[test]
    fn depth_quantisation_marks_unrepresentable_values_invalid() {
        let d = DepthImage::from_vec(5, 1, vec![1.2345, 0.0, -1.0, f32::NAN, 100.0]).unwrap();
        let raw = d.to_raw(1000.0);
        assert_eq!(raw.as_raw(), &vec![1235, 0, 0, 0, 0]);
        let back = DepthImage::from_raw(&raw, 1000.0, None);
        assert_eq!(back.data, vec![1.235, 0.0, 0.0, 0.0, 0.0]);
        let r65535 = image_io::Depth16::from_raw(2, 1, vec![65535, 500]).unwrap();
        assert_eq!(DepthImage::from_raw(&r65535, 1000.0, Some(u16::MAX)).data, vec![0.0, 0.5]);
    }
}
