// The batch replay driver: pushes a whole log through the filter in one C++ loop.
//
// Inputs are column pointers (the caller's arrays, read in place, never copied) in
// float64 seconds from the log start; each measurement time is its arrival time, the
// filter subtracts the configured latency. The event order, exactly (the numpy
// oracle nav_tune.replay.oracle does the same):
//
// 1. Measurements arriving before the first IMU sample give records (not initialised).
// 2. Each IMU sample i, in order:
//    a. not initialised, static mode: the sample joins the alignment; once
//       t_i − t_0 ≥ static duration and the alignment has IMU, magnetometer and GPS
//       samples, the filter aligns at t_i (§3.2.4). Given mode: samples before the
//       given time are skipped; the first at or after it initialises the filter there.
//       The sample that initialises gives the first estimate row, and its gyro rate
//       is the filter's first rate (history entry and ω̇ of the first propagation).
//    b. initialised: propagate to t_i (a sample whose time does not increase is
//       skipped); an estimate row when output_interval_s has passed since the last row.
//    c. every measurement arriving before t_{i+1}, merged by time over the aid sources
//       (ties in SensorId order: GPS position, GPS velocity, magnetometer, sonar,
//       radar), is applied and gives one innovation record. While aligning, each also
//       joins the alignment as its aid source says (align(): magnetometer, GPS position
//       and in-range valid sonar samples).
//
// That is the real-time order: a measurement is fused when it arrives, against the
// state at its validity time (arrival − latency), and the correction goes to the
// current state — the flight code's only choice. Offline there is a second one,
// FusionOrder::kValidity: measurements merged by validity time, and each applied right
// after the first IMU sample past its validity time (in 2c: every measurement valid
// before t_i, after propagating to t_i; the rest after the last sample), so the state
// it is compared with is interpolated between the two samples around its validity
// time and its correction lands at most one IMU period later. That is the EKF with the
// measurements in the order they were taken (what PX4's EKF2 approximates with its
// delayed fusion horizon): tuning identifies latencies with it, because the real-time
// order's approximate correction (gain from the current P, no re-propagation) biases
// the innovation likelihood's latency optimum by several milliseconds at 100-200 ms.
//
// The driver allocates (its output columns, once, in its constructor); the filter it
// drives does not.
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <tuple>

#include "nav_tune/ekf/aid_sources.hpp"
#include "nav_tune/ekf/alignment.hpp"
#include "nav_tune/ekf/column.hpp"
#include "nav_tune/ekf/config.hpp"
#include "nav_tune/ekf/filter.hpp"
#include "nav_tune/ekf/innovation.hpp"
#include "nav_tune/ekf/quaternion.hpp"
#include "nav_tune/ekf/series.hpp"
#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// Past states kept for latency compensation in replays: 5.1 s at 100 Hz.
inline constexpr std::size_t kReplayHistory = 512;
using ReplayFilter = Filter<kReplayHistory>;

/// IMU samples as columns: specific force (m/s²) and rate (rad/s), body FRD.
struct ImuSeries {
  const double* t = nullptr;
  std::array<const double*, 3> accel{};
  std::array<const double*, 3> gyro{};
  std::size_t n = 0;
};

/// The measurement series of every aid source (each its Series), in SensorId order.
template <class List>
struct SeriesOf;
template <class... S>
struct SeriesOf<SourceList<S...>> {
  using type = std::tuple<typename S::Series...>;
};

struct ReplayInputs {
  ImuSeries imu;
  SeriesOf<AidSources>::type aid;

  /// The series of aid source S.
  template <class S>
  typename S::Series& series() {
    return std::get<AidSources::index_of<S>()>(aid);
  }
  template <class S>
  const typename S::Series& series() const {
    return std::get<AidSources::index_of<S>()>(aid);
  }
};

/// How the replay starts: static alignment over a period, or a given state at a time.
struct InitSpec {
  bool static_mode = true;
  double static_duration_s = 5.0;
  double t = 0.0;  ///< given mode: initialisation time, s
  StateVector x = StateVector::Zero();
  Covariance p = Covariance::Zero();
};

/// Attitude error variance about N, E, D (rad²): the quaternion block mapped through
/// δθ = 2·vec(δq ⊗ q̂*) = G δq, G = 2 [−q_v, q_w I + [q_v]×]; only the diagonal of
/// G P_qq Gᵀ is formed, g_i P_qq g_iᵀ per row g_i of G, into out[0..2]. P_qq g_iᵀ is
/// formed from P_qq's columns as one 4-vector (packets: a column is contiguous), the
/// dot product with g_i in scalars, in a fixed order. Once per estimate row: Eigen's
/// expression of the whole product took a tenth of the replay, a scalar triple loop a
/// twentieth.
inline void attitude_variance(const StateVector& x, const Covariance& p, double* out) {
  const double w = x[kQuat], a = x[kQuat + 1], b = x[kQuat + 2], c = x[kQuat + 3];
  // Rows of G/2: δθ_N, δθ_E, δθ_D as combinations of δq0..δq3.
  const double g[3][4] = {{-a, w, -c, b}, {-b, c, w, -a}, {-c, -b, a, w}};
  const auto pqq = p.block<4, 4>(kQuat, kQuat);
  for (int i = 0; i < 3; ++i) {
    Eigen::Vector4d pk = pqq.col(0) * g[i][0];  // P_qq g_iᵀ
    for (int m = 1; m < 4; ++m) {
      pk += pqq.col(m) * g[i][m];
    }
    out[i] = 4.0 * (((g[i][0] * pk[0] + g[i][1] * pk[1]) + g[i][2] * pk[2]) + g[i][3] * pk[3]);
  }
}

