// Quaternion helpers of the EKF: Hamilton convention, scalar first, body FRD → NED.
//
// A quaternion is an Eigen::Vector4d (q0, q1, q2, q3) = (w, x, y, z) rather than
// Eigen::Quaterniond because the filter state treats it as four plain states (the
// thesis' eq. 1 and 3), and its Jacobians are written against those four numbers.
// Functions of q that are used inside Jacobians are written for a NON-unit q with
// the quadratic (homogeneous) formulas, so a finite-difference check perturbs
// exactly the function whose derivative the filter uses.
#pragma once

#include <Eigen/Core>
#include <cmath>

namespace nav_tune::ekf {

using Quat = Eigen::Vector4d;
using Eigen::Matrix3d;
using Eigen::Vector3d;

/// Identity attitude (body axes aligned with NED).
inline Quat quat_identity() { return Quat(1.0, 0.0, 0.0, 0.0); }

/// a × b (written out, so the filter needs only Eigen/Core).
inline Vector3d cross(const Vector3d& a, const Vector3d& b) {
  return Vector3d(a.y() * b.z() - a.z() * b.y(), a.z() * b.x() - a.x() * b.z(),
                  a.x() * b.y() - a.y() * b.x());
}

/// Skew-symmetric matrix [v]× so that [v]× u = v × u.
inline Matrix3d skew(const Vector3d& v) {
  Matrix3d m;
  m << 0.0, -v.z(), v.y(), v.z(), 0.0, -v.x(), -v.y(), v.x(), 0.0;
  return m;
}

/// Rotation matrix body→NED, T_{b→i} of the thesis, from the quadratic formula.
/// For a unit q this is the usual direction-cosine matrix; for a non-unit q it is
/// |q|² times a rotation (the filter always renormalises before using it).
inline Matrix3d rotation_matrix(const Quat& q) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  Matrix3d r;
  r << w * w + x * x - y * y - z * z, 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
      2.0 * (x * y + w * z), w * w - x * x + y * y - z * z, 2.0 * (y * z - w * x),
      2.0 * (x * z - w * y), 2.0 * (y * z + w * x), w * w - x * x - y * y + z * z;
  return r;
}

/// ∂(R(q) v)/∂q, 3×4, for the quadratic R(q) of rotation_matrix().
inline Eigen::Matrix<double, 3, 4> rotate_jacobian(const Quat& q, const Vector3d& v) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  const double a = v.x(), b = v.y(), c = v.z();
  Eigen::Matrix<double, 3, 4> j;
  j << w * a - z * b + y * c, x * a + y * b + z * c, -y * a + x * b + w * c,
      -z * a - w * b + x * c,  //
      z * a + w * b - x * c, y * a - x * b - w * c, x * a + y * b + z * c,
      w * a - z * b + y * c,  //
      -y * a + x * b + w * c, z * a + w * b - x * c, -w * a + z * b - y * c, x * a + y * b + z * c;
  return 2.0 * j;
}

/// Ω(ω) of the thesis' eq. 3: Ω(ω) q = q ⊗ (0, ω).
inline Eigen::Matrix4d omega_matrix(const Vector3d& w) {
  Eigen::Matrix4d m;
  m << 0.0, -w.x(), -w.y(), -w.z(), w.x(), 0.0, w.z(), -w.y(), w.y(), -w.z(), 0.0, w.x(), w.z(),
      w.y(), -w.x(), 0.0;
  return m;
}

/// Ξ(q), 4×3, with Ξ(q) ω = q ⊗ (0, ω) = Ω(ω) q (used for ∂q̇/∂b_ω).
inline Eigen::Matrix<double, 4, 3> xi_matrix(const Quat& q) {
  Eigen::Matrix<double, 4, 3> m;
  m << -q[1], -q[2], -q[3], q[0], -q[3], q[2], q[3], q[0], -q[1], -q[2], q[1], q[0];
  return m;
}

/// Hamilton product a ⊗ b.
inline Quat quat_multiply(const Quat& a, const Quat& b) {
  return Quat(a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
              a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
              a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
              a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0]);
}

