//! Offline replay of one robot's dataset folder through the masked RGB-D odometry.
//!
//! Frames are decoded in time order on a second thread (decoding a JPEG/PNG pair costs as much as tracking
//! it) and handed over through a short queue. For each frame:
//! 1. SSL, when the mode uses it, is fed the audio up to the frame's timestamp (audio and images share a
//!    clock: `audio.txt` holds the time of the first sample); each of the newest peaks seeds a body in the
//!    depth image ([`super::segment`]: the connected surface standing off the floor and the background near
//!    the nearest depth in the peak's columns), or, where depth cannot say, masks the peak's columns where
//!    depth is missing; after each tracked frame the localiser is told how far the array turned
//!    (`masks.ssl_follows_odometry`);
//!    the motion check ([`super::motion`]), when the mode uses it, seeds bodies where something moved into
//!    the line of sight against the camera's ego-motion; bodies are followed from frame to frame
//!    and kept `masks.segment.hold_s` after their last cue;
//! 2. peers, when the mode uses them, are the other robots of the scenario's `fleet.toml` (the sibling
//!    folders), posed from their ground truth at the frame's time, and projected as boxes from this
//!    robot's own ground-truth camera pose: offline, ground truth stands in for the server's fleet state;
//! 3. `oracle` takes the simulator's dynamic-object masks instead: an upper bound to compare with;
//! 4. the union is dilated by the margin, the depth invalidated under it, and the odometry tracks the frame
//!    with no features extracted under the mask.
//!
//! The output trajectory has `T_odom_cam` for every frame (the last known pose while lost).

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::mpsc;
use std::time::Instant;

use af_common::config::{Calibration, Footprint};
use af_common::dataset::{Dataset, DatasetError, Fleet, FrameRange, OpenOptions, RgbdFrame, TumOptions};
use af_common::protocol::{Keyframe, KeyframeId};
use af_common::se3;
use af_common::tum::{Trajectory, TrajectoryError};
use af_ssl::{Localizer, Peak, SslConfig, SslError};
use af_vo::{FrameResult, KeyframeRecord, Pinhole, TrackState, Tracker, TrackerConfig, VoError};
use image::GrayImage;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

use super::azimuth::{Column, ObstaclePrior, azimuth_to_column, obstacle_depth, region_to_band};
use super::bodies::BodyMasks;
use super::export::KeyframeExporter;
use super::mask::Mask;
use super::motion::MotionConfig;
use super::peers::{PeerBox, far_depth, project_box};
use super::segment::SegmentConfig;

/// Which cues mask the images: any combination of `ssl` (bodies seeded by sound), `motion` (bodies seen moving
/// against the camera's ego-motion) and `peers` (the other robots' boxes), or `oracle` (the simulator's masks), or
/// `auto`: every cue the dataset and the run can give (SSL with audio and a microphone calibration, peers live
/// from the fleet state or offline from the fleet's ground truth, motion always).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MaskMode {
    pub ssl: bool,
    pub motion: bool,
    pub peers: bool,
    pub oracle: bool,
    /// Cues that cannot be had are left out instead of refused.
    pub auto: bool,
}

impl MaskMode {
    pub const NONE: Self = Self { ssl: false, motion: false, peers: false, oracle: false, auto: false };
    pub const AUTO: Self = Self { ssl: true, motion: true, peers: true, oracle: false, auto: true };
    pub const ORACLE: Self = Self { oracle: true, ..Self::NONE };

    pub fn uses_ssl(self) -> bool {
        self.ssl
    }

    pub fn uses_peers(self) -> bool {
        self.peers
    }

    pub fn is_none(self) -> bool {
        !(self.ssl || self.motion || self.peers || self.oracle)
    }

    /// The cues in use, `+`-joined (`none` without any).
    pub fn cues(self) -> String {
        let names: Vec<&str> =
            [(self.ssl, "ssl"), (self.motion, "motion"), (self.peers, "peers"), (self.oracle, "oracle")]
                .iter()
                .filter(|(on, _)| *on)
                .map(|(_, n)| *n)
                .collect();
        if names.is_empty() { "none".into() } else { names.join("+") }
    }
}

impl std::fmt::Display for MaskMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.auto { f.write_str("auto") } else { f.write_str(&self.cues()) }
    }
}

impl FromStr for MaskMode {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let bad =
            || format!("unknown mask mode {s:?} (expected auto, none, oracle, or ssl, motion, peers joined by +)");
        match s {
            "auto" => return Ok(Self::AUTO),
            "none" => return Ok(Self::NONE),
            "oracle" => return Ok(Self::ORACLE),
            _ => {}
        }
        let mut m = Self::NONE;
        for part in s.split('+') {
            match part {
                "ssl" => m.ssl = true,
                "motion" => m.motion = true,
                "peers" => m.peers = true,
                _ => return Err(bad()),
            }
        }
        Ok(m)
    }
}

