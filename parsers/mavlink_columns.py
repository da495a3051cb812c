"""Bulk decode of the MAVLink messages nav_tune maps: all verified frames of a buffer
at once, into :class:`~nav_tune.parsers.records.Columns`, without a Python object per
message.

* Layouts are generated from pymavlink's own dialect classes (``ordered_fieldnames``,
  ``array_lengths``, the ``unpacker``'s struct format and size): one NumPy structured
  dtype per mapped message id, checked against ``fieldtypes`` at import. Nothing about a
  message's wire layout is typed here.
* Headers are read with NumPy fancy indexing at the frames' starts (the C++ scan,
  :func:`nav_tune._native.scan_mavlink`, has already checked framing and the X.25 CRC with
  CRC_EXTRA); each payload is copied into a zeroed row of its message's size, which is
  MAVLink 2's zero-truncation undone (and what pymavlink's ``decode`` does); bytes past
  the message's size are ignored, as ``decode`` ignores them.
* The mapping onto records (:func:`decode_columns`) is written out per message with
  NumPy, rule for rule as :func:`nav_tune.parsers.mavlink.records_from_message` maps one
  pymavlink message (that per-message mapping stays the reference: the tests compare the
  two on random messages and on every shared capture). Hand-written because no library
  maps MAVLink onto nav_tune's records. Arithmetic is in float64 in the same order as the
  per-message code, so values are bit-identical; the few trigonometric values (GPS
  course, Euler angles) use :mod:`math` per row, because NumPy's vectorised ``sin``/``cos``
  may differ from the C library's by an ulp.
* Stream ownership (:class:`~nav_tune.parsers.mavlink.MavlinkState`) is sequential by
  nature; a stream asked for by one source only (the usual case) is claimed with array
  operations, and only streams two sources ask for in the same batch are claimed row by
  row, in frame order.

Frames of messages that are not mapped are left to the caller (pymavlink).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pymavlink.dialects.v20 import ardupilotmega as dialect

from nav_tune.parsers.records import (
    BaroSample,
    Columns,
    GpsPosition,
    GpsVelocity,
    ImuSample,
    MagSample,
    NavState,
    PowerSample,
    RadarRange,
    Record,
    SonarRange,
)

Array = npt.NDArray[Any]
IntArray = npt.NDArray[np.int64]

GRAVITY_MSS = 9.80665  # m/s² per g, as ArduPilot's GRAVITY_MSS and MAVLink's mG unit
GAUSS_T = 1e-4  # T per gauss
UINT16_MAX = 0xFFFF
_IMU_BITS = 0x3F  # HIGHRES_IMU_UPDATED_XACC … ZGYRO
_MAG_BITS = 0x1C0  # HIGHRES_IMU_UPDATED_XMAG … ZMAG
_PRESS_BIT = 0x200  # HIGHRES_IMU_UPDATED_ABS_PRESSURE
_TEMP_BIT = 0x1000  # HIGHRES_IMU_UPDATED_TEMPERATURE
_SIGNAL_INVALID = 1  # DISTANCE_SENSOR.signal_quality: "1 = invalid signal"
_SQRT2 = math.sqrt(2.0)
# time_usec × 1000 no longer fits an int64 beyond this (µs).
_USEC_INT64 = (2**63 - 1) // 1000

HEIGHT_MSL_GPS = "MSL, not ellipsoidal, where GPS_RAW_INT/GPS2_RAW had no alt_ellipsoid"
HEIGHT_MSL_ESTIMATE = "MSL, not ellipsoidal (GLOBAL_POSITION_INT.alt)"
LOCAL_ORIGIN = "pn/pe/pd about the autopilot's EKF origin (LOCAL_POSITION_NED), not the log origin"

# ------------------------------------------------------------------ generated layouts

# struct format character → NumPy little-endian type (MAVLink is little-endian).
_NUMPY_OF_STRUCT = {
    "Q": "<u8",
    "q": "<i8",
    "I": "<u4",
    "i": "<i4",
    "H": "<u2",
    "h": "<i2",
    "B": "u1",
    "b": "i1",
    "f": "<f4",
    "d": "<f8",
    "c": "S1",
}
_C_OF_NUMPY = {
    "<u8": "uint64_t",
    "<i8": "int64_t",
    "<u4": "uint32_t",
    "<i4": "int32_t",
    "<u2": "uint16_t",
    "<i2": "int16_t",
    "u1": "uint8_t",
    "i1": "int8_t",
    "<f4": "float",
    "<f8": "double",
}


def payload_dtype(cls: Any) -> np.dtype[Any]:
    """The NumPy structured dtype of pymavlink message class ``cls``'s full payload, from
    its generated attributes (wire order, array lengths, struct format)."""
    tokens = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<"))
    names = list(cls.ordered_fieldnames)
    formats: list[Any] = []
    offsets: list[int] = []
    offset = 0
    if len(tokens) != len(names):
        raise ValueError(f"{cls.msgname}: {len(tokens)} struct fields for {len(names)} names")
    for (count, char), name, length in zip(tokens, names, cls.array_lengths, strict=True):
        n = int(count) if count else 1
        if char == "s":  # char[n]: one string
            fmt: Any = f"S{n}"
        else:
            base = _NUMPY_OF_STRUCT[char]
            fmt = (base, (n,)) if n > 1 else base
            if (length or 1) != n:
                raise ValueError(f"{cls.msgname}.{name}: array of {length}, struct count {n}")
            wanted = cls.fieldtypes[cls.fieldnames.index(name)]
            if base in _C_OF_NUMPY and _C_OF_NUMPY[base] != wanted:
                raise ValueError(f"{cls.msgname}.{name}: {wanted} is not {base}")
        formats.append(fmt)
        offsets.append(offset)
        offset += np.dtype(fmt).itemsize
    dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets})
    if dtype.itemsize != cls.unpacker.size:
        raise ValueError(
            f"{cls.msgname}: dtype {dtype.itemsize} bytes, pymavlink {cls.unpacker.size}"
        )
    return dtype


@dataclass(frozen=True)
class _Message:
    """One mapped message: its pymavlink class, payload dtype and mapping function."""

    cls: Any
    dtype: np.dtype[Any]
    mapper: Callable[[_Rows], None]


# ------------------------------------------------------------------ one message's rows


@dataclass
class _Rows:
    """The frames of one message id in a batch and what mapping them produced.

    ``p`` holds the payloads (structured array), ``frame`` each row's index among the
    batch's frames, ``t_ns`` the host times, ``system``/``component`` the sources.
    Mappers append :class:`_Part` candidates and mark implausible rows in ``bad``.
    """

    name: str
    p: Array
    frame: IntArray
    t_ns: IntArray
    system: IntArray
    component: IntArray
    bad: npt.NDArray[np.bool_] = field(init=False)
    parts: list[_Part] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.bad = np.zeros(len(self.p), dtype=bool)

    def has(self, name: str) -> bool:
        names = self.p.dtype.names
        return names is not None and name in names

    def get(self, name: str, default: int = 0) -> Array:
        """A field the dialect may lack (an extension or ``id``): ``default`` on every row."""
        if self.has(name):
            return self.p[name]
        return np.full(len(self.p), default, dtype=np.int64)

    def f64(self, *names: str) -> list[npt.NDArray[np.float64]]:
        """Fields as float64 (exact for every MAVLink number type; NaN stays NaN)."""
        with np.errstate(invalid="ignore"):  # a signalling NaN is quietened, as by struct
            return [self.p[n].astype(np.float64) for n in names]

    def part(
        self,
        record_type: type[Record],
        rows: npt.NDArray[np.bool_] | None,
        *,
        part: str,
        order: int,
        family: str,
        instance: Array | int,
        meta: tuple[str, str] | None = None,
        meta_rows: npt.NDArray[np.bool_] | None = None,
        **columns: Array,
    ) -> None:
        """Candidate records of ``record_type`` from the ``rows`` (None: all) that are
        plausible, for stream (``part``, ``instance``); ``order``: their place among the
        message's records; ``family``: the message family owning a stream; ``meta``: the
        stream metadata they imply (on ``meta_rows`` only, when given); ``columns``: the
        record fields (one value per row)."""
        n = len(self.p)
        self.parts.append(
            _Part(
                part,
                order,
                family,
                np.ones(n, dtype=bool) if rows is None else rows,
                record_type,
                np.broadcast_to(np.asarray(instance, dtype=np.int64), (n,)),
                meta,
                meta_rows,
                columns,
                self,
            )
        )


@dataclass
class _Part:
    part: str
    order: int  # the part's place among its message's records
    family: str
    rows: npt.NDArray[np.bool_]
    record_type: type[Record]
    instance: IntArray
    meta: tuple[str, str] | None
    meta_rows: npt.NDArray[np.bool_] | None  # None: every row's meta (when ``meta`` is set)
    columns: dict[str, Array]
    of: _Rows


def _finite_sum(*values: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    """Rows whose left-to-right sum is finite (as ``math.isfinite(sum(values))``)."""
    with np.errstate(all="ignore"):
        total = values[0].copy()
        for v in values[1:]:
            total = total + v
    return np.isfinite(total)


def _usec(rows: _Rows) -> Array:
    """``time_usec`` in ns; beyond int64 ns (after the year 2262) the row is implausible."""
    t = rows.p["time_usec"]
    late = t > _USEC_INT64
    rows.bad |= late
    return np.where(late, 0, t).astype(np.int64) * 1000


def _boot_ms(rows: _Rows) -> Array:
    return rows.p["time_boot_ms"].astype(np.int64) * 1_000_000


def _pressure_ok(pa: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    with np.errstate(invalid="ignore"):
        return np.isfinite(pa) & (pa > 0.0)


def _latlon(rows: _Rows) -> tuple[Array, Array]:
    lat = rows.p["lat"].astype(np.float64) / 1e7
    lon = rows.p["lon"].astype(np.float64) / 1e7
    rows.bad |= (np.abs(lat) > 90.0) | (np.abs(lon) > 180.0)
    return lat, lon


def _accuracy(mm: Array) -> Array:
    v = mm.astype(np.float64)
    return np.where(v > 0, v / 1000.0, np.nan)


def _highres_imu(r: _Rows) -> None:
    bits = r.p["fields_updated"].astype(np.int64)
    inst = r.get("id").astype(np.int64)
    ts = _usec(r)
    t = r.t_ns
    imu_rows = bits & _IMU_BITS == _IMU_BITS
    ax, ay, az, gx, gy, gz = r.f64("xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro")
    r.bad |= imu_rows & ~_finite_sum(ax, ay, az, gx, gy, gz)
    r.part(
        ImuSample,
        imu_rows,
        part="imu",
        order=0,
        family="HIGHRES_IMU",
        instance=inst,
        t_ns=t,
        accel_x_mps2=ax,
        accel_y_mps2=ay,
        accel_z_mps2=az,
        gyro_x_radps=gx,
        gyro_y_radps=gy,
        gyro_z_radps=gz,
        sensor_time_ns=ts,
    )
    mag_rows = bits & _MAG_BITS == _MAG_BITS
    mx, my, mz = (v * GAUSS_T for v in r.f64("xmag", "ymag", "zmag"))
    r.bad |= mag_rows & ~_finite_sum(mx, my, mz)
    r.part(
        MagSample,
        mag_rows,
        part="mag",
        order=1,
        family="HIGHRES_IMU",
        instance=inst,
        t_ns=t,
        mag_x_t=mx,
        mag_y_t=my,
        mag_z_t=mz,
        sensor_time_ns=ts,
    )
    baro_rows = (bits & _PRESS_BIT) != 0
    (hpa,) = r.f64("abs_pressure")
    pressure = hpa * 100.0
    r.bad |= baro_rows & ~_pressure_ok(pressure)
    (temperature,) = r.f64("temperature")
    temperature = np.where((bits & _TEMP_BIT) != 0, temperature, np.nan)
    r.part(
        BaroSample,
        baro_rows,
        part="baro",
        order=2,
        family="HIGHRES_IMU",
        instance=inst,
        t_ns=t,
        pressure_pa=pressure,
        temperature_c=temperature,
        sensor_time_ns=ts,
    )


_SCALED_IMU_INSTANCE = {"SCALED_IMU": 0, "SCALED_IMU2": 1, "SCALED_IMU3": 2}


def _scaled_imu(r: _Rows) -> None:
    if r.name == "RAW_IMU":
        family, inst, ts = "RAW_IMU", r.get("id").astype(np.int64), _usec(r)
    else:
        family, ts = "SCALED_IMU", _boot_ms(r)
        inst = r.get("id", _SCALED_IMU_INSTANCE[r.name]).astype(np.int64)
    ax, ay, az = (v * GRAVITY_MSS / 1000.0 for v in r.f64("xacc", "yacc", "zacc"))
    gx, gy, gz = (v / 1000.0 for v in r.f64("xgyro", "ygyro", "zgyro"))
    r.part(
        ImuSample,
        None,
        part="imu",
        order=0,
        family=family,
        instance=inst,
        t_ns=r.t_ns,
        accel_x_mps2=ax,
        accel_y_mps2=ay,
        accel_z_mps2=az,
        gyro_x_radps=gx,
        gyro_y_radps=gy,
        gyro_z_radps=gz,
        sensor_time_ns=ts,
    )
    mx, my, mz = r.f64("xmag", "ymag", "zmag")
    compass = (mx != 0) | (my != 0) | (mz != 0)  # (0, 0, 0): no compass
    r.part(
        MagSample,
        compass,
        part="mag",
        order=1,
        family=family,
        instance=inst,
        t_ns=r.t_ns,
        mag_x_t=mx / 1e7,
        mag_y_t=my / 1e7,
        mag_z_t=mz / 1e7,
        sensor_time_ns=ts,
    )


def _per_row(fn: Callable[[float], float], values: Array) -> npt.NDArray[np.float64]:
    return np.array([fn(v) for v in values.tolist()], dtype=np.float64)


def _gps_raw(r: _Rows) -> None:
    inst = 1 if r.name == "GPS2_RAW" else 0
    lat, lon = _latlon(r)
    ellipsoid = r.get("alt_ellipsoid").astype(np.int64)
    height = np.where(ellipsoid != 0, ellipsoid, r.p["alt"].astype(np.int64)) / 1000.0
    sigma_h = _accuracy(r.get("h_acc")) / _SQRT2
    sats = r.p["satellites_visible"].astype(np.int64)
    fix = r.p["fix_type"].astype(np.int64)
    ts = _usec(r)
    r.part(
        GpsPosition,
        None,
        part="gps",
        order=0,
        family=r.name,
        instance=inst,
        meta=("gps_height_reference", HEIGHT_MSL_GPS),
        meta_rows=ellipsoid == 0,
        t_ns=r.t_ns,
        lat_deg=lat,
        lon_deg=lon,
        height_m=height,
        sigma_n_m=sigma_h,
        sigma_e_m=sigma_h,
        sigma_d_m=_accuracy(r.get("v_acc")),
        fix_type=fix,
        satellites=np.where(sats == 255, -1, sats),
        sensor_time_ns=ts,
    )
    vel, cog = r.p["vel"].astype(np.int64), r.p["cog"].astype(np.int64)
    moving = (fix >= 2) & (vel != UINT16_MAX) & (cog != UINT16_MAX)
    speed = vel / 100.0
    course = _per_row(math.radians, cog[moving] / 100.0)
    vn = np.full(len(vel), np.nan)
    ve = np.full(len(vel), np.nan)
    vn[moving] = speed[moving] * _per_row(math.cos, course)
    ve[moving] = speed[moving] * _per_row(math.sin, course)
    sigma_v = _accuracy(r.get("vel_acc"))
    r.part(
        GpsVelocity,
        moving,
        part="gps",
        order=1,
        family=r.name,
        instance=inst,
        t_ns=r.t_ns,
        vn_mps=vn,
        ve_mps=ve,
        vd_mps=np.full(len(vel), np.nan),
        sigma_vn_mps=sigma_v,
        sigma_ve_mps=sigma_v,
        sensor_time_ns=ts,
    )


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """Hamilton quaternion (w, x, y, z), body→NED, of ZYX Euler angles (rad):
    q = q_z(yaw)·q_y(pitch)·q_x(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _attitude(r: _Rows) -> None:
    roll, pitch, yaw = r.f64("roll", "pitch", "yaw")
    ok = _finite_sum(roll, pitch, yaw)
    r.bad |= ~ok
    q = np.full((len(roll), 4), np.nan)
    angles = zip(roll[ok].tolist(), pitch[ok].tolist(), yaw[ok].tolist(), strict=True)
    if ok.any():
        q[ok] = [euler_to_quaternion(*a) for a in angles]
    r.part(
        NavState,
        None,
        part="attitude",
        order=0,
        family="ATTITUDE",
        instance=0,
        t_ns=r.t_ns,
        qw=q[:, 0],
        qx=q[:, 1],
        qy=q[:, 2],
        qz=q[:, 3],
        sensor_time_ns=_boot_ms(r),
    )


def _attitude_quaternion(r: _Rows) -> None:
    q1, q2, q3, q4 = r.f64("q1", "q2", "q3", "q4")
    r.bad |= ~_finite_sum(q1, q2, q3, q4)
    with np.errstate(all="ignore"):
        norm = np.sqrt(q1 * q1 + q2 * q2 + q3 * q3 + q4 * q4)
        r.bad |= np.abs(norm - 1.0) > 0.01
    r.part(
        NavState,
        None,
        part="attitude",
        order=0,
        family="ATTITUDE_QUATERNION",
        instance=0,
        t_ns=r.t_ns,
        qw=q1,
        qx=q2,
        qy=q3,
        qz=q4,
        sensor_time_ns=_boot_ms(r),
    )


def _local_position(r: _Rows) -> None:
    x, y, z, vx, vy, vz = r.f64("x", "y", "z", "vx", "vy", "vz")
    r.bad |= ~_finite_sum(x, y, z, vx, vy, vz)
    r.part(
        NavState,
        None,
        part="local_position",
        order=0,
        family="LOCAL_POSITION_NED",
        instance=0,
        meta=("onboard_estimate_ned_origin", LOCAL_ORIGIN),
        t_ns=r.t_ns,
        pn_m=x,
        pe_m=y,
        pd_m=z,
        vn_mps=vx,
        ve_mps=vy,
        vd_mps=vz,
        sensor_time_ns=_boot_ms(r),
    )


def _global_position(r: _Rows) -> None:
    known = (r.p["lat"] != 0) | (r.p["lon"] != 0)  # (0, 0): no position yet
    lat, lon = _latlon(r)
    r.bad &= known  # a row without a position is not checked
    vn, ve, vd = (v / 100.0 for v in r.f64("vx", "vy", "vz"))
    r.part(
        NavState,
        known,
        part="global_position",
        order=0,
        family="GLOBAL_POSITION_INT",
        instance=0,
        meta=("onboard_estimate_height_reference", HEIGHT_MSL_ESTIMATE),
        t_ns=r.t_ns,
        lat_deg=lat,
        lon_deg=lon,
        height_m=r.p["alt"].astype(np.int64) / 1000.0,
        vn_mps=vn,
        ve_mps=ve,
        vd_mps=vd,
        sensor_time_ns=_boot_ms(r),
    )


_PRESSURE_INSTANCE = {"SCALED_PRESSURE": 0, "SCALED_PRESSURE2": 1, "SCALED_PRESSURE3": 2}


def _scaled_pressure(r: _Rows) -> None:
    (hpa,) = r.f64("press_abs")
    pressure = hpa * 100.0
    r.bad |= ~_pressure_ok(pressure)
    temperature = r.p["temperature"].astype(np.int64) / 100.0
    r.part(
        BaroSample,
        None,
        part="baro",
        order=0,
        family="SCALED_PRESSURE",
        instance=_PRESSURE_INSTANCE[r.name],
        t_ns=r.t_ns,
        pressure_pa=pressure,
        temperature_c=temperature,
        sensor_time_ns=_boot_ms(r),
    )


def _distance_sensor(r: _Rows) -> None:
    radar = r.p["type"].astype(np.int64) == dialect.MAV_DISTANCE_SENSOR_RADAR
    d = r.p["current_distance"].astype(np.int64)
    valid = (r.p["min_distance"] <= d) & (d <= r.p["max_distance"])
    valid &= r.get("signal_quality").astype(np.int64) != _SIGNAL_INVALID
    inst = r.p["id"].astype(np.int64)
    for is_radar, cls, part in ((True, RadarRange, "radar"), (False, SonarRange, "sonar")):
        r.part(
            cls,
            radar == is_radar,
            part=part,
            order=0,
            family="DISTANCE_SENSOR",
            instance=inst,
            t_ns=r.t_ns,
            range_m=d / 100.0,
            valid=valid,
            sensor_time_ns=_boot_ms(r),
        )


def _battery_current(r: _Rows) -> None:
    centiamps = r.p["current_battery"].astype(np.int64)
    battery = r.name == "BATTERY_STATUS"
    r.part(
        PowerSample,
        centiamps != -1,  # "-1: autopilot does not measure the current"
        part="battery",
        order=0,
        family=r.name,
        instance=r.get("id").astype(np.int64) if battery else 0,
        t_ns=r.t_ns,
        current_a=centiamps / 100.0,
        throttle=np.full(len(r.p), np.nan),
    )


def _vfr_hud(r: _Rows) -> None:
    percent = r.p["throttle"].astype(np.int64)
    r.bad |= percent > 100
    r.part(
        PowerSample,
        None,
        part="throttle",
        order=0,
        family="VFR_HUD",
        instance=0,
        t_ns=r.t_ns,
        current_a=np.full(len(r.p), np.nan),
        throttle=percent / 100.0,
    )


MAPPERS: dict[str, Callable[[_Rows], None]] = {
    "HIGHRES_IMU": _highres_imu,
    "SCALED_IMU": _scaled_imu,
    "SCALED_IMU2": _scaled_imu,
    "SCALED_IMU3": _scaled_imu,
    "RAW_IMU": _scaled_imu,
    "GPS_RAW_INT": _gps_raw,
    "GPS2_RAW": _gps_raw,
    "ATTITUDE": _attitude,
    "ATTITUDE_QUATERNION": _attitude_quaternion,
    "LOCAL_POSITION_NED": _local_position,
    "GLOBAL_POSITION_INT": _global_position,
    "SCALED_PRESSURE": _scaled_pressure,
    "SCALED_PRESSURE2": _scaled_pressure,
    "SCALED_PRESSURE3": _scaled_pressure,
    "DISTANCE_SENSOR": _distance_sensor,
    "BATTERY_STATUS": _battery_current,
    "SYS_STATUS": _battery_current,
    "VFR_HUD": _vfr_hud,
}

MESSAGES: dict[int, _Message] = {
    cls.id: _Message(cls, payload_dtype(cls), MAPPERS[cls.msgname])
    for cls in dialect.mavlink_map.values()
    if cls.msgname in MAPPERS
}
"""Mapped message id → pymavlink class, payload dtype, mapper."""

MAPPED_IDS = np.array(sorted(MESSAGES), dtype=np.int64)
_V2_MARKER = dialect.PROTOCOL_MARKER_V2


# ------------------------------------------------------------------ headers and payloads


@dataclass(frozen=True)
class Headers:
    """The header fields of a batch's frames (one row per frame)."""

    msgid: IntArray
    system: IntArray
    component: IntArray
    payload_start: IntArray
    payload_length: IntArray


def headers(buf: npt.NDArray[np.uint8], starts: IntArray) -> Headers:
    """Header fields of verified frames starting at ``starts`` in ``buf`` (v1 or v2)."""
    v2 = buf[starts] == _V2_MARKER
    if not len(starts):
        empty = np.zeros(0, dtype=np.int64)
        return Headers(empty, empty, empty, empty, empty)
    # A v1 frame may be shorter than a v2 header: its bytes past 6 are read clipped, unused.
    last = len(buf) - 1
    b = [buf[np.minimum(starts + k, last)].astype(np.int64) for k in range(10)]
    return Headers(
        msgid=np.where(v2, b[7] | (b[8] << 8) | (b[9] << 16), b[5]),
        system=np.where(v2, b[5], b[3]),
        component=np.where(v2, b[6], b[4]),
        payload_start=starts + np.where(v2, 10, 6),
        payload_length=b[1],
    )


def payloads(
    buf: npt.NDArray[np.uint8], start: IntArray, length: IntArray, dtype: np.dtype[Any]
) -> Array:
    """The payloads at ``start`` (``length`` bytes each) as rows of ``dtype``, each cut or
    zero-filled to the dtype's size (MAVLink 2 truncates trailing zeros)."""
    size = dtype.itemsize
    col = np.arange(size, dtype=np.int64)
    index = start[:, None] + col[None, :]
    # Bytes past a payload's end are read clipped to the buffer, then zeroed.
    out = buf[np.minimum(index, len(buf) - 1)]
    short = length < size
    if short.any():
        out[col[None, :] >= length[:, None]] = 0
    rows: Array = out.view(dtype).reshape(len(start))
    return rows


# ------------------------------------------------------------------ the batch


def decode_columns(
    buf: npt.NDArray[np.uint8],
    head: Headers,
    frame_index: IntArray,
    times: IntArray,
    *,
    noted: npt.NDArray[np.bool_],
    state: Any,
    first_frame: int = 0,
) -> tuple[list[Columns], dict[str, int], int]:
    """The mapped frames among a batch's (``frame_index`` into ``head``/``times``) as
    columns, the message counts by name and the number of implausible messages.

    ``noted``: every frame of the batch that counts as a message of its source (mapped
    frames and the unmapped frames pymavlink decoded), in frame order, for the ownership
    rule; ``state`` is the link's ``MavlinkState`` (claims and ``seen`` updated here).
    Row ``order`` keys: (``first_frame`` + frame index) × 4 + the part's place in its
    message, so that keys of successive batches of a port (``first_frame`` the number of
    frames before this batch) keep ascending.
    """
    counts: dict[str, int] = {}
    implausible = 0
    parts: list[_Part] = []
    ids = head.msgid[frame_index]
    for msgid in np.unique(ids).tolist():
        message = MESSAGES[msgid]
        sel = frame_index[ids == msgid]
        rows = _Rows(
            message.cls.msgname,
            payloads(buf, head.payload_start[sel], head.payload_length[sel], message.dtype),
            sel,
            times[sel],
            head.system[sel],
            head.component[sel],
        )
        message.mapper(rows)
        counts[rows.name] = len(sel)
        implausible += int(rows.bad.sum())
        for p in rows.parts:
            p.rows = p.rows & ~rows.bad
            parts.append(p)
    _claim(parts, head, noted, state)
    return [c for p in parts for c in _columns(p, first_frame)], counts, implausible


def _single(values: IntArray) -> bool:
    return len(values) == 0 or int(values.min()) == int(values.max())


def _distinct(values: IntArray) -> list[int]:
    """The distinct values, ascending (cheap when there is one, the usual case)."""
    if not len(values):
        return []
    if _single(values):
        return [int(values[0])]
    return [int(v) for v in np.unique(values).tolist()]


def _source_key(system: IntArray, component: IntArray) -> IntArray:
    return system * 256 + component


def _claim(parts: list[_Part], head: Headers, noted: npt.NDArray[np.bool_], state: Any) -> None:
    """Apply the ownership rule to every candidate row (``rows`` narrowed to the claimed)."""
    # Candidates by stream (part, instance): the sources asking for it in this batch.
    askers: dict[tuple[str, int], set[tuple[int, int, str]]] = {}
    for p in parts:
        r = p.rows
        if not r.any():
            continue
        # (instance, system, component) in one int: all three are 8-bit fields.
        keys = (p.instance[r] << 16) | (p.of.system[r] << 8) | p.of.component[r]
        for key in _distinct(keys):
            stream = (p.part, key >> 16)
            askers.setdefault(stream, set()).add(((key >> 8) & 0xFF, key & 0xFF, p.family))
    contested: set[tuple[str, int]] = set()
    for stream, sources in askers.items():
        owner = state.owners.get(stream)
        if len(sources) == 1 and (owner is None or owner in sources):
            state.owners.setdefault(stream, next(iter(sources)))
        else:
            contested.add(stream)
    base_seen = dict(state.seen)
    noted_index = np.flatnonzero(noted)
    noted_source = _source_key(head.system[noted_index], head.component[noted_index])
    if contested:
        _claim_in_order(
            parts,
            contested,
            base_seen=base_seen,
            noted_index=noted_index,
            noted_source=noted_source,
            state=state,
        )
    keys, n = np.unique(noted_source, return_counts=True)
    for key, count in zip(keys.tolist(), n.tolist(), strict=True):
        source = (key >> 8, key & 0xFF)
        state.seen[source] = state.seen.get(source, 0) + count
    for p in parts:
        if p.meta is not None:
            with_meta = p.rows if p.meta_rows is None else p.rows & p.meta_rows
            if with_meta.any():
                state.note_meta(p.meta)


def _claim_in_order(
    parts: list[_Part],
    contested: set[tuple[str, int]],
    *,
    base_seen: dict[tuple[int, int], int],
    noted_index: IntArray,
    noted_source: IntArray,
    state: Any,
) -> None:
    """The contested streams' candidates claimed one by one in frame order, each seeing
    the source counts as they were at its frame (the rule's "seen only once")."""
    by_source: dict[int, IntArray] = {}
    for key in np.unique(noted_source).tolist():
        by_source[key] = noted_index[noted_source == key]

    def seen_at(system: int, component: int, frame: int) -> int:
        frames = by_source.get(system * 256 + component)
        later = 0 if frames is None else int(np.searchsorted(frames, frame, "right"))
        return base_seen.get((system, component), 0) + later

    queue: list[tuple[int, int, _Part, int]] = []
    for p in parts:
        for i in np.flatnonzero(p.rows).tolist():
            if (p.part, int(p.instance[i])) in contested:
                queue.append((int(p.of.frame[i]), p.order, p, i))
    queue.sort(key=lambda e: (e[0], e[1]))
    for frame, _, p, i in queue:
        system, component = int(p.of.system[i]), int(p.of.component[i])
        ok = state.claim_source(
            system,
            component,
            family=p.family,
            name=p.of.name,
            part=p.part,
            instance=int(p.instance[i]),
            seen=lambda s, c, f=frame: seen_at(s, c, f),
        )
        if not ok:
            p.rows = p.rows.copy()
            p.rows[i] = False


def _columns(p: _Part, first_frame: int) -> list[Columns]:
    """A part's claimed rows as columns, one per instance."""
    out: list[Columns] = []
    rows = p.rows
    if not rows.any():
        return out
    for inst in _distinct(p.instance[rows]):
        sel = rows if len(out) == 0 and _single(p.instance[rows]) else rows & (p.instance == inst)
        order = (first_frame + p.of.frame[sel]) * 4 + p.order
        given = {k: np.asarray(v)[sel] for k, v in p.columns.items()}
        out.append(Columns.of(p.record_type, int(inst), order.astype(np.int64), **given))
    return out
