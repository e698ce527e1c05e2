//! CPU ray caster for colour, registered depth and dynamic-object masks.
//!
//! Per frame, every primitive's bounding box is projected into the image and binned into 8x8-pixel tiles
//! (leaving out the tiles whose rays all pass its bounding sphere), sorted by nearest depth, so a ray tests
//! only the few primitives that can cover its tile and stops as soon as the next candidate starts behind the
//! nearest hit. The room is the fallback hit; where all rays of a tile leave the room through one wall, that
//! wall is the only one intersected. Rays are intersected analytically in each primitive's frame; the
//! transforms from the camera are computed once per frame. Pixels are traced in spans of a row, then shaded:
//! first the depth, the mask and the texture levels and light of the span, then its texture lookups, so that
//! the fetches of neighbouring pixels overlap instead of each waiting for its own arithmetic.
//!
//! Image formation: mip-mapped textures filtered to the pixel footprint, a non-repeating large-scale shading
//! variation, Lambertian lamps plus ambient light (view-independent, so a static surface has the same colour
//! from every viewpoint up to vignetting and noise), vignetting, a mild optical blur, then read and shot noise
//! and 8-bit quantisation. Depth is the z of the colour camera's ray hit (registered by construction) with
//! range-dependent Gaussian noise, quantisation to the raw unit, and dropouts at grazing incidence, depth
//! discontinuities, at random, and outside the valid range.
//!
//! Bands of rows are rendered in parallel (scoped threads) into the frame's buffers; each row draws its noise
//! from its own random streams, so frames are identical whatever the thread count or scheduling.

use af_common::config::CameraIntrinsics;
use nalgebra::{Isometry3, Matrix3, Vector3};
use rand::Rng;

use crate::geometry::{self, FACES, LocalHit, Primitive, Shape};
use crate::lighting::{self, LightMap};
use crate::par;
use crate::rng::{self, FastNormal, Purpose};
use crate::scenario::{DepthNoiseConfig, RenderConfig};
use crate::texture::Texture;
use crate::world::World;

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

const TILE: usize = 8;
/// No single room face for a tile.
const NO_FACE: u8 = u8::MAX;
const ROWS_PER_JOB: usize = 8;
/// Pixels traced before they are shaded: the hits of a span stay in the L1 cache.
const SPAN: usize = 64;

struct FramePrim<'w> {
    shape: Shape,
    /// Rotation from the camera into the local frame.
    r_lc: Matrix3<f64>,
    /// Camera centre in the local frame.
    o_l: Vector3<f64>,
    /// Rotation from the local frame into the camera frame.
    r_cl: Matrix3<f64>,
    /// Rotation from the local frame into the world frame (normals for lighting moving bodies).
    r_wl: Matrix3<f64>,
    /// Per face: the texture, and the baked light for static primitives.
    textures: [&'w Texture; FACES],
    lightmaps: [Option<&'w LightMap>; FACES],
    uv_offset: [[f64; 2]; FACES],
    dynamic: bool,
    seed: u64,
    /// Lower bound of the camera z of any point of the primitive.
    zmin: f64,
    /// Centre of the primitive's bounding sphere in the camera frame, and its squared radius enlarged well
    /// beyond rounding errors: rays that miss it are rejected before being turned into the local frame.
    centre: Vector3<f64>,
    reach2: f64,
}

struct FrameData<'w> {
    prims: Vec<FramePrim<'w>>,
    /// The room (fallback hit), an index into `prims`.
    room: usize,
    /// Candidate primitives of tile `i`, nearest first: `candidates[tile_start[i]..tile_start[i + 1]]`.
    tile_start: Vec<u32>,
    candidates: Vec<u16>,
    /// Per tile: the face through which every ray of the tile leaves the room, where that is certain (else
    /// `NO_FACE`), so that those rays need one division instead of three.
    room_face: Vec<u8>,
    tiles_x: usize,
    tiles_y: usize,
    t_world_cam: Isometry3<f64>,
}

