// Plain C++ checks of the header-only EKF core (no framework): prints every failure and
// returns non-zero if any check failed. Built and run by tests/test_ekf_core.py.
//
// EIGEN_RUNTIME_NO_MALLOC makes Eigen assert if it allocates while allocation is
// switched off; the real-time paths (propagate, every update) run with it off.
#define EIGEN_RUNTIME_NO_MALLOC
#include <Eigen/Cholesky>
#include <Eigen/Geometry>  // cross products, inverse
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <memory>
#include <string>

#include "nav_tune/ekf/aid_sources.hpp"
#include "nav_tune/ekf/column.hpp"
#include "nav_tune/ekf/config.hpp"
#include "nav_tune/ekf/filter.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/measurement.hpp"
#include "nav_tune/ekf/models.hpp"
#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/state.hpp"

namespace ekf = nav_tune::ekf;
using Eigen::Vector3d;
using ekf::Covariance;
using ekf::StateVector;

namespace {

int g_failures = 0;
int g_checks = 0;

void check(bool ok, const std::string& what) {
  ++g_checks;
  if (!ok) {
    ++g_failures;
    std::printf("FAIL: %s\n", what.c_str());
  }
}

void check_near(double got, double want, double tol, const std::string& what) {
  const bool ok = std::fabs(got - want) <= tol;
  ++g_checks;
  if (!ok) {
    ++g_failures;
    std::printf("FAIL: %s: got %.17g want %.17g (|diff| %.3g > tol %.3g)\n", what.c_str(), got,
                want, std::fabs(got - want), tol);
  }
}

constexpr double kG = 9.80665;
using Fixed = ekf::Filter<256>;

/// A representative state: tilted, moving, with biases and terrain.
StateVector sample_state() {
  StateVector x;
  x << 10.0, -4.0, -20.0, 3.0, -1.5, 0.4, 0, 0, 0, 0, 0.05, -0.03, 0.2, 0.004, -0.002, 0.01, 2.5;
  x.segment<4>(ekf::kQuat) = ekf::quat_from_euler(0.2, -0.15, 1.1);
  return x;
}

/// Max |analytic − central difference| over a Jacobian, relative to max(1, |entry|).
template <int M, class Fn>
double fd_error(const Eigen::Matrix<double, M, ekf::kNumStates>& analytic, const StateVector& x,
                Fn fn) {
  constexpr double kStep = 1e-6;
  double worst = 0.0;
  for (int j = 0; j < ekf::kNumStates; ++j) {
    StateVector xp = x, xm = x;
    xp[j] += kStep;
    xm[j] -= kStep;
    const Eigen::Matrix<double, M, 1> d = (fn(xp) - fn(xm)) / (2.0 * kStep);
    for (int i = 0; i < M; ++i) {
      const double err = std::fabs(analytic(i, j) - d[i]) / std::max(1.0, std::fabs(d[i]));
      worst = std::max(worst, err);
    }
  }
  return worst;
}

void test_jacobians() {
  const StateVector x = sample_state();
  const Vector3d r_imu(0.3, -0.1, 0.2);
  const ekf::ImuInput u{Vector3d(0.5, -0.3, -9.5), Vector3d(0.2, -0.4, 0.3),
                        Vector3d(1.0, -2.0, 0.5)};
  const double tol = 1e-8;
  const Covariance a = ekf::process_jacobian(x, u, r_imu);
  check(
      fd_error<17>(
          a, x, [&](const StateVector& s) { return ekf::process_function(s, u, r_imu, kG); }) < tol,
      "propagation Jacobian A matches finite differences");

  const Vector3d r_gps(-1.2, 0.1, -0.6);
  const Vector3d gyro(0.3, -0.2, 0.5);
  const auto gp = ekf::predict_gps_position(x, r_gps, true);
  check(fd_error<3>(gp.H, x,
                    [&](const StateVector& s) {
                      return ekf::predict_gps_position(s, r_gps, true).h;
                    }) < tol,
        "GPS position Jacobian matches finite differences");
  const auto gv = ekf::predict_gps_velocity(x, gyro, r_gps, true);
  check(fd_error<3>(gv.H, x,
                    [&](const StateVector& s) {
                      return ekf::predict_gps_velocity(s, gyro, r_gps, true).h;
                    }) < tol,
        "GPS velocity Jacobian matches finite differences");
  const auto hd = ekf::predict_heading(x);
  check(fd_error<1>(hd.H, x, [&](const StateVector& s) { return ekf::predict_heading(s).h; }) < tol,
        "heading Jacobian matches finite differences");
  const Vector3d r_son(-2.0, 0.05, 0.4);
  const auto rg = ekf::predict_range(x, r_son, true);
  check(
      fd_error<1>(rg.H, x,
                  [&](const StateVector& s) { return ekf::predict_range(s, r_son, true).h; }) < tol,
      "range Jacobian matches finite differences");

  // Prediction::columns names every column where H may be non-zero (the update reads P
  // only there): outside it H is zero, and for the exact Jacobians perturbing the state
  // there leaves h unchanged too (the thesis' reduced Jacobians leave out the attitude
  // dependence of the lever-arm terms on purpose).
  auto columns_cover = [&](const auto& pr, auto h_of, bool exact, const std::string& what) {
    bool ok = true;
    for (int j = 0; j < ekf::kNumStates; ++j) {
      if ((pr.columns >> j) & 1u) {
        continue;
      }
      StateVector s = x;
      s[j] += 0.37;
      ok = ok && pr.H.col(j).isZero(0.0) && (!exact || h_of(s) == pr.h);
    }
    check(ok, what + ": H outside the named columns is zero");
  };
  for (bool full : {false, true}) {
    const std::string tag = full ? " (exact Jacobian)" : " (thesis Jacobian)";
    columns_cover(
        ekf::predict_gps_position(x, r_gps, full),
        [&](const StateVector& s) { return ekf::predict_gps_position(s, r_gps, full).h; }, full,
        "GPS position" + tag);
    columns_cover(
        ekf::predict_gps_velocity(x, gyro, r_gps, full),
        [&](const StateVector& s) { return ekf::predict_gps_velocity(s, gyro, r_gps, full).h; },
        full, "GPS velocity" + tag);
    columns_cover(
        ekf::predict_range(x, r_son, full),
        [&](const StateVector& s) { return ekf::predict_range(s, r_son, full).h; }, full,
        "range" + tag);
  }
  columns_cover(
      hd, [&](const StateVector& s) { return ekf::predict_heading(s).h; }, true, "heading");
  check(ekf::predict_gps_position(x, r_gps, false).columns == ekf::state_columns(ekf::kPos, 3),
        "thesis GPS position Jacobian: three columns");

  // The thesis' reduced Jacobians (eq. 13, 14, 20) are the exact ones without the
  // attitude (and gyro-bias) columns.
  auto reduced = [](auto h) {
    h.template middleCols<4>(ekf::kQuat).setZero();
    h.template middleCols<3>(ekf::kGyroBias).setZero();
    return h;
  };
  check(ekf::predict_gps_position(x, r_gps, false).H == reduced(gp.H), "eq. 13 C_GPSpos");
  check(ekf::predict_gps_velocity(x, gyro, r_gps, false).H == reduced(gv.H), "eq. 14 C_GPSvel");
  check(ekf::predict_range(x, r_son, false).H == reduced(rg.H), "eq. 20 C_sonar");

  // The renormalisation Jacobian used for the covariance projection.
  const ekf::Quat q(0.9, 0.2, -0.3, 0.25);
  const Eigen::Matrix4d j = ekf::normalize_jacobian(q);
  double worst = 0.0;
  for (int k = 0; k < 4; ++k) {
    ekf::Quat qp = q, qm = q;
    qp[k] += 1e-6;
    qm[k] -= 1e-6;
    const ekf::Quat d = (qp / qp.norm() - qm / qm.norm()) / 2e-6;
    worst = std::max(worst, (j.col(k) - d).cwiseAbs().maxCoeff());
  }
  check(worst < 1e-8, "renormalisation Jacobian matches finite differences");
}

ekf::Config test_config() {
  ekf::Config cfg;
  cfg.imu_position_m = Vector3d(0.05, 0.0, 0.1);
  cfg.gps.antenna_position_m = Vector3d(-1.2, 0.0, -0.6);
  cfg.gps.position_latency_s = 0.05;
  cfg.gps.velocity_latency_s = 0.12;
  cfg.sonar.position_m = Vector3d(-2.0, 0.0, 0.3);
  cfg.mag.declination_rad = 0.05;
  return cfg;
}

Covariance initial_covariance() {
  StateVector d;
  d << 1, 1, 1, 0.1, 0.1, 0.1, 0.02, 0.02, 0.02, 0.02, 0.05, 0.05, 0.05, 0.002, 0.002, 0.002, 1;
  return d.cwiseProduct(d).asDiagonal();
}

/// Every registered aid source through the interface the filter calls (aid_sources.hpp):
/// its predict()'s Jacobian against finite differences (with the exact Jacobians), H zero
/// outside Prediction::columns (with the thesis' and the exact ones), its SensorId,
/// dimension and name. A new aid source gets these checks by being registered.
void test_aid_sources() {
  ekf::PastState past;
  past.t = 0.0;
  past.x = sample_state();
  past.gyro = Vector3d(0.3, -0.2, 0.5);
  for (const bool full : {true, false}) {
    ekf::Config cfg = test_config();
    cfg.gps.lever_arm_jacobian = full;
    cfg.sonar.mount_jacobian = full;
    cfg.radar.mount_jacobian = full;
    cfg.radar.position_m = Vector3d(0.5, -0.2, 0.35);
    ekf::AidSources::for_each([&](auto source) {
      using S = typename decltype(source)::type;
      const auto& c = S::config(cfg);
      const auto pr = S::predict(c, past);
      const auto h_of = [&](const StateVector& s) {
        ekf::PastState at = past;
        at.x = s;
        return S::predict(c, at).h;
      };
      const std::string what = std::string(S::kName) + (full ? " (exact Jacobian)" : " (thesis)");
      if (full) {
        check(fd_error<S::kDim>(pr.H, past.x, h_of) < 1e-8,
              what + ": predict() Jacobian matches finite differences");
      }
      bool zero_outside = true;
      for (int j = 0; j < ekf::kNumStates; ++j) {
        if (((pr.columns >> j) & 1u) == 0u) {
          StateVector s = past.x;
          s[j] += 0.37;
          zero_outside = zero_outside && pr.H.col(j).isZero(0.0) && (!full || h_of(s) == pr.h);
        }
      }
      check(zero_outside, what + ": H outside Prediction::columns is zero");
    });
  }
  int k = 0;
  ekf::AidSources::for_each([&](auto source) {
    using S = typename decltype(source)::type;
    check(static_cast<int>(ekf::sensor_id<S>) == k &&
              ekf::AidSources::dims[static_cast<std::size_t>(k)] == S::kDim,
          std::string(S::kName) + ": SensorId is its position in AidSources");
    ++k;
  });
  check(ekf::kNumSensors == 6 && k == ekf::kNumSensors, "six aid sources registered");
  check(ekf::sensor_id<ekf::GpsPosition> == ekf::SensorId::kGpsPosition &&
            ekf::sensor_id<ekf::GpsVelocity> == ekf::SensorId::kGpsVelocity &&
            ekf::sensor_id<ekf::MagHeading> == ekf::SensorId::kMagHeading &&
            ekf::sensor_id<ekf::Sonar> == ekf::SensorId::kSonar &&
            ekf::sensor_id<ekf::Radar> == ekf::SensorId::kRadar &&
            ekf::sensor_id<ekf::Baro> == ekf::SensorId::kBaro,
        "SensorId enumerators in AidSources order");
}

/// A deterministic manoeuvre with every kind of update. The measurements come from a
/// second filter driven by the same IMU without updates (the "truth"), plus small
/// deterministic perturbations, so most updates pass their gates.
void run_manoeuvre(Fixed& f, Fixed& truth, int steps, bool check_invariants) {
  const double dt = 0.01;
  const ekf::Config& c = f.config();
  const Vector3d b_ned(0.25e-4 * std::cos(c.mag.declination_rad),
                       0.25e-4 * std::sin(c.mag.declination_rad), 0.4e-4);
  for (int k = 1; k <= steps; ++k) {
    const double t = k * dt;
    const Vector3d gyro(0.3 * std::sin(0.7 * t), 0.2 * std::cos(0.5 * t), 0.4 * std::sin(0.3 * t));
    const Vector3d accel(0.8 * std::sin(0.9 * t), -0.5 * std::cos(0.4 * t),
                         -kG + 0.3 * std::sin(t));
    f.propagate(t, accel, gyro);
    truth.propagate(t, accel, gyro);
    const StateVector& x = truth.state();
    const Eigen::Matrix3d rot = ekf::rotation_matrix(ekf::attitude(x));
    const double wiggle = std::sin(1.3 * k);
    if (k % 20 == 0) {
      // Each GPS quantity is the truth at its own validity time (arrival − latency).
      ekf::PastState at_pos, at_vel;
      truth.history().lookup(t - c.gps.position_latency_s, at_pos);
      truth.history().lookup(t - c.gps.velocity_latency_s, at_vel);
      const Eigen::Matrix3d rp = ekf::rotation_matrix(ekf::attitude(at_pos.x));
      const Eigen::Matrix3d rv = ekf::rotation_matrix(ekf::attitude(at_vel.x));
      const Vector3d p = ekf::position(at_pos.x) + rp * c.gps.antenna_position_m;
      const Vector3d w = at_vel.gyro - ekf::gyro_bias(at_vel.x);
      const Vector3d v = ekf::velocity(at_vel.x) + rv * w.cross(c.gps.antenna_position_m);
      f.update<ekf::GpsPosition>(
          t, {p + 0.03 * Vector3d(wiggle, -wiggle, 0.5 * wiggle), Vector3d(0.02, 0.02, 0.03)});
      f.update<ekf::GpsVelocity>(t, {v + 0.02 * Vector3d(-wiggle, wiggle, wiggle)});
    }
    if (k % 5 == 0) {
      const Vector3d m = rot.transpose() * b_ned;
      f.update<ekf::MagHeading>(t, {m + 1e-7 * Vector3d(wiggle, 0.0, -wiggle)});
    }
    if (k % 10 == 0) {
      const double range = -(x[ekf::kPos + 2] + (rot * c.sonar.position_m)[2]) - x[ekf::kTerrain];
      f.update<ekf::Sonar>(t, {range + 0.02 * wiggle});
    }
    if (k % 10 == 5) {  // pressure of the true height over a 300 m-high origin
      const double height = 300.0 - x[ekf::kPos + 2] + 0.05 * wiggle;
      f.update<ekf::Baro>(t,
                          {101325.0 * std::pow(1.0 - height / (288.15 / 0.0065), 1.0 / 0.190263)});
    }
    if (check_invariants && k % 50 == 0) {
      const double qn = ekf::attitude(f.state()).norm();
      if (std::fabs(qn - 1.0) > 1e-12) {
        check(false, "quaternion unit at step " + std::to_string(k));
      }
      const Covariance& p = f.covariance();
      if (!(p - p.transpose()).isZero(0.0)) {
        check(false, "covariance symmetric at step " + std::to_string(k));
      }
      // LDLᵀ with pivoting keeps the inertia (Sylvester): P is PSD iff D ≥ 0. The
      // quaternion block has one zero eigenvalue by construction, so allow round-off
      // (and ignore LDLT's info(), which flags that exact singularity).
      const Eigen::LDLT<Covariance> ldlt(p);
      const auto dd = ldlt.vectorD();
      if (!dd.allFinite() || dd.minCoeff() < -1e-12 * dd.cwiseAbs().maxCoeff()) {
        char buf[120];
        std::snprintf(buf, sizeof buf, "covariance PSD at step %d: min D %g, max D %g", k,
                      dd.minCoeff(), dd.maxCoeff());
        check(false, buf);
      }
    }
  }
}

StateVector level_state(double yaw = 0.0) {
  StateVector x = StateVector::Zero();
  x.segment<4>(ekf::kQuat) = ekf::quat_from_euler(0.0, 0.0, yaw);
  return x;
}

void test_invariants_and_no_malloc() {
  auto f = std::make_unique<Fixed>(test_config());
  auto truth = std::make_unique<Fixed>(test_config());
  StateVector x = level_state();
  x[ekf::kPos + 2] = -10.0;
  x[ekf::kTerrain] = 7.0;
  f->initialise(0.0, x, initial_covariance());
  truth->initialise(0.0, x, initial_covariance());
  const int failures_before = g_failures;
  Eigen::internal::set_is_malloc_allowed(false);
  run_manoeuvre(*f, *truth, 6000, true);
  Eigen::internal::set_is_malloc_allowed(true);
  check(g_failures == failures_before, "quaternion unit and P symmetric PSD over 6000 steps");
  check(std::fabs(ekf::attitude(f->state()).norm() - 1.0) < 1e-12, "final quaternion unit");

  // The same with the exact lever-arm and mount Jacobians (attitude observed through them).
  ekf::Config full = test_config();
  full.gps.lever_arm_jacobian = true;
  full.sonar.mount_jacobian = true;
  f = std::make_unique<Fixed>(full);
  truth = std::make_unique<Fixed>(full);
  f->initialise(0.0, x, initial_covariance());
  truth->initialise(0.0, x, initial_covariance());
  const int failures_full = g_failures;
  Eigen::internal::set_is_malloc_allowed(false);
  run_manoeuvre(*f, *truth, 3000, true);
  Eigen::internal::set_is_malloc_allowed(true);
  check(g_failures == failures_full, "invariants hold with the exact lever-arm Jacobians");
  check((ekf::position(f->state()) - ekf::position(truth->state())).norm() < 0.1,
        "estimate tracks the truth within 0.1 m");
}

void test_covariance_interval() {
  ekf::Config cfg = test_config();
  cfg.covariance_interval_s = 0.05;  // the thesis' 20 Hz with a 100 Hz IMU
  Fixed f(cfg);
  f.initialise(0.0, level_state(), initial_covariance());
  const Covariance p0 = f.covariance();
  for (int k = 1; k <= 4; ++k) {
    f.propagate(0.01 * k, Vector3d(0.0, 0.0, -kG), Vector3d::Zero());
  }
  check(f.covariance() == p0, "P held between covariance propagations");
  f.propagate(0.05, Vector3d(0.0, 0.0, -kG), Vector3d::Zero());
  check(f.covariance() != p0, "P propagated after 0.05 s");
  // Mostly P_vv T² (0.1² · 0.05²); the attitude's tilt variance adds ~2.4e-7 via ½A²T².
  check_near(f.covariance()(ekf::kPos, ekf::kPos), 1.0 + 0.01 * 0.05 * 0.05, 1e-6,
             "position variance grows by P_vv T² over one interval");
}

void test_static_rest() {
  // Tilted and yawed, IMU off the CG: at rest the IMU measures f = Tᵀ(0, 0, −g).
  ekf::Config cfg = test_config();
  cfg.covariance_interval_s = 0.0;  // P every sample
  Fixed f(cfg);
  StateVector x = StateVector::Zero();
  const ekf::Quat q = ekf::quat_from_euler(0.1, -0.2, 2.0);
  x.segment<4>(ekf::kQuat) = q;
  f.initialise(0.0, x, initial_covariance());
  const Vector3d accel = ekf::rotation_matrix(q).transpose() * Vector3d(0.0, 0.0, -kG);
  for (int k = 1; k <= 1000; ++k) {
    f.propagate(0.01 * k, accel, Vector3d::Zero());
  }
  check(ekf::position(f.state()).norm() < 1e-9, "static IMU: position stays at 0");
  check(ekf::velocity(f.state()).norm() < 1e-10, "static IMU: velocity stays 0");
  check((ekf::attitude(f.state()) - q).norm() < 1e-14, "static IMU: attitude unchanged");
}

void test_constant_acceleration() {
  ekf::Config cfg = test_config();
  cfg.imu_position_m.setZero();
  Fixed f(cfg);
  f.initialise(0.0, level_state(), initial_covariance());
  const double a = 1.5;
  const int n = 300;
  for (int k = 1; k <= n; ++k) {
    f.propagate(0.01 * k, Vector3d(a, 0.0, -kG), Vector3d::Zero());
  }
  const double t = 0.01 * n;
  check_near(f.state()[ekf::kPos], 0.5 * a * t * t, 1e-9, "constant acceleration: x = ½at²");
  check_near(f.state()[ekf::kVel], a * t, 1e-10, "constant acceleration: v = at");
  check_near(f.state()[ekf::kPos + 2], 0.0, 1e-10, "constant acceleration: no vertical drift");
}

void test_gps_lever_arm() {
  ekf::Config cfg = test_config();
  cfg.gps.position_latency_s = 0.0;
  Fixed f(cfg);
  // Yaw 90°: the antenna 1.2 m behind the CG is 1.2 m West, 0.6 m above.
  f.initialise(0.0, level_state(M_PI / 2), initial_covariance());
  const Vector3d antenna(0.0, -1.2, -0.6);
  ekf::InnovationRecord r = f.update<ekf::GpsPosition>(0.0, {antenna});
  check(r.accepted && r.status == ekf::UpdateStatus::kAccepted, "GPS at the antenna accepted");
  check(r.innovation.norm() < 1e-12, "lever arm explains the antenna position exactly");
  check(ekf::position(f.state()).norm() < 1e-12, "no correction for a consistent fix");
  f.initialise(0.0, level_state(M_PI / 2), initial_covariance());  // P back to 1 m²
  r = f.update<ekf::GpsPosition>(0.0, {antenna + Vector3d(0.5, 0.0, 0.0)});
  check(r.accepted, "offset GPS accepted");
  check_near(r.innovation[0], 0.5, 1e-12, "innovation = measurement − (x + T r)");
  check(f.state()[ekf::kPos] > 0.4 && f.state()[ekf::kPos] < 0.5, "pulled toward the fix");
  check(r.dim == 3 && r.sensor == ekf::SensorId::kGpsPosition, "record dimension and sensor");
  check_near(r.S(0, 0), 1.0 + cfg.gps.position_var_m2[0], 1e-12, "S = HPHᵀ + R");
  check_near(r.R(2, 2), cfg.gps.position_var_m2[2], 0.0, "R from the configuration");
  r = f.update<ekf::GpsPosition>(0.0, {antenna, Vector3d(0.1, 0.2, 0.3)});
  check_near(r.R(1, 1), cfg.gps.position_var_m2[1], 0.0, "receiver σ ignored unless enabled");
  ekf::Config with_sigma = cfg;
  with_sigma.gps.use_receiver_sigma = true;
  Fixed g(with_sigma);
  g.initialise(0.0, level_state(M_PI / 2), initial_covariance());
  r = g.update<ekf::GpsPosition>(0.0, {antenna, Vector3d(0.1, NAN, 0.3)});
  check_near(r.R(0, 0), 0.01, 1e-15, "receiver σ sets R");
  check_near(r.R(1, 1), cfg.gps.position_var_m2[1], 0.0, "NaN σ falls back to the configuration");
}

void test_gps_velocity_lever_arm_noise() {
  // R of a velocity update holds the lever-arm term's noise: σ²_ω T(|r|²I − rrᵀ)Tᵀ with
  // σ²_ω = N² / rate_window_s before any IMU step (aid/gps_velocity.hpp).
  ekf::Config cfg = test_config();
  cfg.gps.velocity_latency_s = 0.0;
  cfg.gps.lever_arm_gyro_var_rad2ps = 4e-4;
  Fixed f(cfg);
  f.initialise(0.0, level_state(M_PI / 2), initial_covariance());
  const ekf::InnovationRecord r = f.update<ekf::GpsVelocity>(0.0, {Vector3d::Zero()});
  const Vector3d arm = cfg.gps.antenna_position_m;
  const Eigen::Matrix3d rot = ekf::rotation_matrix(ekf::attitude(level_state(M_PI / 2)));
  const Vector3d arm_ned = rot * arm;
  const double var = 4e-4 / cfg.rate_window_s;
  const Eigen::Matrix3d want =
      Eigen::Matrix3d(cfg.gps.velocity_var_m2ps2.asDiagonal()) +
      var * (arm.squaredNorm() * Eigen::Matrix3d::Identity() - arm_ned * arm_ned.transpose());
  check((r.R - want).cwiseAbs().maxCoeff() < 1e-15, "R = configured + lever-arm rate noise");
  // Yawed 90°, north is body −y, moved by the yaw and roll rates through the arm's 1.2 m
  // forward and 0.6 m up; east is body x, moved by the pitch rate through the 0.6 m alone.
  check_near(r.R(0, 0) - cfg.gps.velocity_var_m2ps2[0], var * (1.2 * 1.2 + 0.6 * 0.6), 1e-15,
             "north: yaw and roll rate noise through the arm");
  check_near(r.R(1, 1) - cfg.gps.velocity_var_m2ps2[1], var * 0.6 * 0.6, 1e-15,
             "east: pitch rate noise through the arm's height");
}

void test_gate() {
  ekf::Config cfg = test_config();
  cfg.gps.velocity_latency_s = 0.0;
  Fixed f(cfg);
  f.initialise(0.0, level_state(), initial_covariance());
  const StateVector before = f.state();
  const double sigma = std::sqrt(0.01 + cfg.gps.velocity_var_m2ps2[0]);
  const ekf::InnovationRecord r =
      f.update<ekf::GpsVelocity>(0.0, {Vector3d(100.0 * sigma, 0.0, 0.0)});
  check(!r.accepted && r.status == ekf::UpdateStatus::kRejectedGate, "100σ outlier rejected");
  check_near(r.nis, 1e4, 1e-6, "NIS of a 100σ outlier is 10⁴");
  check(r.gate_ratio > 1.0, "gate ratio > 1 recorded");
  check_near(r.innovation[0], 100.0 * sigma, 1e-12, "rejected innovation recorded");
  check(f.state() == before, "rejected update leaves the state");
  const ekf::InnovationRecord ok = f.update<ekf::GpsVelocity>(0.0, {Vector3d(sigma, 0.0, 0.0)});
  check(ok.accepted && ok.gate_ratio < 1.0, "1σ measurement accepted");
}

void test_split_gate_and_reset() {
  ekf::Config cfg = test_config();
  cfg.gps.position_latency_s = 0.0;
  cfg.gps.antenna_position_m.setZero();
  cfg.gps.reset_timeout_s = 1.0;
  Fixed f(cfg);
  f.initialise(0.0, level_state(), initial_covariance());
  const StateVector before = f.state();
  const double sd = std::sqrt(1.0 + cfg.gps.position_var_m2[2]);  // P = 1 m² (initial_covariance)
  // A good horizontal fix with a 10σ height: only the height is rejected.
  ekf::InnovationRecord r = f.update<ekf::GpsPosition>(0.0, {Vector3d(0.3, -0.2, 10.0 * sd)});
  check(!r.accepted && r.status == ekf::UpdateStatus::kRejectedVertical,
        "bad height alone rejected");
  check_near(r.gate_ratio, 100.0 / cfg.gps.vertical_position_gate_chi2, 1e-9, "vertical ratio");
  check(f.state()[ekf::kPos] > 0.25 && f.state()[ekf::kPos + 1] < -0.15, "horizontal fused");
  check_near(f.state()[ekf::kPos + 2], before[ekf::kPos + 2], 1e-12, "height untouched");
  // Fused whole or not at all (the tune's screening): the same fix rejected, nothing moved.
  ekf::Config whole_cfg = cfg;
  whole_cfg.gps.partial_position_fusion = false;
  Fixed whole(whole_cfg);
  whole.initialise(0.0, level_state(), initial_covariance());
  r = whole.update<ekf::GpsPosition>(0.0, {Vector3d(0.3, -0.2, 10.0 * sd)});
  check(r.status == ekf::UpdateStatus::kRejectedGate, "whole fix rejected");
  check_near((whole.state() - before).norm(), 0.0, 0.0, "state untouched");
  // Rejected on both for longer than the timeout: reset to the measurement, P to R.
  f.initialise(0.0, level_state(), initial_covariance());
  const Vector3d far(100.0, -50.0, 30.0);
  r = f.update<ekf::GpsPosition>(0.5, {far});
  check(r.status == ekf::UpdateStatus::kRejectedGate, "within the timeout: rejected");
  r = f.update<ekf::GpsPosition>(1.5, {far});
  check(r.status == ekf::UpdateStatus::kReset, "after the timeout: reset");
  for (int i = 0; i < 3; ++i) {
    check_near(f.state()[ekf::kPos + i], far[i], 1e-9, "position reset to the fix");
    check_near(f.covariance()(ekf::kPos + i, ekf::kPos + i), cfg.gps.position_var_m2[i], 0.0,
               "variance reset to R");
    check_near(f.covariance()(ekf::kPos + i, ekf::kVel), 0.0, 0.0, "cross-covariance cleared");
  }
  r = f.update<ekf::GpsPosition>(1.6, {far});
  check(r.accepted, "the next fix fuses");
}

void test_latency_history() {
  ekf::Config cfg = test_config();
  cfg.imu_position_m.setZero();
  cfg.gps.antenna_position_m.setZero();
  cfg.gps.position_latency_s = 0.1;
  Fixed f(cfg);
  StateVector x = level_state();
  x[ekf::kVel] = 2.0;  // 2 m/s north
  f.initialise(0.0, x, initial_covariance());
  for (int k = 1; k <= 100; ++k) {
    f.propagate(0.01 * k, Vector3d(0.0, 0.0, -kG), Vector3d::Zero());
  }
  ekf::PastState past;
  check(f.history().lookup(0.9, past), "history holds t − 0.1");
  check_near(past.x[ekf::kPos], 1.8, 1e-12, "history: position at t − latency");
  check(f.history().lookup(0.855, past), "history interpolates");
  check_near(past.x[ekf::kPos], 1.71, 1e-12, "history: interpolated position");
  check(!f.history().lookup(-1.0, past), "history refuses times older than it holds");
  // A fix of the position at 0.9 s arriving at 1.0 s is consistent: zero innovation.
  const ekf::InnovationRecord r = f.update<ekf::GpsPosition>(1.0, {Vector3d(1.8, 0.0, 0.0)});
  check_near(r.valid_time, 0.9, 1e-15, "validity time = arrival − latency");
  check(r.accepted && r.innovation.norm() < 1e-12, "innovation formed at t − latency");
  // The velocity latency is separate (0.12 s) and would fail with a too-old history.
  Fixed small(cfg);
  small.initialise(0.0, x, initial_covariance());
  const ekf::InnovationRecord old = small.update<ekf::GpsPosition>(0.0, {Vector3d::Zero()});
  check(old.status == ekf::UpdateStatus::kNoHistory && !old.accepted, "no history recorded");

  // Ring buffer wrap-around keeps the newest Capacity entries.
  ekf::StateHistory<4> h;
  for (int k = 0; k < 10; ++k) {
    StateVector s = StateVector::Zero();
    s[0] = k;
    h.push(k, s, Vector3d::Zero());
  }
  check(h.size() == 4 && h.at(0).t == 6.0 && h.newest().t == 9.0, "ring buffer wraps");
  check(h.lookup(7.5, past) && past.x[0] == 7.5, "ring buffer lookup after wrap");
}

void test_heading_update() {
  ekf::Config cfg = test_config();
  cfg.mag.latency_s = 0.0;
  Fixed f(cfg);
  StateVector x = StateVector::Zero();
  const double roll = 0.15, pitch = -0.1, yaw = 0.5;
  x.segment<4>(ekf::kQuat) = ekf::quat_from_euler(roll, pitch, yaw);
  f.initialise(0.0, x, initial_covariance());
  const Covariance p0 = f.covariance();
  const StateVector x0 = f.state();
  // Field of a vehicle whose true heading is yaw + 0.05, dip 60°, declination from cfg.
  const double d = cfg.mag.declination_rad;
  const Vector3d b_ned(std::cos(1.047) * std::cos(d), std::cos(1.047) * std::sin(d),
                       std::sin(1.047));
  const ekf::Quat q_true = ekf::quat_from_euler(roll, pitch, yaw + 0.05);
  const Vector3d m_body = ekf::rotation_matrix(q_true).transpose() * b_ned;
  const ekf::InnovationRecord r = f.update<ekf::MagHeading>(0.0, {m_body});
  check(r.accepted && r.dim == 1, "heading update accepted");
  check_near(r.innovation[0], 0.05, 1e-9, "heading innovation = true − estimated yaw");
  // H is the innovation's own dependence on the attitude, tilt included (the field is
  // projected with the estimated roll and pitch): −∂y/∂q by central differences of
  // y(q) = declination − direction of R(q) m_body.
  const auto innovation_at = [&](const ekf::Quat& q) {
    const Vector3d m = ekf::rotation_matrix(q) * m_body;
    return d - std::atan2(m.y(), m.x());
  };
  ekf::Prediction<1> pr;
  pr.H.setZero();
  for (int i = 0; i < 4; ++i) {
    ekf::Quat qp = ekf::attitude(x0), qm = qp;
    qp[i] += 1e-7;
    qm[i] -= 1e-7;
    pr.H(0, ekf::kQuat + i) = -(innovation_at(qp) - innovation_at(qm)) / 2e-7;
  }
  {
    // The tilt part is there: ∂ψ/∂q alone (predict_heading) differs from it.
    const double tilt_part = (pr.H - ekf::predict_heading(x0).H).cwiseAbs().maxCoeff();
    check(tilt_part > 1e-3,
          "heading H carries the tilt (|H − ∂ψ/∂q| = " + std::to_string(tilt_part) + ")");
  }
  // The covariance is the Joseph form of the heading-restricted gain, formed densely:
  // K = P Hᵀ/S with its quaternion rows projected on the rotation about Down.
  {
    const double s = (pr.H * p0 * pr.H.transpose())(0, 0) + cfg.mag.heading_var_rad2;
    StateVector k = p0 * pr.H.transpose() / s;
    const ekf::Quat v = 0.5 * ekf::quat_multiply(ekf::Quat(0.0, 0.0, 0.0, 1.0), ekf::attitude(x0));
    k.segment<4>(ekf::kQuat) = (v.dot(k.segment<4>(ekf::kQuat)) / v.squaredNorm()) * v;
    const Covariance ikh = Covariance::Identity() - k * pr.H;
    Covariance joseph = ikh * p0 * ikh.transpose() + k * cfg.mag.heading_var_rad2 * k.transpose();
    StateVector x1 = x0 + k * r.innovation[0];
    ekf::normalize_attitude(x1, joseph);
    const double err = (f.covariance() - joseph).cwiseAbs().maxCoeff();
    // To the central differences' truncation of H (~1e-9 of its entries).
    check(err < 1e-9, "heading update covariance equals the Joseph form of its gain (max |diff| " +
                          std::to_string(err) + ")");
    check((f.state() - x1).cwiseAbs().maxCoeff() < 1e-9, "heading update state X + K y");
  }
  const ekf::Quat q = ekf::attitude(f.state());
  const double new_yaw = ekf::quat_yaw(q);
  check(new_yaw > yaw && new_yaw < yaw + 0.05, "heading pulled toward the magnetometer");
  // Only a rotation about Down: the attitude is Rz(δ) R(q_before), so its roll and pitch
  // (the third row of T) are unchanged.
  const Eigen::RowVector3d row_after = ekf::rotation_matrix(q).row(2);
  const Eigen::RowVector3d row_before =
      ekf::rotation_matrix(ekf::quat_from_euler(roll, pitch, yaw)).row(2);
  check((row_after - row_before).norm() < 1e-12, "heading update leaves roll and pitch");
  const ekf::InnovationRecord vertical = f.update<ekf::MagHeading>(
      0.0, {ekf::rotation_matrix(q).transpose() * Vector3d(0.0, 0.0, 0.5e-4)});
  check(!vertical.accepted && vertical.status == ekf::UpdateStatus::kDegenerate,
        "no heading from a field without horizontal component");
}

void test_range_update() {
  ekf::Config cfg = test_config();
  Fixed f(cfg);
  StateVector x = level_state();
  x[ekf::kPos + 2] = -5.0;  // CG 5 m above the origin
  x[ekf::kTerrain] = 0.0;   // flat terrain at the origin's height
  f.initialise(0.0, x, initial_covariance());
  for (int k = 1; k <= 10; ++k) {
    f.propagate(0.01 * k, Vector3d(0.0, 0.0, -kG), Vector3d::Zero());
  }
  // Sonar 0.3 m below the CG: it sees 4.7 m.
  ekf::InnovationRecord r = f.update<ekf::Sonar>(0.1, {4.7});
  check(r.accepted && std::fabs(r.innovation[0]) < 1e-9, "consistent sonar range");
  const double sig = cfg.sonar.sigma0_m + cfg.sonar.sigma_fraction * 4.5;
  r = f.update<ekf::Sonar>(0.1, {4.5});
  check(r.accepted && r.innovation[0] < -0.19, "sonar innovation sign");
  check_near(r.R(0, 0), sig * sig, 1e-15, "R = (σ0 + k·h)²");
  check(f.state()[ekf::kTerrain] > 0.0 && f.state()[ekf::kPos + 2] > -5.0,
        "short range raises terrain and lowers the vehicle");
  r = f.update<ekf::Sonar>(0.1, {50.0});
  check(!r.accepted && r.status == ekf::UpdateStatus::kOutOfRange, "beyond max range skipped");
  r = f.update<ekf::Sonar>(0.1, {3.0, false});
  check(!r.accepted && r.status == ekf::UpdateStatus::kOutOfRange, "invalid echo skipped");
  r = f.update<ekf::Radar>(0.1, {4.7});
  check(r.sensor == ekf::SensorId::kRadar && r.accepted, "radar update");
}

void test_baro_update() {
  check_near(ekf::isa_height_m(101325.0, 101325.0), 0.0, 1e-12, "ISA height 0 at QNH");
  // ICAO standard atmosphere table: 89 874.6 Pa at 1000 m, 54 019.9 Pa at 5000 m.
  check_near(ekf::isa_height_m(89874.6, 101325.0), 1000.0, 0.05, "ISA height at 1000 m");
  check_near(ekf::isa_height_m(54019.9, 101325.0), 5000.0, 0.5, "ISA height at 5000 m");
  const auto pressure_at = [](double h) {
    return 101325.0 * std::pow(1.0 - h / (288.15 / 0.0065), 1.0 / 0.190263);
  };
  for (const bool offset_state : {false, true}) {
    ekf::Config cfg = test_config();
    cfg.baro.offset_state = offset_state;
    cfg.baro.height_var_m2 = 0.25;
    Fixed f(cfg);
    StateVector x = level_state();
    x[ekf::kPos + 2] = -5.0;  // CG 5 m above the origin, whose pressure height is 300 m
    f.initialise(0.0, x, initial_covariance());
    for (int k = 1; k <= 10; ++k) {
      f.propagate(0.01 * k, Vector3d(0.0, 0.0, -kG), Vector3d::Zero());
    }
    const std::string tag = offset_state ? " (offset state)" : " (constant offset)";
    ekf::InnovationRecord r = f.update<ekf::Baro>(0.1, {pressure_at(305.0)});
    check(!r.accepted && r.status == ekf::UpdateStatus::kStartedOffset &&
              r.sensor == ekf::SensorId::kBaro,
          "the first baro measurement starts the offset" + tag);
    const double offset0 = f.aux_state<ekf::Baro>().offset_m;
    const double p_b0 = f.aux_state<ekf::Baro>().offset_var;
    check_near(p_b0, f.covariance()(ekf::kPos + 2, ekf::kPos + 2) + cfg.baro.height_var_m2, 1e-15,
               "the offset starts with P_DD + R" + tag);
    check_near(offset0, 305.0 + f.state()[ekf::kPos + 2], 1e-9, "offset = z − height" + tag);
    const double p_dd = f.covariance()(ekf::kPos + 2, ekf::kPos + 2);
    r = f.update<ekf::Baro>(0.1, {pressure_at(306.0)});  // reads 1 m higher
    check(r.accepted && std::fabs(r.innovation[0] - 1.0) < 1e-6, "baro innovation" + tag);
    const double p_b = offset_state ? p_b0 : 0.0;
    check_near(r.S(0, 0), p_dd + cfg.baro.height_var_m2 + p_b, 1e-12, "S = P_DD + R + P_b" + tag);
    check(f.state()[ekf::kPos + 2] < -5.0, "a higher reading raises the vehicle" + tag);
    const double moved = f.aux_state<ekf::Baro>().offset_m - offset0;
    if (offset_state) {
      check_near(moved, p_b / r.S(0, 0) * r.innovation[0], 1e-9, "offset gain P_b / S");
      check(f.aux_state<ekf::Baro>().offset_var < p_b, "the update shrinks P_b");
    } else {
      check(moved == 0.0, "a constant offset does not move");
    }
    r = f.update<ekf::Baro>(0.1, {-1.0});
    check(!r.accepted && r.status == ekf::UpdateStatus::kDegenerate, "no height from p ≤ 0" + tag);
    f.initialise(0.2, x, initial_covariance());
    check(!f.aux_state<ekf::Baro>().started, "restarting the filter resets the offset" + tag);
  }
}

void test_static_alignment() {
  ekf::Config cfg = test_config();
  const double roll = 0.08, pitch = -0.05, yaw = -2.5, d = cfg.mag.declination_rad;
  const ekf::Quat q = ekf::quat_from_euler(roll, pitch, yaw);
  const Eigen::Matrix3d rot = ekf::rotation_matrix(q);
  const Vector3d b_ned(std::cos(1.1) * std::cos(d), std::cos(1.1) * std::sin(d), std::sin(1.1));
  const Vector3d gyro_bias(0.003, -0.002, 0.001);
  const Vector3d cg(3.0, -2.0, -0.5);
  ekf::StaticAlignment s;
  for (int k = 0; k < 200; ++k) {
    s.add_imu(rot.transpose() * Vector3d(0.0, 0.0, -kG), gyro_bias);
    s.add_mag(rot.transpose() * b_ned);
    s.add_gps_position(cg + rot * cfg.gps.antenna_position_m);
    s.add_sonar(0.2);
  }
  Fixed f(cfg);
  check(!f.initialise_static(0.0, ekf::StaticAlignment{}), "alignment needs data");
  check(f.initialise_static(0.0, s), "alignment from a static period");
  const StateVector& x = f.state();
  check((ekf::attitude(x) - q).norm() < 1e-9, "roll, pitch from accel, heading from mag");
  check((ekf::position(x) - cg).norm() < 1e-9, "position = GPS less the lever arm");
  check((ekf::gyro_bias(x) - gyro_bias).norm() < 1e-15, "gyro bias = mean rate");
  const double sonar_d = cg.z() + (rot * cfg.sonar.position_m).z();
  check_near(ekf::terrain(x), -sonar_d - 0.2, 1e-9, "terrain from GPS height and sonar");
}

void test_determinism() {
  auto a = std::make_unique<Fixed>(test_config());
  auto b = std::make_unique<Fixed>(test_config());
  auto ta = std::make_unique<Fixed>(test_config());
  auto tb = std::make_unique<Fixed>(test_config());
  StateVector x = level_state(0.3);
  x[ekf::kPos + 2] = -10.0;
  for (Fixed* f : {a.get(), b.get(), ta.get(), tb.get()}) {
    f->initialise(0.0, x, initial_covariance());
  }
  run_manoeuvre(*a, *ta, 3000, false);
  run_manoeuvre(*b, *tb, 3000, false);
  check(std::memcmp(a->state().data(), b->state().data(), sizeof(double) * 17) == 0,
        "two identical runs: bit-identical state");
  check(std::memcmp(a->covariance().data(), b->covariance().data(), sizeof(double) * 289) == 0,
        "two identical runs: bit-identical covariance");
}

}  // namespace

