//! The simulated world: textures, the static room, moving robots and people, lamps and sound sources.

use std::f64::consts::{FRAC_PI_2, PI};

use af_common::config::DeviceConfig;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::geometry::{FACES, Owner, Primitive, Shape};
use crate::lighting::{self, LightMap, Lighting};
use crate::rng::{self, Purpose};
use crate::scenario::{
    LoadedScenario, MaterialConfig, Pattern, RobotTypeConfig, Scenario, ShapeKind, SourceConfig, WallSide,
};
use crate::texture::{self, Texture};
use crate::trajectory::Trajectory;
use crate::{SimError, par};

/// A visual part of a body in its base frame.
#[derive(Debug, Clone)]
pub struct Part {
    pub shape: Shape,
    pub t_base_part: Isometry3<f64>,
    pub materials: [u16; FACES],
}

/// A robot: its type's body and device, and its motion.
#[derive(Debug, Clone)]
pub struct Robot {
    pub id: String,
    pub kind: String,
    pub config: RobotTypeConfig,
    pub trajectory: Trajectory,
    pub parts: Vec<Part>,
    pub t_base_cam: Isometry3<f64>,
    pub t_cam_mic: Isometry3<f64>,
    pub max_speed: f64,
    /// Phases and frequencies of the camera shake.
    shake: [(f64, f64); 6],
}

/// A walking person.
#[derive(Debug, Clone)]
pub struct Person {
    pub name: String,
    pub trajectory: Trajectory,
    pub height: f64,
    pub radius: f64,
    pub clothes: u16,
    pub skin: u16,
}

/// A sound source and what carries it.
#[derive(Debug, Clone)]
pub struct Source {
    /// `<host>.<name>`, as in sources.csv.
    pub name: String,
    pub host: Owner,
    pub config: SourceConfig,
    /// Position in the host's base frame.
    pub offset: Vector3<f64>,
}

/// A lamp in the world frame.
#[derive(Debug, Clone, Copy)]
pub struct Light {
    pub position: Point3<f64>,
    pub intensity: f64,
}

/// Everything needed to render and to simulate sound at any time.
pub struct World {
    pub scenario: Scenario,
    pub device: DeviceConfig,
    pub seed: u64,
    pub textures: Vec<Texture>,
    /// The room first, then furniture and posters.
    pub static_prims: Vec<Primitive>,
    pub robots: Vec<Robot>,
    pub people: Vec<Person>,
    pub lights: Vec<Light>,
    pub sources: Vec<Source>,
    pub lighting: Lighting,
    /// Light maps of `static_prims`, face by face.
    pub lightmaps: Vec<[Option<LightMap>; FACES]>,
}

fn yaw_iso(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw))
}

fn shape_of(kind: ShapeKind, size: [f64; 3]) -> Shape {
    match kind {
        ShapeKind::Box => Shape::Box { half: [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0] },
        ShapeKind::Cylinder => Shape::Cylinder { radius: size[0] / 2.0, half_height: size[2] / 2.0 },
        ShapeKind::Sphere => Shape::Sphere { radius: size[0] / 2.0 },
    }
}

/// `T_base_cam` for a camera mount: the optical axis (cam z) forward along base x, tilted down by the pitch,
/// cam x to the right (base -y), cam y down.
pub fn mount_pose(height: f64, forward: f64, left: f64, pitch_deg: f64) -> Isometry3<f64> {
    // Columns: images of cam x, y, z in the base frame, before the tilt.
    let r_level = nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
        0.0, 0.0, 1.0, //
        -1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0,
    ));
    // Pitching down is a positive rotation about base +y.
    let tilt = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), pitch_deg.to_radians());
    Isometry3::from_parts(
        Translation3::new(forward, left, height),
        UnitQuaternion::from_rotation_matrix(&(tilt * r_level)),
    )
}

