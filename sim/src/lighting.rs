//! Illumination: ambient light plus ceiling lamps shining downwards with a cosine lobe, Lambertian surfaces,
//! no shadows, and a non-repeating large-scale variation of the shading (dirt, uneven paint) that hides the
//! period of the baked textures.
//!
//! Lighting does not depend on the viewpoint, so for static surfaces it is baked once per world into light
//! maps (5 cm cells per face, bilinear), and the renderer multiplies the texture by a light-map lookup;
//! moving bodies are lit per pixel with the same function.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::geometry::{FACES, Primitive, Shape};
use crate::texture;
use crate::world::Light;

/// Light-map cell size, metres.
const CELL: f64 = 0.05;

/// The lights of a scene and the camera gain.
#[derive(Debug, Clone)]
pub struct Lighting {
    pub ambient: f64,
    pub exposure: f64,
    pub lights: Vec<Light>,
}

impl Lighting {
    /// Light reaching a surface at `p` with unit normal `n` (world frame), times the exposure.
    #[inline]
    pub fn irradiance(&self, p: &Point3<f64>, n: &Vector3<f64>) -> f64 {
        let mut e = self.ambient * (0.85 + 0.15 * n.z);
        for l in &self.lights {
            let d = l.position - p;
            let d2 = d.norm_squared().max(0.04);
            // Emission lobe: the cosine of the ray to the lamp with the downward axis; reception: with the normal.
            let (emit, c) = (d.z, n.dot(&d));
            if c > 0.0 && emit > 0.0 {
                e += l.intensity * c * emit / (d2 * d2);
            }
        }
        e * self.exposure
    }
}

/// Multiplicative shading variation of a surface at texture coordinates (u, v) of `face`, about 0.88-1.12 over
/// metres.
#[inline]
pub fn variation(u: f64, v: f64, face: usize, seed: u64) -> f64 {
    0.88 + 0.24 * texture::table_noise(u * 0.6 + face as f64 * 3.1, v * 0.6, seed) as f64
}

/// Baked light over one face: irradiance times variation on a grid of nodes in the face's (u, v) metres.
#[derive(Debug, Clone)]
pub struct LightMap {
    n: [usize; 2],
    /// The last node's coordinates, `n - 1`, and the last cell's, `n - 2`.
    last: [f64; 2],
    last_cell: [i64; 2],
    inv_step: [f64; 2],
    data: Vec<f32>,
}

impl LightMap {
    #[inline]
    pub fn sample(&self, u: f64, v: f64) -> f32 {
        let x = (u * self.inv_step[0]).max(0.0).min(self.last[0]);
        let y = (v * self.inv_step[1]).max(0.0).min(self.last[1]);
        // Cell indices in i64: x and y are on the grid already, and the signed conversions to and from f64 are
        // single instructions where the unsigned ones are sequences.
        let (x0, y0) = ((x as i64).min(self.last_cell[0]), (y as i64).min(self.last_cell[1]));
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let i = y0 as usize * self.n[0] + x0 as usize;
        let (top, bottom) = (&self.data[i..i + 2], &self.data[i + self.n[0]..i + self.n[0] + 2]);
        let top = top[0] + (top[1] - top[0]) * fx;
        let bot = bottom[0] + (bottom[1] - bottom[0]) * fx;
        top + (bot - top) * fy
    }
}

/// Texture-coordinate extent of a face of a shape, metres (`None` for faces the shape does not have).
fn face_extent(shape: &Shape, face: usize) -> Option<[f64; 2]> {
    let axis = face / 2;
    match *shape {
        Shape::Box { half } => Some(match axis {
            0 => [2.0 * half[1], 2.0 * half[2]],
            1 => [2.0 * half[0], 2.0 * half[2]],
            _ => [2.0 * half[0], 2.0 * half[1]],
        }),
        Shape::Room { size } => Some(match axis {
            0 => [size[1], size[2]],
            1 => [size[0], size[2]],
            _ => [size[0], size[1]],
        }),
        Shape::Cylinder { radius, half_height } => match face {
            0 => Some([2.0 * std::f64::consts::PI * radius, 2.0 * half_height]),
            4 | 5 => Some([2.0 * radius, 2.0 * radius]),
            _ => None,
        },
        Shape::Sphere { .. } => None,
    }
}

