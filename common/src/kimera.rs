//! Kimera-Multi / dpgo pose-graph CSV folders.
//!
//! A folder holds one `robot<k>/measurements.csv` per robot with the header
//! `robot_src,pose_src,robot_dst,pose_dst,qx,qy,qz,qw,tx,ty,tz,kappa,tau,is_known_inlier,weight`: the relative pose
//! `T_src_dst` (Hamilton quaternion and translation), the rotation precision `kappa` and translation precision
//! `tau` of dpgo's isotropic noise model, whether the edge is a known inlier (odometry) and the weight a previous
//! robust solve gave it. Inter-robot loop closures are listed in the files of both robots; reading a folder keeps
//! one copy (copies may differ in `weight`, which is a solver output, not part of the measurement).

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix6, Quaternion, Translation3, UnitQuaternion};

/// The header every measurements file must start with.
pub const HEADER: &str = "robot_src,pose_src,robot_dst,pose_dst,qx,qy,qz,qw,tx,ty,tz,kappa,tau,is_known_inlier,weight";

/// Error reading a Kimera CSV file or folder.
#[derive(Debug, thiserror::Error)]
pub enum KimeraError {
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{}: line {line}: {message}", path.display())]
    Line { path: PathBuf, line: usize, message: String },
    #[error("{}: no robot*/measurements.csv files", path.display())]
    EmptyFolder { path: PathBuf },
}

/// One relative-pose measurement between pose `pose_src` of robot `robot_src` and pose `pose_dst` of `robot_dst`.
#[derive(Debug, Clone, PartialEq)]
pub struct KimeraMeasurement {
    pub robot_src: u32,
    pub pose_src: u64,
    pub robot_dst: u32,
    pub pose_dst: u64,
    pub t_src_dst: Isometry3<f64>,
    /// Rotation precision: dpgo's cost term is `kappa * ||R_dst - R_src R_src_dst||_F^2`.
    pub kappa: f64,
    /// Translation precision: dpgo's cost term is `tau * ||t_dst - t_src - R_src t_src_dst||^2`.
    pub tau: f64,
    pub is_known_inlier: bool,
    pub weight: f64,
    /// File and line the measurement was read from.
    pub path: PathBuf,
    pub line: usize,
}

impl KimeraMeasurement {
    /// The equivalent 6x6 information matrix in g2o's ordering (translation, then rotation angle).
    ///
    /// This inverts SE-Sync/dpgo's conversion from g2o (`tau = 3 / tr(Sigma_t)`, `kappa = 3 / (2 tr(Sigma_R))`),
    /// which matches the chordal cost to first order: `kappa ||R - R'||_F^2 ~ 2 kappa |theta|^2`.
    pub fn information(&self) -> Matrix6<f64> {
        let mut m = Matrix6::zeros();
        for k in 0..3 {
            m[(k, k)] = self.tau;
            m[(k + 3, k + 3)] = 2.0 * self.kappa;
        }
        m
    }

    /// The measurement content that identifies duplicates (everything except the solver-assigned weight).
    fn identity_key(&self) -> (u32, u64, u32, u64, [u64; 9], bool) {
        let q = self.t_src_dst.rotation.quaternion();
        let t = &self.t_src_dst.translation;
        let bits = [q.i, q.j, q.k, q.w, t.x, t.y, t.z, self.kappa, self.tau].map(f64::to_bits);
        (self.robot_src, self.pose_src, self.robot_dst, self.pose_dst, bits, self.is_known_inlier)
    }
}

/// The values of one CSV row.
struct Row {
    robot_src: u32,
    pose_src: u64,
    robot_dst: u32,
    pose_dst: u64,
    /// qx, qy, qz, qw, tx, ty, tz, kappa, tau
    values: [f64; 9],
    is_known_inlier: bool,
    weight: f64,
}

