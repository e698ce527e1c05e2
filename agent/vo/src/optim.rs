//! Pose-only optimisation: the camera pose that best explains the matched map points.
//!
//! Each match contributes its reprojection error and, when the keypoint has a depth, a third residual on
//! the disparity `bf / z` of a virtual stereo pair with baseline `b` (after ORB-SLAM's RGB-D trick, which uses
//! the right-image coordinate `u - bf / z` instead). An error `dz` in depth moves the disparity by
//! `bf dz / z^2`, so a depth sensor whose noise grows as `k z^2` has a constant noise `bf k` there: the third
//! residual gets that sigma, the image residuals the keypoint's pyramid scale. Keeping it separate from `u`
//! matters: ORB-SLAM's right coordinate carries the keypoint's horizontal noise too, so it cannot be weighted
//! above the pixel sigma, which discounts depth about tenfold and leaves rotation and sideways translation
//! barely separable when the view is deep.
//! Residuals pass through a Huber kernel and are minimised with Levenberg-Marquardt on SE(3). Outliers are re-classified by a chi-square
//! test after every round and left out of the next one; the last round drops the kernel.

use af_common::se3::{hat, se3_exp};
use nalgebra::{Isometry3, Matrix3, Matrix3x6, Matrix6, Vector2, Vector3, Vector6};

use crate::camera::Pinhole;

/// 95 % chi-square quantiles for 2 and 3 degrees of freedom.
pub const CHI2_MONO: f64 = 5.991;
pub const CHI2_STEREO: f64 = 7.815;

/// One 3D-2D match.
#[derive(Debug, Clone, Copy)]
pub struct Observation {
    /// Map point in the odom frame.
    pub p_odom: Vector3<f64>,
    /// Measured keypoint, pixels.
    pub uv: Vector2<f64>,
    /// Measured depth in metres, or 0 when the keypoint has none.
    pub depth: f64,
    /// 1 / sigma^2 of the keypoint position (sigma = the level's scale).
    pub inv_sigma2: f64,
    /// 1 / sigma^2 of the virtual right coordinate `u - bf / z` (used when `depth > 0`).
    pub inv_sigma2_r: f64,
}

impl Observation {
    /// Weighted squared error (chi-square with 2 or 3 degrees of freedom) of a residual.
    #[inline]
    fn chi2(&self, e: &Vector3<f64>) -> f64 {
        (e.x * e.x + e.y * e.y) * self.inv_sigma2 + e.z * e.z * self.inv_sigma2_r
    }
}

/// Settings of [`optimise_pose`].
#[derive(Debug, Clone, Copy)]
pub struct PoseOptConfig {
    /// `fx * baseline` of the virtual stereo pair, pixels x metres.
    pub bf: f64,
    pub rounds: usize,
    pub iterations: usize,
}

impl PoseOptConfig {
    pub fn new(cam: &Pinhole, baseline: f64) -> Self {
        Self { bf: cam.fx * baseline, rounds: 4, iterations: 10 }
    }
}

/// Residual (measured minus predicted) and its Jacobian with respect to a left perturbation of
/// `T_cam_odom`, `None` when the point is behind the camera.
#[inline]
fn residual(
    cam: &Pinhole,
    bf: f64,
    t_cam_odom: &Isometry3<f64>,
    o: &Observation,
) -> Option<(Vector3<f64>, Matrix3x6<f64>, bool)> {
    let p = t_cam_odom * nalgebra::Point3::from(o.p_odom);
    if p.z <= 1e-6 {
        return None;
    }
    let iz = 1.0 / p.z;
    let iz2 = iz * iz;
    let u = cam.fx * p.x * iz + cam.cx;
    let v = cam.fy * p.y * iz + cam.cy;
    let stereo = o.depth > 0.0;
    let mut e = Vector3::new(o.uv.x - u, o.uv.y - v, 0.0);
    // d(pred)/d(p_cam)
    let mut jp =
        Matrix3::new(cam.fx * iz, 0.0, -cam.fx * p.x * iz2, 0.0, cam.fy * iz, -cam.fy * p.y * iz2, 0.0, 0.0, 0.0);
    if stereo {
        // Disparity-like residual bf / z: independent of the image residuals, with a constant sigma under
        // the quadratic depth noise model.
        e.z = bf / o.depth - bf * iz;
        jp[(2, 2)] = -bf * iz2;
    }
    // d(p_cam)/d(xi) for T <- exp(xi) T, xi = [rho; phi]: [I, -[p]x].
    let mut dp = Matrix3x6::zeros();
    dp.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
    dp.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-hat(&p.coords)));
    Some((e, jp * dp, stereo))
}

