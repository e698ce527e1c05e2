//! Streaming STFT framing: Hamming window, hop, FFT, and the band of bins used.

use std::sync::Arc;

use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};

use crate::config::SslConfig;

/// Collects multi-channel samples and emits the windowed spectra (bins `bin_first..=bin_last`) of every full
/// frame. Preallocated; `push_sample` never allocates.
pub struct Stft {
    mics: usize,
    window: Vec<f64>,
    hop: usize,
    bin_first: usize,
    bins: usize,
    /// Planar ring of the last `window.len()` samples per channel (channel-major).
    buf: Vec<f64>,
    filled: usize,
    fft: Arc<dyn Fft<f64>>,
    fft_buf: Vec<Complex64>,
    scratch: Vec<Complex64>,
    /// Spectra of the last frame, mic-major: spectrum[m * bins + k].
    spectrum: Vec<Complex64>,
}

impl Stft {
    pub fn new(cfg: &SslConfig, mics: usize) -> Self {
        let n = cfg.window_len;
        // Symmetric Hamming, as MATLAB's hamming(N) used by the reference implementation.
        let window = (0..n)
            .map(|i| {
                if n == 1 { 1.0 } else { 0.54 - 0.46 * (2.0 * std::f64::consts::PI * i as f64 / (n - 1) as f64).cos() }
            })
            .collect();
        let fft = FftPlanner::new().plan_fft_forward(cfg.fft_len);
        let scratch = vec![Complex64::default(); fft.get_inplace_scratch_len()];
        let bins = cfg.bin_last - cfg.bin_first + 1;
        Self {
            mics,
            window,
            hop: cfg.hop_len,
            bin_first: cfg.bin_first,
            bins,
            buf: vec![0.0; mics * n],
            filled: 0,
            fft_buf: vec![Complex64::default(); cfg.fft_len],
            scratch,
            fft,
            spectrum: vec![Complex64::default(); mics * bins],
        }
    }

    pub fn mics(&self) -> usize {
        self.mics
    }

    pub fn bins(&self) -> usize {
        self.bins
    }

    /// Append one multi-channel sample (one value per microphone). Returns true when a frame completed; its
    /// spectra are then in `spectrum()` until the next completed frame.
    #[inline]
    pub fn push_sample(&mut self, mut sample: impl FnMut(usize) -> f64) -> bool {
        let n = self.window.len();
        for m in 0..self.mics {
            self.buf[m * n + self.filled] = sample(m);
        }
        self.filled += 1;
        if self.filled < n {
            return false;
        }
        self.transform();
        // Keep the overlap: the last n - hop samples move to the front.
        for m in 0..self.mics {
            self.buf.copy_within(m * n + self.hop..(m + 1) * n, m * n);
        }
        self.filled = n - self.hop;
        true
    }

    fn transform(&mut self) {
        let n = self.window.len();
        for m in 0..self.mics {
            let x = &self.buf[m * n..(m + 1) * n];
            for (i, c) in self.fft_buf.iter_mut().enumerate() {
                *c = if i < n { Complex64::new(x[i] * self.window[i], 0.0) } else { Complex64::default() };
            }
            self.fft.process_with_scratch(&mut self.fft_buf, &mut self.scratch);
            self.spectrum[m * self.bins..(m + 1) * self.bins]
                .copy_from_slice(&self.fft_buf[self.bin_first..self.bin_first + self.bins]);
        }
    }

    /// Spectra of the last frame: `spectrum()[m * bins + k]` for microphone m and band bin k.
    pub fn spectrum(&self) -> &[Complex64] {
        &self.spectrum
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_every_hop_and_resolves_a_bin_centred_tone() {
        let cfg = SslConfig::default();
        let mut stft = Stft::new(&cfg, 2);
        let k0 = 20usize; // 1250 Hz
        let mut frames = 0;
        for t in 0..1024usize {
            let v = (2.0 * std::f64::consts::PI * k0 as f64 * t as f64 / 256.0).cos();
            if stft.push_sample(|m| if m == 0 { v } else { 0.5 * v }) {
                frames += 1;
                let s = stft.spectrum();
                let peak = (0..stft.bins()).max_by(|&a, &b| s[a].norm().total_cmp(&s[b].norm())).unwrap();
                assert_eq!(peak + cfg.bin_first, k0);
                // A unit cosine centred on a bin gives half the window sum there.
                let want = stft.window.iter().sum::<f64>() / 2.0;
                assert!((s[peak].norm() / want - 1.0).abs() < 0.01, "{} vs {want}", s[peak].norm());
                assert!((s[stft.bins() + peak].norm() / s[peak].norm() - 0.5).abs() < 1e-12);
            }
        }
        // 1024 samples: frames end at 256, 384, ..., 1024.
        assert_eq!(frames, 7);
    }
}
