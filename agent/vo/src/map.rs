//! The local map of one epoch: keyframes and the 3D points they observe, in the odom frame.
//!
//! Points are born from a keyframe's keypoints that have a depth and no point yet. Each later keyframe that
//! matches a point adds an observation; with depth, that observation is a 3D measurement too, and the
//! point's position becomes the precision-weighted mean of its measurements (the depth error of
//! structured-light and time-of-flight sensors grows with the square of the distance, so the weight is
//! 1/z^4). The representative descriptor is the observation descriptor with the least median distance to
//! the others (robust to one bad observation). Points on probation are culled when they are found in
//! too few of the frames that should have seen them, or when no second keyframe confirms them.

use std::collections::BTreeMap;

use nalgebra::{Isometry3, Point3, Vector3};

use crate::camera::Pinhole;
use crate::orb::{Descriptor, KeyPoint, hamming};

pub type PointId = u32;
pub type KfId = u32;

#[derive(Debug, Clone)]
pub struct MapPoint {
    /// Position in the odom frame.
    pub pos: Vector3<f64>,
    pub desc: Descriptor,
    /// Mean viewing direction (unit vector from the observing cameras to the point).
    pub normal: Vector3<f64>,
    /// Distance range over which the point's scale-invariant appearance is expected to be detectable.
    pub d_min: f64,
    pub d_max: f64,
    /// Keyframes that observe the point and the keypoint index there.
    pub obs: Vec<(KfId, u32)>,
    pub first_kf: KfId,
    /// Frames in whose view the point was predicted to be, and those that matched it.
    pub visible: u32,
    pub found: u32,
    /// Accumulated weight of the fused position.
    weight: f64,
    /// Last frame that put the point into its local map (avoids duplicates while gathering).
    pub last_local: usize,
    /// Last frame that matched the point (it is then not searched again in that frame).
    pub last_matched: usize,
}

impl MapPoint {
    pub fn found_ratio(&self) -> f64 {
        if self.visible == 0 { 1.0 } else { self.found as f64 / self.visible as f64 }
    }
}

#[derive(Debug, Clone)]
pub struct KeyFrame {
    pub id: KfId,
    /// Index of the frame in the replayed sequence.
    pub frame_index: usize,
    pub stamp: f64,
    pub t_odom_cam: Isometry3<f64>,
    pub keypoints: Vec<KeyPoint>,
    pub descriptors: Vec<Descriptor>,
    pub depth: Vec<f32>,
    pub points: Vec<Option<PointId>>,
}

impl KeyFrame {
    pub fn n_points(&self) -> usize {
        self.points.iter().filter(|p| p.is_some()).count()
    }
}

/// Map settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MapConfig {
    pub cam: Pinhole,
    /// Scales of the ORB pyramid levels.
    pub n_levels: usize,
    pub scale_factor: f64,
    /// Fuse repeated depth measurements into the point position.
    pub fuse_positions: bool,
    /// Minimum found / visible ratio of a point on probation.
    pub min_found_ratio: f64,
    /// Keyframes after creation by which a point must have been seen by at least `min_observations`.
    pub probation_keyframes: u32,
    pub min_observations: usize,
}

#[derive(Debug, Clone)]
pub struct Map {
    cfg: MapConfig,
    points: Vec<Option<MapPoint>>,
    free: Vec<PointId>,
    keyframes: BTreeMap<KfId, KeyFrame>,
    next_kf: KfId,
    recent: Vec<PointId>,
    n_points: usize,
}

impl Map {
    pub fn new(cfg: MapConfig) -> Self {
        Self {
            cfg,
            points: Vec::new(),
            free: Vec::new(),
            keyframes: BTreeMap::new(),
            next_kf: 0,
            recent: Vec::new(),
            n_points: 0,
        }
    }

    pub fn config(&self) -> &MapConfig {
        &self.cfg
    }

    pub fn n_points(&self) -> usize {
        self.n_points
    }

    pub fn n_keyframes(&self) -> usize {
        self.keyframes.len()
    }

    #[inline]
    pub fn point(&self, id: PointId) -> Option<&MapPoint> {
        self.points.get(id as usize).and_then(|p| p.as_ref())
    }

    #[inline]
    pub fn point_mut(&mut self, id: PointId) -> Option<&mut MapPoint> {
        self.points.get_mut(id as usize).and_then(|p| p.as_mut())
    }

    pub fn keyframe(&self, id: KfId) -> Option<&KeyFrame> {
        self.keyframes.get(&id)
    }

