//! AcousticFusion server library: the fleet link's ingest and store, the HTTP API and viewer, and the
//! evaluation; the binary `af-server` and the integration tests build on it.

pub mod api;
pub mod certs;
pub mod eval;
pub mod ingest;
pub mod mapping;
pub mod store;
