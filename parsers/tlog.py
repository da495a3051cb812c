"""MAVLink telemetry logs (``.tlog``, log format ``mavlink-tlog``): what a ground station
(MAVProxy, Mission Planner, QGroundControl) recorded from the link.

A tlog is a sequence of records, each an 8-byte big-endian Unix time in µs (when the
ground station received the frame) followed by one MAVLink v1 or v2 frame. Frames are
found and verified by the MAVLink scanner of :mod:`nav_tune.parsers.mavlink` and then
fed, one record at a time with t_ns = the record's timestamp × 1000, through that
module's :class:`~nav_tune.parsers.mavlink.MavlinkDecoder`: a tlog's messages become
exactly the records and streams the MAVLink stream decoder makes of them (units,
instances, one source per stream: see that module), assembled by
:class:`~nav_tune.parsers.assemble.StreamAssembler`. Stream meta ``time_reference``
says that t_ns is the ground station's receive time.

Besides the records: ``PARAM_VALUE`` messages → ``metadata["parameters"]`` (the first
value each parameter was reported with; later changes in
``metadata["parameter_changes"]``) and, for an ArduPilot vehicle (HEARTBEAT autopilot
MAV_AUTOPILOT_ARDUPILOTMEGA), vehicle facts by
:func:`nav_tune.parsers.ardupilot.vehicle_facts`; PX4 sends integer parameters
bytewise in the float field and those are decoded as integers. Firmware from the first
STATUSTEXT naming it (``ArduCopter V4.3.6 …``), else AUTOPILOT_VERSION. The log origin
is the autopilot's EKF origin when the link carried ``GPS_GLOBAL_ORIGIN`` (MSL height,
raised by the GPS undulation when GPS_RAW_INT gives ellipsoidal heights, else an origin
on MSL), and then LOCAL_POSITION_NED positions are about the log origin; otherwise the
first GPS fix. Each position stream declares its reference
(:class:`~nav_tune.log.PositionReference`, see
:func:`~nav_tune.parsers.mavlink.link_references`): without
GPS_GLOBAL_ORIGIN the onboard LOCAL_POSITION_NED positions are about an origin the log
does not give, so their comparisons say "not comparable"; GLOBAL_POSITION_INT's MSL
heights are moved onto the log origin's datum with GPS_RAW_INT's undulation, and are
not comparable vertically without one.

Damage: a record whose frame fails verification (CRC, length) is counted in
``crc_errors`` and its bytes as skipped; reading resumes at the next verified frame
with its timestamp before it. A frame whose timestamp is not a plausible Unix time
(years 2000–2100) counts as implausible. A record cut by the end of the file counts
``truncated``. A file with no verified record raises
:class:`~nav_tune.errors.FormatError`.
"""

from __future__ import annotations

import bisect
import logging
import struct
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as dialect

from nav_tune import vehicle as vf
from nav_tune.errors import FormatError
from nav_tune.log import MSL, Log, Origin, PortStats
from nav_tune.parsers import logformats, mavlink
from nav_tune.parsers.ardupilot import FIRMWARE_PATTERN, param_value, vehicle_facts
from nav_tune.parsers.assemble import StreamAssembler
from nav_tune.parsers.base import warn_damage
from nav_tune.parsers.records import Decoded
from nav_tune.progress import Advance

log = logging.getLogger(__name__)

FORMAT_NAME = "mavlink-tlog"
STAMP = 8
MIN_US = 946_684_800 * 10**6  # 2000-01-01
MAX_US = 4_102_444_800 * 10**6  # 2100-01-01
_V1, _V2 = 0xFE, 0xFD
TIME_REFERENCE = "ground-station receive time (tlog timestamp, Unix µs)"
ORIGIN_NOTE = (
    "pn/pe/pd about the autopilot's EKF origin (GPS_GLOBAL_ORIGIN), which is the log origin"
)

# Messages read besides the records (decoded again here: the decoder only maps records).
_INFO = {
    dialect.MAVLINK_MSG_ID_HEARTBEAT,
    dialect.MAVLINK_MSG_ID_PARAM_VALUE,
    dialect.MAVLINK_MSG_ID_STATUSTEXT,
    dialect.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    dialect.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
    dialect.MAVLINK_MSG_ID_GPS_RAW_INT,
}
_INT_PARAM_TYPES = {
    dialect.MAV_PARAM_TYPE_UINT8: "<B",
    dialect.MAV_PARAM_TYPE_INT8: "<b",
    dialect.MAV_PARAM_TYPE_UINT16: "<H",
    dialect.MAV_PARAM_TYPE_INT16: "<h",
    dialect.MAV_PARAM_TYPE_UINT32: "<I",
    dialect.MAV_PARAM_TYPE_INT32: "<i",
}


def _frame_length(buf: bytes, start: int) -> int | None:
    """Length a frame starting at ``start`` declares (None: no MAVLink magic there)."""
    if start + 3 > len(buf):
        return None
    if buf[start] == _V1:
        return 8 + buf[start + 1]
    if buf[start] == _V2:
        return 12 + buf[start + 1] + (13 if buf[start + 2] & 0x01 else 0)
    return None


