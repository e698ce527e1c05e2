//! Pinhole projection of the colour camera (images are undistorted: the simulator renders pinhole images and
//! the 7-Scenes / TUM frames are used as is).

use af_common::config::CameraIntrinsics;
use nalgebra::{Vector2, Vector3};

/// Pinhole camera in pixels; `(0, 0)` is the centre of the top-left pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pinhole {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    pub fn from_intrinsics(k: &CameraIntrinsics) -> Self {
        Self { width: k.width as usize, height: k.height as usize, fx: k.fx, fy: k.fy, cx: k.cx, cy: k.cy }
    }

    /// Pixel of a camera-frame point; `None` behind (or on) the image plane.
    #[inline]
    pub fn project(&self, p: &Vector3<f64>) -> Option<Vector2<f64>> {
        (p.z > 1e-9).then(|| Vector2::new(self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Camera-frame point at depth `z` (along the optical axis, as depth images store it) seen at pixel (u, v).
    #[inline]
    pub fn backproject(&self, u: f64, v: f64, z: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z)
    }

    /// Whether a pixel position lies inside the image, at least `border` pixels from its edges.
    #[inline]
    pub fn contains(&self, uv: &Vector2<f64>, border: f64) -> bool {
        uv.x >= border
            && uv.y >= border
            && uv.x <= self.width as f64 - 1.0 - border
            && uv.y <= self.height as f64 - 1.0 - border
    }
}
