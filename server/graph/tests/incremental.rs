//! `OptimizerOptions::max_extension`: the step on the held factor bordered by new nodes and edges is the exact
//! Gauss-Newton step when the factor is exact, repeated steps reach the batch optimum, and the solver falls
//! back to a factorisation where the extension cannot apply.

use af_graph::{Edge, GncOptions, Method, NodeKey, Optimizer, OptimizerOptions, PoseGraph3};
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn key(seq: u64) -> NodeKey {
    NodeKey::new(0, 0, seq)
}

/// A robot driving a 40-pose circle twice: truth, and odometry increments with noise.
struct Walk {
    truth: Vec<Isometry3<f64>>,
    odometry: Vec<Isometry3<f64>>,
    rng: ChaCha8Rng,
}

const PER_LAP: usize = 40;

fn noise(rng: &mut ChaCha8Rng, t: f64, r: f64) -> Isometry3<f64> {
    let mut v = || rng.random_range(-1.0..1.0);
    Isometry3::from_parts(
        Translation3::new(t * v(), t * v(), t * v()),
        UnitQuaternion::from_scaled_axis(Vector3::new(r * v(), r * v(), r * v())),
    )
}

fn walk(n: usize, seed: u64) -> Walk {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let truth: Vec<Isometry3<f64>> = (0..n)
        .map(|i| {
            let a = std::f64::consts::TAU * i as f64 / PER_LAP as f64;
            Isometry3::from_parts(
                Translation3::new(10.0 * a.cos(), 10.0 * a.sin(), 0.1 * (3.0 * a).sin()),
                UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, a + 1.5)),
            )
        })
        .collect();
    let odometry = (1..n).map(|i| truth[i - 1].inv_mul(&truth[i]) * noise(&mut rng, 0.05, 0.01)).collect();
    Walk { truth, odometry, rng }
}

fn info(t: f64, r: f64) -> Matrix6<f64> {
    Matrix6::from_diagonal(&nalgebra::Vector6::new(
        1.0 / (t * t),
        1.0 / (t * t),
        1.0 / (t * t),
        1.0 / (r * r),
        1.0 / (r * r),
        1.0 / (r * r),
    ))
}

/// Adds node `i` (dead-reckoned from node `i - 1`), its odometry edge and loops to the previous lap.
fn add_pose(g: &mut PoseGraph3, w: &mut Walk, i: usize) {
    let initial = if i == 0 { w.truth[0] } else { g.poses()[i - 1] * w.odometry[i - 1] };
    g.add_node(key(i as u64), initial).unwrap();
    if i > 0 {
        let mut e = Edge::new(key(i as u64 - 1), key(i as u64), w.odometry[i - 1], info(0.05, 0.01));
        e.known_inlier = true;
        g.add_edge(e).unwrap();
    }
    if i >= PER_LAP {
        for j in [i - PER_LAP, i - PER_LAP + 1] {
            let z = w.truth[i].inv_mul(&w.truth[j]) * noise(&mut w.rng, 0.02, 0.005);
            g.add_edge(Edge::new(key(i as u64), key(j as u64), z, info(0.02, 0.005))).unwrap();
        }
    }
}

/// The graph of the walk's first `count` poses.
fn first_poses(w: &mut Walk, count: usize) -> PoseGraph3 {
    let mut g = PoseGraph3::new();
    for i in 0..count {
        add_pose(&mut g, w, i);
    }
    g
}

/// The graph at its optimum, by a batch Levenberg-Marquardt solve from scratch.
fn batch_optimum(g: &PoseGraph3) -> (PoseGraph3, f64) {
    let mut batch = g.clone();
    let r = Optimizer::new(OptimizerOptions::default()).optimize(&mut batch).unwrap();
    (batch, r.final_cost)
}

fn max_pose_difference(a: &PoseGraph3, b: &PoseGraph3) -> f64 {
    a.poses()
        .iter()
        .zip(b.poses())
        .map(|(p, q)| {
            let d = p.inv_mul(q);
            d.translation.vector.norm().max(d.rotation.angle())
        })
        .fold(0.0, f64::max)
}

fn gauss_newton_once() -> OptimizerOptions {
    OptimizerOptions { method: Method::GaussNewton, max_iterations: 1, ..Default::default() }
}

fn extending(max_extension: usize, max_iterations: usize) -> OptimizerOptions {
    OptimizerOptions { max_extension, max_iterations, ..Default::default() }
}

