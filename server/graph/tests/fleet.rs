//! Multi-robot graphs optimise as one fleet graph (skipped when AF_DATA is absent).
//!
//! GTSAM references (PyPI gtsam 4.3.0) were made as in tests/benchmarks.rs, on the distributed-mapper folders
//! merged into one file (all vertices, edges listed by two robots kept once) and on Kimera-RPGO's files.

use std::collections::HashSet;

use af_common::data::data_path;
use af_graph::load::{AnyGraph, LoadError, load};
use af_graph::{GncOptions, NodeKey, Optimizer, OptimizerOptions, PoseGraph3, Termination};

fn se3(rel: &str) -> Option<(PoseGraph3, af_graph::load::LoadedGraph)> {
    let path = data_path(rel)?;
    let loaded = load(&path).unwrap();
    match &loaded.graph {
        AnyGraph::Se3(g) => Some((g.clone(), loaded)),
        AnyGraph::Se2(_) => panic!("{rel} is SE(3)"),
    }
}

#[test]
fn distributed_mapper_robots_merge_into_one_graph() {
    // (folder, robots, nodes, unique edges, GTSAM error at the initial guess, GTSAM optimum)
    let cases = [
        ("posegraph/multirobot-distmapper/example_2robots", 2, 16, 28, 4.582746817668777, 0.4933538237262741),
        ("posegraph/multirobot-distmapper/example_4robots", 4, 64, 144, 25.260632706027152, 2.7766136346508703),
    ];
    for (rel, robots, nodes, edges, initial, optimum) in cases {
        let Some((mut g, loaded)) = se3(rel) else {
            continue;
        };
        assert_eq!((g.num_nodes(), g.num_edges()), (nodes, edges), "{rel}");
        assert!(loaded.duplicates_dropped > 0, "inter-robot edges are listed by both robots");
        let robot_ids: HashSet<u32> = g.keys().iter().map(|k| k.robot).collect();
        assert_eq!(robot_ids.len(), robots);
        // Symbol ids decode to (robot, 0, index) and are written back unchanged.
        assert_eq!(g.key(0), NodeKey::new(0, 0, 0));
        assert_eq!(loaded.ids[0], 6989586621679009792);
        let inter = g.edges().iter().filter(|e| e.from.robot != e.to.robot).count();
        assert!(inter > 0);
        assert!((g.gtsam_error() - initial).abs() < 1e-9 * initial);
        let report = Optimizer::<6>::new(OptimizerOptions::default()).optimize(&mut g).unwrap();
        assert_eq!(report.termination, Termination::Converged);
        assert!((g.gtsam_error() - optimum).abs() <= 1e-3 * optimum, "{rel}: {} vs {optimum}", g.gtsam_error());
    }
}

#[test]
fn kimera_rpgo_edge_order_does_not_matter() {
    let Some((mut ordered, _)) = se3("posegraph/kimera-rpgo-tests/ordered.g2o") else {
        return;
    };
    let Some((mut unordered, _)) = se3("posegraph/kimera-rpgo-tests/unordered.g2o") else {
        return;
    };
    for g in [&mut ordered, &mut unordered] {
        Optimizer::<6>::new(OptimizerOptions::default()).optimize(g).unwrap();
        assert!((g.gtsam_error() - 0.05798591688750823).abs() <= 1e-3 * 0.058, "{}", g.gtsam_error());
    }
    for (k, pose) in ordered.poses().iter().enumerate() {
        let other = unordered.pose(ordered.key(k)).unwrap();
        assert!((pose.translation.vector - other.translation.vector).norm() < 1e-6);
    }
}

