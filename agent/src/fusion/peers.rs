//! Peer robots as image regions: each robot's body box (its footprint, posed in the world) projected into
//! the camera. This prior needs no sound: the fleet state gives every robot's latest world pose.
//!
//! The box is a convex solid, so its image is the convex hull of its projected corners, provided every
//! corner is in front of the camera. Corners behind (or too close to) the camera are handled by clipping
//! the box with the near plane first: the clipped solid keeps the corners in front plus the points where
//! box edges cross the plane, and is still convex.

use af_common::config::Footprint;
use af_vo::Pinhole;
use nalgebra::{Isometry3, Point3, Vector2, Vector3};

/// Distance of the near clipping plane in front of the camera, metres.
pub const NEAR_PLANE: f64 = 0.05;

/// A peer's body in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PeerBox {
    /// Pose of the peer's base frame in the world.
    pub t_world_base: Isometry3<f64>,
    pub footprint: Footprint,
}

impl PeerBox {
    /// The eight corners in the world frame.
    pub fn corners(&self) -> [Point3<f64>; 8] {
        let c = Vector3::from(self.footprint.center());
        let h = Vector3::from(self.footprint.size) * 0.5;
        let mut out = [Point3::origin(); 8];
        for (k, o) in out.iter_mut().enumerate() {
            let s = Vector3::new(
                if k & 1 == 0 { -h.x } else { h.x },
                if k & 2 == 0 { -h.y } else { h.y },
                if k & 4 == 0 { -h.z } else { h.z },
            );
            *o = self.t_world_base * Point3::from(c + s);
        }
        out
    }
}

/// Camera depth of the box's farthest corner seen from `t_world_cam`: nothing of the body lies deeper, so
/// what the depth image measures beyond it inside the box's image is background seen past the body.
pub fn far_depth(t_world_cam: &Isometry3<f64>, peer: &PeerBox) -> f64 {
    let t_cam_world = t_world_cam.inverse();
    peer.corners().iter().map(|p| (t_cam_world * p).z).fold(f64::NEG_INFINITY, f64::max)
}

/// Image polygon (convex, counter-clockwise in pixel coordinates) of a peer box seen by a camera at
/// `t_world_cam`, or `None` when the box is entirely behind the near plane. The polygon may extend far
/// beyond the image; rasterisation clips it.
pub fn project_box(cam: &Pinhole, t_world_cam: &Isometry3<f64>, peer: &PeerBox) -> Option<Vec<Vector2<f64>>> {
    let t_cam_world = t_world_cam.inverse();
    let corners: Vec<Point3<f64>> = peer.corners().iter().map(|p| t_cam_world * p).collect();
    let mut kept: Vec<Point3<f64>> = corners.iter().copied().filter(|p| p.z >= NEAR_PLANE).collect();
    if kept.is_empty() {
        return None;
    }
    // The 12 edges join corners that differ in exactly one coordinate bit.
    for a in 0..8usize {
        for bit in [1usize, 2, 4] {
            let b = a | bit;
            if b == a {
                continue;
            }
            let (p, q) = (corners[a], corners[b]);
            if (p.z >= NEAR_PLANE) != (q.z >= NEAR_PLANE) {
                let s = (NEAR_PLANE - p.z) / (q.z - p.z);
                kept.push(p + (q - p) * s);
            }
        }
    }
    let pts: Vec<Vector2<f64>> = kept.iter().filter_map(|p| cam.project(&p.coords)).collect();
    let hull = convex_hull(pts);
    (hull.len() >= 3).then_some(hull)
}

