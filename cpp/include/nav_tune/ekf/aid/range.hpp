// Aid source: a range altimeter over the terrain (thesis §3.2.3, eq. 19–21), in two
// instances: the sonar (Sonar) and the radar altimeter (Radar), each with its own
// RangeConfig.
//
// z = range from the mount down to the terrain, m (with a valid-echo flag). h(X) =
// −(x_D + (T r)_D) − h_t: the mount's depth below the NED origin (x_D Down, r the mount
// in body FRD about the CG, m) against the terrain height h_t (up positive, m, so C has
// −1 on h_t where eq. 20 prints +1). The thesis' C has only x_D and h_t (eq. 20: the
// mount term a known correction); RangeConfig::mount_jacobian adds the attitude columns.
// R = (σ0 + k·z)² (eq. 21 gives R = f(h) without the function; the simulator's model).
// Readings outside [min_range_m, max_range_m] or without an echo are not applied.
#pragma once

#include <Eigen/Core>
#include <cstddef>

#include "nav_tune/ekf/alignment.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/measurement.hpp"
#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/series.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// One range altimeter, sonar or radar (eq. 19–21).
struct RangeConfig {
  bool enabled = true;
  Eigen::Vector3d position_m = Eigen::Vector3d::Zero();  ///< r_SONAR, body FRD about CG
  double latency_s = 0.0;
  double min_range_m = 0.2;  ///< readings outside [min, max] are not applied
  /// The thesis' sonar still read at a 30 ft (9.1 m) hover and lost the ground at 50 ft
  /// (15.2 m) (§4.1): 10 m is an assumption inside that bracket.
  double max_range_m = 10.0;
  double sigma0_m = 0.05;        ///< R = (sigma0 + sigma_fraction · range)²  (eq. 21)
  double sigma_fraction = 0.01;  ///< per metre of range
  /// false (thesis eq. 20): C has only x_D and h_t; the mount offset is a correction with
  /// the estimated attitude. true: exact Jacobian including the attitude through (T r)_D.
  bool mount_jacobian = false;
  double gate_chi2 = kChi2Dof1;
};

/// Radar altimeter defaults: longer range and coarser than the sonar (assumptions; the
/// thesis' radar was never operated).
inline RangeConfig radar_defaults() {
  RangeConfig r;
  r.min_range_m = 0.5;
  r.max_range_m = 100.0;
  r.sigma0_m = 0.2;
  r.sigma_fraction = 0.01;
  return r;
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

/// What the two range instances share: everything but their name, their configuration
/// and whether they join the alignment.
struct RangeSource {
  static constexpr int kDim = 1;
  using SourceConfig = RangeConfig;
  using Series = RangeSeries;
  struct Measurement {
    double range_m;     ///< range to the terrain, m
    bool valid = true;  ///< the sensor reported an echo
  };

  static double latency_s(const RangeConfig& c) { return c.latency_s; }
  static bool in_range(const RangeConfig& c, const Measurement& z) {
    return z.valid && z.range_m >= c.min_range_m && z.range_m <= c.max_range_m;
  }
  static Prediction<1> predict(const RangeConfig& c, const PastState& past) {
    return predict_range(past.x, c.position_m, c.mount_jacobian);
  }
  /// kOutOfRange without an echo or outside [min, max].
  static bool observe(const RangeConfig& c, const PastState& past, const Measurement& z,
                      Prediction<1>& pr, Observation<1>& obs, UpdateStatus& why) {
    if (!in_range(c, z)) {
      why = UpdateStatus::kOutOfRange;
      return false;
    }
    pr = predict(c, past);
    const double sigma = c.sigma0_m + c.sigma_fraction * z.range_m;  // eq. 21, R = f(h)
    obs.y[0] = z.range_m - pr.h[0];
    obs.r(0, 0) = sigma * sigma;
    obs.gate_chi2 = c.gate_chi2;
    return true;
  }
  static Measurement at(const Series& s, std::size_t j) { return {s.range[j], s.valid[j]}; }
};

/// The sonar: its mean in-range reading of the static period gives the initial terrain
/// height (§3.2.4).
struct Sonar : RangeSource {
  static constexpr const char* kName = "sonar";
  template <class WholeConfig>
  static const RangeConfig& config(const WholeConfig& c) {
    return c.sonar;
  }
  static void align(StaticAlignment& a, const RangeConfig& c, const Measurement& z) {
    if (in_range(c, z)) {
      a.add_sonar(z.range_m);
    }
  }
};

/// The radar altimeter: not part of the alignment (the thesis aligns on the sonar).
struct Radar : RangeSource {
  static constexpr const char* kName = "radar";
  template <class WholeConfig>
  static const RangeConfig& config(const WholeConfig& c) {
    return c.radar;
  }
  static void align(StaticAlignment& /*a*/, const RangeConfig& /*c*/, const Measurement& /*z*/) {}
};

}  // namespace nav_tune::ekf
