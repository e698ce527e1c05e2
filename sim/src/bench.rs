//! `af-sim bench`: rendering frames per second at the device resolution and the audio real-time factor, each
//! against a single-thread baseline measured in the same run.

use std::time::Instant;

use crate::audio::AudioScene;
use crate::dataset::{self, PngData};
use crate::render::Renderer;
use crate::scenario::LoadedScenario;
use crate::world::World;
use crate::SimError;

/// Bench figures.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub threads: usize,
    pub fps: f64,
    pub fps_one_thread: f64,
    /// PNG encoding of one frame's colour, depth and mask, milliseconds.
    pub png_ms: f64,
    pub audio_seconds: f64,
    pub sources: usize,
    pub channels: usize,
    pub signal_seconds: f64,
    /// Seconds of audio for one array (all the sources it hears, noise included) per second of compute.
    pub audio_rtf: f64,
    pub audio_rtf_one_thread: f64,
}

/// Runs the benchmark on a scenario: `frames` frames of robot 0 spread over the scenario, then robot 0's whole
/// recording.
pub fn run(loaded: &LoadedScenario, frames: usize, seed: u64) -> Result<BenchReport, SimError> {
    let world = World::build(loaded, seed)?;
    let threads = world.scenario.render.threads;
    let dur = world.scenario.duration;
    let times: Vec<f64> = (0..frames).map(|k| dur * (k as f64 + 0.5) / frames as f64).collect();
    let time_render = |r: &Renderer| {
        // One warm-up frame touches the textures.
        let _ = r.render_robot(0, 0, times[0]);
        let t0 = Instant::now();
        for (k, &t) in times.iter().enumerate() {
            std::hint::black_box(r.render_robot(0, k as u64, t));
        }
        frames as f64 / t0.elapsed().as_secs_f64()
    };
    let fps = time_render(&Renderer::new(&world));
    let fps_one_thread = time_render(&Renderer::new(&world).with_threads(1));

    let frame = Renderer::new(&world).render_robot(0, 0, times[0]);
    let dir = std::env::temp_dir().join(format!("af-sim-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|source| SimError::Io { path: dir.clone(), source })?;
    let reps = 10;
    let t0 = Instant::now();
    for _ in 0..reps {
        dataset::write_png(&dir.join("rgb.png"), frame.width, frame.height, PngData::Rgb8(&frame.rgb))?;
        dataset::write_png(&dir.join("depth.png"), frame.width, frame.height, PngData::Grey16(&frame.depth))?;
        dataset::write_png(&dir.join("mask.png"), frame.width, frame.height, PngData::Grey8(&frame.mask))?;
    }
    let png_ms = t0.elapsed().as_secs_f64() * 1e3 / reps as f64;
    let _ = std::fs::remove_dir_all(&dir);

    let t0 = Instant::now();
    let scene = AudioScene::new(&world, loaded)?;
    let signal_seconds = t0.elapsed().as_secs_f64();
    let time_audio = |threads: usize| {
        let t0 = Instant::now();
        std::hint::black_box(scene.record(0, threads));
        dur / t0.elapsed().as_secs_f64()
    };
    let audio_rtf = time_audio(threads);
    let audio_rtf_one_thread = time_audio(1);
    let cam = world.device.camera;
    Ok(BenchReport {
        width: cam.width,
        height: cam.height,
        frames,
        threads,
        fps,
        fps_one_thread,
        png_ms,
        audio_seconds: dur,
        sources: scene.heard_by(0).len(),
        channels: world.device.microphones.positions.len(),
        signal_seconds,
        audio_rtf,
        audio_rtf_one_thread,
    })
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "render {}x{}: {:.1} RGB-D frames/s on {} threads ({:.1} on 1 thread, x{:.2}); {} frames",
            self.width,
            self.height,
            self.fps,
            self.threads,
            self.fps_one_thread,
            self.fps / self.fps_one_thread,
            self.frames
        )?;
        writeln!(f, "png encode (rgb + depth + mask): {:.1} ms per frame", self.png_ms)?;
        writeln!(
            f,
            "audio: {:.1} s for robot 0 ({} sources, {} channels): real-time factor {:.1} on {} threads ({:.1} on 1 thread); source signals {:.2} s",
            self.audio_seconds, self.sources, self.channels, self.audio_rtf, self.threads, self.audio_rtf_one_thread, self.signal_seconds
        )
    }
}
