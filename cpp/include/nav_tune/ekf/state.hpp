// The 17-state vector of the thesis' eq. 1 and the fixed-capacity history of past
// states that latency compensation reads from.
//
//   X = [ x (3)   position of the centre of gravity, NED about the origin, m
//         v (3)   velocity of the centre of gravity, NED, m/s
//         q (4)   attitude, Hamilton, scalar first, body FRD → NED
//         b_a (3) accelerometer bias, body FRD, m/s²
//         b_ω (3) gyro bias, body FRD, rad/s
//         h_t (1) terrain height above the NED origin, UP positive, m ]
//
// h_t is up positive (the simulator's convention, sim/sensors.py) so a range
// sensor measures −(x_D + (T r)_D) − h_t; the thesis' eq. 19–20 writes the same
// relation with its own signs (C_sonar has +1 on h_t, i.e. its h_t is a Down
// coordinate). Everything here is allocation-free (fixed-size Eigen, std::array).
#pragma once

#include <Eigen/Core>
#include <algorithm>
#include <array>
#include <cmath>
#include <cstddef>

#include "nav_tune/ekf/quaternion.hpp"

namespace nav_tune::ekf {

inline constexpr int kNumStates = 17;
inline constexpr int kPos = 0;        ///< x_N, x_E, x_D
inline constexpr int kVel = 3;        ///< v_N, v_E, v_D
inline constexpr int kQuat = 6;       ///< q0 (scalar), q1, q2, q3
inline constexpr int kAccBias = 10;   ///< b_a x, y, z
inline constexpr int kGyroBias = 13;  ///< b_ω x, y, z
inline constexpr int kTerrain = 16;   ///< h_t

using StateVector = Eigen::Matrix<double, kNumStates, 1>;
using Covariance = Eigen::Matrix<double, kNumStates, kNumStates>;

/// Typed views of a state vector (copies; the vector is the stored form).
inline Vector3d position(const StateVector& x) { return x.segment<3>(kPos); }
inline Vector3d velocity(const StateVector& x) { return x.segment<3>(kVel); }
inline Quat attitude(const StateVector& x) { return x.segment<4>(kQuat); }
inline Vector3d accel_bias(const StateVector& x) { return x.segment<3>(kAccBias); }
inline Vector3d gyro_bias(const StateVector& x) { return x.segment<3>(kGyroBias); }
inline double terrain(const StateVector& x) { return x[kTerrain]; }

/// out = a − b, read block by block (position, velocity, quaternion, the rest): the
/// blocks in which the state propagation has just written the state. Whole 2-wide
/// packets across those blocks (x₂ with x₃, x₄ with x₅) would each span two separate
/// stores, and such a load cannot be forwarded from the store buffer: it stalls.
inline void subtract_by_blocks(const StateVector& a, const StateVector& b, StateVector& out) {
  out.segment<3>(kPos) = a.segment<3>(kPos) - b.segment<3>(kPos);
  out.segment<3>(kVel) = a.segment<3>(kVel) - b.segment<3>(kVel);
  out.segment<4>(kQuat) = a.segment<4>(kQuat) - b.segment<4>(kQuat);
  out.segment<7>(kAccBias) = a.segment<7>(kAccBias) - b.segment<7>(kAccBias);
}

/// out[0..16] = a, block by block (see subtract_by_blocks()).
inline void copy_by_blocks(const StateVector& a, double* out) {
  Eigen::Map<StateVector> o(out);
  o.segment<3>(kPos) = a.segment<3>(kPos);
  o.segment<3>(kVel) = a.segment<3>(kVel);
  o.segment<4>(kQuat) = a.segment<4>(kQuat);
  o.segment<7>(kAccBias) = a.segment<7>(kAccBias);
}

/// A state of the past, as latency compensation needs it: the state vector and the
/// raw gyro sample (rad/s, body) of that instant — eq. 12 needs ω̄ = ω_IMU − b̂_ω at
/// the measurement's validity time.
/// Filled whole by StateHistory (so not zero-initialised: it sits in every update's path).
struct PastState {
  double t = 0.0;  ///< filter time, s
  StateVector x;
  Vector3d gyro;
  /// The span `gyro` is a mean over, s: the filter's rate window or one IMU step (its
  /// ready() sets it; 0 from the history alone).
  double rate_span_s = 0.0;
};

/// Ring buffer of the last `Capacity` propagated states (one per IMU sample).
///
/// Corrections: when an update corrects the current state by δx, the stored past
/// states move with it (so a later, more delayed measurement is compared with the
/// corrected trajectory and does not count the same information twice). Adding δx to
/// every entry would cost O(Capacity) per update; instead the buffer keeps C, the sum
/// of every correction so far, and each entry is stored as x − C at its push: the
/// corrected entry is (x − C_pushed) + C. That is exactly (up to rounding) what adding
/// δx to every entry would give, in O(1) per update. It is NOT exactly the
/// trajectory the current state went through: the filter renormalises its quaternion
/// (q ← q/|q|) after each correction, a stored entry gets the plain sum of the
/// corrections and is renormalised once, at lookup. Both are q + Σδq to first order;
/// they differ at second order in the quaternion corrections (O(|δq|²) per pair of
/// corrections), far below the filter's attitude uncertainty.
///
/// lookup(t) interpolates linearly between the two corrected entries bracketing t
/// (the quaternion is renormalised after interpolation); a t newer than the newest
/// entry returns the newest entry; a t older than the oldest entry fails (the caller
/// records the measurement as not applied). No heap, no exceptions.
template <std::size_t Capacity>
class StateHistory {
  static_assert(Capacity >= 2, "the history needs at least two entries to interpolate");

