// Aid source: GPS antenna position (thesis §3.2.1, eq. 11 and 13).
//
// z = antenna position, NED about the origin, m; h(X) = x + T r_GPS with T the body→NED
// rotation and r_GPS the antenna lever arm (body FRD about the CG, m). The thesis' C is
// [I 0] (eq. 13: the lever-arm term a known correction with the estimated attitude);
// GpsConfig::lever_arm_jacobian adds the exact attitude columns. R: Table 2 or the
// receiver's σ (gps.hpp). Formed at arrival − position_latency_s.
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

/// GPS antenna position (eq. 11, 13): h = x + T r_GPS. With `full` false, H is the
/// thesis' [I 0] (the lever-arm term is a known correction); with `full` true it is
/// the exact Jacobian.
///
/// Kept out of line: compiled on its own, the FMA contraction of R(q) r_GPS (built with
/// -march=x86-64-v3, where GCC contracts a*b + c) does not depend on the update it would
/// be inlined into, and is the one of the filter before the split into aid sources (the
/// inlined form moved the last bit of h in one row: tools/replay_hash.py, aggressive).
[[gnu::noinline]] inline Prediction<3> predict_gps_position(const StateVector& x,
                                                            const Vector3d& r_gps, bool full) {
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

/// The GPS position aid source (the interface: aid_sources.hpp).
struct GpsPosition {
  static constexpr const char* kName = "gps_position";
  static constexpr int kDim = 3;
  using SourceConfig = GpsConfig;
  using Series = Vector3Series;
  struct Measurement {
    Vector3d position_ned;                     ///< antenna position, NED, m
    Vector3d sigma = Vector3d::Constant(NAN);  ///< receiver 1σ per axis, m (NaN: none)
  };

  template <class WholeConfig>
  static const GpsConfig& config(const WholeConfig& c) {
    return c.gps;
  }
  static double latency_s(const GpsConfig& c) { return c.position_latency_s; }
  static Prediction<3> predict(const GpsConfig& c, const PastState& past) {
    return predict_gps_position(past.x, c.antenna_position_m, c.lever_arm_jacobian);
  }
  static bool observe(const GpsConfig& c, const PastState& past, const Measurement& z,
                      Prediction<3>& pr, Observation<3>& obs, UpdateStatus& /*why*/) {
    pr = predict(c, past);
    obs.y = z.position_ned - pr.h;
    obs.r = gps_r(c, c.position_var_m2, z.sigma);
    obs.gate_chi2 = c.horizontal_position_gate_chi2;
    obs.split_vertical = true;
    obs.partial_fusion = c.partial_position_fusion;
    obs.vertical_gate_chi2 = c.vertical_position_gate_chi2;
    obs.reset_timeout_s = c.reset_timeout_s;
    obs.reset_state = kPos;
    return true;
  }
  static Measurement at(const Series& s, std::size_t j) { return {s.value_at(j), s.sigma_at(j)}; }
  /// The mean antenna position during the static period gives the initial position.
  static void align(StaticAlignment& a, const GpsConfig& /*c*/, const Measurement& z) {
    a.add_gps_position(z.position_ned);
  }
};

}  // namespace nav_tune::ekf
