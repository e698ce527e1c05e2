//! `af-agent vo` (offline masked RGB-D odometry on a dataset folder) and `af-agent vo-bench`.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Instant;

use af_agent::fusion::bodies::BodyMasks;
use af_agent::fusion::replay::{
    FrameRecord, MaskMode, ReplayError, ReplayHooks, ReplayOptions, VoConfig, gray_from_rgb, replay_dataset,
};
use af_agent::fusion::{Band, hello_from_calibration};
use af_common::dataset::{Dataset, FrameRange, OpenOptions, TumOptions};
use af_common::metrics::{EvalOptions, ate};
use af_common::protocol::log::LogWriter;
use af_common::protocol::{Keyframe, KeyframeId, Limits};
use af_common::tum::{self, Trajectory};
use af_vo::orb::{OrbConfig, OrbExtractor, PlainOrb};
use af_vo::synthetic::{Scene, kinect_camera, room_path};
use af_vo::{DepthImage, Pinhole, Tracker};
use anyhow::{Context, Result, bail};

const DEFAULT_CONFIG: &str = "configs/vo.toml";
const DEFAULT_SSL: &str = "configs/ssl.toml";

#[derive(clap::Args)]
pub struct VoArgs {
    /// Dataset: a folder in the AcousticFusion layout (calibration.toml, rgb.txt, depth.txt, ...), 7-Scenes or
    /// TUM RGB-D (rgb.txt, depth.txt, no calibration.toml; see --camera, --calibration), or a rosbag2
    /// recording in MCAP storage (a .mcap file or a bag folder with metadata.yaml; see --topics).
    #[arg(long)]
    dataset: PathBuf,
    #[command(flatten)]
    tum: TumOptions,
    /// rosbag2 recordings only: topic map (configs/ros2-topics.toml documents the keys). Default: the Azure
    /// Kinect ROS driver's topics.
    #[arg(long)]
    topics: Option<PathBuf>,
    /// Output trajectory, TUM format: T_odom_cam for every frame.
    #[arg(long)]
    out: PathBuf,
    /// Obstacle mask: auto (every cue the dataset can give), none, oracle, or ssl, motion, peers joined by +
    /// (e.g. ssl+peers).
    #[arg(long, default_value = "auto")]
    mask: MaskMode,
    /// Keyframe poses (TUM, T_odom_cam at creation; a comment line starts each epoch).
    #[arg(long)]
    keyframes: Option<PathBuf>,
    /// Odometry configuration. When the default file is absent the built-in values (identical) are used.
    #[arg(long)]
    config: Option<PathBuf>,
    /// SSL constants for the `ssl` modes. When the default file is absent the built-in values (identical)
    /// are used.
    #[arg(long)]
    ssl_config: Option<PathBuf>,
    /// Only these frames, `A-B` inclusive or `A-`.
    #[arg(long)]
    frames: Option<FrameRange>,
    /// Record the keyframes as the fleet link would send them (a keyframe log for `af-server map`).
    #[arg(long)]
    log: Option<PathBuf>,
    /// Robot id in the keyframe log (default: the calibration's robot id).
    #[arg(long)]
    robot: Option<String>,
    /// Score the masks against the simulator's dynamic-object masks (af-sim datasets): prints
    /// `masks dynamic_frames=N recall=R missed=M excess=E` over the frames where moving bodies cover at least 5 %
    /// of the image (R: mean fraction of their pixels masked, M: share of those frames with less than half
    /// masked; E: mean fraction of every image masked where nothing moves).
    #[arg(long)]
    score_masks: bool,
    /// Per-frame record, tab-separated with a header line: index, timestamp, tracking state, epoch, masked
    /// fraction, features extracted, inliers, and with --score-masks the fraction of the image covered by moving
    /// bodies, the share of them masked and the fraction masked where nothing moves.
    #[arg(long)]
    frame_log: Option<PathBuf>,
}

/// Writes every keyframe to a keyframe log.
struct LogHooks(Option<LogWriter>);

impl ReplayHooks for LogHooks {
    fn keyframe(&mut self, id: KeyframeId, keyframe: &Keyframe) -> Result<(), ReplayError> {
        match &mut self.0 {
            Some(w) => w.append(id, keyframe).map_err(|e| ReplayError::Hook(e.to_string())),
            None => Ok(()),
        }
    }
}

#[derive(clap::Args)]
pub struct VoBenchArgs {
    /// Dataset to take the frames from; without it a textured room is rendered.
    #[arg(long)]
    dataset: Option<PathBuf>,
    #[command(flatten)]
    tum: TumOptions,
    /// rosbag2 recordings only: topic map (configs/ros2-topics.toml documents the keys). Default: the Azure
    /// Kinect ROS driver's topics.
    #[arg(long)]
    topics: Option<PathBuf>,
    /// Number of frames.
    #[arg(long, default_value_t = 300)]
    frames: usize,
    /// Features per frame.
    #[arg(long, default_value_t = 1000)]
    features: usize,
    /// Run the SSL pipeline on a second thread meanwhile (the agent's real load).
    #[arg(long)]
    with_ssl: bool,
}

