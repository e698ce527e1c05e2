use af_vo::synthetic::{Scene, kinect_camera, room_path};
use af_vo::orb::{OrbConfig, OrbExtractor, hamming};
use nalgebra::Point3;

fn main() {
    let cam = kinect_camera();
    let scene = Scene::room(42);
    let path = room_path(40);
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
    for (i, k) in f0.keypoints.iter().enumerate() {
        lvl[k.level as usize] += 1;
        let z = d0.data[(k.v.round() as usize) * 640 + k.u.round() as usize] as f64;
        let p = t10 * Point3::from(cam.backproject(k.u as f64, k.v as f64, z));
        let uv = cam.project(&p.coords).unwrap();
        let s = 1.2f64.powi(k.level as i32);
        let mut best = u32::MAX;
        for (j, k1) in f1.keypoints.iter().enumerate() {
            if (k1.level as i32 - k.level as i32).abs() > 1 { continue; }
            if ((k1.u as f64 - uv.x).powi(2) + (k1.v as f64 - uv.y).powi(2)).sqrt() < 2.0 * s {
                best = best.min(hamming(&f0.descriptors[i], &f1.descriptors[j]));
            }
        }
        if best == u32::MAX { nofind += 1 } else { hist[(best / 10) as usize] += 1 }
    }
    println!("levels {lvl:?}");
    println!("no keypoint near: {nofind}; hamming histogram by 10s: {hist:?}");
}
#[allow(dead_code)]
fn dump(g: &[u8]) { std::fs::write("/tmp/h7-frame.gray", g).unwrap(); }
