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
