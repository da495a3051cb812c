"""The simulator's settings: every sensor and simulation parameter, its default and its range.

Keys are dotted, ``section.name``, with the unit in the name (``imu.accel_noise_mps2``,
``gps.position_latency_s``, ``mag.intensity_t``); vectors are body FRD ``[x, y, z]`` or
NED ``[n, e, d]`` as each key says. Defaults are realistic for the seed thesis' R-Max
(§2.4.1, Table 1, Table 2): an Inertial Science ISIS-IMU at 100 Hz whose white noise is
Table 2's (σ_a² = 0.01, σ_ω² = 0.0001), a NovAtel Millennium RT-2 in RTK mode at 5 Hz
(about 2 cm horizontal, 4 cm vertical; a few cm/s), a Honeywell HMR2300 at 20 Hz in the
Atlanta field, the Polaroid-based sonar at 10 Hz up to 35 ft and the Roke Manor radar
altimeter up to 2300 ft with 5 in resolution. Table 2's GPS and bias variances are the
filter's deliberately loose assumptions, not the hardware's errors, so the simulator
uses datasheet-like values there (documented per key).

Values given on the command line (``--set section.key=value``) are parsed as JSON
where they are JSON (numbers, ``true``/``false``, ``null``, lists such as
``[[30, 45]]``); otherwise ``true``/``false``/``yes``/``no``/``on``/``off`` and
``null``/``none`` in any case, and anything else as a plain string (``gps.protocol=ubx``).
Every value is validated against its key's kind and range by the shared schema engine
(:mod:`nav_tune.schema`; a setting is a :class:`~nav_tune.schema.Field`); an unknown key or
a bad value raises :class:`~nav_tune.errors.ConfigError` naming the key. Layers apply in order:
defaults, then a scenario's ``settings``, then ``--set`` assignments
(:func:`build_config`).
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal, TypeAlias

import numpy as np
import numpy.typing as npt

from nav_tune import schema
from nav_tune.errors import NavTuneError
from nav_tune.schema import Bounds, Field, InvalidValueError

FloatArray = npt.NDArray[np.float64]
Kind = Literal[
    "float", "int", "bool", "choice", "vec3", "mat3", "intervals", "fix_changes", "profile"
]
Setting: TypeAlias = Field  # a simulator setting is a schema field, ``section.key``

FEET_M = 0.3048
INCH_M = 0.0254
# Fix types each GNSS protocol's encoder can carry (MAVLink GPS_FIX_TYPE scale, nav_tune.log).
GPS_FIX_TYPES: dict[str, frozenset[int]] = {
    "novatel-oem": frozenset(range(1, 9)),
    "ubx": frozenset({1, 2, 3, 4, 5, 6}),
    "nmea": frozenset({1, 3, 4, 5, 6}),
}
# Typical error of each fix type relative to RTK fixed: a fix change without its own noise
# scale multiplies the configured GPS errors (those of gps.fix_type) and the reported σ by
# the ratio of the new fix type's value to gps.fix_type's.
FIX_NOISE_SCALE: dict[int, float] = {1: 100.0, 2: 100.0, 3: 75.0, 4: 25.0, 5: 10.0, 6: 1.0}
FIX_NOISE_SCALE.update({7: 1.0, 8: 5.0})
MAX_READING = 9999  # a MaxBotix line has at most four digits
UNIT_PER_M = {"cm": 100.0, "mm": 1000.0}


# ------------------------------------------------------------------ the simulator's own kinds
# Lists of rows; each converter checks the shape and order, the field's bounds then apply
# to every number (raising schema.InvalidValueError like the engine's own kinds).


def _rows(x: Any, what: str) -> list[Any]:
    if not isinstance(x, list) or not all(isinstance(r, list) for r in x):
        raise InvalidValueError(f"expected a list of {what}, got {json.dumps(x)}")
    return x


def _intervals(x: Any) -> list[list[float]]:
    out = []
    for row in _rows(x, "[start_s, end_s] pairs"):
        start, end = schema.vector(row, 2)
        if not start < end:
            raise InvalidValueError(f"interval {row} must have start < end")
        out.append([start, end])
    return sorted(out)


def _fix_type(x: Any) -> int:
    value = schema.number(x)
    if not value.is_integer() or not 1 <= value <= 8:
        raise InvalidValueError(f"fix type must be an integer in [1, 8], got {x}")
    return int(value)


def _fix_changes(x: Any) -> list[list[float]]:
    out: list[list[float]] = []
    for row in _rows(x, "[time_s, fix_type(, noise_scale)] entries"):
        if len(row) not in (2, 3):
            raise InvalidValueError(
                f"entry {row} must be [time_s, fix_type] or [time_s, fix_type, noise_scale]"
            )
        entry: list[float] = [schema.number(row[0]), _fix_type(row[1])]
        if len(row) == 3:
            entry.append(schema.number(row[2]))
            schema.check_bounds(Bounds(0.0, 1e4), entry[2])
        out.append(entry)
    if any(b[0] < a[0] for a, b in itertools.pairwise(out)):
        raise InvalidValueError("entries must be in time order")
    return out


def _profile(x: Any) -> list[list[float]]:
    out = [list(schema.vector(row, 2)) for row in _rows(x, "[north_m, height_m] points")]
    if any(b[0] <= a[0] for a, b in itertools.pairwise(out)):
        raise InvalidValueError("north_m must be strictly increasing")
    return out


_CONVERTERS: dict[str, Callable[[Any], Any]] = {
    "intervals": _intervals,
    "fix_changes": _fix_changes,
    "profile": _profile,
}


def _s(
    key: str,
    kind: Kind,
    default: Any,
    unit: str,
    doc: str,
    *,
    lo: float = -float("inf"),
    hi: float = float("inf"),
    choices: tuple[str, ...] = (),
    nullable: bool = False,
) -> Setting:
    """A setting ``section.key``: ``lo``/``hi`` bound every number of its value (inclusive);
    ``nullable`` admits null (meaning given in ``doc``)."""
    section, name = key.split(".", 1)
    return Field(
        section, name, kind, default, unit, doc, Bounds(lo, hi), choices, nullable,
        convert=_CONVERTERS.get(kind),
    )  # fmt: skip


_IDENTITY = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]

SETTINGS: tuple[Setting, ...] = (
    # ---------------------------------------------------------------- time and place
    _s("time.host_epoch_s", "int", 1_700_000_000, "s",
       "host (UNIX) time of simulation time 0; the recorder's clock is UNIX time and GPS "
       "time tags are the same instants in GPS time (UNIX − 315964800 s + leap seconds)",
       lo=315_964_800, hi=4_000_000_000),
    _s("time.boot_offset_s", "float", 12.5, "s",
       "the sensors' boot clocks (MAVLink time_usec/time_boot_ms) at simulation time 0",
       lo=0.0, hi=1e6),
    _s("origin.lat_deg", "float", 33.7765, "deg",
       "WGS-84 latitude of the NED origin (the thesis' test area near Atlanta)", lo=-89.0, hi=89.0),
    _s("origin.lon_deg", "float", -84.3980, "deg", "WGS-84 longitude of the NED origin",
       lo=-180.0, hi=180.0),
    _s("origin.height_m", "float", 290.0, "m",
       "height of the NED origin above the WGS-84 ellipsoid", lo=-500.0, hi=9000.0),
    _s("terrain.height_m", "float", 0.0, "m",
       "terrain height above the NED origin (up positive) at north = east = 0",
       lo=-1000.0, hi=1000.0),
    _s("terrain.slope_north", "float", 0.0, "m/m", "terrain rise per metre north", lo=-1.0, hi=1.0),
    _s("terrain.slope_east", "float", 0.0, "m/m", "terrain rise per metre east", lo=-1.0, hi=1.0),
    _s("terrain.profile_m", "profile", [], "m",
       "[[north_m, height_m], ...] added to the plane: linear between points (north strictly "
       "increasing), constant beyond the ends; [] for none", lo=-1e6, hi=1e6),
    _s("engine.running", "bool", True, "",
       "the engine (rotor) runs: the IMU sees the vibration of imu.vibration_*"),
    _s("recorder.read_period_s", "float", 0.01, "s",
       "the recorder reads each port this often (phase drawn per port)", lo=1e-4, hi=1.0),
    _s("recorder.read_jitter_s", "float", 0.0004, "s",
       "σ of the recorder's scheduling delay (half-normal) on each read", lo=0.0, hi=0.1),
    # ---------------------------------------------------------------- IMU
    _s("imu.rate_hz", "float", 100.0, "Hz", "IMU sample rate (MAVLink HIGHRES_IMU)",
       lo=1.0, hi=1000.0),
    _s("imu.baud", "int", 115200, "bit/s", "IMU serial line rate (8N1)", lo=1200, hi=10_000_000),
    _s("imu.latency_s", "float", 0.008, "s",
       "sample instant → last byte of its frame at the recorder's port", lo=0.0, hi=1.0),
    _s("imu.position_m", "vec3", [0.05, 0.0, 0.1], "m",
       "IMU position, body FRD about the centre of gravity (lever arm of the thesis' eq. 3)",
       lo=-20.0, hi=20.0),
    _s("imu.accel_noise_mps2", "float", 0.1, "m/s²",
       "accelerometer white noise, 1σ per sample (thesis Table 2: σ_a² = 0.01)", lo=0.0, hi=10.0),
    _s("imu.gyro_noise_radps", "float", 0.01, "rad/s",
       "gyro white noise, 1σ per sample (thesis Table 2: σ_ω² = 0.0001)", lo=0.0, hi=1.0),
    _s("imu.accel_bias_mps2", "vec3", None, "m/s²",
       "constant accelerometer bias, body FRD; null: drawn from N(0, imu.accel_bias_sigma_mps2)",
       lo=-5.0, hi=5.0, nullable=True),
    _s("imu.accel_bias_sigma_mps2", "float", 0.05, "m/s²",
       "1σ of a drawn accelerometer turn-on bias", lo=0.0, hi=5.0),
    _s("imu.gyro_bias_radps", "vec3", None, "rad/s",
       "constant gyro bias, body FRD; null: drawn from N(0, imu.gyro_bias_sigma_radps)",
       lo=-1.0, hi=1.0, nullable=True),
    _s("imu.gyro_bias_sigma_radps", "float", 0.005, "rad/s",
       "1σ of a drawn gyro turn-on bias", lo=0.0, hi=1.0),
    _s("imu.accel_bias_walk_mps2_per_sqrt_s", "float", 0.001, "(m/s²)/√s",
       "accelerometer bias random walk density", lo=0.0, hi=1.0),
    _s("imu.gyro_bias_walk_radps_per_sqrt_s", "float", 0.0001, "(rad/s)/√s",
       "gyro bias random walk density", lo=0.0, hi=0.1),
    _s("imu.bias_step_time_s", "float", None, "s",
       "time of a step in both biases (imu.*_bias_step_*); null: no step", lo=0.0, nullable=True),
    _s("imu.accel_bias_step_mps2", "vec3", [0.2, 0.0, 0.0], "m/s²",
       "accelerometer bias step at imu.bias_step_time_s", lo=-5.0, hi=5.0),
    _s("imu.gyro_bias_step_radps", "vec3", [0.0, 0.0, 0.01], "rad/s",
       "gyro bias step at imu.bias_step_time_s", lo=-1.0, hi=1.0),
    _s("imu.accel_scale_error", "vec3", [0.001, -0.0005, 0.0008], "1",
       "accelerometer scale-factor error per axis (measured = (1 + e)·true + …)", lo=-0.5, hi=0.5),
    _s("imu.gyro_scale_error", "vec3", [0.0005, 0.001, -0.0008], "1",
       "gyro scale-factor error per axis", lo=-0.5, hi=0.5),
    _s("imu.accel_resolution_mps2", "float", 0.0024, "m/s²",
       "accelerometer quantization step (16 bits over ±8 g); 0: none", lo=0.0, hi=1.0),
    _s("imu.gyro_resolution_radps", "float", 0.00027, "rad/s",
       "gyro quantization step (16 bits over ±500 °/s); 0: none", lo=0.0, hi=0.1),
    _s("imu.vibration_amplitude_mps2", "float", 0.5, "m/s²",
       "amplitude of the vibration sinusoid on each accelerometer axis while the engine runs "
       "(phases drawn)", lo=0.0, hi=100.0),
    _s("imu.vibration_amplitude_radps", "float", 0.01, "rad/s",
       "amplitude of the vibration sinusoid on each gyro axis while the engine runs",
       lo=0.0, hi=10.0),
    _s("imu.vibration_frequency_hz", "float", 22.0, "Hz",
       "vibration frequency (the R-Max rotor: about 22 Hz, thesis §2.5.4); above half the IMU "
       "rate it aliases, as it would", lo=0.01, hi=10_000.0),
    # ---------------------------------------------------------------- GPS
    _s("gps.enabled", "bool", True, "", "simulate the GPS receiver"),
    _s("gps.protocol", "choice", "novatel-oem", "",
       "novatel-oem: BESTPOS + BESTVEL; ubx: NAV-PVT; nmea: ZDA, GST, GGA + RMC",
       choices=("novatel-oem", "ubx", "nmea")),
    _s("gps.rate_hz", "float", 5.0, "Hz", "solution rate", lo=0.1, hi=50.0),
    _s("gps.baud", "int", 115200, "bit/s", "GPS serial line rate (8N1)", lo=1200, hi=10_000_000),
    _s("gps.antenna_position_m", "vec3", [-1.2, 0.0, -0.6], "m",
       "antenna position, body FRD about the centre of gravity (tail-boom mount)",
       lo=-20.0, hi=20.0),
    _s("gps.position_latency_s", "float", 0.05, "s",
       "position validity instant → last byte of its message at the recorder's port",
       lo=0.0, hi=2.0),
    _s("gps.velocity_latency_s", "float", 0.12, "s",
       "velocity validity instant → last byte of its message (Doppler velocity lags)",
       lo=0.0, hi=2.0),
    _s("gps.position_noise_m", "vec3", [0.01, 0.01, 0.02], "m",
       "white position error, 1σ N, E, D", lo=0.0, hi=1000.0),
    _s("gps.gauss_markov_sigma_m", "vec3", [0.01, 0.01, 0.02], "m",
       "first-order Gauss–Markov position error, stationary 1σ N, E, D", lo=0.0, hi=1000.0),
    _s("gps.gauss_markov_time_s", "float", 60.0, "s",
       "correlation time of the Gauss–Markov error", lo=0.01, hi=1e6),
    _s("gps.velocity_noise_mps", "vec3", [0.02, 0.02, 0.03], "m/s",
       "white velocity error, 1σ N, E, D", lo=0.0, hi=100.0),
    _s("gps.reported_position_sigma_m", "vec3", None, "m",
       "σ N, E, D the receiver reports (times the fix type's noise scale); null: the true "
       "√(white² + Gauss–Markov²)", lo=0.0, hi=1e4, nullable=True),
    _s("gps.reported_velocity_sigma_mps", "vec3", None, "m/s",
       "velocity σ the receiver reports (UBX sAcc; NovAtel BESTVEL has none); null: the true "
       "white σ", lo=0.0, hi=1e3, nullable=True),
    _s("gps.fix_type", "int", 6, "",
       "fix type at the start, MAVLink scale (3: 3-D, 4: DGPS, 5: RTK float, 6: RTK fixed)",
       lo=1, hi=8),
    _s("gps.fix_changes", "fix_changes", [], "",
       "[[time_s, fix_type] or [time_s, fix_type, noise_scale], ...]: fix type changes; the "
       "configured errors and reported σ are gps.fix_type's and scale by noise_scale (default: "
       "the ratio between the two fix types' typical errors, "
       + ", ".join(f"{k}: {v:g}" for k, v in sorted(FIX_NOISE_SCALE.items())) + ")",
       lo=0.0, hi=1e6),
    _s("gps.satellites", "int", 12, "", "satellites used in the solution", lo=0, hi=64),
    _s("gps.outages_s", "intervals", [], "s",
       "[[start_s, end_s], ...]: no solution for epochs in [start, end)", lo=0.0),
    _s("gps.outage_mode", "choice", "silent", "",
       "during an outage the receiver is silent, or sends no-fix positions (last fix held, no "
       "velocity)", choices=("silent", "no_fix")),
    _s("gps.outlier_rate", "float", 0.002, "1/epoch",
       "probability that a position epoch is an outlier", lo=0.0, hi=1.0),
    _s("gps.outlier_sigma_m", "float", 2.0, "m",
       "1σ per axis of an outlier's position jump", lo=0.0, hi=1e4),
    # ---------------------------------------------------------------- magnetometer
    _s("mag.enabled", "bool", True, "", "simulate the magnetometer"),
    _s("mag.protocol", "choice", "hmr2300-binary", "", "HMR2300 output format",
       choices=("hmr2300-binary", "hmr2300-ascii")),
    _s("mag.rate_hz", "float", 20.0, "Hz", "sample rate", lo=0.1, hi=154.0),
    _s("mag.baud", "int", 9600, "bit/s", "magnetometer serial line rate (8N1)",
       lo=1200, hi=10_000_000),
    _s("mag.latency_s", "float", 0.01, "s", "sample instant → last byte at the recorder's port",
       lo=0.0, hi=1.0),
    _s("mag.declination_deg", "float", -5.0, "deg",
       "declination of the earth field, east positive (Atlanta, about 5° W)", lo=-180.0, hi=180.0),
    _s("mag.inclination_deg", "float", 62.0, "deg",
       "inclination (dip) of the earth field, down positive", lo=-90.0, hi=90.0),
    _s("mag.intensity_t", "float", 4.75e-5, "T", "total intensity of the earth field",
       lo=0.0, hi=1.5e-4),
    _s("mag.mounting_rpy_deg", "vec3", [0.0, 0.0, 0.0], "deg",
       "sensor axes relative to body FRD: roll, pitch, yaw (Z-Y-X); the vehicle record's "
       "mag_rotation is its sensor→body matrix", lo=-180.0, hi=180.0),
    _s("mag.hard_iron_t", "vec3", [1.5e-6, -0.8e-6, 0.5e-6], "T",
       "hard-iron offset, sensor axes", lo=-1e-4, hi=1e-4),
    _s("mag.soft_iron", "mat3", [[1.02, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.0]], "1",
       "soft-iron matrix S, sensor axes: measured = S·field + hard iron + noise", lo=-3.0, hi=3.0),
    _s("mag.noise_t", "float", 5e-8, "T", "white noise, 1σ per axis and sample", lo=0.0, hi=1e-4),
    _s("mag.motor_t_per_a", "vec3", [0.0, 0.0, 0.0], "T/A",
       "motor interference per ampere of the true battery current (power.*), sensor axes: "
       "added to the reading whether or not the power port is recorded", lo=-1e-5, hi=1e-5),
    # ---------------------------------------------------------------- power (motors, battery)
    _s("power.enabled", "bool", False, "",
       "record the motors' power: MAVLink BATTERY_STATUS (current) and VFR_HUD (throttle)"),
    _s("power.rate_hz", "float", 10.0, "Hz", "sample rate of current and throttle",
       lo=0.1, hi=50.0),
    _s("power.baud", "int", 57600, "bit/s", "power port serial line rate (8N1)",
       lo=1200, hi=10_000_000),
    _s("power.latency_s", "float", 0.02, "s",
       "sample instant → last byte at the recorder's port", lo=0.0, hi=1.0),
    _s("power.hover_throttle", "float", 0.5, "1",
       "throttle (0…1) at hover thrust; the throttle follows the thrust, −f_z/g (f the "
       "specific force, body z), 0 with the engine off, clipped to [0, 1]", lo=0.01, hi=1.0),
    _s("power.hover_current_a", "float", 20.0, "A",
       "battery current the motors draw at hover thrust; at thrust ratio r it is "
       "r^1.5 times this (rotor power ∝ thrust^1.5, momentum theory)", lo=0.0, hi=500.0),
    _s("power.idle_current_a", "float", 1.0, "A", "current of everything but the motors",
       lo=0.0, hi=100.0),
    _s("power.current_noise_a", "float", 0.05, "A", "white noise of the current sensor, 1σ",
       lo=0.0, hi=50.0),
    # ---------------------------------------------------------------- sonar
    _s("sonar.enabled", "bool", True, "", "simulate the sonar altimeter (MaxBotix lines)"),
    _s("sonar.rate_hz", "float", 10.0, "Hz", "sample rate", lo=0.1, hi=100.0),
    _s("sonar.baud", "int", 9600, "bit/s", "sonar serial line rate (8N1)", lo=1200, hi=10_000_000),
    _s("sonar.latency_s", "float", 0.02, "s",
       "sample instant → last byte at the recorder's port", lo=0.0, hi=1.0),
    _s("sonar.position_m", "vec3", [-1.0, 0.0, 0.3], "m",
       "sonar position, body FRD about the centre of gravity (under the tail boom)",
       lo=-20.0, hi=20.0),
    _s("sonar.range_unit", "choice", "cm", "",
       "unit of the MaxBotix readings (cm reaches 35 ft; mm stops at 9.998 m)",
       choices=("cm", "mm")),
    _s("sonar.max_range_m", "float", round(35 * FEET_M, 4), "m",
       "maximum range (35 ft); beyond it: no echo", lo=0.5, hi=99.0),
    _s("sonar.min_range_m", "float", 0.15, "m", "minimum range; closer targets read as it",
       lo=0.0, hi=10.0),
    _s("sonar.noise_m", "float", 0.01, "m", "white range noise, 1σ (plus noise_fraction·range)",
       lo=0.0, hi=10.0),
    _s("sonar.noise_fraction", "float", 0.005, "m/m", "range-proportional noise, 1σ per metre",
       lo=0.0, hi=1.0),
    _s("sonar.dropout_rate", "float", 0.01, "1/sample",
       "probability that a sample hears no echo", lo=0.0, hi=1.0),
    _s("sonar.spurious_rate", "float", 0.01, "1/sample",
       "probability of a spurious short echo, uniform between the minimum and the true range "
       "(the vibration-triggered failures of the thesis §4.3.1)", lo=0.0, hi=1.0),
    # ---------------------------------------------------------------- radar
    _s("radar.enabled", "bool", True, "",
       "simulate the radar altimeter (MAVLink DISTANCE_SENSOR, type radar)"),
    _s("radar.rate_hz", "float", 10.0, "Hz", "sample rate", lo=0.1, hi=100.0),
    _s("radar.baud", "int", 57600, "bit/s", "radar serial line rate (8N1)",
       lo=1200, hi=10_000_000),
    _s("radar.latency_s", "float", 0.02, "s",
       "sample instant → last byte at the recorder's port", lo=0.0, hi=1.0),
    _s("radar.position_m", "vec3", [0.0, 0.0, 0.35], "m",
       "radar position, body FRD about the centre of gravity (IMU/radar module)",
       lo=-20.0, hi=20.0),
    _s("radar.max_range_m", "float", round(2300 * FEET_M, 4), "m",
       "maximum range (2300 ft); beyond it, or beyond DISTANCE_SENSOR's 655.35 m: no return",
       lo=1.0, hi=10_000.0),
    _s("radar.min_range_m", "float", 0.3, "m", "minimum range; closer targets read as it",
       lo=0.0, hi=100.0),
    _s("radar.resolution_m", "float", round(5 * INCH_M, 4), "m",
       "range resolution (5 in); 0: none (DISTANCE_SENSOR still carries whole cm)",
       lo=0.0, hi=10.0),
    _s("radar.noise_m", "float", 0.05, "m", "white range noise, 1σ (plus noise_fraction·range)",
       lo=0.0, hi=100.0),
    _s("radar.noise_fraction", "float", 0.01, "m/m", "range-proportional noise, 1σ per metre",
       lo=0.0, hi=1.0),
    _s("radar.dropout_rate", "float", 0.0, "1/sample", "probability that a sample has no return",
       lo=0.0, hi=1.0),
    # ---------------------------------------------------------------- barometer
    _s("baro.enabled", "bool", False, "",
       "simulate a barometer (MAVLink SCALED_PRESSURE); off: the thesis' helicopter had none"),
    _s("baro.rate_hz", "float", 10.0, "Hz", "sample rate", lo=0.1, hi=200.0),
    _s("baro.baud", "int", 57600, "bit/s", "barometer serial line rate (8N1)",
       lo=1200, hi=10_000_000),
    _s("baro.latency_s", "float", 0.02, "s",
       "sample instant → last byte at the recorder's port", lo=0.0, hi=1.0),
    _s("baro.qnh_pa", "float", 101325.0, "Pa",
       "the day's sea-level pressure: the pressure is the ISA one of (origin height + height "
       "+ offset) over it", lo=80000.0, hi=110000.0),
    _s("baro.offset_m", "float", 3.0, "m",
       "pressure height − true height at the start (weather, sensor offset)", lo=-1000.0,
       hi=1000.0),
    _s("baro.offset_walk_m_per_sqrt_s", "float", 0.05, "m/√s",
       "random-walk density of the offset's drift", lo=0.0, hi=10.0),
    _s("baro.noise_m", "float", 0.1, "m", "white pressure-height noise, 1σ", lo=0.0, hi=100.0),
    _s("baro.temperature_c", "float", 25.0, "°C", "sensor temperature (reported)",
       lo=-60.0, hi=85.0),
)  # fmt: skip

# Old names: the bias random-walk densities were named m/s³ and rad/s² after the autopilots'
# parameters; their unit is (m/s²)/√s and (rad/s)/√s.
ALIASES = (
    schema.renamed("imu", "accel_bias_walk_mps3", "accel_bias_walk_mps2_per_sqrt_s"),
    schema.renamed("imu", "gyro_bias_walk_radps2", "gyro_bias_walk_radps_per_sqrt_s"),
)
SCHEMA = schema.Schema(SETTINGS, ALIASES)
BY_KEY: dict[str, Setting] = SCHEMA.by_key

IDEAL: Mapping[str, Any] = {
    "imu.accel_noise_mps2": 0.0,
    "imu.gyro_noise_radps": 0.0,
    "imu.accel_bias_mps2": [0.0, 0.0, 0.0],
    "imu.gyro_bias_radps": [0.0, 0.0, 0.0],
    "imu.accel_bias_walk_mps2_per_sqrt_s": 0.0,
    "imu.gyro_bias_walk_radps_per_sqrt_s": 0.0,
    "imu.bias_step_time_s": None,
    "imu.accel_scale_error": [0.0, 0.0, 0.0],
    "imu.gyro_scale_error": [0.0, 0.0, 0.0],
    "imu.accel_resolution_mps2": 0.0,
    "imu.gyro_resolution_radps": 0.0,
    "imu.vibration_amplitude_mps2": 0.0,
    "imu.vibration_amplitude_radps": 0.0,
    "gps.position_noise_m": [0.0, 0.0, 0.0],
    "gps.gauss_markov_sigma_m": [0.0, 0.0, 0.0],
    "gps.velocity_noise_mps": [0.0, 0.0, 0.0],
    "gps.outlier_rate": 0.0,
    "mag.hard_iron_t": [0.0, 0.0, 0.0],
    "mag.soft_iron": _IDENTITY,
    "mag.noise_t": 0.0,
    "sonar.noise_m": 0.0,
    "sonar.noise_fraction": 0.0,
    "sonar.dropout_rate": 0.0,
    "sonar.spurious_rate": 0.0,
    "radar.noise_m": 0.0,
    "radar.noise_fraction": 0.0,
    "radar.dropout_rate": 0.0,
    "radar.resolution_m": 0.0,
    "baro.offset_walk_m_per_sqrt_s": 0.0,
    "baro.noise_m": 0.0,
}
"""Overrides that switch every error source off: no noise, bias, scale error, quantization,
vibration, outlier, dropout or iron. Geometry stays (lever arms, latencies, mounting
rotation), as do the scheduled events (outages, fix changes) and the protocols' own
quantization."""


# ------------------------------------------------------------------ parsing


def parse_value(text: str) -> Any:
    """A ``--set`` value: JSON where it is JSON, else a boolean/null word, else the string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        pass
    word = text.strip().lower()
    if word in ("true", "yes", "on"):
        return True
    if word in ("false", "no", "off"):
        return False
    if word in ("null", "none"):
        return None
    return text.strip()


