// The real-time 17-state EKF of the thesis' §3.2: IMU propagation (eq. 2–6), GPS
// position and velocity with lever arm and separate latencies (eq. 11–16), heading-only
// magnetometer (§3.2.2), sonar and radar altimeters with a terrain state (eq. 19–21).
//
// Real-time contract: propagate() and every update_*() use fixed-size Eigen types and
// std::array only — no heap allocation, no exceptions, no I/O — and are deterministic
// (the same calls in the same order give bit-identical states on the same build).
// Time is float64 seconds (the caller's clock, e.g. seconds from the log start).
//
// Quaternion covariance: the four quaternion states carry one constraint (|q| = 1), so
// their 4×4 covariance block is rank-deficient by construction. After every covariance
// propagation and every update the quaternion is renormalised, q ← q/|q|, and the
// covariance is mapped through the Jacobian of that renormalisation,
//   P ← J P Jᵀ,  J = blockdiag(I₆, (I − q̂q̂ᵀ)/|q|, I₇),
// which removes the component along q (the direction that changes |q| and nothing else)
// and keeps state and covariance consistent. Between covariance propagations (the
// thesis propagates P at 20 Hz, the state at 100 Hz) the state's quaternion is still
// renormalised at every IMU sample; P is untouched there, so nothing needs projecting.
//
// Deviations from the printed equations, on purpose: q̇ = ½ Ω(ω̄) q (eq. 3 omits the
// ½ of the Hamilton kinematics); P⁺ in the general (Joseph-equivalent) form
// P − K(HP) − (HP)ᵀKᵀ + K S Kᵀ, equal to eq. 10 for the optimal gain and valid for the
// heading-restricted gain too; the terrain
// state h_t is up positive, so C_sonar has −1 on h_t where eq. 20 prints +1.
//
// Latency: each propagated state is kept in a StateHistory ring buffer. An update
// forms its innovation against the state at (arrival time − sensor latency), and —
// as the thesis does — applies the correction to the CURRENT state with the current
// covariance. The same correction δx is added to the stored past states, so a later
// measurement whose validity time falls before this update does not count it twice
// (StateHistory keeps the sum of corrections, so this is O(1) per update).
//
// Cost: the covariance propagation exploits the structure of Φ = I + A dt + ½(A dt)²
// (only the position, velocity and quaternion rows differ from the identity, in a few
// blocks), and every product is a fixed-size coefficient-based one (lazyProduct).
#pragma once

#include <Eigen/Cholesky>
#include <Eigen/Core>
#include <cmath>
#include <cstddef>

#include "nav_tune/ekf/config.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/models.hpp"
#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

enum class PropagateStatus : unsigned char {
  kOk = 0,
  kNotInitialised = 1,     ///< nothing done
  kTimeNotIncreasing = 2,  ///< sample time ≤ filter time; nothing done
  kGap = 3,                ///< propagated, but dt > max_imu_dt_s so ω̇ was set to 0
};

/// P ← ½(P + Pᵀ) in place (rounding makes products of symmetric factors drift apart).
inline void symmetrize(Covariance& p) {
  const Covariance t = p.transpose();
  p = 0.5 * (p + t);
}

