"""Vehicle facts: the names every reader and writer uses in :attr:`Log.vehicle`.

Vehicle facts are what the recorder or the autopilot knows about the vehicle:
sensor positions, latencies, the onboard filter's noise settings. They seed
the filter configuration (the configuration file overrides them) and are the
starting values of tuning. Values are JSON-compatible, in SI units, positions
in body FRD about the centre of gravity (the IMU reference point for
autopilots that do not distinguish). Keys not listed here may appear (e.g.
``sensor_models``); nothing may use a listed key with another meaning.
"""

from __future__ import annotations

from typing import Final

ORIGIN: Final = "origin"  # {"lat_deg", "lon_deg", "height_m"}: NED origin to use for the log
AUTOPILOT: Final = "autopilot"  # {"type": "ArduPilot"|"PX4"|…, "firmware": str, "filter": str}
GPS_ANTENNA_POSITION_M: Final = "gps_antenna_position_m"  # [x, y, z] of GPS 1 (then gps.1_…)
GPS_DELAY_S: Final = (
    "gps_delay_s"  # receiver latency the onboard filter assumes (position and velocity)
)
GPS_POSITION_DELAY_S: Final = "gps_position_delay_s"  # when position and velocity latencies differ
GPS_VELOCITY_DELAY_S: Final = "gps_velocity_delay_s"
IMU_POSITION_M: Final = "imu_position_m"  # [x, y, z] of IMU 0; instance n: "imu.<n>_position_m"
SONAR_POSITION_M: Final = "sonar_position_m"
RADAR_POSITION_M: Final = "radar_position_m"
MAG_ROTATION: Final = "mag_rotation"  # sensor→body rotation of the magnetometer, 3 rows of 3
# The site's magnetic declination (rad, east positive) as the recorder knows it (the
# simulator writes the one it used); without it the replay takes the World Magnetic Model.
MAG_DECLINATION_RAD: Final = "mag_declination_rad"
# Compass calibration, sensor axes: reading = soft_iron · field + hard_iron (T; 3 rows of 3).
MAG_HARD_IRON_T: Final = "mag_hard_iron_t"
MAG_SOFT_IRON: Final = "mag_soft_iron"
# The sensor the onboard filter took its height from: "baro", "gps_position", "range",
# "beacon", "external_nav" (ArduPilot EK3_SRC1_POSZ / EK2_ALT_SOURCE, PX4 EKF2_HGT_REF /
# EKF2_HGT_MODE); absent when the log does not say.
HEIGHT_SOURCE: Final = "height_source"
SENSOR_MODELS: Final = "sensor_models"  # {stream kind: "make and model"}
FILTER_NOISE: Final = "filter_noise"  # the onboard filter's noise settings, keys below

# Keys of FILTER_NOISE: one-sigma values in SI units. Readers map autopilot
# parameters onto these (e.g. EK3_ACC_P_NSE → accel_noise_mps2,
# EKF2_GPS_V_NOISE → gps_velocity_noise_mps) and keep the original names in the
# log's "parameters" record.
NOISE_KEYS: Final = (
    "accel_noise_mps2",  # accelerometer white noise
    "gyro_noise_radps",  # gyro white noise
    "accel_bias_noise_mps3",  # accelerometer bias random walk
    "gyro_bias_noise_radps2",  # gyro bias random walk
    "gps_position_noise_m",  # horizontal GPS position measurement noise
    "gps_vertical_position_noise_m",
    "gps_velocity_noise_mps",  # horizontal GPS velocity measurement noise
    "gps_vertical_velocity_noise_mps",
    "baro_noise_m",  # barometric height noise
    "mag_noise_t",  # magnetometer measurement noise (tesla)
    "heading_noise_rad",  # heading (yaw) measurement noise
    "range_noise_m",  # range finder noise
    "baro_delay_s",
    "mag_delay_s",
    "range_delay_s",
)

PARAMETERS_RECORD: Final = "parameters"  # Log.metadata record: every autopilot parameter, by name


def instance_key(key: str, stream: str) -> str:
    """Per-instance key: ``instance_key("imu_position_m", "imu.2")`` → ``"imu.2_position_m"``."""
    kind, _, rest = key.partition("_")
    return key if stream == kind else f"{stream}_{rest}"
