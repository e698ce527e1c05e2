//! Dry source signals, as sound pressure in pascals at 1 m from the source.
//!
//! Each generator makes a unit-RMS signal for its kind, then the level (dB SPL at 1 m) and the on/off gate
//! (raised-cosine ramps of 10 ms) are applied. Motor noise follows the host's speed: its rotation harmonics
//! rise in pitch and the whole sound grows louder as the robot drives faster, and nearly stops at rest.

use std::f64::consts::{PI, TAU};
use std::path::{Path, PathBuf};

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::SimError;
use crate::rng::{self, Purpose};
use crate::scenario::{SourceConfig, SourceKind};

/// Reference pressure of the dB SPL scale, pascals.
pub const P_REF: f64 = 20e-6;

/// RMS pressure of a level in dB SPL.
pub fn spl_to_pa(db: f64) -> f64 {
    P_REF * 10f64.powf(db / 20.0)
}

/// Mono recordings used by speech sources, at the simulation rate, each normalised to unit RMS over its
/// voiced part and trimmed of leading and trailing silence.
#[derive(Debug, Clone, Default)]
pub struct SpeechBank {
    pub utterances: Vec<Vec<f64>>,
    pub files: Vec<PathBuf>,
}

impl SpeechBank {
    /// Loads every `*.wav` in `dir` (sorted by name). Multi-channel files are averaged to mono.
    pub fn load(dir: &Path, fs: u32) -> Result<Self, SimError> {
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|source| SimError::Io { path: dir.to_path_buf(), source })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("wav")))
            .collect();
        files.sort();
        let mut utterances = Vec::new();
        for f in &files {
            let x = read_mono(f, fs)?;
            let x = trim_and_normalise(&x, fs);
            if !x.is_empty() {
                utterances.push(x);
            }
        }
        Ok(Self { utterances, files })
    }
}

/// Reads a WAV file as mono f64 in [-1, 1], resampled to `fs`.
pub fn read_mono(path: &Path, fs: u32) -> Result<Vec<f64>, SimError> {
    let err = |e: hound::Error| SimError::Audio { path: path.to_path_buf(), message: e.to_string() };
    let mut r = hound::WavReader::open(path).map_err(err)?;
    let spec = r.spec();
    let ch = spec.channels.max(1) as usize;
    let raw: Vec<f64> = match spec.sample_format {
        hound::SampleFormat::Float => {
            r.samples::<f32>().map(|s| s.map(|v| v as f64)).collect::<Result<_, _>>().map_err(err)?
        }
        hound::SampleFormat::Int => {
            let scale = 1.0 / (1u64 << (spec.bits_per_sample.clamp(1, 32) - 1)) as f64;
            r.samples::<i32>().map(|s| s.map(|v| v as f64 * scale)).collect::<Result<_, _>>().map_err(err)?
        }
    };
    let mono: Vec<f64> = raw.chunks(ch).map(|c| c.iter().sum::<f64>() / ch as f64).collect();
    if mono.is_empty() {
        return Err(SimError::Audio { path: path.to_path_buf(), message: "no samples".into() });
    }
    Ok(resample(&mono, spec.sample_rate as f64, fs as f64))
}

/// Band-limited resampling by a Kaiser-windowed sinc (32 zero crossings), cut off below the lower Nyquist.
pub fn resample(x: &[f64], from: f64, to: f64) -> Vec<f64> {
    if (from - to).abs() < 1e-9 {
        return x.to_vec();
    }
    let ratio = to / from;
    let cutoff = ratio.min(1.0) * 0.92;
    let half = 32.0 / cutoff;
    let n_out = (x.len() as f64 * ratio).floor() as usize;
    (0..n_out)
        .map(|j| {
            let t = j as f64 / ratio;
            let (lo, hi) = ((t - half).ceil().max(0.0) as usize, ((t + half).floor() as usize).min(x.len() - 1));
            (lo..=hi)
                .map(|i| {
                    let d = i as f64 - t;
                    x[i] * cutoff * sinc(cutoff * d) * kaiser(d / half, 8.0)
                })
                .sum()
        })
        .collect()
}

pub fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-12 { 1.0 } else { (PI * x).sin() / (PI * x) }
}

