//! Geometric verification on synthetic keyframe pairs.

mod common;

use af_map::verify::{Rejection, VerifyConfig, View, verify};
use common::{gauss, perturb, pose_error, random_descriptor};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

struct Pair {
    q_desc: Vec<[u8; 32]>,
    q_pts: Vec<Vector3<f64>>,
    c_desc: Vec<[u8; 32]>,
    c_pts: Vec<Vector3<f64>>,
}

/// `n` landmarks seen by both cameras (`T_q_c` apart) with depth noise; in `wrong` of them the candidate's
/// descriptor belongs to another landmark, so descriptor matching pairs the wrong points.
fn pair(n: usize, wrong: f64, t_q_c: &Isometry3<f64>, seed: u64) -> Pair {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let t_c_q = t_q_c.inverse();
    let mut p = Pair { q_desc: vec![], q_pts: vec![], c_desc: vec![], c_pts: vec![] };
    let descs: Vec<[u8; 32]> = (0..n).map(|_| random_descriptor(&mut rng)).collect();
    let mut owner: Vec<usize> = (0..n).collect();
    // Shuffle the descriptor owners of a `wrong` fraction among themselves.
    let shuffled: Vec<usize> = (0..n).filter(|_| rng.random_bool(wrong)).collect();
    for (a, &i) in shuffled.iter().enumerate() {
        owner[i] = shuffled[(a + 1) % shuffled.len()];
    }
    for i in 0..n {
        let q = Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-1.5..1.5), rng.random_range(1.0..5.0));
        let c = t_c_q * nalgebra::Point3::from(q);
        let noisy = |v: Vector3<f64>, rng: &mut ChaCha8Rng| v * (1.0 + gauss(rng) * (0.002 + 0.0015 * v.z * v.z) / v.z);
        p.q_desc.push(perturb(&descs[i], 0.02, &mut rng));
        p.q_pts.push(noisy(q, &mut rng));
        p.c_desc.push(perturb(&descs[owner[i]], 0.02, &mut rng));
        p.c_pts.push(noisy(c.coords, &mut rng));
    }
    p
}

fn t_q_c() -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(0.4, -0.1, 0.3), UnitQuaternion::from_euler_angles(0.05, 0.2, -0.03))
}

#[test]
fn recovers_the_relative_pose_with_half_the_matches_wrong() {
    let truth = t_q_c();
    for seed in 0..5 {
        let p = pair(400, 0.5, &truth, seed);
        let q = View { descriptors: &p.q_desc, points: &p.q_pts, nodes: None };
        let c = View { descriptors: &p.c_desc, points: &p.c_pts, nodes: None };
        let v = verify(&q, &[(Isometry3::identity(), c)], &VerifyConfig::default(), seed).unwrap();
        let (dt, dr) = pose_error(&v.t_query_cand, &truth);
        println!(
            "seed {seed}: matches {} inliers {} rms {:.4} m, error {:.2} mm {:.3} deg",
            v.matches,
            v.inliers,
            v.rms,
            dt * 1e3,
            dr
        );
        assert!(dt < 0.01 && dr < 0.5, "error {dt} m {dr} deg");
        assert!(v.inliers >= 150 && v.inliers <= 260, "inliers {}", v.inliers);
        // The information matrix is symmetric positive definite and no more certain than the floors.
        let info = v.information;
        assert!((info - info.transpose()).amax() == 0.0 && info.cholesky().is_some());
        let cov = info.try_inverse().unwrap();
        let cfg = VerifyConfig::default();
        for i in 0..3 {
            assert!(cov[(i, i)].sqrt() >= cfg.floor_translation * 0.999);
            assert!(cov[(i + 3, i + 3)].sqrt() >= cfg.floor_rotation_deg.to_radians() * 0.999);
        }
    }
}

#[test]
fn neighbour_points_move_through_odometry() {
    // The candidate's points split over two keyframes: the second one 0.3 m further along.
    let truth = t_q_c();
    let p = pair(300, 0.3, &truth, 9);
    let t_c_nb =
        Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.3), UnitQuaternion::from_euler_angles(0.0, 0.1, 0.0));
    let nb_pts: Vec<Vector3<f64>> =
        p.c_pts[150..].iter().map(|x| t_c_nb.inverse_transform_point(&(*x).into()).coords).collect();
    let q = View { descriptors: &p.q_desc, points: &p.q_pts, nodes: None };
    let c = View { descriptors: &p.c_desc[..150], points: &p.c_pts[..150], nodes: None };
    let nb = View { descriptors: &p.c_desc[150..], points: &nb_pts, nodes: None };
    let v = verify(&q, &[(Isometry3::identity(), c), (t_c_nb, nb)], &VerifyConfig::default(), 1).unwrap();
    let (dt, dr) = pose_error(&v.t_query_cand, &truth);
    assert!(dt < 0.01 && dr < 0.5, "error {dt} m {dr} deg");
    assert!(v.inliers > 150, "both keyframes contribute: {} inliers", v.inliers);
}

#[test]
fn unrelated_and_degenerate_pairs_are_rejected() {
    let a = pair(400, 0.0, &t_q_c(), 1);
    let b = pair(400, 0.0, &t_q_c(), 2);
    let q = View { descriptors: &a.q_desc, points: &a.q_pts, nodes: None };
    let c = View { descriptors: &b.c_desc, points: &b.c_pts, nodes: None };
    let r = verify(&q, &[(Isometry3::identity(), c)], &VerifyConfig::default(), 0);
    assert!(matches!(r, Err(Rejection::TooFewMatches | Rejection::TooFewInliers)), "{r:?}");

    // Unrelated descriptors that happen to match (a relaxed threshold) but random geometry.
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let rand_pts: Vec<Vector3<f64>> = (0..400)
        .map(|_| Vector3::new(rng.random_range(-2.0..2.0), rng.random_range(-1.5..1.5), rng.random_range(1.0..5.0)))
        .collect();
    let c = View { descriptors: &a.c_desc, points: &rand_pts, nodes: None };
    let r = verify(&q, &[(Isometry3::identity(), c)], &VerifyConfig::default(), 0);
    assert!(matches!(r, Err(Rejection::TooFewInliers | Rejection::LowInlierRatio)), "{r:?}");

    // All matched points within a 5 cm ball: the rotation is not determined.
    let small: Vec<Vector3<f64>> =
        a.q_pts.iter().map(|x| Vector3::new(0.0, 0.0, 2.0) + (x - Vector3::new(0.0, 0.0, 3.0)) * 0.02).collect();
    let truth = t_q_c();
    let small_c: Vec<Vector3<f64>> = small.iter().map(|x| truth.inverse_transform_point(&(*x).into()).coords).collect();
    let q = View { descriptors: &a.q_desc, points: &small, nodes: None };
    let c = View { descriptors: &a.c_desc, points: &small_c, nodes: None };
    let r = verify(&q, &[(Isometry3::identity(), c)], &VerifyConfig::default(), 0);
    assert_eq!(r.err(), Some(Rejection::Degenerate));
}
