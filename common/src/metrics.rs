//! Trajectory error metrics defined exactly as evo (`evo_ape`, `evo_rpe`) defines them.
//!
//! # Pipeline (as `evo_ape tum GT EST` / `evo_rpe tum GT EST`)
//! 1. Associate poses by timestamp with [`crate::tum::associate`] (evo's nearest-time sync, `max_diff`
//!    0.01 s by default, optional offset added to the estimate's stamps).
//! 2. Align the associated estimate to the ground truth ([`Alignment`]): none, SE(3) (`-a`) or Sim(3)
//!    (`-as`), by Umeyama on the associated positions ([`crate::align::umeyama`]). The estimate's poses
//!    `T_est_cam` become `S_gt_est * T_est_cam` (rotation pre-multiplied, position scaled and moved).
//! 3. Errors, translation part only (evo's default pose relation `trans_part`, metres):
//!    - ATE (evo's APE): `e_i = |t(P_i) - t(Q_i)|` for ground truth `Q_i` and aligned estimate `P_i`.
//!    - RPE: for index pairs `(i, j)` of the associated sequence,
//!      `E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`, `e = |t(E)|`. Pairs are evo's: with `delta` frames and
//!      consecutive pairs (evo's default) the indices `0, delta, 2 delta, ...` paired with their
//!      successor in that list; with all pairs every `(i, i + delta)`.
//! 4. Statistics over the errors as numpy computes them: rmse `sqrt(mean(e^2))`, mean, median (mean of
//!    the two middle values for an even count), std (population, `ddof = 0`), min, max, and the count.

use crate::align::{AlignError, Sim3, umeyama};
use crate::tum::{DEFAULT_MAX_DIFF, Trajectory, associate};
use nalgebra::{Isometry3, Point3};
use std::fmt;
use std::str::FromStr;

/// How the estimate is aligned to the ground truth before errors are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Alignment {
    /// Compare in the given frames (evo without `-a`).
    None,
    /// Rigid Umeyama alignment (evo `-a`).
    #[default]
    Se3,
    /// Similarity Umeyama alignment, for scale-free estimates such as monocular SLAM (evo `-as`).
    Sim3,
}

impl Alignment {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::Se3 => "se3",
            Self::Sim3 => "sim3",
        }
    }
}

impl fmt::Display for Alignment {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Alignment {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "none" => Ok(Self::None),
            "se3" => Ok(Self::Se3),
            "sim3" => Ok(Self::Sim3),
            _ => Err(format!("unknown alignment `{s}` (expected none, se3 or sim3)")),
        }
    }
}

/// Summary statistics of an error array, as evo reports them (metres for the translation part).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    /// Population standard deviation (numpy's default).
    pub std: f64,
    pub min: f64,
    pub max: f64,
    /// Number of errors (associated pose pairs for ATE, relative pairs for RPE).
    pub pairs: usize,
}

impl ErrorStats {
    /// Statistics of `errors`; `None` when empty. NaNs are not expected (errors are norms of finite poses).
    pub fn from_errors(errors: &[f64]) -> Option<Self> {
        let n = errors.len();
        if n == 0 {
            return None;
        }
        let nf = n as f64;
        let mean = errors.iter().sum::<f64>() / nf;
        let rmse = (errors.iter().map(|e| e * e).sum::<f64>() / nf).sqrt();
        let std = (errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() / nf).sqrt();
        let mut sorted = errors.to_vec();
        sorted.sort_by(f64::total_cmp);
        let median = if n % 2 == 1 { sorted[n / 2] } else { 0.5 * (sorted[n / 2 - 1] + sorted[n / 2]) };
        Some(Self { rmse, mean, median, std, min: sorted[0], max: sorted[n - 1], pairs: n })
    }
}

/// Options shared by ATE and RPE.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EvalOptions {
    pub align: Alignment,
    /// Maximum timestamp difference (s) for association (evo `--t_max_diff`, default 0.01).
    pub max_diff: f64,
    /// Added to the estimate's timestamps before association (evo `--t_offset`, default 0).
    pub offset: f64,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self { align: Alignment::Se3, max_diff: DEFAULT_MAX_DIFF, offset: 0.0 }
    }
}

