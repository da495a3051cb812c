"""NovAtel OEM4/OEM6/OEM7 binary logs (protocol ``novatel-oem``).

Framing
    Long header ``AA 44 12`` (header length in byte 3, normally 28; message id
    u16 at 4; message type at 6, bit 7 set for a command response; message
    length u16 at 8; time status at 13; GPS week u16 at 14; GPS milliseconds
    of week u32 at 16) and short header ``AA 44 13`` (12 bytes: message length
    u8 at 3, id u16 at 4, week u16 at 6, milliseconds u32 at 8), each followed
    by the message body and a CRC-32 over header and body. Frames are found
    and CRC-verified by the C++ scanner ``nav_tune._native.scan_novatel``;
    field layouts are hand-written here (no maintained Python library decodes
    NovAtel binary logs) from the OEM7 Commands and Logs Reference Manual,
    cross-checked against NovAtel's and SwRI's ROS drivers and against the
    captures in ``../shared/data``. All fields are little-endian.

Time
    ``sensor_time_ns`` is GPS time in ns since the GPS epoch (1980-01-06):
    ``week·604800 s + time of week``. BESTPOS, BESTVEL and INSPVAX use the
    header's week/milliseconds; INSPVA(S) and CORRIMUDATA(S) use the week and
    seconds in their body (the solution's own time tag, ns resolution). A long
    header whose time status is UNKNOWN (20, the receiver has no GPS time yet;
    the week is then 0) gives ``sensor_time_ns=None``.

Logs decoded (every other log is only counted)
    BESTPOS (42) → :class:`GpsPosition`: latitude, longitude; height = ``hgt``
    (above mean sea level) + ``undulation`` = height above the WGS-84
    ellipsoid; σ latitude/longitude/height → ``sigma_n/e/d_m``; satellites =
    satellites used in the solution. ``fix_type`` on the MAVLink scale from
    the position type (solution status ≠ SOL_COMPUTED gives 1, whatever the
    type; such frames are still emitted, flagged by ``fix_type`` 1):

    ======================================================  ==========
    position type (id)                                      fix_type
    ======================================================  ==========
    NONE (0)                                                1 no fix
    FIXEDHEIGHT (2)                                         2 2-D
    SINGLE (16), PROPAGATED (19), INS_PSRSP (53),           3 3-D
    DOPPLER_VELOCITY (8), EXT_CONSTRAINED (67),
    OPERATIONAL/WARNING/OUT_OF_BOUNDS (70-72), unknown
    PSRDIFF (17), WAAS (18), OMNISTAR (20), INS_SBAS (52),  4 DGPS
    INS_PSRDIFF (54), INS_OMNISTAR (57), CDGPS (66),
    PPP/PPP_BASIC converging, with or without INS
    L1_FLOAT (32), IONOFREE_FLOAT (33), NARROW_FLOAT (34),  5 RTK float
    INS_RTKFLOAT (55)
    L1_INT (48), WIDE_INT (49), NARROW_INT (50),            6 RTK fixed
    RTK_DIRECT_INS (51), INS_RTKFIXED (56)
    FIXEDPOS (1)                                            7 static
    OMNISTAR_HP/XP (64, 65), INS_OMNISTAR_HP/XP (58, 59),   8 PPP
    PPP (69), INS_PPP (74), PPP_BASIC (78),
    INS_PPP_BASIC (80)
    ======================================================  ==========

    A frame whose datum is not WGS-84 (id 61) is not emitted.

    BESTVEL (99) → :class:`GpsVelocity`: horizontal speed and track over
    ground (degrees clockwise from true north) → north/east; vertical speed
    (positive up) → down = −vertical speed; ``latency_s`` = the log's latency
    field (how much older the velocity is than its time tag); BESTVEL reports
    no σ (NaN). A velocity whose solution status is not SOL_COMPUTED, or whose
    type is NONE, is not emitted.

    INSPVA (507) and its short-header form INSPVAS (508), INSPVAX (1465) →
    :class:`NavState` (the onboard estimate): latitude, longitude, height,
    velocity north/east/up → NED, attitude → quaternion body (FRD) → NED.
    Height: INSPVA(S) reports height above the ellipsoid (NovAtel's own ROS
    driver converts it to MSL by subtracting BESTPOS's undulation), INSPVAX
    reports height above mean sea level with its undulation beside it (the
    2014 SPAN capture confirms: its INSPVAX height agrees with BESTPOS ``hgt``
    to 0.4 m, not with ``hgt`` + undulation); both become ellipsoidal here.
    Only solutions with INS status HIGH_VARIANCE, SOLUTION_GOOD, SOLUTION_FREE
    or ALIGNMENT_COMPLETE are emitted (attitude is not valid before).

    SPAN attitude convention: the vehicle frame is x right, y forward, z up
    (RFU); the local level frame is east/north/up. ``roll`` is a right-handed
    rotation about y, ``pitch`` about x, ``azimuth`` is left-handed about z
    (clockwise from north, looking down), applied in the intrinsic order Z
    (azimuth), X (pitch), Y (roll), so ``C_rfu→enu = Rz(−azimuth)·Rx(pitch)·
    Ry(roll)``. Both RFU→FRD and ENU→NED are the same proper rotation
    ``M`` (swap the first two axes, negate the third) with ``M·M = I``, so
    ``C_frd→ned = M·C·M = Rz(azimuth)·Ry(pitch)·Rx(roll)``: NovAtel's azimuth,
    pitch and roll are exactly the aerospace yaw, pitch and roll (Z-Y-X) of
    the FRD body. Quaternions are Hamilton, scalar first and non-negative.

    CORRIMUDATA (812) and CORRIMUDATAS (813, short header) → :class:`ImuSample`.
    Axes: vehicle frame RFU → body FRD: forward = y, right = x, down = −z for
    both the accelerations (lateral = x, longitudinal = y, vertical = z) and
    the rates (pitch rate about x, roll rate about y, yaw rate about z).
    Units: the fields are increments (rad, m/s), not rates. The OEM6 manual
    says to multiply them by the IMU's data rate, the OEM7 manual by the
    CORRIMUDATA logging rate (increments accumulated over the log interval;
    the same when the log is requested at the IMU rate). The decoder
    multiplies by the port option ``imu_rate_hz`` when it is given (set it to
    the IMU rate for OEM6 receivers, to the logging rate for OEM7 ones);
    otherwise it divides by the log interval measured from consecutive
    CORRIMUDATA GPS times (OEM7 behaviour), using the previous interval when
    a log was evidently lost (gap > 1.5× the previous one) and
    :data:`ASSUMED_IMU_RATE_HZ` when no interval is known yet (the first log),
    counted as ``CORRIMUDATA:rate_assumed``. The 2014 OEM6 SPAN capture
    follows the OEM6 manual: over each 50 ms log the INS attitude turns 4–5
    times one log's gyro increment (correlation 0.65), so its increments are
    per sample of an IMU running at about 100 Hz; for such receivers set
    ``imu_rate_hz``, or the rates come out 4–5 times too small.
    Gravity: the receiver reports these increments *corrected for gravity,
    the Earth's rotation and its estimated sensor errors* (the 2014 SPAN
    capture shows it: |Δv| ≈ 1e-3 m/s per 50 ms log while standing still,
    where gravity would give 0.49 m/s). An :class:`ImuSample` holds specific
    force, so the decoder adds gravity back, ``f = a − C_n→b·(0, 0, γ)``, and
    the Earth rate ``C_n→b·Ω(cos φ, 0, −sin φ)`` to the rates, using the
    latest INSPVA/INSPVAS/INSPVAX attitude and position on the port within
    :data:`ATTITUDE_MAX_AGE_S` of the sample and WGS-84 normal gravity γ at
    its latitude and height. Without such an attitude it assumes the vehicle
    level and γ = :data:`STANDARD_GRAVITY` with no Earth rate, counted as
    ``CORRIMUDATA:level_assumed``. The estimated sensor errors the receiver
    removed (bias, scale factor) cannot be put back: this stream is a
    bias-corrected IMU. Port option ``corrimu_gravity=included`` turns the
    gravity and Earth-rate restoration off for firmware that leaves them in.

Counting
    ``stats.messages`` counts every verified frame by log name (``id<N>`` for
    ids not in :data:`MESSAGE_NAMES`); frames verified but not emitted, or
    emitted under an assumption, are also counted as ``<LOG>:<reason>``
    (``BESTVEL:no_solution``, ``INSPVA:not_aligned``, ``BESTPOS:datum``…), so
    ``sum(messages.values())`` may exceed ``frames``. A frame too short for
    its log's layout, or with out-of-range values, counts in
    ``stats.implausible``; an out-of-range time tag (week > 15000, time of
    week ≥ 7 days) gives ``sensor_time_ns=None``.

Encoder
    Byte-exact long-header frames with a real CRC-32: GpsPosition → BESTPOS,
    GpsVelocity → BESTVEL, NavState → INSPVA, ImuSample → CORRIMUDATA. Time:
    ``sensor_time_ns`` rounded to the millisecond gives the header's week and
    milliseconds (time status FINESTEERING) and the body's week/seconds; a
    record without ``sensor_time_ns`` is written with week 0, time 0 and time
    status UNKNOWN, which decodes back to ``sensor_time_ns=None``. BESTPOS is
    written with undulation 0 (``hgt`` = ellipsoidal height), datum WGS-84, the
    position type that decodes back to the record's ``fix_type`` (fix_type 1:
    solution status INSUFFICIENT_OBS, type NONE) and satellites in every
    satellite-count field (−1 becomes 0). BESTVEL drops the σ the log cannot
    carry and writes a NaN latency as 0. INSPVA needs geodetic position,
    velocity and attitude. CORRIMUDATA is the exact inverse of the decoder's
    defaults: increments at :data:`ASSUMED_IMU_RATE_HZ` and gravity removed
    for a level vehicle (γ = :data:`STANDARD_GRAVITY`); decoding it alone, or
    in a stream logged at that rate far from any INS solution, gives the
    record back.
"""

