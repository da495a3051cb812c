"""The replay filter configuration: a typed model of the C++ EKF's ``ekf::Config``, read from TOML.

:class:`FilterConfig` mirrors ``cpp/include/nav_tune/ekf/config.hpp`` field for field (same
names, SI units, defaults = the thesis' Table 2 as read in that header) and adds what only the
replay needs: ``init.mode``, ``init.static_duration_s``, ``gps.min_fix_type`` and the
``[replay]`` section. Frames as :mod:`nav_tune.log`: positions in body FRD about the centre of
gravity, m; rotations sensor→body.

The TOML file has the sections ``[filter]`` (the top-level fields of ``ekf::Config``),
``[process]``, ``[gps]``, ``[mag]``, ``[sonar]``, ``[radar]``, ``[init]`` and ``[replay]``; every
key carries its unit in its name. A few values may instead be given the way people think of
them (:data:`ALIASES`: ``mag.declination_deg``, ``mag.heading_sigma_deg``,
``gps.position_sigma_m``, ``gps.velocity_sigma_mps``), never both spellings in one file; the
keys renamed to carry their unit (``process.accel_bias_var`` → ``accel_bias_var_m2ps5``,
``process.gyro_bias_var`` → ``gyro_bias_var_rad2ps3``) still read, with a warning. The
schema engine (fields, parsing, suggestions, TOML output) is :mod:`nav_tune.schema`.

:func:`resolve_config` takes each value from, in this order, the file, the log's vehicle facts
(:mod:`nav_tune.vehicle`), the log's data (the IMU stream: its highest-rate usable one), and the
default; the magnetic declination falls back to the World Magnetic Model (``pygeomag``) at the
log origin and date before the default 0. Every source is
recorded under the value's dotted key (``"gps.position_var_m2"``, ``"filter.gravity_mps2"``).
:func:`config_to_toml` writes a resolved configuration back as a commented file that reads back
to the identical :class:`FilterConfig`.

Vehicle noise facts are the onboard filter's 1σ values (``filter_noise``). Autopilot EKFs add
the IMU noise σ once per prediction step of length ``dt_pred`` as a variance (σ·dt_pred)² on a
velocity (or angle, or bias) state, a variance rate of σ²·dt_pred per second, which is what the
continuous-time Q of config.hpp holds: ``accel_var_m2ps3 = σ_a²·dt``,
``accel_bias_var_m2ps5 = σ_ba²·dt``, ``gyro_bias_var_rad2ps3 = σ_bg²·dt``, and, since config.hpp puts
σ²_ω on each quaternion element where a body-rate noise density d gives σ²_ω = d²/4,
``quat_var_ps = σ_g²·dt/4``. ``dt_pred`` is the filter's target step (:data:`PREDICTION_DT_S`):
0.012 s for ArduPilot EKF3, 0.01 s for ArduPilot EKF2 and PX4 EKF2. For another autopilot the
IMU noise facts are not used. Measurement σ map to variances σ² (a vertical component the
vehicle does not give keeps its default).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import logging
import math
import re
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from nav_tune import _native, aiding, schema
from nav_tune import vehicle as vf
from nav_tune.errors import ConfigError, FormatError
from nav_tune.estimation import FUSION_ORDERS
from nav_tune.log import Origin
from nav_tune.replay import kernel
from nav_tune.schema import NONNEG, POSITIVE, Alias, Bounds, Field, InvalidValueError, read_toml

logger = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

# Chi-square thresholds at p = 0.9973 (measurement.hpp kChi2Dof1, kChi2Dof3).
CHI2_DOF1: Final = 9.0
CHI2_DOF3: Final = 14.156
# σ²_ψ = 1 deg², the literal of aid/mag_heading.hpp (the float64 nearest to it, one ulp above the
# product (π/180)**2 computed in float64).
HEADING_VAR_1DEG_RAD2: Final = 3.0461741978670859934e-4

INIT_MODES: Final = ("auto", "static", "onboard", "truth")
# Target prediction step of the onboard filter, s, by (autopilot type, filter); None: any
# filter of that autopilot. ArduPilot AP_NavEKF3 EKF_TARGET_DT = 0.012, AP_NavEKF2 0.01; PX4
# EKF2 predicts at its 100 Hz filter update rate.
PREDICTION_DT_S: Final[dict[tuple[str, str | None], float]] = {
    ("ArduPilot", "EKF2"): 0.01,
    ("ArduPilot", None): 0.012,
    ("PX4", None): 0.01,
}
ROTATION_TOLERANCE: Final = 1e-6  # max |RᵀR − I| element accepted as orthonormal
# The file's sections: the filter-wide ones, one per aid source (nav_tune.aiding: [gps]
# serves both GPS rows), then the start and the replay's own.
SECTIONS: Final = ("filter", "process", *aiding.sections(), "init", "replay")
# Sections of the same file that other stages read (nav_tune.smoother.config: [smoother]).
OTHER_SECTIONS: Final = ("smoother",)
Source = str  # "file" | "vehicle" | "log" (the log's data chose it) | "default" | "wmm"


def _leaf(
    default: Any,
    kind: str,
    unit: str,
    doc: str,
    bounds: Bounds = schema.ANY,
    *,
    choices: tuple[str, ...] = (),
    native: bool = True,
    check: Any = None,
) -> Any:
    """A schema field of the filter configuration; ``native``: a field of ``ekf::Config``."""
    return schema.leaf(
        default, kind, unit, doc, bounds, choices=choices, native=native, check=check
    )


def _rotation(value: Mat3) -> None:
    r = np.array(value, dtype=np.float64)
    error = float(np.max(np.abs(r.T @ r - np.eye(3))))
    if error > ROTATION_TOLERANCE:
        raise InvalidValueError(f"not orthonormal (max |RᵀR − I| = {error:.3g})")
    if np.linalg.det(r) < 0:
        raise InvalidValueError("a reflection (determinant −1), not a rotation")


def _invertible(value: Mat3) -> None:
    if not abs(np.linalg.det(np.array(value))) > 1e-6:
        raise InvalidValueError("the matrix must be invertible")


_ZERO3: Final[Vec3] = (0.0, 0.0, 0.0)
_IDENTITY: Final[Mat3] = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


@dataclass(frozen=True)
class ProcessNoise:
    """Continuous-time process noise (thesis eq. 6), variance per second (``ekf::ProcessNoise``)."""

    accel_var_m2ps3: Vec3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        (0.01, 0.01, 0.01), "vec3", "(m/s)²/s", "Q44..Q66 on the NED velocity states", NONNEG
    )
    quat_var_ps: float = _leaf(
        0.0001,
        "float",
        "1/s",
        "Q7..Q10 on each of q0..q3; a body-rate noise density d (rad/√s) is d²/4",
        NONNEG,
    )
    accel_bias_var_m2ps5: float = _leaf(
        0.0001, "float", "(m/s²)²/s", "Q11..Q13, accelerometer bias random walk", NONNEG
    )
    gyro_bias_var_rad2ps3: float = _leaf(
        0.000001, "float", "(rad/s)²/s", "Q14..Q16, gyro bias random walk", NONNEG
    )
    terrain_var_m2ps: float = _leaf(1e-4, "float", "m²/s", "Q17 at rest", NONNEG)
    terrain_var_per_speed2_s: float = _leaf(
        1e-3, "float", "s", "Q17 growth: Q17 = terrain_var_m2ps + this · |v_NE|²", NONNEG
    )


@dataclass(frozen=True)
class GpsConfig:
    """GPS position and velocity updates (thesis eq. 11-16, ``ekf::GpsConfig``)."""

    enabled: bool = _leaf(True, "bool", "", "apply GPS updates")
    antenna_position_m: Vec3 = _leaf(_ZERO3, "vec3", "m", "antenna r_GPS, body FRD about the CG")  # noqa: RUF009 - a tuple, immutable
    position_latency_s: float = _leaf(
        0.0, "float", "s", "position validity time = arrival − latency", NONNEG
    )
    velocity_latency_s: float = _leaf(0.0, "float", "s", "velocity latency", NONNEG)
    position_var_m2: Vec3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        (0.0025, 0.0025, 0.0049), "vec3", "m²", "R_GPSpos diagonal N, E, D", NONNEG
    )
    velocity_var_m2ps2: Vec3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        (0.0025, 0.0025, 0.0049), "vec3", "(m/s)²", "R_GPSvel diagonal N, E, D", NONNEG
    )
    use_receiver_sigma: bool = _leaf(
        False, "bool", "", "R = diag(receiver σ · scale)² when the receiver reports σ"
    )
    receiver_sigma_scale: float = _leaf(1.0, "float", "1", "scale of the receiver σ", POSITIVE)
    lever_arm_jacobian: bool = _leaf(
        False, "bool", "", "exact lever-arm Jacobian (false: eq. 13-14 correction, C = [I 0])"
    )
    lever_arm_gyro_var_rad2ps: float = _leaf(
        0.0, "float", "rad²/s",
        "gyro white-noise density N² the velocity's R holds through the lever-arm term "
        "(0 = not modelled; tune sets it from the Allan deviation)",
        NONNEG,
    )  # fmt: skip
    # Both at the one 3-dof gate's threshold they replaced (gps.hpp says why).
    horizontal_position_gate_chi2: float = _leaf(
        CHI2_DOF3, "float", "1", "NIS gate of the horizontal position (N, E), fused apart",
        POSITIVE,
    )  # fmt: skip
    vertical_position_gate_chi2: float = _leaf(
        CHI2_DOF3, "float", "1", "NIS gate of the height (D), fused apart", POSITIVE
    )
    partial_position_fusion: bool = _leaf(
        True, "bool", "",
        "fuse the horizontal position or the height alone when only its gate passes "
        "(false: a fix is fused whole or not at all)",
    )  # fmt: skip
    velocity_gate_chi2: float = _leaf(CHI2_DOF3, "float", "1", "NIS gate, 3 dof", POSITIVE)
    reset_timeout_s: float = _leaf(
        7.0,
        "float",
        "s",
        "reset the horizontal position, the height or the velocity to the next fix its gate "
        "rejects after this long without a fusion (0: never)",
        NONNEG,
    )
    min_fix_type: int = _leaf(
        3,
        "int",
        "1",
        "replay only: fixes below this are not used (MAVLink GPS_FIX_TYPE: 3 = 3D, 6 = RTK fixed)",
        Bounds(0.0, 6.0),
        native=False,
    )


@dataclass(frozen=True)
class MagConfig:
    """Magnetometer heading update (thesis §3.2.2, ``ekf::MagConfig``)."""

    enabled: bool = _leaf(True, "bool", "", "apply magnetometer heading updates")
    declination_rad: float = _leaf(
        0.0, "float", "rad", "magnetic declination, east positive", Bounds(-math.pi, math.pi)
    )
    rotation: Mat3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        _IDENTITY,
        "mat3",
        "1",
        "sensor → body rotation (field_body = rotation · field_sensor)",
        check=_rotation,
    )
    latency_s: float = _leaf(0.0, "float", "s", "magnetometer latency", NONNEG)
    heading_var_rad2: float = _leaf(
        HEADING_VAR_1DEG_RAD2, "float", "rad²", "σ²_ψ heading noise (Table 2: 1 deg²)", NONNEG
    )
    min_horizontal_fraction: float = _leaf(
        0.05,
        "float",
        "1",
        "no update below this horizontal fraction of |B|",
        Bounds(0.0, 1.0, hi_open=True),
    )
    gate_chi2: float = _leaf(CHI2_DOF1, "float", "1", "NIS gate, 1 dof", POSITIVE)
    heading_only: bool = _leaf(
        True,
        "bool",
        "",
        "the update corrects the heading only, never roll and pitch (aid/mag_heading.hpp); "
        "false: the optimal gain",
    )
    # Compass calibration, applied to the readings before the filter sees them (as an
    # autopilot's sensor layer does): field = soft_iron⁻¹ (reading − hard_iron).
    hard_iron_t: Vec3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        _ZERO3, "vec3", "T", "hard-iron offset in the reading, sensor axes", native=False
    )
    soft_iron: Mat3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        _IDENTITY,
        "mat3",
        "1",
        "soft-iron distortion S of the reading (reading = S·field + hard_iron)",
        native=False,
        check=_invertible,
    )
    # Motor interference, removed from the readings before the calibration above (as PX4's
    # sensor layer does, CAL_MAG_COMP_TYP): reading = S·field + hard_iron + motor_t_per_a·I
    # + motor_full_throttle_t·throttle, with I and the throttle from the [replay] power_stream
    # at each reading's arrival (current and throttle change slowly against the latencies).
    motor_t_per_a: Vec3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        _ZERO3,
        "vec3",
        "T/A",
        "motor interference in the reading per ampere of battery current, sensor axes",
        native=False,
    )
    motor_full_throttle_t: Vec3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        _ZERO3,
        "vec3",
        "T",
        "motor interference in the reading at full throttle (scaled by throttle 0…1), sensor axes",
        native=False,
    )


@dataclass(frozen=True)
class RangeConfig:
    """One range altimeter, sonar or radar (thesis eq. 19-21, ``ekf::RangeConfig``)."""

    enabled: bool = _leaf(True, "bool", "", "apply range updates")
    position_m: Vec3 = _leaf(_ZERO3, "vec3", "m", "sensor position, body FRD about the CG")  # noqa: RUF009 - a tuple, immutable
    latency_s: float = _leaf(0.0, "float", "s", "range latency", NONNEG)
    min_range_m: float = _leaf(0.2, "float", "m", "readings below are not applied", NONNEG)
    max_range_m: float = _leaf(10.0, "float", "m", "readings above are not applied", POSITIVE)
    sigma0_m: float = _leaf(0.05, "float", "m", "R = (sigma0 + sigma_fraction · range)²", NONNEG)
    sigma_fraction: float = _leaf(0.01, "float", "m/m", "σ growth per metre of range", NONNEG)
    mount_jacobian: bool = _leaf(
        False, "bool", "", "exact mount-offset Jacobian (false: eq. 20 correction)"
    )
    gate_chi2: float = _leaf(CHI2_DOF1, "float", "1", "NIS gate, 1 dof", POSITIVE)


@dataclass(frozen=True)
class BaroConfig:
    """The barometric height update and its offset (``ekf::BaroConfig``, aid/baro.hpp)."""

    enabled: bool = _leaf(True, "bool", "", "apply barometric height updates")
    latency_s: float = _leaf(0.0, "float", "s", "baro latency", NONNEG)
    height_var_m2: float = _leaf(
        4.0, "float", "m²", "R of the ISA pressure height (prop wash, ground effect)", NONNEG
    )
    offset_state: bool = _leaf(
        False,
        "bool",
        "",
        "estimate the offset pressure height − height as a random walk (default: true "
        "when the log's onboard filter took its height from the barometer); false: "
        "constant from the first measurement",
    )
    offset_drift_var_m2ps: float = _leaf(
        0.01, "float", "m²/s", "random-walk density of the offset", NONNEG
    )
    qnh_pa: float = _leaf(101325.0, "float", "Pa", "sea-level pressure of the ISA height", POSITIVE)
    gate_chi2: float = _leaf(CHI2_DOF1, "float", "1", "NIS gate, 1 dof", POSITIVE)


def radar_defaults() -> RangeConfig:
    """The radar altimeter's defaults (config.hpp ``radar_defaults()``): longer range, coarser."""
    return RangeConfig(min_range_m=0.5, max_range_m=100.0, sigma0_m=0.2, sigma_fraction=0.01)


