//! The moving bodies of one robot's images, from every cue but the peers: SSL peaks and the motion check seed
//! bodies in the depth image, which are followed from frame to frame ([`super::segment`], [`super::motion`]).
//! One value per replay or live run; the frame loop calls [`BodyMasks::begin`], then the cues, then
//! [`BodyMasks::paint`], and [`BodyMasks::measured`] once the odometry has the frame's pose.

use af_vo::Pinhole;
use nalgebra::Isometry3;

use super::azimuth::Band;
use super::mask::Mask;
use super::motion::{MotionCheck, MotionConfig};
use super::segment::{BodyTracker, Cue, DepthGrid, SegmentConfig, peak_seeds};

pub struct BodyMasks {
    seg: SegmentConfig,
    motion_cfg: MotionConfig,
    motion: Option<MotionCheck>,
    bodies: BodyTracker,
    grid: Option<DepthGrid>,
    /// How far a body reaches from its seed, metres.
    reach: f64,
    t_base_cam: Isometry3<f64>,
    depth_range: (f64, f64),
}

impl BodyMasks {
    /// `half_width`: the largest body expected (the obstacle prior), which bodies may reach at least;
    /// `motion`: whether the motion check runs.
    pub fn new(
        seg: SegmentConfig,
        motion_cfg: MotionConfig,
        motion: bool,
        half_width: f64,
        t_base_cam: Isometry3<f64>,
        depth_range: (f64, f64),
    ) -> Self {
        Self {
            reach: seg.reach.max(half_width),
            seg,
            motion_cfg,
            motion: motion.then(MotionCheck::default),
            bodies: BodyTracker::default(),
            grid: None,
            t_base_cam,
            depth_range,
        }
    }

    /// Starts the frame at `stamp` on its depth image (before any masking): samples it and grows the bodies
    /// of earlier frames again.
    pub fn begin(&mut self, depth: &[f32], cam: &Pinhole, stamp: f64) {
        let g =
            DepthGrid::sample(depth, cam, &self.t_base_cam, self.depth_range, self.seg.max_height, self.seg.step_px);
        self.bodies.follow(&g, stamp, self.reach, &self.seg);
        self.grid = Some(g);
    }

    /// An SSL peak whose region covers image columns `band`, with the nearest body depth `near` measured there:
    /// refreshes or seeds a body. `false` when no body is found there.
    pub fn sound(&mut self, band: Band, near: f64, stamp: f64) -> bool {
        let Some(g) = self.grid.as_ref() else { return false };
        let seeds = peak_seeds(g, band, near, &self.seg);
        self.bodies.cue(g, &seeds, Cue::Sound, stamp, self.reach, &self.seg)
    }

    /// Adds the frame's bodies to `mask`.
    pub fn paint(&self, mask: &mut Mask) {
        if let Some(g) = self.grid.as_ref() {
            self.bodies.paint(g, mask);
        }
    }

    /// The odometry's result for the frame begun last. With its measured pose the motion check looks for
    /// what moved into view; the bodies it seeds are masked from the next frame on, grown again there by the
    /// follower (a walker moves a few centimetres per frame). A predicted pose would mask the mover one frame
    /// earlier, but a hand-held or jolting camera errs by more than the check's tolerance at depth edges, and
    /// every edge of the room then looks like a mover.
    pub fn measured(&mut self, cam: &Pinhole, stamp: f64, epoch: u32, t_odom_cam: Isometry3<f64>, tracked: bool) {
        let (Some(m), Some(g)) = (self.motion.as_mut(), self.grid.as_ref()) else { return };
        if tracked {
            for region in m.regions(g, cam, stamp, epoch, &t_odom_cam, &self.motion_cfg) {
                self.bodies.cue(g, &region, Cue::Motion, stamp, self.reach, &self.seg);
            }
        }
        m.push(g, stamp, epoch, t_odom_cam, tracked, &self.motion_cfg);
    }

    /// Bodies followed now.
    pub fn len(&self) -> usize {
        self.bodies.bodies.len()
    }

    pub fn is_empty(&self) -> bool {
        self.bodies.bodies.is_empty()
    }
}
