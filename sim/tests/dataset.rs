//! A generated dataset has the documented format, matches the world it came from, and is byte-for-byte
//! reproducible for a seed (whatever the thread count).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use af_common::dataset::Fleet;
use af_sim::{LoadedScenario, Options, World};

fn scenario_text(threads: usize) -> String {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml")).unwrap();
    text.replace("duration = 2.0", "duration = 0.4")
        .replace("intervals = [[0.3, 1.5]]", "intervals = [[0.1, 0.3]]")
        .replace("[render]\n", &format!("[render]\nthreads = {threads}\n"))
}

fn load(threads: usize) -> LoadedScenario {
    LoadedScenario::parse(&scenario_text(threads), Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small.toml"))
        .unwrap()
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

    // Format: read back with af-common's reader, which checks every file, list, type and size.
    let loaded = load(2);
    let world = World::build(&loaded, 7).unwrap();
    let fleet = Fleet::open(&d1).unwrap();
    assert_eq!(fleet.config.name, "small");
    assert!(!fleet.config.known_starts);
    assert_eq!(fleet.robots.iter().map(|m| m.robot.id.as_str()).collect::<Vec<_>>(), ["a", "b"]);
    for (ri, member) in fleet.robots.iter().enumerate() {
        let robot = &world.robots[ri];
        let ds = &member.dataset;
        assert_eq!(member.robot.folder.as_deref(), Some(Path::new(&robot.id)));
        assert_eq!(member.robot.footprint, robot.config.footprint);
        let cal = ds.calibration();
        assert_eq!(cal.robot.id, robot.id);
        assert_eq!(cal.camera, world.device.camera);
        let mics = cal.microphones.as_ref().unwrap();
        assert_eq!(mics.sample_rate, 16000);
        assert_eq!(mics.positions, world.device.microphones.positions);
        assert_eq!(cal.t_cam_mic, Some(world.device.t_cam_mic));

        assert_eq!(ds.len(), 12, "0.4 s at 30 Hz");
        let stamps: Vec<f64> = ds.frames().iter().map(|f| f.stamp).collect();
        assert!(stamps.windows(2).all(|w| ((w[1] - w[0]) - 1.0 / 30.0).abs() < 1e-9));
        for i in 0..ds.len() {
            let f = ds.frame(i).unwrap();
            assert_eq!((f.rgb.width(), f.rgb.height()), (640, 480));
            assert_eq!(f.depth_stamp, f.stamp);
            // Valid depth lies within the sensor range, in millimetre steps.
            for &d in &f.depth.data {
                assert!(
                    d == 0.0
                        || ((0.5..=5.5).contains(&d)
                            && ((d as f64 * 1000.0) - (d as f64 * 1000.0).round()).abs() < 1e-3)
                );
            }
            let mask = ds.mask(i).unwrap().unwrap();
            assert!(mask.pixels().all(|p| p[0] == 0 || p[0] == 255));
            // Ground truth is T_world_cam of the world at that time.
            let truth = world.t_world_cam(ri, f.stamp);
            let gt = f.t_world_cam.unwrap();
            assert!((truth.translation.vector - gt.translation.vector).norm() < 1e-9);
            assert!(truth.rotation.angle_to(&gt.rotation) < 1e-9);
        }
        // The start pose in fleet.toml is the first frame's.
        let start = member.robot.start.unwrap().to_isometry();
        assert!((start.translation.vector - world.t_world_cam(ri, stamps[0]).translation.vector).norm() < 1e-9);

        let audio = ds.audio().unwrap();
        assert_eq!((audio.channels, audio.sample_rate, audio.bits_per_sample, audio.frames), (7, 16000, 16, 6400));
        assert_eq!(audio.start, 0.0);

        let rows = ds.sources().unwrap();
        assert!(!rows.is_empty());
        for row in rows {
            assert!(stamps.contains(&row.time), "row time {} is not a frame time", row.time);
            assert!(!row.source.starts_with(&format!("{}.", robot.id)), "a robot's own sources are not listed");
            // Azimuth and distance from the source's world position and the array pose.
            let s = world.sources.iter().find(|s| s.name == row.source).unwrap();
            let p = world.t_world_mic(ri, row.time).inverse() * world.source_position(s, row.time);
            assert!((p.coords.norm() - row.distance_m).abs() < 1e-9);
            let mut want = p.y.atan2(p.x).to_degrees();
            if want <= -180.0 {
                want += 360.0;
            }
            assert!((want - row.azimuth_deg).abs() < 1e-9);
        }
    }
    for d in [d1, d2, d3] {
        let _ = std::fs::remove_dir_all(d);
    }
}