@dataclass(frozen=True)
class InitConfig:
    """How the filter starts: the replay's choice of start and the initial 1σ (``ekf::InitConfig``).

    ``mode``: ``static`` aligns on the first ``static_duration_s`` of IMU, magnetometer and
    GPS data (thesis §3.2.4); ``onboard`` starts from the autopilot's own estimate; ``truth``
    from the simulator's truth; ``auto`` lets the replay choose from what the log holds.
    """

    mode: str = _leaf(
        "auto",
        "choice",
        "",
        "replay only: auto | static | onboard | truth",
        choices=INIT_MODES,
        native=False,
    )
    static_duration_s: float = _leaf(
        5.0, "float", "s", "replay only: static alignment period", POSITIVE, native=False
    )
    position_sigma_m: float = _leaf(1.0, "float", "m", "initial position 1σ", NONNEG)
    velocity_sigma_mps: float = _leaf(0.1, "float", "m/s", "initial velocity 1σ", NONNEG)
    quat_sigma: float = _leaf(
        0.02,
        "float",
        "1",
        "initial 1σ per quaternion element (≈ 2.3° of attitude); from a static alignment "
        "the heading's alone: roll and pitch then take the levelling's 1σ, the accel bias's "
        "over g, correlated with it",
        NONNEG,
    )
    accel_bias_sigma_mps2: float = _leaf(0.1, "float", "m/s²", "initial accel bias 1σ", NONNEG)
    gyro_bias_sigma_radps: float = _leaf(0.002, "float", "rad/s", "initial gyro bias 1σ", NONNEG)
    terrain_sigma_m: float = _leaf(1.0, "float", "m", "initial terrain height 1σ", NONNEG)


