"""Type stub of the nanobind module ``nav_tune._native`` (cpp/src/native.cpp)."""

from typing import Any

import numpy as np
import numpy.typing as npt

ScanTuple = tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], int, int, int, bool]

def cpu_has_x86_64_v3() -> bool: ...
def novatel_crc32(data: bytes) -> int: ...
def x25_crc(data: bytes, seed: int = 0xFFFF) -> int: ...
def crc24q(data: bytes) -> int: ...
def scan_novatel(buffer: bytes, final: bool = False) -> ScanTuple: ...
def scan_novatel_oem3(buffer: bytes, final: bool = False, max_record: int = 8192) -> ScanTuple: ...

class MavlinkCrcTable:
    def __init__(self) -> None: ...
    def set(self, msgid: int, crc_extra: int) -> None: ...
    def __len__(self) -> int: ...

def scan_mavlink(buffer: bytes, table: MavlinkCrcTable, final: bool = False) -> ScanTuple: ...

F64Array = npt.NDArray[np.float64]

class EkfProcessNoise:
    accel_var_m2ps3: F64Array
    quat_var_ps: float
    accel_bias_var_m2ps5: float
    gyro_bias_var_rad2ps3: float
    terrain_var_m2ps: float
    terrain_var_per_speed2_s: float
    def __init__(self) -> None: ...

class EkfGpsConfig:
    enabled: bool
    antenna_position_m: F64Array
    position_latency_s: float
    velocity_latency_s: float
    position_var_m2: F64Array
    velocity_var_m2ps2: F64Array
    use_receiver_sigma: bool
    receiver_sigma_scale: float
    lever_arm_jacobian: bool
    position_gate_chi2: float
    velocity_gate_chi2: float
    def __init__(self) -> None: ...

class EkfMagConfig:
    enabled: bool
    declination_rad: float
    rotation: F64Array
    latency_s: float
    heading_var_rad2: float
    min_horizontal_fraction: float
    gate_chi2: float
    def __init__(self) -> None: ...

class EkfRangeConfig:
    enabled: bool
    position_m: F64Array
    latency_s: float
    min_range_m: float
    max_range_m: float
    sigma0_m: float
    sigma_fraction: float
    mount_jacobian: bool
    gate_chi2: float
    def __init__(self) -> None: ...

class EkfBaroConfig:
    enabled: bool
    latency_s: float
    height_var_m2: float
    offset_state: bool
    offset_drift_var_m2ps: float
    qnh_pa: float
    gate_chi2: float
    def __init__(self) -> None: ...

class EkfInitConfig:
    position_sigma_m: float
    velocity_sigma_mps: float
    quat_sigma: float
    accel_bias_sigma_mps2: float
    gyro_bias_sigma_radps: float
    terrain_sigma_m: float
    def __init__(self) -> None: ...

class EkfConfig:
    gravity_mps2: float
    imu_position_m: F64Array
    covariance_interval_s: float
    max_imu_dt_s: float
    imu_samples_instantaneous: bool
    process: EkfProcessNoise
    gps: EkfGpsConfig
    mag: EkfMagConfig
    sonar: EkfRangeConfig
    radar: EkfRangeConfig
    baro: EkfBaroConfig
    init: EkfInitConfig
    def __init__(self) -> None: ...

class Ekf:
    def __init__(self, config: EkfConfig) -> None: ...
    def initialise(
        self,
        t: float,
        x: F64Array,
        p: F64Array,
        accel: F64Array | None = None,
        gyro: F64Array | None = None,
    ) -> None: ...
    def propagate(self, t: float, accel: F64Array, gyro: F64Array) -> int: ...
    def update_gps_position(
        self, t: float, position_ned: F64Array, sigma: F64Array = ...
    ) -> dict[str, Any]: ...
    def update_gps_velocity(
        self, t: float, velocity_ned: F64Array, sigma: F64Array = ...
    ) -> dict[str, Any]: ...
    def update_mag(self, t: float, field: F64Array) -> dict[str, Any]: ...
    def update_sonar(self, t: float, range_m: float, valid: bool = True) -> dict[str, Any]: ...
    def update_radar(self, t: float, range_m: float, valid: bool = True) -> dict[str, Any]: ...
    def update_baro(self, t: float, pressure_pa: float) -> dict[str, Any]: ...
    @property
    def baro_offset(self) -> dict[str, Any]: ...
    @property
    def initialised(self) -> bool: ...
    @property
    def time(self) -> float: ...
    @property
    def state(self) -> F64Array: ...
    @property
    def covariance(self) -> F64Array: ...

class Replayer:
    def __init__(
        self,
        config: EkfConfig,
        columns: dict[str, npt.NDArray[Any]],
        static_mode: bool,
        static_duration_s: float,
        init_t: float,
        init_x: F64Array,
        init_p: F64Array,
        output_interval_s: float,
        validity_order: bool = False,
    ) -> None: ...
    def run(self, max_imu_samples: int) -> bool: ...
    @property
    def imu_consumed(self) -> int: ...
    @property
    def imu_propagated(self) -> int: ...
    @property
    def imu_skipped(self) -> int: ...
    @property
    def init_time(self) -> float: ...
    @property
    def baro_offset(self) -> dict[str, Any]: ...
    @property
    def final_covariance(self) -> F64Array: ...
    def take_estimate(self) -> dict[str, npt.NDArray[Any]]: ...
    def take_records(self, sensor: int) -> dict[str, Any]: ...
