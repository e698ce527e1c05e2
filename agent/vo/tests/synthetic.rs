//! Tracking accuracy on a generated sequence: a textured room rendered along a known path.

use af_common::metrics::{EvalOptions, ate};
use af_common::tum::Trajectory;
use af_vo::synthetic::{Scene, kinect_camera, room_path};
use af_vo::{TrackState, Tracker, TrackerConfig};

#[test]
fn tracks_a_rendered_room_to_millimetres() {
    let cam = kinect_camera();
    let scene = Scene::room(42);
    let path = room_path(120);
    let mut tracker = Tracker::new(TrackerConfig::default(), cam, 0.3, 8.0).unwrap();
    let mut gt = Trajectory::new();
    let mut est = Trajectory::new();
    let mut lost = 0;
    let mut states = Vec::new();
    for (i, t_world_cam) in path.iter().enumerate() {
        let (gray, depth) = scene.render(&cam, t_world_cam);
        let stamp = i as f64 / 30.0;
        let r = tracker.track(i, stamp, &gray, &depth, None).unwrap();
        if !r.state.is_tracked() {
            lost += 1;
        }
        assert_eq!(r.epoch, 0);
        states.push(r.state);
        gt.push(stamp, *t_world_cam).unwrap();
        est.push(stamp, r.t_odom_cam).unwrap();
    }
    assert_eq!(lost, 0);
    let e = ate(&gt, &est, &EvalOptions::default()).unwrap();
    eprintln!(
        "synthetic room: ATE rmse {:.4} m max {:.4} m, {} keyframes",
        e.stats.rmse,
        e.stats.max,
        tracker.keyframes().len()
    );
    assert!(e.stats.rmse < 0.01, "ATE rmse {}", e.stats.rmse);
    assert!(tracker.keyframes().len() >= 3);
    // The first frame starts the map; on exact renderings nothing is ever lost and found again.
    assert_eq!(states[0], TrackState::Initialised);
    assert!(!states.contains(&TrackState::Relocalised), "{states:?}");
}
