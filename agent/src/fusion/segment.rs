//! Moving bodies found in the depth image: connected surfaces that stand off the background and the floor,
//! grown from a seed (the columns an SSL peak points at, a region of the motion check, the body's cells of the
//! previous frame) and followed from frame to frame.
//!
//! The image is sampled on a grid of `step` pixels (a body spans tens of cells; the mask's margin covers the
//! blockiness). A cell joins a body when its depth is within the sensor's range, its point lies above the floor
//! ([`super::azimuth::FLOOR_CLEARANCE`]) and below a body's height, its depth differs from the neighbour it is
//! reached from by at most `jump_abs + jump_rel z` (a body's surface is continuous at this sampling; the gap to
//! the wall behind it is not), and it lies within `reach` metres of the seed's centre on the floor plane. A body
//! cut by that reach on much of its outline is a piece of something larger (a wall, a table top) rather than a
//! body standing on its own: it is not masked.
//!
//! [`BodyTracker`] keeps the bodies of recent frames: each frame it grows them again from the cells they had
//! (a walking person moves a few centimetres per frame, so most cells still hold it), merges new cues into the
//! body they fall on, and forgets a body `hold_s` seconds after its last cue. So a body stays masked through
//! pauses in its sound and while the SSL peak trails it, and the mask is the body, not a full-height band.

use af_vo::Pinhole;
use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::azimuth::{Band, FLOOR_CLEARANCE};
use super::mask::Mask;

/// Settings of the segmentation and the tracking (the `[masks.segment]` table of `configs/vo.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentConfig {
    /// Grid step, pixels: one depth sample per `step x step` block.
    pub step_px: usize,
    /// Largest depth step between neighbouring cells of one body: `jump_abs + jump_rel * z` metres.
    pub jump_abs: f64,
    pub jump_rel: f64,
    /// Tallest body, metres above the floor: what is higher (ceiling, shelves above a head) is not grown into.
    pub max_height: f64,
    /// Farthest a body reaches from its seed's centre on the floor plane, metres (at least the obstacle prior's
    /// half-width is used).
    pub reach: f64,
    /// Fewest cells of a body; smaller regions are depth noise or a thin pole.
    pub min_cells: usize,
    /// Share of a region's outline cut by `reach` above which it is a piece of a larger surface.
    pub attached_fraction: f64,
    /// Seconds a body stays masked and followed after its last cue (heard or seen moving).
    pub hold_s: f64,
    /// Seed cells of a peak: within `seed_depth_abs + seed_depth_rel * d` of the nearest body depth `d` in the
    /// peak's columns.
    pub seed_depth_abs: f64,
    pub seed_depth_rel: f64,
    /// A followed body's old cells seed it again where their new depth is within this of its last depth (m).
    pub follow_depth: f64,
}

impl Default for SegmentConfig {
    fn default() -> Self {
        Self {
            step_px: 4,
            jump_abs: 0.03,
            jump_rel: 0.02,
            max_height: 2.2,
            reach: 0.5,
            min_cells: 12,
            attached_fraction: 0.3,
            hold_s: 2.0,
            seed_depth_abs: 0.15,
            seed_depth_rel: 0.05,
            follow_depth: 0.3,
        }
    }
}

/// The depth image sampled on the grid, with each cell's point in the robot's base frame.
pub struct DepthGrid {
    pub step: usize,
    pub gw: usize,
    pub gh: usize,
    /// Camera depth of each cell, metres; 0 where there is no usable depth.
    pub z: Vec<f32>,
    /// Base-frame point of each cell (meaningless where `z` is 0).
    pub p: Vec<Vector3<f64>>,
    /// Whether each cell can be part of a body: depth in range, above the floor, below `max_height`.
    pub body: Vec<bool>,
}

impl DepthGrid {
    /// Samples `depth` (row-major, `cam.width x cam.height`) at the centre of each `step`-pixel block.
    pub fn sample(
        depth: &[f32],
        cam: &Pinhole,
        t_base_cam: &Isometry3<f64>,
        depth_range: (f64, f64),
        max_height: f64,
        step: usize,
    ) -> Self {
        let step = step.max(1);
        let (gw, gh) = (cam.width / step, cam.height / step);
        let n = gw * gh;
        let (mut z, mut p, mut body) = (vec![0f32; n], vec![Vector3::zeros(); n], vec![false; n]);
        if depth.len() == cam.width * cam.height {
            for gv in 0..gh {
                for gu in 0..gw {
                    let (u, v) = (gu * step + step / 2, gv * step + step / 2);
                    let d = depth[v * cam.width + u];
                    if !(d as f64 >= depth_range.0 && d as f64 <= depth_range.1) {
                        continue;
                    }
                    let i = gv * gw + gu;
                    z[i] = d;
                    // A point, not a vector: the camera's height must apply.
                    p[i] = (t_base_cam * Point3::from(cam.backproject(u as f64, v as f64, d as f64))).coords;
                    body[i] = p[i].z >= FLOOR_CLEARANCE && p[i].z <= max_height;
                }
            }
        }
        Self { step, gw, gh, z, p, body }
    }

