//! Silent movers: regions of the depth image whose 3D motion disagrees with the camera's own, found without
//! any sound (the geometric stage of DynaSLAM and StaticFusion, on depth alone).
//!
//! Each frame's depth grid ([`super::segment::DepthGrid`]) is kept with the odometry's pose for a short while.
//! A new frame, posed by the odometry, is warped into the frame `baseline_s` seconds older: a cell whose point
//! lands clearly *nearer* than every surface that older frame saw around its projection is something that has
//! moved into the line of sight since. Only that sign is used: a surface moving away, or background uncovered
//! by a mover or by the camera's own motion, lands farther and is no evidence. The nearest surface of the 5x5
//! neighbourhood is the reference so that small pose errors and depth noise at edges do not fire. Flagged cells grouped
//! 8-connected into regions of at least `min_cells` become cues of the body tracker
//! ([`super::segment::BodyTracker`]), which grows the whole body from them and keeps it while it stays still.
//!
//! A frame with more than `max_fraction` of its cells flagged has a wrong pose (a jolt the odometry got
//! wrong), not a room in motion: nothing is reported for it.

use std::collections::VecDeque;

use af_vo::Pinhole;
use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use super::segment::DepthGrid;

/// Settings of the motion check (the `[masks.motion]` table of `configs/vo.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionConfig {
    /// Age of the frame a new frame is compared with, seconds: long enough for a walker to move well beyond the
    /// tolerance (0.55 m/s for 0.3 s is 16 cm), short enough for the odometry's drift to stay far below it.
    pub baseline_s: f64,
    /// A cell is flagged when it lies nearer than the older frame's nearest surface by `tol_abs + tol_rel * z`.
    pub tol_abs: f64,
    pub tol_rel: f64,
    /// Fewest flagged cells of a region.
    pub min_cells: usize,
    /// Above this share of the valid cells flagged, the frame's pose is taken to be wrong.
    pub max_fraction: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self { baseline_s: 0.3, tol_abs: 0.08, tol_rel: 0.04, min_cells: 24, max_fraction: 0.25 }
    }
}

struct Past {
    stamp: f64,
    epoch: u32,
    t_odom_cam: Isometry3<f64>,
    z: Vec<f32>,
}

/// The recent frames and the scratch buffers of the check.
#[derive(Default)]
pub struct MotionCheck {
    past: VecDeque<Past>,
    flagged: Vec<bool>,
    seen: Vec<bool>,
    stack: Vec<u32>,
    /// Share of the valid cells flagged in the last checked frame (before grouping).
    pub last_fraction: f64,
}

impl MotionCheck {
    /// Records a frame once the odometry has measured it (`tracked`), with its depth grid before masking.
    pub fn push(
        &mut self,
        grid: &DepthGrid,
        stamp: f64,
        epoch: u32,
        t_odom_cam: Isometry3<f64>,
        tracked: bool,
        cfg: &MotionConfig,
    ) {
        if !tracked {
            return;
        }
        if self.past.back().is_some_and(|p| p.epoch != epoch) {
            self.past.clear();
        }
        while self.past.front().is_some_and(|p| stamp - p.stamp > 2.0 * cfg.baseline_s) {
            self.past.pop_front();
        }
        self.past.push_back(Past { stamp, epoch, t_odom_cam, z: grid.z.clone() });
    }

