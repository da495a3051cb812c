"""u-blox UBX, NMEA 0183 and RTCM 3 on one GNSS port (protocols ``ubx`` and ``nmea``).

A u-blox receiver port usually carries all three protocols interleaved, so
one :class:`GnssDecoder` frames all of them on the same byte stream:

* **UBX** — ``B5 62``, class, id, u16 length, payload, 8-bit Fletcher checksum
  over class..payload. Payloads longer than :data:`MAX_UBX_PAYLOAD` (8 KiB) are
  not waited for: the largest real messages (RXM-RAWX with 255 measurements,
  8 176 bytes; MON-SPAN; NAV-SAT) fit, and memory stays bounded on garbage.
* **NMEA 0183** — ``$`` or ``!`` … ``*hh`` CR LF (a bare LF is accepted: some
  Quectel and Septentrio receivers send it), XOR checksum over the characters
  between the start character and ``*``. A printable line without a checksum
  is implausible and skipped. The standard allows 82 characters; proprietary
  sentences are longer (u-blox ``PUBX,03`` reaches ~1.3 kB with many
  satellites), so lines up to :data:`MAX_NMEA_LENGTH` (2 KiB) are waited for.
* **RTCM 3** — ``D3``, 6 reserved zero bits + 10-bit length, payload, CRC-24Q
  (:func:`nav_tune._native.crc24q`). RTCM frames are only counted, by message
  number (``stats.count("RTCM1005")``).

``stats.messages`` counts each sub-protocol (``"ubx"``, ``"nmea"``, ``"rtcm"``;
their sum is ``stats.frames``) and each message by the libraries' identity
(``"NAV-PVT"``, ``"GNGGA"``, ``"PUBX00"``, ``"RTCM1077"`` …).

Field decoding goes through pyubx2 (``UBXReader.parse``) and pynmeagps
(``NMEAReader.parse``). To keep heavy messages cheap (pyubx2 takes ~2.5 ms per
RXM-RAWX), UBX messages that yield no records are named from pyubx2's own
message-ID table without parsing their payload, and RTCM frames from the 12-bit
message number in their header; the channel option ``full_parse=1`` parses
every frame with pyubx2 / pynmeagps / pyrtcm instead (a frame a library then
rejects is counted in ``stats.implausible``). Every NMEA sentence is parsed
(pynmeagps' proprietary identities such as ``PUBX00`` need it). A frame whose
checksum verifies but which a library rejects, or whose decoded fields are out
of range, is counted in ``stats.implausible`` and yields no record.

Records (units SI, NED, heights above the WGS-84 ellipsoid):

* UBX NAV-PVT → :class:`GpsPosition` (``height`` is the ellipsoidal height
  field) unless ``invalidLlh`` is set, and :class:`GpsVelocity` (velN/E/D) when
  ``gnssFixOK`` is set and ``sAcc > 0`` (an accuracy of 0 means "not
  estimated"). σ choice: u-blox does not define hAcc precisely; it is treated
  as the 2-D RMS (DRMS) error, so σ_n = σ_e = hAcc/√2; σ_d = vAcc; sAcc is used
  as the 1σ of every velocity axis. Fix type (MAVLink scale): no
  ``gnssFixOK`` or fixType 0 (no fix), 1 (dead reckoning only), 5 (time only) →
  1; fixType 2 → 2; fixType 3 or 4 (GNSS + dead reckoning) → 3, upgraded to 4
  with ``diffSoln``, 5 with ``carrSoln`` = float, 6 with ``carrSoln`` = fixed.
  ``sensor_time_ns``: GPS time (ns since 1980-01-06, GPS time scale) from the
  UTC date/time fields + ``nano`` + the GPS−UTC leap seconds of that date
  (table below, so 2008 data gets 14 s), when validDate, validTime and
  fullyResolved are all set; else None.
* UBX ESF-RAW / ESF-MEAS → :class:`ImuSample` when the six data types gyro x
  (14), y (13), z (5) and accel x (16), y (17), z (18) have arrived for one
  measurement epoch (same sensor time tag within
  :data:`MAX_IMU_TAG_SPREAD`; ESF-MEAS may split gyro and accel over two
  messages a few ms apart). Scaling per the u-blox interface description:
  gyro 2^-12 deg/s, accel 2^-10 m/s², 24-bit two's complement. Other types
  (wheel ticks, speed, gyro temperature 12) are only counted (by message).
  **Axes**: u-blox gives ESF data in its IMU frame, which the ZED-F9R
  integration manual defines as the installation frame (x forward, y right,
  z down — FRD) rotated by the configured IMU-mount angles; the samples are
  emitted in that frame (mount alignment is left to the tuner). **Sign**: the
  interface description does not state the accelerometer sign convention; the
  real capture ``pygpsdata-ESF.log`` reads +10.0 m/s² on z at rest, i.e. the
  receiver reports gravity positive along z-down, the negative of specific
  force, so accelerations are negated (:data:`ESF_ACCEL_SIGN`) to give specific
  force ((0, 0, −g) at rest, level). Gyros are used as reported. The ESF time
  tags are in an unspecified sensor clock, so ``sensor_time_ns`` is None.
  ``stream_meta["imu_axes"]`` records this axis convention.
* NMEA GGA → :class:`GpsPosition`: height = altitude MSL + geoid separation;
  when the sentence gives no separation the MSL altitude is used as is (the
  height is then off by the local geoid undulation, up to ~100 m, and
  ``stream_meta["gps_height_reference"]`` says so). Fix quality 0 → 1, 1 → 3,
  2 → 4, 3 (PPS) → 3, 4 → 6, 5 → 5, 6 (estimated) and others → 1.
  σ from a GST sentence with the same UTC time (stdLat, stdLong, stdAlt), never
  from HDOP (NaN otherwise). GGA may precede or follow its GST, so the rule is:
  on a port that has sent no GST yet a GGA is emitted at once; a GGA whose GST
  was already seen is emitted at once with its σ; otherwise it is held until a
  GST with its time arrives (→ σ), or a GST / GGA / other time-tagged sentence
  of a different time arrives, or the stream ends (→ σ NaN). A held record
  keeps the ``t_ns`` of its own GGA. A GST without a time matches nothing.
* NMEA RMC (status A, mode not N) → :class:`GpsVelocity` from speed over ground
  and course (vd and σ NaN). VTG gives the same only while no RMC has been seen
  on the port (receivers send both; RMC wins, it carries time and date).
* NMEA ``sensor_time_ns``: GPS time when a UTC date is known from an RMC or ZDA
  earlier in the stream (the date is advanced by a day when the time of day
  wraps past midnight), else None.
* Once a port has carried a NAV-PVT, NMEA GGA/RMC/VTG give no records (they
  would duplicate NAV-PVT's epochs); they are still counted.

Encoders. ``ubx``: a :class:`GpsPosition` becomes a NAV-PVT whose velocity has
sAcc = 0 (so it decodes to exactly that position); a :class:`GpsVelocity` a
NAV-PVT with ``invalidLlh`` set (decodes to exactly that velocity); an
:class:`ImuSample` an ESF-RAW with the six data types. :func:`encode_nav_pvt`
writes one NAV-PVT carrying both a position and a velocity (for simulators).
``nmea``: a :class:`GpsPosition` becomes [ZDA] [GST] GGA — ZDA (the date) only
when the record has a time, GST only when it has a time and a σ (a GST without
a time would match nothing), the GGA last so the record completes with the last
byte of its encoding; a :class:`GpsVelocity` becomes an RMC (vd, σ and latency
are dropped: RMC has no field for them). NMEA time is truncated to 10 ms. The
encoders write geoid separation 0 and hMSL = height (no geoid model), so MSL
fields carry the ellipsoidal height. Every encoding is a whole number of frames
and decodes independently of its neighbours; the example records encode to
one frame each (NMEA positions without time and σ), so that a corrupted frame
loses exactly its own record.
"""

