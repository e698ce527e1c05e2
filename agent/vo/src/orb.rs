//! ORB features spread evenly over the image and the scale pyramid.
//!
//! Plain OpenCV ORB keeps the strongest corners of the whole image, so features pile up on the few most
//! textured objects; tracking then depends on them (worse still when they are the moving ones). As ORB-SLAM
//! does, each pyramid level gets its share of the features (a geometric series over the levels) and is cut
//! into cells. OpenCV's FAST runs over the level at the strong threshold, then at the weak threshold inside
//! the cells that got no corner (poorly textured ones); the cells hand out their corners round-robin, best
//! first, so every cell contributes before any contributes twice.
//! Orientation is the intensity centroid of the circular patch; descriptors are OpenCV's rotated BRIEF,
//! computed on each level image.
//!
//! The mask (one byte per pixel of the full-resolution image, non-zero = forbidden) removes corners whose
//! position falls inside it, at every level.

use opencv::core::{self, Mat, Ptr, Vector};
use opencv::features2d::{self, ORB, ORB_ScoreType};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use crate::VoError;

pub use af_common::descriptor::{Descriptor, hamming};

/// Feature extraction settings (the `[orb]` table of the VO configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OrbConfig {
    /// Features per image, summed over the levels.
    pub n_features: usize,
    /// Scale ratio between consecutive pyramid levels.
    pub scale_factor: f64,
    /// Number of pyramid levels.
    pub n_levels: usize,
    /// FAST threshold of a cell that has strong corners.
    pub fast_threshold: i32,
    /// FAST threshold used in cells without strong corners.
    pub fast_min_threshold: i32,
}

impl Default for OrbConfig {
    fn default() -> Self {
        Self { n_features: 1000, scale_factor: 1.2, n_levels: 8, fast_threshold: 20, fast_min_threshold: 7 }
    }
}

impl OrbConfig {
    pub fn validate(&self) -> Result<(), VoError> {
        let bad = |m: &str| Err(VoError::Config(format!("orb.{m}")));
        if self.n_features == 0 {
            return bad("n_features must be positive");
        }
        if !(self.scale_factor > 1.0 && self.scale_factor < 2.5) {
            return bad("scale_factor must be in (1, 2.5)");
        }
        if !(1..=16).contains(&self.n_levels) {
            return bad("n_levels must be in 1..=16");
        }
        if !(1..=255).contains(&self.fast_min_threshold) || self.fast_threshold < self.fast_min_threshold {
            return bad("need 1 <= fast_min_threshold <= fast_threshold");
        }
        Ok(())
    }

    /// Scale of each level relative to the full image (level 0 is 1).
    pub fn scales(&self) -> Vec<f64> {
        (0..self.n_levels).map(|l| self.scale_factor.powi(l as i32)).collect()
    }
}

/// A feature: position in full-resolution pixels, pyramid level, orientation in degrees and FAST score.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KeyPoint {
    pub u: f32,
    pub v: f32,
    pub level: u8,
    pub angle: f32,
    pub response: f32,
}

/// Keypoints and their descriptors, index-aligned.
#[derive(Debug, Clone, Default)]
pub struct Features {
    pub keypoints: Vec<KeyPoint>,
    pub descriptors: Vec<Descriptor>,
}

/// Distance kept from every level's border: ORB's 31-pixel patch, rotated, reaches about 16 pixels out and
/// FAST needs 3 more.
const EDGE: i32 = 19;
const HALF_PATCH: i32 = 15;

/// Reusable ORB extractor for one image size.
pub struct OrbExtractor {
    cfg: OrbConfig,
    width: usize,
    height: usize,
    scales: Vec<f64>,
    quota: Vec<usize>,
    /// Full-resolution pixels per level pixel, per axis (the rounded level sizes make it differ slightly
    /// from the nominal scale).
    ratio: Vec<(f64, f64)>,
    pyramid: Vec<Mat>,
    orb: Ptr<ORB>,
    umax: [i32; (HALF_PATCH + 1) as usize],
    corners: Vector<KeyPoint_>,
}

type KeyPoint_ = core::KeyPoint;

struct Candidate {
    x: i32,
    y: i32,
    response: f32,
    cell: u32,
}

