//! SSL configuration: every constant of the reference method, with the reference values as defaults except
//! the step size (see the crate docs; configs/ssl.toml documents each key), and the quantities derived from them
//! at start.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Result, SslError};
use crate::mcmt;
pub use crate::tracker::TrackerConfig;

/// How the obstacle region around a peak is bounded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegionMode {
    /// Walk down both slopes of the weight curve until it rises again or falls below `delta` times the peak.
    Delta,
    /// A fixed width centred on the peak, taken from `fixed_width_deg[robot]`.
    Fixed,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegionConfig {
    pub mode: RegionMode,
    /// Fraction of the peak weight below which the delta rule stops, in [0, 1].
    pub delta: f64,
    /// Robot type whose fixed width is used in `fixed` mode.
    pub robot: String,
    /// Fixed region widths per robot type, degrees.
    pub fixed_width_deg: BTreeMap<String, f64>,
}

impl Default for RegionConfig {
    fn default() -> Self {
        Self {
            mode: RegionMode::Delta,
            delta: 0.5,
            robot: "spark_t".into(),
            fixed_width_deg: BTreeMap::from([("spark_t".into(), 10.0), ("manipulator".into(), 20.0)]),
        }
    }
}

/// The RLS forgetting factor: a fixed value, or derived from Q and M.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Forgetting {
    Value(f64),
    Rule(ForgettingRule),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ForgettingRule {
    Auto,
}

/// The constants of the online DP-RTF localiser (../shared/docs/ssl-reference.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SslConfig {
    pub sample_rate_hz: u32,
    pub window_len: usize,
    pub hop_len: usize,
    pub fft_len: usize,
    /// First and last (inclusive) 0-based FFT bins used.
    pub bin_first: usize,
    pub bin_last: usize,
    /// Q, the number of CTF taps per microphone.
    pub ctf_taps: usize,
    /// Cross-PSD smoothing horizon; L = ceil(psd_smoothing_s / hop duration), beta = (L-1)/(L+1).
    pub psd_smoothing_s: f64,
    /// Minimum-tracking horizon; N_min = floor(noise_window_s * fs / hop) - L + 1.
    pub noise_window_s: f64,
    /// Quantiles of the maximum of B Erlang values that give delta_s and delta_n (MCMT).
    pub speech_quantile: f64,
    pub noise_quantile: f64,
    /// Frames with a smaller fraction of speech bins are skipped.
    pub min_speech_fraction: f64,
    /// Initial P = rls_init * I (the information form starts at I / rls_init).
    pub rls_init: f64,
    /// RLS forgetting factor lambda: a number, or "auto" for (P_ls-1)/(P_ls+1) with P_ls = ceil(Q / sqrt(M-1)).
    pub forgetting: Forgetting,
    /// Consistency threshold on the two estimates of a pair's DP-RTF.
    pub consistency_min: f64,
    pub speed_of_sound: f64,
    /// D, candidate azimuths evenly spaced over (-180, 180].
    pub directions: usize,
    /// Variance sigma^2 of the complex Gaussian components.
    pub variance: f64,
    /// Exponentiated-gradient step eta, entropy weight gamma, and the cap on one step's multiplicative gain.
    pub step_size: f64,
    pub entropy_weight: f64,
    pub max_step_gain: f64,
    /// Circular smoothing weight of each neighbour after an update.
    pub spatial_smoothing: f64,
    /// Relaxation toward uniform on skipped and warm-up frames.
    pub relaxation: f64,
    /// Peaks are strict circular local maxima above this weight; at most max_peaks, strongest first.
    pub peak_min_weight: f64,
    pub max_peaks: usize,
    pub region: RegionConfig,
    /// The multi-target tracker that turns the frames' evidence into the reported peaks.
    pub tracker: TrackerConfig,
}

impl Default for SslConfig {
    fn default() -> Self {
        Self {
            sample_rate_hz: 16_000,
            window_len: 256,
            hop_len: 128,
            fft_len: 256,
            bin_first: 1,
            bin_last: 63,
            ctf_taps: 8,
            psd_smoothing_s: 0.2,
            noise_window_s: 3.0,
            speech_quantile: 0.9,
            noise_quantile: 0.5,
            min_speech_fraction: 0.05,
            rls_init: 1e3,
            forgetting: Forgetting::Rule(ForgettingRule::Auto),
            consistency_min: 0.5,
            speed_of_sound: 343.0,
            directions: 72,
            variance: 0.1,
            step_size: 0.2,
            entropy_weight: 0.1,
            max_step_gain: 100.0,
            spatial_smoothing: 0.02,
            relaxation: 0.065,
            peak_min_weight: 0.04,
            max_peaks: 5,
            region: RegionConfig::default(),
            tracker: TrackerConfig::default(),
        }
    }
}