/// The structured Φ P Φᵀ of propagate_covariance equals the dense formula it replaces.
void test_structured_covariance_propagation() {
  ekf::Config cfg = test_config();
  cfg.covariance_interval_s = 0.0;
  Fixed f(cfg);
  const StateVector x = sample_state();
  // A full, correlated P: L Lᵀ for a deterministic L.
  Covariance l = Covariance::Zero();
  for (int i = 0; i < ekf::kNumStates; ++i) {
    for (int j = 0; j <= i; ++j) {
      l(i, j) = 0.01 * std::sin(1.0 + i * 3.0 + j * 7.0) + (i == j ? 0.2 : 0.0);
    }
  }
  const Covariance p0 = l * l.transpose();
  f.initialise(0.0, x, p0);
  const Vector3d accel(0.4, -0.3, -9.5), gyro(0.1, -0.2, 0.3);
  f.propagate(0.01, accel, gyro);  // first sample: ω̇ = 0
  // Dense reference from the state and P the filter started from.
  StateVector x_init = x;
  Covariance p_dense = p0;
  ekf::normalize_attitude(x_init, p_dense);
  ekf::ImuInput u{accel, gyro, Vector3d::Zero()};
  // The filter forms A at the propagated state (after the state step).
  const Covariance a = ekf::process_jacobian(f.state(), u, cfg.imu_position_m);
  const Covariance ad = a * 0.01;
  Covariance phi = Covariance::Identity() + ad + 0.5 * ad * ad;
  // Position rows: the derivative of the mean step p⁺ = p + (dt/2)(v + v⁺).
  phi.middleRows<3>(ekf::kPos) =
      Covariance::Identity().middleRows<3>(ekf::kPos) +
      0.005 * (Covariance::Identity().middleRows<3>(ekf::kVel) + phi.middleRows<3>(ekf::kVel));
  p_dense = (phi * p_dense * phi.transpose()).eval();
  const ekf::ProcessNoise& n = cfg.process;
  for (int i = 0; i < 3; ++i) {
    p_dense(ekf::kVel + i, ekf::kVel + i) += n.accel_var_m2ps3[i] * 0.01;
    p_dense(ekf::kAccBias + i, ekf::kAccBias + i) += n.accel_bias_var_m2ps5 * 0.01;
    p_dense(ekf::kGyroBias + i, ekf::kGyroBias + i) += n.gyro_bias_var_rad2ps3 * 0.01;
  }
  for (int i = 0; i < 4; ++i) {
    p_dense(ekf::kQuat + i, ekf::kQuat + i) += n.quat_var_ps * 0.01;
  }
  const StateVector xs = f.state();
  const double speed2 = xs[ekf::kVel] * xs[ekf::kVel] + xs[ekf::kVel + 1] * xs[ekf::kVel + 1];
  p_dense(ekf::kTerrain, ekf::kTerrain) +=
      (n.terrain_var_m2ps + n.terrain_var_per_speed2_s * speed2) * 0.01;
  StateVector x_after = f.state();
  ekf::normalize_attitude(x_after, p_dense);
  const double err = (f.covariance() - p_dense).cwiseAbs().maxCoeff();
  check(err < 1e-15,
        "structured Φ P Φᵀ equals the dense product (max |diff| " + std::to_string(err) + ")");
}

