//! af-eval's command-line contract: output format, defaults, and exit code 2 with a message naming the
//! file and line for bad input. Uses generated trajectories only.

use af_common::se3::so3_exp;
use af_common::tum::{Trajectory, write_tum};
use nalgebra::{Isometry3, Translation3, Vector3};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn af_eval(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_af-eval")).args(args).output().expect("run af-eval")
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("af-eval-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Ground truth at 100 Hz and an estimate at 30 Hz, 3 ms late, moved by a rigid transform and with a
/// 1 cm world-x bias on every other pose, so ATE and RPE are known in closed form.
fn write_pair(dir: &Path) -> (String, String) {
    let pose = |t: f64| {
        Isometry3::from_parts(
            Translation3::new(t.sin(), 0.5 * t, (0.3 * t).cos()),
            so3_exp(&Vector3::new(0.1 * t, 0.2, -0.3 * t)),
        )
    };
    let gt_stamps: Vec<f64> = (0..400).map(|i| 1000.0 + i as f64 * 0.01).collect();
    let gt = Trajectory::from_parts(gt_stamps.clone(), gt_stamps.iter().map(|&t| pose(t - 1000.0)).collect()).unwrap();
    let est_stamps: Vec<f64> = (0..100).map(|k| 1000.003 + k as f64 * 0.03).collect();
    let est_poses = (0..100)
        .map(|k| {
            // The matching ground-truth pose is the one at 1000 + 0.03 k (3 ms away).
            let p = pose(0.03 * k as f64);
            let bias = if k % 2 == 1 { 0.01 } else { 0.0 };
            Translation3::new(bias, 0.0, 0.0) * p
        })
        .collect();
    let est = Trajectory::from_parts(est_stamps, est_poses).unwrap();
    let (g, e) = (dir.join("gt.txt"), dir.join("est.txt"));
    write_tum(&g, &gt).unwrap();
    write_tum(&e, &est).unwrap();
    (g.display().to_string(), e.display().to_string())
}

fn field(line: &str, key: &str) -> f64 {
    line.split_whitespace()
        .find_map(|f| f.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("{key} missing in {line}"))
        .parse()
        .unwrap()
}

#[test]
fn eval_cli_prints_one_line_with_known_values() {
    let dir = temp_dir("ok");
    let (gt, est) = write_pair(&dir);

    // Unaligned: half the poses are 1 cm off, the others exact.
    let out = af_eval(&["ate", "--gt", &gt, "--est", &est, "--align", "none"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(text.lines().count(), 1);
    let line = text.trim();
    assert!(line.starts_with("ate rmse="), "{line}");
    let keys: Vec<&str> = line.split_whitespace().skip(1).map(|f| f.split('=').next().unwrap()).collect();
    assert_eq!(keys, ["rmse", "mean", "median", "std", "min", "max", "pairs"]);
    assert_eq!(field(line, "pairs"), 100.0);
    assert!((field(line, "rmse") - 0.01 / 2f64.sqrt()).abs() < 1e-9);
    assert!((field(line, "mean") - 0.005).abs() < 1e-9);
    assert!((field(line, "median") - 0.005).abs() < 1e-9);
    assert!((field(line, "std") - 0.005).abs() < 1e-9);
    assert!(field(line, "min").abs() < 1e-9 && (field(line, "max") - 0.01).abs() < 1e-9);

    // RPE, delta 2 frames: pairs (0,2), (2,4), ... all between unbiased poses, so zero error.
    let out = af_eval(&["rpe", "--gt", &gt, "--est", &est, "--delta", "2", "--align", "none"]);
    let line = String::from_utf8(out.stdout).unwrap();
    assert!(line.starts_with("rpe rmse="), "{line}");
    assert_eq!(field(&line, "pairs"), 49.0);
    assert!(field(&line, "max") < 1e-9);
    // Delta 1: every pair joins a biased and an unbiased pose, 1 cm each.
    let out = af_eval(&["rpe", "--gt", &gt, "--est", &est, "--align", "none", "--json"]);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["pairs"], 99);
    assert_eq!(v["delta"], 1);
    assert!((v["min"].as_f64().unwrap() - 0.01).abs() < 1e-9 && (v["max"].as_f64().unwrap() - 0.01).abs() < 1e-9);

    // Default max-dt is evo's 0.01 s; at 2 ms nothing associates (estimate is 3 ms late).
    let out = af_eval(&["ate", "--gt", &gt, "--est", &est, "--max-dt", "0.002"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no matching timestamps"));
    // ... unless the offset undoes the delay.
    let out = af_eval(&["ate", "--gt", &gt, "--est", &est, "--max-dt", "0.002", "--offset", "-0.003"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_cli_bad_files_exit_2_naming_file_and_line() {
    let dir = temp_dir("bad");
    let (gt, _) = write_pair(&dir);
    let cases = [
        ("# header\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n", 3, "expected 8 values"),
        ("1 0 0 0 0 0 0 1\n\n2 0 0 0 0 0 0 nan\n", 3, "not a finite number"),
        ("1 0 0 0 0 0 0 1\n2 0 0 0 zero 0 0 1\n", 2, "not a number"),
        ("1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 0\n", 2, "too small to normalise"),
        ("\u{feff}1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n2.5 0 0 0 0 0 0 1 0\n", 3, "found 9"),
    ];
    for (k, (text, line, what)) in cases.iter().enumerate() {
        let path = dir.join(format!("bad{k}.txt"));
        std::fs::write(&path, text).unwrap();
        let p = path.display().to_string();
        for sub in ["ate", "rpe"] {
            let out = af_eval(&[sub, "--gt", &gt, "--est", &p]);
            assert_eq!(out.status.code(), Some(2), "{text:?}");
            assert!(out.stdout.is_empty());
            let err = String::from_utf8(out.stderr).unwrap();
            assert!(err.starts_with("af-eval: error: "), "{err}");
            assert!(err.contains(&format!("{p}:{line}: ")), "{err}");
            assert!(err.contains(what), "{err}");
            assert!(err.contains("--est"), "{err}");
        }
    }
    let missing = dir.join("missing.txt").display().to_string();
    let out = af_eval(&["ate", "--gt", &missing, "--est", &gt]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains(&missing) && err.contains("--gt"), "{err}");
    // Too few poses for an SE(3) alignment.
    let short = dir.join("short.txt");
    std::fs::write(&short, "1000 0 0 0 0 0 0 1\n1000.01 1 0 0 0 0 0 1\n").unwrap();
    let out = af_eval(&["ate", "--gt", &gt, "--est", &short.display().to_string()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("at least 3"));
    // Usage errors exit 2 as well (clap), e.g. an unknown alignment or a zero delta.
    assert_eq!(af_eval(&["ate", "--gt", &gt, "--est", &gt, "--align", "affine"]).status.code(), Some(2));
    assert_eq!(af_eval(&["rpe", "--gt", &gt, "--est", &gt, "--delta", "0"]).status.code(), Some(2));
    std::fs::remove_dir_all(&dir).unwrap();
}
