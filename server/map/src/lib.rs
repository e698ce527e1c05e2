//! AcousticFusion server mapping (see the crate description).
//!
//! - [`vocab`]: binary bag-of-words vocabulary on ORB descriptors (training, tf-idf vectors, file format);
//! - [`database`]: inverted index and place-recognition candidates;
//! - [`verify`]: geometric verification of candidates (matching, RANSAC on 3D-3D matches);
//! - [`mapper`]: keyframe store, loop acceptance, map merging and the shared pose graph;
//! - [`config`]: the mapping configuration (`configs/mapping.toml`);
//! - [`snapshot`]: what the rest of the server reads;
//! - [`synthetic`]: the synthetic fleet (world, robots, keyframes) of the tests and benches;
//! - [`bench`]: mapping speed at fleet scale (`af-server map-bench`).

pub mod bench;
pub mod config;
pub mod database;
pub mod mapper;
pub mod snapshot;
pub mod synthetic;
pub mod verify;
pub mod vocab;

pub use config::MapperConfig;
pub use mapper::{AddReport, MapCorrection, MapError, Mapper, OptimiseReport};
pub use vocab::{BowVector, Vocabulary};
