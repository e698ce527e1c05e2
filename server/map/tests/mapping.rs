//! The mapper on a synthetic fleet: three robots with drifting odometry and unknown relative starts walk
//! overlapping loops through a world of landmarks that contains a repeated patch (perceptual aliasing).

mod common;

use std::sync::Arc;

use af_common::metrics::{Alignment, EvalOptions, ate};
use af_common::tum::Trajectory;
use af_map::snapshot::{LoopStatus, Snapshot};
use af_map::vocab::{TrainParams, Vocabulary};
use af_map::{Mapper, MapperConfig};
use common::{Noise, Run, aliasing_fleet, interleave, path, pose_error, simulate, world};
use nalgebra::Isometry3;

fn vocabulary(runs: &[Run]) -> Vocabulary {
    // Trained on every second keyframe, as a shipped vocabulary is trained on other sequences' keyframes.
    let docs: Vec<Vec<[u8; 32]>> = runs
        .iter()
        .flat_map(|r| r.keyframes.iter().step_by(2).map(|(_, kf)| kf.features.iter().map(|f| f.descriptor).collect()))
        .collect();
    Vocabulary::train(&docs, &TrainParams { k: 10, levels: 4, seed: 1, max_iterations: 8 }).unwrap()
}

struct Outcome {
    snapshot: Snapshot,
    false_accepted: usize,
    false_verified: usize,
    /// False loops caught by the pairwise consistency test (between maps not yet merged).
    false_inconsistent: usize,
    /// View consistency of the false and the true inter-robot loops, sorted.
    views: [Vec<f64>; 2],
}

/// Feeds the runs interleaved by stamp, optimising every 10 keyframes, and checks every loop against the
/// ground truth.
fn run_mapper(mapper: &mut Mapper, runs: &[Run]) -> Outcome {
    for (i, (r, k)) in interleave(runs).into_iter().enumerate() {
        let (id, kf) = &runs[r].keyframes[k];
        mapper.add_keyframe(&runs[r].robot, *id, kf).unwrap();
        if i % 10 == 9 {
            mapper.optimise().unwrap();
        }
    }
    mapper.optimise().unwrap();
    let snapshot = mapper.snapshot();
    let gt_of =
        |robot: &str, seq: u64| -> Isometry3<f64> { runs.iter().find(|r| r.robot == robot).unwrap().gt[seq as usize] };
    let (mut false_accepted, mut false_verified, mut false_inconsistent) = (0, 0, 0);
    let mut counts = std::collections::BTreeMap::new();
    let mut views: [Vec<f64>; 2] = [Vec::new(), Vec::new()];
    for l in &snapshot.loops {
        let truth = gt_of(&l.from.robot, l.from.seq).inv_mul(&gt_of(&l.to.robot, l.to.seq));
        let (dt, dr) = pose_error(&l.t_from_to, &truth);
        let correct = dt < 0.3 && dr < 3.0;
        if l.inter_robot {
            views[usize::from(correct)].push(l.view_consistency);
        }
        *counts.entry((format!("{:?}", l.status), correct)).or_insert(0) += 1;
        if !correct {
            false_verified += 1;
            if l.status == LoopStatus::Accepted {
                false_accepted += 1;
            }
            if l.status == LoopStatus::RejectedConsistency {
                false_inconsistent += 1;
            }
            println!(
                "false loop {}#{} -> {}#{}: {:.2} m {:.1} deg, {} inliers, {:?}",
                l.from.robot, l.from.seq, l.to.robot, l.to.seq, dt, dr, l.inliers, l.status
            );
        }
    }
    println!("loops by (status, correct): {counts:?}");
    for v in &mut views {
        v.sort_by(f64::total_cmp);
    }
    println!("view consistency of false inter-robot loops {:.3?}", views[0]);
    println!("view consistency of true inter-robot loops (sorted) {:.3?}", views[1]);
    println!(
        "keyframes={} candidates={} verified={} merged maps {:?}",
        snapshot.keyframes.len(),
        snapshot.stats.candidates,
        snapshot.stats.verified,
        mapper.merged_maps()
    );
    Outcome { snapshot, false_accepted, false_verified, false_inconsistent, views }
}

/// Per-robot ATE (own alignment) and joint ATE (one alignment for the fleet) of a snapshot.
fn ates(s: &Snapshot, runs: &[Run], align: Alignment) -> (Vec<f64>, f64) {
    let opts = EvalOptions { align, ..Default::default() };
    let mut per = Vec::new();
    let (mut jg, mut je) = (Trajectory::new(), Trajectory::new());
    for (r, run) in runs.iter().enumerate() {
        let (mut g, mut e) = (Trajectory::new(), Trajectory::new());
        for kp in s.keyframes.iter().filter(|k| k.key.robot == run.robot) {
            let gt = run.gt[kp.key.seq as usize];
            g.push(kp.stamp, gt).unwrap();
            e.push(kp.stamp, kp.t_world_cam).unwrap();
            // Distinct stamps per robot in the joint trajectory.
            jg.push(1e4 * r as f64 + kp.stamp, gt).unwrap();
            je.push(1e4 * r as f64 + kp.stamp, kp.t_world_cam).unwrap();
        }
        per.push(ate(&g, &e, &opts).unwrap().stats.rmse);
    }
    (per, ate(&jg, &je, &opts).unwrap().stats.rmse)
}