from __future__ import annotations

import math
import random
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass

from nav_tune import _native
from nav_tune.errors import FormatError
from nav_tune.log import (
    ELLIPSOID,
    FIX_2D,
    FIX_3D,
    FIX_DGPS,
    FIX_NONE,
    FIX_PPP,
    FIX_RTK_FIXED,
    FIX_RTK_FLOAT,
    FIX_STATIC,
    GEODETIC,
    PositionReference,
)
from nav_tune.parsers import registry
from nav_tune.parsers.base import FramedDecoder, ProtocolSpec, Scan, sniff_by_decoding
from nav_tune.parsers.records import GpsPosition, GpsVelocity, ImuSample, NavState, Record

# The C++ frame scanners and checksums (nanobind; no type stub is shipped, so its
# functions are typed Any here and their results converted explicitly).

WEEK_NS = 604_800 * 10**9
MS_NS = 10**6
MAX_WEEK = 15_000  # year 2267; later weeks would overflow int64 ns and can only be corrupt
STANDARD_GRAVITY = 9.80665  # m/s², used when no INS position/attitude is known
ASSUMED_IMU_RATE_HZ = 100.0  # increments per second when nothing says otherwise
ATTITUDE_MAX_AGE_S = 1.0  # an INS attitude this close in GPS time may restore gravity
EARTH_RATE_RADPS = 7.292115e-5  # WGS-84 Ω