from __future__ import annotations

import bisect
import datetime as dt
import functools
import importlib
import itertools
import logging
import math
import operator
import random
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass, fields, replace
from typing import ClassVar

import pynmeagps
import pyrtcm
import pyubx2
from pynmeagps import NMEAMessage, NMEAReader
from pyrtcm import RTCMReader
from pyubx2 import UBXReader

from nav_tune.log import (
    ELLIPSOID,
    FIX_2D,
    FIX_3D,
    FIX_DGPS,
    FIX_NONE,
    FIX_RTK_FIXED,
    FIX_RTK_FLOAT,
    GEODETIC,
    MSL,
    PositionReference,
)
from nav_tune.parsers import registry
from nav_tune.parsers.base import FramedDecoder, ProtocolSpec, Scan
from nav_tune.parsers.records import NAN, Decoded, GpsPosition, GpsVelocity, ImuSample, Record

logger = logging.getLogger(__name__)

# The C++ CRC-24Q (nanobind; no type stub is shipped, so it is typed here).
crc24q: Callable[[bytes], int] = importlib.import_module("nav_tune._native").crc24q

MAX_UBX_PAYLOAD = 8192
"""Longest UBX payload waited for (bytes); longer length fields are not frames."""
MAX_NMEA_LENGTH = 2048
"""Longest NMEA sentence waited for, start character to LF inclusive (bytes)."""
MAX_RTCM_PAYLOAD = 1023
"""RTCM 3 payload length limit (10-bit length field)."""
MAX_IMU_TAG_SPREAD = 20
"""Largest time-tag difference (sensor clock units, ms for ESF-MEAS) between the
gyro and accel data types assembled into one ImuSample."""
ESF_ACCEL_SIGN = -1.0
"""u-blox ESF accel data → specific force (see the module docstring)."""
IMU_AXES_NOTE = (
    "u-blox ESF IMU frame: installation frame FRD rotated by the receiver's IMU-mount angles "
    "(rotation not applied); accel sign inverted to specific force"
)
HEIGHT_MSL_GGA = "MSL, not ellipsoidal, where GGA gave no geoid separation"

_GYRO_SCALE = 2.0**-12 * math.pi / 180.0  # raw → rad/s
_ACCEL_SCALE = 2.0**-10  # raw → m/s²
_GYRO_AXES = {14: 0, 13: 1, 5: 2}  # ESF data type → x, y, z
_ACCEL_AXES = {16: 0, 17: 1, 18: 2}
_KNOT = 1852.0 / 3600.0  # m/s per knot

# --- GPS time ------------------------------------------------------------------------

_NS = 1_000_000_000
_DAY_NS = 86_400 * _NS
_GPS_EPOCH_ORDINAL = dt.date(1980, 1, 6).toordinal()
# GPS − UTC (s) from each UTC date on (IERS Bulletin C; none since 2017-01-01).
_LEAPS = (
    ((1981, 7, 1), 1), ((1982, 7, 1), 2), ((1983, 7, 1), 3), ((1985, 7, 1), 4),
    ((1988, 1, 1), 5), ((1990, 1, 1), 6), ((1991, 1, 1), 7), ((1992, 7, 1), 8),
    ((1993, 7, 1), 9), ((1994, 7, 1), 10), ((1996, 1, 1), 11), ((1997, 7, 1), 12),
    ((1999, 1, 1), 13), ((2006, 1, 1), 14), ((2009, 1, 1), 15), ((2012, 7, 1), 16),
    ((2015, 7, 1), 17), ((2017, 1, 1), 18),
)  # fmt: skip
_LEAP_ORDINALS = [dt.date(*ymd).toordinal() for ymd, _ in _LEAPS]
_LEAP_COUNTS = [n for _, n in _LEAPS]
# GPS time (ns) at which each leap count takes effect.
_LEAP_GPS_NS = [
    (o - _GPS_EPOCH_ORDINAL) * _DAY_NS + n * _NS
    for o, n in zip(_LEAP_ORDINALS, _LEAP_COUNTS, strict=True)
]


def leap_seconds(utc_ordinal: int) -> int:
    """GPS − UTC in seconds on the UTC day with proleptic ordinal ``utc_ordinal``."""
    i = bisect.bisect_right(_LEAP_ORDINALS, utc_ordinal)
    return _LEAP_COUNTS[i - 1] if i else 0


def utc_to_gps_ns(utc_ordinal: int, tod_ns: int) -> int | None:
    """GPS time (ns since the GPS epoch) of UTC day ``utc_ordinal`` + ``tod_ns`` ns
    (``tod_ns`` ≥ 86 400 s denotes the inserted leap second 23:59:60); None before 1980-01-06."""
    if utc_ordinal < _GPS_EPOCH_ORDINAL:
        return None
    return (utc_ordinal - _GPS_EPOCH_ORDINAL) * _DAY_NS + tod_ns + leap_seconds(utc_ordinal) * _NS


def gps_to_utc(gps_ns: int) -> tuple[int, int]:
    """Inverse of :func:`utc_to_gps_ns`: (UTC day ordinal, ns of day; ≥ 86 400 s in a leap second)."""
    i = bisect.bisect_right(_LEAP_GPS_NS, gps_ns)
    leap = _LEAP_COUNTS[i - 1] if i else 0
    days, tod = divmod(gps_ns - leap * _NS, _DAY_NS)
    ordinal = _GPS_EPOCH_ORDINAL + days
    if leap_seconds(ordinal) != leap:  # inside the inserted second: 23:59:60 of the day before
        ordinal, tod = ordinal - 1, tod + _DAY_NS
    return ordinal, tod


def _pvt_gps_ns(f: Mapping[str, int]) -> int | None:
    """GPS time of NAV-PVT's UTC fields (year … second, nano); None if they are out of range."""
    h, mi, s, nano = f["hour"], f["min"], f["second"], f["nano"]
    if not (0 <= h < 24 and 0 <= mi < 60 and 0 <= s <= 60 and -_NS < nano < _NS):
        return None
    try:
        ordinal = dt.date(f["year"], f["month"], f["day"]).toordinal()
    except ValueError:
        return None
    return utc_to_gps_ns(ordinal, ((h * 60 + mi) * 60 + s) * _NS + nano)


def _tod_ns(t: object) -> int | None:
    """ns of day of a pynmeagps time field (a ``datetime.time``; '' when empty)."""
    if not isinstance(t, dt.time):
        return None
    return ((t.hour * 60 + t.minute) * 60 + t.second) * _NS + t.microsecond * 1000


