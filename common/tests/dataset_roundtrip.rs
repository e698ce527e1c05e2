//! Dataset writer -> reader round trips, fleets, and the errors every kind of broken dataset must give.

use std::path::{Path, PathBuf};

use af_common::config::{
    Calibration, CameraIntrinsics, DepthConfig, FleetConfig, FleetRobot, Footprint, MicArrayConfig, PoseConfig,
    RobotConfig,
};
use af_common::dataset::{
    Dataset, DatasetError, DatasetWriter, DepthImage, Fleet, FrameRange, Layout, OpenOptions, SourceRow,
    write_fleet_config,
};
use image::{GrayImage, Luma, Rgb, RgbImage};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

const W: u32 = 32;
const H: u32 = 24;
const N: usize = 6;
/// Large, like TUM's Unix-time stamps, so that stamp formatting precision matters.
const T0: f64 = 1_305_031_102.175304;
const SAMPLE_RATE: u32 = 16_000;

/// A fresh, empty scratch folder, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Self {
        let p = std::env::temp_dir().join(format!("af-dataset-{name}-{}", std::process::id()));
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

fn calibration(id: &str) -> Calibration {
    Calibration {
        robot: RobotConfig {
            id: id.into(),
            kind: "spark".into(),
            footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
            t_base_cam: PoseConfig { translation: [0.1, 0.0, 0.5], rotation: [0.5, -0.5, 0.5, -0.5] },
        },
        camera: CameraIntrinsics { width: W, height: H, fx: 30.0, fy: 30.0, cx: 15.5, cy: 11.5 },
        depth: DepthConfig { scale: 5000.0, min: 0.3, max: 8.0 },
        microphones: Some(MicArrayConfig {
            sample_rate: SAMPLE_RATE,
            positions: vec![[0.0, 0.0, 0.0], [0.04, 0.0, 0.0], [0.0, 0.04, 0.0]],
            channels: vec![0, 2, 1],
        }),
        t_cam_mic: Some(PoseConfig { translation: [0.0, -0.025, -0.07], rotation: [0.5, -0.5, 0.5, 0.5] }),
    }
}

fn stamp(i: usize) -> f64 {
    T0 + i as f64 / 30.0
}

fn rgb(i: usize) -> RgbImage {
    RgbImage::from_fn(W, H, |x, y| Rgb([(x * 8) as u8, (y * 10) as u8, (i * 40) as u8]))
}

/// A tilted plane 1-3 m away with a hole of invalid pixels that moves with the frame.
fn depth(i: usize) -> DepthImage {
    let mut d = DepthImage::new(W, H);
    for y in 0..H {
        for x in 0..W {
            if !(x == i as u32 && y < 4) {
                d.set(x, y, 1.0 + 0.05 * x as f32 + 0.01 * y as f32 + 0.1 * i as f32);
            }
        }
    }
    d
}

fn pose(i: usize) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.1 * i as f64, -0.02 * i as f64, 1.5),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.01, 0.05 * i as f64, -0.02)),
    )
}

fn mask(i: usize) -> GrayImage {
    GrayImage::from_fn(W, H, |x, _| Luma([if x >= 2 * i as u32 && x < 2 * i as u32 + 6 { 255 } else { 0 }]))
}

fn source_rows(i: usize) -> Vec<SourceRow> {
    let mut rows = vec![SourceRow {
        time: stamp(i),
        source: "speaker".into(),
        azimuth_deg: 30.0 - 10.0 * i as f64,
        distance_m: 2.5,
        in_view: i < 4,
    }];
    if i.is_multiple_of(2) {
        rows.push(SourceRow {
            time: stamp(i),
            source: "fan".into(),
            azimuth_deg: 180.0,
            distance_m: 4.0,
            in_view: false,
        });
    }
    rows
}