/// Project the quaternion block of P through the renormalisation Jacobian (see the
/// file comment), renormalise q, and symmetrise P. `x`'s quaternion must be non-zero.
///
/// J = (I − q̂q̂ᵀ)/|q| is a rank-one correction of the identity, so J P Jᵀ is formed
/// from u = P_{:,q} q̂ in O(17·4) instead of two 4×17 products:
///   row r outside q:  P_{r,q} ← (P_{r,q} − u_r q̂ᵀ)/|q|   (and P_{q,r} the same),
///   the q block:      P_qq ← (P_qq − q̂u_qᵀ − u_q q̂ᵀ + (q̂ᵀu_q) q̂q̂ᵀ)/|q|².
inline void normalize_attitude(StateVector& x, Covariance& p) {
  const Quat q = attitude(x);
  const double n = q.norm();
  const Quat qh = q / n;
  symmetrize(p);
  const Eigen::Matrix<double, kNumStates, 1> u = p.middleCols<4>(kQuat).lazyProduct(qh);
  const Quat uq = u.segment<4>(kQuat);
  const double c = qh.dot(uq);
  const Eigen::Matrix4d block = (p.block<4, 4>(kQuat, kQuat) - qh * uq.transpose() -
                                 uq * qh.transpose() + c * qh * qh.transpose()) /
                                (n * n);
  for (int r = 0; r < kNumStates; ++r) {
    if (r >= kQuat && r < kQuat + 4) {
      continue;
    }
    const Eigen::Matrix<double, 1, 4> row = (p.block<1, 4>(r, kQuat) - u[r] * qh.transpose()) / n;
    p.block<1, 4>(r, kQuat) = row;
    p.block<4, 1>(kQuat, r) = row.transpose();
  }
  p.block<4, 4>(kQuat, kQuat) = 0.5 * (block + block.transpose());
  x.segment<4>(kQuat) = qh;
}

/// Running sums of a static period for initialisation (§3.2.4). Allocation-free.
struct StaticAlignment {
  Vector3d accel_sum = Vector3d::Zero();
  Vector3d gyro_sum = Vector3d::Zero();
  Vector3d mag_sum = Vector3d::Zero();  ///< sensor axes
  Vector3d gps_sum = Vector3d::Zero();  ///< antenna position, NED
  double range_sum = 0.0;               ///< sonar range
  int imu_count = 0, mag_count = 0, gps_count = 0, range_count = 0;

  void add_imu(const Vector3d& accel, const Vector3d& gyro) {
    accel_sum += accel;
    gyro_sum += gyro;
    ++imu_count;
  }
  void add_mag(const Vector3d& field_sensor) {
    mag_sum += field_sensor;
    ++mag_count;
  }
  void add_gps_position(const Vector3d& antenna_ned) {
    gps_sum += antenna_ned;
    ++gps_count;
  }
  void add_sonar(double range_m) {
    range_sum += range_m;
    ++range_count;
  }
};

/// Initial state from a static period (§3.2.4): roll and pitch from the mean specific
/// force (at rest f = Tᵀ(0, 0, −g)), heading from the mean magnetometer field levelled
/// with that roll and pitch plus the declination, velocity 0, accelerometer bias 0,
/// gyro bias = mean rate, position from the mean GPS antenna position less the lever
/// arm, terrain height = CG height − lever-arm-corrected sonar range (without sonar
/// samples: the terrain is put at the sonar mount, range 0). Needs at least one IMU,
/// one magnetometer and one GPS sample; false otherwise (x, p untouched).
inline bool align_static(const StaticAlignment& s, const Config& cfg, StateVector& x,
                         Covariance& p) {
  if (s.imu_count < 1 || s.mag_count < 1 || s.gps_count < 1) {
    return false;
  }
  const Vector3d f = s.accel_sum / s.imu_count;
  const double roll = std::atan2(-f.y(), -f.z());
  const double pitch = std::atan2(f.x(), std::sqrt(f.y() * f.y() + f.z() * f.z()));
  const Vector3d m_body = cfg.mag.rotation * (s.mag_sum / s.mag_count);
  // Level the field: R_y(pitch) R_x(roll) m_body = Rz(yaw)ᵀ b_NED.
  const Quat level = quat_from_euler(roll, pitch, 0.0);
  const Vector3d m_level = rotation_matrix(level) * m_body;
  const double yaw = wrap_pi(std::atan2(-m_level.y(), m_level.x()) + cfg.mag.declination_rad);
  const Quat q = quat_from_euler(roll, pitch, yaw);
  const Matrix3d rot = rotation_matrix(q);

  x.setZero();
  x.segment<3>(kPos) = s.gps_sum / s.gps_count - rot * cfg.gps.antenna_position_m;
  x.segment<4>(kQuat) = q;
  x.segment<3>(kGyroBias) = s.gyro_sum / s.imu_count;
  const double range = s.range_count > 0 ? s.range_sum / s.range_count : 0.0;
  x[kTerrain] = -(x[kPos + 2] + (rot * cfg.sonar.position_m)[2]) - range;

  const InitConfig& i = cfg.init;
  StateVector d;
  d << Vector3d::Constant(i.position_sigma_m), Vector3d::Constant(i.velocity_sigma_mps),
      Quat::Constant(i.quat_sigma), Vector3d::Constant(i.accel_bias_sigma_mps2),
      Vector3d::Constant(i.gyro_bias_sigma_radps), i.terrain_sigma_m;
  p = d.cwiseProduct(d).asDiagonal();
  normalize_attitude(x, p);
  return true;
}

