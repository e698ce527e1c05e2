//! The streaming localiser: samples in, one result per STFT frame out.

use crate::config::{Derived, SslConfig};
use crate::ctf::{CtfBank, MAX_MICS, MAX_TAPS};
use crate::error::{Result, SslError};
use crate::geometry::{ArrayGeometry, candidate_azimuths_deg};
use crate::mixture::{Feature, Mixture, extract_features};
use crate::peaks::{Peak, find_peaks, track_peaks};
use crate::psd::{BinClass, PsdTracker};
use crate::stft::Stft;
use crate::tracker::Tracker;

/// An audio sample type the localiser accepts. Integers are scaled to [-1, 1).
pub trait Sample: Copy {
    fn to_f64(self) -> f64;
}

impl Sample for f64 {
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
}

impl Sample for f32 {
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
}

impl Sample for i16 {
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64 / 32768.0
    }
}

impl Sample for i32 {
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64 / 2_147_483_648.0
    }
}

/// What happened in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameStatus {
    /// One of the first L frames: statistics warm up, the weights relax toward uniform.
    WarmUp,
    /// Fewer speech bins than `min_speech_fraction`: no update, the weights relax.
    Skipped,
    /// Enough speech bins but no feature passed the consistency test: treated as skipped.
    NoFeatures,
    /// The weights were updated from this frame's features.
    Updated,
}

/// The result of one frame. Owned by the localiser and reused, so a callback receives it by reference.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Frame number since the start of the stream.
    pub index: u64,
    /// Time of the window centre in seconds: start time + (index * hop + window / 2) / fs.
    pub time_s: f64,
    pub status: FrameStatus,
    pub speech_bins: usize,
    pub features: usize,
    weights: Vec<f64>,
    evidence: Vec<f64>,
    peaks: Vec<Peak>,
}

impl Frame {
    /// Weights over the candidate azimuths (`Localizer::azimuths_deg`), summing to one.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// The tracker's smoothed evidence over the candidate azimuths (what its measurements are taken from; the
    /// frames' own evidence, the weights' ~0.5 s memory left out), summing to one.
    pub fn evidence(&self) -> &[f64] {
        &self.evidence
    }

    /// Detected peaks, strongest first.
    pub fn peaks(&self) -> &[Peak] {
        &self.peaks
    }
}

/// Turn, in direction steps, that `Localizer::rotate_array` accumulates before it shifts the weights by whole
/// steps. The turn comes from the robot's visual odometry, whose yaw errs by a few degrees exactly when SSL
/// matters most: a close talker crossing the view drags it. Shifting at half a step fed that error back: on the
/// simulated Spark fleet a person walking past a robot that had turned 2.5 degrees made the weights jump a whole
/// step just as his peak was forming, it rose 0.23 s later, the odometry followed him meanwhile, and its yaw
/// error moved the weights further (spark3, 8 s cut, 12 seeds: ATE 0.011 m mean with one 0.11 m failure, against
/// 0.0015 m with three quarters). A real turn is still followed, at most three quarters of a step behind;
/// templates turned continuously under the weights (no quantisation at all) did worse still (0.025 m), as every
/// degree of the error reached the weights.
pub const SHIFT_AT_STEPS: f64 = 0.75;

/// How far from a track `track_peaks` looks for the weights' maximum whose weight and region the track's peak
/// takes, degrees: the weights trail a walking talker by up to ~0.5 s.
const REGION_SEARCH_DEG: f64 = 20.0;

/// Online multi-source DP-RTF localiser. Everything is allocated in `new`; pushing samples does not allocate.
pub struct Localizer {
    cfg: SslConfig,
    derived: Derived,
    geometry: ArrayGeometry,
    pairs: Vec<(usize, usize)>,
    azimuths: Vec<f64>,
    stft: Stft,
    psd: PsdTracker,
    ctf: CtfBank,
    mixture: Mixture,
    tracker: Tracker,
    features: Vec<Feature>,
    frame: Frame,
    frames_done: u64,
    start_time_s: f64,
    /// Array rotation reported by `rotate_array` not yet applied to the weights (less than `SHIFT_AT_STEPS` of a
    /// direction step), degrees.
    pending_yaw_deg: f64,
}

