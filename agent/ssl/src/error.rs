use std::path::PathBuf;

/// Everything af-ssl can fail on. Input problems (geometry, configuration, audio files, sample counts) are
/// reported here and never panic. Underlying I/O, TOML and WAV errors are kept as `source()`, not repeated in
/// the message.
#[derive(Debug, thiserror::Error)]
pub enum SslError {
    #[error("invalid array geometry: {0}")]
    Geometry(String),
    #[error("invalid SSL configuration: {0}")]
    Config(String),
    #[error("cannot parse SSL configuration {path}")]
    ConfigParse {
        path: PathBuf,
        #[source]
        source: toml::de::Error,
    },
    #[error("cannot read {path}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("the audio has {got} channels but the microphone array has {expected}")]
    ChannelMismatch { expected: usize, got: usize },
    #[error("interleaved input of {len} samples is not a whole number of {channels}-channel frames")]
    RaggedInterleaved { len: usize, channels: usize },
    #[error("planar input channels differ in length ({first} vs {other})")]
    RaggedPlanar { first: usize, other: usize },
    #[error("audio sample rate {got} Hz does not match the localiser's {expected} Hz; resample first")]
    SampleRateMismatch { expected: u32, got: u32 },
    #[error("cannot read WAV {path}")]
    Wav {
        path: PathBuf,
        #[source]
        source: hound::Error,
    },
    #[error("unsupported WAV format in {path}: {detail}")]
    UnsupportedWav { path: PathBuf, detail: String },
    #[error("resampling {from} Hz -> {to} Hz failed: {detail}")]
    Resample { from: u32, to: u32, detail: String },
}

pub type Result<T, E = SslError> = std::result::Result<T, E>;