/// The EKF. `HistoryCapacity` past states are kept for latency compensation (one per
/// IMU sample: 256 covers 2.56 s at 100 Hz).
template <std::size_t HistoryCapacity = 256>
class Filter {
 public:
  using History = StateHistory<HistoryCapacity>;

  explicit Filter(const Config& config) : cfg_(config) {}

  const Config& config() const { return cfg_; }
  bool initialised() const { return initialised_; }
  double time() const { return t_; }
  const StateVector& state() const { return x_; }
  const Covariance& covariance() const { return p_; }
  const History& history() const { return history_; }

  /// Start from a given state and covariance at time t (the quaternion is renormalised).
  void initialise(double t, const StateVector& x, const Covariance& p) {
    t_ = t;
    x_ = x;
    p_ = p;
    normalize_attitude(x_, p_);
    initialised_ = true;
    have_gyro_ = false;
    cov_dt_ = 0.0;
    last_gyro_ = Vector3d::Zero();
    history_.clear();
    history_.push(t_, x_, last_gyro_);
  }

  /// Start from a static period (§3.2.4); false (filter untouched) if it lacks data.
  bool initialise_static(double t, const StaticAlignment& s) {
    StateVector x;
    Covariance p;
    if (!align_static(s, cfg_, x, p)) {
      return false;
    }
    initialise(t, x, p);
    return true;
  }

  /// Propagate the state to the IMU sample time t with its specific force (m/s²) and
  /// rate (rad/s), body FRD (eq. 2–3); propagate P (eq. 4–6) whenever
  /// covariance_interval_s has accumulated.
  PropagateStatus propagate(double t, const Vector3d& accel, const Vector3d& gyro) {
    if (!initialised_) {
      return PropagateStatus::kNotInitialised;
    }
    const double dt = t - t_;
    if (!(dt > 0.0)) {
      if (!have_gyro_ && dt == 0.0) {
        // First sample exactly at the initialisation time: only remember the rate.
        last_gyro_ = gyro;
        have_gyro_ = true;
      }
      return PropagateStatus::kTimeNotIncreasing;
    }
    const bool gap = dt > cfg_.max_imu_dt_s;
    ImuInput u{accel, gyro, Vector3d::Zero()};
    if (have_gyro_ && !gap) {
      // Differencing bias-corrected rates: the (common) bias estimate cancels.
      u.omega_dot = (gyro - last_gyro_) / dt;
    }
    propagate_state(u, dt);
    t_ = t;
    last_gyro_ = gyro;
    have_gyro_ = true;
    cov_dt_ += dt;
    if (cov_dt_ >= cfg_.covariance_interval_s - 1e-9) {
      propagate_covariance(u, cov_dt_);
      cov_dt_ = 0.0;
    }
    history_.push(t_, x_, gyro);
    return gap ? PropagateStatus::kGap : PropagateStatus::kOk;
  }