#[test]
fn kimera_outdoor_fleet_graph_with_gnc() {
    let Some((mut g, loaded)) = se3("posegraph/multirobot-kimera-outdoor") else {
        return;
    };
    assert!(!loaded.had_vertices, "CSV graphs start from the odometry chains");
    assert_eq!(g.num_nodes(), 220 + 135 + 212 + 227 + 185 + 97);
    let loops: Vec<usize> = (0..g.num_edges()).filter(|&k| !g.edges()[k].known_inlier).collect();
    assert_eq!(loops.len(), 122);

    // Plain least squares over all loops, for comparison.
    let mut ls = g.clone();
    Optimizer::<6>::new(OptimizerOptions::default()).optimize(&mut ls).unwrap();

    let mut optimizer = Optimizer::<6>::new(OptimizerOptions::default());
    let gnc = GncOptions::default();
    let report = optimizer.optimize_gnc(&mut g, &gnc).unwrap();
    assert!(report.converged);
    let rejected: HashSet<usize> = report.rejected.iter().copied().collect();
    assert!(
        !rejected.is_empty() && rejected.len() < loops.len(),
        "rejected {} of {} loops",
        rejected.len(),
        loops.len()
    );
    assert!(rejected.iter().all(|&k| !g.edges()[k].known_inlier));

    // Truncated least squares at its threshold: every kept loop fits, every rejected one does not, and the
    // robust estimate scores far better under that objective than least squares over all loops.
    let c2 = report.threshold;
    let model = optimizer.options.error_model;
    let tls = |h: &PoseGraph3| (0..h.num_edges()).map(|k| h.edge_chi2(k, model).min(c2)).sum::<f64>();
    for k in 0..g.num_edges() {
        let s = g.edge_chi2(k, model);
        if rejected.contains(&k) {
            assert!(s > c2, "rejected edge {k} fits: {s}");
        } else {
            assert!(s <= c2, "kept edge {k} does not fit: {s}");
        }
    }
    assert!(tls(&g) < 0.5 * tls(&ls), "TLS objective {} vs least squares {}", tls(&g), tls(&ls));

    // Every robot stays tied to the fleet through kept inter-robot loops.
    let mut parent: Vec<u32> = (0..6).collect();
    fn find(p: &mut [u32], mut x: u32) -> u32 {
        while p[x as usize] != x {
            x = p[x as usize];
        }
        x
    }
    for &k in &loops {
        let e = &g.edges()[k];
        if !rejected.contains(&k) && e.from.robot != e.to.robot {
            let (a, b) = (find(&mut parent, e.from.robot), find(&mut parent, e.to.robot));
            parent[a.max(b) as usize] = a.min(b);
        }
    }
    assert!((0..6).all(|r| find(&mut parent, r) == 0), "a robot lost all its loops: {parent:?}");
}

#[test]
fn folder_errors_name_file_and_line() {
    let dir = std::env::temp_dir().join(format!("af-graph-fleet-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let info = "1 0 0 0 0 0 1 0 0 0 0 1 0 0 0 1 0 0 1 0 1";
    std::fs::write(
        dir.join("0.g2o"),
        format!("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE3:QUAT 0 9 1 0 0 0 0 0 1 {info}\n"),
    )
    .unwrap();
    std::fs::write(dir.join("1.g2o"), "VERTEX_SE3:QUAT 1 1 0 0 0 0 0 1\n").unwrap();
    let err = load(&dir).unwrap_err();
    assert!(matches!(err, LoadError::G2o(_)));
    let msg = err.to_string();
    assert!(msg.contains("0.g2o: line 2: refers to vertex 9"), "{msg}");
    std::fs::write(dir.join("1.g2o"), "VERTEX_SE3:QUAT 0 1 0 0 0 0 0 1\n").unwrap();
    let msg = load(&dir).unwrap_err().to_string();
    assert!(msg.contains("1.g2o: line 1: vertex 0 was already declared in") && msg.contains("0.g2o line 1"), "{msg}");
    std::fs::write(dir.join("1.g2o"), "VERTEX_SE2 1 1 0 0\n").unwrap();
    let msg = load(&dir).unwrap_err().to_string();
    assert!(msg.contains("1.g2o: line 1: an SE(2) vertex in a graph that started with SE(3)"), "{msg}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn edge_only_files_start_from_the_odometry_chain() {
    let Some(path) = data_path("posegraph/tinyGrid3D.g2o") else {
        return;
    };
    let text = std::fs::read_to_string(&path).unwrap();
    let edges: String = text.lines().filter(|l| l.starts_with("EDGE")).map(|l| format!("{l}\n")).collect();
    let dir = std::env::temp_dir().join(format!("af-graph-edges-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("edges.g2o");
    std::fs::write(&file, edges).unwrap();
    let loaded = load(&file).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(!loaded.had_vertices);
    let AnyGraph::Se3(mut g) = loaded.graph else { panic!("SE(3)") };
    assert_eq!(g.num_nodes(), 9);
    // Node k+1 = node k composed with the odometry edge k -> k+1.
    for e in g.edges().iter().filter(|e| e.known_inlier) {
        let (a, b) = (g.pose(e.from).unwrap(), g.pose(e.to).unwrap());
        assert!(((a * e.t_from_to).to_homogeneous() - b.to_homogeneous()).abs().max() < 1e-12);
    }
    Optimizer::<6>::new(OptimizerOptions::default()).optimize(&mut g).unwrap();
    assert!((g.gtsam_error() - 9.313909433543383).abs() < 1e-3 * 9.31, "{}", g.gtsam_error());
}
