//! Signal generation for tests and benchmarks: far-field plane waves with exact fractional delays, moving
//! sources, speech-like and broadband sources, diffuse and sensor noise. Deterministic for a given seed.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;

use crate::geometry::ArrayGeometry;

/// Deterministic random source for the generators.
pub struct Noise {
    rng: ChaCha8Rng,
}

impl Noise {
    pub fn new(seed: u64) -> Self {
        Self { rng: ChaCha8Rng::seed_from_u64(seed) }
    }

    pub fn uniform(&mut self) -> f64 {
        self.rng.random::<f64>()
    }

    /// Standard normal (Box-Muller).
    pub fn gaussian(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    pub fn white(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| self.gaussian()).collect()
    }
}

pub fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

/// Delay `x` by `delays[m]` samples (fractional, either sign) for every output channel m, exactly for the
/// band-limited signal: a linear phase in the frequency domain over a zero-padded FFT.
pub fn fractional_delays(x: &[f64], delays: &[f64]) -> Vec<Vec<f64>> {
    let max_shift = delays.iter().fold(0.0f64, |a, d| a.max(d.abs())).ceil() as usize;
    let n = (x.len() + 2 * max_shift + 64).next_power_of_two();
    let mut planner = FftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(n);
    let inv = planner.plan_fft_inverse(n);
    let mut spec: Vec<Complex64> = (0..n).map(|i| Complex64::new(if i < x.len() { x[i] } else { 0.0 }, 0.0)).collect();
    fwd.process(&mut spec);
    delays
        .iter()
        .map(|&d| {
            let mut s: Vec<Complex64> = spec
                .iter()
                .enumerate()
                .map(|(k, v)| {
                    // Signed frequency index so the delay is a real-valued shift; Nyquist bin is left real.
                    let kk = if k <= n / 2 { k as f64 } else { k as f64 - n as f64 };
                    if k == n / 2 {
                        *v * (std::f64::consts::PI * d).cos()
                    } else {
                        *v * Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * kk * d / n as f64)
                    }
                })
                .collect();
            inv.process(&mut s);
            // A negative delay wraps to the end of the circular buffer; read it back from there.
            (0..x.len()).map(|t| s[t].re / n as f64).collect()
        })
        .collect()
}

/// Microphone signals of a far-field plane wave from azimuth `az_deg` (mic frame) carrying `src` as heard at the
/// array origin.
pub fn plane_wave(geometry: &ArrayGeometry, az_deg: f64, src: &[f64], fs: f64, c: f64) -> Vec<Vec<f64>> {
    let delays: Vec<f64> =
        (0..geometry.len()).map(|m| geometry.arrival_offset(m, az_deg.to_radians(), c) * fs).collect();
    fractional_delays(src, &delays)
}

/// A far-field source whose azimuth follows `az_deg(t)`; each sample is interpolated at its own delay with a
/// Blackman-windowed sinc (64 taps), accurate well into the band used.
pub fn moving_plane_wave(
    geometry: &ArrayGeometry,
    az_deg: impl Fn(f64) -> f64,
    src: &[f64],
    fs: f64,
    c: f64,
) -> Vec<Vec<f64>> {
    const HALF: i64 = 32;
    let mut out = vec![vec![0.0; src.len()]; geometry.len()];
    for t in 0..src.len() {
        let az = az_deg(t as f64 / fs).to_radians();
        for (m, ch) in out.iter_mut().enumerate() {
            let pos = t as f64 - geometry.arrival_offset(m, az, c) * fs;
            let base = pos.floor() as i64;
            let frac = pos - base as f64;
            let mut acc = 0.0;
            for i in -HALF + 1..=HALF {
                let idx = base + i;
                if idx < 0 || idx >= src.len() as i64 {
                    continue;
                }
                let x = i as f64 - frac;
                let sinc =
                    if x.abs() < 1e-12 { 1.0 } else { (std::f64::consts::PI * x).sin() / (std::f64::consts::PI * x) };
                let u = (x + HALF as f64) / (2.0 * HALF as f64);
                let win =
                    0.42 - 0.5 * (2.0 * std::f64::consts::PI * u).cos() + 0.08 * (4.0 * std::f64::consts::PI * u).cos();
                acc += src[idx as usize] * sinc * win;
            }
            ch[t] = acc;
        }
    }
    out
}

/// Speech-like source: syllables of 120-320 ms separated by 40-250 ms pauses, voiced ones as harmonics of a
/// gliding 90-220 Hz pitch shaped by three formants, some unvoiced (shaped noise). Unit RMS over active parts.
pub fn speech_like(seconds: f64, fs: f64, seed: u64) -> Vec<f64> {
    let n = (seconds * fs) as usize;
    let mut rng = Noise::new(seed);
    let mut out = vec![0.0; n];
    let mut t0 = (rng.uniform() * 0.1 * fs) as usize;
    while t0 < n {
        let len = ((0.12 + 0.2 * rng.uniform()) * fs) as usize;
        let voiced = rng.uniform() < 0.8;
        let f0a = 90.0 + 130.0 * rng.uniform();
        let f0b = f0a * (0.8 + 0.4 * rng.uniform());
        let formants = [
            (300.0 + 500.0 * rng.uniform(), 80.0),
            (900.0 + 1300.0 * rng.uniform(), 120.0),
            (2300.0 + 800.0 * rng.uniform(), 180.0),
        ];
        let env_gain = 0.5 + rng.uniform();
        let gain = |f: f64| formants.iter().map(|(c, b)| 1.0 / (1.0 + ((f - c) / b).powi(2))).sum::<f64>() + 0.02;
        let mut phase = 0.0;
        let mut prev = 0.0;
        for i in 0..len.min(n - t0) {
            let u = i as f64 / len as f64;
            let env = env_gain * (std::f64::consts::PI * u).sin().powf(0.6);
            let v = if voiced {
                let f0 = f0a + (f0b - f0a) * u;
                phase += 2.0 * std::f64::consts::PI * f0 / fs;
                let mut s = 0.0;
                let mut h = 1;
                while h as f64 * f0 < 4000.0 {
                    s += gain(h as f64 * f0) * (h as f64 * phase).sin();
                    h += 1;
                }
                s
            } else {
                // Pre-emphasised noise: energy toward high frequencies, as fricatives.
                let w = rng.gaussian();
                let y = w - 0.9 * prev;
                prev = w;
                0.4 * y
            };
            out[t0 + i] = env * v;
        }
        t0 += len + ((0.04 + 0.21 * rng.uniform()) * fs) as usize;
    }
    let active: Vec<f64> = out.iter().copied().filter(|v| *v != 0.0).collect();
    let r = rms(&active).max(1e-12);
    out.iter_mut().for_each(|v| *v /= r);
    out
}

