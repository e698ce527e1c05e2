//! The synthetic fleet of the mapping tests lives in the library ([`af_map::synthetic`]), shared with the
//! benches and examples.
#![allow(unused_imports)]

pub use af_map::synthetic::*;