def _stream_name(kind: str, value: str) -> None:
    if not re.fullmatch(rf"{kind}(\.[1-9][0-9]*)?", value):
        raise InvalidValueError(
            f"expected a {kind} stream name ({kind} or {kind}.<n>), got {value!r}"
        )


def _stream(kind: str) -> Any:
    """A ``[replay] <kind>_stream`` field: its default is the kind (see :data:`STREAM_KINDS`)."""
    return _leaf(
        kind,
        "str",
        "",
        f"log stream of kind {kind} to use ({kind}, {kind}.1, …)",
        native=False,
        check=functools.partial(_stream_name, kind),
    )


@dataclass(frozen=True)
class ReplayConfig:
    """Replay-only settings: output rate and which log streams feed the filter."""

    output_interval_s: float = _leaf(
        0.0,
        "float",
        "s",
        "interval of estimate rows; 0 = a row per IMU sample",
        NONNEG,
        native=False,
    )
    time_source: str = _leaf(
        "host",
        "choice",
        "",
        "host: each sample's receive time (DESIGN.md); sensor: its sensor's own time tag "
        "mapped onto host time by a robust clock fit (removes serial read jitter; streams "
        "without tags keep host time)",
        choices=("sensor", "host"),
        native=False,
    )
    fusion_order: str = _leaf(
        "arrival",
        "choice",
        "",
        "arrival: each measurement fused when it arrives, against the state at its validity "
        "time, as the flight code must; validity: fused right after the state passes its "
        "validity time — the measurements in the order they were taken, which only an "
        "offline replay can do (tuning identifies latencies this way; replay.hpp)",
        choices=FUSION_ORDERS,
        native=False,
    )
    imu_stream: str = _stream("imu")
    # One per aid source, the key its row names (AidSource.stream_key): written out, not
    # generated from the table, so that the schema stays a typed dataclass;
    # tests/test_aiding.py holds the two equal.
    gps_position_stream: str = _stream("gps_position")
    gps_velocity_stream: str = _stream("gps_velocity")
    mag_stream: str = _stream("mag")
    sonar_stream: str = _stream("sonar")
    radar_stream: str = _stream("radar")
    baro_stream: str = _stream("baro")
    # Not an aid source: battery current and throttle for mag.motor_* (the motor interference).
    power_stream: str = _stream("power")


