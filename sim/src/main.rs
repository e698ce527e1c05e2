//! af-sim: multi-robot RGB-D and microphone-array dataset generator.
use std::path::PathBuf;

use af_common::dataset::FrameRange;
use af_sim::composite::{CompositeOptions, DEFAULT_FRAMES, MoverMode};
use af_sim::{LoadedScenario, Options, World};
use anyhow::Context;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(version, about = "Generates multi-robot RGB-D + microphone-array datasets from scenario files")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Renders and simulates a scenario into a dataset folder (one sub-folder per robot, fleet.toml at the root).
    Generate {
        /// Scenario file, e.g. configs/scenarios/demo.toml.
        #[arg(long)]
        scenario: PathBuf,
        /// Output folder (created).
        #[arg(long)]
        out: PathBuf,
        /// Random seed (default: the scenario's `seed`). The same seed gives the same bytes.
        #[arg(long)]
        seed: Option<u64>,
        /// No progress bars.
        #[arg(long)]
        quiet: bool,
    },
    /// Checks a scenario and prints its statistics: paths, occlusion by moving bodies, shared viewpoints.
    Check {
        #[arg(long)]
        scenario: PathBuf,
        #[arg(long)]
        seed: Option<u64>,
        /// Sampling interval, seconds.
        #[arg(long, default_value_t = 0.5)]
        step: f64,
        /// Also draw a top-down map of the room and the paths into this PNG.
        #[arg(long)]
        map: Option<PathBuf>,
        /// Also print every body's position and heading at this interval, seconds.
        #[arg(long)]
        timeline: Option<f64>,
    },
    /// Renders one robot's view at one time into a PNG (colour, with moving bodies tinted), for authoring.
    Snapshot {
        #[arg(long)]
        scenario: PathBuf,
        /// Robot id.
        #[arg(long)]
        robot: String,
        /// Time, seconds.
        #[arg(long)]
        time: f64,
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        seed: Option<u64>,
    },
    /// Composites a simulated walking, talking body into real 7-Scenes frames: a one-robot fleet root with
    /// oracle masks, the body's depth, array audio and the voice's true azimuths (sim/src/composite.rs).
    Composite {
        /// 7-Scenes sequence folder. Default: rgbd/7scenes-redkitchen-a in the data folder ($AF_DATA, default
        /// ../shared/data).
        #[arg(long)]
        frames: Option<PathBuf>,
        /// Only these frames of the sequence, `A-B` inclusive or `A-` (e.g. held-out frames).
        #[arg(long)]
        frames_range: Option<FrameRange>,
        /// Output fleet root (created): fleet.toml and one robot folder.
        #[arg(long)]
        out: PathBuf,
        /// Seed of the path, the texture and the speech.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// How the body uses its voice.
        #[arg(long, value_enum, default_value = "talking")]
        mover: MoverMode,
        /// Robot id of the output.
        #[arg(long, default_value = "kitchen")]
        robot: String,
        /// Device file for the microphone array and T_cam_mic.
        #[arg(long, default_value = "configs/azure_kinect.toml")]
        device: PathBuf,
        /// Folder of speech WAVs for the voice.
        #[arg(long, default_value = "configs/scenarios/speech")]
        speech: PathBuf,
        /// Height of the first camera above the floor, metres (default: measured from the depth, the lowest
        /// horizontal surface; 1.4 when none is seen).
        #[arg(long)]
        floor_below: Option<f64>,
        /// Threads.
        #[arg(long, default_value_t = 2)]
        threads: usize,
        /// No progress bars.
        #[arg(long)]
        quiet: bool,
    },
    /// Prints rendering frames per second and the audio real-time factor.
    Bench {
        #[arg(long, default_value = "configs/scenarios/demo.toml")]
        scenario: PathBuf,
        /// Frames to render.
        #[arg(long, default_value_t = 60)]
        frames: usize,
        #[arg(long)]
        seed: Option<u64>,
    },
}

