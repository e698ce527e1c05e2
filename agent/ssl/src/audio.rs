//! Multi-channel WAV input and sample-rate conversion to the localiser's rate.

use std::path::Path;

use rubato::audioadapter_buffers::direct::SequentialSliceOfVecs;
use rubato::{Fft, FixedSync, Resampler};

use crate::error::{Result, SslError};

/// Planar audio: `channels[m][t]`, scaled to [-1, 1] for integer formats.
#[derive(Debug, Clone, PartialEq)]
pub struct Audio {
    pub sample_rate_hz: u32,
    pub channels: Vec<Vec<f64>>,
}

impl Audio {
    pub fn frames(&self) -> usize {
        self.channels.first().map_or(0, |c| c.len())
    }

    pub fn duration_s(&self) -> f64 {
        self.frames() as f64 / self.sample_rate_hz as f64
    }

    /// Read a PCM WAV: 16-, 24- or 32-bit integer, or 32-bit float.
    pub fn read_wav(path: &Path) -> Result<Self> {
        let wav_err = |source| SslError::Wav { path: path.into(), source };
        let mut reader = hound::WavReader::open(path).map_err(wav_err)?;
        let spec = reader.spec();
        let ch = spec.channels as usize;
        if ch == 0 {
            return Err(SslError::UnsupportedWav { path: path.into(), detail: "zero channels".into() });
        }
        let samples: Vec<f64> = match (spec.sample_format, spec.bits_per_sample) {
            (hound::SampleFormat::Int, bits @ (16 | 24 | 32)) => {
                let scale = 1.0 / (1u64 << (bits - 1)) as f64;
                reader
                    .samples::<i32>()
                    .map(|s| s.map(|v| v as f64 * scale))
                    .collect::<std::result::Result<_, _>>()
                    .map_err(wav_err)?
            }
            (hound::SampleFormat::Float, 32) => reader
                .samples::<f32>()
                .map(|s| s.map(|v| v as f64))
                .collect::<std::result::Result<_, _>>()
                .map_err(wav_err)?,
            (fmt, bits) => {
                return Err(SslError::UnsupportedWav {
                    path: path.into(),
                    detail: format!("{bits}-bit {fmt:?} samples (supported: 16/24/32-bit integer, 32-bit float)"),
                });
            }
        };
        if !samples.len().is_multiple_of(ch) {
            return Err(SslError::UnsupportedWav { path: path.into(), detail: "truncated final sample frame".into() });
        }
        let frames = samples.len() / ch;
        let mut channels = vec![Vec::with_capacity(frames); ch];
        for frame in samples.chunks_exact(ch) {
            for (c, v) in channels.iter_mut().zip(frame) {
                c.push(*v);
            }
        }
        Ok(Self { sample_rate_hz: spec.sample_rate, channels })
    }

    /// Write as PCM WAV: `bits` = 16, 24 or 32 with `float` = false (values clipped to [-1, 1)), or 32-bit float.
    pub fn write_wav(&self, path: &Path, bits: u16, float: bool) -> Result<()> {
        let unsupported = |detail: String| SslError::UnsupportedWav { path: path.into(), detail };
        if !matches!((bits, float), (16 | 24 | 32, false) | (32, true)) {
            return Err(unsupported(format!("cannot write {bits}-bit {}", if float { "float" } else { "integer" })));
        }
        let ch = u16::try_from(self.channels.len()).map_err(|_| unsupported("too many channels".into()))?;
        if ch == 0 || self.channels.iter().any(|c| c.len() != self.frames()) {
            return Err(unsupported("channels missing or of unequal length".into()));
        }
        let spec = hound::WavSpec {
            channels: ch,
            sample_rate: self.sample_rate_hz,
            bits_per_sample: bits,
            sample_format: if float { hound::SampleFormat::Float } else { hound::SampleFormat::Int },
        };
        let wav_err = |source| SslError::Wav { path: path.into(), source };
        let mut w = hound::WavWriter::create(path, spec).map_err(wav_err)?;
        let full = (1i64 << (bits - 1)) as f64;
        for t in 0..self.frames() {
            for c in &self.channels {
                if float {
                    w.write_sample(c[t] as f32).map_err(wav_err)?;
                } else {
                    w.write_sample((c[t] * full).round().clamp(-full, full - 1.0) as i32).map_err(wav_err)?;
                }
            }
        }
        w.finalize().map_err(wav_err)
    }

    /// Convert to `rate_hz` with a band-limited (FFT-based synchronous) resampler; a no-op at the same rate.
    /// The resampler's delay is trimmed, so sample t of the output is time t / rate_hz of the input.
    pub fn resampled(self, rate_hz: u32) -> Result<Self> {
        if rate_hz == self.sample_rate_hz || self.channels.is_empty() {
            return Ok(Self { sample_rate_hz: rate_hz, ..self });
        }
        let err = |detail: String| SslError::Resample { from: self.sample_rate_hz, to: rate_hz, detail };
        let frames = self.frames();
        let ch = self.channels.len();
        let mut rs = Fft::<f64>::new(self.sample_rate_hz as usize, rate_hz as usize, 1024, ch, FixedSync::Input)
            .map_err(|e| err(e.to_string()))?;
        let input = SequentialSliceOfVecs::new(&self.channels, ch, frames).map_err(|e| err(e.to_string()))?;
        let out = rs.process_all(&input, frames, None).map_err(|e| err(e.to_string()))?;
        let data = out.take_data();
        let n = data.len() / ch;
        let mut channels = vec![Vec::with_capacity(n); ch];
        for frame in data.chunks_exact(ch) {
            for (c, v) in channels.iter_mut().zip(frame) {
                c.push(*v);
            }
        }
        Ok(Self { sample_rate_hz: rate_hz, channels })
    }
}
