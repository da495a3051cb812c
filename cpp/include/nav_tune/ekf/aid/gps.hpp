// The GPS receiver's configuration and measurement noise, shared by its two aid sources
// (gps_position.hpp, eq. 11/13; gps_velocity.hpp, eq. 12/14): one antenna, one lever
// arm, one switch, separate latencies, noise and gates. Units SI: m, m/s, s; the lever
// arm r_GPS in body FRD about the CG. The Table 2 variances are read as cm² and
// (cm/s)² (config.hpp says why).
#pragma once

#include <Eigen/Core>
#include <cmath>

#include "nav_tune/ekf/measurement.hpp"

namespace nav_tune::ekf {

/// GPS position and velocity (eq. 11–16).
struct GpsConfig {
  bool enabled = true;
  Eigen::Vector3d antenna_position_m = Eigen::Vector3d::Zero();  ///< r_GPS, body FRD about CG
  double position_latency_s = 0.0;  ///< validity time = arrival − latency
  double velocity_latency_s = 0.0;
  Eigen::Vector3d position_var_m2{0.0025, 0.0025, 0.0049};     ///< R_GPSpos diagonal (Table 2)
  Eigen::Vector3d velocity_var_m2ps2{0.0025, 0.0025, 0.0049};  ///< R_GPSvel diagonal
  /// When true and the receiver reports σ (finite, > 0), R = diag(σ²) of the receiver
  /// (times receiver_sigma_scale²) instead of the configured variances.
  bool use_receiver_sigma = false;
  double receiver_sigma_scale = 1.0;
  /// false (thesis eq. 13–14): the lever-arm term is a correction of the measurement
  /// with the estimated attitude, C = [I 0]. true: the exact Jacobian, so the update
  /// also observes attitude (and gyro bias, for velocity) through the lever arm.
  bool lever_arm_jacobian = false;
  /// The gyro's white-noise density N² (rad²/s, each axis) the lever-arm term's body rate
  /// carries: the velocity's R then also holds the noise of T (ω̄ × r)
  /// (aid/gps_velocity.hpp). 0: not modelled (the default). Not process.quat_var_ps: that
  /// knob carries the attitude model's errors too (Table 2's is 100× a gyro's noise), and a
  /// fit that couples it to R trades the gyro's σ against the receiver's. `nav-tune tune`
  /// sets it from the Allan deviation of a static stretch.
  double lever_arm_gyro_var_rad2ps = 0.0;
  double position_gate_chi2 = kChi2Dof3;  ///< NIS threshold (3 dof)
  double velocity_gate_chi2 = kChi2Dof3;
};

/// R of a GPS update: diag(configured), or per axis the receiver's σ² (scaled) where the
/// configuration says so and the receiver reported a usable σ.
inline Eigen::Matrix3d gps_r(const GpsConfig& c, const Vector3d& configured,
                             const Vector3d& sigma) {
  Vector3d var = configured;
  if (c.use_receiver_sigma) {
    for (int i = 0; i < 3; ++i) {
      const double s = sigma[i] * c.receiver_sigma_scale;
      if (std::isfinite(s) && s > 0.0) {
        var[i] = s * s;
      }
    }
  }
  return var.asDiagonal();
}

}  // namespace nav_tune::ekf