/// Mask construction settings (the `[masks]` table of `configs/vo.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaskConfig {
    /// Dilation of the union of all regions, pixels.
    pub margin_px: usize,
    /// Width of the strip marked at the image border for a source outside the view, pixels (before dilation).
    pub border_px: i64,
    /// Nearest distance assumed for a sound source, metres: the band's depth is the frame's median depth,
    /// but not less than this.
    pub min_source_distance: f64,
    /// Horizontal half-width (metres) of the largest body expected behind an SSL peak: each peak's band is
    /// widened to cover such a body at the depth measured near the peak's column. 0 turns the widening off.
    pub obstacle_half_width: f64,
    /// Take the half-width from the scenario's `fleet.toml` next to the dataset when there is one: the
    /// largest footprint half-diagonal of the other robots (`obstacle_half_width` is then unused).
    pub obstacle_size_from_fleet: bool,
    /// Inside a peer box, mask only what is not measured [`PEER_GATE_SLACK`] beyond its farthest corner; false
    /// masks whole boxes.
    pub depth_gate: bool,
    /// Bodies in the depth image, seeded by SSL peaks and motion regions and followed over frames.
    pub segment: SegmentConfig,
    /// The vision-only check for silent movers.
    pub motion: MotionConfig,
    /// Turn the SSL weights with the array as the odometry measures the robot turning, so that they stay
    /// fixed to the room (af_ssl::Localizer::rotate_array); false leaves them in the array frame.
    pub ssl_follows_odometry: bool,
}

impl Default for MaskConfig {
    fn default() -> Self {
        Self {
            margin_px: 10,
            border_px: 4,
            min_source_distance: 1.0,
            obstacle_half_width: 0.75,
            obstacle_size_from_fleet: true,
            depth_gate: true,
            segment: SegmentConfig::default(),
            motion: MotionConfig::default(),
            ssl_follows_odometry: true,
        }
    }
}

/// The odometry configuration file (`configs/vo.toml`). SSL has its own file (`configs/ssl.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct VoConfig {
    pub tracker: TrackerConfig,
    pub masks: MaskConfig,
}

impl VoConfig {
    pub fn load(path: &Path) -> Result<Self, ReplayError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ReplayError::Config { path: path.into(), message: e.to_string() })?;
        let cfg: Self =
            toml::from_str(&text).map_err(|e| ReplayError::Config { path: path.into(), message: e.to_string() })?;
        cfg.tracker.validate().map_err(|e| ReplayError::Config { path: path.into(), message: e.to_string() })?;
        if !(cfg.masks.min_source_distance > 0.0) || cfg.masks.border_px < 1 {
            return Err(ReplayError::Config {
                path: path.into(),
                message: "masks.min_source_distance must be positive and masks.border_px at least 1".into(),
            });
        }
        let m = &cfg.masks;
        let (g, mo) = (&m.segment, &m.motion);
        for (key, value, unit) in [
            ("obstacle_half_width", m.obstacle_half_width, "metres"),
            ("segment.jump_abs", g.jump_abs, "metres"),
            ("segment.jump_rel", g.jump_rel, "metres per metre"),
            ("segment.max_height", g.max_height, "metres"),
            ("segment.reach", g.reach, "metres"),
            ("segment.attached_fraction", g.attached_fraction, "(a share)"),
            ("segment.hold_s", g.hold_s, "seconds"),
            ("segment.seed_depth_abs", g.seed_depth_abs, "metres"),
            ("segment.seed_depth_rel", g.seed_depth_rel, "metres per metre"),
            ("segment.follow_depth", g.follow_depth, "metres"),
            ("motion.baseline_s", mo.baseline_s, "seconds"),
            ("motion.tol_abs", mo.tol_abs, "metres"),
            ("motion.tol_rel", mo.tol_rel, "metres per metre"),
            ("motion.max_fraction", mo.max_fraction, "(a share)"),
        ] {
            if !(value >= 0.0 && value.is_finite()) {
                return Err(ReplayError::Config {
                    path: path.into(),
                    message: format!("masks.{key} must be a finite number of {unit}, at least 0"),
                });
            }
        }
        if g.step_px == 0 || g.step_px > 32 || mo.baseline_s == 0.0 {
            return Err(ReplayError::Config {
                path: path.into(),
                message: "masks.segment.step_px must be 1 to 32 pixels and masks.motion.baseline_s positive".into(),
            });
        }
        Ok(cfg)
    }
}

/// What to replay and how.
#[derive(Debug, Clone, Default)]
pub struct ReplayOptions {
    pub mode: MaskMode,
    pub config: VoConfig,
    /// SSL settings, used by the `ssl` modes.
    pub ssl: SslConfig,
    /// Only these frames of the sequence.
    pub frames: Option<FrameRange>,
    /// Intrinsics of a TUM RGB-D folder (`--calibration`, `--camera`).
    pub tum: TumOptions,
    /// Topic map of a rosbag2 recording (`--topics`; `None`: the Azure Kinect ROS driver's topics).
    pub topics: Option<PathBuf>,
    /// Peers come from [`ReplayHooks::peers`] (the live fleet state) instead of the sibling robots'
    /// ground truth.
    pub live_peers: bool,
    /// Score every frame's mask against the simulator's dynamic-object masks ([`MaskScore`]).
    pub score_masks: bool,
}

impl ReplayOptions {
    /// How [`replay_with`] opens the dataset.
    pub fn open_options(&self) -> OpenOptions {
        OpenOptions {
            frames: self.frames,
            tum: self.tum.clone(),
            topics: self.topics.clone(),
            ..OpenOptions::default()
        }
    }
}