    /// Grid column of pixel column `u` (clamped to the grid).
    pub fn col(&self, u: i64) -> usize {
        (u.max(0) as usize / self.step).min(self.gw.saturating_sub(1))
    }
}

/// One body: its cells on the grid and its depth.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// Grid cell indices (`gv * gw + gu`).
    pub cells: Vec<u32>,
    /// Median camera depth of its cells, metres.
    pub depth: f64,
    /// Cut by the reach on much of its outline: a piece of a larger surface.
    pub attached: bool,
}

/// Region growing on a [`DepthGrid`] with reusable scratch buffers (no allocation per frame once warm).
#[derive(Default)]
pub struct Segmenter {
    /// Per cell: 0 free, else the 1-based label of the body holding it this frame.
    labels: Vec<u32>,
    queue: Vec<u32>,
}

impl Segmenter {
    /// Starts a new frame on `grid`: every cell free.
    pub fn reset(&mut self, grid: &DepthGrid) {
        self.labels.clear();
        self.labels.resize(grid.gw * grid.gh, 0);
    }

    /// Label of the body holding cell `i` this frame (0 = none).
    pub fn label(&self, i: u32) -> u32 {
        self.labels.get(i as usize).copied().unwrap_or(0)
    }

    /// Grows a body from `seeds` (cells that must be body cells and free) and labels its cells `label`.
    /// `None` when fewer than `cfg.min_cells` cells are reached; its cells are then freed again.
    pub fn grow(
        &mut self,
        grid: &DepthGrid,
        seeds: &[u32],
        label: u32,
        reach: f64,
        cfg: &SegmentConfig,
    ) -> Option<Body> {
        debug_assert!(label > 0);
        let seeds: Vec<u32> =
            seeds.iter().copied().filter(|&i| grid.body[i as usize] && self.labels[i as usize] == 0).collect();
        if seeds.is_empty() {
            return None;
        }
        // The seed's centre on the floor plane: the median of its cells' x and y.
        let mut xs: Vec<f64> = seeds.iter().map(|&i| grid.p[i as usize].x).collect();
        let mut ys: Vec<f64> = seeds.iter().map(|&i| grid.p[i as usize].y).collect();
        let centre = (median(&mut xs), median(&mut ys));
        let reach2 = reach * reach;
        let within = |i: usize| {
            let p = &grid.p[i];
            (p.x - centre.0).powi(2) + (p.y - centre.1).powi(2) <= reach2
        };
        self.queue.clear();
        for &i in &seeds {
            if within(i as usize) {
                self.labels[i as usize] = label;
                self.queue.push(i);
            }
        }
        let (mut head, mut cut, mut outline) = (0usize, 0usize, 0usize);
        let (gw, gh) = (grid.gw as i64, grid.gh as i64);
        while head < self.queue.len() {
            let i = self.queue[head] as usize;
            head += 1;
            let (gu, gv) = ((i % grid.gw) as i64, (i / grid.gw) as i64);
            let zi = grid.z[i] as f64;
            let jump = cfg.jump_abs + cfg.jump_rel * zi;
            for (du, dv) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
                let (nu, nv) = (gu + du, gv + dv);
                if nu < 0 || nv < 0 || nu >= gw || nv >= gh {
                    continue;
                }
                let j = (nv * gw + nu) as usize;
                if self.labels[j] == label {
                    continue;
                }
                let continuous = grid.body[j] && self.labels[j] == 0 && ((grid.z[j] as f64) - zi).abs() <= jump;
                if !continuous {
                    outline += 1;
                    continue;
                }
                if !within(j) {
                    outline += 1;
                    cut += 1;
                    continue;
                }
                self.labels[j] = label;
                self.queue.push(j as u32);
            }
        }
        if self.queue.len() < cfg.min_cells {
            for &i in &self.queue {
                self.labels[i as usize] = 0;
            }
            return None;
        }
        let mut zs: Vec<f64> = self.queue.iter().map(|&i| grid.z[i as usize] as f64).collect();
        Some(Body {
            cells: self.queue.clone(),
            depth: median(&mut zs),
            attached: outline > 0 && cut as f64 > cfg.attached_fraction * outline as f64,
        })
    }

    /// Frees the cells of `body` (a region that is dropped after growing).
    pub fn release(&mut self, body: &Body) {
        for &i in &body.cells {
            self.labels[i as usize] = 0;
        }
    }
}

