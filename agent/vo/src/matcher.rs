//! Descriptor matching: guided by a projection (a small window around where a map point should appear) or
//! exhaustive (when there is no usable prediction).

use nalgebra::Vector2;

use crate::frame::Frame;
use crate::map::PointId;
use crate::orb::{Descriptor, hamming};

/// Loose Hamming threshold for guided matching (the window and the robust pose optimisation reject the
/// rest) and the strict one for exhaustive matching, as ORB-SLAM uses them.
pub const TH_HIGH: u32 = 100;
pub const TH_LOW: u32 = 50;

/// A map point projected into the frame being matched.
#[derive(Debug, Clone, Copy)]
pub struct Projected {
    pub id: PointId,
    pub uv: Vector2<f64>,
    /// Half-size of the search window, pixels.
    pub radius: f64,
    pub min_level: u8,
    pub max_level: u8,
    pub desc: Descriptor,
    /// Orientation of the keypoint that last observed it (degrees), for the rotation-consistency check.
    pub angle: Option<f32>,
}

/// Per-keypoint match state of the frame being tracked.
#[derive(Debug, Clone)]
pub struct Matches {
    pub point: Vec<Option<PointId>>,
    pub dist: Vec<u32>,
}

impl Matches {
    pub fn new(n: usize) -> Self {
        Self { point: vec![None; n], dist: vec![u32::MAX; n] }
    }

    pub fn count(&self) -> usize {
        self.point.iter().filter(|p| p.is_some()).count()
    }

    pub fn clear(&mut self, i: usize) {
        self.point[i] = None;
        self.dist[i] = u32::MAX;
    }
}

/// Rotation-consistency bins (12 degrees each).
const ROT_BINS: usize = 30;

/// Matches projected points to the frame's keypoints inside their windows: each point takes the closest
/// free keypoint in descriptor space. `ratio` (< 1) rejects ambiguous matches whose best distance is not clearly
/// below the second best; 1.0 disables that test. With `check_rotation`, matches whose orientation change
/// disagrees with the three dominant changes are dropped (the image rotates as a whole between frames).
/// Returns the number of new matches.
pub fn search_projected(
    frame: &Frame,
    projected: &[Projected],
    max_dist: u32,
    ratio: f32,
    check_rotation: bool,
    matches: &mut Matches,
) -> usize {
    let mut added: Vec<(usize, f32)> = Vec::new();
    for p in projected {
        let mut best = (u32::MAX, usize::MAX);
        let mut second = u32::MAX;
        frame.for_each_near(p.uv.x, p.uv.y, p.radius, p.min_level, p.max_level, |i| {
            // First come, first served: a keypoint already matched is not taken again.
            if matches.point[i].is_some() {
                return;
            }
            let d = hamming(&p.desc, &frame.descriptors[i]);
            if d < best.0 {
                second = best.0;
                best = (d, i);
            } else if d < second {
                second = d;
            }
        });
        let (d, i) = best;
        if i == usize::MAX || d > max_dist {
            continue;
        }
        if ratio < 1.0 && second != u32::MAX && d as f32 > ratio * second as f32 {
            continue;
        }
        matches.point[i] = Some(p.id);
        matches.dist[i] = d;
        let rot = p.angle.map(|a| frame.keypoints[i].angle - a).unwrap_or(0.0);
        added.push((i, rot));
    }
    if check_rotation && added.len() > 10 {
        let bin_of = |r: f32| (((r.rem_euclid(360.0)) / (360.0 / ROT_BINS as f32)) as usize).min(ROT_BINS - 1);
        let mut hist = [0usize; ROT_BINS];
        for &(_, r) in &added {
            hist[bin_of(r)] += 1;
        }
        let mut order: Vec<usize> = (0..ROT_BINS).collect();
        order.sort_by(|&a, &b| hist[b].cmp(&hist[a]));
        let max = hist[order[0]];
        // The second and third bins count only when they hold a real share (not the tail of outliers).
        let keep: Vec<usize> = order.iter().take(3).copied().filter(|&b| hist[b] * 10 >= max).collect();
        let mut n = 0;
        for &(i, r) in &added {
            let b = bin_of(r);
            // Neighbouring bins of a dominant one are kept too: orientation noise straddles bin edges.
            let ok = keep.iter().any(|&k| k == b || (k + 1) % ROT_BINS == b || (b + 1) % ROT_BINS == k);
            if ok {
                n += 1;
            } else {
                matches.clear(i);
            }
        }
        return n;
    }
    added.len()
}

