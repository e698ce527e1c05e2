//! Microphone array geometry in the mic frame (x, y in the array plane, z up) and the far-field direct-path
//! model over the candidate azimuths.

use crate::error::{Result, SslError};

/// Positions of the microphones in metres, in the mic frame, in channel order. Any planar (horizontal) array of
/// two or more microphones; z is accepted but ignored by the far-field azimuth model (elevation 0).
#[derive(Debug, Clone, PartialEq)]
pub struct ArrayGeometry {
    positions: Vec<[f64; 3]>,
}

impl ArrayGeometry {
    pub fn new(positions: Vec<[f64; 3]>) -> Result<Self> {
        if positions.len() < 2 {
            return Err(SslError::Geometry(format!("need at least 2 microphones, got {}", positions.len())));
        }
        if let Some(p) = positions.iter().find(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(SslError::Geometry(format!("non-finite microphone position {p:?}")));
        }
        for i in 0..positions.len() {
            for j in i + 1..positions.len() {
                let (a, b) = (positions[i], positions[j]);
                let d = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
                // Below a millimetre the pair carries no azimuth information and makes the regression degenerate.
                if d < 1e-3 {
                    return Err(SslError::Geometry(format!(
                        "microphones {i} and {j} are {d:.2e} m apart in the array plane"
                    )));
                }
            }
        }
        Ok(Self { positions })
    }

    pub fn planar(xy: &[[f64; 2]]) -> Result<Self> {
        Self::new(xy.iter().map(|p| [p[0], p[1], 0.0]).collect())
    }

    /// A centre microphone plus `ring` microphones on a circle of `radius`, the first at `first_deg`
    /// (counter-clockwise from +x), then clockwise in equal steps: the Azure Kinect layout for ring = 6,
    /// radius = 0.04, first_deg = 90.
    pub fn centre_and_ring(ring: usize, radius: f64, first_deg: f64) -> Result<Self> {
        let mut p = vec![[0.0, 0.0, 0.0]];
        for i in 0..ring {
            let a = (first_deg - 360.0 * i as f64 / ring as f64).to_radians();
            p.push([radius * a.cos(), radius * a.sin(), 0.0]);
        }
        Self::new(p)
    }

    pub fn len(&self) -> usize {
        self.positions.len()
    }

    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }

    /// Microphone pairs (i, j), i < j, in the order used for features.
    pub fn pairs(&self) -> Vec<(usize, usize)> {
        let m = self.len();
        (0..m).flat_map(|i| (i + 1..m).map(move |j| (i, j))).collect()
    }

    /// tau_ij(az) = (p_i - p_j) . u(az) / c: how much later microphone j hears a far-field plane wave from
    /// azimuth `az_rad` than microphone i, so that X_j / X_i = exp(-j 2 pi f tau_ij).
    pub fn pair_delay(&self, i: usize, j: usize, az_rad: f64, speed_of_sound: f64) -> f64 {
        let (a, b) = (self.positions[i], self.positions[j]);
        ((a[0] - b[0]) * az_rad.cos() + (a[1] - b[1]) * az_rad.sin()) / speed_of_sound
    }

    /// Arrival time offset of microphone m relative to the array origin for a plane wave from `az_rad`
    /// (negative: the microphone hears it earlier).
    pub fn arrival_offset(&self, m: usize, az_rad: f64, speed_of_sound: f64) -> f64 {
        let p = self.positions[m];
        -(p[0] * az_rad.cos() + p[1] * az_rad.sin()) / speed_of_sound
    }
}

/// Candidate azimuths in degrees, evenly spaced over (-180, 180]: -180 + (d+1) 360/D.
pub fn candidate_azimuths_deg(directions: usize) -> Vec<f64> {
    (0..directions).map(|d| -180.0 + (d + 1) as f64 * 360.0 / directions as f64).collect()
}

/// Wrap an angle in degrees to (-180, 180].
pub fn wrap_deg(a: f64) -> f64 {
    let mut w = a.rem_euclid(360.0);
    if w > 180.0 {
        w -= 360.0;
    }
    w
}

/// Absolute angular difference in degrees, in [0, 180].
pub fn angle_diff_deg(a: f64, b: f64) -> f64 {
    wrap_deg(a - b).abs()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation() {
        assert!(ArrayGeometry::planar(&[[0.0, 0.0]]).is_err());
        assert!(ArrayGeometry::planar(&[[0.0, 0.0], [0.0, 0.0001]]).is_err());
        assert!(ArrayGeometry::planar(&[[0.0, 0.0], [f64::NAN, 0.0]]).is_err());
        let g = ArrayGeometry::centre_and_ring(6, 0.04, 90.0).unwrap();
        assert_eq!(g.len(), 7);
        assert_eq!(g.pairs().len(), 21);
        // Microphone 1 on +y, microphone 2 clockwise from it.
        assert!((g.positions()[1][1] - 0.04).abs() < 1e-15);
        assert!(g.positions()[2][0] > 0.0 && g.positions()[2][1] > 0.0);
    }

    #[test]
    fn azimuth_grid_and_wrapping() {
        let a = candidate_azimuths_deg(72);
        assert_eq!(a[0], -175.0);
        assert_eq!(a[71], 180.0);
        assert_eq!(wrap_deg(-180.0), 180.0);
        assert_eq!(wrap_deg(540.0), 180.0);
        assert!((angle_diff_deg(179.0, -179.0) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn delays_are_consistent() {
        let g = ArrayGeometry::planar(&[[0.0, 0.0], [0.1, 0.0]]).unwrap();
        // Source on +x: mic 1 (at x = 0.1) hears it 0.1/c earlier.
        let c = 343.0;
        assert!((g.arrival_offset(1, 0.0, c) + 0.1 / c).abs() < 1e-15);
        assert!(
            (g.pair_delay(0, 1, 0.0, c) - (g.arrival_offset(1, 0.0, c) - g.arrival_offset(0, 0.0, c))).abs() < 1e-15
        );
    }
}
