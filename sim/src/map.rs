//! Top-down map of a scenario (`af-sim check --map`), for authoring paths: the room and furniture, each
//! body's path in its colour with a dot every second (a larger one every 5 s), a heading tick every 2 s, and
//! a ring at the start.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::SimError;
use crate::world::World;

const PX_PER_M: f64 = 80.0;
const MARGIN: f64 = 0.3;

const COLOURS: [[u8; 3]; 8] = [
    [220, 40, 40],
    [30, 110, 230],
    [20, 160, 60],
    [230, 140, 0],
    [150, 60, 200],
    [0, 170, 170],
    [200, 0, 120],
    [120, 90, 40],
];

struct Canvas {
    img: RgbImage,
    height_m: f64,
}

impl Canvas {
    fn px(&self, x: f64, y: f64) -> (i64, i64) {
        (((x + MARGIN) * PX_PER_M) as i64, ((self.height_m - y + MARGIN) * PX_PER_M) as i64)
    }

    fn dot(&mut self, x: f64, y: f64, r: i64, c: [u8; 3]) {
        let (cx, cy) = self.px(x, y);
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r {
                    self.put(cx + dx, cy + dy, c);
                }
            }
        }
    }

    fn ring(&mut self, x: f64, y: f64, r: i64, c: [u8; 3]) {
        let (cx, cy) = self.px(x, y);
        for dy in -r..=r {
            for dx in -r..=r {
                let d = dx * dx + dy * dy;
                if d <= r * r && d >= (r - 2) * (r - 2) {
                    self.put(cx + dx, cy + dy, c);
                }
            }
        }
    }

    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
        let n = ((((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt() * PX_PER_M * 2.0) as usize).max(1);
        for k in 0..=n {
            let u = k as f64 / n as f64;
            let (x, y) = self.px(a.0 + (b.0 - a.0) * u, a.1 + (b.1 - a.1) * u);
            self.put(x, y, c);
        }
    }

    /// Fills a rectangle of half sizes `half` centred at `c`, rotated by `yaw`.
    fn rect(&mut self, c: (f64, f64), half: (f64, f64), yaw: f64, col: [u8; 3]) {
        let r = (half.0.powi(2) + half.1.powi(2)).sqrt();
        let (x0, y0) = self.px(c.0 - r, c.1 + r);
        let (x1, y1) = self.px(c.0 + r, c.1 - r);
        let (cs, sn) = (yaw.cos(), yaw.sin());
        for py in y0..=y1 {
            for px in x0..=x1 {
                let x = px as f64 / PX_PER_M - MARGIN - c.0;
                let y = self.height_m + MARGIN - py as f64 / PX_PER_M - c.1;
                let (lx, ly) = (cs * x + sn * y, -sn * x + cs * y);
                if lx.abs() <= half.0 && ly.abs() <= half.1 {
                    self.put(px, py, col);
                }
            }
        }
    }
}

/// Draws the map and writes it as a PNG.
pub fn write_map(world: &World, path: &Path) -> Result<(), SimError> {
    let sc = &world.scenario;
    let [lx, ly, _] = sc.room.size;
    let (w, h) = (((lx + 2.0 * MARGIN) * PX_PER_M) as u32, ((ly + 2.0 * MARGIN) * PX_PER_M) as u32);
    let mut cv = Canvas { img: RgbImage::from_pixel(w, h, Rgb([255, 255, 255])), height_m: ly };
    // A 1 m grid.
    for i in 0..=(lx as usize) {
        cv.line((i as f64, 0.0), (i as f64, ly), [225, 225, 225]);
    }
    for j in 0..=(ly as usize) {
        cv.line((0.0, j as f64), (lx, j as f64), [225, 225, 225]);
    }
    for f in &sc.furniture {
        let c = if f.position[2] > 0.5 { [205, 205, 205] } else { [150, 150, 150] };
        cv.rect((f.position[0], f.position[1]), (f.size[0] / 2.0, f.size[1] / 2.0), f.yaw_deg.to_radians(), c);
    }
    let corners = [(0.0, 0.0), (lx, 0.0), (lx, ly), (0.0, ly), (0.0, 0.0)];
    for k in 0..4 {
        cv.line(corners[k], corners[k + 1], [0, 0, 0]);
    }
    let bodies: Vec<&crate::trajectory::Trajectory> =
        world.robots.iter().map(|r| &r.trajectory).chain(world.people.iter().map(|p| &p.trajectory)).collect();
    for (i, tr) in bodies.iter().enumerate() {
        let col = COLOURS[i % COLOURS.len()];
        let person = i >= world.robots.len();
        let dt = 0.02;
        let steps = (sc.duration / dt) as usize;
        let mut prev = tr.state(0.0);
        for k in 1..=steps {
            let t = k as f64 * dt;
            let s = tr.state(t);
            if !person || (k / 10) % 2 == 0 {
                cv.line((prev.x, prev.y), (s.x, s.y), col);
            }
            prev = s;
        }
        for sec in 0..=(sc.duration as usize) {
            let s = tr.state(sec as f64);
            cv.dot(s.x, s.y, if sec % 5 == 0 { 5 } else { 2 }, col);
            if sec % 2 == 0 {
                cv.line((s.x, s.y), (s.x + 0.35 * s.yaw.cos(), s.y + 0.35 * s.yaw.sin()), col);
            }
        }
        let s = tr.state(0.0);
        cv.ring(s.x, s.y, 12, col);
    }
    cv.img.save(path).map_err(|e| SimError::Image { path: path.to_path_buf(), message: e.to_string() })
}