/// Exhaustive matching of `query` descriptors against `train` descriptors: nearest neighbour within
/// `max_dist`, clearly better than the second (`ratio`), and each train descriptor used once (the closest
/// query keeps it). Returns `(query index, train index)` pairs.
pub fn match_exhaustive(query: &[Descriptor], train: &[Descriptor], max_dist: u32, ratio: f32) -> Vec<(usize, usize)> {
    let mut owner: Vec<(u32, usize)> = vec![(u32::MAX, usize::MAX); train.len()];
    for (qi, q) in query.iter().enumerate() {
        let mut best = (u32::MAX, usize::MAX);
        let mut second = u32::MAX;
        for (ti, t) in train.iter().enumerate() {
            let d = hamming(q, t);
            if d < best.0 {
                second = best.0;
                best = (d, ti);
            } else if d < second {
                second = d;
            }
        }
        let (d, ti) = best;
        if ti == usize::MAX || d > max_dist || (second != u32::MAX && d as f32 > ratio * second as f32) {
            continue;
        }
        if d < owner[ti].0 {
            owner[ti] = (d, qi);
        }
    }
    owner.iter().enumerate().filter(|(_, o)| o.1 != usize::MAX).map(|(ti, o)| (o.1, ti)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::DepthImage;
    use crate::orb::{Features, KeyPoint};

    fn desc(seed: u64) -> Descriptor {
        let mut d = [0u8; 32];
        for (k, b) in d.iter_mut().enumerate() {
            *b = crate::synthetic::hash3(seed, k as i64, 0) as u8;
        }
        d
    }

    fn flip(mut d: Descriptor, bits: usize) -> Descriptor {
        for b in 0..bits {
            d[b / 8] ^= 1 << (b % 8);
        }
        d
    }

    #[test]
    fn guided_search_takes_the_closest_descriptor_in_the_window() {
        let kps = vec![
            KeyPoint { u: 100.0, v: 100.0, level: 0, angle: 10.0, response: 1.0 },
            KeyPoint { u: 104.0, v: 101.0, level: 0, angle: 10.0, response: 1.0 },
            KeyPoint { u: 300.0, v: 100.0, level: 0, angle: 10.0, response: 1.0 },
        ];
        let descs = vec![flip(desc(1), 30), flip(desc(1), 5), desc(1)];
        let f = Frame::new(
            0,
            0.0,
            Features { keypoints: kps, descriptors: descs },
            &DepthImage::new(640, 480),
            0.1,
            10.0,
            &[1.0, 1.2],
        );
        let p = Projected {
            id: 7,
            uv: Vector2::new(102.0, 100.0),
            radius: 8.0,
            min_level: 0,
            max_level: 1,
            desc: desc(1),
            angle: None,
        };
        let mut m = Matches::new(3);
        // The exact copy at u=300 is outside the window; keypoint 1 (5 bits off) wins over keypoint 0.
        assert_eq!(search_projected(&f, &[p], TH_HIGH, 1.0, false, &mut m), 1);
        assert_eq!(m.point, vec![None, Some(7), None]);
        assert_eq!(m.dist[1], 5);
        // An ambiguous pair fails a strict ratio test.
        let mut m = Matches::new(3);
        let p2 = Projected { desc: flip(desc(1), 17), ..p };
        assert_eq!(search_projected(&f, &[p2], TH_HIGH, 0.5, false, &mut m), 0);
    }

    #[test]
    fn exhaustive_matching_is_one_to_one() {
        let train: Vec<Descriptor> = (0..50).map(desc).collect();
        let mut query: Vec<Descriptor> = (0..50).rev().map(|i| flip(desc(i), 8)).collect();
        // A second query close to train[3] but farther than the first: train[3] goes to the closer one only.
        query.push(flip(desc(3), 20));
        let m = match_exhaustive(&query, &train, TH_LOW, 0.8);
        assert_eq!(m.len(), 50);
        for (q, t) in m {
            assert_eq!(q, 49 - t);
        }
    }
}