/// Kaiser window at `x` in [-1, 1].
pub fn kaiser(x: f64, beta: f64) -> f64 {
    if x.abs() > 1.0 {
        return 0.0;
    }
    bessel_i0(beta * (1.0 - x * x).sqrt()) / bessel_i0(beta)
}

fn bessel_i0(x: f64) -> f64 {
    let (mut sum, mut term, mut k) = (1.0, 1.0, 1.0);
    while term > 1e-12 * sum {
        term *= (x / (2.0 * k)).powi(2);
        sum += term;
        k += 1.0;
    }
    sum
}

/// Removes leading and trailing silence (20 ms frames 40 dB below the loudest) and scales the rest to unit
/// RMS over its active frames.
fn trim_and_normalise(x: &[f64], fs: u32) -> Vec<f64> {
    let frame = (fs as usize / 50).max(1);
    let energies: Vec<f64> = x.chunks(frame).map(|c| c.iter().map(|v| v * v).sum::<f64>() / c.len() as f64).collect();
    let peak = energies.iter().cloned().fold(0.0, f64::max);
    if peak <= 0.0 {
        return Vec::new();
    }
    let active: Vec<bool> = energies.iter().map(|&e| e > peak * 1e-4).collect();
    let (Some(first), Some(last)) = (active.iter().position(|&a| a), active.iter().rposition(|&a| a)) else {
        return Vec::new();
    };
    let y = &x[first * frame..((last + 1) * frame).min(x.len())];
    let (mut e, mut n) = (0.0, 0usize);
    for (c, a) in y.chunks(frame).zip(&active[first..=last]) {
        if *a {
            e += c.iter().map(|v| v * v).sum::<f64>();
            n += c.len();
        }
    }
    let rms = (e / n.max(1) as f64).sqrt();
    y.iter().map(|v| v / rms).collect()
}

/// What a generator may ask about its host.
pub struct Host<'a> {
    /// Host speed as a fraction of its top speed at time t (0 for people standing, 1 at full speed).
    pub speed: &'a dyn Fn(f64) -> f64,
}

/// The gate of a source: 1 inside its on intervals, 0 outside, 10 ms raised-cosine ramps.
pub fn gate(intervals: &[[f64; 2]], t: f64) -> f64 {
    if intervals.is_empty() {
        return 1.0;
    }
    let ramp = 0.01;
    let mut g: f64 = 0.0;
    for iv in intervals {
        if t <= iv[0] || t >= iv[1] {
            continue;
        }
        let v = ((t - iv[0]) / ramp).min((iv[1] - t) / ramp);
        if v >= 1.0 {
            return 1.0;
        }
        g = g.max(0.5 - 0.5 * (PI * v).cos());
    }
    g
}

/// Generates `n` samples at `fs` of source `cfg` (the scenario's `index`-th source), in pascals at 1 m.
pub fn generate(
    cfg: &SourceConfig,
    index: u64,
    n: usize,
    fs: f64,
    seed: u64,
    host: &Host,
    speech: &SpeechBank,
) -> Result<Vec<f64>, String> {
    let mut r = rng::stream(seed, Purpose::Signal, index, 0);
    let mut x = match cfg.kind {
        SourceKind::Motor => motor(cfg, n, fs, &mut r, host),
        SourceKind::Fan => fan(cfg, n, fs, &mut r),
        SourceKind::Beep => beep(cfg, n, fs),
        SourceKind::Noise => normalised(pink(n, &mut r)),
        SourceKind::Speech => {
            if speech.utterances.is_empty() {
                synthetic_speech(cfg, n, fs, &mut r)
            } else {
                recorded_speech(cfg, n, fs, &mut r, speech)
            }
        }
        SourceKind::Wav => return Err("wav sources are built from their file".into()),
    };
    apply_level_and_gate(&mut x, cfg, fs);
    Ok(x)
}

/// Loops a recording to `n` samples and applies level and gate.
pub fn from_recording(cfg: &SourceConfig, rec: &[f64], n: usize, fs: f64) -> Vec<f64> {
    let rec = normalised(rec.to_vec());
    let mut x: Vec<f64> = (0..n).map(|i| rec[i % rec.len()]).collect();
    apply_level_and_gate(&mut x, cfg, fs);
    x
}

