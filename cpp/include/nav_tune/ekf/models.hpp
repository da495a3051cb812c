// The nonlinear process model of the thesis' §3.2 (eq. 2–5) and its exact Jacobian.
// Pure functions of (state, inputs, configuration): the filter's propagation calls them,
// and the tests compare the Jacobian against central finite differences of the function.
// The measurement functions live with their aid sources under aid/.
#pragma once

#include <Eigen/Core>

#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// IMU inputs of one propagation step (eq. 2–3), body FRD.
struct ImuInput {
  Vector3d accel = Vector3d::Zero();      ///< a_IMU, specific force, m/s²
  Vector3d gyro = Vector3d::Zero();       ///< ω_IMU, rad/s
  Vector3d omega_dot = Vector3d::Zero();  ///< ω̇̄ by differencing bias-corrected rates, rad/s²
};

/// Acceleration of the centre of gravity in body axes, without gravity (eq. 3's bracket):
/// ā − ω̇̄ × r_IMU − ω̄ × (ω̄ × r_IMU), with ā, ω̄ of eq. 2.
inline Vector3d cg_specific_force(const StateVector& x, const ImuInput& u, const Vector3d& r_imu) {
  const Vector3d a = u.accel - accel_bias(x);
  const Vector3d w = u.gyro - gyro_bias(x);
  return a - cross(u.omega_dot, r_imu) - cross(w, cross(w, r_imu));
}

/// Ẋ = F(X, a, ω) of eq. 3. The quaternion rate carries the factor ½ of the Hamilton
/// kinematics q̇ = ½ q ⊗ (0, ω̄), which eq. 3 as printed omits.
inline StateVector process_function(const StateVector& x, const ImuInput& u, const Vector3d& r_imu,
                                    double gravity) {
  StateVector f = StateVector::Zero();
  const Quat q = attitude(x);
  f.segment<3>(kPos) = velocity(x);
  f.segment<3>(kVel) = rotation_matrix(q) * cg_specific_force(x, u, r_imu);
  f[kVel + 2] += gravity;
  f.segment<4>(kQuat) = 0.5 * omega_matrix(u.gyro - gyro_bias(x)) * q;
  return f;
}

/// The non-zero blocks of A = ∂F/∂X (eq. 5) besides A_pv = I; every other block is zero
/// (the rows of the biases and the terrain, and the position row but for A_pv). The
/// filter's covariance propagation works on these blocks only; process_jacobian()
/// assembles the dense A from them (so the tests' finite-difference check of A checks
/// exactly what the filter uses).
struct ProcessJacobianBlocks {
  Eigen::Matrix<double, 3, 4> vq;   ///< ∂v̇/∂q
  Matrix3d vba;                     ///< ∂v̇/∂b_a = −T
  Matrix3d vbg;                     ///< ∂v̇/∂b_ω
  Eigen::Matrix4d qq;               ///< ∂q̇/∂q = ½Ω(ω̄)
  Eigen::Matrix<double, 4, 3> qbg;  ///< ∂q̇/∂b_ω = −½Ξ(q)
};

/// The blocks of A (eq. 5), with ω̇̄ treated as an input (differencing two rates with the
/// same bias estimate cancels the bias).
inline ProcessJacobianBlocks process_jacobian_blocks(const StateVector& x, const ImuInput& u,
                                                     const Vector3d& r_imu) {
  ProcessJacobianBlocks a;
  const Quat q = attitude(x);
  const Matrix3d rot = rotation_matrix(q);
  const Vector3d w = u.gyro - gyro_bias(x);
  a.vq = rotate_jacobian(q, cg_specific_force(x, u, r_imu));
  a.vba = -rot;
  // c(ω) = ω × (ω × r) = ω (ω·r) − r (ω·ω);  ∂c/∂ω = (ω·r) I + ω rᵀ − 2 r ωᵀ, and
  // ∂ω̄/∂b_ω = −I with a minus sign in front of c: + R ∂c/∂ω.
  const Matrix3d dc =
      w.dot(r_imu) * Matrix3d::Identity() + w * r_imu.transpose() - 2.0 * r_imu * w.transpose();
  a.vbg = rot * dc;
  a.qq = 0.5 * omega_matrix(w);
  a.qbg = -0.5 * xi_matrix(q);
  return a;
}

/// A = ∂F/∂X (eq. 5), dense (tests and tools; the filter uses the blocks).
inline Covariance process_jacobian(const StateVector& x, const ImuInput& u, const Vector3d& r_imu) {
  const ProcessJacobianBlocks b = process_jacobian_blocks(x, u, r_imu);
  Covariance a = Covariance::Zero();
  a.block<3, 3>(kPos, kVel).setIdentity();
  a.block<3, 4>(kVel, kQuat) = b.vq;
  a.block<3, 3>(kVel, kAccBias) = b.vba;
  a.block<3, 3>(kVel, kGyroBias) = b.vbg;
  a.block<4, 4>(kQuat, kQuat) = b.qq;
  a.block<4, 3>(kQuat, kGyroBias) = b.qbg;
  return a;
}

}  // namespace nav_tune::ekf
