//! Issue 21, TUM RGB-D input: the real 7-Scenes frames converted into a TUM RGB-D folder (colour as PNG, depth
//! re-encoded from millimetres to 1/5000 m, `rgb.txt`/`depth.txt`/`groundtruth.txt` at 30 Hz, intrinsics from a
//! `--calibration` file) must give `af-agent vo` the same trajectory as the 7-Scenes folder itself. The test
//! grades both written trajectories against the 7-Scenes ground truth with af_common's metrics.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use af_common::dataset::{Dataset, FrameInfo};
use af_common::metrics::{EvalOptions, ate};
use af_common::tum::{Trajectory, read_tum, write_tum};
use image::{DynamicImage, ImageBuffer, Luma};

/// The whole 7-Scenes sequence (500 frames at the time of writing).
const FRAMES: &str = "0-";

fn agent(args: &[&str]) -> Output {
    // From the repository root, so that both runs read the same configs/vo.toml.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("agent/ is inside the repository");
    Command::new(env!("CARGO_BIN_EXE_af-agent")).args(args).current_dir(root).output().expect("af-agent runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("af-tum-input-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Converts one frame; returns the number of valid depth pixels too far for TUM's 16-bit encoding (beyond
/// 13.107 m), which are written as "no measurement".
fn convert_frame(f: &FrameInfo, rgb_out: &Path, depth_out: &Path) -> usize {
    let rgb = image::open(&f.rgb_path).unwrap().to_rgb8();
    rgb.save(rgb_out).unwrap();
    let DynamicImage::ImageLuma16(mm) = image::open(&f.depth_path).unwrap() else {
        panic!("{}: 7-Scenes depth is 16-bit grey", f.depth_path.display())
    };
    let mut too_far = 0;
    // 7-Scenes: millimetres, 0 and 65535 invalid. TUM: 5000 per metre, 0 invalid.
    let tum = ImageBuffer::<Luma<u16>, Vec<u16>>::from_fn(mm.width(), mm.height(), |x, y| {
        let v = mm.get_pixel(x, y)[0];
        Luma([match v {
            0 | u16::MAX => 0,
            v if v as u32 * 5 > u16::MAX as u32 => {
                too_far += 1;
                0
            }
            v => v * 5,
        }])
    });
    tum.save(depth_out).unwrap();
    too_far
}

/// Writes the TUM copy of `seq` into `dir`: `rgb/`, `depth/`, the lists, the ground truth.
fn write_tum_copy(seq: &Dataset, dir: &Path) -> usize {
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let frames = seq.frames();
    let mut rgb_txt = "# color images\n# file: 'redkitchen.bag'\n# timestamp filename\n".to_string();
    let mut depth_txt = "# depth maps\n# file: 'redkitchen.bag'\n# timestamp filename\n".to_string();
    for f in frames {
        // Shortest round-trip form, so the stamps read back equal the folder's i/30 s exactly.
        let t = f.stamp;
        rgb_txt.push_str(&format!("{t} rgb/{t}.png\n"));
        depth_txt.push_str(&format!("{t} depth/{t}.png\n"));
    }
    std::fs::write(dir.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(dir.join("depth.txt"), depth_txt).unwrap();
    write_tum(dir.join("groundtruth.txt"), &seq.ground_truth()).unwrap();
    // Two threads: decoding and encoding 500 image pairs is most of the conversion's time.
    let half = frames.len().div_ceil(2);
    std::thread::scope(|s| {
        let jobs: Vec<_> = frames
            .chunks(half.max(1))
            .map(|chunk| {
                s.spawn(move || {
                    chunk
                        .iter()
                        .map(|f| {
                            let t = f.stamp;
                            convert_frame(f, &dir.join(format!("rgb/{t}.png")), &dir.join(format!("depth/{t}.png")))
                        })
                        .sum::<usize>()
                })
            })
            .collect();
        jobs.into_iter().map(|j| j.join().unwrap()).sum()
    })
}

fn max_pose_difference(a: &Trajectory, b: &Trajectory) -> (f64, f64) {
    a.poses().iter().zip(b.poses()).fold((0.0f64, 0.0f64), |(dt, dr), (p, q)| {
        let d = p.inverse() * q;
        (dt.max(d.translation.vector.norm()), dr.max(d.rotation.angle()))
    })
}

#[test]
fn tum_copy_of_seven_scenes_gives_the_folder_trajectory() {
    let Some(seq_dir) = af_common::data::data_path("rgbd/7scenes-redkitchen-a") else { return };
    let seq = Dataset::open(&seq_dir).unwrap();
    let s = Scratch::new("7scenes");
    // No camera in the folder name: the calibration file must be given.
    let tum_dir = s.0.join("redkitchen-tum");
    let too_far = write_tum_copy(&seq, &tum_dir);
    eprintln!("TUM copy: {} frames, {too_far} depth pixels beyond 13.107 m written as invalid", seq.len());
    let mut cal = seq.calibration().clone();
    cal.depth.scale = 5000.0;
    // Outside the TUM folder: a calibration.toml inside it would make it our own layout.
    let cal_path = s.0.join("redkitchen-tum.toml");
    std::fs::write(&cal_path, toml::to_string(&cal).unwrap()).unwrap();

    let (folder_out, tum_out) = (s.0.join("folder.txt"), s.0.join("tum.txt"));
    let p = |p: &Path| p.to_str().unwrap().to_string();
    let o = agent(&["vo", "--dataset", &p(&seq_dir), "--mask", "none", "--frames", FRAMES, "--out", &p(&folder_out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = agent(&[
        "vo",
        "--dataset",
        &p(&tum_dir),
        "--calibration",
        &p(&cal_path),
        "--mask",
        "none",
        "--frames",
        FRAMES,
        "--out",
        &p(&tum_out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("calibration from"), "the user is told where the intrinsics came from: {}", stderr(&o));

    let gt = seq.ground_truth();
    let (a, b) = (read_tum(&folder_out).unwrap(), read_tum(&tum_out).unwrap());
    assert_eq!(a.len(), seq.len());
    assert_eq!(a.stamps(), b.stamps(), "same frames at the same stamps");
    let opts = EvalOptions::default();
    let (ea, eb) = (ate(&gt, &a, &opts).unwrap().stats, ate(&gt, &b, &opts).unwrap().stats);
    let (dt, dr) = max_pose_difference(&a, &b);
    eprintln!(
        "7-Scenes frames {FRAMES}: ATE folder {:.6} m ({} pairs), TUM copy {:.6} m ({} pairs), |difference| {:.3e} m; \
         largest pose difference {dt:.3e} m, {dr:.3e} rad",
        ea.rmse,
        ea.pairs,
        eb.rmse,
        eb.pairs,
        (ea.rmse - eb.rmse).abs()
    );
    assert_eq!(ea.pairs, eb.pairs);
    assert!((ea.rmse - eb.rmse).abs() <= 1e-9, "ATE {} vs {}", ea.rmse, eb.rmse);
    assert!(dt <= 1e-9, "trajectories differ by {dt} m");
    // Not two equally broken runs: the odometry tracks the kitchen (README: 0.038 m on frames 0-499).
    assert!(ea.rmse < 0.06, "ATE {} m", ea.rmse);

    // Without --calibration the folder name names no camera: a clear error, before any frame is read.
    let o = agent(&["vo", "--dataset", &p(&tum_dir), "--out", &p(&s.0.join("x.txt"))]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("which camera") && stderr(&o).contains("--camera"), "{}", stderr(&o));
    // `af-agent run` takes the same options (it fails on them before starting the fleet link).
    let o = agent(&["run", "--dataset", &p(&tum_dir), "--calibration", &p(&cal_path), "--camera", "fr1"]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("not both"), "{}", stderr(&o));
    let o = agent(&["run", "--dataset", &p(&seq_dir), "--camera", "fr1"]);
    assert!(stderr(&o).contains("TUM RGB-D folders only"), "{}", stderr(&o));
}

/// The Python environment with rosbags, mcap, pillow and numpy (created on first use; AF_ROS_VENV overrides the
/// default /var/cache/af-ros-venv).
fn ros_python() -> PathBuf {
    // The tests of this file run in parallel threads: on a new machine two of them would otherwise create the
    // same environment at once, and one `python3 -m venv` fails on the other's half-made folder.
    static CREATING: std::sync::Mutex<()> = std::sync::Mutex::new(());
    let _guard = CREATING.lock().unwrap_or_else(|e| e.into_inner());
    let venv = std::env::var_os("AF_ROS_VENV").map_or_else(|| PathBuf::from("/var/cache/af-ros-venv"), PathBuf::from);
    let python = venv.join("bin/python");
    let ready = |p: &Path| {
        Command::new(p).args(["-c", "import rosbags, mcap, PIL, numpy"]).output().is_ok_and(|o| o.status.success())
    };
    if !ready(&python) {
        eprintln!("creating {} with the PyPI packages rosbags, mcap, pillow, numpy", venv.display());
        let ok = |c: &mut Command| assert!(c.status().expect("runs").success(), "{c:?} failed");
        ok(Command::new("python3").args(["-m", "venv"]).arg(&venv));
        ok(Command::new(venv.join("bin/pip")).args(["install", "--quiet", "rosbags", "mcap", "pillow", "numpy"]));
        assert!(ready(&python), "{} still lacks the packages", python.display());
    }
    python
}

/// Runs agent/tests/support/write_bag.py on the TUM copy.
fn write_bag(python: &Path, tum: &Path, out: &Path, k: (f64, f64, f64, f64), extra: &[&str]) {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/support/write_bag.py");
    let o = Command::new(python)
        .arg(script)
        .args(["--tum", tum.to_str().unwrap(), "--out", out.to_str().unwrap(), "--intrinsics"])
        .args([k.0, k.1, k.2, k.3].map(|v| v.to_string()))
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "write_bag.py {extra:?}: {}", stderr(&o));
}

#[test]
fn mcap_bags_of_seven_scenes_give_the_folder_trajectory() {
    let Some(seq_dir) = af_common::data::data_path("rgbd/7scenes-redkitchen-a") else { return };
    let seq = Dataset::open(&seq_dir).unwrap();
    let python = ros_python();
    let s = Scratch::new("bags");
    let tum_dir = s.0.join("tum");
    write_tum_copy(&seq, &tum_dir);
    let c = seq.calibration().camera;
    let k = (c.fx, c.fy, c.cx, c.cy);
    let p = |p: &Path| p.to_str().unwrap().to_string();
    // A bag folder written by rosbags (bgr8 colour, 16UC1 millimetres, PoseStamped ground truth), and one .mcap
    // file written by the mcap package with zstd chunks (bgra8, 32FC1 metres).
    let folder_bag = s.0.join("redkitchen_bag");
    write_bag(&python, &tum_dir, &folder_bag, k, &["--writer", "rosbags"]);
    let file_bag = s.0.join("redkitchen.mcap");
    write_bag(
        &python,
        &tum_dir,
        &file_bag,
        k,
        &["--writer", "mcap", "--color-encoding", "bgra8", "--depth-encoding", "32FC1"],
    );
    let topics = s.0.join("topics.toml");
    std::fs::write(&topics, "ground_truth = \"/mocap/pose\"\n").unwrap();

    let folder_out = s.0.join("folder.txt");
    let o = agent(&["vo", "--dataset", &p(&seq_dir), "--mask", "none", "--out", &p(&folder_out)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let gt = seq.ground_truth();
    let a = read_tum(&folder_out).unwrap();
    let opts = EvalOptions::default();
    let ea = ate(&gt, &a, &opts).unwrap().stats;
    assert!(ea.rmse < 0.06, "ATE {} m", ea.rmse);
    for (name, bag, extra) in [
        ("rosbags bag folder", &folder_bag, vec!["--topics".to_string(), p(&topics)]),
        ("mcap file", &file_bag, vec![]),
    ] {
        let out = s.0.join(format!("{}.txt", bag.file_name().unwrap().to_string_lossy()));
        let mut args = vec!["vo".to_string(), "--dataset".into(), p(bag), "--mask".into(), "none".into()];
        args.extend(["--out".to_string(), p(&out)]);
        args.extend(extra);
        let o = agent(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(stderr(&o).contains("rosbag2: 500 frames") || seq.len() != 500, "{name}: {}", stderr(&o));
        let b = read_tum(&out).unwrap();
        assert_eq!(b.len(), a.len(), "{name}");
        // Header stamps carry nanoseconds: the frames are at the folder's stamps to 1 ns.
        assert!(a.stamps().iter().zip(b.stamps()).all(|(x, y)| (x - y).abs() < 1e-9), "{name}");
        let eb = ate(&gt, &b, &opts).unwrap().stats;
        let (dt, dr) = max_pose_difference(&a, &b);
        eprintln!(
            "{name}: ATE folder {:.6} m, bag {:.6} m ({} pairs), |difference| {:.3e} m; largest pose difference \
             {dt:.3e} m, {dr:.3e} rad",
            ea.rmse,
            eb.rmse,
            eb.pairs,
            (ea.rmse - eb.rmse).abs()
        );
        assert_eq!(ea.pairs, eb.pairs, "{name}");
        assert!((ea.rmse - eb.rmse).abs() <= 1e-9, "{name}: ATE {} vs {}", ea.rmse, eb.rmse);
        assert!(dt <= 1e-9, "{name}: trajectories differ by {dt} m");
    }
    // The bag's own ground truth (PoseStamped) is the folder's, at the same frames.
    let bag = Dataset::open_with(
        &folder_bag,
        &af_common::dataset::OpenOptions { topics: Some(topics.clone()), ..Default::default() },
    )
    .unwrap();
    let bgt = bag.ground_truth();
    assert_eq!(bgt.len(), gt.len());
    let (dt, _) = max_pose_difference(&gt, &bgt);
    assert!(dt < 1e-12, "ground truth from /mocap/pose differs by {dt} m");
}

#[test]
fn broken_bags_fail_clearly() {
    let Some(seq_dir) = af_common::data::data_path("rgbd/7scenes-redkitchen-a") else { return };
    let seq = Dataset::open_with(
        &seq_dir,
        &af_common::dataset::OpenOptions { frames: Some("0-4".parse().unwrap()), ..Default::default() },
    )
    .unwrap();
    let python = ros_python();
    let s = Scratch::new("broken-bags");
    let tum_dir = s.0.join("tum");
    write_tum_copy(&seq, &tum_dir);
    let k = (585.0, 585.0, 320.0, 240.0);
    let p = |p: &Path| p.to_str().unwrap().to_string();
    let vo = |bag: &Path, extra: &[&str]| {
        let mut args = vec!["vo", "--dataset", bag.to_str().unwrap(), "--out", "/dev/null"];
        args.extend(extra);
        let o = agent(&args);
        assert!(!o.status.success(), "{} must fail", bag.display());
        stderr(&o)
    };
    let good = s.0.join("good.mcap");
    write_bag(&python, &tum_dir, &good, k, &["--writer", "mcap"]);
    assert!(Dataset::open(&good).is_ok_and(|d| d.len() == 5));

    // A topic the bag does not have: named, with what the bag has instead.
    let topics = s.0.join("topics.toml");
    std::fs::write(&topics, "color = \"/camera/color/image_raw\"\n").unwrap();
    let e = vo(&good, &["--topics", &p(&topics)]);
    assert!(
        e.contains("/camera/color/image_raw") && e.contains("not in the bag") && e.contains("/rgb/image_raw"),
        "{e}"
    );
    let no_depth = s.0.join("no_depth.mcap");
    write_bag(&python, &tum_dir, &no_depth, k, &["--writer", "mcap", "--skip-topic", "/depth_to_rgb/image_raw"]);
    let e = vo(&no_depth, &[]);
    assert!(e.contains("/depth_to_rgb/image_raw") && e.contains("depth in the topic map"), "{e}");

    // An encoding the reader does not take.
    let mono = s.0.join("mono.mcap");
    write_bag(&python, &tum_dir, &mono, k, &["--writer", "mcap", "--color-encoding", "mono8"]);
    let e = vo(&mono, &[]);
    assert!(e.contains("\"mono8\" is not supported") && e.contains("rgb8, bgr8, bgra8"), "{e}");

    // A truncated recording (the recorder killed mid-write): no footer, no summary.
    let bytes = std::fs::read(&good).unwrap();
    let cut = s.0.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = vo(&cut, &[]);
    assert!(e.contains("cut.mcap") && e.contains("truncated"), "{e}");

    // sqlite3 storage is out of scope and says so.
    let meta = s.0.join("sqlite_bag");
    std::fs::create_dir_all(&meta).unwrap();
    std::fs::write(meta.join("metadata.yaml"), "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n")
        .unwrap();
    let e = vo(&meta, &[]);
    assert!(e.contains("sqlite3") && e.contains("ros2 bag convert"), "{e}");
}
