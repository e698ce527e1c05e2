//! Shoebox room acoustics: image sources for the early part, a diffuse tail for the late part, and the
//! time-varying convolution that moves sources and arrays through the room.
//!
//! Absorption: one coefficient for all surfaces from Sabine's formula, `alpha = 0.161 V / (S RT60)`, and
//! reflection coefficient `beta = sqrt(1 - alpha)`. Image sources (Allen and Berkley's lattice) up to
//! `early_ms` after emission are placed exactly with a windowed-sinc fractional delay, gain `beta^k / r`
//! (unit gain at 1 m). Later, reflections are dense and diffuse: the tail is Gaussian noise whose power
//! continues the image model's mean energy arrival `4 pi c / V * beta^(2 n(t))` at the crossover (n(t) the mean
//! number of reflections, `c t S / 4V`) and then decays at the configured RT60. The tail is a sum of plane
//! waves from many directions, so the inter-microphone coherence is that of a diffuse field.
//!
//! Moving sources and arrays: the dry signal is cut into Hann-windowed segments (hop `block`, 50 % overlap,
//! summing to one), each segment is convolved with the early response for the geometry at its centre (source at
//! emission, array at arrival), and the results overlap-add: a crossfade between successive responses.

use std::f64::consts::PI;
use std::sync::Arc;

use nalgebra::{Point3, Vector3};
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

use super::signals::{kaiser, sinc};
use crate::rng::{self, Purpose};

/// Taps on each side of a fractional delay.
const HALF_TAPS: usize = 16;
/// Fractional positions tabulated per sample.
const PHASES: usize = 512;
/// Fraction of the Nyquist band the delay kernel passes.
const CUTOFF: f64 = 0.92;
/// Cross-fade between image sources and the tail, seconds.
const CROSSOVER: f64 = 0.008;
/// Plane waves in the diffuse tail.
const TAIL_DIRECTIONS: usize = 48;

/// Windowed-sinc fractional delay kernels, tabulated at `PHASES` fractions with linear interpolation between.
pub struct DelayKernel {
    table: Vec<f64>,
}

impl Default for DelayKernel {
    fn default() -> Self {
        Self::new()
    }
}

impl DelayKernel {
    pub fn new() -> Self {
        let taps = 2 * HALF_TAPS;
        let mut table = vec![0.0; (PHASES + 1) * taps];
        for p in 0..=PHASES {
            let frac = p as f64 / PHASES as f64;
            let row = &mut table[p * taps..(p + 1) * taps];
            for (j, v) in row.iter_mut().enumerate() {
                // Tap j sits at integer offset j - HALF_TAPS + 1 from floor(delay).
                let x = j as f64 - (HALF_TAPS as f64 - 1.0) - frac;
                *v = CUTOFF * sinc(CUTOFF * x) * kaiser(x / HALF_TAPS as f64, 7.0);
            }
            // Unit gain at DC for every fraction, so a delayed impulse carries exactly its gain.
            let s: f64 = row.iter().sum();
            for v in row.iter_mut() {
                *v /= s;
            }
        }
        Self { table }
    }

    /// Adds `gain` delayed by `delay` samples (relative to `out[0]`) into `out`.
    #[inline]
    pub fn add(&self, out: &mut [f64], delay: f64, gain: f64) {
        let taps = 2 * HALF_TAPS;
        let i0 = crate::floor_i64(delay);
        let pf = (delay - i0 as f64) * PHASES as f64;
        let p = (pf as usize).min(PHASES - 1);
        let w = pf - p as f64;
        let (a, b) = (&self.table[p * taps..(p + 1) * taps], &self.table[(p + 1) * taps..(p + 2) * taps]);
        let start = i0 as isize - (HALF_TAPS as isize - 1);
        for j in 0..taps {
            let n = start + j as isize;
            if n >= 0 && (n as usize) < out.len() {
                out[n as usize] += gain * (a[j] + w * (b[j] - a[j]));
            }
        }
    }

    /// Taps before the nominal delay that a kernel reaches.
    pub fn lead() -> usize {
        HALF_TAPS
    }
}

/// One cell of the image lattice: mirror parities `q`, periods `n`, and the reflection gain `beta^k`.
#[derive(Debug, Clone, Copy)]
struct ImageCell {
    q: [f64; 3],
    n: [f64; 3],
    gain: f64,
}