/// The update's Gram form P − W Wᵀ equals the Joseph form (I−KH)P(I−KH)ᵀ + KRKᵀ.
void test_update_covariance_form() {
  ekf::Config cfg = test_config();
  cfg.gps.position_latency_s = 0.0;
  cfg.gps.lever_arm_jacobian = true;
  Fixed f(cfg);
  f.initialise(0.0, sample_state(), initial_covariance());
  const Covariance p0 = f.covariance();
  const StateVector x0 = f.state();
  const ekf::Prediction<3> pr = ekf::predict_gps_position(x0, cfg.gps.antenna_position_m, true);
  const Eigen::Matrix3d r = cfg.gps.position_var_m2.asDiagonal();
  const Eigen::Matrix3d s = pr.H * p0 * pr.H.transpose() + r;
  const Eigen::Matrix<double, ekf::kNumStates, 3> k = p0 * pr.H.transpose() * s.inverse();
  const Covariance ikh = Covariance::Identity() - k * pr.H;
  Covariance joseph = ikh * p0 * ikh.transpose() + k * r * k.transpose();
  const Vector3d y(0.02, -0.01, 0.03);  // z − h
  StateVector x1 = x0 + k * y;
  ekf::normalize_attitude(x1, joseph);
  const ekf::InnovationRecord rec = f.update<ekf::GpsPosition>(0.0, {pr.h + y});
  check(rec.accepted, "update accepted");
  const double err = (f.covariance() - joseph).cwiseAbs().maxCoeff();
  check(err < 1e-14,
        "update covariance equals the Joseph form (max |diff| " + std::to_string(err) + ")");
  check((f.state() - x1).cwiseAbs().maxCoeff() < 1e-14, "state update X + K y");
}

