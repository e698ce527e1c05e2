use af_vo::synthetic::{Scene, kinect_camera, room_path};
use af_vo::orb::{OrbConfig, OrbExtractor, hamming};
use nalgebra::Point3;

fn main() {
    let cam = kinect_camera();
    let scene = Scene::room(42);
    let start: usize = std::env::args().nth(2).and_then(|s| s.parse().ok()).unwrap_or(0);
    let path: Vec<_> = room_path(200)[start..].to_vec();
    let mut ex = OrbExtractor::new(OrbConfig::default(), 640, 480).unwrap();
    let gap: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(1);
    let (g0, d0) = scene.render(&cam, &path[0]);
    let (g1, _d1) = scene.render(&cam, &path[gap]);
    dump(&g0);
    let f0 = ex.extract(&g0, None).unwrap();
    let f1 = ex.extract(&g1, None).unwrap();
    let t10 = path[gap].inverse() * path[0];
    let mut hist = vec![0usize; 27];
    let mut nofind = 0;
    let mut lvl = [0usize; 8];
    let mut obs = Vec::new();
    let mut sums = [(0.0f64, 0.0f64, 0.0f64, 0.0f64); 8];
    for (i, k) in f0.keypoints.iter().enumerate() {
        lvl[k.level as usize] += 1;
        let z = d0.data[(k.v.round() as usize) * 640 + k.u.round() as usize] as f64;
        let p = t10 * Point3::from(cam.backproject(k.u as f64, k.v as f64, z));
        let uv = cam.project(&p.coords).unwrap();
        let s = 1.2f64.powi(k.level as i32);
        let mut best = u32::MAX;
        let mut off = (0.0, 0.0);
        for (j, k1) in f1.keypoints.iter().enumerate() {
            if (k1.level as i32 - k.level as i32).abs() > 0 { continue; }
            if ((k1.u as f64 - uv.x).powi(2) + (k1.v as f64 - uv.y).powi(2)).sqrt() < 2.0 * s {
                let d = hamming(&f0.descriptors[i], &f1.descriptors[j]);
                if d < best { best = d; off = (k1.u as f64 - uv.x, k1.v as f64 - uv.y); }
            }
        }
        if best < 40 { obs.push(af_vo::optim::Observation { p_odom: (path[0] * Point3::from(cam.backproject(k.u as f64, k.v as f64, z))).coords, uv: nalgebra::Vector2::new(uv.x + off.0, uv.y + off.1), depth: 0.0, inv_sigma2: 1.0 / (s * s) }); }
        if best < 40 { let l = k.level as usize; sums[l].0 += off.0; sums[l].1 += off.1; sums[l].2 += 1.0; sums[l].3 += off.0*off.0 + off.1*off.1; }
        if best == u32::MAX { nofind += 1 } else { hist[(best / 10) as usize] += 1 }
    }
    println!("levels {lvl:?}");
    for (l, s) in sums.iter().enumerate() { println!("level {l}: n={} mean dx={:.3} dy={:.3} rms={:.3}", s.2, s.0/s.2, s.1/s.2, (s.3/s.2).sqrt()); }
    for (ang, tx) in [(0.0, 0.0), (1.0f64, 0.05), (3.0, 0.15), (-2.0, -0.1)] {
    let mut est = nalgebra::Isometry3::from_parts(nalgebra::Translation3::new(tx, 0.0, 0.0), nalgebra::UnitQuaternion::from_euler_angles(0.0, ang.to_radians(), 0.0)) * path[0].inverse();
    let mut outl = vec![false; obs.len()];
    let n = af_vo::optim::optimise_pose(&cam, &af_vo::optim::PoseOptConfig::new(&cam, 0.08), &mut est, &obs, &mut outl);
    let e = est.inverse().inverse() * path[gap];
    let e = est * path[gap];
    println!("pose-only from {} true matches: {} inliers, err {:.5} m {:.4} deg", obs.len(), n, e.translation.vector.norm(), e.rotation.angle().to_degrees());
    }
    println!("no keypoint near: {nofind}; hamming histogram by 10s: {hist:?}");
}
#[allow(dead_code)]
fn dump(g: &[u8]) { std::fs::write("/tmp/h7-frame.gray", g).unwrap(); }
