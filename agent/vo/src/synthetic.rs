//! Synthetic textured scenes rendered as RGB-D frames, for tests and benchmarks.
//!
//! A scene is a room (the inside of a box) with box-shaped furniture, every face covered with a smooth
//! multi-scale noise texture, which gives FAST corners at every pyramid level. Frames are ray-cast exactly: depth is the true distance along the optical axis,
//! quantised to millimetres like a real sensor's 16-bit output.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::camera::Pinhole;
use crate::frame::DepthImage;

/// A well-mixed 64-bit hash of a seed and two integer coordinates (SplitMix64 finaliser).
pub fn hash3(seed: u64, a: i64, b: i64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add((a as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9))
        .wrapping_add((b as u64).wrapping_mul(0x94D0_49BB_1331_11EB));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// An axis-aligned box of the scene, in world coordinates.
#[derive(Debug, Clone, Copy)]
pub struct SceneBox {
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
    /// The room: seen from inside.
    pub inside: bool,
    pub seed: u64,
}

/// A static textured scene.
#[derive(Debug, Clone)]
pub struct Scene {
    pub boxes: Vec<SceneBox>,
}

impl Scene {
    /// A 6 x 2.7 x 6.5 m room with four pieces of furniture. World axes follow the camera's at yaw 0:
    /// x right, y down (floor at y = 1.5), z forward.
    pub fn room(seed: u64) -> Self {
        let b = |min: [f64; 3], max: [f64; 3], inside: bool, k: u64| SceneBox {
            min: Vector3::from(min),
            max: Vector3::from(max),
            inside,
            seed: seed.wrapping_add(k * 7919),
        };
        Self {
            boxes: vec![
                b([-3.0, -1.2, -3.0], [3.0, 1.5, 3.5], true, 0),
                b([-2.2, 0.6, 1.8], [-1.0, 1.5, 2.8], false, 1),
                b([1.2, -0.2, 2.0], [2.4, 1.5, 2.6], false, 2),
                b([0.8, 0.9, -2.5], [2.2, 1.5, -1.5], false, 3),
                b([-2.6, -0.5, -1.0], [-2.0, 1.5, 0.4], false, 4),
            ],
        }
    }

    /// Nearest surface along a ray: distance and grey value.
    fn cast(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, u8)> {
        let mut best: Option<(f64, usize)> = None;
        for (bi, bx) in self.boxes.iter().enumerate() {
            let mut t0 = f64::NEG_INFINITY;
            let mut t1 = f64::INFINITY;
            for a in 0..3 {
                let inv = 1.0 / d[a];
                let (mut ta, mut tb) = ((bx.min[a] - o[a]) * inv, (bx.max[a] - o[a]) * inv);
                if ta > tb {
                    std::mem::swap(&mut ta, &mut tb);
                }
                t0 = t0.max(ta);
                t1 = t1.min(tb);
            }
            if t0 > t1 {
                continue;
            }
            let t = if bx.inside { t1 } else { t0 };
            if t > 1e-6 && best.is_none_or(|(bt, _)| t < bt) {
                best = Some((t, bi));
            }
        }
        let (t, bi) = best?;
        let bx = &self.boxes[bi];
        let p = o + d * t;
        // The face is the axis whose boundary the point lies on; texture coordinates are the other two.
        let mut axis = 0;
        let mut gap = f64::INFINITY;
        for a in 0..3 {
            let g = (p[a] - bx.min[a]).abs().min((p[a] - bx.max[a]).abs());
            if g < gap {
                gap = g;
                axis = a;
            }
        }
        let (s, r) = ((axis + 1) % 3, (axis + 2) % 3);
        let side = if (p[axis] - bx.min[axis]).abs() < (p[axis] - bx.max[axis]).abs() { 0 } else { 1 };
        let face_seed = bx.seed.wrapping_add((axis * 2 + side) as u64 * 104_729);
        Some((t, texture(face_seed, p[s], p[r])))
    }

    /// Renders the grey image and the depth (metres, millimetre steps) seen by `cam` at `t_world_cam`.
    pub fn render(&self, cam: &Pinhole, t_world_cam: &Isometry3<f64>) -> (Vec<u8>, DepthImage) {
        let (w, h) = (cam.width, cam.height);
        let mut gray = vec![0u8; w * h];
        let mut depth = DepthImage::new(w as u32, h as u32);
        let o = t_world_cam.translation.vector;
        for v in 0..h {
            for u in 0..w {
                let ray_cam = Vector3::new((u as f64 - cam.cx) / cam.fx, (v as f64 - cam.cy) / cam.fy, 1.0);
                let d = t_world_cam.rotation * ray_cam;
                if let Some((t, g)) = self.cast(&o, &d) {
                    gray[v * w + u] = g;
                    // t is along a ray whose camera z component is 1, so t is the depth.
                    depth.data[v * w + u] = ((t * 1000.0).round() / 1000.0) as f32;
                }
            }
        }
        (gray, depth)
    }
}

/// Grey value of a face point: value noise (random lattice values, smoothly interpolated) over four
/// octaves from 6 cm to 80 cm, each octave's lattice rotated differently so that no straight edges line up.
/// Smooth noise keeps corners stable from frame to frame (blocky textures alias and flicker).
fn texture(seed: u64, s: f64, r: f64) -> u8 {
    // (cell size m, cos and sin of the lattice rotation (0, 0.7, 1.9 and 2.6 rad), weight).
    const OCTAVES: [(f64, f64, f64, f64); 4] = [
        (0.06, 1.0, 0.0, 0.3),
        (0.15, 0.7648421872844885, 0.644217687237691, 0.3),
        (0.35, -0.32328956686350335, 0.9463000876874145, 0.25),
        (0.8, -0.8568887533689473, 0.5155013718214642, 0.15),
    ];
    let mut v = 0.0;
    for (k, &(cell, cs, sn, weight)) in OCTAVES.iter().enumerate() {
        let x = (cs * s - sn * r) / cell;
        let y = (sn * s + cs * r) / cell;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        // Smoothstep weights: continuous slope across lattice cells.
        let (wx, wy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
        let seed_k = seed.wrapping_add(k as u64 * 31);
        let at = |dx: i64, dy: i64| (hash3(seed_k, x0 as i64 + dx, y0 as i64 + dy) & 0xff) as f64;
        let top = at(0, 0) * (1.0 - wx) + at(1, 0) * wx;
        let bottom = at(0, 1) * (1.0 - wx) + at(1, 1) * wx;
        v += weight * (top * (1.0 - wy) + bottom * wy);
    }
    // Stretch the contrast: a sum of octaves concentrates around the middle grey.
    ((v - 127.5) * 2.2 + 127.5).clamp(0.0, 255.0) as u8
}

/// A smooth hand-held-like path inside [`Scene::room`]: a loop of radius 0.8 m around the room centre with
/// a slow yaw sweep, a little bob and roll, `n` poses at 30 Hz. Returns `T_world_cam`.
pub fn room_path(n: usize) -> Vec<Isometry3<f64>> {
    (0..n)
        .map(|i| {
            let t = i as f64 / 30.0;
            let a = 0.35 * t;
            let pos = Vector3::new(0.8 * a.sin(), 0.1 * (1.3 * t).sin(), 0.8 * (1.0 - a.cos()));
            let yaw = 0.5 * (0.4 * t).sin() + 0.25 * t;
            let pitch = 0.08 * (0.9 * t).sin();
            let roll = 0.05 * (0.7 * t).cos();
            let rot =
                UnitQuaternion::from_euler_angles(0.0, yaw, 0.0) * UnitQuaternion::from_euler_angles(pitch, 0.0, roll);
            Isometry3::from_parts(Translation3::from(pos), rot)
        })
        .collect()
}

/// A camera like the 7-Scenes / TUM Kinect: 640x480, f = 525.
pub fn kinect_camera() -> Pinhole {
    Pinhole { width: 640, height: 480, fx: 525.0, fy: 525.0, cx: 319.5, cy: 239.5 }
}

/// World point of a pixel with known depth (handy in tests).
pub fn unproject(cam: &Pinhole, t_world_cam: &Isometry3<f64>, u: f64, v: f64, z: f64) -> Vector3<f64> {
    (t_world_cam * Point3::from(cam.backproject(u, v, z))).coords
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn render_gives_exact_depth_on_a_known_wall() {
        let cam = kinect_camera();
        let scene = Scene::room(1);
        // At the origin looking down +z the back wall is at z = 3.5 (furniture is off-centre and low).
        let (gray, depth) = scene.render(&cam, &Isometry3::identity());
        let c = 240 * 640 + 320;
        assert!((depth.data[c] - 3.5).abs() < 1e-3, "{}", depth.data[c]);
        assert!(depth.valid_count() == 640 * 480);
        // Textured: many grey levels.
        let mut seen = [false; 256];
        for g in gray {
            seen[g as usize] = true;
        }
        assert!(seen.iter().filter(|&&s| s).count() > 100);
        let p = unproject(&cam, &Isometry3::identity(), 320.0, 240.0, depth.data[c] as f64);
        assert!((p.z - 3.5).abs() < 1e-3);
    }
}