/// Lazy corrections: a stored state reads back as pushed + every later correction, and
/// states pushed after a correction do not receive it again.
void test_lazy_history_correction() {
  ekf::StateHistory<8> h;
  StateVector a = sample_state();
  h.push(1.0, a, Vector3d::Zero());
  StateVector d1 = StateVector::Zero();
  d1[0] = 0.5;
  d1[ekf::kQuat + 1] = 1e-3;
  h.apply_correction(d1);
  StateVector b = a + d1;
  b[1] = 7.0;
  h.push(2.0, b, Vector3d::Zero());
  StateVector d2 = StateVector::Zero();
  d2[0] = -0.25;
  h.apply_correction(d2);
  ekf::PastState past;
  check(h.lookup(1.0, past), "lookup of the first entry");
  StateVector want = a + d1 + d2;
  want.segment<4>(ekf::kQuat).normalize();
  check((past.x - want).cwiseAbs().maxCoeff() < 1e-15, "first entry carries both corrections");
  check(h.lookup(2.0, past), "lookup of the second entry");
  StateVector want_b = b + d2;
  want_b.segment<4>(ekf::kQuat).normalize();
  check((past.x - want_b).cwiseAbs().maxCoeff() < 1e-15,
        "second entry carries only the later correction");
  check(h.lookup(1.5, past) && std::fabs(past.x[1] - 0.5 * (a[1] + 7.0)) < 1e-12,
        "interpolation between corrected entries");
}

