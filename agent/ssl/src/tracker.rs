//! Multi-target tracking on top of the DP-RTF mixture (issue 18): one constant-velocity Kalman filter per source
//! (azimuth and angular rate), fed by the peaks of each frame's own evidence rather than the recursive weights.
//!
//! Why: the mixture weights are a recursive estimate whose memory (~0.5 s with the shipped step) makes a walking
//! talker's peak trail him and makes two close talkers pull one peak between them. The frame's evidence
//! ([`crate::mixture::Mixture::evidence`], the mean feature posterior under a uniform prior) carries only the
//! features' own lag (the 0.2 s cross-PSD smoothing, ~0.1 s); its peaks, interpolated between grid directions,
//! are the measurements. The filter smooths them, carries each source through pauses at its rate, and its rate
//! leads the reported azimuth by the features' lag. Births need a run of measurements at one place, so the
//! scattered maxima that diffuse noise leaves in the evidence give no track.
//!
//! Alternatives measured on the pyroomacoustics scenes (tests/pra.rs; means over the variants):
//! - evidence as the mean of each feature's own posterior (no joint bins): two talkers 35 degrees apart both
//!   found in 11 % of double-talk frames (each pair's lobe is ~60 degrees wide); per-bin joint posteriors: 60 %.
//! - bin temperature 0.6 / 1.0 at prominence 5: two talkers 72 % / 52 %, but 9 / 36 false peaks per second in 5 dB
//!   noise; 0.45 with prominence 6: 64 %, noise unchanged, but af-ssl's own two-talker test (20 / 80 degrees) fell
//!   from 100 % to 61 % of double-talk frames. Kept 0.3 and 5.
//! - weak measurements (prominence 2) feeding existing tracks: two talkers 50 %, but 11.7 false peaks/s in noise.
//! - lead 0.1 s -> 0.15 s: 45 deg/s MAE 4.2 -> 3.8 deg; measurement std 4 -> 10 deg: 3.8 -> 3.2 deg (the
//!   measurements of successive frames are correlated, so a small std overfits their jitter).

use serde::{Deserialize, Serialize};

use crate::geometry::wrap_deg;

/// Constants of the tracker (configs/ssl.toml, `[tracker]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// false: peaks are the mixture weights' local maxima on the grid, as before the tracker (no ids, no rates).
    pub enabled: bool,
    /// tau, the temper of a bin's joint log-likelihood over its pairs in the evidence (1: the pairs taken as
    /// independent; they are not, reverberation makes them agree on wrong directions too).
    pub bin_temperature: f64,
    /// Exponential smoothing of the evidence over updated frames, weight of the new frame in (0, 1].
    pub evidence_smoothing: f64,
    /// A measurement is a local maximum of the smoothed evidence at least this many times uniform (1/D).
    pub min_prominence: f64,
    /// A measurement starts a track only when at least this many times uniform: a weaker one only feeds a
    /// track it falls in the gate of (the quieter of two talkers, a talker in noise).
    pub birth_prominence: f64,
    /// At most this many measurements per frame, the highest first.
    pub max_measurements: usize,
    /// Standard deviation of one frame's measurement, degrees.
    pub measurement_std_deg: f64,
    /// Spectral density of the white angular acceleration driving the rate, deg^2/s^3.
    pub process_noise: f64,
    /// Standard deviation of the rate of a new track, deg/s.
    pub initial_rate_std: f64,
    /// Without a measurement a track's rate decays with this time constant, seconds: through a pause a walker
    /// goes on, but a rate that a run of blended or missed measurements made up (two close talkers taking
    /// turns) must not carry a still talker's track away.
    pub coast_rate_decay_s: f64,
    /// Largest rate a track may take, deg/s.
    pub max_rate_deg_s: f64,
    /// Association gate: a measurement is a track's when within 3 innovation standard deviations, but never
    /// closer than gate_min_deg nor farther than gate_max_deg.
    pub gate_min_deg: f64,
    pub gate_max_deg: f64,
    /// Evidence score: each associated frame adds its measurement's prominence over birth_prominence (at most
    /// one), each frame multiplies it by exp(-hop / score_memory_s).
    pub score_memory_s: f64,
    /// A track is confirmed (reported) once its score reaches this.
    pub confirm_score: f64,
    /// A tentative track is dropped after this long without a measurement, a confirmed one after coast_s
    /// (predicted at its rate meanwhile), and a confirmed one is reported while its last measurement is at most
    /// report_s old.
    pub tentative_timeout_s: f64,
    pub coast_s: f64,
    pub report_s: f64,
    /// Of two tracks closer than this, the weaker is dropped, degrees.
    pub merge_deg: f64,
    /// The reported azimuth is the filter's, predicted this far ahead with its rate: the features lag the
    /// source by about half the cross-PSD smoothing horizon.
    pub lead_s: f64,
    /// At most this many tracks at once.
    pub max_tracks: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            // Off until the masks are re-measured with it (issue 17): on the demo fleet (seed 1) spark1's
            // `ssl+peers` odometry went from 0.0043 to 0.0247 m ATE with it, its talker's pixels no longer masked.
            enabled: false,
            bin_temperature: 0.3,
            evidence_smoothing: 0.3,
            min_prominence: 5.0,
            birth_prominence: 5.0,
            max_measurements: 4,
            measurement_std_deg: 10.0,
            process_noise: 1000.0,
            initial_rate_std: 30.0,
            coast_rate_decay_s: 0.3,
            max_rate_deg_s: 180.0,
            gate_min_deg: 8.0,
            gate_max_deg: 12.0,
            score_memory_s: 0.3,
            confirm_score: 15.0,
            tentative_timeout_s: 0.1,
            coast_s: 1.0,
            report_s: 0.7,
            merge_deg: 8.0,
            lead_s: 0.15,
            max_tracks: 8,
        }
    }
}

