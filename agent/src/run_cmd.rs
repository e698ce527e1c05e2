//! `af-agent run`: the live agent on a recorded dataset. The robot's frames are replayed in time order (in
//! real time, or faster), tracked by the masked odometry, and its keyframes and poses go to the server over
//! the fleet link; the peer mask comes from the server's fleet state, so peers are masked even when silent.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use af_agent::fusion::hello_from_calibration;
use af_agent::fusion::peers::PeerBox;
use af_agent::fusion::replay::{MaskMode, ReplayError, ReplayHooks, ReplayOptions, replay_dataset};
use af_agent::link::Link;
use af_agent::link::stream::{LinkOverrides, load_agent_config};
use af_common::dataset::{FrameRange, TumOptions};
use af_common::protocol::{Keyframe, KeyframeId, Pose};
use af_common::tum;
use af_vo::FrameResult;
use anyhow::{Context, Result, bail};

use crate::vo_cmd::{load_config, load_ssl, open_dataset};
use nalgebra::Isometry3;

#[derive(clap::Args)]
pub struct RunArgs {
    /// Dataset of this robot: a folder (the AcousticFusion layout, 7-Scenes or TUM RGB-D; see --camera,
    /// --calibration) or a rosbag2 MCAP recording (see --topics).
    #[arg(long)]
    dataset: PathBuf,
    #[command(flatten)]
    tum: TumOptions,
    /// rosbag2 recordings only: topic map (configs/ros2-topics.toml documents the keys). Default: the Azure
    /// Kinect ROS driver's topics.
    #[arg(long)]
    topics: Option<PathBuf>,
    /// Fleet link configuration.
    #[arg(long, default_value = "configs/agent.toml")]
    config: PathBuf,
    /// Robot id (default: the calibration's robot id).
    #[arg(long)]
    robot: Option<String>,
    /// Fleet name (overrides the configuration).
    #[arg(long)]
    fleet: Option<String>,
    /// Server endpoint(s), e.g. tls/127.0.0.1:7447 (override the configuration).
    #[arg(long)]
    connect: Vec<String>,
    /// Folder made by `af-server fleet certs`: its ca.crt and this robot's robot-<id>.crt and .key
    /// (override the configured `[zenoh.tls]` files).
    #[arg(long)]
    tls_dir: Option<PathBuf>,
    /// Allow plain tcp/ endpoints (no encryption, no identity, no access control): `zenoh.insecure`.
    #[arg(long)]
    insecure: bool,
    /// Outbox file (overrides the configuration).
    #[arg(long)]
    outbox: Option<PathBuf>,
    /// Obstacle mask: auto (every cue the dataset and the link can give), none, oracle, or ssl, motion, peers
    /// (from the server's fleet state) joined by +.
    #[arg(long, default_value = "auto")]
    mask: MaskMode,
    /// Replay speed: 1 is real time, 2 twice as fast, 0 as fast as the odometry runs.
    #[arg(long, default_value_t = 1.0)]
    speed: f64,
    /// Odometry configuration (default configs/vo.toml when present, else the built-in values).
    #[arg(long)]
    vo_config: Option<PathBuf>,
    /// SSL constants (default configs/ssl.toml when present, else the built-in values, identical).
    #[arg(long)]
    ssl_config: Option<PathBuf>,
    /// Write T_odom_cam of every frame here (TUM).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Seconds to wait at the end for the server to acknowledge every keyframe; the command fails if it
    /// does not.
    #[arg(long, default_value_t = 60.0)]
    drain_timeout: f64,
    /// When the outbox already holds keyframes of this robot (the agent was restarted), carry on instead of
    /// refusing: resend what the server has not acknowledged, and replay the recording from the first frame
    /// after the last keyframe queued, in a new epoch (the odometry restarts from scratch, as a rebooted
    /// robot's does; the server merges the new epoch by place recognition).
    #[arg(long)]
    resume: bool,
}

