//! Poses as optimisation variables: retraction, edge errors and their analytic Jacobians.
//!
//! Tangent vectors are ordered translation first, then rotation, as g2o orders information matrices, so file
//! information matrices are used unchanged. A pose is updated on the right with the group exponential,
//! `X <- X * Exp([rho; phi])` (as GTSAM does: large steps follow screw motions, which converges in fewer
//! iterations on big graphs than updating rotation and translation separately). SE(3) conventions and helpers
//! are those of `af_common::se3`. The edge error of `i -> j` with measurement `Z = T_i_j` is a function of
//! `E = Z^-1 * X_i^-1 * X_j` (identity when the measurement is met exactly).

use af_common::se3::{self, hat};
use nalgebra::{
    Complex, Isometry2, Isometry3, Matrix2, Matrix3, Matrix6, SMatrix, SVector, UnitComplex, UnitQuaternion, Vector2,
    Vector6,
};

/// How an edge error is computed from `E = Z^-1 X_i^-1 X_j`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ErrorModel {
    /// The Lie-group logarithm `Log(E)` of SE(3) or SE(2): GTSAM's `BetweenFactor` error with its default
    /// (exponential-map) charts. Minimising it with the file's information matrices gives GTSAM's optimum.
    #[default]
    Geodesic,
    /// g2o's error: SE(3) `[translation of E; vector part of its unit quaternion with w >= 0]`
    /// (`EdgeSE3`), SE(2) `[x, y, theta]` of `E` (`EdgeSE2`). Its chi2 is what g2o reports.
    G2o,
}

/// A pose type the optimiser can work with; `D` is the tangent dimension.
pub trait GraphPose<const D: usize>: Copy + std::fmt::Debug + PartialEq + Send + Sync + 'static {
    fn identity() -> Self;
    /// `self * other`.
    fn compose(&self, other: &Self) -> Self;
    fn inverse(&self) -> Self;
    /// `self * Exp(delta)` with the group exponential, `delta = [rho; phi]`.
    fn retract(&self, delta: &SVector<f64, D>) -> Self;
    /// Error of an edge with inverse measurement `z_inv = Z^-1` between poses `x_i` and `x_j`.
    fn error(model: ErrorModel, z_inv: &Self, x_i: &Self, x_j: &Self) -> SVector<f64, D>;
    /// Error and its Jacobians with respect to right perturbations of `x_i` and `x_j`.
    fn linearize(model: ErrorModel, z_inv: &Self, x_i: &Self, x_j: &Self) -> Linearization<D>;
}

/// An edge error linearised at the current poses. The Jacobians share a factor: perturbing `X_j` perturbs
/// `E` on the right, so `d e / d xi_j = J_E`; perturbing `X_i` perturbs `E` by `-Ad(D^-1)` (`D = X_i^-1 X_j`),
/// so `d e / d xi_i = -J_E Ad(D^-1)`. Keeping the two factors lets the normal equations be formed with fewer
/// products.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Linearization<const D: usize> {
    pub error: SVector<f64, D>,
    /// `d e / d xi_E`, the Jacobian with respect to a right perturbation of `E`.
    pub jac_e: SMatrix<f64, D, D>,
    /// `Ad(D^-1)`.
    pub adjoint: SMatrix<f64, D, D>,
}

impl<const D: usize> Linearization<D> {
    /// `d e / d xi_i`.
    pub fn jac_i(&self) -> SMatrix<f64, D, D> {
        -self.jac_e * self.adjoint
    }

    /// `d e / d xi_j`.
    pub fn jac_j(&self) -> SMatrix<f64, D, D> {
        self.jac_e
    }

    /// The edge's gradient blocks for a weighted `omega_e = w Omega e`: `J_j^T omega_e = b` and
    /// `Ad^T b` (`J_i^T omega_e` is its negative).
    pub(crate) fn gradient_blocks(&self, omega_e: &SVector<f64, D>) -> (SVector<f64, D>, SVector<f64, D>) {
        let b = self.jac_e.transpose() * omega_e;
        (b, self.adjoint.transpose() * b)
    }