    pub fn keyframes(&self) -> impl DoubleEndedIterator<Item = &KeyFrame> {
        self.keyframes.values()
    }

    pub fn last_keyframe(&self) -> Option<&KeyFrame> {
        self.keyframes.values().next_back()
    }

    /// Adds a keyframe (its `id` and `points` are overwritten) and returns its id.
    pub fn add_keyframe(&mut self, mut kf: KeyFrame) -> KfId {
        let id = self.next_kf;
        self.next_kf += 1;
        kf.id = id;
        kf.points = vec![None; kf.keypoints.len()];
        self.keyframes.insert(id, kf);
        id
    }

    /// Predicted pyramid level of a point seen from `dist` metres.
    pub fn predict_level(&self, p: &MapPoint, dist: f64) -> u8 {
        let l = ((p.d_max / dist).ln() / self.cfg.scale_factor.ln()).ceil();
        l.clamp(0.0, (self.cfg.n_levels - 1) as f64) as u8
    }

    /// Creates a point at `pos` (odom) observed by keypoint `idx` of keyframe `kf`.
    pub fn create_point(&mut self, kf: KfId, idx: usize, pos: Vector3<f64>) -> Option<PointId> {
        let k = self.keyframes.get(&kf)?;
        let desc = k.descriptors[idx];
        let z = k.depth[idx].max(0.1) as f64;
        let point = MapPoint {
            pos,
            desc,
            normal: Vector3::z(),
            d_min: 0.0,
            d_max: 0.0,
            obs: vec![(kf, idx as u32)],
            first_kf: kf,
            visible: 1,
            found: 1,
            weight: 1.0 / (z * z * z * z),
            last_local: usize::MAX,
            last_matched: usize::MAX,
        };
        let id = match self.free.pop() {
            Some(id) => {
                self.points[id as usize] = Some(point);
                id
            }
            None => {
                self.points.push(Some(point));
                (self.points.len() - 1) as PointId
            }
        };
        self.n_points += 1;
        if let Some(k) = self.keyframes.get_mut(&kf) {
            k.points[idx] = Some(id);
        }
        self.update_geometry(id);
        self.recent.push(id);
        Some(id)
    }

    /// Records that keypoint `idx` of keyframe `kf` observes point `id`. A keypoint with depth also
    /// refines the point position (when fusion is on).
    pub fn add_observation(&mut self, id: PointId, kf: KfId, idx: usize) {
        let Some(k) = self.keyframes.get_mut(&kf) else { return };
        if k.points[idx].is_some() {
            return;
        }
        let Some(p) = self.points.get_mut(id as usize).and_then(|p| p.as_mut()) else { return };
        if p.obs.iter().any(|&(o, _)| o == kf) {
            return;
        }
        k.points[idx] = Some(id);
        p.obs.push((kf, idx as u32));
        let z = k.depth[idx] as f64;
        if self.cfg.fuse_positions && z > 0.0 {
            if let Some(m) = self.measured_position(kf, idx) {
                let w = 1.0 / (z * z * z * z);
                let p = self.points[id as usize].as_mut().unwrap_or_else(|| unreachable!());
                p.pos = (p.pos * p.weight + m * w) / (p.weight + w);
                p.weight += w;
            }
        }
        self.update_descriptor(id);
        self.update_geometry(id);
    }

    /// Position measured by keypoint `idx` of keyframe `kf` from its depth, in odom.
    fn measured_position(&self, kf: KfId, idx: usize) -> Option<Vector3<f64>> {
        let k = self.keyframes.get(&kf)?;
        let z = k.depth[idx] as f64;
        if z <= 0.0 {
            return None;
        }
        let kp = &k.keypoints[idx];
        let p_cam = self.cfg.cam.backproject(kp.u as f64, kp.v as f64, z);
        Some((k.t_odom_cam * Point3::from(p_cam)).coords)
    }

    /// Recomputes the representative descriptor: the observation descriptor with the least median distance to
    /// the other observations.
    fn update_descriptor(&mut self, id: PointId) {
        let Some(p) = self.point(id) else { return };
        let descs: Vec<Descriptor> = p
            .obs
            .iter()
            .rev()
            .take(12)
            .filter_map(|&(kf, i)| self.keyframes.get(&kf).map(|k| k.descriptors[i as usize]))
            .collect();
        if descs.len() < 3 {
            if let (Some(d), Some(p)) = (descs.first().copied(), self.point_mut(id))
                && descs.len() == 1
            {
                p.desc = d;
            }
            return;
        }
        let mut best = (u32::MAX, 0usize);
        for (i, a) in descs.iter().enumerate() {
            let mut d: Vec<u32> = descs.iter().map(|b| hamming(a, b)).collect();
            d.sort_unstable();
            let median = d[(d.len() - 1) / 2];
            if median < best.0 {
                best = (median, i);
            }
        }
        let d = descs[best.1];
        if let Some(p) = self.point_mut(id) {
            p.desc = d;
        }
    }