@dataclass(frozen=True)
class FilterConfig:
    """The whole filter configuration (``ekf::Config``) plus the replay-only settings."""

    gravity_mps2: float = _leaf(9.80665, "float", "m/s²", "g, down positive in NED", POSITIVE)
    imu_position_m: Vec3 = _leaf(  # noqa: RUF009 - a tuple, immutable
        _ZERO3, "vec3", "m", "IMU position r_IMU, body FRD about the CG (eq. 3)"
    )
    covariance_interval_s: float = _leaf(
        0.05, "float", "s", "covariance propagation interval; 0 = every IMU sample", NONNEG
    )
    max_imu_dt_s: float = _leaf(
        0.1, "float", "s", "IMU gaps longer than this give ω̇ = 0 for that step", POSITIVE
    )
    imu_samples_instantaneous: bool = _leaf(
        True,
        "bool",
        "",
        "IMU samples are instantaneous values (a step integrates the mean of its two "
        "samples); false: means over the interval ending at the stamp (delta-angle IMUs)",
    )
    rate_window_s: float = _leaf(
        0.05, "float", "s",
        "body rate of a past state (GPS velocity lever-arm term): the gyro's mean over "
        "this window centred on the validity time; 0 = interpolated at it",
        NONNEG,
    )  # fmt: skip
    # Replay only: IMU samples are stamped with their arrival time less this, so the
    # estimate is timed like the truth and every sensor latency (GPS, magnetometer,
    # altimeters) is its own arrival − validity delay, not one relative to the IMU's.
    imu_latency_s: float = _leaf(
        0.0, "float", "s", "IMU latency: arrival − validity time of its samples", NONNEG,
        native=False,
    )  # fmt: skip
    process: ProcessNoise = field(default_factory=ProcessNoise)
    gps: GpsConfig = field(default_factory=GpsConfig)
    mag: MagConfig = field(default_factory=MagConfig)
    sonar: RangeConfig = field(default_factory=RangeConfig)
    radar: RangeConfig = field(default_factory=radar_defaults)
    baro: BaroConfig = field(default_factory=BaroConfig)
    init: InitConfig = field(default_factory=InitConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)

    def get(self, dotted: str) -> Any:
        """The value under a dotted key of :data:`FIELDS` (``"gps.position_var_m2"``)."""
        return _get_path(self, path_of(SPECS[dotted]))

    def with_values(self, values: Mapping[str, Any]) -> FilterConfig:
        """A copy with the values under the given dotted keys replaced (each validated by
        its field: a bad value raises :class:`~nav_tune.schema.InvalidValueError`)."""
        current = {spec.dotted: self.get(spec.dotted) for spec in FIELDS}
        for dotted, value in values.items():
            if dotted not in SPECS:
                hint = ", ".join(SCHEMA.closest(dotted)) or "none close"
                raise KeyError(f"no configuration key {dotted!r} (closest: {hint})")
            current[dotted] = SPECS[dotted].validate(value)
        return _build(current)

    def to_native(self, module: kernel.NativeModule | None = None) -> _native.EkfConfig:
        """This configuration as an ``EkfConfig`` of ``module`` (default: the build the EKF
        runs in, :func:`nav_tune.replay.kernel.native`; replay-only fields dropped). The
        two builds' classes are distinct types: pass the module whose ``Ekf`` or
        ``Replayer`` will take it (``nav_tune._native`` for the baseline build)."""
        native = kernel.native() if module is None else module
        target = native.EkfConfig()
        write_native(self, target)
        return target

    @classmethod
    def from_native(cls, native: _native.EkfConfig) -> FilterConfig:
        """A configuration from a ``nav_tune._native.EkfConfig``; replay-only fields default."""
        values = {
            s.dotted: _from_native_value(s, _get_path(native, path_of(s))) for s in NATIVE_FIELDS
        }
        return _build(values)