/// What a replay reports to, and asks of, the agent around it. Offline (`af-agent vo`) nothing is needed;
/// the live agent (`af-agent run`) paces the frames, sends keyframes and poses over the fleet link and
/// takes its peers from the server's fleet state.
pub trait ReplayHooks {
    /// Called before each frame is processed; may block to pace the replay in real time.
    fn before_frame(&mut self, _stamp: f64) -> Result<(), ReplayError> {
        Ok(())
    }
    /// This camera's world pose and the peers' boxes at `stamp`, given the odometry's latest pose; `None`
    /// while the robot is not in the world frame. Only asked with [`ReplayOptions::live_peers`].
    fn peers(
        &mut self,
        _stamp: f64,
        _epoch: u32,
        _t_odom_cam: &Isometry3<f64>,
    ) -> Option<(Isometry3<f64>, Vec<PeerBox>)> {
        None
    }
    /// Every tracked (or lost) frame.
    fn frame(&mut self, _result: &FrameResult) -> Result<(), ReplayError> {
        Ok(())
    }
    /// Every new keyframe, numbered per epoch, as the fleet link carries it.
    fn keyframe(&mut self, _id: KeyframeId, _keyframe: &Keyframe) -> Result<(), ReplayError> {
        Ok(())
    }
}

/// Hooks that do nothing: the offline replay.
pub struct NoHooks;

impl ReplayHooks for NoHooks {}

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    #[error("odometry: {0}")]
    Vo(#[from] VoError),
    #[error("ssl: {0}")]
    Ssl(#[from] SslError),
    #[error("{}: {message}", path.display())]
    Config { path: PathBuf, message: String },
    /// The depth images do not look like metres after applying the calibration's depth scale.
    #[error("{}: {message}", path.display())]
    DepthScale { path: PathBuf, message: String },
    /// The mask mode needs something the dataset does not have.
    #[error("{}: {message}", dir.display())]
    Mode { dir: PathBuf, message: String },
    #[error("trajectory: {0}")]
    Trajectory(#[from] TrajectoryError),
    /// The agent around the replay failed (fleet link, keyframe log).
    #[error("{0}")]
    Hook(String),
}

/// Per-frame outcome.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameRecord {
    pub index: usize,
    pub stamp: f64,
    pub state: TrackState,
    pub epoch: u32,
    pub mask_fraction: f64,
    pub n_features: usize,
    pub n_inliers: usize,
    /// With [`ReplayOptions::score_masks`].
    pub mask_score: Option<MaskScore>,
}

/// How a frame's mask (after dilation, as the odometry used it) compares with the simulator's dynamic-object
/// mask of the frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskScore {
    /// Fraction of the image covered by dynamic bodies.
    pub dynamic: f64,
    /// Fraction of those pixels that were masked (1 when there are none).
    pub recall: f64,
    /// Fraction of the image masked where there is no dynamic body.
    pub excess: f64,
}

impl MaskScore {
    fn of(mask: &Mask, dynamic: &Mask) -> Self {
        let dynamic = dynamic.as_bytes();
        let (mut dyn_px, mut hit, mut extra) = (0usize, 0usize, 0usize);
        for (&m, &d) in mask.as_bytes().iter().zip(dynamic) {
            match (m != 0, d != 0) {
                (true, true) => hit += 1,
                (true, false) => extra += 1,
                _ => {}
            }
            dyn_px += (d != 0) as usize;
        }
        let n = dynamic.len().max(1) as f64;
        Self {
            dynamic: dyn_px as f64 / n,
            recall: if dyn_px == 0 { 1.0 } else { hit as f64 / dyn_px as f64 },
            excess: extra as f64 / n,
        }
    }
}

/// With the depth gate, a peer box's image keeps what is measured more than this beyond the box's farthest
/// corner (metres): the background seen past the body. The slack covers the peer's pose error (ground truth
/// offline; the fleet state's latest pose, some centimetres old, live).
pub const PEER_GATE_SLACK: f64 = 0.3;

/// Frames where dynamic bodies cover at least this fraction of the image count in [`ReplayResult::mask_scores`].
pub const SCORED_DYNAMIC_FRACTION: f64 = 0.05;

#[derive(Debug, Clone)]
pub struct ReplayResult {
    /// `T_odom_cam` of every frame.
    pub trajectory: Trajectory,
    pub keyframes: Vec<KeyframeRecord>,
    pub frames: Vec<FrameRecord>,
    /// The dataset's ground truth at the replayed frames (empty without one).
    pub ground_truth: Trajectory,
    /// Time spent in feature extraction and tracking (the odometry's own cost), seconds.
    pub track_seconds: f64,
    /// Time spent building masks (SSL included), seconds.
    pub mask_seconds: f64,
    pub wall_seconds: f64,
    /// Half-width of the SSL obstacle-size prior used, metres (0 when SSL is off or the prior is).
    pub obstacle_half_width: f64,
    /// The cues that were used (`auto` resolved to those the dataset and run could give).
    pub mode: MaskMode,
}

impl ReplayResult {
    /// Frames without a measured pose.
    pub fn lost(&self) -> usize {
        self.frames.iter().filter(|f| !f.state.is_tracked()).count()
    }

    /// Number of epochs (maps) used.
    pub fn epochs(&self) -> u32 {
        self.frames.last().map_or(0, |f| f.epoch + 1)
    }

    pub fn mask_mean(&self) -> f64 {
        if self.frames.is_empty() {
            0.0
        } else {
            self.frames.iter().map(|f| f.mask_fraction).sum::<f64>() / self.frames.len() as f64
        }
    }

    /// Tracking rate (feature extraction + tracking), frames per second.
    pub fn fps(&self) -> f64 {
        if self.track_seconds > 0.0 { self.frames.len() as f64 / self.track_seconds } else { 0.0 }
    }