/// A hit's texture lookup (texture, coordinates, mip level and blend) and light: computed for a whole span
/// before any texture is read, so that the fetches do not wait on that arithmetic.
struct Lookup<'w> {
    texture: &'w Texture,
    uv: [f64; 2],
    level: usize,
    blend: f32,
    light: f32,
}

impl Lookup<'_> {
    #[inline(always)]
    fn colour(&self) -> [f32; 3] {
        let albedo = self.texture.sample_level(self.uv[0], self.uv[1], self.level, self.blend);
        [albedo[0] * self.light, albedo[1] * self.light, albedo[2] * self.light]
    }
}

struct Hit {
    prim: usize,
    local: LocalHit,
    /// The ray in the primitive's frame.
    dl: Vector3<f64>,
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

    fn render_stages(
        &self,
        t_world_cam: &Isometry3<f64>,
        exclude: Option<usize>,
        t: f64,
        stream: u64,
        mark: &mut dyn FnMut(usize),
    ) -> Frame {
        let fd = self.prepare(t_world_cam, exclude, t);
        mark(0);
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);

        // Pass 1: geometry and shading, written in place band by band. A span of hits is traced, then shaded:
        // shading iterations are independent of each other, so neighbouring pixels' texture fetches overlap.
        let band = ROWS_PER_JOB * w;
        let mut colour = vec![0f32; 3 * w * h];
        let mut zc = vec![0f32; w * h];
        let mut cosi = vec![0f32; w * h];
        let mut mask = vec![0u8; w * h];
        let mut bands: Vec<_> = colour
            .chunks_mut(3 * band)
            .zip(zc.chunks_mut(band))
            .zip(cosi.chunks_mut(band).zip(mask.chunks_mut(band)))
            .collect();
        par::for_each_mut(&mut bands, self.cfg.threads, |j, ((colour, z), (cosi, mask))| {
            let supersampled = self.cfg.supersample > 1;
            let (mut hits, mut lookups) = (Vec::with_capacity(SPAN), Vec::with_capacity(SPAN));
            for (row, y) in (j * ROWS_PER_JOB..((j + 1) * ROWS_PER_JOB).min(h)).enumerate() {
                for x0 in (0..w).step_by(SPAN) {
                    let rays = &self.rays[y * w + x0..y * w + (x0 + SPAN).min(w)];
                    hits.clear();
                    let trace = |(i, r): (usize, &[f64; 4])| {
                        self.trace(&fd, &Vector3::new(r[0], r[1], r[2]), Self::tile(&fd, x0 + i, y))
                    };
                    hits.extend(rays.iter().enumerate().map(trace));
                    let i0 = row * w + x0;
                    // Depth, incidence and mask, and what shading will look up.
                    lookups.clear();
                    for (i, (hit, r)) in hits.iter().zip(rays).enumerate() {
                        let d = Vector3::new(r[0], r[1], r[2]);
                        let (zz, cos_inc, dynamic) = match hit {
                            Some(h) => {
                                let p = &fd.prims[h.prim];
                                ((h.local.t * d.z) as f32, Self::incidence(p, h, &d), p.dynamic)
                            }
                            None => (0.0, 0.0, false),
                        };
                        z[i0 + i] = zz;
                        cosi[i0 + i] = cos_inc as f32;
                        mask[i0 + i] = if dynamic { 255 } else { 0 };
                        lookups.push(hit.as_ref().filter(|_| !supersampled).map(|h| self.lookup(&fd, &d, h, cos_inc)));
                    }
                    // Colours.
                    for (i, (lookup, r)) in lookups.iter().zip(rays).enumerate() {
                        let c = if supersampled {
                            self.supersampled(&fd, x0 + i, y)
                        } else {
                            lookup.as_ref().map_or([0.0; 3], Lookup::colour)
                        };
                        let vig = r[3] as f32;
                        colour[3 * (i0 + i)..3 * (i0 + i) + 3].copy_from_slice(&[c[0] * vig, c[1] * vig, c[2] * vig]);
                    }
                }
            }
        });

