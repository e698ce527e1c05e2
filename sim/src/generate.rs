//! Scenario to dataset: renders every robot's frames, simulates every robot's recording, writes the folders.

use std::path::Path;
use std::sync::mpsc;
use std::time::Instant;

use af_common::config::{Calibration, FleetConfig, FleetRobot, MicArrayConfig, PoseConfig, RobotConfig};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Point3;

use crate::audio::{self, AudioScene};
use crate::dataset::{self, PngData, RobotFolder, SourceRow};
use crate::geometry::Owner;
use crate::render::{Frame, Renderer};
use crate::rng::{self, Purpose};
use crate::scenario::LoadedScenario;
use crate::world::World;
use crate::SimError;

/// How to generate.
#[derive(Debug, Clone)]
pub struct Options {
    pub seed: u64,
    /// Show progress bars on the terminal.
    pub progress: bool,
}

/// What was generated.
#[derive(Debug, Clone)]
pub struct Summary {
    pub robots: Vec<RobotSummary>,
    pub render_seconds: f64,
    pub audio_seconds: f64,
    /// Folder of the speech recordings used, or `None` if speech was synthesised.
    pub speech_from: Option<std::path::PathBuf>,
}

#[derive(Debug, Clone)]
pub struct RobotSummary {
    pub id: String,
    pub frames: usize,
    /// Mean and largest fraction of the image covered by moving bodies.
    pub mean_dynamic: f64,
    pub max_dynamic: f64,
    pub clipped_samples: usize,
}

/// Frame times of robot `robot`: the camera runs at the frame rate with a random phase per robot, so
/// the robots' frames are not synchronised (their clocks are: one world clock for images and audio).
pub fn frame_times(world: &World, robot: usize) -> Vec<f64> {
    let sc = &world.scenario;
    let period = 1.0 / sc.frame_rate;
    let mut r = rng::stream(world.seed, Purpose::Clock, robot as u64, 0);
    let phase = rng::uniform(&mut r) * period;
    let n = ((sc.duration - phase) / period).floor() as usize + 1;
    (0..n).map(|k| phase + k as f64 * period).filter(|&t| t < sc.duration).collect()
}

/// Sound sources seen from robot `robot` at time `t`: every audible source not carried by the robot itself,
/// with its azimuth (mic frame, counter-clockwise from +x, (-180, 180]), distance from the array centre, and
/// whether it projects inside the colour image (in front of the camera; occlusion is not considered).
pub fn source_rows(world: &World, scene: &AudioScene, robot: usize, t: f64) -> Vec<SourceRow> {
    let t_world_mic = world.t_world_mic(robot, t);
    let t_mic_world = t_world_mic.inverse();
    let t_cam_world = world.t_world_cam(robot, t).inverse();
    let cam = &world.device.camera;
    let mut rows = Vec::new();
    for (i, s) in world.sources.iter().enumerate() {
        if s.host == Owner::Robot(robot) || !scene.audible(i, t) {
            continue;
        }
        let p: Point3<f64> = world.source_position(s, t);
        let q = t_mic_world * p;
        let mut az = q.y.atan2(q.x).to_degrees();
        if az <= -180.0 {
            az += 360.0;
        }
        let c = t_cam_world * p;
        let in_view = c.z > 0.05 && {
            let (u, v) = (cam.fx * c.x / c.z + cam.cx, cam.fy * c.y / c.z + cam.cy);
            u >= -0.5 && v >= -0.5 && u < cam.width as f64 - 0.5 && v < cam.height as f64 - 0.5
        };
        rows.push(SourceRow { time: t, source: s.name.clone(), azimuth_deg: az, distance_m: q.coords.norm(), in_view });
    }
    rows
}

/// The calibration.toml of robot `i`.
pub fn calibration(world: &World, i: usize) -> Calibration {
    let r = &world.robots[i];
    let d = &world.device;
    Calibration {
        robot: RobotConfig {
            id: r.id.clone(),
            kind: r.kind.clone(),
            footprint: r.config.footprint,
            t_base_cam: PoseConfig::from_isometry(&r.t_base_cam),
        },
        camera: d.camera,
        depth: d.depth,
        // The recording is at the simulation rate, not the device's native rate.
        microphones: Some(MicArrayConfig { sample_rate: world.scenario.audio.sample_rate, ..d.microphones.clone() }),
        t_cam_mic: Some(d.t_cam_mic),
    }
}

fn bar(show: bool, len: u64, what: &str) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let b = ProgressBar::new(len);
    let style = ProgressStyle::with_template("{prefix:>7} [{bar:40}] {pos}/{len} {msg} ({elapsed}, eta {eta})")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    b.set_style(style);
    b.set_prefix(what.to_string());
    b
}

