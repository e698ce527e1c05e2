//! The worst-case throughput benchmark behind `af-agent ssl-bench` and the criterion bench: the full pipeline
//! on one thread on a generated 7-channel broadband plane wave (every bin speech in nearly every frame).

use std::time::Instant;

use crate::config::SslConfig;
use crate::error::Result;
use crate::geometry::ArrayGeometry;
use crate::localizer::{FrameStatus, Localizer};
use crate::synth;

/// What one benchmark run measured.
#[derive(Debug, Clone, Copy)]
pub struct BenchReport {
    pub audio_s: f64,
    pub wall_s: f64,
    /// Seconds of audio processed per second of wall time.
    pub rtf: f64,
    pub mics: usize,
    pub bins: usize,
    pub taps: usize,
    pub directions: usize,
    pub frames: u64,
    /// Fraction of frames that updated the weights, and mean fraction of speech bins over all frames.
    pub updated_fraction: f64,
    pub speech_bin_fraction: f64,
    /// CPU time of the processing thread, where the platform reports it.
    pub cpu_s: Option<f64>,
    /// The SIMD path used.
    pub isa: &'static str,
}

/// CPU time consumed by the calling thread (Linux: /proc/thread-self/stat, in clock ticks of 10 ms).
pub fn thread_cpu_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are the 12th and 13th of them.
    let rest = stat.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// The Azure Kinect layout (centre + six on a 40 mm circle), the benchmark's array.
pub fn bench_geometry() -> ArrayGeometry {
    // Constant, valid layout: construction cannot fail.
    ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap_or_else(|e| unreachable!("{e}"))
}

/// Generate `seconds` of the benchmark signal for `geometry`.
pub fn bench_signal(geometry: &ArrayGeometry, cfg: &SslConfig, seconds: f64) -> Vec<Vec<f32>> {
    synth::broadband_bench_signal(geometry, seconds, cfg.sample_rate_hz as f64, cfg.speed_of_sound, 7)
        .into_iter()
        .map(|c| c.into_iter().map(|v| (0.1 * v) as f32).collect())
        .collect()
}

/// Run the localiser over `signal` (planar) and time it.
pub fn run(geometry: &ArrayGeometry, cfg: &SslConfig, signal: &[Vec<f32>]) -> Result<BenchReport> {
    let mut loc = Localizer::new(geometry.clone(), cfg.clone())?;
    let chans: Vec<&[f32]> = signal.iter().map(|c| c.as_slice()).collect();
    let (mut frames, mut updated, mut speech) = (0u64, 0u64, 0usize);
    let bins = loc.derived().bins;
    let cpu0 = thread_cpu_s();
    let start = Instant::now();
    // 10 ms chunks, as a live capture callback would deliver them.
    let chunk = cfg.sample_rate_hz as usize / 100;
    let len = chans.first().map_or(0, |c| c.len());
    let mut t = 0;
    while t < len {
        let end = (t + chunk).min(len);
        let part: Vec<&[f32]> = chans.iter().map(|c| &c[t..end]).collect();
        loc.push_planar(&part, |f| {
            frames += 1;
            speech += f.speech_bins;
            updated += (f.status == FrameStatus::Updated) as u64;
        })?;
        t = end;
    }
    let wall_s = start.elapsed().as_secs_f64();
    let cpu_s = cpu0.zip(thread_cpu_s()).map(|(a, b)| b - a);
    let audio_s = len as f64 / cfg.sample_rate_hz as f64;
    Ok(BenchReport {
        audio_s,
        wall_s,
        rtf: audio_s / wall_s,
        mics: geometry.len(),
        bins,
        taps: cfg.ctf_taps,
        directions: cfg.directions,
        frames,
        updated_fraction: updated as f64 / frames.max(1) as f64,
        speech_bin_fraction: speech as f64 / (frames.max(1) * bins as u64) as f64,
        cpu_s,
        isa: loc.isa_name(),
    })
}
