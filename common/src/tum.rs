//! TUM trajectory files and timestamp association.
//!
//! # Format
//! One pose per line, `timestamp tx ty tz qx qy qz qw`: seconds, then the pose `T_world_cam` (or
//! `T_odom_cam`) as translation in metres and Hamilton quaternion with the scalar last. The reader
//! - skips blank lines and lines whose first non-blank character is `#` (and a UTF-8 byte-order mark);
//! - splits on any run of spaces or tabs (evo requires single spaces; we accept both);
//! - rejects a line with other than 8 values, a value that is not a number, and NaN or infinite values;
//! - normalises quaternions and rejects one of (near) zero norm;
//! - sorts poses by timestamp (stable), so files written out of order are accepted (evo keeps file
//!   order and falls back to a linear search; both find the same nearest stamps, ties aside);
//! - keeps poses that share a timestamp, in file order, as evo does. Official TUM ground truth has
//!   them (fr2/desk repeats `1311868229.5760` on lines 10862-10863, stamps being rounded to 0.1 ms), so
//!   rejecting them would refuse real data, and keeping only one would change which pose evo's
//!   association picks (the first copy from earlier stamps, the last from later ones);
//! - rejects a file without any pose.
//!
//! Every error names the file (when read from a path) and the 1-based line.
//!
//! The writer prints every number in Rust's shortest round-trip decimal form, so a written trajectory
//! reads back bit-exactly (up to the renormalisation of already unit quaternions, ~1e-16).
//!
//! # Association
//! [`matching_time_indices`] and [`associate`] reproduce evo's `sync.matching_time_indices` and
//! `sync.associate_trajectories` (nearest-time method) operation by operation, so that metrics computed on
//! the associated poses equal evo's. See [`associate`] for the rules.

use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion, Vector3};
use std::fmt;
use std::io::{self, BufRead, Write};
use std::path::{Path, PathBuf};

/// Default maximum time difference (s) for association, as evo's `--t_max_diff`.
pub const DEFAULT_MAX_DIFF: f64 = 0.01;

/// Quaternions with a norm below this are rejected instead of normalised: their direction is noise.
const MIN_QUATERNION_NORM: f64 = 1e-9;

/// A timed sequence of poses `T_world_cam` with finite, non-decreasing timestamps (seconds). Equal
/// stamps are allowed because recorded ground truth contains them (see the module docs).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trajectory {
    stamps: Vec<f64>,
    poses: Vec<Isometry3<f64>>,
}

/// Why a [`Trajectory`] could not be built from stamps and poses.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    #[error("{stamps} timestamps but {poses} poses")]
    LengthMismatch { stamps: usize, poses: usize },
    #[error("timestamp {index} is not finite ({stamp})")]
    NonFiniteStamp { index: usize, stamp: f64 },
    #[error("pose {index} has a non-finite component")]
    NonFinitePose { index: usize },
    #[error("timestamps must not decrease: timestamp {index} ({stamp}) is before {previous}")]
    Decreasing { index: usize, stamp: f64, previous: f64 },
}

impl Trajectory {
    /// An empty trajectory.
    pub fn new() -> Self {
        Self::default()
    }

    /// Builds a trajectory from parallel vectors; stamps must be finite and non-decreasing.
    pub fn from_parts(stamps: Vec<f64>, poses: Vec<Isometry3<f64>>) -> Result<Self, TrajectoryError> {
        if stamps.len() != poses.len() {
            return Err(TrajectoryError::LengthMismatch { stamps: stamps.len(), poses: poses.len() });
        }
        let mut t = Self { stamps: Vec::with_capacity(stamps.len()), poses: Vec::with_capacity(poses.len()) };
        for (stamp, pose) in stamps.into_iter().zip(poses) {
            t.push(stamp, pose)?;
        }
        Ok(t)
    }

