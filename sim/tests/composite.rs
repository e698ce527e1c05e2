//! `af-sim composite` on real 7-Scenes frames: the oracle mask is exactly where the mover is in front of the real
//! depth (re-projected here from the mover's recorded pose with an independent ray-box test), its depth is the
//! mover's, every other pixel is the input's, the true azimuths follow from the mover's mouth and the array's
//! pose, and the output is a fleet the dataset reader opens.

use std::path::{Path, PathBuf};

use af_common::config::Calibration;
use af_common::dataset::{Fleet, FrameRange};
use af_sim::composite::{self, CompositeOptions, MOUTH, MOVER_FILE, MOVER_SIZE, MoverMode, VOICE};
use nalgebra::{Isometry3, Point3, Vector3};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tempdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("af-sim-composite-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn options(frames: PathBuf, range: &str, seed: u64, mode: MoverMode) -> CompositeOptions {
    CompositeOptions {
        range: Some(range.parse::<FrameRange>().unwrap()),
        seed,
        mode,
        ..CompositeOptions::new(
            frames,
            repo().join("configs/azure_kinect.toml"),
            repo().join("configs/scenarios/speech"),
        )
    }
}

/// Distance along the ray `o + s d` (body frame) to the first face of the box of half extents `half`, by slabs.
fn ray_box(o: &Vector3<f64>, d: &Vector3<f64>, half: [f64; 3]) -> Option<f64> {
    let (mut near, mut far) = (f64::NEG_INFINITY, f64::INFINITY);
    for k in 0..3 {
        if d[k].abs() < 1e-15 {
            if o[k].abs() > half[k] {
                return None;
            }
            continue;
        }
        let (a, b) = ((-half[k] - o[k]) / d[k], (half[k] - o[k]) / d[k]);
        near = near.max(a.min(b));
        far = far.min(a.max(b));
    }
    (near <= far && near > 0.0).then_some(near)
}

fn raw_depth(path: &Path) -> Vec<u16> {
    match image::open(path).unwrap() {
        image::DynamicImage::ImageLuma16(d) => d.into_raw(),
        other => panic!("{}: not 16-bit grey: {:?}", path.display(), other.color()),
    }
}