impl World {
    /// Builds the world of a loaded scenario. Textures are baked on `render.threads` threads.
    pub fn build(loaded: &LoadedScenario, seed: u64) -> Result<Self, SimError> {
        let sc = &loaded.scenario;
        let bodies = sc.plan_bodies().map_err(|(key, reason)| {
            SimError::Config(af_common::config::ConfigError::Invalid { path: loaded.path.clone(), key, reason })
        })?;
        let names: Vec<&String> = sc.materials.keys().collect();
        let mat_index = |name: &str| -> u16 { names.iter().position(|n| n.as_str() == name).unwrap_or(0) as u16 };
        let size = sc.render.texture_size as usize;

        // Bake jobs: every material, then one per poster with its own layout.
        enum Job<'a> {
            Material(&'a MaterialConfig),
            Poster(MaterialConfig, [f64; 2], u64),
        }
        let mut jobs: Vec<Job> = names.iter().map(|n| Job::Material(&sc.materials[n.as_str()])).collect();
        let mut poster_tex = Vec::new();
        for (i, p) in sc.posters.iter().enumerate() {
            let own = match &p.material {
                Some(m) if matches!(sc.materials[m].pattern, Pattern::Poster | Pattern::Image) => {
                    Some(sc.materials[m].clone())
                }
                Some(_) => None,
                None => Some(random_poster_material(seed, i as u64)),
            };
            match own {
                Some(m) => {
                    poster_tex.push(jobs.len() as u16);
                    jobs.push(Job::Poster(m, p.size, i as u64));
                }
                None => poster_tex.push(mat_index(p.material.as_deref().unwrap_or_default())),
            }
        }
        // Texels of about 4 mm on patterns and 2 mm on posters, up to the configured size: finer than a pixel's
        // footprint beyond half a metre, and no baking of texels that are never seen.
        let side = |metres: f64, texel: f64| ((metres / texel).ceil() as usize).next_power_of_two().clamp(64, size);
        let baked = par::map(&jobs, sc.render.threads, |i, job| match job {
            Job::Material(m) => texture::bake(m, side(m.tile, 0.004), seed, i as u64, None, &loaded.base_dir),
            Job::Poster(m, extent, k) => {
                let n = side(extent[0].max(extent[1]), 0.002).min((size / 2).max(64));
                texture::bake(m, n, seed, 1000 + k, Some(*extent), &loaded.base_dir)
            }
        });
        let textures = baked.into_iter().collect::<Result<Vec<_>, _>>()?;

        let mut layout = rng::stream(seed, Purpose::Layout, 0, 0);
        let mut offsets = |tile: f64| -> [[f64; 2]; FACES] {
            let mut o = [[0.0; 2]; FACES];
            for f in o.iter_mut() {
                *f = [rng::uniform(&mut layout) * tile, rng::uniform(&mut layout) * tile];
            }
            o
        };
        let tile_of = |m: u16| names.get(m as usize).map_or(1.0, |n| sc.materials[n.as_str()].tile);
        let mut static_prims = Vec::new();
        let room = &sc.room;
        let room_mats = [
            mat_index(&room.walls[0]),
            mat_index(&room.walls[1]),
            mat_index(&room.walls[2]),
            mat_index(&room.walls[3]),
            mat_index(&room.floor),
            mat_index(&room.ceiling),
        ];
        static_prims.push(Primitive {
            shape: Shape::Room { size: room.size },
            t_world_local: Isometry3::identity(),
            materials: room_mats,
            uv_offset: offsets(tile_of(room_mats[0])),
            owner: Owner::Static,
            seed: rng::mix(seed ^ 0x600d),
        });
        for (i, f) in sc.furniture.iter().enumerate() {
            let m = mat_index(&f.material);
            let mut mats = [m; FACES];
            if let Some(top) = &f.top_material {
                mats[5] = mat_index(top);
            }
            static_prims.push(Primitive {
                shape: shape_of(f.shape, f.size),
                t_world_local: yaw_iso(
                    f.position[0],
                    f.position[1],
                    f.position[2] + f.size[2] / 2.0,
                    f.yaw_deg.to_radians(),
                ),
                materials: mats,
                uv_offset: offsets(tile_of(m)),
                owner: Owner::Static,
                seed: rng::mix(seed ^ (0x1000 + i as u64)),
            });
        }
        for (i, p) in sc.posters.iter().enumerate() {
            let (lx, ly) = (room.size[0], room.size[1]);
            let gap = 0.006;
            let (x, y, yaw) = match p.wall {
                WallSide::X0 => (gap, p.center[0], 0.0),
                WallSide::X1 => (lx - gap, p.center[0], PI),
                WallSide::Y0 => (p.center[0], gap, FRAC_PI_2),
                WallSide::Y1 => (p.center[0], ly - gap, -FRAC_PI_2),
            };
            let own =
                p.material.as_ref().is_none_or(|m| matches!(sc.materials[m].pattern, Pattern::Poster | Pattern::Image));
            static_prims.push(Primitive {
                shape: Shape::Box { half: [0.005, p.size[0] / 2.0, p.size[1] / 2.0] },
                t_world_local: yaw_iso(x, y, p.center[1], yaw),
                materials: [poster_tex[i]; FACES],
                // Posters map their picture exactly once onto the front face.
                uv_offset: if own { [[0.0; 2]; FACES] } else { offsets(tile_of(poster_tex[i])) },
                owner: Owner::Static,
                seed: rng::mix(seed ^ (0x2000 + i as u64)),
            });
        }

        let t_cam_mic = loaded.device.t_cam_mic.to_isometry();
        let mut robots = Vec::new();
        let mut sources = Vec::new();
        for (i, r) in sc.robots.iter().enumerate() {
            let ty = sc.robot_types[&r.kind].clone();
            let default_mat = mat_index(&ty.material);
            let parts = if ty.parts.is_empty() {
                let c = ty.footprint.center();
                vec![Part {
                    shape: shape_of(ShapeKind::Box, ty.footprint.size),
                    t_base_part: yaw_iso(c[0], c[1], c[2], 0.0),
                    materials: [default_mat; FACES],
                }]
            } else {
                ty.parts
                    .iter()
                    .map(|p| Part {
                        shape: shape_of(p.shape, p.size),
                        t_base_part: yaw_iso(p.center[0], p.center[1], p.center[2], p.yaw_deg.to_radians()),
                        materials: [p.material.as_deref().map_or(default_mat, mat_index); FACES],
                    })
                    .collect()
            };
            let mut shake_rng = rng::stream(seed, Purpose::Vibration, i as u64, 0);
            let mut shake = [(0.0, 0.0); 6];
            for (k, s) in shake.iter_mut().enumerate() {
                // Incommensurate frequencies between 2 and 12 Hz, like a chassis on an uneven floor.
                *s = (rng::uniform(&mut shake_rng) * 2.0 * PI, 2.0 + 1.7 * k as f64 + rng::uniform(&mut shake_rng));
            }
            let c = ty.footprint.center();
            for s in ty.sources.iter().chain(&r.sources) {
                sources.push(Source {
                    name: format!("{}.{}", r.id, s.name),
                    host: Owner::Robot(i),
                    config: s.clone(),
                    offset: Vector3::from(s.offset.unwrap_or(c)),
                });
            }
            robots.push(Robot {
                id: r.id.clone(),
                kind: r.kind.clone(),
                t_base_cam: mount_pose(ty.camera.height, ty.camera.forward, ty.camera.left, ty.camera.pitch_deg),
                t_cam_mic,
                max_speed: sc.robot_limits(i).map_or(ty.max_speed, |l| l.max_speed),
                trajectory: bodies[i].trajectory.clone(),
                parts,
                config: ty,
                shake,
            });
        }
        let mut people = Vec::new();
        for (i, p) in sc.people.iter().enumerate() {
            let scale = p.height / 1.75;
            for s in &p.sources {
                sources.push(Source {
                    name: format!("{}.{}", p.name, s.name),
                    host: Owner::Person(i),
                    config: s.clone(),
                    offset: Vector3::from(s.offset.unwrap_or([0.1 * scale, 0.0, p.height - 0.12 * scale])),
                });
            }
            people.push(Person {
                name: p.name.clone(),
                trajectory: bodies[sc.robots.len() + i].trajectory.clone(),
                height: p.height,
                radius: p.radius,
                clothes: mat_index(&p.material),
                skin: mat_index(p.skin_material.as_deref().unwrap_or(&p.material)),
            });
        }
        let lights: Vec<Light> =
            sc.lights.iter().map(|l| Light { position: Point3::from(l.position), intensity: l.intensity }).collect();
        let lighting = Lighting { ambient: sc.render.ambient, exposure: sc.render.exposure, lights: lights.clone() };
        let lightmaps = par::map(&static_prims, sc.render.threads, |_, p| lighting::bake(p, &lighting));
        Ok(Self {
            scenario: sc.clone(),
            device: loaded.device.clone(),
            seed,
            textures,
            static_prims,
            robots,
            people,
            lights,
            sources,
            lighting,
            lightmaps,
        })
    }