# --- checksums and framing -----------------------------------------------------------


def ubx_checksum(body: bytes) -> bytes:
    """The 2-byte UBX Fletcher checksum of ``body`` (class, id, length, payload)."""
    ck_a = sum(body) & 0xFF
    ck_b = sum(itertools.accumulate(body)) & 0xFF  # CK_B sums the running CK_A values
    return bytes((ck_a, ck_b))


def nmea_checksum(content: bytes) -> int:
    """XOR of the NMEA characters between the start character and ``*``."""
    return functools.reduce(operator.xor, content, 0)


def ubx_frame(msg_class: int, msg_id: int, payload: bytes) -> bytes:
    """A complete UBX frame."""
    body = struct.pack("<BBH", msg_class, msg_id, len(payload)) + payload
    return b"\xb5\x62" + body + ubx_checksum(body)


# Candidate check results.
_FRAME, _INCOMPLETE, _NOT_FRAME, _BAD_CRC, _IMPLAUSIBLE = range(5)
_Check = tuple[int, int]  # (result, frame length)
_SYNCS = (b"\xb5\x62", b"$", b"!", b"\xd3")
_TEXT = bytes(range(0x20, 0x7F))
_HEX = frozenset(b"0123456789ABCDEFabcdef")


def _check_ubx(buf: bytes, c: int, n: int) -> _Check:
    if n - c < 6:
        return _INCOMPLETE, 0
    length = buf[c + 4] | buf[c + 5] << 8
    if length > MAX_UBX_PAYLOAD:
        return _NOT_FRAME, 0
    end = c + 8 + length
    if end > n:
        return _INCOMPLETE, 0
    ok = ubx_checksum(buf[c + 2 : end - 2]) == buf[end - 2 : end]
    return (_FRAME, end - c) if ok else (_BAD_CRC, 0)


def _check_rtcm(buf: bytes, c: int, n: int) -> _Check:
    if n - c < 3:
        return _INCOMPLETE, 0
    if buf[c + 1] & 0xFC:  # the 6 reserved bits must be zero
        return _NOT_FRAME, 0
    end = c + 6 + ((buf[c + 1] & 0x03) << 8 | buf[c + 2])
    if end > n:
        return _INCOMPLETE, 0
    return (_FRAME, end - c) if crc24q(buf[c:end]) == 0 else (_BAD_CRC, 0)


def _bad_text(body: bytes) -> bool:
    """Non-printable bytes, or a start character (a new sentence began: this one is a fragment)."""
    return bool(body.translate(None, _TEXT)) or b"$" in body or b"!" in body


def _check_nmea(buf: bytes, c: int, n: int) -> _Check:
    window = min(n, c + MAX_NMEA_LENGTH)
    lf = buf.find(b"\n", c + 1, window)
    body = buf[c + 1 : lf if lf >= 0 else window]
    if body.endswith(b"\r"):
        body = body[:-1]
    if _bad_text(body):
        return _NOT_FRAME, 0
    if lf < 0:
        return (_NOT_FRAME, 0) if window - c >= MAX_NMEA_LENGTH else (_INCOMPLETE, 0)
    if len(body) < 4 or body[-3] != 0x2A or body[-2] not in _HEX or body[-1] not in _HEX:
        # A line that starts like a sentence (talker letters) but has no checksum.
        return (_IMPLAUSIBLE, 0) if body[:2].isalpha() and body[:2].isupper() else (_NOT_FRAME, 0)
    ok = nmea_checksum(body[:-3]) == int(body[-2:], 16)
    return (_FRAME, lf + 1 - c) if ok else (_BAD_CRC, 0)


_CHECKERS: dict[int, Callable[[bytes, int, int], _Check]] = {
    0xB5: _check_ubx,
    0x24: _check_nmea,
    0x21: _check_nmea,
    0xD3: _check_rtcm,
}


def _next_sync(buf: bytes, start: int, cache: list[int]) -> int:
    """Position of the next sync pattern at or after ``start`` (len(buf) if none).

    ``cache[k]`` holds the last position found for pattern k (len(buf): none left),
    so each pattern is searched with bytes.find only when passed."""
    for k, sync in enumerate(_SYNCS):
        if cache[k] < start:
            i = buf.find(sync, start)
            cache[k] = i if i >= 0 else len(buf)
    return min(cache)


# --- library parsing -----------------------------------------------------------------

_UBX_ERRORS: tuple[type[Exception], ...] = (
    pyubx2.UBXParseError,
    pyubx2.UBXMessageError,
    pyubx2.UBXTypeError,
    pyubx2.UBXStreamError,
)
_NMEA_ERRORS: tuple[type[Exception], ...] = (
    pynmeagps.NMEAParseError,
    pynmeagps.NMEAMessageError,
    pynmeagps.NMEATypeError,
    pynmeagps.NMEAStreamError,
)
_RTCM_ERRORS: tuple[type[Exception], ...] = (
    pyrtcm.RTCMParseError,
    pyrtcm.RTCMMessageError,
    pyrtcm.RTCMTypeError,
    pyrtcm.RTCMStreamError,
)
# Field extraction can still meet values of unexpected types on fuzzed frames.
_FIELD_ERRORS = (ValueError, TypeError, ArithmeticError, AttributeError, IndexError, KeyError)


def _library_parse(
    parse: Callable[[bytes], object], frame: bytes, errors: tuple[type[Exception], ...]
) -> object | None:
    """``parse(frame)``, or None when the library rejects the frame."""
    try:
        return parse(frame)
    except errors as exc:
        logger.debug("library rejected a checksum-valid frame: %s", exc)
    except Exception:  # library bugs on fuzzed frames (struct.error, IndexError …) must not escape
        logger.debug("library failed on a checksum-valid frame", exc_info=True)
    return None


def _parse_ubx(frame: bytes) -> object:
    """pyubx2 parse as a receiver output (GET); failing that as a host command (SET/POLL),
    which captures made with u-center contain too."""
    try:
        return UBXReader.parse(frame)
    except pyubx2.UBXMessageError:
        return UBXReader.parse(frame, msgmode=pyubx2.SETPOLL)


def _ubx_identity(frame: bytes) -> str:
    """The name pyubx2's ``UBXMessage.identity`` gives this frame, from its message-ID table
    (MGA messages except MGA-DBD are named by their first payload byte, as pyubx2 does)."""
    key = frame[2:4]
    if frame[2] == 0x13 and frame[3] != 0x80 and len(frame) > 8:
        key += frame[6:7]
    name = pyubx2.UBX_MSGIDS.get(key)
    if isinstance(name, str):
        return name
    cls = pyubx2.UBX_CLASSES.get(frame[2:3], "UNKNOWN")
    return f"{cls}-{frame[2]:02x}{frame[3]:02x}-NOMINAL"


def _int_attr(msg: object, name: str) -> int | None:
    value = getattr(msg, name, None)
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _float_attr(msg: object, name: str) -> float | None:
    value = getattr(msg, name, None)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    f = float(value)
    return f if math.isfinite(f) else None


