//! Adapter for the TUM RGB-D benchmark layout (<https://cvg.cit.tum.de/data/datasets/rgbd-dataset>).
//!
//! A sequence folder (e.g. `rgbd_dataset_freiburg1_xyz/`) holds `rgb.txt` and `depth.txt` (`#` comments, then
//! `timestamp path` per line), the images they list (`rgb/*.png`, 8-bit colour; `depth/*.png`, 16-bit, 5000
//! per metre, 0 = no measurement, already registered to the colour camera) and optionally `groundtruth.txt`
//! (TUM trajectory of the colour camera's optical centre in the motion-capture frame, i.e. `T_world_cam`, at
//! ~100 Hz). There is no calibration file. The intrinsics come from, in this order:
//! 1. [`TumOptions::calibration`]: a file in our `calibration.toml` format (intrinsics, depth scale, robot);
//! 2. [`TumOptions::camera`]: the published values of the Freiburg 1, 2 or 3 Kinect, or ROS's default ones
//!    ([`TumCamera`]);
//! 3. a guess from the folder name (`...freiburg1...`), else from the `# file: 'rgbd_dataset_freiburg1_xyz.bag'`
//!    comment TUM puts in `rgb.txt`; the guess is reported in [`super::Dataset::notes`].
//!
//! Colour and depth are associated as TUM's `associate.py` does ([`associate`]), and the ground truth is
//! interpolated to the colour stamps (see `pose_at` in the parent module).

use std::path::{Path, PathBuf};
use std::str::FromStr;

use super::text::{ListEntry, read_list};
use super::{
    DEPTH_LIST, DatasetError, FrameInfo, GROUND_TRUTH_FILE, RGB_LIST, image_io, paired_frames, read_ground_truth,
    seven_scenes,
};
use crate::config::{self, Calibration};

/// Raw depth units per metre of the TUM RGB-D depth PNGs.
pub const DEPTH_FACTOR: f64 = 5000.0;

/// Image size the published intrinsics are for.
pub const IMAGE_SIZE: (u32, u32) = (640, 480);

/// How to find the intrinsics of a TUM RGB-D folder (the `--calibration` and `--camera` options).
#[derive(Debug, Clone, Default, PartialEq, clap::Args)]
pub struct TumOptions {
    /// TUM RGB-D folders only: calibration file in the calibration.toml format (intrinsics, depth scale,
    /// robot), e.g. for your own camera. Overrides --camera and the guess from the folder name.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// TUM RGB-D folders only: published intrinsics by name: fr1, fr2, fr3 (Freiburg 1/2/3 Kinect) or ros
    /// (ROS default 525/525/319.5/239.5). Default: guessed from a folder name like
    /// rgbd_dataset_freiburg1_xyz (or the bag name in rgb.txt).
    #[arg(long)]
    pub camera: Option<TumCamera>,
}

impl TumOptions {
    pub fn is_empty(&self) -> bool {
        self.calibration.is_none() && self.camera.is_none()
    }
}

/// The cameras of the TUM RGB-D benchmark, with the colour intrinsics published on its "File Formats" page.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TumCamera {
    Freiburg1,
    Freiburg2,
    Freiburg3,
    /// ROS's default Kinect intrinsics, which TUM recommends for fr1/fr2 when not undistorting (undistorting
    /// the pre-registered depth images is not trivial).
    RosDefault,
}

impl TumCamera {
    pub const ALL: [TumCamera; 4] = [Self::Freiburg1, Self::Freiburg2, Self::Freiburg3, Self::RosDefault];

    /// The name `--camera` takes.
    pub fn name(self) -> &'static str {
        match self {
            Self::Freiburg1 => "fr1",
            Self::Freiburg2 => "fr2",
            Self::Freiburg3 => "fr3",
            Self::RosDefault => "ros",
        }
    }

    /// `(fx, fy, cx, cy)` in pixels for 640x480 images.
    pub fn intrinsics(self) -> (f64, f64, f64, f64) {
        match self {
            Self::Freiburg1 => (517.3, 516.5, 318.6, 255.3),
            Self::Freiburg2 => (520.9, 521.0, 325.1, 249.7),
            Self::Freiburg3 => (535.4, 539.2, 320.1, 247.6),
            Self::RosDefault => (525.0, 525.0, 319.5, 239.5),
        }
    }

    /// Published radial-tangential distortion `d0..d4` of the colour camera. The odometry assumes a pinhole
    /// camera, so it is not applied; fr3's images are already undistorted (all zero).
    pub fn distortion(self) -> [f64; 5] {
        match self {
            Self::Freiburg1 => [0.2624, -0.9531, -0.0054, 0.0026, 1.1633],
            Self::Freiburg2 => [0.2312, -0.7849, -0.0033, -0.0001, 0.9172],
            Self::Freiburg3 | Self::RosDefault => [0.0; 5],
        }
    }

    /// The camera a name like `rgbd_dataset_freiburg2_desk` implies (`freiburgN`, any case).
    pub fn guess(name: &str) -> Option<Self> {
        let lower = name.to_ascii_lowercase();
        let mut found = None;
        for (at, _) in lower.match_indices("freiburg") {
            let cam = match lower.as_bytes().get(at + "freiburg".len()) {
                Some(b'1') => Self::Freiburg1,
                Some(b'2') => Self::Freiburg2,
                Some(b'3') => Self::Freiburg3,
                _ => continue,
            };
            // Two different cameras named in one string: no guess rather than a coin toss.
            if found.is_some_and(|f| f != cam) {
                return None;
            }
            found = Some(cam);
        }
        found
    }
}