    /// Appends a pose; its stamp must be finite and not before the last one.
    pub fn push(&mut self, stamp: f64, t_world_cam: Isometry3<f64>) -> Result<(), TrajectoryError> {
        let index = self.stamps.len();
        if !stamp.is_finite() {
            return Err(TrajectoryError::NonFiniteStamp { index, stamp });
        }
        let finite = t_world_cam.translation.vector.iter().all(|v| v.is_finite())
            && t_world_cam.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(TrajectoryError::NonFinitePose { index });
        }
        if let Some(&previous) = self.stamps.last()
            && stamp < previous
        {
            return Err(TrajectoryError::Decreasing { index, stamp, previous });
        }
        self.stamps.push(stamp);
        self.poses.push(t_world_cam);
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.stamps.len()
    }

    pub fn is_empty(&self) -> bool {
        self.stamps.is_empty()
    }

    /// Timestamps in seconds, non-decreasing.
    pub fn stamps(&self) -> &[f64] {
        &self.stamps
    }

    /// Poses `T_world_cam`, one per stamp.
    pub fn poses(&self) -> &[Isometry3<f64>] {
        &self.poses
    }

    /// Camera positions in the world frame (the translations of the poses).
    pub fn positions(&self) -> Vec<Point3<f64>> {
        self.poses.iter().map(|p| Point3::from(p.translation.vector)).collect()
    }

    /// `(stamp, T_world_cam)` pairs in time order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = (f64, &Isometry3<f64>)> + '_ {
        self.stamps.iter().copied().zip(self.poses.iter())
    }

    pub fn into_parts(self) -> (Vec<f64>, Vec<Isometry3<f64>>) {
        (self.stamps, self.poses)
    }
}

/// What is wrong with one line of a TUM file.
#[derive(Debug, Clone, PartialEq)]
pub enum LineError {
    /// Not 8 whitespace-separated values.
    ColumnCount { found: usize },
    /// A value that does not parse as a number.
    NotANumber { column: &'static str, text: String },
    /// NaN or infinity.
    NonFinite { column: &'static str, text: String },
    /// The quaternion is (close to) zero and cannot be normalised.
    ZeroQuaternion { norm: f64 },
    /// The line is not UTF-8 text.
    NotUtf8,
}

impl fmt::Display for LineError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::ColumnCount { found } => {
                write!(f, "expected 8 values `timestamp tx ty tz qx qy qz qw`, found {found}")
            }
            Self::NotANumber { column, text } => write!(f, "{column} `{text}` is not a number"),
            Self::NonFinite { column, text } => {
                write!(f, "{column} is `{text}`, not a finite number")
            }
            Self::ZeroQuaternion { norm } => {
                write!(f, "quaternion (qx qy qz qw) has norm {norm:e}, too small to normalise")
            }
            Self::NotUtf8 => write!(f, "not valid UTF-8 text"),
        }
    }
}

/// Error reading or writing a TUM trajectory file.
#[derive(Debug, thiserror::Error)]
pub enum TumError {
    #[error("{}: {source}", name(file))]
    Io {
        file: Option<PathBuf>,
        #[source]
        source: io::Error,
    },
    #[error("{}:{line}: {kind}", name(file))]
    Line { file: Option<PathBuf>, line: usize, kind: LineError },
    #[error("{}: no poses in the file (only comments or blank lines)", name(file))]
    Empty { file: Option<PathBuf> },
}

impl TumError {
    /// 1-based line of the error, if it concerns one.
    pub fn line(&self) -> Option<usize> {
        match self {
            Self::Line { line, .. } => Some(*line),
            _ => None,
        }
    }

    pub fn file(&self) -> Option<&Path> {
        match self {
            Self::Io { file, .. } | Self::Line { file, .. } | Self::Empty { file } => file.as_deref(),
        }
    }
}

fn name(file: &Option<PathBuf>) -> String {
    match file {
        Some(p) => p.display().to_string(),
        None => "<TUM input>".to_owned(),
    }
}

const COLUMNS: [&str; 8] = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

