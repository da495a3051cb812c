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
  /// NIS thresholds: the horizontal position (rows N, E: 2 dof) and the height (row D:
  /// 1 dof) are gated apart (Observation::split_vertical), as PX4 EKF2 gates GNSS
  /// horizontal position and height (EKF2_GPS_P_GATE on each) and ArduPilot EKF3 its
  /// position and height (EK3_POS_I_GATE, EK3_HGT_I_GATE); the velocity as one (3 dof,
  /// EKF2_GPS_V_GATE, EK3_VEL_I_GATE). Both position parts default to the one 3-dof
  /// gate's threshold they replaced: a part's NIS never exceeds the whole's (a Schur
  /// complement), so every fix that gate accepted still passes, and a bad height alone
  /// no longer rejects a good horizontal fix.
  double horizontal_position_gate_chi2 = kChi2Dof3;
  double vertical_position_gate_chi2 = kChi2Dof3;
  /// true: a fix one position gate passes and the other rejects has the passing rows fused
  /// (Observation::partial_fusion). false: fused whole or not at all — the tune's screening
  /// replays (tuning/likelihood.py), whose outliers leave whole fixes out of the scoring.
  bool partial_position_fusion = true;
  double velocity_gate_chi2 = kChi2Dof3;
  /// Reset after persistent rejection, s (Filter::reset_persistently_rejected()): a
  /// position group (horizontal, vertical) or the velocity not fused for longer than
  /// this is reset to the next measurement its gate rejects. 0: never. 7 s is both
  /// autopilots' default (PX4 EKF2's reset_timeout_max, ArduPilot EKF3's
  /// gpsRetryTimeNoTAS_ms).
  double reset_timeout_s = 7.0;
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
