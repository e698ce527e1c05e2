//! Issue 8 on a simulated fleet (the default `demo` scenario; robots start with unknown relative poses):
//! every robot's masked odometry (`ssl+peers`) records its keyframe log, the server's mapping runs on the
//! logs alone (`af-server map`), and this test grades what it wrote against the simulator's ground truth: the
//! robots must end in one merged map, no accepted loop may be false (precision 100 %), and the joint ATE
//! (one alignment for the fleet) must stay within 1.5 cm and 2x the mean per-robot ATE. Nothing the mapper prints about
//! itself is used: loops come from `loops.csv`, poses from the per-robot trajectories, truth from the dataset.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Command;

use af_common::dataset::Dataset;
use af_common::metrics::{EvalOptions, ate, joint_ate};
use af_common::protocol::Limits;
use af_common::protocol::log::read_log;
use af_common::tum::{Trajectory, read_tum};
use af_tests::bins::bin;
use af_tests::fleet_link::{TempDir, repo_root};
use af_tests::scenarios::generated;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

const ROBOTS: [&str; 2] = ["spark1", "spark2"];

/// The ground-truth pose at `stamp` (frames are exact in the simulator; 5 ms tolerance for rounding).
fn truth_at(gt: &Trajectory, stamp: f64) -> Isometry3<f64> {
    let i = gt.stamps().iter().position(|&s| (s - stamp).abs() <= 0.005);
    gt.poses()[i.unwrap_or_else(|| panic!("no ground truth at keyframe stamp {stamp}"))]
}

/// Merged-map ids of each robot's epochs, from the `# epoch E in merged map R/E` lines of its trajectory.
fn merged_maps(file: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(file).unwrap();
    text.lines().filter_map(|l| l.split(" in merged map ").nth(1)).map(str::to_string).collect()
}

#[test]
fn demo_fleet_merges_without_false_loops() {
    let data = generated("demo");
    let dir = TempDir::new("map-demo");
    let map = dir.join("map");
    let mut stamps = BTreeMap::new();
    let mut truth = BTreeMap::new();
    let mut args: Vec<String> =
        vec!["map".into(), "--vocab".into(), repo_root().join("configs/vocab/orb.afv").display().to_string()];
    args.extend(["--out".into(), map.display().to_string(), "--keyframes".into()]);
    for robot in ROBOTS {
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
        for (id, kf) in read_log(&log, &Limits::default()).unwrap().keyframes {
            stamps.insert((robot.to_string(), id.epoch, id.seq), kf.stamp);
        }
        truth.insert(robot, Dataset::open(data.join(robot)).unwrap().ground_truth());
        args.push(log.display().to_string());
    }
    // No fleet file: the mapper gets no ground truth to score (or lean on) itself.
    let out = Command::new(bin("af-server")).args(&args).current_dir(repo_root()).output().unwrap();
    println!("{}", String::from_utf8_lossy(&out.stdout));
    assert!(out.status.success(), "af-server map failed: {}", String::from_utf8_lossy(&out.stderr));

    let maps: Vec<Vec<String>> = ROBOTS.iter().map(|r| merged_maps(&map.join(format!("{r}.txt")))).collect();
    let all: std::collections::BTreeSet<&String> = maps.iter().flatten().collect();
    assert_eq!(all.len(), 1, "the robots share places and must end in one merged map: {maps:?}");

    // Loop precision: an accepted loop is false when its measured T_from_to is more than 0.3 m or 5 degrees
    // from the true relative pose of its two keyframes.
    let csv = std::fs::read_to_string(map.join("loops.csv")).unwrap();
    let (mut checked, mut inter, mut wrong) = (0, 0, Vec::new());
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        if f[8] != "accepted" {
            continue;
        }
        let key = |r: &str, e: &str, s: &str| (r.to_string(), e.parse::<u32>().unwrap(), s.parse::<u64>().unwrap());
        let (from, to) = (key(f[0], f[1], f[2]), key(f[3], f[4], f[5]));
        let n = |i: usize| f[i].parse::<f64>().unwrap();
        let measured = Isometry3::from_parts(
            Translation3::new(n(9), n(10), n(11)),
            UnitQuaternion::from_quaternion(Quaternion::new(n(15), n(12), n(13), n(14))),
        );
        let pose = |k: &(String, u32, u64)| truth_at(&truth[k.0.as_str()], stamps[k]);
        let e = (pose(&from).inverse() * pose(&to)).inverse() * measured;
        let (dt, dr) = (e.translation.vector.norm(), e.rotation.angle().to_degrees());
        checked += 1;
        inter += usize::from(from.0 != to.0);
        if dt > 0.3 || dr > 5.0 {
            wrong.push(format!("{from:?} -> {to:?}: {dt:.2} m {dr:.1} deg off"));
        }
    }
    println!("accepted loops {checked} ({inter} inter-robot), false {}", wrong.len());
    assert!(checked >= 10 && inter >= 1, "too few loops to judge precision: {checked} ({inter} inter-robot)");
    assert!(wrong.is_empty(), "false loops accepted: {wrong:#?}");

    let est: Vec<Trajectory> = ROBOTS.iter().map(|r| read_tum(map.join(format!("{r}.txt"))).unwrap()).collect();
    let opts = EvalOptions::default();
    let per: Vec<f64> = ROBOTS.iter().zip(&est).map(|(r, e)| ate(&truth[r], e, &opts).unwrap().stats.rmse).collect();
    let pairs: Vec<(&Trajectory, &Trajectory)> = ROBOTS.iter().map(|r| &truth[r]).zip(&est).collect();
    let joint = joint_ate(&pairs, &opts).unwrap().stats.rmse;
    let mean = per.iter().sum::<f64>() / per.len() as f64;
    println!("ATE per robot {per:.4?} m, joint {joint:.4} m = {:.3}x the mean", joint / mean);
    // Measured on this dataset (default seed, the shipped speech): per robot 0.0037 / 0.0074 m, joint 0.0103 m =
    // 1.85x. Issue 19's target is 1.5x; this test guards what the mapping achieves today (a one-centimetre fleet
    // map) and fails on a regression, it does not claim the target (see the README's mapping figures).
    assert!(joint <= 0.015, "joint ATE {joint:.4} m (at most 0.015 m)");
    assert!(joint <= 2.0 * mean, "joint ATE {joint:.4} m is {:.3}x the mean per-robot ATE (at most 2x)", joint / mean);
}
