//! Audio-visual fusion: where the dynamic obstacles are in the image, and the masked odometry replay.
//!
//! - [`azimuth`]: SSL obstacle regions (azimuth intervals in the mic frame) to image columns, through the
//!   camera intrinsics and `T_cam_mic`, as the paper does; directions out of view mark the border; the nearest
//!   surface standing on the floor in those columns.
//! - [`segment`]: bodies in the depth image, grown from a seed over the connected surface that stands off the
//!   background and the floor, and followed from frame to frame.
//! - [`motion`]: the vision-only check for silent movers: what moved into the line of sight against the
//!   camera's ego-motion.
//! - [`bodies`]: both cues feeding one set of followed bodies, as the frame loop uses them.
//! - [`peers`]: peer robots' body boxes, posed in the world, projected into the image (clipped at the near
//!   plane): the prior that needs no sound.
//! - [`mask`]: the union of all of them, dilated by a margin; depth is invalidated under it and no features are
//!   extracted there.
//! - [`export`]: the odometry's keyframes numbered per epoch and linked by odometry edges, as the fleet link
//!   and keyframe logs carry them.
//! - [`replay`]: a dataset folder replayed in time order, audio fed to SSL on the images' clock, masks built per
//!   frame and the RGB-D odometry run on the masked frames.

pub mod azimuth;
pub mod bodies;
pub mod export;
pub mod mask;
pub mod motion;
pub mod peers;
pub mod replay;
pub mod segment;

pub use azimuth::{Band, Column, ObstaclePrior, azimuth_to_column, obstacle_depth, region_to_band};
pub use export::{KeyframeExporter, hello_from_calibration};
pub use mask::Mask;
pub use peers::{PeerBox, far_depth, project_box};
pub use replay::{
    MaskConfig, MaskMode, NoHooks, ReplayError, ReplayHooks, ReplayOptions, ReplayResult, VoConfig, replay,
    replay_dataset, replay_with,
};
