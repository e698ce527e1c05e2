//! What each robot's microphone array records: every source through the room (image sources, diffuse tail,
//! motion of sources and array), a diffuse background, the microphones' self-noise, then 16-bit conversion.

pub mod acoustics;
pub mod signals;

use std::f64::consts::PI;

use nalgebra::{DMatrix, Point3, Vector3};
use rustfft::FftPlanner;
use rustfft::num_complex::Complex;

use crate::geometry::Owner;
use crate::rng::{self, Purpose};
use crate::scenario::{AudioConfig, LoadedScenario, SourceKind};
use crate::world::{Source, World};
use crate::{SimError, par};
use acoustics::{PairGeometry, Room};
use signals::{Host, SpeechBank};

/// The sound scene of a world: the room model and every source's dry signal over the whole scenario.
pub struct AudioScene<'w> {
    pub world: &'w World,
    pub room: Room,
    pub fs: f64,
    /// Samples in a recording.
    pub len: usize,
    /// Dry signal of `world.sources[i]`, pascals at 1 m.
    pub signals: Vec<Vec<f64>>,
    /// Where the speech came from: recordings (their folder) or synthesis (`None`).
    pub speech_source: Option<std::path::PathBuf>,
}

struct Pair<'a> {
    world: &'a World,
    source: &'a Source,
    robot: usize,
    mics: &'a [Point3<f64>],
}

impl PairGeometry for Pair<'_> {
    fn source(&self, t: f64) -> Point3<f64> {
        self.world.source_position(self.source, t)
    }
    fn mics(&self, t: f64) -> Vec<Point3<f64>> {
        let t_world_mic = self.world.t_world_mic(self.robot, t);
        self.mics.iter().map(|p| t_world_mic * p).collect()
    }
}

impl<'w> AudioScene<'w> {
    /// Builds the room and generates every source signal (in parallel over sources).
    pub fn new(world: &'w World, loaded: &LoadedScenario) -> Result<Self, SimError> {
        let a = &world.scenario.audio;
        let fs = a.sample_rate as f64;
        let room = Room::new(world.scenario.room.size, a.rt60, a.speed_of_sound, fs, a.early_ms * 1e-3);
        let len = (world.scenario.duration * fs).round() as usize;
        let needs_speech = world.sources.iter().any(|s| s.config.kind == SourceKind::Speech);
        let dir = match &a.speech_dir {
            Some(d) => Some(loaded.base_dir.join(d)),
            None if needs_speech => af_common::data::locate("audio/speech"),
            None => None,
        };
        let bank = match &dir {
            Some(d) if needs_speech => SpeechBank::load(d, a.sample_rate)?,
            _ => SpeechBank::default(),
        };
        let speech_source = (!bank.utterances.is_empty()).then(|| dir.clone()).flatten();
        let threads = world.scenario.render.threads;
        let seed = world.seed;
        let signals = par::map(&world.sources, threads, |i, s| -> Result<Vec<f64>, SimError> {
            let speed = |t: f64| world.host_speed_fraction(s, t);
            let host = Host { speed: &speed };
            if s.config.kind == SourceKind::Wav {
                let file = s.config.file.as_deref().unwrap_or(std::path::Path::new(""));
                let path = loaded.resolve(file).ok_or_else(|| SimError::Audio {
                    path: file.to_path_buf(),
                    message: format!("source {}: file not found next to the scenario or in the data folder", s.name),
                })?;
                let rec = signals::read_mono(&path, a.sample_rate)?;
                return Ok(signals::from_recording(&s.config, &rec, len, fs));
            }
            signals::generate(&s.config, i as u64, len, fs, seed, &host, &bank)
                .map_err(|message| SimError::Audio { path: loaded.path.clone(), message })
        });
        let signals = signals.into_iter().collect::<Result<Vec<_>, _>>()?;
        Ok(Self { world, room, fs, len, signals, speech_source })
    }

    /// Microphone positions in the mic frame, in channel order.
    pub fn mic_positions(&self) -> Vec<Point3<f64>> {
        self.world.device.microphones.positions_in_channel_order().into_iter().map(Point3::from).collect()
    }

    /// Sources that robot `robot`'s array hears.
    pub fn heard_by(&self, robot: usize) -> Vec<usize> {
        let ego = self.world.scenario.audio.ego_noise;
        (0..self.world.sources.len()).filter(|&i| ego || self.world.sources[i].host != Owner::Robot(robot)).collect()
    }

    /// Sound pressure at robot `robot`'s microphones from sources `which` only (no noise), pascals.
    pub fn propagate_sources(&self, robot: usize, which: &[usize], threads: usize) -> Vec<Vec<f64>> {
        let mics = self.mic_positions();
        let rel: Vec<Vector3<f64>> = mics.iter().map(|p| p.coords).collect();
        let block = self.world.scenario.audio.block;
        let parts = par::map(which, threads, |_, &i| {
            let src = &self.world.sources[i];
            let pair = Pair { world: self.world, source: src, robot, mics: &mics };
            let tail = self.room.tail(&rel, self.world.seed, ((robot as u64) << 20) | i as u64);
            acoustics::propagate(&self.room, block, &self.signals[i], &pair, &tail)
        });
        let mut out = vec![vec![0.0f64; self.len]; mics.len()];
        for part in parts {
            for (o, p) in out.iter_mut().zip(part) {
                for (a, b) in o.iter_mut().zip(p) {
                    *a += b as f64;
                }
            }
        }
        out
    }

    /// The digital recording of robot `robot`: channels in [-1, 1] (full scale), before 16-bit rounding.
    pub fn record(&self, robot: usize, threads: usize) -> Vec<Vec<f64>> {
        let mut p = self.propagate_sources(robot, &self.heard_by(robot), threads);
        let rel: Vec<Vector3<f64>> = self.mic_positions().iter().map(|q| q.coords).collect();
        digitise(&mut p, &rel, &self.world.scenario.audio, self.world.seed, robot as u64);
        p
    }