/// Andrew's monotone chain; collinear points are dropped.
fn convex_hull(mut pts: Vec<Vector2<f64>>) -> Vec<Vector2<f64>> {
    pts.sort_by(|a, b| a.x.total_cmp(&b.x).then(a.y.total_cmp(&b.y)));
    pts.dedup_by(|a, b| (a.x - b.x).abs() < 1e-9 && (a.y - b.y).abs() < 1e-9);
    if pts.len() < 3 {
        return pts;
    }
    let cross =
        |o: &Vector2<f64>, a: &Vector2<f64>, b: &Vector2<f64>| (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x);
    let mut hull: Vec<Vector2<f64>> = Vec::with_capacity(2 * pts.len());
    // Lower hull left to right, then upper hull right to left; the upper pass never pops into the lower.
    for p in &pts {
        while hull.len() >= 2 && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    let lower = hull.len() + 1;
    for p in pts.iter().rev().skip(1) {
        while hull.len() >= lower && cross(&hull[hull.len() - 2], &hull[hull.len() - 1], p) <= 0.0 {
            hull.pop();
        }
        hull.push(*p);
    }
    hull.pop();
    hull
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::Mask;
    use nalgebra::{Translation3, UnitQuaternion};

    fn cam() -> Pinhole {
        Pinhole { width: 640, height: 480, fx: 500.0, fy: 500.0, cx: 320.0, cy: 240.0 }
    }

    /// A 1 x 1 x 1 m cube centred 4 m ahead of a camera at the world origin (camera axes = world axes),
    /// rotated about the vertical so that it shows its face squarely.
    fn cube_at(z: f64) -> PeerBox {
        PeerBox {
            t_world_base: Isometry3::from_parts(Translation3::new(0.0, 0.0, z), UnitQuaternion::identity()),
            footprint: Footprint { size: [1.0, 1.0, 1.0], center: Some([0.0, 0.0, 0.0]) },
        }
    }

    #[test]
    fn cube_in_front_projects_to_its_near_face() {
        // Near face at z = 3.5: corners at (+-0.5, +-0.5) project to 320 +- 500 * 0.5 / 3.5 = 320 +- 71.43.
        let poly = project_box(&cam(), &Isometry3::identity(), &cube_at(4.0)).unwrap();
        assert_eq!(poly.len(), 4, "{poly:?}");
        let (xmin, xmax) = poly.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p.x), a.1.max(p.x)));
        let (ymin, ymax) = poly.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, p| (a.0.min(p.y), a.1.max(p.y)));
        assert!((xmin - (320.0 - 500.0 * 0.5 / 3.5)).abs() < 1e-9 && (xmax - (320.0 + 500.0 * 0.5 / 3.5)).abs() < 1e-9);
        assert!((ymin - (240.0 - 500.0 * 0.5 / 3.5)).abs() < 1e-9 && (ymax - (240.0 + 500.0 * 0.5 / 3.5)).abs() < 1e-9);
        // Rasterised, it covers the square's pixel centres: 168.57..311.43 rows -> 143 x 143 pixels.
        let mut m = Mask::new(640, 480);
        m.fill_convex_polygon(&poly);
        assert_eq!(m.count(), 143 * 143);
    }

    #[test]
    fn footprint_offsets_rotation_and_camera_pose_are_applied() {
        // A robot 3 m to the camera's right, base on the floor (y down: floor at y = +1), 0.6 m tall box
        // centred 0.3 m above its base. Seen from a camera turned 90 degrees right (looking along +x).
        let peer = PeerBox {
            t_world_base: Isometry3::from_parts(
                Translation3::new(3.0, 1.0, 0.0),
                UnitQuaternion::from_euler_angles(0.0, 0.7, 0.0),
            ),
            footprint: Footprint { size: [0.4, 0.4, 0.6], center: None },
        };
        let t_world_cam = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0),
        );
        let poly = project_box(&cam(), &t_world_cam, &peer).unwrap();
        // Every corner, projected directly, lies inside or on the hull.
        for c in peer.corners() {
            let pc = t_world_cam.inverse() * c;
            let uv = cam().project(&pc.coords).unwrap();
            let inside = (0..poly.len()).all(|k| {
                let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
                (b.x - a.x) * (uv.y - a.y) - (b.y - a.y) * (uv.x - a.x) >= -1e-6
            });
            assert!(inside, "{uv:?} outside {poly:?}");
        }
    }

    #[test]
    fn far_depth_is_the_deepest_corner() {
        // A unit cube 3 m ahead: its back face is at 3.5 m.
        assert!((far_depth(&Isometry3::identity(), &cube_at(3.0)) - 3.5).abs() < 1e-12);
    }

    #[test]
    fn box_behind_is_dropped_and_straddling_box_is_clipped() {
        assert!(project_box(&cam(), &Isometry3::identity(), &cube_at(-3.0)).is_none());
        // A long box (x from 0.5 to 1 m, z from -2 to 5 m) reaching from behind the camera: clipped at the
        // near plane, its image reaches far beyond the right edge and starts where its far inner edge
        // projects.
        let peer = PeerBox {
            t_world_base: Isometry3::from_parts(Translation3::new(0.75, 0.0, 1.5), UnitQuaternion::identity()),
            footprint: Footprint { size: [0.5, 0.5, 7.0], center: Some([0.0, 0.0, 0.0]) },
        };
        let poly = project_box(&cam(), &Isometry3::identity(), &peer).unwrap();
        let xmax = poly.iter().map(|p| p.x).fold(f64::NEG_INFINITY, f64::max);
        let xmin = poly.iter().map(|p| p.x).fold(f64::INFINITY, f64::min);
        // The near-plane crossing of the outer edge (x = 1 m) projects to 320 + 500 * 1 / 0.05 = 10320.
        assert!((xmax - 10320.0).abs() < 1e-6, "{xmax}");
        // The far face's inner edge at x = 0.5, z = 5: 320 + 50 = 370.
        assert!((xmin - 370.0).abs() < 1e-6, "{xmin}");
        let mut m = Mask::new(640, 480);
        m.fill_convex_polygon(&poly);
        assert!(m.get(639, 240) && m.get(400, 240) && !m.get(300, 240));
    }
}