#[test]
fn three_robots_merge_without_false_loops() {
    three_robots(0);
}

/// Other worlds and noise draws.
#[test]
fn three_robots_other_seeds() {
    for seed in 1..4 {
        println!("--- seed {seed}");
        three_robots(seed);
    }
}

fn three_robots(seed: u64) {
    let runs = aliasing_fleet(seed);
    let vocab = Arc::new(vocabulary(&runs));
    println!("vocabulary words={} nodes={}", vocab.num_words(), vocab.num_nodes());
    let mut mapper = Mapper::new(MapperConfig::default(), vocab).unwrap();
    for r in &runs {
        mapper.add_robot(&r.robot, &r.hello, None).unwrap();
    }
    let out = run_mapper(&mut mapper, &runs);
    let s = &out.snapshot;
    // One merged map holding every robot.
    let merged = mapper.merged_maps();
    assert_eq!(merged.len(), 1, "not every overlapping pair merged: {merged:?}");
    // Every overlapping pair is linked by accepted loops of its own.
    for (x, y) in [("a", "b"), ("a", "c"), ("b", "c")] {
        let n = s
            .loops
            .iter()
            .filter(|l| {
                l.status == LoopStatus::Accepted
                    && ((l.from.robot == x && l.to.robot == y) || (l.from.robot == y && l.to.robot == x))
            })
            .count();
        println!("accepted loops {x}-{y}: {n}");
        assert!(n >= 2, "{x}-{y}: {n} accepted loops");
    }
    assert_eq!(out.false_accepted, 0, "precision below 100 %");
    // The aliasing patch must actually have fooled verification, or this test proves nothing about it.
    println!("false loops verified (and kept out): {}", out.false_verified);
    assert!(out.false_verified > 0, "the repeated patch produced no verified false loop");
    // c sees the copy before it shares a map with a: those look-alikes must have met the consistency test.
    println!("false loops rejected by pairwise consistency: {}", out.false_inconsistent);
    assert!(out.false_inconsistent > 0, "no look-alike loop between unmerged maps");
    // How close look-alikes come to the single-place merge rule. One above the threshold is not a false
    // merge by itself (it needs a second, consistent one from other keyframes, and precision is asserted
    // above), but it shows how thin the margin is.
    let single = mapper.config().merge.single_place_view_consistency;
    let worst_false = out.views[0].last().copied().unwrap_or(0.0);
    let above = out.views[0].iter().filter(|&&v| v >= single).count();
    println!(
        "worst false-loop view consistency {worst_false:.3}; {above} at or above the single-place threshold {single}"
    );
    let (per, joint) = ates(s, &runs, Alignment::Se3);
    let mean = per.iter().sum::<f64>() / per.len() as f64;
    println!("ATE per robot {per:.3?} m (mean {mean:.3}), joint {joint:.3} m, ratio {:.2}", joint / mean);
    assert!(joint <= 1.5 * mean, "joint ATE {joint} vs mean per-robot {mean}");
    // Odometry alone, for reference: the loops must have helped every robot.
    for (r, run) in runs.iter().enumerate() {
        let opts = EvalOptions::default();
        let (mut g, mut e) = (Trajectory::new(), Trajectory::new());
        for (k, (_, kf)) in run.keyframes.iter().enumerate() {
            g.push(kf.stamp, run.gt[k]).unwrap();
            e.push(kf.stamp, kf.t_odom_cam).unwrap();
        }
        let odo = ate(&g, &e, &opts).unwrap().stats.rmse;
        println!("robot {}: odometry ATE {odo:.3} m, mapped {:.3} m", run.robot, per[r]);
        assert!(per[r] < odo, "robot {}: mapping did not beat odometry", run.robot);
    }
    // Corrections for every robot, consistent with the snapshot.
    let corr = mapper.corrections();
    assert_eq!(corr.len(), 3);
    println!(
        "points {} graph nodes {} edges {} chi2 {:.1}",
        s.points.len(),
        s.stats.nodes,
        s.stats.edges,
        s.stats.chi2
    );
    assert!(!s.points.is_empty());
}

