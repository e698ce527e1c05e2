//! Camera pose from 3D-2D matches without a prior: OpenCV's RANSAC PnP.

use af_common::se3::so3_exp;
use nalgebra::{Isometry3, Translation3, Vector2, Vector3};
use opencv::calib3d;
use opencv::core::{self, Mat, Point2f, Point3f, Vector};
use opencv::prelude::*;

use crate::VoError;
use crate::camera::Pinhole;

/// RANSAC settings.
#[derive(Debug, Clone, Copy)]
pub struct PnpConfig {
    pub iterations: i32,
    /// Inlier threshold, pixels.
    pub reprojection_error: f32,
    pub confidence: f64,
    pub min_inliers: usize,
}

impl Default for PnpConfig {
    fn default() -> Self {
        Self { iterations: 200, reprojection_error: 4.0, confidence: 0.99, min_inliers: 12 }
    }
}

/// `T_cam_odom` explaining `uv[i]` as the image of `p_odom[i]`, and the RANSAC inliers. `None` when RANSAC
/// finds no model with at least `min_inliers` inliers.
pub fn pnp_ransac(
    cam: &Pinhole,
    p_odom: &[Vector3<f64>],
    uv: &[Vector2<f64>],
    cfg: &PnpConfig,
) -> Result<Option<(Isometry3<f64>, Vec<usize>)>, VoError> {
    if p_odom.len() != uv.len() {
        return Err(VoError::Config(format!("pnp: {} points for {} pixels", p_odom.len(), uv.len())));
    }
    if p_odom.len() < cfg.min_inliers.max(6) {
        return Ok(None);
    }
    // Points are re-centred so that single-precision OpenCV does not lose accuracy far from the origin.
    let centre = p_odom.iter().sum::<Vector3<f64>>() / p_odom.len() as f64;
    let obj: Vector<Point3f> = p_odom
        .iter()
        .map(|p| {
            let q = p - centre;
            Point3f::new(q.x as f32, q.y as f32, q.z as f32)
        })
        .collect();
    let img: Vector<Point2f> = uv.iter().map(|q| Point2f::new(q.x as f32, q.y as f32)).collect();
    let k = Mat::from_slice_2d(&[[cam.fx, 0.0, cam.cx], [0.0, cam.fy, cam.cy], [0.0, 0.0, 1.0]])?;
    let dist = Mat::zeros(4, 1, core::CV_64F)?.to_mat()?;
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    let mut inliers: Vector<i32> = Vector::new();
    let ok = calib3d::solve_pnp_ransac(
        &obj,
        &img,
        &k,
        &dist,
        &mut rvec,
        &mut tvec,
        false,
        cfg.iterations,
        cfg.reprojection_error,
        cfg.confidence,
        &mut inliers,
        calib3d::SOLVEPNP_EPNP,
    )?;
    if !ok || inliers.len() < cfg.min_inliers {
        return Ok(None);
    }
    let r = read3(&rvec)?;
    let t = read3(&tvec)?;
    let rot = so3_exp(&r);
    // The model maps re-centred points: p_cam = R (p - c) + t = R p + (t - R c).
    let t_cam_odom = Isometry3::from_parts(Translation3::from(t - rot * centre), rot);
    if !t_cam_odom.translation.vector.iter().all(|v| v.is_finite()) {
        return Ok(None);
    }
    Ok(Some((t_cam_odom, inliers.iter().map(|i| i as usize).collect())))
}

fn read3(m: &Mat) -> Result<Vector3<f64>, VoError> {
    let v: Vec<f64> = if m.depth() == core::CV_32F {
        m.data_typed::<f32>()?.iter().map(|&x| x as f64).collect()
    } else {
        m.data_typed::<f64>()?.to_vec()
    };
    if v.len() != 3 {
        return Err(VoError::Config(format!("pnp returned {} values for a 3-vector", v.len())));
    }
    Ok(Vector3::new(v[0], v[1], v[2]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, UnitQuaternion};

    #[test]
    fn recovers_pose_despite_outliers() {
        let cam = Pinhole { width: 640, height: 480, fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 };
        let truth =
            Isometry3::from_parts(Translation3::new(0.4, -0.2, 1.5), UnitQuaternion::from_euler_angles(0.2, -0.3, 0.1));
        let mut pts = Vec::new();
        let mut uvs = Vec::new();
        let mut i = 0;
        while pts.len() < 120 {
            let h = crate::synthetic::hash3(11, i, 0);
            i += 1;
            // Points in front of the true camera, mapped to odom.
            let pc = Point3::new(
                ((h & 0xfff) as f64 / 4095.0 - 0.5) * 3.0,
                ((h >> 12 & 0xfff) as f64 / 4095.0 - 0.5) * 2.0,
                ((h >> 24 & 0xfff) as f64 / 4095.0) * 2.0 + 2.0,
            );
            let p = (truth.inverse() * pc).coords;
            let Some(uv) = cam.project(&pc.coords) else { continue };
            if !cam.contains(&uv, 0.0) {
                continue;
            }
            pts.push(p);
            uvs.push(if pts.len() % 4 == 0 { uv + Vector2::new(60.0, -45.0) } else { uv });
        }
        let (est, inl) = pnp_ransac(&cam, &pts, &uvs, &PnpConfig::default()).unwrap().unwrap();
        let err = est.inverse() * truth;
        assert!(err.translation.vector.norm() < 1e-3, "{}", err.translation.vector.norm());
        assert!(inl.len() >= 85 && inl.iter().all(|&i| (i + 1) % 4 != 0), "{}", inl.len());
        // Too few points: no answer rather than a guess.
        assert!(pnp_ransac(&cam, &pts[..5], &uvs[..5], &PnpConfig::default()).unwrap().is_none());
    }
}