#[inline]
fn huber_weight(chi2: f64, delta2: f64) -> f64 {
    if chi2 <= delta2 { 1.0 } else { (delta2 / chi2).sqrt() }
}

#[inline]
fn huber_cost(chi2: f64, delta2: f64) -> f64 {
    if chi2 <= delta2 { chi2 } else { 2.0 * (delta2 * chi2).sqrt() - delta2 }
}

/// Optimises `t_cam_odom` in place. `outlier[i]` is read as the initial classification and written with
/// the final one. Returns the number of inliers.
pub fn optimise_pose(
    cam: &Pinhole,
    cfg: &PoseOptConfig,
    t_cam_odom: &mut Isometry3<f64>,
    obs: &[Observation],
    outlier: &mut [bool],
) -> usize {
    assert_eq!(obs.len(), outlier.len());
    let thresholds = |stereo: bool| if stereo { CHI2_STEREO } else { CHI2_MONO };
    for round in 0..cfg.rounds {
        let robust = round + 1 < cfg.rounds;
        let cost_of = |t: &Isometry3<f64>, outlier: &[bool]| -> f64 {
            let mut c = 0.0;
            for (o, &out) in obs.iter().zip(outlier) {
                if out {
                    continue;
                }
                match residual(cam, cfg.bf, t, o) {
                    Some((e, _, st)) => {
                        let chi2 = o.chi2(&e);
                        c += if robust { huber_cost(chi2, thresholds(st)) } else { chi2 };
                    }
                    None => c += 1e6,
                }
            }
            c
        };
        let mut lambda = 1e-4;
        let mut cost = cost_of(t_cam_odom, outlier);
        for _ in 0..cfg.iterations {
            let mut h = Matrix6::<f64>::zeros();
            let mut g = Vector6::<f64>::zeros();
            let mut n = 0;
            for (o, &out) in obs.iter().zip(outlier.iter()) {
                if out {
                    continue;
                }
                let Some((e, j, st)) = residual(cam, cfg.bf, t_cam_odom, o) else { continue };
                let chi2 = o.chi2(&e);
                let k = if robust { huber_weight(chi2, thresholds(st)) } else { 1.0 };
                let wm = Matrix3::from_diagonal(&Vector3::new(o.inv_sigma2, o.inv_sigma2, o.inv_sigma2_r)) * k;
                let jt = j.transpose();
                h += jt * wm * j;
                g += jt * (wm * e);
                n += 1;
            }
            if n < 3 {
                break;
            }
            let mut improved = false;
            for _ in 0..6 {
                let mut hd = h;
                for k in 0..6 {
                    hd[(k, k)] += lambda * h[(k, k)].max(1e-9);
                }
                let Some(step) = hd.cholesky().map(|c| c.solve(&g)) else {
                    lambda *= 10.0;
                    continue;
                };
                let mut cand = se3_exp(&step) * *t_cam_odom;
                // Products of unit quaternions drift off the unit sphere by rounding; the velocity model
                // multiplies poses with poses every frame and would amplify that drift exponentially.
                cand.rotation.renormalize();
                let c = cost_of(&cand, outlier);
                if c < cost {
                    *t_cam_odom = cand;
                    cost = c;
                    lambda = (lambda * 0.1).max(1e-9);
                    improved = step.norm() > 1e-10;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        // Re-classify every observation, including those left out of this round.
        for (o, out) in obs.iter().zip(outlier.iter_mut()) {
            *out = match residual(cam, cfg.bf, t_cam_odom, o) {
                Some((e, _, st)) => o.chi2(&e) > thresholds(st),
                None => true,
            };
        }
    }
    outlier.iter().filter(|&&o| !o).count()
}

/// Total chi-square (no kernel) of the observations not flagged as outliers, under `t_cam_odom`.
pub fn total_chi2(cam: &Pinhole, cfg: &PoseOptConfig, t_cam_odom: &Isometry3<f64>, obs: &[Observation]) -> f64 {
    obs.iter().map(|o| residual(cam, cfg.bf, t_cam_odom, o).map_or(1e6, |(e, _, _)| o.chi2(&e).min(50.0))).sum()
}

/// Squared reprojection error (pixels^2, no weighting) of an observation under `t_cam_odom`.
pub fn reprojection_error2(cam: &Pinhole, t_cam_odom: &Isometry3<f64>, o: &Observation) -> f64 {
    let p = t_cam_odom * nalgebra::Point3::from(o.p_odom);
    match cam.project(&p.coords) {
        Some(uv) => (uv - o.uv).norm_squared(),
        None => f64::INFINITY,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn cam() -> Pinhole {
        Pinhole { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }
    }

    fn scene(t_cam_odom: &Isometry3<f64>, n: usize, seed: u64) -> Vec<Observation> {
        let c = cam();
        let mut out = Vec::new();
        let mut i = 0;
        while out.len() < n {
            let h = crate::synthetic::hash3(seed, i, 0);
            i += 1;
            let x = ((h & 0xffff) as f64 / 65535.0 - 0.5) * 4.0;
            let y = (((h >> 16) & 0xffff) as f64 / 65535.0 - 0.5) * 3.0;
            let z = 1.0 + ((h >> 32) & 0xffff) as f64 / 65535.0 * 4.0;
            let p_cam = Vector3::new(x, y, z);
            let Some(uv) = c.project(&p_cam) else { continue };
            if !c.contains(&uv, 0.0) {
                continue;
            }
            let p_odom = t_cam_odom.inverse() * nalgebra::Point3::from(p_cam);
            out.push(Observation { p_odom: p_odom.coords, uv, depth: z, inv_sigma2: 1.0, inv_sigma2_r: 1.0 });
        }
        out
    }

    #[test]
    fn recovers_pose_with_outliers_and_noise() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.3, -0.1, 0.5),
            UnitQuaternion::from_euler_angles(0.1, -0.2, 0.05),
        );
        let mut obs = scene(&truth, 300, 1);
        // 20 % gross outliers, the rest with 0.5 px noise.
        for (i, o) in obs.iter_mut().enumerate() {
            let h = crate::synthetic::hash3(7, i as i64, 1);
            let nx = ((h & 0xff) as f64 / 255.0 - 0.5) * 1.0;
            let ny = (((h >> 8) & 0xff) as f64 / 255.0 - 0.5) * 1.0;
            o.uv += Vector2::new(nx, ny);
            if i % 5 == 0 {
                o.uv += Vector2::new(40.0 + (h >> 20 & 0x3f) as f64, -30.0);
            }
        }
        let mut est = Isometry3::from_parts(
            Translation3::new(0.25, -0.05, 0.45),
            UnitQuaternion::from_euler_angles(0.08, -0.17, 0.07),
        );
        let mut outlier = vec![false; obs.len()];
        let n = optimise_pose(&cam(), &PoseOptConfig::new(&cam(), 0.08), &mut est, &obs, &mut outlier);
        let err = est.inverse() * truth;
        assert!(err.translation.vector.norm() < 5e-3, "{}", err.translation.vector.norm());
        assert!(err.rotation.angle() < 1e-3, "{}", err.rotation.angle());
        // Every gross outlier is flagged, most inliers kept.
        for (i, &o) in outlier.iter().enumerate() {
            if i % 5 == 0 {
                assert!(o, "outlier {i} kept");
            }
        }
        assert!(n >= 230, "{n}");
    }

    #[test]
    fn monocular_only_observations_also_converge() {
        let truth =
            Isometry3::from_parts(Translation3::new(-0.2, 0.1, 0.3), UnitQuaternion::from_euler_angles(0.0, 0.15, 0.0));
        let mut obs = scene(&truth, 200, 2);
        for o in obs.iter_mut() {
            o.depth = 0.0;
        }
        let mut est = Isometry3::from_parts(
            Translation3::new(-0.15, 0.05, 0.25),
            UnitQuaternion::from_euler_angles(0.0, 0.1, 0.0),
        );
        let mut outlier = vec![false; obs.len()];
        let n = optimise_pose(&cam(), &PoseOptConfig::new(&cam(), 0.08), &mut est, &obs, &mut outlier);
        assert_eq!(n, obs.len());
        assert!((est.inverse() * truth).translation.vector.norm() < 1e-6);
    }
}