def _squares(v: Vec3) -> Vec3:
    return (v[0] ** 2, v[1] ** 2, v[2] ** 2)


ALIASES: Final = (
    Alias(
        "mag",
        "declination_deg",
        "declination_rad",
        "deg",
        "declination in degrees, east positive",
        schema.converted("float", Bounds(-180.0, 180.0), math.radians),
    ),
    Alias(
        "mag",
        "heading_sigma_deg",
        "heading_var_rad2",
        "deg",
        "1σ heading noise in degrees",
        schema.converted("float", NONNEG, lambda s: math.radians(s) ** 2),
    ),
    Alias(
        "gps",
        "position_sigma_m",
        "position_var_m2",
        "m",
        "1σ position noise N, E, D",
        schema.converted("vec3", NONNEG, _squares),
    ),
    Alias(
        "gps",
        "velocity_sigma_mps",
        "velocity_var_m2ps2",
        "m/s",
        "1σ velocity noise N, E, D",
        schema.converted("vec3", NONNEG, _squares),
    ),
    # The names before the unit went into them (files written by older versions).
    schema.renamed("process", "accel_bias_var", "accel_bias_var_m2ps5"),
    schema.renamed("process", "gyro_bias_var", "gyro_bias_var_rad2ps3"),
)


def _field_specs() -> tuple[Field, ...]:
    default = FilterConfig()
    specs = list(schema.dataclass_fields("filter", default))
    for section in SECTIONS[1:]:
        specs += schema.dataclass_fields(section, getattr(default, section))
    return tuple(specs)


def path_of(spec: Field) -> tuple[str, ...]:
    """The attribute path of a field in FilterConfig and in the native EkfConfig
    (``[filter]`` holds the top-level attributes)."""
    return (spec.key,) if spec.section == "filter" else (spec.section, spec.key)


def _get_path(obj: Any, path: tuple[str, ...]) -> Any:
    for name in path:
        obj = getattr(obj, name)
    return obj


FIELDS: Final = _field_specs()
SCHEMA: Final = schema.Schema(FIELDS, ALIASES)
SPECS: Final = SCHEMA.by_key
NATIVE_FIELDS: Final = tuple(s for s in FIELDS if s.native)
# The log stream kind each [replay] <kind>_stream key names (its default).
STREAM_KINDS: Final = {
    s.dotted: s.default for s in FIELDS if s.section == "replay" and s.key.endswith("_stream")
}


@dataclass(frozen=True)
class ResolvedConfig:
    """A configuration and where each value came from.

    ``sources`` maps every dotted key of :data:`FIELDS` to ``"file"``, ``"vehicle"``,
    ``"default"`` or (the declination) ``"wmm"``. ``path`` is the file read, if any.
    """

    config: FilterConfig
    sources: dict[str, Source]
    path: Path | None = None


# --- vehicle facts -------------------------------------------------------------------------

