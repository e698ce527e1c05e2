//! Shared types and formats of AcousticFusion.
//!
//! Everything here is pure: no threads, no network sessions. Geometry is f64 and poses are named `T_a_b`
//! (the transform that maps points from frame `b` into frame `a`).

pub mod align;
pub mod cli;
pub mod config;
pub mod data;
pub mod dataset;
pub mod descriptor;
pub mod g2o;
pub mod keyexpr;
pub mod kimera;
pub mod link;
pub mod metrics;
pub mod ply;
pub mod protocol;
pub mod se3;
pub mod tum;