def _stamp(buf: bytes, pos: int) -> int:
    return int.from_bytes(buf[pos : pos + STAMP], "big")


def _msgid(frame: bytes) -> int:
    return frame[5] if frame[0] == _V1 else int.from_bytes(frame[7:10], "little")


@dataclass
class _Walk:
    """The records of a tlog: (timestamp µs, frame start, frame length), and the damage."""

    records: list[tuple[int, int, int]] = field(default_factory=list)
    skipped: int = 0
    crc_errors: int = 0
    implausible: int = 0
    truncated: int = 0


def walk(buf: bytes) -> _Walk:
    """Split ``buf`` into tlog records (see the module docstring for damage)."""
    frames = dict(mavlink.scan(buf, final=True).frames)
    starts = sorted(frames)
    out, p = _Walk(), 0
    while p < len(buf):
        s = p + STAMP
        if s in frames:
            if MIN_US <= _stamp(buf, p) < MAX_US:
                out.records.append((_stamp(buf, p), s, frames[s]))
            else:
                out.implausible += 1
                out.skipped += STAMP + frames[s]
            p = s + frames[s]
            continue
        declared = _frame_length(buf, s)
        i = bisect.bisect_right(starts, s)  # the next verified frame after s starts a record
        nxt = starts[i] - STAMP if i < len(starts) else None
        if nxt is None:
            cut = (declared is not None and s + declared > len(buf)) or len(buf) - p < STAMP + 8
            out.truncated += int(cut)
            out.crc_errors += int(not cut and declared is not None)
            out.skipped += len(buf) - p
            break
        out.crc_errors += int(declared is not None and s + declared <= nxt + STAMP)
        out.skipped += nxt - p
        p = nxt
    return out


@dataclass
class _Info:
    """What the link said about the vehicle besides the records."""

    params: dict[str, float] = field(default_factory=dict)
    changes: dict[str, list[list[float]]] = field(default_factory=dict)
    param_source: tuple[int, int] | None = None
    autopilot: dict[int, int] = field(default_factory=dict)  # system → MAV_AUTOPILOT
    firmware: str | None = None
    version: str | None = None
    origin: tuple[float, float, float] | None = None  # lat, lon, MSL height
    undulation_m: float | None = None  # ellipsoid − MSL height from GPS_RAW_INT

    def add(self, msg: Any, t_ns: int) -> None:
        name = str(msg.get_type())
        if name == "HEARTBEAT":
            self.autopilot.setdefault(int(msg.get_srcSystem()), int(msg.autopilot))
        elif name == "PARAM_VALUE":
            self._param(msg, t_ns)
        elif name == "STATUSTEXT" and self.firmware is None:
            text = str(msg.text).strip()
            self.firmware = text if FIRMWARE_PATTERN.match(text) else None
        elif name == "AUTOPILOT_VERSION" and self.version is None:
            v = int(msg.flight_sw_version)
            self.version = f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}"
        elif name == "GPS_GLOBAL_ORIGIN" and self.origin is None:
            self.origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif name == "GPS_RAW_INT" and self.undulation_m is None:
            ellipsoid = int(msg.alt_ellipsoid) if "alt_ellipsoid" in type(msg).fieldnames else 0
            if ellipsoid and int(msg.fix_type) >= 3:
                self.undulation_m = (ellipsoid - int(msg.alt)) / 1000.0

    def _param(self, msg: Any, t_ns: int) -> None:
        source = (int(msg.get_srcSystem()), int(msg.get_srcComponent()))
        self.param_source = self.param_source or source
        if source != self.param_source:
            return
        name = str(msg.param_id).split("\0", 1)[0]
        value = param_value(float(msg.param_value))
        fmt = _INT_PARAM_TYPES.get(int(msg.param_type))
        if fmt is not None and self.autopilot.get(source[0]) == dialect.MAV_AUTOPILOT_PX4:
            raw = struct.pack("<f", float(msg.param_value))  # PX4 encodes integers bytewise
            value = float(struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0])
        if name not in self.params:
            self.params[name] = value
        elif value != (self.changes[name][-1][1] if name in self.changes else self.params[name]):
            self.changes.setdefault(name, []).append([round(t_ns * 1e-9, 6), value])

    def vehicle(self) -> dict[str, Any]:
        system = self.param_source[0] if self.param_source else next(iter(self.autopilot), None)
        kind = self.autopilot.get(system, -1) if system is not None else -1
        firmware = self.firmware or self.version
        if kind == dialect.MAV_AUTOPILOT_ARDUPILOTMEGA:
            return vehicle_facts(self.params, firmware)
        name = {dialect.MAV_AUTOPILOT_PX4: "PX4"}.get(
            kind, f"MAV_AUTOPILOT {kind}" if kind >= 0 else "unknown"
        )
        return {vf.AUTOPILOT: {"type": name, **({"firmware": firmware} if firmware else {})}}


