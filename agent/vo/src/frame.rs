//! A tracked frame: its features, the depth of each, and a grid over the image for radius searches.

use nalgebra::Vector3;

pub use af_common::dataset::DepthImage;

use crate::camera::Pinhole;
use crate::orb::{Descriptor, Features, KeyPoint};

/// Half-size (pixels at the keypoint's level) of the window checked for depth discontinuities, and the
/// largest relative depth change allowed inside it (a smooth surface seen at up to about 70 degrees).
const DISCONTINUITY_RADIUS: usize = 2;
const DISCONTINUITY_FRACTION: f32 = 0.04;

/// Grid cell size in pixels for radius searches.
const CELL: f32 = 16.0;

/// Keypoint indices bucketed by image cell (compressed rows: `start[c]..start[c + 1]` in `items`).
#[derive(Debug, Clone, Default)]
struct Grid {
    cols: usize,
    rows: usize,
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Grid {
    fn build(kps: &[KeyPoint], width: usize, height: usize) -> Self {
        let cols = (width as f32 / CELL).ceil() as usize;
        let rows = (height as f32 / CELL).ceil() as usize;
        let cell_of = |k: &KeyPoint| {
            let cx = ((k.u / CELL) as usize).min(cols - 1);
            let cy = ((k.v / CELL) as usize).min(rows - 1);
            cy * cols + cx
        };
        let mut count = vec![0u32; cols * rows + 1];
        for k in kps {
            count[cell_of(k) + 1] += 1;
        }
        for c in 1..count.len() {
            count[c] += count[c - 1];
        }
        let mut fill = count.clone();
        let mut items = vec![0u32; kps.len()];
        for (i, k) in kps.iter().enumerate() {
            let c = cell_of(k);
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Self { cols, rows, start: count, items }
    }
}

/// One RGB-D frame ready for tracking.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Position of the frame in the replayed sequence.
    pub index: usize,
    /// Capture time, seconds.
    pub stamp: f64,
    pub keypoints: Vec<KeyPoint>,
    pub descriptors: Vec<Descriptor>,
    /// Depth of each keypoint in metres, 0 when unknown.
    pub depth: Vec<f32>,
    grid: Grid,
}

impl Frame {
    /// Attaches depth to the features: the depth image's value at each keypoint's pixel, kept only inside
    /// `[depth_min, depth_max]` metres (the sensor's trustworthy range) and away from depth discontinuities.
    /// `scales[l]` is the size of a level-`l` pixel in full-resolution pixels.
    pub fn new(
        index: usize,
        stamp: f64,
        features: Features,
        depth: &DepthImage,
        depth_min: f64,
        depth_max: f64,
        scales: &[f64],
    ) -> Self {
        let (w, h) = (depth.width as usize, depth.height as usize);
        let kd = features
            .keypoints
            .iter()
            .map(|k| {
                let u = (k.u.round().max(0.0) as usize).min(w - 1);
                let v = (k.v.round().max(0.0) as usize).min(h - 1);
                let z = depth.data[v * w + u];
                if !((z as f64) >= depth_min && (z as f64) <= depth_max) {
                    return 0.0;
                }
                // A corner on a depth discontinuity (an occluding contour) is not a fixed 3D point: it slides
                // along the background as the camera moves, and its depth is either side's. Such keypoints
                // keep no depth, so they never become map points.
                let s = scales.get(k.level as usize).copied().unwrap_or(1.0);
                let r = (DISCONTINUITY_RADIUS as f64 * s).round() as usize;
                let (u0, u1) = (u.saturating_sub(r), (u + r).min(w - 1));
                let (v0, v1) = (v.saturating_sub(r), (v + r).min(h - 1));
                let tol = DISCONTINUITY_FRACTION * z;
                for y in v0..=v1 {
                    for &d in &depth.data[y * w + u0..=y * w + u1] {
                        if (d - z).abs() > tol {
                            return 0.0;
                        }
                    }
                }
                z
            })
            .collect();
        let grid = Grid::build(&features.keypoints, w, h);
        Self { index, stamp, keypoints: features.keypoints, descriptors: features.descriptors, depth: kd, grid }
    }

