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
    let a = azimuth_deg.to_radians();
    let dir = t_cam_mic.rotation * Vector3::new(a.cos(), a.sin(), 0.0);
    let origin = t_cam_mic * Point3::origin();
    // Side of a direction that does not reach the view: where its ray heads laterally in the camera.
    let side = if dir.x < 0.0 { Column::LeftBorder } else { Column::RightBorder };
    // p(r) = origin + r dir; the source is where p_z = depth, in front of the array (r > 0).
    if dir.z <= 1e-9 {
        return side;
    }
    let r = (depth - origin.z) / dir.z;
    if r <= 0.0 {
        return side;
    }
    let p = origin + dir * r;
    let u = cam.fx * p.x / p.z + cam.cx;
    if u < -0.5 {
        Column::LeftBorder
    } else if u > cam.width as f64 - 0.5 {
        Column::RightBorder
    } else {
        Column::Inside(u)
    }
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
    let mut cols: Vec<Column> = (0..=steps).map(|k| azimuth_to_column(lo + (hi - lo) * k as f64 / steps as f64, depth, cam, t_cam_mic)).collect();
    cols.push(azimuth_to_column(peak_deg, depth, cam, t_cam_mic));
    let inside: Vec<f64> = cols.iter().filter_map(|c| if let Column::Inside(u) = c { Some(*u) } else { None }).collect();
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
        let near_inside = (k > 0 && matches!(cols[k - 1], Column::Inside(_))) || (k + 1 < n && matches!(cols[k + 1], Column::Inside(_)));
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
}