/// RPE options: the shared ones plus the pair selection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RpeOptions {
    pub eval: EvalOptions,
    /// Index distance between the poses of a pair, in frames of the associated sequence (evo `--delta`).
    pub delta: usize,
    /// Every pair `(i, i + delta)` instead of evo's default non-overlapping consecutive pairs.
    pub all_pairs: bool,
}

impl Default for RpeOptions {
    fn default() -> Self {
        Self { eval: EvalOptions::default(), delta: 1, all_pairs: false }
    }
}

/// Why a metric could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("max time difference must be finite and non-negative, got {0}")]
    InvalidMaxDiff(f64),
    #[error("time offset must be finite, got {0}")]
    InvalidOffset(f64),
    #[error(
        "no matching timestamps between ground truth ({gt_poses} poses) and estimate ({est_poses} poses) \
         within {max_diff} s (offset {offset} s)"
    )]
    NoMatches { gt_poses: usize, est_poses: usize, max_diff: f64, offset: f64 },
    #[error("ground truth and estimate pose lists differ in length ({gt} vs {est})")]
    LengthMismatch { gt: usize, est: usize },
    #[error("RPE pair ({i}, {j}) is out of range for {poses} poses")]
    PairOutOfRange { i: usize, j: usize, poses: usize },
    #[error("RPE delta must be at least 1 frame")]
    ZeroDelta,
    #[error("RPE with delta {delta} needs more than {delta} associated poses, got {poses}")]
    NoRpePairs { delta: usize, poses: usize },
    #[error("alignment failed: {0}")]
    Align(#[from] AlignError),
}

/// Result of [`ate`] or [`rpe`].
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    pub stats: ErrorStats,
    /// One error per associated pose (ATE) or per relative pair (RPE), in metres.
    pub errors: Vec<f64>,
    /// `S_gt_est` applied to the estimate (identity for [`Alignment::None`]).
    pub alignment: Sim3,
    /// `(ground-truth index, estimate index)` of each associated pose, in association order.
    pub associations: Vec<(usize, usize)>,
}

fn same_length(gt: &[Isometry3<f64>], est: &[Isometry3<f64>]) -> Result<(), MetricsError> {
    if gt.len() == est.len() { Ok(()) } else { Err(MetricsError::LengthMismatch { gt: gt.len(), est: est.len() }) }
}

/// The Umeyama alignment `S_gt_est` of associated poses (positions only), or identity for `None`.
pub fn align_poses(gt: &[Isometry3<f64>], est: &[Isometry3<f64>], align: Alignment) -> Result<Sim3, MetricsError> {
    same_length(gt, est)?;
    let positions = |poses: &[Isometry3<f64>]| -> Vec<Point3<f64>> {
        poses.iter().map(|p| Point3::from(p.translation.vector)).collect()
    };
    Ok(match align {
        Alignment::None => Sim3::identity(),
        Alignment::Se3 => umeyama(&positions(est), &positions(gt), false)?,
        Alignment::Sim3 => umeyama(&positions(est), &positions(gt), true)?,
    })
}

/// ATE errors `|t(P_i) - t(Q_i)|` of already associated and aligned poses.
pub fn ate_errors(gt: &[Isometry3<f64>], est: &[Isometry3<f64>]) -> Result<Vec<f64>, MetricsError> {
    same_length(gt, est)?;
    Ok(gt.iter().zip(est).map(|(q, p)| (p.translation.vector - q.translation.vector).norm()).collect())
}

/// evo's index pairs for a delta in frames over `n` poses (see the module docs).
pub fn rpe_index_pairs(n: usize, delta: usize, all_pairs: bool) -> Vec<(usize, usize)> {
    if delta == 0 {
        return Vec::new();
    }
    if all_pairs {
        (0..n.saturating_sub(delta)).map(|i| (i, i + delta)).collect()
    } else {
        let ids: Vec<usize> = (0..n).step_by(delta).collect();
        ids.windows(2).map(|w| (w[0], w[1])).collect()
    }
}

/// RPE translation errors `|t((Q_i^-1 Q_j)^-1 (P_i^-1 P_j))|` over `pairs` of associated, aligned poses.
pub fn rpe_errors(
    gt: &[Isometry3<f64>],
    est: &[Isometry3<f64>],
    pairs: &[(usize, usize)],
) -> Result<Vec<f64>, MetricsError> {
    same_length(gt, est)?;
    if let Some(&(i, j)) = pairs.iter().find(|&&(i, j)| i.max(j) >= gt.len()) {
        return Err(MetricsError::PairOutOfRange { i, j, poses: gt.len() });
    }
    Ok(pairs
        .iter()
        .map(|&(i, j)| {
            let q_rel = gt[i].inv_mul(&gt[j]);
            let p_rel = est[i].inv_mul(&est[j]);
            q_rel.inv_mul(&p_rel).translation.vector.norm()
        })
        .collect())
}