def _int_fields(msg: object, names: tuple[str, ...]) -> dict[str, int] | None:
    """The integer attributes ``names`` of a parsed message; None if one is missing."""
    out: dict[str, int] = {}
    for name in names:
        value = _int_attr(msg, name)
        if value is None:
            return None
        out[name] = value
    return out


def _signed24(value: int) -> int:
    return value - (1 << 24) if value & 0x800000 else value


def _ubx_fix_type(fix_type: int, fix_ok: int, diff: int, carr: int) -> int:
    """NAV-PVT fixType + flags → MAVLink GPS_FIX_TYPE (see the module docstring)."""
    if not fix_ok or fix_type not in (2, 3, 4):
        return FIX_NONE
    if fix_type == 2:
        return FIX_2D
    if carr == 2:
        return FIX_RTK_FIXED
    if carr == 1:
        return FIX_RTK_FLOAT
    return FIX_DGPS if diff else FIX_3D


_GGA_FIX = {0: FIX_NONE, 1: FIX_3D, 2: FIX_DGPS, 3: FIX_3D, 4: FIX_RTK_FIXED, 5: FIX_RTK_FLOAT}
_PVT_FIELDS = (
    "year", "month", "day", "hour", "min", "second", "nano", "validDate", "validTime",
    "fullyResolved", "fixType", "gnssFixOk", "diffSoln", "carrSoln", "numSV", "height", "hMSL",
    "hAcc", "vAcc", "velN", "velE", "velD", "sAcc", "invalidLlh",
)  # fmt: skip
_NAV_PVT_LENGTHS = (84, 92)  # protocol 14 (u-blox 7) and ≥ 15
_UBX_DECODED = frozenset({"NAV-PVT", "ESF-RAW", "ESF-MEAS"})


@dataclass(frozen=True)
class _Gst:
    """The most recent GST: its UTC time of day and 1σ north, east, down (NaN: empty)."""

    tod: int | None
    sigmas: tuple[float, float, float]

    def apply(self, fix: GpsPosition) -> GpsPosition:
        n, e, d = self.sigmas
        return replace(fix, sigma_n_m=n, sigma_e_m=e, sigma_d_m=d)


@dataclass(frozen=True)
class _HeldFix:
    """A GGA position waiting for the GST of its epoch."""

    record: GpsPosition
    tod: int | None


_Six = tuple[float, float, float, float, float, float]  # accel x y z, gyro x y z


class _ImuAssembler:
    """Collects ESF gyro/accel data types into complete six-axis samples."""

    def __init__(self) -> None:
        self._values: dict[int, int] = {}
        self._tag = 0

    def add(self, data_type: int, value: int, tag: int) -> _Six | None:
        """Add one datum; the sample (accel x y z, gyro x y z) when it completes one."""
        if data_type not in _GYRO_AXES and data_type not in _ACCEL_AXES:
            return None
        spread = (tag - self._tag + (1 << 31)) % (1 << 32) - (1 << 31)  # u32 wrap-around
        if self._values and (data_type in self._values or abs(spread) > MAX_IMU_TAG_SPREAD):
            self._values = {}  # a new epoch began before the last one completed: drop it
        if not self._values:
            self._tag = tag
        self._values[data_type] = value
        if len(self._values) < 6:
            return None
        v, self._values = self._values, {}
        ax, ay, az = (ESF_ACCEL_SIGN * v[t] * _ACCEL_SCALE for t in _ACCEL_AXES)
        gx, gy, gz = (v[t] * _GYRO_SCALE for t in _GYRO_AXES)
        return ax, ay, az, gx, gy, gz