_DIRECT_FACTS: Final = {
    vf.IMU_POSITION_M: ("filter.imu_position_m",),
    vf.GPS_ANTENNA_POSITION_M: ("gps.antenna_position_m",),
    vf.GPS_DELAY_S: ("gps.position_latency_s", "gps.velocity_latency_s"),
    vf.GPS_POSITION_DELAY_S: ("gps.position_latency_s",),  # after GPS_DELAY_S: overrides it
    vf.GPS_VELOCITY_DELAY_S: ("gps.velocity_latency_s",),
    vf.SONAR_POSITION_M: ("sonar.position_m",),
    vf.RADAR_POSITION_M: ("radar.position_m",),
    vf.MAG_ROTATION: ("mag.rotation",),
    vf.MAG_DECLINATION_RAD: ("mag.declination_rad",),
    vf.MAG_HARD_IRON_T: ("mag.hard_iron_t",),
    vf.MAG_SOFT_IRON: ("mag.soft_iron",),
}
_MEASUREMENT_NOISE: Final = {  # filter_noise key → (dotted key, how to map the 1σ)
    "heading_noise_rad": ("mag.heading_var_rad2", "square"),
    "range_noise_m": ("sonar.sigma0_m", "same"),
    "mag_delay_s": ("mag.latency_s", "same"),
    "range_delay_s": ("sonar.latency_s", "same"),
    "baro_noise_m": ("baro.height_var_m2", "square"),
    "baro_delay_s": ("baro.latency_s", "same"),
}
_IMU_NOISE: Final = {  # filter_noise key → (dotted key, factor on σ²·dt_pred)
    "accel_noise_mps2": ("process.accel_var_m2ps3", 1.0),
    "gyro_noise_radps": ("process.quat_var_ps", 0.25),
    "accel_bias_noise_mps3": ("process.accel_bias_var_m2ps5", 1.0),
    "gyro_bias_noise_radps2": ("process.gyro_bias_var_rad2ps3", 1.0),
}
_GPS_NOISE: Final = {  # dotted key → (horizontal σ key, vertical σ key)
    "gps.position_var_m2": ("gps_position_noise_m", "gps_vertical_position_noise_m"),
    "gps.velocity_var_m2ps2": ("gps_velocity_noise_mps", "gps_vertical_velocity_noise_mps"),
}
_VEHICLE_LABEL: Final = "vehicle fact"
VERTICAL_TO_HORIZONTAL_SIGMA: Final = 1.5


def prediction_dt_s(vehicle: Mapping[str, Any]) -> float | None:
    """The onboard filter's prediction step for ``vehicle["autopilot"]`` (None: unknown)."""
    autopilot = vehicle.get(vf.AUTOPILOT)
    if not isinstance(autopilot, Mapping):
        return None
    kind, filt = str(autopilot.get("type", "")), autopilot.get("filter")
    return PREDICTION_DT_S.get((kind, str(filt))) or PREDICTION_DT_S.get((kind, None))


def _vehicle_values(
    vehicle: Mapping[str, Any], imu_rate_hz: float | None = None
) -> dict[str, tuple[Any, str]]:
    """Canonical values (unchecked) by dotted key, each with the vehicle fact it came from."""
    values: dict[str, tuple[Any, str]] = {}
    for fact, targets in _DIRECT_FACTS.items():
        if fact in vehicle:
            for dotted in targets:
                values[dotted] = (vehicle[fact], f"{_VEHICLE_LABEL} {fact}")
    noise = vehicle.get(vf.FILTER_NOISE, {})
    if not isinstance(noise, Mapping):
        raise ConfigError(
            f"{_VEHICLE_LABEL} {vf.FILTER_NOISE}: expected a table, got {schema.show(noise)}"
        )
    dt_pred = prediction_dt_s(vehicle)
    if dt_pred is not None and imu_rate_hz is not None and imu_rate_hz * dt_pred < 0.5:
        # The onboard filter's IMU noise describes the IMU it predicts with (hundreds of
        # Hz of delta angles); samples logged far slower than its prediction rate (an
        # ArduPilot IMU message at 25 Hz) are aliased and need the larger defaults.
        logger.info(
            "IMU noise of the onboard filter not used: the replayed IMU runs at %.0f Hz, "
            "below half the onboard prediction rate of %.0f Hz",
            imu_rate_hz,
            1.0 / dt_pred,
        )
        dt_pred = None
    values.update(_noise_values(noise, dt_pred))
    if vf.HEIGHT_SOURCE in vehicle:
        values.update(_height_source_values(vehicle[vf.HEIGHT_SOURCE]))
    return values


def _height_source_values(source: Any) -> dict[str, tuple[Any, str]]:
    """Follow the onboard filter's height source. The barometer: fuse it, its offset
    tracked against GPS height (a drifting baro is what that choice risks). Another sensor
    (GPS, a rangefinder): the onboard filter did not fuse the barometer, and a baro nobody
    tuned pulls the height off what it anchored on, so ours does not either."""
    label = f"{_VEHICLE_LABEL} {vf.HEIGHT_SOURCE}"
    if source == "baro":
        return {"baro.offset_state": (True, label)}
    return {"baro.enabled": (False, label)}


def _sigma(noise: Mapping[str, Any], key: str) -> float:
    label = f"{_VEHICLE_LABEL} {vf.FILTER_NOISE}.{key}"
    return schema.parse_number(noise[key], label, NONNEG)


def _noise_values(noise: Mapping[str, Any], dt_pred: float | None) -> dict[str, tuple[Any, str]]:
    values: dict[str, tuple[Any, str]] = {}
    used: set[str] = set()

    def label(key: str) -> str:
        used.add(key)
        return f"{_VEHICLE_LABEL} {vf.FILTER_NOISE}.{key}"

    for key, (dotted, how) in _MEASUREMENT_NOISE.items():
        if key in noise:
            sigma = _sigma(noise, key)
            values[dotted] = (sigma**2 if how == "square" else sigma, label(key))
    for key, (dotted, factor) in _IMU_NOISE.items():
        if key in noise and dt_pred is not None:
            var = factor * _sigma(noise, key) ** 2 * dt_pred
            values[dotted] = ((var, var, var) if SPECS[dotted].kind == "vec3" else var, label(key))
    for dotted, (h_key, v_key) in _GPS_NOISE.items():
        default = list(SPECS[dotted].default)
        if h_key in noise:
            default[0] = default[1] = _sigma(noise, h_key) ** 2
            # Without a vertical figure: GNSS height is about 1.5× worse than a horizontal
            # coordinate (VDOP/HDOP), not the RTK default of Table 2.
            default[2] = (VERTICAL_TO_HORIZONTAL_SIGMA * _sigma(noise, h_key)) ** 2
            values[dotted] = (tuple(default), label(h_key))
        if v_key in noise:
            default[2] = _sigma(noise, v_key) ** 2
            values[dotted] = (tuple(default), label(v_key))
    for key in sorted(set(noise) - used):
        why = (
            "no prediction step known for this autopilot"
            if key in _IMU_NOISE
            else "no filter value"
        )
        logger.debug("vehicle filter_noise.%s not used (%s)", key, why)
    return values