impl SslConfig {
    pub fn from_toml_str(text: &str) -> std::result::Result<Self, toml::de::Error> {
        toml::from_str(text)
    }

    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| SslError::Io { path: path.into(), source })?;
        let cfg = Self::from_toml_str(&text).map_err(|source| SslError::ConfigParse { path: path.into(), source })?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(SslError::Config(m));
        if self.sample_rate_hz == 0 {
            return bad("sample_rate_hz must be positive".into());
        }
        if self.window_len == 0 || self.hop_len == 0 || self.hop_len > self.window_len {
            return bad(format!("need 0 < hop_len ({}) <= window_len ({})", self.hop_len, self.window_len));
        }
        if self.fft_len < self.window_len {
            return bad(format!("fft_len ({}) must be >= window_len ({})", self.fft_len, self.window_len));
        }
        if self.bin_first > self.bin_last || self.bin_last > self.fft_len / 2 {
            return bad(format!(
                "need bin_first ({}) <= bin_last ({}) <= fft_len/2 ({})",
                self.bin_first,
                self.bin_last,
                self.fft_len / 2
            ));
        }
        if self.ctf_taps == 0 {
            return bad("ctf_taps must be >= 1".into());
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        for (name, v) in [
            ("psd_smoothing_s", self.psd_smoothing_s),
            ("noise_window_s", self.noise_window_s),
            ("rls_init", self.rls_init),
            ("speed_of_sound", self.speed_of_sound),
            ("variance", self.variance),
            ("step_size", self.step_size),
            ("max_step_gain", self.max_step_gain),
        ] {
            if !pos(v) {
                return bad(format!("{name} must be positive and finite, got {v}"));
            }
        }
        for (name, v) in [("speech_quantile", self.speech_quantile), ("noise_quantile", self.noise_quantile)] {
            if !(v > 0.0 && v < 1.0) {
                return bad(format!("{name} must lie in (0, 1), got {v}"));
            }
        }
        for (name, v) in [
            ("min_speech_fraction", self.min_speech_fraction),
            ("consistency_min", self.consistency_min),
            ("relaxation", self.relaxation),
            ("region.delta", self.region.delta),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return bad(format!("{name} must lie in [0, 1], got {v}"));
            }
        }
        if !(self.entropy_weight.is_finite() && self.entropy_weight >= 0.0) {
            return bad(format!("entropy_weight must be >= 0, got {}", self.entropy_weight));
        }
        if !(self.spatial_smoothing.is_finite() && self.spatial_smoothing >= 0.0) {
            return bad(format!("spatial_smoothing must be >= 0, got {}", self.spatial_smoothing));
        }
        if !(self.peak_min_weight.is_finite() && self.peak_min_weight >= 0.0) {
            return bad(format!("peak_min_weight must be >= 0, got {}", self.peak_min_weight));
        }
        if let Forgetting::Value(l) = self.forgetting
            && !(l > 0.0 && l <= 1.0)
        {
            return bad(format!("forgetting must lie in (0, 1], got {l}"));
        }
        if self.directions < 3 {
            return bad(format!("directions must be >= 3, got {}", self.directions));
        }
        self.tracker.validate().map_err(SslError::Config)?;
        if self.region.mode == RegionMode::Fixed {
            match self.region.fixed_width_deg.get(&self.region.robot) {
                Some(w) if w.is_finite() && *w >= 0.0 && *w <= 360.0 => {}
                Some(w) => return bad(format!("fixed width {w} for robot {:?} outside [0, 360]", self.region.robot)),
                None => {
                    return bad(format!(
                        "region.robot {:?} has no entry in region.fixed_width_deg (have {:?})",
                        self.region.robot,
                        self.region.fixed_width_deg.keys().collect::<Vec<_>>()
                    ));
                }
            }
        }
        Ok(())
    }

    /// Duration of one hop, seconds.
    pub fn hop_s(&self) -> f64 {
        self.hop_len as f64 / self.sample_rate_hz as f64
    }

    /// Quantities derived from the constants for an array of `mics` microphones.
    pub fn derive(&self, mics: usize) -> Result<Derived> {
        self.validate()?;
        if mics < 2 {
            return Err(SslError::Config(format!("need at least 2 microphones, got {mics}")));
        }
        let hop_s = self.hop_s();
        // The small epsilon keeps 0.2 s / 8 ms = 25 from rounding up to 26 through floating-point noise.
        let smoothing_frames = ((self.psd_smoothing_s / hop_s) - 1e-9).ceil().max(1.0) as usize;
        let beta = (smoothing_frames as f64 - 1.0) / (smoothing_frames as f64 + 1.0);
        let window_frames =
            (self.noise_window_s * self.sample_rate_hz as f64 / self.hop_len as f64 + 1e-9).floor() as i64;
        let min_window = window_frames - smoothing_frames as i64 + 1;
        if min_window < 1 {
            return Err(SslError::Config(format!(
                "noise_window_s {} is shorter than the PSD smoothing horizon",
                self.noise_window_s
            )));
        }
        let min_window = min_window as usize;
        let forgetting = match self.forgetting {
            Forgetting::Value(l) => l,
            Forgetting::Rule(ForgettingRule::Auto) => {
                let p_ls = (self.ctf_taps as f64 / ((mics - 1) as f64).sqrt() - 1e-9).ceil().max(1.0);
                (p_ls - 1.0) / (p_ls + 1.0)
            }
        };
        if forgetting <= 0.0 {
            // P_ls = 1 (very few taps, many mics) would give lambda = 0, i.e. P / 0.
            return Err(SslError::Config(format!(
                "derived forgetting factor is 0 for Q = {} and M = {mics}; set `forgetting` explicitly",
                self.ctf_taps
            )));
        }
        let thresholds =
            mcmt::Thresholds::compute(smoothing_frames, min_window, self.speech_quantile, self.noise_quantile);
        Ok(Derived {
            mics,
            bins: self.bin_last - self.bin_first + 1,
            smoothing_frames,
            beta,
            min_window,
            forgetting,
            delta_speech: thresholds.delta_speech,
            delta_noise: thresholds.delta_noise,
        })
    }
}

