//! Test support: a small image-source room simulator, real or generated speech, scoring helpers, and the
//! SRP-PHAT comparison.
#![allow(dead_code)]

use af_ssl::geometry::{angle_diff_deg, candidate_azimuths_deg};
use af_ssl::srp::SrpPhat;
use af_ssl::synth::{self, Noise};
use af_ssl::{ArrayGeometry, FrameStatus, Localizer, Peak, SslConfig};
use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;

pub const FS: f64 = 16_000.0;
pub const C: f64 = 343.0;

pub fn kinect() -> ArrayGeometry {
    ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap()
}

/// One frame of the tracker's output, copied out of the callback.
#[derive(Debug, Clone)]
pub struct Out {
    pub time_s: f64,
    pub status: FrameStatus,
    pub peaks: Vec<Peak>,
    pub weights: Vec<f64>,
}

pub fn run_dprtf(geometry: &ArrayGeometry, channels: &[Vec<f64>]) -> Vec<Out> {
    run_dprtf_with(geometry, channels, tracked())
}

pub fn run_dprtf_with(geometry: &ArrayGeometry, channels: &[Vec<f64>], cfg: SslConfig) -> Vec<Out> {
    let mut loc = Localizer::new(geometry.clone(), cfg).unwrap();
    let ch: Vec<&[f64]> = channels.iter().map(|c| c.as_slice()).collect();
    let mut out = Vec::new();
    loc.push_planar(&ch, |f| {
        out.push(Out { time_s: f.time_s, status: f.status, peaks: f.peaks().to_vec(), weights: f.weights().to_vec() })
    })
    .unwrap();
    out
}

/// SRP-PHAT peaks per frame: (time, top peaks as azimuths in degrees, strongest first).
pub fn run_srp(geometry: &ArrayGeometry, channels: &[Vec<f64>], n: usize) -> Vec<(f64, Vec<f64>)> {
    let mut srp = SrpPhat::new(geometry, &SslConfig::default()).unwrap();
    let az = srp.azimuths_deg().to_vec();
    let ch: Vec<&[f64]> = channels.iter().map(|c| c.as_slice()).collect();
    let mut out = Vec::new();
    srp.push_planar(&ch, |f| out.push((f.time_s, f.top_peaks(n).iter().map(|p| az[p.0]).collect()))).unwrap();
    out
}

/// A dry source signal of `seconds`: real CMU ARCTIC speech from AF_DATA when present (utterances chained,
/// leading and trailing silence kept), generated speech-like signal otherwise. `which` picks the utterances.
pub fn speech(seconds: f64, which: usize) -> (Vec<f64>, &'static str) {
    const FILES: [&str; 7] = [
        "audio/speech/cmu_arctic_us_aew_a0001.wav",
        "audio/speech/cmu_arctic_us_axb_a0004.wav",
        "audio/speech/arctic_a0010.wav",
        "audio/speech/cmu_arctic_us_aew_a0002.wav",
        "audio/speech/cmu_arctic_us_axb_a0005.wav",
        "audio/speech/cmu_arctic_us_aew_a0003.wav",
        "audio/speech/cmu_arctic_us_axb_a0006.wav",
    ];
    let n = (seconds * FS) as usize;
    let mut out = Vec::with_capacity(n);
    let mut i = which;
    while out.len() < n {
        let Some(path) = af_common::data::data_path(FILES[i % FILES.len()]) else {
            return (synth::speech_like(seconds, FS, 100 + which as u64), "generated speech-like");
        };
        let audio = af_ssl::Audio::read_wav(&path).unwrap().resampled(FS as u32).unwrap();
        out.extend_from_slice(&audio.channels[0]);
        i += 1;
    }
    out.truncate(n);
    let r = synth::rms(&out);
    out.iter_mut().for_each(|v| *v /= r);
    (out, "CMU ARCTIC speech")
}

/// Frames in which the dry source is active: its energy over the frame's window exceeds 1 % of the mean.
pub fn active_mask(src: &[f64], times: &[f64], onset: usize) -> Vec<bool> {
    let win = 256usize;
    let mean = src.iter().map(|v| v * v).sum::<f64>() / src.len() as f64;
    times
        .iter()
        .map(|&t| {
            let c = (t * FS) as i64 - onset as i64;
            let (a, b) = ((c - win as i64 / 2).max(0) as usize, ((c + win as i64 / 2).max(0) as usize).min(src.len()));
            if a >= b {
                return false;
            }
            let e = src[a..b].iter().map(|v| v * v).sum::<f64>() / (b - a) as f64;
            e > 0.01 * mean
        })
        .collect()
}