# --- magnetic declination ------------------------------------------------------------------


def decimal_year(date: dt.date | dt.datetime | float | None) -> float:
    """A date as a decimal year (2025.5 is 2 July 2025); None: today (UTC)."""
    if date is None:
        date = dt.datetime.now(dt.timezone.utc).date()
    if isinstance(date, dt.date):
        day = date.date() if isinstance(date, dt.datetime) else date
        start, end = dt.date(day.year, 1, 1), dt.date(day.year + 1, 1, 1)
        return day.year + (day - start).days / (end - start).days
    return schema.parse_number(date, "date")


# WMM coefficient sets that pygeomag ships, by first year of their five-year life span.
_WMM_EPOCHS: Final = (2010, 2015, 2020, 2025)


@functools.lru_cache(maxsize=len(_WMM_EPOCHS))
def _geomag(epoch: int) -> Any:
    from pygeomag import GeoMag  # type: ignore[import-untyped]  # noqa: PLC0415 - only for WMM

    return GeoMag(base_year=epoch)


@dataclass(frozen=True)
class EarthField:
    """The World Magnetic Model's field at a place and time: ``declination_rad`` (east
    positive), ``inclination_rad`` (down positive), ``intensity_t`` (T)."""

    declination_rad: float
    inclination_rad: float
    intensity_t: float


def wmm_field(lat_deg: float, lon_deg: float, height_m: float, year: float) -> EarthField:
    """The World Magnetic Model's field at a place (:class:`EarthField`).

    ``height_m`` above the WGS-84 ellipsoid, ``year`` a decimal year. Outside 2010-2030 (the
    models pygeomag ships) the nearest model is extrapolated, with a warning.
    """
    epoch = max(e for e in _WMM_EPOCHS if e <= max(year, _WMM_EPOCHS[0]))
    outside = not _WMM_EPOCHS[0] <= year < _WMM_EPOCHS[-1] + 5
    if outside:
        logger.warning("WMM field for %.2f extrapolated from WMM-%d", year, epoch)
    result = _geomag(epoch).calculate(
        glat=lat_deg,
        glon=lon_deg,
        alt=height_m / 1000.0,
        time=year,
        allow_date_outside_lifespan=outside,
    )
    if float(result.h) < 2000.0:  # nT: the WMM's blackout zone around the magnetic poles
        logger.warning("WMM declination unreliable near the magnetic pole (H = %.0f nT)", result.h)
    return EarthField(
        math.radians(float(result.d)), math.radians(float(result.i)), float(result.f) * 1e-9
    )


def wmm_declination_rad(lat_deg: float, lon_deg: float, height_m: float, year: float) -> float:
    """Magnetic declination (rad, east positive) of the World Magnetic Model at a place
    (:func:`wmm_field`)."""
    return wmm_field(lat_deg, lon_deg, height_m, year).declination_rad


def _origin(origin: Origin | Mapping[str, Any]) -> Origin:
    if isinstance(origin, Origin):
        return origin
    try:
        return Origin.from_dict(origin)
    except FormatError as exc:
        raise ConfigError(f"origin: {exc}") from exc


# --- resolution ------------------------------------------------------------------------------


def resolve_config(
    path: Path | None,
    vehicle: Mapping[str, Any],
    *,
    origin: Origin | Mapping[str, Any] | None = None,
    date: dt.date | dt.datetime | float | None = None,
    imu_rates_hz: Mapping[str, float] | None = None,
    imu_stream: str | None = None,
) -> ResolvedConfig:
    """The filter configuration of a replay: each value from the file at ``path`` (if given),
    else the vehicle facts, else the log's data (``imu_stream``), else the default; the
    declination, when neither gives it, from the World Magnetic Model at ``origin``
    (geodetic, height above the ellipsoid) on ``date`` (a date, datetime or decimal year;
    None: today), or 0 without an origin.

    ``imu_rates_hz``, the rates of the log's streams by name: the rate of the IMU stream
    the configuration replays (``[replay] imu_stream``) decides whether the onboard filter's
    IMU noise facts apply (not when the log's IMU is far slower than the onboard filter's
    prediction rate).

    ``imu_stream``, the IMU stream the log's data choose (the highest-rate usable one:
    :func:`nav_tune.replay.driver.choose_imu_stream`), is ``[replay] imu_stream`` (source
    ``"log"``) unless the file names one.

    Raises :class:`~nav_tune.errors.ConfigError` naming the offending key or vehicle fact.
    """
    where = f"{path}: " if path is not None else ""
    file_values = SCHEMA.read_document(read_toml(path), where, OTHER_SECTIONS) if path else {}
    # The log's own choice of IMU stream: under the vehicle facts and the file (source "log").
    log_values: dict[str, Any] = {}
    if imu_stream is not None:
        what = "the log's highest-rate IMU stream"
        log_values["replay.imu_stream"] = SPECS["replay.imu_stream"].parse(imu_stream, what)
    chosen = {**log_values, **file_values}
    replayed = chosen.get("replay.imu_stream", SPECS["replay.imu_stream"].default)
    imu_rate_hz = (imu_rates_hz or {}).get(replayed)
    # A vehicle fact is checked only where the file does not override it.
    vehicle_values = {
        dotted: SPECS[dotted].parse(raw, label)
        for dotted, (raw, label) in _vehicle_values(vehicle, imu_rate_hz).items()
        if dotted not in file_values
    }
    wmm: dict[str, Any] = {}
    declination = "mag.declination_rad"
    if origin is not None and declination not in file_values | vehicle_values:
        o = _origin(origin)
        wmm[declination] = wmm_declination_rad(o.lat_deg, o.lon_deg, o.height_m, decimal_year(date))
    values, sources = schema.layered(
        FIELDS,
        [("wmm", wmm), ("log", log_values), ("vehicle", vehicle_values), ("file", file_values)],
    )
    config = _build(values)
    _cross_check(config, sources, where)
    return ResolvedConfig(config, sources, path)