impl TrackerConfig {
    pub fn validate(&self) -> Result<(), String> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if !(self.evidence_smoothing > 0.0 && self.evidence_smoothing <= 1.0) {
            return Err(format!("tracker.evidence_smoothing must lie in (0, 1], got {}", self.evidence_smoothing));
        }
        for (name, v) in [
            ("bin_temperature", self.bin_temperature),
            ("measurement_std_deg", self.measurement_std_deg),
            ("process_noise", self.process_noise),
            ("initial_rate_std", self.initial_rate_std),
            ("max_rate_deg_s", self.max_rate_deg_s),
            ("coast_rate_decay_s", self.coast_rate_decay_s),
            ("gate_min_deg", self.gate_min_deg),
            ("gate_max_deg", self.gate_max_deg),
            ("score_memory_s", self.score_memory_s),
        ] {
            if !pos(v) {
                return Err(format!("tracker.{name} must be positive and finite, got {v}"));
            }
        }
        for (name, v) in [
            ("min_prominence", self.min_prominence),
            ("birth_prominence", self.birth_prominence),
            ("confirm_score", self.confirm_score),
            ("tentative_timeout_s", self.tentative_timeout_s),
            ("coast_s", self.coast_s),
            ("report_s", self.report_s),
            ("merge_deg", self.merge_deg),
            ("lead_s", self.lead_s),
        ] {
            if !nonneg(v) {
                return Err(format!("tracker.{name} must be >= 0 and finite, got {v}"));
            }
        }
        if self.gate_min_deg > self.gate_max_deg {
            return Err(format!(
                "tracker.gate_min_deg ({}) must not exceed gate_max_deg ({})",
                self.gate_min_deg, self.gate_max_deg
            ));
        }
        if self.max_tracks == 0 || self.max_measurements == 0 {
            return Err("tracker.max_tracks and tracker.max_measurements must be >= 1".into());
        }
        Ok(())
    }
}

/// One tracked source as reported: azimuth (led by `lead_s`), rate and uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackState {
    /// Track id, unique over the localiser's life, starting at 1.
    pub id: u32,
    pub azimuth_deg: f64,
    pub rate_deg_s: f64,
    /// Standard deviation of `azimuth_deg`, degrees.
    pub azimuth_std_deg: f64,
    pub score: f64,
}

