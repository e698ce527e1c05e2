//! Solid primitives and analytic ray intersection.
//!
//! Each primitive lives in its own local frame (centred at the origin, z its axis), placed by `T_world_local`.
//! Rays are intersected in the local frame, where boxes are slabs, cylinders are `x^2 + y^2 = r^2` and spheres
//! are centred. The room is the inside of an axis-aligned box in the world frame.

use nalgebra::{Isometry3, Point3, Vector3};

/// Face slots for per-face materials: boxes and the room use -x, +x, -y, +y, -z, +z; cylinders use the side
/// (0), bottom (4) and top (5); spheres use 0.
pub const FACES: usize = 6;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    /// Box with half extents along the local axes.
    Box {
        half: [f64; 3],
    },
    /// Cylinder along local z, centred.
    Cylinder {
        radius: f64,
        half_height: f64,
    },
    Sphere {
        radius: f64,
    },
    /// The inside of the box `[0, size]` (the room), seen from within.
    Room {
        size: [f64; 3],
    },
}

impl Shape {
    /// Half extents of the local bounding box (for the room: its size, the box starting at the origin).
    pub fn bound(&self) -> [f64; 3] {
        match *self {
            Shape::Box { half } => half,
            Shape::Cylinder { radius, half_height } => [radius, radius, half_height],
            Shape::Sphere { radius } => [radius; 3],
            Shape::Room { size } => size,
        }
    }
}

/// Who a primitive belongs to: the room and furniture, or a moving body.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Owner {
    Static,
    Robot(usize),
    Person(usize),
}

impl Owner {
    pub fn is_dynamic(&self) -> bool {
        !matches!(self, Owner::Static)
    }
}

/// A placed primitive with its materials.
#[derive(Debug, Clone)]
pub struct Primitive {
    pub shape: Shape,
    pub t_world_local: Isometry3<f64>,
    /// Material index per face slot.
    pub materials: [u16; FACES],
    /// Texture coordinate offset per face slot, metres, so faces sharing a material show different parts of it.
    pub uv_offset: [[f64; 2]; FACES],
    pub owner: Owner,
    /// Seed of the non-repeating large-scale shading variation of this primitive.
    pub seed: u64,
}

/// A ray hit in the primitive's local frame.
#[derive(Debug, Clone, Copy)]
pub struct LocalHit {
    /// Distance along the (unit) ray.
    pub t: f64,
    /// Outward (for the room: inward) unit normal, local frame.
    pub normal: Vector3<f64>,
    /// Surface coordinates in metres.
    pub uv: [f64; 2],
    pub face: usize,
}

/// Intersects a ray (origin `o`, unit direction `d`, local frame) with a shape, nearest hit beyond `t_min`.
#[inline(always)]
pub fn intersect(shape: &Shape, o: &Vector3<f64>, d: &Vector3<f64>, t_min: f64) -> Option<LocalHit> {
    distance(shape, o, d, t_min).map(|(t, face)| surface(shape, o, d, t, face))
}

/// The first half of [`intersect`]: the distance along the ray and the face slot of the nearest hit. The
/// renderer tests several shapes per ray and needs the normal and surface coordinates only of the nearest.
#[inline(always)]
pub fn distance(shape: &Shape, o: &Vector3<f64>, d: &Vector3<f64>, t_min: f64) -> Option<(f64, usize)> {
    match *shape {
        Shape::Box { half } => {
            if misses_sphere(o, d, half[0] * half[0] + half[1] * half[1] + half[2] * half[2]) {
                None
            } else {
                box_distance(half, o, d, t_min)
            }
        }
        Shape::Cylinder { radius, half_height } => {
            if misses_sphere(o, d, radius * radius + half_height * half_height) {
                None
            } else {
                cylinder_distance(radius, half_height, o, d, t_min)
            }
        }
        Shape::Sphere { radius } => sphere_distance(radius, o, d, t_min),
        Shape::Room { size } => room_distance(size, o, d),
    }
}