SYNC_LONG = b"\xaa\x44\x12"
SYNC_SHORT = b"\xaa\x44\x13"
LONG_HEADER_LEN = 28
SHORT_HEADER_LEN = 12
TIME_UNKNOWN = 20
TIME_FINESTEERING = 180
PORT_COM1 = 0x20
DATUM_WGS84 = 61
SOL_COMPUTED = 0
SOL_INSUFFICIENT_OBS = 1
INS_SOLUTION_GOOD = 3
# INS statuses whose attitude is valid: HIGH_VARIANCE, SOLUTION_GOOD, SOLUTION_FREE,
# ALIGNMENT_COMPLETE.
INS_VALID = frozenset({2, 3, 6, 7})

ID_BESTPOS, ID_BESTVEL, ID_INSPVA, ID_INSPVAS, ID_INSPVAX = 42, 99, 507, 508, 1465
ID_CORRIMUDATA, ID_CORRIMUDATAS = 812, 813

# Log names by message id: the OEM7 manual, NovAtel's OEM7 ROS driver
# (oem7_message_ids.h), RTKLIB's novatel.c and GAVLab's novatel_enums.h.
MESSAGE_NAMES: dict[int, str] = {
    7: "GPSEPHEM", 8: "IONUTC", 16: "CLOCKMODEL", 25: "RAWGPSSUBFRAME", 37: "VERSION",
    41: "RAWEPHEM", 42: "BESTPOS", 43: "RANGE", 47: "PSRPOS", 48: "SATVIS",
    71: "PROPAGATEDCLOCKMODEL", 73: "ALMANAC", 74: "RAWALM", 83: "TRACKSTAT", 84: "SATSTAT",
    93: "RXSTATUS", 94: "RXSTATUSEVENT", 96: "MATCHEDPOS", 99: "BESTVEL", 100: "PSRVEL",
    101: "TIME", 128: "RXCONFIG", 140: "RANGECMP", 141: "RTKPOS", 172: "AVEPOS",
    174: "PSRDOP", 175: "REFSTATION", 195: "RXHWLEVELS", 241: "BESTXYZ", 243: "PSRXYZ",
    263: "INSATT", 264: "INSCOV", 265: "INSPOS", 266: "INSSPD", 267: "INSVEL", 268: "RAWIMU",
    270: "SATXYZ", 287: "RAWWAASFRAME", 322: "INSPOSSYNC", 325: "RAWIMUS", 423: "BESTGPSPOS",
    506: "BESTGPSVEL", 507: "INSPVA", 508: "INSPVAS", 642: "VEHICLEBODYROTATION",
    674: "BESTLEVERARM", 686: "BSLNXYZ", 718: "GLOALMANAC", 723: "GLOEPHEMERIS", 726: "BESTUTM",
    756: "INSUTM", 757: "INSUPDATE", 812: "CORRIMUDATA", 813: "CORRIMUDATAS",
    973: "RAWSBASFRAME", 1066: "RAWCNAVFRAME", 1120: "GALALMANAC", 1121: "GALCLOCK",
    1122: "GALEPHEMERIS", 1127: "GALIONO", 1163: "PSRDOP2", 1330: "QZSSRAWEPHEM",
    1331: "QZSSRAWSUBFRAME", 1335: "HEADING2", 1347: "QZSSIONUTC", 1362: "IMURATECORRIMUS",
    1413: "GALFNAVRAWPAGE", 1414: "GALINAVRAWWORD", 1429: "BESTGNSSPOS", 1430: "BESTGNSSVEL",
    1462: "RAWIMUSX", 1465: "INSPVAX", 1538: "PPPPOS", 1696: "BDSEPHEMERIS",
    1719: "TERRASTARINFO", 1729: "TERRASTARSTATUS", 1945: "INSCONFIG", 2051: "INSSTDEV",
    2264: "CORRIMUS",
}  # fmt: skip