/// Generates the dataset of a scenario into `out`.
pub fn generate(loaded: &LoadedScenario, out: &Path, opts: &Options) -> Result<Summary, SimError> {
    let world = World::build(loaded, opts.seed)?;
    std::fs::create_dir_all(out).map_err(|source| SimError::Io { path: out.to_path_buf(), source })?;
    let sc = &world.scenario;
    let origin = format!("af-sim {} scenario {}, seed {}", env!("CARGO_PKG_VERSION"), sc.name, opts.seed);
    let threads = sc.render.threads;

    // Sound first: the CSV needs to know when each source is audible.
    let t_audio = Instant::now();
    let scene = AudioScene::new(&world, loaded)?;
    let pairs: u64 = (0..world.robots.len()).map(|r| scene.heard_by(r).len() as u64).sum();
    let audio_bar = bar(opts.progress, pairs, "audio");
    let mut recordings = Vec::new();
    for r in 0..world.robots.len() {
        let rec = scene.record(r, threads);
        audio_bar.inc(scene.heard_by(r).len() as u64);
        recordings.push(audio::to_pcm16(&rec));
    }
    audio_bar.finish_and_clear();
    let audio_seconds = t_audio.elapsed().as_secs_f64();

    let times: Vec<Vec<f64>> = (0..world.robots.len()).map(|r| frame_times(&world, r)).collect();
    let total: u64 = times.iter().map(|t| t.len() as u64).sum();
    let frames_bar = bar(opts.progress, total, "render");
    let renderer = Renderer::new(&world);
    let t_render = Instant::now();
    let mut summaries = Vec::new();
    let mut fleet_robots = Vec::new();
    let mut folders = Vec::new();
    for (r, robot) in world.robots.iter().enumerate() {
        let mut folder = RobotFolder::create(out, &robot.id, &origin)?;
        let dir = folder.dir.clone();
        // PNG encoding runs beside the renderer, one frame behind.
        let (tx, rx) = mpsc::sync_channel::<(usize, Frame)>(2);
        let mut fractions = Vec::with_capacity(times[r].len());
        let writer = std::thread::scope(|s| -> Result<(), SimError> {
            let handle = s.spawn(move || -> Result<(), SimError> {
                for (k, f) in rx {
                    let [rgb, depth, mask] = RobotFolder::frame_paths(k);
                    dataset::write_png(&dir.join(rgb), f.width, f.height, PngData::Rgb8(&f.rgb))?;
                    dataset::write_png(&dir.join(depth), f.width, f.height, PngData::Grey16(&f.depth))?;
                    dataset::write_png(&dir.join(mask), f.width, f.height, PngData::Grey8(&f.mask))?;
                }
                Ok(())
            });
            for (k, &t) in times[r].iter().enumerate() {
                let frame = renderer.render_robot(r, k as u64, t);
                fractions.push(frame.dynamic_fraction());
                folder.add_frame(k, t, &world.t_world_cam(r, t), &source_rows(&world, &scene, r, t));
                if tx.send((k, frame)).is_err() {
                    break;
                }
                frames_bar.inc(1);
            }
            drop(tx);
            match handle.join() {
                Ok(res) => res,
                Err(p) => std::panic::resume_unwind(p),
            }
        });
        writer?;
        let start = times[r].first().map(|&t| world.t_world_cam(r, t));
        fleet_robots.push(FleetRobot {
            id: robot.id.clone(),
            kind: robot.kind.clone(),
            footprint: robot.config.footprint,
            folder: Some(robot.id.clone().into()),
            start: start.map(|s| PoseConfig::from_isometry(&s)),
        });
        let n = fractions.len().max(1) as f64;
        summaries.push(RobotSummary {
            id: robot.id.clone(),
            frames: times[r].len(),
            mean_dynamic: fractions.iter().sum::<f64>() / n,
            max_dynamic: fractions.iter().cloned().fold(0.0, f64::max),
            clipped_samples: recordings[r].1,
        });
        folders.push(folder);
    }
    frames_bar.finish_and_clear();
    let render_seconds = t_render.elapsed().as_secs_f64();

    let channels = world.device.microphones.positions.len() as u16;
    for (r, folder) in folders.into_iter().enumerate() {
        folder.finish(&calibration(&world, r), &recordings[r].0, channels, sc.audio.sample_rate, 0.0)?;
    }
    dataset::write_fleet(out, &FleetConfig { name: sc.name.clone(), known_starts: false, robots: fleet_robots })?;
    Ok(Summary { robots: summaries, render_seconds, audio_seconds, speech_from: scene.speech_source.clone() })
}
