//! AcousticFusion server mapping (see the crate description).
//!
//! - [`vocab`]: binary bag-of-words vocabulary on ORB descriptors (training, tf-idf vectors, file format);
//! - [`database`]: inverted index and place-recognition candidates;
//! - [`verify`]: geometric verification of candidates (matching, RANSAC on 3D-3D matches);
//! - [`mapper`]: keyframe store, loop acceptance, map merging and the shared pose graph;
//! - [`config`]: the mapping configuration (`configs/mapping.toml`);
//! - [`snapshot`]: what the rest of the server reads.

pub mod config;
pub mod database;
pub mod mapper;
pub mod snapshot;
pub mod verify;
pub mod vocab;

pub use config::MapperConfig;
pub use mapper::{AddReport, MapCorrection, MapError, Mapper, OptimiseReport};
pub use vocab::{BowVector, Vocabulary};
