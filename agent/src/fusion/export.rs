//! The odometry's keyframes as the fleet link carries them: numbered per epoch, with the odometry edge
//! to the previous keyframe of the same epoch.

use std::collections::BTreeMap;

use af_common::config::{Calibration, CameraIntrinsics};
use af_common::protocol::{DEPTH_MAX, DEPTH_MIN, Feature, Hello, Keyframe, KeyframeId, MAX_OCTAVE, OdometryEdge};
use af_vo::map::KeyFrame;
use nalgebra::{Isometry3, Matrix6};

/// What the robot announces on the link (and at the head of a keyframe log), from its calibration.
pub fn hello_from_calibration(cal: &Calibration, device: &str) -> Hello {
    Hello {
        robot_type: cal.robot.kind.clone(),
        footprint: cal.robot.footprint,
        t_base_cam: cal.robot.t_base_cam.to_isometry(),
        camera: cal.camera,
        device: device.to_string(),
        microphones: cal.microphones.as_ref().map_or(0, |m| m.positions_in_channel_order().len().min(255) as u8),
        software_version: env!("CARGO_PKG_VERSION").into(),
        oldest_unacked: None,
    }
}

/// Numbers keyframes `0, 1, 2...` within each epoch and links each to the previous one of its epoch.
#[derive(Debug, Default)]
pub struct KeyframeExporter {
    /// Per epoch: next seq and the previous keyframe's `(seq, T_odom_cam)`.
    epochs: BTreeMap<u32, (u64, Option<(u64, Isometry3<f64>)>)>,
}

impl KeyframeExporter {
    pub fn new() -> Self {
        Self::default()
    }

    /// The wire keyframe of the odometry's keyframe `kf` of `epoch`, and its id.
    pub fn export(
        &mut self,
        epoch: u32,
        kf: &KeyFrame,
        camera: &CameraIntrinsics,
        masked_fraction: f64,
    ) -> (KeyframeId, Keyframe) {
        let (next, prev) = self.epochs.entry(epoch).or_insert((0, None));
        let seq = *next;
        *next += 1;
        let odometry = prev.map(|(prev_seq, t_odom_prev)| {
            let t_prev_cur = t_odom_prev.inverse() * kf.t_odom_cam;
            OdometryEdge { prev_seq, t_prev_cur, information: odometry_information(&t_prev_cur) }
        });
        *prev = Some((seq, kf.t_odom_cam));
        let features = kf
            .keypoints
            .iter()
            .zip(&kf.descriptors)
            .zip(&kf.depth)
            .map(|((k, d), &z)| Feature {
                x: k.u,
                y: k.v,
                octave: k.level.min(MAX_OCTAVE),
                angle: k.angle,
                depth: (z >= DEPTH_MIN && z <= DEPTH_MAX).then_some(z),
                descriptor: *d,
            })
            .collect();
        let keyframe = Keyframe {
            stamp: kf.stamp,
            t_odom_cam: kf.t_odom_cam,
            odometry,
            camera: *camera,
            masked_fraction: masked_fraction.clamp(0.0, 1.0) as f32,
            features,
        };
        (KeyframeId { epoch, seq }, keyframe)
    }
}

/// Information of an odometry edge (g2o order: translation, then rotation).
///
/// Frame-to-map tracking drifts roughly in proportion to the motion, so the standard deviations grow with
/// the step: 1 cm + 2 % of the distance travelled, 0.2 degrees + 2 % of the rotation. That keeps
/// odometry stiff against a single loop yet lets a consistent set of loops bend a long chain, which is
/// the balance the server's GNC needs (its loop edges carry information from their own inliers).
pub fn odometry_information(t_prev_cur: &Isometry3<f64>) -> Matrix6<f64> {
    let st = 0.01 + 0.02 * t_prev_cur.translation.vector.norm();
    let sr = 0.2f64.to_radians() + 0.02 * t_prev_cur.rotation.angle();
    let (it, ir) = (1.0 / (st * st), 1.0 / (sr * sr));
    Matrix6::from_diagonal(&nalgebra::Vector6::new(it, it, it, ir, ir, ir))
}