/// Angular error of the strongest peak, if any.
pub fn top_error(peaks: &[Peak], truth: f64) -> Option<f64> {
    peaks.first().map(|p| angle_diff_deg(p.azimuth_deg, truth))
}

/// Error of the peak nearest to `truth`, if any.
pub fn nearest_error(peaks: &[Peak], truth: f64) -> Option<f64> {
    peaks.iter().map(|p| angle_diff_deg(p.azimuth_deg, truth)).min_by(|a, b| a.total_cmp(b))
}

pub fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Shoebox room for the image-source method, with one reflection coefficient for every wall.
pub struct Room {
    pub size: [f64; 3],
    pub rt60: f64,
    pub beta: f64,
}

/// RT60 from the T20 slope (-5 to -25 dB) of the Schroeder energy decay curve.
pub fn t20_rt60(h: &[f64]) -> f64 {
    let mut edc: Vec<f64> = h
        .iter()
        .rev()
        .scan(0.0, |acc, v| {
            *acc += v * v;
            Some(*acc)
        })
        .collect();
    edc.reverse();
    let db = |i: usize| 10.0 * (edc[i] / edc[0]).log10();
    let t5 = (0..edc.len()).find(|&i| db(i) <= -5.0).unwrap() as f64 / FS;
    let t25 = (0..edc.len()).find(|&i| db(i) <= -25.0).unwrap() as f64 / FS;
    3.0 * (t25 - t5)
}

impl Room {
    /// A room whose image-source RIRs decay with the requested RT60: start from Sabine's absorption and correct
    /// the reflection coefficient by the measured T20 (an image-source shoebox rings longer than Sabine predicts).
    pub fn calibrated(size: [f64; 3], rt60: f64) -> Self {
        let [lx, ly, lz] = size;
        let (v, s) = (lx * ly * lz, 2.0 * (lx * ly + lx * lz + ly * lz));
        let alpha = (0.161 * v / (s * rt60)).min(0.99);
        let mut room = Room { size, rt60, beta: (1.0 - alpha).sqrt() };
        let (src, mic) = ([0.3 * lx, 0.6 * ly, 0.45 * lz], [0.55 * lx, 0.35 * ly, 0.4 * lz]);
        for _ in 0..3 {
            let h = room.rirs(src, &[mic], (1.3 * rt60 * FS) as usize).remove(0);
            let measured = t20_rt60(&h);
            // Decay rate is proportional to -ln(beta).
            room.beta = (room.beta.ln() * measured / rt60).exp();
        }
        room
    }