    /// Pose of robot `i`'s base at time `t`, including the chassis shake while driving.
    pub fn t_world_base(&self, i: usize, t: f64) -> Isometry3<f64> {
        let r = &self.robots[i];
        let s = r.trajectory.state(t);
        let amp = r.config.vibration_deg.to_radians() * (s.speed / r.max_speed).clamp(0.0, 1.0);
        let wave = |k: usize| {
            (0..3).map(|j| (r.shake[k + j].1 * 2.0 * PI * t + r.shake[k + j].0).sin()).sum::<f64>() / 3f64.sqrt()
        };
        let (pitch, roll) = (amp * wave(0), amp * wave(3));
        let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), s.yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll);
        Isometry3::from_parts(Translation3::new(s.x, s.y, 0.0), rot)
    }

    pub fn t_world_cam(&self, i: usize, t: f64) -> Isometry3<f64> {
        self.t_world_base(i, t) * self.robots[i].t_base_cam
    }

    pub fn t_world_mic(&self, i: usize, t: f64) -> Isometry3<f64> {
        self.t_world_cam(i, t) * self.robots[i].t_cam_mic
    }

    /// Pose of a person's base (no shake; the gait is in the parts).
    pub fn t_world_person(&self, i: usize, t: f64) -> Isometry3<f64> {
        let s = self.people[i].trajectory.state(t);
        yaw_iso(s.x, s.y, 0.0, s.yaw)
    }

    /// World position of a source at time `t`.
    pub fn source_position(&self, s: &Source, t: f64) -> Point3<f64> {
        let p = Point3::from(s.offset);
        match s.host {
            Owner::Robot(i) => self.t_world_base(i, t) * p,
            Owner::Person(i) => self.t_world_person(i, t) * p,
            Owner::Static => p,
        }
    }

    /// Speed of a source's host at time `t` as a fraction of its top speed.
    pub fn host_speed_fraction(&self, s: &Source, t: f64) -> f64 {
        match s.host {
            Owner::Robot(i) => (self.robots[i].trajectory.state(t).speed / self.robots[i].max_speed).clamp(0.0, 1.0),
            Owner::Person(i) => {
                let p = &self.scenario.people[i];
                (self.people[i].trajectory.state(t).speed / p.speed).clamp(0.0, 1.0)
            }
            Owner::Static => 0.0,
        }
    }

    /// The moving primitives at time `t`, leaving out robot `exclude` (the camera's own body).
    pub fn dynamic_prims(&self, t: f64, exclude: Option<usize>) -> Vec<Primitive> {
        let mut out = Vec::new();
        for (i, r) in self.robots.iter().enumerate() {
            if exclude == Some(i) {
                continue;
            }
            let t_wb = self.t_world_base(i, t);
            for (k, p) in r.parts.iter().enumerate() {
                out.push(Primitive {
                    shape: p.shape,
                    t_world_local: t_wb * p.t_base_part,
                    materials: p.materials,
                    uv_offset: [[0.1 * k as f64, 0.2 * k as f64]; FACES],
                    owner: Owner::Robot(i),
                    seed: rng::mix(self.seed ^ (0x3000 + 64 * i as u64 + k as u64)),
                });
            }
        }
        for (i, p) in self.people.iter().enumerate() {
            let t_wb = self.t_world_person(i, t);
            let state = p.trajectory.state(t);
            let seed = rng::mix(self.seed ^ (0x4000 + i as u64));
            for (k, (shape, t_bp, mat)) in person_parts(p, state.distance, state.speed).into_iter().enumerate() {
                out.push(Primitive {
                    shape,
                    t_world_local: t_wb * t_bp,
                    materials: [mat; FACES],
                    uv_offset: [[0.13 * k as f64, 0.0]; FACES],
                    owner: Owner::Person(i),
                    seed,
                });
            }
        }
        out
    }
}

