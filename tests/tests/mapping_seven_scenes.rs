//! Issue 8 on real data: the 7-Scenes frames 0-499 split into two pseudo-robots (frames 0-249 and 250-499,
//! no shared start pose), each tracked by the agent's odometry into a keyframe log, mapped by the server's
//! offline mapping from those logs alone. The two maps must merge and the joint ATE (one SE(3) alignment
//! for both robots) must be at most 0.05 m.

use std::process::Command;

use af_common::dataset::Dataset;
use af_common::metrics::{EvalOptions, ate, joint_ate};
use af_common::tum::read_tum;
use af_tests::bins::bin;
use af_tests::fleet_link::{TempDir, repo_root};

fn run(exe: &std::path::Path, args: &[&str]) -> String {
    let out = Command::new(exe).args(args).current_dir(repo_root()).output().expect("run");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{} {} failed:\n{stdout}\n{}",
        exe.display(),
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

fn field(line: &str, key: &str) -> f64 {
    let start = line.find(&format!("{key}=")).unwrap_or_else(|| panic!("no {key}= in {line:?}")) + key.len() + 1;
    line[start..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn two_pseudo_robots_merge_with_joint_ate_under_5cm() {
    let Some(seq) = af_common::data::data_path("rgbd/7scenes-redkitchen-a") else { return };
    let dir = TempDir::new("map-7scenes");
    let seq_s = seq.to_string_lossy().to_string();
    let mut logs = Vec::new();
    for (robot, frames) in [("kitchen_a", "0-249"), ("kitchen_b", "250-499")] {
        let log = dir.join(&format!("{robot}.afkl")).to_string_lossy().to_string();
        let odom = dir.join(&format!("{robot}-odom.txt")).to_string_lossy().to_string();
        let out = run(
            &bin("af-agent"),
            // The kitchen is static: masks have nothing to find here, and this test is about the mapping. (With
            // the default `auto`, the motion check masks 5.5 % of kitchen_a's static frames and the halves no
            // longer merge: issue 17's false-mask fraction, README.)
            &[
                "vo",
                "--mask",
                "none",
                "--dataset",
                &seq_s,
                "--frames",
                frames,
                "--robot",
                robot,
                "--out",
                &odom,
                "--log",
                &log,
            ],
        );
        println!("{robot}: {}", out.trim());
        logs.push(log);
    }
    let out_dir = dir.join("map").to_string_lossy().to_string();
    let vocab = repo_root().join("configs/vocab/orb.afv").to_string_lossy().to_string();
    let mut args = vec!["map", "--vocab", &vocab, "--out", &out_dir, "--keyframes"];
    args.extend(logs.iter().map(String::as_str));
    let out = run(&bin("af-server"), &args);
    let line = out.lines().find(|l| l.starts_with("map ")).unwrap_or_else(|| panic!("no summary line in {out}"));
    println!("{line}");
    assert_eq!(field(line, "robots"), 2.0);
    assert_eq!(field(line, "merged_maps"), 1.0, "the two halves must end in one merged map: {line}");

    let gt = Dataset::open(&seq).unwrap().ground_truth();
    let a = read_tum(dir.join("map/kitchen_a.txt")).unwrap();
    let b = read_tum(dir.join("map/kitchen_b.txt")).unwrap();
    let opts = EvalOptions::default();
    let (ea, eb) = (ate(&gt, &a, &opts).unwrap().stats, ate(&gt, &b, &opts).unwrap().stats);
    let joint = joint_ate(&[(&gt, &a), (&gt, &b)], &opts).unwrap().stats;
    println!(
        "7-Scenes split: per-robot ATE {:.4} m ({} kf), {:.4} m ({} kf); joint ATE {:.4} m over {} keyframes",
        ea.rmse, ea.pairs, eb.rmse, eb.pairs, joint.rmse, joint.pairs
    );
    assert!(ea.pairs > 10 && eb.pairs > 10);
    assert!(joint.rmse <= 0.05, "joint ATE {:.4} m > 0.05 m", joint.rmse);
}