/// Spatially diffuse noise: independent white noise arriving from `directions` azimuths evenly spread around the
/// array (random offset), normalised to unit RMS per channel.
pub fn diffuse_noise(
    geometry: &ArrayGeometry,
    seconds: f64,
    fs: f64,
    c: f64,
    directions: usize,
    seed: u64,
) -> Vec<Vec<f64>> {
    let n = (seconds * fs) as usize;
    let mut rng = Noise::new(seed);
    let offset = rng.uniform() * 360.0;
    let mut out = vec![vec![0.0; n]; geometry.len()];
    for d in 0..directions {
        let src = rng.white(n);
        let az = offset + 360.0 * d as f64 / directions as f64;
        let sig = plane_wave(geometry, az, &src, fs, c);
        for (o, s) in out.iter_mut().zip(sig) {
            o.iter_mut().zip(s).for_each(|(a, b)| *a += b);
        }
    }
    for o in out.iter_mut() {
        let r = rms(o).max(1e-12);
        o.iter_mut().for_each(|v| *v /= r);
    }
    out
}

/// Add `gain` times independent white noise to every channel (sensor noise).
pub fn add_sensor_noise(channels: &mut [Vec<f64>], gain: f64, seed: u64) {
    let mut rng = Noise::new(seed);
    for ch in channels.iter_mut() {
        ch.iter_mut().for_each(|v| *v += gain * rng.gaussian());
    }
}

/// Sum `b` scaled by `gain` into `a`, channel by channel, starting at sample `offset` of `a`.
pub fn mix_into(a: &mut [Vec<f64>], b: &[Vec<f64>], gain: f64, offset: usize) {
    for (x, y) in a.iter_mut().zip(b) {
        for (i, v) in y.iter().enumerate() {
            if let Some(t) = x.get_mut(offset + i) {
                *t += gain * v;
            }
        }
    }
}

/// The worst-case benchmark signal: a broadband (white) plane wave that is active in every bin, after a quiet
/// lead-in and with 0.2 s quiet gaps every 2.7 s, so that the 2.8 s minimum-tracking window always holds a noise
/// floor (a source that never pauses would look like stationary noise); every bin is then speech in about 90 % of
/// the frames. Returns planar channels.
pub fn broadband_bench_signal(geometry: &ArrayGeometry, seconds: f64, fs: f64, c: f64, seed: u64) -> Vec<Vec<f64>> {
    let n = (seconds * fs) as usize;
    let mut rng = Noise::new(seed);
    let mut src = rng.white(n);
    let lead = (0.4 * fs) as usize;
    let (period, gap) = ((2.7 * fs) as usize, (0.2 * fs) as usize);
    for (t, v) in src.iter_mut().enumerate() {
        if t < lead || (t - lead) % period >= period - gap {
            *v = 0.0;
        }
    }
    let mut out = plane_wave(geometry, 47.0, &src, fs, c);
    add_sensor_noise(&mut out, 1e-3, seed ^ 0x5eed);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fractional_delay_shifts_a_band_limited_pulse() {
        // A Gaussian pulse is (numerically) band-limited; its delayed copy must match the analytic shift.
        let n = 512;
        let pulse = |t: f64| (-((t - 200.0) / 6.0).powi(2)).exp();
        let x: Vec<f64> = (0..n).map(|t| pulse(t as f64)).collect();
        let y = fractional_delays(&x, &[2.37, -1.5]);
        for (t, (a, b)) in y[0].iter().zip(&y[1]).enumerate() {
            assert!((a - pulse(t as f64 - 2.37)).abs() < 1e-9);
            assert!((b - pulse(t as f64 + 1.5)).abs() < 1e-9);
        }
    }

    #[test]
    fn moving_source_interpolation_agrees_with_exact_delay_when_static() {
        let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
        // Content up to 5 kHz: the 64-tap interpolator is flat there (speech_like's fricatives reach Nyquist).
        let src: Vec<f64> = (0..4800)
            .map(|t| {
                (1..=25)
                    .map(|h| (2.0 * std::f64::consts::PI * 197.0 * h as f64 * t as f64 / 16000.0 + h as f64).sin())
                    .sum()
            })
            .collect();
        let a = plane_wave(&g, 33.0, &src, 16000.0, 343.0);
        let b = moving_plane_wave(&g, |_| 33.0, &src, 16000.0, 343.0);
        let r = rms(&src);
        for m in 0..g.len() {
            let err: Vec<f64> = a[m][200..4500].iter().zip(&b[m][200..4500]).map(|(x, y)| x - y).collect();
            assert!(rms(&err) < 1e-2 * r, "mic {m}: {}", rms(&err) / r);
        }
    }
}