    /// A frame from features whose depths are already known (a keyframe seen again).
    pub fn from_parts(
        index: usize,
        stamp: f64,
        features: Features,
        depth: Vec<f32>,
        width: usize,
        height: usize,
    ) -> Self {
        let grid = Grid::build(&features.keypoints, width, height);
        Self { index, stamp, keypoints: features.keypoints, descriptors: features.descriptors, depth, grid }
    }

    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Camera-frame point of keypoint `i`, if its depth is known.
    pub fn point(&self, cam: &Pinhole, i: usize) -> Option<Vector3<f64>> {
        let z = self.depth[i];
        (z > 0.0).then(|| cam.backproject(self.keypoints[i].u as f64, self.keypoints[i].v as f64, z as f64))
    }

    /// Number of keypoints with a valid depth.
    pub fn n_with_depth(&self) -> usize {
        self.depth.iter().filter(|&&z| z > 0.0).count()
    }

    /// Calls `f` with the index of every keypoint within `r` pixels of (u, v) (square window) whose level is
    /// in `[min_level, max_level]`.
    pub fn for_each_near(&self, u: f64, v: f64, r: f64, min_level: u8, max_level: u8, mut f: impl FnMut(usize)) {
        let g = &self.grid;
        if g.cols == 0 {
            return;
        }
        let c0 = ((u - r) / CELL as f64).floor().max(0.0) as usize;
        let r0 = ((v - r) / CELL as f64).floor().max(0.0) as usize;
        let c1 = (((u + r) / CELL as f64).floor().max(0.0) as usize).min(g.cols - 1);
        let r1 = (((v + r) / CELL as f64).floor().max(0.0) as usize).min(g.rows - 1);
        if c0 > c1 || r0 > r1 {
            return;
        }
        for row in r0..=r1 {
            for col in c0..=c1 {
                let c = row * g.cols + col;
                for &i in &g.items[g.start[c] as usize..g.start[c + 1] as usize] {
                    let k = &self.keypoints[i as usize];
                    if k.level < min_level || k.level > max_level {
                        continue;
                    }
                    if (k.u as f64 - u).abs() <= r && (k.v as f64 - v).abs() <= r {
                        f(i as usize);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kp(u: f32, v: f32, level: u8) -> KeyPoint {
        KeyPoint { u, v, level, angle: 0.0, response: 1.0 }
    }

    #[test]
    fn keypoint_depth_respects_the_sensor_range() {
        let mut depth = DepthImage::new(64, 48);
        for y in 0..48 {
            for x in 0..64 {
                depth.set(x, y, 1.5);
            }
        }
        depth.set(20, 10, 0.2);
        depth.set(30, 10, 9.0);
        // A step in depth two pixels from the keypoint at (50, 20).
        for y in 0..48 {
            depth.set(52, y, 3.0);
        }
        let kps = vec![kp(10.2, 9.8, 0), kp(20.0, 13.0, 0), kp(30.0, 10.0, 0), kp(50.0, 20.0, 0), kp(45.0, 20.0, 0)];
        let feats = Features { keypoints: kps, descriptors: vec![[0u8; 32]; 5] };
        let f = Frame::new(0, 0.0, feats, &depth, 0.3, 8.0, &[1.0]);
        // Out of range (0.2 m and 9 m) and next to a depth step: no depth.
        assert_eq!(f.depth, vec![1.5, 1.5, 0.0, 0.0, 1.5]);
        assert_eq!(f.n_with_depth(), 3);
    }

    #[test]
    fn radius_search_finds_exactly_the_window() {
        let kps: Vec<KeyPoint> =
            (0..400).map(|i| kp((i % 20) as f32 * 31.7 + 3.0, (i / 20) as f32 * 23.1 + 2.0, (i % 3) as u8)).collect();
        let n = kps.len();
        let feats = Features { keypoints: kps.clone(), descriptors: vec![[0u8; 32]; n] };
        let depth = DepthImage::from_vec(640, 480, vec![1.0; 640 * 480]).unwrap();
        let f = Frame::new(0, 0.0, feats, &depth, 0.3, 8.0, &[1.0]);
        for &(u, v, r) in &[(100.0, 100.0, 30.0), (0.0, 0.0, 50.0), (630.0, 470.0, 40.0), (320.0, 240.0, 5.0)] {
            let mut got = Vec::new();
            f.for_each_near(u, v, r, 1, 2, |i| got.push(i));
            got.sort();
            let want: Vec<usize> = (0..n)
                .filter(|&i| {
                    let k = &kps[i];
                    (1..=2).contains(&k.level) && (k.u as f64 - u).abs() <= r && (k.v as f64 - v).abs() <= r
                })
                .collect();
            assert_eq!(got, want);
        }
    }
}