/// A shoebox room with uniform absorption.
pub struct Room {
    pub size: [f64; 3],
    pub rt60: f64,
    pub c: f64,
    pub fs: f64,
    /// Crossover from image sources to the diffuse tail, seconds after emission.
    pub early: f64,
    pub beta: f64,
    cells: Vec<ImageCell>,
    kernel: DelayKernel,
}

impl Room {
    pub fn new(size: [f64; 3], rt60: f64, c: f64, fs: f64, early: f64) -> Self {
        let alpha = Self::sabine_absorption(size, rt60);
        let beta = (1.0 - alpha).max(0.0).sqrt();
        let reach = c * early;
        let mut cells = Vec::new();
        let nmax: Vec<i64> = size.iter().map(|l| (reach / (2.0 * l)).ceil() as i64 + 1).collect();
        for nx in -nmax[0]..=nmax[0] {
            for ny in -nmax[1]..=nmax[1] {
                for nz in -nmax[2]..=nmax[2] {
                    for q in 0..8u32 {
                        let qv = [(q & 1) as f64, ((q >> 1) & 1) as f64, ((q >> 2) & 1) as f64];
                        let nv = [nx as f64, ny as f64, nz as f64];
                        // Distance from the room to the cell's region of image positions: skip cells that no
                        // source position can bring within reach of any listener in the room.
                        let mut gap2 = 0.0;
                        for k in 0..3 {
                            let lo = 2.0 * nv[k] * size[k] - qv[k] * size[k];
                            let hi = lo + size[k];
                            let g = if hi < 0.0 {
                                -hi
                            } else if lo > size[k] {
                                lo - size[k]
                            } else {
                                0.0
                            };
                            gap2 += g * g;
                        }
                        if gap2.sqrt() > reach {
                            continue;
                        }
                        let k: f64 = (0..3).map(|a| (nv[a] - qv[a]).abs() + nv[a].abs()).sum();
                        cells.push(ImageCell { q: qv, n: nv, gain: beta.powf(k) });
                    }
                }
            }
        }
        Self { size, rt60, c, fs, early, beta, cells, kernel: DelayKernel::new() }
    }

    /// Sabine: the mean absorption coefficient giving `rt60` in a room of `size`.
    pub fn sabine_absorption(size: [f64; 3], rt60: f64) -> f64 {
        let v = size[0] * size[1] * size[2];
        let s = 2.0 * (size[0] * size[1] + size[0] * size[2] + size[1] * size[2]);
        (0.161 * v / (s * rt60)).min(1.0)
    }

    fn volume(&self) -> f64 {
        self.size.iter().product()
    }

    fn surface(&self) -> f64 {
        let s = self.size;
        2.0 * (s[0] * s[1] + s[0] * s[2] + s[1] * s[2])
    }

    /// Number of image cells considered per source.
    pub fn image_count(&self) -> usize {
        self.cells.len()
    }

    /// Power per sample of the tail at time `t` after emission (unit-gain-at-1-m units).
    pub fn tail_power(&self, t: f64) -> f64 {
        let v = self.volume();
        let mean_reflections = self.c * self.early * self.surface() / (4.0 * v);
        let at_crossover = 4.0 * PI * self.c / v * self.beta.powf(2.0 * mean_reflections);
        at_crossover * (-13.815510557964274 * (t - self.early) / self.rt60).exp() / self.fs
    }

    /// Adds the early response from `src` to each microphone into `out[m]`, whose sample 0 is `base`
    /// samples after emission. Images later than the crossover are left to the tail.
    pub fn add_early(&self, src: &Point3<f64>, mics: &[Point3<f64>], base: f64, out: &mut [Vec<f64>]) {
        let (t_end, t_fade) = (self.early, self.early - CROSSOVER);
        let s = [src.x, src.y, src.z];
        for cell in &self.cells {
            let img = [0, 1, 2].map(|k| (1.0 - 2.0 * cell.q[k]) * s[k] + 2.0 * cell.n[k] * self.size[k]);
            for (m, mic) in mics.iter().enumerate() {
                let d = ((img[0] - mic.x).powi(2) + (img[1] - mic.y).powi(2) + (img[2] - mic.z).powi(2)).sqrt();
                let t = d / self.c;
                if t >= t_end {
                    continue;
                }
                let fade = if t > t_fade { 0.5 + 0.5 * (PI * (t - t_fade) / CROSSOVER).cos() } else { 1.0 };
                self.kernel.add(&mut out[m], t * self.fs - base, fade * cell.gain / d.max(0.05));
            }
        }
    }