fn main() -> std::process::ExitCode {
    af_common::cli::exit_code("af-sim", run(Cli::parse()))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Generate { scenario, out, seed, quiet } => {
            let loaded = LoadedScenario::load(&scenario)?;
            let seed = seed.unwrap_or(loaded.scenario.seed);
            let s = af_sim::generate(&loaded, &out, &Options { seed, progress: !quiet })
                .with_context(|| format!("generating {} into {}", scenario.display(), out.display()))?;
            for r in &s.robots {
                af_common::outln!(
                    "{}: {} frames, moving bodies cover {:.1} % of the image on average, {:.1} % at most{}",
                    r.id,
                    r.frames,
                    100.0 * r.mean_dynamic,
                    100.0 * r.max_dynamic,
                    if r.clipped_samples > 0 {
                        format!(", {} audio samples clipped", r.clipped_samples)
                    } else {
                        String::new()
                    }
                );
            }
            match &s.speech_from {
                Some(d) => af_common::outln!("speech from recordings in {}", d.display()),
                None => af_common::outln!("speech (if any) synthesised"),
            }
            af_common::outln!(
                "audio {:.1} s, rendering and writing {:.1} s; dataset in {}",
                s.audio_seconds,
                s.render_seconds,
                out.display()
            );
        }
        Command::Check { scenario, seed, step, map, timeline } => {
            let loaded = LoadedScenario::load(&scenario)?;
            let world = World::build(&loaded, seed.unwrap_or(loaded.scenario.seed))?;
            af_common::outln!(
                "{}: valid; robots: {}, people: {}, sound sources: {}",
                scenario.display(),
                world.robots.len(),
                world.people.len(),
                world.sources.len()
            );
            anyhow::ensure!(step > 0.0, "--step must be positive");
            if let Some(m) = &map {
                af_sim::map::write_map(&world, m)?;
                af_common::outln!("map written to {}", m.display());
            }
            af_common::out!("{}", af_sim::stats::compute(&world, step, 4));
            if let Some(dt) = timeline {
                anyhow::ensure!(dt > 0.0, "--timeline must be positive");
                af_common::out!("{}", af_sim::stats::timeline(&world, dt));
            }
        }
        Command::Snapshot { scenario, robot, time, out, seed } => {
            let loaded = LoadedScenario::load(&scenario)?;
            let world = World::build(&loaded, seed.unwrap_or(loaded.scenario.seed))?;
            let r = world.robots.iter().position(|x| x.id == robot).with_context(|| format!("no robot {robot}"))?;
            let f = af_sim::render::Renderer::new(&world).render_robot(r, 0, time);
            let mut rgb = f.rgb.clone();
            for (i, m) in f.mask.iter().enumerate() {
                if *m != 0 {
                    rgb[3 * i] = rgb[3 * i].saturating_add(90);
                }
            }
            let img = image::RgbImage::from_raw(f.width as u32, f.height as u32, rgb).context("frame buffer size")?;
            img.save(&out).with_context(|| format!("writing {}", out.display()))?;
            af_common::outln!(
                "{robot} at {time} s: moving bodies cover {:.1} % of the image; written to {}",
                100.0 * f.dynamic_fraction(),
                out.display()
            );
        }
        Command::Composite {
            frames,
            frames_range,
            out,
            seed,
            mover,
            robot,
            device,
            speech,
            floor_below,
            threads,
            quiet,
        } => {
            let frames = match frames {
                Some(f) => f,
                None => af_common::data::locate(DEFAULT_FRAMES).with_context(|| {
                    format!(
                        "no --frames and {DEFAULT_FRAMES} not found in the data folder (set {} or pass --frames)",
                        af_common::data::DATA_ENV
                    )
                })?,
            };
            let opts = CompositeOptions {
                range: frames_range,
                seed,
                mode: mover,
                robot_id: robot,
                floor_below,
                threads,
                progress: !quiet,
                ..CompositeOptions::new(frames.clone(), device, speech)
            };
            let s = af_sim::composite::composite(&opts, &out)
                .with_context(|| format!("compositing {} into {}", frames.display(), out.display()))?;
            af_common::outln!(
                "{}: {} frames (camera {:.2} m above the floor, gravity {:.1} deg from the cameras' mean down axis), the mover covers {:.1} % of the image on average, {:.1} % at most, at least 5 % in {} \
                 frames{}; voice audible in {:.0} % of the frames{}; {:.1} s; fleet in {}",
                opts.robot_id,
                s.frames,
                s.camera_height,
                s.gravity_vs_cameras_deg,
                100.0 * s.mean_dynamic,
                100.0 * s.max_dynamic,
                s.dynamic_frames,
                match s.visible_distance {
                    Some((a, b)) => format!(", seen at {a:.2}-{b:.2} m"),
                    None => String::new(),
                },
                100.0 * s.audible_fraction,
                if s.clipped_samples > 0 {
                    format!(", {} audio samples clipped", s.clipped_samples)
                } else {
                    String::new()
                },
                s.seconds,
                out.display()
            );
        }
        Command::Bench { scenario, frames, seed } => {
            let loaded = LoadedScenario::load(&scenario)?;
            anyhow::ensure!(frames > 0, "--frames must be positive");
            let report = af_sim::bench::run(&loaded, frames, seed.unwrap_or(loaded.scenario.seed))?;
            af_common::out!("{report}");
        }
    }
    Ok(())
}
