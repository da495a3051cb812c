// The running sums of a static period that initialise the filter (thesis §3.2.4): the
// IMU's mean specific force and rate, and the measurements of the aid sources that join
// the alignment (each aid source's align() adds its own; align_static() in filter.hpp
// turns the sums into a state). Units: m/s², rad/s, field in sensor axes (any unit),
// GPS antenna position NED m, sonar range m.
#pragma once

#include <Eigen/Core>

#include "nav_tune/ekf/quaternion.hpp"

namespace nav_tune::ekf {

/// Running sums of a static period for initialisation (§3.2.4). Allocation-free.
struct StaticAlignment {
  Vector3d accel_sum = Vector3d::Zero();
  Vector3d accel_sq_sum = Vector3d::Zero();  ///< per axis, for the levelling's noise
  Vector3d gyro_sum = Vector3d::Zero();
  Vector3d mag_sum = Vector3d::Zero();  ///< sensor axes
  Vector3d gps_sum = Vector3d::Zero();  ///< antenna position, NED
  double range_sum = 0.0;               ///< sonar range
  int imu_count = 0, mag_count = 0, gps_count = 0, range_count = 0;

  void add_imu(const Vector3d& accel, const Vector3d& gyro) {
    accel_sum += accel;
    accel_sq_sum += accel.cwiseProduct(accel);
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

}  // namespace nav_tune::ekf