    /// With [`ReplayOptions::score_masks`]: over the frames where dynamic bodies cover at least
    /// [`SCORED_DYNAMIC_FRACTION`] of the image, their number, the mean recall and the fraction of them with
    /// less than half of the bodies masked; and the mean excess over all frames.
    pub fn mask_scores(&self) -> Option<String> {
        let all: Vec<MaskScore> = self.frames.iter().filter_map(|f| f.mask_score).collect();
        if all.is_empty() {
            return None;
        }
        let seen: Vec<&MaskScore> = all.iter().filter(|s| s.dynamic >= SCORED_DYNAMIC_FRACTION).collect();
        let n = seen.len().max(1) as f64;
        Some(format!(
            "masks dynamic_frames={} recall={:.3} missed={:.3} excess={:.4}",
            seen.len(),
            seen.iter().map(|s| s.recall).sum::<f64>() / n,
            seen.iter().filter(|s| s.recall < 0.5).count() as f64 / n,
            all.iter().map(|s| s.excess).sum::<f64>() / all.len() as f64
        ))
    }

    /// `vo frames=N keyframes=K fps=F lost=L epochs=E mask_mean=M`.
    pub fn summary(&self) -> String {
        format!(
            "vo frames={} keyframes={} fps={:.1} lost={} epochs={} mask_mean={:.4}",
            self.frames.len(),
            self.keyframes.len(),
            self.fps(),
            self.lost(),
            self.epochs(),
            self.mask_mean()
        )
    }
}

/// Grey value of an RGB pixel (ITU-R BT.601 luma, as OpenCV's RGB2GRAY).
pub fn gray_from_rgb(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3).map(|p| ((77 * p[0] as u32 + 150 * p[1] as u32 + 29 * p[2] as u32 + 128) >> 8) as u8).collect()
}

/// Replays the dataset in `dir`.
pub fn replay(dir: &Path, opts: &ReplayOptions) -> Result<ReplayResult, ReplayError> {
    replay_with(dir, opts, &mut NoHooks)
}

/// Replays the dataset in `dir`, reporting to `hooks`.
pub fn replay_with(dir: &Path, opts: &ReplayOptions, hooks: &mut dyn ReplayHooks) -> Result<ReplayResult, ReplayError> {
    let dataset = Dataset::open_with(dir, &opts.open_options())?;
    replay_dataset(&dataset, opts, hooks)
}