  struct Entry {
    double t = 0.0;
    StateVector x_less_c = StateVector::Zero();  ///< x − C at the push
    Vector3d gyro = Vector3d::Zero();
  };
  /// Entries a lookup scans back from the newest before it bisects: latencies are a
  /// few samples, so the scan usually ends in a few predictable steps.
  static constexpr std::size_t kLinearScan = 16;

 public:
  void clear() {
    size_ = 0;
    head_ = 0;
    correction_.setZero();
  }
  std::size_t size() const { return size_; }
  static constexpr std::size_t capacity() { return Capacity; }

  /// Append a state; times must not decrease (the filter guarantees it).
  void push(double t, const StateVector& x, const Vector3d& gyro) {
    Entry& e = entries_[head_];
    e.t = t;
    subtract_by_blocks(x, correction_, e.x_less_c);
    e.gyro = gyro;
    head_ = head_ + 1 == Capacity ? 0 : head_ + 1;
    if (size_ < Capacity) {
      ++size_;
    }
  }

  /// Record a correction δx applied to the current state: every stored state moves by δx.
  void apply_correction(const StateVector& dx) { correction_ += dx; }

  /// The i-th entry, 0 = oldest, with every correction since its push applied and its
  /// quaternion renormalised.
  PastState at(std::size_t i) const {
    PastState out;
    corrected(raw(i), out);
    return out;
  }
  PastState newest() const { return at(size_ - 1); }

  /// The state at time t; false when the history is empty or t is older than it.
  bool lookup(double t, PastState& out) const {
    if (size_ == 0 || t < raw(0).t) {
      return false;
    }
    if (t >= raw(size_ - 1).t) {
      corrected(raw(size_ - 1), out);  // written in place: no PastState temporary
      return true;
    }
    // The last entry with time <= t (times are non-decreasing; raw(0).t <= t <
    // raw(size_ − 1).t): scan back from the newest, then bisect what is left.
    std::size_t hi = size_ - 1;
    const std::size_t scan_end = size_ > kLinearScan ? size_ - kLinearScan : 0;
    while (hi > scan_end && raw(hi - 1).t > t) {
      --hi;
    }
    std::size_t lo = hi - 1;
    if (raw(lo).t > t) {
      lo = 0;
      while (hi - lo > 1) {
        const std::size_t mid = lo + (hi - lo) / 2;
        if (raw(mid).t <= t) {
          lo = mid;
        } else {
          hi = mid;
        }
      }
    }
    const Entry& a = raw(lo);
    const Entry& b = raw(hi);
    const double span = b.t - a.t;
    const double f = span > 0.0 ? (t - a.t) / span : 0.0;
    out.t = t;
    interpolate(a, b, f, out.x);
    out.gyro = a.gyro + f * (b.gyro - a.gyro);
    return true;
  }

