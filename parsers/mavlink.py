"""MAVLink v1/v2 byte streams (protocol ``mavlink``): IMU, GPS, magnetometer, barometer,
rangefinders and the autopilot's own navigation estimate.

Framing and CRC (with each message's CRC_EXTRA from pymavlink's ``ardupilotmega``
dialect, which includes ``common``) run in C++ (:func:`nav_tune._native.scan_mavlink`);
each verified frame is decoded by pymavlink (``MAVLink.decode``), which zero-fills
MAVLink 2 payloads truncated of their trailing zeros and ignores signatures (no key
is configured: a log reader cannot check a signature, and the CRC has already
protected the frame). A checksum-valid frame pymavlink rejects, or whose fields are
not physically possible (non-finite, latitude beyond ±90°, zero quaternion, a
``time_usec`` past the year 2262…), is counted in ``stats.implausible`` and emits nothing.

:func:`records_from_message` maps one pymavlink message onto records; the decoder
and the ``.tlog`` reader both use it. Units and frames of the records (SI, body FRD,
NED, quaternion Hamilton scalar-first body→NED):

* ``HIGHRES_IMU`` (m/s², rad/s, gauss, hPa, °C; body FRD): ``ImuSample`` when all
  six accelerometer and gyro bits of ``fields_updated`` are set, ``MagSample``
  (gauss × 1e-4 → T) when the three magnetometer bits are, ``BaroSample`` (hPa × 100
  → Pa; temperature when its bit is set) when the absolute-pressure bit is; instance
  from its ``id`` field.
* ``SCALED_IMU``/``SCALED_IMU2``/``SCALED_IMU3`` (instances 0/1/2, or the message's
  ``id`` field where the dialect has one) and ``RAW_IMU`` (instance from ``id``):
  mG × 9.80665e-3 → m/s², mrad/s × 1e-3 → rad/s, mgauss × 1e-7 → T. ``RAW_IMU`` is
  defined as raw sensor counts, but ArduPilot sends it scaled exactly like
  ``SCALED_IMU`` (its ``GCS_MAVLINK::send_raw_imu`` writes ``accel·1000/GRAVITY_MSS``,
  ``gyro·1000`` and the compass field in milligauss, and the MAVLink message
  definition notes "On ArduPilot platforms, this message is identical to
  SCALED_IMU"); it is decoded with those scales, which is wrong for autopilots that
  really send ADC counts. A magnetometer vector of exactly (0, 0, 0) means "no
  compass" (ArduPilot zero-fills it) and emits no ``MagSample``.
* ``GPS_RAW_INT`` (instance 0) and ``GPS2_RAW`` (instance 1) → ``GpsPosition``: lat/lon
  degE7; height from the MAVLink 2 extension ``alt_ellipsoid`` (mm above the WGS-84
  ellipsoid) when it is nonzero, otherwise from ``alt`` (mm above MSL: the message
  carries no geoid undulation, so such heights are MSL heights and differ from
  ellipsoidal ones by the local undulation, up to ±100 m; a constant offset over one
  flight). σ from ``h_acc`` (mm, the horizontal accuracy: σ_n = σ_e = h_acc/√2, the
  per-axis share of a circular error) and ``v_acc`` (σ_d); an accuracy of 0 means
  "not reported" → NaN. ``fix_type`` is already the MAVLink scale the log uses;
  ``satellites_visible`` 255 (unknown) → −1. With a 2-D fix or better and known
  speed and course, also ``GpsVelocity``: ground speed (cm/s) along the course over
  ground (cdeg) → vn, ve; vd NaN (the message has no vertical speed); σ_vn = σ_ve =
  ``vel_acc`` (mm/s; 0 → NaN). ``sensor_time_ns`` = ``time_usec`` × 1000.
* ``ATTITUDE`` (Euler roll/pitch/yaw, ZYX order) and ``ATTITUDE_QUATERNION``
  (q1..q4 = w, x, y, z) → ``NavState`` attitude; ``LOCAL_POSITION_NED`` → pn..pe..pd
  (m) and vn..vd (m/s) in the autopilot's local frame, whose origin is the
  autopilot's EKF origin, not the log origin; ``GLOBAL_POSITION_INT`` → lat/lon,
  height (``alt``, mm above MSL, no undulation given: an MSL height as above) and
  vn/ve/vd (cm/s); lat = lon = 0 means "no position yet" and emits nothing. Each
  message fills its part of a ``NavState``; the rest is NaN.
* ``SCALED_PRESSURE``/``2``/``3`` (instances 0/1/2): hPa → Pa, cdegC → °C.
* ``DISTANCE_SENSOR`` (cm; instance from ``id``): ``RadarRange`` for
  ``MAV_DISTANCE_SENSOR_RADAR``, ``SonarRange`` for ultrasound and for every other
  type (laser, infrared, unknown): those are the downward range-to-ground sensors the
  filter fuses like the thesis' sonar. ``valid`` = min_distance ≤ d ≤ max_distance
  and ``signal_quality`` ≠ 1 (MAVLink's "invalid signal"). The sensor's orientation
  is not recorded: the vehicle facts say which instance looks down.

* ``BATTERY_STATUS`` (instance from ``id``) and ``SYS_STATUS`` (instance 0) →
  ``PowerSample`` current (cA → A; −1, "not measured", emits nothing); ``VFR_HUD`` →
  ``PowerSample`` throttle (% → 0…1). ArduPilot sends both battery messages: the first
  to fill the stream owns it (below). Neither carries a time field.

``sensor_time_ns`` is ``time_usec`` × 1000 or ``time_boot_ms`` × 10⁶ (the autopilot's
boot clock, or UNIX time where ``time_usec`` is one). What the records cannot say —
that some heights are MSL, that pn/pe/pd are about the EKF origin — goes into the
decoder's ``stream_meta`` (keys ``gps_height_reference``,
``onboard_estimate_height_reference``, ``onboard_estimate_ned_origin``) as soon as
such a message is seen.

One source per stream (:class:`MavlinkState`): autopilots may send the same sensor
in two messages (ArduPilot ``RAW_IMU`` and, on request, ``SCALED_IMU``; PX4
``HIGHRES_IMU`` and ``SCALED_IMU``), and a link may carry several systems or
components. The first (system, component, message family) that fills a stream —
e.g. (``imu``, instance 0) — owns it; the same stream from another source is
dropped (logged once), so an IMU stream never holds each sample twice. An owner
seen only once (a corrupted frame that passed its CRC by chance, with a bogus system
id) yields to the next source. A message whose fields are implausible claims
nothing. This is the only state carried between frames; the encoder always writes
one family per stream from one source, so frames decode independently.

Encoder (:func:`encode`): byte-exact MAVLink 2 frames built by pymavlink, system 1,
component 1, sequence number 0 in every frame (the encoder keeps no counter, so a
record always encodes to the same bytes). One frame per record:
``ImuSample``/``MagSample`` → ``HIGHRES_IMU`` with only the accel+gyro, or only the
magnetometer, bits in ``fields_updated``; ``GpsPosition`` → ``GPS_RAW_INT`` (instance
1: ``GPS2_RAW``) with the height in both ``alt`` and ``alt_ellipsoid``, σ as above
(h_acc = √(σ_n² + σ_e²)), and speed and course "unknown" (UINT16_MAX), so it decodes
to a position only; ``GpsVelocity`` cannot be carried (MAVLink's GPS messages have a
ground speed and course but no vertical speed, and only together with a position)
and raises ``ValueError``; ``BaroSample`` → ``SCALED_PRESSURE``/``2``/``3``;
``SonarRange``/``RadarRange`` → downward ``DISTANCE_SENSOR`` (ultrasound/radar,
limits 0…65535 cm, invalid readings flagged by signal_quality 1); ``PowerSample`` →
``BATTERY_STATUS`` (current only) or ``VFR_HUD`` (throttle only); ``NavState`` →
``ATTITUDE_QUATERNION`` (attitude only), ``LOCAL_POSITION_NED`` (NED position and
velocity only) or ``GLOBAL_POSITION_INT`` (geodetic position and velocity only);
other combinations raise ``ValueError``. A record without ``sensor_time_ns`` gets a
time field of 0.
"""

