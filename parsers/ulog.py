"""PX4 ULog (``.ulg``) reader, through pyulog.

pyulog decodes the file into one numpy array per field of every logged topic
instance (``multi_id``); this module maps those arrays onto nav_tune's
streams, once per topic, without a Python object per sample.

Time
----
``t_ns`` is the autopilot's own clock (PX4 ``hrt``: µs since boot; SITL in
lockstep logs Unix time instead) × 1000. Where a topic logs
``timestamp_sample`` (the time the sensor sampled, or the IMU sample an
estimate refers to) that is used, else ``timestamp`` (publication); stream
meta ``time_reference`` says which. ``sensor_combined.timestamp`` *is* the gyro
sample time (its definition); its accelerometer is sampled at ``timestamp +
accelerometer_timestamp_relative`` and is interpolated onto the gyro time when
that offset is not zero (rows whose offset is ``0x7fffffff`` — "invalid" — are
dropped). Accelerometer and gyro values are PX4's averages over the preceding
integration interval ending at ``t_ns``. Rows whose time is 0 (never set) are
dropped (``PortStats.implausible`` counts them over every topic in the file;
``messages`` counts rows per topic). Innovations are timed by
their publication ``timestamp`` (what ``timestamp_sample`` means there changed
between PX4 versions: the IMU time, later the delayed fusion horizon).

Sensor streams and instances
----------------------------
For each sensor kind one *primary* topic is the one PX4's estimator consumed
— ``sensor_combined`` (IMU), ``vehicle_gps_position``, a single
``vehicle_magnetometer`` without ``device_id`` (PX4 ≤ 1.11) or the old
``sensor_combined.magnetometer_ga``, ``vehicle_air_data`` (or the old
``sensor_combined.baro_alt_meter``) — and becomes instance 0 (``imu``,
``gps_position`` …) at the full rate it was logged at. Per-sensor topics
(``vehicle_imu``; ``sensor_accel`` + ``sensor_gyro`` for devices without a
``vehicle_imu``; ``sensor_gps``; multi-instance ``vehicle_magnetometer``, then
``sensor_mag`` for devices not covered; ``sensor_baro``) become ``kind.1``,
``kind.2`` … in ``multi_id`` order, skipping the one device the primary topic
was built from: the selected device (``sensor_selection`` accel/mag device,
``vehicle_gps_position.device_id`` or ``selected``, ``vehicle_air_data
.baro_device_id``) when the log names it and it never changed; ``multi_id`` 0
(PX4's default selection) when the log does not name it; none when the
selection changed during the log (then the primary stream switched devices:
meta ``selected_device_ids``). Without a primary topic the per-sensor
instances are ``kind``, ``kind.1`` … So no stream mixes two sources and no
physical sensor appears twice unless the selection moved. Stream meta:
``source`` (topic[multi_id]), ``device_id``.

Units and fields (PX4 msg definitions):

* ``vehicle_imu``: rate = ``delta_angle`` / ``delta_angle_dt`` and specific
  force = ``delta_velocity`` / ``delta_velocity_dt`` (dt in µs), body FRD.
  ``sensor_accel`` (m/s²) and ``sensor_gyro`` (rad/s) are paired by
  interpolating the gyro onto the accelerometer sample times (bracketing gyro
  samples at most 50 ms apart, else the row is dropped).
* GPS: ``lat``/``lon`` as int32 1e-7 deg, or ``latitude_deg``/``longitude_deg``
  (float64 deg, PX4 ≥ 1.14); ``alt_ellipsoid`` (int32 mm) or
  ``altitude_ellipsoid_m`` gives the WGS-84 height; a receiver that reports no
  ellipsoidal height (all zero) falls back to MSL (``alt`` mm /
  ``altitude_msl_m``) and the meta ``height_reference`` says "MSL". 1σ:
  ``eph`` for north and east, ``epv`` down, ``s_variance_m_s`` (a standard
  deviation despite its name, as EKF2 uses it) for each velocity axis; NaN
  when ≤ 0. Fix type: PX4 0/1 → no fix, 2…7 as MAVLink, 8 (extrapolated) → no
  fix; rows without a fix get NaN position. Velocity NaN where
  ``vel_ned_valid`` is false. ``sensor_time_ns``: ``time_utc_usec`` converted
  to GPS time (ns since 1980-01-06, + GPS−UTC leap seconds) when every row has
  one (0 means "not yet known"; the column is omitted otherwise, meta says so).
  It is the receiver's own time tag as logged (``timestamp_time_relative``,
  0 in every shared log, is not applied).
* Mag: gauss → tesla (× 1e-4); ``vehicle_magnetometer`` is calibrated, body
  frame; ``sensor_mag`` is uncalibrated (meta ``calibrated``).
* Baro: ``baro_pressure_pa`` (Pa) and ``baro_temp_celcius``; ``sensor_baro
  .pressure`` is hPa in older PX4 (1.11 and 1.12 in the shared logs) and Pa in
  newer — told apart by magnitude (a median below 2000 is hPa). Old ``sensor_combined`` logs only the
  altitude PX4 computed from pressure: the pressure is recovered by inverting
  PX4's ISA formula with ``SENS_BARO_QNH`` (meta ``pressure_source``).
* Power (``power``, ``power.1`` by ``battery_status`` instance): ``current_a`` (A; −1
  "not measured" dropped); on instance 0 also rows of throttle: −``vehicle_thrust_setpoint
  .xyz[2]`` (0…1), or ``actuator_controls_0.control[3]`` in older logs.
* ``distance_sensor`` (m): only downward-facing ones (``orientation`` 25) are
  kept; ``type`` radar → ``radar``, laser / ultrasound / infrared → ``sonar``
  (nav_tune's short-range height sensor; meta ``sensor_type``). ``valid``:
  within [min_distance, max_distance] and ``signal_quality`` ≠ 0.

Origin and the onboard estimate
-------------------------------
The log origin is the EKF origin where ``vehicle_local_position`` says it
(first row with ``xy_global`` and ``z_global``: ``ref_lat``/``ref_lon``,
``ref_alt`` AMSL + the GPS undulation ``alt_ellipsoid − alt``), else the first
primary GPS fix of at least 3-D. PX4's local x/y are an azimuthal equidistant
projection on a sphere of 6 371 000 m and z the height below ``ref_alt``, not a
tangent plane: each row is turned back into geodetic coordinates exactly as
PX4's ``MapProjection::reproject`` does (hand-written: no maintained library
offers PX4's spherical projection) and then projected onto nav_tune's NED
about the log origin with pymap3d. Rows before the origin was set use it when
no position reset happened in between (same ``xy_reset_counter`` /
``z_reset_counter``), else their position is NaN; a log whose EKF never set an
origin keeps x/y/z as logged (meta ``position_reference``).

``onboard_estimate`` rows are the ``vehicle_local_position`` samples (the
navigation solution of the selected EKF instance, what the vehicle flew on);
the attitude ``vehicle_attitude.q`` (Hamilton w, x, y, z, body FRD → NED: used
as is) is slerp-interpolated onto them from the two bracketing samples when
they are at most 0.5 s apart, else NaN. Biases come from
``estimator_sensor_bias`` (rad/s, m/s², PX4's sign: measured − true) of the
EKF instance ``estimator_selector_status.primary_instance`` names, held from
its latest sample (NaN where PX4 marks the bias not valid). ``estimator_states``
/ old ``estimator_status.states`` are not used for biases: their layout and
(delta-angle) units change between firmware versions, so bias columns are
absent when only those are logged. With two or more EKF instances each
instance ``k`` with ``estimator_local_position`` + ``estimator_attitude``
becomes ``onboard_estimate.<k+1>`` (meta ``core`` ``k``; its bias instance
is used only when its device ids match ``estimator_status[k]``).

Innovations
-----------
``estimator_innovations`` + ``estimator_innovation_variances`` +
``estimator_innovation_test_ratios`` (joined on ``timestamp_sample``, or
``timestamp`` where not logged; NaN where a row has no partner), or the old
``ekf2_innovations`` (variances only): one ``onboard_innovation`` stream per
component the filter used (some variance > 0), meta ``sensor``, ``component``,
``core`` (EKF instance), ``source`` (topic), ``field`` (PX4 field), ``unit``.
PX4 defines an innovation as prediction − measurement; nav_tune's is
measurement − prediction, so the sign is flipped. PX4's test ratio is
innovation² / (gate² · S), rejected above 1. Magnetometer innovations gauss →
tesla.

Parameters and vehicle facts
----------------------------
Every initial parameter → ``metadata["parameters"]``; changes during the log
→ ``metadata["ulog"]["changed_parameters"]``. When EKF2 is the estimator
(``SYS_MC_EST_GROUP`` 2 or absent): ``EKF2_GPS_POS_*`` → gps_antenna_position_m,
``EKF2_IMU_POS_*`` → imu_position_m, ``EKF2_RNG_POS_*`` → sonar_position_m
(radar_position_m when the only downward range sensor is a radar),
``EKF2_GPS_DELAY`` (ms) → gps_delay_s, and the noise/delay parameters →
``filter_noise`` in SI (see :data:`_NOISE_PARAMETERS`; EKF2_MAG_NOISE gauss →
T, delays ms → s). EKF2 uses EKF2_GPS_P_NOISE / EKF2_GPS_V_NOISE as lower
bounds under the receiver's own eph / speed accuracy, not as the noise itself.
PX4 has no separate vertical GPS noise parameters: those keys are not set.
``vehicle["autopilot"]`` from the file's info messages; ``metadata["ulog"]``
holds the rest (dropouts, corruption, origin source, height reference …).

Damage
------
pyulog skips corrupt messages (resynchronising on the ULog sync pattern) and
stops at a cut-off message; this reader warns about either and keeps what was
read. pyulog's own prints are turned into warnings. A file pyulog cannot open
(bad header, unknown incompatible flags) raises FormatError; should pyulog
fail on damage it does not handle, the longest readable prefix is kept.
"""

from __future__ import annotations