/// A non-finite S (diverged P) is degenerate and changes nothing; initialise with a gyro
/// rate gives the first history entry that rate and the first step a differenced ω̇.
void test_nonfinite_s_and_initial_rate() {
  ekf::Config cfg = test_config();
  cfg.gps.position_latency_s = 0.0;
  Fixed f(cfg);
  Covariance p = initial_covariance();
  p(0, 0) = NAN;
  f.initialise(0.0, sample_state(), p);
  const StateVector before = f.state();
  const ekf::InnovationRecord r = f.update<ekf::GpsPosition>(0.0, {Vector3d(10.0, -4.0, -20.0)});
  check(r.status == ekf::UpdateStatus::kDegenerate && !r.accepted, "NaN S is degenerate");
  check(std::isnan(r.nis), "degenerate NIS is NaN");
  check(std::memcmp(f.state().data(), before.data(), sizeof(double) * 17) == 0,
        "degenerate update leaves the state");

  const Vector3d w0(0.3, -0.2, 0.1), w1(0.5, 0.1, -0.2);
  const Vector3d accel(0.2, 0.1, -kG);
  Fixed a(test_config());
  a.initialise(0.0, sample_state(), initial_covariance(), accel, w0);
  ekf::PastState first;
  check(a.history().lookup(0.0, first) && first.gyro == w0, "first history entry has the rate");
  // The same as the old way of supplying it: a sample exactly at the initialisation time.
  Fixed b(test_config());
  b.initialise(0.0, sample_state(), initial_covariance());
  check(b.propagate(0.0, accel, w0) == ekf::PropagateStatus::kTimeNotIncreasing,
        "sample at the initialisation time only gives the rate");
  a.propagate(0.01, accel, w1);
  b.propagate(0.01, accel, w1);
  check(std::memcmp(a.state().data(), b.state().data(), sizeof(double) * 17) == 0,
        "initialise(gyro): first step differences the rates");
  Fixed c(test_config());
  c.initialise(0.0, sample_state(), initial_covariance());
  c.propagate(0.01, accel, w1);
  check((c.state() - a.state()).cwiseAbs().maxCoeff() > 0.0,
        "without the rate the first step takes omega-dot = 0");
}

