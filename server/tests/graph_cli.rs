//! `af-server graph optimize`: output line, written g2o, robust modes and input errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use af_common::data::data_path;
use af_common::g2o::G2oGraph;

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_af-server")).args(args).output().expect("af-server runs")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("af-server-graph-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// `key=value` fields of the `graph ...` summary line.
fn summary(stdout: &str) -> Vec<(String, String)> {
    let line = stdout.lines().find(|l| l.starts_with("graph ")).expect("summary line");
    line.split_whitespace()
        .skip(1)
        .map(|kv| {
            let (k, v) = kv.split_once('=').expect("key=value");
            (k.to_string(), v.to_string())
        })
        .collect()
}

fn field(fields: &[(String, String)], key: &str) -> f64 {
    fields.iter().find(|(k, _)| k == key).unwrap_or_else(|| panic!("no {key}")).1.parse().unwrap()
}

fn optimize(input: &Path, out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["graph", "optimize", "--in", input.to_str().unwrap(), "--out", out.to_str().unwrap()];
    args.extend_from_slice(extra);
    let o = run(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap()
}

#[test]
fn optimizes_a_g2o_file_and_writes_the_same_ids() {
    let Some(input) = data_path("posegraph/smallGrid3D.g2o") else {
        return;
    };
    let dir = temp_dir("small");
    let out = dir.join("out.g2o");
    let stdout = optimize(&input, &out, &["--max-iters", "50"]);
    let f = summary(&stdout);
    let keys: Vec<&str> = f.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(keys, ["nodes", "edges", "initial_chi2", "final_chi2", "iterations", "time_ms"]);
    assert_eq!((field(&f, "nodes"), field(&f, "edges")), (125.0, 297.0));
    assert!(field(&f, "final_chi2") < 0.01 * field(&f, "initial_chi2"));
    let written = G2oGraph::read(&out).unwrap();
    let original = G2oGraph::read(&input).unwrap();
    assert_eq!(written.vertices.len(), original.vertices.len());
    assert!(written.vertices.iter().zip(&original.vertices).all(|(a, b)| a.id == b.id));
    assert_eq!(written.edges.len(), original.edges.len());
    // The g2o error model minimises the printed chi2 itself: lower than the geodesic optimum's.
    let g2o = summary(&optimize(&input, &out, &["--error", "g2o"]));
    assert!(field(&g2o, "final_chi2") < field(&f, "final_chi2"));
    let gn = summary(&optimize(&input, &out, &["--method", "gn"]));
    assert!((field(&gn, "final_chi2") - field(&f, "final_chi2")).abs() < 1e-4 * field(&f, "final_chi2"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn robust_modes_on_the_kimera_fleet() {
    let Some(input) = data_path("posegraph/multirobot-kimera-outdoor") else {
        return;
    };
    let dir = temp_dir("kimera");
    let out = dir.join("fleet.g2o");
    for robust in ["huber", "cauchy"] {
        let f = summary(&optimize(&input, &out, &["--robust", robust]));
        assert_eq!(field(&f, "nodes"), 1076.0);
    }
    let stdout = optimize(&input, &out, &["--robust", "gnc"]);
    let f = summary(&stdout);
    let rejected_lines: Vec<&str> = stdout.lines().filter(|l| l.starts_with("rejected ")).collect();
    assert_eq!(field(&f, "rejected") as usize, rejected_lines.len());
    assert!(!rejected_lines.is_empty());
    assert!(
        rejected_lines.iter().all(|l| l.contains(" from=r") && l.contains("measurements.csv:")),
        "{rejected_lines:?}"
    );
    // The fleet graph is written with GTSAM Symbol ids, one letter per robot.
    let written = G2oGraph::read(&out).unwrap();
    let letters: std::collections::BTreeSet<u8> = written.vertices.iter().map(|v| (v.id >> 56) as u8).collect();
    assert_eq!(letters.into_iter().collect::<Vec<_>>(), b"abcdef".to_vec());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_reported_with_its_line() {
    let dir = temp_dir("bad");
    let input = dir.join("bad.g2o");
    std::fs::write(&input, "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 -1 0 1\n").unwrap();
    let o = run(&["graph", "optimize", "--in", input.to_str().unwrap(), "--out", dir.join("o.g2o").to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("bad.g2o: line 3: EDGE_SE2: information matrix is not positive definite"), "{stderr}");
    let o = run(&["graph", "optimize", "--in", "/nonexistent.g2o", "--out", "/tmp/x.g2o"]);
    assert_eq!(o.status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}