impl Localizer {
    pub fn new(geometry: ArrayGeometry, cfg: SslConfig) -> Result<Self> {
        let mics = geometry.len();
        let derived = cfg.derive(mics)?;
        if mics > MAX_MICS {
            return Err(SslError::Config(format!("at most {MAX_MICS} microphones are supported, got {mics}")));
        }
        if cfg.ctf_taps > MAX_TAPS {
            return Err(SslError::Config(format!("ctf_taps is at most {MAX_TAPS}, got {}", cfg.ctf_taps)));
        }
        let pairs = geometry.pairs();
        let bins = derived.bins;
        let stft = Stft::new(&cfg, mics);
        let psd = PsdTracker::new(&derived, cfg.ctf_taps);
        let ctf = CtfBank::new(mics, cfg.ctf_taps, bins, derived.forgetting, cfg.rls_init);
        let mixture = Mixture::new(&cfg, &geometry);
        let azimuths = candidate_azimuths_deg(cfg.directions);
        let tracker = Tracker::new(&cfg.tracker, &azimuths, cfg.hop_s());
        let frame = Frame {
            index: 0,
            time_s: 0.0,
            status: FrameStatus::WarmUp,
            speech_bins: 0,
            features: 0,
            weights: vec![1.0 / cfg.directions as f64; cfg.directions],
            evidence: vec![1.0 / cfg.directions as f64; cfg.directions],
            peaks: Vec::with_capacity(cfg.max_peaks),
        };
        Ok(Self {
            azimuths,
            tracker,
            features: Vec::with_capacity(bins * pairs.len()),
            pairs,
            stft,
            psd,
            ctf,
            mixture,
            frame,
            frames_done: 0,
            start_time_s: 0.0,
            pending_yaw_deg: 0.0,
            derived,
            geometry,
            cfg,
        })
    }

    /// Offset added to every frame time (e.g. the stream's start on the sensor clock).
    pub fn with_start_time(mut self, start_time_s: f64) -> Self {
        self.start_time_s = start_time_s;
        self
    }

    pub fn config(&self) -> &SslConfig {
        &self.cfg
    }

    pub fn derived(&self) -> &Derived {
        &self.derived
    }

    pub fn geometry(&self) -> &ArrayGeometry {
        &self.geometry
    }

    pub fn mics(&self) -> usize {
        self.geometry.len()
    }

    /// Candidate azimuths in degrees, the index space of `Frame::weights`.
    pub fn azimuths_deg(&self) -> &[f64] {
        &self.azimuths
    }

    /// Tells the localiser that the array turned by `yaw_deg` (counter-clockwise about its normal, seen from
    /// above; e.g. from the robot's odometry) since the last call. The weights are the method's memory of where
    /// sources are, built up over many frames; while the robot turns they would smear over the directions it
    /// turns through and a source would only show as a peak once the robot stopped. Shifting them keeps that
    /// memory fixed to the room instead of the array. The shift is by whole direction steps (the rest is carried
    /// to the next call), so no interpolation blurs the weights; the peaks follow with the next frame. A shift
    /// waits until the turn not yet applied reaches [`SHIFT_AT_STEPS`] of a step.
    pub fn rotate_array(&mut self, yaw_deg: f64) {
        if !yaw_deg.is_finite() {
            return;
        }
        let step = 360.0 / self.cfg.directions as f64;
        // The tracks take the whole turn at once: their azimuths are continuous, and a turn they are told is
        // kept out of their rates.
        self.tracker.rotate(yaw_deg);
        self.pending_yaw_deg += yaw_deg;
        if self.pending_yaw_deg.abs() >= SHIFT_AT_STEPS * step {
            let steps = (self.pending_yaw_deg / step).round();
            self.mixture.shift(steps as i64);
            self.pending_yaw_deg -= steps * step;
        }
    }

