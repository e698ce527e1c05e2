//! SO(3) and SE(3) Lie-group helpers on nalgebra.
//!
//! # Conventions
//! - Poses are [`Isometry3<f64>`] named `T_a_b` (`t_a_b` in code): `p_a = T_a_b * p_b`. Composition is the
//!   nalgebra product, `t_a_c = t_a_b * t_b_c`; [`relative`] gives `T_a_b` from two poses in a common frame.
//! - An so(3) element is a rotation vector `phi = angle * axis` (rad); [`hat`] maps it to the skew matrix
//!   `[phi]x`, [`vee`] back. [`so3_log`] returns angles in `[0, pi]`.
//! - An se(3) element is the 6-vector `xi = [rho; phi]`: translation-like part `rho` first, rotation `phi`
//!   second. `exp(xi) = (exp(phi), J_l(phi) * rho)`, so `rho` equals the translation only for pure
//!   translations. This is the ordering of Sophus and Barfoot's book; GTSAM puts rotation first.
//! - Jacobians: [`so3_left_jacobian`] `J_l` satisfies `exp(phi + d) ~ exp(J_l(phi) d) exp(phi)`;
//!   [`so3_right_jacobian`] `J_r(phi) = J_l(-phi)` satisfies `exp(phi + d) ~ exp(phi) exp(J_r(phi) d)`.
//!   [`se3_adjoint`] is the 6x6 adjoint for the `[rho; phi]` ordering: `T exp(xi) = exp(Ad_T xi) T`.
//!
//! Every function is robust at and near angle 0 (Taylor series below a small threshold) and near pi
//! (quaternion-based logarithm, which never divides by `sin(angle)`).

use nalgebra::{Isometry3, Matrix3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};

/// Below this rotation angle (rad) the closed forms are replaced by Taylor series. The series are taken to
/// the order where the truncation error is far below f64 resolution at this angle.
const SMALL_ANGLE: f64 = 1e-4;

/// Skew-symmetric matrix `[v]x` with `[v]x w = v x w`.
pub fn hat(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Inverse of [`hat`]. For a matrix that is not exactly skew-symmetric this returns the vector of its
/// skew-symmetric part `(m - m^T) / 2`, the closest so(3) element in the Frobenius norm.
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)] - m[(1, 2)], m[(0, 2)] - m[(2, 0)], m[(1, 0)] - m[(0, 1)]) * 0.5
}

/// Exponential map so(3) -> SO(3): the rotation by `|phi|` rad about `phi / |phi|`.
pub fn so3_exp(phi: &Vector3<f64>) -> UnitQuaternion<f64> {
    let theta2 = phi.norm_squared();
    let theta = theta2.sqrt();
    let half = 0.5 * theta;
    // sin(theta/2) / theta, finite at 0.
    let k = if theta < SMALL_ANGLE { 0.5 - theta2 / 48.0 } else { half.sin() / theta };
    let w = half.cos();
    UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(w, k * phi.x, k * phi.y, k * phi.z))
}

/// Logarithm map SO(3) -> so(3). The angle of the result is in `[0, pi]`; at exactly pi either of the two
/// equivalent vectors may be returned.
pub fn so3_log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    // q and -q are the same rotation; the one with w >= 0 has half-angle in [0, pi/2].
    let (w, v) = if q.w < 0.0 { (-q.w, -q.imag()) } else { (q.w, q.imag()) };
    let n = v.norm();
    // atan2 is accurate everywhere, including n ~ 1, w ~ 0 (angle ~ pi), where acos(w) would not be.
    if n < SMALL_ANGLE {
        // 2 atan(n / w) / n = (2 / w) (1 - n^2 / (3 w^2) + ...), and w ~ 1 here.
        let w2 = w * w;
        v * (2.0 / w * (1.0 - n * n / (3.0 * w2)))
    } else {
        v * (2.0 * n.atan2(w) / n)
    }
}

/// Rotation angle of `q` in `[0, pi]` (rad).
pub fn so3_angle(q: &UnitQuaternion<f64>) -> f64 {
    let w = q.w.abs();
    2.0 * q.imag().norm().atan2(w)
}