/// Replays a dataset already opened (with [`ReplayOptions::open_options`], so that the frame selection is
/// `opts.frames`), reporting to `hooks`. The commands open it first to tell the user how it was read.
pub fn replay_dataset(
    dataset: &Dataset,
    opts: &ReplayOptions,
    hooks: &mut dyn ReplayHooks,
) -> Result<ReplayResult, ReplayError> {
    let dir = dataset.dir();
    // The cues actually used: `auto` leaves out those this dataset or run cannot give.
    let mut mode = opts.mode;
    let cfg = &opts.config;
    let cal = dataset.calibration().clone();
    let cam = Pinhole::from_intrinsics(&cal.camera);
    let mode_err = |message: String| ReplayError::Mode { dir: dir.to_path_buf(), message };

    let mut ssl = if mode.ssl {
        match SslStream::open(dataset, &cal, &opts.ssl) {
            Ok(s) => Some(s),
            Err(SslOpenError::Missing(_)) if mode.auto => {
                mode.ssl = false;
                None
            }
            Err(SslOpenError::Missing(m)) => return Err(mode_err(m)),
            Err(SslOpenError::Ssl(e)) => return Err(ReplayError::Ssl(e)),
        }
    } else {
        None
    };
    let obstacle = ObstaclePrior {
        half_width: if mode.ssl || mode.motion {
            obstacle_half_width(dir, dataset.robot_id(), &cfg.masks)?
        } else {
            0.0
        },
        t_base_cam: cal.robot.t_base_cam.to_isometry(),
        depth_min: cal.depth.min,
        depth_max: cal.depth.max,
    };
    let mut peers = Vec::new();
    if mode.peers && !opts.live_peers {
        let tracks = if dataset.has_ground_truth() {
            peer_tracks(dir, dataset)
        } else {
            Err(mode_err(
                "--mask peers needs groundtruth.txt: offline, the robot's own camera pose comes from it".into(),
            ))
        };
        match tracks {
            Ok(t) => peers = t,
            Err(_) if mode.auto => mode.peers = false,
            Err(e) => return Err(e),
        }
    }
    let mut bodies = (mode.ssl || mode.motion).then(|| {
        BodyMasks::new(
            cfg.masks.segment.clone(),
            cfg.masks.motion.clone(),
            mode.motion,
            obstacle.half_width,
            obstacle.t_base_cam,
            (cal.depth.min, cal.depth.max),
        )
    });
    if mode.oracle && dataset.frames().iter().all(|f| f.mask_path.is_none()) {
        return Err(mode_err("--mask oracle needs the simulator's masks (masks.txt and masks/)".into()));
    }
    if opts.score_masks && dataset.frames().iter().any(|f| f.mask_path.is_none()) {
        return Err(mode_err("scoring masks needs the simulator's mask of every frame (masks.txt and masks/)".into()));
    }

    let mut tracker = Tracker::new(cfg.tracker.clone(), cam, cal.depth.min, cal.depth.max)?;
    let mut trajectory = Trajectory::new();
    let mut records = Vec::with_capacity(dataset.len());
    let mut mask = Mask::new(cam.width, cam.height);
    let mut part = Mask::new(cam.width, cam.height);
    let (mut track_s, mut mask_s) = (0.0, 0.0);
    let wall = Instant::now();
    let want_oracle = mode.oracle || opts.score_masks;
    let mut exporter = KeyframeExporter::new();
    let mut last_pose = (0u32, Isometry3::identity());

    let outcome: Result<(), ReplayError> = std::thread::scope(|scope| {
        let (tx, rx) = mpsc::sync_channel::<Result<(RgbdFrame, Option<GrayImage>), DatasetError>>(4);
        let ds = dataset;
        scope.spawn(move || {
            for i in 0..ds.len() {
                let item =
                    ds.frame(i).and_then(|f| if want_oracle { ds.mask(i).map(|m| (f, m)) } else { Ok((f, None)) });
                let stop = item.is_err();
                if tx.send(item).is_err() || stop {
                    break;
                }
            }
        });
        for (i, item) in rx.iter().enumerate() {
            let (mut frame, oracle) = item?;
            let oracle = oracle
                .map(|m| {
                    Mask::from_bytes(cam.width, cam.height, m.as_raw()).ok_or_else(|| {
                        mode_err(format!("mask of frame {} is not {}x{}", frame.index, cam.width, cam.height))
                    })
                })
                .transpose()?;
            if i < 10 {
                check_depth_scale(&frame, &cal, &dataset.frames()[i].depth_path)?;
            }
            hooks.before_frame(frame.stamp)?;
            let t0 = Instant::now();
            let gray = gray_from_rgb(frame.rgb.as_raw());
            let use_mask = !mode.is_none();
            if let Some(b) = bodies.as_mut() {
                // Before the mask invalidates depth: the motion check keeps it as the frame's view.
                b.begin(&frame.depth.data, &cam, frame.stamp);
            }
            if use_mask {
                mask.clear();
                if let (Some(s), Some(bm)) = (ssl.as_mut(), bodies.as_mut()) {
                    let t_cam_mic = s.t_cam_mic;
                    let peaks = s.advance_to(frame.stamp)?;
                    if !peaks.is_empty() {
                        let depth = source_depth(&frame.depth.data, cfg.masks.min_source_distance);
                        for p in peaks {
                            let b = region_to_band(
                                p.left_deg,
                                p.azimuth_deg,
                                p.right_deg,
                                depth,
                                &cam,
                                &t_cam_mic,
                                cfg.masks.border_px,
                            );
                            if !matches!(azimuth_to_column(p.azimuth_deg, depth, &cam, &t_cam_mic), Column::Inside(_)) {
                                // Out of view: the border strip, as the paper marks it.
                                mask.fill_columns(b.u0, b.u1);
                                continue;
                            }
                            let found = obstacle_depth(&frame.depth.data, &cam, b, &obstacle)
                                .is_some_and(|near| bm.sound(b, near, frame.stamp));
                            if !found {
                                // Depth cannot say where the body is (none measured there, or the source is
                                // out of the sensor's range): the SSL region's band where depth is missing.
                                mask.fill_columns_nearer(b.u0, b.u1, &frame.depth, 0.0);
                            }
                        }
                    }
                }
                if let Some(bm) = bodies.as_ref() {
                    bm.paint(&mut mask);
                }
                // A peer's box seen from `own` (T_world_cam), depth-gated like the SSL bands.
                let mut add_peer = |own: &Isometry3<f64>, b: &PeerBox| {
                    if let Some(poly) = project_box(&cam, own, b) {
                        part.clear();
                        part.fill_convex_polygon(&poly);
                        if cfg.masks.depth_gate {
                            part.clear_beyond(&frame.depth, far_depth(own, b) + PEER_GATE_SLACK);
                        }
                        mask.union(&part);
                    }
                };
                if mode.uses_peers() && opts.live_peers {
                    if let Some((own, boxes)) = hooks.peers(frame.stamp, last_pose.0, &last_pose.1) {
                        boxes.iter().for_each(|b| add_peer(&own, b));
                    }
                }
                if !peers.is_empty() {
                    let own = frame.t_world_cam.ok_or_else(|| {
                        mode_err(format!("frame {} has no ground-truth pose for the peer masks", frame.index))
                    })?;
                    for p in &peers {
                        if let Some(t_world_cam) = pose_at(&p.ground_truth, frame.stamp, 0.1) {
                            add_peer(
                                &own,
                                &PeerBox { t_world_base: t_world_cam * p.t_base_cam.inverse(), footprint: p.footprint },
                            );
                        }
                    }
                }
                if let Some(om) = oracle.as_ref().filter(|_| mode.oracle) {
                    mask.union(om);
                }
                mask.dilate(cfg.masks.margin_px);
                mask.invalidate_depth(&mut frame.depth);
            }
            // Without a mask mode `mask` stays empty: it scores as nothing masked.
            let mask_score = oracle.as_ref().filter(|_| opts.score_masks).map(|om| MaskScore::of(&mask, om));
            let t1 = Instant::now();
            let r = tracker.track(frame.index, frame.stamp, &gray, &frame.depth, use_mask.then(|| mask.as_bytes()))?;
            let t2 = Instant::now();
            mask_s += (t1 - t0).as_secs_f64();
            track_s += (t2 - t1).as_secs_f64();
            trajectory.push(frame.stamp, r.t_odom_cam)?;
            if let Some(bm) = bodies.as_mut() {
                bm.measured(&cam, frame.stamp, r.epoch, r.t_odom_cam, r.state.is_tracked());
            }
            if let Some(s) = ssl.as_mut().filter(|_| cfg.masks.ssl_follows_odometry) {
                s.follow_odometry(&r);
            }
            last_pose = (r.epoch, r.t_odom_cam);
            hooks.frame(&r)?;
            if let Some(kf) = r.keyframe.and_then(|id| tracker.map().keyframe(id)) {
                let fraction = if use_mask { mask.fraction() } else { 0.0 };
                let (id, wire) = exporter.export(r.epoch, kf, &cal.camera, fraction);
                hooks.keyframe(id, &wire)?;
            }
            records.push(FrameRecord {
                index: frame.index,
                stamp: frame.stamp,
                state: r.state,
                epoch: r.epoch,
                mask_fraction: if use_mask { mask.fraction() } else { 0.0 },
                n_features: r.n_features,
                n_inliers: r.n_inliers,
                mask_score,
            });
        }
        Ok(())
    });
    outcome?;
    Ok(ReplayResult {
        trajectory,
        keyframes: tracker.keyframes().to_vec(),
        frames: records,
        ground_truth: dataset.ground_truth(),
        track_seconds: track_s,
        mask_seconds: mask_s,
        wall_seconds: wall.elapsed().as_secs_f64(),
        obstacle_half_width: obstacle.half_width,
        mode,
    })
}

