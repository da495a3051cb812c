// Filter configuration: every tunable of the EKF, SI units, defaults = the thesis' Table 2.
//
// Reading of Table 2's units (the table gives numbers without units):
//
// * IMU rows are the diagonal of the CONTINUOUS-time Q of eq. 4 (Ṗ = AP + PAᵀ + Q), so
//   they are variance rates, "per second":
//     σ²_a = 0.01 on each velocity state      → (m/s)²/s   (0.1 m/s/√s white accel noise)
//     σ²_ω = 0.0001 on each quaternion state   → 1/s        (eq. 6 puts it on q0..q3 directly;
//                                                 the renormalising projection removes its
//                                                 radial part, leaving σ²_ω(I − q qᵀ), which
//                                                 equals a body-rate noise density of 2σ_ω)
//     σ²_ba = 0.0001 on each accel bias state  → (m/s²)²/s  (random walk 0.01 m/s²/√s)
//     σ²_bω = 0.000001 on each gyro bias state → (rad/s)²/s (random walk 0.001 rad/s/√s)
//   Position rows are zero (eq. 6: Q11..Q33 = 0).
// * GPS rows are "RTK mode" variances. Read literally as m² they would mean a 5 m (7 m
//   vertical) 1σ RTK solution, and (5 m/s)² velocity noise, which no RTK receiver has;
//   read as cm² and (cm/s)² they are 5 cm / 7 cm and 5 cm/s / 7 cm/s, which is what
//   the thesis' NovAtel RT-2 class receiver delivers. We take cm²: 25 → 0.0025 m²,
//   49 → 0.0049 m², and the same numbers for velocity in (m/s)².
// * Magnetometer σ²_ψ = 1: read as deg² (1° heading noise); 1 rad² (57°) would make the
//   heading update almost inert. Stored in rad²: (π/180)².
// * Sonar σ²_h = f(h): the thesis gives no function. We use σ = σ0 + k·h (h the
//   measured range), the simulator's model, with the constants below as assumptions.
// * Terrain process noise Q17 = f(v̂): not given either. We use
//   Q17 = q0 + k·|v̂_NE|² (m²/s), larger while the vehicle moves over the ground.
// * Latencies and lever arms: the thesis tunes them experimentally (§4.2.1) and lists
//   no values; defaults are 0.
//
// The sensor rows' structs (GpsConfig, MagConfig, RangeConfig, BaroConfig) live with their aid
// sources under aid/; Config holds one per registered source (aid_sources.hpp).
#pragma once

#include <Eigen/Core>

#include "nav_tune/ekf/aid_sources.hpp"

namespace nav_tune::ekf {

/// Continuous-time process noise (eq. 6), variance per second.
struct ProcessNoise {
  Eigen::Vector3d accel_var_m2ps3{0.01, 0.01, 0.01};  ///< Q44..Q66, (m/s)²/s
  double quat_var_ps = 0.0001;                        ///< Q7-10, 1/s, each of q0..q3
  double accel_bias_var_m2ps5 = 0.0001;               ///< Q11-13, (m/s²)²/s
  double gyro_bias_var_rad2ps3 = 0.000001;            ///< Q14-16, (rad/s)²/s
  double terrain_var_m2ps = 1e-4;                     ///< Q17 at rest, m²/s
  double terrain_var_per_speed2_s = 1e-3;             ///< Q17 growth with |v_NE|², s
};

/// Initial covariance (1σ) when the filter initialises from a static period.
struct InitConfig {
  double position_sigma_m = 1.0;
  double velocity_sigma_mps = 0.1;
  /// Per quaternion element (≈ 2.3° of attitude); from a static alignment the heading's
  /// alone (roll and pitch take the levelling's: align_static()).
  double quat_sigma = 0.02;
  double accel_bias_sigma_mps2 = 0.1;
  double gyro_bias_sigma_radps = 0.002;
  double terrain_sigma_m = 1.0;
};

/// The whole filter configuration.
struct Config {
  double gravity_mps2 = 9.80665;  ///< g, down positive in NED
  /// IMU position r_IMU about the CG, body FRD, m (eq. 3 mounting correction).
  Eigen::Vector3d imu_position_m = Eigen::Vector3d::Zero();
  /// Covariance propagation interval, s: 0 = every IMU sample; the thesis uses 0.05 (20 Hz)
  /// while the state propagates at the IMU's 100 Hz.
  double covariance_interval_s = 0.05;
  /// IMU gaps longer than this do not form ω̇ by differencing (ω̇ = 0 for that step).
  double max_imu_dt_s = 0.1;
  /// How an IMU sample relates to time. true: an instantaneous value at its time stamp
  /// (MAVLink HIGHRES_IMU, the simulator, most logged IMUs), so a step from t₀ to t₁
  /// integrates the mean of the two samples (trapezoid) — using the later sample alone
  /// would shift the motion by half a sample (0.45° of heading at 90°/s and 100 Hz).
  /// false: the mean over the interval ending at the stamp (delta-angle/delta-velocity
  /// IMUs, e.g. NovAtel CORRIMUDATA), used as it is.
  bool imu_samples_instantaneous = true;
  /// The body rate of a past state (the GPS velocity's lever-arm term ω̄ × r_GPS): the
  /// mean of the gyro over this window, s, centred on the validity time (the samples
  /// joined linearly; the window clipped to the history). 0: the rate interpolated at
  /// the validity time, one sample's noise — which with a 1.3 m arm and 0.01 rad/s is
  /// 13 mm/s, a receiver's whole velocity noise, and varies with where the validity time
  /// falls between two samples (the variance is (f² + (1 − f)²) σ² at fraction f), so the
  /// likelihood of a latency ripples with the IMU's period.
  double rate_window_s = 0.05;
  ProcessNoise process;
  // One SourceConfig per aid source (aid_sources.hpp; picked by each source's config()).
  GpsConfig gps;
  MagConfig mag;
  RangeConfig sonar;
  RangeConfig radar = radar_defaults();
  BaroConfig baro;
  InitConfig init;
};

}  // namespace nav_tune::ekf