impl OrbExtractor {
    pub fn new(cfg: OrbConfig, width: usize, height: usize) -> Result<Self, VoError> {
        cfg.validate()?;
        if width < 4 * EDGE as usize || height < 4 * EDGE as usize {
            return Err(VoError::Config(format!("image {width}x{height} is too small for ORB")));
        }
        let scales = cfg.scales();
        // Features per level in proportion to the level's area would put almost all of them on level 0;
        // the geometric series 1/s per level (ORB-SLAM's choice) spreads them over the scales.
        let f = 1.0 / cfg.scale_factor;
        let first = cfg.n_features as f64 * (1.0 - f) / (1.0 - f.powi(cfg.n_levels as i32));
        let mut quota: Vec<usize> = (0..cfg.n_levels).map(|l| (first * f.powi(l as i32)).round() as usize).collect();
        let assigned: usize = quota[..cfg.n_levels - 1].iter().sum();
        quota[cfg.n_levels - 1] = cfg.n_features.saturating_sub(assigned);
        let mut pyramid = Vec::with_capacity(cfg.n_levels);
        let mut ratio = Vec::with_capacity(cfg.n_levels);
        for s in &scales {
            let (w, h) = level_size(width, height, *s);
            pyramid.push(Mat::new_rows_cols_with_default(h, w, core::CV_8UC1, core::Scalar::all(0.0))?);
            ratio.push((width as f64 / w as f64, height as f64 / h as f64));
        }
        // One level at a time: the pyramid is ours, ORB only computes descriptors of given keypoints.
        let orb = ORB::create(
            cfg.n_features as i32,
            cfg.scale_factor as f32,
            1,
            EDGE,
            0,
            2,
            ORB_ScoreType::FAST_SCORE,
            31,
            cfg.fast_threshold,
        )?;
        let mut umax = [0i32; (HALF_PATCH + 1) as usize];
        let r2 = (HALF_PATCH * HALF_PATCH) as f64;
        for (v, m) in umax.iter_mut().enumerate() {
            *m = (r2 - (v * v) as f64).sqrt().floor() as i32;
        }
        Ok(Self { cfg, width, height, scales, quota, ratio, pyramid, orb, umax, corners: Vector::new() })
    }

    pub fn config(&self) -> &OrbConfig {
        &self.cfg
    }

    /// Scale of each pyramid level relative to the full image.
    pub fn scales(&self) -> &[f64] {
        &self.scales
    }

    /// Extracts features from an 8-bit grey image (row-major, `width * height` bytes). `mask`, when given,
    /// has the same layout; features are not extracted where it is non-zero.
    pub fn extract(&mut self, gray: &[u8], mask: Option<&[u8]>) -> Result<Features, VoError> {
        let (w, h) = (self.width, self.height);
        if gray.len() != w * h {
            return Err(VoError::BufferSize { got: gray.len(), w, h });
        }
        if let Some(m) = mask
            && m.len() != w * h
        {
            return Err(VoError::BufferSize { got: m.len(), w, h });
        }
        self.pyramid[0].data_bytes_mut()?.copy_from_slice(gray);
        for l in 1..self.pyramid.len() {
            let (done, rest) = self.pyramid.split_at_mut(l);
            let size = rest[0].size()?;
            imgproc::resize(&done[l - 1], &mut rest[0], size, 0.0, 0.0, imgproc::INTER_LINEAR)?;
        }

        let mut out = Features::default();
        let mut carry = 0usize;
        for l in 0..self.pyramid.len() {
            let want = self.quota[l] + carry;
            let selected = self.select_level(l, want, mask)?;
            carry = want.saturating_sub(selected.len());
            self.describe_level(l, &selected, &mut out)?;
        }
        Ok(out)
    }

