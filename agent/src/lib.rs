//! AcousticFusion agent library: the robot side; the binary `af-agent` and the integration tests build on it.

pub mod fusion;
pub mod link;
