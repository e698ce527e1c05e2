//! Scenario to dataset: renders every robot's frames, simulates every robot's recording, writes the folders.

use std::path::Path;
use std::sync::mpsc;
use std::time::Instant;

use af_common::config::{
    Calibration, CameraIntrinsics, FleetConfig, FleetRobot, MicArrayConfig, PoseConfig, RobotConfig,
};
use af_common::dataset::{DatasetWriter, DepthImage, SourceRow, write_fleet_config};
use image::{GrayImage, RgbImage};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Isometry3, Point3};

use crate::SimError;
use crate::audio::{self, AudioScene};
use crate::geometry::Owner;
use crate::render::{Frame, Renderer};
use crate::rng::{self, Purpose};
use crate::scenario::LoadedScenario;
use crate::world::World;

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
        rows.push(source_row(t, &s.name, &p, &t_mic_world, &t_cam_world, cam));
    }
    rows
}

/// The `sources.csv` row of source `name` at world point `p`, seen at time `t` by an array at `T_mic_world`
/// whose colour camera (intrinsics `cam`) is at `T_cam_world`.
pub fn source_row(
    t: f64,
    name: &str,
    p: &Point3<f64>,
    t_mic_world: &Isometry3<f64>,
    t_cam_world: &Isometry3<f64>,
    cam: &CameraIntrinsics,
) -> SourceRow {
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
    SourceRow { time: t, source: name.to_string(), azimuth_deg: az, distance_m: q.coords.norm(), in_view }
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

pub(crate) fn bar(show: bool, len: u64, what: &str) -> ProgressBar {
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

/// A rendered frame on its way to the dataset writer.
pub struct FrameOut {
    pub stamp: f64,
    pub frame: Frame,
    pub t_world_cam: Isometry3<f64>,
    pub sources: Vec<SourceRow>,
}

/// Writes one frame with af-common's dataset writer (the format lives there).
pub fn write_frame(w: &mut DatasetWriter, f: FrameOut, depth_scale: f64) -> Result<(), SimError> {
    let (wd, ht) = (f.frame.width as u32, f.frame.height as u32);
    let bad = |what: &str| SimError::Write {
        path: w.dir().to_path_buf(),
        message: format!("{what} buffer has the wrong size"),
    };
    let rgb = RgbImage::from_raw(wd, ht, f.frame.rgb).ok_or_else(|| bad("colour"))?;
    // Raw units to metres and back in the writer is exact: raw / scale as f32 rounds back to raw.
    let metres = f.frame.depth.iter().map(|&r| if r == 0 { 0.0 } else { (r as f64 / depth_scale) as f32 }).collect();
    let depth = DepthImage::from_vec(wd, ht, metres).ok_or_else(|| bad("depth"))?;
    let mask = GrayImage::from_raw(wd, ht, f.frame.mask).ok_or_else(|| bad("mask"))?;
    w.write_frame(f.stamp, &rgb, &depth, Some(&f.t_world_cam))?;
    w.write_mask(f.stamp, &mask)?;
    w.write_sources(&f.sources)?;
    Ok(())
}

/// Generates the dataset of a scenario into `out` (one folder per robot and `fleet.toml`, written with
/// [`af_common::dataset::DatasetWriter`]). The robot folders must not hold datasets already.
pub fn generate(loaded: &LoadedScenario, out: &Path, opts: &Options) -> Result<Summary, SimError> {
    let world = World::build(loaded, opts.seed)?;
    std::fs::create_dir_all(out).map_err(|source| SimError::Io { path: out.to_path_buf(), source })?;
    let sc = &world.scenario;
    let threads = sc.render.threads;
    let depth_scale = world.device.depth.scale;

    // Sound first: the CSV needs to know when each source is audible.
    let t_audio = Instant::now();
    let scene = AudioScene::new(&world, loaded)?;
    let pairs: u64 = (0..world.robots.len()).map(|r| scene.heard_by(r).len() as u64).sum();
    let audio_bar = bar(opts.progress, pairs, "audio");
    let mut recordings = Vec::new();
    for r in 0..world.robots.len() {
        let rec = scene.record(r, threads);
        audio_bar.inc(scene.heard_by(r).len() as u64);
        recordings.push(audio::interleave_full_scale(&rec));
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
    for (r, robot) in world.robots.iter().enumerate() {
        let writer = DatasetWriter::create(out.join(&robot.id), &calibration(&world, r))?;
        // Encoding and writing run beside the renderer, a frame or two behind.
        let (tx, rx) = mpsc::sync_channel::<FrameOut>(2);
        let mut fractions = Vec::with_capacity(times[r].len());
        let mut writer = std::thread::scope(|s| -> Result<DatasetWriter, SimError> {
            let handle = s.spawn(move || -> Result<DatasetWriter, SimError> {
                let mut w = writer;
                for f in rx {
                    write_frame(&mut w, f, depth_scale)?;
                }
                Ok(w)
            });
            for (k, &t) in times[r].iter().enumerate() {
                let frame = renderer.render_robot(r, k as u64, t);
                fractions.push(frame.dynamic_fraction());
                let out = FrameOut {
                    stamp: t,
                    frame,
                    t_world_cam: world.t_world_cam(r, t),
                    sources: source_rows(&world, &scene, r, t),
                };
                // A send fails only when the writer stopped on an error, which the join reports.
                if tx.send(out).is_err() {
                    break;
                }
                frames_bar.inc(1);
            }
            drop(tx);
            match handle.join() {
                Ok(res) => res,
                Err(p) => std::panic::resume_unwind(p),
            }
        })?;
        writer.write_audio(0.0, &recordings[r].0)?;
        writer.finish()?;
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
    }
    frames_bar.finish_and_clear();
    let render_seconds = t_render.elapsed().as_secs_f64();
    write_fleet_config(out, &FleetConfig { name: sc.name.clone(), known_starts: false, robots: fleet_robots })?;
    Ok(Summary { robots: summaries, render_seconds, audio_seconds, speech_from: scene.speech_source.clone() })
}