    /// Regions (grid cells) of `grid`, the frame at `stamp` posed at `t_odom_cam` in `epoch`, that moved into the
    /// line of sight since the reference frame; empty without a reference or when the pose is not trusted.
    pub fn regions(
        &mut self,
        grid: &DepthGrid,
        cam: &Pinhole,
        stamp: f64,
        epoch: u32,
        t_odom_cam: &Isometry3<f64>,
        cfg: &MotionConfig,
    ) -> Vec<Vec<u32>> {
        self.last_fraction = 0.0;
        let Some(reference) =
            self.past.iter().filter(|p| p.epoch == epoch && stamp - p.stamp >= 0.5 * cfg.baseline_s).min_by(|a, b| {
                ((stamp - a.stamp) - cfg.baseline_s).abs().total_cmp(&((stamp - b.stamp) - cfg.baseline_s).abs())
            })
        else {
            return Vec::new();
        };
        let (gw, gh, s) = (grid.gw, grid.gh, grid.step as f64);
        if reference.z.len() != gw * gh {
            return Vec::new();
        }
        let t_ref_cur = reference.t_odom_cam.inverse() * t_odom_cam;
        self.flagged.clear();
        self.flagged.resize(gw * gh, false);
        let (mut valid, mut hits) = (0usize, 0usize);
        for gv in 0..gh {
            for gu in 0..gw {
                let i = gv * gw + gu;
                let z = grid.z[i];
                if z <= 0.0 {
                    continue;
                }
                let (u, v) = ((gu * grid.step + grid.step / 2) as f64, (gv * grid.step + grid.step / 2) as f64);
                let q = t_ref_cur * Point3::from(cam.backproject(u, v, z as f64));
                let Some(uv) = cam.project(&q.coords) else { continue };
                let half = (grid.step / 2) as f64;
                let (ru, rv) = (((uv.x - half) / s).round(), ((uv.y - half) / s).round());
                if ru < 2.0 || rv < 2.0 || ru > (gw - 3) as f64 || rv > (gh - 3) as f64 {
                    continue;
                }
                let (ru, rv) = (ru as usize, rv as usize);
                let mut nearest = f32::INFINITY;
                let mut n = 0;
                for dv in 0..5 {
                    for du in 0..5 {
                        let zr = reference.z[(rv + dv - 2) * gw + ru + du - 2];
                        if zr > 0.0 {
                            nearest = nearest.min(zr);
                            n += 1;
                        }
                    }
                }
                // Too few surfaces seen there to say what was in the line of sight.
                if n < 12 {
                    continue;
                }
                valid += 1;
                if q.z < nearest as f64 - (cfg.tol_abs + cfg.tol_rel * q.z) {
                    self.flagged[i] = true;
                    hits += 1;
                }
            }
        }
        self.last_fraction = if valid > 0 { hits as f64 / valid as f64 } else { 0.0 };
        if hits == 0 || self.last_fraction > cfg.max_fraction {
            return Vec::new();
        }
        self.group(gw, gh, cfg.min_cells)
    }

