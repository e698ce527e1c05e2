//! Audio-visual fusion: where the dynamic obstacles are in the image, and the masked odometry replay.
//!
//! - [`azimuth`]: SSL obstacle regions (azimuth intervals in the mic frame) to vertical image bands, through
//!   the camera intrinsics and `T_cam_mic`, as the paper does; directions out of view mark the border. Each
//!   band is widened to the obstacle-size prior: a body of a given half-width at the depth measured there.
//! - [`peers`]: peer robots' body boxes, posed in the world, projected into the image (clipped at the near
//!   plane): the prior that needs no sound.
//! - [`mask`]: the union of both, dilated by a margin; depth is invalidated under it and no features are
//!   extracted there.
//! - [`export`]: the odometry's keyframes numbered per epoch and linked by odometry edges, as the fleet link
//!   and keyframe logs carry them.
//! - [`replay`]: a dataset folder replayed in time order, audio fed to SSL on the images' clock, masks built per
//!   frame and the RGB-D odometry run on the masked frames.

pub mod azimuth;
pub mod export;
pub mod mask;
pub mod peers;
pub mod replay;

pub use azimuth::{
    Band, Column, ObstacleBand, ObstaclePrior, azimuth_to_column, grow_along_body, obstacle_to_band, refind_body,
    region_to_band,
};
pub use export::{KeyframeExporter, hello_from_calibration};
pub use mask::Mask;
pub use peers::{PeerBox, far_depth, project_box};
pub use replay::{
    MaskConfig, MaskMode, NoHooks, ReplayError, ReplayHooks, ReplayOptions, ReplayResult, VoConfig, replay,
    replay_dataset, replay_with,
};
