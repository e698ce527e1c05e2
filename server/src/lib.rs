//! AcousticFusion server library: the fleet link's ingest and store; the binary `af-server` and the
//! integration tests build on it.

pub mod ingest;
pub mod store;
