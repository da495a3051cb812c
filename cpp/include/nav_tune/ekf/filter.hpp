// The real-time 17-state EKF of the thesis' §3.2: IMU propagation (eq. 2–6), the state
// history for latency compensation, and the generic update, Filter::update<Source>(),
// through which every aid source is fused.
//
// Where things are (everything under cpp/include/nav_tune/ekf/):
//   filter.hpp        this file: Filter (propagation, history, update<Source>()), static
//                     alignment into a state (align_static(), §3.2.4);
//   aid/*.hpp         one header per aid source: its configuration, its measurement,
//                     predict() with Jacobian and Prediction::columns, a thin observe()
//                     (GPS position eq. 11/13, GPS velocity eq. 12/14, magnetometer
//                     heading §3.2.2, range eq. 19–21 as the Sonar and Radar instances,
//                     barometric height with its offset);
//   aid_sources.hpp   the registry: the list of aid sources, SensorId, their dimensions;
//   fusion.hpp        the fusion step they share (gate, gain, state and P update, eq. 7–10);
//   covariance.hpp    P primitives (Gram downdate, quaternion projection);
//   measurement.hpp   Prediction and Observation, the aid sources' contract with fusion;
//   models.hpp        the process model and its Jacobian (eq. 3, 5);
//   config.hpp        the whole configuration (Table 2 defaults and our reading of them);
//   replay.hpp        the batch driver, dispatching each measurement to its aid source.
// A new aid source is a header under aid/ plus its registration (aid_sources.hpp) and its
// configuration member (config.hpp); the filter, the fusion step and the replay driver
// do not change.
//
// Real-time contract: propagate() and update<Source>() use fixed-size Eigen types and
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
// ½ of the Hamilton kinematics); Φ = exp(A dt) to second order, but its position rows are
// the derivative of the mean step itself, p⁺ = p + (dt/2)(v + v⁺), i.e. e_p + (dt/2)(e_v
// + Φ_v) (a third-order difference from the series; see propagate_covariance()); P⁺
// always equals the Joseph form (valid for any gain): for the optimal gain it is
// evaluated as eq. 10 in Gram form, P − W Wᵀ, for the heading-restricted gain K* + D
// (K* optimal) as P − W Wᵀ + D S Dᵀ, the Joseph form of that gain multiplied out (see
// heading_only_gain() in fusion.hpp); the terrain state h_t is up positive, so C_sonar
// has −1 on h_t where eq. 20 prints +1 (aid/range.hpp).
//
// Latency: each propagated state is kept in a StateHistory ring buffer. An update
// forms its innovation against the state at (arrival time − sensor latency), and —
// as the thesis does — applies the correction to the CURRENT state with the current
// covariance. The same correction δx is added to the stored past states, so a later
// measurement whose validity time falls before this update does not count it twice
// (StateHistory keeps the sum of corrections, so this is O(1) per update).
//
// Symmetry: P is kept EXACTLY symmetric by construction. Every covariance operation
// either computes the upper triangle (or a block and its transpose) from the same numbers
// and mirrors it, or computes entry (r, c) and its twin (c, r) from the same products in
// the same order (the Gram updates P − W Wᵀ: w_rm·w_cm = w_cm·w_rm). So no ½(P + Pᵀ)
// pass is needed (only a P handed in from outside, initialise(), is symmetrised once),
// and the result does not depend on summation order of the two halves.
//
// Cost (what the hot paths exploit; tests/cpp/test_ekf.cpp checks each against the dense
// formula it replaces):
// * covariance propagation: Φ differs from I only in the position, velocity and
//   quaternion rows, in a few blocks (propagate_covariance()); Φ P Φᵀ is formed as
//   M = P Φ_topᵀ, combinations of P's contiguous 17-long columns (a position column from
//   three columns: P_p + (dt/2)(P_v + M_v)), then the upper triangle of Φ_top M for the
//   10×10 corner (≈ 1.2k + 0.5k multiply-adds);
// * updates: G = P Hᵀ and S = H G + R from H's non-zero entries only (GPS without
//   lever-arm Jacobian and the range sensors without mount Jacobian: columns of P, no
//   multiply at all); P⁺ = P − W Wᵀ, W = G L⁻ᵀ, L = chol(S) (the Gram form of eq. 10:
//   exactly symmetric, half of a Joseph evaluation), whole columns at a time (no mirror
//   pass); the heading update adds its 4×4 D S Dᵀ (fuse(), fusion.hpp);
// * the renormalisation Jacobian is a rank-one correction applied to the four quaternion
//   rows and columns only (project_attitude(), covariance.hpp).
// Every product is a fixed-size coefficient-based one (lazyProduct or plain loops): the
// blocked GEMM path Eigen would pick at this size is slower and not allocation-free.
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <tuple>