import contextlib
import functools
import io
import logging
import math
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Concatenate, Final, ParamSpec, TypeVar

import numpy as np
import numpy.typing as npt
from pyulog import ULog, ULogException

from nav_tune import vehicle as vf
from nav_tune.errors import FormatError
from nav_tune.log import (
    ELLIPSOID,
    FIX_2D,
    FIX_3D,
    FIX_NONE,
    GEODETIC,
    HEIGHT_IS_LOG_DATUM,
    MSL,
    NED_UNSTATED,
    ONBOARD_ORIGIN_IS_LOG_ORIGIN,
    AnyArray,
    Log,
    Origin,
    PortStats,
    PositionReference,
    instance_name,
    sorted_stream,
)
from nav_tune.parsers.assemble import (
    HEIGHT_DATUM_TOLERANCE_M,
    add_ned,
    height_offset_from_gps_m,
)
from nav_tune.parsers.gnss import utc_to_gps_ns
from nav_tune.parsers.logformats import LogFormatSpec, register
from nav_tune.progress import Advance

log_ = logging.getLogger(__name__)

NAME: Final = "px4-ulog"
MAGIC: Final = b"ULog\x01\x12\x35"

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
Topic = Mapping[str, AnyArray]

_INVALID_RELATIVE = 0x7FFFFFFF  # sensor_combined: "associated sensor values are invalid"
_GAUSS_TO_T = 1e-4
_EARTH_RADIUS_M = 6_371_000.0  # PX4 lib/geo CONSTANTS_RADIUS_OF_EARTH
_ROTATION_DOWNWARD_FACING = 25
_DISTANCE_SENSOR_TYPES = {0: "laser", 1: "ultrasound", 2: "infrared", 3: "radar"}
_MAX_ATTITUDE_GAP_US = 500_000
_MAX_PAIR_GAP_US = 50_000
_HPA_BELOW = 2000.0  # sensor_baro pressure medians below this are hPa
_PROGRESS_STEP = 1 << 20
_UNIX_EPOCH_ORDINAL = 719_163  # datetime.date(1970, 1, 1).toordinal()
_DAY_US = 86_400_000_000
_GPS_EPOCH_US = 315_964_800_000_000  # 1980-01-06 in Unix µs
_YEAR_2200_US = 7_258_118_400_000_000

_T_SAMPLE = "autopilot boot time (PX4 hrt, timestamp_sample: when the sensor sampled)"
_T_PUBLISHED = "autopilot boot time (PX4 hrt, timestamp: when it was published)"
_T_GYRO = "autopilot boot time (PX4 hrt, sensor_combined timestamp: the gyro sample time)"
_T_ESTIMATE = "autopilot boot time (PX4 hrt, timestamp_sample: the IMU sample the estimate is for)"

# EKF2 parameter → (filter_noise key, scale to SI). Units from PX4's parameter
# definitions (ekf2_params.c / params_*.yaml): noise in m/s², rad/s, m/s³,
# rad/s², m, m/s, gauss, rad; delays in ms.
_NOISE_PARAMETERS: Final = {
    "EKF2_ACC_NOISE": ("accel_noise_mps2", 1.0),
    "EKF2_GYR_NOISE": ("gyro_noise_radps", 1.0),
    "EKF2_ACC_B_NOISE": ("accel_bias_noise_mps3", 1.0),
    "EKF2_GYR_B_NOISE": ("gyro_bias_noise_radps2", 1.0),
    "EKF2_GPS_P_NOISE": ("gps_position_noise_m", 1.0),
    "EKF2_GPS_V_NOISE": ("gps_velocity_noise_mps", 1.0),
    "EKF2_BARO_NOISE": ("baro_noise_m", 1.0),
    "EKF2_MAG_NOISE": ("mag_noise_t", _GAUSS_TO_T),
    "EKF2_HEAD_NOISE": ("heading_noise_rad", 1.0),
    "EKF2_RNG_NOISE": ("range_noise_m", 1.0),
    "EKF2_BARO_DELAY": ("baro_delay_s", 1e-3),
    "EKF2_MAG_DELAY": ("mag_delay_s", 1e-3),
    "EKF2_RNG_DELAY": ("range_delay_s", 1e-3),
}
_ESTIMATOR_GROUPS = {0: "INAV + attitude_estimator_q", 1: "LPE + attitude_estimator_q", 2: "EKF2"}
_RELEASE_TYPES = ((255, ""), (192, "rc"), (128, "beta"), (64, "alpha"), (0, "dev"))
_AUTOPILOT_INFO = ("sys_name", "ver_hw", "ver_hw_subtype", "ver_sw", "ver_sw_branch", "sys_os_name")

# estimator_innovations field → (sensor, components, unit, scale to SI).
_INNOVATIONS: Final = {
    "gps_hvel": ("gps_velocity", ("n", "e"), "m/s", 1.0),
    "gps_vvel": ("gps_velocity", ("d",), "m/s", 1.0),
    "gps_hpos": ("gps_position", ("n", "e"), "m", 1.0),
    "gps_vpos": ("gps_position", ("d",), "m", 1.0),
    "ev_hvel": ("vision_velocity", ("n", "e"), "m/s", 1.0),
    "ev_vvel": ("vision_velocity", ("d",), "m/s", 1.0),
    "ev_hpos": ("vision_position", ("n", "e"), "m", 1.0),
    "ev_vpos": ("vision_position", ("d",), "m", 1.0),
    "fake_hvel": ("fake_velocity", ("n", "e"), "m/s", 1.0),
    "fake_vvel": ("fake_velocity", ("d",), "m/s", 1.0),
    "fake_hpos": ("fake_position", ("n", "e"), "m", 1.0),
    "fake_vpos": ("fake_position", ("d",), "m", 1.0),
    "rng_vpos": ("range", ("d",), "m", 1.0),
    "baro_vpos": ("baro", ("d",), "m", 1.0),
    "aux_hvel": ("aux_velocity", ("n", "e"), "m/s", 1.0),
    "aux_vvel": ("aux_velocity", ("d",), "m/s", 1.0),
    "flow": ("optical_flow", ("x", "y"), "rad/s", 1.0),
    "terr_flow": ("terrain_optical_flow", ("x", "y"), "rad/s", 1.0),
    "heading": ("heading", ("yaw",), "rad", 1.0),
    "mag_field": ("mag", ("x", "y", "z"), "T", _GAUSS_TO_T),
    "gravity": ("gravity", ("x", "y", "z"), "1", 1.0),
    "drag": ("drag", ("x", "y"), "m/s²", 1.0),
    "airspeed": ("airspeed", ("tas",), "m/s", 1.0),
    "beta": ("sideslip", ("beta",), "rad", 1.0),
    "hagl": ("terrain", ("hagl",), "m", 1.0),
    "hagl_rate": ("terrain", ("hagl_rate",), "m/s", 1.0),
}
# Old ekf2_innovations: (innovation field, variance field, sensor, component, unit, scale).
# vel_pos_innov[5] is the height innovation of whatever source EKF2_HGT_MODE selects.
_HEIGHT_SOURCES = {0: "baro", 1: "gps_position", 2: "range", 3: "vision_position"}
_OLD_INNOVATIONS: Final = (
    ("vel_pos_innov[0]", "vel_pos_innov_var[0]", "gps_velocity", "n", "m/s", 1.0),
    ("vel_pos_innov[1]", "vel_pos_innov_var[1]", "gps_velocity", "e", "m/s", 1.0),
    ("vel_pos_innov[2]", "vel_pos_innov_var[2]", "gps_velocity", "d", "m/s", 1.0),
    ("vel_pos_innov[3]", "vel_pos_innov_var[3]", "gps_position", "n", "m", 1.0),
    ("vel_pos_innov[4]", "vel_pos_innov_var[4]", "gps_position", "e", "m", 1.0),
    ("vel_pos_innov[5]", "vel_pos_innov_var[5]", "height", "d", "m", 1.0),
    ("mag_innov[0]", "mag_innov_var[0]", "mag", "x", "T", _GAUSS_TO_T),
    ("mag_innov[1]", "mag_innov_var[1]", "mag", "y", "T", _GAUSS_TO_T),
    ("mag_innov[2]", "mag_innov_var[2]", "mag", "z", "T", _GAUSS_TO_T),
    ("heading_innov", "heading_innov_var", "heading", "yaw", "rad", 1.0),
    ("airspeed_innov", "airspeed_innov_var", "airspeed", "tas", "m/s", 1.0),
    ("beta_innov", "beta_innov_var", "sideslip", "beta", "rad", 1.0),
    ("flow_innov[0]", "flow_innov_var[0]", "optical_flow", "x", "rad/s", 1.0),
    ("flow_innov[1]", "flow_innov_var[1]", "optical_flow", "y", "rad/s", 1.0),
    ("hagl_innov", "hagl_innov_var", "terrain", "hagl", "m", 1.0),
)


def sniff(head: bytes, path: Path) -> bool:
    """True for a file that starts with the ULog magic (any file version)."""
    return head.startswith(MAGIC)


# --------------------------------------------------------------------------- parsing


class _CountingReader:
    """The file object pyulog reads: reports progress, notices a cut-off last message."""

    def __init__(self, f: BinaryIO, advance: Advance) -> None:
        self._f = f
        self._advance = advance
        self._reported = 0
        self.short_read = False  # the latest read returned some, but not all, bytes

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        self.short_read = 0 < len(data) < n
        position = self._f.tell()
        if position - self._reported >= _PROGRESS_STEP:
            self._advance(position - self._reported)
            self._reported = position
        return data

    def seek(self, offset: int, whence: int = 0) -> int:
        return self._f.seek(offset, whence)

    def tell(self) -> int:
        return self._f.tell()

    def close(self) -> None:
        """pyulog closes its file; the caller's ``with`` does that."""

    def finish(self, size: int) -> None:
        if size > self._reported:
            self._advance(size - self._reported)
            self._reported = size


@dataclass
class _Parsed:
    ulog: Any
    truncated: bool
    notes: list[str]