from __future__ import annotations

import logging
import math
import operator
import random
import struct
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as dialect

from nav_tune import _native
from nav_tune.log import ELLIPSOID, GEODETIC, MSL, NED, NED_UNSTATED, Origin, PositionReference
from nav_tune.parsers import mavlink_columns, registry
from nav_tune.parsers.base import FramedDecoder, IntArray, ProtocolSpec, Scan, sniff_by_decoding
from nav_tune.parsers.mavlink_columns import (
    _IMU_BITS,
    _MAG_BITS,
    _PRESS_BIT,
    _SIGNAL_INVALID,
    _TEMP_BIT,
    GAUSS_T,
    GRAVITY_MSS,
    HEIGHT_MSL_ESTIMATE,
    HEIGHT_MSL_GPS,
    LOCAL_ORIGIN,
    UINT16_MAX,
    euler_to_quaternion,
)
from nav_tune.parsers.records import (
    NAN,
    BaroSample,
    Decoded,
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

log = logging.getLogger(__name__)


ENCODE_SYSTEM = 1
ENCODE_COMPONENT = 1  # MAV_COMP_ID_AUTOPILOT1


def _crc_table() -> _native.MavlinkCrcTable:
    table = _native.MavlinkCrcTable()
    for msgid, cls in dialect.mavlink_map.items():
        table.set(msgid, cls.crc_extra)
    return table


_CRC_TABLE = _crc_table()
# The encoder never calls send(), so its sequence number stays 0.
_ENCODER = dialect.MAVLink(None, srcSystem=ENCODE_SYSTEM, srcComponent=ENCODE_COMPONENT)


class ImplausibleMessageError(ValueError):
    """A checksum-valid message whose fields are not physically possible."""


def link_references(
    stream_meta: Mapping[str, str],
    ekf_origin: Origin | None = None,
    undulation_m: float | None = None,
) -> dict[str, str]:
    """The declared references of a link's position streams, as port meta
    (:meth:`~nav_tune.log.PositionReference.to_port_meta`), from the facts in
    ``stream_meta``: the GPS's heights above MSL where GPS_RAW_INT lacked alt_ellipsoid
    (else not declared: ellipsoidal); the onboard estimate's LOCAL_POSITION_NED about
    ``ekf_origin`` (GPS_GLOBAL_ORIGIN, an MSL altitude; a tlog reader knows it) or else
    about an origin the link does not give, its GLOBAL_POSITION_INT heights above MSL. Both
    with ``undulation_m``, the ellipsoid − MSL height GPS_RAW_INT states (None: not known)."""
    out: dict[str, str] = {}
    gps_datum = MSL if "gps_height_reference" in stream_meta else ELLIPSOID
    if gps_datum == MSL or undulation_m is not None:
        gps = PositionReference(GEODETIC, gps_datum, undulation_m=undulation_m, note="GPS_RAW_INT")
        out.update(gps.to_port_meta("gps_position"))
    if ekf_origin is not None:
        note = "LOCAL_POSITION_NED about GPS_GLOBAL_ORIGIN; GLOBAL_POSITION_INT.alt MSL"
        onboard = PositionReference(NED, MSL, ekf_origin, undulation_m, note)
    elif "onboard_estimate_ned_origin" in stream_meta:
        note = "LOCAL_POSITION_NED about the autopilot's EKF origin: no GPS_GLOBAL_ORIGIN"
        onboard = PositionReference(NED_UNSTATED, MSL, None, undulation_m, note)
    elif "onboard_estimate_height_reference" in stream_meta:
        note = "GLOBAL_POSITION_INT.alt MSL"
        onboard = PositionReference(GEODETIC, MSL, None, undulation_m, note)
    else:
        return out
    out.update(onboard.to_port_meta("onboard_estimate"))
    return out


@dataclass
class MavlinkState:
    """What one MAVLink link carries between messages: which source owns each stream.

    ``owners`` maps (stream part, instance) → (system, component, message family)
    of the source whose records fill it; ``seen`` counts the messages of each
    (system, component); ``dropped`` counts, by message name, the messages (or
    message parts) dropped because another source owns their stream;
    ``stream_meta`` collects facts the records cannot carry (which heights are MSL,
    the origin of LOCAL_POSITION_NED), for the streams' metadata.

    The first source to fill a stream owns it, except that an owner seen only once
    (in practice a corrupted frame that passed its 16-bit CRC by chance, with a
    bogus system id) yields the stream to the next source.
    """

    owners: dict[tuple[str, int], tuple[int, int, str]] = field(default_factory=dict)
    seen: dict[tuple[int, int], int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    stream_meta: dict[str, str] = field(default_factory=dict)

    def note_meta(self, fact: tuple[str, str]) -> None:
        """Record a fact the records cannot carry (key, value) in :attr:`stream_meta`, with
        the position references it implies (:func:`link_references`). Called per message
        that carries a fact: the references are formed again only when the fact is new."""
        if self.stream_meta.get(fact[0]) == fact[1]:
            return
        self.stream_meta[fact[0]] = fact[1]
        self.stream_meta.update(link_references(self.stream_meta))

    def note(self, msg: Any) -> None:
        """Count ``msg`` for its source (every message, mapped or not)."""
        key = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        self.seen[key] = self.seen.get(key, 0) + 1

    def claim(self, msg: Any, part: str, instance: int, family: str) -> bool:
        """Whether ``msg`` may fill (``part``, ``instance``); the first source to ask owns it."""
        return self.claim_source(
            int(msg.get_srcSystem()),
            int(msg.get_srcComponent()),
            family=family,
            name=str(msg.get_type()),
            part=part,
            instance=instance,
        )

    def claim_source(
        self,
        system: int,
        component: int,
        *,
        family: str,
        name: str,
        part: str,
        instance: int,
        seen: Callable[[int, int], int] | None = None,
    ) -> bool:
        """:meth:`claim` for a message ``name`` of family ``family`` from (``system``,
        ``component``); ``seen`` (default: ``self.seen``) counts a source's messages so
        far, for a caller that updates ``self.seen`` only after a batch of messages."""
        source = (system, component, family)
        owner = self.owners.setdefault((part, instance), source)
        if owner == source:
            return True
        owner_seen = self.seen.get(owner[:2], 0) if seen is None else seen(owner[0], owner[1])
        if owner_seen <= 1 and source[:2] != owner[:2]:
            self.owners[(part, instance)] = source
            return True
        if name not in self.dropped:
            log.info(
                "MAVLink %s from system %d component %d dropped: %s %d already comes from %s",
                name,
                source[0],
                source[1],
                part,
                instance,
                owner,
            )
        self.dropped[name] = self.dropped.get(name, 0) + 1
        return False


class _Part(NamedTuple):
    """One record of a message, the stream it fills and what its metadata should say."""

    part: str
    instance: int
    family: str
    record: Record
    meta: tuple[str, str] | None = None


# ------------------------------------------------------------------ decoding helpers


def _finite(*values: float) -> None:
    # A sum is NaN or infinite when any term is (or when terms are absurdly large).
    if not math.isfinite(sum(values)):
        raise ImplausibleMessageError(f"non-finite field among {values}")


def _latlon(lat_e7: int, lon_e7: int) -> tuple[float, float]:
    lat, lon = lat_e7 / 1e7, lon_e7 / 1e7
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise ImplausibleMessageError(f"latitude/longitude {lat}, {lon} out of range")
    return lat, lon


def _accuracy(mm: int) -> float:
    """An accuracy field (mm or mm/s) in m or m/s; 0 means "not reported"."""
    return mm / 1000.0 if mm > 0 else NAN


def _field(msg: Any, name: str, default: int) -> Any:
    """A field the dialect may lack (extension fields; ``id`` on newer dialects). Not
    ``getattr``: pymavlink message classes have class attributes such as ``id`` (the
    message id) that a missing field would silently fall back to."""
    return getattr(msg, name) if name in type(msg).fieldnames else default


_INT64_MAX = 2**63 - 1


def _usec(msg: Any) -> int:
    """``time_usec`` (µs) in ns; implausible after the year 2262, where no int64 ns
    column (``sensor_time_ns``) can hold it."""
    t_ns = int(msg.time_usec) * 1000
    if t_ns > _INT64_MAX:
        raise ImplausibleMessageError(f"time_usec {msg.time_usec}")
    return t_ns


def _boot_ms(msg: Any) -> int:
    return int(msg.time_boot_ms) * 1_000_000


def _imu_sample(t_ns: int, v: list[float], sensor_time_ns: int, instance: int) -> ImuSample:
    return ImuSample(t_ns, v[0], v[1], v[2], v[3], v[4], v[5], sensor_time_ns, instance)


def _mag_sample(t_ns: int, v: list[float], sensor_time_ns: int, instance: int) -> MagSample:
    return MagSample(t_ns, v[0], v[1], v[2], sensor_time_ns, instance)


def _highres_imu(m: Any, t_ns: int) -> list[_Part]:
    bits, inst, ts = int(m.fields_updated), int(_field(m, "id", 0)), _usec(m)
    out: list[_Part] = []
    if bits & _IMU_BITS == _IMU_BITS:
        imu = [float(v) for v in (m.xacc, m.yacc, m.zacc, m.xgyro, m.ygyro, m.zgyro)]
        _finite(*imu)
        out.append(_Part("imu", inst, "HIGHRES_IMU", _imu_sample(t_ns, imu, ts, inst)))
    if bits & _MAG_BITS == _MAG_BITS:
        mag = [float(v) * GAUSS_T for v in (m.xmag, m.ymag, m.zmag)]
        _finite(*mag)
        out.append(_Part("mag", inst, "HIGHRES_IMU", _mag_sample(t_ns, mag, ts, inst)))
    if bits & _PRESS_BIT:
        pressure = _pressure(float(m.abs_pressure))
        temperature = float(m.temperature) if bits & _TEMP_BIT else NAN
        baro = BaroSample(t_ns, pressure, temperature, sensor_time_ns=ts, instance=inst)
        out.append(_Part("baro", inst, "HIGHRES_IMU", baro))
    return out


def _pressure(hpa: float) -> float:
    pressure = hpa * 100.0
    if not (math.isfinite(pressure) and pressure > 0.0):
        raise ImplausibleMessageError(f"pressure {pressure} Pa")
    return pressure


_SCALED_IMU_INSTANCE = {"SCALED_IMU": 0, "SCALED_IMU2": 1, "SCALED_IMU3": 2}


def _scaled_imu(m: Any, t_ns: int) -> list[_Part]:
    """SCALED_IMU* and RAW_IMU: int16 mG, mrad/s, mgauss (RAW_IMU: ArduPilot's scaling)."""
    name = str(m.get_type())
    if name == "RAW_IMU":
        family, inst, ts = "RAW_IMU", int(_field(m, "id", 0)), _usec(m)
    else:
        family, ts = "SCALED_IMU", _boot_ms(m)
        inst = int(_field(m, "id", _SCALED_IMU_INSTANCE[name]))
    accel = [int(v) * GRAVITY_MSS / 1000.0 for v in (m.xacc, m.yacc, m.zacc)]
    gyro = [int(v) / 1000.0 for v in (m.xgyro, m.ygyro, m.zgyro)]
    out = [_Part("imu", inst, family, _imu_sample(t_ns, accel + gyro, ts, inst))]
    raw_mag = (int(m.xmag), int(m.ymag), int(m.zmag))
    if any(raw_mag):  # (0, 0, 0): no compass
        mag = [v / 1e7 for v in raw_mag]  # mgauss → T
        out.append(_Part("mag", inst, family, _mag_sample(t_ns, mag, ts, inst)))
    return out


def _gps_raw(m: Any, t_ns: int) -> list[_Part]:
    """GPS_RAW_INT (instance 0) and GPS2_RAW (instance 1)."""
    name = str(m.get_type())
    inst = 1 if name == "GPS2_RAW" else 0
    lat, lon = _latlon(int(m.lat), int(m.lon))
    ellipsoid = int(_field(m, "alt_ellipsoid", 0))
    height = (ellipsoid if ellipsoid != 0 else int(m.alt)) / 1000.0
    sigma_h = _accuracy(int(_field(m, "h_acc", 0))) / math.sqrt(2.0)
    sats = int(m.satellites_visible)
    fix, ts = int(m.fix_type), _usec(m)
    position = GpsPosition(
        t_ns,
        lat,
        lon,
        height,
        sigma_h,
        sigma_h,
        _accuracy(int(_field(m, "v_acc", 0))),
        fix_type=fix,
        satellites=-1 if sats == 255 else sats,
        sensor_time_ns=ts,
        instance=inst,
    )
    meta = None if ellipsoid != 0 else ("gps_height_reference", HEIGHT_MSL_GPS)
    out = [_Part("gps", inst, name, position, meta)]
    vel, cog = int(m.vel), int(m.cog)
    if fix >= 2 and UINT16_MAX not in (vel, cog):
        speed, course = vel / 100.0, math.radians(cog / 100.0)
        sigma_v = _accuracy(int(_field(m, "vel_acc", 0)))
        velocity = GpsVelocity(
            t_ns,
            speed * math.cos(course),
            speed * math.sin(course),
            NAN,
            sigma_v,
            sigma_v,
            NAN,
            sensor_time_ns=ts,
            instance=inst,
        )
        out.append(_Part("gps", inst, name, velocity))
    return out


def _attitude_state(m: Any, t_ns: int, q: tuple[float, float, float, float]) -> _Part:
    state = NavState(t_ns, qw=q[0], qx=q[1], qy=q[2], qz=q[3], sensor_time_ns=_boot_ms(m))
    return _Part("attitude", 0, str(m.get_type()), state)


def _attitude(m: Any, t_ns: int) -> list[_Part]:
    angles = (float(m.roll), float(m.pitch), float(m.yaw))
    _finite(*angles)
    return [_attitude_state(m, t_ns, euler_to_quaternion(*angles))]


def _attitude_quaternion(m: Any, t_ns: int) -> list[_Part]:
    q = (float(m.q1), float(m.q2), float(m.q3), float(m.q4))
    _finite(*q)
    if abs(math.sqrt(sum(v * v for v in q)) - 1.0) > 0.01:
        raise ImplausibleMessageError(f"quaternion {q} is not a rotation")
    return [_attitude_state(m, t_ns, q)]


def _local_position(m: Any, t_ns: int) -> list[_Part]:
    v = [float(x) for x in (m.x, m.y, m.z, m.vx, m.vy, m.vz)]
    _finite(*v)
    state = NavState(
        t_ns,
        pn_m=v[0],
        pe_m=v[1],
        pd_m=v[2],
        vn_mps=v[3],
        ve_mps=v[4],
        vd_mps=v[5],
        sensor_time_ns=_boot_ms(m),
    )
    meta = ("onboard_estimate_ned_origin", LOCAL_ORIGIN)
    return [_Part("local_position", 0, "LOCAL_POSITION_NED", state, meta)]


def _global_position(m: Any, t_ns: int) -> list[_Part]:
    if (int(m.lat), int(m.lon)) == (0, 0):  # the autopilot has no position yet
        return []
    lat, lon = _latlon(int(m.lat), int(m.lon))
    vn, ve, vd = (int(x) / 100.0 for x in (m.vx, m.vy, m.vz))
    state = NavState(
        t_ns,
        lat,
        lon,
        int(m.alt) / 1000.0,
        vn_mps=vn,
        ve_mps=ve,
        vd_mps=vd,
        sensor_time_ns=_boot_ms(m),
    )
    meta = ("onboard_estimate_height_reference", HEIGHT_MSL_ESTIMATE)
    return [_Part("global_position", 0, "GLOBAL_POSITION_INT", state, meta)]


_PRESSURE_INSTANCE = {"SCALED_PRESSURE": 0, "SCALED_PRESSURE2": 1, "SCALED_PRESSURE3": 2}


def _scaled_pressure(m: Any, t_ns: int) -> list[_Part]:
    inst = _PRESSURE_INSTANCE[str(m.get_type())]
    pressure, temperature = _pressure(float(m.press_abs)), int(m.temperature) / 100.0
    baro = BaroSample(t_ns, pressure, temperature, sensor_time_ns=_boot_ms(m), instance=inst)
    return [_Part("baro", inst, "SCALED_PRESSURE", baro)]


def _distance_sensor(m: Any, t_ns: int) -> list[_Part]:
    radar = int(m.type) == dialect.MAV_DISTANCE_SENSOR_RADAR
    inst, d = int(m.id), int(m.current_distance)
    valid = int(m.min_distance) <= d <= int(m.max_distance)
    valid = valid and int(_field(m, "signal_quality", 0)) != _SIGNAL_INVALID
    cls = RadarRange if radar else SonarRange
    record = cls(t_ns, d / 100.0, valid, sensor_time_ns=_boot_ms(m), instance=inst)
    return [_Part("radar" if radar else "sonar", inst, "DISTANCE_SENSOR", record)]


def _battery_current(m: Any, t_ns: int) -> list[_Part]:
    centiamps = int(m.current_battery)
    if centiamps == -1:  # "-1: autopilot does not measure the current"
        return []
    name = str(m.get_type())
    inst = int(_field(m, "id", 0)) if name == "BATTERY_STATUS" else 0
    power = PowerSample(t_ns, current_a=centiamps / 100.0, instance=inst)
    return [_Part("battery", inst, name, power)]


def _vfr_hud(m: Any, t_ns: int) -> list[_Part]:
    percent = int(m.throttle)
    if percent > 100:  # uint16 percent: beyond 100 is not a throttle
        raise ImplausibleMessageError(f"VFR_HUD throttle {percent} % is not a throttle")
    return [_Part("throttle", 0, "VFR_HUD", PowerSample(t_ns, throttle=percent / 100.0))]


_HANDLERS: dict[str, Callable[[Any, int], list[_Part]]] = {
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

MAPPED_MESSAGES = tuple(_HANDLERS)
"""The MAVLink messages that become records; every other message is only counted."""


def records_from_message(msg: Any, state: MavlinkState, t_ns: int) -> list[Record]:
    """The records of one pymavlink message (see the module docstring for the mapping).

    ``t_ns`` is the host time the records get (receive time of the frame's last byte,
    or a ``.tlog`` entry's timestamp); ``state`` is the link's :class:`MavlinkState`,
    which every message, mapped or not, must pass through. Raises
    :class:`ImplausibleMessageError` for fields that are not physically possible (the
    message then claims no stream).
    """
    state.note(msg)
    handler = _HANDLERS.get(str(msg.get_type()))
    if handler is None:
        return []
    out: list[Record] = []
    for p in handler(msg, t_ns):
        if state.claim(msg, p.part, p.instance, p.family):
            out.append(p.record)
            if p.meta is not None:
                state.note_meta(p.meta)
    return out


_DECODER = dialect.MAVLink(None)  # stateless for decoding: no signing key is set

# ------------------------------------------------------------------ mapped-message decode
#
# A verified frame of a mapped message is decoded by the steps of pymavlink's
# ``MAVLink.decode`` that matter once the C++ scan has checked framing and CRC, with the
# layout pymavlink generated for the message (its class's ``unpacker``: the wire field
# order and types; ``orders`` / ``lengths``: definition order and arrays; the payload
# size MAVLink 2 truncates trailing zeros from). Hand-written because ``decode`` also
# recomputes the CRC in Python, re-slices the frame three times and handles signing
# state a reader does not have: two thirds of the MAVLink port's decode time. The
# message is pymavlink's own class, built as ``decode`` builds it; every other frame
# (unmapped, or one this path does not expect) goes through ``decode`` itself.

_V1_HEADER = struct.Struct("<BBBBBB")  # magic, len, seq, system, component, msgid
_V2_HEADER = struct.Struct("<BBBBBBBHB")  # magic, len, incompat, compat, seq, sys, comp, id
_V1_MARKER = dialect.PROTOCOL_MARKER_V1
_V2_MARKER = dialect.PROTOCOL_MARKER_V2
_SIGNED = dialect.MAVLINK_IFLAG_SIGNED
_SIGNATURE = dialect.MAVLINK_SIGNATURE_BLOCK_LEN


class _Layout(NamedTuple):
    """How one pymavlink message class lays out its payload."""

    cls: Any
    unpacker: struct.Struct
    fields: tuple[tuple[int, int], ...]  # per field in definition order: (wire index, length)
    # Without arrays or strings, the wire values in definition order (None: use ``fields``).
    reorder: Callable[[tuple[Any, ...]], tuple[Any, ...]] | None


def _layout(cls: Any) -> _Layout:
    """The layout of pymavlink message class ``cls`` from its generated attributes."""
    lengths = list(cls.lengths)
    fields = tuple((sum(lengths[:o]), lengths[o]) for o in cls.orders)
    scalar = all(n == 1 for n in lengths) and not set(cls.unpacker.format) & set("sc")
    reorder = operator.itemgetter(*cls.orders) if scalar and len(lengths) > 1 else None
    return _Layout(cls, cls.unpacker, fields, reorder)


def _values(layout: _Layout, t: tuple[Any, ...]) -> Any:
    """The field values in definition order, arrays as lists and strings stripped of their
    NUL padding, as ``MAVLink.decode`` hands them to the message class."""
    if layout.reorder is not None:
        return layout.reorder(t)
    values = []
    for tip, n in layout.fields:
        value = t[tip]
        if n != 1 and not isinstance(value, bytes):
            value = list(t[tip : tip + n])
        values.append(value.rstrip(b"\x00") if isinstance(value, bytes) else value)
    return values


_LAYOUTS = {
    cls.id: _layout(cls) for cls in dialect.mavlink_map.values() if cls.msgname in _HANDLERS
}


def _header(frame: bytes) -> tuple[int, int, int, int, int, int, int, int] | None:
    """(msgid, incompat, compat, len, seq, system, component, header bytes) of a frame."""
    if frame[0] not in (_V1_MARKER, _V2_MARKER):
        return None
    if frame[0] == _V1_MARKER:
        if len(frame) < _V1_HEADER.size:
            return None
        _m, mlen, seq, system, component, msgid = _V1_HEADER.unpack_from(frame)
        return msgid, 0, 0, mlen, seq, system, component, _V1_HEADER.size
    if len(frame) < _V2_HEADER.size:
        return None
    _m, mlen, incompat, compat, seq, system, component, low, high = _V2_HEADER.unpack_from(frame)
    return low | (high << 16), incompat, compat, mlen, seq, system, component, _V2_HEADER.size


def _decode_mapped(frame: bytes) -> Any:
    """A verified frame of a mapped message as pymavlink's ``decode`` would return it,
    or None when the frame is not one (then ``decode`` itself is asked)."""
    head = _header(frame)
    if head is None:
        return None
    msgid, incompat, compat, mlen, seq, system, component, size = head
    layout = _LAYOUTS.get(msgid)
    signature = _SIGNATURE if incompat & _SIGNED else 0
    if layout is None or mlen != len(frame) - (size + 2 + signature):
        return None
    end = len(frame) - 2 - signature
    payload = frame[size:end]
    full = layout.unpacker.size
    if len(payload) < full:  # MAVLink 2 drops trailing zero bytes: restore them
        payload += bytes(full - len(payload))
    m = layout.cls(*_values(layout, layout.unpacker.unpack(payload[:full])))
    msgbuf = bytearray(frame)
    m._signed = False  # no signing key: a signature is never checked (as ``decode``)
    m._msgbuf = msgbuf
    m._payload = msgbuf[6:end]  # (sic: ``decode`` slices from 6 for both versions)
    m._crc = int.from_bytes(frame[end : end + 2], "little")
    m._header = dialect.MAVLink_header(msgid, incompat, compat, mlen, seq, system, component)
    return m


def decode_frame(frame: bytes | bytearray) -> Any:
    """One verified MAVLink frame as a pymavlink message (raises pymavlink's errors)."""
    message = _decode_mapped(bytes(frame))
    return message if message is not None else _DECODER.decode(bytearray(frame))


class MavlinkFrame(NamedTuple):
    """A verified frame in a buffer and its pymavlink message (None: pymavlink rejected it)."""

    start: int
    length: int
    message: Any


def scan(buffer: bytes, final: bool = True) -> Scan:
    """Verified MAVLink frames in ``buffer`` (C++ scan with the dialect's CRC_EXTRA)."""
    starts, lengths, crc_errors, skipped, consumed, truncated = _native.scan_mavlink(
        buffer, _CRC_TABLE, final
    )
    return Scan(
        frames=list(zip(starts.tolist(), lengths.tolist(), strict=True)),
        crc_errors=int(crc_errors),
        skipped=int(skipped),
        consumed=int(consumed),
        truncated=bool(truncated),
    )


def iter_mavlink_messages(buffer: bytes) -> Iterator[MavlinkFrame]:
    """Every verified frame of a complete buffer with its decoded message (for file readers:
    a ``.tlog``'s timestamps are the 8 bytes before each frame's ``start``)."""
    for start, length in scan(buffer, final=True).frames:
        try:
            message = decode_frame(buffer[start : start + length])
        except Exception:  # pymavlink raises MAVError, struct.error, TypeError…
            message = None
        yield MavlinkFrame(start, length, message)


BULK_MIN_FRAMES = 16
"""Frames in one decode call from which the bulk decode is used (see ``_decode_frames``)."""


class MavlinkDecoder(FramedDecoder):
    """Streaming MAVLink decoder of one port."""

    protocol = "mavlink"

    def __init__(self, options: Mapping[str, str] | None = None) -> None:
        super().__init__(options)
        self.state = MavlinkState()
        self.stream_meta = self.state.stream_meta  # filled as messages are mapped

    def _scan(self, buffer: bytes, final: bool) -> Scan:
        starts, lengths, crc_errors, skipped, consumed, truncated = _native.scan_mavlink(
            buffer, _CRC_TABLE, final
        )
        return Scan(
            frames=np.stack([starts, lengths], axis=1),
            crc_errors=int(crc_errors),
            skipped=int(skipped),
            consumed=int(consumed),
            truncated=bool(truncated),
        )

    def _decode_frames(self, buffer: bytes, frames: IntArray, times: IntArray) -> list[Decoded]:
        """Mapped messages in bulk (:mod:`~nav_tune.parsers.mavlink_columns`), every other
        frame by pymavlink (counted; it fills no stream). Fewer than
        :data:`BULK_MIN_FRAMES` frames (a live monitor fed one read at a time) go frame by
        frame through pymavlink: the same output (tested), without the bulk path's fixed
        cost per call (tens of NumPy calls, ~0.5 ms)."""
        if len(frames) < BULK_MIN_FRAMES:
            return list(super()._decode_frames(buffer, frames, times))
        buf = np.frombuffer(buffer, dtype=np.uint8)
        head = mavlink_columns.headers(buf, frames[:, 0])
        mapped = np.isin(head.msgid, mavlink_columns.MAPPED_IDS)
        noted = mapped.copy()  # frames that count as a message of their source
        for i in np.flatnonzero(~mapped).tolist():
            start, length = frames[i].tolist()
            try:
                msg = decode_frame(buffer[start : start + length])
            except Exception as exc:  # a checksum-valid frame pymavlink cannot decode
                log.debug("pymavlink rejected a verified frame: %s", exc)
                self.stats.implausible += 1
                continue
            self.stats.count(str(msg.get_type()))
            noted[i] = True
        columns, counts, implausible = mavlink_columns.decode_columns(
            buf,
            head,
            np.flatnonzero(mapped),
            times,
            noted=noted,
            state=self.state,
            first_frame=self.stats.frames - len(frames),  # stats.frames counts this batch
        )
        for name, n in counts.items():
            self.stats.count(name, n)
        self.stats.implausible += implausible
        return list(columns)

    def _decode_frame(self, frame: bytes, t_ns: int) -> list[Record]:
        """One frame through pymavlink and :func:`records_from_message` (the per-message
        reference path; the decoder itself uses :meth:`_decode_frames`)."""
        try:
            msg = decode_frame(frame)
        except Exception as exc:  # a checksum-valid frame pymavlink cannot decode
            log.debug("pymavlink rejected a verified frame: %s", exc)
            self.stats.implausible += 1
            return []
        self.stats.count(str(msg.get_type()))
        try:
            return records_from_message(msg, self.state, t_ns)
        except Exception as exc:  # ImplausibleMessageError, or anything odd field values cause
            log.debug("implausible %s: %s", msg.get_type(), exc)
            self.stats.implausible += 1
            return []


# ------------------------------------------------------------------ encoding


def _time_usec(r: Record) -> int:
    return 0 if r.sensor_time_ns is None else r.sensor_time_ns // 1000


def _time_ms(r: Record) -> int:
    return 0 if r.sensor_time_ns is None else r.sensor_time_ns // 1_000_000


def _highres(r: ImuSample | MagSample) -> Any:
    zeros3 = (0.0, 0.0, 0.0)
    if isinstance(r, ImuSample):
        imu = (
            r.accel_x_mps2,
            r.accel_y_mps2,
            r.accel_z_mps2,
            r.gyro_x_radps,
            r.gyro_y_radps,
            r.gyro_z_radps,
        )
        mag, bits = zeros3, _IMU_BITS
    else:
        imu, bits = zeros3 + zeros3, _MAG_BITS
        mag = (r.mag_x_t / GAUSS_T, r.mag_y_t / GAUSS_T, r.mag_z_t / GAUSS_T)
    return _ENCODER.highres_imu_encode(
        _time_usec(r), *imu, *mag, 0.0, 0.0, 0.0, 0.0, bits, r.instance
    )


def _gps_raw_msg(r: GpsPosition) -> Any:
    if r.instance not in (0, 1):
        raise ValueError(f"MAVLink carries GPS instances 0 and 1, not {r.instance}")
    sn, se = r.sigma_n_m, r.sigma_e_m
    if math.isnan(sn) or math.isnan(se):
        sigma_h = (se if math.isnan(sn) else sn) * math.sqrt(2.0)
    else:
        sigma_h = math.hypot(sn, se)
    h_acc = 0 if math.isnan(sigma_h) else round(sigma_h * 1000.0)
    v_acc = 0 if math.isnan(r.sigma_d_m) else round(r.sigma_d_m * 1000.0)
    alt = round(r.height_m * 1000.0)
    lat, lon = round(r.lat_deg * 1e7), round(r.lon_deg * 1e7)
    sats = 255 if r.satellites < 0 else r.satellites
    head = (
        _time_usec(r),
        r.fix_type,
        lat,
        lon,
        alt,
        UINT16_MAX,
        UINT16_MAX,
        UINT16_MAX,
        UINT16_MAX,
        sats,
    )
    if r.instance == 0:
        return _ENCODER.gps_raw_int_encode(*head, alt, h_acc, v_acc, 0, 0, 0)
    return _ENCODER.gps2_raw_encode(*head, 0, 0, 0, alt, h_acc, v_acc, 0, 0)


def _pressure_msg(r: BaroSample) -> Any:
    encoders = (
        _ENCODER.scaled_pressure_encode,
        _ENCODER.scaled_pressure2_encode,
        _ENCODER.scaled_pressure3_encode,
    )
    if not 0 <= r.instance < len(encoders):
        raise ValueError(f"MAVLink carries barometer instances 0-2, not {r.instance}")
    temperature = 0 if math.isnan(r.temperature_c) else round(r.temperature_c * 100.0)
    return encoders[r.instance](_time_ms(r), r.pressure_pa / 100.0, 0.0, temperature, 0)


def _distance_msg(r: SonarRange | RadarRange) -> Any:
    if not (math.isfinite(r.range_m) and 0.0 <= r.range_m <= UINT16_MAX / 100.0):
        raise ValueError(f"DISTANCE_SENSOR cannot carry a range of {r.range_m} m")
    kind = (
        dialect.MAV_DISTANCE_SENSOR_RADAR
        if isinstance(r, RadarRange)
        else dialect.MAV_DISTANCE_SENSOR_ULTRASOUND
    )
    quality = 0 if r.valid else _SIGNAL_INVALID
    return _ENCODER.distance_sensor_encode(
        _time_ms(r),
        0,
        UINT16_MAX,
        round(r.range_m * 100.0),
        kind,
        r.instance,
        dialect.MAV_SENSOR_ROTATION_PITCH_270,
        255,
        0.0,
        0.0,
        (0.0, 0.0, 0.0, 0.0),
        quality,
    )


def _power_msg(r: PowerSample) -> Any:
    has_current, has_throttle = not math.isnan(r.current_a), not math.isnan(r.throttle)
    if has_current == has_throttle:
        raise ValueError("MAVLink carries a PowerSample's current or its throttle, one a frame")
    if has_throttle:
        if r.instance != 0 or not 0.0 <= r.throttle <= 1.0:
            raise ValueError(f"VFR_HUD carries one throttle in [0, 1], not {r.throttle}")
        return _ENCODER.vfr_hud_encode(0.0, 0.0, 0, round(r.throttle * 100.0), 0.0, 0.0)
    # Cell voltages and temperature "unknown" (UINT16_MAX, INT16_MAX), consumption -1.
    return _ENCODER.battery_status_encode(
        r.instance, 0, 0, 0x7FFF, [UINT16_MAX] * 10, round(r.current_a * 100.0), -1, -1, -1
    )


def _all_set(*values: float) -> bool:
    return all(not math.isnan(v) for v in values)


def _none_set(*values: float) -> bool:
    return all(math.isnan(v) for v in values)


def _nav_msg(r: NavState) -> Any:
    q = (r.qw, r.qx, r.qy, r.qz)
    ned = (r.pn_m, r.pe_m, r.pd_m)
    geo = (r.lat_deg, r.lon_deg, r.height_m)
    vel = (r.vn_mps, r.ve_mps, r.vd_mps)
    biases = (
        r.accel_bias_x_mps2,
        r.accel_bias_y_mps2,
        r.accel_bias_z_mps2,
        r.gyro_bias_x_radps,
        r.gyro_bias_y_radps,
        r.gyro_bias_z_radps,
    )
    if r.truth or not _none_set(*biases):
        raise ValueError("MAVLink carries no truth state and no sensor biases")
    t = _time_ms(r)
    if _all_set(*q) and _none_set(*ned, *geo, *vel):
        return _ENCODER.attitude_quaternion_encode(t, *q, 0.0, 0.0, 0.0, (0.0, 0.0, 0.0, 0.0))
    if _all_set(*ned, *vel) and _none_set(*q, *geo):
        return _ENCODER.local_position_ned_encode(t, *ned, *vel)
    if _all_set(*geo, *vel) and _none_set(*q, *ned):
        lat, lon = round(r.lat_deg * 1e7), round(r.lon_deg * 1e7)
        cms = [round(v * 100.0) for v in vel]
        return _ENCODER.global_position_int_encode(
            t, lat, lon, round(r.height_m * 1000.0), 0, *cms, UINT16_MAX
        )
    raise ValueError(
        "MAVLink carries a NavState as attitude only, NED position+velocity only, "
        "or geodetic position+velocity only (one message each): split the record"
    )


def _message_of(record: Record) -> Any:
    if isinstance(record, ImuSample | MagSample):
        return _highres(record)
    if isinstance(record, GpsPosition):
        return _gps_raw_msg(record)
    if isinstance(record, BaroSample):
        return _pressure_msg(record)
    if isinstance(record, SonarRange | RadarRange):
        return _distance_msg(record)
    if isinstance(record, NavState):
        return _nav_msg(record)
    if isinstance(record, PowerSample):
        return _power_msg(record)
    raise ValueError(
        f"MAVLink cannot carry a {type(record).__name__} "
        "(GPS_RAW_INT has ground speed and course but no vertical speed)"
    )


def encode(record: Record) -> bytes:
    """One MAVLink 2 frame carrying ``record`` (see the module docstring)."""
    msg = _message_of(record)
    try:
        return bytes(msg.pack(_ENCODER))
    except (struct.error, OverflowError) as exc:
        raise ValueError(f"{type(record).__name__} out of MAVLink's field ranges: {exc}") from exc


# ------------------------------------------------------------------ examples and sniffing


def _f32(x: float) -> float:
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def _random_record(rng: random.Random, kind: int) -> Record:
    g = rng.gauss
    ms = rng.randrange(1, 4_000_000) * 1_000_000
    if kind == 0:
        a = (g(0, 0.3), g(0, 0.3), -GRAVITY_MSS + g(0, 0.3))
        w = (g(0, 0.05), g(0, 0.05), g(0, 0.05))
        return ImuSample(
            0, *a, *w, sensor_time_ns=ms + rng.randrange(1000) * 1000, instance=rng.randrange(2)
        )
    if kind == 1:
        return MagSample(0, g(2.2e-5, 2e-6), g(-1.5e-6, 2e-6), g(4.2e-5, 2e-6), sensor_time_ns=ms)
    if kind == 2:
        sigma = rng.randrange(10, 5000) / 1000.0
        return GpsPosition(
            0,
            rng.uniform(-80, 80),
            rng.uniform(-180, 180),
            rng.uniform(-50, 3000),
            sigma,
            sigma,
            rng.randrange(10, 8000) / 1000.0,
            rng.choice((1, 2, 3, 4, 5, 6)),
            rng.choice((-1, 4, 12, 25)),
            sensor_time_ns=ms,
            instance=rng.randrange(2),
        )
    if kind == 3:
        return BaroSample(
            0,
            rng.uniform(70_000, 102_000),
            rng.randrange(-2000, 5000) / 100.0,
            sensor_time_ns=ms,
            instance=rng.randrange(3),
        )
    if kind == 4:
        if rng.random() < 0.5:  # a sonar: 0.2-10 m; a radar altimeter: 0.5-500 m
            return SonarRange(
                0, rng.randrange(20, 1000) / 100.0, rng.random() > 0.2, sensor_time_ns=ms
            )
        return RadarRange(
            0, rng.randrange(50, 50_000) / 100.0, rng.random() > 0.2, sensor_time_ns=ms, instance=1
        )
    if kind == 5:
        q = euler_to_quaternion(g(0, 0.2), g(0, 0.2), rng.uniform(-math.pi, math.pi))
        return NavState(0, qw=q[0], qx=q[1], qy=q[2], qz=q[3], sensor_time_ns=ms)
    if kind == 6:
        p, v = [g(0, 300) for _ in range(3)], [g(0, 10) for _ in range(3)]
        return NavState(
            0,
            pn_m=p[0],
            pe_m=p[1],
            pd_m=p[2],
            vn_mps=v[0],
            ve_mps=v[1],
            vd_mps=v[2],
            sensor_time_ns=ms,
        )
    if kind == 8:
        return PowerSample(
            0, current_a=rng.randrange(-500, 20_000) / 100.0, instance=rng.randrange(2)
        )
    if kind == 9:
        return PowerSample(0, throttle=rng.randrange(0, 101) / 100.0)
    return NavState(
        0,
        rng.uniform(-80, 80),
        rng.uniform(-180, 180),
        rng.uniform(0, 3000),
        vn_mps=g(0, 10),
        ve_mps=g(0, 10),
        vd_mps=g(0, 2),
        sensor_time_ns=ms,
    )


def example_records(rng: random.Random, n: int) -> list[Record]:
    """``n`` varied records MAVLink carries, already quantised to its field types, so that
    decoding their frames gives them back exactly (t_ns = 0)."""
    out: list[Record] = []
    for i in range(n):
        raw = _random_record(rng, i % 10)
        # Canonical form: what the record's own frame decodes to.
        decoded = records_from_message(decode_frame(encode(raw)), MavlinkState(), 0)
        out.append(replace(decoded[0], t_ns=0))
    return out


def sniff(head: bytes) -> float:
    """Fraction of ``head`` in verified MAVLink frames (0 with fewer than two)."""
    return sniff_by_decoding(MavlinkDecoder, head)


registry.register(
    ProtocolSpec(
        name="mavlink",
        decoder=MavlinkDecoder,
        encode=encode,
        example_records=example_records,
        sniff=sniff,
        description="MAVLink v1/v2 (ardupilotmega dialect): IMU, GPS, mag, baro, rangefinders, power, onboard estimate",
        sensors=("imu", "gps", "mag", "baro", "sonar", "radar", "power"),
        checksummed=True,
    )
)
