//! Least-squares alignment of corresponding 3D point sets (Umeyama 1991), as evo does it.
//!
//! Given points `src[i]` (e.g. estimated positions, frame `est`) and `dst[i]` (ground truth, frame `ref`),
//! [`umeyama`] finds the similarity `S_ref_est = (R, t, s)` minimising `sum |dst_i - (s R src_i + t)|^2`,
//! with `s = 1` unless scale is requested. The computation follows `evo.core.geometry.umeyama_alignment`:
//! means, variance of `src`, cross-covariance `Sigma = 1/n sum (dst_i - mu_dst)(src_i - mu_src)^T`, its SVD
//! `U D V^T`, the sign matrix `S = diag(1, 1, det(U) det(V))` that turns a reflection into the closest
//! rotation, `R = U S V^T`, `s = trace(D S) / var(src)`, `t = mu_dst - s R mu_src`.

use nalgebra::{DMatrix, Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Why an alignment could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AlignError {
    /// The two sets differ in length.
    #[error("point sets differ in length: {src} source points, {dst} target points")]
    LengthMismatch { src: usize, dst: usize },
    /// Fewer than three correspondences cannot fix a rotation.
    #[error("alignment needs at least 3 point pairs, got {0}")]
    TooFewPoints(usize),
    /// A coordinate is NaN or infinite.
    #[error("point {index} has a non-finite coordinate")]
    NonFinite { index: usize },
    /// All points coincide or lie on one line, so the rotation is not determined.
    #[error(
        "degenerate point configuration (cross-covariance rank below 2: singular values {singular_values:?}); \
         points coincide or are collinear"
    )]
    Degenerate { singular_values: [f64; 3] },
}

/// A similarity transform `p -> scale * rotation * p + translation`, the result of [`umeyama`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3 {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
    /// Positive; 1 for rigid alignment.
    pub scale: f64,
}

impl Sim3 {
    pub fn identity() -> Self {
        Self { rotation: Rotation3::identity(), translation: Vector3::zeros(), scale: 1.0 }
    }

    /// Maps a point: `s R p + t`.
    pub fn transform_point(&self, p: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.rotation * p.coords * self.scale + self.translation)
    }

    /// Maps a pose `T_est_x` to `T_ref_x`: the rotation is pre-multiplied by `R` and the position mapped as
    /// a point, which is how evo applies a Sim(3) alignment (scale the trajectory, then transform it).
    pub fn transform_pose(&self, t_est_x: &Isometry3<f64>) -> Isometry3<f64> {
        let rotation = UnitQuaternion::from_rotation_matrix(&self.rotation) * t_est_x.rotation;
        let position = self.transform_point(&Point3::from(t_est_x.translation.vector));
        Isometry3::from_parts(Translation3::from(position.coords), rotation)
    }

    /// The rigid part `(R, t)` (the scale dropped).
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.translation),
            UnitQuaternion::from_rotation_matrix(&self.rotation),
        )
    }

    /// The 4x4 matrix `[[s R, t], [0, 1]]`.
    pub fn to_homogeneous(&self) -> nalgebra::Matrix4<f64> {
        let mut m = nalgebra::Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&(self.rotation.matrix() * self.scale));
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }
}

impl Default for Sim3 {
    fn default() -> Self {
        Self::identity()
    }
}

/// Relative threshold on the second singular value of the cross-covariance below which the configuration
/// counts as collinear. evo only tests against machine epsilon in absolute terms (units m^2), which
/// misses collinear sets far from the origin's unit scale; this relative test keeps the decision
/// independent of units while rejecting only sets whose rotation is determined to worse than ~1e-6 rad.
const RELATIVE_RANK_TOL: f64 = 1e-12;

