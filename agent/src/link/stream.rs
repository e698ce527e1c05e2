//! `af-agent stream`: streams keyframes (and the pose stream) to the server through the fleet link,
//! then waits until the server has acknowledged all of them. The keyframes come from the deterministic
//! [`synthetic`](super::synthetic) generator, so tests and benchmarks can drive the link before and
//! independently of the odometry. Restarted with the same outbox, it resumes after the last keyframe it
//! queued (regenerating exactly the same data) and first resends whatever was not acknowledged.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use af_common::tum::{Trajectory, write_tum};
use anyhow::{Context, bail};
use clap::Args;

use super::synthetic::World;
use super::{AgentConfig, Link};

/// Options of `af-agent stream`; the link options override the configuration file.
#[derive(Debug, Clone, Args)]
pub struct StreamArgs {
    /// Agent link configuration (TOML, see configs/agent.toml).
    #[arg(long, default_value = "configs/agent.toml")]
    pub config: PathBuf,
    /// Robot id instead of the configured one.
    #[arg(long)]
    pub robot: Option<String>,
    /// Fleet name instead of the configured one.
    #[arg(long)]
    pub fleet: Option<String>,
    /// Server endpoint instead of the configured ones (repeatable), e.g. tls/127.0.0.1:7447.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Folder made by `af-server fleet certs`: its ca.crt and this robot's robot-<id>.crt and .key
    /// instead of the configured `[zenoh.tls]` files.
    #[arg(long)]
    pub tls_dir: Option<PathBuf>,
    /// Allow plain tcp/ endpoints (no encryption, no identity, no access control): `zenoh.insecure`.
    #[arg(long)]
    pub insecure: bool,
    /// Outbox file instead of the configured one.
    #[arg(long)]
    pub outbox: Option<PathBuf>,
    /// Number of synthetic keyframes to stream (seqs 0..N of the epoch).
    #[arg(long)]
    pub synthetic: u64,
    /// Features per keyframe.
    #[arg(long, default_value_t = 1000)]
    pub features: usize,
    /// Epoch of the keyframes.
    #[arg(long, default_value_t = 0)]
    pub epoch: u32,
    /// Seed of the synthetic world (the same for every robot of a fleet, so they share places).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Keyframes per second; 0 queues them as fast as the outbox takes them.
    #[arg(long, default_value_t = 2.0)]
    pub rate: f64,
    /// Poses published per keyframe (30 Hz camera at 2 keyframes per second: 15); 0 for none.
    #[arg(long, default_value_t = 15)]
    pub poses_per_keyframe: u32,
    /// Seconds to wait at the end for every keyframe to be acknowledged; the command fails if they
    /// are not.
    #[arg(long, default_value_t = 60.0)]
    pub drain_timeout: f64,
    /// Write the keyframes' true camera poses (T_world_cam, TUM format) to this file.
    #[arg(long)]
    pub groundtruth: Option<PathBuf>,
}

impl StreamArgs {
    /// The configuration file with the command-line overrides applied and checked.
    pub fn load(&self) -> anyhow::Result<AgentConfig> {
        load_agent_config(
            &self.config,
            self.robot.as_deref(),
            self.fleet.as_deref(),
            &LinkOverrides { connect: &self.connect, tls_dir: self.tls_dir.as_deref(), insecure: self.insecure },
            self.outbox.as_deref(),
        )
    }
}

/// Command-line overrides of the `[zenoh]` table.
pub struct LinkOverrides<'a> {
    pub connect: &'a [String],
    pub tls_dir: Option<&'a std::path::Path>,
    pub insecure: bool,
}