# Position type → MAVLink fix type (the table in the module docstring).
POSITION_TYPE_FIX: dict[int, int] = {
    0: FIX_NONE, 1: FIX_STATIC, 2: FIX_2D, 8: FIX_3D, 16: FIX_3D, 17: FIX_DGPS, 18: FIX_DGPS,
    19: FIX_3D, 20: FIX_DGPS, 32: FIX_RTK_FLOAT, 33: FIX_RTK_FLOAT, 34: FIX_RTK_FLOAT,
    48: FIX_RTK_FIXED, 49: FIX_RTK_FIXED, 50: FIX_RTK_FIXED, 51: FIX_RTK_FIXED, 52: FIX_DGPS,
    53: FIX_3D, 54: FIX_DGPS, 55: FIX_RTK_FLOAT, 56: FIX_RTK_FIXED, 57: FIX_DGPS, 58: FIX_PPP,
    59: FIX_PPP, 64: FIX_PPP, 65: FIX_PPP, 66: FIX_DGPS, 67: FIX_3D, 68: FIX_DGPS, 69: FIX_PPP,
    70: FIX_3D, 71: FIX_3D, 72: FIX_3D, 73: FIX_DGPS, 74: FIX_PPP, 77: FIX_DGPS, 78: FIX_PPP,
    79: FIX_DGPS, 80: FIX_PPP,
}  # fmt: skip
# Fix type → the position type the encoder writes (decodes back to the same fix type).
FIX_POSITION_TYPE: dict[int, int] = {
    FIX_NONE: 0, FIX_2D: 2, FIX_3D: 16, FIX_DGPS: 17, FIX_RTK_FLOAT: 34, FIX_RTK_FIXED: 50,
    FIX_STATIC: 1, FIX_PPP: 69,
}  # fmt: skip
VEL_TYPE_NONE = 0
VEL_TYPE_DOPPLER = 8

LONG_HEADER = struct.Struct("<3sBHBBHHBBHIIHH")
SHORT_HEADER = struct.Struct("<3sBHHI")
BESTPOS = struct.Struct("<IIdddfIfff4sffBBBBBBBB")  # 72 bytes
BESTVEL = struct.Struct("<IIffdddf")  # 44 bytes
INSPVA = struct.Struct("<Id9dI")  # 88 bytes
INSPVAX = struct.Struct("<IIdddf6d9fIH")  # 126 bytes
CORRIMUDATA = struct.Struct("<Id6d")  # 60 bytes
CRC = struct.Struct("<I")


# ---------------------------------------------------------------- geometry


def quaternion_from_euler(
    yaw: float, pitch: float, roll: float
) -> tuple[float, float, float, float]:
    """Hamilton quaternion (w, x, y, z), w ≥ 0, of ``Rz(yaw)·Ry(pitch)·Rx(roll)`` (radians)."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    q = (
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    )
    return q if q[0] >= 0 else (-q[0], -q[1], -q[2], -q[3])


def euler_from_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(yaw, pitch, roll) in radians of a body→NED quaternion, Z-Y-X convention."""
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    w, x, y, z = w / norm, x / norm, y / norm, z / norm
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return yaw, pitch, roll


def _ned_to_body(
    q: tuple[float, float, float, float], v: tuple[float, float, float]
) -> list[float]:
    """``C_n→b · v`` for the body→NED quaternion ``q``."""
    w, x, y, z = q
    r = (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )  # C_b→n; its transpose maps NED to body
    return [sum(r[i][j] * v[i] for i in range(3)) for j in range(3)]


def normal_gravity(lat_deg: float, height_m: float) -> float:
    """WGS-84 normal gravity (m/s²): Somigliana's formula with the second-order
    free-air correction (NIMA TR8350.2 §4); hand-written because pymap3d has none."""
    a, f, m = 6378137.0, 1 / 298.257223563, 0.00344978650684
    s2 = math.sin(math.radians(lat_deg)) ** 2
    gamma = 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - 0.00669437999013 * s2)
    return gamma * (1 - 2 / a * (1 + f + m - 2 * f * s2) * height_m + 3 / a**2 * height_m**2)


