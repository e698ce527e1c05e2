//! The TUM RGB-D layout: detection, the camera guessed from the folder name or chosen by option, association
//! as TUM's associate.py does, ground truth interpolated to the colour stamps, and the errors of broken folders.
//! Hand-written lists and small synthetic images; the real-data check (a TUM copy of the 7-Scenes frames gives
//! the folder's trajectory) is in agent/tests/tum_input.rs.

use std::path::{Path, PathBuf};

use af_common::config::{Calibration, CameraIntrinsics, DepthConfig, Footprint, PoseConfig, RobotConfig};
use af_common::dataset::{Dataset, DatasetWriter, DepthImage, Layout, OpenOptions, TumCamera, TumOptions};
use image::{ImageBuffer, Luma, Rgb, RgbImage};
use nalgebra::Isometry3;

/// TUM's stamps are Unix times with microseconds.
const T0: f64 = 1_305_031_102.175304;

struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("af-dataset-tum-{name}-{}", std::process::id()));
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

/// Colour stamps: 30 Hz from T0.
fn rgb_stamps() -> Vec<f64> {
    (0..6).map(|i| T0 + i as f64 / 30.0).collect()
}

/// Depth stamps a few ms off the colour ones, as the Kinect's two streams are; the fourth is far from every
/// colour image, so colour 3 has no partner.
fn depth_stamps() -> Vec<f64> {
    let r = rgb_stamps();
    vec![r[0] - 0.004, r[1] + 0.012, r[2] - 0.019, r[3] + 0.0205, r[4] + 0.001, r[5] - 0.008]
}

/// Writes a TUM folder `name` under `root` with `w` x `h` images: depth raw value 5000 * (1 + i/10) (so
/// 1.0 m, 1.1 m, ...), a 100 Hz ground truth moving along x at 1 m/s, and TUM's comment headers.
fn write_tum(root: &Path, name: &str, w: u32, h: u32) -> PathBuf {
    let dir = root.join(name);
    std::fs::create_dir_all(dir.join("rgb")).unwrap();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let mut rgb_txt = format!("# color images\n# file: '{name}.bag'\n# timestamp filename\n");
    for (i, t) in rgb_stamps().iter().enumerate() {
        let rel = format!("rgb/{t:.6}.png");
        RgbImage::from_pixel(w, h, Rgb([10 * i as u8, 0, 0])).save(dir.join(&rel)).unwrap();
        rgb_txt.push_str(&format!("{t:.6} {rel}\n"));
    }
    let mut depth_txt = format!("# depth maps\n# file: '{name}.bag'\n# timestamp filename\n");
    for (i, t) in depth_stamps().iter().enumerate() {
        let rel = format!("depth/{t:.6}.png");
        let raw = (5000.0 * (1.0 + i as f64 / 10.0)).round() as u16;
        ImageBuffer::<Luma<u16>, Vec<u16>>::from_pixel(w, h, Luma([raw])).save(dir.join(&rel)).unwrap();
        depth_txt.push_str(&format!("{t:.6} {rel}\n"));
    }
    std::fs::write(dir.join("rgb.txt"), rgb_txt).unwrap();
    std::fs::write(dir.join("depth.txt"), depth_txt).unwrap();
    let mut gt = "# ground truth trajectory\n# file: 'x.bag'\n# timestamp tx ty tz qx qy qz qw\n".to_string();
    for k in 0..30 {
        // Four decimals as TUM writes them; x from the stamp as read back, so that x = t - T0 exactly.
        let t = format!("{:.4}", T0 - 0.05 + k as f64 * 0.01);
        let x = t.parse::<f64>().unwrap() - T0;
        gt.push_str(&format!("{t} {x:.9} 0.5 1.0 0 0 0 1\n"));
    }
    std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
    dir
}

fn open(dir: &Path, tum: TumOptions) -> Result<Dataset, String> {
    Dataset::open_with(dir, &OpenOptions { tum, ..OpenOptions::default() }).map_err(|e| e.to_string())
}

fn camera(c: TumCamera) -> TumOptions {
    TumOptions { camera: Some(c), ..TumOptions::default() }
}

fn replace_line(path: &Path, line: usize, with: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines[line - 1] = with.to_string();
    std::fs::write(path, lines.join("\n") + "\n").unwrap();
}

