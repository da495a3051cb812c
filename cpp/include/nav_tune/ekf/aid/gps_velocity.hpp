// Aid source: GPS antenna velocity (thesis §3.2.1, eq. 12 and 14).
//
// z = antenna velocity, NED, m/s; h(X) = v + T (ω̄ × r_GPS) with ω̄ = ω_IMU − b̂_ω the
// bias-corrected body rate (rad/s) at the validity time (the rate stored with the past
// state) and r_GPS the lever arm (body FRD about the CG, m). The thesis' C is [0 I 0]
// (eq. 14); GpsConfig::lever_arm_jacobian adds the exact attitude and gyro-bias columns.
// R: Table 2 or the receiver's σ (gps.hpp), plus (GpsConfig::lever_arm_gyro_var_rad2ps > 0)
// the lever-arm term's own noise: ω̄ carries the gyro's white noise, σ²_ω = N² / the span it
// is a mean over (PastState::rate_span_s), so T (ω̄ × r) adds σ²_ω T [r]×[r]×ᵀ Tᵀ =
// σ²_ω T (|r|² I − r rᵀ) Tᵀ. Left out, a receiver's σ fitted against this model came out
// 2–4 % high with the antenna 1.3 m off the CG (bench/bench_tune.py). Formed at arrival −
// velocity_latency_s.
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <cstddef>

#include "nav_tune/ekf/aid/gps.hpp"
#include "nav_tune/ekf/alignment.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/measurement.hpp"
#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/series.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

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

/// The lever-arm term's noise in the antenna velocity, NED, m²/s²: σ²_ω T (|r|² I − r rᵀ) Tᵀ
/// with σ²_ω = `gyro_var_rad2ps` (N², rad²/s) over the span the past rate is a mean over.
inline Matrix3d lever_rate_r(const PastState& past, const Vector3d& r_gps, double gyro_var_rad2ps) {
  if (!(gyro_var_rad2ps > 0.0 && past.rate_span_s > 0.0)) {
    return Matrix3d::Zero();
  }
  const double var = gyro_var_rad2ps / past.rate_span_s;
  const Vector3d r_ned = rotation_matrix(attitude(past.x)) * r_gps;
  return var * (r_gps.squaredNorm() * Matrix3d::Identity() - r_ned * r_ned.transpose());
}

/// The GPS velocity aid source (the interface: aid_sources.hpp).
struct GpsVelocity {
  static constexpr const char* kName = "gps_velocity";
  static constexpr int kDim = 3;
  using SourceConfig = GpsConfig;
  using Series = Vector3Series;
  struct Measurement {
    Vector3d velocity_ned;                     ///< antenna velocity, NED, m/s
    Vector3d sigma = Vector3d::Constant(NAN);  ///< receiver 1σ per axis, m/s (NaN: none)
  };

  template <class WholeConfig>
  static const GpsConfig& config(const WholeConfig& c) {
    return c.gps;
  }
  static double latency_s(const GpsConfig& c) { return c.velocity_latency_s; }
  static Prediction<3> predict(const GpsConfig& c, const PastState& past) {
    return predict_gps_velocity(past.x, past.gyro, c.antenna_position_m, c.lever_arm_jacobian);
  }
  static bool observe(const GpsConfig& c, const PastState& past, const Measurement& z,
                      Prediction<3>& pr, Observation<3>& obs, UpdateStatus& /*why*/) {
    pr = predict(c, past);
    obs.y = z.velocity_ned - pr.h;
    obs.r = gps_r(c, c.velocity_var_m2ps2, z.sigma);
    if (c.lever_arm_gyro_var_rad2ps > 0.0) {
      obs.r += lever_rate_r(past, c.antenna_position_m, c.lever_arm_gyro_var_rad2ps);
    }
    obs.gate_chi2 = c.velocity_gate_chi2;
    obs.reset_timeout_s = c.reset_timeout_s;
    obs.reset_state = kVel;
    return true;
  }
  static Measurement at(const Series& s, std::size_t j) { return {s.value_at(j), s.sigma_at(j)}; }
  /// Not part of the alignment: the static period has v = 0 by definition (§3.2.4).
  static void align(StaticAlignment& /*a*/, const GpsConfig& /*c*/, const Measurement& /*z*/) {}
};

}  // namespace nav_tune::ekf