    /// Flagged cells grouped 8-connected, groups of at least `min_cells`.
    fn group(&mut self, gw: usize, gh: usize, min_cells: usize) -> Vec<Vec<u32>> {
        self.seen.clear();
        self.seen.resize(gw * gh, false);
        let mut out = Vec::new();
        for start in 0..gw * gh {
            if !self.flagged[start] || self.seen[start] {
                continue;
            }
            let mut region = Vec::new();
            self.seen[start] = true;
            self.stack.clear();
            self.stack.push(start as u32);
            while let Some(i) = self.stack.pop() {
                region.push(i);
                let (gu, gv) = ((i as usize % gw) as i64, (i as usize / gw) as i64);
                for dv in -1..=1i64 {
                    for du in -1..=1i64 {
                        let (nu, nv) = (gu + du, gv + dv);
                        if nu < 0 || nv < 0 || nu >= gw as i64 || nv >= gh as i64 {
                            continue;
                        }
                        let j = nv as usize * gw + nu as usize;
                        if self.flagged[j] && !self.seen[j] {
                            self.seen[j] = true;
                            self.stack.push(j as u32);
                        }
                    }
                }
            }
            if region.len() >= min_cells {
                out.push(region);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    const W: usize = 320;
    const H: usize = 240;

    fn cam() -> Pinhole {
        Pinhole { width: W, height: H, fx: 250.0, fy: 250.0, cx: 159.5, cy: 119.5 }
    }

    fn t_base_cam() -> Isometry3<f64> {
        crate::fusion::segment::level_camera(0.5)
    }

    /// Depth seen from a camera at `x` metres along its own x axis (moving sideways) of a room with a wall at
    /// 4 m, a floor 0.5 m below, a static pillar at camera x in [-0.8, -0.5] and depth 2 m, and optionally a
    /// box (a walker) at camera x in `walker` and depth 1.8 m.
    fn render(x: f64, walker: Option<(f64, f64)>) -> Vec<f32> {
        let c = cam();
        let mut d = vec![0f32; W * H];
        for v in 0..H {
            for u in 0..W {
                let ray = Vector3::new((u as f64 - c.cx) / c.fx, (v as f64 - c.cy) / c.fy, 1.0);
                let mut z = 4.0;
                if ray.y > 0.0 {
                    z = f64::min(z, 0.5 / ray.y);
                }
                let mut slab = |x0: f64, x1: f64, zs: f64| {
                    let px = ray.x * zs + x;
                    if px >= x0 && px <= x1 && ray.y * zs <= 0.5 && zs < z {
                        z = zs;
                    }
                };
                slab(-0.8, -0.5, 2.0);
                if let Some((x0, x1)) = walker {
                    slab(x0, x1, 1.8);
                }
                d[v * W + u] = z as f32;
            }
        }
        d
    }

    fn grid(d: &[f32]) -> DepthGrid {
        DepthGrid::sample(d, &cam(), &t_base_cam(), (0.3, 6.0), 2.2, 4)
    }

    fn pose(x: f64) -> Isometry3<f64> {
        Isometry3::translation(x, 0.0, 0.0)
    }

    /// Runs 30 frames at 30 Hz of a camera moving 0.3 m/s sideways with a walker as given per frame; returns the
    /// regions of the last frame.
    fn run(walker: impl Fn(f64) -> Option<(f64, f64)>) -> (Vec<Vec<u32>>, DepthGrid, f64) {
        let cfg = MotionConfig::default();
        let mut m = MotionCheck::default();
        let mut last = (Vec::new(), grid(&render(0.0, None)), 0.0);
        for k in 0..30 {
            let t = k as f64 / 30.0;
            let x = 0.3 * t;
            let g = grid(&render(x, walker(t)));
            let regions = m.regions(&g, &cam(), t, 0, &pose(x), &cfg);
            m.push(&g, t, 0, pose(x), true, &cfg);
            last = (regions, g, m.last_fraction);
        }
        last
    }

    #[test]
    fn a_static_room_seen_from_a_moving_camera_has_no_motion() {
        let (regions, _, fraction) = run(|_| None);
        assert!(regions.is_empty(), "{} regions", regions.len());
        assert!(fraction < 0.005, "flagged {fraction}");
    }

    #[test]
    fn a_walker_crossing_the_view_is_found_where_it_is_now() {
        // Walking at 0.55 m/s in world x, against the camera's 0.3 m/s.
        let (regions, g, _) = run(|t| Some((0.1 + 0.55 * t, 0.6 + 0.55 * t)));
        assert_eq!(regions.len(), 1, "{} regions", regions.len());
        // Every flagged cell is on the walker as it is at the last frame (camera x 0.29: walker at camera x
        // 0.36..0.86 at 1.8 m, so columns 207..276).
        for &i in &regions[0] {
            let u = (i as usize % g.gw) * g.step + g.step / 2;
            assert!(u >= 205 && u <= 284, "cell at column {u} is not on the walker");
        }
    }

    #[test]
    fn a_wrong_pose_reports_nothing() {
        let cfg = MotionConfig::default();
        let mut m = MotionCheck::default();
        for k in 0..12 {
            let t = k as f64 / 30.0;
            m.push(&grid(&render(0.0, None)), t, 0, pose(0.0), true, &cfg);
        }
        // The camera jumped 0.5 m without the odometry knowing: nearly every cell disagrees.
        let t = 12.0 / 30.0;
        let g = grid(&render(0.5, None));
        let r = m.regions(
            &g,
            &cam(),
            t,
            0,
            &Isometry3::from_parts(Translation3::new(0.0, 0.0, -0.6), UnitQuaternion::identity()),
            &cfg,
        );
        assert!(r.is_empty());
        assert!(m.last_fraction > cfg.max_fraction, "flagged {}", m.last_fraction);
    }
}
