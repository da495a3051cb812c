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
  double gate_chi2 = kChi2Dof1;   ///< NIS threshold
  /// The heading-only gain of §3.2.2 (M = 1): its quaternion rows restricted to a
  /// rotation about Down, so roll and pitch never change by this update.
  bool heading_only = false;
};

}  // namespace nav_tune::ekf
