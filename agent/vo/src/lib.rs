//! RGB-D visual odometry for AcousticFusion: ORB features spread over the image and the scale pyramid
//! (extracted with OpenCV, honouring a mask of forbidden pixels), frame-to-local-map tracking with a
//! constant-velocity prediction, projection-guided matching and a robust pose-only optimisation, PnP RANSAC
//! when the prediction fails, relocalisation against recent keyframes and a new epoch (a new odom frame)
//! when tracking is lost for good.
//!
//! Frames: `odom` is the map frame of the current epoch, `cam` the colour camera (x right, y down, z forward).
//! Poses are `T_a_b` (they map points of `b` into `a`); geometry is f64.

pub mod camera;
pub mod frame;
pub mod map;
pub mod matcher;
pub mod optim;
pub mod orb;
pub mod pnp;
pub mod synthetic;
pub mod tracker;

pub use camera::Pinhole;
pub use frame::{DepthImage, Frame};
pub use orb::{Descriptor, Features, KeyPoint, OrbConfig, OrbExtractor};
pub use tracker::{FrameResult, KeyframeRecord, TrackState, Tracker, TrackerConfig};

/// Errors of the odometry library.
#[derive(Debug, thiserror::Error)]
pub enum VoError {
    #[error("opencv: {0}")]
    OpenCv(#[from] opencv::Error),
    #[error("image is {got_w}x{got_h}, expected {want_w}x{want_h}")]
    ImageSize { got_w: usize, got_h: usize, want_w: usize, want_h: usize },
    #[error("buffer of {got} bytes does not hold a {w}x{h} image")]
    BufferSize { got: usize, w: usize, h: usize },
    #[error("invalid configuration: {0}")]
    Config(String),
}
