//! `af-agent vo` end to end: a generated dataset (rendered room, known poses), masks, corrupt datasets that
//! must fail with a clear error, and the real 7-Scenes frames when AF_DATA has them.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use af_common::config::{Calibration, CameraIntrinsics, DepthConfig, Footprint, PoseConfig, RobotConfig};
use af_common::dataset::DatasetWriter;
use af_vo::synthetic::{Scene, kinect_camera, room_path};
use image::{GrayImage, RgbImage};

fn agent() -> Command {
    Command::new(env!("CARGO_BIN_EXE_af-agent"))
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("af-vo-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A rendered room seen along a known path, in the AcousticFusion layout, with a mask on columns 300..=339.
fn generate(dir: &Path, frames: usize) -> PathBuf {
    let cam = kinect_camera();
    let cal = Calibration {
        robot: RobotConfig {
            id: "synthetic".into(),
            kind: "spark".into(),
            footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
            t_base_cam: PoseConfig::identity(),
        },
        camera: CameraIntrinsics { width: 640, height: 480, fx: cam.fx, fy: cam.fy, cx: cam.cx, cy: cam.cy },
        depth: DepthConfig { scale: 1000.0, min: 0.3, max: 8.0 },
        microphones: None,
        t_cam_mic: None,
    };
    let ds = dir.join("robot");
    let mut w = DatasetWriter::create(&ds, &cal).unwrap();
    let scene = Scene::room(3);
    let mut mask = GrayImage::new(640, 480);
    for y in 0..480 {
        for x in 300..340 {
            mask.put_pixel(x, y, image::Luma([255]));
        }
    }
    for (i, t) in room_path(frames).iter().enumerate() {
        let (gray, depth) = scene.render(&cam, t);
        let rgb = RgbImage::from_fn(640, 480, |x, y| {
            let g = gray[(y * 640 + x) as usize];
            image::Rgb([g, g, g])
        });
        let stamp = 100.0 + i as f64 / 30.0;
        w.write_frame(stamp, &rgb, &depth, Some(t)).unwrap();
        w.write_mask(stamp, &mask).unwrap();
    }
    w.finish().unwrap()
}

fn run(args: &[&str]) -> Output {
    agent().args(args).output().unwrap()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The value of `key=` on the line starting with `prefix`.
fn field(text: &str, prefix: &str, key: &str) -> f64 {
    let line = text.lines().find(|l| l.starts_with(prefix)).unwrap_or_else(|| panic!("no {prefix:?} line in {text}"));
    let v = line
        .split_whitespace()
        .find_map(|t| t.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("no {key} in {line}"));
    v.parse().unwrap()
}

#[test]
fn generated_sequence_is_tracked_and_written() {
    let dir = scratch("ok");
    let ds = generate(&dir, 40);
    let out = dir.join("traj.txt");
    let kf = dir.join("kf.txt");
    let o = run(&[
        "vo",
        "--dataset",
        ds.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--keyframes",
        kf.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let summary = text.lines().next().unwrap();
    assert!(summary.starts_with("vo frames=40 keyframes="), "{summary}");
    assert_eq!(field(&text, "vo frames", "lost"), 0.0);
    assert_eq!(field(&text, "vo frames", "epochs"), 1.0);
    assert_eq!(field(&text, "vo frames", "mask_mean"), 0.0);
    // Millimetre-level odometry on exact renderings (the path covers about 0.35 m and 20 degrees), graded
    // here from the rendered poses, not from the figure the tool prints.
    let traj = af_common::tum::read_tum(&out).unwrap();
    let truth: Vec<_> = room_path(40);
    let gt = af_common::tum::Trajectory::from_parts(traj.stamps().to_vec(), truth).unwrap();
    let rmse = af_common::metrics::ate(&gt, &traj, &Default::default()).unwrap().stats.rmse;
    assert!(rmse < 0.01, "ATE {rmse}");
    assert_eq!(traj.len(), 40);
    assert!((traj.stamps()[0] - 100.0).abs() < 1e-9);
    let kfs = af_common::tum::read_tum(&kf).unwrap();
    assert!(kfs.len() >= 2 && kfs.len() as f64 == field(&text, "vo frames", "keyframes"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn oracle_masks_are_dilated_and_counted() {
    let dir = scratch("oracle");
    let ds = generate(&dir, 12);
    let out = dir.join("traj.txt");
    let o = run(&["vo", "--dataset", ds.to_str().unwrap(), "--out", out.to_str().unwrap(), "--mask", "oracle"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // 40 masked columns plus the default 10-pixel margin on each side: 60 / 640 of every frame.
    let m = field(&stdout(&o), "vo frames", "mask_mean");
    assert!((m - 60.0 / 640.0).abs() < 1e-4, "{m}");
    assert_eq!(field(&stdout(&o), "vo frames", "lost"), 0.0);
    // Scored against themselves: every moving pixel masked, the margin (2 x 10 columns) in excess.
    let log = dir.join("frames.tsv");
    let o = run(&[
        "vo",
        "--dataset",
        ds.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--mask",
        "oracle",
        "--score-masks",
        "--frame-log",
        log.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    // One row per frame after the header, the scores in the last three columns.
    let rows: Vec<Vec<String>> =
        std::fs::read_to_string(&log).unwrap().lines().map(|l| l.split('\t').map(String::from).collect()).collect();
    assert_eq!(rows.len(), 13);
    assert_eq!(rows[0][0], "index");
    for (i, r) in rows[1..].iter().enumerate() {
        assert_eq!(r.len(), 10, "{r:?}");
        assert_eq!(r[0], i.to_string());
        assert!((r[4].parse::<f64>().unwrap() - 60.0 / 640.0).abs() < 1e-3, "{r:?}");
        assert_eq!(r[8].parse::<f64>().unwrap(), 1.0);
    }
    assert_eq!(field(&text, "masks", "dynamic_frames"), 12.0, "{text}");
    assert_eq!(field(&text, "masks", "recall"), 1.0);
    assert_eq!(field(&text, "masks", "missed"), 0.0);
    assert!((field(&text, "masks", "excess") - 20.0 / 640.0).abs() < 1e-4, "{text}");
    // Unmasked, nothing is covered and nothing is in excess.
    let o = run(&["vo", "--dataset", ds.to_str().unwrap(), "--out", out.to_str().unwrap(), "--score-masks"]);
    let text = stdout(&o);
    assert_eq!(
        (field(&text, "masks", "recall"), field(&text, "masks", "missed"), field(&text, "masks", "excess")),
        (0.0, 1.0, 0.0)
    );
    // A dataset without the simulator's masks cannot be scored.
    std::fs::remove_file(ds.join("masks.txt")).unwrap();
    let o = run(&["vo", "--dataset", ds.to_str().unwrap(), "--out", out.to_str().unwrap(), "--score-masks"]);
    assert!(!o.status.success() && stderr(&o).contains("scoring masks needs"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn corrupt_datasets_fail_clearly() {
    let dir = scratch("corrupt");
    let ds = generate(&dir, 8);
    let out = dir.join("traj.txt");
    let vo = |extra: &[&str]| {
        let mut a = vec!["vo", "--dataset", ds.to_str().unwrap(), "--out", out.to_str().unwrap()];
        a.extend_from_slice(extra);
        run(&a)
    };

    // Audio-based masking on a dataset without audio.
    let o = vo(&["--mask", "ssl"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("needs audio.wav"), "{}", stderr(&o));

    // Wrong depth scale: the file says metres are raw units, so every depth is a kilometre away.
    let cal_path = ds.join("calibration.toml");
    let cal = std::fs::read_to_string(&cal_path).unwrap();
    assert!(cal.contains("scale = 1000.0"), "{cal}");
    std::fs::write(&cal_path, cal.replace("scale = 1000.0", "scale = 1.0")).unwrap();
    let o = vo(&[]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("depth looks wrongly scaled") && e.contains("depth.scale = 1") && e.contains("000000.png"),
        "{e}"
    );
    std::fs::write(&cal_path, &cal).unwrap();

    // A depth image that is not a PNG.
    std::fs::write(ds.join("depth/000003.png"), b"not a png at all").unwrap();
    let o = vo(&[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("depth/000003.png"), "{}", stderr(&o));

    // A colour image listed in rgb.txt but missing.
    std::fs::remove_file(ds.join("rgb/000005.png")).unwrap();
    let o = vo(&[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("rgb/000005.png"), "{}", stderr(&o));

    // Not a dataset at all.
    let o = run(&["vo", "--dataset", dir.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("not a dataset"), "{}", stderr(&o));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn seven_scenes_accuracy() {
    let Some(ds) = af_common::data::data_path("rgbd/7scenes-redkitchen-a") else { return };
    // Frames 0-199 keep the test short; `af-agent vo` on all 500 frames gives the figure.
    let dir = scratch("7scenes");
    let out = dir.join("traj.txt");
    let o = run(&["vo", "--dataset", ds.to_str().unwrap(), "--out", out.to_str().unwrap(), "--frames", "0-199"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert_eq!(field(&text, "vo frames", "lost"), 0.0, "{text}");
    // Graded from the dataset's own poses, not from the figure the tool prints.
    let gt = af_common::dataset::Dataset::open(&ds).unwrap().ground_truth();
    let traj = af_common::tum::read_tum(&out).unwrap();
    let eval = af_common::metrics::ate(&gt, &traj, &Default::default()).unwrap();
    assert_eq!(eval.associations.len(), 200, "every estimated frame must have its true pose");
    let rmse = eval.stats.rmse;
    eprintln!("7-Scenes frames 0-199: ATE rmse {rmse:.4} m");
    assert!(rmse < 0.05, "ATE {rmse}");
    let _ = std::fs::remove_dir_all(&dir);
}