def parse_assignment(text: str) -> tuple[str, Any]:
    """``section.key=value`` → (key, parsed value); the key must exist."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise NavTuneError(f"--set takes section.key=value, got {text!r}")
    setting_of(key)
    return key, parse_value(value)


def _lookup(key: str) -> tuple[Setting, schema.Alias | None]:
    found = SCHEMA.lookup(key)
    if found is None:
        close = SCHEMA.closest(key)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise NavTuneError(
            f"unknown setting {key!r}{hint}; `nav-tune simulate --list` shows them all"
        )
    return found


def setting_of(key: str) -> Setting:
    """The :class:`Setting` of ``key`` (or of the key an old name of :data:`ALIASES` stands
    for); an unknown key raises with the closest names."""
    return _lookup(key)[0]


def _jsonable(value: Any) -> Any:
    """Tuples (the engine's vectors) as lists: a configuration's values stay JSON-like."""
    if isinstance(value, (tuple, list)):
        return [_jsonable(v) for v in value]
    return value


def validate(key: str, value: Any) -> Any:
    """``value`` checked against ``key``'s setting and normalized (ints → floats where a
    float is due, intervals sorted); an old name of :data:`ALIASES` logs a deprecation
    warning naming the key to use."""
    spec, alias = _lookup(key)
    return _jsonable(SCHEMA.read_value(spec, alias, value, f"setting {key}"))


# ------------------------------------------------------------------ the configuration


@dataclass(frozen=True)
class SimConfig:
    """A complete, validated simulation configuration: every key of :data:`SETTINGS`."""

    values: Mapping[str, Any]

    def _get(self, key: str, kinds: tuple[Kind, ...]) -> Any:
        if BY_KEY[key].kind not in kinds:
            raise TypeError(f"setting {key} is a {BY_KEY[key].kind}, not {kinds}")
        return self.values[key]

    def number(self, key: str) -> float:
        value = self._get(key, ("float",))
        if value is None:
            raise TypeError(f"setting {key} is null; use optional_number")
        return float(value)

    def optional_number(self, key: str) -> float | None:
        value = self._get(key, ("float",))
        return None if value is None else float(value)

    def integer(self, key: str) -> int:
        return int(self._get(key, ("int",)))

    def flag(self, key: str) -> bool:
        return bool(self._get(key, ("bool",)))

    def text(self, key: str) -> str:
        return str(self._get(key, ("choice",)))

    def vector(self, key: str) -> FloatArray:
        value = self._get(key, ("vec3",))
        if value is None:
            raise TypeError(f"setting {key} is null; use optional_vector")
        return np.array(value, dtype=np.float64)

    def optional_vector(self, key: str) -> FloatArray | None:
        value = self._get(key, ("vec3",))
        return None if value is None else np.array(value, dtype=np.float64)

    def matrix(self, key: str) -> FloatArray:
        return np.array(self._get(key, ("mat3",)), dtype=np.float64)

    def rows(self, key: str) -> list[list[float]]:
        """A list-of-rows setting (intervals, fix changes, profile points)."""
        return [list(r) for r in self._get(key, ("intervals", "fix_changes", "profile"))]

    def as_dict(self) -> dict[str, Any]:
        """Every setting, JSON-compatible, in :data:`SETTINGS` order."""
        return {s.dotted: self.values[s.dotted] for s in SETTINGS}


def defaults() -> dict[str, Any]:
    """Every setting at its default."""
    return {s.dotted: s.default for s in SETTINGS}


def build_config(layers: Iterable[Mapping[str, Any]] = ()) -> SimConfig:
    """Defaults overridden by each of ``layers`` in turn (a scenario's settings, then
    ``--set``), every value validated, then the checks that involve several keys."""
    values = {s.dotted: validate(s.dotted, s.default) for s in SETTINGS}
    for layer in layers:
        given: dict[str, str] = {}  # dotted key → the spelling this layer used
        for key, value in layer.items():
            dotted = setting_of(key).dotted
            if dotted in given:
                raise NavTuneError(
                    f"setting {key}: the same value as {given[dotted]}; give only one of them"
                )
            given[dotted] = key
            values[dotted] = validate(key, value)
    _check_together(values)
    return SimConfig(values)


def _check_together(v: Mapping[str, Any]) -> None:
    for sensor in ("sonar", "radar"):
        if v[f"{sensor}.min_range_m"] >= v[f"{sensor}.max_range_m"]:
            raise NavTuneError(
                f"setting {sensor}.min_range_m: {v[f'{sensor}.min_range_m']} must be below "
                f"{sensor}.max_range_m ({v[f'{sensor}.max_range_m']})"
            )
    unit = v["sonar.range_unit"]
    if round(v["sonar.max_range_m"] * UNIT_PER_M[unit]) + 1 > MAX_READING:
        limit = (MAX_READING - 1) / UNIT_PER_M[unit]
        raise NavTuneError(
            f"setting sonar.max_range_m: {v['sonar.max_range_m']} m does not fit four digits of "
            f"{unit} (at most {limit:g} m; use sonar.range_unit=cm)"
        )
    allowed = GPS_FIX_TYPES[v["gps.protocol"]]
    fixes = [("gps.fix_type", v["gps.fix_type"])] + [
        ("gps.fix_changes", int(c[1])) for c in v["gps.fix_changes"]
    ]
    for key, fix in fixes:
        if fix not in allowed:
            raise NavTuneError(
                f"setting {key}: gps.protocol {v['gps.protocol']} cannot carry fix type {fix} "
                f"(allowed: {', '.join(map(str, sorted(allowed)))})"
            )


def describe() -> list[dict[str, Any]]:
    """Every setting described (key, type, default, unit, description, range, choices)."""
    return [s.describe() for s in SETTINGS]


def apply_assignments(assignments: Sequence[str]) -> dict[str, Any]:
    """``--set`` assignments as one layer for :func:`build_config` (later ones win)."""
    return dict(parse_assignment(a) for a in assignments)