/// Rejects depth that does not look like metres: most valid pixels must fall inside the sensor's range.
/// A wrong `depth.scale` (TUM's 5000 for millimetre data, or 1) puts nearly all of them outside.
fn check_depth_scale(frame: &RgbdFrame, cal: &Calibration, path: &Path) -> Result<(), ReplayError> {
    let d = &frame.depth.data;
    let valid: Vec<f32> = d.iter().step_by(7).copied().filter(|&z| z > 0.0).collect();
    if valid.len() * 10 < d.len() / 7 {
        return Ok(());
    }
    let (lo, hi) = (cal.depth.min as f32, cal.depth.max as f32);
    let inside = valid.iter().filter(|&&z| z >= lo && z <= hi).count();
    if inside * 2 >= valid.len() {
        return Ok(());
    }
    let mut v = valid;
    let mid = v.len() / 2;
    let median = *v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1;
    Err(ReplayError::DepthScale {
        path: path.to_path_buf(),
        message: format!(
            "depth looks wrongly scaled: with depth.scale = {} the median depth is {median:.3} m and only {:.0} % of \
             valid pixels lie within the sensor range [{lo}, {hi}] m; check depth.scale in calibration.toml \
             (1000 for millimetres, 5000 for TUM)",
            cal.depth.scale,
            100.0 * inside as f64 / v.len() as f64
        ),
    })
}

/// Depth used to place a sound source's image line: the frame's median valid depth, at least `min`.
fn source_depth(depth: &[f32], min: f64) -> f64 {
    let mut v: Vec<f32> = depth.iter().step_by(13).copied().filter(|&z| z > 0.0).collect();
    if v.is_empty() {
        return min.max(2.0);
    }
    let mid = v.len() / 2;
    let m = *v.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1 as f64;
    m.max(min)
}

/// Half-width of the obstacle-size prior: with `obstacle_size_from_fleet` and a `fleet.toml` in the
/// dataset's parent folder that lists this robot, the largest horizontal half-diagonal of the other robots'
/// footprints (the widest a peer can appear from any side); otherwise the configured value.
fn obstacle_half_width(dir: &Path, own_id: &str, masks: &MaskConfig) -> Result<f64, ReplayError> {
    if !masks.obstacle_size_from_fleet {
        return Ok(masks.obstacle_half_width);
    }
    let Some(file) = dir.canonicalize().ok().and_then(|d| d.parent().map(|p| p.join(af_common::dataset::FLEET_FILE)))
    else {
        return Ok(masks.obstacle_half_width);
    };
    if !file.is_file() {
        return Ok(masks.obstacle_half_width);
    }
    let fleet: af_common::config::FleetConfig = af_common::config::load(&file)
        .map_err(|e| ReplayError::Config { path: file.clone(), message: e.to_string() })?;
    if !fleet.robots.iter().any(|r| r.id == own_id) {
        return Ok(masks.obstacle_half_width);
    }
    let widest = fleet
        .robots
        .iter()
        .filter(|r| r.id != own_id)
        .map(|r| 0.5 * r.footprint.size[0].hypot(r.footprint.size[1]))
        .fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x))));
    Ok(widest.unwrap_or(masks.obstacle_half_width))
}

/// Pose of a trajectory at time `t`: interpolated between the bracketing samples if they are at most
/// `max_gap` seconds apart, else the nearest sample within `max_gap`.
fn pose_at(traj: &Trajectory, t: f64, max_gap: f64) -> Option<Isometry3<f64>> {
    let (s, p) = (traj.stamps(), traj.poses());
    let k = s.partition_point(|&x| x < t);
    if k < s.len() && s[k] == t {
        return Some(p[k]);
    }
    if k > 0 && k < s.len() && s[k] - s[k - 1] <= max_gap {
        return Some(se3::interpolate(&p[k - 1], &p[k], (t - s[k - 1]) / (s[k] - s[k - 1])));
    }
    [k.checked_sub(1), (k < s.len()).then_some(k)]
        .into_iter()
        .flatten()
        .filter(|&i| (s[i] - t).abs() <= max_gap)
        .min_by(|&a, &b| (s[a] - t).abs().total_cmp(&(s[b] - t).abs()))
        .map(|i| p[i])
}