#[test]
fn extended_step_is_the_exact_gauss_newton_step_when_the_factor_is_exact() {
    let mut w = walk(70, 1);
    let mut g = first_poses(&mut w, 55);
    let mut opt = Optimizer::new(OptimizerOptions { max_extension: 64, ..gauss_newton_once() });
    // A factorisation at x0: one Gauss-Newton step, then back to x0 so that the held factor is H(x0).
    let x0: Vec<Isometry3<f64>> = g.poses().to_vec();
    opt.optimize(&mut g).unwrap();
    for (i, p) in x0.iter().enumerate() {
        g.set_pose(key(i as u64), *p).unwrap();
    }
    for i in 55..62 {
        add_pose(&mut g, &mut w, i);
    }
    let mut exact = g.clone();
    let r = opt.optimize(&mut g).unwrap();
    assert!(r.extended, "{r:?}");
    assert!(!r.symbolic_analysis);
    let r_exact = Optimizer::new(gauss_newton_once()).optimize(&mut exact).unwrap();
    assert!(!r_exact.extended);
    let diff = max_pose_difference(&g, &exact);
    assert!(diff < 1e-9, "extended and exact steps differ by {diff}");
    assert!((r.final_cost - r_exact.final_cost).abs() <= 1e-9 * r_exact.final_cost);
    assert!(r.final_cost < 0.5 * r.initial_cost, "{r:?}");
}

#[test]
fn repeated_extended_steps_reach_the_batch_optimum() {
    let n = 75;
    let mut w = walk(n, 2);
    let mut g = PoseGraph3::new();
    let mut opt = Optimizer::new(extending(48, 1));
    let (mut extended, mut factorised) = (0, 0);
    for i in 0..n {
        add_pose(&mut g, &mut w, i);
        if i % 3 == 2 {
            let r = opt.optimize(&mut g).unwrap();
            // The first lap is an odometry chain at zero cost: nothing to factorise or extend.
            if i < PER_LAP {
                continue;
            }
            if r.extended {
                extended += 1;
            } else {
                factorised += 1;
            }
        }
    }
    // Calls without new nodes keep converging on the held factor.
    for _ in 0..40 {
        opt.optimize(&mut g).unwrap();
    }
    let (batch, batch_cost) = batch_optimum(&g);
    let cost = Optimizer::new(OptimizerOptions::default()).cost(&g, None);
    assert!((cost - batch_cost).abs() <= 1e-6 * batch_cost, "incremental {cost} vs batch {batch_cost}");
    assert!(max_pose_difference(&g, &batch) < 1e-4);
    // Most calls with loops ran on the held factor; the extension limit forced a factorisation.
    assert!(extended >= 3 * factorised, "{extended} extended, {factorised} factorised");
    assert!(factorised >= 1, "{factorised} factorisations");
}

#[test]
fn falls_back_to_a_factorisation_when_the_extension_cannot_apply() {
    let mut w = walk(50, 3);
    let mut g = first_poses(&mut w, 45);
    let mut opt = Optimizer::new(extending(64, 1));
    // No factor held yet.
    let r = opt.optimize(&mut g).unwrap();
    assert!(!r.extended && r.symbolic_analysis);
    // More new nodes than allowed.
    for i in 45..50 {
        add_pose(&mut g, &mut w, i);
    }
    opt.options.max_extension = 3;
    let r = opt.optimize(&mut g).unwrap();
    assert!(!r.extended && r.symbolic_analysis);
    opt.options.max_extension = 64;
    // A node of a second robot with no edge is its own component, held by a new gauge.
    g.add_node(NodeKey::new(1, 0, 0), Isometry3::identity()).unwrap();
    let r = opt.optimize(&mut g).unwrap();
    assert!(!r.extended, "{r:?}");
}

#[test]
fn gnc_over_the_new_edges_runs_on_the_held_factor_and_rejects_a_false_loop() {
    let mut w = walk(70, 4);
    let mut g = first_poses(&mut w, 55);
    // Judged loops are held as known inliers (as the mapper holds them): GNC judges the new edges only.
    for k in 0..g.num_edges() {
        g.set_edge_known_inlier(k, true);
    }
    let mut opt = Optimizer::new(extending(64, 10));
    opt.optimize(&mut g).unwrap();
    for i in 55..60 {
        add_pose(&mut g, &mut w, i);
    }
    let clean = g.clone();
    // A false loop from node 59 to node 10: 3 m and 40 degrees off the truth.
    let off = Isometry3::from_parts(
        Translation3::new(3.0, 0.0, 0.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.7)),
    );
    let z = w.truth[59].inv_mul(&w.truth[10]) * off;
    let bad = g.add_edge(Edge::new(key(59), key(10), z, info(0.02, 0.005))).unwrap();
    let r = opt.optimize_gnc(&mut g, &GncOptions::default()).unwrap();
    assert_eq!(r.rejected, vec![bad]);
    assert!(r.initial.extended && r.last.extended, "{r:?}");
    // Most of GNC's linearisations ran on the held factor (a step gone stale under the changing weights
    // makes the next one factorise).
    assert!(
        4 * (opt.symbolic_analyses() - 1) < r.iterations,
        "{} analyses for {} linearisations",
        opt.symbolic_analyses(),
        r.iterations
    );
    // The result is the optimum without the false loop.
    let (batch, _) = batch_optimum(&clean);
    let diff = max_pose_difference(&g, &batch);
    assert!(diff < 1e-3, "{diff} from the optimum without the false loop");
}