        mark(1);
        // Pass 2: optics and sensors.
        let seed = self.world.seed;
        let blur = blur_weight(self.cfg.blur);
        let centre = 1.0 - 2.0 * blur;
        // Noise sigma per 8-bit level of signal (read noise plus shot noise).
        let sigma: [f32; 256] = std::array::from_fn(|v| {
            (self.cfg.read_noise * self.cfg.read_noise + self.cfg.shot_noise * v as f64).sqrt() as f32
        });
        let normals = FastNormal::new();
        let mut rgb = vec![0u8; 3 * w * h];
        let mut depth = vec![0u16; w * h];
        let mut bands: Vec<_> = rgb.chunks_mut(3 * band).zip(depth.chunks_mut(band)).collect();
        par::for_each_mut(&mut bands, self.cfg.threads, |j, (rgb, depth)| {
            let rows = j * ROWS_PER_JOB..((j + 1) * ROWS_PER_JOB).min(h);
            // Separable blur: rows blurred horizontally once, from the row above the band to the row below.
            let (r0, r1) = (rows.start.saturating_sub(1), (rows.end + 1).min(h));
            let mut hb = vec![0f32; (r1 - r0) * 3 * w];
            for (src, dst) in colour[3 * r0 * w..3 * r1 * w].chunks_exact(3 * w).zip(hb.chunks_exact_mut(3 * w)) {
                blur_row(src, dst, blur, centre);
            }
            let mut level = vec![0f32; 3 * w];
            // Random bytes of a row: the image takes 16 bits per value, the depth 64 bits per pixel.
            let mut bytes = vec![0u8; 8 * w.max((3 * w).div_ceil(4))];
            for (row_out, y) in rows.clone().enumerate() {
                let (ym, yp) = (y.saturating_sub(1), (y + 1).min(h - 1));
                let row = |yy: usize| &hb[3 * (yy - r0) * w..3 * (yy - r0 + 1) * w];
                let (above, here, below) = (row(ym), row(y), row(yp));
                for (((o, a), c), b) in level.iter_mut().zip(above).zip(here).zip(below) {
                    *o = (blur * (a + b) + centre * c) * 255.0;
                }
                // Each row's noise comes from its own streams, filled at once: 16 bits per colour value.
                let image_bytes = &mut bytes[..2 * 3 * w];
                rng::stream(seed, Purpose::ImageRow, stream, y as u64).fill_bytes(image_bytes);
                sense_image_row(
                    &level,
                    image_bytes,
                    &sigma,
                    &normals,
                    &mut rgb[3 * row_out * w..3 * (row_out + 1) * w],
                );
                // Depth: 64 bits per pixel (grazing, edge and dropout uniforms, then the noise).
                let depth_bytes = &mut bytes[..8 * w];
                rng::stream(seed, Purpose::DepthRow, stream, y as u64).fill_bytes(depth_bytes);
                let z_rows = [&zc[ym * w..(ym + 1) * w], &zc[y * w..(y + 1) * w], &zc[yp * w..(yp + 1) * w]];
                let out = &mut depth[row_out * w..(row_out + 1) * w];
                self.sense_depth_row(z_rows, &cosi[y * w..(y + 1) * w], depth_bytes, &normals, out);
            }
        });
        mark(2);
        Frame { width: w, height: h, rgb, depth, mask, depth_clean: zc }
    }

    /// Depth measurements of a row from its true z and those of the rows above and below (`z_rows`: above,
    /// here, below), the incidence cosines and 8 random bytes per pixel.
    fn sense_depth_row(&self, z_rows: [&[f32]; 3], cosi: &[f32], bytes: &[u8], g: &FastNormal, out: &mut [u16]) {
        let w = out.len();
        // Slices of the row's length, so that indices below `w` need no bounds checks.
        let [above, here, below] = z_rows.map(|r| &r[..w]);
        let (cosi, bytes) = (&cosi[..w], &bytes[..8 * w]);
        let n = &self.noise;
        for x in 0..w {
            let b = &bytes[8 * x..8 * x + 8];
            let bits = u64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]);
            // Every pixel takes the same 64 bits whatever happens, so a row's stream stays aligned.
            let uniform = |k: u32| FastNormal::uniform_of((bits >> (16 * k)) as u16);
            let (u_grazing, u_edge, u_drop) = (uniform(0), uniform(1), uniform(2));
            let z = here[x] as f64;
            let cos_inc = cosi[x] as f64;
            // Only pixels beyond the start angle need the angle itself.
            let p_graze = if cos_inc >= self.cos_grazing_start {
                0.0
            } else {
                let incidence = cos_inc.clamp(0.0, 1.0).acos().to_degrees();
                ((incidence - n.grazing_start_deg) / (n.grazing_end_deg - n.grazing_start_deg)).clamp(0.0, 1.0)
            };
            let neighbours = [above[x], below[x], here[x.saturating_sub(1)], here[(x + 1).min(w - 1)]];
            let jump = neighbours.iter().fold(false, |any, &q| any | ((q as f64 - z).abs() > n.edge_jump * z));
            // No measurement: outside the range, at grazing incidence, at a discontinuity (by chance), at random.
            // Evaluated without short-circuits: the coin flips are unpredictable branches.
            let none = !(z > 0.0 && z >= self.depth_min && z <= self.depth_max)
                | (u_grazing < p_graze)
                | (jump & (u_edge < n.edge_dropout))
                | (u_drop < n.dropout);
            let noise = g.normal_of((bits >> 48) as u16) as f64;
            let sigma = (n.sigma_base_mm + n.sigma_quad_mm * (z - n.sigma_ref_m).powi(2)) * 1e-3;
            let raw = (z + sigma * noise) * self.depth_scale + 0.5;
            out[x] = if none { 0 } else { raw.clamp(1.0, u16::MAX as f64) as u16 };
        }
    }

    fn prepare(&self, t_world_cam: &Isometry3<f64>, exclude: Option<usize>, t: f64) -> FrameData<'w> {
        let dynamic = self.world.dynamic_prims(t, exclude);
        let all: Vec<&Primitive> = self.world.static_prims.iter().chain(dynamic.iter()).collect();
        let t_cam_world = t_world_cam.inverse();
        let (w, h) = (self.cam.width as usize, self.cam.height as usize);
        let tiles_x = w.div_ceil(TILE);
        let tiles_y = h.div_ceil(TILE);
        // Tile ranges of the primitives' projected bounding boxes.
        let mut covers: Vec<(u16, [usize; 4])> = Vec::with_capacity(all.len());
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
            let b = p.shape.bound();
            let r2 = if is_room { f64::INFINITY } else { b[0] * b[0] + b[1] * b[1] + b[2] * b[2] };
            prims.push(FramePrim {
                centre: -(r_lc.transpose() * t_local_cam.translation.vector),
                reach2: r2 * (1.0 + 1e-6) + 1e-9,
                shape: p.shape,
                r_lc,
                o_l: t_local_cam.translation.vector,
                r_cl: r_lc.transpose(),
                r_wl,
                textures: p.materials.map(|m| &self.world.textures[m as usize]),
                lightmaps: std::array::from_fn(|face| {
                    self.world.lightmaps.get(idx).and_then(|maps| maps[face].as_ref())
                }),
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
                (
                    clamp_t(u0 - 1.0, tiles_x),
                    clamp_t(v0 - 1.0, tiles_y),
                    clamp_t(u1 + 1.0, tiles_x),
                    clamp_t(v1 + 1.0, tiles_y),
                )
            };
            covers.push((idx as u16, [tx0, ty0, tx1, ty1]));
        }
        // (tile, primitive) pairs, primitives in index order, leaving out the tiles whose rays all miss the
        // primitive's bounding sphere (which then lies wholly beyond one of the four planes bounding the
        // tile's rays); then one array of candidate lists (counts, offsets, entries), each list sorted
        // (stably) by nearest depth.
        let (planes_x, planes_y) = self.tile_planes();
        let mut pairs: Vec<(u32, u16)> = Vec::new();
        for &(idx, [tx0, ty0, tx1, ty1]) in &covers {
            let p = &prims[idx as usize];
            let r = p.reach2.sqrt();
            let sx: Vec<f64> = planes_x[tx0..=tx1 + 1].iter().map(|n| n.dot(&p.centre)).collect();
            let sy: Vec<f64> = planes_y[ty0..=ty1 + 1].iter().map(|n| n.dot(&p.centre)).collect();
            for ty in ty0..=ty1 {
                for tx in tx0..=tx1 {
                    let (i, j) = (tx - tx0, ty - ty0);
                    if sx[i] >= -r && sx[i + 1] <= r && sy[j] >= -r && sy[j + 1] <= r {
                        pairs.push(((ty * tiles_x + tx) as u32, idx));
                    }
                }
            }
        }
        let mut tile_start = vec![0u32; tiles_x * tiles_y + 1];
        for &(t, _) in &pairs {
            tile_start[t as usize + 1] += 1;
        }
        for i in 1..tile_start.len() {
            tile_start[i] += tile_start[i - 1];
        }
        let mut fill: Vec<u32> = tile_start[..tiles_x * tiles_y].to_vec();
        let mut candidates = vec![0u16; pairs.len()];
        for &(t, idx) in &pairs {
            let f = &mut fill[t as usize];
            candidates[*f as usize] = idx;
            *f += 1;
        }
        for t in 0..tiles_x * tiles_y {
            candidates[tile_start[t] as usize..tile_start[t + 1] as usize]
                .sort_by(|a, b| prims[*a as usize].zmin.total_cmp(&prims[*b as usize].zmin));
        }
        let room_face = self.room_faces(&prims[room], tiles_x, tiles_y);
        FrameData { prims, room, tile_start, candidates, room_face, tiles_x, tiles_y, t_world_cam: *t_world_cam }
    }

    /// Image positions of the tile boundaries along an axis of `n` pixels: the rays assigned to tile t lie
    /// between boundaries t and t + 1 (pixel centres, and the sub-pixel rays of supersampling, which belong to
    /// the tile of their floored position).
    fn tile_lines(n: usize) -> Vec<f64> {
        let tiles = n.div_ceil(TILE);
        (0..=tiles)
            .map(|t| {
                if t == 0 {
                    -0.5
                } else if t == tiles {
                    n as f64 - 0.5
                } else {
                    (t * TILE) as f64
                }
            })
            .collect()
    }

    /// Unit normals of the planes through the camera centre at the tile boundaries (`tile_lines`) across x,
    /// then across y, pointing towards growing image coordinates.
    fn tile_planes(&self) -> (Vec<Vector3<f64>>, Vec<Vector3<f64>>) {
        let c = &self.cam;
        // Image x >= g where fx * q.x + (cx - g) * q.z >= 0.
        let across_x =
            Self::tile_lines(c.width as usize).iter().map(|g| Vector3::new(c.fx, 0.0, c.cx - g).normalize()).collect();
        let across_y =
            Self::tile_lines(c.height as usize).iter().map(|g| Vector3::new(0.0, c.fy, c.cy - g).normalize()).collect();
        (across_x, across_y)
    }

    /// Per tile, the room face that the rays through the four corners of the tile leave through, where they
    /// agree with a margin far beyond rounding errors. The rays of a tile lie in the convex cone of its corner
    /// rays, and the rays leaving through one face of a box from inside it form a convex cone, so then every
    /// ray of the tile leaves through that face.
    fn room_faces(&self, room: &FramePrim, tiles_x: usize, tiles_y: usize) -> Vec<u8> {
        let Shape::Room { size } = room.shape else { return vec![NO_FACE; tiles_x * tiles_y] };
        // The cone argument needs the camera inside the room.
        if (0..3).any(|k| !(room.o_l[k] > 0.0 && room.o_l[k] < size[k])) {
            return vec![NO_FACE; tiles_x * tiles_y];
        }
        let exit = |x: f64, y: f64| -> u8 {
            let dl = room.r_lc * self.ray(x, y);
            let face = |k: usize| 2 * k + usize::from(dl[k] > 0.0);
            // Distance to the wall each axis leads to, as `geometry::distance` has it.
            let t: [f64; 3] = std::array::from_fn(|k| {
                if dl[k].abs() >= 1e-12 { geometry::room_exit(size, &room.o_l, &dl, face(k)) } else { f64::INFINITY }
            });
            let Some(k) = (0..3).min_by(|&a, &b| t[a].total_cmp(&t[b])) else { return NO_FACE };
            let clear = t[k].is_finite() && t[k] > 0.0 && (0..3).all(|j| j == k || t[k] < t[j] * (1.0 - 1e-9));
            if clear { face(k) as u8 } else { NO_FACE }
        };
        let (xs, ys) = (Self::tile_lines(self.cam.width as usize), Self::tile_lines(self.cam.height as usize));
        let corners: Vec<u8> =
            ys.iter().flat_map(|&y| xs.iter().map(move |&x| (x, y))).map(|(x, y)| exit(x, y)).collect();
        let at = |i: usize, j: usize| corners[j * xs.len() + i];
        let mut out = Vec::with_capacity(tiles_x * tiles_y);
        for ty in 0..tiles_y {
            for tx in 0..tiles_x {
                let f = at(tx, ty);
                let same = f != NO_FACE && [at(tx + 1, ty), at(tx, ty + 1), at(tx + 1, ty + 1)].iter().all(|&g| g == f);
                out.push(if same { f } else { NO_FACE });
            }
        }
        out
    }

    #[inline]
    fn ray(&self, x: f64, y: f64) -> Vector3<f64> {
        Vector3::new((x - self.cam.cx) / self.cam.fx, (y - self.cam.cy) / self.cam.fy, 1.0).normalize()
    }

    /// The tile of image point (x, y), clamped to the image.
    #[inline]
    fn tile(fd: &FrameData, x: usize, y: usize) -> usize {
        (y / TILE).min(fd.tiles_y - 1) * fd.tiles_x + (x / TILE).min(fd.tiles_x - 1)
    }

    #[inline(always)]
    fn trace(&self, fd: &FrameData, d: &Vector3<f64>, tile: usize) -> Option<Hit> {
        // The nearest candidate so far: primitive, distance, face and the ray in its frame.
        let mut best: Option<(usize, f64, usize, Vector3<f64>)> = None;
        let mut best_z = f64::INFINITY;
        for &i in &fd.candidates[fd.tile_start[tile] as usize..fd.tile_start[tile + 1] as usize] {
            let p = &fd.prims[i as usize];
            if p.zmin >= best_z {
                break;
            }
            // The line misses the (enlarged) bounding sphere, or the ray starts outside it and leads away.
            let (b, c) = (-p.centre.dot(d), p.centre.norm_squared() - p.reach2);
            if (c > 0.0 && b > 0.0) || b * b < c {
                continue;
            }
            let dl = p.r_lc * d;
            if let Some((t, face)) = geometry::distance(&p.shape, &p.o_l, &dl, 1e-4) {
                let z = t * d.z;
                if z < best_z {
                    best_z = z;
                    best = Some((i as usize, t, face, dl));
                }
            }
        }
        let (prim, t, face, dl) = match best {
            Some(b) => b,
            None => {
                let p = &fd.prims[fd.room];
                let dl = p.r_lc * d;
                let (t, face) = match (p.shape, fd.room_face[tile]) {
                    (Shape::Room { size }, f) if f != NO_FACE => {
                        (geometry::room_exit(size, &p.o_l, &dl, f as usize), f as usize)
                    }
                    _ => geometry::distance(&p.shape, &p.o_l, &dl, 0.0)?,
                };
                (fd.room, t, face, dl)
            }
        };
        let p = &fd.prims[prim];
        Some(Hit { prim, local: geometry::surface(&p.shape, &p.o_l, &dl, t, face), dl })
    }

    /// |cos| of the angle between the ray and the surface normal at a hit.
    #[inline(always)]
    fn incidence(p: &FramePrim, h: &Hit, d: &Vector3<f64>) -> f64 {
        match p.shape {
            // For a local normal along axis k, the camera-frame dot product is row k of the camera-to-local
            // rotation times the ray: the ray's k-th local component, already computed with the same products
            // and sums in the same order.
            Shape::Box { .. } | Shape::Room { .. } => h.dl[h.local.face / 2].abs(),
            _ => (p.r_cl * h.local.normal).dot(d).abs(),
        }
    }

    /// The mean colour of `supersample`^2 rays spread over pixel (x, y); out of line, so that the one-ray path
    /// keeps its registers.
    #[inline(never)]
    fn supersampled(&self, fd: &FrameData, x: usize, y: usize) -> [f32; 3] {
        let ss = self.cfg.supersample as usize;
        let (xf, yf) = (x as f64, y as f64);
        let mut acc = [0f32; 3];
        for sy in 0..ss {
            for sx in 0..ss {
                let (px, py) = (xf - 0.5 + (sx as f64 + 0.5) / ss as f64, yf - 0.5 + (sy as f64 + 0.5) / ss as f64);
                let ds = self.ray(px, py);
                // Sub-pixel positions left of or above the image belong to its first tiles.
                let tile = Self::tile(fd, px.max(0.0) as usize, py.max(0.0) as usize);
                if let Some(h) = self.trace(fd, &ds, tile) {
                    let c = self.lookup(fd, &ds, &h, Self::incidence(&fd.prims[h.prim], &h, &ds)).colour();
                    for k in 0..3 {
                        acc[k] += c[k];
                    }
                }
            }
        }
        let n = (ss * ss) as f32;
        [acc[0] / n, acc[1] / n, acc[2] / n]
    }

    /// The texture lookup and the light of a hit seen along `d`, `cos` the incidence cosine.
    #[inline(always)]
    fn lookup(&self, fd: &FrameData<'w>, d: &Vector3<f64>, h: &Hit, cos: f64) -> Lookup<'w> {
        let p = &fd.prims[h.prim];
        let n_l = h.local.normal;
        let pc = d * h.local.t;
        let cos_inc = cos.max(0.02);
        let minor = h.local.t * d.z * d.z.sqrt() / self.cam.fx;
        let footprint = (minor / cos_inc).min(2.0 * minor);
        let face = h.local.face;
        let (u, v) = (h.local.uv[0] + p.uv_offset[face][0], h.local.uv[1] + p.uv_offset[face][1]);
        let texture = p.textures[face];
        let (level, blend) = texture.level_of(footprint);
        let light = match p.lightmaps[face] {
            Some(lm) => lm.sample(h.local.uv[0], h.local.uv[1]),
            None => {
                let pw = fd.t_world_cam * nalgebra::Point3::from(pc);
                let nw = p.r_wl * n_l;
                (self.world.lighting.irradiance(&pw, &nw) * lighting::variation(u, v, face, p.seed)) as f32
            }
        };
        Lookup { texture, uv: [u, v], level, blend, light }
    }
}