/// Seeds of a peak: the body cells in the grid columns of `band` whose depth is near the nearest body there
/// (`near`, from [`super::azimuth::obstacle_depth`]).
pub fn peak_seeds(grid: &DepthGrid, band: Band, near: f64, cfg: &SegmentConfig) -> Vec<u32> {
    let tol = cfg.seed_depth_abs + cfg.seed_depth_rel * near;
    let (c0, c1) = (grid.col(band.u0), grid.col(band.u1));
    let mut seeds = Vec::new();
    for gv in 0..grid.gh {
        for gu in c0..=c1 {
            let i = gv * grid.gw + gu;
            if grid.body[i] && ((grid.z[i] as f64) - near).abs() <= tol {
                seeds.push(i as u32);
            }
        }
    }
    seeds
}

/// What last showed that a followed body is there and moving.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cue {
    Sound,
    Motion,
}

/// A body followed over frames.
#[derive(Debug, Clone)]
pub struct Followed {
    pub body: Body,
    /// Time of its last cue, seconds.
    pub last_cue: f64,
    pub cue: Cue,
}

/// The bodies of recent frames, grown again in each new depth image.
#[derive(Default)]
pub struct BodyTracker {
    pub bodies: Vec<Followed>,
    seg: Segmenter,
}

impl BodyTracker {
    /// Starts frame `stamp` on `grid`: forgets bodies without a cue for `cfg.hold_s`, grows the others again
    /// from their old cells (where the new depth is near their last depth), and drops those no longer found.
    pub fn follow(&mut self, grid: &DepthGrid, stamp: f64, reach: f64, cfg: &SegmentConfig) {
        self.seg.reset(grid);
        let old = std::mem::take(&mut self.bodies);
        for f in old {
            if stamp - f.last_cue > cfg.hold_s || f.body.attached {
                continue;
            }
            let seeds: Vec<u32> = f
                .body
                .cells
                .iter()
                .copied()
                .filter(|&i| {
                    let i = i as usize;
                    i < grid.z.len() && grid.body[i] && ((grid.z[i] as f64) - f.body.depth).abs() <= cfg.follow_depth
                })
                .collect();
            let label = self.bodies.len() as u32 + 1;
            if let Some(body) = self.seg.grow(grid, &seeds, label, reach, cfg) {
                if body.attached {
                    // It has run into a larger surface: it is no longer a body standing on its own.
                    self.seg.release(&body);
                    continue;
                }
                self.bodies.push(Followed { body, ..f });
            }
        }
    }

    /// Adds a cue at `seeds`: refreshes the body most of them fall on, else grows a new body from them.
    /// Returns whether a body holds the cue now.
    pub fn cue(
        &mut self,
        grid: &DepthGrid,
        seeds: &[u32],
        cue: Cue,
        stamp: f64,
        reach: f64,
        cfg: &SegmentConfig,
    ) -> bool {
        if seeds.is_empty() {
            return false;
        }
        let mut votes = vec![0usize; self.bodies.len() + 1];
        for &i in seeds {
            votes[self.seg.label(i) as usize] += 1;
        }
        // A cue that falls on a followed body is that body's: the peak's columns also hold other things at its
        // depth, so a third of the seeds on it suffices.
        let (best, &n) = votes.iter().enumerate().skip(1).max_by_key(|(_, n)| **n).unwrap_or((0, &0));
        if best > 0 && n * 3 >= seeds.len() {
            let f = &mut self.bodies[best - 1];
            f.last_cue = stamp;
            f.cue = cue;
            return true;
        }
        let label = self.bodies.len() as u32 + 1;
        match self.seg.grow(grid, seeds, label, reach, cfg) {
            // A piece of a larger surface (a counter, a wall) is not a body standing on its own: whatever the
            // cue saw there, masking it would take static structure.
            Some(body) if body.attached => {
                self.seg.release(&body);
                false
            }
            Some(body) => {
                self.bodies.push(Followed { body, last_cue: stamp, cue });
                true
            }
            None => false,
        }
    }