/// The odometry configuration: `path`, else configs/vo.toml when present, else the built-in values.
pub(crate) fn load_config(path: Option<&Path>) -> Result<VoConfig> {
    match path {
        Some(p) => Ok(VoConfig::load(p)?),
        None if Path::new(DEFAULT_CONFIG).exists() => Ok(VoConfig::load(Path::new(DEFAULT_CONFIG))?),
        None => Ok(VoConfig::default()),
    }
}

/// The SSL constants: `path`, else configs/ssl.toml when present, else the built-in values (identical).
pub(crate) fn load_ssl(path: Option<&Path>) -> Result<af_ssl::SslConfig> {
    match path {
        Some(p) => Ok(af_ssl::SslConfig::load(p)?),
        None if Path::new(DEFAULT_SSL).exists() => Ok(af_ssl::SslConfig::load(Path::new(DEFAULT_SSL))?),
        None => Ok(af_ssl::SslConfig::default()),
    }
}

/// Opens a dataset for a command and tells the user how it was read (a guessed TUM camera, skipped frames).
pub(crate) fn open_dataset(command: &str, dir: &Path, options: &OpenOptions) -> Result<Dataset> {
    let ds = Dataset::open_with(dir, options).with_context(|| format!("opening {}", dir.display()))?;
    for note in ds.notes() {
        eprintln!("{command}: {note}");
    }
    Ok(ds)
}

pub fn run(args: &VoArgs) -> Result<()> {
    let config = load_config(args.config.as_deref())?;
    let ssl = load_ssl(args.ssl_config.as_deref())?;
    let opts = ReplayOptions {
        mode: args.mask,
        config,
        ssl,
        frames: args.frames,
        tum: args.tum.clone(),
        topics: args.topics.clone(),
        live_peers: false,
        score_masks: args.score_masks,
    };
    let ds = open_dataset("af-agent vo", &args.dataset, &opts.open_options())?;
    let mut hooks = LogHooks(None);
    if let Some(path) = &args.log {
        let cal = ds.calibration();
        let robot = args.robot.clone().unwrap_or_else(|| cal.robot.id.clone());
        let hello = hello_from_calibration(cal, "dataset replay");
        hooks.0 = Some(LogWriter::create(path, &robot, &hello, &Limits::default())?);
    }
    let r = replay_dataset(&ds, &opts, &mut hooks).with_context(|| format!("replaying {}", args.dataset.display()))?;
    if let Some(w) = hooks.0.take() {
        w.finish()?;
    }
    tum::write_tum(&args.out, &r.trajectory).with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(path) = &args.keyframes {
        let mut w = BufWriter::new(File::create(path).with_context(|| format!("creating {}", path.display()))?);
        writeln!(w, "# keyframes: timestamp tx ty tz qx qy qz qw (T_odom_cam of the epoch's odom frame)")?;
        let mut epoch = None;
        for k in &r.keyframes {
            if epoch != Some(k.epoch) {
                writeln!(w, "# epoch {}", k.epoch)?;
                epoch = Some(k.epoch);
            }
            let mut one = Trajectory::new();
            one.push(k.stamp, k.t_odom_cam)?;
            w.write_all(tum::format_tum(&one).as_bytes())?;
        }
        w.flush()?;
    }
    if let Some(path) = &args.frame_log {
        write_frame_log(path, &r.frames).with_context(|| format!("writing {}", path.display()))?;
    }
    af_common::outln!("{}", r.summary());
    if let Some(line) = r.mask_scores() {
        af_common::outln!("{line}");
    }
    if !r.ground_truth.is_empty() {
        let e = ate(&r.ground_truth, &r.trajectory, &EvalOptions::default())?;
        af_common::outln!(
            "vo ate_rmse={:.4} ate_max={:.4} pairs={} (se3 alignment, against {}; odometry epochs are not linked)",
            e.stats.rmse,
            e.stats.max,
            e.stats.pairs,
            if r.epochs() > 1 { "ground truth, all epochs" } else { "ground truth" }
        );
    }
    eprintln!(
        "vo: mask {} (cues {}, obstacle half-width {:.3} m) | tracking {:.1} ms/frame, masks {:.1} ms/frame, wall {:.1} s",
        args.mask,
        r.mode.cues(),
        r.obstacle_half_width,
        1e3 * r.track_seconds / r.frames.len().max(1) as f64,
        1e3 * r.mask_seconds / r.frames.len().max(1) as f64,
        r.wall_seconds
    );
    Ok(())
}