/// A person's body parts in its base frame for the gait phase at `distance` walked: legs and arms swing in
/// opposition, the body bobs twice per stride.
fn person_parts(p: &Person, distance: f64, speed: f64) -> Vec<(Shape, Isometry3<f64>, u16)> {
    let h = p.height;
    let k = h / 1.75;
    let stride = 1.4 * k;
    let phase = 2.0 * PI * distance / stride;
    let walking = (speed / 0.3).clamp(0.0, 1.0);
    let swing = 0.38 * walking * phase.sin();
    let bob = 0.02 * k * walking * (2.0 * phase).cos().abs();
    let hip = 0.5 * h + bob;
    let shoulder = 0.82 * h + bob;
    let limb = |radius: f64, len: f64, pivot: Vector3<f64>, angle: f64| {
        // A limb hangs from its pivot and swings about the base's lateral (y) axis.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), angle);
        let centre = pivot + rot * Vector3::new(0.0, 0.0, -len / 2.0);
        (Shape::Cylinder { radius, half_height: len / 2.0 }, Isometry3::from_parts(Translation3::from(centre), rot))
    };
    let mut out = Vec::new();
    let leg_r = 0.075 * k;
    for (side, sign) in [(1.0, 1.0), (-1.0, -1.0)] {
        let (s, iso) = limb(leg_r, hip, Vector3::new(0.0, side * 0.09 * k, hip), sign * swing);
        out.push((s, iso, p.clothes));
        let (s, iso) = limb(
            0.045 * k,
            0.34 * h * 0.95,
            Vector3::new(0.0, side * (p.radius - 0.03), shoulder - 0.02),
            -sign * swing * 0.8,
        );
        out.push((s, iso, p.clothes));
    }
    let torso_h = shoulder - hip + 0.02;
    out.push((
        Shape::Box { half: [0.12 * k, p.radius - 0.05, torso_h / 2.0] },
        Isometry3::translation(0.0, 0.0, hip + torso_h / 2.0 - 0.01),
        p.clothes,
    ));
    let head_r = 0.11 * k;
    out.push((Shape::Sphere { radius: head_r }, Isometry3::translation(0.01, 0.0, h - head_r + bob), p.skin));
    out.push((
        Shape::Cylinder { radius: 0.05 * k, half_height: 0.05 * k },
        Isometry3::translation(0.0, 0.0, shoulder + 0.04 * k),
        p.skin,
    ));
    out
}

