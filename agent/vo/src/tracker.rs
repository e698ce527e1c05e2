//! Frame-to-local-map RGB-D tracking (after ORB-SLAM2's tracking thread, run synchronously).
//!
//! Per frame:
//! 1. Predict the pose with a constant-velocity model and match the previous frame's map points inside
//!    small windows around their predicted positions (with a rotation-consistency check); optimise the pose.
//! 2. If that fails, match the frame exhaustively against the reference keyframe's points and solve PnP
//!    with RANSAC.
//! 3. Gather the local map (the keyframes that share the most points with the frame, and their points),
//!    project every point that should be visible, match in small windows, optimise again. Enough inliers
//!    mean the frame is tracked.
//! 4. Decide on a keyframe: few tracked points relative to the reference keyframe, or too few close
//!    points. A keyframe adds observations to the points it tracks, creates points from its unmatched
//!    keypoints with depth, fuses duplicates with the local map, and culls points on probation.
//!
//! When tracking fails the tracker is lost: every following frame tries to relocalise against the most
//! recent keyframes (exhaustive matching + PnP RANSAC + local map). After `max_lost_frames` frames it gives
//! up and starts a new epoch: a fresh map whose first keyframe is placed at the last pose the old epoch
//! knew. The two odom frames are unrelated as far as the server is concerned (it links epochs by loop
//! closure); placing the new one there keeps an offline trajectory continuous.

use nalgebra::{Isometry3, Point3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

use crate::VoError;
use crate::camera::Pinhole;
use crate::frame::{DepthImage, Frame};
use crate::map::{KeyFrame, KfId, Map, MapConfig, PointId};
use crate::matcher::{Matches, Projected, TH_HIGH, TH_LOW, match_exhaustive, search_projected};
use crate::optim::{CHI2_MONO, CHI2_STEREO, Observation, PoseOptConfig, optimise_pose};
use crate::orb::{OrbConfig, OrbExtractor};
use crate::pnp::{PnpConfig, pnp_ransac};

/// Tracking settings (the VO configuration file; see `configs/vo.toml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    pub orb: OrbConfig,
    /// Baseline of the virtual stereo pair that turns depth into a third reprojection residual, metres.
    pub virtual_baseline: f64,
    /// Depth noise model `sigma_z = depth_noise * z^2` (1/m): the weight of measured depth in tracking.
    pub depth_noise: f64,
    /// Points closer than this many baselines count as "close" (well-measured) for keyframe decisions
    /// and point creation.
    pub close_depth_baselines: f64,
    /// Keypoints with depth needed to start a map.
    pub init_min_points: usize,
    /// Search window around a previous-frame point's prediction, pixels at level 0.
    pub frame_window: f64,
    /// Search window around a local-map point's prediction, pixels at level 0.
    pub map_window: f64,
    /// Matches needed from the motion-model step before the pose is optimised.
    pub min_motion_matches: usize,
    /// Inliers after the local-map step for a frame to count as tracked.
    pub min_inliers: usize,
    /// Inliers needed to accept a relocalisation (stricter: a wrong one corrupts the map).
    pub min_reloc_inliers: usize,
    /// Keyframes in the local map.
    pub local_keyframes: usize,
    /// Most recent keyframes tried when relocalising.
    pub reloc_keyframes: usize,
    /// Frames without tracking after which a new epoch starts.
    pub max_lost_frames: usize,
    /// Insert a keyframe when the frame tracks fewer than this fraction of the reference keyframe's points.
    pub keyframe_ratio: f64,
    /// Insert a keyframe at least this often (frames), if the frame adds anything.
    pub keyframe_max_interval: usize,
    /// Keyframes kept in memory (the oldest are dropped with their observations).
    pub max_keyframes: usize,
    /// Fuse repeated depth measurements into map point positions.
    pub fuse_positions: bool,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            orb: OrbConfig::default(),
            virtual_baseline: 0.08,
            depth_noise: 0.004,
            close_depth_baselines: 40.0,
            init_min_points: 150,
            frame_window: 10.0,
            map_window: 3.0,
            min_motion_matches: 20,
            min_inliers: 30,
            min_reloc_inliers: 50,
            local_keyframes: 12,
            reloc_keyframes: 10,
            max_lost_frames: 30,
            keyframe_ratio: 0.75,
            keyframe_max_interval: 30,
            max_keyframes: 300,
            fuse_positions: true,
        }
    }
}

