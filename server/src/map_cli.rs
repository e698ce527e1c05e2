//! `af-server map ...`: the server's mapping run offline on recorded keyframe logs, fed in stamp order as a
//! live fleet would deliver them.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use af_common::config::FleetConfig;
use af_common::metrics::Alignment;
use af_common::ply::{PlyFormat, PlyScalar, PointCloud, save_ply};
use af_common::protocol::Limits;
use af_common::protocol::log::{KeyframeLog, read_log};
use af_common::tum::{Trajectory, write_tum_to};
use af_map::snapshot::{LoopStatus, Snapshot};
use af_map::{Mapper, MapperConfig, Vocabulary};
use af_server::eval::{self, GroundTruth};
use anyhow::{Context, bail};
use clap::Args;
use nalgebra::Isometry3;

#[derive(Args)]
pub struct MapArgs {
    /// Keyframe logs (.afkl), one per robot.
    #[arg(long, num_args = 1.., required = true)]
    keyframes: Vec<PathBuf>,
    /// Place-recognition vocabulary (`af-server vocab train`).
    #[arg(long)]
    vocab: PathBuf,
    /// Mapping configuration (configs/mapping.toml); defaults without it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Fleet file: its robots' ground truth scores the result (loop precision, ATE per robot and joint), and
    /// with `known_starts = true` their start poses place them in the fleet's world.
    #[arg(long)]
    fleet: Option<PathBuf>,
    /// Output folder: <robot>.txt (TUM, merged world), loops.csv, map.ply, snapshot.json.
    #[arg(long)]
    out: PathBuf,
    /// Optimise the pose graph after every this many keyframes (and once at the end).
    #[arg(long, default_value_t = 10)]
    optimise_every: usize,
}

/// `T_world_odom` of epoch 0 of every robot with a known start: the fleet file gives `T_world_cam` at the
/// robot's first frame, taken to be the first keyframe of epoch 0.
fn known_starts(path: &Path, logs: &[KeyframeLog]) -> anyhow::Result<BTreeMap<String, Isometry3<f64>>> {
    let fleet: FleetConfig =
        af_common::config::load(path).with_context(|| format!("cannot load fleet file {}", path.display()))?;
    let mut out = BTreeMap::new();
    if !fleet.known_starts {
        eprintln!(
            "af-server map: {} has known_starts = false: start poses are for evaluation only, robots merge by loop closure",
            path.display()
        );
        return Ok(out);
    }
    for robot in &fleet.robots {
        let (Some(start), Some(log)) = (&robot.start, logs.iter().find(|l| l.robot == robot.id)) else {
            continue;
        };
        let Some((_, first)) = log.keyframes.iter().find(|(id, _)| id.epoch == 0) else {
            continue;
        };
        out.insert(robot.id.clone(), start.to_isometry() * first.t_odom_cam.inverse());
    }
    Ok(out)
}

