// Measurement columns as the batch replay reads them (the caller's arrays, in place):
// one series type per kind of measurement, named by each aid source as its `Series`.
// Times are arrival times in float64 seconds from the log start.
#pragma once

#include <Eigen/Core>
#include <array>
#include <cmath>
#include <cstddef>

#include "nav_tune/ekf/quaternion.hpp"

namespace nav_tune::ekf {

/// A 3-vector measurement (GPS position NED m, GPS velocity NED m/s, magnetometer
/// field in sensor axes) with the receiver-reported 1σ per axis (NaN: none; may be
/// null pointers for the magnetometer).
struct Vector3Series {
  const double* t = nullptr;
  std::array<const double*, 3> value{};
  std::array<const double*, 3> sigma{};
  std::size_t n = 0;

  Vector3d value_at(std::size_t j) const { return column3(value, j); }
  Vector3d sigma_at(std::size_t j) const { return column3(sigma, j); }

 private:
  static Vector3d column3(const std::array<const double*, 3>& cols, std::size_t j) {
    if (cols[0] == nullptr) {
      return Vector3d::Constant(NAN);
    }
    return Vector3d(cols[0][j], cols[1][j], cols[2][j]);
  }
};

/// One scalar per measurement (the barometer's static pressure, Pa).
struct ScalarSeries {
  const double* t = nullptr;
  const double* value = nullptr;
  std::size_t n = 0;
};

/// Range readings (m) and their valid-echo flags.
struct RangeSeries {
  const double* t = nullptr;
  const double* range = nullptr;
  const bool* valid = nullptr;
  std::size_t n = 0;
};

}  // namespace nav_tune::ekf