def _decode(
    buf: bytes, records: Sequence[tuple[int, int, int]], advance: Advance
) -> tuple[list[Decoded], mavlink.MavlinkDecoder, _Info]:
    decoder = mavlink.MavlinkDecoder()
    info = _Info()
    out: list[Decoded] = []
    done = 0
    for stamp_us, start, length in records:
        frame = buf[start : start + length]
        t_ns = stamp_us * 1000
        out.extend(decoder.feed_columns(frame, t_ns))
        if _msgid(frame) in _INFO:
            try:
                info.add(mavlink.decode_frame(frame), t_ns)
            except Exception as exc:  # the decoder counted it as implausible already
                log.debug("tlog: undecodable %d-byte frame: %s", length, exc)
        if start + length - done >= 1 << 20:
            advance(start + length - done)
            done = start + length
    out.extend(decoder.finish_columns())
    advance(len(buf) - done)
    return out, decoder, info


def read_tlog(path: Path, advance: Advance) -> Log:
    """Read a MAVLink ``.tlog`` (see the module docstring)."""
    buf = path.read_bytes()
    found = walk(buf)
    if not found.records:
        raise FormatError(f"{path}: no MAVLink frame with a tlog timestamp in the file")
    records, decoder, info = _decode(buf, found.records, advance)
    stats = _stats(path, buf, decoder.stats, found)
    meta = {
        "protocol": mavlink.MavlinkDecoder.protocol,
        "time_reference": TIME_REFERENCE,
        **decoder.stream_meta,
    }
    origin = _origin(info, decoder.stream_meta)
    if origin is not None and "onboard_estimate_ned_origin" in meta:
        meta["onboard_estimate_ned_origin"] = ORIGIN_NOTE
    meta.update(mavlink.link_references(decoder.stream_meta, _ekf_origin(info), info.undulation_m))
    assembler = StreamAssembler()
    assembler.add(path.name, records, meta)
    metadata: dict[str, dict[str, Any]] = {vf.PARAMETERS_RECORD: info.params}
    if info.changes:
        metadata["parameter_changes"] = info.changes
    result = Log(
        origin=origin or assembler.first_fix(),
        vehicle=info.vehicle(),
        ports={path.name: stats},
        metadata=metadata,
    )
    assembler.build(result)
    warn_damage(str(path), stats, "damaged tlog: ")
    return result


def _ekf_origin(info: _Info) -> Origin | None:
    """GPS_GLOBAL_ORIGIN as it is: its altitude above MSL (None: absent or implausible)."""
    if info.origin is None:
        return None
    lat, lon, msl = info.origin
    if not (abs(lat) <= 90 and abs(lon) <= 180) or (lat, lon) == (0.0, 0.0):
        return None
    return Origin(lat, lon, msl, MSL)


def _origin(info: _Info, stream_meta: dict[str, str]) -> Origin | None:
    """The log origin: the EKF origin, on the ellipsoid where the GPS's heights are (with
    the undulation GPS_RAW_INT states), else on MSL as GPS_GLOBAL_ORIGIN gives it."""
    ekf = _ekf_origin(info)
    if ekf is None:
        return None
    ellipsoidal = "gps_height_reference" not in stream_meta and info.undulation_m is not None
    if ellipsoidal:
        return Origin(ekf.lat_deg, ekf.lon_deg, ekf.height_m + (info.undulation_m or 0.0))
    return ekf


def _stats(path: Path, buf: bytes, decoded: PortStats, found: _Walk) -> PortStats:
    stats = PortStats(
        protocol=FORMAT_NAME,
        bytes=len(buf),
        frames=decoded.frames,
        crc_errors=found.crc_errors,
        skipped_bytes=found.skipped,
        implausible=decoded.implausible + found.implausible,
        truncated=found.truncated,
        messages=dict(decoded.messages),
    )
    return stats


def sniff_tlog(head: bytes, path: Path) -> bool:
    """Two records in a row: a plausible Unix time (µs, big-endian) and a MAVLink frame
    that verifies (the whole head when it holds only one record)."""
    p, n = 0, 0
    while n < 2:
        length = _frame_length(head, p + STAMP)
        if length is None or not MIN_US <= _stamp(head, p) < MAX_US:
            return False
        frame = head[p + STAMP : p + STAMP + length]
        if len(frame) < length:
            return n >= 1
        if mavlink.scan(frame, final=True).frames != [(0, length)]:
            return False
        p, n = p + STAMP + length, n + 1
        if p == len(head):
            return True
    return True


logformats.register(
    logformats.LogFormatSpec(
        name=FORMAT_NAME,
        description="MAVLink telemetry log .tlog (ground-station timestamps), mapped as the mavlink decoder",
        sniff=sniff_tlog,
        read=read_tlog,
        label="MAVLink telemetry .tlog",
    )
)