    /// The edge's Hessian blocks for the weighted information `omega_h`: `M = J_E^T omega_h J_E` (`H_jj`),
    /// `N = Ad^T M` (`H_ij = -N`) and `N Ad` (`H_ii`).
    pub(crate) fn hessian_blocks(
        &self,
        omega_h: &SMatrix<f64, D, D>,
    ) -> (SMatrix<f64, D, D>, SMatrix<f64, D, D>, SMatrix<f64, D, D>) {
        let m = self.jac_e.transpose() * (omega_h * self.jac_e);
        let n = self.adjoint.transpose() * m;
        let h_ii = n * self.adjoint;
        (m, n, h_ii)
    }
}

/// Coefficients `c` and `c'(theta) / theta` of `J^-1 = I -/+ phi^ / 2 + c phi^ phi^` (SO(3) left/right
/// Jacobian inverses, `c = 1 / theta^2 - cot(theta / 2) / (2 theta)`). The derivative is what the Jacobian of
/// the SE(3) logarithm's translation part needs.
fn jacobian_inverse_coefficients(theta: f64) -> (f64, f64) {
    if theta < 0.05 {
        let t2 = theta * theta;
        (1.0 / 12.0 + t2 / 720.0 + t2 * t2 / 30240.0, 1.0 / 360.0 + t2 / 7560.0 + t2 * t2 / 201600.0)
    } else {
        let (half_sin, half_cos) = (0.5 * theta).sin_cos();
        let cot_half = half_cos / half_sin;
        let c = 1.0 / (theta * theta) - cot_half / (2.0 * theta);
        let dc = -2.0 / theta.powi(3) + cot_half / (2.0 * theta * theta) + 1.0 / (4.0 * theta * half_sin * half_sin);
        (c, dc / theta)
    }
}

impl GraphPose<6> for Isometry3<f64> {
    fn identity() -> Self {
        Isometry3::identity()
    }

    fn compose(&self, other: &Self) -> Self {
        self * other
    }

    fn inverse(&self) -> Self {
        Isometry3::inverse(self)
    }

    fn retract(&self, delta: &Vector6<f64>) -> Self {
        let mut x = self * se3::se3_exp(delta);
        // Keep the quaternion unit length over many updates.
        x.rotation = UnitQuaternion::new_normalize(x.rotation.into_inner());
        x
    }

    fn error(model: ErrorModel, z_inv: &Self, x_i: &Self, x_j: &Self) -> Vector6<f64> {
        let e = z_inv * (x_i.inv_mul(x_j));
        match model {
            ErrorModel::Geodesic => se3::se3_log(&e),
            ErrorModel::G2o => {
                let q = e.rotation.quaternion();
                let s = if q.w < 0.0 { -1.0 } else { 1.0 };
                let t = &e.translation.vector;
                Vector6::new(t.x, t.y, t.z, s * q.i, s * q.j, s * q.k)
            }
        }
    }

    fn linearize(model: ErrorModel, z_inv: &Self, x_i: &Self, x_j: &Self) -> Linearization<6> {
        let d = x_i.inv_mul(x_j);
        let e = z_inv * d;
        let r_e = e.rotation.to_rotation_matrix().into_inner();
        let t_e = e.translation.vector;
        let mut jac_e = Matrix6::zeros();
        let err = match model {
            ErrorModel::Geodesic => {
                let phi = se3::so3_log(&e.rotation);
                let (c, dc) = jacobian_inverse_coefficients(phi.norm());
                let phi_x = hat(&phi);
                let phi_x2 = phi_x * phi_x;
                let jl_inv = Matrix3::identity() - 0.5 * phi_x + c * phi_x2;
                let jr_inv = Matrix3::identity() + 0.5 * phi_x + c * phi_x2;
                let rho = jl_inv * t_e;
                // d(Jl^-1(phi) t)/dphi, with Jl^-1 t = t - phi x t / 2 + c phi x (phi x t).
                let pxpxt = phi.cross(&phi.cross(&t_e));
                let d_rho_d_phi = 0.5 * hat(&t_e)
                    + c * (phi * t_e.transpose() + Matrix3::identity() * phi.dot(&t_e) - 2.0 * t_e * phi.transpose())
                    + dc * pxpxt * phi.transpose();
                jac_e.fixed_view_mut::<3, 3>(0, 0).copy_from(&(jl_inv * r_e));
                jac_e.fixed_view_mut::<3, 3>(0, 3).copy_from(&(d_rho_d_phi * jr_inv));
                jac_e.fixed_view_mut::<3, 3>(3, 3).copy_from(&jr_inv);
                Vector6::new(rho.x, rho.y, rho.z, phi.x, phi.y, phi.z)
            }
            ErrorModel::G2o => {
                let q = e.rotation.quaternion();
                let s = if q.w < 0.0 { -1.0 } else { 1.0 };
                let (w, v) = (s * q.w, s * q.imag());
                // Vector part of q * (1, dphi/2): (w dphi + v x dphi) / 2 + v.
                let d_v = 0.5 * (Matrix3::identity() * w + hat(&v));
                jac_e.fixed_view_mut::<3, 3>(0, 0).copy_from(&r_e);
                jac_e.fixed_view_mut::<3, 3>(3, 3).copy_from(&d_v);
                Vector6::new(t_e.x, t_e.y, t_e.z, v.x, v.y, v.z)
            }
        };
        Linearization { error: err, jac_e, adjoint: se3::se3_adjoint(&d.inverse()) }
    }
}

