"""ROS 2 bags in MCAP (rosbag2's ``mcap`` storage), through mcap and mcap-ros2-support.

Messages are CDR-encoded (``message_encoding`` ``cdr``) with ``ros2msg``
schemas; each is decoded with :class:`mcap_ros2.decoder.DecoderFactory`.
Topics of these types become streams (several topics of one type become
instances ``imu``, ``imu.1`` … in topic-name order; stream meta ``topic``):

* ``sensor_msgs/msg/Imu`` → ``imu`` (body FLU → FRD)
* ``sensor_msgs/msg/NavSatFix`` → ``gps_position`` (covariance ENU → NED)
* ``sensor_msgs/msg/MagneticField`` → ``mag`` (body FLU → FRD)
* ``sensor_msgs/msg/Range`` → ``sonar``
* ``sensor_msgs/msg/FluidPressure`` → ``baro``
* ``nav_msgs/msg/Odometry`` → ``onboard_estimate`` (ENU / FLU → NED / FRD)
* ``geometry_msgs/msg/TwistWithCovarianceStamped`` → ``gps_velocity`` (ENU → NED)

Frames (REP 103 / REP 105 / REP 145), exactly what is assumed:

* World frames (``odom``, ``map``, the ``header.frame_id`` of an Odometry) are
  ENU: x east, y north, z up. ENU → NED: ``n = y, e = x, d = −z``.
* Body frames (``base_link``, an Imu's or MagneticField's ``frame_id``) are
  FLU: x forward, y left, z up. FLU → FRD: ``(x, −y, −z)``. The sensor frame is
  taken as the vehicle body: ``/tf_static`` (sensor mounting rotations) is not
  read, so a sensor mounted rotated relative to ``base_link`` keeps its own
  axes (stream meta ``frame_id`` names the frame).
* Orientation: a ROS quaternion (x, y, z, w) is ``q_enu_flu`` (rotates FLU
  body vectors into ENU); nav_tune's is ``q_ned_frd = q_ned_enu ⊗ q_enu_flu ⊗
  q_flu_frd`` with the fixed rotations ``q_ned_enu`` (180° about (1, 1, 0)/√2)
  and ``q_flu_frd`` (180° about x). ENU yaw 0 (nose east) is NED yaw 90°.
  Stored Hamilton, scalar first, ``qw ≥ 0``.

Per message type (units from the message definitions):

* ``Imu``: ``linear_acceleration`` is specific force in m/s² (REP 145: +g up
  at rest, so (0, 0, +9.81) FLU → (0, 0, −9.81) FRD), ``angular_velocity``
  rad/s. A vector whose covariance element 0 is −1 ("not produced", per the
  definition) is NaN. ``orientation`` is the IMU's own filter output and is
  ignored: it is not a sensor measurement.
* ``NavSatFix``: latitude/longitude in degrees; ``altitude`` is above the
  WGS-84 ellipsoid per the definition (taken as such; a driver that writes MSL
  there is wrong by the undulation, meta ``height_reference`` says what is
  assumed). ``position_covariance`` is ENU row-major in m²: σn = √C[4],
  σe = √C[0], σd = √C[8], NaN when ``position_covariance_type`` is UNKNOWN.
  ``status.status`` → fix type: NO_FIX (−1) and UNKNOWN (−2, Jazzy) → no fix;
  FIX → 3-D (2-D when altitude is NaN); SBAS_FIX → DGPS; GBAS_FIX → RTK float
  (drivers such as ublox_gps and nmea_navsat_driver report RTK float and fixed
  alike as GBAS, so the float grade is the one that is certain). No satellite
  count in the message: −1. Positions NED about the log origin (the first fix
  of at least 3-D; ROS records no EKF origin) via pymap3d.
* ``MagneticField``: tesla, FLU → FRD.
* ``Range``: ``range`` in m; valid when finite and within [min_range,
  max_range] (REP 117: ±Inf mean no echo / too close, NaN invalid). Both
  ULTRASOUND and INFRARED rangers become ``sonar`` (nav_tune's short-range
  height sensor); meta ``radiation_type`` says which, with a note for
  infrared. The sensor's pointing direction (from tf) is not read.
* ``FluidPressure``: Pa (a warning when the median is not a plausible
  atmospheric pressure, e.g. a driver that publishes hPa); no temperature.
* ``Odometry`` → ``onboard_estimate``: pose position ENU → NED about the
  origin of the Odometry's ``header.frame_id`` (not the log's geodetic origin:
  ROS does not record how the two relate; meta ``position_reference``). The
  twist is in ``child_frame_id`` (body FLU, REP 105 and the definition) and is
  rotated into NED with the pose orientation; where ``child_frame_id`` equals
  ``header.frame_id`` the twist is already in the world frame and is only
  mapped ENU → NED.
* ``TwistWithCovarianceStamped`` (e.g. ublox_gps ``/fix_velocity``) →
  ``gps_velocity``: linear velocity taken as ENU (as GNSS drivers publish it),
  → NED; σ from the 6×6 covariance diagonal (C[7] north, C[0] east, C[14]
  vertical), NaN when not positive. A TwistWithCovarianceStamped that is not
  a GNSS velocity (a body-frame twist) would be misread: its topic is in the
  stream meta.

Time: ``t_ns`` is ``header.stamp`` (sec, nanosec) in ns (meta
``time_reference`` "ROS header stamp"); a message whose stamp is zero gets its
MCAP ``log_time`` (the recorder's receive time) instead, and the meta says so.
No ROS message here carries a sensor's own time tag: no ``sensor_time_ns``.

Reading is one linear pass with mcap's :class:`~mcap.stream_reader.StreamReader`
(the non-seeking read the library itself falls back to), chunks taken apart
one at a time so that damage costs only what it touches: a chunk failing its
CRC (or its decompression) is skipped and reading goes on; when the record framing itself is broken,
reading resumes at the next chunk the summary's chunk index names; a file cut
inside a chunk (a recorder killed mid-write) gives the records of that
chunk's complete part (decompressed as far as the bytes go). Each case logs a
warning. A ROS 2 bag carries no autopilot parameters: ``metadata
["parameters"]`` is empty; ``metadata["ros2"]`` lists the topics.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import struct
from array import array
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import lz4.frame  # type: ignore[import-untyped]  # mcap's own dependency, for lz4 chunks
import numpy as np
import zstandard  # mcap's own dependency, for zstd chunks
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.summary import Summary
from mcap_ros2.decoder import DecoderFactory

from nav_tune import mcapio
from nav_tune import vehicle as vf
from nav_tune.errors import FormatError
from nav_tune.log import (
    ELLIPSOID,
    FIX_2D,
    FIX_3D,
    FIX_DGPS,
    FIX_NONE,
    FIX_RTK_FLOAT,
    GEODETIC,
    NED_UNSTATED,
    AnyArray,
    Log,
    Origin,
    PortStats,
    PositionReference,
    instance_name,
    sorted_stream,
)
from nav_tune.parsers.assemble import refer_to_log_origin
from nav_tune.parsers.logformats import LogFormatSpec, register
from nav_tune.progress import Advance

log_ = logging.getLogger(__name__)

NAME = "ros2-mcap"
MCAP_MAGIC = b"\x89MCAP0\r\n"
SNIFF_LIMIT = 4 << 20  # bytes scanned for channel records when a file has no summary
SALVAGE_LIMIT = 64 << 20  # largest cut-off chunk whose complete part is recovered
# Largest record read whole (chunks are a few MiB; a bigger length field is damage):
# bounds the memory a corrupted length can make the reader allocate.
MAX_RECORD = 512 << 20
TIME_REFERENCE = "ROS header stamp"
_RECORD_HEAD = 9  # opcode (1) + record length (8)

_Q_NED_ENU = np.array([0.0, math.sqrt(0.5), math.sqrt(0.5), 0.0])  # 180° about (1, 1, 0)/√2
_Q_FLU_FRD = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x


# ------------------------------------------------------------------ frames


def flu_to_frd(x: AnyArray, y: AnyArray, z: AnyArray) -> tuple[AnyArray, AnyArray, AnyArray]:
    """Body FLU (ROS, REP 103) components → body FRD."""
    return x, -y, -z


def enu_to_ned(x: AnyArray, y: AnyArray, z: AnyArray) -> tuple[AnyArray, AnyArray, AnyArray]:
    """World ENU (ROS, REP 103) components → NED: (n, e, d) = (y, x, −z)."""
    return y, x, -z


def quat_multiply(a: AnyArray, b: AnyArray) -> AnyArray:
    """Hamilton product a ⊗ b of scalar-first quaternions (arrays of shape (..., 4))."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_enu_flu_to_ned_frd(q_enu_flu: AnyArray) -> AnyArray:
    """ROS orientation (scalar-first, FLU body → ENU) → FRD body → NED, unit, qw ≥ 0.

    A zero (unset) quaternion gives NaN.
    """
    norm = np.linalg.norm(q_enu_flu, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(norm > 0, q_enu_flu / norm, np.nan)
    out = quat_multiply(quat_multiply(np.broadcast_to(_Q_NED_ENU, q.shape), q), _Q_FLU_FRD)
    return np.where(out[..., :1] < 0, -out, out)


def quat_rotate(q: AnyArray, v: AnyArray) -> AnyArray:
    """Rotate vectors ``v`` (..., 3) by unit scalar-first quaternions ``q`` (..., 4)."""
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    rotated: AnyArray = v + w * t + np.cross(u, t)
    return rotated


# ------------------------------------------------------------ message types


def _vec(v: Any) -> tuple[float, float, float]:
    return (float(v.x), float(v.y), float(v.z))


def _sigma(variance: AnyArray) -> AnyArray:
    """1σ from a variance; NaN where it is not a positive finite number."""
    with np.errstate(invalid="ignore"):
        return np.where(np.isfinite(variance) & (variance > 0), np.sqrt(variance), np.nan)


def _imu_row(m: Any) -> tuple[float, ...]:
    return (
        *_vec(m.linear_acceleration),
        *_vec(m.angular_velocity),
        float(m.linear_acceleration_covariance[0]),
        float(m.angular_velocity_covariance[0]),
    )


def _imu_columns(r: AnyArray) -> dict[str, AnyArray]:
    accel = np.where((r[:, 6] == -1.0)[:, None], np.nan, r[:, 0:3])
    gyro = np.where((r[:, 7] == -1.0)[:, None], np.nan, r[:, 3:6])
    ax, ay, az = flu_to_frd(accel[:, 0], accel[:, 1], accel[:, 2])
    gx, gy, gz = flu_to_frd(gyro[:, 0], gyro[:, 1], gyro[:, 2])
    return {
        "accel_x_mps2": ax,
        "accel_y_mps2": ay,
        "accel_z_mps2": az,
        "gyro_x_radps": gx,
        "gyro_y_radps": gy,
        "gyro_z_radps": gz,
    }


def _navsat_row(m: Any) -> tuple[float, ...]:
    c = m.position_covariance
    return (
        float(m.status.status),
        float(m.latitude),
        float(m.longitude),
        float(m.altitude),
        float(c[0]),
        float(c[4]),
        float(c[8]),
        float(m.position_covariance_type),
    )


def _fix_type(status: AnyArray, lat: AnyArray, lon: AnyArray, alt: AnyArray) -> AnyArray:
    """NavSatStatus.status → MAVLink GPS_FIX_TYPE scale (see the module docstring)."""
    fix = np.full(status.shape, FIX_3D, dtype=np.int64)
    fix[status == 1] = FIX_DGPS
    fix[status == 2] = FIX_RTK_FLOAT
    fix[(fix == FIX_3D) & ~np.isfinite(alt)] = FIX_2D
    fix[(status < 0) | ~np.isfinite(lat) | ~np.isfinite(lon)] = FIX_NONE
    return fix


def _navsat_columns(r: AnyArray) -> dict[str, AnyArray]:
    known = (r[:, 7] != 0)[:, None]  # COVARIANCE_TYPE_UNKNOWN = 0
    var_e, var_n, var_u = np.where(known, r[:, 4:7], np.nan).T
    return {
        "lat_deg": r[:, 1],
        "lon_deg": r[:, 2],
        "height_m": r[:, 3],
        "sigma_n_m": _sigma(var_n),
        "sigma_e_m": _sigma(var_e),
        "sigma_d_m": _sigma(var_u),
        "fix_type": _fix_type(r[:, 0], r[:, 1], r[:, 2], r[:, 3]),
        "satellites": np.full(len(r), -1, dtype=np.int64),
    }


def _mag_row(m: Any) -> tuple[float, ...]:
    return _vec(m.magnetic_field)


def _mag_columns(r: AnyArray) -> dict[str, AnyArray]:
    x, y, z = flu_to_frd(r[:, 0], r[:, 1], r[:, 2])
    return {"mag_x_t": x, "mag_y_t": y, "mag_z_t": z}


def _range_row(m: Any) -> tuple[float, ...]:
    return (float(m.range), float(m.min_range), float(m.max_range), float(m.radiation_type))


def _range_columns(r: AnyArray) -> dict[str, AnyArray]:
    rng, lo, hi = r[:, 0], r[:, 1], r[:, 2]
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(rng) & (rng >= lo) & (rng <= hi)
    return {"range_m": rng, "valid": valid}


def _pressure_row(m: Any) -> tuple[float, ...]:
    return (float(m.fluid_pressure),)


def _pressure_columns(r: AnyArray) -> dict[str, AnyArray]:
    return {"pressure_pa": r[:, 0], "temperature_c": np.full(len(r), np.nan)}


def _odometry_row(m: Any) -> tuple[float, ...]:
    pose, twist = m.pose.pose, m.twist.twist
    o = pose.orientation
    return (
        *_vec(pose.position),
        float(o.w),
        float(o.x),
        float(o.y),
        float(o.z),
        *_vec(twist.linear),
        float(m.child_frame_id == m.header.frame_id),
    )


def _odometry_columns(r: AnyArray) -> dict[str, AnyArray]:
    pn, pe, pd = enu_to_ned(r[:, 0], r[:, 1], r[:, 2])
    q_enu_flu = r[:, 3:7]
    q = quat_enu_flu_to_ned_frd(q_enu_flu)
    norm = np.linalg.norm(q_enu_flu, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = q_enu_flu / norm
    # The twist is in child_frame_id: body FLU, unless that is the world frame itself.
    in_world = (r[:, 10] != 0)[:, None]
    v_enu = np.where(in_world, r[:, 7:10], quat_rotate(unit, r[:, 7:10]))
    vn, ve, vd = enu_to_ned(v_enu[:, 0], v_enu[:, 1], v_enu[:, 2])
    return {
        "pn_m": pn,
        "pe_m": pe,
        "pd_m": pd,
        "vn_mps": vn,
        "ve_mps": ve,
        "vd_mps": vd,
        "qw": q[:, 0],
        "qx": q[:, 1],
        "qy": q[:, 2],
        "qz": q[:, 3],
    }


def _twist_row(m: Any) -> tuple[float, ...]:
    c = m.twist.covariance
    return (*_vec(m.twist.twist.linear), float(c[0]), float(c[7]), float(c[14]))


def _twist_columns(r: AnyArray) -> dict[str, AnyArray]:
    vn, ve, vd = enu_to_ned(r[:, 0], r[:, 1], r[:, 2])
    return {
        "vn_mps": vn,
        "ve_mps": ve,
        "vd_mps": vd,
        "sigma_vn_mps": _sigma(r[:, 4]),
        "sigma_ve_mps": _sigma(r[:, 3]),
        "sigma_vd_mps": _sigma(r[:, 5]),
        "latency_s": np.full(len(r), np.nan),
    }


@dataclass(frozen=True)
class _Type:
    """How one ROS message type becomes a stream: a numeric row per message, then columns."""

    kind: str
    row: Callable[[Any], tuple[float, ...]]
    columns: Callable[[AnyArray], dict[str, AnyArray]]
    frame: str  # stream meta "frame": the conversion applied


TYPES: dict[str, _Type] = {
    "sensor_msgs/msg/Imu": _Type("imu", _imu_row, _imu_columns, "body FLU → FRD"),
    "sensor_msgs/msg/NavSatFix": _Type(
        "gps_position", _navsat_row, _navsat_columns, "WGS-84; covariance ENU → NED"
    ),
    "sensor_msgs/msg/MagneticField": _Type("mag", _mag_row, _mag_columns, "body FLU → FRD"),
    "sensor_msgs/msg/Range": _Type("sonar", _range_row, _range_columns, "sensor axis"),
    "sensor_msgs/msg/FluidPressure": _Type("baro", _pressure_row, _pressure_columns, "scalar"),
    "nav_msgs/msg/Odometry": _Type(
        "onboard_estimate",
        _odometry_row,
        _odometry_columns,
        "pose ENU → NED, attitude FLU→ENU → FRD→NED, twist body FLU → NED",
    ),
    "geometry_msgs/msg/TwistWithCovarianceStamped": _Type(
        "gps_velocity", _twist_row, _twist_columns, "ENU → NED"
    ),
}
_KIND_ORDER = ("imu", "gps_position", "gps_velocity", "mag", "baro", "sonar", "onboard_estimate")


def type_name(schema_name: str) -> str:
    """Canonical ROS 2 type name: ``sensor_msgs/Imu`` → ``sensor_msgs/msg/Imu``."""
    parts = schema_name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else schema_name


def _is_ros2_channel(channel: Channel, schemas: dict[int, Schema]) -> bool:
    schema = schemas.get(channel.schema_id)
    return (
        channel.message_encoding == "cdr"
        and schema is not None
        and schema.encoding == "ros2msg"
        and type_name(schema.name) in TYPES
    )


# ------------------------------------------------------------------- sniff


@dataclass
class _Directory:
    """Schemas, channels and metadata-record names of an MCAP file."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: set[str] = field(default_factory=set)

    def is_nav_tune(self) -> bool:
        return "nav_tune" in self.metadata or any(
            "nav_tune.stream" in c.metadata or c.topic.startswith("/raw/")
            for c in self.channels.values()
        )

    def has_ros2(self) -> bool:
        return any(_is_ros2_channel(c, self.schemas) for c in self.channels.values())


def _read_summary(f: IO[bytes]) -> Summary | None:
    """The summary section, or None when the file has none or it is cut off or damaged."""
    return mcapio.read_summary(f)


def _prefix_directory(f: IO[bytes]) -> _Directory:
    """Channel records from the first :data:`SNIFF_LIMIT` bytes (files without a summary)."""
    f.seek(0)
    found = _Directory()
    reader = StreamReader(io.BytesIO(f.read(SNIFF_LIMIT)), record_size_limit=SNIFF_LIMIT)
    with contextlib.suppress(Exception):  # the prefix ends inside a record
        for record in reader.records:
            if isinstance(record, Schema):
                found.schemas[record.id] = record
            elif isinstance(record, Channel):
                found.channels[record.id] = record
                if found.has_ros2():
                    break
            elif isinstance(record, Metadata):
                found.metadata.add(record.name)
    return found


def _directory(path: Path) -> _Directory:
    with path.open("rb") as f:
        summary = _read_summary(f)
        if (
            summary is None
            or not summary.channels
            or any(c.schema_id not in summary.schemas for c in summary.channels.values())
        ):  # no summary, or one without the schema records: read the records at the start
            return _prefix_directory(f)
        return _Directory(
            dict(summary.schemas),
            dict(summary.channels),
            {m.name for m in summary.metadata_indexes},
        )


def sniff(head: bytes, path: Path) -> bool:
    """True for an MCAP file with ROS 2 (cdr/ros2msg) topics of a supported type.

    nav_tune's own files (normalized logs: channel metadata ``nav_tune.stream``,
    metadata record ``nav_tune``; raw captures: ``/raw/`` channels) are not.
    Reads the summary section (or, in a file without one, the channel records
    of its first few MiB), never the whole file.
    """
    if not head.startswith(MCAP_MAGIC):
        return False
    try:
        found = _directory(path)
    except OSError:
        return False
    return found.has_ros2() and not found.is_nav_tune()


# -------------------------------------------------------------------- read


@dataclass
class _Topic:
    """Rows decoded from one topic: int64 times and a flat float64 row buffer."""

    topic: str
    ros_type: str
    frame_id: str = ""
    child_frame_id: str = ""
    radiation_types: set[int] = field(default_factory=set)
    t_ns: array[int] = field(default_factory=lambda: array("q"))
    values: array[float] = field(default_factory=lambda: array("d"))
    log_time_fallbacks: int = 0

    def add(self, m: Any, row: tuple[float, ...], log_time: int) -> None:
        stamp = m.header.stamp
        t = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
        if t == 0:
            t = log_time
            self.log_time_fallbacks += 1
        if not self.t_ns:
            self.frame_id = str(m.header.frame_id)
            self.child_frame_id = str(getattr(m, "child_frame_id", ""))
        if self.ros_type == "sensor_msgs/msg/Range":
            self.radiation_types.add(int(m.radiation_type))
        self.t_ns.append(t)
        self.values.extend(row)


class _Reader:
    """One linear pass over an MCAP file, collecting rows of every supported topic."""

    def __init__(self, path: Path, advance: Advance) -> None:
        self.path = path
        self.size = path.stat().st_size
        self.advance = advance
        self.reported = 0  # bytes passed to advance()
        self.stats = PortStats(NAME, bytes=self.size)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.topics: dict[str, _Topic] = {}
        self.decoders: dict[int, Callable[[bytes], Any] | None] = {}
        self.factory = DecoderFactory()
        self.library = ""

    def run(self) -> None:
        with self.path.open("rb") as f:
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise FormatError(f"{self.path}: not an MCAP file")
            summary = _read_summary(f)
            resume: list[int] = []
            if summary is not None:
                self.schemas.update(summary.schemas)
                self.channels.update(summary.channels)
                resume = sorted(c.chunk_start_offset for c in summary.chunk_indexes)
            start: int | None = len(MCAP_MAGIC)
            while start is not None:
                start = self._pass(f, start, resume)
            f.seek(max(self.size - len(MCAP_MAGIC), 0))
            if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC and not self.stats.truncated:
                self.stats.truncated = 1
                log_.warning(
                    "%s: truncated after its data section (no footer); every message was read",
                    self.path,
                )
        self._progress(self.size)

    def _progress(self, offset: int) -> None:
        if offset > self.reported:
            self.advance(offset - self.reported)
            self.reported = offset

    def _pass(self, f: IO[bytes], start: int, resume: list[int]) -> int | None:
        """Read records from ``start``; the offset to resume at after damage, or None when done."""
        f.seek(start)
        reader = StreamReader(
            f, skip_magic=True, emit_chunks=True, record_size_limit=min(self.size, MAX_RECORD)
        )
        last = start  # offset of the record being read
        try:
            for record in reader.records:
                self._record(record)
                last = f.tell()
                self._progress(last)
                if isinstance(record, DataEnd):
                    return None
        except Exception as exc:  # the library raises assorted types on damaged bytes
            return self._damaged(f, last, exc, resume)
        return None

    def _record(self, record: Any) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Message):
            self._message(record)
        elif isinstance(record, Chunk):
            self._chunk(record)
        elif isinstance(record, Header):
            self.library = str(record.library)

    def _chunk(self, chunk: Chunk) -> None:
        try:
            records = breakup_chunk(chunk, validate_crc=True)
        except Exception as exc:  # CRC mismatch, bad compression, bad inner framing
            if isinstance(exc, CRCValidationError):
                self.stats.crc_errors += 1
            else:
                self.stats.implausible += 1
            self.stats.skipped_bytes += len(chunk.data)
            log_.warning(
                "%s: skipped a damaged chunk (%d bytes, log time %d–%d ns): %s",
                self.path,
                len(chunk.data),
                chunk.message_start_time,
                chunk.message_end_time,
                exc,
            )
            return
        for r in records:
            self._record(r)

    def _decoder(self, channel: Channel) -> Callable[[bytes], Any] | None:
        if channel.id not in self.decoders:
            decoder = None
            if _is_ros2_channel(channel, self.schemas):
                schema = self.schemas[channel.schema_id]
                # The vendored rosidl parser prints the line it chokes on to stderr.
                with contextlib.redirect_stderr(io.StringIO()) as said:
                    try:
                        decoder = self.factory.decoder_for(channel.message_encoding, schema)
                    except Exception as exc:  # a schema text mcap-ros2 cannot parse
                        log_.warning(
                            "%s: topic %s has an unreadable schema: %s %s",
                            self.path,
                            channel.topic,
                            exc,
                            said.getvalue().strip(),
                        )
            self.decoders[channel.id] = decoder
        return self.decoders[channel.id]

    def _message(self, message: Message) -> None:
        self.stats.frames += 1
        channel = self.channels.get(message.channel_id)
        if channel is None:  # its channel record was in a damaged chunk
            self.stats.count("(unknown channel)")
            return
        schema = self.schemas.get(channel.schema_id)
        ros_type = type_name(schema.name) if schema is not None else "(no schema)"
        self.stats.count(ros_type)
        decoder = self._decoder(channel)
        if decoder is None:
            return
        try:
            m = decoder(message.data)
            row = TYPES[ros_type].row(m)
            topic = self.topics.get(channel.topic)
            if topic is None:
                topic = self.topics[channel.topic] = _Topic(channel.topic, ros_type)
            topic.add(m, row, message.log_time)
        except Exception:  # CDR bytes that do not match their schema
            self.stats.implausible += 1

    # ------------------------------------------------------------ damage

    def _damaged(self, f: IO[bytes], at: int, exc: Exception, resume: list[int]) -> int | None:
        nxt = next((o for o in resume if o > at), None)
        f.seek(at)
        head = f.read(_RECORD_HEAD)
        cut = len(head) < _RECORD_HEAD or at + _RECORD_HEAD + _record_length(head) > self.size
        if cut and nxt is None:
            self.stats.truncated = 1
            salvaged = self._salvage(f, at, head)
            self.stats.skipped_bytes += self.size - at
            log_.warning(
                "%s: file ends inside a record at byte %d of %d (truncated recording?); "
                "kept everything before it (%d messages from the cut-off chunk)",
                self.path,
                at,
                self.size,
                salvaged,
            )
            return None
        end = self.size if nxt is None else nxt
        self.stats.skipped_bytes += end - at
        log_.warning(
            "%s: damaged record at byte %d (%s); %s",
            self.path,
            at,
            str(exc) or type(exc).__name__,
            "stopped there" if nxt is None else f"resuming at the next chunk, byte {nxt}",
        )
        return nxt

    def _salvage(self, f: IO[bytes], at: int, head: bytes) -> int:
        """Decode the complete records of a chunk cut off by the end of the file."""
        if len(head) < _RECORD_HEAD or head[0] != Opcode.CHUNK:
            return 0
        if self.size - at > SALVAGE_LIMIT:
            return 0
        before = self.stats.frames
        for record in _partial_chunk_records(f.read(self.size - at - _RECORD_HEAD)):
            self._record(record)
        return self.stats.frames - before


def _record_length(head: bytes) -> int:
    return int(struct.unpack_from("<Q", head, 1)[0])


def _partial_chunk_records(body: bytes) -> Iterator[Any]:
    """Schema, Channel and Message records of the complete part of a truncated chunk.

    Hand-written over mcap's record readers because mcap only takes apart a
    whole chunk; the layout is the MCAP specification's Chunk record.
    """
    stream = ReadDataStream(io.BytesIO(body))
    try:
        for _ in range(3):  # message start time, end time, uncompressed size
            stream.read8()
        stream.read4()  # uncompressed CRC: cannot be checked on a part
        compression = stream.read_prefixed_string()
        stream.read8()  # records length
        data = _decompress_partial(compression, body[stream.count :])
    except Exception:  # cut inside the chunk header, or undecodable compressed bytes
        return
    yield from _inner_records(data)


def _decompress_partial(compression: str, data: bytes) -> bytes:
    """As much of a cut-off compressed stream as decompresses (whole blocks/frames)."""
    if compression == "":
        return data
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompressobj().decompress(data)
    if compression == "lz4":
        return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
    return b""


def _inner_records(data: bytes) -> Iterator[Any]:
    offset = 0
    while offset + _RECORD_HEAD <= len(data):
        opcode = data[offset]
        length = _record_length(data[offset : offset + _RECORD_HEAD])
        start = offset + _RECORD_HEAD
        if start + length > len(data):
            return
        stream = ReadDataStream(io.BytesIO(data[start : start + length]))
        try:
            if opcode == Opcode.SCHEMA:
                yield Schema.read(stream)
            elif opcode == Opcode.CHANNEL:
                yield Channel.read(stream)
            elif opcode == Opcode.MESSAGE:
                yield Message.read(stream, length)
        except Exception:  # a record cut or damaged inside
            return
        offset = start + length


# ------------------------------------------------------------------ build


def _stream_meta(t: _Topic, spec: _Type) -> dict[str, str]:
    meta = {
        "protocol": NAME,
        "topic": t.topic,
        "ros_type": t.ros_type,
        "frame_id": t.frame_id,
        "frame": spec.frame,
        "time_reference": TIME_REFERENCE,
    }
    if t.log_time_fallbacks:
        meta["time_reference"] = (
            f"{TIME_REFERENCE}; MCAP log_time for the {t.log_time_fallbacks} "
            "message(s) whose stamp is zero"
        )
    if spec.kind == "gps_position":
        meta["height_reference"] = "WGS-84 ellipsoid (NavSatFix.altitude, as its definition says)"
    elif spec.kind == "onboard_estimate":
        meta["child_frame_id"] = t.child_frame_id
        meta["position_reference"] = (
            f"origin of the ROS frame {t.frame_id!r}, axes ENU → NED (not the log origin)"
        )
    elif spec.kind == "sonar":
        meta.update(_radiation_meta(t.radiation_types))
    return meta


def _reference(kind: str, t: _Topic) -> PositionReference | None:
    """The declared reference of a position topic: NavSatFix heights above the ellipsoid
    (its definition); Odometry about the origin of its ``header.frame_id``, which ROS does
    not relate to the earth in the log (so: not comparable with the log origin's NED)."""
    if kind == "gps_position":
        return PositionReference(GEODETIC, ELLIPSOID, note="NavSatFix.altitude")
    if kind == "onboard_estimate":
        note = f"Odometry about the origin of the ROS frame {t.frame_id!r}"
        return PositionReference(NED_UNSTATED, None, note=note)
    return None


def _radiation_meta(types: set[int]) -> dict[str, str]:
    names = {0: "ultrasound", 1: "infrared"}
    meta = {"radiation_type": ",".join(names.get(r, f"unknown({r})") for r in sorted(types))}
    if 1 in types:
        meta["note"] = (
            "INFRARED ranger (IR or laser rangefinder) stored as sonar, "
            "nav_tune's short-range height sensor kind"
        )
    return meta


def _columns(t: _Topic, spec: _Type) -> dict[str, AnyArray]:
    n = len(t.t_ns)
    rows = np.frombuffer(t.values, dtype=np.float64).reshape(n, -1)
    return {"t_ns": np.frombuffer(t.t_ns, dtype=np.int64).copy(), **spec.columns(rows)}


def _first_fix(gps: list[dict[str, AnyArray]]) -> Origin | None:
    """The earliest NavSatFix of at least a 3-D fix, as the log origin."""
    best: tuple[int, Origin] | None = None
    for c in gps:
        ok = (c["fix_type"] >= FIX_3D) & np.isfinite(c["height_m"])
        if ok.any():
            i = int(np.flatnonzero(ok)[np.argmin(c["t_ns"][ok])])
            origin = Origin(float(c["lat_deg"][i]), float(c["lon_deg"][i]), float(c["height_m"][i]))
            if best is None or int(c["t_ns"][i]) < best[0]:
                best = (int(c["t_ns"][i]), origin)
    return None if best is None else best[1]


def _check_pressure(t: _Topic, columns: dict[str, AnyArray]) -> None:
    p = columns["pressure_pa"]
    median = float(np.nanmedian(p)) if np.isfinite(p).any() else math.nan
    if math.isfinite(median) and not 1e4 <= median <= 1.2e5:
        log_.warning(
            "%s: median FluidPressure %.6g Pa is not an atmospheric pressure in Pa "
            "(the driver may publish hPa or kPa); kept as given",
            t.topic,
            median,
        )


def _build(reader: _Reader) -> Log:
    log = Log()
    by_kind: dict[str, list[tuple[_Topic, dict[str, AnyArray]]]] = {}
    for topic in sorted(reader.topics):
        t = reader.topics[topic]
        spec = TYPES[t.ros_type]
        by_kind.setdefault(spec.kind, []).append((t, _columns(t, spec)))
    log.origin = _first_fix([c for _, c in by_kind.get("gps_position", [])])
    for kind in _KIND_ORDER:
        for n, (t, columns) in enumerate(by_kind.get(kind, [])):
            if kind == "baro":
                _check_pressure(t, columns)
            meta = _stream_meta(t, TYPES[t.ros_type])
            reference = _reference(kind, t)
            if reference is not None:
                meta.update(reference.to_meta())
                meta.update(refer_to_log_origin(columns, reference, log.origin))
            log.add(sorted_stream(instance_name(kind, n), columns, meta))
    log.ports[reader.path.name] = reader.stats
    odometry = [
        t.topic for t in reader.topics.values() if TYPES[t.ros_type].kind == "onboard_estimate"
    ]
    log.vehicle[vf.AUTOPILOT] = {
        "type": "ROS 2",
        "filter": ", ".join(f"nav_msgs/Odometry {o}" for o in sorted(odometry)),
        "recorder": reader.library,
    }
    log.metadata[vf.PARAMETERS_RECORD] = {}
    log.metadata["ros2"] = _ros2_record(reader, log)
    return log


def _ros2_record(reader: _Reader, log: Log) -> dict[str, Any]:
    """Every topic of the bag: its type, message count and the stream it became."""
    stream_of = {s.meta.get("topic"): s.name for s in log}
    topics: dict[str, Any] = {}
    for channel in sorted(reader.channels.values(), key=lambda c: c.topic):
        schema = reader.schemas.get(channel.schema_id)
        topics[channel.topic] = {
            "type": type_name(schema.name) if schema is not None else "",
            "stream": stream_of.get(channel.topic, ""),
        }
    return {"topics": topics, "messages": dict(sorted(reader.stats.messages.items()))}


def read(path: Path, advance: Advance) -> Log:
    """Read a ROS 2 MCAP bag into a normalized log (see the module docstring)."""
    try:
        reader = _Reader(path, advance)
        reader.run()
    except OSError as exc:
        raise FormatError(f"{path}: cannot read ({exc.strerror or exc})") from exc
    if reader.stats.implausible:
        log_.warning(
            "%s: %d message(s) or chunk(s) could not be decoded and were skipped",
            path,
            reader.stats.implausible,
        )
    return _build(reader)


register(LogFormatSpec(NAME, "ROS 2 bag (MCAP, CDR/ros2msg)", sniff, read, label="ROS 2 bag .mcap"))
