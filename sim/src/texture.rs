//! Surface textures: procedural patterns baked into mip-mapped images, and images loaded from files.
//!
//! Patterns are multi-scale so that ORB finds corners at every pyramid level and every viewing distance:
//! value-noise fBm over several octaves, checkers, tiles and bricks with jittered colours and grout, wood
//! planks, and posters of random shapes and text-like lines. Everything is baked once into a tileable
//! power-of-two image and its mip chain; the renderer picks a level from the pixel's footprint on the surface
//! (trilinear filtering), so distant and grazing surfaces are filtered instead of aliasing into noise.

use std::path::Path;

use rand::Rng;

use crate::rng::{self, Purpose};
use crate::scenario::{MaterialConfig, Pattern};
use crate::{SimError, floor_i64};

/// One level of a mip chain, RGB stored as 8-bit with a padding byte for aligned fetches, in 4 x 4 blocks
/// of 64 bytes (one cache line) so that a bilinear lookup mostly touches a single line. Levels smaller than
/// a block fill one block, so that every level has the same addressing.
#[derive(Debug, Clone)]
struct Level {
    size: usize,
    /// 1/256 texels per metre along u and v (the bilinear lookup's fixed-point unit).
    scale: [f64; 2],
    data: Vec<[u8; 4]>,
}

/// A mip-mapped, wrapping texture mapped onto surfaces in metres.
#[derive(Debug, Clone)]
pub struct Texture {
    levels: Vec<Level>,
    /// The coarsest level's index, as the largest level of detail.
    max_lod: f64,
    /// Texels of level 0 per metre along the denser direction.
    inv_texel: f64,
    /// Whether u, v repeat (patterns) or clamp to the edge (posters and images on a single face).
    wrap: bool,
}

impl Level {
    fn new(size: usize, inv_texel: [f64; 2], texels: &[[f32; 3]]) -> Self {
        let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
        let mut data = vec![[0u8; 4]; (size * size).max(16)];
        for y in 0..size {
            for x in 0..size {
                let c = texels[y * size + x];
                data[Self::index(size, x, y)] = [q(c[0]), q(c[1]), q(c[2]), 0];
            }
        }
        Self { size, scale: [inv_texel[0] * 256.0, inv_texel[1] * 256.0], data }
    }

    #[inline]
    fn index(size: usize, x: usize, y: usize) -> usize {
        Self::column(x) + Self::row(size, y)
    }

    /// The two separable parts of `index`: a bilinear lookup needs two columns and two rows, not four
    /// full indices.
    #[inline]
    fn column(x: usize) -> usize {
        ((x >> 2) << 4) + (x & 3)
    }

    #[inline]
    fn row(size: usize, y: usize) -> usize {
        (((y >> 2) * (size >> 2)) << 4) + ((y & 3) << 2)
    }
}