def _load(source: Any) -> tuple[Any, list[str]]:
    """``ULog(source)`` with pyulog's prints captured (they are warnings, not output)."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        ulog = ULog(source)
    notes = list(dict.fromkeys(line.strip() for line in out.getvalue().splitlines()))
    return ulog, [n for n in notes if n]


def _parse(path: Path, advance: Advance) -> _Parsed:
    try:
        size = path.stat().st_size
        with path.open("rb") as f:
            reader = _CountingReader(f, advance)
            try:
                ulog, notes = _load(reader)
            finally:
                reader.finish(size)
        return _Parsed(ulog, reader.short_read, notes)
    except ULogException as exc:
        raise FormatError(f"{path}: not a readable ULog file ({exc})") from None
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror})") from None
    except Exception as exc:  # pyulog failing on damage it does not handle itself
        log_.warning(
            "%s: pyulog failed (%s: %s); keeping the longest readable part",
            path,
            type(exc).__name__,
            exc,
        )
        return _parse_prefix(path)


def _parse_prefix(path: Path) -> _Parsed:
    """The longest prefix of the file that pyulog reads without failing (binary search)."""
    data = path.read_bytes()
    best: tuple[Any, list[str]] | None = None
    lo, hi = 16, len(data) - 1
    while lo <= hi:
        mid = (lo + hi) // 2
        try:
            best = _load(io.BytesIO(data[:mid]))
            lo = mid + 1
        except Exception:  # any failure: try a shorter prefix
            hi = mid - 1
    if best is None:
        raise FormatError(f"{path}: no readable part in this ULog file")
    return _Parsed(best[0], True, best[1])


# --------------------------------------------------------------------------- small helpers


def _vec(d: Topic, base: str, n: int = 3) -> F64:
    """Columns ``base[0]`` … ``base[n-1]`` as an (rows, n) float64 array."""
    return np.stack([d[f"{base}[{i}]"].astype(np.float64) for i in range(n)], axis=1)


def _xyz(d: Topic, names: tuple[str, str, str]) -> F64:
    return np.stack([d[n].astype(np.float64) for n in names], axis=1)


def _has(d: Topic, *names: str) -> bool:
    return all(n in d for n in names)


def _sample_time_us(d: Topic) -> tuple[I64, str]:
    """``timestamp_sample`` where logged and set, else ``timestamp``; and which it is."""
    t = d["timestamp"].astype(np.int64)
    if "timestamp_sample" not in d:
        return t, _T_PUBLISHED
    ts = d["timestamp_sample"].astype(np.int64)
    return np.where(ts > 0, ts, t), _T_SAMPLE


def _first(d: Topic, name: str) -> int | None:
    values = d.get(name)
    return int(values[0]) if values is not None and len(values) else None


def _positive_or_nan(a: AnyArray) -> F64:
    a = a.astype(np.float64)
    return np.where(a > 0, a, np.nan)


def _hold(t_src: I64, values: F64, t: I64) -> F64:
    """Zero-order hold of ``values`` (rows at sorted ``t_src``) at ``t``; NaN before the first."""
    out = np.full((len(t), values.shape[1]), np.nan)
    if len(t_src) == 0:
        return out
    i = np.searchsorted(t_src, t, side="right") - 1
    ok = i >= 0
    out[ok] = values[i[ok]]
    return out


def _join(key_src: I64, values: F64, key: I64) -> F64:
    """``values`` (rows keyed by ``key_src``) at rows whose key matches exactly; NaN otherwise."""
    out = np.full(len(key), np.nan)
    if len(key_src) == 0:
        return out
    order = np.argsort(key_src, kind="stable")
    sorted_keys = key_src[order]
    i = np.clip(np.searchsorted(sorted_keys, key), 0, len(sorted_keys) - 1)
    hit = sorted_keys[i] == key
    out[hit] = values[order[i[hit]]]
    return out


def _interp_rows(t_src: I64, values: F64, t: I64, max_gap_us: int) -> F64:
    """Linear interpolation of each column of ``values`` at ``t``, within ``max_gap_us``."""
    out = np.full((len(t), values.shape[1]), np.nan)
    if len(t_src) < 2:
        if len(t_src) == 1:
            out[t == t_src[0]] = values[0]
        return out
    i0 = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 2)
    t0, t1 = t_src[i0], t_src[i0 + 1]
    span = (t1 - t0).astype(np.float64)
    f = np.divide((t - t0).astype(np.float64), span, out=np.zeros(len(t)), where=span > 0)
    ok = (f >= 0) & (f <= 1) & (span <= max_gap_us) & (span > 0)
    v = values[i0] + f[:, None] * (values[i0 + 1] - values[i0])
    out[ok] = v[ok]
    return out


def _slerp(t_src: I64, q: F64, t: I64, max_gap_us: int) -> F64:
    """Unit quaternions (w, x, y, z) at ``t`` by slerp between the bracketing samples."""
    out = np.full((len(t), 4), np.nan)
    if len(t_src) < 2:
        if len(t_src) == 1:
            out[t == t_src[0]] = q[0] / np.linalg.norm(q[0])
        return out
    i0 = np.clip(np.searchsorted(t_src, t, side="right") - 1, 0, len(t_src) - 2)
    span = (t_src[i0 + 1] - t_src[i0]).astype(np.float64)
    f = np.divide((t - t_src[i0]).astype(np.float64), span, out=np.zeros(len(t)), where=span > 0)
    exact = (t == t_src[i0]) | (t == t_src[i0 + 1])  # a sample itself, however far the next
    ok = ((f >= 0) & (f <= 1) & (span > 0) & (span <= max_gap_us)) | exact
    q0, q1 = q[i0], q[i0 + 1]
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where((dot < 0)[:, None], -q1, q1)  # the shorter way round
    theta = np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-9
    safe = np.where(small, 1.0, sin_theta)
    w0 = np.where(small, 1.0 - f, np.sin((1.0 - f) * theta) / safe)
    w1 = np.where(small, f, np.sin(f * theta) / safe)
    v = w0[:, None] * q0 + w1[:, None] * q1
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    out[ok] = v[ok]
    return out


def _reproject(x: F64, y: F64, ref_lat: F64, ref_lon: F64) -> tuple[F64, F64]:
    """PX4 ``MapProjection::reproject``: local x (north) / y (east), m → lat/lon, deg.

    PX4's azimuthal equidistant projection on a sphere of radius 6 371 000 m;
    written out because no maintained library implements exactly this one.
    """
    lat0, lon0 = np.radians(ref_lat), np.radians(ref_lon)
    xr, yr = x / _EARTH_RADIUS_M, y / _EARTH_RADIUS_M
    c = np.hypot(xr, yr)
    sin_c, cos_c = np.sin(c), np.cos(c)
    safe_c = np.where(c > 0, c, 1.0)
    lat = np.arcsin(np.clip(cos_c * np.sin(lat0) + xr * sin_c * np.cos(lat0) / safe_c, -1, 1))
    lon = lon0 + np.arctan2(yr * sin_c, c * np.cos(lat0) * cos_c - xr * np.sin(lat0) * sin_c)
    lat = np.where(c > 0, lat, lat0)
    lon = np.where(c > 0, lon, lon0)
    return np.degrees(lat), np.degrees(lon)


def _utc_us_to_gps_ns(utc_us: I64) -> I64 | None:
    """GPS time (ns since 1980-01-06, with leap seconds) of UTC µs since 1970; None if any is
    before the GPS epoch."""
    days, us_of_day = np.divmod(utc_us, _DAY_US)
    ordinals = days + _UNIX_EPOCH_ORDINAL
    uniq, inverse = np.unique(ordinals, return_inverse=True)
    bases = [utc_to_gps_ns(int(o), 0) for o in uniq]
    if any(b is None for b in bases):
        return None
    base = np.array(bases, dtype=np.int64)[inverse]
    return np.asarray(base + us_of_day * 1000, dtype=np.int64)


def _isa_pressure_pa(altitude_m: F64, qnh_hpa: float) -> F64:
    """Inverse of PX4's baro altitude (sensors module, troposphere of the standard atmosphere):
    h = ((p / p1)^(−aR/g) · T1 − T1) / a with T1 = 288.15 K, a = −6.5e-3 K/m, g = 9.80665,
    R = 287.05, p1 = QNH."""
    t1, a, g, r = 288.15, -6.5e-3, 9.80665, 287.05
    return qnh_hpa * 100.0 * ((altitude_m * a + t1) / t1) ** (-g / (a * r))


def _param_value(value: Any) -> float | int | str | None:
    """A parameter's value; ULog floats are float32: the shortest decimal that is that float32
    (0.35, not 0.3499999940395355)."""
    if isinstance(value, float | np.floating) and math.isfinite(float(value)):
        return float(str(np.float32(value)))
    return _json_scalar(value)


def _json_scalar(value: Any) -> float | int | str | None:
    if isinstance(value, bool | int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if math.isfinite(float(value)) else None
    if isinstance(value, str):
        return value
    return None


# --------------------------------------------------------------------------- stream parts


@dataclass
class _Part:
    """One source's columns for one or more stream kinds (GPS gives position and velocity)."""

    columns: dict[str, dict[str, AnyArray]]  # kind → columns
    meta: dict[str, str]
    device: int | None = None
    multi_id: int = 0


@dataclass
class _Kind:
    """The candidates of one sensor kind, named by :meth:`named`."""

    primary: _Part | None = None
    selected: set[int] | None = None  # devices the primary topic was built from (None: unknown)
    per_sensor: list[_Part] = field(default_factory=list)

    def named(self) -> list[tuple[int, _Part]]:
        rest = self.per_sensor
        if self.primary is None:
            return list(enumerate(rest))
        if self.selected is None:
            if rest and rest[0].multi_id == 0:
                rest = rest[1:]
        elif len(self.selected) == 1:
            rest = [p for p in rest if p.device not in self.selected]
            self.primary.meta["device_id"] = str(next(iter(self.selected)))
        else:  # the selection changed: the primary stream switched devices
            self.primary.meta["selected_device_ids"] = ",".join(map(str, sorted(self.selected)))
        return list(enumerate([self.primary, *rest]))