/// Coefficients `(a, b)` of `I + a K + b K^2` (with `K = [phi]x`) for the left Jacobian of SO(3):
/// `a = (1 - cos t) / t^2`, `b = (t - sin t) / t^3`.
fn left_jacobian_coeffs(theta: f64) -> (f64, f64) {
    let t2 = theta * theta;
    if theta < SMALL_ANGLE {
        (0.5 - t2 / 24.0 + t2 * t2 / 720.0, 1.0 / 6.0 - t2 / 120.0 + t2 * t2 / 5040.0)
    } else {
        // 1 - cos t = 2 sin^2(t/2) avoids the cancellation that would cost ~8 digits near the threshold;
        // the cancellation in t - sin t is harmless because b multiplies K^2 = O(t^2).
        let s = (0.5 * theta).sin();
        (2.0 * s * s / t2, (theta - theta.sin()) / (t2 * theta))
    }
}

/// Coefficient `c` of `I - K / 2 + c K^2` for the inverse left Jacobian:
/// `c = 1 / t^2 - (1 + cos t) / (2 t sin t) = 1 / t^2 - cot(t / 2) / (2 t)`.
fn left_jacobian_inverse_coeff(theta: f64) -> f64 {
    let t2 = theta * theta;
    if theta < SMALL_ANGLE {
        1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0
    } else {
        // cot(t/2) form: finite at t = pi, where (1 + cos t) / sin t is 0/0.
        let half = 0.5 * theta;
        1.0 / t2 - half.cos() / (2.0 * theta * half.sin())
    }
}

/// Left Jacobian `J_l(phi)` of SO(3).
pub fn so3_left_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let k = hat(phi);
    let (a, b) = left_jacobian_coeffs(phi.norm());
    Matrix3::identity() + k * a + k * k * b
}

/// Inverse of [`so3_left_jacobian`]. Singular at angles `2 pi n` (n > 0); finite for all angles
/// [`so3_log`] returns.
pub fn so3_left_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let k = hat(phi);
    let c = left_jacobian_inverse_coeff(phi.norm());
    Matrix3::identity() - k * 0.5 + k * k * c
}

/// Right Jacobian `J_r(phi) = J_l(-phi)` of SO(3).
pub fn so3_right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    so3_left_jacobian(&-phi)
}

/// Inverse of [`so3_right_jacobian`].
pub fn so3_right_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    so3_left_jacobian_inverse(&-phi)
}

/// Exponential map se(3) -> SE(3) for `xi = [rho; phi]` (see the module conventions).
pub fn se3_exp(xi: &Vector6<f64>) -> Isometry3<f64> {
    let rho = xi.fixed_rows::<3>(0).into_owned();
    let phi = xi.fixed_rows::<3>(3).into_owned();
    let t = so3_left_jacobian(&phi) * rho;
    Isometry3::from_parts(Translation3::from(t), so3_exp(&phi))
}

/// Logarithm map SE(3) -> se(3), returning `[rho; phi]` with `|phi|` in `[0, pi]`.
pub fn se3_log(t: &Isometry3<f64>) -> Vector6<f64> {
    let phi = so3_log(&t.rotation);
    let rho = so3_left_jacobian_inverse(&phi) * t.translation.vector;
    Vector6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
}

/// Adjoint of `t` for the `[rho; phi]` ordering: `[[R, [t]x R], [0, R]]`, so that
/// `t * se3_exp(xi) = se3_exp(se3_adjoint(t) * xi) * t`.
pub fn se3_adjoint(t: &Isometry3<f64>) -> Matrix6<f64> {
    let r = t.rotation.to_rotation_matrix().into_inner();
    let tr = hat(&t.translation.vector) * r;
    let mut ad = Matrix6::zeros();
    ad.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    ad.fixed_view_mut::<3, 3>(0, 3).copy_from(&tr);
    ad.fixed_view_mut::<3, 3>(3, 3).copy_from(&r);
    ad
}