/// The link side of the replay: pacing, poses and keyframes out, peers in.
struct LiveHooks<'a> {
    link: &'a Link,
    robot: String,
    speed: f64,
    start: Option<(Instant, f64)>,
    /// Frame counter within the current epoch, for the pose stream.
    frame_in_epoch: (u32, u64),
    keyframes: u64,
    last_progress: Instant,
    /// Added to the odometry's epochs on the wire: a resumed replay continues after the outbox's last epoch.
    epoch_offset: u32,
    /// Keyframes queued in the current wire epoch, reported when the epoch ends (fault rehearsals compare
    /// these with the store).
    epoch_keyframes: Option<(u32, u64)>,
}

impl LiveHooks<'_> {
    /// Reports the keyframes queued in the epoch that just ended (one stderr line per epoch).
    fn close_epoch(&mut self) {
        if let Some((epoch, n)) = self.epoch_keyframes.take() {
            eprintln!("af-agent run: {}: epoch {epoch} queued {n} keyframes", self.robot);
        }
    }
}

impl ReplayHooks for LiveHooks<'_> {
    fn before_frame(&mut self, stamp: f64) -> Result<(), ReplayError> {
        if self.speed > 0.0 {
            let (wall0, stamp0) = *self.start.get_or_insert((Instant::now(), stamp));
            let due = Duration::from_secs_f64(((stamp - stamp0) / self.speed).max(0.0));
            let now = wall0.elapsed();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        Ok(())
    }

    fn peers(
        &mut self,
        _stamp: f64,
        epoch: u32,
        t_odom_cam: &Isometry3<f64>,
    ) -> Option<(Isometry3<f64>, Vec<PeerBox>)> {
        let epoch = epoch + self.epoch_offset;
        let correction = self.link.correction()?;
        let t_world_odom = correction.epochs.iter().find(|e| e.epoch == epoch)?.t_world_odom;
        let state = self.link.fleet_state()?;
        let boxes = state
            .robots
            .iter()
            .filter(|r| r.robot != self.robot)
            .filter_map(|r| Some(PeerBox { t_world_base: r.t_world_base?, footprint: r.footprint }))
            .collect();
        Some((t_world_odom * t_odom_cam, boxes))
    }

    fn frame(&mut self, r: &FrameResult) -> Result<(), ReplayError> {
        let epoch = r.epoch + self.epoch_offset;
        if self.frame_in_epoch.0 != epoch {
            self.frame_in_epoch = (epoch, 0);
        }
        let frame = self.frame_in_epoch.1;
        self.frame_in_epoch.1 += 1;
        if r.state.is_tracked() {
            self.link
                .send_pose(epoch, frame, &Pose { stamp: r.stamp, t_odom_cam: r.t_odom_cam })
                .map_err(|e| ReplayError::Hook(format!("fleet link: {e}")))?;
        }
        if self.last_progress.elapsed() >= Duration::from_secs(5) {
            self.last_progress = Instant::now();
            let s = self.link.status();
            eprintln!(
                "af-agent run: {}: frame {} t={:.1} s, {} keyframes, {} acknowledged, {} pending, link {}",
                self.robot,
                r.index,
                r.stamp,
                self.keyframes,
                s.acknowledged,
                s.pending.keyframes,
                if s.connected { "up" } else { "down" }
            );
        }
        Ok(())
    }

    fn keyframe(&mut self, id: KeyframeId, keyframe: &Keyframe) -> Result<(), ReplayError> {
        let epoch = id.epoch + self.epoch_offset;
        self.link.send_keyframe(epoch, id.seq, keyframe).map_err(|e| ReplayError::Hook(format!("fleet link: {e}")))?;
        self.keyframes += 1;
        if self.epoch_keyframes.is_some_and(|(e, _)| e != epoch) {
            self.close_epoch();
        }
        self.epoch_keyframes.get_or_insert((epoch, 0)).1 += 1;
        Ok(())
    }
}

