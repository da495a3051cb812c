// Aid source: magnetometer heading (thesis §3.2.2, eq. 17).
//
// z = the magnetic field in sensor axes (any unit: only its direction is used), rotated
// to body FRD by MagConfig::rotation and to NED with the attitude estimate at the
// validity time, which removes the dip; the angle of its North–East projection against
// the declination (rad, east positive) is the heading error. h(X) = ψ(q), the Z-Y-X
// yaw (rad). H is the innovation's own dependence on the attitude, ∂/∂q of the direction
// of R(q) m_body: for a rotation about Down it is ∂ψ/∂q, but the field is projected with
// the *estimated* roll and pitch, so a tilt error δ moves the measured heading too, by
// up to tan(dip)·δ (1.9δ at a 62° dip). H = ∂ψ/∂q alone leaves that out of S: during
// agile flight, with tilt σ of a few mrad against a heading σ of 2 mrad, the innovations
// are several times the S the filter expects (and a likelihood fit inflates the process
// noise to make up for it). Quaternion columns only. The update is heading-only: the gain's
// quaternion rows are restricted to rotations about Down, so roll and pitch never change
// by it directly (fusion.hpp: P in Joseph form for that non-optimal gain); its other rows
// (velocity, biases) take what H's tilt columns correlate with them, so heading
// innovations from an unmodelled gyro-bias step moved the roll by 2.6° over the next
// seconds (1.8° with H = ∂ψ/∂q). R = σ²_ψ, rad².
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <cstddef>

#include "nav_tune/ekf/alignment.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/measurement.hpp"
#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/series.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// Magnetometer heading update (§3.2.2).
struct MagConfig {
  bool enabled = true;
  double declination_rad = 0.0;  ///< magnetic declination, east positive
  /// Sensor → body rotation of the magnetometer (field_body = rotation · field_sensor).
  Eigen::Matrix3d rotation = Eigen::Matrix3d::Identity();
  double latency_s = 0.0;
  double heading_var_rad2 = 3.0461741978670859934e-4;  ///< σ²_ψ = 1 deg² (Table 2)
  /// Below this horizontal field fraction of |B| (vertical flight over the pole, a
  /// broken sensor) the heading is undefined and the update is not applied.
  double min_horizontal_fraction = 0.05;
  double gate_chi2 = kChi2Dof1;
  /// true: the heading-only gain (file comment; what the flight filter runs). false: the
  /// optimal gain, which lets the tilt in the innovation correct roll and pitch — the
  /// model's Kalman filter (tuning/likelihood.py's scoring_config() says what it did to
  /// the tuned noise).
  bool heading_only = true;
};

/// Heading (§3.2.2, eq. 17): h = ψ(q), the Z-Y-X yaw of the attitude.
inline Prediction<1> predict_heading(const StateVector& x) {
  Prediction<1> p;
  const Quat q = attitude(x);
  p.h[0] = quat_yaw(q);
  p.H.block<1, 4>(0, kQuat) = quat_yaw_jacobian(q);
  p.columns = state_columns(kQuat, 4);
  return p;
}

/// The magnetometer heading aid source (the interface: aid_sources.hpp).
struct MagHeading {
  static constexpr const char* kName = "mag";
  static constexpr int kDim = 1;
  using SourceConfig = MagConfig;
  using Series = Vector3Series;
  struct Measurement {
    Vector3d field_sensor;  ///< magnetic field, sensor axes, any unit
  };

  template <class WholeConfig>
  static const MagConfig& config(const WholeConfig& c) {
    return c.mag;
  }
  static double latency_s(const MagConfig& c) { return c.latency_s; }
  static Prediction<1> predict(const MagConfig& /*c*/, const PastState& past) {
    return predict_heading(past.x);
  }
  /// kDegenerate when the field has (almost) no horizontal component.
  static bool observe(const MagConfig& c, const PastState& past, const Measurement& z,
                      Prediction<1>& pr, Observation<1>& obs, UpdateStatus& why) {
    const Quat q = attitude(past.x);
    const Vector3d m_body = c.rotation * z.field_sensor;
    const Vector3d m = rotation_matrix(q) * m_body;
    // |m_NE| > f |m|, squared (f ≥ 0): no hypot, no square root.
    const double f = c.min_horizontal_fraction;
    if (!(m.x() * m.x() + m.y() * m.y() > f * f * m.squaredNorm())) {
      why = UpdateStatus::kDegenerate;
      return false;
    }
    // Measured heading = ψ̂ + (declination − direction of the projected field), so the
    // innovation is that bracket itself, y = declination − atan2(m_E, m_N) with
    // m = R(q) m_body, and H = ∂ atan2(m_E, m_N)/∂q = [−m_E, m_N, 0]/|m_NE|² · ∂(R(q) m_body)/∂q
    // (file comment; ψ̂ itself is not needed).
    const double ne2 = m.x() * m.x() + m.y() * m.y();
    const Eigen::RowVector3d d_direction(-m.y() / ne2, m.x() / ne2, 0.0);
    pr.H.block<1, 4>(0, kQuat) = d_direction * rotate_jacobian(q, m_body);
    pr.columns = state_columns(kQuat, 4);
    obs.y[0] = wrap_pi(c.declination_rad - std::atan2(m.y(), m.x()));
    obs.r(0, 0) = c.heading_var_rad2;
    obs.gate_chi2 = c.gate_chi2;
    obs.heading_only = c.heading_only;
    return true;
  }
  static Measurement at(const Series& s, std::size_t j) { return {s.value_at(j)}; }
  /// The mean field during the static period gives the initial heading.
  static void align(StaticAlignment& a, const MagConfig& /*c*/, const Measurement& z) {
    a.add_mag(z.field_sensor);
  }
};

}  // namespace nav_tune::ekf