fn parse_line(fields: &[&str]) -> Result<Row, String> {
    if fields.len() != 15 {
        return Err(format!("expected 15 comma-separated values, found {}", fields.len()));
    }
    let int = |i: usize| -> Result<u64, String> {
        fields[i]
            .trim()
            .parse::<u64>()
            .map_err(|_| format!("column {} ({:?}) is not a non-negative integer", i + 1, fields[i]))
    };
    let robot = |i: usize| -> Result<u32, String> {
        u32::try_from(int(i)?).map_err(|_| format!("column {} ({:?}) is too large for a robot id", i + 1, fields[i]))
    };
    let num = |i: usize| -> Result<f64, String> {
        match fields[i].trim().parse::<f64>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err(format!("column {} ({:?}) is not a finite number", i + 1, fields[i])),
        }
    };
    let mut values = [0.0; 9];
    for (k, v) in values.iter_mut().enumerate() {
        *v = num(4 + k)?;
    }
    let is_known_inlier = match fields[13].trim() {
        "0" => false,
        "1" => true,
        other => {
            return Err(format!("column 14 (is_known_inlier) must be 0 or 1, found {other:?}"));
        }
    };
    Ok(Row {
        robot_src: robot(0)?,
        pose_src: int(1)?,
        robot_dst: robot(2)?,
        pose_dst: int(3)?,
        values,
        is_known_inlier,
        weight: num(14)?,
    })
}

/// Reads one `measurements.csv`.
pub fn read_csv(path: &Path) -> Result<Vec<KimeraMeasurement>, KimeraError> {
    let text = std::fs::read_to_string(path).map_err(|source| KimeraError::Io { path: path.to_path_buf(), source })?;
    let err = |line: usize, message: String| KimeraError::Line { path: path.to_path_buf(), line, message };
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == HEADER => {}
        Some((_, h)) => {
            return Err(err(1, format!("header {:?} differs from {HEADER:?}", h.trim())));
        }
        None => return Err(err(1, "empty file, expected the header".into())),
    }
    let mut out = Vec::new();
    for (index, raw) in lines {
        let line = index + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = raw.split(',').collect();
        let Row { robot_src, pose_src, robot_dst, pose_dst, values: v, is_known_inlier, weight } =
            parse_line(&fields).map_err(|m| err(line, m))?;
        let q = Quaternion::new(v[3], v[0], v[1], v[2]);
        if q.norm() < 1e-9 {
            return Err(err(line, "quaternion has (near) zero norm".into()));
        }
        let (kappa, tau) = (v[7], v[8]);
        if kappa <= 0.0 || tau <= 0.0 {
            return Err(err(line, format!("kappa ({kappa}) and tau ({tau}) must be positive")));
        }
        if (robot_src, pose_src) == (robot_dst, pose_dst) {
            return Err(err(line, "measurement connects a pose to itself".into()));
        }
        out.push(KimeraMeasurement {
            robot_src,
            pose_src,
            robot_dst,
            pose_dst,
            t_src_dst: Isometry3::from_parts(Translation3::new(v[4], v[5], v[6]), UnitQuaternion::from_quaternion(q)),
            kappa,
            tau,
            is_known_inlier,
            weight,
            path: path.to_path_buf(),
            line,
        });
    }
    Ok(out)
}

/// The `robot*/measurements.csv` files of a folder, sorted by name.
pub fn folder_files(dir: &Path) -> Result<Vec<PathBuf>, KimeraError> {
    let entries = std::fs::read_dir(dir).map_err(|source| KimeraError::Io { path: dir.to_path_buf(), source })?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().starts_with("robot"))
        .map(|e| e.path().join("measurements.csv"))
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    Ok(files)
}

/// True when `dir` looks like a Kimera CSV folder.
pub fn is_folder(dir: &Path) -> bool {
    dir.is_dir() && folder_files(dir).map(|f| !f.is_empty()).unwrap_or(false)
}