fn audio_samples() -> Vec<f32> {
    // 0.25 s of three phase-shifted tones, interleaved.
    let frames = SAMPLE_RATE as usize / 4;
    (0..frames * 3)
        .map(|k| {
            let (f, c) = (k / 3, k % 3);
            0.5 * (2.0 * std::f32::consts::PI * 440.0 * f as f32 / SAMPLE_RATE as f32 + c as f32).sin()
        })
        .collect()
}

/// Writes the full dataset (every optional part) for robot `id` into `dir`.
fn write_dataset(dir: &Path, id: &str) {
    let mut w = DatasetWriter::create(dir, &calibration(id)).unwrap();
    for i in 0..N {
        assert_eq!(w.write_frame(stamp(i), &rgb(i), &depth(i), Some(&pose(i))).unwrap(), i);
        w.write_mask(stamp(i), &mask(i)).unwrap();
        w.write_sources(&source_rows(i)).unwrap();
    }
    w.write_audio(T0 - 0.1, &audio_samples()).unwrap();
    assert_eq!(w.finish().unwrap(), dir);
}

#[test]
fn written_dataset_reads_back() {
    let s = Scratch::new("roundtrip");
    write_dataset(&s.0, "spark1");
    let ds = Dataset::open(&s.0).unwrap();
    assert_eq!(ds.layout(), Layout::AcousticFusion);
    assert_eq!(ds.calibration(), &calibration("spark1"));
    assert_eq!((ds.len(), ds.sequence_len(), ds.robot_id()), (N, N, "spark1"));
    assert!(ds.has_ground_truth());
    for i in 0..N {
        let f = ds.frame(i).unwrap();
        assert_eq!((f.index, f.stamp, f.depth_stamp), (i, stamp(i), stamp(i)), "stamps are exact");
        assert_eq!(f.rgb, rgb(i));
        let expected = depth(i);
        for (k, (&got, &want)) in f.depth.data.iter().zip(&expected.data).enumerate() {
            if want == 0.0 {
                assert_eq!(got, 0.0, "invalid pixel {k} stays invalid");
            } else {
                // Quantisation to 1/5000 m.
                assert!((got - want).abs() <= 0.5 / 5000.0 + 1e-6, "pixel {k}: {got} vs {want}");
            }
        }
        assert_eq!(f.depth.valid_count(), expected.valid_count());
        let t = f.t_world_cam.unwrap();
        assert!((t.translation.vector - pose(i).translation.vector).norm() < 1e-12);
        assert!(t.rotation.angle_to(&pose(i).rotation) < 1e-12);
        assert_eq!(ds.mask(i).unwrap().unwrap(), mask(i));
        assert_eq!(ds.sources_at(stamp(i) + 0.001, 0.01), &source_rows(i)[..]);
    }
    assert_eq!(ds.ground_truth().len(), N);
    assert_eq!(ds.sources().unwrap().len(), (0..N).map(|i| source_rows(i).len()).sum::<usize>());
    assert!(ds.sources_at(stamp(0) - 0.5, 0.02).is_empty());
    let a = ds.audio().unwrap();
    assert_eq!((a.channels, a.sample_rate, a.bits_per_sample, a.float), (3, SAMPLE_RATE, 16, false));
    assert_eq!(a.frames as usize, SAMPLE_RATE as usize / 4);
    assert_eq!(a.start, T0 - 0.1);
    assert!((a.end() - (T0 + 0.15)).abs() < 1e-6);
    assert!(a.path.ends_with("audio.wav"));
    assert!(matches!(ds.frame(N), Err(DatasetError::FrameIndex { index: N, len: N })));
}