/// Parses the 8 values of a non-comment line.
fn parse_line(text: &str) -> Result<(f64, Isometry3<f64>), LineError> {
    let fields: Vec<&str> = text.split_whitespace().collect();
    if fields.len() != COLUMNS.len() {
        return Err(LineError::ColumnCount { found: fields.len() });
    }
    let mut v = [0.0f64; 8];
    for (k, (field, column)) in fields.iter().zip(COLUMNS).enumerate() {
        let x: f64 = field.parse().map_err(|_| LineError::NotANumber { column, text: (*field).to_owned() })?;
        if !x.is_finite() {
            return Err(LineError::NonFinite { column, text: (*field).to_owned() });
        }
        v[k] = x;
    }
    let q = Quaternion::new(v[7], v[4], v[5], v[6]);
    let norm = q.norm();
    if norm < MIN_QUATERNION_NORM {
        return Err(LineError::ZeroQuaternion { norm });
    }
    let rotation = UnitQuaternion::new_unchecked(q / norm);
    Ok((v[0], Isometry3::from_parts(Translation3::new(v[1], v[2], v[3]), rotation)))
}

/// Reads a TUM trajectory from `reader`; `file` names the source in errors.
pub fn read_tum_from(mut reader: impl BufRead, file: Option<&Path>) -> Result<Trajectory, TumError> {
    let file_buf = || file.map(Path::to_path_buf);
    let line_err = |line, kind| TumError::Line { file: file_buf(), line, kind };
    let mut rows: Vec<(f64, Isometry3<f64>)> = Vec::new();
    let mut buf = Vec::new();
    let mut line_no = 0usize;
    loop {
        buf.clear();
        let n = reader.read_until(b'\n', &mut buf).map_err(|source| TumError::Io { file: file_buf(), source })?;
        if n == 0 {
            break;
        }
        line_no += 1;
        let text = std::str::from_utf8(&buf).map_err(|_| line_err(line_no, LineError::NotUtf8))?;
        let text = if line_no == 1 { text.trim_start_matches('\u{feff}') } else { text };
        let trimmed = text.trim();
        if trimmed.is_empty() || trimmed.starts_with('#') {
            continue;
        }
        let (stamp, pose) = parse_line(trimmed).map_err(|kind| line_err(line_no, kind))?;
        rows.push((stamp, pose));
    }
    if rows.is_empty() {
        return Err(TumError::Empty { file: file_buf() });
    }
    // Stable, so poses sharing a stamp stay in file order, as evo sees them.
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut traj = Trajectory { stamps: Vec::with_capacity(rows.len()), poses: Vec::with_capacity(rows.len()) };
    for (stamp, pose) in rows {
        traj.stamps.push(stamp);
        traj.poses.push(pose);
    }
    Ok(traj)
}

/// Reads a TUM trajectory file (see the module docs for what is accepted).
pub fn read_tum(path: impl AsRef<Path>) -> Result<Trajectory, TumError> {
    let path = path.as_ref();
    let f = std::fs::File::open(path).map_err(|source| TumError::Io { file: Some(path.to_path_buf()), source })?;
    read_tum_from(io::BufReader::new(f), Some(path))
}

/// Parses TUM text held in memory; errors carry no file name.
pub fn parse_tum(text: &str) -> Result<Trajectory, TumError> {
    read_tum_from(text.as_bytes(), None)
}

/// Writes `traj` as TUM text: a `#` header line, then one line per pose with full precision.
pub fn write_tum_to(mut w: impl Write, traj: &Trajectory) -> io::Result<()> {
    writeln!(w, "# timestamp tx ty tz qx qy qz qw")?;
    for (stamp, pose) in traj.iter() {
        let t: &Vector3<f64> = &pose.translation.vector;
        let q = pose.rotation.quaternion();
        writeln!(w, "{stamp} {} {} {} {} {} {} {}", t.x, t.y, t.z, q.i, q.j, q.k, q.w)?;
    }
    w.flush()
}