  /// GPS antenna position (NED, m) arriving at time t; `sigma` the receiver 1σ per
  /// axis (NaN: not reported) used for R when the configuration says so.
  InnovationRecord update_gps_position(double t, const Vector3d& pos_ned,
                                       const Vector3d& sigma = Vector3d::Constant(NAN)) {
    const GpsConfig& c = cfg_.gps;
    InnovationRecord rec = begin(SensorId::kGpsPosition, t, c.position_latency_s, 3);
    PastState past;
    if (!ready(rec, c.enabled, past)) {
      return rec;
    }
    const Prediction<3> pr =
        predict_gps_position(past.x, c.antenna_position_m, c.lever_arm_jacobian);
    const Eigen::Matrix3d r = gps_r(c.position_var_m2, sigma);
    apply<3>(rec, pos_ned - pr.h, pr.H, r, c.position_gate_chi2, false);
    return rec;
  }

  /// GPS antenna velocity (NED, m/s) arriving at time t; `sigma` as for position.
  InnovationRecord update_gps_velocity(double t, const Vector3d& vel_ned,
                                       const Vector3d& sigma = Vector3d::Constant(NAN)) {
    const GpsConfig& c = cfg_.gps;
    InnovationRecord rec = begin(SensorId::kGpsVelocity, t, c.velocity_latency_s, 3);
    PastState past;
    if (!ready(rec, c.enabled, past)) {
      return rec;
    }
    const Prediction<3> pr =
        predict_gps_velocity(past.x, past.gyro, c.antenna_position_m, c.lever_arm_jacobian);
    const Eigen::Matrix3d r = gps_r(c.velocity_var_m2ps2, sigma);
    apply<3>(rec, vel_ned - pr.h, pr.H, r, c.velocity_gate_chi2, false);
    return rec;
  }

  /// Magnetometer field (sensor axes, any unit) arriving at time t: heading-only update
  /// (§3.2.2). The field is rotated to NED with the attitude estimate of its validity
  /// time, which removes the dip; the angle of its North–East projection against the
  /// declination is the heading error. The gain's quaternion part is restricted to
  /// rotations about Down, so roll and pitch never change by this update (P follows in
  /// Joseph form, valid for that non-optimal gain).
  InnovationRecord update_mag(double t, const Vector3d& field_sensor) {
    const MagConfig& c = cfg_.mag;
    InnovationRecord rec = begin(SensorId::kMagHeading, t, c.latency_s, 1);
    PastState past;
    if (!ready(rec, c.enabled, past)) {
      return rec;
    }
    const Vector3d m = rotation_matrix(attitude(past.x)) * (c.rotation * field_sensor);
    const double horizontal = std::hypot(m.x(), m.y());
    if (!(horizontal > c.min_horizontal_fraction * m.norm())) {
      rec.status = UpdateStatus::kDegenerate;
      return rec;
    }
    const Prediction<1> pr = predict_heading(past.x);
    // Measured heading = ψ̂ + (declination − direction of the projected field).
    const double psi_meas = pr.h[0] + wrap_pi(c.declination_rad - std::atan2(m.y(), m.x()));
    Eigen::Matrix<double, 1, 1> y(wrap_pi(psi_meas - pr.h[0]));
    Eigen::Matrix<double, 1, 1> r(c.heading_var_rad2);
    apply<1>(rec, y, pr.H, r, c.gate_chi2, true);
    return rec;
  }

  /// Sonar range (m) arriving at time t (`valid`: the sensor reported an echo).
  InnovationRecord update_sonar(double t, double range_m, bool valid = true) {
    return update_range(SensorId::kSonar, cfg_.sonar, t, range_m, valid);
  }
  /// Radar altimeter range (m) arriving at time t.
  InnovationRecord update_radar(double t, double range_m, bool valid = true) {
    return update_range(SensorId::kRadar, cfg_.radar, t, range_m, valid);
  }