#[test]
fn frame_ranges_and_robot_ids_make_pseudo_robots() {
    let s = Scratch::new("range");
    write_dataset(&s.0, "spark1");
    let first =
        OpenOptions { frames: Some("0-2".parse().unwrap()), robot_id: Some("half_a".into()), ..Default::default() };
    let second =
        OpenOptions { frames: Some("3-".parse().unwrap()), robot_id: Some("half_b".into()), ..Default::default() };
    let a = Dataset::open_with(&s.0, &first).unwrap();
    let b = Dataset::open_with(&s.0, &second).unwrap();
    assert_eq!((a.len(), b.len(), a.sequence_len()), (3, 3, N));
    assert_eq!((a.robot_id(), b.robot_id()), ("half_a", "half_b"));
    let f = b.frame(0).unwrap();
    assert_eq!((f.index, f.stamp), (3, stamp(3)));
    assert_eq!(f.rgb, rgb(3));
    assert_eq!(b.ground_truth().stamps(), &[stamp(3), stamp(4), stamp(5)]);
    let too_long = OpenOptions { frames: Some(FrameRange::new(2..N + 1)), ..Default::default() };
    let e = Dataset::open_with(&s.0, &too_long).unwrap_err().to_string();
    assert!(e.contains("ends at 7") && e.contains("6 frames"), "{e}");
    let bad_id = OpenOptions { robot_id: Some("a b".into()), ..Default::default() };
    assert!(Dataset::open_with(&s.0, &bad_id).is_err());
}

#[test]
fn colour_and_depth_are_associated_by_nearest_stamp() {
    // Depth lags colour by 5 ms, one depth frame is missing, and one colour frame has no depth within 0.02 s.
    let s = Scratch::new("assoc");
    write_dataset(&s.0, "spark1");
    let depth_list = s.0.join("depth.txt");
    let text = std::fs::read_to_string(&depth_list).unwrap();
    let shifted: Vec<String> = text
        .lines()
        .filter(|l| !l.ends_with("000002.png"))
        .map(|l| match l.split_once(' ') {
            Some((t, p)) if !l.starts_with('#') => {
                format!("{} {p}", t.parse::<f64>().unwrap() + 0.005)
            }
            _ => l.to_string(),
        })
        .collect();
    std::fs::write(&depth_list, shifted.join("\n")).unwrap();
    let ds = Dataset::open(&s.0).unwrap();
    let idx: Vec<f64> = ds.frames().iter().map(|f| f.stamp).collect();
    assert_eq!(idx, [0, 1, 3, 4, 5].map(stamp));
    for f in ds.frames() {
        assert!((f.depth_stamp - f.stamp - 0.005).abs() < 1e-6);
    }
    assert_eq!(ds.frames()[2].index, 2, "indices count associated frames");
    // With a tighter tolerance nothing associates, which is an error rather than an empty dataset.
    let tight = OpenOptions { max_dt: 0.001, ..Default::default() };
    let e = Dataset::open_with(&s.0, &tight).unwrap_err().to_string();
    assert!(e.contains("depth.txt") && e.contains("no depth image within"), "{e}");
}

#[test]
fn fleets_open_every_robot_and_check_identities() {
    let s = Scratch::new("fleet");
    write_dataset(&s.0.join("r1"), "spark1");
    write_dataset(&s.0.join("r2"), "spark2");
    let robot = |id: &str, folder: &str| FleetRobot {
        id: id.into(),
        kind: "spark".into(),
        footprint: Footprint { size: [0.5, 0.4, 0.6], center: None },
        folder: Some(folder.into()),
        start: Some(PoseConfig::identity()),
    };
    let mut cfg = FleetConfig {
        name: "lab".into(),
        known_starts: true,
        robots: vec![robot("spark1", "r1"), robot("spark2", "r2")],
    };
    let file = write_fleet_config(&s.0, &cfg).unwrap();
    for path in [&s.0, &file] {
        let fleet = Fleet::open(path).unwrap();
        assert_eq!(fleet.config, cfg);
        assert_eq!(fleet.robots.len(), 2);
        assert_eq!(fleet.robots[1].dataset.robot_id(), "spark2");
        assert_eq!(fleet.robots[1].dataset.len(), N);
    }
    // A folder swap is caught: r2's calibration says spark2.
    cfg.robots[0].folder = Some("r2".into());
    cfg.robots[1].folder = Some("r1".into());
    write_fleet_config(&s.0, &cfg).unwrap();
    let e = Fleet::open(&s.0).unwrap_err().to_string();
    assert!(
        e.contains("r2") && e.contains("calibration.toml") && e.contains("\"spark2\"") && e.contains("robot[0]"),
        "{e}"
    );
    cfg.robots[0].folder = None;
    write_fleet_config(&s.0, &cfg).unwrap();
    let e = Fleet::open(&s.0).unwrap_err().to_string();
    assert!(e.contains("fleet.toml") && e.contains("no folder"), "{e}");
}