/// The agent configuration file with command-line overrides applied and checked; prints the insecure
/// warning when the link would run without TLS.
pub fn load_agent_config(
    path: &std::path::Path,
    robot: Option<&str>,
    fleet: Option<&str>,
    link: &LinkOverrides<'_>,
    outbox: Option<&std::path::Path>,
) -> anyhow::Result<AgentConfig> {
    let mut config: AgentConfig = af_common::config::load(path)?;
    if let Some(r) = robot {
        config.robot = r.to_string();
    }
    if let Some(f) = fleet {
        config.fleet = f.to_string();
    }
    if !link.connect.is_empty() {
        config.zenoh.connect = link.connect.to_vec();
    }
    if let Some(d) = link.tls_dir {
        config.zenoh.tls = af_common::link::TlsFiles::for_robot(d, &config.robot);
    }
    if link.insecure {
        config.zenoh.insecure = true;
    }
    if let Some(o) = outbox {
        config.outbox.path = o.to_path_buf();
    }
    af_common::config::Validate::validate(&config)
        .map_err(|(key, reason)| anyhow::anyhow!("{}: {key}: {reason}", path.display()))?;
    if let Some(w) = config.zenoh.insecure_warning() {
        eprintln!("af-agent {}: {w}", config.robot);
    }
    Ok(config)
}

/// Runs `af-agent stream`.
pub fn run(args: &StreamArgs) -> anyhow::Result<()> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info,zenoh=warn")),
        )
        .with_writer(std::io::stderr)
        .try_init();
    if !(args.rate.is_finite() && args.rate >= 0.0) {
        bail!("--rate must be a non-negative number of keyframes per second");
    }
    if !(args.drain_timeout.is_finite() && args.drain_timeout >= 0.0) {
        bail!("--drain-timeout must be a non-negative number of seconds");
    }
    let config = args.load()?;
    let world = World::new(args.seed);
    let mut robot = world.robot(&config.robot, args.features);
    let id = config.robot.clone();
    let link = Link::start(config, robot.hello()).context("starting the fleet link")?;

    let first = match link.last_keyframe_id() {
        Some(l) if l.epoch > args.epoch => {
            bail!("the outbox already holds epoch {} (after --epoch {}); use a later epoch", l.epoch, args.epoch)
        }
        Some(l) if l.epoch == args.epoch => l.seq + 1,
        _ => 0,
    };
    if first > 0 {
        af_common::outln!(
            "af-agent stream: robot {id} resumes at seq {first} ({} waiting in the outbox)",
            link.status().pending.keyframes
        );
    }
    let start = Instant::now();
    let period = if args.rate > 0.0 { Some(Duration::from_secs_f64(1.0 / args.rate)) } else { None };
    let per_kf = args.poses_per_keyframe.max(1);
    for seq in first..args.synthetic {
        let k = robot.keyframe(seq);
        link.send_keyframe(args.epoch, seq, &k.keyframe)?;
        if seq % 100 == 99 {
            af_common::outln!("af-agent stream: robot {id} queued {} keyframes", seq + 1);
        }
        // Poses between this keyframe and the next, paced like camera frames when a rate is set.
        for j in 0..args.poses_per_keyframe {
            let frame = seq * u64::from(per_kf) + u64::from(j);
            link.send_pose(args.epoch, frame, &robot.pose(frame))?;
            if let Some(p) = period {
                pace(start, p * (seq - first) as u32 + p * (j + 1) / per_kf);
            }
        }
        if let Some(p) = period {
            pace(start, p * (seq + 1 - first) as u32);
        }
    }
    let queued_s = start.elapsed().as_secs_f64();
    if let Some(path) = &args.groundtruth {
        let mut t = Trajectory::new();
        for seq in 0..args.synthetic {
            t.push(robot.stamp(seq), robot.t_world_cam(seq))?;
        }
        write_tum(path, &t)?;
    }
    let drained = link.wait_drained(Duration::from_secs_f64(args.drain_timeout));
    let s = link.status();
    af_common::outln!(
        "af-agent stream: robot {id}: queued seqs {first}..{} in {queued_s:.2} s; {} sent, {} rewinds, {} acknowledged, {} pending",
        args.synthetic,
        s.sent,
        s.rewinds,
        s.acknowledged,
        s.pending.keyframes
    );
    link.close();
    if !drained {
        bail!("{} keyframes still unacknowledged after {} s", s.pending.keyframes, args.drain_timeout);
    }
    af_common::outln!("af-agent stream: robot {id}: outbox drained");
    Ok(())
}

fn pace(start: Instant, at: Duration) {
    let now = start.elapsed();
    if at > now {
        std::thread::sleep(at - now);
    }
}