/// Another robot of the fleet, as the peer masks need it.
struct PeerTrack {
    footprint: Footprint,
    t_base_cam: Isometry3<f64>,
    ground_truth: Trajectory,
}

/// The other robots listed in the `fleet.toml` of the dataset's parent folder.
fn peer_tracks(dir: &Path, own: &Dataset) -> Result<Vec<PeerTrack>, ReplayError> {
    let root =
        dir.canonicalize().ok().and_then(|d| d.parent().map(Path::to_path_buf)).ok_or_else(|| ReplayError::Mode {
            dir: dir.to_path_buf(),
            message: "--mask peers needs the scenario's fleet.toml in the parent folder".into(),
        })?;
    let fleet_file = root.join(af_common::dataset::FLEET_FILE);
    if !fleet_file.is_file() {
        return Err(ReplayError::Mode {
            dir: dir.to_path_buf(),
            message: format!("--mask peers needs {} (the robots of the scenario)", fleet_file.display()),
        });
    }
    let fleet = Fleet::open(&fleet_file)?;
    let own_id = own.robot_id();
    if !fleet.robots.iter().any(|m| m.robot.id == own_id) {
        return Err(ReplayError::Mode {
            dir: dir.to_path_buf(),
            message: format!("robot {own_id:?} is not listed in {}", fleet_file.display()),
        });
    }
    Ok(fleet
        .robots
        .iter()
        .filter(|m| m.robot.id != own_id)
        .map(|m| PeerTrack {
            footprint: m.robot.footprint,
            t_base_cam: m.dataset.calibration().robot.t_base_cam.to_isometry(),
            ground_truth: m.dataset.ground_truth(),
        })
        .collect())
}

enum SslOpenError {
    Missing(String),
    Ssl(SslError),
}

impl From<SslError> for SslOpenError {
    fn from(e: SslError) -> Self {
        Self::Ssl(e)
    }
}

/// Rotation (degrees, anticlockwise seen from above) about the microphone array's normal (its z axis) from pose
/// `a` to pose `b`, both `T_odom_mic`.
fn yaw_between_deg(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    let d = (a.rotation.inverse() * b.rotation).to_rotation_matrix();
    d[(1, 0)].atan2(d[(0, 0)]).to_degrees()
}

/// The robot's audio streamed through the localiser alongside the images.
struct SslStream {
    localizer: Localizer,
    audio: af_ssl::Audio,
    /// Next sample to feed.
    next: usize,
    start: f64,
    peaks: Vec<Peak>,
    t_cam_mic: Isometry3<f64>,
    /// Epoch and pose of the last frame the odometry measured, for the array's rotation since.
    last_measured: Option<(u32, Isometry3<f64>)>,
}

impl SslStream {
    fn open(dataset: &Dataset, cal: &Calibration, ssl_cfg: &SslConfig) -> Result<Self, SslOpenError> {
        let track = dataset.audio().ok_or_else(|| {
            SslOpenError::Missing(
                "--mask ssl needs audio.wav and audio.txt (this dataset has no audio: use --mask none)".into(),
            )
        })?;
        let mics = cal
            .microphones
            .as_ref()
            .ok_or_else(|| SslOpenError::Missing("--mask ssl needs [microphones] in calibration.toml".into()))?;
        let t_cam_mic = cal
            .t_cam_mic
            .as_ref()
            .ok_or_else(|| SslOpenError::Missing("--mask ssl needs T_cam_mic in calibration.toml".into()))?
            .to_isometry();
        let geometry = af_ssl::ArrayGeometry::new(mics.positions_in_channel_order())?;
        let audio = af_ssl::Audio::read_wav(&track.path)?.resampled(ssl_cfg.sample_rate_hz)?;
        let localizer = Localizer::new(geometry, ssl_cfg.clone())?.with_start_time(track.start);
        Ok(Self { localizer, audio, next: 0, start: track.start, peaks: Vec::new(), t_cam_mic, last_measured: None })
    }

    /// Tells the localiser how far the array turned (about its normal) between the last two frames the
    /// odometry measured in the same epoch, so that its weights stay fixed to the room while the robot turns.
    fn follow_odometry(&mut self, r: &FrameResult) {
        if !r.state.is_tracked() {
            return;
        }
        let t_odom_mic = r.t_odom_cam * self.t_cam_mic;
        if let Some((_, prev)) = self.last_measured.filter(|(e, _)| *e == r.epoch) {
            self.localizer.rotate_array(yaw_between_deg(&prev, &t_odom_mic));
        }
        self.last_measured = Some((r.epoch, t_odom_mic));
    }