impl Texture {
    /// Builds a texture from level-0 texels (`size` x `size`, `size` a power of two) covering `extent`
    /// metres along u and v.
    pub fn from_texels(size: usize, texels: Vec<[f32; 3]>, extent: [f64; 2], wrap: bool) -> Self {
        assert!(size.is_power_of_two() && texels.len() == size * size);
        let inv = |n: usize| [n as f64 / extent[0], n as f64 / extent[1]];
        let mut levels = vec![Level::new(size, inv(size), &texels)];
        // Box-filtered chain computed from float data so rounding does not accumulate down the levels.
        let mut cur = texels;
        let mut n = size;
        while n > 1 {
            let m = n / 2;
            let mut next = vec![[0f32; 3]; m * m];
            for y in 0..m {
                for x in 0..m {
                    let mut acc = [0f32; 3];
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let c = cur[(2 * y + dy) * n + 2 * x + dx];
                        for k in 0..3 {
                            acc[k] += 0.25 * c[k];
                        }
                    }
                    next[y * m + x] = acc;
                }
            }
            levels.push(Level::new(m, inv(m), &next));
            cur = next;
            n = m;
        }
        Self { max_lod: (levels.len() - 1) as f64, levels, inv_texel: size as f64 / extent[0].min(extent[1]), wrap }
    }

    /// Colour in [0, 1] at (u, v) metres for a pixel whose footprint on the surface is `footprint` metres.
    #[inline]
    pub fn sample(&self, u: f64, v: f64, footprint: f64) -> [f32; 3] {
        let (level, blend) = self.level_of(footprint);
        self.sample_level(u, v, level, blend)
    }

    /// The mip level for a footprint of `footprint` metres, and the weight of the next coarser level.
    #[inline]
    pub fn level_of(&self, footprint: f64) -> (usize, f32) {
        let lod = rough_log2((footprint * self.inv_texel).max(1e-9)).max(0.0).min(self.max_lod);
        // Blend two levels only in the middle 40 % between them ("brilinear" filtering): nearly the look of
        // trilinear filtering, with one bilinear lookup for most pixels.
        // Through i64: lod is clamped to the levels, and the signed conversion is a single instruction.
        let l0 = lod as i64 as usize;
        (l0, (((lod - l0 as f64) - 0.3) * 2.5).clamp(0.0, 1.0) as f32)
    }

    /// Colour at (u, v) metres from mip level `l0` blended with weight `f` with the next coarser level, as
    /// `level_of` chose them. Renderers compute the levels of many pixels first, so that this lookup does not
    /// wait for the level's long chain of arithmetic.
    #[inline]
    pub fn sample_level(&self, u: f64, v: f64, l0: usize, f: f32) -> [f32; 3] {
        let c = if f <= 0.0 || l0 + 1 >= self.levels.len() {
            self.bilinear(l0, u, v)
        } else if f >= 1.0 {
            self.bilinear(l0 + 1, u, v)
        } else {
            let (a, b) = (self.bilinear(l0, u, v), self.bilinear(l0 + 1, u, v));
            std::array::from_fn(|k| a[k] + (b[k] - a[k]) * f)
        };
        [c[0], c[1], c[2]]
    }

    /// RGB and the (zero) padding byte, so that the arithmetic runs on whole SIMD registers.
    #[inline]
    fn bilinear(&self, level: usize, u: f64, v: f64) -> [f32; 4] {
        let lv = &self.levels[level];
        let n = lv.size;
        // Texel coordinates relative to texel centres in 1/256 texel: the texel and the 8-bit fixed-point weight
        // come from one floor each. Scaling by 256 is exact, so this is (u * texels per metre - 0.5) * 256.
        let x = floor_i64(u * lv.scale[0] - 128.0);
        let y = floor_i64(v * lv.scale[1] - 128.0);
        let (xi, yi, fx, fy) = (x >> 8, y >> 8, (x & 255) as u32, (y & 255) as u32);
        let (x0, x1, y0, y1) = if self.wrap {
            let m = n as i64 - 1;
            ((xi & m) as usize, ((xi + 1) & m) as usize, (yi & m) as usize, ((yi + 1) & m) as usize)
        } else {
            let c = |i: i64| i.clamp(0, n as i64 - 1) as usize;
            (c(xi), c(xi + 1), c(yi), c(yi + 1))
        };
        let (c0, c1, r0, r1) = (Level::column(x0), Level::column(x1), Level::row(n, y0), Level::row(n, y1));
        let (t00, t10, t01, t11) = (lv.data[c0 + r0], lv.data[c1 + r0], lv.data[c0 + r1], lv.data[c1 + r1]);
        // Rows first, then columns, in f32 over all four bytes so the blend is one SIMD sequence: every
        // product and sum is an integer below 2^24, so this is exact, the same as summing the four texels
        // times their 16-bit weights in integers.
        let (wx1, wy1) = (fx as f32, fy as f32);
        let (wx0, wy0) = (256.0 - wx1, 256.0 - wy1);
        std::array::from_fn(|k| {
            let top = t00[k] as f32 * wx0 + t10[k] as f32 * wx1;
            let bottom = t01[k] as f32 * wx0 + t11[k] as f32 * wx1;
            (top * wy0 + bottom * wy1) * (1.0 / (255.0 * 65536.0))
        })
    }

    /// Mean colour of the whole texture (its coarsest level).
    pub fn mean(&self) -> [f32; 3] {
        let c = self.levels[self.levels.len() - 1].data[0];
        [c[0] as f32 / 255.0, c[1] as f32 / 255.0, c[2] as f32 / 255.0]
    }
}

