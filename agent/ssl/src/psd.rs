//! Smoothed cross-PSD vectors, noise-floor minimum tracking and inter-frame spectral subtraction.

use rustfft::num_complex::Complex64;

use crate::config::Derived;

/// How a bin was classified in the current frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinClass {
    /// Warm-up: not classified yet.
    Unknown,
    /// pow <= delta_n * minPow: its cross-PSD was stored as the noise estimate.
    Noise,
    /// pow > delta_s * minPow: used for localisation after spectral subtraction.
    Speech,
    /// Between the two thresholds.
    Neither,
}

/// Sliding minimum over the last `cap` values of one bin: a monotone deque in a fixed ring.
struct SlidingMin {
    vals: Vec<f64>,
    stamps: Vec<u64>,
    head: usize,
    len: usize,
}

impl SlidingMin {
    fn new(cap: usize) -> Self {
        Self { vals: vec![0.0; cap], stamps: vec![0; cap], head: 0, len: 0 }
    }

    fn push(&mut self, v: f64, t: u64) -> f64 {
        let cap = self.vals.len();
        // Drop values that fell out of the window, then values no smaller than the new one.
        while self.len > 0 && self.stamps[self.head] + cap as u64 <= t {
            self.head = (self.head + 1) % cap;
            self.len -= 1;
        }
        while self.len > 0 && self.vals[(self.head + self.len - 1) % cap] >= v {
            self.len -= 1;
        }
        let tail = (self.head + self.len) % cap;
        self.vals[tail] = v;
        self.stamps[tail] = t;
        self.len += 1;
        self.vals[self.head]
    }
}

/// Per-bin recursive cross-PSD with microphone 0's current frame as conjugate reference, the summed power, the
/// tracked minimum of that power, and the last noise-classified cross-PSD of every bin.
pub struct PsdTracker {
    mics: usize,
    taps: usize,
    bins: usize,
    beta: f64,
    warmup: usize,
    delta_speech: f64,
    delta_noise: f64,
    /// Last Q spectra, ring over frames: hist[slot][m * bins + k].
    hist: Vec<Complex64>,
    /// phi[k][m][q] and phiNoise with the same layout.
    phi: Vec<Complex64>,
    phi_noise: Vec<Complex64>,
    pow: Vec<f64>,
    min_pow: Vec<f64>,
    mins: Vec<SlidingMin>,
    class: Vec<BinClass>,
    frame: u64,
}

impl PsdTracker {
    pub fn new(d: &Derived, taps: usize) -> Self {
        let (mics, bins) = (d.mics, d.bins);
        Self {
            mics,
            taps,
            bins,
            beta: d.beta,
            warmup: d.smoothing_frames,
            delta_speech: d.delta_speech,
            delta_noise: d.delta_noise,
            hist: vec![Complex64::default(); taps * mics * bins],
            phi: vec![Complex64::default(); bins * mics * taps],
            phi_noise: vec![Complex64::default(); bins * mics * taps],
            pow: vec![0.0; bins],
            min_pow: vec![0.0; bins],
            mins: (0..bins).map(|_| SlidingMin::new(d.min_window)).collect(),
            class: vec![BinClass::Unknown; bins],
            frame: 0,
        }
    }

    /// Fold in one frame of spectra (`spectrum[m * bins + k]`) and classify every bin. Returns the number of
    /// speech bins; zero during warm-up.
    pub fn update(&mut self, spectrum: &[Complex64]) -> usize {
        let (mics, bins, taps) = (self.mics, self.bins, self.taps);
        let slot = (self.frame % taps as u64) as usize;
        self.hist[slot * mics * bins..(slot + 1) * mics * bins].copy_from_slice(spectrum);
        let (b, a) = (self.beta, 1.0 - self.beta);
        // Warm-up frames are excluded from the minimum: the recursive averages still ramp up from zero there and
        // would pin the noise floor far too low for the whole tracking window.
        let warm = self.frame >= self.warmup as u64;
        let stamp = self.frame.saturating_sub(self.warmup as u64);
        let mut speech = 0;
        for k in 0..bins {
            let reference = spectrum[k].conj();
            let mut p = 0.0;
            for m in 0..mics {
                p += spectrum[m * bins + k].norm_sqr();
                for q in 0..taps {
                    // Frames before the first one count as silence.
                    let x = if (q as u64) <= self.frame {
                        let s = (slot + taps - q) % taps;
                        self.hist[s * mics * bins + m * bins + k]
                    } else {
                        Complex64::default()
                    };
                    let e = &mut self.phi[(k * mics + m) * taps + q];
                    *e = *e * b + x * reference * a;
                }
            }
            self.pow[k] = b * self.pow[k] + a * p;
            self.class[k] = if !warm {
                BinClass::Unknown
            } else {
                let min = self.mins[k].push(self.pow[k], stamp);
                self.min_pow[k] = min;
                if self.pow[k] <= self.delta_noise * min {
                    let r = k * mics * taps..(k + 1) * mics * taps;
                    self.phi_noise[r.clone()].copy_from_slice(&self.phi[r]);
                    BinClass::Noise
                } else if self.pow[k] > self.delta_speech * min {
                    speech += 1;
                    BinClass::Speech
                } else {
                    BinClass::Neither
                }
            };
        }
        self.frame += 1;
        speech
    }

    pub fn class(&self, k: usize) -> BinClass {
        self.class[k]
    }

    /// Spectrally subtracted cross-PSD of bin k: phi - phiNoise (the most recent noise frame of the bin).
    #[inline]
    pub fn phi_ss(&self, k: usize, m: usize, q: usize) -> Complex64 {
        let i = (k * self.mics + m) * self.taps + q;
        self.phi[i] - self.phi_noise[i]
    }

    pub fn pow(&self, k: usize) -> f64 {
        self.pow[k]
    }

    pub fn min_pow(&self, k: usize) -> f64 {
        self.min_pow[k]
    }

    /// Frames folded in so far.
    pub fn frames(&self) -> u64 {
        self.frame
    }

    pub fn in_warmup(&self) -> bool {
        self.frame <= self.warmup as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sliding_min_matches_brute_force() {
        let cap = 7;
        let mut s = SlidingMin::new(cap);
        let vals: Vec<f64> = (0..200u64).map(|i| ((i * 7919) % 101) as f64).collect();
        for (t, &v) in vals.iter().enumerate() {
            let got = s.push(v, t as u64);
            let lo = t.saturating_sub(cap - 1);
            let want = vals[lo..=t].iter().cloned().fold(f64::INFINITY, f64::min);
            assert_eq!(got, want, "t {t}");
        }
    }
}