/// `V(theta)` of the SE(2) exponential (`t = V rho`) as the complex number `a + ib`, and its derivative.
fn se2_v(theta: f64) -> (Complex<f64>, Complex<f64>) {
    if theta.abs() < 1e-2 {
        let t2 = theta * theta;
        let a = 1.0 - t2 / 6.0 + t2 * t2 / 120.0;
        let b = theta * (0.5 - t2 / 24.0 + t2 * t2 / 720.0);
        let da = theta * (-1.0 / 3.0 + t2 / 30.0);
        let db = 0.5 - t2 / 8.0 + t2 * t2 / 144.0;
        (Complex::new(a, b), Complex::new(da, db))
    } else {
        let (s, c) = theta.sin_cos();
        let t2 = theta * theta;
        (Complex::new(s / theta, (1.0 - c) / theta), Complex::new((theta * c - s) / t2, (theta * s - 1.0 + c) / t2))
    }
}

fn complex_matrix(z: Complex<f64>) -> Matrix2<f64> {
    Matrix2::new(z.re, -z.im, z.im, z.re)
}

fn adjoint2(t: &Isometry2<f64>) -> SMatrix<f64, 3, 3> {
    let (c, s) = (t.rotation.cos_angle(), t.rotation.sin_angle());
    let p = &t.translation.vector;
    SMatrix::<f64, 3, 3>::new(c, -s, p.y, s, c, -p.x, 0.0, 0.0, 1.0)
}

impl GraphPose<3> for Isometry2<f64> {
    fn identity() -> Self {
        Isometry2::identity()
    }

    fn compose(&self, other: &Self) -> Self {
        self * other
    }

    fn inverse(&self) -> Self {
        Isometry2::inverse(self)
    }

    fn retract(&self, delta: &SVector<f64, 3>) -> Self {
        let (v, _) = se2_v(delta[2]);
        let t = v * Complex::new(delta[0], delta[1]);
        let mut x = self * Isometry2::new(Vector2::new(t.re, t.im), delta[2]);
        x.rotation = UnitComplex::new_normalize(x.rotation.into_inner());
        x
    }

    fn error(model: ErrorModel, z_inv: &Self, x_i: &Self, x_j: &Self) -> SVector<f64, 3> {
        let e = z_inv * x_i.inv_mul(x_j);
        let theta = e.rotation.angle();
        let t = e.translation.vector;
        match model {
            ErrorModel::Geodesic => {
                let (v, _) = se2_v(theta);
                let rho = Complex::new(t.x, t.y) / v;
                SVector::<f64, 3>::new(rho.re, rho.im, theta)
            }
            ErrorModel::G2o => SVector::<f64, 3>::new(t.x, t.y, theta),
        }
    }