/// Instantaneous IMU samples integrate by the trapezoid: a yaw rate ramping linearly
/// from 0 to 1 rad/s over 1 s turns exactly 0.5 rad; as interval means (delta-angle
/// IMUs) the same samples turn Σ ω_k dt = 0.505 rad.
void test_trapezoid_integration() {
  for (const bool instantaneous : {true, false}) {
    ekf::Config cfg;
    cfg.imu_samples_instantaneous = instantaneous;
    Fixed f(cfg);
    StateVector x = StateVector::Zero();
    x[ekf::kQuat] = 1.0;
    const Vector3d level(0.0, 0.0, -kG);
    f.initialise(0.0, x, initial_covariance(), level, Vector3d::Zero());
    for (int k = 1; k <= 100; ++k) {
      f.propagate(0.01 * k, level, Vector3d(0.0, 0.0, 0.01 * k));
    }
    const double yaw = ekf::quat_yaw(ekf::attitude(f.state()));
    check_near(yaw, instantaneous ? 0.5 : 0.505, 1e-12,
               instantaneous ? "trapezoid: ramp turns 0.5 rad" : "interval means: 0.505 rad");
  }
}

/// The rotation-vector exponential: its small-angle series against sin/cos on both sides
/// of the switch (0.1 rad), and wrap_pi against the fmod definition.
void test_rotation_exp_and_wrap() {
  double worst = 0.0;
  for (const double angle : {1e-12, 1e-6, 1e-3, 0.02, 0.05, 0.0999, 0.1001, 0.5, 3.0}) {
    const Vector3d axis = Vector3d(0.3, -0.5, 0.8).normalized();
    const ekf::Quat q = ekf::quat_from_rotation_vector(angle * axis);
    const ekf::Quat want(std::cos(0.5 * angle), std::sin(0.5 * angle) * axis.x(),
                         std::sin(0.5 * angle) * axis.y(), std::sin(0.5 * angle) * axis.z());
    worst = std::max(worst, (q - want).cwiseAbs().maxCoeff());
  }
  check(worst < 4e-16, "rotation exp matches sin/cos (max |diff| " + std::to_string(worst) + ")");
  constexpr double kPi = 3.14159265358979323846;
  for (const double a : {0.0, 1.0, -1.0, kPi, -kPi, 3.5, -3.5, 7.0, -7.0, 12.0, -12.0, 100.0}) {
    double want = std::fmod(a + kPi, 2.0 * kPi);
    want = (want <= 0.0 ? want + 2.0 * kPi : want) - kPi;
    const double got = ekf::wrap_pi(a);
    check(got > -kPi && got <= kPi && std::abs(got - want) < 1e-14,
          "wrap_pi(" + std::to_string(a) + ") = " + std::to_string(got));
  }
  check(std::isnan(ekf::wrap_pi(NAN)), "wrap_pi(NaN) is NaN");
}