impl std::fmt::Display for TumCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TumCamera {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "fr1" | "freiburg1" => Ok(Self::Freiburg1),
            "fr2" | "freiburg2" => Ok(Self::Freiburg2),
            "fr3" | "freiburg3" => Ok(Self::Freiburg3),
            "ros" | "default" => Ok(Self::RosDefault),
            _ => Err(format!("unknown TUM camera {s:?} (expected fr1, fr2, fr3 or ros)")),
        }
    }
}

/// Whether `dir` looks like a TUM RGB-D sequence: both image lists (the caller has ruled out our own layout,
/// which has the same lists plus `calibration.toml`).
pub(crate) fn detect(dir: &Path) -> bool {
    dir.join(RGB_LIST).is_file() && dir.join(DEPTH_LIST).is_file()
}

/// TUM's `associate.py` (`associate(first_list, second_list, offset, max_difference)`): every pair with
/// `|a - (b + offset)| < max_difference` is a candidate; candidates are taken greedily by increasing
/// difference (ties by `a`, then `b`, as Python sorts the tuples), each stamp used at most once; the matches
/// are returned sorted by `a`. Indices into `first` and `second`.
///
/// Unlike nearest-neighbour matching, a stamp whose nearest partner went to a closer stamp still gets its
/// second-nearest partner when that is within `max_difference`.
pub fn associate(first: &[f64], second: &[f64], offset: f64, max_difference: f64) -> Vec<(usize, usize)> {
    // The candidate search uses `second` sorted by value; associate.py compares all pairs, which is the same set.
    let mut order: Vec<usize> = (0..second.len()).collect();
    order.sort_by(|&x, &y| second[x].total_cmp(&second[y]).then(x.cmp(&y)));
    let shifted: Vec<f64> = order.iter().map(|&j| second[j] + offset).collect();
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    for (i, &a) in first.iter().enumerate() {
        let lo = shifted.partition_point(|&b| b <= a - max_difference);
        for (k, &b) in shifted.iter().enumerate().skip(lo) {
            let d = (a - b).abs();
            if b >= a + max_difference {
                break;
            }
            if d < max_difference {
                candidates.push((d, i, order[k]));
            }
        }
    }
    candidates.sort_by(|x, y| {
        x.0.total_cmp(&y.0).then(first[x.1].total_cmp(&first[y.1])).then(second[x.2].total_cmp(&second[y.2]))
    });
    let (mut used_a, mut used_b) = (vec![false; first.len()], vec![false; second.len()]);
    let mut matches = Vec::new();
    for (_, i, j) in candidates {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            matches.push((i, j));
        }
    }
    matches.sort_by(|x, y| first[x.0].total_cmp(&first[y.0]).then(second[x.1].total_cmp(&second[y.1])));
    matches
}

pub(crate) struct Opened {
    pub calibration: Calibration,
    pub frames: Vec<FrameInfo>,
    pub notes: Vec<String>,
}

/// The folder's name, for guesses and the robot id.
fn folder_name(dir: &Path) -> String {
    dir.canonicalize().ok().and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned())).unwrap_or_default()
}

/// The camera named by the `# file: '....bag'` comment TUM writes at the top of `rgb.txt`.
fn guess_from_list(text: &str) -> Option<TumCamera> {
    text.lines()
        .take_while(|l| l.trim_start().starts_with('#') || l.trim().is_empty())
        .filter_map(|l| l.trim_start().trim_start_matches('#').trim_start().strip_prefix("file:"))
        .find_map(TumCamera::guess)
}