    fn linearize(model: ErrorModel, z_inv: &Self, x_i: &Self, x_j: &Self) -> Linearization<3> {
        let d = x_i.inv_mul(x_j);
        let e = z_inv * d;
        let theta = e.rotation.angle();
        let t = e.translation.vector;
        let rot = Complex::new(e.rotation.cos_angle(), e.rotation.sin_angle());
        let mut jac_e = SMatrix::<f64, 3, 3>::zeros();
        jac_e[(2, 2)] = 1.0;
        let err = match model {
            ErrorModel::Geodesic => {
                // rho = W t with W = V^-1; as complex numbers dW/dtheta = -V' / V^2.
                let (v, dv) = se2_v(theta);
                let w = Complex::new(1.0, 0.0) / v;
                let tc = Complex::new(t.x, t.y);
                let rho = w * tc;
                let d_rho = -dv * w * w * tc;
                jac_e.fixed_view_mut::<2, 2>(0, 0).copy_from(&complex_matrix(w * rot));
                jac_e[(0, 2)] = d_rho.re;
                jac_e[(1, 2)] = d_rho.im;
                SVector::<f64, 3>::new(rho.re, rho.im, theta)
            }
            ErrorModel::G2o => {
                jac_e.fixed_view_mut::<2, 2>(0, 0).copy_from(&complex_matrix(rot));
                SVector::<f64, 3>::new(t.x, t.y, theta)
            }
        };
        Linearization { error: err, jac_e, adjoint: adjoint2(&d.inverse()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, Vector3};

    fn pose3(t: [f64; 3], r: [f64; 3]) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_scaled_axis(Vector3::from(r)))
    }

    /// Central differences of the error with respect to right perturbations, the reference for the analytic
    /// Jacobians.
    fn numeric<P: GraphPose<D>, const D: usize>(
        model: ErrorModel,
        z_inv: &P,
        x_i: &P,
        x_j: &P,
    ) -> (SMatrix<f64, D, D>, SMatrix<f64, D, D>) {
        let h = 1e-6;
        let mut ji = SMatrix::<f64, D, D>::zeros();
        let mut jj = SMatrix::<f64, D, D>::zeros();
        for k in 0..D {
            let mut d = SVector::<f64, D>::zeros();
            d[k] = h;
            let col_i = (P::error(model, z_inv, &x_i.retract(&d), x_j)
                - P::error(model, z_inv, &x_i.retract(&-d), x_j))
                / (2.0 * h);
            let col_j = (P::error(model, z_inv, x_i, &x_j.retract(&d))
                - P::error(model, z_inv, x_i, &x_j.retract(&-d)))
                / (2.0 * h);
            ji.set_column(k, &col_i);
            jj.set_column(k, &col_j);
        }
        (ji, jj)
    }

    fn check<P: GraphPose<D>, const D: usize>(z: &P, x_i: &P, x_j: &P) {
        let z_inv = z.inverse();
        for model in [ErrorModel::Geodesic, ErrorModel::G2o] {
            let lin = P::linearize(model, &z_inv, x_i, x_j);
            let (e, ji, jj) = (lin.error, lin.jac_i(), lin.jac_j());
            let e2 = P::error(model, &z_inv, x_i, x_j);
            assert!((e - e2).norm() < 1e-12, "error differs between linearize and error");
            let (ni, nj) = numeric(model, &z_inv, x_i, x_j);
            let scale = 1.0 + ni.abs().max().max(nj.abs().max());
            assert!((ji - ni).abs().max() < 1e-7 * scale, "{model:?} d/dxi\n{ji}\nnumeric\n{ni}");
            assert!((jj - nj).abs().max() < 1e-7 * scale, "{model:?} d/dxj\n{jj}\nnumeric\n{nj}");
        }
    }

    #[test]
    fn se3_jacobians_match_numeric_differentiation() {
        let x_i = pose3([1.0, -2.0, 0.5], [0.3, -0.2, 0.5]);
        // Errors from large to tiny rotations, including one near pi and one below the series threshold.
        let cases = [
            (pose3([0.3, 0.4, -0.2], [0.5, 0.1, -0.9]), [0.1, 0.2, 0.3], [0.2, -0.1, 0.4]),
            (pose3([2.0, -1.0, 3.0], [-1.0, 2.0, 0.5]), [-0.7, 0.3, 0.2], [2.9, 0.5, 0.3]),
            (pose3([0.1, 0.0, 0.0], [0.0, 0.0, 0.01]), [0.0, 0.0, 0.0], [0.001, -0.002, 0.0123]),
            (pose3([0.5, 0.5, 0.5], [0.2, 0.2, 0.2]), [0.0, 0.0, 0.0], [0.2, 0.2, 0.2 + 1e-5]),
            (pose3([1.0, 0.0, 0.0], [0.0, 0.0, 0.0]), [0.0, 0.0, 0.0], [0.03, -0.02, 0.01]),
        ];
        for (z, dt, dr) in cases {
            // x_j chosen so that E = Z^-1 X_i^-1 X_j is the pose (dt, Exp(dr)).
            let x_j = x_i * z * pose3(dt, dr);
            check(&z, &x_i, &x_j);
        }
    }