pub fn run(args: &MapArgs) -> anyhow::Result<()> {
    let start = Instant::now();
    let config = match &args.config {
        Some(p) => MapperConfig::load(p).with_context(|| format!("cannot load mapping config {}", p.display()))?,
        None => MapperConfig::default(),
    };
    let vocab =
        Vocabulary::load(&args.vocab).with_context(|| format!("cannot load vocabulary {}", args.vocab.display()))?;
    let limits = Limits::default();
    let mut logs = Vec::new();
    for path in &args.keyframes {
        let log = read_log(path, &limits).with_context(|| format!("cannot read keyframe log {}", path.display()))?;
        if logs.iter().any(|l: &KeyframeLog| l.robot == log.robot) {
            bail!("{}: a second log of robot {}", path.display(), log.robot);
        }
        logs.push(log);
    }
    let known = match &args.fleet {
        Some(p) => known_starts(p, &logs)?,
        None => BTreeMap::new(),
    };
    let mut mapper = Mapper::new(config, Arc::new(vocab))?;
    for log in &logs {
        mapper.add_robot(&log.robot, &log.hello, known.get(&log.robot).copied())?;
    }
    // Stamp order across robots (stable: a robot's own keyframes keep their order).
    let mut order: Vec<(f64, usize, usize)> = Vec::new();
    for (r, log) in logs.iter().enumerate() {
        order.extend(log.keyframes.iter().enumerate().map(|(k, (_, kf))| (kf.stamp, r, k)));
    }
    order.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)).then(a.2.cmp(&b.2)));
    let every = args.optimise_every.max(1);
    for (i, &(_, r, k)) in order.iter().enumerate() {
        let (id, kf) = &logs[r].keyframes[k];
        mapper
            .add_keyframe(&logs[r].robot, *id, kf)
            .with_context(|| format!("robot {} keyframe ({}, {})", logs[r].robot, id.epoch, id.seq))?;
        if i % every == every - 1 {
            mapper.optimise()?;
        }
    }
    mapper.optimise()?;
    let snapshot = mapper.snapshot();
    std::fs::create_dir_all(&args.out).with_context(|| format!("cannot create {}", args.out.display()))?;
    write_outputs(&snapshot, &args.out)?;

    let count = |s: LoopStatus| snapshot.loops.iter().filter(|l| l.status == s).count();
    let merged: std::collections::BTreeSet<_> = snapshot.maps.iter().map(|m| &m.merged).collect();
    let mut out = std::io::stdout().lock();
    writeln!(
        out,
        "map robots={} keyframes={} candidates={} verified={} accepted={} rejected={} merged_maps={} time_ms={:.0}",
        snapshot.robots.len(),
        snapshot.keyframes.len(),
        snapshot.stats.candidates,
        snapshot.stats.verified,
        count(LoopStatus::Accepted),
        count(LoopStatus::RejectedConsistency) + count(LoopStatus::RejectedGraph),
        merged.len(),
        start.elapsed().as_secs_f64() * 1e3
    )
    .context("cannot write to stdout")?;
    writeln!(
        out,
        "loops pending={} rejected_consistency={} rejected_graph={}",
        count(LoopStatus::Pending),
        count(LoopStatus::RejectedConsistency),
        count(LoopStatus::RejectedGraph)
    )
    .context("cannot write to stdout")?;
    if let Some(fleet) = &args.fleet {
        let truth = GroundTruth::from_fleet(fleet).with_context(|| format!("ground truth of {}", fleet.display()))?;
        let (checked, wrong) = loop_precision(&snapshot, &truth, &mut out)?;
        writeln!(
            out,
            "loops_checked={checked} false_accepted={wrong} precision={:.4}",
            if checked > 0 { (checked - wrong) as f64 / checked as f64 } else { 1.0 }
        )?;
        let robots: Vec<String> = snapshot.robots.iter().map(|r| r.robot.clone()).collect();
        let trajectories: Vec<_> = robots
            .iter()
            .map(|r| eval::robot_trajectory(r, &[], &snapshot, eval::Frame::World, eval::PoseSource::Optimised))
            .collect();
        let table = eval::ate_table(&trajectories, &truth, &eval::eval_options(Alignment::Se3));
        write!(out, "{table}")?;
        let per: Vec<f64> = table.rows.iter().filter_map(|r| r.stats.as_ref().map(|s| s.rmse)).collect();
        if let (Some(j), false) = (table.fleet.as_ref().and_then(|f| f.stats.as_ref()), per.is_empty()) {
            let mean = per.iter().sum::<f64>() / per.len() as f64;
            writeln!(out, "joint_ate={:.4} mean_robot_ate={mean:.4} ratio={:.3}", j.rmse, j.rmse / mean)?;
        }
    }
    Ok(())
}