class GnssDecoder(FramedDecoder):
    """Decoder of a GNSS port carrying UBX, NMEA 0183 and RTCM 3 mixed (see the module docstring).

    Option ``full_parse`` ("1"/"true"): parse every frame with its library.
    """

    protocol: ClassVar[str] = "gnss"

    def __init__(self, options: Mapping[str, str] | None = None) -> None:
        super().__init__(options)
        self._full_parse = self.options.get("full_parse", "").lower() in ("1", "true", "yes")
        self.frame_bytes = {"ubx": 0, "nmea": 0, "rtcm": 0}  # bytes in verified frames
        self._seen_nav_pvt = False
        self._seen_rmc = False
        self._date: tuple[int, int] | None = None  # (UTC day ordinal, ns of day it was given at)
        self._gst: _Gst | None = None
        self._held: _HeldFix | None = None
        self._imu = _ImuAssembler()

    # Framing is hand-written: pyubx2's UBXReader is a blocking stream reader that cannot
    # resume a frame across the recorder's chunks (each with its own host time) nor report
    # the bytes it skipped. Candidates are found with bytes.find, never a per-byte loop.
    def _scan(self, buffer: bytes, final: bool) -> Scan:
        n = len(buffer)
        frames: list[tuple[int, int]] = []
        crc_errors = skipped = 0
        pos = search = 0  # pos: first byte neither in a frame nor counted as skipped
        cache = [-1] * len(_SYNCS)
        truncated = False
        while (c := _next_sync(buffer, search, cache)) < n:
            result, length = _CHECKERS[buffer[c]](buffer, c, n)
            if result == _FRAME:
                skipped += c - pos
                frames.append((c, length))
                pos = search = c + length
                truncated = False
                continue
            if result == _INCOMPLETE:
                if not final:
                    return Scan(frames, crc_errors, skipped + c - pos, consumed=c)
                truncated = True
            elif result == _BAD_CRC:
                crc_errors += 1
            elif result == _IMPLAUSIBLE:
                self.stats.implausible += 1
            search = c + 1
        # A trailing B5 may be the first half of a UBX sync split across chunks.
        end = n - 1 if not final and pos < n and buffer[-1] == 0xB5 else n
        return Scan(frames, crc_errors, skipped + end - pos, consumed=end, truncated=truncated)

    def _finish(self) -> list[Decoded]:
        return [*super()._finish(), *self._flush_held()]

    def _decode_frame(self, frame: bytes, t_ns: int) -> list[Record]:
        kind = "ubx" if frame[0] == 0xB5 else "rtcm" if frame[0] == 0xD3 else "nmea"
        self.stats.count(kind)
        self.frame_bytes[kind] += len(frame)
        if kind == "ubx":
            return self._decode_ubx(frame, t_ns)
        if kind == "rtcm":
            self._decode_rtcm(frame)
            return []
        return self._decode_nmea(frame, t_ns)

    # --- RTCM ---

    def _decode_rtcm(self, frame: bytes) -> None:
        if self._full_parse:
            msg = _library_parse(RTCMReader.parse, frame, _RTCM_ERRORS)
            if msg is None:
                self.stats.implausible += 1
                return
            self.stats.count(f"RTCM{getattr(msg, 'identity', '?')}")
        elif len(frame) >= 8:  # payload starts with the 12-bit message number
            self.stats.count(f"RTCM{frame[3] << 4 | frame[4] >> 4}")

    # --- UBX ---

    def _decode_ubx(self, frame: bytes, t_ns: int) -> list[Record]:
        name = _ubx_identity(frame)
        if name not in _UBX_DECODED and not self._full_parse:
            self.stats.count(name)
            return []
        msg = _library_parse(_parse_ubx, frame, _UBX_ERRORS)
        if msg is None:
            self.stats.implausible += 1
            return []
        name = str(getattr(msg, "identity", name))
        self.stats.count(name)
        builder = {"NAV-PVT": self._nav_pvt, "ESF-RAW": self._esf_raw, "ESF-MEAS": self._esf_meas}
        build = builder.get(name)
        if build is None:
            return []
        try:
            records = build(msg, len(frame) - 8, t_ns)
        except _FIELD_ERRORS:
            logger.debug("implausible %s fields", name, exc_info=True)
            records = None
        if records is None:
            self.stats.implausible += 1
            return []
        return records

    def _nav_pvt(self, msg: object, length: int, t_ns: int) -> list[Record] | None:
        f = _int_fields(msg, _PVT_FIELDS)
        lat, lon = _float_attr(msg, "lat"), _float_attr(msg, "lon")
        # pyubx2 zero-pads a short payload instead of rejecting it, hence the length check.
        if length not in _NAV_PVT_LENGTHS or f is None or lat is None or lon is None:
            return None
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            return None
        self._seen_nav_pvt = True
        stime = None
        if f["validDate"] and f["validTime"] and f["fullyResolved"]:
            stime = _pvt_gps_ns(f)
        records: list[Record] = []
        if not f["invalidLlh"]:
            undulation = (f["height"] - f["hMSL"]) * 1e-3  # the receiver's geoid, ellipsoid − MSL
            note = "UBX NAV-PVT height (ellipsoidal), hMSL beside it"
            self.declare_reference(
                "gps_position", PositionReference(GEODETIC, ELLIPSOID, None, undulation, note)
            )
            fix = _ubx_fix_type(f["fixType"], f["gnssFixOk"], f["diffSoln"], f["carrSoln"])
            sigma_h = f["hAcc"] * 1e-3 / math.sqrt(2.0)
            records.append(
                GpsPosition(t_ns, lat, lon, f["height"] * 1e-3, sigma_h, sigma_h, f["vAcc"] * 1e-3,
                            fix, f["numSV"], stime)
            )  # fmt: skip
        if f["gnssFixOk"] and f["sAcc"] > 0:
            s = f["sAcc"] * 1e-3
            vel = (f["velN"] * 1e-3, f["velE"] * 1e-3, f["velD"] * 1e-3)
            records.append(GpsVelocity(t_ns, *vel, s, s, s, sensor_time_ns=stime))
        return records

    def _esf_raw(self, msg: object, length: int, t_ns: int) -> list[Record] | None:
        if length < 4 or (length - 4) % 8:
            return None
        records: list[Record] = []
        for i in range(1, (length - 4) // 8 + 1):
            # pyubx2 gives ESF-RAW's data and sTtag as raw X4 bytes: split the bitfield here.
            data, tag = getattr(msg, f"data_{i:02d}", None), getattr(msg, f"sTag_{i:02d}", None)
            if not isinstance(data, bytes) or not isinstance(tag, bytes):
                return None
            word = int.from_bytes(data, "little")
            sample = self._imu.add(
                word >> 24, _signed24(word & 0xFFFFFF), int.from_bytes(tag, "little")
            )
            if sample is not None:
                records.append(ImuSample(t_ns, *sample))
                self.stream_meta["imu_axes"] = IMU_AXES_NOTE
        return records

    def _esf_meas(self, msg: object, length: int, t_ns: int) -> list[Record] | None:
        head = _int_fields(msg, ("timeTag", "numMeas", "calibTtagValid"))
        if head is None or length != 8 + 4 * head["numMeas"] + 4 * bool(head["calibTtagValid"]):
            return None
        records: list[Record] = []
        for i in range(1, head["numMeas"] + 1):
            data = _int_fields(msg, (f"dataField_{i:02d}", f"dataType_{i:02d}"))
            if data is None:
                return None
            value = _signed24(data[f"dataField_{i:02d}"])
            sample = self._imu.add(data[f"dataType_{i:02d}"], value, head["timeTag"])
            if sample is not None:
                records.append(ImuSample(t_ns, *sample))
                self.stream_meta["imu_axes"] = IMU_AXES_NOTE
        return records

    # --- NMEA ---

    def _decode_nmea(self, frame: bytes, t_ns: int) -> list[Record]:
        msg = _library_parse(NMEAReader.parse, frame, _NMEA_ERRORS)
        if msg is None:  # rejected (or an unknown sentence pynmeagps returns None for)
            self.stats.implausible += 1
            return []
        self.stats.count(str(getattr(msg, "identity", "NMEA")))
        if getattr(msg, "talker", "P") == "P":  # proprietary sentences give no records
            return []
        msg_id = getattr(msg, "msgID", "")
        out: list[Record] = []
        held, tod = self._held, _tod_ns(getattr(msg, "time", None))
        if (
            held is not None
            and msg_id not in ("GGA", "GST")
            and tod is not None
            and tod != held.tod
        ):
            out = self._flush_held()  # a sentence of a later epoch: the GST is not coming
        handlers = {"GGA": self._gga, "GST": self._gst_sentence, "RMC": self._rmc, "VTG": self._vtg}
        try:
            if msg_id == "ZDA":
                self._zda(msg, tod)
            elif msg_id in handlers:
                out += handlers[msg_id](msg, tod, t_ns)
        except _FIELD_ERRORS:
            logger.debug("implausible NMEA %s fields", msg_id, exc_info=True)
            self.stats.implausible += 1
        return out

    def _flush_held(self) -> list[Record]:
        held, self._held = self._held, None
        return [held.record] if held is not None else []

    def _nmea_time(self, tod: int | None) -> int | None:
        if tod is None or self._date is None:
            return None
        ordinal, ref_tod = self._date
        if tod < ref_tod - _DAY_NS // 2:  # past midnight since the date was given
            ordinal += 1
        elif tod > ref_tod + _DAY_NS // 2:  # a late sentence from the day before
            ordinal -= 1
        return utc_to_gps_ns(ordinal, tod)

    def _gga(self, msg: object, tod: int | None, t_ns: int) -> list[Record]:
        out = self._flush_held()
        lat, lon = _float_attr(msg, "lat"), _float_attr(msg, "lon")
        if self._seen_nav_pvt or lat is None or lon is None or abs(lat) > 90 or abs(lon) > 180:
            return out
        alt, sep = _float_attr(msg, "alt"), _float_attr(msg, "sep")
        height = NAN if alt is None else alt + (sep or 0.0)
        if alt is not None and sep is None:
            self.stream_meta["gps_height_reference"] = HEIGHT_MSL_GGA
            msl = PositionReference(GEODETIC, MSL, note="GGA altitude, no geoid separation")
            self.declare_reference("gps_position", msl, replace=True)
        elif alt is not None and "gps_height_reference" not in self.stream_meta:
            note = "GGA altitude + geoid separation"
            self.declare_reference(
                "gps_position", PositionReference(GEODETIC, ELLIPSOID, None, sep, note)
            )
        quality, sats = _int_attr(msg, "quality"), _int_attr(msg, "numSV")
        fix = GpsPosition(
            t_ns, lat, lon, height,
            fix_type=_GGA_FIX.get(quality if quality is not None else 0, FIX_NONE),
            satellites=sats if sats is not None and sats >= 0 else -1,
            sensor_time_ns=self._nmea_time(tod),
        )  # fmt: skip
        if self._gst is None:  # this port sends no GST (so far): nothing to wait for
            return [*out, fix]
        if tod is not None and self._gst.tod == tod:
            return [*out, self._gst.apply(fix)]
        self._held = _HeldFix(fix, tod)
        return out

    def _gst_sentence(self, msg: object, tod: int | None, t_ns: int) -> list[Record]:
        sigmas = [_float_attr(msg, k) for k in ("stdLat", "stdLong", "stdAlt")]
        n, e, d = (NAN if s is None or s < 0 else s for s in sigmas)
        self._gst = gst = _Gst(tod, (n, e, d))
        held, self._held = self._held, None
        if held is None:
            return []
        return [gst.apply(held.record) if tod is not None and held.tod == tod else held.record]

    def _rmc(self, msg: object, tod: int | None, t_ns: int) -> list[Record]:
        self._seen_rmc = True
        day = getattr(msg, "date", None)
        if isinstance(day, dt.date) and tod is not None:
            self._date = (day.toordinal(), tod)
        if (
            self._seen_nav_pvt
            or getattr(msg, "status", "") != "A"
            or getattr(msg, "posMode", "") == "N"
        ):
            return []
        vel = _ground_velocity(_float_attr(msg, "spd"), _float_attr(msg, "cog"), _KNOT)
        if vel is None:
            return []
        return [GpsVelocity(t_ns, *vel, NAN, sensor_time_ns=self._nmea_time(tod))]

    def _vtg(self, msg: object, tod: int | None, t_ns: int) -> list[Record]:
        if self._seen_rmc or self._seen_nav_pvt or getattr(msg, "posMode", "") == "N":
            return []
        speed, unit = _float_attr(msg, "sogk"), 1.0 / 3.6
        if speed is None:
            speed, unit = _float_attr(msg, "sogn"), _KNOT
        vel = _ground_velocity(speed, _float_attr(msg, "cogt"), unit)
        return [] if vel is None else [GpsVelocity(t_ns, *vel, NAN)]

    def _zda(self, msg: object, tod: int | None) -> None:
        ymd = _int_fields(msg, ("year", "month", "day"))
        if ymd is not None and tod is not None:
            self._date = (dt.date(ymd["year"], ymd["month"], ymd["day"]).toordinal(), tod)


def _ground_velocity(
    speed: float | None, course_deg: float | None, unit: float
) -> tuple[float, float] | None:
    """(vn, ve) in m/s from speed over ground (in ``unit`` m/s) and true course (deg)."""
    if speed is None or speed < 0:
        return None
    if course_deg is None:  # receivers leave the course empty when not moving
        return (0.0, 0.0) if speed == 0 else None
    c = math.radians(course_deg)
    return speed * unit * math.cos(c), speed * unit * math.sin(c)


class UbxDecoder(GnssDecoder):
    """The mixed GNSS decoder registered as protocol ``ubx``."""

    protocol: ClassVar[str] = "ubx"


class NmeaDecoder(GnssDecoder):
    """The mixed GNSS decoder registered as protocol ``nmea``."""

    protocol: ClassVar[str] = "nmea"


# --- UBX encoding --------------------------------------------------------------------

# MAVLink fix type → NAV-PVT (fixType, gnssFixOK, diffSoln, carrSoln).
_FIX_TO_UBX = {
    FIX_NONE: (0, 0, 0, 0),
    FIX_2D: (2, 1, 0, 0),
    FIX_3D: (3, 1, 0, 0),
    FIX_DGPS: (3, 1, 1, 0),
    FIX_RTK_FLOAT: (3, 1, 1, 1),
    FIX_RTK_FIXED: (3, 1, 1, 2),
}
_U4_MAX = 0xFFFFFFFF
_NAV_PVT = struct.Struct("<IHBBBBBBIiBBBBiiiiIIiiiiiIIHHIihH")  # the 92-byte NAV-PVT payload


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _mm(value_m: float, name: str) -> int:
    if not math.isfinite(value_m) or abs(value_m) * 1000.0 >= 2**31:
        raise ValueError(f"NAV-PVT cannot carry {name} = {value_m}")
    return round(value_m * 1000.0)


def _accuracy_mm(value_m: float, name: str) -> int:
    if not math.isfinite(value_m) or value_m < 0:
        raise ValueError(f"NAV-PVT needs a finite, non-negative {name}, got {value_m}")
    return min(round(value_m * 1000.0), _U4_MAX)


def _pvt_time(gps_ns: int | None) -> tuple[int, tuple[int, ...], int]:
    """(iTOW ms, (year, month, day, hour, min, sec, valid flags), nano) of a GPS time."""
    if gps_ns is None:
        return 0, (0, 0, 0, 0, 0, 0, 0), 0
    if gps_ns < 0:
        raise ValueError(f"sensor_time_ns {gps_ns} is before the GPS epoch")
    ordinal, tod = gps_to_utc(gps_ns)
    seconds, nano = divmod(tod, _NS)
    if seconds >= 86_400:  # the inserted leap second, 23:59:60
        h, m, s = 23, 59, 60
    else:
        h, rest = divmod(seconds, 3600)
        m, s = divmod(rest, 60)
    day = dt.date.fromordinal(ordinal)
    return gps_ns // 1_000_000 % 604_800_000, (day.year, day.month, day.day, h, m, s, 0b111), nano


def encode_nav_pvt(position: GpsPosition | None, velocity: GpsVelocity | None) -> bytes:
    """One UBX NAV-PVT frame carrying ``position`` and/or ``velocity``.

    Without a position the frame has ``invalidLlh`` set; without a velocity sAcc = 0,
    so each decodes to exactly the records given. hAcc = √(σn² + σe²) (DRMS), vAcc = σd,
    sAcc = max velocity σ (at least 1 mm/s); hMSL = height (no geoid model). The time
    fields come from ``sensor_time_ns`` (both records must agree). Raises ValueError for
    values NAV-PVT cannot carry (NaN σ, fix types 0/7/8, out-of-range values).
    """
    if position is None and velocity is None:
        raise ValueError("encode_nav_pvt needs a position or a velocity")
    times = {r.sensor_time_ns for r in (position, velocity) if r is not None}
    if len(times) > 1:
        raise ValueError(f"position and velocity have different sensor times {times}")
    itow, utc, nano = _pvt_time(times.pop())
    lat = lon = height = 0
    h_acc = v_acc = _U4_MAX
    fix, num_sv, invalid_llh = (3, 1, 0, 0), 0, 1
    if position is not None:
        p = position
        if not (_finite(p.lat_deg, p.lon_deg) and abs(p.lat_deg) <= 90 and abs(p.lon_deg) <= 180):
            raise ValueError(f"NAV-PVT cannot carry lat/lon {p.lat_deg}, {p.lon_deg}")
        if p.fix_type not in _FIX_TO_UBX or not 0 <= p.satellites <= 255:
            raise ValueError(
                f"NAV-PVT cannot carry fix type {p.fix_type} / {p.satellites} satellites"
            )
        lat, lon = round(p.lat_deg * 1e7), round(p.lon_deg * 1e7)
        height = _mm(p.height_m, "height")
        h_acc = _accuracy_mm(math.hypot(p.sigma_n_m, p.sigma_e_m), "horizontal σ")
        v_acc = _accuracy_mm(p.sigma_d_m, "vertical σ")
        fix, num_sv, invalid_llh = _FIX_TO_UBX[p.fix_type], p.satellites, 0
    vel, s_acc, g_speed, head = (0, 0, 0), 0, 0, 0
    if velocity is not None:
        v = velocity
        vel = (_mm(v.vn_mps, "vn"), _mm(v.ve_mps, "ve"), _mm(v.vd_mps, "vd"))
        sigmas = (v.sigma_vn_mps, v.sigma_ve_mps, v.sigma_vd_mps)
        if not _finite(*sigmas):  # max() would silently drop a NaN
            raise ValueError(f"NAV-PVT needs finite velocity σ, got {sigmas}")
        s_acc = max(1, _accuracy_mm(max(sigmas), "velocity σ"))
        g_speed = round(math.hypot(vel[0], vel[1]))
        head = round(math.degrees(math.atan2(vel[1], vel[0])) % 360.0 * 1e5) % 36_000_000
    fix_type, fix_ok, diff, carr = fix
    flags = fix_ok | diff << 1 | carr << 6
    payload = _NAV_PVT.pack(
        itow, *utc, 20 if utc[6] else _U4_MAX, nano, fix_type, flags, 0, num_sv, lon, lat,
        height, height, h_acc, v_acc, *vel, g_speed, head, s_acc, 0, 0, invalid_llh, 0, 0, 0, 0,
    )  # fmt: skip
    return ubx_frame(0x01, 0x07, payload)


def encode_esf_raw(sample: ImuSample) -> bytes:
    """One UBX ESF-RAW frame with the six gyro/accel data types of ``sample`` (time tag 0)."""
    gyro = (sample.gyro_x_radps, sample.gyro_y_radps, sample.gyro_z_radps)
    accel = (sample.accel_x_mps2, sample.accel_y_mps2, sample.accel_z_mps2)
    words = []
    for types, values, scale in (
        (_GYRO_AXES, gyro, _GYRO_SCALE),
        (_ACCEL_AXES, accel, ESF_ACCEL_SIGN * _ACCEL_SCALE),
    ):
        for data_type, value in zip(types, values, strict=True):
            raw = round(value / scale) if math.isfinite(value) else None
            if raw is None or not -(1 << 23) <= raw < 1 << 23:
                raise ValueError(f"ESF-RAW cannot carry {value} (data type {data_type})")
            words.append(struct.pack("<II", data_type << 24 | raw & 0xFFFFFF, 0))
    return ubx_frame(0x10, 0x03, bytes(4) + b"".join(words))


def encode_ubx(record: Record) -> bytes:
    """NAV-PVT for a GpsPosition or a GpsVelocity, ESF-RAW for an ImuSample."""
    if isinstance(record, GpsPosition):
        return encode_nav_pvt(record, None)
    if isinstance(record, GpsVelocity):
        return encode_nav_pvt(None, record)
    if isinstance(record, ImuSample):
        return encode_esf_raw(record)
    raise ValueError(f"protocol ubx cannot carry {type(record).__name__}")


# --- NMEA encoding -------------------------------------------------------------------

_FIX_TO_GGA = {FIX_NONE: 0, FIX_3D: 1, FIX_DGPS: 2, FIX_RTK_FIXED: 4, FIX_RTK_FLOAT: 5}
_TALKER = "GN"


def _nmea(msg_id: str, **fields: object) -> bytes:
    """One sentence built by pynmeagps (7-decimal minutes, real checksum)."""
    return bytes(NMEAMessage(_TALKER, msg_id, pynmeagps.GET, hpnmeamode=1, **fields).serialize())


def _nmea_utc(gps_ns: int | None) -> tuple[dt.time, dt.date] | None:
    """UTC time of day (truncated to the 10 ms NMEA resolution) and date of a GPS time."""
    if gps_ns is None:
        return None
    ordinal, tod = gps_to_utc(gps_ns)
    if gps_ns < 0 or tod >= _DAY_NS:
        raise ValueError(
            f"NMEA cannot carry sensor_time_ns {gps_ns} (before 1980 or a leap second)"
        )
    seconds, frac = divmod(tod // 10_000_000, 100)
    h, rest = divmod(seconds, 3600)
    return dt.time(h, rest // 60, rest % 60, frac * 10_000), dt.date.fromordinal(ordinal)


def _opt(value: float, digits: int = 4) -> float | str:
    return round(value, digits) if math.isfinite(value) else ""


def _encode_position_nmea(p: GpsPosition) -> bytes:
    if not (_finite(p.lat_deg, p.lon_deg) and abs(p.lat_deg) <= 90 and abs(p.lon_deg) <= 180):
        raise ValueError(f"GGA cannot carry lat/lon {p.lat_deg}, {p.lon_deg}")
    if p.fix_type not in _FIX_TO_GGA:
        raise ValueError(f"GGA cannot carry fix type {p.fix_type}")
    utc = _nmea_utc(p.sensor_time_ns)
    time: dt.time | str = utc[0] if utc else ""
    out = []
    if utc is not None:  # the date, so the GGA's GPS time is known on its own
        day = utc[1]
        out.append(
            _nmea(
                "ZDA", time=time, day=day.day, month=day.month, year=day.year, ltzh="00", ltzn="00"
            )
        )
        sigmas = (p.sigma_n_m, p.sigma_e_m, p.sigma_d_m)
        if any(math.isfinite(s) for s in sigmas):  # a GST without a time would match nothing
            horiz = [s for s in sigmas[:2] if math.isfinite(s)]
            out.append(
                _nmea("GST", time=time, rangeRms="", stdMajor=_opt(max(horiz, default=NAN)),
                      stdMinor=_opt(min(horiz, default=NAN)),
                      orient=0.0 if p.sigma_n_m >= p.sigma_e_m else 90.0,
                      stdLat=_opt(p.sigma_n_m), stdLong=_opt(p.sigma_e_m), stdAlt=_opt(p.sigma_d_m))
            )  # fmt: skip
    out.append(
        _nmea("GGA", time=time, lat=p.lat_deg, lon=p.lon_deg,  # pynmeagps sets N/S, E/W
              quality=_FIX_TO_GGA[p.fix_type], numSV=p.satellites if p.satellites >= 0 else "",
              HDOP="", alt=_opt(p.height_m), altUnit="M", sep=0.0, sepUnit="M", diffAge="",
              diffStation="")
    )  # fmt: skip
    return b"".join(out)


def _encode_velocity_nmea(v: GpsVelocity) -> bytes:
    if not _finite(v.vn_mps, v.ve_mps):
        raise ValueError(f"RMC cannot carry velocity {v.vn_mps}, {v.ve_mps}")
    speed = round(math.hypot(v.vn_mps, v.ve_mps) / _KNOT, 4)
    course = (
        round(math.degrees(math.atan2(v.ve_mps, v.vn_mps)) % 360.0, 4) % 360.0 if speed else 0.0
    )
    utc = _nmea_utc(v.sensor_time_ns)
    time, day = utc if utc else ("", "")
    return _nmea(
        "RMC", time=time, status="A", lat="", NS="", lon="", EW="", spd=speed, cog=course, date=day,
        mv="", mvEW="", posMode="A", navStatus="V",
    )  # fmt: skip


def encode_nmea(record: Record) -> bytes:
    """[ZDA] [GST] GGA for a GpsPosition, RMC for a GpsVelocity (vd, σ and latency dropped)."""
    if isinstance(record, GpsPosition):
        return _encode_position_nmea(record)
    if isinstance(record, GpsVelocity):
        return _encode_velocity_nmea(record)
    raise ValueError(f"protocol nmea cannot carry {type(record).__name__}")


# --- examples and sniffing -----------------------------------------------------------


def _close(name: str, a: object, b: object) -> bool:
    """Whether field ``name`` survived encoding within the protocols' quantisation."""
    if isinstance(a, float) and isinstance(b, float):
        tol = 1e-6 if name in ("lat_deg", "lon_deg") else 1e-3
        return (math.isnan(a) and math.isnan(b)) or abs(a - b) <= tol
    if name == "sensor_time_ns" and isinstance(a, int) and isinstance(b, int):
        return 0 <= a - b < 10_000_000  # NMEA truncates to 10 ms
    return a == b


def _canonical(record: Record, encode: Callable[[Record], bytes]) -> Record:
    """``record`` as its encoding decodes (quantised exactly as the protocol quantises it);
    checks that the decoded record is ``record`` up to that quantisation."""
    dec = GnssDecoder()
    out = dec.feed(encode(record), 0) + dec.finish()
    if len(out) != 1 or type(out[0]) is not type(record):
        raise RuntimeError(f"{record!r} encodes to {out!r}")
    for f in fields(record):
        if not _close(f.name, getattr(record, f.name), getattr(out[0], f.name)):
            raise RuntimeError(f"{f.name} of {record!r} decodes as {out[0]!r}")
    return out[0]


def _example_times(rng: random.Random, n: int) -> list[int]:
    """Strictly increasing GPS times on 10 ms ticks (2018–2030, no leap seconds), so that no
    two example records share an epoch."""
    t = round(rng.uniform(1.2e18, 1.6e18)) // 10_000_000 * 10_000_000
    times = []
    for _ in range(n):
        t += rng.randrange(20, 200) * 10_000_000
        times.append(t)
    return times


def _example_position(
    rng: random.Random, t: int | None, fixes: tuple[int, ...], sigma: bool, sats: int
) -> GpsPosition:
    h_acc, v_acc = rng.randrange(5, 20_000), rng.randrange(5, 30_000)
    s_h, s_v = (h_acc * 1e-3 / math.sqrt(2.0), v_acc * 1e-3) if sigma else (NAN, NAN)
    lat, lon, height = (
        rng.uniform(-85.0, 85.0),
        rng.uniform(-180.0, 180.0),
        rng.uniform(-200.0, 9e3),
    )
    return GpsPosition(0, lat, lon, height, s_h, s_h, s_v, rng.choice(fixes), sats, t)


def example_records_ubx(rng: random.Random, n: int) -> list[Record]:
    """NAV-PVT positions and velocities and ESF-RAW IMU samples, quantised as UBX carries them."""
    out: list[Record] = []
    for t in _example_times(rng, n):
        stime = t if rng.random() < 0.8 else None
        kind = rng.randrange(3)
        if kind == 0:
            sats = rng.randrange(0, 40)
            rec: Record = _example_position(rng, stime, tuple(_FIX_TO_UBX), True, sats)
        elif kind == 1:
            s = rng.randrange(1, 5000) * 1e-3
            vn, ve, vd = (
                rng.uniform(-60.0, 60.0),
                rng.uniform(-60.0, 60.0),
                rng.uniform(-20.0, 20.0),
            )
            rec = GpsVelocity(0, vn, ve, vd, s, s, s, sensor_time_ns=stime)
        else:
            ax, ay, az = rng.gauss(0.0, 2.0), rng.gauss(0.0, 2.0), rng.gauss(-9.81, 2.0)
            gx, gy, gz = rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0), rng.gauss(0.0, 1.0)
            rec = ImuSample(0, ax, ay, az, gx, gy, gz)
        out.append(_canonical(rec, encode_ubx))
    return out


def example_records_nmea(rng: random.Random, n: int) -> list[Record]:
    """GGA positions and RMC velocities, quantised as NMEA carries them.

    Each example encodes to a single sentence, so that a corrupted sentence loses
    exactly its record: positions therefore carry no time and no σ (those need the
    ZDA and GST sentences :func:`encode_nmea` adds for a timed position); velocities
    carry time and date in their RMC.
    """
    out: list[Record] = []
    for t in _example_times(rng, n):
        if rng.random() < 0.6:
            sats = rng.randrange(0, 40) if rng.random() < 0.8 else -1
            rec: Record = _example_position(rng, None, tuple(_FIX_TO_GGA), False, sats)
        else:
            stime = t if rng.random() < 0.8 else None
            vn, ve = rng.uniform(-60.0, 60.0), rng.uniform(-60.0, 60.0)
            rec = GpsVelocity(0, vn, ve, NAN, sensor_time_ns=stime)
        out.append(_canonical(rec, encode_nmea))
    return out


def _sniff(head: bytes, own: str) -> float:
    """Fraction of the decided bytes of ``head`` in verified frames (0 with fewer than two
    frames), scaled by 0.9 unless ``own``'s frames hold the most bytes ("ubx" wins ties)."""
    if not head:
        return 0.0
    dec = GnssDecoder()
    dec.feed(head, 0)
    decided = len(head) - len(dec._buffer)
    if dec.stats.frames < 2 or decided <= 0:
        return 0.0
    score = (decided - dec.stats.skipped_bytes) / decided
    mine = dec.frame_bytes[own]
    other = dec.frame_bytes["nmea" if own == "ubx" else "ubx"]
    dominant = mine >= other if own == "ubx" else mine > other
    return score if dominant else 0.9 * score


def sniff_ubx(head: bytes) -> float:
    """Confidence that ``head`` is a UBX-dominant GNSS port."""
    return _sniff(head, "ubx")


def sniff_nmea(head: bytes) -> float:
    """Confidence that ``head`` is an NMEA-dominant GNSS port."""
    return _sniff(head, "nmea")


registry.register(
    ProtocolSpec(
        name="ubx",
        decoder=UbxDecoder,
        encode=encode_ubx,
        example_records=example_records_ubx,
        sniff=sniff_ubx,
        description="u-blox UBX (NAV-PVT, ESF-RAW/MEAS) with NMEA 0183 and RTCM 3 on the same port",
        sensors=("gps", "imu"),
    )
)
registry.register(
    ProtocolSpec(
        name="nmea",
        decoder=NmeaDecoder,
        encode=encode_nmea,
        example_records=example_records_nmea,
        sniff=sniff_nmea,
        description="NMEA 0183 (GGA, GST, RMC, VTG, ZDA) with UBX and RTCM 3 on the same port",
        sensors=("gps",),
    )
)