    /// Room impulse responses from `src` to each microphone at `mics` (room coordinates), `len` samples, by the
    /// image-source method (Allen & Berkley) with fractional-delay (Hann-windowed sinc) taps.
    pub fn rirs(&self, src: [f64; 3], mics: &[[f64; 3]], len: usize) -> Vec<Vec<f64>> {
        let beta = self.beta;
        let max_dist = len as f64 / FS * C;
        let l = self.size;
        let n_max: Vec<i64> = l.iter().map(|d| (max_dist / (2.0 * d)).ceil() as i64 + 1).collect();
        // 16-tap interpolation for reflections, 32 for the direct path. sin(pi (idx - t)) only changes sign from
        // tap to tap and the Hann window splits by the angle-sum formula, so each image costs one sin and cos.
        let mut out = vec![vec![0.0; len]; mics.len()];
        let table = |half: i64| -> Vec<(f64, f64)> {
            (-half + 1..=half).map(|i| (std::f64::consts::PI * i as f64 / half as f64).sin_cos()).collect()
        };
        let (tab8, tab16) = (table(8), table(16));
        let mut add = |m: usize, t: f64, g: f64, half: i64| {
            let tab = if half == 8 { &tab8 } else { &tab16 };
            let base = t.floor() as i64;
            let frac = t - base as f64;
            let s0 = (std::f64::consts::PI * frac).sin();
            let (sw, cw) = (std::f64::consts::PI * frac / half as f64).sin_cos();
            for i in -half + 1..=half {
                let idx = base + i;
                if idx < 0 || idx >= len as i64 {
                    continue;
                }
                let x = i as f64 - frac;
                // sin(pi (i - frac)) = (-1)^(i+1) sin(pi frac)
                let sin_pix = if i.rem_euclid(2) == 0 { -s0 } else { s0 };
                let sinc = if x.abs() < 1e-9 { 1.0 } else { sin_pix / (std::f64::consts::PI * x) };
                let (si, ci) = tab[(i + half - 1) as usize];
                let w = 0.5 + 0.5 * (ci * cw + si * sw);
                out[m][idx as usize] += g * sinc * w;
            }
        };
        for nx in -n_max[0]..=n_max[0] {
            for ny in -n_max[1]..=n_max[1] {
                for nz in -n_max[2]..=n_max[2] {
                    for px in 0..2i64 {
                        for py in 0..2i64 {
                            for pz in 0..2i64 {
                                let img = [
                                    (1 - 2 * px) as f64 * src[0] + 2.0 * nx as f64 * l[0],
                                    (1 - 2 * py) as f64 * src[1] + 2.0 * ny as f64 * l[1],
                                    (1 - 2 * pz) as f64 * src[2] + 2.0 * nz as f64 * l[2],
                                ];
                                let refl = (nx - px).abs()
                                    + nx.abs()
                                    + (ny - py).abs()
                                    + ny.abs()
                                    + (nz - pz).abs()
                                    + nz.abs();
                                let gain_r = beta.powi(refl as i32);
                                for (m, mic) in mics.iter().enumerate() {
                                    let d = ((img[0] - mic[0]).powi(2)
                                        + (img[1] - mic[1]).powi(2)
                                        + (img[2] - mic[2]).powi(2))
                                    .sqrt();
                                    if d > max_dist {
                                        continue;
                                    }
                                    let g = gain_r / (4.0 * std::f64::consts::PI * d.max(0.05));
                                    add(m, d / C * FS, g, if refl == 0 { 16 } else { 8 });
                                }
                            }
                        }
                    }
                }
            }
        }
        out
    }
}

/// Linear convolution by FFT.
pub fn convolve(x: &[f64], h: &[f64]) -> Vec<f64> {
    let n = (x.len() + h.len()).next_power_of_two();
    let mut planner = FftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(n);
    let inv = planner.plan_fft_inverse(n);
    let mut a: Vec<Complex64> = (0..n).map(|i| Complex64::new(x.get(i).copied().unwrap_or(0.0), 0.0)).collect();
    let mut b: Vec<Complex64> = (0..n).map(|i| Complex64::new(h.get(i).copied().unwrap_or(0.0), 0.0)).collect();
    fwd.process(&mut a);
    fwd.process(&mut b);
    a.iter_mut().zip(&b).for_each(|(u, v)| *u *= v);
    inv.process(&mut a);
    a.iter().take(x.len()).map(|v| v.re / n as f64).collect()
}

/// Reverberant microphone signals of `src` placed at azimuth `az_deg`, distance `dist` from an array centred
/// at `centre` (the mic frame's axes are the room's).
pub fn reverberant(
    room: &Room,
    geometry: &ArrayGeometry,
    centre: [f64; 3],
    az_deg: f64,
    dist: f64,
    src: &[f64],
) -> Vec<Vec<f64>> {
    let a = az_deg.to_radians();
    let s = [centre[0] + dist * a.cos(), centre[1] + dist * a.sin(), centre[2]];
    let mics: Vec<[f64; 3]> =
        geometry.positions().iter().map(|p| [centre[0] + p[0], centre[1] + p[1], centre[2] + p[2]]).collect();
    let len = (room.rt60 * 1.2 * FS) as usize;
    room.rirs(s, &mics, len).iter().map(|h| convolve(src, h)).collect()
}

/// `lead` seconds of silence before `src`.
pub fn delayed(src: &[f64], lead: f64) -> Vec<f64> {
    let mut v = vec![0.0; (lead * FS) as usize];
    v.extend_from_slice(src);
    v
}

pub fn azimuths() -> Vec<f64> {
    candidate_azimuths_deg(72)
}

pub fn noise(seed: u64) -> Noise {
    Noise::new(seed)
}

/// The shipped constants with the tracker (issue 18) switched on: what these accuracy tests measure.
pub fn tracked() -> SslConfig {
    let mut cfg = SslConfig::default();
    cfg.tracker.enabled = true;
    cfg
}