impl TrackerConfig {
    pub fn validate(&self) -> Result<(), VoError> {
        self.orb.validate()?;
        let bad = |m: &str| Err(VoError::Config(m.to_string()));
        if !(self.virtual_baseline > 0.0 && self.virtual_baseline.is_finite()) {
            return bad("virtual_baseline must be positive");
        }
        if !(self.depth_noise > 0.0 && self.depth_noise.is_finite()) {
            return bad("depth_noise must be positive");
        }
        if !(self.frame_window > 0.0 && self.map_window > 0.0) {
            return bad("search windows must be positive");
        }
        if !(0.0..=1.0).contains(&self.keyframe_ratio) {
            return bad("keyframe_ratio must be in [0, 1]");
        }
        if self.min_inliers < 6 || self.min_reloc_inliers < self.min_inliers {
            return bad("need 6 <= min_inliers <= min_reloc_inliers");
        }
        if self.local_keyframes == 0 || self.reloc_keyframes == 0 || self.max_keyframes < 2 {
            return bad("local_keyframes, reloc_keyframes must be positive and max_keyframes >= 2");
        }
        Ok(())
    }
}

/// Tracking state after a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackState {
    /// No map yet (too few keypoints with depth so far in this epoch).
    NotInitialised,
    /// The frame started a map (its pose is the epoch's origin pose).
    Initialised,
    /// Tracked with the motion model.
    Tracked,
    /// Tracked after the motion model failed, by PnP against the reference keyframe.
    TrackedPnp,
    /// Relocalised against a recent keyframe after being lost.
    Relocalised,
    /// Not tracked; the pose written is the last known one.
    Lost,
}

impl TrackState {
    /// Whether the frame's pose was measured.
    pub fn is_tracked(self) -> bool {
        matches!(self, Self::Initialised | Self::Tracked | Self::TrackedPnp | Self::Relocalised)
    }
}

/// Outcome of one frame.
#[derive(Debug, Clone)]
pub struct FrameResult {
    pub index: usize,
    pub stamp: f64,
    pub epoch: u32,
    pub t_odom_cam: Isometry3<f64>,
    pub state: TrackState,
    /// Id of the keyframe made from this frame, if one was.
    pub keyframe: Option<KfId>,
    pub n_features: usize,
    pub n_inliers: usize,
}

/// A keyframe as it was when created (for `--keyframes` and the link to the server).
#[derive(Debug, Clone)]
pub struct KeyframeRecord {
    pub epoch: u32,
    pub id: KfId,
    pub frame_index: usize,
    pub stamp: f64,
    pub t_odom_cam: Isometry3<f64>,
    pub n_points: usize,
}

/// The tracked previous frame.
struct LastFrame {
    frame: Frame,
    t_cam_odom: Isometry3<f64>,
    matches: Matches,
}

pub struct Tracker {
    cfg: TrackerConfig,
    cam: Pinhole,
    depth_min: f64,
    depth_max: f64,
    extractor: OrbExtractor,
    scales: Vec<f64>,
    inv_sigma2: Vec<f64>,
    /// 1 / sigma^2 of the virtual right coordinate (from the depth noise model).
    inv_sigma2_r: f64,
    pose_cfg: PoseOptConfig,
    map: Map,
    epoch: u32,
    initialised: bool,
    lost_frames: usize,
    last: Option<LastFrame>,
    /// T_last_cam_prev^-1-style increment: `T_cam_odom(k) * T_cam_odom(k-1)^-1`.
    velocity: Option<Isometry3<f64>>,
    /// Last measured pose (written for lost frames, and the origin of a new epoch).
    t_odom_cam_last: Isometry3<f64>,
    reference_kf: Option<KfId>,
    last_kf_frame: usize,
    last_reloc_frame: Option<usize>,
    keyframes: Vec<KeyframeRecord>,
}