/// The calibration of the folder and how it was chosen (a note for the user).
fn calibration(dir: &Path, options: &TumOptions, first_rgb: &Path) -> Result<(Calibration, String), DatasetError> {
    let layout_err = |reason: String| DatasetError::Layout { dir: dir.to_path_buf(), reason };
    if let Some(path) = &options.calibration {
        if options.camera.is_some() {
            return Err(layout_err("give either --calibration or --camera, not both".into()));
        }
        let cal: Calibration = config::load(path)?;
        let mut note = format!("TUM RGB-D folder: calibration from {}", path.display());
        if cal.depth.scale != DEPTH_FACTOR {
            note.push_str(&format!(
                " (its depth.scale = {} is used; TUM RGB-D depth images hold {DEPTH_FACTOR} per metre)",
                cal.depth.scale
            ));
        }
        return Ok((cal, note));
    }
    let name = folder_name(dir);
    let (camera, how) = match options.camera {
        Some(c) => (c, "as asked".to_string()),
        None => {
            let from_list = || guess_from_list(&std::fs::read_to_string(dir.join(RGB_LIST)).unwrap_or_default());
            match (TumCamera::guess(&name), from_list()) {
                (Some(c), _) => (c, format!("guessed from the folder name {name:?}")),
                (None, Some(c)) => (c, format!("guessed from the bag name in {RGB_LIST}")),
                (None, None) => {
                    return Err(layout_err(format!(
                        "TUM RGB-D folder, but which camera? Neither the folder name nor {RGB_LIST} names \
                         freiburg1/2/3: give --camera fr1|fr2|fr3|ros or --calibration FILE (calibration.toml \
                         format)"
                    )));
                }
            }
        }
    };
    let size = image_io::image_size(first_rgb)?;
    if size != IMAGE_SIZE {
        return Err(DatasetError::Image {
            path: first_rgb.to_path_buf(),
            reason: format!(
                "image is {}x{}, but the published TUM intrinsics ({camera}) are for {}x{}: give --calibration FILE",
                size.0, size.1, IMAGE_SIZE.0, IMAGE_SIZE.1
            ),
        });
    }
    let k = camera.intrinsics();
    let mut note = format!(
        "TUM RGB-D folder: camera {camera} {how} (fx {} fy {} cx {} cy {}, depth {DEPTH_FACTOR} per metre); \
         --camera or --calibration choose another",
        k.0, k.1, k.2, k.3
    );
    if camera.distortion().iter().any(|&d| d != 0.0) {
        note.push_str(&format!("; its lens distortion {:?} is not corrected", camera.distortion()));
    }
    let stem = name.strip_prefix("rgbd_dataset_").unwrap_or(&name);
    let id = seven_scenes::folder_id(stem).unwrap_or_else(|| "tum".to_string());
    Ok((seven_scenes::handheld_kinect(id, size, k, DEPTH_FACTOR), note))
}