#include "nav_tune/ekf/aid_sources.hpp"
#include "nav_tune/ekf/alignment.hpp"
#include "nav_tune/ekf/config.hpp"
#include "nav_tune/ekf/covariance.hpp"
#include "nav_tune/ekf/fusion.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/measurement.hpp"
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

/// Attitude from a static period (§3.2.4): roll and pitch from the mean specific force f
/// (body FRD; at rest f = Tᵀ(0, 0, −g)), heading from the mean field m_body (body axes)
/// levelled with that roll and pitch, plus the declination (rad, east positive).
inline Quat levelled_attitude(const Vector3d& f, const Vector3d& m_body, double declination_rad) {
  const double roll = std::atan2(-f.y(), -f.z());
  const double pitch = std::atan2(f.x(), std::sqrt(f.y() * f.y() + f.z() * f.z()));
  // Level the field: R_y(pitch) R_x(roll) m_body = Rz(yaw)ᵀ b_NED.
  const Vector3d m_level = rotation_matrix(quat_from_euler(roll, pitch, 0.0)) * m_body;
  const double yaw = wrap_pi(std::atan2(-m_level.y(), m_level.x()) + declination_rad);
  return quat_from_euler(roll, pitch, yaw);
}

/// ∂q/∂f of levelled_attitude() (4×3, central differences: once per alignment, and the
/// closed form through the levelled field's atan2 would only add terms to check). Each
/// perturbed quaternion is taken on q's side of the double cover (q and −q are one
/// attitude; a heading at ±π flips the sign of quat_from_euler's result).
inline Eigen::Matrix<double, 4, 3> levelling_jacobian(const Vector3d& f, const Vector3d& m_body,
                                                      double declination_rad, const Quat& q) {
  const double h = 1e-6 * f.norm();
  Eigen::Matrix<double, 4, 3> j;
  for (int k = 0; k < 3; ++k) {
    Vector3d fp = f, fm = f;
    fp[k] += h;
    fm[k] -= h;
    Quat qp = levelled_attitude(fp, m_body, declination_rad);
    Quat qm = levelled_attitude(fm, m_body, declination_rad);
    if (qp.dot(q) < 0.0) qp = -qp;
    if (qm.dot(q) < 0.0) qm = -qm;
    j.col(k) = (qp - qm) / (2.0 * h);
  }
  return j;
}