  /// The mean of the stored gyro over [t0, t1] ∩ the history, the samples joined
  /// linearly (the rate the attitude integrates): the exact integral of that polyline
  /// over the interval, divided by its length. `fallback` when the clipped interval is
  /// empty (t0 >= t1, or it lies outside the history).
  Vector3d mean_gyro(double t0, double t1, const Vector3d& fallback) const {
    if (size_ < 2) {
      return fallback;
    }
    t0 = std::max(t0, raw(0).t);
    t1 = std::min(t1, raw(size_ - 1).t);
    if (!(t1 > t0)) {
      return fallback;
    }
    Vector3d sum = Vector3d::Zero();
    // Segments from the newest back: the window sits near the newest entry.
    for (std::size_t i = size_ - 1; i > 0; --i) {
      const Entry& a = raw(i - 1);
      const Entry& b = raw(i);
      if (b.t <= t0) {
        break;
      }
      const double s0 = std::max(a.t, t0);
      const double s1 = std::min(b.t, t1);
      const double span = b.t - a.t;
      if (s1 <= s0 || !(span > 0.0)) {
        continue;
      }
      const Vector3d g0 = a.gyro + ((s0 - a.t) / span) * (b.gyro - a.gyro);
      const Vector3d g1 = a.gyro + ((s1 - a.t) / span) * (b.gyro - a.gyro);
      sum += (0.5 * (s1 - s0)) * (g0 + g1);
    }
    return sum / (t1 - t0);
  }

 private:
  const Entry& raw(std::size_t i) const {
    std::size_t k = head_ + Capacity - size_ + i;
    return entries_[k >= Capacity ? k - Capacity : k];
  }
  /// The entry with every correction since its push applied, quaternion renormalised.
  void corrected(const Entry& e, PastState& out) const {
    out.t = e.t;
    interpolate(e, e, 0.0, out.x);
    out.gyro = e.gyro;
  }
  /// out = (a + C) + f ((b + C) − (a + C)) (C cancels in the difference; f = 0 with
  /// a = b gives the corrected entry), its quaternion renormalised. Block by block, the
  /// quaternion normalised in registers: a whole-vector expression spills the sum to the
  /// stack in 2-wide packets and reads the quaternion back as one 4-wide packet spanning
  /// two of those stores, a load that cannot be forwarded (with AVX it stalled the lookup).
  void interpolate(const Entry& a, const Entry& b, double f, StateVector& out) const {
    out.template segment<3>(kPos) = interpolate_block<kPos, 3>(a, b, f);
    out.template segment<3>(kVel) = interpolate_block<kVel, 3>(a, b, f);
    Quat q = interpolate_block<kQuat, 4>(a, b, f);
    const double n2 = q.squaredNorm();
    if (n2 > 0.0) {
      q /= std::sqrt(n2);  // as Eigen's normalize()
    }
    out.template segment<4>(kQuat) = q;
    out.template segment<7>(kAccBias) = interpolate_block<kAccBias, 7>(a, b, f);
  }
  template <int Start, int Len>
  Eigen::Matrix<double, Len, 1> interpolate_block(const Entry& a, const Entry& b, double f) const {
    const auto xa = a.x_less_c.template segment<Len>(Start);
    const auto xb = b.x_less_c.template segment<Len>(Start);
    return (xa + correction_.template segment<Len>(Start)) + f * (xb - xa);
  }

  std::array<Entry, Capacity> entries_{};
  std::size_t head_ = 0;
  std::size_t size_ = 0;
  StateVector correction_ = StateVector::Zero();  ///< C: sum of every correction so far
};

}  // namespace nav_tune::ekf