/// Associated poses and the aligned estimate: steps 1 and 2 of the module docs.
struct Prepared {
    gt: Vec<Isometry3<f64>>,
    est_aligned: Vec<Isometry3<f64>>,
    alignment: Sim3,
    associations: Vec<(usize, usize)>,
}

fn prepare(gt: &Trajectory, est: &Trajectory, opts: &EvalOptions) -> Result<Prepared, MetricsError> {
    if !(opts.max_diff.is_finite() && opts.max_diff >= 0.0) {
        return Err(MetricsError::InvalidMaxDiff(opts.max_diff));
    }
    if !opts.offset.is_finite() {
        return Err(MetricsError::InvalidOffset(opts.offset));
    }
    let associations = associate(gt, est, opts.max_diff, opts.offset);
    if associations.is_empty() {
        return Err(MetricsError::NoMatches {
            gt_poses: gt.len(),
            est_poses: est.len(),
            max_diff: opts.max_diff,
            offset: opts.offset,
        });
    }
    let gt_poses: Vec<_> = associations.iter().map(|&(i, _)| gt.poses()[i]).collect();
    let est_poses: Vec<_> = associations.iter().map(|&(_, j)| est.poses()[j]).collect();
    let alignment = align_poses(&gt_poses, &est_poses, opts.align)?;
    let est_aligned = est_poses.iter().map(|p| alignment.transform_pose(p)).collect();
    Ok(Prepared { gt: gt_poses, est_aligned, alignment, associations })
}

/// Absolute trajectory error (evo's APE, translation part) of `est` against `gt`.
pub fn ate(gt: &Trajectory, est: &Trajectory, opts: &EvalOptions) -> Result<Evaluation, MetricsError> {
    let p = prepare(gt, est, opts)?;
    let errors = ate_errors(&p.gt, &p.est_aligned)?;
    let stats = ErrorStats::from_errors(&errors).ok_or(MetricsError::NoMatches {
        gt_poses: gt.len(),
        est_poses: est.len(),
        max_diff: opts.max_diff,
        offset: opts.offset,
    })?;
    Ok(Evaluation { stats, errors, alignment: p.alignment, associations: p.associations })
}

/// ATE of several trajectories under one alignment: a fleet's robots in one merged map, scored as one
/// rigid whole. Each `(ground truth, estimate)` pair is associated on its own (robots' clocks and stamps
/// overlap, so their poses cannot be pooled before association), then all associated poses are aligned
/// together and the statistics are over all of them. With one pair this is [`ate`].
pub fn joint_ate(pairs: &[(&Trajectory, &Trajectory)], opts: &EvalOptions) -> Result<Evaluation, MetricsError> {
    if !(opts.max_diff.is_finite() && opts.max_diff >= 0.0) {
        return Err(MetricsError::InvalidMaxDiff(opts.max_diff));
    }
    if !opts.offset.is_finite() {
        return Err(MetricsError::InvalidOffset(opts.offset));
    }
    let (mut gt_poses, mut est_poses, mut associations) = (Vec::new(), Vec::new(), Vec::new());
    // Indices into the concatenation of the trajectories, so `associations` stays meaningful.
    let (mut gt_base, mut est_base) = (0, 0);
    for (gt, est) in pairs {
        for (i, j) in associate(gt, est, opts.max_diff, opts.offset) {
            gt_poses.push(gt.poses()[i]);
            est_poses.push(est.poses()[j]);
            associations.push((gt_base + i, est_base + j));
        }
        gt_base += gt.len();
        est_base += est.len();
    }
    if associations.is_empty() {
        return Err(MetricsError::NoMatches {
            gt_poses: gt_base,
            est_poses: est_base,
            max_diff: opts.max_diff,
            offset: opts.offset,
        });
    }
    let alignment = align_poses(&gt_poses, &est_poses, opts.align)?;
    let est_aligned: Vec<_> = est_poses.iter().map(|p| alignment.transform_pose(p)).collect();
    let errors = ate_errors(&gt_poses, &est_aligned)?;
    let stats = ErrorStats::from_errors(&errors).ok_or(MetricsError::NoMatches {
        gt_poses: gt_base,
        est_poses: est_base,
        max_diff: opts.max_diff,
        offset: opts.offset,
    })?;
    Ok(Evaluation { stats, errors, alignment, associations })
}

