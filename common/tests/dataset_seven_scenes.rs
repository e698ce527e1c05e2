//! The 7-Scenes adapter on the real redkitchen frames 0-499 (skipped when AF_DATA does not hold them).

use af_common::data::data_path;
use af_common::dataset::{Dataset, Layout, OpenOptions};
use nalgebra::Matrix4;

const SEQ: &str = "rgbd/7scenes-redkitchen-a";

/// The pose file parsed independently of the adapter.
fn pose_matrix(path: &std::path::Path) -> Matrix4<f64> {
    let v: Vec<f64> = std::fs::read_to_string(path).unwrap().split_whitespace().map(|s| s.parse().unwrap()).collect();
    Matrix4::from_row_slice(&v)
}

#[test]
fn redkitchen_opens_with_its_intrinsics_and_poses() {
    let Some(dir) = data_path(SEQ) else { return };
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.layout(), Layout::SevenScenes);
    assert_eq!(ds.len(), 500);
    let c = ds.calibration();
    assert_eq!((c.camera.width, c.camera.height), (640, 480));
    assert_eq!((c.camera.fx, c.camera.fy, c.camera.cx, c.camera.cy), (585.0, 585.0, 320.0, 240.0));
    assert_eq!(c.depth.scale, 1000.0);
    assert!(c.microphones.is_none() && ds.audio().is_none(), "7-Scenes has no audio: SSL off");
    assert_eq!(ds.robot_id(), "7scenes-redkitchen-a");
    // No timestamps in 7-Scenes: frame i at i/30 s.
    for (i, f) in ds.frames().iter().enumerate() {
        assert_eq!((f.index, f.stamp, f.depth_stamp), (i, i as f64 / 30.0, i as f64 / 30.0));
    }
    // pose.txt is T_world_cam. The adapter replaces the rotation by the nearest rotation (the file's is up to
    // 2.4e-4 off orthonormal), so entries agree to that order, and translations exactly.
    for i in [0, 499] {
        let want = pose_matrix(&dir.join(format!("frame-{i:06}.pose.txt")));
        let got = ds.frames()[i].t_world_cam.unwrap().to_homogeneous();
        let err = (got - want).abs().max();
        assert!(err < 3e-4, "frame {i}: max entry error {err}");
        assert_eq!(got.fixed_view::<3, 1>(0, 3), want.fixed_view::<3, 1>(0, 3));
    }
    // The trajectory is about 3.7 m long (README).
    let gt = ds.ground_truth();
    let length: f64 = gt.poses().windows(2).map(|w| (w[1].translation.vector - w[0].translation.vector).norm()).sum();
    assert!((3.0..4.5).contains(&length), "path length {length} m");
}

#[test]
fn redkitchen_frame_zero_has_plausible_depth() {
    let Some(dir) = data_path(SEQ) else { return };
    let ds = Dataset::open(&dir).unwrap();
    let f = ds.frame(0).unwrap();
    assert_eq!((f.rgb.width(), f.rgb.height()), (640, 480));
    assert_eq!((f.depth.width, f.depth.height), (640, 480));
    let mut valid: Vec<f32> = f.depth.data.iter().copied().filter(|&d| d > 0.0).collect();
    assert!(valid.len() > 640 * 480 / 2, "{} valid pixels", valid.len());
    valid.sort_by(f32::total_cmp);
    let median = valid[valid.len() / 2];
    // A kitchen seen by a Kinect v1: metres, not millimetres and not 65.535 (the invalid code).
    assert!((0.5..4.0).contains(&median), "median depth {median} m");
    assert!(*valid.last().unwrap() < 10.0, "65535 must read as invalid, max {}", valid.last().unwrap());
    // Colour is a real image, not a constant.
    let mean: f64 = f.rgb.as_raw().iter().map(|&v| v as f64).sum::<f64>() / f.rgb.as_raw().len() as f64;
    assert!((20.0..235.0).contains(&mean), "mean intensity {mean}");
}

#[test]
fn redkitchen_splits_into_two_pseudo_robots() {
    let Some(dir) = data_path(SEQ) else { return };
    let open = |range: &str, id: &str| {
        let o = OpenOptions { frames: Some(range.parse().unwrap()), robot_id: Some(id.into()), ..Default::default() };
        Dataset::open_with(&dir, &o).unwrap()
    };
    let a = open("0-249", "kitchen_a");
    let b = open("250-", "kitchen_b");
    assert_eq!((a.len(), b.len()), (250, 250));
    assert_eq!((a.robot_id(), b.robot_id()), ("kitchen_a", "kitchen_b"));
    let last_a = a.frames().last().unwrap();
    let first_b = &b.frames()[0];
    assert_eq!((last_a.index, first_b.index), (249, 250));
    assert_eq!(first_b.stamp, 250.0 / 30.0);
    let f = b.frame(0).unwrap();
    assert_eq!(f.index, 250);
    assert_eq!(f.t_world_cam, first_b.t_world_cam);
}

#[test]
fn a_fleet_can_replay_seven_scenes_folders_under_its_own_ids() {
    use af_common::config::{FleetConfig, FleetRobot, Footprint};
    use af_common::dataset::{Fleet, write_fleet_config};
    let Some(dir) = data_path(SEQ) else { return };
    let root = std::env::temp_dir().join(format!("af-fleet-7scenes-{}", std::process::id()));
    let robot = |id: &str| FleetRobot {
        id: id.into(),
        kind: "spark".into(),
        footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
        // Absolute, so joined to the fleet root it stays the shared data folder.
        folder: Some(dir.clone()),
        start: None,
    };
    let cfg = FleetConfig { name: "kitchen".into(), known_starts: false, robots: vec![robot("r1"), robot("r2")] };
    write_fleet_config(&root, &cfg).unwrap();
    let fleet = Fleet::open(&root).unwrap();
    std::fs::remove_dir_all(&root).unwrap();
    assert_eq!(fleet.robots.len(), 2);
    for (m, id) in fleet.robots.iter().zip(["r1", "r2"]) {
        let c = m.dataset.calibration();
        // 7-Scenes has no identity of its own: the fleet's id, type and footprint replace the synthesised ones.
        assert_eq!((c.robot.id.as_str(), c.robot.kind.as_str()), (id, "spark"));
        assert_eq!(c.robot.footprint, cfg.robots[0].footprint);
        assert_eq!(m.dataset.len(), 500);
    }
}
