//! `af-sim bench`: rendering frames per second at the device resolution and the audio real-time factor, each
//! against a single-thread baseline measured in the same run.

use std::time::Instant;

use crate::SimError;
use crate::audio::AudioScene;
use crate::generate::{self, FrameOut};
use crate::render::Renderer;
use crate::scenario::LoadedScenario;
use crate::world::World;
use af_common::dataset::DatasetWriter;

/// CPU time of this process (all threads, finished ones included) in seconds, from /proc/self/stat; `None`
/// where that is unavailable. The machine is shared, so CPU time is the figure that does not depend on load.
pub fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 14th and 15th fields overall.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // USER_HZ is 100 on every Linux ABI.
    Some(ticks / 100.0)
}

/// CPU time of the calling thread in seconds, from /proc/thread-self/schedstat (nanoseconds).
pub fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(s.split_whitespace().next()?.parse::<f64>().ok()? * 1e-9)
}

/// Wall and CPU seconds of a closure.
fn timed(f: impl FnOnce()) -> (f64, Option<f64>) {
    let (t0, c0) = (Instant::now(), cpu_seconds());
    f();
    let wall = t0.elapsed().as_secs_f64();
    (wall, c0.and_then(|c0| cpu_seconds().map(|c1| c1 - c0)))
}

/// Bench figures.
#[derive(Debug, Clone)]
pub struct BenchReport {
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    pub threads: usize,
    /// Frames per second of wall time with `threads` threads and with one.
    pub fps: f64,
    pub fps_one_thread: f64,
    /// CPU milliseconds per frame with `threads` threads and with one (None without /proc).
    pub cpu_ms: Option<f64>,
    pub cpu_ms_one_thread: Option<f64>,
    /// Single-thread CPU milliseconds per frame in binning, ray casting and shading, optics and sensors.
    pub stage_ms: [f64; 3],
    /// Writing one frame's colour, depth and mask PNGs with the dataset writer, CPU (else wall) milliseconds.
    pub png_ms: f64,
    pub audio_seconds: f64,
    pub sources: usize,
    pub channels: usize,
    /// Seconds to generate every source signal of the scenario.
    pub signal_seconds: f64,
    /// Seconds of audio for one array (all the sources it hears, noise included) per second of wall time,
    /// and per CPU second.
    pub audio_rtf: f64,
    pub audio_rtf_cpu: Option<f64>,
    pub audio_rtf_one_thread: f64,
    /// 1-minute load average when the bench ended.
    pub load: Option<f64>,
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
        let (wall, cpu) = timed(|| {
            for (k, &t) in times.iter().enumerate() {
                std::hint::black_box(r.render_robot(0, k as u64, t));
            }
        });
        (frames as f64 / wall, cpu.map(|c| 1e3 * c / frames as f64))
    };
    let (fps, cpu_ms) = time_render(&Renderer::new(&world));
    let (fps_one_thread, cpu_ms_one_thread) = time_render(&Renderer::new(&world).with_threads(1));
    // Where a single-threaded frame spends its time.
    let one = Renderer::new(&world).with_threads(1);
    let mut stages = [0.0f64; 3];
    for (k, &t) in times.iter().enumerate() {
        let mut last = thread_cpu_seconds();
        std::hint::black_box(one.render_robot_staged(0, k as u64, t, &mut |stage| {
            let now = thread_cpu_seconds();
            if let (Some(a), Some(b)) = (last, now) {
                stages[stage] += b - a;
            }
            last = now;
        }));
    }
    let stage_ms = stages.map(|s| 1e3 * s / frames as f64);

    // Writing: PNG encoding of colour, depth and mask through af-common's dataset writer.
    let frame = Renderer::new(&world).render_robot(0, 0, times[0]);
    let dir = std::env::temp_dir().join(format!("af-sim-bench-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut w = DatasetWriter::create(&dir, &generate::calibration(&world, 0))?;
    let reps = 10;
    let scale = world.device.depth.scale;
    let mut res: Result<(), SimError> = Ok(());
    let (wall, cpu) = timed(|| {
        for k in 0..reps {
            if res.is_ok() {
                let f = FrameOut {
                    stamp: k as f64,
                    frame: frame.clone(),
                    t_world_cam: world.t_world_cam(0, 0.0),
                    sources: Vec::new(),
                };
                res = generate::write_frame(&mut w, f, scale);
            }
        }
    });
    res?;
    w.finish()?;
    let png_ms = cpu.unwrap_or(wall) * 1e3 / reps as f64;
    let _ = std::fs::remove_dir_all(&dir);

    let t0 = Instant::now();
    let scene = AudioScene::new(&world, loaded)?;
    let signal_seconds = t0.elapsed().as_secs_f64();
    let time_audio = |threads: usize| {
        let (wall, cpu) = timed(|| {
            std::hint::black_box(scene.record(0, threads));
        });
        (dur / wall, cpu.map(|c| dur / c))
    };
    let (audio_rtf, audio_rtf_cpu) = time_audio(threads);
    let (audio_rtf_one_thread, _) = time_audio(1);
    let load = std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| s.split_whitespace().next()?.parse().ok());
    let cam = world.device.camera;
    Ok(BenchReport {
        width: cam.width,
        height: cam.height,
        frames,
        threads,
        fps,
        fps_one_thread,
        cpu_ms,
        cpu_ms_one_thread,
        stage_ms,
        png_ms,
        audio_seconds: dur,
        sources: scene.heard_by(0).len(),
        channels: world.device.microphones.positions.len(),
        signal_seconds,
        audio_rtf,
        audio_rtf_cpu,
        audio_rtf_one_thread,
        load,
    })
}

impl std::fmt::Display for BenchReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |v: Option<f64>| v.map_or("n/a".to_string(), |v| format!("{v:.1} ms"));
        writeln!(
            f,
            "render {}x{}, {} frames: {:.1} frames/s wall on {} threads ({} CPU per frame); {:.1} frames/s on 1 thread ({} CPU per frame); speed-up x{:.2}",
            self.width,
            self.height,
            self.frames,
            self.fps,
            self.threads,
            ms(self.cpu_ms),
            self.fps_one_thread,
            ms(self.cpu_ms_one_thread),
            self.fps / self.fps_one_thread
        )?;
        if let Some(c) = self.cpu_ms {
            writeln!(
                f,
                "render throughput: {:.1} frames per CPU-second; {:.1} frames/s on {} otherwise idle cores",
                1e3 / c,
                self.threads as f64 * 1e3 / c,
                self.threads
            )?;
        }
        writeln!(
            f,
            "render stages (1 thread, CPU per frame): binning {:.2} ms, ray casting and shading {:.1} ms, optics and sensor noise {:.1} ms",
            self.stage_ms[0], self.stage_ms[1], self.stage_ms[2]
        )?;
        writeln!(f, "dataset writing (rgb + depth + mask PNGs): {:.1} ms CPU per frame", self.png_ms)?;
        writeln!(
            f,
            "audio: robot 0, {:.1} s, {} sources, {} channels: real-time factor {:.1} wall on {} threads ({:.1} on 1 thread){}; source signals {:.2} s",
            self.audio_seconds,
            self.sources,
            self.channels,
            self.audio_rtf,
            self.threads,
            self.audio_rtf_one_thread,
            self.audio_rtf_cpu.map_or(String::new(), |r| format!(", {r:.1} per CPU-second")),
            self.signal_seconds
        )?;
        if let Some(l) = self.load {
            writeln!(f, "machine load average {l:.1} (wall-time figures shrink with load; CPU-time figures do not)")?;
        }
        Ok(())
    }
}