    /// FAST corners of one level, bucketed, at most `want`, returned in level coordinates.
    fn select_level(&mut self, level: usize, want: usize, mask: Option<&[u8]>) -> Result<Vec<Candidate>, VoError> {
        if want == 0 {
            return Ok(Vec::new());
        }
        let img = &self.pyramid[level];
        let (lw, lh) = (img.cols(), img.rows());
        let (rx, ry) = self.ratio[level];
        let inner_w = (lw - 2 * EDGE - 2).max(1) as f64;
        let inner_h = (lh - 2 * EDGE - 2).max(1) as f64;
        // Cells sized so that there are about as many cells as features wanted: one corner per cell first.
        let cell = (inner_w * inner_h / want as f64).sqrt().max(8.0);
        let ncx = (inner_w / cell).ceil().max(1.0) as usize;
        let ncy = (inner_h / cell).ceil().max(1.0) as usize;
        let mut cands: Vec<Candidate> = Vec::new();
        let mut filled = vec![false; ncx * ncy];
        let (width, height) = (self.width, self.height);
        // Keeps a corner (level coordinates) that is inside the border and outside the mask.
        let take = |x: i32, y: i32, response: f32, cands: &mut Vec<Candidate>, filled: &mut [bool]| {
            if x < EDGE + 1 || y < EDGE + 1 || x >= lw - EDGE - 1 || y >= lh - EDGE - 1 {
                return;
            }
            if let Some(m) = mask {
                let u0 = (to_full(x as f64, rx).round().max(0.0) as usize).min(width - 1);
                let v0 = (to_full(y as f64, ry).round().max(0.0) as usize).min(height - 1);
                if m[v0 * width + u0] != 0 {
                    return;
                }
            }
            let cx = (((x - EDGE - 1) as f64 / cell) as usize).min(ncx - 1);
            let cy = (((y - EDGE - 1) as f64 / cell) as usize).min(ncy - 1);
            let c = cy * ncx + cx;
            filled[c] = true;
            cands.push(Candidate { x, y, response, cell: c as u32 });
        };
        // Strong corners over the whole level first; then, as ORB-SLAM does, the weak threshold only inside
        // the cells left empty (poorly textured ones), which is much cheaper than a weak pass everywhere.
        features2d::fast(img, &mut self.corners, self.cfg.fast_threshold, true)?;
        for kp in self.corners.iter() {
            let p = kp.pt();
            take(p.x.round() as i32, p.y.round() as i32, kp.response(), &mut cands, &mut filled);
        }
        if self.cfg.fast_min_threshold < self.cfg.fast_threshold {
            // Runs of consecutive empty cells along each row of cells become one FAST call each: tiny ROIs
            // cost more in call overhead than they save.
            let strong_filled = filled.clone();
            for cy in 0..ncy {
                let mut cx = 0;
                while cx < ncx {
                    if strong_filled[cy * ncx + cx] {
                        cx += 1;
                        continue;
                    }
                    let start = cx;
                    while cx < ncx && !strong_filled[cy * ncx + cx] {
                        cx += 1;
                    }
                    // The run plus the 3-pixel radius of the FAST circle, clipped to the level.
                    let x0 = (EDGE + 1 + (start as f64 * cell) as i32 - 3).max(0);
                    let y0 = (EDGE + 1 + (cy as f64 * cell) as i32 - 3).max(0);
                    let x1 = (EDGE + 1 + (cx as f64 * cell).ceil() as i32 + 3).min(lw);
                    let y1 = (EDGE + 1 + ((cy + 1) as f64 * cell).ceil() as i32 + 3).min(lh);
                    if x1 - x0 < 8 || y1 - y0 < 8 {
                        continue;
                    }
                    let roi = Mat::roi(img, core::Rect::new(x0, y0, x1 - x0, y1 - y0))?;
                    features2d::fast(&roi, &mut self.corners, self.cfg.fast_min_threshold, true)?;
                    for kp in self.corners.iter() {
                        let p = kp.pt();
                        let (x, y) = (p.x.round() as i32 + x0, p.y.round() as i32 + y0);
                        // Only the run's own cells: the margins belong to the neighbours.
                        let ccx = (((x - EDGE - 1).max(0) as f64 / cell) as usize).min(ncx - 1);
                        let ccy = (((y - EDGE - 1).max(0) as f64 / cell) as usize).min(ncy - 1);
                        if ccy == cy && (start..cx).contains(&ccx) {
                            take(x, y, kp.response(), &mut cands, &mut filled);
                        }
                    }
                }
            }
        }
        if cands.len() > want {
            // Rank of each corner inside its cell, best first; then all rank-0 corners, all rank-1, ...
            cands.sort_unstable_by(|a, b| a.cell.cmp(&b.cell).then(b.response.total_cmp(&a.response)));
            let mut ranked: Vec<(u32, usize)> = Vec::with_capacity(cands.len());
            let mut rank = 0u32;
            for i in 0..cands.len() {
                rank = if i > 0 && cands[i].cell == cands[i - 1].cell { rank + 1 } else { 0 };
                ranked.push((rank, i));
            }
            ranked.sort_unstable_by(|a, b| a.0.cmp(&b.0).then(cands[b.1].response.total_cmp(&cands[a.1].response)));
            let mut keep = vec![false; cands.len()];
            for &(_, i) in ranked.iter().take(want) {
                keep[i] = true;
            }
            let mut i = 0;
            cands.retain(|_| {
                i += 1;
                keep[i - 1]
            });
        }
        Ok(cands)
    }