    /// Whether source `i` is audible at time `t` (within 30 dB of its level over the last 200 ms).
    pub fn audible(&self, i: usize, t: f64) -> bool {
        signals::audible(&self.signals[i], &self.world.sources[i].config, self.fs, t)
    }
}

/// Turns sound pressure `p` at microphones `mics` (array frame, channel order; pascals) into the digital
/// recording, channels in [-1, 1] (full scale) before 16-bit rounding: adds the room's diffuse background and
/// each microphone's self-noise, then scales by the full-scale level. `stream` keeps the noise of different
/// recordings (robots) of one seed independent.
pub fn digitise(p: &mut [Vec<f64>], mics: &[Vector3<f64>], a: &AudioConfig, seed: u64, stream: u64) {
    let n = p.first().map_or(0, |c| c.len());
    let ambient = diffuse_noise(mics, n, a.sample_rate as f64, a.speed_of_sound, seed, stream);
    let amb_pa = signals::spl_to_pa(a.ambient_db_spl);
    let sensor = signals::spl_to_pa(a.sensor_noise_db_spl);
    // A full-scale sine has peak 1: its RMS pressure is the full-scale level.
    let to_digital = 1.0 / (signals::spl_to_pa(a.full_scale_db_spl) * 2f64.sqrt());
    for (m, ch) in p.iter_mut().enumerate() {
        let mut r = rng::stream(seed, Purpose::SensorNoise, stream, m as u64);
        for (v, amb) in ch.iter_mut().zip(&ambient[m]) {
            *v = (*v + amb_pa * amb + sensor * rng::normal(&mut r)) * to_digital;
        }
    }
}

/// Interleaves full-scale channels as f32 for the dataset writer, clipping to [-1, 1]; returns the samples and
/// how many clipped (a scenario whose sounds clip should be quieter: clipping corrupts the phase SSL uses).
pub fn interleave_full_scale(channels: &[Vec<f64>]) -> (Vec<f32>, usize) {
    let n = channels.first().map_or(0, |c| c.len());
    let mut out = Vec::with_capacity(n * channels.len());
    let mut clipped = 0;
    for i in 0..n {
        for c in channels {
            let v = c[i];
            if v.abs() > 1.0 {
                clipped += 1;
            }
            out.push(v.clamp(-1.0, 1.0) as f32);
        }
    }
    (out, clipped)
}

/// Unit-RMS diffuse noise with a pink-like spectrum at microphones `mics` (array frame): each frequency bin of
/// each frame is drawn with the spatial coherence of a spherically isotropic field, sin(k d) / (k d), through
/// the Cholesky factor of the coherence matrix. Frames (1024 samples, sine window, 50 % overlap) are
/// independent, so the overlap-add is stationary.
pub fn diffuse_noise(mics: &[Vector3<f64>], n: usize, fs: f64, c: f64, seed: u64, stream: u64) -> Vec<Vec<f64>> {
    let m = mics.len();
    let frame = 1024;
    let hop = frame / 2;
    let bins = frame / 2 + 1;
    let factors: Vec<DMatrix<f64>> = (0..bins)
        .map(|k| {
            let f = k as f64 * fs / frame as f64;
            let mut g = DMatrix::from_fn(m, m, |i, j| {
                let d = (mics[i] - mics[j]).norm();
                let x = 2.0 * PI * f * d / c;
                if x < 1e-9 { 1.0 } else { x.sin() / x }
            });
            for i in 0..m {
                g[(i, i)] += 1e-6;
            }
            let shape = if f < 20.0 { 0.0 } else { 1.0 / f.max(100.0).sqrt() };
            g.cholesky().map_or_else(|| DMatrix::identity(m, m), |ch| ch.l()) * shape
        })
        .collect();
    let window: Vec<f64> = (0..frame).map(|i| (PI * (i as f64 + 0.5) / frame as f64).sin()).collect();
    let inv = FftPlanner::<f64>::new().plan_fft_inverse(frame);
    let mut r = rng::stream(seed, Purpose::Ambient, stream, 0);
    let mut out = vec![vec![0.0; n + frame]; m];
    let mut spec = vec![vec![Complex::new(0.0, 0.0); frame]; m];
    let mut start = 0;
    while start < n {
        for k in 0..bins {
            let z: Vec<Complex<f64>> = (0..m).map(|_| Complex::new(rng::normal(&mut r), rng::normal(&mut r))).collect();
            let l = &factors[k];
            for i in 0..m {
                let mut v = Complex::new(0.0, 0.0);
                for j in 0..=i {
                    v += z[j] * l[(i, j)];
                }
                if k == 0 || k == frame / 2 {
                    v = Complex::new(v.re, 0.0);
                }
                spec[i][k] = v;
                if k > 0 && k < frame / 2 {
                    spec[i][frame - k] = v.conj();
                }
            }
        }
        for i in 0..m {
            let mut buf = spec[i].clone();
            inv.process(&mut buf);
            for (j, b) in buf.iter().enumerate() {
                out[i][start + j] += b.re * window[j];
            }
        }
        start += hop;
    }
    // Normalise all channels by one common factor (their mean power), keeping the coherence.
    let power: f64 = out.iter().map(|c| c[..n].iter().map(|v| v * v).sum::<f64>()).sum::<f64>() / (m * n.max(1)) as f64;
    let s = if power > 0.0 { 1.0 / power.sqrt() } else { 0.0 };
    out.into_iter().map(|c| c[..n].iter().map(|v| v * s).collect()).collect()
}