impl Tracker {
    /// A tracker for `cam` images whose depth is trusted within `[depth_min, depth_max]` metres.
    pub fn new(cfg: TrackerConfig, cam: Pinhole, depth_min: f64, depth_max: f64) -> Result<Self, VoError> {
        cfg.validate()?;
        if !(depth_min >= 0.0 && depth_max > depth_min) {
            return Err(VoError::Config(format!("bad depth range [{depth_min}, {depth_max}]")));
        }
        let extractor = OrbExtractor::new(cfg.orb.clone(), cam.width, cam.height)?;
        let scales = cfg.orb.scales();
        let inv_sigma2 = scales.iter().map(|s| 1.0 / (s * s)).collect();
        let pose_cfg = PoseOptConfig::new(&cam, cfg.virtual_baseline);
        let sigma_r = pose_cfg.bf * cfg.depth_noise;
        let inv_sigma2_r = 1.0 / (sigma_r * sigma_r);
        let map = Map::new(Self::map_config(&cfg, cam));
        Ok(Self {
            cfg,
            cam,
            depth_min,
            depth_max,
            extractor,
            scales,
            inv_sigma2,
            inv_sigma2_r,
            pose_cfg,
            map,
            epoch: 0,
            initialised: false,
            lost_frames: 0,
            last: None,
            velocity: None,
            t_odom_cam_last: Isometry3::identity(),
            reference_kf: None,
            last_kf_frame: 0,
            last_reloc_frame: None,
            keyframes: Vec::new(),
        })
    }

    fn map_config(cfg: &TrackerConfig, cam: Pinhole) -> MapConfig {
        MapConfig {
            cam,
            n_levels: cfg.orb.n_levels,
            scale_factor: cfg.orb.scale_factor,
            fuse_positions: cfg.fuse_positions,
            min_found_ratio: 0.25,
            probation_keyframes: 2,
            min_observations: 2,
        }
    }

