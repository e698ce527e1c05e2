//! Helpers shared by the cross-crate integration tests.

pub mod fleet_link;
