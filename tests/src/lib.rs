//! Helpers shared by the cross-crate integration tests.

pub mod bins;
pub mod fleet_link;
pub mod scenarios;
