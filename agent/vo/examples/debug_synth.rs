use af_vo::synthetic::{Scene, kinect_camera, room_path};
use af_vo::{Tracker, TrackerConfig};
use std::time::Instant;

fn main() {
    let cam = kinect_camera();
    let scene = Scene::room(42);
    let n: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(150);
    let path = room_path(n);
    let mut tracker = Tracker::new(TrackerConfig::default(), cam, 0.3, 8.0).unwrap();
    let t0 = path[0];
    let mut trender = 0.0;
    let mut ttrack = 0.0;
    for (i, t_world_cam) in path.iter().enumerate() {
        let a = Instant::now();
        let (gray, depth) = scene.render(&cam, t_world_cam);
        trender += a.elapsed().as_secs_f64();
        *af_vo::tracker::DEBUG_GT.lock().unwrap() = Some(t0.inverse() * t_world_cam);
        let a = Instant::now();
        let r = tracker.track(i, i as f64 / 30.0, &gray, &depth, None).unwrap();
        ttrack += a.elapsed().as_secs_f64();
        let gt = t0.inverse() * t_world_cam;
        let e = (gt.translation.vector - r.t_odom_cam.translation.vector).norm();
        let ea = (gt.rotation.inverse() * r.t_odom_cam.rotation).angle().to_degrees();
        println!("{i} {:?} kf={:?} feat={} inl={} err={:.4} rot={:.3} pts={}", r.state, r.keyframe, r.n_features, r.n_inliers, e, ea, tracker.map().n_points());
    }
    println!("render {:.1} ms/frame track {:.1} ms/frame", trender * 1e3 / n as f64, ttrack * 1e3 / n as f64);
}