/// Estimate rows, row-major: x and p_diag n×17, att_var n×3; room for `rows` rows.
struct EstimateRows {
  EstimateRows() = default;
  explicit EstimateRows(std::size_t rows)
      : t(rows), x(rows * kNumStates), p_diag(rows * kNumStates), att_var(rows * 3) {}

  /// Append the row of state x and covariance p at `time` (nothing when the capacity is
  /// used up). Written straight into the columns, x block by block
  /// (copy_by_blocks(): the blocks the filter has just written it in), so that no load
  /// spans two separate stores (such a load stalls).
  void append(double time, const StateVector& state, const Covariance& p) {
    double* xs = x.extend<kNumStates>();
    double* ps = p_diag.extend<kNumStates>();
    double* as = att_var.extend<3>();
    if (xs == nullptr || ps == nullptr || as == nullptr) {
      return;
    }
    t.push_back(time);
    copy_by_blocks(state, xs);
    for (int i = 0; i < kNumStates; ++i) {
      ps[i] = p(i, i);
    }
    attitude_variance(state, p, as);
  }

  Column<double> t, x, p_diag, att_var;
};

/// Innovation records of one sensor, row-major: innovation n×dim, s and r n×dim×dim;
/// room for `capacity` records (the driver knows the count: one per measurement).
struct InnovationRows {
  InnovationRows() = default;
  InnovationRows(int dimension, std::size_t capacity)
      : dim(dimension),
        t(capacity),
        valid_t(capacity),
        nis(capacity),
        gate_ratio(capacity),
        innovation(capacity * static_cast<std::size_t>(dimension)),
        s(capacity * static_cast<std::size_t>(dimension * dimension)),
        r(capacity * static_cast<std::size_t>(dimension * dimension)),
        status(capacity) {}

  void append(const InnovationRecord& rec) {
    if (dim == 3) {
      append_dim<3>(rec);
    } else {
      append_dim<1>(rec);
    }
  }

  int dim = 0;
  Column<double> t, valid_t, nis, gate_ratio, innovation, s, r;
  Column<std::uint8_t> status;

 private:
  template <int D>
  void append_dim(const InnovationRecord& rec) {
    double* in = innovation.extend<D>();
    double* sm = s.extend<D * D>();
    double* rm = r.extend<D * D>();
    if (in == nullptr || sm == nullptr || rm == nullptr) {
      return;
    }
    t.push_back(rec.time);
    valid_t.push_back(rec.valid_time);
    status.push_back(static_cast<std::uint8_t>(rec.status));
    nis.push_back(rec.nis);
    gate_ratio.push_back(rec.gate_ratio);
    for (int i = 0; i < D; ++i) {
      in[i] = rec.innovation[i];
      for (int j = 0; j < D; ++j) {
        sm[i * D + j] = rec.S(i, j);  // row-major D×D corner of the column-major 3×3
        rm[i * D + j] = rec.R(i, j);
      }
    }
  }
};

/// When the replay fuses a measurement (file comment): on arrival, as in flight, or
/// right after the state has passed its validity time.
enum class FusionOrder : std::uint8_t { kArrival = 0, kValidity = 1 };

/// Runs a whole log through a ReplayFilter, resumable in chunks (for progress display).
class Replayer {
 public:
  Replayer(const Config& config, const ReplayInputs& inputs, const InitSpec& init,
           double output_interval_s, FusionOrder order = FusionOrder::kArrival)
      : in_(inputs),
        init_(init),
        output_interval_s_(output_interval_s),
        order_(order),
        filter_(std::make_unique<ReplayFilter>(config)),
        estimate_(inputs.imu.n) {  // at most one row per IMU sample
    AidSources::for_each([this, &config](auto source) {
      using S = typename decltype(source)::type;
      constexpr int k = AidSources::index_of<S>();
      const typename S::Series& series = in_.series<S>();
      times_[k] = series.t;
      counts_[k] = series.n;
      // Validity order keys each measurement by arrival − latency (one latency per
      // source, so each source's keys stay sorted).
      shift_[k] = order_ == FusionOrder::kValidity ? S::latency_s(S::config(config)) : 0.0;
      records_[k] = InnovationRows(S::kDim, series.n);
      next_t_[k] = next_time(k);
    });
  }