/// `T_a_b = T_w_a^-1 * T_w_b`: pose of frame `b` in frame `a`, given both in a common frame `w`.
pub fn relative(t_w_a: &Isometry3<f64>, t_w_b: &Isometry3<f64>) -> Isometry3<f64> {
    t_w_a.inv_mul(t_w_b)
}

/// Shortest-path spherical interpolation of rotations: `a` at `s = 0`, `b` at `s = 1`. Unlike
/// `UnitQuaternion::slerp` this is defined for every pair, including rotations 180 degrees apart
/// (where one of the two shortest paths is chosen).
pub fn slerp(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>, s: f64) -> UnitQuaternion<f64> {
    let delta = so3_log(&(a.inverse() * b));
    a * so3_exp(&(delta * s))
}

/// Pose interpolation the way trajectory tools (TUM scripts, evo) do it: slerp on the rotation and linear
/// interpolation of the translation, independently. `s` in `[0, 1]` between `t_w_a` and `t_w_b`; values
/// outside extrapolate.
pub fn interpolate(t_w_a: &Isometry3<f64>, t_w_b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let rotation = slerp(&t_w_a.rotation, &t_w_b.rotation, s);
    let translation = t_w_a.translation.vector.lerp(&t_w_b.translation.vector, s);
    Isometry3::from_parts(Translation3::from(translation), rotation)
}