#[derive(Debug, Clone, Copy)]
struct Track {
    id: u32,
    az: f64,
    rate: f64,
    /// Covariance of (az, rate).
    p: [[f64; 2]; 2],
    score: f64,
    confirmed: bool,
    since_hit_s: f64,
    /// Time since a measurement of at least birth_prominence.
    since_strong_s: f64,
}

#[derive(Debug, Clone, Copy)]
struct Measurement {
    az: f64,
    height: f64,
    used: bool,
}

/// The multi-target tracker. Everything is allocated in `new`.
pub struct Tracker {
    cfg: TrackerConfig,
    dt: f64,
    step_deg: f64,
    azimuths: Vec<f64>,
    smoothed: Vec<f64>,
    meas: Vec<Measurement>,
    tracks: Vec<Track>,
    next_id: u32,
    score_decay: f64,
    rate_decay: f64,
    /// Turn told since the last frame, and the array's turning rate (smoothed over about lead_s), deg and deg/s.
    turn_pending_deg: f64,
    turn_rate_deg_s: f64,
}

impl Tracker {
    pub fn new(cfg: &TrackerConfig, azimuths_deg: &[f64], hop_s: f64) -> Self {
        let d = azimuths_deg.len();
        Self {
            dt: hop_s,
            step_deg: 360.0 / d as f64,
            azimuths: azimuths_deg.to_vec(),
            smoothed: vec![1.0 / d as f64; d],
            meas: Vec::with_capacity(cfg.max_measurements),
            tracks: Vec::with_capacity(cfg.max_tracks),
            next_id: 1,
            score_decay: (-hop_s / cfg.score_memory_s).exp(),
            rate_decay: (-hop_s / cfg.coast_rate_decay_s).exp(),
            turn_pending_deg: 0.0,
            turn_rate_deg_s: 0.0,
            cfg: cfg.clone(),
        }
    }

    /// The array turned by `yaw_deg` counter-clockwise: every source stays in the room, so its azimuth in the
    /// array frame falls by the turn. The rates are left alone: they stay the sources' own motion.
    pub fn rotate(&mut self, yaw_deg: f64) {
        for t in &mut self.tracks {
            t.az = wrap_deg(t.az - yaw_deg);
        }
        self.turn_pending_deg += yaw_deg;
        // The smoothed evidence is a few frames deep; shift it by whole steps only (it is only searched).
        let steps = (yaw_deg / self.step_deg).round() as i64;
        let d = self.smoothed.len() as i64;
        let s = steps.rem_euclid(d) as usize;
        if s != 0 {
            self.smoothed.rotate_left(s);
        }
    }

    /// One frame: `evidence` is the frame's evidence over the candidate azimuths when the mixture was updated,
    /// None otherwise (warm-up, silence, no features).
    pub fn step(&mut self, evidence: Option<&[f64]>) {
        let k = (self.dt / self.cfg.lead_s.max(self.dt)).min(1.0);
        self.turn_rate_deg_s += k * (self.turn_pending_deg / self.dt - self.turn_rate_deg_s);
        self.turn_pending_deg = 0.0;
        self.predict();
        let d = self.smoothed.len();
        let a = self.cfg.evidence_smoothing;
        self.meas.clear();
        match evidence {
            Some(e) => {
                for (s, &v) in self.smoothed.iter_mut().zip(e) {
                    *s = (1.0 - a) * *s + a * v;
                }
                self.find_measurements();
            }
            None => {
                let u = 1.0 / d as f64;
                self.smoothed.iter_mut().for_each(|s| *s = (1.0 - a) * *s + a * u);
            }
        }
        self.associate_and_update();
        self.births();
        self.prune();
    }