fn write_frame_log(path: &Path, frames: &[FrameRecord]) -> std::io::Result<()> {
    let mut w = BufWriter::new(File::create(path)?);
    writeln!(w, "index\tstamp\tstate\tepoch\tmask_fraction\tfeatures\tinliers\tdynamic\trecall\texcess")?;
    for f in frames {
        write!(
            w,
            "{}\t{:.6}\t{:?}\t{}\t{:.4}\t{}\t{}",
            f.index, f.stamp, f.state, f.epoch, f.mask_fraction, f.n_features, f.n_inliers
        )?;
        match f.mask_score {
            Some(s) => writeln!(w, "\t{:.4}\t{:.4}\t{:.4}", s.dynamic, s.recall, s.excess)?,
            None => writeln!(w, "\t\t\t")?,
        }
    }
    w.flush()
}

struct BenchFrame {
    gray: Vec<u8>,
    depth: DepthImage,
    stamp: f64,
}

/// Cost of the body masks per frame (wall, this thread's CPU), ms: the depth grid, following the bodies, the
/// motion check, one SSL cue at the image centre, painting and dilation, on the frames as tracked.
fn bench_masks(
    config: &VoConfig,
    cam: &Pinhole,
    depth_range: (f64, f64),
    frames: &[BenchFrame],
    poses: &[(u32, nalgebra::Isometry3<f64>, bool)],
) -> (f64, Option<f64>) {
    // A level camera 1 m above the floor: the frames come without a robot frame; the cost does not depend on it.
    let t_base_cam = af_agent::fusion::segment::level_camera(1.0);
    let m = &config.masks;
    let mut bodies =
        BodyMasks::new(m.segment.clone(), m.motion.clone(), true, m.obstacle_half_width, t_base_cam, depth_range);
    let mut mask = af_agent::fusion::Mask::new(cam.width, cam.height);
    let centre = Band { u0: cam.width as i64 * 2 / 5, u1: cam.width as i64 * 3 / 5 };
    let (t, c) = (Instant::now(), af_ssl::bench::thread_cpu_s());
    for (f, &(epoch, pose, tracked)) in frames.iter().zip(poses) {
        mask.clear();
        bodies.begin(&f.depth.data, cam, f.stamp);
        let mut zs: Vec<f32> = f.depth.data.iter().step_by(97).copied().filter(|&z| z > 0.0).collect();
        if !zs.is_empty() {
            let k = zs.len() / 4;
            let near = *zs.select_nth_unstable_by(k, f32::total_cmp).1 as f64;
            bodies.sound(centre, near, f.stamp);
        }
        bodies.paint(&mut mask);
        mask.dilate(m.margin_px);
        bodies.measured(cam, f.stamp, epoch, pose, tracked);
    }
    let n = frames.len().max(1) as f64;
    let cpu = af_ssl::bench::thread_cpu_s().zip(c).map(|(b, a)| 1e3 * (b - a) / n);
    (1e3 * t.elapsed().as_secs_f64() / n, cpu)
}