_P = ParamSpec("_P")
_R = TypeVar("_R")
_LAYOUT_ERRORS = (KeyError, ValueError, TypeError, IndexError)


def _tolerant(
    method: Callable[Concatenate[_Reader, _P], _R],
) -> Callable[Concatenate[_Reader, _P], _R | None]:
    """A topic converter that gives None (and a warning) for a topic whose layout is not what
    PX4 logs — a field missing or mistyped, as a damaged format definition can make it."""

    @functools.wraps(method)
    def guarded(self: _Reader, /, *args: _P.args, **kwargs: _P.kwargs) -> _R | None:
        try:
            return method(self, *args, **kwargs)
        except _LAYOUT_ERRORS as exc:
            log_.warning(
                "%s: %s skipped: unexpected topic layout (%s: %s)",
                self.path.name,
                method.__name__,
                type(exc).__name__,
                exc,
            )
            return None

    return guarded


class _Reader:
    """Maps one parsed ULog onto a :class:`Log`."""

    def __init__(self, path: Path, parsed: _Parsed) -> None:
        self.path = path
        self.ulog = parsed.ulog
        self.topics: dict[str, dict[int, Topic]] = {}
        for d in self.ulog.data_list:
            if "timestamp" in d.data:
                self.topics.setdefault(d.name, {})[int(d.multi_id)] = d.data
        self.params: dict[str, Any] = {
            str(k): _param_value(v) for k, v in self.ulog.initial_parameters.items()
        }
        # the ones with a usable number, for mapping (a damaged file can hold anything)
        self.numbers: dict[str, float] = {
            k: float(v) for k, v in self.params.items() if isinstance(v, int | float)
        }
        self.stats = PortStats(NAME, bytes=path.stat().st_size)
        self.stats.truncated = int(parsed.truncated)
        self.undulation_m = math.nan
        self.log = Log()

    # -- access

    def topic(self, name: str, multi_id: int = 0) -> Topic | None:
        return self.topics.get(name, {}).get(multi_id)

    def instances(self, name: str) -> list[int]:
        return sorted(self.topics.get(name, {}))

    def meta(self, source: str, time_reference: str, **extra: str) -> dict[str, str]:
        return {
            "protocol": NAME,
            "port": self.path.name,
            "source": source,
            "time_reference": time_reference,
            **extra,
        }

    @staticmethod
    def keep(t_us: I64, *masks: BoolArray) -> BoolArray:
        """Rows with a set time (PortStats.implausible counts those without) and every mask."""
        ok = t_us > 0
        for m in masks:
            ok &= m
        return ok

    # -- IMU

    def imu_kind(self) -> _Kind:
        kind = _Kind()
        sc = self.topic("sensor_combined")
        if sc is not None and _has(sc, "gyro_rad[0]", "accelerometer_m_s2[0]"):
            kind.primary = self.imu_from_combined(sc)
        sel = self.topic("sensor_selection")
        if sel is not None and "accel_device_id" in sel:
            kind.selected = _devices(sel["accel_device_id"])
        covered: set[int] = set()
        for k in self.instances("vehicle_imu"):
            part = self.imu_from_vehicle_imu(self.topics["vehicle_imu"][k], k)
            if part is not None:
                kind.per_sensor.append(part)
                if part.device is not None:
                    covered.add(part.device)
        for k in self.instances("sensor_accel"):
            acc, gyro = self.topic("sensor_accel", k), self.topic("sensor_gyro", k)
            if acc is None or gyro is None or _first(acc, "device_id") in covered:
                continue
            part = self.imu_from_raw(acc, gyro, k)
            if part is not None:
                kind.per_sensor.append(part)
        return kind

    @_tolerant
    def imu_from_combined(self, d: Topic) -> _Part | None:
        t = d["timestamp"].astype(np.int64)
        rel = d["accelerometer_timestamp_relative"].astype(np.int64)
        ok = self.keep(t, rel != _INVALID_RELATIVE)
        gyro, acc = _vec(d, "gyro_rad")[ok], _vec(d, "accelerometer_m_s2")[ok]
        t, rel = t[ok], rel[ok]
        if np.any(rel != 0):  # accelerometer sampled apart from the gyro: resample onto it
            t_acc = t + rel
            order = np.argsort(t_acc, kind="stable")
            acc = _interp_rows(t_acc[order], acc[order], t, _MAX_PAIR_GAP_US)
            good = np.all(np.isfinite(acc), axis=1)
            t, acc, gyro = t[good], acc[good], gyro[good]
        return self.imu_part(
            t, acc, gyro, self.meta("sensor_combined[0]", _T_GYRO), device=None, k=0
        )

    @_tolerant
    def imu_from_vehicle_imu(self, d: Topic, k: int) -> _Part | None:
        t, ref = _sample_time_us(d)
        dt_a = d["delta_angle_dt"].astype(np.float64) * 1e-6
        dt_v = d["delta_velocity_dt"].astype(np.float64) * 1e-6
        ok = self.keep(t, dt_a > 0, dt_v > 0)
        gyro = _vec(d, "delta_angle")[ok] / dt_a[ok, None]
        acc = _vec(d, "delta_velocity")[ok] / dt_v[ok, None]
        device = _first(d, "accel_device_id")
        meta = self.meta(f"vehicle_imu[{k}]", ref, device_id=str(device))
        return self.imu_part(t[ok], acc, gyro, meta, device=device, k=k)

    @_tolerant
    def imu_from_raw(self, acc_d: Topic, gyro_d: Topic, k: int) -> _Part | None:
        t_a, ref = _sample_time_us(acc_d)
        t_g, _ = _sample_time_us(gyro_d)
        ok_a, ok_g = self.keep(t_a), self.keep(t_g)
        order = np.argsort(t_g[ok_g], kind="stable")
        gyro_xyz = _xyz(gyro_d, ("x", "y", "z"))[ok_g][order]
        gyro = _interp_rows(t_g[ok_g][order], gyro_xyz, t_a[ok_a], _MAX_PAIR_GAP_US)
        acc = _xyz(acc_d, ("x", "y", "z"))[ok_a]
        good = np.all(np.isfinite(gyro), axis=1)
        device = _first(acc_d, "device_id")
        meta = self.meta(
            f"sensor_accel[{k}]+sensor_gyro[{k}]",
            ref,
            device_id=str(device),
            note="gyro interpolated onto the accelerometer sample times",
        )
        return self.imu_part(t_a[ok_a][good], acc[good], gyro[good], meta, device=device, k=k)

    @staticmethod
    def imu_part(
        t_us: I64, acc: F64, gyro: F64, meta: dict[str, str], *, device: int | None, k: int
    ) -> _Part | None:
        if len(t_us) == 0:
            return None
        columns: dict[str, AnyArray] = {"t_ns": t_us * 1000}
        for i, axis in enumerate("xyz"):
            columns[f"accel_{axis}_mps2"] = acc[:, i]
        for i, axis in enumerate("xyz"):
            columns[f"gyro_{axis}_radps"] = gyro[:, i]
        return _Part({"imu": columns}, meta, device, k)

    # -- GPS

    def gps_kind(self) -> _Kind:
        kind = _Kind()
        vgp = self.topic("vehicle_gps_position")
        if vgp is not None:
            kind.primary = self.gps_part(vgp, "vehicle_gps_position[0]", None, 0)
            kind.selected = self.gps_selected(vgp)
        for k in self.instances("sensor_gps"):
            d = self.topics["sensor_gps"][k]
            part = self.gps_part(d, f"sensor_gps[{k}]", _first(d, "device_id"), k)
            if part is not None:
                kind.per_sensor.append(part)
        return kind

    @_tolerant
    def gps_selected(self, vgp: Topic) -> set[int] | None:
        if "device_id" in vgp:
            return _devices(vgp["device_id"])
        if "selected" not in vgp:
            return None
        devices: set[int] = set()
        for index in np.unique(vgp["selected"][vgp["timestamp"] > 0]):
            d = self.topic("sensor_gps", int(index))
            device = _first(d, "device_id") if d is not None else None
            if device is None:  # blended, or a receiver that is not logged
                return None
            devices.add(device)
        return devices

    @_tolerant
    def gps_part(self, d: Topic, source: str, device: int | None, k: int) -> _Part | None:
        t, ref = _sample_time_us(d)
        ok = self.keep(t)
        if not ok.any():
            return None
        d = {name: values[ok] for name, values in d.items()}
        fix = _fix_types(d["fix_type"])
        lat, lon, height, height_ref = self.gps_geodetic(d)
        no_fix = fix < FIX_2D
        lat[no_fix], lon[no_fix], height[no_fix] = np.nan, np.nan, np.nan
        eph, epv = _positive_or_nan(d["eph"]), _positive_or_nan(d["epv"])
        t_ns = t[ok] * 1000
        position: dict[str, AnyArray] = {
            "t_ns": t_ns,
            "lat_deg": lat,
            "lon_deg": lon,
            "height_m": height,
            "sigma_n_m": eph,
            "sigma_e_m": eph,
            "sigma_d_m": epv,
            "fix_type": fix,
            "satellites": d["satellites_used"].astype(np.int64),
        }
        velocity = self.gps_velocity(d, t_ns)
        meta = self.meta(source, ref, height_reference=height_ref)
        if device is not None:
            meta["device_id"] = str(device)
        self.gps_time(d, (position, velocity), meta)
        return _Part({"gps_position": position, "gps_velocity": velocity}, meta, device, k)

    def gps_geodetic(self, d: Topic) -> tuple[F64, F64, F64, str]:
        """lat, lon (deg), height (m) and its reference, for either field layout."""
        if "latitude_deg" in d:
            lat, lon = d["latitude_deg"].astype(np.float64), d["longitude_deg"].astype(np.float64)
            msl = d["altitude_msl_m"].astype(np.float64)
            ell = (
                d["altitude_ellipsoid_m"].astype(np.float64)
                if "altitude_ellipsoid_m" in d
                else None
            )
        else:  # int32 1e-7 deg and mm (float fields would already be deg / m)
            lat, lon = _scaled(d["lat"], 1e-7), _scaled(d["lon"], 1e-7)
            msl = _scaled(d["alt"], 1e-3)
            ell = _scaled(d["alt_ellipsoid"], 1e-3) if "alt_ellipsoid" in d else None
        fixed = _fix_types(d["fix_type"]) >= FIX_3D
        if ell is None or not np.any(ell[fixed] != 0):
            return lat, lon, msl, "MSL (the receiver reports no ellipsoidal height)"
        if np.any(fixed) and math.isnan(self.undulation_m):
            self.undulation_m = float(np.median(ell[fixed] - msl[fixed]))
        return lat, lon, ell, "WGS-84 ellipsoid"

    @staticmethod
    def gps_velocity(d: Topic, t_ns: I64) -> dict[str, AnyArray]:
        vel = _xyz(d, ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s"))
        if "vel_ned_valid" in d:
            vel[d["vel_ned_valid"] == 0] = np.nan
        sigma = _positive_or_nan(d["s_variance_m_s"])
        columns: dict[str, AnyArray] = {"t_ns": t_ns}
        for i, axis in enumerate("ned"):
            columns[f"v{axis}_mps"] = vel[:, i]
        for axis in "ned":
            columns[f"sigma_v{axis}_mps"] = sigma
        columns["latency_s"] = np.full(len(t_ns), np.nan)
        return columns

    @staticmethod
    def gps_time(d: Topic, streams: tuple[dict[str, AnyArray], ...], meta: dict[str, str]) -> None:
        utc = d["time_utc_usec"].astype(np.int64) if "time_utc_usec" in d else None
        plausible = utc is not None and np.all((utc >= _GPS_EPOCH_US) & (utc < _YEAR_2200_US))
        gps_ns = _utc_us_to_gps_ns(utc) if utc is not None and plausible else None
        if gps_ns is None:
            meta["sensor_time"] = (
                "omitted: time_utc_usec is not set (or not plausible) on every row"
            )
            return
        for columns in streams:
            columns["sensor_time_ns"] = gps_ns
        meta["sensor_time"] = "GPS time from time_utc_usec (+ GPS−UTC leap seconds)"

    # -- mag

    def mag_kind(self) -> _Kind:
        kind = _Kind()
        vm = self.instances("vehicle_magnetometer")
        per_device = any("device_id" in self.topics["vehicle_magnetometer"][k] for k in vm)
        sc = self.topic("sensor_combined")
        if vm and not per_device:
            kind.primary = self.mag_part(self.topics["vehicle_magnetometer"][vm[0]], vm[0], True)
            sel = self.topic("sensor_selection")
            if sel is not None and "mag_device_id" in sel:
                kind.selected = _devices(sel["mag_device_id"])
        elif sc is not None and _has(sc, "magnetometer_ga[0]", "magnetometer_timestamp_relative"):
            kind.primary = self.mag_from_combined(sc)
        covered: set[int] = set()
        for k in vm if per_device else []:
            part = self.mag_part(self.topics["vehicle_magnetometer"][k], k, True)
            if part is not None:
                kind.per_sensor.append(part)
                if part.device is not None:
                    covered.add(part.device)
        for k in self.instances("sensor_mag"):
            d = self.topics["sensor_mag"][k]
            if _first(d, "device_id") not in covered:
                part = self.mag_part(d, k, False)
                if part is not None:
                    kind.per_sensor.append(part)
        return kind

    @_tolerant
    def mag_part(self, d: Topic, k: int, calibrated: bool) -> _Part | None:
        t, ref = _sample_time_us(d)
        ok = self.keep(t)
        field_ga = _vec(d, "magnetometer_ga") if calibrated else _xyz(d, ("x", "y", "z"))
        topic = "vehicle_magnetometer" if calibrated else "sensor_mag"
        device = _first(d, "device_id")
        meta = self.meta(
            f"{topic}[{k}]",
            ref,
            calibrated="yes (body frame)" if calibrated else "no (raw sensor_mag)",
        )
        if device is not None:
            meta["device_id"] = str(device)
        return _mag_part(t[ok], field_ga[ok], meta, device, k)

    @_tolerant
    def mag_from_combined(self, d: Topic) -> _Part | None:
        t, ga = self.combined_samples(
            d, "magnetometer_timestamp_relative", _vec(d, "magnetometer_ga")
        )
        meta = self.meta(
            "sensor_combined[0].magnetometer_ga", _T_PUBLISHED, calibrated="yes (body frame)"
        )
        meta["time_reference"] = (
            "autopilot boot time (PX4 hrt, timestamp + magnetometer_timestamp_relative)"
        )
        return _mag_part(t, ga, meta, None, 0)

    def combined_samples(self, d: Topic, relative: str, values: F64) -> tuple[I64, F64]:
        """Distinct samples of a slower sensor repeated in every old sensor_combined row."""
        rel = d[relative].astype(np.int64)
        t = d["timestamp"].astype(np.int64)
        ok = self.keep(t, rel != _INVALID_RELATIVE)
        t_sample = (t + rel)[ok]
        _, first = np.unique(t_sample, return_index=True)
        first.sort()
        return t_sample[first], values[ok][first]

    # -- baro

    def baro_kind(self) -> _Kind:
        kind = _Kind()
        air, sc = self.topic("vehicle_air_data"), self.topic("sensor_combined")
        if air is not None and "baro_pressure_pa" in air:
            kind.primary = self.baro_from_air(air)
            if "baro_device_id" in air:
                kind.selected = _devices(air["baro_device_id"])
        elif sc is not None and _has(sc, "baro_alt_meter", "baro_timestamp_relative"):
            kind.primary = self.baro_from_combined(sc)
        for k in self.instances("sensor_baro"):
            part = self.baro_from_sensor(self.topics["sensor_baro"][k], k)
            if part is not None:
                kind.per_sensor.append(part)
        return kind

    @_tolerant
    def baro_from_air(self, d: Topic) -> _Part | None:
        t, ref = _sample_time_us(d)
        ok = self.keep(t)
        temp = d["baro_temp_celcius"].astype(np.float64) if "baro_temp_celcius" in d else None
        meta = self.meta("vehicle_air_data[0]", ref)
        device = _first(d, "baro_device_id")
        if device is not None:
            meta["device_id"] = str(device)
        pressure = d["baro_pressure_pa"].astype(np.float64)
        return _baro_part(
            t[ok], pressure[ok], None if temp is None else temp[ok], meta, device=device, k=0
        )

    @_tolerant
    def baro_from_sensor(self, d: Topic, k: int) -> _Part | None:
        t, ref = _sample_time_us(d)
        ok = self.keep(t)
        pressure = d["pressure"].astype(np.float64)[ok]
        meta = self.meta(f"sensor_baro[{k}]", ref, pressure_unit="Pa")
        if len(pressure) and np.median(pressure) < _HPA_BELOW:
            pressure = pressure * 100.0
            meta["pressure_unit"] = "hPa in the log (PX4 < 1.13), converted"
        device = _first(d, "device_id")
        if device is not None:
            meta["device_id"] = str(device)
        temp = d["temperature"].astype(np.float64)[ok] if "temperature" in d else None
        return _baro_part(t[ok], pressure, temp, meta, device=device, k=k)

    @_tolerant
    def baro_from_combined(self, d: Topic) -> _Part | None:
        values = np.stack(
            [d["baro_alt_meter"].astype(np.float64), d["baro_temp_celcius"].astype(np.float64)], 1
        )
        t, v = self.combined_samples(d, "baro_timestamp_relative", values)
        qnh = self.numbers.get("SENS_BARO_QNH", 1013.25)
        meta = self.meta(
            "sensor_combined[0].baro_alt_meter",
            "autopilot boot time (PX4 hrt, timestamp + baro_timestamp_relative)",
            pressure_source=f"reconstructed from baro_alt_meter with PX4's ISA formula, QNH {qnh} hPa",
        )
        return _baro_part(t, _isa_pressure_pa(v[:, 0], qnh), v[:, 1], meta, device=None, k=0)

    # -- power

    def power(self) -> None:
        """``power[.k]``: ``battery_status[k].current_a`` (−1, "not measured", dropped) and on
        instance 0 the throttle in rows of its own: −``vehicle_thrust_setpoint.xyz[2]``
        (thrust along body −z, normalized 0…1), or before PX4 1.13
        ``actuator_controls_0.control[3]`` (the throttle, 0…1)."""
        throttle = self.throttle()
        for k in self.instances("battery_status") or ([0] if throttle is not None else []):
            parts = [p for p in (self.battery_current(k), throttle if k == 0 else None) if p]
            if not parts:
                continue
            columns = {c: np.concatenate([p[0][c] for p in parts]) for c in parts[0][0]}
            meta = self.meta(", ".join(p[1] for p in parts), _T_PUBLISHED)
            self.add("power", k, columns, meta)

    @_tolerant
    def battery_current(self, k: int) -> tuple[dict[str, AnyArray], str] | None:
        d = self.topic("battery_status", k)
        if d is None or "current_a" not in d:
            return None
        t = d["timestamp"].astype(np.int64)
        current = d["current_a"].astype(np.float64)
        ok = self.keep(t, current != -1.0, np.isfinite(current))
        columns = {"t_ns": t[ok] * 1000, "current_a": current[ok], "throttle": np.full(
            int(ok.sum()), np.nan)}  # fmt: skip
        return (columns, f"battery_status[{k}].current_a") if ok.any() else None

    @_tolerant
    def throttle(self) -> tuple[dict[str, AnyArray], str] | None:
        thrust, controls = self.topic("vehicle_thrust_setpoint"), self.topic("actuator_controls_0")
        if thrust is not None and "xyz[2]" in thrust:
            d, value, source = (
                thrust,
                -thrust["xyz[2]"].astype(np.float64),
                "vehicle_thrust_setpoint[0] −xyz[2]",
            )
        elif controls is not None and "control[3]" in controls:
            d, value, source = (
                controls,
                controls["control[3]"].astype(np.float64),
                "actuator_controls_0[0].control[3]",
            )
        else:
            return None
        t = d["timestamp"].astype(np.int64)
        ok = self.keep(t, np.isfinite(value))
        columns = {"t_ns": t[ok] * 1000, "current_a": np.full(int(ok.sum()), np.nan),
                   "throttle": value[ok]}  # fmt: skip
        return (columns, source) if ok.any() else None

    # -- range sensors

    def range_parts(self) -> dict[str, list[_Part]]:
        out: dict[str, list[_Part]] = {"sonar": [], "radar": []}
        for k in self.instances("distance_sensor"):
            part = self.range_part(self.topics["distance_sensor"][k], k)
            if part is not None:
                out[next(iter(part.columns))].append(part)
        return out

    @_tolerant
    def range_part(self, d: Topic, k: int) -> _Part | None:
        """A downward-facing distance sensor as sonar or radar (None: not downward)."""
        t, ref = _sample_time_us(d)
        down = d["orientation"] == _ROTATION_DOWNWARD_FACING
        ok = self.keep(t, down)
        elsewhere = self.keep(t, ~down)
        if elsewhere.any():
            # nav_tune's range sensors measure height above the terrain: a distance sensor
            # facing elsewhere (obstacle avoidance) is not one, but it is not hidden either
            facing = np.unique(d["orientation"][elsewhere].astype(np.int64)).tolist()
            log_.warning(
                "%s: distance_sensor[%d]: %d samples facing orientation %s, not down (%d): "
                "not used",
                self.path.name,
                k,
                int(elsewhere.sum()),
                "/".join(map(str, facing)),
                _ROTATION_DOWNWARD_FACING,
            )
        if not ok.any():
            return None
        sensor_type = int(np.bincount(d["type"][ok].astype(np.int64)).argmax())
        kind = "radar" if _DISTANCE_SENSOR_TYPES.get(sensor_type) == "radar" else "sonar"
        rng = d["current_distance"].astype(np.float64)[ok]
        valid = (rng >= d["min_distance"][ok]) & (rng <= d["max_distance"][ok])
        if "signal_quality" in d:
            valid &= d["signal_quality"][ok] != 0
        meta = self.meta(
            f"distance_sensor[{k}]",
            ref,
            sensor_type=_DISTANCE_SENSOR_TYPES.get(sensor_type, f"unknown({sensor_type})"),
            orientation="downward facing (ROTATION_DOWNWARD_FACING)",
        )
        device = _first(d, "device_id")
        if device is not None:
            meta["device_id"] = str(device)
        columns = {"t_ns": t[ok] * 1000, "range_m": rng, "valid": valid}
        return _Part({kind: columns}, meta, device, k)

    # -- origin and estimates

    @_tolerant
    def find_origin(self, gps: _Kind) -> tuple[Origin | None, str]:
        lp = self.topic("vehicle_local_position")
        height_fix = 0.0 if math.isnan(self.undulation_m) else self.undulation_m
        if lp is not None and _has(lp, "ref_lat", "ref_lon", "ref_alt", "xy_global", "z_global"):
            geo = _global_rows(lp) & (lp["timestamp"] > 0)
            if geo.any():
                i = int(np.argmax(geo))
                origin = Origin(
                    float(lp["ref_lat"][i]),
                    float(lp["ref_lon"][i]),
                    float(lp["ref_alt"][i]) + height_fix,
                    self.height_datum(),
                )
                return origin, "EKF origin (vehicle_local_position ref_lat/ref_lon/ref_alt)"
        first = gps.primary or (gps.per_sensor[0] if gps.per_sensor else None)
        if first is not None:
            pos = first.columns["gps_position"]
            fixed = np.flatnonzero((pos["fix_type"] >= FIX_3D) & np.isfinite(pos["lat_deg"]))
            if len(fixed):
                i = int(fixed[np.argmin(pos["t_ns"][fixed])])
                datum = (
                    MSL if first.meta.get("height_reference", "").startswith("MSL") else ELLIPSOID
                )
                origin = Origin(
                    float(pos["lat_deg"][i]),
                    float(pos["lon_deg"][i]),
                    float(pos["height_m"][i]),
                    datum,
                )
                return origin, f"first GPS fix of at least 3-D ({first.meta['source']})"
        return None, "none (no EKF origin, no GPS fix)"

    @_tolerant
    def estimate_columns(
        self, lp: Topic | None, att: Topic | None, bias: Callable[[I64], dict[str, F64]] | None
    ) -> tuple[dict[str, AnyArray], dict[str, str]] | None:
        """onboard_estimate columns at the position rows (attitude rows when there is none)."""
        base = lp if lp is not None else att
        if base is None:
            return None
        t, _ = _sample_time_us(base)
        ok = self.keep(t)
        base = {k: v[ok] for k, v in base.items()}
        t = t[ok]
        if len(t) == 0:
            return None
        columns: dict[str, AnyArray] = {"t_ns": t * 1000}
        meta: dict[str, str] = {
            "time_reference": _T_ESTIMATE if "timestamp_sample" in base else _T_PUBLISHED
        }
        meta["position_reference"] = self.estimate_position(
            base if lp is not None else None, columns
        )
        if lp is not None and "lat_deg" not in columns:  # x/y/z about an origin not logged
            meta[ONBOARD_ORIGIN_IS_LOG_ORIGIN] = "false"
            note = "vehicle_local_position x/y/z: no ref_lat/ref_lon with xy_global"
            meta.update(PositionReference(NED_UNSTATED, None, note=note).to_meta())
        if "lat_deg" in columns:
            meta["height_reference"] = self.height_reference()
            note = "vehicle_local_position about its ref_lat/ref_lon/ref_alt (AMSL)"
            meta.update(PositionReference(GEODETIC, self.height_datum(), note=note).to_meta())
        for i, axis in enumerate("ned"):
            v = (
                base[f"v{'xyz'[i]}"].astype(np.float64)
                if lp is not None
                else np.full(len(t), np.nan)
            )
            columns[f"v{axis}_mps"] = v
        q = np.full((len(t), 4), np.nan)
        if att is not None and "q[0]" in att:
            t_att, _ = _sample_time_us(att)
            good = t_att > 0
            order = np.argsort(t_att[good], kind="stable")
            q = _slerp(t_att[good][order], _vec(att, "q", 4)[good][order], t, _MAX_ATTITUDE_GAP_US)
        for i, name in enumerate(("qw", "qx", "qy", "qz")):
            columns[name] = q[:, i]
        if bias is not None:
            columns.update(bias(t))
        return columns, meta

    def estimate_position(self, lp: Topic | None, columns: dict[str, AnyArray]) -> str:
        n = len(columns["t_ns"])
        if lp is None:
            for axis in "ned":
                columns[f"p{axis}_m"] = np.full(n, np.nan)
            return "no position logged (vehicle_attitude only)"
        located = _geolocate(lp, 0.0 if math.isnan(self.undulation_m) else self.undulation_m)
        if located is None or self.log.origin is None:
            columns["pn_m"], columns["pe_m"], columns["pd_m"] = (
                lp["x"].astype(np.float64),
                lp["y"].astype(np.float64),
                lp["z"].astype(np.float64),
            )
            return "the EKF's local frame as logged (the log does not geolocate its origin)"
        columns["lat_deg"], columns["lon_deg"], columns["height_m"] = located
        add_ned(columns, self.log.origin)
        return (
            "NED about the log origin (PX4 local position reprojected; NaN before the EKF origin)"
        )

    def bias_source(self, instance: Callable[[I64], I64]) -> Callable[[I64], dict[str, F64]] | None:
        """Biases of the EKF instance ``instance(t)`` names at each time, from estimator_sensor_bias."""
        sources: dict[int, tuple[I64, F64]] = {}
        for k in self.instances("estimator_sensor_bias"):
            rows = self.bias_rows(k)
            if rows is not None:
                sources[k] = rows
        if not sources:
            return None

        def at(t: I64) -> dict[str, F64]:
            values = np.full((len(t), 6), np.nan)
            which = instance(t)
            for k, (t_src, rows) in sources.items():
                sel = which == k
                values[sel] = _hold(t_src, rows, t[sel])
            return _bias_columns(values)

        return at

    @_tolerant
    def bias_rows(self, k: int) -> tuple[I64, F64] | None:
        d = self.topics["estimator_sensor_bias"][k]
        if not _has(d, "gyro_bias[0]", "accel_bias[0]"):
            return None
        status = self.topic("estimator_status", k)
        for name in ("accel_device_id", "gyro_device_id"):
            if (
                status is not None
                and name in status
                and name in d
                and int(status[name][0]) != int(d[name][0])
            ):
                return None  # cannot tell which EKF instance this bias belongs to
        t, _ = _sample_time_us(d)
        rows = np.concatenate([_vec(d, "gyro_bias"), _vec(d, "accel_bias")], axis=1)
        for name, cols in (("gyro_bias_valid", slice(0, 3)), ("accel_bias_valid", slice(3, 6))):
            if name in d:
                rows[d[name] == 0, cols] = np.nan
        good = t > 0
        order = np.argsort(t[good], kind="stable")
        return t[good][order], rows[good][order]

    def primary_instance(self) -> Callable[[I64], I64]:
        sel = self.topic("estimator_selector_status")
        if sel is None or "primary_instance" not in sel:
            return lambda t: np.zeros(len(t), dtype=np.int64)
        t_sel = sel["timestamp"].astype(np.int64)
        order = np.argsort(t_sel, kind="stable")
        t_sel, primary = t_sel[order], sel["primary_instance"].astype(np.int64)[order]

        def at(t: I64) -> I64:
            i = np.clip(np.searchsorted(t_sel, t, side="right") - 1, 0, len(t_sel) - 1)
            return primary[i]

        return at

    def estimates(self) -> None:
        columns = self.estimate_columns(
            self.topic("vehicle_local_position"),
            self.topic("vehicle_attitude"),
            self.bias_source(self.primary_instance()),
        )
        if columns is not None:
            cols, extra = columns
            meta = self.meta("vehicle_local_position[0]+vehicle_attitude[0]", "", core="selected")
            meta.update(extra)
            self.add("onboard_estimate", 0, cols, meta)
        instances = [
            k
            for k in self.instances("estimator_local_position")
            if self.topic("estimator_attitude", k)
        ]
        if len(instances) < 2:
            return
        for k in instances:
            rows = self.bias_rows(k) if k in self.instances("estimator_sensor_bias") else None
            bias = None if rows is None else _fixed_bias(rows)
            columns = self.estimate_columns(
                self.topic("estimator_local_position", k), self.topic("estimator_attitude", k), bias
            )
            if columns is not None:
                meta = self.meta(
                    f"estimator_local_position[{k}]+estimator_attitude[{k}]", "", core=str(k)
                )
                meta.update(columns[1])
                self.add("onboard_estimate", k + 1, columns[0], meta)

    # -- simulator ground truth

    def truth(self) -> None:
        """PX4 SITL's ground truth as the ``truth`` stream, mapped like the onboard estimate:
        rows at ``vehicle_local_position_groundtruth`` (the simulator's own local frame:
        x/y reprojected with its ref_lat/ref_lon, z below its ref_alt, then NED about the log
        origin with pymap3d), velocity vx/vy/vz (NED, m/s), attitude
        ``vehicle_attitude_groundtruth.q`` (body FRD → NED) slerped onto the rows; without
        the local topic, rows at the attitude topic with NaN position. No biases (a simulator
        has none to report). Frames the log does not pin down are flagged, never guessed:
        a local frame without a global reference → ``ned_origin_is_log_origin`` "false";
        heights more than :data:`HEIGHT_DATUM_TOLERANCE_M` from the GPS's (jMAVSim reports
        its altitude as 0 m while its simulated GPS says 488 m) → ``height_is_log_datum``
        "false", with the offset in ``height_datum``."""
        lp = self.topic("vehicle_local_position_groundtruth")
        att = self.topic("vehicle_attitude_groundtruth")
        columns = self.estimate_columns(lp, att, None)
        if columns is None:
            return
        cols, extra = columns
        source = "+".join(
            f"{name}[0]"
            for name, topic in (
                ("vehicle_local_position_groundtruth", lp),
                ("vehicle_attitude_groundtruth", att),
            )
            if topic is not None
        )
        meta = self.meta(source, "")
        meta.update(extra)
        meta["time_reference"] = (
            "autopilot boot time (PX4 hrt: the simulator state's timestamp_sample where set, "
            "else its publication timestamp)"
        )
        meta["position"] = "the simulator's vehicle origin (PX4 SITL ground truth)"
        if "lat_deg" in cols:
            gps = self.log.streams.get("gps_position")
            offset = height_offset_from_gps_m(cols["t_ns"], cols["height_m"], gps)
            if offset is not None and abs(offset) > HEIGHT_DATUM_TOLERANCE_M:
                meta[HEIGHT_IS_LOG_DATUM] = "false"
                meta["height_datum"] = (
                    f"the simulator's heights sit {offset:+.1f} m from the GPS's: "
                    "not the same height datum"
                )
        meta.update(self.truth_reference(cols, meta).to_meta())
        self.add("truth", 0, cols, meta)

    def truth_reference(self, cols: dict[str, AnyArray], meta: dict[str, str]) -> PositionReference:
        """The ground truth's declared reference: geodetic where its local frame has a global
        reference (heights on a datum the log does not name where they sit off the GPS's),
        else NED about the simulator's own origin."""
        if "lat_deg" not in cols:
            note = "vehicle_local_position_groundtruth without ref_lat/ref_lon"
            return PositionReference(NED_UNSTATED, None, note=note)
        datum = None if meta.get(HEIGHT_IS_LOG_DATUM) == "false" else self.height_datum()
        note = "vehicle_local_position_groundtruth about its ref_lat/ref_lon/ref_alt"
        return PositionReference(GEODETIC, datum, note=note)

    # -- innovations

    def innovations(self) -> Iterator[tuple[dict[str, AnyArray], dict[str, str]]]:
        for k in self.instances("estimator_innovations"):
            yield from self.new_innovations(k) or []
        if not self.instances("estimator_innovations"):
            for k in self.instances("ekf2_innovations"):
                yield from self.old_innovations(k) or []

    @_tolerant
    def new_innovations(self, k: int) -> list[tuple[dict[str, AnyArray], dict[str, str]]]:
        d = self.topics["estimator_innovations"][k]
        var, ratio = (
            self.topic("estimator_innovation_variances", k),
            self.topic("estimator_innovation_test_ratios", k),
        )
        out: list[tuple[dict[str, AnyArray], dict[str, str]]] = []
        t = d["timestamp"].astype(np.int64)
        ok = self.keep(t)
        key = _join_key(d, var, ratio)
        for name in _innovation_fields(d):
            base = name.split("[", 1)[0]
            sensor, comps, unit, scale = _INNOVATIONS[base]
            index = int(name[len(base) + 1 : -1]) if "[" in name else 0
            if not _used(d, var, name):
                continue
            variance = _joined(var, key, name, d)
            columns = {
                "t_ns": t[ok] * 1000,
                "innovation": -d[name].astype(np.float64)[ok] * scale,
                "innovation_variance": variance[ok] * scale**2,
                "test_ratio": _joined(ratio, key, name, d)[ok],
            }
            meta = self.meta(f"estimator_innovations[{k}]", _T_PUBLISHED)
            meta.update(sensor=sensor, component=comps[index], core=str(k), field=name, unit=unit)
            out.append((columns, meta))
        return out

    @_tolerant
    def old_innovations(self, k: int) -> list[tuple[dict[str, AnyArray], dict[str, str]]]:
        d = self.topics["ekf2_innovations"][k]
        t = d["timestamp"].astype(np.int64)
        ok = self.keep(t)
        if not ok.any():
            log_.warning("%s: ekf2_innovations has no timestamps; not used", self.path.name)
            return []
        out: list[tuple[dict[str, AnyArray], dict[str, str]]] = []
        height = _HEIGHT_SOURCES.get(int(self.numbers.get("EKF2_HGT_MODE", -1)), "height")
        for name, var_name, sensor, component, unit, scale in _OLD_INNOVATIONS:
            if name not in d or var_name not in d:
                continue
            variance = d[var_name].astype(np.float64)[ok]
            if not np.any(variance > 0):
                continue
            columns = {
                "t_ns": t[ok] * 1000,
                "innovation": -d[name].astype(np.float64)[ok] * scale,
                "innovation_variance": variance * scale**2,
                "test_ratio": np.full(int(ok.sum()), np.nan),
            }
            meta = self.meta(f"ekf2_innovations[{k}]", _T_PUBLISHED)
            meta.update(
                sensor=height if sensor == "height" else sensor,
                component=component,
                core=str(k),
                field=name,
                unit=unit,
            )
            out.append((columns, meta))
        return out

    # -- assembling

    def add(self, kind: str, n: int, columns: dict[str, AnyArray], meta: dict[str, str]) -> None:
        if kind in ("onboard_estimate", "truth") and all(
            np.all(np.isnan(columns.get(c, np.zeros(1))))
            for c in ("lat_deg", "lon_deg", "height_m")
        ):
            for c in ("lat_deg", "lon_deg", "height_m"):
                columns.pop(c, None)
        self.log.add(sorted_stream(instance_name(kind, n), columns, meta))

    def add_kind(self, kind: _Kind) -> None:
        for n, part in kind.named():
            for stream_kind, columns in part.columns.items():
                if stream_kind == "gps_position":
                    add_ned(columns, self.log.origin)
                self.add(stream_kind, n, columns, dict(part.meta))

    def build(self) -> Log:
        with np.errstate(all="ignore"):  # damaged values may overflow; they stay inf/NaN
            return self._build()

    def _build(self) -> Log:
        gps = self.gps_kind()  # first: it finds the undulation the origin needs
        self.log.origin, origin_source = self.find_origin(gps) or (None, "none (unreadable)")
        for kind in (self.imu_kind(), gps, self.mag_kind(), self.baro_kind()):
            self.add_kind(kind)
        self.power()
        ranges = self.range_parts()
        for stream_kind, parts in ranges.items():
            for n, part in enumerate(parts):
                self.add(stream_kind, n, part.columns[stream_kind], part.meta)
        self.estimates()
        self.truth()
        for n, (columns, meta) in enumerate(self.innovations()):
            self.add("onboard_innovation", n, columns, meta)
        self.vehicle_facts(has_radar_only=bool(ranges["radar"]) and not ranges["sonar"])
        self.records(origin_source)
        self.port_stats()
        self.warn()
        return self.log

    # -- records

    def vehicle_facts(self, has_radar_only: bool) -> None:
        p = self.numbers
        group = None if p.get("SYS_MC_EST_GROUP") is None else int(p["SYS_MC_EST_GROUP"])
        ekf2 = group is None or group == 2
        info = self.ulog.msg_info_dict
        autopilot: dict[str, Any] = {
            "type": "PX4",
            "firmware": _firmware(self.ulog),
            "filter": "EKF2"
            if ekf2
            else _ESTIMATOR_GROUPS.get(group or 0, f"SYS_MC_EST_GROUP {group}"),
        }
        for key in _AUTOPILOT_INFO:
            value = _json_scalar(info.get(key))
            if value is not None:
                autopilot[key] = value
        facts: dict[str, Any] = {vf.AUTOPILOT: autopilot}
        if ekf2:
            facts.update(_ekf2_facts(p, has_radar_only))
        self.log.vehicle = facts

    def records(self, origin_source: str) -> None:
        u = self.ulog
        self.log.metadata[vf.PARAMETERS_RECORD] = {k: v for k, v in sorted(self.params.items())}
        self.log.metadata["ulog"] = {
            "file": self.path.name,
            "start_timestamp_us": int(u.start_timestamp),
            "last_timestamp_us": int(u.last_timestamp),
            "info": {
                str(k): _json_scalar(v)
                for k, v in u.msg_info_dict.items()
                if _json_scalar(v) is not None
            },
            "dropouts": len(u.dropouts),
            "dropout_total_ms": int(sum(int(d.duration) for d in u.dropouts)),
            "file_corruption": bool(u.file_corruption),
            "truncated": bool(self.stats.truncated),
            "appended_data": bool(u.has_data_appended),
            "changed_parameters": [
                [int(t) * 1e-6, str(name), _param_value(value)]
                for t, name, value in u.changed_parameters
            ],
            "logged_messages": len(u.logged_messages),
            "origin_source": origin_source,
            "height_reference": self.height_reference(),
            "undulation_m": None if math.isnan(self.undulation_m) else self.undulation_m,
        }

    def height_datum(self) -> str:
        """The datum of the origin's and the estimate's heights: the ellipsoid where the
        log gives the GPS undulation to raise PX4's AMSL heights by, else MSL."""
        return MSL if math.isnan(self.undulation_m) else ELLIPSOID

    def height_reference(self) -> str:
        """What the origin's and the estimate's heights are above."""
        if math.isnan(self.undulation_m):
            return "MSL (the log gives no ellipsoidal height to relate PX4's AMSL heights to)"
        return "WGS-84 ellipsoid (PX4 AMSL heights + the GPS undulation alt_ellipsoid - alt)"

    def port_stats(self) -> None:
        for d in self.ulog.data_list:
            t = d.data.get("timestamp")
            self.stats.count(d.name, 0 if t is None else len(t))
            self.stats.implausible += 0 if t is None else int(np.count_nonzero(t == 0))
        self.stats.frames = sum(self.stats.messages.values())
        self.log.ports[self.path.name] = self.stats

    def warn(self) -> None:
        u = self.ulog
        name = self.path.name
        if self.stats.truncated:
            log_.warning(
                "%s: the file ends inside a message (truncated); kept what precedes it", name
            )
        if u.file_corruption:
            log_.warning("%s: corrupted data found; kept every message pyulog could read", name)
        if u.dropouts:
            total = sum(int(d.duration) for d in u.dropouts)
            log_.warning(
                "%s: %d logging dropouts, %d ms of data lost", name, len(u.dropouts), total
            )
        if not u.data_list:
            log_.warning("%s: no data messages", name)


# --------------------------------------------------------------------------- module helpers


def _firmware(ulog: Any) -> str:
    """``v1.11.2`` (+ " dev"/" alpha"/… unless a release) from ``ver_sw_release``, else the git
    hash."""
    try:
        version = ulog.get_version_info()
    except TypeError:  # a damaged ver_sw_release that is not an integer
        version = None
    if version is None or version[:3] == (0, 0, 0):
        return str(ulog.msg_info_dict.get("ver_sw", "unknown"))
    major, minor, patch, kind = version
    label = next(n for limit, n in _RELEASE_TYPES if kind >= limit)
    return f"v{major}.{minor}.{patch}" + (f" {label}" if label else "")


def _devices(ids: AnyArray) -> set[int] | None:
    """The device ids named (0 is "no device"); None when none is."""
    found = {int(v) for v in np.unique(ids) if v != 0}
    return found or None


def _scaled(values: AnyArray, scale: float) -> F64:
    """Integer fields in fixed point (1e-7 deg, mm) scaled; float fields are already SI."""
    v = values.astype(np.float64)
    return v * scale if np.issubdtype(values.dtype, np.integer) else v


def _fix_types(px4: AnyArray) -> I64:
    """PX4 fix type → MAVLink GPS_FIX_TYPE (0/1 and 8 "extrapolated": no fix)."""
    f = px4.astype(np.int64)
    return np.where((f <= 1) | (f >= 8), FIX_NONE, f)


def _global_rows(lp: Topic) -> BoolArray:
    ref_ok = np.isfinite(lp["ref_lat"]) & np.isfinite(lp["ref_lon"]) & np.isfinite(lp["ref_alt"])
    return np.asarray((lp["xy_global"] != 0) & (lp["z_global"] != 0) & ref_ok, dtype=np.bool_)


def _geolocate(lp: Topic, undulation_m: float) -> tuple[F64, F64, F64] | None:
    """lat, lon, height (m, ellipsoid when the undulation is known) of each local position row."""
    if not _has(lp, "ref_lat", "ref_lon", "ref_alt", "xy_global", "z_global"):
        return None
    geo = _global_rows(lp)
    if not geo.any():
        return None
    ref = np.stack([lp[k].astype(np.float64) for k in ("ref_lat", "ref_lon", "ref_alt")], axis=1)
    ref[~geo] = np.nan
    counters = [lp[c].astype(np.int64) for c in ("xy_reset_counter", "z_reset_counter") if c in lp]
    segment = np.zeros(len(geo), dtype=np.int64)
    for c in counters:
        segment += np.concatenate([[0], np.cumsum(np.diff(c) != 0)])
    for s in np.unique(segment[geo]):
        rows = segment == s
        ref[rows & ~geo] = ref[int(np.argmax(rows & geo))]
    lat, lon = _reproject(
        lp["x"].astype(np.float64), lp["y"].astype(np.float64), ref[:, 0], ref[:, 1]
    )
    height = ref[:, 2] - lp["z"].astype(np.float64) + undulation_m
    return lat, lon, height


def _bias_columns(values: F64) -> dict[str, F64]:
    """Bias columns from (rows, 6) gyro x/y/z, accel x/y/z."""
    out: dict[str, F64] = {}
    for i, axis in enumerate("xyz"):
        out[f"accel_bias_{axis}_mps2"] = values[:, 3 + i]
    for i, axis in enumerate("xyz"):
        out[f"gyro_bias_{axis}_radps"] = values[:, i]
    return out


def _fixed_bias(rows: tuple[I64, F64]) -> Callable[[I64], dict[str, F64]]:
    """Biases of one EKF instance, held from its latest sample."""
    t_src, values = rows
    return lambda t: _bias_columns(_hold(t_src, values, t))


def _mag_part(
    t_us: I64, field_ga: F64, meta: dict[str, str], device: int | None, k: int
) -> _Part | None:
    if len(t_us) == 0:
        return None
    columns: dict[str, AnyArray] = {"t_ns": t_us * 1000}
    for i, axis in enumerate("xyz"):
        columns[f"mag_{axis}_t"] = field_ga[:, i] * _GAUSS_TO_T
    return _Part({"mag": columns}, meta, device, k)


def _baro_part(
    t_us: I64,
    pressure_pa: F64,
    temperature_c: F64 | None,
    meta: dict[str, str],
    *,
    device: int | None,
    k: int,
) -> _Part | None:
    if len(t_us) == 0:
        return None
    temp = np.full(len(t_us), np.nan) if temperature_c is None else temperature_c
    columns: dict[str, AnyArray] = {
        "t_ns": t_us * 1000,
        "pressure_pa": pressure_pa,
        "temperature_c": temp,
    }
    return _Part({"baro": columns}, meta, device, k)


def _innovation_fields(d: Topic) -> list[str]:
    return [n for n in d if n.split("[", 1)[0] in _INNOVATIONS]


def _join_key(d: Topic, *others: Topic | None) -> str:
    """``timestamp_sample`` when every topic logs it, else ``timestamp``."""
    present = [o for o in (d, *others) if o is not None]
    return "timestamp_sample" if all("timestamp_sample" in o for o in present) else "timestamp"


def _joined(other: Topic | None, key: str, name: str, d: Topic) -> F64:
    if other is None or name not in other:
        return np.full(len(d["timestamp"]), np.nan)
    return _join(
        other[key].astype(np.int64), other[name].astype(np.float64), d[key].astype(np.int64)
    )


def _used(d: Topic, var: Topic | None, name: str) -> bool:
    """The filter fused this component: some variance > 0 (or, without variances, some
    innovation ≠ 0)."""
    if var is not None and name in var:
        return bool(np.any(var[name] > 0))
    return bool(np.any(d[name] != 0))


def _ekf2_facts(p: Mapping[str, Any], radar_only: bool) -> dict[str, Any]:
    facts: dict[str, Any] = {}
    range_key = vf.RADAR_POSITION_M if radar_only else vf.SONAR_POSITION_M
    for prefix, key in (
        ("EKF2_GPS_POS_", vf.GPS_ANTENNA_POSITION_M),
        ("EKF2_IMU_POS_", vf.IMU_POSITION_M),
        ("EKF2_RNG_POS_", range_key),
    ):
        xyz = [p.get(prefix + a) for a in "XYZ"]
        if all(v is not None for v in xyz):
            facts[key] = [float(v) for v in xyz]  # type: ignore[arg-type]
    if "EKF2_GPS_DELAY" in p:
        facts[vf.GPS_DELAY_S] = float(p["EKF2_GPS_DELAY"]) * 1e-3
    # EKF2_HGT_REF (PX4 1.14+) replaced EKF2_HGT_MODE; both number the sources alike.
    for name in ("EKF2_HGT_REF", "EKF2_HGT_MODE"):
        if name in p:
            facts[vf.HEIGHT_SOURCE] = _HEIGHT_SOURCES.get(int(p[name]), "height")
            break
    noise = {
        key: float(p[name]) * scale for name, (key, scale) in _NOISE_PARAMETERS.items() if name in p
    }
    if noise:
        facts[vf.FILTER_NOISE] = noise
    return facts


def read(path: Path, advance: Advance) -> Log:
    """Read a PX4 ULog file into a normalized :class:`Log` (see the module docstring)."""
    parsed = _parse(path, advance)
    for note in parsed.notes:
        log_.warning("%s: pyulog: %s", path.name, note)
    return _Reader(path, parsed).build()


register(
    LogFormatSpec(
        name=NAME,
        description="PX4 ULog (.ulg), read with pyulog",
        sniff=sniff,
        read=read,
        label="PX4 ULog .ulg",
    )
)
