//! Geometric verification of a place-recognition candidate: descriptor matching, then RANSAC on the 3D-3D
//! matches with Umeyama's rigid alignment.
//!
//! # Steps
//! 1. The candidate side is the candidate keyframe plus a few of its temporal neighbours, their points
//!    moved into the candidate's camera frame through the agent's odometry (`T_cand_nb`), for more points
//!    than one keyframe sees.
//! 2. Each query feature with a 3D point is matched to its nearest candidate descriptor (within the same
//!    vocabulary node when node ids are given, DBoW2's direct index), kept when the distance is at most
//!    `max_hamming` and below `ratio` times the second nearest; a candidate point keeps only its best query.
//! 3. RANSAC: minimal samples of 3 matches give `T_query_cand` by Umeyama (no scale); a match is an inlier
//!    when `|p_q - T p_c| <= inlier_distance + inlier_distance_per_m * depth_q` (depth noise grows with the
//!    range). The best hypothesis is refined by Umeyama on all its inliers, and the inliers recomputed,
//!    `refine_iterations` times. Sampling is deterministic for a given seed.
//! 4. Acceptance: at least `min_inliers` inliers, an inlier fraction of the matches of at least
//!    `min_inlier_ratio`, and a spatial spread: the square root of the second largest eigenvalue of the
//!    inliers' covariance at least `min_spread` metres. Points on a line or in one small cluster fix the
//!    rotation badly and are what a repeated texture produces.
//!
//! # Information matrix
//! The Gauss-Newton information of the alignment: a right perturbation `delta = [rho; phi]` of
//! `T = T_query_cand` moves the candidate point `p` by `R (rho - p^ phi)`, so each inlier contributes
//! `J^T J / sigma^2` with `J = [I, -p^]` (rotation-invariant in `R`), `sigma` the inliers' RMS residual
//! (floored at `sigma_floor`). That is the precision the points would give if their errors were independent;
//! they are not (depth biases, one calibration for all, odometry between the neighbours), so the covariance
//! `H^-1` is inflated by a floor covariance `diag(floor_translation^2 I, floor_rotation^2 I)` before it is
//! inverted: `Omega = (H^-1 + C_floor)^-1`, in g2o order (translation, rotation), matching the pose
//! graph's edge error for the edge `query -> candidate`.

use af_common::config::CameraIntrinsics;
use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, SymmetricEigen, Vector3};
use serde::{Deserialize, Serialize};

use af_common::align::umeyama;
use af_common::se3::hat;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::vocab::{Descriptor, hamming};

/// Settings of the verification (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VerifyConfig {
    /// Temporal neighbours of the candidate on each side added to its points.
    pub neighbours: u32,
    /// Largest Hamming distance of a descriptor match (of 256 bits).
    pub max_hamming: u32,
    /// Nearest / second-nearest distance ratio a match must stay below.
    pub ratio: f32,
    /// Vocabulary level whose nodes restrict matching (0: all against all).
    pub match_level: usize,
    /// RANSAC hypotheses at most.
    pub ransac_iterations: usize,
    /// Inlier distance in metres at zero depth, and its growth per metre of query depth.
    pub inlier_distance: f64,
    pub inlier_distance_per_m: f64,
    pub refine_iterations: usize,
    /// Matches needed before RANSAC is tried.
    pub min_matches: usize,
    pub min_inliers: usize,
    pub min_inlier_ratio: f64,
    /// Metres (see the module docs).
    pub min_spread: f64,
    /// Smallest point residual assumed for the information matrix, metres.
    pub sigma_floor: f64,
    /// Covariance floor of the loop measurement: metres and degrees.
    pub floor_translation: f64,
    pub floor_rotation_deg: f64,
    /// View consistency (see [`view_consistency`]): radius in metres at zero depth and its growth per
    /// metre of depth, largest Hamming distance, and the fewest predicted points for a ratio above 0.
    pub view_radius: f64,
    pub view_radius_per_m: f64,
    pub view_hamming: u32,
    pub view_min_predicted: usize,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            neighbours: 2,
            max_hamming: 50,
            ratio: 0.8,
            match_level: 2,
            ransac_iterations: 200,
            inlier_distance: 0.03,
            inlier_distance_per_m: 0.01,
            refine_iterations: 2,
            min_matches: 20,
            min_inliers: 40,
            min_inlier_ratio: 0.2,
            min_spread: 0.2,
            sigma_floor: 0.005,
            floor_translation: 0.02,
            floor_rotation_deg: 0.5,
            view_radius: 0.05,
            view_radius_per_m: 0.02,
            view_hamming: 100,
            view_min_predicted: 50,
        }
    }
}