fn bench_frames(args: &VoBenchArgs) -> Result<(Pinhole, f64, f64, Vec<BenchFrame>, String)> {
    if args.frames == 0 {
        bail!("--frames must be positive");
    }
    match &args.dataset {
        Some(dir) => {
            let ds = open_dataset(
                "af-agent vo-bench",
                dir,
                &OpenOptions { tum: args.tum.clone(), topics: args.topics.clone(), ..OpenOptions::default() },
            )?;
            let cal = ds.calibration();
            let cam = Pinhole::from_intrinsics(&cal.camera);
            let n = args.frames.min(ds.len());
            let mut out = Vec::with_capacity(n);
            for i in 0..n {
                let f = ds.frame(i)?;
                out.push(BenchFrame { gray: gray_from_rgb(f.rgb.as_raw()), depth: f.depth, stamp: f.stamp });
            }
            Ok((cam, cal.depth.min, cal.depth.max, out, dir.display().to_string()))
        }
        None => {
            let cam = kinect_camera();
            let scene = Scene::room(7);
            let frames = room_path(args.frames)
                .iter()
                .enumerate()
                .map(|(i, t)| {
                    let (gray, depth) = scene.render(&cam, t);
                    BenchFrame { gray, depth, stamp: i as f64 / 30.0 }
                })
                .collect();
            Ok((cam, 0.3, 8.0, frames, "synthetic room".into()))
        }
    }
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return 0.0;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

pub fn bench(args: &VoBenchArgs) -> Result<()> {
    let config = load_config(None)?;
    let (cam, dmin, dmax, frames, source) = bench_frames(args)?;
    let mut tracker_cfg = config.tracker.clone();
    tracker_cfg.orb.n_features = args.features;
    let n = frames.len();

    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let ssl_thread = args.with_ssl.then(|| {
        let stop = stop.clone();
        std::thread::spawn(move || -> Result<(f64, f64)> {
            let geometry = af_ssl::bench::bench_geometry();
            let cfg = af_ssl::SslConfig::default();
            let signal = af_ssl::bench::bench_signal(&geometry, &cfg, 2.0);
            let (mut audio, mut wall) = (0.0, 0.0);
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let r = af_ssl::bench::run(&geometry, &cfg, &signal)?;
                audio += r.audio_s;
                wall += r.wall_s;
            }
            Ok((audio, wall))
        })
    });

    // Baseline in the same run: OpenCV's own ORB with the same feature count.
    // Wall time and this thread's CPU time: on a shared machine the CPU time is the cost of the code, the
    // wall time adds whatever the other processes take.
    let cpu = af_ssl::bench::thread_cpu_s;
    let mut plain = PlainOrb::new(args.features, cam.width, cam.height)?;
    let (t, c) = (Instant::now(), cpu());
    let mut plain_n = 0;
    for f in &frames {
        plain_n += plain.detect_and_compute(&f.gray)?;
    }
    let plain_ms = 1e3 * t.elapsed().as_secs_f64() / n as f64;
    let plain_cpu_ms = cpu().zip(c).map(|(b, a)| 1e3 * (b - a) / n as f64);

    let mut ex =
        OrbExtractor::new(OrbConfig { n_features: args.features, ..tracker_cfg.orb.clone() }, cam.width, cam.height)?;
    let (t, c) = (Instant::now(), cpu());
    let mut ours_n = 0;
    for f in &frames {
        ours_n += ex.extract(&f.gray, None)?.keypoints.len();
    }
    let extract_ms = 1e3 * t.elapsed().as_secs_f64() / n as f64;
    let extract_cpu_ms = cpu().zip(c).map(|(b, a)| 1e3 * (b - a) / n as f64);

    let mut tracker = Tracker::new(tracker_cfg, cam, dmin, dmax)?;
    let mut per_frame = Vec::with_capacity(n);
    let mut lost = 0;
    let mut poses = Vec::with_capacity(n);
    let (t_all, c_all) = (Instant::now(), cpu());
    for (i, f) in frames.iter().enumerate() {
        let t = Instant::now();
        let r = tracker.track(i, f.stamp, &f.gray, &f.depth, None)?;
        per_frame.push(1e3 * t.elapsed().as_secs_f64());
        lost += !r.state.is_tracked() as usize;
        poses.push((r.epoch, r.t_odom_cam, r.state.is_tracked()));
    }
    let total = t_all.elapsed().as_secs_f64();
    let track_cpu_ms = cpu().zip(c_all).map(|(b, a)| 1e3 * (b - a) / n as f64);
    let (masks_ms, masks_cpu_ms) = bench_masks(&config, &cam, (dmin, dmax), &frames, &poses);
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let ssl = match ssl_thread {
        Some(h) => match h.join() {
            Ok(r) => {
                let (audio, wall) = r?;
                format!("on rtf={:.2}", if wall > 0.0 { audio / wall } else { 0.0 })
            }
            Err(_) => bail!("the SSL thread panicked"),
        },
        None => "off".into(),
    };
    per_frame.sort_by(f64::total_cmp);
    let mean = per_frame.iter().sum::<f64>() / n as f64;
    let fmt = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.2}"));
    let cpu_fps = track_cpu_ms.filter(|&m| m > 0.0).map(|m| 1e3 / m);
    af_common::outln!(
        "vo-bench source=\"{source}\" frames={n} size={}x{} features={} track_fps={:.1} track_fps_cpu={} track_ms_mean={:.2} \
         track_ms_p50={:.2} track_ms_p95={:.2} track_cpu_ms={} extract_ms={:.2} extract_cpu_ms={} opencv_orb_ms={:.2} \
         opencv_orb_cpu_ms={} extract_vs_opencv_orb={:.2} track_vs_opencv_orb={:.2} masks_ms={:.2} masks_cpu_ms={} \
         masks_vs_track={:.3} lost={lost} ssl_thread={ssl}",
        cam.width,
        cam.height,
        args.features,
        n as f64 / total,
        fmt(cpu_fps),
        mean,
        percentile(&per_frame, 0.5),
        percentile(&per_frame, 0.95),
        fmt(track_cpu_ms),
        extract_ms,
        fmt(extract_cpu_ms),
        plain_ms,
        fmt(plain_cpu_ms),
        extract_ms / plain_ms,
        mean / plain_ms,
        masks_ms,
        fmt(masks_cpu_ms),
        masks_ms / mean,
    );
    eprintln!(
        "vo-bench: features per frame: ours {:.0}, opencv {:.0}",
        ours_n as f64 / n as f64,
        plain_n as f64 / n as f64
    );
    Ok(())
}