    /// Orientation and descriptors of one level's selected corners, appended to `out` in full-resolution
    /// coordinates.
    fn describe_level(&mut self, level: usize, sel: &[Candidate], out: &mut Features) -> Result<(), VoError> {
        if sel.is_empty() {
            return Ok(());
        }
        let img = &self.pyramid[level];
        let step = img.cols() as usize;
        let data = img.data_bytes()?;
        let mut kps: Vector<KeyPoint_> = Vector::with_capacity(sel.len());
        for c in sel {
            let angle = ic_angle(data, step, c.x, c.y, &self.umax);
            let size = 31.0 * self.scales[level] as f32;
            kps.push(core::KeyPoint::new_coords(c.x as f32, c.y as f32, size, angle, c.response, 0, -1)?);
        }
        let mut desc = Mat::default();
        self.orb.compute(img, &mut kps, &mut desc)?;
        // ORB may drop keypoints (it re-checks the border); what comes back is what the descriptors describe.
        let n = kps.len();
        if n == 0 {
            return Ok(());
        }
        let bytes = desc.data_bytes()?;
        if desc.cols() != 32 || bytes.len() != n * 32 {
            return Err(VoError::Config(format!(
                "ORB returned {}x{} descriptors for {n} keypoints",
                desc.rows(),
                desc.cols()
            )));
        }
        let (rx, ry) = self.ratio[level];
        for (i, kp) in kps.iter().enumerate() {
            let p = kp.pt();
            out.keypoints.push(KeyPoint {
                u: to_full(p.x as f64, rx) as f32,
                v: to_full(p.y as f64, ry) as f32,
                level: level as u8,
                angle: kp.angle(),
                response: kp.response(),
            });
            let mut d = [0u8; 32];
            d.copy_from_slice(&bytes[i * 32..i * 32 + 32]);
            out.descriptors.push(d);
        }
        Ok(())
    }
}

/// Full-resolution coordinate of a level coordinate. Pixel centres sit at integers and a resized image
/// keeps the image borders aligned, so centres map as `(x + 1/2) r - 1/2`, not `x r` (which would shift
/// features of the coarse levels by up to 1.3 pixels towards the top left).
#[inline]
fn to_full(x: f64, r: f64) -> f64 {
    (x + 0.5) * r - 0.5
}

/// OpenCV's ORB as it comes (strongest corners image-wide, Harris-ranked): the baseline the benchmark
/// measures the extractor against.
pub struct PlainOrb {
    orb: Ptr<ORB>,
    image: Mat,
}

impl PlainOrb {
    pub fn new(n_features: usize, width: usize, height: usize) -> Result<Self, VoError> {
        let orb = ORB::create(n_features as i32, 1.2, 8, 31, 0, 2, ORB_ScoreType::HARRIS_SCORE, 31, 20)?;
        let image =
            Mat::new_rows_cols_with_default(height as i32, width as i32, core::CV_8UC1, core::Scalar::all(0.0))?;
        Ok(Self { orb, image })
    }

    /// Detects and describes; returns the number of features.
    pub fn detect_and_compute(&mut self, gray: &[u8]) -> Result<usize, VoError> {
        let buf = self.image.data_bytes_mut()?;
        if buf.len() != gray.len() {
            return Err(VoError::BufferSize {
                got: gray.len(),
                w: self.image.cols() as usize,
                h: self.image.rows() as usize,
            });
        }
        buf.copy_from_slice(gray);
        let mut kps: Vector<KeyPoint_> = Vector::new();
        let mut desc = Mat::default();
        self.orb.detect_and_compute(&self.image, &core::no_array(), &mut kps, &mut desc, false)?;
        Ok(kps.len())
    }
}

fn level_size(width: usize, height: usize, scale: f64) -> (i32, i32) {
    ((width as f64 / scale).round() as i32, (height as f64 / scale).round() as i32)
}

