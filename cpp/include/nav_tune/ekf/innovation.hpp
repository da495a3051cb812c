// The one innovation record every update fills, accepted or not (DESIGN.md: the raw
// material of tuning and of every consistency check).
#pragma once

#include <Eigen/Core>
#include <cstdint>

namespace nav_tune::ekf {

/// Which aid source an innovation record belongs to; the enumerators are defined with
/// the list of aid sources (aid_sources.hpp), one per source, in its order.
enum class SensorId : std::uint8_t;

/// Why an update was or was not applied.
enum class UpdateStatus : std::uint8_t {
  kAccepted = 0,            ///< within the gate, applied to the current state
  kRejectedGate = 1,        ///< NIS above the chi-square threshold; nothing applied
  kOutOfRange = 2,          ///< range sensor: invalid echo or outside [min, max]; nothing applied
  kNoHistory = 3,           ///< validity time older than the state history; nothing applied
  kNotInitialised = 4,      ///< filter not initialised; nothing applied
  kDegenerate = 5,          ///< S not positive definite or measurement unusable (e.g. no
                            ///< horizontal magnetic field); nothing applied
  kDisabled = 6,            ///< sensor disabled in the configuration; nothing applied
  kStartedOffset = 7,       ///< the first measurement of a source with an offset (the
                            ///< barometer): it set the offset; nothing applied
  kRejectedVertical = 8,    ///< split gate (Observation::split_vertical): the vertical
                            ///< row rejected, the horizontal rows applied
  kRejectedHorizontal = 9,  ///< split gate: the horizontal rows rejected, the vertical applied
  kReset = 10,  ///< rejected after its gate group had not been fused for reset_timeout_s:
                ///< the rejected rows' states reset to the measurement (P to R); rows
                ///< whose gate passed applied as usual
};

/// One update, accepted or not. Unused rows/columns (beyond `dim`) are zero.
///
/// innovation = z − h(X̂ at the validity time), S = H P Hᵀ + R (with the current P,
/// the one the correction used), R the measurement covariance used, gate_ratio =
/// NIS / threshold with NIS = innovationᵀ S⁻¹ innovation (NaN when S could not be
/// inverted, 0 when no innovation was formed, e.g. out of range).
struct InnovationRecord {
  double time = 0.0;        ///< arrival time of the measurement, filter seconds
  double valid_time = 0.0;  ///< time − latency: the state the innovation was formed at, s
  SensorId sensor{};        ///< 0: the first aid source
  int dim = 0;              ///< 1..3
  Eigen::Vector3d innovation = Eigen::Vector3d::Zero();
  Eigen::Matrix3d S = Eigen::Matrix3d::Zero();
  Eigen::Matrix3d R = Eigen::Matrix3d::Zero();
  double nis = 0.0;
  double gate_ratio = 0.0;
  bool accepted = false;
  UpdateStatus status = UpdateStatus::kNotInitialised;
};

}  // namespace nav_tune::ekf