fn apply_level_and_gate(x: &mut [f64], cfg: &SourceConfig, fs: f64) {
    let p = spl_to_pa(cfg.level_db);
    for (i, v) in x.iter_mut().enumerate() {
        *v *= p * gate(&cfg.intervals, i as f64 / fs);
    }
}

fn normalised(mut x: Vec<f64>) -> Vec<f64> {
    let rms = (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt();
    if rms > 0.0 {
        for v in x.iter_mut() {
            *v /= rms;
        }
    }
    x
}

/// Pink (1/f) noise by the Voss-McCartney method: 16 white rows updated at octave-spaced rates.
fn pink(n: usize, r: &mut ChaCha8Rng) -> Vec<f64> {
    let mut rows = [0.0f64; 16];
    for v in rows.iter_mut() {
        *v = rng::uniform_in(r, -1.0, 1.0);
    }
    let mut sum: f64 = rows.iter().sum();
    (0..n)
        .map(|i| {
            let k = (i as u64 + 1).trailing_zeros().min(15) as usize;
            let v = rng::uniform_in(r, -1.0, 1.0);
            sum += v - rows[k];
            rows[k] = v;
            sum + rng::uniform_in(r, -1.0, 1.0)
        })
        .collect()
}

/// One-pole low-pass, in place.
fn lowpass(x: &mut [f64], fc: f64, fs: f64) {
    let a = (-TAU * fc / fs).exp();
    let mut y = 0.0;
    for v in x.iter_mut() {
        y = (1.0 - a) * *v + a * y;
        *v = y;
    }
}

/// A slowly wandering factor around 1 (+-`depth`), smoothed random walk updated every 10 ms.
fn wander(n: usize, fs: f64, depth: f64, r: &mut ChaCha8Rng) -> Vec<f64> {
    let step = (fs / 100.0).max(1.0) as usize;
    let mut out = Vec::with_capacity(n);
    let (mut w, mut target) = (0.0, 0.0);
    for i in 0..n {
        if i % step == 0 {
            target = 0.98 * target + 0.2 * rng::normal(r) * depth;
            target = target.clamp(-depth, depth);
        }
        w += (target - w) * 0.002;
        out.push(1.0 + w);
    }
    out
}

fn motor(cfg: &SourceConfig, n: usize, fs: f64, r: &mut ChaCha8Rng, host: &Host) -> Vec<f64> {
    let f_top = cfg.frequency.unwrap_or(160.0);
    let nyq = 0.45 * fs;
    let harmonics = 24;
    let amps: Vec<f64> = (1..=harmonics).map(|k| rng::uniform_in(r, 0.4, 1.4) / (k as f64).powf(0.7)).collect();
    let harm_rms = (amps.iter().map(|a| a * a).sum::<f64>() / 2.0).sqrt();
    let wob = wander(n, fs, 0.015, r);
    // Gear mesh: a whine at a fixed multiple of the rotation rate.
    let mesh = rng::uniform_in(r, 11.0, 19.0).round();
    let mut noise: Vec<f64> = (0..n).map(|_| rng::normal(r)).collect();
    lowpass(&mut noise, 1200.0, fs);
    let noise = normalised(noise);
    let mut phase = 0.0f64;
    let mut out = Vec::with_capacity(n);
    for i in 0..n {
        let t = i as f64 / fs;
        let s = (host.speed)(t).clamp(0.0, 1.0);
        let f = f_top * (0.2 + 0.8 * s) * wob[i];
        phase += TAU * f / fs;
        if phase >= TAU {
            phase -= TAU;
        }
        // sin(k phase) by the Chebyshev recurrence: one sin and cos per sample for all harmonics.
        let (sp, cp) = phase.sin_cos();
        let (mut s_prev, mut s_cur) = (0.0, sp);
        let mut h = 0.0;
        for (k, a) in amps.iter().enumerate() {
            if (k + 1) as f64 * f >= nyq {
                break;
            }
            h += a * s_cur;
            let s_next = 2.0 * cp * s_cur - s_prev;
            s_prev = s_cur;
            s_cur = s_next;
        }
        let whine = if mesh * f < nyq { 0.35 * (mesh * phase).sin() } else { 0.0 };
        // Harmonic part and broadband part in equal power, scaled up with speed; a faint hum at rest.
        let v = 0.7 * (h / harm_rms + whine) + 0.7 * noise[i];
        out.push(v * (0.08 + 0.92 * s));
    }
    out
}

fn fan(cfg: &SourceConfig, n: usize, fs: f64, r: &mut ChaCha8Rng) -> Vec<f64> {
    let fb = cfg.frequency.unwrap_or(230.0);
    let wob = wander(n, fs, 0.004, r);
    let amps = [1.0, 0.5, 0.3, 0.2, 0.12, 0.08];
    let harm_rms = (amps.iter().map(|a| a * a).sum::<f64>() / 2.0).sqrt();
    let broadband = normalised(pink(n, r));
    let mut phase = 0.0f64;
    (0..n)
        .map(|i| {
            phase += TAU * fb * wob[i] / fs;
            if phase >= TAU {
                phase -= TAU;
            }
            let h: f64 = amps.iter().enumerate().map(|(k, a)| a * ((k + 1) as f64 * phase).sin()).sum();
            0.5 * h / harm_rms + 0.866 * broadband[i]
        })
        .collect()
}

fn beep(cfg: &SourceConfig, n: usize, fs: f64) -> Vec<f64> {
    let f = cfg.frequency.unwrap_or(2000.0);
    let period = cfg.period.unwrap_or(1.0);
    let on = cfg.on_time.unwrap_or(0.15).min(period * 0.9);
    let norm = ((1.0 + 0.09) / 2.0f64).sqrt();
    (0..n)
        .map(|i| {
            let t = i as f64 / fs;
            let tp = t % period;
            let ramp = 0.005;
            let a = (tp / ramp).min((on - tp) / ramp).clamp(0.0, 1.0);
            if tp >= on {
                return 0.0;
            }
            let e = 0.5 - 0.5 * (PI * a).cos();
            e * ((TAU * f * t).sin() + 0.3 * (2.0 * TAU * f * t).sin()) / norm
        })
        .collect()
}

/// Fills the source's on intervals (or the whole time) with random utterances separated by pauses.
fn recorded_speech(cfg: &SourceConfig, n: usize, fs: f64, r: &mut ChaCha8Rng, bank: &SpeechBank) -> Vec<f64> {
    let mut out = vec![0.0; n];
    let spans: Vec<[f64; 2]> =
        if cfg.intervals.is_empty() { vec![[0.0, n as f64 / fs]] } else { cfg.intervals.clone() };
    for span in spans {
        let mut t = span[0] + rng::uniform_in(r, 0.0, 0.2);
        while t < span[1] {
            let u = &bank.utterances[(r.next_u32() as usize) % bank.utterances.len()];
            let start = (t * fs) as usize;
            for (k, v) in u.iter().enumerate() {
                if start + k >= n {
                    break;
                }
                out[start + k] += v;
            }
            t += u.len() as f64 / fs + rng::uniform_in(r, 0.25, 0.7);
        }
    }
    out
}

/// Vowel formants (F1, F2, F3) in Hz of a few cardinal vowels.
const VOWELS: [[f64; 3]; 6] = [
    [730.0, 1090.0, 2440.0],
    [270.0, 2290.0, 3010.0],
    [300.0, 870.0, 2240.0],
    [530.0, 1840.0, 2480.0],
    [570.0, 840.0, 2410.0],
    [660.0, 1720.0, 2410.0],
];

/// Speech-like signal: phrases of syllables, each a voiced vowel (band-limited glottal harmonics through three
/// formant resonators, pitch falling over the phrase with accents and jitter) after an optional fricative
/// onset, with syllable envelopes at about 4-5 per second.
fn synthetic_speech(cfg: &SourceConfig, n: usize, fs: f64, r: &mut ChaCha8Rng) -> Vec<f64> {
    let f0_base = cfg.frequency.unwrap_or(120.0);
    let mut out = vec![0.0; n];
    let spans: Vec<[f64; 2]> =
        if cfg.intervals.is_empty() { vec![[0.0, n as f64 / fs]] } else { cfg.intervals.clone() };
    for span in spans {
        let mut t = span[0] + rng::uniform_in(r, 0.0, 0.2);
        while t < span[1] - 0.3 {
            let phrase = rng::uniform_in(r, 1.2, 3.2).min(span[1] - t);
            synth_phrase(&mut out, fs, t, phrase, f0_base, r);
            t += phrase + rng::uniform_in(r, 0.3, 0.8);
        }
    }
    normalised_active(out, fs)
}

fn synth_phrase(out: &mut [f64], fs: f64, t0: f64, len: f64, f0_base: f64, r: &mut ChaCha8Rng) {
    let (start, end) = ((t0 * fs) as usize, (((t0 + len) * fs) as usize).min(out.len()));
    if end <= start {
        return;
    }
    // Syllable plan: boundaries, vowel targets, accents and fricative onsets.
    let mut syl = Vec::new();
    let mut s = 0.0;
    while s < len {
        let d = rng::uniform_in(r, 0.14, 0.3);
        let vowel = VOWELS[(r.next_u32() as usize) % VOWELS.len()];
        let accent = if rng::uniform(r) < 0.3 { rng::uniform_in(r, 1.08, 1.2) } else { 1.0 };
        let fricative = rng::uniform(r) < 0.4;
        syl.push((s, d.min(len - s), vowel, accent, fricative, rng::uniform_in(r, 0.6, 1.0)));
        s += d;
    }
    let mut phase = 0.0f64;
    let mut formants = syl[0].2;
    let mut res = [[0.0f64; 2]; 3];
    let mut fric_lp = 0.0;
    let mut jitter = 0.0;
    let mut k_syl = 0;
    for (i, out_i) in out.iter_mut().enumerate().take(end).skip(start) {
        let t = (i - start) as f64 / fs;
        while k_syl + 1 < syl.len() && t >= syl[k_syl + 1].0 {
            k_syl += 1;
        }
        let (s0, d, vowel, accent, fricative, amp) = syl[k_syl];
        let u = ((t - s0) / d).clamp(0.0, 1.0);
        // Formants glide towards the syllable's vowel (co-articulation).
        for k in 0..3 {
            formants[k] += (vowel[k] - formants[k]) * 0.002;
        }
        jitter = 0.999 * jitter + 0.001 * rng::normal(r);
        let decl = 1.12 - 0.25 * t / len;
        let f0 = f0_base * decl * accent * (1.0 + 0.3 * jitter);
        phase += TAU * f0 / fs;
        if phase > TAU {
            phase -= TAU;
        }
        // Band-limited glottal source: harmonics falling at -6 dB/octave up to 4 kHz.
        let nh = ((4000.0 / f0) as usize).max(1);
        let (sp, cp) = (phase.sin(), phase.cos());
        let (mut s_prev, mut s_cur) = (0.0, sp);
        let mut g = 0.0;
        for k in 1..=nh {
            g += s_cur / k as f64;
            let s_next = 2.0 * cp * s_cur - s_prev;
            s_prev = s_cur;
            s_cur = s_next;
        }
        // Syllable envelope: the vowel after the onset, with smooth attack and release.
        let onset = if fricative { 0.3 } else { 0.08 };
        let voiced_env = if u < onset { 0.0 } else { ((u - onset) / 0.15).min((1.0 - u) / 0.25).clamp(0.0, 1.0) };
        let voiced_env = 0.5 - 0.5 * (PI * voiced_env).cos();
        let mut x = g * voiced_env * amp;
        for k in 0..3 {
            let bw = [80.0, 100.0, 140.0][k];
            let rad = (-PI * bw / fs).exp();
            let th = TAU * formants[k] / fs;
            let y = (1.0 - rad) * x + 2.0 * rad * th.cos() * res[k][0] - rad * rad * res[k][1];
            res[k][1] = res[k][0];
            res[k][0] = y;
            x = y;
        }
        // Fricative: high-passed noise during the onset.
        let w = rng::normal(r);
        let hp = w - fric_lp;
        fric_lp = 0.7 * fric_lp + 0.3 * w;
        let fric_env = if fricative && u < onset { (u / 0.05).min((onset - u) / 0.05).clamp(0.0, 1.0) } else { 0.0 };
        *out_i += 8.0 * x + 0.25 * hp * fric_env * amp;
    }
}

/// Scales to unit RMS over the 20 ms frames that are not silent.
fn normalised_active(mut x: Vec<f64>, fs: f64) -> Vec<f64> {
    let frame = (fs / 50.0) as usize;
    let energies: Vec<f64> = x.chunks(frame.max(1)).map(|c| c.iter().map(|v| v * v).sum::<f64>()).collect();
    let peak = energies.iter().cloned().fold(0.0, f64::max);
    let (mut e, mut m) = (0.0, 0usize);
    for (c, &en) in x.chunks(frame.max(1)).zip(&energies) {
        if en > peak * 1e-3 {
            e += en;
            m += c.len();
        }
    }
    let rms = (e / m.max(1) as f64).sqrt();
    if rms > 0.0 {
        for v in x.iter_mut() {
            *v /= rms;
        }
    }
    x
}

/// Whether a source is audible at time `t`: its RMS over the preceding 200 ms (the span SSL smooths over)
/// is within 30 dB of its nominal level.
pub fn audible(signal: &[f64], cfg: &SourceConfig, fs: f64, t: f64) -> bool {
    let end = ((t * fs) as usize).min(signal.len());
    let start = end.saturating_sub((0.2 * fs) as usize);
    if end <= start {
        return false;
    }
    let e = signal[start..end].iter().map(|v| v * v).sum::<f64>() / (end - start) as f64;
    e.sqrt() > spl_to_pa(cfg.level_db) * 10f64.powf(-30.0 / 20.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(kind: SourceKind) -> SourceConfig {
        SourceConfig {
            name: "s".into(),
            kind,
            offset: None,
            level_db: 60.0,
            intervals: vec![],
            frequency: None,
            period: None,
            on_time: None,
            file: None,
        }
    }

    fn rms(x: &[f64]) -> f64 {
        (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
    }

    #[test]
    fn levels_match_their_spl() {
        let fs = 16000.0;
        let full = |_: f64| 1.0;
        let host = Host { speed: &full };
        let bank = SpeechBank::default();
        for kind in [SourceKind::Motor, SourceKind::Fan, SourceKind::Noise, SourceKind::Speech] {
            let x = generate(&cfg(kind), 0, 4 * 16000, fs, 3, &host, &bank).unwrap();
            let db = 20.0 * (rms(&x) / P_REF).log10();
            // Speech is normalised over its active frames, so its long-term level is lower by the pauses.
            let lo = if kind == SourceKind::Speech { 52.0 } else { 58.5 };
            assert!(db > lo && db < 61.5, "{kind:?}: {db} dB");
        }
    }

    #[test]
    fn motor_follows_speed_and_gate_silences() {
        let fs = 16000.0;
        let stopped = |t: f64| if t < 1.0 { 0.0 } else { 1.0 };
        let host = Host { speed: &stopped };
        let mut c = cfg(SourceKind::Motor);
        c.intervals = vec![[0.0, 1.5]];
        let x = generate(&c, 0, 2 * 16000, fs, 3, &host, &SpeechBank::default()).unwrap();
        let (rest, moving, off) = (rms(&x[1000..15000]), rms(&x[17000..23000]), rms(&x[25000..]));
        assert!(moving > 8.0 * rest, "moving {moving} rest {rest}");
        assert_eq!(off, 0.0);
    }

    #[test]
    fn resampling_keeps_a_tone() {
        let x: Vec<f64> = (0..48000).map(|i| (TAU * 1000.0 * i as f64 / 48000.0).sin()).collect();
        let y = resample(&x, 48000.0, 16000.0);
        assert_eq!(y.len(), 16000);
        for (i, v) in y.iter().enumerate().skip(200).take(15000) {
            let e = (TAU * 1000.0 * i as f64 / 16000.0).sin();
            assert!((v - e).abs() < 2e-3, "{i}: {v} vs {e}");
        }
    }

    #[test]
    fn audibility_tracks_beeps() {
        let fs = 16000.0;
        let mut c = cfg(SourceKind::Beep);
        c.period = Some(1.0);
        c.on_time = Some(0.2);
        let still = |_: f64| 0.0;
        let x = generate(&c, 0, 3 * 16000, fs, 1, &Host { speed: &still }, &SpeechBank::default()).unwrap();
        assert!(audible(&x, &c, fs, 1.15));
        assert!(!audible(&x, &c, fs, 1.9));
    }
}
