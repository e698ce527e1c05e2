//! Issue 8 on a simulated fleet (the default `demo` scenario; robots start with unknown relative poses):
//! every robot's masked odometry (`ssl+peers`) records its keyframe log, the server's mapping runs on the
//! logs alone, and the result is scored against the simulator's ground truth by `af-server map --fleet`:
//! the robots must end in one merged map, no accepted loop may be false (precision 100 %), and the joint
//! ATE (one alignment for the fleet) must be at most 1.5x the mean per-robot ATE.
//! `af-server map --fleet` gives the same figures for the larger `spark` and `manipulator` scenarios.

use std::process::Command;

use af_tests::bins::bin;
use af_tests::fleet_link::{TempDir, repo_root};
use af_tests::scenarios::generated;

fn value(out: &str, key: &str) -> f64 {
    let start = out.find(&format!("{key}=")).unwrap_or_else(|| panic!("no {key}= in:\n{out}")) + key.len() + 1;
    out[start..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn demo_fleet_merges_without_false_loops() {
    let data = generated("demo");
    let dir = TempDir::new("map-demo");
    let mut args: Vec<String> =
        vec!["map".into(), "--vocab".into(), repo_root().join("configs/vocab/orb.afv").display().to_string()];
    args.extend([
        "--out".into(),
        dir.join("map").display().to_string(),
        "--fleet".into(),
        data.join("fleet.toml").display().to_string(),
    ]);
    args.push("--keyframes".into());
    for robot in ["spark1", "spark2"] {
        let log = dir.join(&format!("{robot}.afkl"));
        let out = Command::new(bin("af-agent"))
            .args(["vo", "--mask", "ssl+peers", "--dataset"])
            .arg(data.join(robot))
            .arg("--out")
            .arg(dir.join(&format!("{robot}-odom.txt")))
            .arg("--log")
            .arg(&log)
            .current_dir(repo_root())
            .output()
            .unwrap();
        assert!(out.status.success(), "af-agent vo failed: {}", String::from_utf8_lossy(&out.stderr));
        println!("{robot}: {}", String::from_utf8_lossy(&out.stdout).trim());
        args.push(log.display().to_string());
    }
    let out = Command::new(bin("af-server")).args(&args).current_dir(repo_root()).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    println!("{text}");
    assert!(out.status.success(), "af-server map failed: {}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(value(&text, "merged_maps"), 1.0, "the robots share places and must merge");
    assert!(value(&text, "loops_checked") >= 10.0, "too few loops to judge precision");
    assert_eq!(value(&text, "false_accepted"), 0.0, "a false loop was accepted");
    let ratio = value(&text, "ratio");
    assert!(ratio <= 1.5, "joint ATE is {ratio:.3}x the mean per-robot ATE (at most 1.5x)");
}
