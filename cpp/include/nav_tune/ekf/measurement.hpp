// What an aid source hands the shared fusion step (fusion.hpp): its Prediction h(X) with
// the Jacobian H = ∂h/∂X (thesis eq. 8) and the states H may touch, and the Observation
// built from it (innovation, R, gate, gain kind). The contract between the aid-source
// headers under aid/ and the filter: H is zero outside Prediction::columns, and the
// update reads P only in those columns.
#pragma once

#include <Eigen/Core>
#include <cstdint>

#include "nav_tune/ekf/state.hpp"

namespace nav_tune::ekf {

/// Chi-square thresholds at p = 0.9973 (the 3σ probability) for 1, 2, 3 degrees of
/// freedom: 9.0, −2 ln(0.0027) = 11.829, and the 3-dof quantile 14.156.
inline constexpr double kChi2Dof1 = 9.0;
inline constexpr double kChi2Dof2 = 11.829;
inline constexpr double kChi2Dof3 = 14.156;

inline constexpr std::uint32_t kAllStateColumns = (std::uint32_t{1} << kNumStates) - 1;

/// A measurement prediction h(X) and its Jacobian H = ∂h/∂X (eq. 8).
template <int M>
struct Prediction {
  Eigen::Matrix<double, M, 1> h = Eigen::Matrix<double, M, 1>::Zero();
  Eigen::Matrix<double, M, kNumStates> H = Eigen::Matrix<double, M, kNumStates>::Zero();
  /// The columns of H that may be non-zero, bit j for state j (H is zero elsewhere):
  /// the update reads only those. Every column unless the function narrows it.
  std::uint32_t columns = kAllStateColumns;
};

/// Bit mask of `count` state columns from `first` (for Prediction::columns).
constexpr std::uint32_t state_columns(int first, int count) {
  return ((std::uint32_t{1} << count) - 1) << first;
}

/// One measurement, ready to fuse with its Prediction (whose H and columns the fusion
/// reads): formed by an aid source at the validity time.
template <int M>
struct Observation {
  Eigen::Matrix<double, M, 1> y;  ///< innovation z − h(X̂), the sensor's units
  Eigen::Matrix<double, M, M> r;  ///< measurement covariance R
  /// NIS threshold: of the whole innovation, or with split_vertical of its horizontal
  /// rows 0–1 (their 2×2 block of S).
  double gate_chi2 = kChi2Dof1;
  /// M = 3 NED vectors only: gate the horizontal rows 0–1 (gate_chi2) and the vertical
  /// row 2 (vertical_gate_chi2) on their own NIS, and fuse the rows whose gate passes —
  /// a bad height does not throw away a good horizontal fix (PX4 EKF2 gates GNSS
  /// horizontal position and height apart too). false: one gate on the whole innovation.
  bool split_vertical = false;
  double vertical_gate_chi2 = kChi2Dof1;  ///< NIS threshold of row 2 (split_vertical)
  /// split_vertical: when one group's gate rejects, fuse the other's rows (true) or
  /// reject the whole measurement (false: status kRejectedGate).
  bool partial_fusion = true;
  /// Reset after persistent rejection (Filter::update()): when a gate group has not
  /// been fused for longer than this, s, a measurement it rejects resets the states
  /// reset_state + row of its rows to the measurement instead (0: never reset).
  double reset_timeout_s = 0.0;
  int reset_state = -1;  ///< first state of the block the rows observe 1:1 (kPos, kVel)
  /// The heading-only gain of §3.2.2 (M = 1): its quaternion rows restricted to a
  /// rotation about Down, so roll and pitch never change by this update.
  bool heading_only = false;
};

}  // namespace nav_tune::ekf