    /// Mean viewing direction and the scale-invariance distance range.
    fn update_geometry(&mut self, id: PointId) {
        let Some(p) = self.point(id) else { return };
        let mut normal = Vector3::zeros();
        for &(kf, _) in &p.obs {
            if let Some(k) = self.keyframes.get(&kf) {
                let d = p.pos - k.t_odom_cam.translation.vector;
                let n = d.norm();
                if n > 1e-9 {
                    normal += d / n;
                }
            }
        }
        let reference = p.obs.iter().find_map(|&(kf, i)| self.keyframes.get(&kf).map(|k| (k, i as usize)));
        let Some((k, i)) = reference else { return };
        let dist = (p.pos - k.t_odom_cam.translation.vector).norm();
        let level = k.keypoints[i].level as i32;
        let s = self.cfg.scale_factor;
        let d_max = dist * s.powi(level);
        let d_min = d_max / s.powi(self.cfg.n_levels as i32 - 1);
        let pm = self.point_mut(id).unwrap_or_else(|| unreachable!());
        if normal.norm() > 1e-9 {
            pm.normal = normal.normalize();
        }
        pm.d_max = d_max;
        pm.d_min = d_min;
    }

    /// Removes a point and every reference to it.
    pub fn erase_point(&mut self, id: PointId) {
        let Some(p) = self.points.get_mut(id as usize).and_then(|p| p.take()) else { return };
        for (kf, i) in p.obs {
            if let Some(k) = self.keyframes.get_mut(&kf)
                && k.points[i as usize] == Some(id)
            {
                k.points[i as usize] = None;
            }
        }
        self.free.push(id);
        self.n_points -= 1;
    }

    /// Merges point `old` into `new` (duplicates found by fusion): `new` takes over the observations.
    pub fn replace_point(&mut self, old: PointId, new: PointId) {
        if old == new || self.point(new).is_none() {
            return;
        }
        let Some(p) = self.points.get_mut(old as usize).and_then(|p| p.take()) else { return };
        self.free.push(old);
        self.n_points -= 1;
        for &(kf, i) in &p.obs {
            if let Some(k) = self.keyframes.get_mut(&kf)
                && k.points[i as usize] == Some(old)
            {
                k.points[i as usize] = None;
            }
        }
        if let Some(n) = self.point_mut(new) {
            n.visible += p.visible;
            n.found += p.found;
        }
        for (kf, i) in p.obs {
            self.add_observation(new, kf, i as usize);
        }
    }

    /// Culls points on probation that the latest keyframe `current` shows to be unreliable.
    pub fn cull_recent(&mut self, current: KfId) {
        let recent = std::mem::take(&mut self.recent);
        let mut keep = Vec::with_capacity(recent.len());
        for id in recent {
            let Some(p) = self.point(id) else { continue };
            let age = current.saturating_sub(p.first_kf);
            if p.found_ratio() < self.cfg.min_found_ratio
                || (age >= self.cfg.probation_keyframes && p.obs.len() < self.cfg.min_observations)
            {
                self.erase_point(id);
            } else if age < self.cfg.probation_keyframes + 1 {
                keep.push(id);
            }
        }
        self.recent = keep;
    }

    /// Drops the oldest keyframes beyond `max` together with their observations; points nobody observes
    /// any more are removed. Tracking only ever looks at recent keyframes, and the server keeps the rest.
    pub fn limit_keyframes(&mut self, max: usize) {
        while self.keyframes.len() > max {
            let Some((&id, _)) = self.keyframes.iter().next() else { break };
            let Some(kf) = self.keyframes.remove(&id) else { break };
            for pid in kf.points.into_iter().flatten() {
                let orphan = match self.point_mut(pid) {
                    Some(p) => {
                        p.obs.retain(|&(k, _)| k != id);
                        p.obs.is_empty()
                    }
                    None => false,
                };
                if orphan {
                    self.erase_point(pid);
                }
            }
        }
    }
}
