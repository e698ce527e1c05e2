//! CPU ray caster for colour, registered depth and dynamic-object masks.
//!
//! Per frame, every primitive's bounding box is projected into the image and binned into 16x16-pixel tiles,
//! sorted by nearest depth, so a ray tests only the few primitives that can cover its tile and stops as soon as
//! the next candidate starts behind the nearest hit. The room is the fallback hit. Rays are intersected
//! analytically in each primitive's frame; the transforms from the camera are computed once per frame.
//!
//! Image formation: mip-mapped textures filtered to the pixel footprint, a non-repeating large-scale shading
//! variation, Lambertian lamps plus ambient light (view-independent, so a static surface has the same colour
//! from every viewpoint up to vignetting and noise), vignetting, a mild optical blur, then read and shot noise
//! and 8-bit quantisation. Depth is the z of the colour camera's ray hit (registered by construction) with
//! range-dependent Gaussian noise, quantisation to the raw unit, and dropouts at grazing incidence, depth
//! discontinuities, at random, and outside the valid range.
//!
//! Rows are rendered in parallel (scoped threads); each row draws its noise from its own random stream, so
//! frames are identical whatever the thread count or scheduling.

use af_common::config::CameraIntrinsics;
use nalgebra::{Isometry3, Matrix3, Vector3};

use crate::geometry::{self, FACES, LocalHit, Primitive, Shape};
use crate::rng::{self, FastNormal, Purpose};
use crate::scenario::{DepthNoiseConfig, RenderConfig};
use crate::lighting;
use crate::world::World;
use crate::par;

/// A rendered frame.
#[derive(Debug, Clone)]
pub struct Frame {
    pub width: usize,
    pub height: usize,
    /// 8-bit RGB, row-major.
    pub rgb: Vec<u8>,
    /// Raw depth (metres times the depth scale), 0 = no measurement.
    pub depth: Vec<u16>,
    /// 255 where the first surface along the pixel's ray belongs to a moving body (robot or person).
    pub mask: Vec<u8>,
    /// Noise-free depth z in metres, 0 where the ray hit nothing (kept for checks; not written).
    pub depth_clean: Vec<f32>,
}

impl Frame {
    /// Fraction of pixels showing a moving body.
    pub fn dynamic_fraction(&self) -> f64 {
        self.mask.iter().filter(|&&m| m != 0).count() as f64 / self.mask.len().max(1) as f64
    }
}

const TILE: usize = 16;
const ROWS_PER_JOB: usize = 8;

struct FramePrim {
    shape: Shape,
    /// Rotation from the camera into the local frame.
    r_lc: Matrix3<f64>,
    /// Camera centre in the local frame.
    o_l: Vector3<f64>,
    /// Rotation from the local frame into the camera frame.
    r_cl: Matrix3<f64>,
    /// Rotation from the local frame into the world frame (normals for lighting moving bodies).
    r_wl: Matrix3<f64>,
    /// Index into the world's light maps, for static primitives.
    lightmap: Option<usize>,
    materials: [u16; FACES],
    uv_offset: [[f64; 2]; FACES],
    dynamic: bool,
    seed: u64,
    /// Lower bound of the camera z of any point of the primitive.
    zmin: f64,
}

struct FrameData {
    prims: Vec<FramePrim>,
    /// The room (fallback hit), an index into `prims`.
    room: usize,
    /// Per tile: candidate primitives, nearest first.
    tiles: Vec<Vec<u16>>,
    tiles_x: usize,
    tiles_y: usize,
    t_world_cam: Isometry3<f64>,
}

struct Hit {
    prim: usize,
    local: LocalHit,
}

/// Renders views of a world.
pub struct Renderer<'w> {
    world: &'w World,
    cam: CameraIntrinsics,
    depth_scale: f64,
    depth_min: f64,
    depth_max: f64,
    cfg: RenderConfig,
    noise: DepthNoiseConfig,
    cos_grazing_start: f64,
    /// Per pixel: the unit ray direction in the camera frame and the vignetting gain.
    rays: Vec<[f64; 4]>,
}

impl<'w> Renderer<'w> {
    /// A renderer with the device's intrinsics and the scenario's image and depth settings.
    pub fn new(world: &'w World) -> Self {
        let mut r = Self {
            world,
            cam: world.device.camera,
            depth_scale: world.device.depth.scale,
            depth_min: world.device.depth.min,
            depth_max: world.device.depth.max,
            cfg: world.scenario.render.clone(),
            noise: world.scenario.depth_noise.clone(),
            cos_grazing_start: world.scenario.depth_noise.grazing_start_deg.to_radians().cos(),
            rays: Vec::new(),
        };
        r.build_rays();
        r
    }