/// Umeyama alignment of `src` onto `dst` (see the module docs); `with_scale` also estimates the scale.
pub fn umeyama(src: &[Point3<f64>], dst: &[Point3<f64>], with_scale: bool) -> Result<Sim3, AlignError> {
    if src.len() != dst.len() {
        return Err(AlignError::LengthMismatch { src: src.len(), dst: dst.len() });
    }
    let n = src.len();
    if n < 3 {
        return Err(AlignError::TooFewPoints(n));
    }
    if let Some(index) =
        src.iter().zip(dst).position(|(a, b)| !a.coords.iter().chain(b.coords.iter()).all(|v| v.is_finite()))
    {
        return Err(AlignError::NonFinite { index });
    }

    let inv_n = 1.0 / n as f64;
    let mean_src = src.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) * inv_n;
    let mean_dst = dst.iter().fold(Vector3::zeros(), |acc, p| acc + p.coords) * inv_n;
    let mut var_src = 0.0;
    let mut cov = Matrix3::zeros();
    for (a, b) in src.iter().zip(dst) {
        let da = a.coords - mean_src;
        let db = b.coords - mean_dst;
        var_src += da.norm_squared();
        cov += db * da.transpose();
    }
    var_src *= inv_n;
    cov *= inv_n;

    // The general (bidiagonalisation) SVD, not nalgebra's 3x3 special case, which goes through the
    // eigenvectors of Sigma^T Sigma and so squares the condition number: the rank test and the
    // reflection sign need the small singular values accurate.
    let svd = DMatrix::from_column_slice(3, 3, cov.as_slice()).svd(true, true);
    let d_raw = [svd.singular_values[0], svd.singular_values[1], svd.singular_values[2]];
    // Both factors were requested, so they are present; a missing one is reported, not unwrapped.
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(AlignError::Degenerate { singular_values: d_raw });
    };
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| d_raw[j].total_cmp(&d_raw[i]));
    let d = order.map(|i| d_raw[i]);
    let u = Matrix3::from_fn(|r, c| u[(r, order[c])]);
    let v_t = Matrix3::from_fn(|r, c| v_t[(order[r], c)]);

    let rank = d.iter().filter(|&&x| x > f64::EPSILON).count();
    if rank < 2 || d[1] <= RELATIVE_RANK_TOL * d[0] {
        return Err(AlignError::Degenerate { singular_values: d });
    }

    let mut s = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        s.z = -1.0;
    }
    let r = u * Matrix3::from_diagonal(&s) * v_t;
    let scale = if with_scale { (d[0] * s.x + d[1] * s.y + d[2] * s.z) / var_src } else { 1.0 };
    let translation = mean_dst - r * mean_src * scale;
    Ok(Sim3 { rotation: Rotation3::from_matrix_unchecked(r), translation, scale })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::se3::so3_exp;
    use proptest::prelude::*;

    /// Frobenius distance of rotation matrices; unlike `angle_to` (acos of the trace) it resolves
    /// differences far below 1e-8.
    fn rot_dist(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
        (a.matrix() - b.matrix()).norm()
    }

    fn cloud(seed: u64, n: usize) -> Vec<Point3<f64>> {
        // Deterministic, well-spread points (a scrambled lattice walk), independent of any RNG crate.
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        let mut next = move || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        (0..n).map(|_| Point3::new(3.0 * next(), 2.0 * next(), next())).collect()
    }

    fn truth() -> Sim3 {
        Sim3 {
            rotation: so3_exp(&Vector3::new(0.4, -1.1, 2.3)).to_rotation_matrix(),
            translation: Vector3::new(1.5, -2.0, 0.25),
            scale: 2.5,
        }
    }

    #[test]
    fn recovers_similarity_exactly() {
        let src = cloud(1, 50);
        let s = truth();
        let dst: Vec<_> = src.iter().map(|p| s.transform_point(p)).collect();
        let est = umeyama(&src, &dst, true).unwrap();
        assert!((est.scale - s.scale).abs() < 1e-12);
        assert!(rot_dist(&est.rotation, &s.rotation) < 1e-12);
        assert!((est.translation - s.translation).norm() < 1e-12);
        assert!((est.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rigid_alignment_keeps_unit_scale() {
        let src = cloud(2, 20);
        let s = Sim3 { scale: 1.0, ..truth() };
        let dst: Vec<_> = src.iter().map(|p| s.transform_point(p)).collect();
        let est = umeyama(&src, &dst, false).unwrap();
        assert_eq!(est.scale, 1.0);
        assert!(rot_dist(&est.rotation, &s.rotation) < 1e-12);
        assert!((est.translation - s.translation).norm() < 1e-12);
        // Without scale estimation a scaled target still gives the right rotation, at unit scale.
        let dst_scaled: Vec<_> = src.iter().map(|p| truth().transform_point(p)).collect();
        let est = umeyama(&src, &dst_scaled, false).unwrap();
        assert_eq!(est.scale, 1.0);
        assert!(rot_dist(&est.rotation, &truth().rotation) < 1e-12);
    }

    #[test]
    fn noisy_alignment_is_least_squares() {
        let src = cloud(3, 200);
        let noise = cloud(4, 200);
        let s = truth();
        let dst: Vec<_> = src.iter().zip(&noise).map(|(p, e)| s.transform_point(p) + e.coords * 0.01).collect();
        let est = umeyama(&src, &dst, true).unwrap();
        let cost = |t: &Sim3| src.iter().zip(&dst).map(|(a, b)| (t.transform_point(a) - b).norm_squared()).sum::<f64>();
        let c0 = cost(&est);
        assert!(rot_dist(&est.rotation, &s.rotation) < 1e-2 && (est.scale - s.scale).abs() < 1e-2);
        // The optimum: any small perturbation increases the cost.
        for k in 0..7 {
            let mut t = est;
            let h = 1e-5;
            match k {
                0..=2 => t.translation[k] += h,
                3..=5 => {
                    let mut w = Vector3::zeros();
                    w[k - 3] = h;
                    t.rotation = so3_exp(&w).to_rotation_matrix() * t.rotation;
                }
                _ => t.scale += h,
            }
            assert!(cost(&t) > c0, "perturbation {k} lowered the cost");
        }
    }

    #[test]
    fn reflection_is_turned_into_the_best_rotation() {
        // Target is a mirror image of a planar-ish set: the unconstrained optimum is a reflection, which
        // the sign matrix must turn into a proper rotation (det = +1).
        let src = cloud(5, 30);
        let mirror = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        let dst: Vec<_> = src.iter().map(|p| Point3::from(mirror * p.coords)).collect();
        let est = umeyama(&src, &dst, true).unwrap();
        assert!((est.rotation.matrix().determinant() - 1.0).abs() < 1e-12);
        // The fit is a rotation, not the reflection, so it leaves a residual.
        let res: f64 = src.iter().zip(&dst).map(|(a, b)| (est.transform_point(a) - b).norm_squared()).sum();
        assert!(res > 1e-3);
        // For points in the z = 0 plane the mirror is invisible and the result must be exact (identity).
        let flat: Vec<_> = src.iter().map(|p| Point3::new(p.x, p.y, 0.0)).collect();
        let flat_mirror: Vec<_> = flat.iter().map(|p| Point3::from(mirror * p.coords)).collect();
        let est = umeyama(&flat, &flat_mirror, false).unwrap();
        assert!(rot_dist(&est.rotation, &Rotation3::identity()) < 1e-12);
        assert!(est.translation.norm() < 1e-12);
    }

    #[test]
    fn rejects_bad_inputs() {
        let p = cloud(6, 5);
        assert_eq!(umeyama(&p, &p[..4], false), Err(AlignError::LengthMismatch { src: 5, dst: 4 }));
        assert_eq!(umeyama(&p[..2], &p[..2], false), Err(AlignError::TooFewPoints(2)));
        let same = vec![Point3::new(1.0, 2.0, 3.0); 10];
        assert!(matches!(umeyama(&same, &same, true), Err(AlignError::Degenerate { .. })));
        // Collinear points far from the unit scale: the relative rank test must catch them.
        let line: Vec<_> = (0..10).map(|i| Point3::new(1e4 + 7.0 * i as f64, 3e4 + 3.0 * i as f64, -2e4)).collect();
        let line2: Vec<_> = line.iter().map(|p| truth().transform_point(p)).collect();
        assert!(matches!(umeyama(&line, &line2, false), Err(AlignError::Degenerate { .. })));
        let mut bad = p.clone();
        bad[3].y = f64::NAN;
        assert_eq!(umeyama(&bad, &p, false), Err(AlignError::NonFinite { index: 3 }));
    }

    proptest! {
        #[test]
        fn recovers_random_transforms(seed in 0u64..10_000, ax in -3.0..3.0f64, ay in -3.0..3.0f64,
                                      az in -3.0..3.0f64, scale in 0.01..100.0f64) {
            let src = cloud(seed, 10);
            let s = Sim3 {
                rotation: so3_exp(&Vector3::new(ax, ay, az)).to_rotation_matrix(),
                translation: Vector3::new(ax * 10.0, -ay, az * 100.0),
                scale,
            };
            let dst: Vec<_> = src.iter().map(|p| s.transform_point(p)).collect();
            let est = umeyama(&src, &dst, true).unwrap();
            prop_assert!((est.scale / s.scale - 1.0).abs() < 1e-10);
            prop_assert!(rot_dist(&est.rotation, &s.rotation) < 1e-10);
            for (a, b) in src.iter().zip(&dst) {
                prop_assert!((est.transform_point(a) - b).norm() < 1e-9 * (1.0 + b.coords.norm()));
            }
        }
    }

    #[test]
    fn transform_pose_matches_point_map() {
        let s = truth();
        let t = Isometry3::from_parts(Translation3::new(0.3, 0.2, -1.0), so3_exp(&Vector3::new(0.1, 0.2, 0.3)));
        let mapped = s.transform_pose(&t);
        let p = Point3::from(t.translation.vector);
        assert!((mapped.translation.vector - s.transform_point(&p).coords).norm() < 1e-12);
        let r = s.rotation * t.rotation.to_rotation_matrix();
        assert!(rot_dist(&mapped.rotation.to_rotation_matrix(), &r) < 1e-12);
        let h = s.to_homogeneous() * p.to_homogeneous();
        assert!((h.xyz() - s.transform_point(&p).coords).norm() < 1e-12);
    }
}