pub fn run(args: &RunArgs) -> Result<()> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    if !(args.speed.is_finite() && args.speed >= 0.0) {
        bail!("--speed must be a non-negative number (0: as fast as possible)");
    }
    let mut opts = ReplayOptions {
        mode: args.mask,
        config: load_config(args.vo_config.as_deref())?,
        ssl: load_ssl(args.ssl_config.as_deref())?,
        frames: None,
        tum: args.tum.clone(),
        topics: args.topics.clone(),
        live_peers: true,
        score_masks: false,
    };
    let mut dataset = open_dataset("af-agent run", &args.dataset, &opts.open_options())?;
    let cal = dataset.calibration().clone();
    let robot = args.robot.clone().unwrap_or_else(|| cal.robot.id.clone());
    let overrides = LinkOverrides { connect: &args.connect, tls_dir: args.tls_dir.as_deref(), insecure: args.insecure };
    let config =
        load_agent_config(&args.config, Some(&robot), args.fleet.as_deref(), &overrides, args.outbox.as_deref())?;
    let link =
        Link::start(config, hello_from_calibration(&cal, "dataset replay")).context("starting the fleet link")?;
    let mut epoch_offset = 0;
    if let Some(last) = link.last_keyframe_id() {
        if !args.resume {
            bail!(
                "the outbox already holds keyframes of this robot (up to epoch {} seq {}): a dataset replay numbers \
                 its keyframes from the start, so give it a fresh outbox (--outbox), delete the old one, or pass \
                 --resume to carry on after it",
                last.epoch,
                last.seq
            );
        }
        let after = link.last_keyframe_stamp().unwrap_or(f64::NEG_INFINITY);
        epoch_offset = last.epoch + 1;
        // Exactly this line tells a fault rehearsal how many keyframes the last epoch before the restart had.
        eprintln!(
            "af-agent run: {robot}: resuming after epoch {} seq {} (stamp {after:.3}): {} keyframes pending",
            last.epoch,
            last.seq,
            link.status().pending.keyframes
        );
        match dataset.frames().iter().position(|f| f.stamp > after) {
            Some(start) => {
                // The range is applied when a dataset is opened: open it again from the first frame not yet sent
                // (indices count from the selection's start, which --frames may have moved).
                let (first, end) = opts.frames.as_ref().map_or((0, None), |r| (r.start, r.end));
                opts.frames = Some(FrameRange { start: first + start, end });
                dataset = open_dataset("af-agent run", &args.dataset, &opts.open_options())?;
            }
            None => {
                eprintln!("af-agent run: {robot}: no frame after the last keyframe; only draining the outbox");
                let drained = link.wait_drained(Duration::from_secs_f64(args.drain_timeout.max(0.0)));
                let s = link.status();
                link.close();
                af_common::outln!(
                    "robot={robot} sent_keyframes=0 acknowledged={} pending={}",
                    s.acknowledged,
                    s.pending.keyframes
                );
                if !drained {
                    bail!("{} keyframes still unacknowledged after {} s", s.pending.keyframes, args.drain_timeout);
                }
                return Ok(());
            }
        }
    }
    let frames = dataset.len();
    eprintln!(
        "af-agent run: {robot}: replaying {frames} frames of {} (mask {}, speed {}, first epoch {epoch_offset})",
        args.dataset.display(),
        args.mask,
        args.speed
    );
    let mut hooks = LiveHooks {
        link: &link,
        robot: robot.clone(),
        speed: args.speed,
        start: None,
        frame_in_epoch: (0, 0),
        keyframes: 0,
        last_progress: Instant::now(),
        epoch_offset,
        epoch_keyframes: None,
    };
    let result = replay_dataset(&dataset, &opts, &mut hooks);
    hooks.close_epoch();
    let keyframes = hooks.keyframes;
    let r = match result {
        Ok(r) => r,
        Err(e) => {
            link.close();
            return Err(e).with_context(|| format!("replaying {}", args.dataset.display()));
        }
    };
    if let Some(path) = &args.out {
        tum::write_tum(path, &r.trajectory).with_context(|| format!("writing {}", path.display()))?;
    }
    let drained = link.wait_drained(Duration::from_secs_f64(args.drain_timeout.max(0.0)));
    let s = link.status();
    link.close();
    af_common::outln!(
        "{} robot={robot} sent_keyframes={keyframes} acknowledged={} pending={}",
        r.summary(),
        s.acknowledged,
        s.pending.keyframes
    );
    if !drained {
        bail!("{} keyframes still unacknowledged after {} s", s.pending.keyframes, args.drain_timeout);
    }
    Ok(())
}