/// Local point and normal of a face at texture coordinates (u, v): the inverse of the intersection routines'
/// (u, v) mapping.
fn face_point(shape: &Shape, face: usize, u: f64, v: f64) -> (Point3<f64>, Vector3<f64>) {
    let axis = face / 2;
    let positive = face % 2 == 1;
    match *shape {
        Shape::Box { half } => {
            let s = if positive { 1.0 } else { -1.0 };
            let mut p = [0.0; 3];
            p[axis] = s * half[axis];
            let (a, b) = match axis {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            p[a] = u - half[a];
            p[b] = v - half[b];
            let mut n = Vector3::zeros();
            n[axis] = s;
            (Point3::from(p), n)
        }
        Shape::Room { size } => {
            let mut p = [0.0; 3];
            p[axis] = if positive { size[axis] } else { 0.0 };
            let (a, b) = match axis {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            p[a] = u;
            p[b] = v;
            let mut n = Vector3::zeros();
            n[axis] = if positive { -1.0 } else { 1.0 };
            (Point3::from(p), n)
        }
        Shape::Cylinder { radius, half_height } => {
            if face == 0 {
                let ang = u / radius - std::f64::consts::PI;
                let (s, c) = ang.sin_cos();
                (Point3::new(radius * c, radius * s, v - half_height), Vector3::new(c, s, 0.0))
            } else {
                let z = if face == 5 { half_height } else { -half_height };
                (Point3::new(u - radius, v - radius, z), Vector3::new(0.0, 0.0, z.signum()))
            }
        }
        Shape::Sphere { radius } => (Point3::new(0.0, 0.0, radius), Vector3::z()),
    }
}

/// Light maps of every face of a static primitive.
pub fn bake(prim: &Primitive, lighting: &Lighting) -> [Option<LightMap>; FACES] {
    let t: &Isometry3<f64> = &prim.t_world_local;
    std::array::from_fn(|face| {
        let ext = face_extent(&prim.shape, face)?;
        let n = [((ext[0] / CELL).ceil() as usize + 1).max(2), ((ext[1] / CELL).ceil() as usize + 1).max(2)];
        let step = [ext[0] / (n[0] - 1) as f64, ext[1] / (n[1] - 1) as f64];
        let mut data = Vec::with_capacity(n[0] * n[1]);
        for j in 0..n[1] {
            for i in 0..n[0] {
                let (u, v) = (i as f64 * step[0], j as f64 * step[1]);
                let (p, nl) = face_point(&prim.shape, face, u, v);
                let (pw, nw) = (t * p, t.rotation * nl);
                let off = prim.uv_offset[face];
                let g = lighting.irradiance(&pw, &nw) * variation(u + off[0], v + off[1], face, prim.seed);
                data.push(g as f32);
            }
        }
        Some(LightMap {
            n,
            last: [(n[0] - 1) as f64, (n[1] - 1) as f64],
            last_cell: [n[0] as i64 - 2, n[1] as i64 - 2],
            inv_step: [1.0 / step[0], 1.0 / step[1]],
            data,
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Owner, intersect};
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn face_points_invert_the_intersection_mapping() {
        let shapes = [
            Shape::Box { half: [0.4, 0.7, 0.3] },
            Shape::Cylinder { radius: 0.3, half_height: 0.8 },
            Shape::Room { size: [5.0, 4.0, 2.5] },
        ];
        for shape in shapes {
            for face in 0..FACES {
                let Some(ext) = face_extent(&shape, face) else { continue };
                let (u, v) = (0.37 * ext[0], 0.61 * ext[1]);
                let (p, n) = face_point(&shape, face, u, v);
                // A ray towards the point against the normal hits it at the same (u, v) and face.
                let inside = matches!(shape, Shape::Room { .. });
                let o = if inside { Point3::new(2.5, 2.0, 1.2) } else { p + n * 2.0 };
                let d = (p - o).normalize();
                let h = intersect(&shape, &o.coords, &d, 1e-6).unwrap();
                assert_eq!(h.face, face, "{shape:?}");
                assert!(
                    (h.uv[0] - u).abs() < 1e-9 && (h.uv[1] - v).abs() < 1e-9,
                    "{shape:?} face {face}: {:?} vs {u} {v}",
                    h.uv
                );
                assert!((h.normal - n).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn light_maps_match_direct_lighting() {
        let lighting = Lighting {
            ambient: 0.3,
            exposure: 1.0,
            lights: vec![Light { position: Point3::new(1.0, 1.0, 2.8), intensity: 3.0 }],
        };
        let prim = Primitive {
            shape: Shape::Box { half: [0.5, 0.4, 0.6] },
            t_world_local: Isometry3::from_parts(
                Translation3::new(2.0, 1.5, 0.6),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4),
            ),
            materials: [0; FACES],
            uv_offset: [[0.3, 0.1]; FACES],
            owner: Owner::Static,
            seed: 9,
        };
        let maps = bake(&prim, &lighting);
        for (face, m) in maps.iter().enumerate() {
            let m = m.as_ref().unwrap();
            let (u, v) = (0.33, 0.41);
            let (p, n) = face_point(&prim.shape, face, u, v);
            let direct = lighting.irradiance(&(prim.t_world_local * p), &(prim.t_world_local.rotation * n))
                * variation(u + 0.3, v + 0.1, face, 9);
            assert!((m.sample(u, v) as f64 - direct).abs() < 0.01 * direct.max(0.1), "face {face}");
        }
    }
}