/// Accepted loops checked against the ground truth: a loop is false when its measured `T_from_to` is
/// more than 0.3 m or 5 degrees from the true relative pose of the two keyframes. Returns (checked,
/// false) and lists the false ones.
fn loop_precision(s: &Snapshot, truth: &GroundTruth, out: &mut impl Write) -> anyhow::Result<(usize, usize)> {
    let stamp: BTreeMap<_, f64> = s.keyframes.iter().map(|k| (&k.key, k.stamp)).collect();
    let true_pose = |key: &af_map::snapshot::KeyframeKey| -> Option<Isometry3<f64>> {
        let t = truth.trajectories.get(&key.robot)?;
        let at = *stamp.get(key)?;
        let i = t.stamps().iter().position(|&x| (x - at).abs() <= af_common::tum::DEFAULT_MAX_DIFF)?;
        Some(t.poses()[i])
    };
    let (mut checked, mut wrong) = (0, 0);
    for l in s.loops.iter().filter(|l| l.status == LoopStatus::Accepted) {
        let (Some(a), Some(b)) = (true_pose(&l.from), true_pose(&l.to)) else { continue };
        let e = (a.inverse() * b).inverse() * l.t_from_to;
        checked += 1;
        let (dt, dr) = (e.translation.vector.norm(), e.rotation.angle().to_degrees());
        if dt > 0.3 || dr > 5.0 {
            wrong += 1;
            writeln!(
                out,
                "false loop {}/{}/{} -> {}/{}/{}: {dt:.2} m {dr:.1} deg off, {} inliers",
                l.from.robot, l.from.epoch, l.from.seq, l.to.robot, l.to.epoch, l.to.seq, l.inliers
            )?;
        }
    }
    Ok((checked, wrong))
}

fn write_outputs(s: &Snapshot, dir: &Path) -> anyhow::Result<()> {
    let write = |name: &str, bytes: &[u8]| -> anyhow::Result<()> {
        let path = dir.join(name);
        std::fs::write(&path, bytes).with_context(|| format!("cannot write {}", path.display()))
    };
    // Trajectories: one file per robot; a comment names the merged map of each of its epochs.
    for robot in &s.robots {
        let mut text = String::new();
        for m in s.maps.iter().filter(|m| m.id.robot == robot.robot) {
            writeln!(text, "# epoch {} in merged map {}/{}", m.id.epoch, m.merged.robot, m.merged.epoch)?;
        }
        let mut traj = Trajectory::new();
        for k in s.keyframes.iter().filter(|k| k.key.robot == robot.robot) {
            traj.push(k.stamp, k.t_world_cam).with_context(|| format!("robot {}: trajectory", robot.robot))?;
        }
        let mut bytes = text.into_bytes();
        write_tum_to(&mut bytes, &traj)?;
        write(&format!("{}.txt", robot.robot), &bytes)?;
    }
    let mut csv = String::from(
        "from_robot,from_epoch,from_seq,to_robot,to_epoch,to_seq,inliers,inter_robot,status,tx,ty,tz,qx,qy,qz,qw\n",
    );
    for l in &s.loops {
        let t = l.t_from_to.translation.vector;
        let q = l.t_from_to.rotation.coords;
        writeln!(
            csv,
            "{},{},{},{},{},{},{},{},{},{:.6},{:.6},{:.6},{:.9},{:.9},{:.9},{:.9}",
            l.from.robot,
            l.from.epoch,
            l.from.seq,
            l.to.robot,
            l.to.epoch,
            l.to.seq,
            l.inliers,
            l.inter_robot,
            l.status.as_str(),
            t.x,
            t.y,
            t.z,
            q.x,
            q.y,
            q.z,
            q.w
        )?;
    }
    write("loops.csv", csv.as_bytes())?;
    // Points coloured by robot.
    let cloud = PointCloud {
        points: s.points.iter().map(|p| p.p).collect(),
        colors: Some(s.points.iter().map(|p| af_common::ply::robot_color(usize::from(p.robot))).collect()),
    };
    save_ply(dir.join("map.ply"), &cloud, PlyFormat::BinaryLittleEndian, PlyScalar::Float)?;
    let json = serde_json::to_vec(s).context("cannot serialise the snapshot")?;
    write("snapshot.json", &json)
}