 private:
  void propagate_state(const ImuInput& u, double dt) {
    const Vector3d acc =
        rotation_matrix(attitude(x_)) * cg_specific_force(x_, u, cfg_.imu_position_m) +
        Vector3d(0.0, 0.0, cfg_.gravity_mps2);
    // Constant acceleration over the step: exact ½at² for a constant input.
    x_.segment<3>(kPos) += velocity(x_) * dt + 0.5 * dt * dt * acc;
    x_.segment<3>(kVel) += acc * dt;
    // Exact attitude integration for a rate constant over the step: q ⊗ exp(ω̄ dt).
    const Vector3d w = u.gyro - gyro_bias(x_);
    x_.segment<4>(kQuat) = quat_multiply(attitude(x_), quat_from_rotation_vector(w * dt));
    x_.segment<4>(kQuat).normalize();
  }

  void propagate_covariance(const ImuInput& u, double dt) {
    // Φ = exp(A dt) to second order; P ← Φ P Φᵀ + Q dt (eq. 4 over the interval).
    // A's only non-zero blocks (eq. 5) are A_pv = I, A_vq, A_vba, A_vbg, A_qq, A_qbg: the
    // rows of the biases and the terrain are zero. So Φ = I + A dt + ½A²dt² differs from
    // I only in the position, velocity and quaternion rows, by these blocks
    //   Φ_pv = dt I, Φ_pq = ½dt² A_vq, Φ_pba = ½dt² A_vba, Φ_pbg = ½dt² A_vbg,
    //   Φ_vq = dt A_vq + ½dt² A_vq A_qq, Φ_vba = dt A_vba, Φ_vbg = dt A_vbg + ½dt² A_vq A_qbg,
    //   Φ_qq = I + dt A_qq + ½dt² A_qq², Φ_qbg = dt A_qbg + ½dt² A_qq A_qbg,
    // and Φ P Φᵀ is formed block by block (≈ 2.4k multiply-adds instead of 2 × 4.9k for
    // two dense 17×17 products). tests/cpp/test_ekf.cpp checks it against the dense form.
    const Covariance a = process_jacobian(x_, u, cfg_.imu_position_m);
    const double h = 0.5 * dt * dt;
    const Eigen::Matrix<double, 3, 4> a_vq = a.block<3, 4>(kVel, kQuat);
    const Matrix3d a_vba = a.block<3, 3>(kVel, kAccBias);
    const Matrix3d a_vbg = a.block<3, 3>(kVel, kGyroBias);
    const Eigen::Matrix4d a_qq = a.block<4, 4>(kQuat, kQuat);
    const Eigen::Matrix<double, 4, 3> a_qbg = a.block<4, 3>(kQuat, kGyroBias);

    const Eigen::Matrix<double, 3, 4> f_pq = h * a_vq;
    const Matrix3d f_pba = h * a_vba;
    const Matrix3d f_pbg = h * a_vbg;
    const Eigen::Matrix<double, 3, 4> f_vq = dt * a_vq + h * a_vq.lazyProduct(a_qq);
    const Matrix3d f_vba = dt * a_vba;
    const Matrix3d f_vbg = dt * a_vbg + h * a_vq.lazyProduct(a_qbg);
    const Eigen::Matrix4d f_qq =
        Eigen::Matrix4d::Identity() + dt * a_qq + h * a_qq.lazyProduct(a_qq);
    const Eigen::Matrix<double, 4, 3> f_qbg = dt * a_qbg + h * a_qq.lazyProduct(a_qbg);

    // M = Φ_top P (rows 0..9 of Φ P).
    using Rows3 = Eigen::Matrix<double, 3, kNumStates>;
    using Rows4 = Eigen::Matrix<double, 4, kNumStates>;
    const auto pp = p_.middleRows<3>(kPos);
    const auto pv = p_.middleRows<3>(kVel);
    const auto pq = p_.middleRows<4>(kQuat);
    const auto pba = p_.middleRows<3>(kAccBias);
    const auto pbg = p_.middleRows<3>(kGyroBias);
    Eigen::Matrix<double, 10, kNumStates> m;
    m.middleRows<3>(kPos) =
        pp + dt * pv + f_pq.lazyProduct(pq) + f_pba.lazyProduct(pba) + f_pbg.lazyProduct(pbg);
    m.middleRows<3>(kVel) =
        Rows3(pv + f_vq.lazyProduct(pq) + f_vba.lazyProduct(pba) + f_vbg.lazyProduct(pbg));
    m.middleRows<4>(kQuat) = Rows4(f_qq.lazyProduct(pq) + f_qbg.lazyProduct(pbg));

    // N = M Φ_topᵀ (columns 0..9 of Φ P Φᵀ, rows 0..9).
    const auto mp = m.middleCols<3>(kPos);
    const auto mv = m.middleCols<3>(kVel);
    const auto mq = m.middleCols<4>(kQuat);
    const auto mba = m.middleCols<3>(kAccBias);
    const auto mbg = m.middleCols<3>(kGyroBias);
    Eigen::Matrix<double, 10, 10> nn;
    nn.middleCols<3>(kPos) = mp + dt * mv + mq.lazyProduct(f_pq.transpose()) +
                             mba.lazyProduct(f_pba.transpose()) +
                             mbg.lazyProduct(f_pbg.transpose());
    nn.middleCols<3>(kVel) = mv + mq.lazyProduct(f_vq.transpose()) +
                             mba.lazyProduct(f_vba.transpose()) +
                             mbg.lazyProduct(f_vbg.transpose());
    nn.middleCols<4>(kQuat) = mq.lazyProduct(f_qq.transpose()) + mbg.lazyProduct(f_qbg.transpose());

    p_.topLeftCorner<10, 10>() = nn;
    p_.topRightCorner<10, kNumStates - 10>() = m.rightCols<kNumStates - 10>();
    p_.bottomLeftCorner<kNumStates - 10, 10>() = m.rightCols<kNumStates - 10>().transpose();
    const ProcessNoise& n = cfg_.process;
    for (int i = 0; i < 3; ++i) {
      p_(kVel + i, kVel + i) += n.accel_var_m2ps3[i] * dt;
      p_(kAccBias + i, kAccBias + i) += n.accel_bias_var * dt;
      p_(kGyroBias + i, kGyroBias + i) += n.gyro_bias_var * dt;
    }
    for (int i = 0; i < 4; ++i) {
      p_(kQuat + i, kQuat + i) += n.quat_var_ps * dt;
    }
    const double speed2 = x_[kVel] * x_[kVel] + x_[kVel + 1] * x_[kVel + 1];
    p_(kTerrain, kTerrain) += (n.terrain_var_m2ps + n.terrain_var_per_speed2_s * speed2) * dt;
    normalize_attitude(x_, p_);
  }