    /// Paints every body into `mask` (each cell as its `step x step` block, gaps of missing depth between a
    /// body's cells on a row filled: dropouts at folds and edges, dark clothing).
    pub fn paint(&self, grid: &DepthGrid, mask: &mut Mask) {
        for f in &self.bodies {
            paint_body(grid, &f.body, mask);
        }
    }
}

/// Paints one body into `mask` (see [`BodyTracker::paint`]).
pub fn paint_body(grid: &DepthGrid, body: &Body, mask: &mut Mask) {
    let s = grid.step;
    let mut rows: Vec<(usize, usize, usize)> = Vec::new(); // (gv, min gu, max gu)
    let mut cells = body.cells.clone();
    cells.sort_unstable();
    for &i in &cells {
        let (gu, gv) = (i as usize % grid.gw, i as usize / grid.gw);
        match rows.last_mut() {
            Some(r) if r.0 == gv => {
                r.1 = r.1.min(gu);
                r.2 = r.2.max(gu);
            }
            _ => rows.push((gv, gu, gu)),
        }
        mask.fill_rect(gu * s, gv * s, s, s);
    }
    for (gv, lo, hi) in rows {
        for gu in lo..=hi {
            if grid.z[gv * grid.gw + gu] == 0.0 {
                mask.fill_rect(gu * s, gv * s, s, s);
            }
        }
    }
}