/// One side of a verification: descriptors with their 3D points in the keyframe's camera frame, and
/// optionally their vocabulary node ids at [`VerifyConfig::match_level`] (all three of equal length).
#[derive(Debug, Clone, Copy)]
pub struct View<'a> {
    pub descriptors: &'a [Descriptor],
    pub points: &'a [Vector3<f64>],
    pub nodes: Option<&'a [u32]>,
}

/// A verified loop.
#[derive(Debug, Clone, PartialEq)]
pub struct Verified {
    /// Pose of the candidate's camera in the query's camera frame.
    pub t_query_cand: Isometry3<f64>,
    pub inliers: usize,
    pub matches: usize,
    /// RMS inlier residual, metres.
    pub rms: f64,
    /// Centroid of the inliers in the query's camera frame.
    pub centroid_query: Vector3<f64>,
    /// Metres (see the module docs).
    pub spread: f64,
    /// RMS distance of the inliers from their centroid, metres: the size of the place the loop saw.
    pub extent: f64,
    /// Information matrix of `t_query_cand`, g2o order.
    pub information: Matrix6<f64>,
}

/// Why a candidate failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Rejection {
    TooFewMatches,
    TooFewInliers,
    LowInlierRatio,
    Degenerate,
}

/// Verifies `query` against `candidate`: `(T_cand_view, view)` pairs, the candidate keyframe itself (with
/// the identity) and its neighbours.
pub fn verify(
    query: &View,
    candidate: &[(Isometry3<f64>, View)],
    config: &VerifyConfig,
    seed: u64,
) -> Result<Verified, Rejection> {
    // Candidate points in the candidate camera frame.
    let mut c_desc: Vec<&Descriptor> = Vec::new();
    let mut c_pts: Vec<Vector3<f64>> = Vec::new();
    let mut c_nodes: Vec<u32> = Vec::new();
    for (t, v) in candidate {
        for i in 0..v.descriptors.len().min(v.points.len()) {
            c_desc.push(&v.descriptors[i]);
            c_pts.push(t.transform_vector(&v.points[i]) + t.translation.vector);
            c_nodes.push(v.nodes.and_then(|n| n.get(i).copied()).unwrap_or(0));
        }
    }
    let use_nodes = query.nodes.is_some() && candidate.iter().all(|(_, v)| v.nodes.is_some()) && config.match_level > 0;
    let mut by_node: std::collections::HashMap<u32, Vec<u32>> = std::collections::HashMap::new();
    for (j, &n) in c_nodes.iter().enumerate() {
        by_node.entry(if use_nodes { n } else { 0 }).or_default().push(j as u32);
    }
    // best query match per candidate point: (distance, query index)
    let mut best_for_cand: Vec<(u32, u32)> = vec![(u32::MAX, u32::MAX); c_desc.len()];
    let n_query = query.descriptors.len().min(query.points.len());
    for i in 0..n_query {
        let node = if use_nodes { query.nodes.and_then(|n| n.get(i).copied()).unwrap_or(0) } else { 0 };
        let Some(list) = by_node.get(&node) else {
            continue;
        };
        let (mut d1, mut d2, mut j1) = (u32::MAX, u32::MAX, 0u32);
        for &j in list {
            let d = hamming(&query.descriptors[i], c_desc[j as usize]);
            if d < d1 {
                d2 = d1;
                d1 = d;
                j1 = j;
            } else if d < d2 {
                d2 = d;
            }
        }
        if d1 > config.max_hamming || (d2 != u32::MAX && d1 as f32 >= config.ratio * d2 as f32) {
            continue;
        }
        let slot = &mut best_for_cand[j1 as usize];
        if d1 < slot.0 {
            *slot = (d1, i as u32);
        }
    }
    let matches: Vec<(Vector3<f64>, Vector3<f64>)> = best_for_cand
        .iter()
        .enumerate()
        .filter(|(_, s)| s.1 != u32::MAX)
        .map(|(j, s)| (query.points[s.1 as usize], c_pts[j]))
        .collect();
    if matches.len() < config.min_matches.max(3) {
        return Err(Rejection::TooFewMatches);
    }
    let inliers_of = |t: &Isometry3<f64>| -> Vec<usize> {
        matches
            .iter()
            .enumerate()
            .filter(|(_, (q, c))| {
                let r = (q - (t.rotation * c + t.translation.vector)).norm();
                r <= config.inlier_distance + config.inlier_distance_per_m * q.z.abs()
            })
            .map(|(k, _)| k)
            .collect()
    };
    let fit = |idx: &[usize]| -> Option<Isometry3<f64>> {
        let src: Vec<Point3<f64>> = idx.iter().map(|&k| Point3::from(matches[k].1)).collect();
        let dst: Vec<Point3<f64>> = idx.iter().map(|&k| Point3::from(matches[k].0)).collect();
        umeyama(&src, &dst, false).ok().map(|s| s.isometry())
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = matches.len();
    let mut best: Vec<usize> = Vec::new();
    let mut best_t = Isometry3::identity();
    let mut iterations = config.ransac_iterations;
    let mut it = 0;
    while it < iterations {
        it += 1;
        let a = rng.random_range(0..n);
        let mut b = rng.random_range(0..n);
        let mut c = rng.random_range(0..n);
        if b == a {
            b = (b + 1) % n;
        }
        while c == a || c == b {
            c = (c + 1) % n;
        }
        // Skip samples too small to fix a rotation.
        let (pa, pb, pc) = (matches[a].1, matches[b].1, matches[c].1);
        if (pb - pa).cross(&(pc - pa)).norm() < 1e-4 {
            continue;
        }
        let Some(t) = fit(&[a, b, c]) else { continue };
        let inl = inliers_of(&t);
        if inl.len() > best.len() {
            best = inl;
            best_t = t;
            // Adaptive stopping at 99 % confidence of an all-inlier sample.
            let w = best.len() as f64 / n as f64;
            let p_good = w * w * w;
            if p_good > 0.0 && p_good < 1.0 {
                let needed = ((1.0f64 - 0.99).ln() / (1.0 - p_good).ln()).ceil();
                iterations = iterations.min(needed.max(1.0) as usize + it);
            } else if p_good >= 1.0 {
                break;
            }
        }
    }
    for _ in 0..config.refine_iterations {
        if best.len() < 3 {
            break;
        }
        let Some(t) = fit(&best) else { break };
        let inl = inliers_of(&t);
        if inl.len() < 3 {
            break;
        }
        best_t = t;
        best = inl;
    }
    if best.len() < config.min_inliers.max(3) {
        return Err(Rejection::TooFewInliers);
    }
    if (best.len() as f64) < config.min_inlier_ratio * n as f64 {
        return Err(Rejection::LowInlierRatio);
    }
    let inv = 1.0 / best.len() as f64;
    let centroid = best.iter().fold(Vector3::zeros(), |acc, &k| acc + matches[k].0) * inv;
    let mut cov = Matrix3::zeros();
    for &k in &best {
        let d = matches[k].0 - centroid;
        cov += d * d.transpose() * inv;
    }
    let mut eig = SymmetricEigen::new(cov).eigenvalues.as_slice().to_vec();
    eig.sort_by(|a, b| b.total_cmp(a));
    let spread = eig[1].max(0.0).sqrt();
    let extent = cov.trace().max(0.0).sqrt();
    if spread < config.min_spread {
        return Err(Rejection::Degenerate);
    }
    let sq: f64 = best
        .iter()
        .map(|&k| {
            let (q, c) = matches[k];
            (q - (best_t.rotation * c + best_t.translation.vector)).norm_squared()
        })
        .sum();
    let rms = (sq * inv).sqrt();
    let information = information(best.iter().map(|&k| matches[k].1), rms.max(config.sigma_floor), config);
    Ok(Verified {
        t_query_cand: best_t,
        inliers: best.len(),
        matches: n,
        rms,
        centroid_query: centroid,
        spread,
        extent,
        information,
    })
}

/// `Omega = (H^-1 + C_floor)^-1` (see the module docs); `cand_points` in the candidate frame.
fn information(cand_points: impl Iterator<Item = Vector3<f64>>, sigma: f64, config: &VerifyConfig) -> Matrix6<f64> {
    let mut h = Matrix6::zeros();
    let w = 1.0 / (sigma * sigma);
    for p in cand_points {
        let ph = hat(&p);
        let mut j = nalgebra::Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&Matrix3::identity());
        j.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-ph));
        h += j.transpose() * j * w;
    }
    let mut floor = Matrix6::zeros();
    let ft = config.floor_translation.max(1e-6).powi(2);
    let fr = config.floor_rotation_deg.to_radians().max(1e-8).powi(2);
    for i in 0..3 {
        floor[(i, i)] = ft;
        floor[(i + 3, i + 3)] = fr;
    }
    let cov = h.try_inverse().map_or(floor * 1e6, |c| c + floor);
    let omega = cov.try_inverse().unwrap_or_else(|| {
        let mut m = Matrix6::zeros();
        for i in 0..6 {
            m[(i, i)] = 1.0 / floor[(i, i)];
        }
        m
    });
    // Exact symmetry, which the pose graph checks.
    (omega + omega.transpose()) * 0.5
}

