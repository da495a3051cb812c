// Aid source: barometric height (not in the thesis, whose helicopter had no barometer;
// both autopilots take their height from it by default).
//
// z = static pressure, Pa, turned into a pressure height by the ISA troposphere
// (isa_height_m()); h(X) = −x_D + b: the CG height above the NED origin (x_D Down, m)
// plus the baro offset b, m — the difference between the pressure height and the
// height above the origin (the origin's pressure height, the weather, the sensor's own
// offset). H has one entry, −1 on x_D.
//
// The offset is kept by the source itself, outside the 17 filter states, as a one-state
// Kalman filter decoupled from them (PX4 EKF2 keeps the offsets of its height sources
// the same way, its BiasEstimator): the first measurement after initialisation starts
// it at b = z − (−x_D) with the variance of that difference, H P Hᵀ + R, and is not fused
// (kStartedOffset). Then
// * BaroConfig::offset_state false: b stays there (a constant calibration);
// * true: b is a random walk (offset_drift_var_m2ps), and each measurement updates the
//   filter and b together with the joint gain of the augmented state [X; b] with
//   H_aug = [H 1] and the cross-covariance of X and b taken as zero: S = H P Hᵀ + P_b +
//   R is fused through the shared step with R + P_b (K_X = P Hᵀ S⁻¹), and b gets
//   K_b = P_b S⁻¹ of the same innovation. Dropping the cross-covariance the update
//   creates makes b a little overconfident; it keeps the filter's 17 states, its
//   covariance and the cost of every other update untouched.
// The record's R is then R + P_b (the variance the innovation was weighted with).
#pragma once

#include <Eigen/Core>
#include <cmath>
#include <cstddef>

#include "nav_tune/ekf/alignment.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/measurement.hpp"
#include "nav_tune/ekf/series.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// The barometer.
struct BaroConfig {
  bool enabled = true;
  double latency_s = 0.0;  ///< arrival − validity, s
  /// R of the pressure height, m². 4 m² (σ 2 m) is ArduPilot's EK3_ALT_M_NSE default
  /// (PX4's EKF2_BARO_NOISE is 3.5 m): prop wash and ground effect, not the sensor's
  /// few-centimetre noise, set it.
  double height_var_m2 = 4.0;
  /// Estimate the offset as a random walk (file comment); false: constant after the
  /// first measurement.
  bool offset_state = false;
  /// Random-walk spectral density of the offset, m²/s (0.01: 0.1 m/√s, about 1 m of
  /// drift in 100 s, the order of a baro against GPS height in a flight's weather).
  double offset_drift_var_m2ps = 0.01;
  double qnh_pa = 101325.0;  ///< sea-level reference pressure of the ISA height, Pa
  double gate_chi2 = kChi2Dof1;
};

/// ISA troposphere pressure height, m, of static pressure `p_pa` against the sea-level
/// pressure `qnh_pa`: (T₀/L)(1 − (p/p₀)^(R L / g M)), T₀ = 288.15 K, L = 0.0065 K/m
/// (ICAO Doc 7488; the formula both autopilots use). Not finite for p ≤ 0.
inline double isa_height_m(double p_pa, double qnh_pa) {
  constexpr double kT0OverL = 288.15 / 0.0065;  // m
  constexpr double kExponent = 0.190263;        // R L / (g M), dry air
  return kT0OverL * (1.0 - std::pow(p_pa / qnh_pa, kExponent));
}

/// The barometer's prediction without the offset: the CG height above the origin, −x_D.
inline Prediction<1> predict_baro(const StateVector& x) {
  Prediction<1> p;
  p.h[0] = -x[kPos + 2];
  p.H(0, kPos + 2) = -1.0;
  p.columns = state_columns(kPos + 2, 1);
  return p;
}

/// The barometric height aid source (the interface: aid_sources.hpp).
struct Baro {
  static constexpr const char* kName = "baro";
  static constexpr int kDim = 1;
  using SourceConfig = BaroConfig;
  using Series = ScalarSeries;
  struct Measurement {
    double pressure_pa;  ///< static pressure, Pa
  };
  /// The offset b (file comment), kept between updates; reset when the filter starts.
  struct AuxState {
    bool started = false;
    double offset_m = 0.0;    ///< b: pressure height − height above the origin, m
    double offset_var = 0.0;  ///< its variance P_b, m²
    double t = 0.0;           ///< validity time of its last update, s
  };

  template <class WholeConfig>
  static const BaroConfig& config(const WholeConfig& c) {
    return c.baro;
  }
  static double latency_s(const BaroConfig& c) { return c.latency_s; }
  static Prediction<1> predict(const BaroConfig& /*c*/, const PastState& past) {
    return predict_baro(past.x);
  }
  /// The first measurement starts the offset (kStartedOffset; `p` the filter's covariance,
  /// whose P_DD is the offset's uncertainty then); an unusable pressure (not positive,
  /// not finite) is kDegenerate.
  static bool observe(const BaroConfig& c, const PastState& past, const Measurement& z,
                      Prediction<1>& pr, Observation<1>& obs, UpdateStatus& why, AuxState& b,
                      const Covariance& p) {
    const double height = isa_height_m(z.pressure_pa, c.qnh_pa);
    if (!std::isfinite(height)) {
      why = UpdateStatus::kDegenerate;
      return false;
    }
    pr = predict(c, past);
    if (!b.started) {
      const double p_dd = p(kPos + 2, kPos + 2);  // H P Hᵀ, H = −e_D
      b = AuxState{true, height - pr.h[0], p_dd + c.height_var_m2, past.t};
      why = UpdateStatus::kStartedOffset;
      return false;
    }
    if (c.offset_state && past.t > b.t) {
      b.offset_var += c.offset_drift_var_m2ps * (past.t - b.t);
      b.t = past.t;
    }
    const double offset_var = c.offset_state ? b.offset_var : 0.0;
    obs.y[0] = height - (pr.h[0] + b.offset_m);
    obs.r(0, 0) = c.height_var_m2 + offset_var;
    obs.gate_chi2 = c.gate_chi2;
    return true;
  }
  /// After the shared fusion step: the offset's share of an accepted innovation.
  static void after_fusion(const BaroConfig& c, const InnovationRecord& rec, AuxState& b) {
    if (!c.offset_state || !rec.accepted) {
      return;
    }
    const double gain = b.offset_var / rec.S(0, 0);
    b.offset_m += gain * rec.innovation[0];
    b.offset_var -= gain * b.offset_var;
  }
  static Measurement at(const Series& s, std::size_t j) { return {s.value[j]}; }
  static void align(StaticAlignment& /*a*/, const BaroConfig& /*c*/, const Measurement& /*z*/) {}
};

}  // namespace nav_tune::ekf
