// The nonlinear process and measurement functions of the thesis' §3.2 and their exact
// Jacobians. Pure functions of (state, inputs, configuration): the filter calls them,
// and the tests compare every Jacobian against central finite differences of the
// function beside it.
#pragma once

#include <Eigen/Core>
#include <cstdint>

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

inline constexpr std::uint32_t kAllStateColumns = (std::uint32_t{1} << kNumStates) - 1;

/// A measurement prediction h(X) and its Jacobian H = ∂h/∂X (eq. 8).
template <int M>
struct Prediction {
  Eigen::Matrix<double, M, 1> h = Eigen::Matrix<double, M, 1>::Zero();
  Eigen::Matrix<double, M, kNumStates> H = Eigen::Matrix<double, M, kNumStates>::Zero();
  /// The columns of H that may be non-zero, bit j for state j (H is zero elsewhere):
  /// the update reads only those. Every column unless the function narrows it.
  std::uint32_t columns = kAllStateColumns;
};

/// Bit mask of `count` state columns from `first` (for Prediction::columns).
constexpr std::uint32_t state_columns(int first, int count) {
  return ((std::uint32_t{1} << count) - 1) << first;
}

/// GPS antenna position (eq. 11, 13): h = x + T r_GPS. With `full` false, H is the
/// thesis' [I 0] (the lever-arm term is a known correction); with `full` true it is
/// the exact Jacobian.
inline Prediction<3> predict_gps_position(const StateVector& x, const Vector3d& r_gps, bool full) {
  Prediction<3> p;
  const Quat q = attitude(x);
  p.h = position(x) + rotation_matrix(q) * r_gps;
  p.H.block<3, 3>(0, kPos).setIdentity();
  p.columns = state_columns(kPos, 3);
  if (full) {
    p.H.block<3, 4>(0, kQuat) = rotate_jacobian(q, r_gps);
    p.columns |= state_columns(kQuat, 4);
  }
  return p;
}

/// GPS antenna velocity (eq. 12, 14): h = v + T (ω̄ × r_GPS), ω̄ = ω_IMU − b̂_ω.
inline Prediction<3> predict_gps_velocity(const StateVector& x, const Vector3d& gyro,
                                          const Vector3d& r_gps, bool full) {
  Prediction<3> p;
  const Quat q = attitude(x);
  const Matrix3d rot = rotation_matrix(q);
  const Vector3d w = gyro - gyro_bias(x);
  const Vector3d w_r = cross(w, r_gps);
  p.h = velocity(x) + rot * w_r;
  p.H.block<3, 3>(0, kVel).setIdentity();
  p.columns = state_columns(kVel, 3);
  if (full) {
    p.H.block<3, 4>(0, kQuat) = rotate_jacobian(q, w_r);
    // ω̄ × r = −[r]× ω̄ and ∂ω̄/∂b_ω = −I.
    p.H.block<3, 3>(0, kGyroBias) = rot * skew(r_gps);
    p.columns |= state_columns(kQuat, 4) | state_columns(kGyroBias, 3);
  }
  return p;
}

/// Heading (§3.2.2, eq. 17): h = ψ(q), the Z-Y-X yaw of the attitude.
inline Prediction<1> predict_heading(const StateVector& x) {
  Prediction<1> p;
  const Quat q = attitude(x);
  p.h[0] = quat_yaw(q);
  p.H.block<1, 4>(0, kQuat) = quat_yaw_jacobian(q);
  p.columns = state_columns(kQuat, 4);
  return p;
}

/// Range altimeter (eq. 19–20): vertical distance from the mount down to the terrain,
/// h = −(x_D + (T r)_D) − h_t, h_t up positive. With `full` false the mount term is a
/// known correction and H has only x_D (−1) and h_t (−1), as the thesis' eq. 20.
inline Prediction<1> predict_range(const StateVector& x, const Vector3d& r_mount, bool full) {
  Prediction<1> p;
  const Quat q = attitude(x);
  p.h[0] = -(x[kPos + 2] + (rotation_matrix(q) * r_mount)[2]) - terrain(x);
  p.H(0, kPos + 2) = -1.0;
  p.H(0, kTerrain) = -1.0;
  p.columns = state_columns(kPos + 2, 1) | state_columns(kTerrain, 1);
  if (full) {
    p.H.block<1, 4>(0, kQuat) = -rotate_jacobian(q, r_mount).row(2);
    p.columns |= state_columns(kQuat, 4);
  }
  return p;
}

}  // namespace nav_tune::ekf