/// Geodesic (screw-motion) interpolation on SE(3): `t_w_a * exp(s * log(t_w_a^-1 * t_w_b))`, i.e. constant
/// body-frame twist. The rotation path equals [`interpolate`]'s; the translation follows a helix.
pub fn interpolate_geodesic(t_w_a: &Isometry3<f64>, t_w_b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let xi = se3_log(&relative(t_w_a, t_w_b));
    t_w_a * se3_exp(&(xi * s))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn rot_err(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        so3_angle(&(a.inverse() * b))
    }

    fn pose_err(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
        (rot_err(&a.rotation, &b.rotation), (a.translation.vector - b.translation.vector).norm())
    }

    fn unit_vec() -> impl Strategy<Value = Vector3<f64>> {
        (-1.0..1.0f64, -1.0..1.0f64, -1.0..1.0f64)
            .prop_filter("non-zero", |(x, y, z)| x * x + y * y + z * z > 1e-6)
            .prop_map(|(x, y, z)| Vector3::new(x, y, z).normalize())
    }

    /// Angles concentrated on the hard cases: tiny, around the series threshold, and close to pi.
    fn angle() -> impl Strategy<Value = f64> {
        prop_oneof![
            0.0..PI,
            (1e-12..1e-3f64),
            (0.5e-4..2e-4f64),
            (0.0..1e-6f64).prop_map(|e| PI - e),
            Just(0.0),
            Just(PI),
        ]
    }

    fn pose() -> impl Strategy<Value = Isometry3<f64>> {
        (unit_vec(), angle(), -10.0..10.0f64, -10.0..10.0f64, -10.0..10.0f64).prop_map(|(ax, a, x, y, z)| {
            Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_scaled_axis(ax * a))
        })
    }

    /// Central-difference Jacobian of `f` at `x`.
    fn numeric_jacobian(f: impl Fn(&Vector3<f64>) -> Vector3<f64>, x: &Vector3<f64>) -> Matrix3<f64> {
        let h = 1e-6;
        let mut j = Matrix3::zeros();
        for k in 0..3 {
            let mut d = Vector3::zeros();
            d[k] = h;
            j.set_column(k, &((f(&(x + d)) - f(&(x - d))) / (2.0 * h)));
        }
        j
    }

    #[test]
    fn hat_vee_and_cross_product() {
        let v = Vector3::new(0.3, -1.2, 2.5);
        let w = Vector3::new(-0.7, 0.1, 0.4);
        assert!((hat(&v) * w - v.cross(&w)).norm() < 1e-15);
        assert_eq!(vee(&hat(&v)), v);
        // vee takes the skew part of a general matrix.
        let m = hat(&v) + Matrix3::new(1.0, 2.0, 3.0, 2.0, 5.0, 6.0, 3.0, 6.0, 9.0);
        assert!((vee(&m) - v).norm() < 1e-15);
    }

    #[test]
    fn so3_exp_matches_nalgebra_and_known_rotations() {
        let q = so3_exp(&Vector3::new(0.0, 0.0, PI / 2.0));
        assert!((q * Vector3::x() - Vector3::y()).norm() < 1e-15);
        for phi in [Vector3::new(0.1, -0.2, 0.3), Vector3::new(1e-9, 0.0, 2e-9), Vector3::new(3.0, 0.1, -0.2)] {
            assert!(rot_err(&so3_exp(&phi), &UnitQuaternion::from_scaled_axis(phi)) < 1e-15);
            assert!((so3_exp(&phi).norm() - 1.0).abs() < 1e-15);
        }
        assert_eq!(so3_exp(&Vector3::zeros()), UnitQuaternion::identity());
        assert_eq!(so3_log(&UnitQuaternion::identity()), Vector3::zeros());
    }

    #[test]
    fn so3_log_near_pi_and_sign_of_quaternion() {
        let axis = Vector3::new(1.0, 2.0, -2.0) / 3.0;
        for eps in [0.0, 1e-12, 1e-8, 1e-4] {
            let phi = axis * (PI - eps);
            let q = so3_exp(&phi);
            let back = so3_log(&q);
            assert!((back - phi).norm() < 1e-12, "eps {eps}: {back:?} vs {phi:?}");
            // The negated quaternion is the same rotation and must give the same vector.
            let neg = UnitQuaternion::new_unchecked(-q.into_inner());
            assert!((so3_log(&neg) - phi).norm() < 1e-12);
        }
        // Just past pi the log wraps to the short way round.
        let q = so3_exp(&(axis * (PI + 1e-3)));
        assert!((so3_log(&q) + axis * (PI - 1e-3)).norm() < 1e-12);
    }

    proptest! {
        #[test]
        fn so3_log_exp_round_trip(ax in unit_vec(), a in angle()) {
            let phi = ax * a;
            let back = so3_log(&so3_exp(&phi));
            if a < PI - 1e-6 {
                prop_assert!((back - phi).norm() < 1e-12, "{back:?} vs {phi:?}");
            } else {
                // At pi, phi and -phi are the same rotation.
                prop_assert!((back - phi).norm().min((back + phi).norm()) < 1e-9);
            }
        }

        #[test]
        fn se3_exp_log_round_trip(t in pose()) {
            let xi = se3_log(&t);
            prop_assert!(xi.fixed_rows::<3>(3).norm() <= PI + 1e-12);
            let back = se3_exp(&xi);
            let (er, et) = pose_err(&t, &back);
            prop_assert!(er < 1e-12, "rotation error {er}");
            prop_assert!(et < 1e-9, "translation error {et}");
        }

        #[test]
        fn se3_adjoint_identity(t in pose(), r in -1.0..1.0f64, p in -1.0..1.0f64) {
            let xi = Vector6::new(r, 0.5 * r, -p, 0.3 * p, -0.2 * r, 0.4);
            let lhs = t * se3_exp(&xi);
            let rhs = se3_exp(&(se3_adjoint(&t) * xi)) * t;
            let (er, et) = pose_err(&lhs, &rhs);
            prop_assert!(er < 1e-12 && et < 1e-10, "{er} {et}");
        }

        #[test]
        fn interpolation_endpoints_and_midpoint(a in pose(), b in pose()) {
            for f in [interpolate, interpolate_geodesic] {
                let (er0, et0) = pose_err(&f(&a, &b, 0.0), &a);
                let (er1, et1) = pose_err(&f(&a, &b, 1.0), &b);
                prop_assert!(er0 < 1e-12 && et0 < 1e-12);
                prop_assert!(er1 < 1e-9 && et1 < 1e-9, "{er1} {et1}");
                // Midpoint rotation is equidistant from both ends, half the total angle.
                let m = f(&a, &b, 0.5);
                let total = rot_err(&a.rotation, &b.rotation);
                prop_assert!((rot_err(&a.rotation, &m.rotation) - 0.5 * total).abs() < 1e-9);
                prop_assert!((rot_err(&m.rotation, &b.rotation) - 0.5 * total).abs() < 1e-9);
            }
            let m = interpolate(&a, &b, 0.5);
            let mid = (a.translation.vector + b.translation.vector) * 0.5;
            prop_assert!((m.translation.vector - mid).norm() < 1e-12);
        }
    }

    #[test]
    fn jacobians_match_numeric_derivatives() {
        let phis = [
            Vector3::new(0.3, -0.5, 0.8),
            Vector3::new(1e-5, 2e-5, -1e-5),
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1.0, 1.0, 1.0).normalize() * (PI - 1e-3),
            Vector3::new(2.0, -0.4, 0.1),
        ];
        for phi in phis {
            // Left: exp(phi + d) exp(phi)^-1 = exp(J_l d).
            let q0 = so3_exp(&phi);
            let jl_num = numeric_jacobian(|d| so3_log(&(so3_exp(&(phi + d)) * q0.inverse())), &Vector3::zeros());
            let jl = so3_left_jacobian(&phi);
            assert!((jl - jl_num).norm() < 1e-8, "J_l at {phi:?}: {jl} vs {jl_num}");
            // Right: exp(phi)^-1 exp(phi + d) = exp(J_r d).
            let jr_num = numeric_jacobian(|d| so3_log(&(q0.inverse() * so3_exp(&(phi + d)))), &Vector3::zeros());
            assert!((so3_right_jacobian(&phi) - jr_num).norm() < 1e-8);
            // Inverses.
            assert!((so3_left_jacobian_inverse(&phi) * jl - Matrix3::identity()).norm() < 1e-12);
            assert!((so3_right_jacobian_inverse(&phi) * so3_right_jacobian(&phi) - Matrix3::identity()).norm() < 1e-12);
        }
    }

    #[test]
    fn series_and_closed_forms_agree_at_threshold() {
        // Either side of the switch the Jacobians and maps must agree to rounding.
        let axis = Vector3::new(0.6, -0.8, 0.0);
        let lo = axis * (SMALL_ANGLE * (1.0 - 1e-12));
        let hi = axis * (SMALL_ANGLE * (1.0 + 1e-12));
        let d = hi - lo;
        assert!((so3_left_jacobian(&lo) - so3_left_jacobian(&hi)).norm() < 2e-15);
        assert!((so3_left_jacobian_inverse(&lo) - so3_left_jacobian_inverse(&hi)).norm() < 2e-15);
        assert!((so3_log(&so3_exp(&hi)) - so3_log(&so3_exp(&lo)) - d).norm() < 1e-18);
        // At pi the inverse-Jacobian coefficient is 1 / pi^2 exactly (cot(pi/2) = 0).
        assert!((left_jacobian_inverse_coeff(PI) - 1.0 / (PI * PI)).abs() < 1e-15);
    }

    #[test]
    fn se3_exp_of_pure_translation_and_rotation() {
        let xi = Vector6::new(1.0, 2.0, 3.0, 0.0, 0.0, 0.0);
        let t = se3_exp(&xi);
        assert_eq!(t.translation.vector, Vector3::new(1.0, 2.0, 3.0));
        assert_eq!(t.rotation, UnitQuaternion::identity());
        // A quarter turn about z with rho along x moves along a circular arc: t = J_l rho.
        let xi = Vector6::new(PI / 2.0, 0.0, 0.0, 0.0, 0.0, PI / 2.0);
        let t = se3_exp(&xi);
        assert!((t.translation.vector - Vector3::new(1.0, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn relative_pose_naming() {
        let t_w_a = Isometry3::from_parts(Translation3::new(1.0, 0.0, 0.0), so3_exp(&Vector3::new(0.0, 0.0, 0.3)));
        let t_a_b = Isometry3::from_parts(Translation3::new(0.0, 2.0, 0.5), so3_exp(&Vector3::new(0.1, 0.0, 0.0)));
        let t_w_b = t_w_a * t_a_b;
        let (er, et) = pose_err(&relative(&t_w_a, &t_w_b), &t_a_b);
        assert!(er < 1e-15 && et < 1e-15);
    }
}
