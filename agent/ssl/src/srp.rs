//! SRP-PHAT baseline on the same STFT frames and candidate azimuths, for comparison with the DP-RTF tracker.
//!
//! Per pair and bin the cross-spectrum X_i conj(X_j) is smoothed over the same horizon as the DP-RTF cross-PSD
//! (beta), PHAT-normalised, and steered: SRP(d) = sum_ij sum_k Re(G_ij,k exp(-j 2 pi f_k tau_ij(d))).

use rustfft::num_complex::Complex64;

use crate::config::SslConfig;
use crate::error::{Result, SslError};
use crate::geometry::{ArrayGeometry, candidate_azimuths_deg};
use crate::localizer::Sample;
use crate::stft::Stft;

pub struct SrpPhat {
    stft: Stft,
    pairs: Vec<(usize, usize)>,
    bins: usize,
    directions: usize,
    beta: f64,
    cross: Vec<Complex64>,
    /// steer[(p * bins + k) * D + d] = exp(-j 2 pi f_k tau_p(d))
    steer: Vec<Complex64>,
    map: Vec<f64>,
    azimuths: Vec<f64>,
    frames: u64,
    hop_s: f64,
    half_window_s: f64,
}

/// One SRP-PHAT frame: the steered response over the candidate azimuths.
pub struct SrpFrame<'a> {
    pub index: u64,
    pub time_s: f64,
    pub map: &'a [f64],
}

impl SrpFrame<'_> {
    /// The `n` largest circular local maxima as (direction index, value), strongest first.
    pub fn top_peaks(&self, n: usize) -> Vec<(usize, f64)> {
        let d = self.map.len();
        let mut p: Vec<(usize, f64)> = (0..d)
            .filter(|&i| self.map[i] > self.map[(i + d - 1) % d] && self.map[i] >= self.map[(i + 1) % d])
            .map(|i| (i, self.map[i]))
            .collect();
        p.sort_by(|a, b| b.1.total_cmp(&a.1));
        p.truncate(n);
        p
    }
}

impl SrpPhat {
    pub fn new(geometry: &ArrayGeometry, cfg: &SslConfig) -> Result<Self> {
        let derived = cfg.derive(geometry.len())?;
        let pairs = geometry.pairs();
        let bins = derived.bins;
        let d = cfg.directions;
        let az = candidate_azimuths_deg(d);
        let mut steer = vec![Complex64::default(); pairs.len() * bins * d];
        for (p, &(i, j)) in pairs.iter().enumerate() {
            for k in 0..bins {
                let f = (cfg.bin_first + k) as f64 * cfg.sample_rate_hz as f64 / cfg.fft_len as f64;
                for (di, a) in az.iter().enumerate() {
                    let tau = geometry.pair_delay(i, j, a.to_radians(), cfg.speed_of_sound);
                    steer[(p * bins + k) * d + di] = Complex64::from_polar(1.0, -2.0 * std::f64::consts::PI * f * tau);
                }
            }
        }
        Ok(Self {
            stft: Stft::new(cfg, geometry.len()),
            cross: vec![Complex64::default(); pairs.len() * bins],
            pairs,
            bins,
            directions: d,
            beta: derived.beta,
            steer,
            map: vec![0.0; d],
            azimuths: az,
            frames: 0,
            hop_s: cfg.hop_s(),
            half_window_s: cfg.window_len as f64 / 2.0 / cfg.sample_rate_hz as f64,
        })
    }

    pub fn azimuths_deg(&self) -> &[f64] {
        &self.azimuths
    }

    pub fn push_planar<S: Sample>(
        &mut self,
        channels: &[&[S]],
        mut on_frame: impl FnMut(&SrpFrame<'_>),
    ) -> Result<usize> {
        if channels.len() != self.stft.mics() {
            return Err(SslError::ChannelMismatch { expected: self.stft.mics(), got: channels.len() });
        }
        let len = channels[0].len();
        if let Some(c) = channels.iter().find(|c| c.len() != len) {
            return Err(SslError::RaggedPlanar { first: len, other: c.len() });
        }
        let mut n = 0;
        #[allow(clippy::needless_range_loop)]
        for t in 0..len {
            if self.stft.push_sample(|c| channels[c][t].to_f64()) {
                self.process();
                on_frame(&SrpFrame {
                    index: self.frames - 1,
                    time_s: (self.frames - 1) as f64 * self.hop_s + self.half_window_s,
                    map: &self.map,
                });
                n += 1;
            }
        }
        Ok(n)
    }

    fn process(&mut self) {
        let (bins, d) = (self.bins, self.directions);
        let x = self.stft.spectrum();
        self.map.iter_mut().for_each(|v| *v = 0.0);
        for (p, &(i, j)) in self.pairs.iter().enumerate() {
            for k in 0..bins {
                let c = &mut self.cross[p * bins + k];
                *c = *c * self.beta + x[i * bins + k] * x[j * bins + k].conj() * (1.0 - self.beta);
                let norm = c.norm();
                if norm <= 0.0 {
                    continue;
                }
                let g = *c / norm;
                let s = &self.steer[(p * bins + k) * d..(p * bins + k + 1) * d];
                for (m, st) in self.map.iter_mut().zip(s) {
                    *m += g.re * st.re - g.im * st.im;
                }
            }
        }
        self.frames += 1;
    }
}