#[test]
fn freiburg_folder_is_read_with_the_guessed_camera() {
    let s = Scratch::new("guess");
    let dir = write_tum(&s.0, "rgbd_dataset_freiburg1_xyz", 640, 480);
    let ds = open(&dir, TumOptions::default()).unwrap();
    assert_eq!(ds.layout(), Layout::TumRgbd);
    let cal = ds.calibration();
    let k = (cal.camera.fx, cal.camera.fy, cal.camera.cx, cal.camera.cy);
    assert_eq!(k, (517.3, 516.5, 318.6, 255.3), "Freiburg 1 published intrinsics");
    assert_eq!((cal.camera.width, cal.camera.height, cal.depth.scale), (640, 480, 5000.0));
    assert_eq!(ds.robot_id(), "freiburg1_xyz");
    let notes = ds.notes().join("\n");
    assert!(notes.contains("fr1") && notes.contains("guessed from the folder name"), "{notes}");
    assert!(notes.contains("1 of 6 colour images have no depth image"), "{notes}");
    assert!(notes.contains("distortion"), "fr1's distortion is not corrected, and the user is told: {notes}");

    // Association as associate.py: colour 3 is 20.5 ms from its depth image (> 0.02 s) and is dropped;
    // colour 2's depth image is 19 ms early and still pairs.
    let (r, d) = (rgb_stamps(), depth_stamps());
    let stamps: Vec<(f64, f64)> = ds.frames().iter().map(|f| (f.stamp, f.depth_stamp)).collect();
    let want: Vec<(f64, f64)> = [0, 1, 2, 4, 5].iter().map(|&i| (r[i], d[i])).collect();
    // The lists hold the stamps with 6 decimals; printed so again they must be the listed ones.
    let listed = |v: &[(f64, f64)]| v.iter().map(|&(a, b)| format!("{a:.6} {b:.6}")).collect::<Vec<_>>();
    assert_eq!(listed(&stamps), listed(&want));
    assert_eq!(ds.frames().iter().map(|f| f.index).collect::<Vec<_>>(), vec![0, 1, 2, 3, 4]);

    // Ground truth interpolated to the colour stamps: x = t - T0 at 1 m/s.
    for f in ds.frames() {
        let p = f.t_world_cam.expect("every frame lies inside the 100 Hz ground truth");
        assert!((p.translation.x - (f.stamp - T0)).abs() < 1e-6, "x {} at t - T0 = {}", p.translation.x, f.stamp - T0);
        assert!((p.translation.y - 0.5).abs() < 1e-12);
    }

    // Depth decoded at 5000 per metre: the frame at index 3 (colour 4) has depth image 4, 1.4 m.
    let f = ds.frame(3).unwrap();
    assert!((f.depth.get(10, 10) - 1.4).abs() < 1e-6, "{}", f.depth.get(10, 10));
    assert_eq!(f.rgb.get_pixel(0, 0).0, [40, 0, 0]);
}

#[test]
fn the_camera_comes_from_the_option_the_list_header_or_a_calibration_file() {
    let s = Scratch::new("choose");
    // A folder name without a camera; rgb.txt's `# file: '...freiburg2...bag'` still says fr2.
    let dir = write_tum(&s.0, "rgbd_dataset_freiburg2_desk", 640, 480);
    let renamed = s.0.join("my_copy");
    std::fs::rename(&dir, &renamed).unwrap();
    let ds = open(&renamed, TumOptions::default()).unwrap();
    assert_eq!(ds.calibration().camera.fx, 520.9);
    assert!(ds.notes()[0].contains("guessed from the bag name in rgb.txt"), "{:?}", ds.notes());
    assert_eq!(ds.robot_id(), "my_copy");
    // The option wins over the guess.
    let ds = open(&renamed, camera(TumCamera::Freiburg3)).unwrap();
    assert_eq!(ds.calibration().camera.fx, 535.4);
    assert!(!ds.notes()[0].contains("distortion"), "fr3 is undistorted");
    let ds = open(&renamed, camera(TumCamera::RosDefault)).unwrap();
    let c = ds.calibration().camera;
    assert_eq!((c.fx, c.fy, c.cx, c.cy), (525.0, 525.0, 319.5, 239.5));

    // Nothing names the camera: a clear error saying what to give.
    for list in ["rgb.txt", "depth.txt"] {
        let p = renamed.join(list);
        let text = std::fs::read_to_string(&p).unwrap().replace("freiburg2", "unknown");
        std::fs::write(&p, text).unwrap();
    }
    let e = open(&renamed, TumOptions::default()).unwrap_err();
    assert!(e.contains("which camera") && e.contains("--camera fr1|fr2|fr3|ros") && e.contains("--calibration"), "{e}");

    // A calibration file, here for a 64x48 camera with its own intrinsics and depth range.
    let small = write_tum(&s.0, "own_camera", 64, 48);
    let cal = Calibration {
        robot: RobotConfig {
            id: "bot7".into(),
            kind: "spark".into(),
            footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
            t_base_cam: PoseConfig::identity(),
        },
        camera: CameraIntrinsics { width: 64, height: 48, fx: 50.0, fy: 51.0, cx: 31.5, cy: 23.5 },
        depth: DepthConfig { scale: 5000.0, min: 0.3, max: 6.0 },
        microphones: None,
        t_cam_mic: None,
    };
    let cal_path = s.0.join("bot7.toml");
    std::fs::write(&cal_path, toml::to_string(&cal).unwrap()).unwrap();
    let with_file = TumOptions { calibration: Some(cal_path.clone()), camera: None };
    let ds = open(&small, with_file.clone()).unwrap();
    assert_eq!(ds.calibration(), &cal);
    assert!(ds.frame(0).is_ok());
    assert!(ds.notes()[0].contains("bot7.toml"), "{:?}", ds.notes());
    // The published intrinsics are for 640x480 only.
    let e = open(&small, camera(TumCamera::Freiburg1)).unwrap_err();
    assert!(e.contains("64x48") && e.contains("640x480") && e.contains("--calibration"), "{e}");
    // Both at once is ambiguous.
    let both = TumOptions { calibration: Some(cal_path), camera: Some(TumCamera::Freiburg1) };
    assert!(open(&small, both).unwrap_err().contains("not both"));

    // The options are refused for layouts that carry their own calibration.
    let native = s.0.join("native");
    let mut w = DatasetWriter::create(&native, &cal).unwrap();
    w.write_frame(1.0, &RgbImage::new(64, 48), &DepthImage::new(64, 48), None::<&Isometry3<f64>>).unwrap();
    w.finish().unwrap();
    let e = open(&native, with_file).unwrap_err();
    assert!(e.contains("TUM RGB-D folders only") && e.contains("AcousticFusion"), "{e}");
    assert!(open(&native, TumOptions::default()).is_ok());
}