/// Reads every robot's file of a folder, dropping the second copy of measurements listed by both robots.
pub fn read_folder(dir: &Path) -> Result<Vec<KimeraMeasurement>, KimeraError> {
    let files = folder_files(dir)?;
    if files.is_empty() {
        return Err(KimeraError::EmptyFolder { path: dir.to_path_buf() });
    }
    let mut seen = HashSet::new();
    let mut out = Vec::new();
    for f in files {
        for m in read_csv(&f)? {
            if seen.insert(m.identity_key()) {
                out.push(m);
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_folder(name: &str, files: &[(&str, &str)]) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("af-kimera-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for (robot, text) in files {
            std::fs::create_dir_all(dir.join(robot)).unwrap();
            std::fs::write(dir.join(robot).join("measurements.csv"), text).unwrap();
        }
        dir
    }

    #[test]
    fn reads_and_deduplicates_shared_loops() {
        let r0 =
            format!("{HEADER}\n0,0,0,1,0,0,0,1,1,0,0,10000,100,1,1\n0,1,1,0,0,0,0.1,0.995,0.5,0,0,10000,100,0,0.25\n");
        let r1 = format!(
            "{HEADER}\n1,0,1,1,0,0,0,1,1,0,0,10000,100,1,1\n0,1,1,0,0,0,0.1,0.995,0.5,0,0,10000,100,0,0.2500001\n"
        );
        let dir = temp_folder("ok", &[("robot0", &r0), ("robot1", &r1)]);
        assert!(is_folder(&dir));
        let m = read_folder(&dir).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(m.len(), 3);
        assert!(m[0].is_known_inlier && !m[1].is_known_inlier);
        assert_eq!((m[1].robot_src, m[1].pose_src, m[1].robot_dst, m[1].pose_dst), (0, 1, 1, 0));
        assert!((m[1].t_src_dst.rotation.quaternion().norm() - 1.0).abs() < 1e-15);
        let info = m[0].information();
        assert_eq!((info[(0, 0)], info[(5, 5)], info[(0, 5)]), (100.0, 20000.0, 0.0));
    }

    #[test]
    fn bad_rows_name_file_and_line() {
        let cases = [
            (format!("{HEADER}\n0,0,0,1,0,0,0,1,1,0,0,10000,100,1\n"), "line 2: expected 15"),
            (
                format!("{HEADER}\n0,0,0,1,0,0,0,1,1,0,0,10000,100,1,1\n0,x,0,2,0,0,0,1,1,0,0,1,1,1,1\n"),
                "line 3: column 2",
            ),
            (format!("{HEADER}\n0,0,0,1,0,0,0,0,1,0,0,10000,100,1,1\n"), "line 2: quaternion"),
            (format!("{HEADER}\n0,0,0,1,0,0,0,1,1,0,0,0,100,1,1\n"), "line 2: kappa"),
            (format!("{HEADER}\n0,0,0,1,0,0,0,1,1,0,inf,1,100,1,1\n"), "line 2: column 11"),
            (format!("{HEADER}\n0,0,0,1,0,0,0,1,1,0,0,1,100,2,1\n"), "line 2: column 14"),
            ("robot,pose\n".to_string(), "line 1: header"),
        ];
        for (i, (text, expected)) in cases.iter().enumerate() {
            let dir = temp_folder(&format!("bad{i}"), &[("robot0", text)]);
            let msg = read_folder(&dir).unwrap_err().to_string();
            std::fs::remove_dir_all(&dir).unwrap();
            assert!(msg.contains("measurements.csv: ") && msg.contains(expected), "{msg} lacks {expected}");
        }
    }

    #[test]
    fn reads_the_outdoor_experiment() {
        let Some(dir) = crate::data::data_path("posegraph/multirobot-kimera-outdoor") else {
            return;
        };
        let m = read_folder(&dir).unwrap();
        let robots: HashSet<u32> = m.iter().map(|x| x.robot_src).collect();
        assert_eq!(robots.len(), 6);
        let odometry = m.iter().filter(|x| x.is_known_inlier).count();
        // 1070 odometry rows; each of the 109 inter-robot loops appears in both robots' files but is kept once.
        assert_eq!(odometry, 1070);
        let inter = m.iter().filter(|x| x.robot_src != x.robot_dst).count();
        assert_eq!(inter, 109);
        assert!(m.iter().all(|x| x.is_known_inlier == (x.robot_src == x.robot_dst && x.pose_dst == x.pose_src + 1)));
    }
}