/// How well a verified transform explains the two keyframes' whole common view, not only the inliers.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ViewConsistency {
    /// Points of either keyframe that the transform puts inside the other's view, both directions summed.
    pub predicted: usize,
    /// Of those, the ones with a point of the other keyframe near them and a similar descriptor.
    pub found: usize,
    /// `found / predicted`, 0 when fewer than `view_min_predicted` points were predicted.
    pub ratio: f64,
}

/// Checks a verified `T_a_b` against everything keyframes `a` and `b` see (points in their own camera
/// frames, with the cameras' intrinsics): each point of one keyframe is moved into the other's camera and,
/// when it falls inside that camera's view (its image and the depth range of its own points), is
/// "predicted"; it is "found" when the other keyframe has a point within `view_radius + view_radius_per_m
/// * depth` with a descriptor within `view_hamming`. Both directions are summed.
///
/// A true revisit re-observes the whole common view, so most predicted points are found (detector
/// repeatability and occlusion lose some). A repeated pattern is geometrically perfect on its own points
/// but sits in a different surrounding, and the surroundings the transform brings into view do not match:
/// the ratio falls with the share of the view the pattern does not cover. Verification alone cannot see
/// this, because it only looks at matched points.
pub fn view_consistency(
    a: (&[(Isometry3<f64>, View)], &CameraIntrinsics),
    b: (&[(Isometry3<f64>, View)], &CameraIntrinsics),
    t_a_b: &Isometry3<f64>,
    config: &VerifyConfig,
) -> ViewConsistency {
    let (p1, f1) = directed(a.0, b, &t_a_b.inverse(), config);
    let (p2, f2) = directed(b.0, a, t_a_b, config);
    let (predicted, found) = (p1 + p2, f1 + f2);
    let enough = predicted >= config.view_min_predicted.max(1);
    ViewConsistency { predicted, found, ratio: if enough { found as f64 / predicted as f64 } else { 0.0 } }
}