    /// The SIMD path chosen at run time.
    pub fn isa_name(&self) -> &'static str {
        self.ctf.isa_name()
    }

    /// Push interleaved samples (`data[t * M + m]`), any number of whole multi-channel frames. `on_frame` is
    /// called for every completed STFT frame. Returns the number of frames completed.
    pub fn push_interleaved<S: Sample>(&mut self, data: &[S], mut on_frame: impl FnMut(&Frame)) -> Result<usize> {
        let m = self.mics();
        if !data.len().is_multiple_of(m) {
            return Err(SslError::RaggedInterleaved { len: data.len(), channels: m });
        }
        let mut n = 0;
        for chunk in data.chunks_exact(m) {
            if self.stft.push_sample(|c| chunk[c].to_f64()) {
                self.process_frame();
                on_frame(&self.frame);
                n += 1;
            }
        }
        Ok(n)
    }

    /// Push planar samples: one slice per microphone, all of the same length.
    pub fn push_planar<S: Sample>(&mut self, channels: &[&[S]], mut on_frame: impl FnMut(&Frame)) -> Result<usize> {
        if channels.len() != self.mics() {
            return Err(SslError::ChannelMismatch { expected: self.mics(), got: channels.len() });
        }
        let len = channels[0].len();
        if let Some(c) = channels.iter().find(|c| c.len() != len) {
            return Err(SslError::RaggedPlanar { first: len, other: c.len() });
        }
        let mut n = 0;
        // One multi-channel sample at a time across all channels (the closure reads channel c at time t).
        #[allow(clippy::needless_range_loop)]
        for t in 0..len {
            if self.stft.push_sample(|c| channels[c][t].to_f64()) {
                self.process_frame();
                on_frame(&self.frame);
                n += 1;
            }
        }
        Ok(n)
    }

    fn process_frame(&mut self) {
        let speech = self.psd.update(self.stft.spectrum());
        let bins = self.derived.bins;
        let status = if self.psd.in_warmup() {
            FrameStatus::WarmUp
        } else if (speech as f64) < self.cfg.min_speech_fraction * bins as f64 || speech == 0 {
            FrameStatus::Skipped
        } else {
            self.ctf.begin_frame();
            for k in 0..bins {
                if self.psd.class(k) == BinClass::Speech {
                    let psd = &self.psd;
                    self.ctf.set_speech_bin(k, |m, q| psd.phi_ss(k, m, q));
                }
            }
            self.ctf.update();
            self.features.clear();
            for k in 0..bins {
                if let Some(block) = self.ctf.first_tap_block(k) {
                    extract_features(block, self.mics(), &self.pairs, self.cfg.consistency_min, k, &mut self.features);
                }
            }
            if self.features.is_empty() { FrameStatus::NoFeatures } else { FrameStatus::Updated }
        };
        match status {
            FrameStatus::Updated => self.mixture.update(&self.features),
            _ => self.mixture.relax(),
        }
        let f = &mut self.frame;
        f.index = self.frames_done;
        f.time_s = self.start_time_s
            + (self.frames_done as f64 * self.cfg.hop_len as f64 + self.cfg.window_len as f64 / 2.0)
                / self.cfg.sample_rate_hz as f64;
        f.status = status;
        f.speech_bins = speech;
        f.features = if status == FrameStatus::Updated { self.features.len() } else { 0 };
        f.weights.copy_from_slice(self.mixture.weights());
        if self.cfg.tracker.enabled {
            self.tracker.step((status == FrameStatus::Updated).then(|| self.mixture.evidence()));
            f.evidence.copy_from_slice(self.tracker.smoothed_evidence());
            track_peaks(
                self.tracker.reported(),
                &f.weights,
                self.cfg.max_peaks,
                &self.cfg.region,
                REGION_SEARCH_DEG,
                &mut f.peaks,
            );
        } else {
            find_peaks(
                &f.weights,
                &self.azimuths,
                self.cfg.peak_min_weight,
                self.cfg.max_peaks,
                &self.cfg.region,
                &mut f.peaks,
            );
        }
        self.frames_done += 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_turns_wait_for_three_quarters_of_a_step() {
        let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
        let mut loc = Localizer::new(g, SslConfig::default()).unwrap();
        // Weight i + 1 at direction i (normalised): which direction's weight sits at 0 shows the net shift.
        let marked: Vec<f64> = (0..72).map(|i| 1.0 + i as f64).collect();
        let total: f64 = marked.iter().sum();
        loc.mixture.set_weights_for_test(&marked.iter().map(|v| v / total).collect::<Vec<_>>());
        let at_zero = |loc: &Localizer| (loc.mixture.weights()[0] * total).round() as usize;
        // 3.5 degrees (past half of the 5-degree step, short of three quarters), shaking by +-0.2: no shift.
        loc.rotate_array(3.5);
        for k in 0..20 {
            loc.rotate_array(if k % 2 == 0 { 0.2 } else { -0.2 });
            assert_eq!(at_zero(&loc), 1, "shifted at shake {k}");
        }
        // 3.8 in all: one step (direction 1's weight moves to 0), remainder -1.2.
        loc.rotate_array(0.3);
        assert_eq!(at_zero(&loc), 2);
        // Back by 2.5 (remainder -3.7): still no shift; 0.1 more and it shifts back.
        loc.rotate_array(-2.5);
        assert_eq!(at_zero(&loc), 2);
        loc.rotate_array(-0.1);
        assert_eq!(at_zero(&loc), 1);
        // A fast turn in one call shifts by the nearest whole number of steps: 12 degrees on the remainder 1.2
        // make 13.2, three steps.
        loc.rotate_array(12.0);
        assert_eq!(at_zero(&loc), 4);
    }
}