/// Writes `traj` to a TUM file at `path` (created or truncated).
pub fn write_tum(path: impl AsRef<Path>, traj: &Trajectory) -> Result<(), TumError> {
    let path = path.as_ref();
    let io_err = |source| TumError::Io { file: Some(path.to_path_buf()), source };
    let f = std::fs::File::create(path).map_err(io_err)?;
    write_tum_to(io::BufWriter::new(f), traj).map_err(io_err)
}

/// The TUM text of `traj` (as [`write_tum_to`] writes it).
pub fn format_tum(traj: &Trajectory) -> String {
    let mut out = Vec::new();
    // Writing into a Vec cannot fail.
    let _ = write_tum_to(&mut out, traj);
    String::from_utf8_lossy(&out).into_owned()
}

/// evo's `sync.matching_time_indices`: for each stamp of `stamps_1`, in order, the index of the nearest
/// stamp of `stamps_2 + offset_2` if it is within `max_diff` (inclusive). Returns `(i, j)` pairs; several
/// `i` may share one `j`. Stamps must be finite.
///
/// When `stamps_2` is sorted (non-decreasing) this is evo's binary search, ties between an earlier and a
/// later neighbour going to the earlier one; otherwise it is evo's linear fallback, ties going to the
/// lowest index.
pub fn matching_time_indices(stamps_1: &[f64], stamps_2: &[f64], max_diff: f64, offset_2: f64) -> Vec<(usize, usize)> {
    let stamps_2: Vec<f64> = stamps_2.iter().map(|s| s + offset_2).collect();
    let mut pairs = Vec::new();
    let (Some(&first_2), Some(&last_2)) = (stamps_2.first(), stamps_2.last()) else {
        return pairs;
    };
    if !stamps_2.windows(2).all(|w| w[1] - w[0] >= 0.0) {
        for (i, &s1) in stamps_1.iter().enumerate() {
            let mut best: Option<(usize, f64)> = None;
            for (j, &s2) in stamps_2.iter().enumerate() {
                let d = (s2 - s1).abs();
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((j, d));
                }
            }
            if let Some((j, d)) = best
                && d <= max_diff
            {
                pairs.push((i, j));
            }
        }
        return pairs;
    }
    let n2 = stamps_2.len();
    for (i, &s1) in stamps_1.iter().enumerate() {
        if s1 < first_2 - max_diff || s1 > last_2 + max_diff {
            continue;
        }
        // numpy.searchsorted(side="right"): first index whose stamp is greater than s1, clamped.
        let upper = stamps_2.partition_point(|&s| s <= s1).min(n2 - 1);
        // diff_ub is negative when s1 is past the last stamp, which then always wins, as in evo.
        let diff_ub = stamps_2[upper] - s1;
        let diff_lb = if upper > 0 { s1 - stamps_2[upper - 1] } else { f64::INFINITY };
        let best = if diff_ub <= max_diff && diff_ub < diff_lb {
            upper
        } else if diff_lb <= max_diff && diff_lb <= diff_ub {
            upper - 1
        } else {
            continue;
        };
        pairs.push((i, best));
    }
    pairs
}