    /// Confirmed tracks with a measurement of at least birth_prominence in the last `report_s`: weaker ones
    /// keep a track and its state, but diffuse noise leaves weak maxima everywhere, so they do not make it
    /// reported.
    pub fn reported(&self) -> impl Iterator<Item = TrackState> + '_ {
        let lead = self.cfg.lead_s;
        self.tracks.iter().filter(|t| t.confirmed && t.since_strong_s <= self.cfg.report_s).map(move |t| {
            let var = t.p[0][0] + 2.0 * lead * t.p[0][1] + lead * lead * t.p[1][1];
            TrackState {
                id: t.id,
                azimuth_deg: wrap_deg(t.az + lead * t.rate),
                rate_deg_s: t.rate,
                azimuth_std_deg: var.max(0.0).sqrt(),
                score: t.score,
            }
        })
    }

    /// The smoothed evidence the measurements are taken from.
    pub fn smoothed_evidence(&self) -> &[f64] {
        &self.smoothed
    }

    fn predict(&mut self) {
        let (dt, q) = (self.dt, self.cfg.process_noise);
        for t in &mut self.tracks {
            t.az = wrap_deg(t.az + t.rate * dt);
            let p = t.p;
            // P <- F P F^T + Q, F = [[1, dt], [0, 1]], Q of white acceleration with density q.
            let p00 = p[0][0] + dt * (p[0][1] + p[1][0]) + dt * dt * p[1][1] + q * dt * dt * dt / 3.0;
            let p01 = p[0][1] + dt * p[1][1] + q * dt * dt / 2.0;
            let p11 = p[1][1] + q * dt;
            t.p = [[p00, p01], [p01, p11]];
            t.score *= self.score_decay;
            if t.since_hit_s > 0.0 {
                // No measurement last frame: coasting.
                t.rate *= self.rate_decay;
            }
            t.since_hit_s += dt;
            t.since_strong_s += dt;
        }
    }

    fn find_measurements(&mut self) {
        let d = self.smoothed.len();
        let m = &self.smoothed;
        let floor = self.cfg.min_prominence / d as f64;
        for i in 0..d {
            let (prev, next) = (m[(i + d - 1) % d], m[(i + 1) % d]);
            if m[i] >= floor && m[i] > prev && m[i] >= next {
                // Parabola through the logarithms (a Gaussian lobe) of the three values around the maximum.
                let (l0, l1, l2) = (prev.max(1e-300).ln(), m[i].max(1e-300).ln(), next.max(1e-300).ln());
                let den = l0 - 2.0 * l1 + l2;
                let off = if den < 0.0 { (0.5 * (l0 - l2) / den).clamp(-0.5, 0.5) } else { 0.0 };
                // The features lag by about lead_s; while the array turns, what they show is where the source was
                // in the array frame that long ago.
                let turned = self.turn_rate_deg_s * self.cfg.lead_s;
                let z = Measurement {
                    az: wrap_deg(self.azimuths[i] + off * self.step_deg - turned),
                    height: m[i],
                    used: false,
                };
                let cap = self.meas.capacity();
                let pos = self.meas.iter().position(|x| x.height < z.height).unwrap_or(self.meas.len());
                if pos < cap {
                    if self.meas.len() == cap {
                        self.meas.pop();
                    }
                    self.meas.insert(pos, z);
                }
            }
        }
    }

    fn associate_and_update(&mut self) {
        let r = self.cfg.measurement_std_deg * self.cfg.measurement_std_deg;
        // Greedy nearest-neighbour association, confirmed tracks and the stronger first: repeatedly take the
        // closest (in innovation standard deviations) free pair within its gate.
        loop {
            let mut best: Option<(usize, usize, f64)> = None;
            for (ti, t) in self.tracks.iter().enumerate() {
                if t.since_hit_s == 0.0 {
                    continue; // already updated this frame
                }
                let s = t.p[0][0] + r;
                let gate = (3.0 * s.sqrt()).clamp(self.cfg.gate_min_deg, self.cfg.gate_max_deg);
                for (mi, z) in self.meas.iter().enumerate() {
                    if z.used {
                        continue;
                    }
                    let innov = wrap_deg(z.az - t.az);
                    if innov.abs() > gate {
                        continue;
                    }
                    // Confirmed tracks win ties over tentative ones.
                    let cost = innov.abs() / s.sqrt() + if t.confirmed { 0.0 } else { 0.5 };
                    if best.is_none_or(|b| cost < b.2) {
                        best = Some((ti, mi, cost));
                    }
                }
            }
            let Some((ti, mi, _)) = best else { break };
            self.meas[mi].used = true;
            let z = self.meas[mi].az;
            let gain =
                (self.meas[mi].height * self.smoothed.len() as f64 / self.cfg.birth_prominence.max(1e-9)).min(1.0);
            let t = &mut self.tracks[ti];
            let innov = wrap_deg(z - t.az);
            let s = t.p[0][0] + r;
            let (k0, k1) = (t.p[0][0] / s, t.p[1][0] / s);
            t.az = wrap_deg(t.az + k0 * innov);
            t.rate = (t.rate + k1 * innov).clamp(-self.cfg.max_rate_deg_s, self.cfg.max_rate_deg_s);
            let p = t.p;
            let p00 = (1.0 - k0) * p[0][0];
            let p01 = (1.0 - k0) * p[0][1];
            let p11 = p[1][1] - k1 * p[0][1];
            t.p = [[p00, p01], [p01, p11]];
            t.score += gain;
            t.since_hit_s = 0.0;
            if gain >= 1.0 {
                t.since_strong_s = 0.0;
            }
            if t.score >= self.cfg.confirm_score {
                t.confirmed = true;
            }
        }
    }

    fn births(&mut self) {
        let r = self.cfg.measurement_std_deg * self.cfg.measurement_std_deg;
        let v = self.cfg.initial_rate_std * self.cfg.initial_rate_std;
        let floor = self.cfg.birth_prominence / self.smoothed.len() as f64;
        for z in &self.meas {
            if z.used
                || z.height < floor
                || self.tracks.iter().any(|t| (wrap_deg(z.az - t.az)).abs() < self.cfg.merge_deg)
            {
                continue;
            }
            let track = Track {
                id: self.next_id,
                az: z.az,
                rate: 0.0,
                p: [[r, 0.0], [0.0, v]],
                score: 1.0,
                confirmed: false,
                since_hit_s: 0.0,
                since_strong_s: 0.0,
            };
            if self.tracks.len() < self.tracks.capacity() {
                self.tracks.push(track);
            } else if let Some(weakest) = self
                .tracks
                .iter_mut()
                .filter(|t| !t.confirmed && t.score < 1.0)
                .min_by(|a, b| a.score.total_cmp(&b.score))
            {
                *weakest = track;
            } else {
                continue;
            }
            self.next_id = self.next_id.wrapping_add(1).max(1);
        }
    }

    fn prune(&mut self) {
        let (tent, coast) = (self.cfg.tentative_timeout_s, self.cfg.coast_s);
        self.tracks.retain(|t| t.since_hit_s <= if t.confirmed { coast } else { tent });
        // Merge: of two tracks closer than merge_deg keep the confirmed, then the higher-scoring one.
        let n = self.tracks.len();
        let mut i = 0;
        while i < n.min(self.tracks.len()) {
            let mut j = i + 1;
            let mut removed_i = false;
            while j < self.tracks.len() {
                let (a, b) = (self.tracks[i], self.tracks[j]);
                if wrap_deg(a.az - b.az).abs() < self.cfg.merge_deg {
                    let keep_a = (a.confirmed, a.score) >= (b.confirmed, b.score);
                    if keep_a {
                        self.tracks.swap_remove(j);
                        continue;
                    }
                    self.tracks.swap_remove(i);
                    removed_i = true;
                    break;
                }
                j += 1;
            }
            if !removed_i {
                i += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{angle_diff_deg, candidate_azimuths_deg};

    /// A Gaussian lobe of evidence at `az` over a flat floor.
    fn lobe(az: &[f64], centres: &[f64]) -> Vec<f64> {
        let mut e: Vec<f64> = az
            .iter()
            .map(|a| {
                1.0 + centres.iter().map(|c| 200.0 * (-0.5 * (angle_diff_deg(*a, *c) / 2.5).powi(2)).exp()).sum::<f64>()
            })
            .collect();
        let s: f64 = e.iter().sum();
        e.iter_mut().for_each(|v| *v /= s);
        e
    }

    #[test]
    fn follows_a_moving_lobe_with_its_rate_and_coasts_through_a_pause() {
        let az = candidate_azimuths_deg(72);
        let cfg = TrackerConfig::default();
        let dt = 0.008;
        let mut tr = Tracker::new(&cfg, &az, dt);
        let truth = |t: f64| wrap_deg(-40.0 + 45.0 * t);
        for k in 0..250 {
            let t = k as f64 * dt;
            tr.step(Some(&lobe(&az, &[truth(t)])));
        }
        let s: Vec<TrackState> = tr.reported().collect();
        assert_eq!(s.len(), 1, "{s:?}");
        // The test's lobe has no lag, so the lead adds lead_s * rate.
        let t = 249.0 * dt;
        assert!(angle_diff_deg(s[0].azimuth_deg, truth(t + cfg.lead_s)) < 1.5, "{s:?} vs {}", truth(t));
        assert!((s[0].rate_deg_s - 45.0).abs() < 5.0, "{s:?}");
        // 0.3 s of silence: still reported, carried at its rate (decaying with coast_rate_decay_s).
        for _ in 0..37 {
            tr.step(None);
        }
        let s2: Vec<TrackState> = tr.reported().collect();
        assert_eq!(s2.len(), 1);
        assert_eq!(s2[0].id, s[0].id);
        let tau = cfg.coast_rate_decay_s;
        let coasted = s[0].rate_deg_s * tau * (1.0 - (-37.0 * dt / tau).exp());
        assert!(angle_diff_deg(s2[0].azimuth_deg, s[0].azimuth_deg + coasted) < 2.0 + 45.0 * cfg.lead_s, "{s2:?}");
        assert!(s2[0].azimuth_std_deg > s[0].azimuth_std_deg);
        // Past report_s it is no longer reported; past coast_s it is gone and a new lobe gets a new id.
        for _ in 0..100 {
            tr.step(None);
        }
        assert_eq!(tr.reported().count(), 0);
        for _ in 0..40 {
            tr.step(Some(&lobe(&az, &[100.0])));
        }
        let s3: Vec<TrackState> = tr.reported().collect();
        assert_eq!(s3.len(), 1);
        assert_ne!(s3[0].id, s[0].id);
    }

    #[test]
    fn two_lobes_35_degrees_apart_are_two_tracks_and_a_turn_is_not_motion() {
        let az = candidate_azimuths_deg(72);
        let mut tr = Tracker::new(&TrackerConfig::default(), &az, 0.008);
        for _ in 0..100 {
            tr.step(Some(&lobe(&az, &[12.0, 47.0])));
        }
        let mut s: Vec<TrackState> = tr.reported().collect();
        s.sort_by(|a, b| a.azimuth_deg.total_cmp(&b.azimuth_deg));
        assert_eq!(s.len(), 2, "{s:?}");
        assert!(angle_diff_deg(s[0].azimuth_deg, 12.0) < 1.5 && angle_diff_deg(s[1].azimuth_deg, 47.0) < 1.5, "{s:?}");
        // The array turns 20 degrees counter-clockwise at 100 deg/s (told each frame): both sources fall by 20 in
        // its frame. The evidence follows lead_s late, as the features do.
        let lag = TrackerConfig::default().lead_s / 0.008;
        for k in 1..=125 {
            if k <= 25 {
                tr.rotate(0.8);
            }
            let turned = 0.8 * (k as f64 - lag).clamp(0.0, 25.0);
            tr.step(Some(&lobe(&az, &[12.0 - turned, 47.0 - turned])));
        }
        let mut s: Vec<TrackState> = tr.reported().collect();
        s.sort_by(|a, b| a.azimuth_deg.total_cmp(&b.azimuth_deg));
        assert_eq!(s.len(), 2);
        assert!(s.iter().all(|t| t.rate_deg_s.abs() < 3.0), "{s:?}");
        assert!(angle_diff_deg(s[0].azimuth_deg, -8.0) < 1.5, "{s:?}");
    }

    #[test]
    fn flat_evidence_gives_no_track() {
        let az = candidate_azimuths_deg(72);
        let mut tr = Tracker::new(&TrackerConfig::default(), &az, 0.008);
        let flat = vec![1.0 / 72.0; 72];
        for _ in 0..200 {
            tr.step(Some(&flat));
        }
        assert_eq!(tr.reported().count(), 0);
    }
}