/// Values computed at start from the configuration and the number of microphones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Derived {
    pub mics: usize,
    /// K, the number of bins used.
    pub bins: usize,
    /// L: PSD smoothing horizon in frames (also the warm-up length).
    pub smoothing_frames: usize,
    pub beta: f64,
    /// N_min: frames in the minimum-tracking window.
    pub min_window: usize,
    /// RLS forgetting factor lambda.
    pub forgetting: f64,
    /// MCMT thresholds delta_s (speech) and delta_n (noise).
    pub delta_speech: f64,
    pub delta_noise: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reference_values_are_derived() {
        let d = SslConfig::default().derive(7).unwrap();
        assert_eq!(d.smoothing_frames, 25);
        assert!((d.beta - 24.0 / 26.0).abs() < 1e-15);
        assert_eq!(d.min_window, 351);
        assert!((d.forgetting - 0.6).abs() < 1e-15, "lambda {}", d.forgetting);
        assert!((d.delta_speech - 2.81).abs() < 0.01, "delta_s {}", d.delta_speech);
        assert!((d.delta_noise - 2.52).abs() < 0.01, "delta_n {}", d.delta_noise);
        assert_eq!(d.bins, 63);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_rejected() {
        assert!(SslConfig::from_toml_str("ctf_tapz = 8").is_err());
        assert!(SslConfig::from_toml_str("[region]\nwidth = 3").is_err());
        let c = SslConfig::from_toml_str("hop_len = 512").unwrap();
        assert!(c.validate().is_err());
        let c = SslConfig::from_toml_str("[region]\nmode = \"fixed\"\nrobot = \"tank\"").unwrap();
        assert!(c.validate().is_err());
        let c = SslConfig::from_toml_str("[region]\nmode = \"fixed\"\nrobot = \"manipulator\"").unwrap();
        c.validate().unwrap();
        assert_eq!(c.region.fixed_width_deg["manipulator"], 20.0);
        assert!(SslConfig::default().derive(1).is_err());
        let c = SslConfig::from_toml_str("forgetting = 0.9").unwrap();
        assert_eq!(c.derive(7).unwrap().forgetting, 0.9);
        assert!(SslConfig::from_toml_str("forgetting = \"sometimes\"").is_err());
        // Four microphones: P_ls = ceil(8 / sqrt(3)) = 5, lambda = 4/6.
        let d = SslConfig::default().derive(4).unwrap();
        assert!((d.forgetting - 4.0 / 6.0).abs() < 1e-15);
    }

    #[test]
    fn shipped_config_file_equals_defaults() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ssl.toml");
        let cfg = SslConfig::load(&path).unwrap();
        assert_eq!(cfg, SslConfig::default());
    }
}