/// exp of a rotation vector θ (rad): the unit quaternion of a rotation by |θ| about θ,
/// (cos(|θ|/2), sin(|θ|/2)/|θ| · θ).
///
/// An IMU step turns by far less than 0.1 rad (10°/sample is 1000°/s at 100 Hz), and
/// there the Taylor series of both functions of |θ|² to the 10th power of |θ| is exact
/// to double precision (the first omitted terms are below 1e-24); it avoids a square
/// root and sincos, a tenth of a propagation step. Larger angles use std::sin/cos.
inline Quat quat_from_rotation_vector(const Vector3d& theta) {
  const double a2 = theta.squaredNorm();
  if (a2 < 0.01) {
    // cos(a/2) = Σ (−1)ⁿ a²ⁿ / (4ⁿ (2n)!),  sin(a/2)/a = Σ (−1)ⁿ a²ⁿ / (2·4ⁿ (2n+1)!).
    const double c =
        1.0 + a2 * (-1.0 / 8 +
                    a2 * (1.0 / 384 + a2 * (-1.0 / 46080 +
                                            a2 * (1.0 / 10321920 + a2 * (-1.0 / 3715891200.0)))));
    const double s =
        0.5 + a2 * (-1.0 / 48 +
                    a2 * (1.0 / 3840 + a2 * (-1.0 / 645120 + a2 * (1.0 / 185794560 +
                                                                   a2 * (-1.0 / 81749606400.0)))));
    return Quat(c, s * theta.x(), s * theta.y(), s * theta.z());
  }
  const double angle = std::sqrt(a2);
  const double s = std::sin(0.5 * angle) / angle;
  return Quat(std::cos(0.5 * angle), s * theta.x(), s * theta.y(), s * theta.z());
}

/// Unit quaternion from Z-Y-X (yaw, pitch, roll) Euler angles, rad.
inline Quat quat_from_euler(double roll, double pitch, double yaw) {
  const double cr = std::cos(0.5 * roll), sr = std::sin(0.5 * roll);
  const double cp = std::cos(0.5 * pitch), sp = std::sin(0.5 * pitch);
  const double cy = std::cos(0.5 * yaw), sy = std::sin(0.5 * yaw);
  return Quat(cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
              cr * cp * sy - sr * sp * cy);
}

/// Yaw (heading, rad, −π..π) of the Z-Y-X Euler angles of q; homogeneous in q.
inline double quat_yaw(const Quat& q) {
  return std::atan2(2.0 * (q[0] * q[3] + q[1] * q[2]),
                    q[0] * q[0] + q[1] * q[1] - q[2] * q[2] - q[3] * q[3]);
}

/// ∂yaw/∂q, 1×4, of quat_yaw().
inline Eigen::Matrix<double, 1, 4> quat_yaw_jacobian(const Quat& q) {
  const double n = 2.0 * (q[0] * q[3] + q[1] * q[2]);
  const double d = q[0] * q[0] + q[1] * q[1] - q[2] * q[2] - q[3] * q[3];
  const double k = 1.0 / (n * n + d * d);
  const Eigen::Matrix<double, 1, 4> dn(2.0 * q[3], 2.0 * q[2], 2.0 * q[1], 2.0 * q[0]);
  const Eigen::Matrix<double, 1, 4> dd(2.0 * q[0], 2.0 * q[1], -2.0 * q[2], -2.0 * q[3]);
  return k * (d * dn - n * dd);
}

/// ∂(q/|q|)/∂q = (I − q̂ q̂ᵀ)/|q|, the Jacobian of the renormalisation.
inline Eigen::Matrix4d normalize_jacobian(const Quat& q) {
  const double n = q.norm();
  const Quat u = q / n;
  return (Eigen::Matrix4d::Identity() - u * u.transpose()) / n;
}

/// Wrap an angle to (−π, π]; within ±3π (every angle the filter forms) without fmod.
inline double wrap_pi(double a) {
  constexpr double kPi = 3.14159265358979323846;
  if (a > -kPi && a <= kPi) {
    return a;
  }
  if (a > -3.0 * kPi && a <= 3.0 * kPi) {
    return a > 0.0 ? a - 2.0 * kPi : a + 2.0 * kPi;
  }
  a = std::fmod(a + kPi, 2.0 * kPi);
  if (a <= 0.0) {
    a += 2.0 * kPi;
  }
  return a - kPi;
}

}  // namespace nav_tune::ekf