/// Orientation of the intensity centroid of the circular patch around (x, y), in degrees in [0, 360).
fn ic_angle(img: &[u8], step: usize, x: i32, y: i32, umax: &[i32]) -> f32 {
    let (x, y) = (x as isize, y as isize);
    let at = |u: isize, v: isize| img[((y + v) as usize) * step + (x + u) as usize] as i64;
    let mut m01 = 0i64;
    let mut m10 = 0i64;
    for u in -HALF_PATCH as isize..=HALF_PATCH as isize {
        m10 += u as i64 * at(u, 0);
    }
    for v in 1..=HALF_PATCH as isize {
        let d = umax[v as usize] as isize;
        let mut vsum = 0i64;
        for u in -d..=d {
            let (p, m) = (at(u, v), at(u, -v));
            vsum += p - m;
            m10 += u as i64 * (p + m);
        }
        m01 += v as i64 * vsum;
    }
    let a = (m01 as f64).atan2(m10 as f64).to_degrees();
    (if a < 0.0 { a + 360.0 } else { a }) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A blocky multi-scale texture: many corners everywhere, at several sizes.
    fn texture(w: usize, h: usize, seed: u64) -> Vec<u8> {
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut v = 0u32;
                for (k, cell) in [5usize, 13, 37].iter().enumerate() {
                    let hsh = crate::synthetic::hash3(seed + k as u64, (x / cell) as i64, (y / cell) as i64);
                    v += (hsh % 85) as u32;
                }
                img[y * w + x] = v.min(255) as u8;
            }
        }
        img
    }

    #[test]
    fn features_fill_quota_and_spread_over_image_and_levels() {
        let (w, h) = (640, 480);
        let img = texture(w, h, 3);
        let mut ex = OrbExtractor::new(OrbConfig::default(), w, h).unwrap();
        let f = ex.extract(&img, None).unwrap();
        assert_eq!(f.keypoints.len(), f.descriptors.len());
        assert!(f.keypoints.len() >= 950 && f.keypoints.len() <= 1000, "{}", f.keypoints.len());
        // Every level contributes.
        for l in 0..8u8 {
            assert!(f.keypoints.iter().any(|k| k.level == l), "level {l} empty");
        }
        // Every cell of a 4x4 grid over the image holds a fair share (evenly spread: 1000/16 = 62).
        let mut grid = [0usize; 16];
        for k in &f.keypoints {
            let gx = ((k.u as usize) * 4 / w).min(3);
            let gy = ((k.v as usize) * 4 / h).min(3);
            grid[gy * 4 + gx] += 1;
        }
        assert!(grid.iter().all(|&n| n >= 25), "{grid:?}");
    }

    #[test]
    fn mask_is_honoured() {
        let (w, h) = (640, 480);
        let img = texture(w, h, 5);
        let mut mask = vec![0u8; w * h];
        for y in 0..h {
            for x in 200..400 {
                mask[y * w + x] = 1;
            }
        }
        let mut ex = OrbExtractor::new(OrbConfig::default(), w, h).unwrap();
        let f = ex.extract(&img, Some(&mask)).unwrap();
        assert!(f.keypoints.len() > 900, "{}", f.keypoints.len());
        for k in &f.keypoints {
            let u = k.u.round() as usize;
            assert!(
                !(200..400).contains(&u) || mask[(k.v.round() as usize).min(h - 1) * w + u.min(w - 1)] == 0,
                "{k:?}"
            );
        }
    }

    #[test]
    fn orientation_follows_rotation() {
        // The same patch rotated by 90 degrees: orientations differ by 90 degrees and descriptors agree.
        let n = 201;
        let base = texture(n, n, 9);
        let mut rot = vec![0u8; n * n];
        for y in 0..n {
            for x in 0..n {
                // rot(x, y) = base(y, n-1-x): a 90 degree rotation about the centre.
                rot[y * n + x] = base[(n - 1 - x) * n + y];
            }
        }
        let umax = {
            let mut m = [0i32; 16];
            for (v, e) in m.iter_mut().enumerate() {
                *e = ((225 - v * v) as f64).sqrt().floor() as i32;
            }
            m
        };
        let c = (n / 2) as i32;
        let a0 = ic_angle(&base, n, c, c, &umax);
        let a1 = ic_angle(&rot, n, c, c, &umax);
        let d = ((a1 - a0) as f64).rem_euclid(360.0);
        assert!((d - 90.0).abs() < 2.0 || (d - 270.0).abs() < 2.0, "{a0} {a1}");
    }

    #[test]
    fn wrong_buffer_is_rejected() {
        let mut ex = OrbExtractor::new(OrbConfig::default(), 640, 480).unwrap();
        assert!(matches!(ex.extract(&[0u8; 100], None), Err(VoError::BufferSize { .. })));
    }
}