/// Output columns hold exactly their capacity: appends beyond it are refused.
void test_columns() {
  ekf::Column<double> c(3);
  c.push_back(1.0);
  double* two = c.extend<2>();
  check(two != nullptr && c.size() == 3, "column extends within its capacity");
  two[0] = 2.0;
  two[1] = 3.0;
  check(c.extend<1>() == nullptr && c.size() == 3, "column refuses to extend past capacity");
  c.push_back(4.0);
  check(c.size() == 3 && c[2] == 3.0, "column drops a push past capacity");
  ekf::Column<double> moved(std::move(c));
  check(moved.size() == 3 && moved[0] == 1.0 && c.size() == 0, "column moves its storage");
  ekf::Column<std::uint8_t> empty(0);
  check(empty.data() != nullptr && empty.empty(), "an empty column has storage");
}

/// The column-wise renormalisation projection equals J P Jᵀ with the dense Jacobian
/// J = blockdiag(I, (I − q̂q̂ᵀ)/|q|, I) (normalize_jacobian()), for a non-unit q.
void test_projection_equals_dense_jacobian() {
  StateVector x = sample_state();
  x.segment<4>(ekf::kQuat) *= 1.3;  // |q| ≠ 1
  Covariance p = initial_covariance();
  p.block<4, 13>(ekf::kQuat, 0).setConstant(1e-3);  // correlations with the quaternion
  p.block<13, 4>(0, ekf::kQuat) = p.block<4, 13>(ekf::kQuat, 0).transpose();
  p.block<4, 4>(ekf::kQuat, ekf::kQuat) = initial_covariance().block<4, 4>(ekf::kQuat, ekf::kQuat);
  Covariance j = Covariance::Identity();
  j.block<4, 4>(ekf::kQuat, ekf::kQuat) = ekf::normalize_jacobian(ekf::attitude(x));
  const Covariance want = j * p * j.transpose();
  ekf::project_attitude(x, p);
  const double err = (p - want).cwiseAbs().maxCoeff();
  check(err < 1e-15, "projection equals J P Jᵀ (max |diff| " + std::to_string(err) + ")");
  check(p == p.transpose(), "projection keeps P exactly symmetric");
  check(std::abs(ekf::attitude(x).norm() - 1.0) < 1e-15, "projection renormalises q");
}

int main() {
  test_jacobians();
  test_aid_sources();
  test_projection_equals_dense_jacobian();
  test_rotation_exp_and_wrap();
  test_columns();
  test_invariants_and_no_malloc();
  test_static_rest();
  test_covariance_interval();
  test_constant_acceleration();
  test_gps_lever_arm();
  test_gps_velocity_lever_arm_noise();
  test_gate();
  test_split_gate_and_reset();
  test_latency_history();
  test_heading_update();
  test_range_update();
  test_baro_update();
  test_static_alignment();
  test_determinism();
  test_structured_covariance_propagation();
  test_update_covariance_form();
  test_lazy_history_correction();
  test_trapezoid_integration();
  test_nonfinite_s_and_initial_rate();
  std::printf("%d checks, %d failed\n", g_checks, g_failures);
  return g_failures == 0 ? 0 : 1;
}