#[test]
fn robots_with_known_starts_share_the_fleet_world() {
    let all = aliasing_fleet(0);
    let runs: Vec<Run> = all.into_iter().take(2).collect();
    let vocab = Arc::new(vocabulary(&runs));
    let mut mapper = Mapper::new(MapperConfig::default(), vocab).unwrap();
    for r in &runs {
        // The odom frame is the first camera frame, so T_world_odom is the first ground-truth pose.
        mapper.add_robot(&r.robot, &r.hello, Some(r.gt[0])).unwrap();
    }
    for r in &runs {
        let (id, kf) = &r.keyframes[0];
        mapper.add_keyframe(&r.robot, *id, kf).unwrap();
    }
    assert_eq!(mapper.merged_maps().len(), 1, "known starts share one world from the start");
    let rest: Vec<Run> = runs
        .iter()
        .map(|r| Run {
            robot: r.robot.clone(),
            hello: r.hello.clone(),
            gt: r.gt.clone(),
            keyframes: r.keyframes[1..].to_vec(),
        })
        .collect();
    let out = run_mapper(&mut mapper, &rest);
    assert_eq!(out.false_accepted, 0);
    let s = &out.snapshot;
    assert!(s.loops.iter().any(|l| l.inter_robot && l.status == LoopStatus::Accepted));
    // No alignment at all: the estimate is in the fleet's world.
    let (per, joint) = ates(s, &runs, Alignment::None);
    println!("known starts: ATE in the world frame per robot {per:.3?} m, joint {joint:.3} m");
    assert!(joint < 0.15, "joint ATE in the world frame {joint}");
    let corr = mapper.corrections();
    for r in &runs {
        let c = &corr[&r.robot][0];
        let start = s.keyframes.iter().find(|k| k.key.robot == r.robot && k.key.seq == 0).unwrap();
        // The first keyframe is held at its known pose.
        let (dt, _) = pose_error(&start.t_world_cam, &r.gt[0]);
        assert!(dt < 1e-9, "first keyframe moved by {dt}");
        assert_eq!(c.epoch, 0);
    }
}

#[test]
fn bad_input_is_refused_with_clear_errors() {
    use af_map::MapError;
    let w = world(5, [-3.0, -3.0, 0.0], [3.0, 3.0, 2.5], 3000, None);
    let gt = path(&[[0.0, 0.0], [2.0, 0.0]], 1.0, 0.3, 0.3);
    let run = simulate("a", &w, gt, 0.0, 0.5, &Noise::default(), 1);
    let docs: Vec<Vec<[u8; 32]>> =
        run.keyframes.iter().map(|(_, kf)| kf.features.iter().map(|f| f.descriptor).collect()).collect();
    let vocab =
        Arc::new(Vocabulary::train(&docs, &TrainParams { k: 4, levels: 2, seed: 1, max_iterations: 4 }).unwrap());
    let bad_level = MapperConfig {
        verify: af_map::verify::VerifyConfig { match_level: 3, ..Default::default() },
        ..Default::default()
    };
    assert!(matches!(Mapper::new(bad_level, vocab.clone()), Err(MapError::BadVocabulary(_))));
    let mut m = Mapper::new(MapperConfig::default(), vocab).unwrap();
    let (id0, kf0) = &run.keyframes[0];
    assert!(matches!(m.add_keyframe("a", *id0, kf0), Err(MapError::UnknownRobot(_))));
    m.add_robot("a", &run.hello, None).unwrap();
    m.add_keyframe("a", *id0, kf0).unwrap();
    let e = m.add_keyframe("a", *id0, kf0).unwrap_err();
    assert!(matches!(e, MapError::DuplicateKeyframe { seq: 0, .. }), "{e}");
    // Keyframe 2 refers to keyframe 1, which has not arrived: it is linked to keyframe 0 through the odom
    // poses, and keyframe 1 still fits in when it comes.
    let (id2, kf2) = &run.keyframes[2];
    let r = m.add_keyframe("a", *id2, kf2).unwrap();
    assert!(r.odometry_fallback);
    let (id1, kf1) = &run.keyframes[1];
    assert!(!m.add_keyframe("a", *id1, kf1).unwrap().odometry_fallback);
    assert_eq!(m.graph().num_edges(), 2);
    // An odometry edge must point back in time.
    let mut forward = run.keyframes[3].1.clone();
    if let Some(o) = forward.odometry.as_mut() {
        o.prev_seq = 5;
    }
    let e = m.add_keyframe("a", run.keyframes[3].0, &forward).unwrap_err();
    assert!(matches!(e, MapError::InvalidKeyframe { seq: 3, .. }), "{e}");
    assert_eq!(m.num_keyframes(), 3, "a refused keyframe leaves no trace");
    m.optimise().unwrap();
    // A lone map has no correction (there is no world to correct it into).
    assert!(m.corrections().is_empty());
    let s = m.snapshot();
    assert_eq!(s.keyframes.len(), 3);
    assert_eq!(s.maps[0].merged, s.maps[0].id);
}