fn open_err(dir: &Path) -> String {
    Dataset::open(dir).unwrap_err().to_string()
}

fn frame_err(dir: &Path, i: usize) -> String {
    Dataset::open(dir).unwrap().frame(i).unwrap_err().to_string()
}

fn replace_in(path: &Path, from: &str, to: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains(from), "{from:?} not in {}", path.display());
    std::fs::write(path, text.replacen(from, to, 1)).unwrap();
}

#[test]
fn missing_frame_names_the_file_and_list_line() {
    let s = Scratch::new("missing");
    write_dataset(&s.0, "spark1");
    std::fs::remove_file(s.0.join("rgb/000002.png")).unwrap();
    let e = open_err(&s.0);
    // Two comment lines, then frame 2 on line 5.
    assert!(e.contains("rgb/000002.png") && e.contains("missing") && e.contains("rgb.txt line 5"), "{e}");
}

#[test]
fn corrupt_and_truncated_pngs_are_named() {
    let s = Scratch::new("corrupt");
    write_dataset(&s.0, "spark1");
    std::fs::write(s.0.join("depth/000001.png"), b"this is not a PNG").unwrap();
    let e = frame_err(&s.0, 1);
    assert!(e.contains("depth/000001.png") && e.contains("cannot decode"), "{e}");
    let png = std::fs::read(s.0.join("rgb/000003.png")).unwrap();
    std::fs::write(s.0.join("rgb/000003.png"), &png[..png.len() / 2]).unwrap();
    let e = frame_err(&s.0, 3);
    assert!(e.contains("rgb/000003.png") && e.contains("cannot decode"), "{e}");
    // Other frames are unaffected.
    assert!(Dataset::open(&s.0).unwrap().frame(2).is_ok());
}

#[test]
fn eight_bit_depth_is_rejected() {
    let s = Scratch::new("depth8");
    write_dataset(&s.0, "spark1");
    GrayImage::from_pixel(W, H, Luma([100])).save(s.0.join("depth/000004.png")).unwrap();
    let e = frame_err(&s.0, 4);
    assert!(e.contains("depth/000004.png") && e.contains("8-bit") && e.contains("16-bit"), "{e}");
    // A colour PNG in place of depth is also refused.
    rgb(0).save(s.0.join("depth/000004.png")).unwrap();
    assert!(frame_err(&s.0, 4).contains("must be 16-bit grey"));
    // And a 16-bit image in place of colour.
    image::ImageBuffer::<Luma<u16>, Vec<u16>>::new(W, H).save(s.0.join("rgb/000005.png")).unwrap();
    assert!(frame_err(&s.0, 5).contains("8-bit RGB"));
}

#[test]
fn image_size_must_match_the_calibration() {
    let s = Scratch::new("size");
    write_dataset(&s.0, "spark1");
    RgbImage::new(16, 12).save(s.0.join("rgb/000003.png")).unwrap();
    let e = frame_err(&s.0, 3);
    assert!(e.contains("rgb/000003.png") && e.contains("16x12") && e.contains("32x24"), "{e}");
    replace_in(&s.0.join("calibration.toml"), "width = 32", "width = 64");
    let e = frame_err(&s.0, 0);
    assert!(e.contains("rgb/000000.png") && e.contains("64x24"), "{e}");
}