/// The second half of [`intersect`]: the hit at distance `t` on face slot `face`, as `distance` found them.
#[inline(always)]
pub fn surface(shape: &Shape, o: &Vector3<f64>, d: &Vector3<f64>, t: f64, face: usize) -> LocalHit {
    let p = o + d * t;
    let axis = face / 2;
    let (normal, uv) = match *shape {
        Shape::Box { half } => {
            let mut normal = Vector3::zeros();
            normal[axis] = if face % 2 == 1 { 1.0 } else { -1.0 };
            let uv = match axis {
                0 => [p.y + half[1], p.z + half[2]],
                1 => [p.x + half[0], p.z + half[2]],
                _ => [p.x + half[0], p.y + half[1]],
            };
            (normal, uv)
        }
        Shape::Room { .. } => {
            let mut normal = Vector3::zeros();
            normal[axis] = if face % 2 == 1 { -1.0 } else { 1.0 };
            let uv = match axis {
                0 => [p.y, p.z],
                1 => [p.x, p.z],
                _ => [p.x, p.y],
            };
            (normal, uv)
        }
        Shape::Cylinder { radius: r, half_height: hh } => {
            if face == 0 {
                let ang = p.y.atan2(p.x);
                (Vector3::new(p.x / r, p.y / r, 0.0), [(ang + std::f64::consts::PI) * r, p.z + hh])
            } else {
                (Vector3::new(0.0, 0.0, if face == 5 { 1.0 } else { -1.0 }), [p.x + r, p.y + r])
            }
        }
        Shape::Sphere { radius: r } => {
            let lon = p.y.atan2(p.x);
            let lat = (p.z / r).clamp(-1.0, 1.0).asin();
            (p / r, [(lon + std::f64::consts::PI) * r, (lat + std::f64::consts::FRAC_PI_2) * r])
        }
    };
    LocalHit { t, normal, uv, face }
}

/// Whether the ray certainly misses the sphere of squared radius `r2` around the local origin, which bounds the
/// shape: a cheap rejection without divisions for the many rays that pass by.
#[inline]
fn misses_sphere(o: &Vector3<f64>, d: &Vector3<f64>, r2: f64) -> bool {
    let b = o.dot(d);
    let c = o.norm_squared() - r2;
    // Outside the sphere and heading away, or the line passes outside it.
    (c > 0.0 && b > 0.0) || b * b < c
}

#[inline]
fn box_distance(half: [f64; 3], o: &Vector3<f64>, d: &Vector3<f64>, t_min: f64) -> Option<(f64, usize)> {
    // Slabs: a zero direction component gives infinite slab bounds of the right signs. Plain comparisons
    // rather than f64::min and max, whose NaN rules cost several instructions each; a NaN bound (a ray
    // exactly on a face plane) never wins a comparison, and a NaN t_far makes the ray miss below.
    let mut near = [0.0; 3];
    let mut t_far = f64::INFINITY;
    for k in 0..3 {
        let inv = 1.0 / d[k];
        let a = (-half[k] - o[k]) * inv;
        let b = (half[k] - o[k]) * inv;
        let (lo, hi) = if a < b { (a, b) } else { (b, a) };
        near[k] = lo;
        if !(hi >= t_far) {
            t_far = hi;
        }
    }
    let mut axis = 0;
    let mut t_near = near[0];
    for (k, &n) in near.iter().enumerate().skip(1) {
        if n > t_near {
            t_near = n;
            axis = k;
        }
    }
    // Rays starting inside a solid see nothing of it (bodies never contain cameras except their own).
    if !(t_near <= t_far) || t_near < t_min {
        return None;
    }
    // The face looking against the ray: the negative one for a ray going along +axis.
    Some((t_near, 2 * axis + usize::from(!(d[axis] > 0.0))))
}

#[inline]
fn cylinder_distance(r: f64, hh: f64, o: &Vector3<f64>, d: &Vector3<f64>, t_min: f64) -> Option<(f64, usize)> {
    let mut best: Option<(f64, usize)> = None;
    let a = d.x * d.x + d.y * d.y;
    if a > 1e-12 {
        let b = o.x * d.x + o.y * d.y;
        let c = o.x * o.x + o.y * o.y - r * r;
        let disc = b * b - a * c;
        if disc >= 0.0 && c > 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t >= t_min && (o.z + d.z * t).abs() <= hh {
                best = Some((t, 0));
            }
        }
    }
    if d.z.abs() > 1e-12 {
        let (zc, face, nz) = if d.z < 0.0 { (hh, 5, 1.0) } else { (-hh, 4, -1.0) };
        let t = (zc - o.z) / d.z;
        if t >= t_min && best.is_none_or(|(tb, _)| t < tb) {
            let p = o + d * t;
            if p.x * p.x + p.y * p.y <= r * r && (o.z - zc) * nz > 0.0 {
                best = Some((t, face));
            }
        }
    }
    best
}