# M: vehicle RFU ↔ body FRD (and ENU ↔ NED): swap the first two axes, negate the third.
def _swap(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return v[1], v[0], -v[2]


# ---------------------------------------------------------------- frames


@dataclass(frozen=True)
class Header:
    """What the decoder needs from a long or short header."""

    message_id: int
    response: bool
    week: int
    ms: int
    time_known: bool
    body: bytes

    @property
    def sensor_time_ns(self) -> int | None:
        if not self.time_known or self.week > MAX_WEEK or self.ms >= 604_800_000:
            return None
        return self.week * WEEK_NS + self.ms * MS_NS


def parse_header(frame: bytes) -> Header:
    """Header fields and body of a CRC-verified frame (long or short header)."""
    if frame[2] == SYNC_LONG[2]:
        _, hlen, mid, mtype, _, mlen, _, _, tstat, week, ms, *_ = LONG_HEADER.unpack_from(frame)
        body = frame[hlen : hlen + mlen]
        return Header(mid, bool(mtype & 0x80), week, ms, tstat != TIME_UNKNOWN, body)
    _, mlen, mid, week, ms = SHORT_HEADER.unpack_from(frame)
    body = frame[SHORT_HEADER_LEN : SHORT_HEADER_LEN + mlen]
    return Header(mid, False, week, ms, True, body)


def _body_time_ns(header: Header, week: int, seconds: float) -> int | None:
    """A body (week, seconds) time tag, unless the header says GPS time is unknown."""
    if not header.time_known or week > MAX_WEEK or not 0 <= seconds < 604_800:
        return None
    return week * WEEK_NS + round(seconds * 1e9)


def _split_time(sensor_time_ns: int | None) -> tuple[int, int, bool]:
    """(week, milliseconds of week, time known) for the encoder."""
    if sensor_time_ns is None:
        return 0, 0, False
    if sensor_time_ns < 0:
        raise ValueError(f"sensor_time_ns {sensor_time_ns} is before the GPS epoch")
    week, ms = divmod(round(sensor_time_ns / MS_NS), 604_800_000)
    if week > 0xFFFF:
        raise ValueError(f"GPS week {week} does not fit the NovAtel header")
    return week, ms, True


def _body_seconds(sensor_time_ns: int | None) -> tuple[int, float]:
    """(week, seconds of week) for a body time tag (ns resolution)."""
    if sensor_time_ns is None:
        return 0, 0.0
    week, ns = divmod(sensor_time_ns, WEEK_NS)
    return week, ns / 1e9


def frame_long(message_id: int, body: bytes, sensor_time_ns: int | None) -> bytes:
    """A long-header binary frame (port COM1, sequence 0) with its CRC-32."""
    week, ms, known = _split_time(sensor_time_ns)
    status = TIME_FINESTEERING if known else TIME_UNKNOWN
    header = LONG_HEADER.pack(
        SYNC_LONG,
        LONG_HEADER_LEN,
        message_id,
        0,
        PORT_COM1,
        len(body),
        0,
        0,
        status,
        week,
        ms,
        0,
        0,
        0,
    )
    data = header + body
    return data + CRC.pack(_native.novatel_crc32(data))


# ---------------------------------------------------------------- decoding


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def _plausible_geodetic(lat: float, lon: float, height: float) -> bool:
    return _finite(lat, lon, height) and abs(lat) <= 90 and abs(lon) <= 180 and abs(height) < 1e5


@dataclass(frozen=True)
class _InsFix:
    """The latest valid INS solution: what CORRIMUDATA needs to restore gravity."""

    sensor_time_ns: int
    lat_deg: float
    height_m: float
    q: tuple[float, float, float, float]


def _rate_option(value: str | None) -> float | None:
    if value is None:
        return None
    try:
        rate = float(value)
    except ValueError:
        rate = math.nan
    if not (math.isfinite(rate) and rate > 0):
        raise FormatError(
            f"novatel-oem: option imu_rate_hz must be a positive number, got {value!r}"
        )
    return rate


def _gravity_option(value: str | None) -> bool:
    """True when the decoder must restore gravity (option ``corrimu_gravity``)."""
    if value in (None, "removed"):
        return True
    if value == "included":
        return False
    raise FormatError(
        f"novatel-oem: option corrimu_gravity must be removed or included, got {value!r}"
    )


class NovatelDecoder(FramedDecoder):
    """Streaming decoder of a NovAtel OEM4/6/7 binary port (see the module docstring).

    Options (port metadata): ``imu_rate_hz`` (the rate CORRIMUDATA increments
    are multiplied by), ``corrimu_gravity`` (``removed``, the default, or
    ``included``).
    """

    protocol = "novatel-oem"

    def __init__(self, options: Mapping[str, str] | None = None) -> None:
        super().__init__(options)
        self._imu_rate_hz = _rate_option(self.options.get("imu_rate_hz"))
        self._restore_gravity = _gravity_option(self.options.get("corrimu_gravity"))
        self._last_imu_ns: int | None = None
        self._last_imu_gap_s: float | None = None
        self._ins: _InsFix | None = None
        self._handlers: dict[int, Callable[[Header, int], Record | None]] = {
            ID_BESTPOS: self._bestpos,
            ID_BESTVEL: self._bestvel,
            ID_INSPVA: self._inspva,
            ID_INSPVAS: self._inspva,
            ID_INSPVAX: self._inspvax,
            ID_CORRIMUDATA: self._corrimudata,
            ID_CORRIMUDATAS: self._corrimudata,
        }

    def _scan(self, buffer: bytes, final: bool) -> Scan:
        starts, lengths, crc_errors, skipped, consumed, truncated = _native.scan_novatel(
            buffer, final
        )
        frames = list(zip(starts.tolist(), lengths.tolist(), strict=True))
        return Scan(frames, int(crc_errors), int(skipped), int(consumed), bool(truncated))

    def _decode_frame(self, frame: bytes, t_ns: int) -> list[Record]:
        header = parse_header(frame)
        name = MESSAGE_NAMES.get(header.message_id, f"id{header.message_id}")
        self.stats.count(name)
        handler = self._handlers.get(header.message_id)
        if handler is None or header.response:
            return []
        record = handler(header, t_ns)
        return [] if record is None else [record]

    def _reject(self, name: str, reason: str) -> None:
        self.stats.count(f"{name}:{reason}")

    def _short(self, header: Header, layout: struct.Struct) -> bool:
        """Count a body too short for its log's layout as implausible."""
        if len(header.body) < layout.size:
            self.stats.implausible += 1
            return True
        return False

    def _bestpos(self, header: Header, t_ns: int) -> Record | None:
        if self._short(header, BESTPOS):
            return None
        sol, ptype, lat, lon, hgt, und, datum, s_lat, s_lon, s_hgt, *rest = BESTPOS.unpack_from(
            header.body
        )
        if datum != DATUM_WGS84:
            self._reject("BESTPOS", "datum")
            return None
        fix = FIX_NONE if sol != SOL_COMPUTED else POSITION_TYPE_FIX.get(ptype, FIX_3D)
        height = hgt + und
        if not _finite(lat, lon, height) or (
            fix != FIX_NONE and not _plausible_geodetic(lat, lon, height)
        ):
            self.stats.implausible += 1
            return None
        satellites = rest[4]  # satellites used in the solution
        if fix != FIX_NONE:  # the undulation of a computed solution (before one: a default)
            note = "BESTPOS hgt (MSL) + undulation"
            self.declare_reference(
                "gps_position", PositionReference(GEODETIC, ELLIPSOID, None, und, note)
            )
        return GpsPosition(
            t_ns, lat, lon, height, s_lat, s_lon, s_hgt, fix, satellites, header.sensor_time_ns
        )

    def _bestvel(self, header: Header, t_ns: int) -> Record | None:
        if self._short(header, BESTVEL):
            return None
        sol, vtype, latency, _age, speed, track, climb, _ = BESTVEL.unpack_from(header.body)
        if sol != SOL_COMPUTED or vtype == VEL_TYPE_NONE:
            self._reject("BESTVEL", "no_solution")
            return None
        if not _finite(latency, speed, track, climb) or abs(speed) > 1e4 or abs(climb) > 1e4:
            self.stats.implausible += 1
            return None
        trk = math.radians(track)
        return GpsVelocity(
            t_ns,
            speed * math.cos(trk),
            speed * math.sin(trk),
            -climb,
            latency_s=latency,
            sensor_time_ns=header.sensor_time_ns,
        )

    def _ins_record(
        self, name: str, time_ns: int | None, t_ns: int, pva: tuple[float, ...], status: int
    ) -> Record | None:
        """NavState from (lat, lon, ellipsoidal height, vn, ve, vu, roll, pitch, azimuth)."""
        lat, lon, height, vn, ve, vu, roll, pitch, azimuth = pva
        if status not in INS_VALID:
            self._reject(name, "not_aligned")
            return None
        if not _plausible_geodetic(lat, lon, height) or not _finite(
            vn, ve, vu, roll, pitch, azimuth
        ):
            self.stats.implausible += 1
            return None
        q = quaternion_from_euler(math.radians(azimuth), math.radians(pitch), math.radians(roll))
        if time_ns is not None:
            self._ins = _InsFix(time_ns, lat, height, q)
        return NavState(
            t_ns, lat, lon, height, vn_mps=vn, ve_mps=ve, vd_mps=-vu,
            qw=q[0], qx=q[1], qy=q[2], qz=q[3], sensor_time_ns=time_ns,
        )  # fmt: skip

    def _inspva(self, header: Header, t_ns: int) -> Record | None:
        if self._short(header, INSPVA):
            return None
        week, seconds, *pva, status = INSPVA.unpack_from(header.body)
        name = MESSAGE_NAMES[header.message_id]
        return self._ins_record(
            name, _body_time_ns(header, week, seconds), t_ns, tuple(pva), status
        )

    def _inspvax(self, header: Header, t_ns: int) -> Record | None:
        if self._short(header, INSPVAX):
            return None
        status, _ptype, lat, lon, hgt, und, *rest = INSPVAX.unpack_from(header.body)
        pva = (lat, lon, hgt + und, *rest[:6])
        return self._ins_record("INSPVAX", header.sensor_time_ns, t_ns, pva, status)

    def _corrimudata(self, header: Header, t_ns: int) -> Record | None:
        if self._short(header, CORRIMUDATA):
            return None
        week, seconds, d_pitch, d_roll, d_yaw, d_lat, d_long, d_vert = CORRIMUDATA.unpack_from(
            header.body
        )
        name = MESSAGE_NAMES[header.message_id]
        increments = (d_pitch, d_roll, d_yaw, d_lat, d_long, d_vert)
        if not _finite(seconds, *increments):
            self.stats.implausible += 1
            return None
        if not any(increments):
            self._reject(name, "empty")  # a log interval that caught no IMU sample
            return None
        time_ns = _body_time_ns(header, week, seconds)
        self.stream_meta["imu_corrections"] = (
            "CORRIMUDATA: the receiver removed its estimated biases and scale factors"
            + ("; gravity and Earth rate restored" if self._restore_gravity else "")
        )
        rate = self._increment_rate(name, time_ns)
        gyro = [rate * v for v in _swap((d_pitch, d_roll, d_yaw))]
        accel = [rate * v for v in _swap((d_lat, d_long, d_vert))]
        if self._restore_gravity:
            self._restore(name, time_ns, accel, gyro)
        if max(map(abs, gyro)) > 1e3 or max(map(abs, accel)) > 1e4:
            self.stats.implausible += 1
            return None
        return ImuSample(t_ns, accel[0], accel[1], accel[2], gyro[0], gyro[1], gyro[2], time_ns)

    def _increment_rate(self, name: str, time_ns: int | None) -> float:
        """What the increments of the CORRIMUDATA at ``time_ns`` are multiplied by (1/s)."""
        if self._imu_rate_hz is not None:
            return self._imu_rate_hz
        gap = None
        if time_ns is not None and self._last_imu_ns is not None:
            gap = (time_ns - self._last_imu_ns) / 1e9
        if time_ns is not None:
            self._last_imu_ns = time_ns
        previous = self._last_imu_gap_s
        if gap is None or gap <= 0:
            self._reject(name, "rate_assumed")
            return 1.0 / previous if previous else ASSUMED_IMU_RATE_HZ
        self._last_imu_gap_s = gap
        if previous is not None and gap > 1.5 * previous:
            return 1.0 / previous  # a log was lost: this one covers the usual interval only
        return 1.0 / gap

    def _restore(
        self, name: str, time_ns: int | None, accel: list[float], gyro: list[float]
    ) -> None:
        """Add gravity (and the Earth rate) back to gravity-compensated body increments."""
        ins = self._ins
        if (
            ins is None
            or time_ns is None
            or abs(time_ns - ins.sensor_time_ns) > ATTITUDE_MAX_AGE_S * 1e9
        ):
            self._reject(name, "level_assumed")
            accel[2] -= STANDARD_GRAVITY
            return
        g_body = _ned_to_body(ins.q, (0.0, 0.0, normal_gravity(ins.lat_deg, ins.height_m)))
        lat = math.radians(ins.lat_deg)
        earth = (EARTH_RATE_RADPS * math.cos(lat), 0.0, -EARTH_RATE_RADPS * math.sin(lat))
        w_body = _ned_to_body(ins.q, earth)
        for i in range(3):
            accel[i] -= g_body[i]
            gyro[i] += w_body[i]


# ---------------------------------------------------------------- encoding


def _f32(x: float) -> float:
    """``x`` rounded to the nearest float32 (the precision of a float field)."""
    return float(struct.unpack("<f", struct.pack("<f", x))[0])


def _encode_position(r: GpsPosition) -> bytes:
    if r.fix_type not in FIX_POSITION_TYPE:
        raise ValueError(f"BESTPOS cannot carry fix_type {r.fix_type}")
    sol = SOL_COMPUTED if r.fix_type != FIX_NONE else SOL_INSUFFICIENT_OBS
    sats = max(0, min(255, r.satellites))
    body = BESTPOS.pack(
        sol, FIX_POSITION_TYPE[r.fix_type], r.lat_deg, r.lon_deg, r.height_m, 0.0, DATUM_WGS84,
        r.sigma_n_m, r.sigma_e_m, r.sigma_d_m, b"0\0\0\0", 0.0, 0.0, sats, sats, sats, sats,
        0, 0, 0, 0,
    )  # fmt: skip
    return frame_long(ID_BESTPOS, body, r.sensor_time_ns)


def _encode_velocity(r: GpsVelocity) -> bytes:
    speed = math.hypot(r.vn_mps, r.ve_mps)
    track = math.degrees(math.atan2(r.ve_mps, r.vn_mps)) % 360.0
    latency = r.latency_s if math.isfinite(r.latency_s) else 0.0
    body = BESTVEL.pack(SOL_COMPUTED, VEL_TYPE_DOPPLER, latency, 0.0, speed, track, -r.vd_mps, 0.0)
    return frame_long(ID_BESTVEL, body, r.sensor_time_ns)


def _encode_navstate(r: NavState) -> bytes:
    values = (
        r.lat_deg,
        r.lon_deg,
        r.height_m,
        r.vn_mps,
        r.ve_mps,
        r.vd_mps,
        r.qw,
        r.qx,
        r.qy,
        r.qz,
    )
    if not _finite(*values):
        raise ValueError("INSPVA needs latitude, longitude, height, velocity and attitude")
    yaw, pitch, roll = euler_from_quaternion(r.qw, r.qx, r.qy, r.qz)
    week, seconds = _body_seconds(r.sensor_time_ns)
    body = INSPVA.pack(
        week, seconds, r.lat_deg, r.lon_deg, r.height_m, r.vn_mps, r.ve_mps, -r.vd_mps,
        math.degrees(roll), math.degrees(pitch), math.degrees(yaw) % 360.0, INS_SOLUTION_GOOD,
    )  # fmt: skip
    return frame_long(ID_INSPVA, body, r.sensor_time_ns)


def _encode_imu(r: ImuSample) -> bytes:
    dt = 1.0 / ASSUMED_IMU_RATE_HZ
    accel = (r.accel_x_mps2, r.accel_y_mps2, r.accel_z_mps2 + STANDARD_GRAVITY)
    gyro = (r.gyro_x_radps, r.gyro_y_radps, r.gyro_z_radps)
    d_lat, d_long, d_vert = (v * dt for v in _swap(accel))
    d_pitch, d_roll, d_yaw = (v * dt for v in _swap(gyro))
    week, seconds = _body_seconds(r.sensor_time_ns)
    body = CORRIMUDATA.pack(week, seconds, d_pitch, d_roll, d_yaw, d_lat, d_long, d_vert)
    return frame_long(ID_CORRIMUDATA, body, r.sensor_time_ns)


def encode(record: Record) -> bytes:
    """The NovAtel binary frame of one record (see the module docstring for what each log keeps)."""
    if isinstance(record, GpsPosition):
        return _encode_position(record)
    if isinstance(record, GpsVelocity):
        return _encode_velocity(record)
    if isinstance(record, NavState) and not record.truth:
        return _encode_navstate(record)
    if isinstance(record, ImuSample):
        return _encode_imu(record)
    raise ValueError(f"novatel-oem cannot carry {type(record).__name__}")


def _example_position(rng: random.Random, site: tuple[float, float, float], t: int) -> Record:
    s_n, s_e, s_d = (_f32(rng.uniform(0.01, 5.0)) for _ in range(3))
    fix = rng.choice(sorted(FIX_POSITION_TYPE))
    lat, lon, height = (
        site[0] + rng.gauss(0, 1e-4),
        site[1] + rng.gauss(0, 1e-4),
        site[2] + rng.gauss(0, 1),
    )
    return GpsPosition(0, lat, lon, height, s_n, s_e, s_d, fix, rng.randint(0, 30), t)


def _example_velocity(rng: random.Random, t: int) -> Record:
    vn, ve, vd = (rng.gauss(0, 10) for _ in range(3))
    return GpsVelocity(0, vn, ve, vd, latency_s=_f32(rng.uniform(0, 0.1)), sensor_time_ns=t)


def _example_navstate(rng: random.Random, site: tuple[float, float, float], t: int) -> Record:
    w, x, y, z = quaternion_from_euler(
        rng.uniform(-3, 3), rng.uniform(-1.2, 1.2), rng.uniform(-3, 3)
    )
    vn, ve, vd = (rng.gauss(0, 10) for _ in range(3))
    return NavState(
        0, *site, vn_mps=vn, ve_mps=ve, vd_mps=vd, qw=w, qx=x, qy=y, qz=z, sensor_time_ns=t
    )


def _example_imu(rng: random.Random, t: int) -> Record:
    ax, ay, az = rng.gauss(0, 2), rng.gauss(0, 2), rng.gauss(-9.8, 2)
    gx, gy, gz = (rng.gauss(0, 0.5) for _ in range(3))
    return ImuSample(0, ax, ay, az, gx, gy, gz, sensor_time_ns=t)


def example_records(rng: random.Random, n: int) -> list[Record]:
    """Varied records in the shapes this protocol carries, cycling position, velocity,
    INS solution and IMU sample; float fields that travel as float32 are float32 values.
    IMU samples are 10 ms apart (:data:`ASSUMED_IMU_RATE_HZ`) and an hour away from the
    INS solutions, so each decodes the same alone as in the stream (module docstring)."""
    start = (rng.randint(1500, 2400) * 604_800 + rng.randint(0, 500_000)) * 10**9
    site = (rng.uniform(-70, 70), rng.uniform(-180, 180), rng.uniform(-100, 4000))
    out: list[Record] = []
    for k in range(n):
        t = start + k * 200 * MS_NS
        kind = k % 4
        if kind == 0:
            out.append(_example_position(rng, site, t))
        elif kind == 1:
            out.append(_example_velocity(rng, t))
        elif kind == 2:
            out.append(_example_navstate(rng, site, t))
        else:
            out.append(_example_imu(rng, start + 3600 * 10**9 + (k // 4) * 10 * MS_NS))
    return out


def sniff(head: bytes) -> float:
    """Confidence that ``head`` is NovAtel OEM4+ binary: the share of its bytes in verified frames."""
    return sniff_by_decoding(NovatelDecoder, head)


SPEC = registry.register(
    ProtocolSpec(
        name="novatel-oem",
        decoder=NovatelDecoder,
        encode=encode,
        example_records=example_records,
        sniff=sniff,
        description="NovAtel OEM4/6/7 binary logs: BESTPOS, BESTVEL, INSPVA(S/X), CORRIMUDATA(S)",
        sensors=("gps",),
    )
)