  InnovationRecord begin(SensorId id, double t, double latency, int dim) const {
    InnovationRecord rec;
    rec.time = t;
    rec.valid_time = t - latency;
    rec.sensor = id;
    rec.dim = dim;
    return rec;
  }

  /// Checks common to every update; fills `past` with the state at the validity time.
  bool ready(InnovationRecord& rec, bool enabled, PastState& past) const {
    if (!initialised_) {
      rec.status = UpdateStatus::kNotInitialised;
      return false;
    }
    if (!enabled) {
      rec.status = UpdateStatus::kDisabled;
      return false;
    }
    if (!history_.lookup(rec.valid_time, past)) {
      rec.status = UpdateStatus::kNoHistory;
      return false;
    }
    return true;
  }

  Eigen::Matrix3d gps_r(const Vector3d& configured, const Vector3d& sigma) const {
    Vector3d var = configured;
    if (cfg_.gps.use_receiver_sigma) {
      for (int i = 0; i < 3; ++i) {
        const double s = sigma[i] * cfg_.gps.receiver_sigma_scale;
        if (std::isfinite(s) && s > 0.0) {
          var[i] = s * s;
        }
      }
    }
    return var.asDiagonal();
  }

  InnovationRecord update_range(SensorId id, const RangeConfig& c, double t, double range,
                                bool valid) {
    InnovationRecord rec = begin(id, t, c.latency_s, 1);
    PastState past;
    if (!ready(rec, c.enabled, past)) {
      return rec;
    }
    if (!valid || !(range >= c.min_range_m && range <= c.max_range_m)) {
      rec.status = UpdateStatus::kOutOfRange;
      return rec;
    }
    const Prediction<1> pr = predict_range(past.x, c.position_m, c.mount_jacobian);
    const double sigma = c.sigma0_m + c.sigma_fraction * range;  // eq. 21, R = f(h)
    Eigen::Matrix<double, 1, 1> y(range - pr.h[0]);
    Eigen::Matrix<double, 1, 1> r(sigma * sigma);
    apply<1>(rec, y, pr.H, r, c.gate_chi2, false);
    return rec;
  }

