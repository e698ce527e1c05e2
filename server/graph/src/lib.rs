//! Pose-graph optimiser of the AcousticFusion server, usable on its own (g2o in, g2o out).
//!
//! - SE(3) and SE(2) graphs ([`PoseGraph3`], [`PoseGraph2`]) with nodes keyed by `(robot, epoch, seq)`
//!   ([`NodeKey`]) and relative-pose edges with full information matrices.
//! - Levenberg-Marquardt and Gauss-Newton ([`Optimizer`]) with analytic Jacobians, on faer's sparse Cholesky:
//!   the Hessian is assembled block-wise straight into a CSC array whose symbolic factorisation is reused while
//!   the sparsity pattern holds, which makes incremental use (add nodes and edges, optimise again) cheap.
//! - A gauge node per connected component, robust kernels per edge ([`Kernel`]) and graduated non-convexity
//!   with a truncated-least-squares kernel ([`gnc`]) that reports the edges it rejects.
//! - Loading of g2o files, folders of per-robot g2o files and Kimera-Multi CSV folders ([`load`]), with an
//!   odometry-chain initial guess for files without vertices ([`init`]).

pub mod gnc;
pub mod graph;
pub mod init;
pub mod kernel;
pub mod key;
pub mod lie;
pub mod load;
pub mod optimize;
mod solver;

pub use gnc::{GncOptions, GncReport};
pub use graph::{Edge, PoseGraph, PoseGraph2, PoseGraph3};
pub use kernel::Kernel;
pub use key::NodeKey;
pub use lie::{ErrorModel, GraphPose};
pub use optimize::{Damping, Method, Optimizer, OptimizerOptions, Report, Termination};

/// Errors of graph construction and optimisation.
#[derive(Debug, thiserror::Error)]
pub enum GraphError {
    #[error("node {0} already exists")]
    DuplicateNode(NodeKey),
    #[error("node {0} does not exist")]
    UnknownNode(NodeKey),
    #[error("edge connects node {0} to itself")]
    SelfEdge(NodeKey),
    #[error("edge {from} -> {to}: information matrix is not symmetric positive definite")]
    NotPositiveDefinite { from: NodeKey, to: NodeKey },
    #[error("linear solver: {0}")]
    LinearSolver(String),
}
