//! A generated dataset has the documented format, matches the world it came from, and is byte-for-byte
//! reproducible for a seed (whatever the thread count).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use af_common::config::{Calibration, FleetConfig, parse};
use af_sim::{LoadedScenario, Options, World};

fn scenario_text(threads: usize) -> String {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")).unwrap();
    text.replace("duration = 2.0", "duration = 0.4").replace("intervals = [[0.3, 1.5]]", "intervals = [[0.1, 0.3]]").replace("[render]\n", &format!("[render]\nthreads = {threads}\n"))
}

fn load(threads: usize) -> LoadedScenario {
    LoadedScenario::parse(&scenario_text(threads), Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")).unwrap()
}

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("af-sim-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn all_files(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

fn timed_lines(text: &str) -> Vec<(f64, String)> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let (t, rest) = l.split_once(' ').unwrap();
            (t.parse().unwrap(), rest.to_string())
        })
        .collect()
}

#[test]
fn dataset_format_and_reproducibility() {
    let (d1, d2, d3) = (tempdir("a"), tempdir("b"), tempdir("c"));
    let opts = |seed| Options { seed, progress: false };
    af_sim::generate(&load(2), &d1, &opts(7)).unwrap();
    af_sim::generate(&load(1), &d2, &opts(7)).unwrap();
    af_sim::generate(&load(2), &d3, &opts(8)).unwrap();

    // Same seed, different thread counts: identical bytes.
    let (f1, f2, f3) = (all_files(&d1), all_files(&d2), all_files(&d3));
    assert_eq!(f1.keys().collect::<Vec<_>>(), f2.keys().collect::<Vec<_>>());
    for (k, v) in &f1 {
        assert!(v == &f2[k], "{} differs between runs with the same seed", k.display());
    }
    // Another seed: different noise, textures and clock phases.
    assert_ne!(f1[Path::new("a/rgb.txt")], f3[Path::new("a/rgb.txt")]);
    assert_ne!(f1[Path::new("a/audio.wav")], f3[Path::new("a/audio.wav")]);

    // Format.
    let loaded = load(2);
    let world = World::build(&loaded, 7).unwrap();
    let fleet: FleetConfig = parse(std::str::from_utf8(&f1[Path::new("fleet.toml")]).unwrap(), Path::new("fleet.toml")).unwrap();
    assert_eq!(fleet.name, "small");
    assert!(!fleet.known_starts);
    assert_eq!(fleet.robots.iter().map(|r| r.id.as_str()).collect::<Vec<_>>(), ["a", "b"]);
    for (ri, r) in fleet.robots.iter().enumerate() {
        let robot = &world.robots[ri];
        let dir = d1.join(&r.id);
        assert_eq!(r.folder.as_deref(), Some(Path::new(&r.id)));
        let cal: Calibration = af_common::config::load(dir.join("calibration.toml")).unwrap();
        assert_eq!(cal.robot.id, robot.id);
        assert_eq!(cal.robot.footprint, robot.config.footprint);
        assert_eq!(r.footprint, robot.config.footprint);
        assert_eq!(cal.camera, world.device.camera);
        let mics = cal.microphones.as_ref().unwrap();
        assert_eq!(mics.sample_rate, 16000);
        assert_eq!(mics.positions, world.device.microphones.positions);
        assert_eq!(cal.t_cam_mic, Some(world.device.t_cam_mic));

        let rgb = timed_lines(&std::fs::read_to_string(dir.join("rgb.txt")).unwrap());
        let depth = timed_lines(&std::fs::read_to_string(dir.join("depth.txt")).unwrap());
        let masks = timed_lines(&std::fs::read_to_string(dir.join("masks.txt")).unwrap());
        let gt = timed_lines(&std::fs::read_to_string(dir.join("groundtruth.txt")).unwrap());
        assert_eq!(rgb.len(), 12, "0.4 s at 30 Hz");
        assert!(rgb.windows(2).all(|w| ((w[1].0 - w[0].0) - 1.0 / 30.0).abs() < 2e-6));
        for (k, (t, path)) in rgb.iter().enumerate() {
            assert_eq!(depth[k].0, *t);
            assert_eq!(masks[k].0, *t);
            assert_eq!(gt[k].0, *t);
            let img = image::open(dir.join(path)).unwrap();
            assert_eq!(img.color(), image::ColorType::Rgb8);
            assert_eq!((img.width(), img.height()), (640, 480));
            let d = image::open(dir.join(&depth[k].1)).unwrap();
            assert_eq!(d.color(), image::ColorType::L16);
            let d16 = d.to_luma16();
            // Valid depth lies within the sensor range, in millimetres.
            assert!(d16.pixels().all(|p| p[0] == 0 || (500..=5500).contains(&p[0])));
            let m = image::open(dir.join(&masks[k].1)).unwrap();
            assert_eq!(m.color(), image::ColorType::L8);
            assert!(m.to_luma8().pixels().all(|p| p[0] == 0 || p[0] == 255));
            // Ground truth is T_world_cam of the world at that time.
            let v: Vec<f64> = gt[k].1.split_whitespace().map(|x| x.parse().unwrap()).collect();
            let truth = world.t_world_cam(ri, *t);
            assert!((truth.translation.vector - nalgebra::Vector3::new(v[0], v[1], v[2])).norm() < 1e-5);
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(v[6], v[3], v[4], v[5]));
            assert!(q.angle_to(&truth.rotation) < 1e-5);
        }
        // The start pose in fleet.toml is the first frame's.
        let start = r.start.unwrap().to_isometry();
        assert!((start.translation.vector - world.t_world_cam(ri, rgb[0].0).translation.vector).norm() < 1e-6);

        let wav = hound::WavReader::open(dir.join("audio.wav")).unwrap();
        let spec = wav.spec();
        assert_eq!((spec.channels, spec.sample_rate, spec.bits_per_sample), (7, 16000, 16));
        assert_eq!(wav.duration(), 6400);
        let audio_txt = std::fs::read_to_string(dir.join("audio.txt")).unwrap();
        let start: f64 = audio_txt.lines().find(|l| !l.starts_with('#')).unwrap().trim().parse().unwrap();
        assert_eq!(start, 0.0);

        let csv = std::fs::read_to_string(dir.join("sources.csv")).unwrap();
        let mut lines = csv.lines();
        assert_eq!(lines.next(), Some("time_s,source,azimuth_deg,distance_m,in_view"));
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert!(!rows.is_empty());
        for row in &rows {
            let (t, name, az, dist) = (row[0].parse::<f64>().unwrap(), row[1], row[2].parse::<f64>().unwrap(), row[3].parse::<f64>().unwrap());
            assert!(rgb.iter().any(|(ft, _)| (ft - t).abs() < 1e-9), "row time {t} is not a frame time");
            assert!(az > -180.0 && az <= 180.0);
            assert!(!name.starts_with(&format!("{}.", r.id)), "a robot's own sources are not listed");
            // Azimuth and distance from the source's world position and the array pose.
            let s = world.sources.iter().find(|s| s.name == name).unwrap();
            let p = world.t_world_mic(ri, t).inverse() * world.source_position(s, t);
            assert!((p.coords.norm() - dist).abs() < 1e-3);
            let mut want = p.y.atan2(p.x).to_degrees();
            if want <= -180.0 {
                want += 360.0;
            }
            assert!((want - az).abs() < 1e-2);
            assert!(row[4] == "0" || row[4] == "1");
        }
    }
    for d in [d1, d2, d3] {
        let _ = std::fs::remove_dir_all(d);
    }
}