    /// Tabulates every pixel's ray direction and vignetting gain (they depend only on the intrinsics).
    fn build_rays(&mut self) {
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let corner4 = self.ray(0.0, 0.0).z.powi(4);
        let vig = self.cfg.vignetting;
        self.rays = (0..w * h)
            .map(|i| {
                let d = self.ray((i % w) as f64, (i / w) as f64);
                let c4 = d.z.powi(4);
                [d.x, d.y, d.z, 1.0 - vig * (1.0 - c4) / (1.0 - corner4).max(1e-9)]
            })
            .collect();
    }

    /// The same camera at `1/factor` of the resolution (for quick statistics).
    pub fn downscaled(mut self, factor: u32) -> Self {
        let f = factor.max(1);
        let c = &mut self.cam;
        let s = 1.0 / f as f64;
        c.width /= f;
        c.height /= f;
        c.fx *= s;
        c.fy *= s;
        c.cx = (c.cx + 0.5) * s - 0.5;
        c.cy = (c.cy + 0.5) * s - 0.5;
        self.build_rays();
        self
    }

    /// Overrides the number of rendering threads.
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.cfg.threads = threads.max(1);
        self
    }

    pub fn intrinsics(&self) -> &CameraIntrinsics {
        &self.cam
    }

    /// Frame `index` of robot `robot` at time `t`.
    pub fn render_robot(&self, robot: usize, index: u64, t: f64) -> Frame {
        let t_world_cam = self.world.t_world_cam(robot, t);
        self.render(&t_world_cam, Some(robot), t, ((robot as u64) << 32) | index)
    }

    /// Renders the world at time `t` from `t_world_cam`, leaving out robot `exclude`'s body. `stream` names
    /// the frame's noise streams.
    pub fn render(&self, t_world_cam: &Isometry3<f64>, exclude: Option<usize>, t: f64, stream: u64) -> Frame {
        self.render_stages(t_world_cam, exclude, t, stream, &mut |_| {})
    }

    /// Renders frame `index` of robot `robot` calling `mark(stage)` after each stage (0: binning, 1: ray casting
    /// and shading, 2: optics and sensors), for profiling.
    pub fn render_robot_staged(&self, robot: usize, index: u64, t: f64, mark: &mut dyn FnMut(usize)) -> Frame {
        let t_world_cam = self.world.t_world_cam(robot, t);
        self.render_stages(&t_world_cam, Some(robot), t, ((robot as u64) << 32) | index, mark)
    }

    fn render_stages(&self, t_world_cam: &Isometry3<f64>, exclude: Option<usize>, t: f64, stream: u64, mark: &mut dyn FnMut(usize)) -> Frame {
        let fd = self.prepare(t_world_cam, exclude, t);
        mark(0);
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let jobs: Vec<usize> = (0..h.div_ceil(ROWS_PER_JOB)).collect();

        // Pass 1: geometry and shading.
        let traced = par::map(&jobs, self.cfg.threads, |_, &j| {
            let rows = j * ROWS_PER_JOB..((j + 1) * ROWS_PER_JOB).min(h);
            let n = rows.len() * w;
            let mut colour = Vec::with_capacity(3 * n);
            let mut z = Vec::with_capacity(n);
            let mut cosi = Vec::with_capacity(n);
            let mut mask = Vec::with_capacity(n);
            for y in rows {
                for x in 0..w {
                    let (c, zz, ci, dynamic) = self.pixel(&fd, x, y);
                    colour.extend_from_slice(&c);
                    z.push(zz);
                    cosi.push(ci);
                    mask.push(if dynamic { 255u8 } else { 0 });
                }
            }
            (colour, z, cosi, mask)
        });
        let mut colour = Vec::with_capacity(3 * w * h);
        let mut zc = Vec::with_capacity(w * h);
        let mut cosi = Vec::with_capacity(w * h);
        let mut mask = Vec::with_capacity(w * h);
        for (c, z, ci, m) in traced {
            colour.extend(c);
            zc.extend(z);
            cosi.extend(ci);
            mask.extend(m);
        }

        mark(1);
        // Pass 2: optics and sensors.
        let seed = self.world.seed;
        let blur = blur_weight(self.cfg.blur);
        // Noise sigma per 8-bit level of signal (read noise plus shot noise).
        let sigma: Vec<f32> = (0..=256)
            .map(|v| (self.cfg.read_noise * self.cfg.read_noise + self.cfg.shot_noise * v as f64).sqrt() as f32)
            .collect();
        let sensed = par::map(&jobs, self.cfg.threads, |_, &j| {
            let rows = j * ROWS_PER_JOB..((j + 1) * ROWS_PER_JOB).min(h);
            let mut rgb = Vec::with_capacity(3 * rows.len() * w);
            let mut depth = Vec::with_capacity(rows.len() * w);
            // Separable blur: rows blurred horizontally once, from the row above the band to the row below.
            let (r0, r1) = (rows.start.saturating_sub(1), (rows.end + 1).min(h));
            let mut hb = vec![0f32; (r1 - r0) * 3 * w];
            for yy in r0..r1 {
                let src = &colour[3 * yy * w..3 * (yy + 1) * w];
                let dst = &mut hb[3 * (yy - r0) * w..3 * (yy - r0 + 1) * w];
                for x in 0..w {
                    let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
                    for k in 0..3 {
                        dst[3 * x + k] = blur * (src[3 * xm + k] + src[3 * xp + k]) + (1.0 - 2.0 * blur) * src[3 * x + k];
                    }
                }
            }
            for y in rows {
                let mut rng_i = rng::stream(seed, Purpose::ImageRow, stream, y as u64);
                let mut rng_d = rng::stream(seed, Purpose::DepthRow, stream, y as u64);
                let (mut g_i, mut g_d) = (FastNormal::new(), FastNormal::new());
                let (ym, yp) = (y.saturating_sub(1), (y + 1).min(h - 1));
                let row = |yy: usize| &hb[3 * (yy - r0) * w..3 * (yy - r0 + 1) * w];
                let (above, here, below) = (row(ym), row(y), row(yp));
                for x in 0..w {
                    for k in 0..3 {
                        let i = 3 * x + k;
                        let v = (blur * (above[i] + below[i]) + (1.0 - 2.0 * blur) * here[i]) * 255.0;
                        let s = sigma[(v.clamp(0.0, 255.0) as usize).min(256)];
                        let noisy = v + s * g_i.sample(&mut rng_i);
                        rgb.push((noisy + 0.5).clamp(0.0, 255.0) as u8);
                    }
                    let (xm, xp) = (x.saturating_sub(1), (x + 1).min(w - 1));
                    let i = y * w + x;
                    let neighbours = [zc[ym * w + x], zc[yp * w + x], zc[y * w + xm], zc[y * w + xp]];
                    depth.push(self.sense_depth(zc[i], cosi[i], neighbours, &mut rng_d, &mut g_d));
                }
            }
            (rgb, depth)
        });
        let mut rgb = Vec::with_capacity(3 * w * h);
        let mut depth = Vec::with_capacity(w * h);
        for (c, d) in sensed {
            rgb.extend(c);
            depth.extend(d);
        }
        mark(2);
        Frame { width: w, height: h, rgb, depth, mask, depth_clean: zc }
    }

    /// One depth measurement from the true z, the cosine of the incidence angle and the 4 neighbours' z.
    #[inline(always)]
    fn sense_depth(&self, z: f32, cos_inc: f32, neighbours: [f32; 4], rng: &mut rand_chacha::ChaCha8Rng, g: &mut FastNormal) -> u16 {
        let n = &self.noise;
        // Draw the same number of random values for every pixel so a row's stream stays aligned.
        let (u_grazing, u_edge, u_drop) = (g.uniform16(rng), g.uniform16(rng), g.uniform16(rng));
        let noise = g.sample(rng) as f64;
        let z = z as f64;
        if z <= 0.0 || z < self.depth_min || z > self.depth_max {
            return 0;
        }
        let cos_inc = cos_inc as f64;
        // Only pixels beyond the start angle need the angle itself.
        let p_graze = if cos_inc >= self.cos_grazing_start {
            0.0
        } else {
            let incidence = cos_inc.clamp(0.0, 1.0).acos().to_degrees();
            ((incidence - n.grazing_start_deg) / (n.grazing_end_deg - n.grazing_start_deg)).clamp(0.0, 1.0)
        };
        if u_grazing < p_graze {
            return 0;
        }
        if neighbours.iter().any(|&q| (q as f64 - z).abs() > n.edge_jump * z) && u_edge < n.edge_dropout {
            return 0;
        }
        if u_drop < n.dropout {
            return 0;
        }
        let sigma = (n.sigma_base_mm + n.sigma_quad_mm * (z - n.sigma_ref_m).powi(2)) * 1e-3;
        let raw = (z + sigma * noise) * self.depth_scale + 0.5;
        raw.clamp(1.0, u16::MAX as f64) as u16
    }

    fn prepare(&self, t_world_cam: &Isometry3<f64>, exclude: Option<usize>, t: f64) -> FrameData {
        let dynamic = self.world.dynamic_prims(t, exclude);
        let all: Vec<&Primitive> = self.world.static_prims.iter().chain(dynamic.iter()).collect();
        let n_static = self.world.static_prims.len();
        let t_cam_world = t_world_cam.inverse();
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let tiles_x = w.div_ceil(TILE);
        let tiles_y = h.div_ceil(TILE);
        let mut tiles: Vec<Vec<u16>> = vec![Vec::new(); tiles_x * tiles_y];
        let mut prims = Vec::with_capacity(all.len());
        let mut room = 0;
        for (idx, p) in all.iter().enumerate() {
            let t_local_cam = p.t_world_local.inverse() * t_world_cam;
            let r_lc = *t_local_cam.rotation.to_rotation_matrix().matrix();
            let r_wl = *p.t_world_local.rotation.to_rotation_matrix().matrix();
            let mut zmin = f64::INFINITY;
            let (mut u0, mut v0, mut u1, mut v1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
            let mut behind = false;
            let mut any_front = false;
            for c in p.world_corners() {
                let q = t_cam_world * c;
                zmin = zmin.min(q.z);
                if q.z < 0.02 {
                    behind = true;
                    continue;
                }
                any_front = true;
                let (u, v) = (self.cam.fx * q.x / q.z + self.cam.cx, self.cam.fy * q.y / q.z + self.cam.cy);
                u0 = u0.min(u);
                v0 = v0.min(v);
                u1 = u1.max(u);
                v1 = v1.max(v);
            }
            let is_room = matches!(p.shape, Shape::Room { .. });
            prims.push(FramePrim {
                shape: p.shape,
                r_lc,
                o_l: t_local_cam.translation.vector,
                r_cl: r_lc.transpose(),
                r_wl,
                lightmap: (idx < n_static).then_some(idx),
                materials: p.materials,
                uv_offset: p.uv_offset,
                dynamic: p.owner.is_dynamic(),
                seed: p.seed,
                zmin: zmin.max(0.0),
            });
            if is_room {
                room = idx;
                continue;
            }
            if !any_front {
                continue;
            }
            // A box straddling the camera plane may cover any part of the image.
            let (tx0, ty0, tx1, ty1) = if behind {
                (0, 0, tiles_x - 1, tiles_y - 1)
            } else {
                if u1 < -1.0 || v1 < -1.0 || u0 > w as f64 || v0 > h as f64 {
                    continue;
                }
                let clamp_t = |v: f64, n: usize| ((v.max(0.0) as usize) / TILE).min(n - 1);
                (clamp_t(u0 - 1.0, tiles_x), clamp_t(v0 - 1.0, tiles_y), clamp_t(u1 + 1.0, tiles_x), clamp_t(v1 + 1.0, tiles_y))
            };
            for ty in ty0..=ty1 {
                for tx in tx0..=tx1 {
                    tiles[ty * tiles_x + tx].push(idx as u16);
                }
            }
        }
        for t in tiles.iter_mut() {
            t.sort_by(|a, b| prims[*a as usize].zmin.total_cmp(&prims[*b as usize].zmin));
        }
        FrameData { prims, room, tiles, tiles_x, tiles_y, t_world_cam: *t_world_cam }
    }

    #[inline]
    fn ray(&self, x: f64, y: f64) -> Vector3<f64> {
        Vector3::new((x - self.cam.cx) / self.cam.fx, (y - self.cam.cy) / self.cam.fy, 1.0).normalize()
    }

    #[inline(always)]
    fn trace(&self, fd: &FrameData, d: &Vector3<f64>, x: f64, y: f64) -> Option<Hit> {
        let tx = ((x.max(0.0) as usize) / TILE).min(fd.tiles_x - 1);
        let ty = ((y.max(0.0) as usize) / TILE).min(fd.tiles_y - 1);
        let mut best: Option<Hit> = None;
        let mut best_z = f64::INFINITY;
        for &i in &fd.tiles[ty * fd.tiles_x + tx] {
            let p = &fd.prims[i as usize];
            if p.zmin >= best_z {
                break;
            }
            let dl = p.r_lc * d;
            if let Some(h) = geometry::intersect(&p.shape, &p.o_l, &dl, 1e-4) {
                let z = h.t * d.z;
                if z < best_z {
                    best_z = z;
                    best = Some(Hit { prim: i as usize, local: h });
                }
            }
        }
        if best.is_none() {
            let p = &fd.prims[fd.room];
            let dl = p.r_lc * d;
            best = geometry::intersect(&p.shape, &p.o_l, &dl, 0.0).map(|h| Hit { prim: fd.room, local: h });
        }
        best
    }

    /// Colour (linear 0..1 before the sensor), depth z, incidence cosine and dynamic flag of pixel (x, y).
    fn pixel(&self, fd: &FrameData, x: usize, y: usize) -> ([f32; 3], f32, f32, bool) {
        let (xf, yf) = (x as f64, y as f64);
        let r = self.rays[y * self.cam.width as usize + x];
        let d = Vector3::new(r[0], r[1], r[2]);
        let hit = self.trace(fd, &d, xf, yf);
        let (z, cos_inc, dynamic) = match &hit {
            Some(h) => {
                let p = &fd.prims[h.prim];
                let n_c = p.r_cl * h.local.normal;
                ((h.local.t * d.z) as f32, n_c.dot(&d).abs() as f32, p.dynamic)
            }
            None => (0.0, 0.0, false),
        };
        let vig = r[3] as f32;
        let ss = self.cfg.supersample as usize;
        let colour = if ss <= 1 {
            hit.as_ref().map_or([0.0; 3], |h| self.shade(fd, &d, h))
        } else {
            let mut acc = [0f32; 3];
            for sy in 0..ss {
                for sx in 0..ss {
                    let (px, py) = (xf - 0.5 + (sx as f64 + 0.5) / ss as f64, yf - 0.5 + (sy as f64 + 0.5) / ss as f64);
                    let ds = self.ray(px, py);
                    if let Some(h) = self.trace(fd, &ds, px, py) {
                        let c = self.shade(fd, &ds, &h);
                        for k in 0..3 {
                            acc[k] += c[k];
                        }
                    }
                }
            }
            let n = (ss * ss) as f32;
            [acc[0] / n, acc[1] / n, acc[2] / n]
        };
        ([colour[0] * vig, colour[1] * vig, colour[2] * vig], z, cos_inc, dynamic)
    }

    #[inline(always)]
    fn shade(&self, fd: &FrameData, d: &Vector3<f64>, h: &Hit) -> [f32; 3] {
        let p = &fd.prims[h.prim];
        let n_l = h.local.normal;
        let n_c = p.r_cl * n_l;
        let pc = d * h.local.t;
        let cos_inc = n_c.dot(d).abs().max(0.02);
        let minor = h.local.t * d.z * d.z.sqrt() / self.cam.fx;
        let footprint = (minor / cos_inc).min(2.0 * minor);
        let face = h.local.face;
        let tex = &self.world.textures[p.materials[face] as usize];
        let (u, v) = (h.local.uv[0] + p.uv_offset[face][0], h.local.uv[1] + p.uv_offset[face][1]);
        let albedo = tex.sample(u, v, footprint);
        let g = match p.lightmap.and_then(|i| self.world.lightmaps[i][face].as_ref()) {
            Some(lm) => lm.sample(h.local.uv[0], h.local.uv[1]),
            None => {
                let pw = fd.t_world_cam * nalgebra::Point3::from(pc);
                let nw = p.r_wl * n_l;
                (self.world.lighting.irradiance(&pw, &nw) * lighting::variation(u, v, face, p.seed)) as f32
            }
        };
        [albedo[0] * g, albedo[1] * g, albedo[2] * g]
    }
}

/// Weight of each neighbour in a 3-tap blur approximating a Gaussian of `sigma` pixels.
fn blur_weight(sigma: f64) -> f32 {
    if sigma <= 1e-6 {
        return 0.0;
    }
    let w = (-1.0 / (2.0 * sigma * sigma)).exp();
    (w / (1.0 + 2.0 * w)).min(1.0 / 3.0) as f32
}