/// Points of `src`'s keyframe (its first view) predicted in and found by `dst`; `t_dst_src` moves `src`
/// points into `dst`'s camera. The view is the first keyframe's (its image, its points' depth range); a
/// point is looked for among all of `dst`'s views (a feature one keyframe missed, a neighbour may have).
fn directed(
    src: &[(Isometry3<f64>, View)],
    dst: (&[(Isometry3<f64>, View)], &CameraIntrinsics),
    t_dst_src: &Isometry3<f64>,
    config: &VerifyConfig,
) -> (usize, usize) {
    let mut out = (0, 0);
    let (dviews, cam) = dst;
    let (Some((_, sv)), Some((_, dv))) = (src.first(), dviews.first()) else {
        return out;
    };
    let nd = dv.descriptors.len().min(dv.points.len());
    if nd == 0 {
        return out;
    }
    let (mut z_min, mut z_max) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in &dv.points[..nd] {
        z_min = z_min.min(p.z);
        z_max = z_max.max(p.z);
    }
    // The hash cell is the radius at the far end of the view, so the 27 neighbouring cells always
    // cover the search ball.
    let cell = (config.view_radius + config.view_radius_per_m * z_max).max(1e-3);
    let key = |p: &Vector3<f64>| -> [i64; 3] {
        [(p.x / cell).floor() as i64, (p.y / cell).floor() as i64, (p.z / cell).floor() as i64]
    };
    let mut pts: Vec<(Vector3<f64>, &Descriptor)> = Vec::new();
    for (t, v) in dviews {
        for i in 0..v.descriptors.len().min(v.points.len()) {
            pts.push((t.transform_point(&Point3::from(v.points[i])).coords, &v.descriptors[i]));
        }
    }
    let mut grid: std::collections::HashMap<[i64; 3], Vec<u32>> = std::collections::HashMap::new();
    for (j, (p, _)) in pts.iter().enumerate() {
        grid.entry(key(p)).or_default().push(j as u32);
    }
    let (w, h) = (f64::from(cam.width), f64::from(cam.height));
    for i in 0..sv.descriptors.len().min(sv.points.len()) {
        let p = t_dst_src.transform_point(&Point3::from(sv.points[i])).coords;
        if !(p.z >= z_min && p.z <= z_max) {
            continue;
        }
        let u = cam.fx * p.x / p.z + cam.cx;
        let v = cam.fy * p.y / p.z + cam.cy;
        if !(u >= 0.0 && v >= 0.0 && u < w && v < h) {
            continue;
        }
        out.0 += 1;
        let r = config.view_radius + config.view_radius_per_m * p.z;
        let k = key(&p);
        let mut hit = false;
        'cells: for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(list) = grid.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) else {
                        continue;
                    };
                    for &j in list {
                        let (q, d) = pts[j as usize];
                        if (q - p).norm() <= r && hamming(&sv.descriptors[i], d) <= config.view_hamming {
                            hit = true;
                            break 'cells;
                        }
                    }
                }
            }
        }
        if hit {
            out.1 += 1;
        }
    }
    out
}