  /// Gate, then K = P Hᵀ S⁻¹ (eq. 7), X ← X + K y on the current state (eq. 9), and
  /// P ← (I − KH) P (I − KH)ᵀ + K R Kᵀ (Joseph form, valid for any gain, so also for the
  /// heading-restricted one) evaluated as P − K(HP) − (HP)ᵀKᵀ + K S Kᵀ: the same matrix
  /// for O(17²·M) instead of two dense 17³ products. For the optimal gain it reduces to
  /// eq. 10, P − K H P.
  template <int M>
  void apply(InnovationRecord& rec, const Eigen::Matrix<double, M, 1>& y,
             const Eigen::Matrix<double, M, kNumStates>& h, const Eigen::Matrix<double, M, M>& r,
             double gate_chi2, bool heading_only) {
    using MatM = Eigen::Matrix<double, M, M>;
    const Eigen::Matrix<double, M, kNumStates> hp = h.lazyProduct(p_);
    MatM s = hp.lazyProduct(h.transpose()) + r;
    s = (0.5 * (s + s.transpose())).eval();  // exactly symmetric, as it is recorded
    rec.innovation.template head<M>() = y;
    rec.S.template topLeftCorner<M, M>() = s;
    rec.R.template topLeftCorner<M, M>() = r;
    const Eigen::LLT<MatM> llt(s);
    if (llt.info() != Eigen::Success || !y.allFinite()) {
      rec.nis = NAN;
      rec.gate_ratio = NAN;
      rec.status = UpdateStatus::kDegenerate;
      return;
    }
    rec.nis = y.dot(llt.solve(y));
    rec.gate_ratio = rec.nis / gate_chi2;
    if (!(rec.gate_ratio <= 1.0)) {
      rec.status = UpdateStatus::kRejectedGate;
      return;
    }
    // K = P Hᵀ S⁻¹ = (S⁻¹ H P)ᵀ since P and S are symmetric.
    Eigen::Matrix<double, kNumStates, M> k = llt.solve(hp).transpose();
    if (heading_only) {
      // Direction of a rotation about Down: d/dδ [(cos δ/2, 0, 0, sin δ/2) ⊗ q] at δ = 0.
      const Quat v = 0.5 * quat_multiply(Quat(0.0, 0.0, 0.0, 1.0), attitude(x_));
      const Eigen::Matrix4d proj = v * v.transpose() / v.squaredNorm();
      k.template middleRows<4>(kQuat) = (proj * k.template middleRows<4>(kQuat)).eval();
    }
    const StateVector dx = k * y;
    x_ += dx;
    const Eigen::Matrix<double, kNumStates, M> ks = k.lazyProduct(s);
    const Covariance khp = k.lazyProduct(hp);
    p_ += ks.lazyProduct(k.transpose()) - khp - khp.transpose();
    normalize_attitude(x_, p_);  // also symmetrises P
    history_.apply_correction(dx);
    rec.accepted = true;
    rec.status = UpdateStatus::kAccepted;
  }

  Config cfg_;
  bool initialised_ = false;
  bool have_gyro_ = false;
  double t_ = 0.0;
  double cov_dt_ = 0.0;
  Vector3d last_gyro_ = Vector3d::Zero();
  StateVector x_ = StateVector::Zero();
  Covariance p_ = Covariance::Zero();
  History history_;
};

}  // namespace nav_tune::ekf