/// Initial state from a static period (§3.2.4): attitude from levelled_attitude(),
/// velocity 0, accelerometer bias 0, gyro bias = mean rate, position from the mean GPS
/// antenna position less the lever arm, terrain height = CG height − lever-arm-corrected
/// sonar range (without sonar samples: the terrain is put at the sonar mount, range 0).
/// Needs at least one IMU, one magnetometer and one GPS sample; false otherwise (x, p
/// untouched).
///
/// The covariance is that of the levelling, not a diagonal: at rest the mean specific
/// force is Tᵀ(0, 0, −g) + b_a, so roll and pitch come out wrong by the accelerometer
/// bias over g — exactly the bias the state starts at 0 for. Both errors are one error:
/// δq = J b_a (J = levelling_jacobian(), which carries the levelled heading's dependence
/// on roll and pitch too) and δb = −b_a, so P_qq = J (Σ_b + Σ_n) Jᵀ + σ²_ψ u uᵀ,
/// P_qb = −J Σ_b, P_bb = Σ_b. Σ_b = init.accel_bias_sigma² I; Σ_n is the mean's own noise,
/// the specific force's scatter over the period / n (without it P would claim roll and
/// pitch less the bias over g exactly); u = ∂q/∂ψ, a turn about Down; σ_ψ =
/// 2 init.quat_sigma, the heading's 1σ as the diagonal gave it. With the diagonal (2.3° on
/// roll and pitch, uncorrelated with the bias) the filter believed its tilt up to six
/// times worse than the levelling made it, for minutes of agile flight, and the
/// magnetometer's S with it (it carries the tilt; its NIS was 0.06 with every noise at
/// the simulator's); the innovation likelihood inflated the process noise to match.
inline bool align_static(const StaticAlignment& s, const Config& cfg, StateVector& x,
                         Covariance& p) {
  if (s.imu_count < 1 || s.mag_count < 1 || s.gps_count < 1) {
    return false;
  }
  const Vector3d f = s.accel_sum / s.imu_count;
  const Vector3d m_body = cfg.mag.rotation * (s.mag_sum / s.mag_count);
  const Quat q = levelled_attitude(f, m_body, cfg.mag.declination_rad);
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
      Quat::Zero(), Vector3d::Constant(i.accel_bias_sigma_mps2),
      Vector3d::Constant(i.gyro_bias_sigma_radps), i.terrain_sigma_m;
  p = d.cwiseProduct(d).asDiagonal();
  const Eigen::Matrix<double, 4, 3> j = levelling_jacobian(f, m_body, cfg.mag.declination_rad, q);
  const double var_b = i.accel_bias_sigma_mps2 * i.accel_bias_sigma_mps2;
  const Quat u = 0.5 * quat_multiply(Quat(0.0, 0.0, 0.0, 1.0), q);
  const double var_psi = 4.0 * i.quat_sigma * i.quat_sigma;
  const double n = s.imu_count;
  const Vector3d scatter = (s.accel_sq_sum / n - f.cwiseProduct(f)).cwiseMax(0.0);
  const Matrix3d sigma_f = Matrix3d::Identity() * var_b + Matrix3d(scatter.asDiagonal()) / n;
  p.block<4, 4>(kQuat, kQuat) = j * sigma_f * j.transpose() + var_psi * u * u.transpose();
  p.block<4, 3>(kQuat, kAccBias) = -var_b * j;
  p.block<3, 4>(kAccBias, kQuat) = -var_b * j.transpose();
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

  /// Start from a given state and covariance at time t (P is symmetrised, the quaternion
  /// renormalised and P projected). Without the IMU sample at t the first history entry
  /// has ω = 0 and the first propagation uses its own sample alone with ω̇ = 0 (unless a
  /// sample at exactly t gives it).
  void initialise(double t, const StateVector& x, const Covariance& p) { start(t, x, p, nullptr); }

  /// As initialise(t, x, p), with the raw IMU sample (specific force m/s², rate rad/s,
  /// body FRD) at t the filter starts on: the first history entry carries that rate
  /// (latency compensation of GPS velocity reads it) and the first propagation treats
  /// it as every later one (ω̇ = (ω₁ − ω₀)/dt, the trapezoid mean of the two samples).
  void initialise(double t, const StateVector& x, const Covariance& p, const Vector3d& accel,
                  const Vector3d& gyro) {
    const ImuInput sample{accel, gyro, Vector3d::Zero()};
    start(t, x, p, &sample);
  }

  /// Start from a static period (§3.2.4); false (filter untouched) if it lacks data.
  bool initialise_static(double t, const StaticAlignment& s) { return start_static(t, s, nullptr); }
  /// As initialise_static(t, s), with the IMU sample at t (see initialise()).
  bool initialise_static(double t, const StaticAlignment& s, const Vector3d& accel,
                         const Vector3d& gyro) {
    const ImuInput sample{accel, gyro, Vector3d::Zero()};
    return start_static(t, s, &sample);
  }

  /// Propagate the state to the IMU sample time t with its specific force (m/s²) and
  /// rate (rad/s), body FRD (eq. 2–3); propagate P (eq. 4–6) whenever
  /// covariance_interval_s has accumulated.
  //
  // Always inlined (with propagate_state()) into the caller's loop: the sample and ω̇
  // then stay in registers. Handed through memory, ω̇ is read back in 2-wide packets
  // that span the separate stores which just wrote it, a load the store buffer cannot
  // forward: that stall was half the time of a state propagation.
  [[gnu::always_inline]] PropagateStatus propagate(double t, const Vector3d& accel,
                                                   const Vector3d& gyro) {
    if (!initialised_) {
      return PropagateStatus::kNotInitialised;
    }
    const double dt = t - t_;
    if (!(dt > 0.0)) {
      if (!have_gyro_ && dt == 0.0) {
        // First sample exactly at the initialisation time: only remember it.
        last_accel_ = accel;
        last_gyro_ = gyro;
        have_gyro_ = true;
      }
      return PropagateStatus::kTimeNotIncreasing;
    }
    const bool gap = dt > cfg_.max_imu_dt_s;
    ImuInput u{accel, gyro, Vector3d::Zero()};
    if (have_gyro_ && !gap) {
      // Differencing bias-corrected rates: the (common) bias estimate cancels.
      u.omega_dot = (gyro - last_gyro_) * (1.0 / dt);
      if (cfg_.imu_samples_instantaneous) {
        u.accel = 0.5 * (accel + last_accel_);  // trapezoid (see Config)
        u.gyro = 0.5 * (gyro + last_gyro_);
      }
    }
    propagate_state(u, dt);
    if (!gap) {
      imu_dt_ = dt;
    }
    t_ = t;
    last_accel_ = accel;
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

  /// Fuse one measurement of aid source `Source` (aid_sources.hpp; e.g. GpsPosition)
  /// arriving at time t: the innovation is formed against the state at t − latency, the
  /// correction applied to the current state (file comment), and the record says what
  /// happened. Nothing is applied unless the filter is initialised, the source enabled,
  /// the history reaches back to the validity time and the source can use the
  /// measurement (its observe()).
  template <class Source>
  InnovationRecord update(double t, const typename Source::Measurement& z) {
    constexpr int kDim = Source::kDim;
    const typename Source::SourceConfig& c = Source::config(cfg_);
    InnovationRecord rec = begin(sensor_id<Source>, t, Source::latency_s(c), kDim);
    PastState past;
    if (!ready(rec, c.enabled, past)) {
      return rec;
    }
    Prediction<kDim> pr;
    Observation<kDim> obs;
    if constexpr (has_aux_state<Source>) {
      auto& aux = std::get<AidSources::index_of<Source>()>(aux_);
      if (!Source::observe(c, past, z, pr, obs, rec.status, aux, p_)) {
        return rec;
      }
      fuse_observation(pr, obs, rec);
      Source::after_fusion(c, rec, aux);
    } else {
      if (!Source::observe(c, past, z, pr, obs, rec.status)) {
        return rec;
      }
      fuse_observation(pr, obs, rec);
    }
    return rec;
  }

  /// The state aid source `Source` keeps outside the 17 (its AuxState, aid_sources.hpp).
  template <class Source>
  const typename Source::AuxState& aux_state() const {
    return std::get<AidSources::index_of<Source>()>(aux_);
  }

 private:
  template <int M>
  void fuse_observation(const Prediction<M>& pr, const Observation<M>& obs, InnovationRecord& rec) {
    StateVector dx = StateVector::Zero();
    unsigned passed = 0;
    const bool applied = fuse<M>(pr, obs, x_, p_, rec, dx, passed);
    if (applied) {
      history_.apply_correction(dx);
    }
    if (obs.reset_timeout_s > 0.0 && rec.status != UpdateStatus::kDegenerate) {
      reset_persistently_rejected<M>(obs, rec, passed, dx);
    }
  }

  /// The reset after persistent rejection (Observation::reset_timeout_s; both autopilots
  /// have one: PX4 EKF2 resets to GNSS when its position has not been fused for
  /// EKF2's reset timeout, ArduPilot EKF3 calls ResetPosition/ResetVelocity after
  /// posTimeout/velTimeout). A gate group whose gate passed restarts its clock; one that
  /// rejected this measurement after more than reset_timeout_s without a fusion (since
  /// the filter started, or its last fusion or reset) has the states its rows observe set
  /// so that the prediction at the validity time equals the measurement (state
  /// reset_state + i moved by y_i less what a fused group's correction dx_fused already
  /// moved it: the history moves with it, as for a fusion), their rows and columns of P
  /// cleared and their variances set to R_ii. Status kReset.
  template <int M>
  void reset_persistently_rejected(const Observation<M>& obs, InnovationRecord& rec,
                                   unsigned passed, const StateVector& dx_fused) {
    std::array<double, 2>& last = last_fused_[static_cast<std::size_t>(rec.sensor)];
    const int groups = obs.split_vertical ? 2 : 1;
    StateVector dx = StateVector::Zero();
    bool reset = false;
    for (int g = 0; g < groups; ++g) {
      if ((passed & (1u << g)) != 0) {
        last[g] = rec.time;
        continue;
      }
      if (!(rec.time - last[g] > obs.reset_timeout_s)) {
        continue;
      }
      const int first = obs.split_vertical && g == 1 ? 2 : 0;
      const int end = obs.split_vertical && g == 0 ? 2 : M;
      for (int i = first; i < end; ++i) {
        const int j = obs.reset_state + i;
        dx[j] = rec.innovation[i] - dx_fused[j];
        p_.row(j).setZero();
        p_.col(j).setZero();
        p_(j, j) = obs.r(i, i);
      }
      last[g] = rec.time;
      reset = true;
    }
    if (reset) {
      x_ += dx;
      history_.apply_correction(dx);
      rec.accepted = false;
      rec.status = UpdateStatus::kReset;
    }
  }

  void start(double t, const StateVector& x, const Covariance& p, const ImuInput* sample) {
    aux_ = AidSources::AuxStates{};
    t_ = t;
    x_ = x;
    p_ = p;
    normalize_attitude(x_, p_);  // symmetrises the given P once; from here it stays so
    initialised_ = true;
    have_gyro_ = sample != nullptr;
    cov_dt_ = 0.0;
    imu_dt_ = 0.0;
    last_accel_ = sample != nullptr ? sample->accel : Vector3d::Zero();
    last_gyro_ = sample != nullptr ? sample->gyro : Vector3d::Zero();
    history_.clear();
    history_.push(t_, x_, last_gyro_);
    for (std::array<double, 2>& last : last_fused_) {
      last = {t, t};
    }
  }

  bool start_static(double t, const StaticAlignment& s, const ImuInput* sample) {
    StateVector x;
    Covariance p;
    if (!align_static(s, cfg_, x, p)) {
      return false;
    }
    start(t, x, p, sample);
    return true;
  }

  [[gnu::always_inline]] void propagate_state(const ImuInput& u, double dt) {
    const Vector3d w = u.gyro - gyro_bias(x_);
    const Vector3d theta = w * dt;
    // The body turns by θ = ω̄ dt during the step, so the specific force is rotated into
    // NED with the step's mean attitude, R(q) (I + ½[θ]× + ⅙[θ]×²) f: exact to second
    // order for a constant rate and force (the rotation compensation of strapdown
    // velocity algorithms, Savage 1998, plus its next term). R(q) f alone, the attitude
    // at the step's start, lags the body by half a step: on a multirotor, whose
    // acceleration is its tilt, the velocity then lags the truth by dt/2 (5 ms at
    // 100 Hz), which tuning read as every sensor's latency 5 ms short and as process
    // noise twice the IMU's.
    const Vector3d f = cg_specific_force(x_, u, cfg_.imu_position_m);
    const Vector3d tf = cross(theta, f);
    const Vector3d f_mean = f + 0.5 * tf + (1.0 / 6.0) * cross(theta, tf);
    const Vector3d acc =
        rotation_matrix(attitude(x_)) * f_mean + Vector3d(0.0, 0.0, cfg_.gravity_mps2);
    // Constant acceleration over the step: exact ½at² for a constant input.
    x_.segment<3>(kPos) += velocity(x_) * dt + 0.5 * dt * dt * acc;
    x_.segment<3>(kVel) += acc * dt;
    // Exact attitude integration for a rate constant over the step: q ⊗ exp(ω̄ dt).
    const Quat q = quat_multiply(attitude(x_), quat_from_rotation_vector(theta));
    // Renormalise. Both factors are unit to rounding (the filter renormalises exactly
    // after every update), so |q|² = 1 + ε with ε ~ 1e-16, and one Newton step for
    // 1/|q|, (3 − |q|²)/2, is exact to O(ε²): as good as q/|q|, without the square root
    // and division that sit on the sample-to-sample dependency chain.
    x_.segment<4>(kQuat) = q * (1.5 - 0.5 * q.squaredNorm());
  }

  void propagate_covariance(const ImuInput& u, double dt) {
    // P ← Φ P Φᵀ + Q dt (eq. 4 over the interval). A's only non-zero blocks (eq. 5) are
    // A_pv = I, A_vq, A_vba, A_vbg, A_qq, A_qbg: the rows of the biases and the terrain
    // are zero, so Φ differs from I only in its top 10 rows (position, velocity,
    // quaternion). The velocity and quaternion rows are exp(A dt) to second order,
    //   Φ_v = e_v + dt A_v + ½dt² (A²)_v:  Φ_vq = dt A_vq + ½dt² A_vq A_qq,
    //        Φ_vba = dt A_vba, Φ_vbg = dt A_vbg + ½dt² A_vq A_qbg;
    //   Φ_qq = I + dt A_qq + ½dt² A_qq², Φ_qbg = dt A_qbg + ½dt² A_qq A_qbg;
    // and the position rows follow the mean propagation, p⁺ = p + (dt/2)(v + v⁺)
    // (= p + v dt + ½a dt²), differentiated with ∂v⁺/∂X = Φ_v:
    //   Φ_p = e_p + (dt/2)(e_v + Φ_v)
    // (the series' e_p + dt e_v + ½dt² A_v plus a third-order ¼dt³ (A²)_v). With Φ_top
    // those 10 rows:
    //   M = P Φ_topᵀ (17×10): column j combines P's columns (contiguous, the SIMD
    //       direction) with the non-zero coefficients of Φ's row j, and a position column
    //       is M_p = P_p + (dt/2)(P_v + M_v): three columns, not twelve; M's rows 10..16
    //       are the new P_{10..16, 0..9} (Φ is the identity there);
    //   N = Φ_top M (10×10, the new top-left corner): N(i, j) is Φ's row i (its few
    //       coefficients) dotted with M's column j, a position row again as
    //       N_p = M_p + (dt/2)(M_v + N_v) (so the velocity rows of N are formed whole);
    //       of the rest only the upper triangle is formed, and each entry is written to
    //       both halves of P.
    // The bottom-right 7×7 block (biases, terrain) only gets Q dt. ≈ 1.2k + 0.5k
    // multiply-adds in all, instead of 2·17³ for two dense products.
    const ProcessJacobianBlocks a = process_jacobian_blocks(x_, u, cfg_.imu_position_m);
    const double h = 0.5 * dt * dt;
    const Eigen::Matrix<double, 3, 4> f_vq = dt * a.vq + h * a.vq.lazyProduct(a.qq);
    const Matrix3d f_vba = dt * a.vba;
    const Matrix3d f_vbg = dt * a.vbg + h * a.vq.lazyProduct(a.qbg);
    const Eigen::Matrix4d f_qq =
        Eigen::Matrix4d::Identity() + dt * a.qq + h * a.qq.lazyProduct(a.qq);
    const Eigen::Matrix<double, 4, 3> f_qbg = dt * a.qbg + h * a.qq.lazyProduct(a.qbg);

    // Row j of Φ's velocity and quaternion blocks: an identity term (velocity rows) and
    // coefficients on the quaternion and bias states; M's columns combine P's with them, N takes
    // their transposes (below).
    std::array<std::array<double, 10>, 3> c_v;  // on states 6..15
    std::array<std::array<double, 7>, 4> c_q;   // on states 6..9, 13..15
    for (int j = 0; j < 3; ++j) {
      c_v[j] = {f_vq(j, 0),  f_vq(j, 1),  f_vq(j, 2),  f_vq(j, 3),  f_vba(j, 0),
                f_vba(j, 1), f_vba(j, 2), f_vbg(j, 0), f_vbg(j, 1), f_vbg(j, 2)};
    }
    for (int j = 0; j < 4; ++j) {
      c_q[j] = {f_qq(j, 0),  f_qq(j, 1),  f_qq(j, 2), f_qq(j, 3),
                f_qbg(j, 0), f_qbg(j, 1), f_qbg(j, 2)};
    }
    const double half_dt = 0.5 * dt;
    constexpr int kTop = 10;
    // M = P Φ_topᵀ, column j in mc[j] (contiguous): a velocity column is its own column of
    // P plus Φ's coefficients on the quaternion and bias columns, a quaternion column those
    // coefficients alone, a position column P_p + (dt/2)(P_v + M_v).
    std::array<std::array<double, kNumStates>, kTop> mc;
    for (int j = 0; j < 3; ++j) {
      combine_columns<true, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15>(p_, c_v[j].data(), kVel + j,
                                                                mc[kVel + j].data());
    }
    for (int j = 0; j < 4; ++j) {
      combine_columns<false, 6, 7, 8, 9, 13, 14, 15>(p_, c_q[j].data(), 0, mc[kQuat + j].data());
    }
    for (int j = 0; j < 3; ++j) {
      for (int r = 0; r < kNumStates; ++r) {
        mc[j][r] = p_(r, kPos + j) + half_dt * (p_(r, kVel + j) + mc[kVel + j][r]);
      }
    }
    // The off-diagonal blocks: P_{10..16, j} = M_{10..16, j} (a contiguous copy into
    // column j), and its transpose.
    for (int j = 0; j < kTop; ++j) {
      p_.block<kNumStates - kTop, 1>(kTop, j) =
          Eigen::Map<const Eigen::Matrix<double, kNumStates - kTop, 1>>(&mc[j][kTop]);
      for (int k = kTop; k < kNumStates; ++k) {
        p_(j, k) = mc[j][k];
      }
    }
    // N = Φ_top M by columns: column j of N is Φ_top applied to M's column j, each block of
    // rows (velocity 3, quaternion 4, position 3) as one 4-vector (packets; a padded
    // lane for the 3-row blocks) built from broadcasts of M's entries and the columns of
    // Φ's coefficient blocks: per entry, the same operations in the same order as Φ's
    // row dotted with M's column. Only N(i ≤ j, j) is kept, written to P(i, j) and
    // P(j, i), so the corner is exactly symmetric.
    using Vec4 = Eigen::Vector4d;
    std::array<Vec4, 10> cv_col;  // column t of the velocity rows' coefficients (lane 3: 0)
    std::array<Vec4, 7> cq_col;   // column t of the quaternion rows' coefficients
    for (int t = 0; t < 10; ++t) {
      cv_col[t] = Vec4(c_v[0][t], c_v[1][t], c_v[2][t], 0.0);
    }
    for (int t = 0; t < 7; ++t) {
      cq_col[t] = Vec4(c_q[0][t], c_q[1][t], c_q[2][t], c_q[3][t]);
    }
    std::array<std::array<double, 12>, kTop> nc;  // N's columns: rows p 0..2, v 4..6, q 8..11
    for (int j = 0; j < kTop; ++j) {
      const double* m = mc[j].data();
      Vec4 nv = Eigen::Map<const Vec4>(m + kVel);  // lane 3 (M(6, j)) is not used
      for (int t = 0; t < 10; ++t) {
        nv += cv_col[t] * m[kQuat + t];
      }
      Vec4 nq = cq_col[0] * m[kQuat];
      for (int t = 1; t < 4; ++t) {
        nq += cq_col[t] * m[kQuat + t];
      }
      for (int t = 0; t < 3; ++t) {
        nq += cq_col[4 + t] * m[kGyroBias + t];
      }
      // N_p = M_p + (dt/2)(M_v + N_v)
      const Vec4 np =
          Eigen::Map<const Vec4>(m + kPos) + half_dt * (Eigen::Map<const Vec4>(m + kVel) + nv);
      Eigen::Map<Vec4>(nc[j].data()) = np;
      Eigen::Map<Vec4>(nc[j].data() + 4) = nv;
      Eigen::Map<Vec4>(nc[j].data() + 8) = nq;
    }
    constexpr std::array<int, kTop> kSlot{0, 1, 2, 4, 5, 6, 8, 9, 10, 11};  // state → nc row
    for (int j = 0; j < kTop; ++j) {
      for (int i = 0; i <= j; ++i) {
        const double v = nc[j][kSlot[i]];
        p_(i, j) = v;
        p_(j, i) = v;
      }
    }
    const ProcessNoise& n = cfg_.process;
    for (int i = 0; i < 3; ++i) {
      p_(kVel + i, kVel + i) += n.accel_var_m2ps3[i] * dt;
      p_(kAccBias + i, kAccBias + i) += n.accel_bias_var_m2ps5 * dt;
      p_(kGyroBias + i, kGyroBias + i) += n.gyro_bias_var_rad2ps3 * dt;
    }
    for (int i = 0; i < 4; ++i) {
      p_(kQuat + i, kQuat + i) += n.quat_var_ps * dt;
    }
    const double speed2 = x_[kVel] * x_[kVel] + x_[kVel + 1] * x_[kVel + 1];
    p_(kTerrain, kTerrain) += (n.terrain_var_m2ps + n.terrain_var_per_speed2_s * speed2) * dt;
    project_attitude(x_, p_);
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
    if (cfg_.rate_window_s > 0.0) {
      const double h = 0.5 * cfg_.rate_window_s;
      past.gyro = history_.mean_gyro(rec.valid_time - h, rec.valid_time + h, past.gyro);
    }
    // The span the rate is a mean over: the window, or one IMU step (the GPS velocity's
    // lever-arm noise, aid/gps_velocity.hpp).
    past.rate_span_s = std::max(cfg_.rate_window_s, imu_dt_);
    return true;
  }

  Config cfg_;
  bool initialised_ = false;
  bool have_gyro_ = false;
  double t_ = 0.0;
  double cov_dt_ = 0.0;
  double imu_dt_ = 0.0;  ///< the last IMU step without a gap, s (PastState::rate_span_s)
  Vector3d last_accel_ = Vector3d::Zero();  ///< previous IMU sample (trapezoid mean)
  Vector3d last_gyro_ = Vector3d::Zero();
  StateVector x_ = StateVector::Zero();
  Covariance p_ = Covariance::Zero();
  History history_;
  AidSources::AuxStates aux_{};  ///< the aid sources' own states (the barometer's offset)
  /// Per aid source and gate group (0: whole or horizontal, 1: vertical), the arrival
  /// time of its last fusion or reset, s (reset_persistently_rejected()).
  std::array<std::array<double, 2>, kNumSensors> last_fused_{};
};

}  // namespace nav_tune::ekf