/// Relative pose error (evo's RPE, translation part) of `est` against `gt`.
pub fn rpe(gt: &Trajectory, est: &Trajectory, opts: &RpeOptions) -> Result<Evaluation, MetricsError> {
    if opts.delta == 0 {
        return Err(MetricsError::ZeroDelta);
    }
    let p = prepare(gt, est, &opts.eval)?;
    let pairs = rpe_index_pairs(p.gt.len(), opts.delta, opts.all_pairs);
    let errors = rpe_errors(&p.gt, &p.est_aligned, &pairs)?;
    let stats =
        ErrorStats::from_errors(&errors).ok_or(MetricsError::NoRpePairs { delta: opts.delta, poses: p.gt.len() })?;
    Ok(Evaluation { stats, errors, alignment: p.alignment, associations: p.associations })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::{se3_exp, so3_angle, so3_exp};
    use nalgebra::{Translation3, Vector3, Vector6};

    /// A smooth synthetic camera path with rotation.
    fn path(n: usize, dt: f64, t0: f64) -> Trajectory {
        let stamps: Vec<f64> = (0..n).map(|i| t0 + i as f64 * dt).collect();
        let poses = stamps
            .iter()
            .map(|&t| {
                let s = t - t0;
                Isometry3::from_parts(
                    Translation3::new(s.sin() * 2.0, (0.7 * s).cos(), 0.3 * s),
                    so3_exp(&Vector3::new(0.2 * s, -0.1 * s.cos(), 0.5 * s.sin())),
                )
            })
            .collect();
        Trajectory::from_parts(stamps, poses).unwrap()
    }

    fn opts(align: Alignment) -> EvalOptions {
        EvalOptions { align, ..Default::default() }
    }

    fn rpe_opts(align: Alignment) -> RpeOptions {
        RpeOptions { eval: opts(align), ..Default::default() }
    }

    fn map_poses(t: &Trajectory, mut f: impl FnMut(usize, &Isometry3<f64>) -> Isometry3<f64>) -> Trajectory {
        let poses = t.poses().iter().enumerate().map(|(i, p)| f(i, p)).collect();
        Trajectory::from_parts(t.stamps().to_vec(), poses).unwrap()
    }

    #[test]
    fn joint_ate_uses_one_alignment_for_all_robots() {
        // Two robots with overlapping stamps, both seen through the same rigid transform: jointly exact.
        let (gt_a, gt_b) =
            (path(50, 0.1, 0.0), map_poses(&path(50, 0.1, 0.0), |_, p| Isometry3::translation(3.0, 0.0, 0.0) * p));
        let t = se3_exp(&Vector6::new(0.5, -1.0, 0.2, 0.1, 0.3, -0.2));
        let (est_a, est_b) = (map_poses(&gt_a, |_, p| t * p), map_poses(&gt_b, |_, p| t * p));
        let j = joint_ate(&[(&gt_a, &est_a), (&gt_b, &est_b)], &opts(Alignment::Se3)).unwrap();
        assert_eq!(j.stats.pairs, 100);
        assert!(j.stats.rmse < 1e-9, "{}", j.stats.rmse);
        // Robot b's map offset by 0.5 m from a's: each alone still aligns exactly, jointly it cannot.
        let est_b_off = map_poses(&est_b, |_, p| Isometry3::translation(0.0, 0.5, 0.0) * p);
        let alone = ate(&gt_b, &est_b_off, &opts(Alignment::Se3)).unwrap();
        assert!(alone.stats.rmse < 1e-9);
        let j = joint_ate(&[(&gt_a, &est_a), (&gt_b, &est_b_off)], &opts(Alignment::Se3)).unwrap();
        assert!(j.stats.rmse > 0.1, "{}", j.stats.rmse);
        // One pair is exactly `ate`.
        let noisy = map_poses(&gt_a, |i, p| Isometry3::translation(0.01 * (i as f64).sin(), 0.0, 0.0) * p);
        let one = joint_ate(&[(&gt_a, &noisy)], &opts(Alignment::Se3)).unwrap();
        assert_eq!(one.stats, ate(&gt_a, &noisy, &opts(Alignment::Se3)).unwrap().stats);
    }

    #[test]
    fn stats_match_numpy_definitions() {
        // numpy: rmse = sqrt(mean(e**2)), std(ddof=0), median of even count = mean of middle two.
        let s = ErrorStats::from_errors(&[4.0, 1.0, 3.0, 2.0]).unwrap();
        assert_eq!(s.pairs, 4);
        assert_eq!(s.mean, 2.5);
        assert_eq!(s.median, 2.5);
        assert_eq!(s.min, 1.0);
        assert_eq!(s.max, 4.0);
        assert!((s.rmse - 7.5f64.sqrt()).abs() < 1e-15);
        assert!((s.std - 1.25f64.sqrt()).abs() < 1e-15);
        let s = ErrorStats::from_errors(&[5.0, 1.0, 3.0]).unwrap();
        assert_eq!(s.median, 3.0);
        assert!(ErrorStats::from_errors(&[]).is_none());
    }

    #[test]
    fn rigidly_moved_estimate_has_zero_error_after_se3_alignment() {
        let gt = path(200, 0.03, 100.0);
        let t_est_gt = se3_exp(&Vector6::new(3.0, -1.0, 2.0, 0.4, -2.0, 1.0));
        let est = map_poses(&gt, |_, p| t_est_gt * p);
        let e = ate(&gt, &est, &EvalOptions::default()).unwrap();
        assert_eq!(e.stats.pairs, 200);
        assert!(e.stats.max < 1e-12, "{:?}", e.stats);
        // The recovered alignment is the inverse motion.
        let recovered = e.alignment.isometry() * t_est_gt;
        assert!(recovered.translation.vector.norm() < 1e-12 && so3_angle(&recovered.rotation) < 1e-12);
        // Unaligned, the error is the displacement itself.
        let none = ate(&gt, &est, &opts(Alignment::None)).unwrap();
        assert!(none.stats.min > 0.1);
        // RPE is invariant to a global rigid motion, aligned or not.
        for align in [Alignment::None, Alignment::Se3] {
            let ro = rpe_opts(align);
            let r = rpe(&gt, &est, &ro).unwrap();
            assert_eq!(r.stats.pairs, 199);
            assert!(r.stats.max < 1e-12);
        }
    }

    #[test]
    fn scaled_estimate_needs_sim3() {
        let gt = path(100, 0.05, 0.0);
        let t = se3_exp(&Vector6::new(0.5, 0.1, -0.2, 0.3, 0.2, -0.1));
        let scale = 0.37;
        let est = map_poses(&gt, |_, p| {
            let q = t * p;
            Isometry3::from_parts(Translation3::from(q.translation.vector * scale), q.rotation)
        });
        let sim = ate(&gt, &est, &opts(Alignment::Sim3)).unwrap();
        assert!(sim.stats.max < 1e-12, "{:?}", sim.stats);
        assert!((sim.alignment.scale - 1.0 / scale).abs() < 1e-12);
        let se3 = ate(&gt, &est, &EvalOptions::default()).unwrap();
        assert!(se3.stats.rmse > 0.1);
        let ro = rpe_opts(Alignment::Sim3);
        assert!(rpe(&gt, &est, &ro).unwrap().stats.max < 1e-12);
    }

    #[test]
    fn known_offsets_give_known_errors() {
        // Constant 1 cm offset along world x: ATE without alignment is exactly 1 cm everywhere.
        let gt = path(50, 0.1, 10.0);
        let est = map_poses(&gt, |_, p| Translation3::new(0.01, 0.0, 0.0) * p);
        let e = ate(&gt, &est, &opts(Alignment::None)).unwrap();
        for v in [e.stats.rmse, e.stats.mean, e.stats.median, e.stats.min, e.stats.max] {
            assert!((v - 0.01).abs() < 1e-12);
        }
        assert!(e.stats.std < 1e-12);
        // A 2 cm jump of the world frame at every 5th pose, seen by RPE with delta 1: the pairs (i, i+1)
        // with i + 1 a multiple of 5 carry exactly 2 cm (E = Q_j^-1 T(d) Q_j), the others 0.
        let bump = Isometry3::translation(0.0, 0.0, 0.02);
        let mut drift = Isometry3::identity();
        let est = map_poses(&gt, |i, p| {
            if i > 0 && i % 5 == 0 {
                drift *= bump;
            }
            drift * p
        });
        let ro = rpe_opts(Alignment::None);
        let r = rpe(&gt, &est, &ro).unwrap();
        assert_eq!(r.stats.pairs, 49);
        let big = r.errors.iter().filter(|&&e| e > 1e-9).count();
        assert_eq!(big, 9);
        for (k, &e) in r.errors.iter().enumerate() {
            let expected = if (k + 1) % 5 == 0 { 0.02 } else { 0.0 };
            assert!((e - expected).abs() < 1e-12, "pair {k}: {e}");
        }
    }

    #[test]
    fn rpe_pairs_as_evo() {
        assert_eq!(rpe_index_pairs(5, 1, false), vec![(0, 1), (1, 2), (2, 3), (3, 4)]);
        assert_eq!(rpe_index_pairs(7, 3, false), vec![(0, 3), (3, 6)]);
        assert_eq!(rpe_index_pairs(8, 3, false), vec![(0, 3), (3, 6)]);
        assert_eq!(rpe_index_pairs(5, 3, true), vec![(0, 3), (1, 4)]);
        assert!(rpe_index_pairs(3, 3, false).is_empty());
        let p = [Isometry3::identity(); 3];
        assert_eq!(rpe_errors(&p, &p, &[(0, 3)]), Err(MetricsError::PairOutOfRange { i: 0, j: 3, poses: 3 }));
        assert_eq!(rpe_errors(&p, &p, &[(0, 2)]), Ok(vec![0.0]));
        let gt = path(10, 0.1, 0.0);
        let opts = RpeOptions { delta: 20, ..Default::default() };
        assert_eq!(rpe(&gt, &gt, &opts), Err(MetricsError::NoRpePairs { delta: 20, poses: 10 }));
        assert_eq!(rpe(&gt, &gt, &RpeOptions { delta: 0, ..Default::default() }), Err(MetricsError::ZeroDelta));
    }

    #[test]
    fn association_drives_the_pairs() {
        // Estimate at 30 Hz offset by 4 ms against ground truth at 100 Hz: each estimate pose pairs with
        // the nearest ground-truth pose, and the association indices say which.
        let gt = path(300, 0.01, 50.0);
        let est = path(100, 1.0 / 30.0, 50.004);
        let e = ate(&gt, &est, &opts(Alignment::None)).unwrap();
        assert_eq!(e.stats.pairs, e.associations.len());
        for &(i, j) in &e.associations {
            assert!((gt.stamps()[i] - est.stamps()[j]).abs() <= 0.005 + 1e-9);
        }
        let none = EvalOptions { max_diff: 1e-4, ..Default::default() };
        assert!(matches!(ate(&gt, &est, &none), Err(MetricsError::NoMatches { .. })));
        let bad = EvalOptions { max_diff: f64::NAN, ..Default::default() };
        assert!(matches!(ate(&gt, &est, &bad), Err(MetricsError::InvalidMaxDiff(_))));
        // Offset: shifting the estimate's clock back by 4 ms makes stamps coincide with the ground truth's.
        let shifted = EvalOptions { align: Alignment::None, max_diff: 1e-6, offset: -0.004 };
        let e = ate(&gt, &est, &shifted).unwrap();
        // Estimate stamps 50 + j/30 meet ground-truth stamps 50 + i/100 for j = 0, 3, ..., 87, 90 > 2.99 s excluded.
        assert_eq!(e.stats.pairs, 30);
    }

    #[test]
    fn alignment_errors_surface() {
        let gt = path(2, 0.1, 0.0);
        let err = ate(&gt, &gt, &EvalOptions::default()).unwrap_err();
        assert_eq!(err, MetricsError::Align(AlignError::TooFewPoints(2)));
        // Alignment none works with any number of poses.
        assert!(ate(&gt, &gt, &opts(Alignment::None)).is_ok());
        assert_eq!("sim3".parse::<Alignment>(), Ok(Alignment::Sim3));
        assert_eq!("SE3".parse::<Alignment>(), Ok(Alignment::Se3));
        assert!("affine".parse::<Alignment>().is_err());
    }
}