    /// Feeds the audio up to time `t` and returns the newest peaks.
    fn advance_to(&mut self, t: f64) -> Result<&[Peak], SslError> {
        let fs = self.audio.sample_rate_hz as f64;
        let end = (((t - self.start) * fs).floor().max(0.0) as usize).min(self.audio.frames());
        if end > self.next {
            let slices: Vec<&[f64]> = self.audio.channels.iter().map(|c| &c[self.next..end]).collect();
            let peaks = &mut self.peaks;
            self.localizer.push_planar(&slices, |f| {
                peaks.clear();
                peaks.extend_from_slice(f.peaks());
            })?;
            self.next = end;
        }
        Ok(&self.peaks)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documented_config_equals_the_defaults() {
        let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/vo.toml"));
        assert_eq!(VoConfig::load(path).unwrap(), VoConfig::default());
        let bad = toml::from_str::<VoConfig>("[tracker]\nfast_treshold = 3\n");
        assert!(bad.unwrap_err().to_string().contains("fast_treshold"));
    }

    #[test]
    fn array_yaw_is_anticlockwise_about_its_normal() {
        use nalgebra::{Translation3, UnitQuaternion, Vector3};
        // The Kinect's T_cam_mic: mic x forward (cam z), mic y left (cam -x), mic z up (cam -y).
        let dev: af_common::config::DeviceConfig =
            af_common::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/azure_kinect.toml")).unwrap();
        let t_cam_mic = dev.t_cam_mic.to_isometry();
        let cam0 =
            Isometry3::from_parts(Translation3::new(1.0, 2.0, 0.5), UnitQuaternion::from_euler_angles(0.1, -0.4, 0.2));
        // Turning left (anticlockwise seen from above) is a rotation about the camera's -y axis.
        let left = UnitQuaternion::from_axis_angle(&-Vector3::y_axis(), 12f64.to_radians());
        let cam1 = Isometry3::from_parts(cam0.translation, cam0.rotation * left);
        let yaw = yaw_between_deg(&(cam0 * t_cam_mic), &(cam1 * t_cam_mic));
        assert!((yaw - 12.0).abs() < 0.5, "{yaw}");
        assert!((yaw_between_deg(&(cam1 * t_cam_mic), &(cam0 * t_cam_mic)) + yaw).abs() < 1e-9);
    }

    #[test]
    fn mask_modes_parse() {
        for text in ["auto", "none", "oracle", "ssl", "motion", "peers", "ssl+peers", "ssl+motion+peers"] {
            let m: MaskMode = text.parse().unwrap();
            assert_eq!(m.to_string(), text);
        }
        let m: MaskMode = "peers+ssl".parse().unwrap();
        assert!(m.uses_ssl() && m.uses_peers() && !m.motion && !m.oracle && !m.auto);
        assert_eq!(m.to_string(), "ssl+peers");
        let auto: MaskMode = "auto".parse().unwrap();
        assert!(auto.ssl && auto.motion && auto.peers && auto.auto && !auto.oracle);
        assert!(MaskMode::NONE.is_none() && !MaskMode::ORACLE.is_none());
        for bad in ["", "ssl+", "sound", "oracle+ssl", "auto+ssl"] {
            assert!(bad.parse::<MaskMode>().is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn poses_are_interpolated_between_close_samples_only() {
        use nalgebra::Translation3;
        let p = |x: f64| Isometry3::from_parts(Translation3::new(x, 0.0, 0.0), nalgebra::UnitQuaternion::identity());
        let t = Trajectory::from_parts(vec![0.0, 0.1, 1.0], vec![p(0.0), p(1.0), p(2.0)]).unwrap();
        assert!((pose_at(&t, 0.05, 0.1).unwrap().translation.x - 0.5).abs() < 1e-12);
        assert_eq!(pose_at(&t, 0.5, 0.1), None);
        assert_eq!(pose_at(&t, 0.95, 0.1).map(|q| q.translation.x), Some(2.0));
    }

    #[test]
    fn obstacle_size_comes_from_the_other_robots_of_the_fleet() {
        let root = std::env::temp_dir().join(format!("af-agent-obstacle-size-{}", std::process::id()));
        for r in ["big", "small", "alone"] {
            std::fs::create_dir_all(root.join(r)).unwrap();
        }
        let fleet = "name = \"f\"\n\
            [[robot]]\nid = \"big\"\ntype = \"manipulator\"\nfootprint = { size = [1.15, 0.95, 1.6] }\n\
            [[robot]]\nid = \"small\"\ntype = \"spark\"\nfootprint = { size = [0.5, 0.42, 0.5] }\n";
        std::fs::write(root.join("fleet.toml"), fleet).unwrap();
        let cfg = MaskConfig::default();
        // Each sees the other: half the diagonal, 0.5 hypot(0.5, 0.42) = 0.32650 and 0.5 hypot(1.15, 0.95) = 0.74582.
        let big = obstacle_half_width(&root.join("big"), "big", &cfg).unwrap();
        assert!((big - 0.326_497).abs() < 1e-5, "{big}");
        let small = obstacle_half_width(&root.join("small"), "small", &cfg).unwrap();
        assert!((small - 0.745_822).abs() < 1e-5, "{small}");
        // A robot the fleet does not list, or the fleet ignored: the configured value.
        assert_eq!(obstacle_half_width(&root.join("alone"), "alone", &cfg).unwrap(), cfg.obstacle_half_width);
        let own = MaskConfig { obstacle_size_from_fleet: false, obstacle_half_width: 0.4, ..cfg.clone() };
        assert_eq!(obstacle_half_width(&root.join("big"), "big", &own).unwrap(), 0.4);
        // A broken fleet file is an error, not a silent default.
        std::fs::write(root.join("fleet.toml"), "name = \"f\"\n[[robot]]\nid = \"big\"\n").unwrap();
        assert!(obstacle_half_width(&root.join("big"), "big", &cfg).is_err());
        std::fs::remove_dir_all(&root).unwrap();
    }

    #[test]
    fn grey_is_bt601_luma() {
        assert_eq!(gray_from_rgb(&[255, 255, 255, 0, 0, 0, 255, 0, 0, 0, 255, 0]), vec![255, 0, 77, 149]);
    }
}