    /// Diffuse tail responses for microphones at `mics` (array frame; only their relative positions matter),
    /// starting at sample `offset` after emission. Independent realisations per `stream`.
    pub fn tail(&self, mics: &[Vector3<f64>], seed: u64, stream: u64) -> (usize, Vec<Vec<f64>>) {
        let start = ((self.early - CROSSOVER) * self.fs).floor().max(0.0) as usize;
        let len = ((self.early + 1.1 * self.rt60) * self.fs).ceil() as usize - start;
        let nfft = (len + 64).next_power_of_two();
        let mut planner = FftPlanner::<f64>::new();
        let fwd = planner.plan_fft_forward(nfft);
        let inv = planner.plan_fft_inverse(nfft);
        let mut r = rng::stream(seed, Purpose::Tail, stream, 0);
        let envelope: Vec<f64> = (0..len)
            .map(|i| {
                let t = (start + i) as f64 / self.fs;
                let fade_in = ((t - (self.early - CROSSOVER)) / CROSSOVER).clamp(0.0, 1.0);
                let fade_in = 0.5 - 0.5 * (PI * fade_in).cos();
                (self.tail_power(t) / TAIL_DIRECTIONS as f64).sqrt() * fade_in
            })
            .collect();
        let mut acc = vec![vec![Complex::new(0.0, 0.0); nfft]; mics.len()];
        let golden = PI * (3.0 - 5f64.sqrt());
        for k in 0..TAIL_DIRECTIONS {
            // Fibonacci sphere: nearly uniform directions.
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / TAIL_DIRECTIONS as f64;
            let rho = (1.0 - z * z).sqrt();
            let u = Vector3::new(rho * (golden * k as f64).cos(), rho * (golden * k as f64).sin(), z);
            let mut buf: Vec<Complex<f64>> = (0..nfft)
                .map(|i| Complex::new(if i < len { envelope[i] * rng::normal(&mut r) } else { 0.0 }, 0.0))
                .collect();
            fwd.process(&mut buf);
            for (m, p) in mics.iter().enumerate() {
                // A wave arriving from direction u reaches microphones displaced towards u earlier.
                let advance = u.dot(p) / self.c * self.fs;
                // exp(i 2 pi f advance) bin by bin as a rotation; negative frequencies wrap by one turn.
                let step = Complex::from_polar(1.0, 2.0 * PI * advance / nfft as f64);
                let wrap = Complex::from_polar(1.0, -2.0 * PI * advance);
                let mut rot = Complex::new(1.0, 0.0);
                for (i, b) in buf.iter().enumerate() {
                    let r = if i <= nfft / 2 { rot } else { rot * wrap };
                    acc[m][i] += b * r;
                    rot *= step;
                }
            }
        }
        let out = acc
            .into_iter()
            .map(|mut a| {
                inv.process(&mut a);
                a.iter().take(len).map(|c| c.re / nfft as f64).collect()
            })
            .collect();
        (start, out)
    }

    /// Complete impulse responses (early + tail) from a static source to static microphones, from emission on.
    pub fn impulse_response(&self, src: &Point3<f64>, mics: &[Point3<f64>], seed: u64) -> Vec<Vec<f64>> {
        let centre = mics.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / mics.len() as f64;
        let rel: Vec<Vector3<f64>> = mics.iter().map(|p| p.coords - centre).collect();
        let (off, tail) = self.tail(&rel, seed, 0);
        let len = off + tail[0].len();
        let mut out = vec![vec![0.0; len]; mics.len()];
        self.add_early(src, mics, 0.0, &mut out);
        for (o, t) in out.iter_mut().zip(&tail) {
            for (i, v) in t.iter().enumerate() {
                o[off + i] += v;
            }
        }
        out
    }
}

/// Geometry of one source-listener pair over time.
pub trait PairGeometry: Sync {
    /// Source position at emission time `t` (seconds).
    fn source(&self, t: f64) -> Point3<f64>;
    /// Microphone positions (channel order) at arrival time `t`.
    fn mics(&self, t: f64) -> Vec<Point3<f64>>;
}

/// Simulates what the microphones record of a dry `signal` (pascals at 1 m) through the room, with the tail
/// responses `tail` (from [`Room::tail`]). Returns one channel per microphone, as long as the signal.
pub fn propagate(
    room: &Room,
    block: usize,
    signal: &[f64],
    geometry: &dyn PairGeometry,
    tail: &(usize, Vec<Vec<f64>>),
) -> Vec<Vec<f32>> {
    let n = signal.len();
    let m = geometry.mics(0.0).len();
    let mut out = vec![vec![0.0f64; n]; m];
    early_part(room, block, signal, geometry, &mut out);
    tail_part(signal, tail, &mut out);
    out.into_iter().map(|c| c.into_iter().map(|v| v as f32).collect()).collect()
}

