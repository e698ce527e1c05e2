//! Graduated non-convexity rejects false loop closures (skipped when AF_DATA is absent).

use std::collections::HashSet;

use af_common::data::data_path;
use af_graph::load::{AnyGraph, load};
use af_graph::{Edge, GncOptions, Optimizer, OptimizerOptions, PoseGraph3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn sphere2500() -> Option<PoseGraph3> {
    let path = data_path("posegraph/sphere2500.g2o")?;
    match load(&path).unwrap().graph {
        AnyGraph::Se3(g) => Some(g),
        AnyGraph::Se2(_) => panic!("sphere2500 is SE(3)"),
    }
}

/// Adds `count` loop closures between random node pairs with random relative poses (rotation up to pi about a
/// random axis, translation up to 10 m per axis) and the information matrix of a true loop closure of the
/// file. Returns the indices of the new edges.
fn add_false_loops(graph: &mut PoseGraph3, count: usize, seed: u64) -> HashSet<usize> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = graph.num_nodes();
    let information = graph.edges().iter().find(|e| !e.known_inlier).expect("sphere2500 has loops").information;
    let mut added = HashSet::new();
    while added.len() < count {
        let i = rng.random_range(0..n);
        let j = rng.random_range(0..n);
        if i.abs_diff(j) < 2 {
            continue;
        }
        let axis = Vector3::new(rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0), rng.random_range(-1.0..1.0));
        if axis.norm() < 1e-3 {
            continue;
        }
        let angle = rng.random_range(0.0..std::f64::consts::PI);
        let t = Translation3::new(
            rng.random_range(-10.0..10.0),
            rng.random_range(-10.0..10.0),
            rng.random_range(-10.0..10.0),
        );
        let z = Isometry3::from_parts(t, UnitQuaternion::from_scaled_axis(axis.normalize() * angle));
        let edge = Edge::new(graph.key(i), graph.key(j), z, information);
        added.insert(graph.add_edge(edge).unwrap());
    }
    added
}

#[test]
fn gnc_rejects_false_loop_closures_on_sphere2500() {
    let Some(clean) = sphere2500() else { return };
    let mut clean_opt = clean.clone();
    Optimizer::<6>::new(OptimizerOptions::default()).optimize(&mut clean_opt).unwrap();
    let clean_optimum = clean_opt.gtsam_error();

    // 10 % of the edge count as false loops, from the file's initial guess.
    let mut corrupted = clean.clone();
    let n_false = clean.num_edges() / 10;
    let false_edges = add_false_loops(&mut corrupted, n_false, 2020);
    let mut optimizer = Optimizer::<6>::new(OptimizerOptions::default());
    let report = optimizer.optimize_gnc(&mut corrupted, &GncOptions::default()).unwrap();
    assert!(report.converged, "{report:?}");

    let rejected: HashSet<usize> = report.rejected.iter().copied().collect();
    let caught = false_edges.intersection(&rejected).count();
    let true_loops: Vec<usize> = (0..clean.num_edges()).filter(|&k| !clean.edges()[k].known_inlier).collect();
    let true_rejected = true_loops.iter().filter(|k| rejected.contains(k)).count();
    assert!(report.rejected.iter().all(|&k| !corrupted.edges()[k].known_inlier), "odometry is never rejected");
    assert!(caught as f64 >= 0.95 * n_false as f64, "rejected {caught} of {n_false} false loops");
    let kept = clean.num_edges() - true_rejected;
    assert!(kept as f64 >= 0.99 * clean.num_edges() as f64, "kept {kept} of {} true edges", clean.num_edges());
    assert!(
        (true_rejected as f64) <= 0.01 * true_loops.len() as f64,
        "rejected {true_rejected} of {} true loop closures",
        true_loops.len()
    );

    // The estimate, scored on the true edges only, is within 1 % of the clean optimum.
    let mut scored = clean.clone();
    for (k, pose) in corrupted.poses().iter().enumerate() {
        scored.set_pose(corrupted.key(k), *pose).unwrap();
    }
    let error = scored.gtsam_error();
    assert!(error <= 1.01 * clean_optimum, "error on true edges {error} vs clean optimum {clean_optimum}");
}