    #[test]
    fn se2_jacobians_match_numeric_differentiation() {
        let x_i = Isometry2::new(Vector2::new(1.0, -2.0), 0.7);
        for (dx, dy, dth) in [(0.3, -0.2, 0.4), (2.0, 1.0, 3.0), (0.1, 0.05, 1e-3), (-1.0, 0.5, -2.5), (0.2, 0.1, 0.0)]
        {
            let z = Isometry2::new(Vector2::new(0.5, 0.25), -1.2);
            let x_j = x_i * z * Isometry2::new(Vector2::new(dx, dy), dth);
            check(&z, &x_i, &x_j);
        }
    }

    #[test]
    fn geodesic_error_equals_gtsam_logmap() {
        // Golden values from GTSAM 4.3 (PyPI): gtsam.Pose3.Logmap(gtsam.Pose3(gtsam.Rot3.Rodrigues(0.3,-0.2,0.5),
        // [1,2,-0.5])) and gtsam.Pose2.Logmap(gtsam.Pose2(1,2,0.7)); GTSAM orders rotation first.
        let e = pose3([1.0, 2.0, -0.5], [0.3, -0.2, 0.5]);
        let id = Isometry3::identity();
        let log = Isometry3::error(ErrorModel::Geodesic, &id, &id, &e);
        let gtsam = Vector6::new(1.40932502, 1.61713251, -0.89874201, 0.3, -0.2, 0.5);
        assert!((log - gtsam).abs().max() < 1e-8, "{log}");
        let e2 = Isometry2::new(Vector2::new(1.0, 2.0), 0.7);
        let id2 = Isometry2::identity();
        let log2 = Isometry2::error(ErrorModel::Geodesic, &id2, &id2, &e2);
        assert!((log2 - SVector::<f64, 3>::new(1.65882926, 1.56765851, 0.7)).abs().max() < 1e-8, "{log2}");
    }

    #[test]
    fn g2o_error_is_translation_and_quaternion_vector() {
        let e = pose3([1.0, 2.0, -0.5], [0.3, -0.2, 0.5]);
        let id = Isometry3::identity();
        let err = Isometry3::error(ErrorModel::G2o, &id, &id, &e);
        let half = (0.3f64 * 0.3 + 0.04 + 0.25).sqrt() / 2.0;
        let axis = Vector3::new(0.3, -0.2, 0.5).normalize() * half.sin();
        assert!((err - Vector6::new(1.0, 2.0, -0.5, axis.x, axis.y, axis.z)).abs().max() < 1e-15);
        // q and -q are the same rotation; the error picks w >= 0.
        let mut flipped = e;
        flipped.rotation = UnitQuaternion::new_unchecked(-flipped.rotation.into_inner());
        assert!((Isometry3::error(ErrorModel::G2o, &id, &id, &flipped) - err).abs().max() < 1e-15);
    }

    #[test]
    fn retraction_moves_along_the_right_perturbation() {
        let x = pose3([1.0, 2.0, 3.0], [0.1, 0.2, 0.3]);
        // A screw motion: rotation 0.2 about z and translation Jl(phi) rho for rho = (0.1, 0, 0), which is
        // (sin 0.2, 1 - cos 0.2, 0) * 0.1 / 0.2.
        let y = x.retract(&Vector6::new(0.1, 0.0, 0.0, 0.0, 0.0, 0.2));
        let t = Vector3::new(0.2f64.sin(), 1.0 - 0.2f64.cos(), 0.0) * 0.5;
        let expected = x * Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.2)),
        );
        assert!((y.to_homogeneous() - expected.to_homogeneous()).abs().max() < 1e-14);
        // The SE(2) exponential agrees with the SE(3) one on planar motions.
        let p = Isometry2::new(Vector2::new(1.0, 2.0), 0.3).retract(&SVector::<f64, 3>::new(0.1, 0.0, 0.2));
        let q = Isometry2::new(Vector2::new(1.0, 2.0), 0.3) * Isometry2::new(Vector2::new(t.x, t.y), 0.2);
        assert!((p.to_homogeneous() - q.to_homogeneous()).abs().max() < 1e-14);
    }
}
