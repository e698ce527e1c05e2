//! Sound source azimuths to image columns (the paper's audio-visual data association).
//!
//! The paper warps camera pixels into the microphone frame with the extrinsic and the camera depth
//! (`x_M = pi(T pi^-1(x_C, D_C))`), finds where the azimuth ray meets that warped image, and takes the vertical
//! image line through it. Sources are more than 1 m away while the array sits 7.4 cm from the optical centre,
//! so one depth `D` for the whole line is enough: the source is the point on the mic-frame ray
//! `r (cos az, sin az, 0)` whose camera depth is `D`, and its column is the pinhole projection of that point.
//! The horizontal field of view is about 90 degrees but the array hears all around: a direction outside the
//! view maps to the left or right image border, on the side the direction lies.
//!
//! Azimuth is counter-clockwise from mic +x seen from above, so a larger azimuth is further left in the image.
//!
//! The paper sizes the region per robot type (10 degrees for the Spark, 20 for the manipulator) "because
//! large-sized moving targets obscure more pixels at the same distance". Here the region only says where to
//! look: [`obstacle_depth`] finds the nearest surface standing on the floor in its columns, and
//! [`super::segment`] grows the body itself from there.

use af_vo::Pinhole;
use nalgebra::{Isometry3, Point3, Vector3};

/// Where an azimuth falls in the image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Column {
    /// Column (pixels, 0 = centre of the leftmost pixel) of the vertical line through the source.
    Inside(f64),
    /// Outside the field of view, on the left (including behind-left).
    LeftBorder,
    /// Outside the field of view, on the right.
    RightBorder,
}

/// Column of a source at azimuth `azimuth_deg` (mic frame) seen at camera depth `depth` metres.
pub fn azimuth_to_column(azimuth_deg: f64, depth: f64, cam: &Pinhole, t_cam_mic: &Isometry3<f64>) -> Column {
    let Some(u) = azimuth_to_u(azimuth_deg, depth, cam, t_cam_mic) else {
        // Side of a direction that does not reach the view: where its ray heads laterally in the camera.
        let a = azimuth_deg.to_radians();
        let dir = t_cam_mic.rotation * Vector3::new(a.cos(), a.sin(), 0.0);
        return if dir.x < 0.0 { Column::LeftBorder } else { Column::RightBorder };
    };
    if u < -0.5 {
        Column::LeftBorder
    } else if u > cam.width as f64 - 0.5 {
        Column::RightBorder
    } else {
        Column::Inside(u)
    }
}

/// Column of the pinhole projection of a source at azimuth `azimuth_deg` and camera depth `depth`, not clipped
/// to the image (a source just outside the view gives a column beyond the border); `None` when the direction
/// never reaches that depth in front of the array (behind or beside the camera).
pub fn azimuth_to_u(azimuth_deg: f64, depth: f64, cam: &Pinhole, t_cam_mic: &Isometry3<f64>) -> Option<f64> {
    let a = azimuth_deg.to_radians();
    let dir = t_cam_mic.rotation * Vector3::new(a.cos(), a.sin(), 0.0);
    let origin = t_cam_mic * Point3::origin();
    // p(r) = origin + r dir; the source is where p_z = depth, in front of the array (r > 0).
    if dir.z <= 1e-9 {
        return None;
    }
    let r = (depth - origin.z) / dir.z;
    if r <= 0.0 {
        return None;
    }
    let p = origin + dir * r;
    Some(cam.fx * p.x / p.z + cam.cx)
}

/// An inclusive range of image columns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Band {
    pub u0: i64,
    pub u1: i64,
}