struct Ffts {
    fwd: Arc<dyn Fft<f64>>,
    inv: Arc<dyn Fft<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl Ffts {
    fn new(n: usize) -> Self {
        let mut p = FftPlanner::<f64>::new();
        let fwd = p.plan_fft_forward(n);
        let inv = p.plan_fft_inverse(n);
        let s = fwd.get_inplace_scratch_len().max(inv.get_inplace_scratch_len());
        Self { fwd, inv, scratch: vec![Complex::new(0.0, 0.0); s] }
    }
    fn forward(&mut self, b: &mut [Complex<f64>]) {
        self.fwd.process_with_scratch(b, &mut self.scratch);
    }
    fn inverse(&mut self, b: &mut [Complex<f64>]) {
        self.inv.process_with_scratch(b, &mut self.scratch);
    }
}

fn early_part(room: &Room, hop: usize, signal: &[f64], geometry: &dyn PairGeometry, out: &mut [Vec<f64>]) {
    let n = signal.len();
    let m = out.len();
    let win_len = 2 * hop;
    let window: Vec<f64> = (0..win_len).map(|i| 0.5 - 0.5 * (2.0 * PI * i as f64 / win_len as f64).cos()).collect();
    let lead = DelayKernel::lead();
    // The response spans from the earliest direct path (minus the kernel lead) to the crossover.
    let ir_len = (room.early * room.fs).ceil() as usize + 2 * lead + 2;
    let nfft = (win_len + ir_len).next_power_of_two();
    let mut ffts = Ffts::new(nfft);
    let mut irs = vec![vec![0.0f64; ir_len]; m];
    let mut x = vec![Complex::new(0.0, 0.0); nfft];
    let mut z = vec![Complex::new(0.0, 0.0); nfft];
    let segments = n / hop + 2;
    for b in 0..segments {
        let seg_start = b as isize * hop as isize - hop as isize;
        let mut silent = true;
        for (i, xi) in x.iter_mut().enumerate() {
            let k = seg_start + i as isize;
            let v = if i < win_len && k >= 0 && (k as usize) < n { signal[k as usize] * window[i] } else { 0.0 };
            silent &= v == 0.0;
            *xi = Complex::new(v, 0.0);
        }
        if silent {
            continue;
        }
        let t_emit = (b * hop) as f64 / room.fs;
        let src = geometry.source(t_emit);
        // Arrays move little during the flight time; one refinement of the arrival time is plenty.
        let centre = |mics: &[Point3<f64>]| mics.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / mics.len() as f64;
        let approx = geometry.mics(t_emit);
        let flight = (src.coords - centre(&approx)).norm() / room.c;
        let mics = geometry.mics(t_emit + flight);
        let nearest = mics.iter().map(|p| (p - src).norm()).fold(f64::INFINITY, f64::min);
        let base = ((nearest / room.c * room.fs).floor() as isize - lead as isize).max(0);
        for ir in irs.iter_mut() {
            ir.iter_mut().for_each(|v| *v = 0.0);
        }
        room.add_early(&src, &mics, base as f64, &mut irs);
        ffts.forward(&mut x);
        // Two real responses per complex FFT: (x * (h_a + i h_b)) = x*h_a + i x*h_b, both real.
        for pair in 0..m.div_ceil(2) {
            let (a, bb) = (2 * pair, 2 * pair + 1);
            for (i, zi) in z.iter_mut().enumerate() {
                let re = if i < ir_len { irs[a][i] } else { 0.0 };
                let im = if bb < m && i < ir_len { irs[bb][i] } else { 0.0 };
                *zi = Complex::new(re, im);
            }
            ffts.forward(&mut z);
            for (zi, xi) in z.iter_mut().zip(x.iter()) {
                *zi *= xi;
            }
            ffts.inverse(&mut z);
            let scale = 1.0 / nfft as f64;
            let at = seg_start + base;
            for (i, zi) in z.iter().enumerate().take(win_len + ir_len - 1) {
                let k = at + i as isize;
                if k < 0 || k as usize >= n {
                    continue;
                }
                out[a][k as usize] += zi.re * scale;
                if bb < m {
                    out[bb][k as usize] += zi.im * scale;
                }
            }
        }
    }
}

fn tail_part(signal: &[f64], tail: &(usize, Vec<Vec<f64>>), out: &mut [Vec<f64>]) {
    let (offset, irs) = tail;
    let m = out.len();
    if irs.is_empty() || irs[0].is_empty() {
        return;
    }
    let n = signal.len();
    let len = irs[0].len();
    let nfft = (2 * len).next_power_of_two().max(4096);
    let blk = nfft - len + 1;
    let mut ffts = Ffts::new(nfft);
    let spectra: Vec<Vec<Complex<f64>>> = (0..m.div_ceil(2))
        .map(|pair| {
            let (a, b) = (2 * pair, 2 * pair + 1);
            let mut z: Vec<Complex<f64>> = (0..nfft)
                .map(|i| {
                    let re = if i < len { irs[a][i] } else { 0.0 };
                    let im = if b < m && i < len { irs[b][i] } else { 0.0 };
                    Complex::new(re, im)
                })
                .collect();
            ffts.forward(&mut z);
            z
        })
        .collect();
    let mut x = vec![Complex::new(0.0, 0.0); nfft];
    let mut y = vec![Complex::new(0.0, 0.0); nfft];
    let mut start = 0;
    while start < n {
        let end = (start + blk).min(n);
        let mut silent = true;
        for (i, xi) in x.iter_mut().enumerate() {
            let v = if start + i < end { signal[start + i] } else { 0.0 };
            silent &= v == 0.0;
            *xi = Complex::new(v, 0.0);
        }
        if !silent {
            ffts.forward(&mut x);
            for (pair, h) in spectra.iter().enumerate() {
                let (a, b) = (2 * pair, 2 * pair + 1);
                for ((yi, xi), hi) in y.iter_mut().zip(&x).zip(h) {
                    *yi = xi * hi;
                }
                ffts.inverse(&mut y);
                let scale = 1.0 / nfft as f64;
                for (i, yi) in y.iter().enumerate().take(end - start + len - 1) {
                    let k = start + offset + i;
                    if k >= n {
                        break;
                    }
                    out[a][k] += yi.re * scale;
                    if b < m {
                        out[b][k] += yi.im * scale;
                    }
                }
            }
        }
        start = end;
    }
}

/// Reverberation time from an impulse response by Schroeder's backward integration, fitting the decay between
/// -5 dB and `-5 - range_db` dB and extrapolating to 60 dB.
pub fn schroeder_rt60(ir: &[f64], fs: f64, range_db: f64) -> Option<f64> {
    let mut edc = vec![0.0; ir.len()];
    let mut acc = 0.0;
    for i in (0..ir.len()).rev() {
        acc += ir[i] * ir[i];
        edc[i] = acc;
    }
    let total = edc.first().copied().filter(|&e| e > 0.0)?;
    let db: Vec<f64> = edc.iter().map(|e| 10.0 * (e / total).max(1e-30).log10()).collect();
    let (hi, lo) = (-5.0, -5.0 - range_db);
    let (mut sx, mut sy, mut sxx, mut sxy, mut k) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (i, &d) in db.iter().enumerate() {
        if d <= hi && d >= lo {
            let t = i as f64 / fs;
            sx += t;
            sy += d;
            sxx += t * t;
            sxy += t * d;
            k += 1.0;
        }
    }
    if k < 10.0 {
        return None;
    }
    let slope = (k * sxy - sx * sy) / (k * sxx - sx * sx);
    (slope < 0.0).then(|| -60.0 / slope)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delay_kernel_places_an_impulse() {
        let k = DelayKernel::new();
        for &d in &[20.0, 20.25, 20.5, 20.999] {
            let mut out = vec![0.0; 64];
            k.add(&mut out, d, 1.0);
            // The centroid of the kernel is the delay (to a few thousandths of a sample: the 32 taps are one
            // off symmetric around integer delays, and the window's tail is not quite zero).
            let s: f64 = out.iter().sum();
            let c: f64 = out.iter().enumerate().map(|(i, v)| i as f64 * v).sum::<f64>() / s;
            assert!((c - d).abs() < 5e-3, "centroid {c} for delay {d}");
            assert!((s - 1.0).abs() < 1e-9);
        }
    }

    #[test]
    fn sabine_absorption_inverts_the_formula() {
        let size = [6.0, 5.0, 3.0];
        let a = Room::sabine_absorption(size, 0.5);
        let v = 90.0;
        let s = 2.0 * (30.0 + 18.0 + 15.0);
        assert!((0.161 * v / (s * a) - 0.5).abs() < 1e-12);
    }
}