#[test]
fn composite_masks_depth_and_azimuths_follow_the_geometry() {
    let Some(frames) = af_common::data::data_path(composite::DEFAULT_FRAMES) else {
        return;
    };
    let out = tempdir("talking");
    let opts = options(frames.clone(), "0-59", 3, MoverMode::Talking);
    let summary = composite::composite(&opts, &out).unwrap();
    assert_eq!(summary.frames, 60);

    let fleet = Fleet::open(&out).unwrap();
    assert_eq!(fleet.robots.len(), 1);
    let ds = &fleet.robots[0].dataset;
    assert_eq!(ds.robot_id(), "kitchen");
    assert_eq!(ds.len(), 60);
    let audio = ds.audio().expect("audio");
    assert_eq!(audio.channels, 7);
    assert!((audio.start - 0.0).abs() < 1e-9);
    assert!(audio.duration() >= 59.0 / 30.0, "audio {} s", audio.duration());

    let dir = out.join("kitchen");
    let cal: Calibration = af_common::config::load(dir.join("calibration.toml")).unwrap();
    let cam = cal.camera;
    let bodies = af_common::tum::read_tum(dir.join(MOVER_FILE)).unwrap();
    assert_eq!(bodies.len(), 60);
    let half = [MOVER_SIZE[1] / 2.0, MOVER_SIZE[0] / 2.0, MOVER_SIZE[2] / 2.0];

    let (mut checked, mut masked_pixels, mut frames_seen, mut ambiguous) = (0usize, 0usize, 0usize, 0usize);
    for k in 0..60 {
        let f = ds.frame(k).unwrap();
        let t_world_cam = f.t_world_cam.unwrap();
        // The output's poses are the input's.
        let input_pose = std::fs::read_to_string(frames.join(format!("frame-{k:06}.pose.txt"))).unwrap();
        let m: Vec<f64> = input_pose.split_whitespace().map(|v| v.parse().unwrap()).collect();
        assert!((t_world_cam.translation.vector - Vector3::new(m[3], m[7], m[11])).norm() < 1e-6);
        let t_body_cam = bodies.poses()[k].inverse() * t_world_cam;
        let rgb_in = image::open(frames.join(format!("frame-{k:06}.color.jpg"))).unwrap().into_rgb8();
        let depth_in = raw_depth(&frames.join(format!("frame-{k:06}.depth.png")));
        let info = &ds.frames()[k];
        let rgb_out = image::open(&info.rgb_path).unwrap().into_rgb8();
        let depth_out = raw_depth(&info.depth_path);
        let mask = ds.mask(k).unwrap().expect("mask");
        let mut in_frame = 0;
        for (i, &mv) in mask.as_raw().iter().enumerate() {
            let (x, y) = ((i % cam.width as usize) as f64, (i / cam.width as usize) as f64);
            let ray = Vector3::new((x - cam.cx) / cam.fx, (y - cam.cy) / cam.fy, 1.0);
            let o = t_body_cam.translation.vector;
            let d = t_body_cam.rotation * ray;
            // s along the unnormalised ray is the depth z.
            let z = ray_box(&o, &d, half);
            let real = depth_in[i];
            let expect = match z {
                Some(z) => {
                    let valid = real != 0 && real != u16::MAX;
                    if valid && (z * 1000.0 - real as f64).abs() < 1e-6 {
                        ambiguous += 1;
                        continue;
                    }
                    !valid || z * 1000.0 < real as f64
                }
                None => false,
            };
            assert_eq!(mv == 255, expect, "frame {k} pixel ({x}, {y}): mask {mv}, mover z {z:?}, real depth {real}");
            if expect {
                let z = z.unwrap();
                assert_eq!(depth_out[i], (z * 1000.0).round() as u16, "frame {k} ({x}, {y}) depth");
                in_frame += 1;
            } else {
                assert_eq!(
                    &rgb_out.as_raw()[3 * i..3 * i + 3],
                    &rgb_in.as_raw()[3 * i..3 * i + 3],
                    "frame {k} ({x}, {y})"
                );
                let want = if real == u16::MAX { 0 } else { real };
                assert_eq!(depth_out[i], want, "frame {k} ({x}, {y}) depth");
            }
            checked += 1;
        }
        masked_pixels += in_frame;
        if in_frame as f64 >= 0.05 * mask.as_raw().len() as f64 {
            frames_seen += 1;
        }
    }
    assert!(ambiguous < 100, "{ambiguous} pixels with the mover exactly at the real depth");
    assert!(checked > 60 * 300_000);
    // The mover is in view for a good part of these two seconds.
    assert!(frames_seen >= 15, "mover covers 5 % of the image in only {frames_seen} of 60 frames");
    assert!(masked_pixels > 0);

    // True azimuths: the mouth seen from the array on the camera's pose.
    let t_cam_mic = cal.t_cam_mic.unwrap().to_isometry();
    let rows = ds.sources().expect("sources.csv");
    assert!(rows.len() >= 30, "voice audible in only {} of 60 frames", rows.len());
    for r in rows {
        assert_eq!(r.source, VOICE);
        let k = (r.time * 30.0).round() as usize;
        assert!((r.time - k as f64 / 30.0).abs() < 1e-6);
        let t_world_mic: Isometry3<f64> = ds.frames()[k].t_world_cam.unwrap() * t_cam_mic;
        let mouth = bodies.poses()[k] * Point3::from(MOUTH);
        let q = t_world_mic.inverse() * mouth;
        let az = q.y.atan2(q.x).to_degrees();
        assert!((r.azimuth_deg - az).abs() < 1e-6, "t {}: azimuth {} vs {az}", r.time, r.azimuth_deg);
        assert!((r.distance_m - q.coords.norm()).abs() < 1e-6);
        // The mover walks in front of the camera, so the voice is in the front half.
        assert!(r.distance_m > 0.8 && r.distance_m < 3.5, "distance {}", r.distance_m);
    }
    // The base frame is the first camera levelled, on the floor; the mover stands upright on that floor.
    let t_base_cam: Isometry3<f64> = cal.robot.t_base_cam.to_isometry();
    let h = t_base_cam.translation.vector;
    assert!(h.x.abs() < 1e-9 && h.y.abs() < 1e-9 && (0.8..2.2).contains(&h.z), "camera at {h:?} in the base frame");
    let t_base_world = (ds.frames()[0].t_world_cam.unwrap() * t_base_cam.inverse()).inverse();
    for body in bodies.poses() {
        let b = t_base_world * body;
        assert!((b.translation.z - MOVER_SIZE[2] / 2.0).abs() < 1e-9, "body centre at {}", b.translation.z);
        assert!((b.rotation * Vector3::z() - Vector3::z()).norm() < 1e-9, "body not upright");
    }
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn silent_mover_leaves_no_sources_and_seeds_differ() {
    let Some(frames) = af_common::data::data_path(composite::DEFAULT_FRAMES) else {
        return;
    };
    let (a, b) = (tempdir("silent-a"), tempdir("silent-b"));
    composite::composite(&options(frames.clone(), "100-114", 1, MoverMode::Silent), &a).unwrap();
    composite::composite(&options(frames.clone(), "100-114", 2, MoverMode::Silent), &b).unwrap();
    let fa = Fleet::open(&a).unwrap();
    let ds = &fa.robots[0].dataset;
    assert_eq!(ds.len(), 15);
    assert!((ds.frames()[0].stamp - 100.0 / 30.0).abs() < 1e-9);
    assert!(ds.sources().is_none());
    assert!(ds.audio().is_some());
    let ta = std::fs::read_to_string(a.join("kitchen").join(MOVER_FILE)).unwrap();
    let tb = std::fs::read_to_string(b.join("kitchen").join(MOVER_FILE)).unwrap();
    assert_ne!(ta, tb, "seeds 1 and 2 gave the same path");
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn missing_or_wrong_input_is_a_clear_error() {
    let out = tempdir("missing");
    let nowhere = out.join("no-such-sequence");
    let e = composite::composite(&options(nowhere.clone(), "0-9", 1, MoverMode::Talking), &out).unwrap_err();
    assert!(e.to_string().contains("no-such-sequence"), "{e}");
    // A folder that is not a 7-Scenes sequence.
    let e = composite::composite(&options(repo().join("configs"), "0-9", 1, MoverMode::Talking), &out).unwrap_err();
    assert!(e.to_string().contains("configs"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}