    pub fn config(&self) -> &TrackerConfig {
        &self.cfg
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    pub fn epoch(&self) -> u32 {
        self.epoch
    }

    /// Every keyframe made so far, over all epochs, as created.
    pub fn keyframes(&self) -> &[KeyframeRecord] {
        &self.keyframes
    }

    /// Extracts features (outside `mask`, non-zero = forbidden) and tracks one frame. `gray` is the 8-bit
    /// grey image, row-major; `depth` is registered to it (already invalidated inside the mask by the caller).
    pub fn track(
        &mut self,
        index: usize,
        stamp: f64,
        gray: &[u8],
        depth: &DepthImage,
        mask: Option<&[u8]>,
    ) -> Result<FrameResult, VoError> {
        let (w, h) = (self.cam.width, self.cam.height);
        if depth.width as usize != w || depth.height as usize != h {
            return Err(VoError::ImageSize {
                got_w: depth.width as usize,
                got_h: depth.height as usize,
                want_w: w,
                want_h: h,
            });
        }
        let features = self.extractor.extract(gray, mask)?;
        let frame = Frame::new(index, stamp, features, depth, self.depth_min, self.depth_max, &self.scales);
        Ok(self.track_frame(frame))
    }

    /// Tracks a frame whose features are already extracted.
    pub fn track_frame(&mut self, frame: Frame) -> FrameResult {
        let n_features = frame.len();
        let (index, stamp) = (frame.index, frame.stamp);
        let result = |state, t_odom_cam, keyframe, n_inliers, epoch| FrameResult {
            index,
            stamp,
            epoch,
            t_odom_cam,
            state,
            keyframe,
            n_features,
            n_inliers,
        };
        if !self.initialised {
            return match self.initialise(frame) {
                Some(kf) => result(TrackState::Initialised, self.t_odom_cam_last, Some(kf), 0, self.epoch),
                None => result(TrackState::NotInitialised, self.t_odom_cam_last, None, 0, self.epoch),
            };
        }
        let lost = self.last.is_none();
        let attempt = if lost {
            self.relocalise(&frame).map(|(t, m)| (t, m, TrackState::Relocalised))
        } else {
            self.track_motion_model(&frame)
                .map(|(t, m)| (t, m, TrackState::Tracked))
                .or_else(|| self.track_reference(&frame).map(|(t, m)| (t, m, TrackState::TrackedPnp)))
        };
        let tracked = attempt.and_then(|(t, m, state)| {
            let recently_relocalised =
                state == TrackState::Relocalised || self.last_reloc_frame.is_some_and(|r| frame.index < r + 30);
            let need = if recently_relocalised { self.cfg.min_reloc_inliers } else { self.cfg.min_inliers };
            let (t, m, n) = self.track_local_map(&frame, t, m, recently_relocalised);
            (n >= need).then_some((t, m, n, state))
        });
        match tracked {
            Some((t_cam_odom, matches, n, state)) => {
                if state == TrackState::Relocalised {
                    self.last_reloc_frame = Some(frame.index);
                }
                self.lost_frames = 0;
                let t_odom_cam = t_cam_odom.inverse();
                self.velocity = self.last.as_ref().map(|l| {
                    let mut v = t_cam_odom * l.t_cam_odom.inverse();
                    v.rotation.renormalize();
                    v
                });
                self.t_odom_cam_last = t_odom_cam;
                let kf = if self.need_keyframe(&frame, &matches, n) {
                    Some(self.create_keyframe(&frame, &t_cam_odom, &matches))
                } else {
                    None
                };
                // After a keyframe the next frame is matched against its new points too.
                let matches = match kf {
                    Some(kf) => self.keyframe_matches(kf),
                    None => matches,
                };
                self.last = Some(LastFrame { frame, t_cam_odom, matches });
                result(state, t_odom_cam, kf, n, self.epoch)
            }
            None => {
                self.last = None;
                self.velocity = None;
                self.lost_frames += 1;
                if self.lost_frames > self.cfg.max_lost_frames {
                    self.start_epoch();
                    if let Some(kf) = self.initialise(frame) {
                        return result(TrackState::Initialised, self.t_odom_cam_last, Some(kf), 0, self.epoch);
                    }
                }
                result(TrackState::Lost, self.t_odom_cam_last, None, 0, self.epoch)
            }
        }
    }

    /// A new, empty map (a new odom frame) placed at the last known pose.
    fn start_epoch(&mut self) {
        self.epoch += 1;
        self.map = Map::new(Self::map_config(&self.cfg, self.cam));
        self.initialised = false;
        self.last = None;
        self.velocity = None;
        self.reference_kf = None;
        self.lost_frames = 0;
        self.last_reloc_frame = None;
    }

    fn initialise(&mut self, frame: Frame) -> Option<KfId> {
        if frame.n_with_depth() < self.cfg.init_min_points {
            return None;
        }
        let t_cam_odom = self.t_odom_cam_last.inverse();
        let matches = Matches::new(frame.len());
        let kf = self.create_keyframe(&frame, &t_cam_odom, &matches);
        self.initialised = true;
        self.lost_frames = 0;
        let kf_matches = self.keyframe_matches(kf);
        self.last = Some(LastFrame { frame, t_cam_odom, matches: kf_matches });
        Some(kf)
    }

    /// The keyframe's point associations as a frame match list.
    fn keyframe_matches(&self, kf: KfId) -> Matches {
        let Some(k) = self.map.keyframe(kf) else { return Matches::new(0) };
        let mut m = Matches::new(k.points.len());
        for (i, p) in k.points.iter().enumerate() {
            if p.is_some() {
                m.point[i] = *p;
                m.dist[i] = 0;
            }
        }
        m
    }

    fn level_window(&self, level: u8, base: f64) -> f64 {
        base * self.scales[level as usize]
    }

    fn observation(&self, frame: &Frame, i: usize, pos: Vector3<f64>) -> Observation {
        let k = &frame.keypoints[i];
        Observation {
            p_odom: pos,
            uv: Vector2::new(k.u as f64, k.v as f64),
            depth: frame.depth[i] as f64,
            inv_sigma2: self.inv_sigma2[k.level as usize],
            inv_sigma2_r: self.inv_sigma2_r,
        }
    }

    /// Optimises the pose against the current matches and drops the outliers. Returns the inlier count.
    fn optimise(&self, frame: &Frame, t_cam_odom: &mut Isometry3<f64>, matches: &mut Matches) -> usize {
        let mut idx = Vec::new();
        let mut obs = Vec::new();
        for (i, p) in matches.point.iter().enumerate() {
            if let Some(pos) = p.and_then(|id| self.map.point(id)).map(|mp| mp.pos) {
                idx.push(i);
                obs.push(self.observation(frame, i, pos));
            }
        }
        for (i, p) in matches.point.iter_mut().enumerate() {
            if p.is_some_and(|id| self.map.point(id).is_none()) {
                *p = None;
                matches.dist[i] = u32::MAX;
            }
        }
        if obs.len() < 6 {
            return 0;
        }
        let mut outlier = vec![false; obs.len()];
        let n = optimise_pose(&self.cam, &self.pose_cfg, t_cam_odom, &obs, &mut outlier);
        for (k, &i) in idx.iter().enumerate() {
            if outlier[k] {
                matches.clear(i);
            }
        }
        n
    }

    fn track_motion_model(&mut self, frame: &Frame) -> Option<(Isometry3<f64>, Matches)> {
        let last = self.last.as_ref()?;
        let mut t = match &self.velocity {
            Some(v) => v * last.t_cam_odom,
            None => last.t_cam_odom,
        };
        let mut projected = Vec::new();
        let mut levels = Vec::new();
        for (i, p) in last.matches.point.iter().enumerate() {
            let Some(id) = *p else { continue };
            let Some(mp) = self.map.point(id) else { continue };
            let pc = t * Point3::from(mp.pos);
            let Some(uv) = self.cam.project(&pc.coords) else { continue };
            if !self.cam.contains(&uv, 0.0) {
                continue;
            }
            let k = &last.frame.keypoints[i];
            levels.push(k.level);
            projected.push(Projected {
                id,
                uv,
                radius: 0.0,
                min_level: k.level.saturating_sub(1),
                max_level: k.level + 1,
                // The map point's representative descriptor (the most typical of its observations), as the
                // local-map search uses: one odd observation in the last frame does not decide the match.
                desc: mp.desc,
                angle: Some(k.angle),
            });
        }
        let mut matches = Matches::new(frame.len());
        for widen in [1.0, 2.0] {
            for (p, &l) in projected.iter_mut().zip(&levels) {
                p.radius = self.level_window(l, self.cfg.frame_window) * widen;
            }
            matches = Matches::new(frame.len());
            search_projected(frame, &projected, 64, 0.9, true, &mut matches);
            if matches.count() >= self.cfg.min_motion_matches {
                break;
            }
        }
        if matches.count() < self.cfg.min_motion_matches {
            return None;
        }
        let n = self.optimise(frame, &mut t, &mut matches);
        (n >= 10).then_some((t, matches))
    }

    /// PnP RANSAC of the frame against one keyframe's points. Returns the pose and the inlier matches.
    fn pnp_against(&self, frame: &Frame, kf: KfId) -> Option<(Isometry3<f64>, Matches)> {
        let k = self.map.keyframe(kf)?;
        let mut ids = Vec::new();
        let mut descs = Vec::new();
        for (i, p) in k.points.iter().enumerate() {
            if let Some(id) = p
                && self.map.point(*id).is_some()
            {
                ids.push(*id);
                descs.push(k.descriptors[i]);
            }
        }
        if ids.len() < 20 {
            return None;
        }
        let pairs = match_exhaustive(&frame.descriptors, &descs, TH_LOW + 14, 0.8);
        if pairs.len() < 15 {
            return None;
        }
        let pts: Vec<Vector3<f64>> = pairs.iter().filter_map(|&(_, t)| self.map.point(ids[t]).map(|p| p.pos)).collect();
        if pts.len() != pairs.len() {
            return None;
        }
        let uvs: Vec<Vector2<f64>> = pairs
            .iter()
            .map(|&(q, _)| Vector2::new(frame.keypoints[q].u as f64, frame.keypoints[q].v as f64))
            .collect();
        let (mut t, inliers) = pnp_ransac(&self.cam, &pts, &uvs, &PnpConfig::default()).ok().flatten()?;
        let mut matches = Matches::new(frame.len());
        for &j in &inliers {
            let (q, ti) = pairs[j];
            matches.point[q] = Some(ids[ti]);
            matches.dist[q] = 0;
        }
        let n = self.optimise(frame, &mut t, &mut matches);
        (n >= 15).then_some((t, matches))
    }

    fn track_reference(&mut self, frame: &Frame) -> Option<(Isometry3<f64>, Matches)> {
        let kf = self.reference_kf?;
        self.pnp_against(frame, kf)
    }

    fn relocalise(&mut self, frame: &Frame) -> Option<(Isometry3<f64>, Matches)> {
        let recent: Vec<KfId> = self.map.keyframes().rev().take(self.cfg.reloc_keyframes).map(|k| k.id).collect();
        let mut best: Option<(Isometry3<f64>, Matches, usize)> = None;
        for kf in recent {
            if let Some((t, m)) = self.pnp_against(frame, kf) {
                let n = m.count();
                if best.as_ref().is_none_or(|b| n > b.2) {
                    best = Some((t, m, n));
                }
                if n >= self.cfg.min_reloc_inliers {
                    break;
                }
            }
        }
        best.map(|(t, m, _)| (t, m))
    }

    /// Local keyframes: those sharing the most points with the current matches, plus the reference.
    fn local_keyframes(&self, matches: &Matches) -> Vec<KfId> {
        let mut count: std::collections::HashMap<KfId, usize> = std::collections::HashMap::new();
        for id in matches.point.iter().flatten() {
            if let Some(p) = self.map.point(*id) {
                for &(kf, _) in &p.obs {
                    *count.entry(kf).or_default() += 1;
                }
            }
        }
        let mut v: Vec<(KfId, usize)> = count.into_iter().collect();
        v.sort_unstable_by(|a, b| b.1.cmp(&a.1).then(b.0.cmp(&a.0)));
        let mut out: Vec<KfId> = v.into_iter().take(self.cfg.local_keyframes).map(|(k, _)| k).collect();
        if let Some(r) = self.reference_kf
            && !out.contains(&r)
        {
            out.push(r);
        }
        out
    }

    /// Projects the local map into the frame, matches, and optimises. Returns pose, matches, inliers.
    fn track_local_map(
        &mut self,
        frame: &Frame,
        mut t: Isometry3<f64>,
        mut matches: Matches,
        wide: bool,
    ) -> (Isometry3<f64>, Matches, usize) {
        for id in matches.point.iter().flatten() {
            if let Some(p) = self.map.point_mut(*id) {
                p.last_matched = frame.index;
            }
        }
        let kfs = self.local_keyframes(&matches);
        let centre = t.inverse().translation.vector;
        let window = if wide { 5.0 } else { self.cfg.map_window };
        let mut projected = Vec::new();
        let mut ids: Vec<PointId> = Vec::new();
        for kf in kfs {
            let Some(k) = self.map.keyframe(kf) else { continue };
            ids.extend(k.points.iter().flatten().copied());
        }
        for id in ids {
            let Some(mp) = self.map.point_mut(id) else { continue };
            if mp.last_local == frame.index || mp.last_matched == frame.index {
                continue;
            }
            mp.last_local = frame.index;
            let pc = t * Point3::from(mp.pos);
            let Some(uv) = self.cam.project(&pc.coords) else { continue };
            if !self.cam.contains(&uv, 0.0) {
                continue;
            }
            let view = mp.pos - centre;
            let dist = view.norm();
            if dist < 0.8 * mp.d_min || dist > 1.2 * mp.d_max {
                continue;
            }
            if view.dot(&mp.normal) < 0.5 * dist {
                continue;
            }
            mp.visible += 1;
            let desc = mp.desc;
            let mp = self.map.point(id).unwrap_or_else(|| unreachable!());
            let level = self.map.predict_level(mp, dist);
            projected.push(Projected {
                id,
                uv,
                radius: self.level_window(level, window),
                min_level: level.saturating_sub(1),
                max_level: level + 1,
                desc,
                angle: None,
            });
        }
        search_projected(frame, &projected, TH_HIGH, 0.8, false, &mut matches);
        let n = self.optimise(frame, &mut t, &mut matches);
        for id in matches.point.iter().flatten() {
            if let Some(p) = self.map.point_mut(*id) {
                p.found += 1;
                p.last_matched = frame.index;
            }
        }
        (t, matches, n)
    }

    fn close_depth(&self) -> f64 {
        self.cfg.close_depth_baselines * self.cfg.virtual_baseline
    }

    fn need_keyframe(&self, frame: &Frame, matches: &Matches, n_tracked: usize) -> bool {
        let Some(rk) = self.reference_kf.and_then(|r| self.map.keyframe(r)) else { return true };
        let min_obs = if self.map.n_keyframes() <= 2 { 2 } else { 3 };
        let ref_tracked = rk
            .points
            .iter()
            .flatten()
            .filter(|id| self.map.point(**id).is_some_and(|p| p.obs.len() >= min_obs))
            .count()
            .max(if self.map.n_keyframes() == 1 { rk.n_points() } else { 0 });
        let close = self.close_depth();
        let (mut close_tracked, mut close_untracked) = (0usize, 0usize);
        for (i, &z) in frame.depth.iter().enumerate() {
            if z > 0.0 && (z as f64) < close {
                if matches.point[i].is_some() {
                    close_tracked += 1;
                } else {
                    close_untracked += 1;
                }
            }
        }
        let need_close = close_tracked < 100 && close_untracked > 70;
        let since = frame.index.saturating_sub(self.last_kf_frame);
        let timeout = since >= self.cfg.keyframe_max_interval;
        let few = (n_tracked as f64) < self.cfg.keyframe_ratio * ref_tracked as f64;
        n_tracked > 15 && (few || need_close || (timeout && (n_tracked as f64) < 0.9 * ref_tracked as f64))
    }

    fn create_keyframe(&mut self, frame: &Frame, t_cam_odom: &Isometry3<f64>, matches: &Matches) -> KfId {
        let t_odom_cam = t_cam_odom.inverse();
        let kf = self.map.add_keyframe(KeyFrame {
            id: 0,
            frame_index: frame.index,
            stamp: frame.stamp,
            t_odom_cam,
            keypoints: frame.keypoints.clone(),
            descriptors: frame.descriptors.clone(),
            depth: frame.depth.clone(),
            points: Vec::new(),
        });
        for (i, p) in matches.point.iter().enumerate() {
            if let Some(id) = p {
                self.map.add_observation(*id, kf, i);
            }
        }
        // New points from every unmatched keypoint with depth. Far depths are noisy, but the virtual-stereo
        // residual weighs them accordingly, and there is no triangulation to add points later.
        for i in 0..frame.len() {
            if matches.point[i].is_some() {
                continue;
            }
            if let Some(pc) = frame.point(&self.cam, i) {
                let pos = (t_odom_cam * Point3::from(pc)).coords;
                self.map.create_point(kf, i, pos);
            }
        }
        self.fuse_into_keyframe(kf);
        self.map.cull_recent(kf);
        self.map.limit_keyframes(self.cfg.max_keyframes);
        self.reference_kf = Some(kf);
        self.last_kf_frame = frame.index;
        let n_points = self.map.keyframe(kf).map(|k| k.n_points()).unwrap_or(0);
        self.keyframes.push(KeyframeRecord {
            epoch: self.epoch,
            id: kf,
            frame_index: frame.index,
            stamp: frame.stamp,
            t_odom_cam,
            n_points,
        });
        kf
    }

    /// Projects the local map into a new keyframe and merges duplicates: a keypoint that matches a local
    /// point it does not observe yet either gains that observation or, when it has a point of its own
    /// (a duplicate created earlier), the two points are merged into the better-observed one.
    fn fuse_into_keyframe(&mut self, kf: KfId) {
        let Some(k) = self.map.keyframe(kf) else { return };
        let t_cam_odom = k.t_odom_cam.inverse();
        let centre = k.t_odom_cam.translation.vector;
        let features = crate::orb::Features { keypoints: k.keypoints.clone(), descriptors: k.descriptors.clone() };
        let view =
            Frame::from_parts(k.frame_index, k.stamp, features, k.depth.clone(), self.cam.width, self.cam.height);
        let own: std::collections::HashSet<PointId> = k.points.iter().flatten().copied().collect();
        let mut neighbours = Vec::new();
        {
            let mut m = Matches::new(k.points.len());
            m.point.clone_from(&k.points);
            for kf2 in self.local_keyframes(&m) {
                if kf2 == kf {
                    continue;
                }
                if let Some(k2) = self.map.keyframe(kf2) {
                    neighbours.extend(k2.points.iter().flatten().copied().filter(|id| !own.contains(id)));
                }
            }
        }
        neighbours.sort_unstable();
        neighbours.dedup();
        for id in neighbours {
            let Some(mp) = self.map.point(id) else { continue };
            if mp.obs.iter().any(|&(o, _)| o == kf) {
                continue;
            }
            let pc = t_cam_odom * Point3::from(mp.pos);
            let Some(uv) = self.cam.project(&pc.coords) else { continue };
            if !self.cam.contains(&uv, 0.0) {
                continue;
            }
            let dist = (mp.pos - centre).norm();
            if dist < 0.8 * mp.d_min || dist > 1.2 * mp.d_max || (mp.pos - centre).dot(&mp.normal) < 0.5 * dist {
                continue;
            }
            let level = self.map.predict_level(mp, dist);
            let r = self.level_window(level, 3.0);
            let desc = mp.desc;
            let mut best = (u32::MAX, usize::MAX);
            view.for_each_near(uv.x, uv.y, r, level.saturating_sub(1), level + 1, |i| {
                let kp = &view.keypoints[i];
                let inv_s2 = self.inv_sigma2[kp.level as usize];
                let (eu, ev) = (uv.x - kp.u as f64, uv.y - kp.v as f64);
                let mut chi2 = (eu * eu + ev * ev) * inv_s2;
                let z = view.depth[i] as f64;
                let th = if z > 0.0 {
                    let er = self.pose_cfg.bf / z - self.pose_cfg.bf / pc.z;
                    chi2 += er * er * self.inv_sigma2_r;
                    CHI2_STEREO
                } else {
                    CHI2_MONO
                };
                if chi2 > th {
                    return;
                }
                let d = crate::orb::hamming(&desc, &view.descriptors[i]);
                if d < best.0 {
                    best = (d, i);
                }
            });
            if best.0 > TH_LOW {
                continue;
            }
            let i = best.1;
            let existing = self.map.keyframe(kf).and_then(|k| k.points[i]);
            match existing {
                Some(other) if other != id => {
                    let n_id = self.map.point(id).map(|p| p.obs.len()).unwrap_or(0);
                    let n_other = self.map.point(other).map(|p| p.obs.len()).unwrap_or(0);
                    if n_id >= n_other {
                        self.map.replace_point(other, id);
                    } else {
                        self.map.replace_point(id, other);
                    }
                }
                Some(_) => {}
                None => self.map.add_observation(id, kf, i),
            }
        }
    }
}
