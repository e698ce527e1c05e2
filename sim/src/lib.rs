//! af-sim: generates multi-robot RGB-D and microphone-array datasets from scenario files.
//!
//! A scenario (`configs/scenarios/*.toml`, see [`scenario`]) describes a room with furniture and textures,
//! robots of several types carrying the device of `configs/azure_kinect.toml` along waypoint paths, walking
//! people, and the sounds they make. [`generate::generate`] renders every robot's colour, depth and mask images
//! at the camera rate ([`render`]), simulates what every robot's microphone array records in the reverberant
//! room ([`audio`]), and writes the dataset format of the design document with af-common's dataset writer,
//! with ground truth.
//! Everything random comes from ChaCha streams derived from one seed ([`rng`]), so a seed gives the same bytes.

pub mod audio;
pub mod bench;
pub mod composite;
pub mod generate;
pub mod geometry;
pub mod lighting;
pub mod map;
pub mod par;
pub mod render;
pub mod rng;
pub mod scenario;
pub mod stats;
pub mod texture;
pub mod trajectory;
pub mod world;

use std::path::PathBuf;

pub use generate::{Options, Summary, generate};
pub use scenario::LoadedScenario;
pub use world::World;

/// Floor as an integer without a libm call (the x86-64 baseline has no rounding instruction, and the renderer
/// and the delay lines floor millions of coordinates per second).
#[inline]
pub fn floor_i64(x: f64) -> i64 {
    let i = x as i64;
    i - i64::from(x < i as f64)
}

/// Errors of the simulator.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A configuration file is unreadable or invalid; the message names the file, the key and the reason.
    #[error(transparent)]
    Config(#[from] af_common::config::ConfigError),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Image { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Audio { path: PathBuf, message: String },
    #[error("{path}: {message}")]
    Write { path: PathBuf, message: String },
    /// Writing the dataset (af-common's writer) failed.
    #[error(transparent)]
    Dataset(#[from] af_common::dataset::DatasetError),
}
