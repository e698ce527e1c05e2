//! The optimiser reaches GTSAM's optimum on the public benchmark graphs (skipped when AF_DATA is absent).
//!
//! Reference values were made with the PyPI package gtsam 4.3.0: `graph, initial = gtsam.readG2o(file, is3D)`,
//! a PriorFactorPose3/Pose2 on the smallest key as gauge, LevenbergMarquardtOptimizer with
//! relativeErrorTol = absoluteErrorTol = 1e-14 and maxIterations = 500, then `graph.error(initial)` and
//! `graph.error(result)` on the factors read from the file (without the prior).

use af_common::data::data_path;
use af_graph::load::{AnyGraph, load};
use af_graph::{ErrorModel, GraphPose, Method, Optimizer, OptimizerOptions, PoseGraph, Termination};

/// (file, GTSAM error at the file's initial guess, GTSAM optimum)
const REFERENCES: [(&str, f64, f64); 8] = [
    ("posegraph/tinyGrid3D.g2o", 143.31787355350406, 9.313909433543383),
    ("posegraph/pose3example.txt", 64941.32288798196, 18853.020732552926),
    ("posegraph/pose3example-grid.txt", 127.94104309597522, 43.49865834744958),
    ("posegraph/smallGrid3D.g2o", 83894.33343553309, 517.9253323603235),
    ("posegraph/sphere2500.g2o", 1305657.7118060864, 675.700962925939),
    ("posegraph/parking-garage.g2o", 8363.601948120006, 0.6341923996322567),
    ("posegraph/intel.g2o", 276.9978977821005, 22.502116543989043),
    ("posegraph/M3500.g2o", 1317356.2725119137, 68.95743912406378),
];

fn check<P: GraphPose<D>, const D: usize>(name: &str, mut graph: PoseGraph<P, D>, initial: f64, optimum: f64) {
    // Same cost function as GTSAM: the error at the initial guess agrees to rounding.
    let start = graph.gtsam_error();
    assert!((start - initial).abs() <= 1e-9 * initial, "{name}: initial error {start} vs GTSAM {initial}");
    let mut optimizer = Optimizer::<D>::new(OptimizerOptions::default());
    let report = optimizer.optimize(&mut graph).unwrap();
    assert_eq!(report.termination, Termination::Converged, "{name}: {report:?}");
    let end = graph.gtsam_error();
    assert!((end - report.final_cost).abs() <= 1e-9 * end.max(1.0));
    // Within 0.1 % of GTSAM's optimum, and not below it beyond rounding (it is the minimum of this cost).
    assert!(end <= optimum * 1.001, "{name}: final error {end} vs GTSAM optimum {optimum}");
    assert!(end >= optimum * (1.0 - 1e-7), "{name}: final error {end} below the optimum {optimum}");
}

#[test]
fn benchmark_graphs_reach_the_gtsam_optimum() {
    for (rel, initial, optimum) in REFERENCES {
        let Some(path) = data_path(rel) else { continue };
        match load(&path).unwrap().graph {
            AnyGraph::Se3(g) => check(rel, g, initial, optimum),
            AnyGraph::Se2(g) => check(rel, g, initial, optimum),
        }
    }
}

#[test]
fn gauss_newton_and_the_g2o_error_model() {
    let Some(path) = data_path("posegraph/smallGrid3D.g2o") else {
        return;
    };
    let AnyGraph::Se3(graph) = load(&path).unwrap().graph else { panic!("smallGrid3D is SE(3)") };
    let mut gn = graph.clone();
    let opts = OptimizerOptions { method: Method::GaussNewton, ..Default::default() };
    Optimizer::<6>::new(opts).optimize(&mut gn).unwrap();
    assert!((gn.gtsam_error() - 517.9253323603235).abs() < 1e-6 * 517.9);

    // Minimising g2o's own error gives a lower g2o chi2 than GTSAM's optimum does, and vice versa.
    let mut g2o = graph.clone();
    let opts = OptimizerOptions { error_model: ErrorModel::G2o, ..Default::default() };
    let report = Optimizer::<6>::new(opts).optimize(&mut g2o).unwrap();
    assert_eq!(report.termination, Termination::Converged);
    assert!((report.final_cost - 0.5 * g2o.chi2(ErrorModel::G2o)).abs() < 1e-9 * report.final_cost);
    assert!(g2o.chi2(ErrorModel::G2o) < gn.chi2(ErrorModel::G2o));
    assert!(g2o.gtsam_error() > gn.gtsam_error());
}