#[inline]
fn sphere_distance(r: f64, o: &Vector3<f64>, d: &Vector3<f64>, t_min: f64) -> Option<(f64, usize)> {
    let b = o.dot(d);
    let c = o.norm_squared() - r * r;
    let disc = b * b - c;
    if disc < 0.0 || c < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t >= t_min).then_some((t, 0))
}

#[inline]
fn room_distance(size: [f64; 3], o: &Vector3<f64>, d: &Vector3<f64>) -> Option<(f64, usize)> {
    let mut t_exit = f64::INFINITY;
    let mut face = 0;
    for k in 0..3 {
        if d[k].abs() < 1e-12 {
            continue;
        }
        let f = 2 * k + usize::from(d[k] > 0.0);
        let t = room_exit(size, o, d, f);
        if t < t_exit {
            t_exit = t;
            face = f;
        }
    }
    (t_exit.is_finite() && t_exit > 0.0).then_some((t_exit, face))
}

/// Distance along a ray from inside the room to the plane of room face `face` (the wall it leaves through
/// when that face is known).
#[inline]
pub fn room_exit(size: [f64; 3], o: &Vector3<f64>, d: &Vector3<f64>, face: usize) -> f64 {
    let k = face / 2;
    if face % 2 == 1 { (size[k] - o[k]) / d[k] } else { -o[k] / d[k] }
}

impl Primitive {
    /// Corners of the local bounding box in the world frame.
    pub fn world_corners(&self) -> [Point3<f64>; 8] {
        let b = self.shape.bound();
        let (lo, hi) = match self.shape {
            Shape::Room { size } => ([0.0; 3], size),
            _ => ([-b[0], -b[1], -b[2]], b),
        };
        let mut out = [Point3::origin(); 8];
        for (k, c) in out.iter_mut().enumerate() {
            let p = Point3::new(
                if k & 1 == 0 { lo[0] } else { hi[0] },
                if k & 2 == 0 { lo[1] } else { hi[1] },
                if k & 4 == 0 { lo[2] } else { hi[2] },
            );
            *c = self.t_world_local * p;
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_hit_distance_face_and_uv() {
        let half = [0.5, 1.0, 0.25];
        let o = Vector3::new(-3.0, 0.2, 0.1);
        let d = Vector3::new(1.0, 0.0, 0.0);
        let h = intersect(&Shape::Box { half }, &o, &d, 1e-6).unwrap();
        assert!((h.t - 2.5).abs() < 1e-12);
        assert_eq!(h.face, 0);
        assert_eq!(h.normal, Vector3::new(-1.0, 0.0, 0.0));
        assert!((h.uv[0] - 1.2).abs() < 1e-12 && (h.uv[1] - 0.35).abs() < 1e-12);
        // Missing and inside rays.
        assert!(intersect(&Shape::Box { half }, &Vector3::new(-3.0, 2.0, 0.0), &d, 1e-6).is_none());
        assert!(intersect(&Shape::Box { half }, &Vector3::zeros(), &d, 1e-6).is_none());
    }

    #[test]
    fn cylinder_side_and_cap() {
        let s = Shape::Cylinder { radius: 0.5, half_height: 1.0 };
        let side = intersect(&s, &Vector3::new(-2.0, 0.0, 0.3), &Vector3::new(1.0, 0.0, 0.0), 1e-6).unwrap();
        assert!((side.t - 1.5).abs() < 1e-12 && side.face == 0);
        let d = Vector3::new(0.0, 0.6, -0.8);
        let cap = intersect(&s, &Vector3::new(0.0, -0.3, 2.0), &d, 1e-6).unwrap();
        assert_eq!(cap.face, 5);
        assert!((cap.t - 1.25).abs() < 1e-12);
    }

    #[test]
    fn sphere_and_room() {
        let h = intersect(&Shape::Sphere { radius: 1.0 }, &Vector3::new(0.0, 0.0, -5.0), &Vector3::z(), 1e-6).unwrap();
        assert!((h.t - 4.0).abs() < 1e-12);
        let room = Shape::Room { size: [4.0, 3.0, 2.5] };
        let d = Vector3::new(1.0, 1.0, 0.0).normalize();
        let h = intersect(&room, &Vector3::new(1.0, 1.0, 1.0), &d, 1e-6).unwrap();
        // Reaches y = 3 first (2 m in y) before x = 4 (3 m in x).
        assert_eq!(h.face, 3);
        assert!((h.t - 2.0 * 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(h.normal, Vector3::new(0.0, -1.0, 0.0));
    }
}