#[test]
fn bad_list_lines_are_line_numbered() {
    let s = Scratch::new("badline");
    write_dataset(&s.0, "spark1");
    let rgb_list = s.0.join("rgb.txt");
    let original = std::fs::read_to_string(&rgb_list).unwrap();
    let cases = [
        // (edit of line 4 = frame 1, expected message part)
        ("abc rgb/000001.png", "bad timestamp"),
        ("inf rgb/000001.png", "non-finite"),
        ("1305031000 rgb/000001.png", "not after"),
        ("rgb/000001.png", "found 1 fields"),
        (&format!("{} rgb/000001.png trailing", stamp(1)), "found 3 fields"),
        (&format!("{} /etc/passwd", stamp(1)), "relative"),
    ];
    for (line, want) in cases {
        let mut lines: Vec<&str> = original.lines().collect();
        lines[3] = line;
        std::fs::write(&rgb_list, lines.join("\n")).unwrap();
        let e = open_err(&s.0);
        assert!(e.contains("rgb.txt:4:") && e.contains(want), "{line:?}: {e}");
    }
}

#[test]
fn broken_optional_parts_are_reported() {
    let s = Scratch::new("optional");
    write_dataset(&s.0, "spark1");
    // Ground truth: the TUM reader's line-numbered error.
    let gt = s.0.join("groundtruth.txt");
    let gt_text = std::fs::read_to_string(&gt).unwrap();
    let mut lines: Vec<&str> = gt_text.lines().collect();
    lines[2] = "1 2 3";
    std::fs::write(&gt, lines.join("\n")).unwrap();
    let e = open_err(&s.0);
    assert!(e.contains("groundtruth.txt:3"), "{e}");
    std::fs::write(&gt, &gt_text).unwrap();
    // Audio start without a number, then missing.
    let start = s.0.join("audio.txt");
    std::fs::write(&start, "# nothing\n").unwrap();
    assert!(open_err(&s.0).contains("audio.txt:1"));
    std::fs::remove_file(&start).unwrap();
    let e = open_err(&s.0);
    assert!(e.contains("audio.txt") && e.contains("missing"), "{e}");
    std::fs::write(&start, "0.5\n").unwrap();
    // Audio channel count and rate must match the calibration's microphones.
    let spec = |channels, sample_rate| hound::WavSpec {
        channels,
        sample_rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let wav = s.0.join("audio.wav");
    hound::WavWriter::create(&wav, spec(2, SAMPLE_RATE)).unwrap().finalize().unwrap();
    let e = open_err(&s.0);
    assert!(e.contains("audio.wav") && e.contains("2 channels") && e.contains("3 microphones"), "{e}");
    hound::WavWriter::create(&wav, spec(3, 48_000)).unwrap().finalize().unwrap();
    assert!(open_err(&s.0).contains("sample rate 48000"));
    std::fs::write(&wav, b"RIFF junk").unwrap();
    assert!(open_err(&s.0).contains("cannot read WAV header"));
    std::fs::remove_file(&wav).unwrap();
    std::fs::remove_file(&start).unwrap();
    assert!(Dataset::open(&s.0).unwrap().audio().is_none(), "no audio means SSL off, not an error");
    // Sources: a bad azimuth names the line.
    replace_in(&s.0.join("sources.csv"), ",180,", ",-180,");
    let e = open_err(&s.0);
    assert!(e.contains("sources.csv:3:") && e.contains("(-180, 180]"), "{e}");
    std::fs::remove_file(s.0.join("sources.csv")).unwrap();
    // Masks must be binary.
    GrayImage::from_pixel(W, H, Luma([128])).save(s.0.join("masks/000001.png")).unwrap();
    let ds = Dataset::open(&s.0).unwrap();
    let e = ds.mask(1).unwrap_err().to_string();
    assert!(e.contains("masks/000001.png") && e.contains("128"), "{e}");
    assert!(ds.mask(0).unwrap().is_some());
    // Calibration: unknown keys are named.
    replace_in(&s.0.join("calibration.toml"), "fx =", "focal =");
    let e = open_err(&s.0);
    assert!(e.contains("calibration.toml") && e.contains("focal"), "{e}");
}

#[test]
fn folders_that_are_no_dataset_are_explained() {
    let s = Scratch::new("nodata");
    let e = open_err(&s.0);
    assert!(
        e.contains("not a dataset") && e.contains("calibration.toml") && e.contains("camera-intrinsics.txt"),
        "{e}"
    );
    std::fs::write(s.0.join("rgb.txt"), "").unwrap();
    assert!(open_err(&s.0).contains("no calibration.toml"));
    assert!(open_err(&s.0.join("absent")).contains("not a directory"));
}

#[test]
fn writer_refuses_bad_input() {
    let s = Scratch::new("writer");
    let mut w = DatasetWriter::create(&s.0, &calibration("spark1")).unwrap();
    w.write_frame(1.0, &rgb(0), &depth(0), None).unwrap();
    let e = w.write_frame(1.0, &rgb(1), &depth(1), None).unwrap_err().to_string();
    assert!(e.contains("after"), "{e}");
    assert!(w.write_frame(f64::NAN, &rgb(1), &depth(1), None).is_err());
    let e = w.write_frame(2.0, &RgbImage::new(8, 8), &depth(1), None).unwrap_err().to_string();
    assert!(e.contains("8x8") && e.contains("32x24"), "{e}");
    assert!(w.write_mask(1.0, &GrayImage::from_pixel(W, H, Luma([7]))).is_err());
    let bad_row = SourceRow { time: 1.0, source: "a,b".into(), azimuth_deg: 0.0, distance_m: 1.0, in_view: true };
    assert!(w.write_sources(std::slice::from_ref(&bad_row)).is_err());
    assert!(w.write_sources(&[SourceRow { source: "a".into(), azimuth_deg: -180.0, ..bad_row.clone() }]).is_err());
    let e = w.write_audio(0.0, &[0.0, 1.5, 0.0]).unwrap_err().to_string();
    assert!(e.contains("outside [-1, 1]"), "{e}");
    assert!(w.write_audio(0.0, &[0.0, 0.5]).unwrap_err().to_string().contains("multiple of 3"));
    w.write_audio(0.0, &[0.0, 0.5, -0.5]).unwrap();
    assert!(w.write_audio(0.0, &[0.0, 0.5, -0.5]).is_err());
    w.finish().unwrap();
    // The folder now holds a dataset: a second writer must not mix into it.
    let e = DatasetWriter::create(&s.0, &calibration("spark1")).err().unwrap().to_string();
    assert!(e.contains("already exists"), "{e}");
    // Writing audio without microphones, and finishing without frames, are errors.
    let t = Scratch::new("writer-nomic");
    let mut cal = calibration("spark1");
    cal.microphones = None;
    cal.t_cam_mic = None;
    let mut w = DatasetWriter::create(&t.0, &cal).unwrap();
    assert!(w.write_audio(0.0, &[0.0]).unwrap_err().to_string().contains("no [microphones]"));
    assert!(w.finish().unwrap_err().to_string().contains("no frames"));
    // An invalid calibration is refused before anything is written.
    let u = Scratch::new("writer-badcal");
    let mut cal = calibration("spark1");
    cal.depth.scale = 0.0;
    let e = DatasetWriter::create(&u.0, &cal).err().unwrap().to_string();
    assert!(e.contains("depth.scale"), "{e}");
}

#[test]
fn audio_samples_survive_the_round_trip() {
    let s = Scratch::new("audio");
    write_dataset(&s.0, "spark1");
    let ds = Dataset::open(&s.0).unwrap();
    let mut r = hound::WavReader::open(&ds.audio().unwrap().path).unwrap();
    let got: Vec<i16> = r.samples::<i16>().map(Result::unwrap).collect();
    let want = audio_samples();
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(&want) {
        assert!((*g as f32 / i16::MAX as f32 - w).abs() <= 0.5 / i16::MAX as f32 + 1e-7);
    }
}