pub(crate) fn open(dir: &Path, max_dt: f64, options: &TumOptions) -> Result<Opened, DatasetError> {
    let rgb = read_list(dir, RGB_LIST)?;
    let depth = read_list(dir, DEPTH_LIST)?;
    let Some(first) = rgb.first() else {
        return Err(DatasetError::Invalid { path: dir.join(RGB_LIST), reason: "lists no images".into() });
    };
    let (calibration, note) = calibration(dir, options, &dir.join(&first.rel))?;
    let stamps = |l: &[ListEntry]| l.iter().map(|e| e.stamp).collect::<Vec<_>>();
    let pairs = associate(&stamps(&rgb), &stamps(&depth), 0.0, max_dt);
    if pairs.is_empty() {
        return Err(DatasetError::Invalid {
            path: dir.join(DEPTH_LIST),
            reason: format!(
                "no depth image within {max_dt} s of any colour image in {RGB_LIST} (TUM association, as \
                 associate.py)"
            ),
        });
    }
    let mut notes = vec![note];
    if pairs.len() < rgb.len() {
        notes.push(format!(
            "TUM RGB-D folder: {} of {} colour images have no depth image within {max_dt} s and are skipped",
            rgb.len() - pairs.len(),
            rgb.len()
        ));
    }
    let gt = read_ground_truth(dir)?;
    let frames = paired_frames(dir, &rgb, &depth, &pairs, gt.as_ref(), max_dt);
    if let Some(g) = &gt {
        let posed = frames.iter().filter(|f| f.t_world_cam.is_some()).count();
        if posed < frames.len() {
            notes.push(format!(
                "TUM RGB-D folder: {} of {} frames fall in gaps of {} ({} poses) and have no ground truth",
                frames.len() - posed,
                frames.len(),
                GROUND_TRUTH_FILE,
                g.len()
            ));
        }
    }
    Ok(Opened { calibration, frames, notes })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn association_is_greedy_by_difference_and_one_to_one() {
        // associate.py on these lists: candidates (diff, a, b) within 0.02 are (0.005, 0.0, 0.005),
        // (0.015, 0.02, 0.005), (0.01, 0.02, 0.03), (0.015, 0.045, 0.03), (0.015, 0.045, 0.06); taken by increasing
        // difference: 0.0-0.005, 0.02-0.03, then 0.045-0.06 (0.03 is taken). Nearest-neighbour matching would have
        // left 0.045 unmatched (its nearest, 0.03 and 0.06 at equal distance, the first one taken by 0.02).
        let rgb = [0.0, 0.02, 0.045, 0.1];
        let depth = [0.005, 0.03, 0.06];
        assert_eq!(associate(&rgb, &depth, 0.0, 0.02), vec![(0, 0), (1, 1), (2, 2)]);
        // max_difference is exclusive, as `abs(a - (b + offset)) < max_difference`.
        assert!(associate(&[0.0], &[0.25], 0.0, 0.25).is_empty());
        assert_eq!(associate(&[0.0], &[0.2499], 0.0, 0.25), vec![(0, 0)]);
        // The offset is added to the second list's stamps.
        assert_eq!(associate(&[10.0, 11.0], &[0.0, 1.0], 10.0, 0.02), vec![(0, 0), (1, 1)]);
        assert!(associate(&[], &depth, 0.0, 0.02).is_empty());
        assert!(associate(&rgb, &[], 0.0, 0.02).is_empty());
    }

    #[test]
    fn association_matches_a_brute_force_associate_py() {
        // A literal transcription of associate.py (all pairs, sort, greedy) against the windowed search, on
        // jittered 30 Hz colour and depth stamps with dropped frames.
        fn reference(a: &[f64], b: &[f64], offset: f64, max: f64) -> Vec<(usize, usize)> {
            let mut pot: Vec<(f64, f64, f64, usize, usize)> = Vec::new();
            for (i, &x) in a.iter().enumerate() {
                for (j, &y) in b.iter().enumerate() {
                    if (x - (y + offset)).abs() < max {
                        pot.push(((x - (y + offset)).abs(), x, y, i, j));
                    }
                }
            }
            pot.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.total_cmp(&q.1)).then(p.2.total_cmp(&q.2)));
            let (mut ua, mut ub) = (vec![false; a.len()], vec![false; b.len()]);
            let mut m = Vec::new();
            for (_, _, _, i, j) in pot {
                if !ua[i] && !ub[j] {
                    ua[i] = true;
                    ub[j] = true;
                    m.push((i, j));
                }
            }
            m.sort();
            m
        }
        let mut state = 12345u64;
        let mut rnd = || {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..20 {
            let mut a = Vec::new();
            let mut b = Vec::new();
            for k in 0..300 {
                let t = 1305031102.0 + k as f64 / 30.0;
                if rnd() > 0.1 {
                    a.push(t + 0.01 * rnd());
                }
                if rnd() > 0.1 {
                    b.push(t + 0.03 * rnd() - 0.015);
                }
            }
            let max = 0.02;
            assert_eq!(associate(&a, &b, 0.0, max), reference(&a, &b, 0.0, max));
            assert_eq!(associate(&b, &a, 0.003, max), reference(&b, &a, 0.003, max));
        }
    }

    #[test]
    fn cameras_parse_and_are_guessed_from_names() {
        assert_eq!("fr1".parse::<TumCamera>().unwrap(), TumCamera::Freiburg1);
        assert_eq!("Freiburg3".parse::<TumCamera>().unwrap(), TumCamera::Freiburg3);
        assert_eq!("ros".parse::<TumCamera>().unwrap().intrinsics(), (525.0, 525.0, 319.5, 239.5));
        assert!("fr4".parse::<TumCamera>().unwrap_err().contains("fr1, fr2, fr3 or ros"));
        for c in TumCamera::ALL {
            assert_eq!(c.name().parse::<TumCamera>().unwrap(), c);
        }
        assert_eq!(TumCamera::guess("rgbd_dataset_freiburg1_xyz"), Some(TumCamera::Freiburg1));
        assert_eq!(TumCamera::guess("rgbd_dataset_freiburg3_long_office_household"), Some(TumCamera::Freiburg3));
        assert_eq!(TumCamera::guess("FREIBURG2_desk"), Some(TumCamera::Freiburg2));
        assert_eq!(TumCamera::guess("my_recording"), None);
        assert_eq!(TumCamera::guess("freiburg4"), None);
        assert_eq!(TumCamera::guess("freiburg1_vs_freiburg2"), None);
        let list = "# color images\n# file: 'rgbd_dataset_freiburg2_desk.bag'\n# timestamp filename\n1.0 rgb/1.png\n";
        assert_eq!(guess_from_list(list), Some(TumCamera::Freiburg2));
        assert_eq!(guess_from_list("1.0 rgb/freiburg1.png\n"), None, "only the header comments count");
    }
}