def _build(values: Mapping[str, Any]) -> FilterConfig:
    """A FilterConfig from values by dotted key; missing keys keep their default."""
    default = FilterConfig()
    top = {s.key: values[s.dotted] for s in FIELDS if s.section == "filter" and s.dotted in values}
    for section in SECTIONS[1:]:
        sub = {
            s.key: values[s.dotted] for s in FIELDS if s.section == section and s.dotted in values
        }
        top[section] = dataclasses.replace(getattr(default, section), **sub)
    return dataclasses.replace(default, **top)


def _cross_check(config: FilterConfig, sources: Mapping[str, Source], where: str) -> None:
    for name in (row.section for row in aiding.AID_SOURCES if row.layout == "range"):
        rng: RangeConfig = getattr(config, name)
        if rng.max_range_m <= rng.min_range_m:
            key = f"{name}.max_range_m"
            origin = where if sources.get(key) == "file" else ""
            raise ConfigError(
                f"{origin}[{name}] max_range_m: must be greater than min_range_m "
                f"({rng.min_range_m!r}), got {rng.max_range_m!r}"
            )


# --- native ---------------------------------------------------------------------------------


def _to_native_value(spec: Field, value: Any) -> Any:
    if spec.kind in ("vec3", "mat3"):
        return np.array(value, dtype=np.float64)
    return value


def _from_native_value(spec: Field, value: Any) -> Any:
    if spec.kind == "vec3":
        x, y, z = (float(v) for v in np.asarray(value, dtype=np.float64).reshape(3))
        return (x, y, z)
    if spec.kind == "mat3":
        m = np.asarray(value, dtype=np.float64).reshape(3, 3)
        return tuple(tuple(float(v) for v in row) for row in m)
    return bool(value) if spec.kind == "bool" else float(value)


def write_native(config: FilterConfig, target: Any) -> None:
    """Set every native field of ``target`` (an ``EkfConfig``) from ``config``.

    Nested structs are read, changed and assigned back whole (``sub = c.gps; sub.x = …;
    c.gps = sub``), which works whether the binding returns copies or references.
    """
    subs: dict[str, Any] = {}
    for spec in NATIVE_FIELDS:
        path = path_of(spec)
        value = _to_native_value(spec, _get_path(config, path))
        if len(path) == 1:
            setattr(target, spec.key, value)
            continue
        sub = subs.get(spec.section)
        if sub is None:
            sub = subs[spec.section] = getattr(target, spec.section)
        setattr(sub, spec.key, value)
    for section, sub in subs.items():
        setattr(target, section, sub)


# --- writing TOML ----------------------------------------------------------------------------


_SECTION_DOCS: Final = {
    "filter": "Filter-wide settings (the top level of ekf::Config).",
    "process": "Continuous-time process noise Q (thesis eq. 6), variance per second.",
    "gps": "GPS position and velocity updates (eq. 11-16).",
    "mag": "Magnetometer heading update (§3.2.2).",
    "sonar": "Sonar altimeter (eq. 19-21).",
    "radar": "Radar altimeter (eq. 19-21; defaults: longer range, coarser than the sonar).",
    "baro": "Barometric height (ISA pressure height) and its offset (aid/baro.hpp).",
    "init": "Filter start: mode and the initial 1σ.",
    "replay": "Replay only: output rate and the log streams that feed the filter.",
}


def _toml_lines(resolved: ResolvedConfig, others: Iterable[Iterable[str]]) -> Iterator[str]:
    yield "# nav_tune configuration (SI units; the unit is in each key's name)."
    yield "# Precedence: this file > the log's vehicle facts > the thesis' Table 2 defaults."
    yield "# Trailing comments: unit; where the value came from when this file was written."
    values = {spec.dotted: resolved.config.get(spec.dotted) for spec in FIELDS}
    for section in SECTIONS:
        yield ""
        yield from SCHEMA.toml_lines(section, _SECTION_DOCS[section], values, resolved.sources)
    for lines in others:
        yield ""
        yield from lines


def config_to_toml(resolved: ResolvedConfig, *others: Iterable[str]) -> str:
    """A complete, commented TOML document of ``resolved`` (every key, its unit and source)
    that :func:`resolve_config` reads back to the identical :class:`FilterConfig`.

    ``others``: the lines of other stages' sections of the same file (the smoother's
    :func:`nav_tune.smoother.config.smoother_toml_lines`), appended, so a file records every
    section that produced it."""
    return "\n".join(_toml_lines(resolved, others)) + "\n"