/// log2 accurate to about 0.09, enough to choose and blend mip levels: the exponent plus the mantissa's
/// linear interpolation between powers of two.
#[inline]
fn rough_log2(x: f64) -> f64 {
    let bits = x.to_bits();
    let e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    e as f64 + (m - 1.0)
}

/// Hash of integer lattice coordinates to [0, 1).
#[inline]
pub fn lattice(ix: i64, iy: i64, seed: u64) -> f64 {
    let h = rng::mix(seed ^ rng::mix((ix as u64).wrapping_mul(0x1656_67B1_9E37_79F9) ^ (iy as u64)));
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

#[inline]
fn fade(t: f64) -> f64 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

/// Smooth noise in about [0, 1] over the plane from a 64 x 64 lattice table (period 64 cells, small enough to
/// stay in the L1 cache), for the renderer's large-scale shading variation; `seed` shifts the lattice so
/// surfaces differ.
#[inline]
pub fn table_noise(x: f64, y: f64, seed: u64) -> f32 {
    const N: usize = 64;
    static TABLE: std::sync::OnceLock<Vec<f32>> = std::sync::OnceLock::new();
    let t = TABLE.get_or_init(|| (0..N * N).map(|i| lattice((i % N) as i64, (i / N) as i64, 0x7AB1E) as f32).collect());
    let (ox, oy) = ((seed & 0x3f) as f64, ((seed >> 6) & 0x3f) as f64);
    let (x, y) = (x + ox, y + oy);
    let (ix, iy) = (floor_i64(x), floor_i64(y));
    let (fx, fy) = (fade(x - ix as f64) as f32, fade(y - iy as f64) as f32);
    let (x0, y0) = ((ix & (N as i64 - 1)) as usize, (iy & (N as i64 - 1)) as usize);
    let (x1, y1) = ((x0 + 1) & (N - 1), (y0 + 1) & (N - 1));
    let top = t[y0 * N + x0] + (t[y0 * N + x1] - t[y0 * N + x0]) * fx;
    let bot = t[y1 * N + x0] + (t[y1 * N + x1] - t[y1 * N + x0]) * fx;
    top + (bot - top) * fy
}

/// Tileable fBm over `tile` metres from feature size `coarse` down to `fine` metres, in about [0, 1]: value
/// noise octaves whose lattice values are tabulated once, so evaluating it costs a few lookups per octave.
struct Fbm {
    octaves: Vec<Octave>,
    norm: f64,
}

struct Octave {
    px: usize,
    py: usize,
    /// Lattice cells per metre along x and y.
    fx: f64,
    fy: f64,
    amp: f64,
    table: Vec<f32>,
}

impl Fbm {
    fn new(tile: f64, coarse: f64, fine: f64, seed: u64) -> Self {
        Self::stretched(tile, coarse, fine, seed, 1.0)
    }

    /// Features `stretch` times longer along x than along y (wood grain); still tileable.
    fn stretched(tile: f64, coarse: f64, fine: f64, seed: u64, stretch: f64) -> Self {
        let mut octaves = Vec::new();
        let (mut scale, mut amp, mut norm) = (coarse, 1.0, 0.0);
        let mut k = 0u64;
        while scale >= fine * 0.999 && k < 12 {
            let py = (tile / scale).round().max(1.0) as usize;
            let px = ((py as f64 / stretch).round() as usize).max(1);
            let oseed = seed.wrapping_add(k * 7919);
            let table = (0..px * py).map(|i| lattice((i % px) as i64, (i / px) as i64, oseed) as f32).collect();
            octaves.push(Octave { px, py, fx: px as f64 / tile, fy: py as f64 / tile, amp, table });
            norm += amp;
            amp *= 0.6;
            scale *= 0.5;
            k += 1;
        }
        Self { octaves, norm }
    }

    #[inline]
    fn eval(&self, x: f64, y: f64) -> f64 {
        if self.octaves.is_empty() {
            return 0.5;
        }
        let mut acc = 0.0;
        for o in &self.octaves {
            let (gx, gy) = (x * o.fx, y * o.fy);
            let (ix, iy) = (floor_i64(gx), floor_i64(gy));
            let (tx, ty) = (fade(gx - ix as f64), fade(gy - iy as f64));
            let (x0, y0) = (ix.rem_euclid(o.px as i64) as usize, iy.rem_euclid(o.py as i64) as usize);
            let (x1, y1) = ((x0 + 1) % o.px, (y0 + 1) % o.py);
            let at = |xx: usize, yy: usize| o.table[yy * o.px + xx] as f64;
            let top = at(x0, y0) + (at(x1, y0) - at(x0, y0)) * tx;
            let bot = at(x0, y1) + (at(x1, y1) - at(x0, y1)) * tx;
            acc += o.amp * (top + (bot - top) * ty);
        }
        acc / self.norm
    }
}

fn lerp3(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

fn scale3(a: [f64; 3], s: f64) -> [f64; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

/// Bakes a material into a texture. `extent` is the face size for single-face materials (posters, images);
/// repeating patterns use the material's `tile`. `variant` distinguishes bakes of one material (posters).
pub fn bake(
    m: &MaterialConfig,
    size: usize,
    seed: u64,
    variant: u64,
    extent: Option<[f64; 2]>,
    base_dir: &Path,
) -> Result<Texture, SimError> {
    let mseed = rng::mix(seed ^ rng::mix(variant.wrapping_add(0xA5A5)));
    match m.pattern {
        Pattern::Image => {
            let path = m.image.as_ref().map(|p| base_dir.join(p)).unwrap_or_default();
            let file = pick_image(&path, mseed)?;
            let img = image::open(&file)
                .map_err(|e| SimError::Image { path: file.clone(), message: e.to_string() })?
                .to_rgb8();
            let resized =
                image::imageops::resize(&img, size as u32, size as u32, image::imageops::FilterType::Triangle);
            // Image rows go top-down; v grows upwards on walls, so row 0 is the top of the face.
            let texels: Vec<[f32; 3]> = (0..size * size)
                .map(|i| {
                    let (x, y) = (i % size, size - 1 - i / size);
                    let p = resized.get_pixel(x as u32, y as u32);
                    [p[0] as f32 / 255.0, p[1] as f32 / 255.0, p[2] as f32 / 255.0]
                })
                .collect();
            let e = extent.unwrap_or([m.tile, m.tile]);
            Ok(Texture::from_texels(size, texels, e, false))
        }
        Pattern::Poster => {
            let e = extent.unwrap_or([m.tile, m.tile]);
            Ok(Texture::from_texels(size, poster(m, size, e, mseed), e, false))
        }
        _ => {
            let tile = m.tile;
            let texel = tile / size as f64;
            let mut out = vec![[0f32; 3]; size * size];
            let mut rng_layout = rng::stream(seed, Purpose::Texture, variant, 0);
            let layout_seed = rng_layout.next_u64();
            let noise = PatternNoise::new(m, tile, texel, layout_seed, mseed);
            for y in 0..size {
                for x in 0..size {
                    let (u, v) = ((x as f64 + 0.5) * texel, (y as f64 + 0.5) * texel);
                    let c = pattern_color(m, u, v, tile, layout_seed, &noise);
                    // Fine multiplicative grain at scales the main pattern does not cover.
                    let d = 1.0 + m.detail * 1.6 * (noise.grain.eval(u, v) - 0.5);
                    out[y * size + x] = [(c[0] * d) as f32, (c[1] * d) as f32, (c[2] * d) as f32];
                }
            }
            Ok(Texture::from_texels(size, out, [tile, tile], true))
        }
    }
}

/// Picks an image: the file itself, or one of the folder's PNG/JPEG files chosen by `seed`.
fn pick_image(path: &Path, seed: u64) -> Result<std::path::PathBuf, SimError> {
    if path.is_dir() {
        let mut files: Vec<_> = std::fs::read_dir(path)
            .map_err(|source| SimError::Io { path: path.to_path_buf(), source })?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .and_then(|e| e.to_str())
                    .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"))
            })
            .collect();
        files.sort();
        if files.is_empty() {
            return Err(SimError::Image { path: path.to_path_buf(), message: "no PNG or JPEG files in folder".into() });
        }
        Ok(files[(seed % files.len() as u64) as usize].clone())
    } else {
        Ok(path.to_path_buf())
    }
}

fn palette(m: &MaterialConfig, i: usize) -> [f64; 3] {
    m.colors[i % m.colors.len()]
}

/// The noise fields a pattern needs, tabulated once per bake.
struct PatternNoise {
    main: Fbm,
    blotch: Fbm,
    grain: Fbm,
    wood: Fbm,
}

impl PatternNoise {
    fn new(m: &MaterialConfig, tile: f64, texel: f64, seed: u64, mseed: u64) -> Self {
        let s = m.scale;
        let empty = || Fbm { octaves: Vec::new(), norm: 1.0 };
        Self {
            main: if m.pattern == Pattern::Noise { Fbm::new(tile, s, 2.0 * texel, seed) } else { empty() },
            blotch: if m.pattern == Pattern::Noise && m.colors.len() > 2 {
                Fbm::new(tile, s * 0.5, s * 0.125, seed ^ 0x77)
            } else {
                empty()
            },
            grain: Fbm::new(tile, (s * 0.25).max(4.0 * texel), 2.0 * texel, mseed ^ 0x5151),
            wood: if m.pattern == Pattern::Planks {
                Fbm::stretched(tile, (tile / (tile / s).round().max(1.0)) * 0.5, 2.0 * texel, seed ^ 11, 8.0)
            } else {
                empty()
            },
        }
    }
}

fn pattern_color(m: &MaterialConfig, u: f64, v: f64, tile: f64, seed: u64, noise: &PatternNoise) -> [f64; 3] {
    let s = m.scale;
    match m.pattern {
        Pattern::Solid => palette(m, 0),
        Pattern::Noise => {
            let n = noise.main.eval(u, v);
            let t = ((n - 0.5) * 2.2 + 0.5).clamp(0.0, 1.0);
            let mut c = lerp3(palette(m, 0), palette(m, 1), t);
            if m.colors.len() > 2 {
                // Sparse blotches of the third colour give blob corners at the coarse scale.
                let b = noise.blotch.eval(u, v);
                if b > 0.62 {
                    c = lerp3(c, palette(m, 2), ((b - 0.62) * 8.0).min(1.0));
                }
            }
            c
        }
        Pattern::Checker => {
            let period = (tile / s).round().max(2.0) as i64 & !1;
            let cell = tile / period as f64;
            let (ix, iy) = (floor_i64(u / cell), floor_i64(v / cell));
            let base = palette(m, ((ix + iy).rem_euclid(2)) as usize);
            scale3(base, 0.85 + 0.3 * lattice(ix.rem_euclid(period), iy.rem_euclid(period), seed))
        }
        Pattern::Tiles => {
            let period = (tile / s).round().max(1.0) as i64;
            let cell = tile / period as f64;
            let (fx, fy) = (u / cell, v / cell);
            let (ix, iy) = (floor_i64(fx), floor_i64(fy));
            let (gx, gy) = (fx - ix as f64, fy - iy as f64);
            let grout = 0.035;
            if gx < grout || gy < grout || m.colors.len() < 2 {
                return palette(m, m.colors.len() - 1);
            }
            let h = lattice(ix.rem_euclid(period), iy.rem_euclid(period), seed);
            let k = (h * (m.colors.len() - 1) as f64) as usize;
            scale3(palette(m, k), 0.85 + 0.3 * lattice(iy, ix, seed ^ 3))
        }
        Pattern::Bricks => {
            let len = tile / (tile / s).round().max(1.0);
            let rows = (tile / (s / 3.0)).round().max(2.0) as i64 & !1;
            let h = tile / rows as f64;
            let row = floor_i64(v / h);
            let shift = if row.rem_euclid(2) == 1 { 0.5 * len } else { 0.0 };
            let uu = (u + shift).rem_euclid(tile);
            let col = floor_i64(uu / len);
            let (gx, gy) = (uu / len - col as f64, v / h - row as f64);
            let mortar = 0.04;
            if gx < mortar * h / len * 2.0 || gy < mortar * 2.0 || m.colors.len() < 2 {
                return palette(m, m.colors.len() - 1);
            }
            let r = lattice(col, row.rem_euclid(rows), seed);
            let k = (r * (m.colors.len() - 1) as f64) as usize;
            scale3(palette(m, k), 0.8 + 0.4 * lattice(row, col, seed ^ 9))
        }
        Pattern::Planks => {
            let n = (tile / s).round().max(1.0) as i64;
            let w = tile / n as f64;
            let plank = floor_i64(v / w);
            // Each plank row has seams at its own random offsets, planks 1/4 to 1/2 of the tile long.
            let off = lattice(plank.rem_euclid(n), 0, seed) * tile;
            let seg_len = tile / (2.0 + (lattice(plank.rem_euclid(n), 1, seed) * 3.0).floor());
            let uu = (u + off).rem_euclid(tile);
            let seg = floor_i64(uu / seg_len);
            let gv = v / w - plank as f64;
            if gv < 0.02 || (uu / seg_len - seg as f64) < 0.004 {
                return scale3(palette(m, 0), 0.45);
            }
            let k = (lattice(seg, plank.rem_euclid(n), seed ^ 5) * m.colors.len() as f64) as usize;
            // Grain: noise stretched along the plank, banded.
            let g = noise.wood.eval(u + plank as f64 * 1.7, v);
            let band = 0.5 + 0.5 * (g * 40.0).sin();
            scale3(palette(m, k), 0.8 + 0.25 * band)
        }
        Pattern::Poster | Pattern::Image => unreachable!("single-face materials are baked separately"),
    }
}

/// A poster: random rectangles, discs, triangles, stripe blocks and lines of "text" on the background
/// colour, rasterised with 4x4 supersampling. Shapes are placed in metres within the `extent` face.
fn poster(m: &MaterialConfig, size: usize, extent: [f64; 2], seed: u64) -> Vec<[f32; 3]> {
    enum Shape {
        Rect { x0: f64, y0: f64, x1: f64, y1: f64 },
        Disc { cx: f64, cy: f64, r: f64 },
        Tri { p: [[f64; 2]; 3] },
        Stripes { x0: f64, y0: f64, x1: f64, y1: f64, period: f64 },
    }
    let mut r = rng::stream(seed, Purpose::Texture, 0x9057, 0);
    let (w, h) = (extent[0], extent[1]);
    let mut shapes: Vec<(Shape, [f64; 3])> = Vec::new();
    let pick = |r: &mut rand_chacha::ChaCha8Rng| {
        let k = 1 + (r.next_u32() as usize) % (m.colors.len().max(2) - 1);
        let c = palette(m, k);
        scale3(c, rng::uniform_in(r, 0.7, 1.15))
    };
    let big = w.min(h);
    for _ in 0..28 {
        let kind = r.next_u32() % 4;
        let c = pick(&mut r);
        let cx = rng::uniform(&mut r) * w;
        let cy = rng::uniform(&mut r) * h;
        let sz = big * rng::uniform_in(&mut r, 0.04, 0.3);
        let s = match kind {
            0 => Shape::Rect {
                x0: cx - sz,
                y0: cy - sz * rng::uniform_in(&mut r, 0.3, 1.0),
                x1: cx + sz,
                y1: cy + sz * 0.5,
            },
            1 => Shape::Disc { cx, cy, r: sz * 0.6 },
            2 => {
                let mut p = [[0.0; 2]; 3];
                for q in p.iter_mut() {
                    *q = [cx + rng::uniform_in(&mut r, -sz, sz), cy + rng::uniform_in(&mut r, -sz, sz)];
                }
                Shape::Tri { p }
            }
            _ => Shape::Stripes {
                x0: cx - sz,
                y0: cy - sz,
                x1: cx + sz,
                y1: cy + sz,
                period: sz * rng::uniform_in(&mut r, 0.15, 0.4),
            },
        };
        shapes.push((s, c));
    }
    // Text-like lines: rows of short dark words, the strongest source of small-scale corners.
    let dark = scale3(palette(m, m.colors.len().max(2) - 1), 0.25);
    let line_h = big * 0.025;
    let mut y = h * 0.06;
    while y < h * 0.35 {
        let mut x = w * 0.06;
        while x < w * 0.9 {
            let len = line_h * rng::uniform_in(&mut r, 1.0, 5.0);
            shapes.push((Shape::Rect { x0: x, y0: y, x1: (x + len).min(w * 0.94), y1: y + line_h }, dark));
            x += len + line_h * 0.8;
        }
        y += line_h * 2.2;
    }
    let inside = |s: &Shape, x: f64, y: f64| -> bool {
        match *s {
            Shape::Rect { x0, y0, x1, y1 } => x >= x0 && x <= x1 && y >= y0 && y <= y1,
            Shape::Disc { cx, cy, r } => (x - cx).powi(2) + (y - cy).powi(2) <= r * r,
            Shape::Tri { p } => {
                let e = |a: [f64; 2], b: [f64; 2]| (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]);
                let (d0, d1, d2) = (e(p[0], p[1]), e(p[1], p[2]), e(p[2], p[0]));
                (d0 >= 0.0 && d1 >= 0.0 && d2 >= 0.0) || (d0 <= 0.0 && d1 <= 0.0 && d2 <= 0.0)
            }
            Shape::Stripes { x0, y0, x1, y1, period } => {
                x >= x0 && x <= x1 && y >= y0 && y <= y1 && ((x + y) / period).rem_euclid(2.0) < 1.0
            }
        }
    };
    let bbox = |s: &Shape| -> [f64; 4] {
        match *s {
            Shape::Rect { x0, y0, x1, y1 } | Shape::Stripes { x0, y0, x1, y1, .. } => [x0, y0, x1, y1],
            Shape::Disc { cx, cy, r } => [cx - r, cy - r, cx + r, cy + r],
            Shape::Tri { p } => [
                p.iter().map(|q| q[0]).fold(f64::MAX, f64::min),
                p.iter().map(|q| q[1]).fold(f64::MAX, f64::min),
                p.iter().map(|q| q[0]).fold(f64::MIN, f64::max),
                p.iter().map(|q| q[1]).fold(f64::MIN, f64::max),
            ],
        }
    };
    let (tw, th) = (w / size as f64, h / size as f64);
    let ss = 4;
    // Fraction of texel (ix, iy) inside a region, from 4x4 sub-samples.
    let coverage = |ix: usize, iy: usize, inside: &dyn Fn(f64, f64) -> bool| -> f64 {
        let mut k = 0;
        for sy in 0..ss {
            for sx in 0..ss {
                let x = (ix as f64 + (sx as f64 + 0.5) / ss as f64) * tw;
                let y = (iy as f64 + (sy as f64 + 0.5) / ss as f64) * th;
                k += usize::from(inside(x, y));
            }
        }
        k as f64 / (ss * ss) as f64
    };
    let bg = palette(m, 0);
    let border = big * 0.02;
    let in_border = |x: f64, y: f64| x < border || y < border || x > w - border || y > h - border;
    let mut acc: Vec<[f64; 3]> = Vec::with_capacity(size * size);
    for iy in 0..size {
        for ix in 0..size {
            let c = coverage(ix, iy, &in_border);
            acc.push(lerp3(bg, dark, c));
        }
    }
    // Painter's algorithm with coverage blending, each shape visiting only the texels of its bounding box.
    for (sh, col) in &shapes {
        let b = bbox(sh);
        let (x0, y0) = ((b[0] / tw).max(0.0) as usize, (b[1] / th).max(0.0) as usize);
        let (x1, y1) = (((b[2] / tw).max(0.0) as usize + 1).min(size), ((b[3] / th).max(0.0) as usize + 1).min(size));
        for iy in y0..y1 {
            for ix in x0..x1 {
                let c = coverage(ix, iy, &|x, y| inside(sh, x, y));
                if c > 0.0 {
                    acc[iy * size + ix] = lerp3(acc[iy * size + ix], *col, c);
                }
            }
        }
    }
    acc.into_iter().map(|c| [c[0] as f32, c[1] as f32, c[2] as f32]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn material(pattern: Pattern) -> MaterialConfig {
        MaterialConfig {
            pattern,
            colors: vec![[0.8, 0.7, 0.6], [0.2, 0.25, 0.3], [0.9, 0.2, 0.1]],
            scale: 0.3,
            detail: 0.3,
            tile: 2.0,
            image: None,
        }
    }

    #[test]
    fn mip_levels_preserve_the_mean_and_far_lookups_are_smooth() {
        let m = material(Pattern::Checker);
        let t = bake(&m, 256, 1, 0, None, Path::new(".")).unwrap();
        let mean = t.mean();
        // A footprint larger than the whole tile returns (nearly) the mean, wherever it is sampled.
        for k in 0..20 {
            let c = t.sample(k as f64 * 0.37, k as f64 * 0.11, 10.0);
            for ch in 0..3 {
                assert!((c[ch] - mean[ch]).abs() < 0.01, "{c:?} vs {mean:?}");
            }
        }
        // At texel footprint the checker is sharp: both colours appear.
        let a = t.sample(0.1, 0.1, 0.001);
        let b = t.sample(0.1 + 2.0 / 6.0 * 1.0, 0.1, 0.001);
        assert!((a[0] - b[0]).abs() > 0.2, "{a:?} {b:?}");
    }

    #[test]
    fn patterns_tile_seamlessly() {
        // Neighbouring texels across the wrap seam differ no more than neighbours inside the texture do.
        for p in [Pattern::Noise, Pattern::Tiles, Pattern::Bricks, Pattern::Planks, Pattern::Checker] {
            let m = material(p);
            let n = 256;
            let t = bake(&m, n, 3, 0, None, Path::new(".")).unwrap();
            let texel = 2.0 / n as f64;
            let at = |i: usize, j: usize| t.sample((i as f64 + 0.5) * texel, (j as f64 + 0.5) * texel, 1e-6);
            let diff = |a: [f32; 3], b: [f32; 3]| (0..3).map(|k| (a[k] - b[k]).abs()).sum::<f32>();
            // Sums over a whole column (row) across the seam and, for comparison, the largest such sum between
            // neighbouring interior columns (rows): grid patterns have a boundary at the seam by construction.
            let col =
                |a: usize, b: usize| (0..n).map(|j| diff(at(a, j), at(b, j)) + diff(at(j, a), at(j, b))).sum::<f32>();
            let seam = col(n - 1, 0);
            let inner = (1..n).map(|i| col(i - 1, i)).fold(0.0f32, f32::max);
            assert!(seam <= 1.2 * inner, "{p:?}: seam {seam} vs interior {inner}");
        }
    }

    #[test]
    fn image_materials_map_the_picture_onto_the_face() {
        // A 2x2 picture: red, green on top; blue, white below. On a face, v grows upwards.
        let dir = std::env::temp_dir().join(format!("af-sim-img-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut img = image::RgbImage::new(2, 2);
        img.put_pixel(0, 0, image::Rgb([255, 0, 0]));
        img.put_pixel(1, 0, image::Rgb([0, 255, 0]));
        img.put_pixel(0, 1, image::Rgb([0, 0, 255]));
        img.put_pixel(1, 1, image::Rgb([255, 255, 255]));
        img.save(dir.join("p.png")).unwrap();
        let mut m = material(Pattern::Image);
        // The file itself, or a folder to pick a picture from.
        for path in ["p.png", "."] {
            m.image = Some(path.into());
            let t = bake(&m, 64, 1, 0, Some([2.0, 1.0]), &dir).unwrap();
            let at = |u: f64, v: f64| t.sample(u, v, 1e-4);
            let (tl, tr, bl, br) = (at(0.3, 0.8), at(1.7, 0.8), at(0.3, 0.2), at(1.7, 0.2));
            assert!(tl[0] > 0.9 && tl[1] < 0.1, "top left {tl:?}");
            assert!(tr[1] > 0.9 && tr[0] < 0.1, "top right {tr:?}");
            assert!(bl[2] > 0.9 && bl[0] < 0.1, "bottom left {bl:?}");
            assert!(br.iter().all(|&c| c > 0.9), "bottom right {br:?}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