/// A poster material with a random palette: a light background and saturated shape colours.
fn random_poster_material(seed: u64, i: u64) -> MaterialConfig {
    let mut r = rng::stream(seed, Purpose::Texture, 0x7000 + i, 1);
    let mut colors = vec![{
        let b = rng::uniform_in(&mut r, 0.75, 0.95);
        [b, b * rng::uniform_in(&mut r, 0.9, 1.0), b * rng::uniform_in(&mut r, 0.85, 1.0)]
    }];
    for _ in 0..5 {
        let hue = rng::uniform(&mut r) * 6.0;
        let (s, v) = (rng::uniform_in(&mut r, 0.5, 1.0), rng::uniform_in(&mut r, 0.3, 0.9));
        colors.push(hsv(hue, s, v));
    }
    colors.push([0.08, 0.08, 0.1]);
    MaterialConfig { pattern: Pattern::Poster, colors, scale: 0.1, detail: 0.1, tile: 1.0, image: None }
}

fn hsv(h: f64, s: f64, v: f64) -> [f64; 3] {
    let c = v * s;
    let x = c * (1.0 - ((h % 2.0) - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r + m, g + m, b + m]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mount_looks_forward_and_down() {
        let t = mount_pose(0.5, 0.1, 0.0, 10.0);
        let fwd = t.rotation * Vector3::z();
        // Optical axis forward (+x) and tilted down by 10 degrees.
        assert!((fwd.x - 10f64.to_radians().cos()).abs() < 1e-12);
        assert!((fwd.z + 10f64.to_radians().sin()).abs() < 1e-12);
        // Image right is base -y, image down has a -z component.
        assert!(((t.rotation * Vector3::x()) - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        assert!((t.rotation * Vector3::y()).z < -0.9);
        assert_eq!(t.translation.vector, Vector3::new(0.1, 0.0, 0.5));
    }
}