/// The vertical band covering an SSL obstacle region `[left_deg, right_deg]` around a peak at
/// `peak_deg` (af-ssl's convention: `left_deg <= peak_deg <= right_deg`, unwrapped). Parts of the region
/// outside the view extend the band to the border they leave by; a region entirely outside the view
/// becomes a strip `border_px` wide at the border on the peak's side (the paper's line at the border).
pub fn region_to_band(
    left_deg: f64,
    peak_deg: f64,
    right_deg: f64,
    depth: f64,
    cam: &Pinhole,
    t_cam_mic: &Isometry3<f64>,
    border_px: i64,
) -> Band {
    let w = cam.width as i64;
    let (lo, hi) = (left_deg.min(right_deg), left_deg.max(right_deg));
    // Sample the region finely enough that no pixel column is skipped inside the view (about 0.1 degree
    // per column for a 90 degree, 640 pixel camera; a coarser step would only matter for the ends).
    let steps = (((hi - lo) / 0.25).ceil() as usize).max(1);
    let mut cols: Vec<Column> = (0..=steps)
        .map(|k| azimuth_to_column(lo + (hi - lo) * k as f64 / steps as f64, depth, cam, t_cam_mic))
        .collect();
    cols.push(azimuth_to_column(peak_deg, depth, cam, t_cam_mic));
    let inside: Vec<f64> =
        cols.iter().filter_map(|c| if let Column::Inside(u) = c { Some(*u) } else { None }).collect();
    if inside.is_empty() {
        let strip = border_px.max(1);
        return match azimuth_to_column(peak_deg, depth, cam, t_cam_mic) {
            Column::RightBorder => Band { u0: w - strip, u1: w - 1 },
            _ => Band { u0: 0, u1: strip - 1 },
        };
    }
    let mut u0 = inside.iter().copied().fold(f64::INFINITY, f64::min).floor() as i64;
    let mut u1 = inside.iter().copied().fold(f64::NEG_INFINITY, f64::max).ceil() as i64;
    // A border counts only where the region leaves the view continuously (next to an inside sample), not
    // when it wraps around behind the camera to the other side.
    let n = steps + 1;
    for k in 0..n {
        let near_inside = (k > 0 && matches!(cols[k - 1], Column::Inside(_)))
            || (k + 1 < n && matches!(cols[k + 1], Column::Inside(_)));
        if !near_inside {
            continue;
        }
        match cols[k] {
            Column::LeftBorder => u0 = 0,
            Column::RightBorder => u1 = w - 1,
            Column::Inside(_) => {}
        }
    }
    Band { u0: u0.max(0), u1: u1.min(w - 1) }
}

/// Quantile of the depths in the column window taken as the obstacle's distance. The sounding body in front
/// is the nearest surface there, but the plain minimum would follow single noisy or flying pixels at depth
/// edges; a body covering at least this fraction of the window's non-floor pixels is found.
pub const NEAR_QUANTILE: f64 = 0.1;
/// Points less than this high above the floor (the base frame's z = 0 plane) are floor, not obstacle: a tilted
/// camera sees the floor within a metre or two in every column, nearer than most bodies standing on it.
/// Generous against depth noise and camera shake (millimetres to centimetres at these ranges).
pub const FLOOR_CLEARANCE: f64 = 0.1;
/// Fewest depth samples in the window for a distance estimate; fewer fall back to the frame-wide rule.
pub const MIN_DEPTH_SAMPLES: usize = 20;

/// What is known of the bodies behind SSL peaks before looking: up to `half_width` metres wide either side of
/// the source (it bounds how far a body is grown), standing on the floor of the robot's base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObstaclePrior {
    /// Horizontal half-width of the largest expected obstacle, metres.
    pub half_width: f64,
    /// Pose of the camera in the robot's base frame, whose z = 0 plane is the floor.
    pub t_base_cam: Isometry3<f64>,
    /// Valid depth range of the sensor, metres.
    pub depth_min: f64,
    pub depth_max: f64,
}

/// Height above the floor of camera-frame points: the base z of `t_base_cam * p`.
struct FloorHeight {
    row: Vector3<f64>,
    z0: f64,
}

impl FloorHeight {
    fn new(t_base_cam: &Isometry3<f64>) -> Self {
        Self {
            row: t_base_cam.rotation.to_rotation_matrix().matrix().row(2).transpose(),
            z0: t_base_cam.translation.vector.z,
        }
    }

    /// Whether pixel `(u, v)` at depth `z` (within the sensor range) is a point of a body standing on the floor.
    fn is_body(&self, cam: &Pinhole, prior: &ObstaclePrior, u: usize, v: usize, z: f64) -> bool {
        z >= prior.depth_min
            && z <= prior.depth_max
            && self.row.dot(&cam.backproject(u as f64, v as f64, z)) + self.z0 >= FLOOR_CLEARANCE
    }
}