/// 8-bit sensor values of a row from its blurred signal levels (0-255 scale) with read and shot noise, two
/// random bytes per value; `sigma` is the noise per signal level.
fn sense_image_row(level: &[f32], bytes: &[u8], sigma: &[f32; 256], g: &FastNormal, out: &mut [u8]) {
    for ((o, v), b) in out.iter_mut().zip(level).zip(bytes.chunks_exact(2)) {
        let s = sigma[v.clamp(0.0, 255.0) as i32 as usize & 255];
        let noisy = v + s * g.normal_of(u16::from_le_bytes([b[0], b[1]]));
        *o = (noisy + 0.5).clamp(0.0, 255.0) as u8;
    }
}

/// Blurs one row of RGB values horizontally with the 3-tap kernel (blur, centre, blur), edges clamped.
fn blur_row(src: &[f32], dst: &mut [f32], blur: f32, centre: f32) {
    let n = src.len();
    if n < 6 {
        // A single pixel is its own neighbour on both sides.
        for (o, s) in dst.iter_mut().zip(src) {
            *o = blur * (s + s) + centre * s;
        }
        return;
    }
    for k in 0..3 {
        dst[k] = blur * (src[k] + src[3 + k]) + centre * src[k];
        dst[n - 3 + k] = blur * (src[n - 6 + k] + src[n - 3 + k]) + centre * src[n - 3 + k];
    }
    // Slices offset by one pixel, so the interior loop has no index arithmetic and vectorises.
    for (((o, a), c), b) in dst[3..n - 3].iter_mut().zip(&src[..n - 6]).zip(&src[3..n - 3]).zip(&src[6..]) {
        *o = blur * (a + b) + centre * c;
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

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::LoadedScenario;

    /// The nearest hit along `d` over every primitive, the room only where nothing else is hit: what binned
    /// tracing must find.
    fn nearest(fd: &FrameData, d: &Vector3<f64>) -> Option<(usize, u64, usize)> {
        let mut best: Option<(usize, f64, usize)> = None;
        for (i, p) in fd.prims.iter().enumerate().filter(|&(i, _)| i != fd.room) {
            if let Some((t, face)) = geometry::distance(&p.shape, &p.o_l, &(p.r_lc * d), 1e-4) {
                if best.is_none_or(|(_, tb, _)| t * d.z < tb * d.z) {
                    best = Some((i, t, face));
                }
            }
        }
        let room = &fd.prims[fd.room];
        best.or_else(|| {
            geometry::distance(&room.shape, &room.o_l, &(room.r_lc * d), 0.0).map(|(t, face)| (fd.room, t, face))
        })
        .map(|(i, t, face)| (i, t.to_bits(), face))
    }

    #[test]
    fn binned_tracing_finds_the_nearest_hit_of_all_primitives() {
        let loaded = LoadedScenario::load(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")).unwrap();
        let world = World::build(&loaded, 5).unwrap();
        let r = Renderer::new(&world);
        let (w, h) = (r.cam.width as usize, r.cam.height as usize);
        let mut shared_faces = 0;
        for (robot, t) in [(0, 0.3), (1, 1.0), (0, 1.8)] {
            let fd = r.prepare(&world.t_world_cam(robot, t), Some(robot), t);
            shared_faces += fd.room_face.iter().filter(|&&f| f != NO_FACE).count();
            assert!(!fd.candidates.is_empty(), "robot {robot} at {t} s sees no furniture");
            for y in 0..h {
                for x in 0..w {
                    // The pixel's ray, and on every third pixel also rays near the corners of its footprint, as
                    // supersampling casts them (in the tile of their floored position).
                    let corners: &[(f64, f64)] = if (x + y) % 3 == 0 {
                        &[(-0.49, -0.49), (0.49, 0.49), (-0.49, 0.49), (0.49, -0.49)]
                    } else {
                        &[]
                    };
                    for &(dx, dy) in [(0.0, 0.0)].iter().chain(corners) {
                        let (px, py) = (x as f64 + dx, y as f64 + dy);
                        let d = r.ray(px, py);
                        let tile = Renderer::tile(&fd, px.max(0.0) as usize, py.max(0.0) as usize);
                        let binned =
                            r.trace(&fd, &d, tile).map(|hit| (hit.prim, hit.local.t.to_bits(), hit.local.face));
                        assert_eq!(binned, nearest(&fd, &d), "robot {robot} at {t} s, ray through ({px}, {py})");
                    }
                }
            }
        }
        // The shortcut for rays that only meet the room was taken.
        assert!(shared_faces > 100, "{shared_faces} tiles with a single room face");
    }
}