/// `T_base_cam` of a camera `height` metres above the floor looking level along base +x (camera z forward, x right,
/// y down; base z up): the robot frame of test scenes and benches whose frames come without one.
pub fn level_camera(height: f64) -> Isometry3<f64> {
    let r = nalgebra::Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    Isometry3::from_parts(
        nalgebra::Translation3::new(0.0, 0.0, height),
        nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r)),
    )
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    let k = v.len() / 2;
    *v.select_nth_unstable_by(k, f64::total_cmp).1
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 320;
    const H: usize = 240;
    /// The pipeline's margin (`masks.margin_px`, for 640 px images) at this resolution.
    const MARGIN: usize = 5;

    fn cam() -> Pinhole {
        Pinhole { width: W, height: H, fx: 250.0, fy: 250.0, cx: 159.5, cy: 119.5 }
    }

    fn t_base_cam() -> Isometry3<f64> {
        level_camera(0.5)
    }

    /// A room: a wall at 4 m, a floor 0.5 m below the camera, and boxes `(u0, u1, z, top above floor)`
    /// standing on the floor in front of it. Returns the depth image and the true mask of each box.
    fn scene(boxes: &[(usize, usize, f32, f64)]) -> (Vec<f32>, Vec<Mask>) {
        let c = cam();
        let mut d = vec![0f32; W * H];
        let mut truth = vec![Mask::new(W, H); boxes.len()];
        for v in 0..H {
            // Floor: the ray through row v meets the floor plane y_cam = 0.5 at z = 0.5 fy / (v - cy).
            let floor = if v as f64 > c.cy { (0.5 * c.fy / (v as f64 - c.cy)) as f32 } else { f32::INFINITY };
            for u in 0..W {
                let mut z = floor.min(4.0);
                let mut who = None;
                for (k, &(u0, u1, bz, top)) in boxes.iter().enumerate() {
                    // The box's face covers rows whose point at depth bz lies between the floor and its top.
                    let y = (v as f64 - c.cy) / c.fy * bz as f64;
                    let height = 0.5 - y;
                    if u >= u0 && u <= u1 && height >= 0.0 && height <= top && bz < z {
                        z = bz;
                        who = Some(k);
                    }
                }
                d[v * W + u] = z;
                if let Some(k) = who {
                    truth[k].fill_rect(u, v, 1, 1);
                }
            }
        }
        (d, truth)
    }

    fn grid(d: &[f32]) -> DepthGrid {
        DepthGrid::sample(d, &cam(), &t_base_cam(), (0.3, 6.0), 2.2, 4)
    }

    /// Recall of `truth` and the share of the rest of the image masked.
    fn score(mask: &Mask, truth: &Mask) -> (f64, f64) {
        let (mut hit, mut n, mut extra) = (0, 0, 0);
        for (&m, &t) in mask.as_bytes().iter().zip(truth.as_bytes()) {
            n += t as usize;
            hit += (m != 0 && t != 0) as usize;
            extra += (m != 0 && t == 0) as usize;
        }
        (hit as f64 / n.max(1) as f64, extra as f64 / (W * H - n) as f64)
    }

    #[test]
    fn a_box_in_front_of_a_wall_is_segmented_without_the_wall_or_floor() {
        let (d, truth) = scene(&[(120, 180, 1.5, 1.7)]);
        let g = grid(&d);
        let cfg = SegmentConfig::default();
        let mut t = BodyTracker::default();
        t.follow(&g, 0.0, 0.75, &cfg);
        // The peak points at the box's left edge (an SSL peak trails a moving body): growth finds all of it.
        let seeds = peak_seeds(&g, Band { u0: 115, u1: 130 }, 1.5, &cfg);
        assert!(t.cue(&g, &seeds, Cue::Sound, 0.0, 0.75, &cfg));
        let mut m = Mask::new(W, H);
        t.paint(&g, &mut m);
        m.dilate(MARGIN);
        let (recall, excess) = score(&m, &truth[0]);
        assert!(recall > 0.9, "recall {recall}");
        assert!(excess < 0.03, "excess {excess}");
        assert!(!t.bodies[0].body.attached);
        assert!((t.bodies[0].body.depth - 1.5).abs() < 0.01);
    }

    #[test]
    fn the_floor_alone_is_no_body() {
        let (d, _) = scene(&[]);
        let g = grid(&d);
        let cfg = SegmentConfig::default();
        // Depth near the floor's: only floor cells would match, and they are not body cells.
        let seeds = peak_seeds(&g, Band { u0: 100, u1: 200 }, 1.5, &cfg);
        assert!(seeds.is_empty());
        // Seeds on the wall grow into the whole wall, cut by the reach: a piece of a larger surface.
        let wall = peak_seeds(&g, Band { u0: 150, u1: 170 }, 4.0, &cfg);
        let mut s = Segmenter::default();
        s.reset(&g);
        let b = s.grow(&g, &wall, 1, 0.75, &cfg).expect("wall region");
        assert!(b.attached);
    }

    #[test]
    fn a_body_partly_hidden_by_a_chair_is_found_above_and_beside_it() {
        // A person (0.6 m wide at 2 m) with a chair (0.5 m high at 1.4 m) hiding the lower middle.
        let (d, truth) = scene(&[(140, 215, 2.0, 1.8), (120, 170, 1.4, 0.5)]);
        let g = grid(&d);
        let cfg = SegmentConfig::default();
        let mut t = BodyTracker::default();
        t.follow(&g, 0.0, 0.75, &cfg);
        let seeds = peak_seeds(&g, Band { u0: 185, u1: 200 }, 2.0, &cfg);
        assert!(t.cue(&g, &seeds, Cue::Sound, 0.0, 0.75, &cfg));
        let mut m = Mask::new(W, H);
        t.paint(&g, &mut m);
        m.dilate(MARGIN);
        let (recall, _) = score(&m, &truth[0]);
        let (chair, _) = score(&m, &truth[1]);
        assert!(recall > 0.85, "person recall {recall}");
        // The chair is 0.6 m nearer: a depth step, not part of the person.
        assert!(chair < 0.1, "chair masked {chair}");
    }

    #[test]
    fn a_walking_body_is_followed_through_silence_and_forgotten_after_the_hold() {
        let cfg = SegmentConfig::default();
        let mut t = BodyTracker::default();
        let (d, _) = scene(&[(100, 150, 1.8, 1.7)]);
        let g = grid(&d);
        t.follow(&g, 0.0, 0.75, &cfg);
        assert!(t.cue(&g, &peak_seeds(&g, Band { u0: 110, u1: 140 }, 1.8, &cfg), Cue::Sound, 0.0, 0.75, &cfg));
        // It walks right 3 px per frame for a second, silent.
        let mut last = None;
        for k in 1..=30 {
            let (d, truth) = scene(&[(100 + 3 * k, 150 + 3 * k, 1.8, 1.7)]);
            let g = grid(&d);
            t.follow(&g, k as f64 / 30.0, 0.75, &cfg);
            let mut m = Mask::new(W, H);
            t.paint(&g, &mut m);
            m.dilate(MARGIN);
            let (recall, excess) = score(&m, &truth[0]);
            assert!(recall > 0.85 && excess < 0.03, "frame {k}: recall {recall} excess {excess}");
            last = Some(truth);
        }
        assert!(last.is_some());
        let (d, _) = scene(&[(190, 240, 1.8, 1.7)]);
        let g = grid(&d);
        t.follow(&g, cfg.hold_s + 0.01, 0.75, &cfg);
        assert!(t.bodies.is_empty(), "held past hold_s");
    }
}