/// evo's `associate_trajectories` (nearest time): pairs `(index in first, index in second)` of poses whose
/// stamps match within `max_diff` seconds, with `offset_2` added to the second trajectory's stamps.
///
/// Like evo, the search runs from the trajectory with fewer poses (the second one on a tie), so every
/// pose of the shorter trajectory is used at most once while one pose of the longer may serve two; the
/// pairs come in the time order of the shorter trajectory. May be empty.
pub fn associate(first: &Trajectory, second: &Trajectory, max_diff: f64, offset_2: f64) -> Vec<(usize, usize)> {
    if second.len() > first.len() {
        matching_time_indices(first.stamps(), second.stamps(), max_diff, offset_2)
    } else {
        matching_time_indices(second.stamps(), first.stamps(), max_diff, -offset_2)
            .into_iter()
            .map(|(j, i)| (i, j))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::so3_exp;

    fn pose(x: f64, angle: f64) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(x, -2.0 * x, 0.5), so3_exp(&Vector3::new(0.1, angle, -0.3)))
    }

    fn traj(stamps: &[f64]) -> Trajectory {
        Trajectory::from_parts(stamps.to_vec(), stamps.iter().map(|&s| pose(s, 0.01 * s)).collect()).unwrap()
    }

    fn line_error(text: &str) -> (usize, LineError) {
        match parse_tum(text) {
            Err(TumError::Line { line, kind, file: None }) => (line, kind),
            other => panic!("expected a line error, got {other:?}"),
        }
    }

    #[test]
    fn parses_comments_blank_lines_and_normalises_quaternions() {
        let text =
            "\u{feff}# header\n\n1.5 1 2 3 0 0 0 2\n  # indented comment\n\t\n2.5\t4 5 6  0 0 3 4\n3.5 7 8 9 0 0 0 -1";
        let t = parse_tum(text).unwrap();
        assert_eq!(t.stamps(), &[1.5, 2.5, 3.5]);
        assert_eq!(t.poses()[0].translation.vector, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(t.poses()[0].rotation, UnitQuaternion::identity());
        let q = t.poses()[1].rotation.quaternion();
        assert!((q.k - 0.6).abs() < 1e-15 && (q.w - 0.8).abs() < 1e-15);
        assert!(crate::se3::so3_angle(&t.poses()[2].rotation) < 1e-15);
    }

    #[test]
    fn keeps_duplicate_stamps_in_file_order() {
        let t = parse_tum("5 0 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n# c\n3 0 0 0 0 0 0 1\n1.0 2 0 0 0 0 0 1\n").unwrap();
        assert_eq!(t.stamps(), &[1.0, 1.0, 3.0, 5.0]);
        assert_eq!(t.poses()[0].translation.x, 1.0);
        assert_eq!(t.poses()[1].translation.x, 2.0);
        // Association sees both copies the way evo does: the first from below, the last from above.
        assert_eq!(matching_time_indices(&[0.995, 1.0, 1.004], t.stamps(), 0.01, 0.0), vec![(0, 0), (1, 1), (2, 1)]);
    }

    #[test]
    fn sorts_unsorted_stamps() {
        let t = parse_tum("3 3 0 0 0 0 0 1\n1 1 0 0 0 0 0 1\n2 2 0 0 0 0 0 1\n").unwrap();
        assert_eq!(t.stamps(), &[1.0, 2.0, 3.0]);
        let xs: Vec<f64> = t.poses().iter().map(|p| p.translation.x).collect();
        assert_eq!(xs, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn every_line_error_names_its_line() {
        let ok = "1 0 0 0 0 0 0 1\n";
        let non_finite = |column, text: &str| LineError::NonFinite { column, text: text.into() };
        let cases = [
            (format!("# c\n{ok}2 0 0 0 0 0 1\n"), 3, LineError::ColumnCount { found: 7 }),
            (format!("{ok}2 0 0 0 0 0 0 1 9\n"), 2, LineError::ColumnCount { found: 9 }),
            (format!("{ok}\n2 0 0 x 0 0 0 1\n"), 3, LineError::NotANumber { column: "tz", text: "x".into() }),
            (format!("{ok}2 0 0 0 0 0 0 nan\n"), 2, non_finite("qw", "nan")),
            (format!("inf 0 0 0 0 0 0 1\n{ok}"), 1, non_finite("timestamp", "inf")),
            // Overflows to infinity when parsed.
            (format!("{ok}2 0 0 0 -1e400 0 0 1\n"), 2, non_finite("qx", "-1e400")),
            (format!("{ok}2 0 0 0 0 0 0 0\n"), 2, LineError::ZeroQuaternion { norm: 0.0 }),
        ];
        for (text, line, kind) in cases {
            assert_eq!(line_error(&text), (line, kind), "{text:?}");
        }
        // evo rejects a trailing delimiter; whitespace at the end of a line is harmless here.
        assert!(parse_tum("1 0 0 0 0 0 0 1 \n").is_ok());
        let bad_utf8 = [ok.as_bytes(), b"2 0 0 0 0 0 0 \xff\n"].concat();
        match read_tum_from(&bad_utf8[..], None) {
            Err(TumError::Line { line: 2, kind: LineError::NotUtf8, .. }) => {}
            other => panic!("{other:?}"),
        }
        assert!(matches!(parse_tum("# only\n\n"), Err(TumError::Empty { file: None })));
    }

    #[test]
    fn errors_name_the_file() {
        let dir = std::env::temp_dir().join(format!("af-tum-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("broken.txt");
        std::fs::write(&path, "# header\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0\n").unwrap();
        let err = read_tum(&path).unwrap_err();
        assert_eq!(err.line(), Some(3));
        assert_eq!(err.file(), Some(path.as_path()));
        let msg = err.to_string();
        assert!(msg.starts_with(&format!("{}:3: expected 8 values", path.display())), "{msg}");
        let missing = dir.join("missing.txt");
        let msg = read_tum(&missing).unwrap_err().to_string();
        assert!(msg.contains("missing.txt"), "{msg}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn write_read_round_trip_is_exact() {
        let stamps = [1305031102.160407, 1305031102.1943301, 1305031102.2267382];
        let poses = vec![
            Isometry3::from_parts(
                Translation3::new(1.0 / 3.0, -1e-20, 12345.678901234567),
                so3_exp(&Vector3::new(0.1, 0.2, 3.0)),
            ),
            Isometry3::from_parts(Translation3::new(0.0, -0.0, 1e300), UnitQuaternion::identity()),
            pose(0.7, 3.1),
        ];
        let t = Trajectory::from_parts(stamps.to_vec(), poses).unwrap();
        let back = parse_tum(&format_tum(&t)).unwrap();
        assert_eq!(back.stamps(), t.stamps());
        for (a, b) in t.poses().iter().zip(back.poses()) {
            assert_eq!(a.translation, b.translation);
            assert!((a.rotation.coords - b.rotation.coords).norm() < 1e-15);
        }
        // Through a file as well.
        let path = std::env::temp_dir().join(format!("af-tum-rt-{}.txt", std::process::id()));
        write_tum(&path, &t).unwrap();
        let back = read_tum(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert_eq!(back.stamps(), t.stamps());
    }

    #[test]
    fn trajectory_invariants() {
        let p = pose(0.0, 0.0);
        assert_eq!(
            Trajectory::from_parts(vec![1.0, 0.5], vec![p, p]),
            Err(TrajectoryError::Decreasing { index: 1, stamp: 0.5, previous: 1.0 })
        );
        assert_eq!(Trajectory::from_parts(vec![1.0, 1.0], vec![p, p]).map(|t| t.len()), Ok(2));
        assert_eq!(
            Trajectory::from_parts(vec![1.0], vec![p, p]),
            Err(TrajectoryError::LengthMismatch { stamps: 1, poses: 2 })
        );
        let mut t = Trajectory::new();
        assert!(matches!(t.push(f64::NAN, p), Err(TrajectoryError::NonFiniteStamp { index: 0, .. })));
        let bad = Isometry3::from_parts(Translation3::new(f64::INFINITY, 0.0, 0.0), p.rotation);
        assert_eq!(t.push(0.0, bad), Err(TrajectoryError::NonFinitePose { index: 0 }));
        t.push(0.0, p).unwrap();
        assert_eq!(t.len(), 1);
    }

    #[test]
    fn matching_follows_evo_rules() {
        let s2 = [1.0, 2.0, 3.0, 4.0];
        // Nearest within the window; outside the window nothing.
        assert_eq!(
            matching_time_indices(&[0.995, 2.004, 2.6, 4.01, 4.02], &s2, 0.01, 0.0),
            vec![(0, 0), (1, 1), (3, 3)]
        );
        // Exactly max_diff away counts (inclusive).
        assert_eq!(matching_time_indices(&[1.5], &s2, 0.5, 0.0), vec![(0, 0)]);
        // A tie between neighbours goes to the earlier one.
        assert_eq!(matching_time_indices(&[2.5], &s2, 1.0, 0.0), vec![(0, 1)]);
        // One second-list stamp can serve several first-list stamps.
        assert_eq!(matching_time_indices(&[2.999, 3.001], &s2, 0.01, 0.0), vec![(0, 2), (1, 2)]);
        // Offset is added to the second list.
        assert_eq!(matching_time_indices(&[11.0, 12.0], &s2, 0.01, 10.0), vec![(0, 0), (1, 1)]);
        // Before the first and after the last stamp.
        assert_eq!(matching_time_indices(&[0.991, 4.009], &s2, 0.01, 0.0), vec![(0, 0), (1, 3)]);
        assert!(matching_time_indices(&[1.0], &[], 0.01, 0.0).is_empty());
    }

    #[test]
    fn matching_with_unsorted_and_duplicate_second_stamps() {
        // Unsorted: evo's linear search, nearest overall, ties to the lowest index.
        let s2 = [3.0, 1.0, 2.0, 1.0];
        assert_eq!(matching_time_indices(&[1.001, 2.0, 2.995, 5.0], &s2, 0.01, 0.0), vec![(0, 1), (1, 2), (2, 0)]);
        // Sorted with duplicates: binary search lands on the last copy, as numpy's searchsorted does.
        let s2 = [1.0, 2.0, 2.0, 3.0];
        assert_eq!(matching_time_indices(&[2.0, 2.001], &s2, 0.01, 0.0), vec![(0, 2), (1, 2)]);
        // Both paths agree when there are no ties.
        let sorted = [0.0, 0.1, 0.25, 0.4, 0.55];
        let shuffled = [0.4, 0.0, 0.55, 0.1, 0.25];
        let queries = [0.01, 0.12, 0.3, 0.41, 0.6];
        let a: Vec<f64> = matching_time_indices(&queries, &sorted, 0.05, 0.0).iter().map(|&(_, j)| sorted[j]).collect();
        let b: Vec<f64> =
            matching_time_indices(&queries, &shuffled, 0.05, 0.0).iter().map(|&(_, j)| shuffled[j]).collect();
        assert_eq!(a, b);
        assert_eq!(a, vec![0.0, 0.1, 0.25, 0.4, 0.55]);
    }

    #[test]
    fn associate_starts_from_the_shorter_trajectory() {
        let long = traj(&[0.0, 0.01, 0.02, 0.03, 0.04, 0.05]);
        let short = traj(&[0.012, 0.029, 0.049]);
        let expect = vec![(1, 0), (3, 1), (5, 2)];
        assert_eq!(associate(&long, &short, 0.01, 0.0), expect);
        let swapped: Vec<_> = expect.iter().map(|&(a, b)| (b, a)).collect();
        assert_eq!(associate(&short, &long, 0.01, 0.0), swapped);
        // Offset applies to the second trajectory whichever is longer.
        let shifted = traj(&[1.012, 1.029, 1.049]);
        assert_eq!(associate(&long, &shifted, 0.01, -1.0), expect);
        assert_eq!(associate(&shifted, &long, 0.01, 1.0), swapped);
        assert!(associate(&long, &shifted, 0.01, 0.0).is_empty());
    }

    #[test]
    fn association_of_a_file_with_unsorted_stamps() {
        // The reader sorts, so association sees sorted stamps and pairs in time order.
        let gt = parse_tum("0.3 3 0 0 0 0 0 1\n0.1 1 0 0 0 0 0 1\n0.2 2 0 0 0 0 0 1\n0.4 4 0 0 0 0 0 1\n").unwrap();
        let est = parse_tum("0.405 4 0 0 0 0 0 1\n0.205 2 0 0 0 0 0 1\n0.105 1 0 0 0 0 0 1\n").unwrap();
        let pairs = associate(&gt, &est, 0.01, 0.0);
        assert_eq!(pairs, vec![(0, 0), (1, 1), (3, 2)]);
        for (i, j) in pairs {
            assert_eq!(gt.poses()[i].translation.x, est.poses()[j].translation.x);
        }
    }
}