/// Depth (metres) of the nearest body in the columns of `window`: the [`NEAR_QUANTILE`] of the valid depths
/// (within the sensor range) whose point lies at least [`FLOOR_CLEARANCE`] above the floor. Every second row
/// and column is sampled (the body spans tens of pixels). `None` with fewer than [`MIN_DEPTH_SAMPLES`].
pub fn obstacle_depth(depth: &[f32], cam: &Pinhole, window: Band, prior: &ObstaclePrior) -> Option<f64> {
    let (w, h) = (cam.width, cam.height);
    if depth.len() != w * h || window.u1 < 0 || window.u0 > w as i64 - 1 {
        return None;
    }
    let (u0, u1) = (window.u0.max(0) as usize, window.u1.min(w as i64 - 1) as usize);
    let floor = FloorHeight::new(&prior.t_base_cam);
    let mut zs: Vec<f64> = Vec::new();
    for v in (0..h).step_by(2) {
        for u in (u0..=u1).step_by(2) {
            let z = depth[v * w + u] as f64;
            if floor.is_body(cam, prior, u, v, z) {
                zs.push(z);
            }
        }
    }
    if zs.len() < MIN_DEPTH_SAMPLES {
        return None;
    }
    let k = ((zs.len() - 1) as f64 * NEAR_QUANTILE).round() as usize;
    Some(*zs.select_nth_unstable_by(k, f64::total_cmp).1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion};

    fn cam() -> Pinhole {
        Pinhole { width: 640, height: 480, fx: 318.0, fy: 318.0, cx: 319.5, cy: 239.5 }
    }

    /// Mic x (forward) -> camera z, mic y (left) -> camera -x, mic z (up) -> camera -y.
    fn r_cam_mic() -> UnitQuaternion<f64> {
        let m = Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
    }

    fn col(c: Column) -> f64 {
        match c {
            Column::Inside(u) => u,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn columns_without_offset_follow_the_tangent() {
        let t = Isometry3::from_parts(Translation3::identity(), r_cam_mic());
        let c = cam();
        // Straight ahead: the principal point.
        assert!((col(azimuth_to_column(0.0, 2.0, &c, &t)) - 319.5).abs() < 1e-9);
        // 30 degrees left: 319.5 - 318 tan 30 = 319.5 - 183.59739 = 135.90261.
        assert!((col(azimuth_to_column(30.0, 2.0, &c, &t)) - 135.902_614).abs() < 1e-5);
        // 45 degrees right: 319.5 + 318 = 637.5, still inside a 640 pixel image.
        assert!((col(azimuth_to_column(-45.0, 3.0, &c, &t)) - 637.5).abs() < 1e-9);
        // Beyond the field of view and behind: the border on the source's side.
        assert_eq!(azimuth_to_column(-50.0, 2.0, &c, &t), Column::RightBorder);
        assert_eq!(azimuth_to_column(50.0, 2.0, &c, &t), Column::LeftBorder);
        assert_eq!(azimuth_to_column(120.0, 2.0, &c, &t), Column::LeftBorder);
        assert_eq!(azimuth_to_column(-170.0, 2.0, &c, &t), Column::RightBorder);
        assert_eq!(azimuth_to_column(90.0, 2.0, &c, &t), Column::LeftBorder);
    }

    #[test]
    fn kinect_offset_by_hand() {
        // Array 2.5 cm above and 6.97 cm behind the camera (configs/azure_kinect.toml).
        let t = Isometry3::from_parts(Translation3::new(0.0, -0.025, -0.0697), r_cam_mic());
        let c = cam();
        // az 30, D = 2: dir = (-0.5, 0, 0.8660254); r = (2 + 0.0697) / 0.8660254 = 2.3898831;
        // x = -1.1949416; u = 319.5 + 318 * x / 2 = 129.50428.
        assert!((col(azimuth_to_column(30.0, 2.0, &c, &t)) - 129.504_28).abs() < 1e-4);
        // The offset is along the optical axis only, so straight ahead stays on the principal point.
        assert!((col(azimuth_to_column(0.0, 1.0, &c, &t)) - 319.5).abs() < 1e-9);
        // The same as the configuration file's quaternion.
        let dev: af_common::config::DeviceConfig =
            af_common::config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../configs/azure_kinect.toml")).unwrap();
        let tc = dev.t_cam_mic.to_isometry();
        let a = col(azimuth_to_column(30.0, 2.0, &c, &tc));
        assert!((a - 129.504_28).abs() < 1e-4, "{a}");
    }

    #[test]
    fn regions_become_bands() {
        let t = Isometry3::from_parts(Translation3::identity(), r_cam_mic());
        let c = cam();
        // [-10, 10] around 0: 319.5 -/+ 318 tan 10 = 263.43 .. 375.57.
        let b = region_to_band(-10.0, 0.0, 10.0, 2.0, &c, &t, 8);
        assert_eq!(b, Band { u0: 263, u1: 376 });
        // A region leaving the view on the left reaches the border.
        let b = region_to_band(35.0, 40.0, 70.0, 2.0, &c, &t, 8);
        assert_eq!(b.u0, 0);
        assert_eq!(b.u1, (319.5 - 318.0 * 35f64.to_radians().tan()).ceil() as i64);
        // Entirely behind on the right: a strip at the right border.
        assert_eq!(region_to_band(-150.0, -140.0, -130.0, 2.0, &c, &t, 8), Band { u0: 632, u1: 639 });
        // Straight behind, straddling 180: one strip, not the whole image.
        let b = region_to_band(170.0, 178.0, 190.0, 2.0, &c, &t, 8);
        assert_eq!(b, Band { u0: 0, u1: 7 });
        // A region wider than the view covers it all.
        assert_eq!(region_to_band(-80.0, 0.0, 80.0, 2.0, &c, &t, 8), Band { u0: 0, u1: 639 });
    }

    /// Camera 1.4 m above the floor looking horizontally along base +x (cam z -> base x, cam x -> base -y,
    /// cam y -> base -z).
    fn level_prior(half_width: f64) -> ObstaclePrior {
        let m = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
        let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m));
        ObstaclePrior {
            half_width,
            t_base_cam: Isometry3::from_parts(Translation3::new(0.0, 0.0, 1.4), r),
            depth_min: 0.5,
            depth_max: 5.5,
        }
    }

    /// A 5 m wall, the floor in front of it (depth 1.4 fy / (v - cy) below the horizon), and a body at depth
    /// `body_z` over columns 300..=339 from base height `body_top` m down to the floor.
    fn scene(body_z: f32, body_top: f64) -> Vec<f32> {
        let c = cam();
        let mut d = vec![0.0f32; c.width * c.height];
        for v in 0..c.height {
            let below = v as f64 - c.cy;
            let floor = if below > 0.0 { 1.4 * c.fy / below } else { f64::INFINITY };
            let top_v = c.cy + c.fy * (1.4 - body_top) / body_z as f64;
            for u in 0..c.width {
                let mut z = floor.min(5.0);
                if (300..=339).contains(&u) && v as f64 >= top_v && (body_z as f64) < floor {
                    z = body_z as f64;
                }
                d[v * c.width + u] = z as f32;
            }
        }
        d
    }

    #[test]
    fn obstacle_depth_is_the_near_body_not_the_background_or_floor() {
        let c = cam();
        let prior = level_prior(0.5);
        let window = Band { u0: 280, u1: 359 };
        // A tall body at 1.2 m covering half the window in front of the 5 m wall (the window's median).
        let near = scene(1.2, 3.0);
        let z = obstacle_depth(&near, &c, window, &prior).unwrap();
        assert!((z - 1.2).abs() < 1e-6, "{z}");
        // A 1.6 m tall body at 3 m: the floor in front of it (1.86 - 3 m, a fifth of the window's pixels) is
        // nearer, but lies on the floor plane.
        let far = scene(3.0, 1.6);
        let z = obstacle_depth(&far, &c, window, &prior).unwrap();
        assert!((z - 3.0).abs() < 1e-6, "{z}");
        // Without the floor test the floor would win: the same scene seen as if the floor were 2 m lower.
        let mut sunk = prior;
        sunk.t_base_cam.translation.vector.z = 3.4;
        let z = obstacle_depth(&far, &c, window, &sunk).unwrap();
        assert!(z < 2.9, "{z}");
        // No valid depth, or a window out of the image: no estimate.
        assert_eq!(obstacle_depth(&vec![0.0; 640 * 480], &c, window, &prior), None);
        assert_eq!(obstacle_depth(&near, &c, Band { u0: 700, u1: 720 }, &prior), None);
    }
}