  /// Process up to `max_imu_samples` more IMU samples; true when the log is finished.
  bool run(std::size_t max_imu_samples) {
    if (!started_) {
      started_ = true;
      apply_measurements_before(in_.imu.n > 0 ? in_.imu.t[0] : kInf);
    }
    const std::size_t end = std::min(in_.imu.n, next_imu_ + max_imu_samples);
    for (; next_imu_ < end; ++next_imu_) {
      step_imu(next_imu_);
      const std::size_t after = next_imu_ + 1;
      if (after >= in_.imu.n) {
        apply_measurements_before(kInf);
      } else {
        apply_measurements_before(order_ == FusionOrder::kValidity ? in_.imu.t[next_imu_]
                                                                   : in_.imu.t[after]);
      }
    }
    return next_imu_ >= in_.imu.n;
  }

  std::size_t imu_consumed() const { return next_imu_; }
  std::size_t imu_propagated() const { return propagated_; }
  std::size_t imu_skipped() const { return skipped_; }
  double init_time() const { return init_time_; }
  const ReplayFilter& filter() const { return *filter_; }
  EstimateRows& estimate() { return estimate_; }
  InnovationRows& records(int sensor) { return records_[sensor]; }

 private:
  static constexpr double kInf = std::numeric_limits<double>::infinity();

  void step_imu(std::size_t i) {
    const ImuSeries& m = in_.imu;
    const double t = m.t[i];
    const Vector3d accel(m.accel[0][i], m.accel[1][i], m.accel[2][i]);
    const Vector3d gyro(m.gyro[0][i], m.gyro[1][i], m.gyro[2][i]);
    if (!filter_->initialised()) {
      try_initialise(t, accel, gyro);
      if (filter_->initialised()) {
        emit_row();
      }
      return;
    }
    if (filter_->propagate(t, accel, gyro) == PropagateStatus::kTimeNotIncreasing) {
      ++skipped_;
      return;
    }
    ++propagated_;
    if (t - last_row_t_ >= output_interval_s_ - 1e-9) {  // initialising gave the first row
      emit_row();
    }
  }

  void try_initialise(double t, const Vector3d& accel, const Vector3d& gyro) {
    if (!init_.static_mode) {
      if (t >= init_.t) {
        filter_->initialise(t, init_.x, init_.p, accel, gyro);
        init_time_ = t;
      }
      return;
    }
    alignment_.add_imu(accel, gyro);
    if (t - in_.imu.t[0] >= init_.static_duration_s &&
        filter_->initialise_static(t, alignment_, accel, gyro)) {
      init_time_ = t;
    }
  }

  void emit_row() {
    last_row_t_ = filter_->time();
    estimate_.append(last_row_t_, filter_->state(), filter_->covariance());
  }

  /// Arrival times and count of sensor k (the SensorId order).
  const double* times(int k) const { return times_[k]; }
  std::size_t count(int k) const { return counts_[k]; }
  /// The merge key of sensor k's next measurement: its arrival time, or in validity
  /// order its validity time.
  double next_time(int k) const {
    return cursor_[k] < count(k) ? times(k)[cursor_[k]] - shift_[k] : kInf;
  }

  /// Apply, in merge-key order, every measurement whose key is strictly before `t_limit`.
  void apply_measurements_before(double t_limit) {
    for (;;) {
      int best = -1;
      double best_t = t_limit;
      for (int k = 0; k < kNumSensors; ++k) {
        if (next_t_[k] < best_t) {  // strict: ties go to the lower sensor id
          best = k;
          best_t = next_t_[k];
        }
      }
      if (best < 0) {
        return;
      }
      const std::size_t j = cursor_[best]++;
      next_t_[best] = next_time(best);
      apply(best, j);
    }
  }

  /// Measurement j of sensor k: joins the alignment while aligning, then the update.
  void apply(int k, std::size_t j) {
    AidSources::visit(k, [this, j](auto source) { apply<typename decltype(source)::type>(j); });
  }

  template <class S>
  void apply(std::size_t j) {
    const typename S::Series& series = in_.series<S>();
    const double t = series.t[j];
    const typename S::Measurement z = S::at(series, j);
    // Measurements before the first IMU sample are outside the alignment window.
    const bool aligning =
        init_.static_mode && !filter_->initialised() && in_.imu.n > 0 && t >= in_.imu.t[0];
    if (aligning) {
      S::align(alignment_, S::config(filter_->config()), z);
    }
    records_[AidSources::index_of<S>()].append(filter_->update<S>(t, z));
  }

  ReplayInputs in_;
  std::array<const double*, kNumSensors> times_{};  ///< in_'s arrival-time columns, by sensor id
  std::array<std::size_t, kNumSensors> counts_{};
  std::array<double, kNumSensors> shift_{};  ///< merge key = arrival − shift (latency or 0)
  InitSpec init_;
  double output_interval_s_;
  FusionOrder order_;
  std::unique_ptr<ReplayFilter> filter_;
  StaticAlignment alignment_;
  std::size_t next_imu_ = 0;
  bool started_ = false;
  std::size_t propagated_ = 0;
  std::size_t skipped_ = 0;
  double init_time_ = NAN;
  double last_row_t_ = 0.0;
  std::array<std::size_t, kNumSensors> cursor_{};
  std::array<double, kNumSensors> next_t_{};  ///< merge key at each cursor (inf: done)
  EstimateRows estimate_;
  std::array<InnovationRows, kNumSensors> records_;
};

}  // namespace nav_tune::ekf