#[test]
fn broken_folders_name_the_file_and_line() {
    let s = Scratch::new("broken");
    let dir = write_tum(&s.0, "rgbd_dataset_freiburg3_walking", 640, 480);
    assert!(open(&dir, TumOptions::default()).is_ok());
    let rgb_txt = dir.join("rgb.txt");
    let depth_txt = dir.join("depth.txt");
    let original_rgb = std::fs::read_to_string(&rgb_txt).unwrap();
    let original_depth = std::fs::read_to_string(&depth_txt).unwrap();
    let restore = || {
        std::fs::write(&rgb_txt, &original_rgb).unwrap();
        std::fs::write(&depth_txt, &original_depth).unwrap();
    };
    let r1 = format!("{:.6}", rgb_stamps()[1]);
    // Three header lines, so frame 1 is on line 5.
    for (file, with, want) in [
        (&rgb_txt, format!("{r1} rgb/{r1}.png extra"), "rgb.txt:5: expected `timestamp path`, found 3 fields"),
        (&rgb_txt, format!("12x.5 rgb/{r1}.png"), "rgb.txt:5: bad timestamp \"12x.5\""),
        (&rgb_txt, r1.clone(), "rgb.txt:5: expected `timestamp path`, found 1 fields"),
        (&depth_txt, "1.0 depth/x.png".to_string(), "depth.txt:5: timestamp 1 is not after"),
    ] {
        replace_line(file, 5, &with);
        let e = open(&dir, TumOptions::default()).unwrap_err();
        assert!(e.contains(want), "{with:?}: {e}");
        restore();
    }
    // A listed image that is missing.
    let d2 = dir.join(format!("depth/{:.6}.png", depth_stamps()[2]));
    let aside = s.0.join("aside.png");
    std::fs::rename(&d2, &aside).unwrap();
    let e = open(&dir, TumOptions::default()).unwrap_err();
    assert!(e.contains(&d2.display().to_string()) && e.contains("missing") && e.contains("depth.txt line 6"), "{e}");
    std::fs::rename(&aside, &d2).unwrap();
    // No colour image has a depth image within 0.02 s.
    let shifted: String = depth_stamps().iter().map(|t| format!("{:.6} depth/{t:.6}.png\n", t + 1.0)).collect();
    std::fs::write(&depth_txt, shifted).unwrap();
    let e = open(&dir, TumOptions::default()).unwrap_err();
    assert!(e.contains("depth.txt") && e.contains("no depth image within 0.02 s"), "{e}");
    restore();
    // rgb.txt alone is no TUM folder (nor ours): the error says what is missing.
    std::fs::remove_file(&depth_txt).unwrap();
    let e = open(&dir, TumOptions::default()).unwrap_err();
    assert!(e.contains("no depth.txt") && e.contains("no calibration.toml"), "{e}");
}

#[test]
fn ground_truth_is_optional_and_gaps_are_reported() {
    let s = Scratch::new("gt");
    let dir = write_tum(&s.0, "rgbd_dataset_freiburg1_desk", 640, 480);
    // Poses only up to T0 + 0.05: later frames fall in no interval of the ground truth.
    let gt: String = (0..10).map(|k| format!("{:.4} 0 0 0 0 0 0 1\n", T0 - 0.05 + k as f64 * 0.01)).collect();
    std::fs::write(dir.join("groundtruth.txt"), gt).unwrap();
    let ds = open(&dir, TumOptions::default()).unwrap();
    let posed: Vec<bool> = ds.frames().iter().map(|f| f.t_world_cam.is_some()).collect();
    assert_eq!(posed, vec![true, true, false, false, false]);
    assert!(
        ds.notes().iter().any(|n| n.contains("3 of 5 frames") && n.contains("no ground truth")),
        "{:?}",
        ds.notes()
    );
    std::fs::remove_file(dir.join("groundtruth.txt")).unwrap();
    let ds = open(&dir, TumOptions::default()).unwrap();
    assert!(!ds.has_ground_truth() && ds.len() == 5);
}
