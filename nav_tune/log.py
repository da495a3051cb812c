"""The normalized log model: typed, columnar sensor streams.

A :class:`Log` is a set of named :class:`Stream` objects. Every stream is a set
of equal-length 1-D NumPy arrays ("columns"); ``t_ns`` (int64 nanoseconds,
host receive time of the measurement's last byte unless the stream says
otherwise) is always the first. Units are SI, frames as DESIGN.md: local NED
about the log origin, body FRD, quaternions Hamilton scalar-first body→NED.

Stream kinds and their columns are declared once here, in :data:`KINDS`.
Instance ``n > 0`` of a sensor is named ``"<kind>.<n>"`` (``imu.1``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import numpy.typing as npt

from nav_tune.errors import FormatError

AnyArray = npt.NDArray[Any]


@dataclass(frozen=True)
class Column:
    """One column of a stream kind: name, NumPy dtype, unit, and meaning."""

    name: str
    dtype: str  # "int64", "float64" or "bool"
    unit: str
    doc: str
    optional: bool = False  # may be absent (e.g. a sensor's own time tag)


def _cols(*spec: tuple[str, str, str, str] | tuple[str, str, str, str, bool]) -> tuple[Column, ...]:
    return tuple(Column(*s) for s in spec)


_TIME = ("t_ns", "int64", "ns", "host receive time of the measurement")
_SENSOR_TIME = (
    "sensor_time_ns",
    "int64",
    "ns",
    "the sensor's own time tag (e.g. GPS time since the GPS epoch, MAVLink time_usec), "
    "in the sensor's clock; see nav_tune.clock for mapping it onto host time",
    True,
)
_XYZ = ("x", "y", "z")
_NED = ("n", "e", "d")
_QUAT = (
    ("qw", "float64", "1", "attitude quaternion body→NED, scalar"),
    ("qx", "float64", "1", "attitude quaternion body→NED, x"),
    ("qy", "float64", "1", "attitude quaternion body→NED, y"),
    ("qz", "float64", "1", "attitude quaternion body→NED, z"),
)

# GPS fix types follow MAVLink's GPS_FIX_TYPE so that every receiver maps onto
# one well-known scale.
FIX_NONE, FIX_2D, FIX_3D, FIX_DGPS, FIX_RTK_FLOAT, FIX_RTK_FIXED = 1, 2, 3, 4, 5, 6
FIX_STATIC, FIX_PPP = 7, 8
FIX_NO_GPS = 0

_STATE_COLUMNS = _cols(
    _TIME,
    _SENSOR_TIME,
    ("lat_deg", "float64", "deg", "WGS-84 latitude (NaN when the source gives NED only)", True),
    ("lon_deg", "float64", "deg", "WGS-84 longitude", True),
    (
        "height_m",
        "float64",
        "m",
        "height above the WGS-84 ellipsoid (MSL where meta reference.height_datum says msl)",
        True,
    ),
    *[(f"p{a}_m", "float64", "m", f"position {a.upper()} about the log origin") for a in _NED],
    *[(f"v{a}_mps", "float64", "m/s", f"velocity {a.upper()}") for a in _NED],
    *_QUAT,
    *[
        (f"accel_bias_{a}_mps2", "float64", "m/s²", f"accelerometer bias, body {a}", True)
        for a in _XYZ
    ],
    *[(f"gyro_bias_{a}_radps", "float64", "rad/s", f"gyro bias, body {a}", True) for a in _XYZ],
)

_ESTIMATE_STATES = (
    *[
        (f"p{a}_m", "m", f"centre-of-gravity position {a.upper()} about the log origin")
        for a in _NED
    ],
    *[(f"v{a}_mps", "m/s", f"centre-of-gravity velocity {a.upper()}") for a in _NED],
    ("qw", "1", "attitude quaternion body→NED, scalar"),
    ("qx", "1", "attitude quaternion body→NED, x"),
    ("qy", "1", "attitude quaternion body→NED, y"),
    ("qz", "1", "attitude quaternion body→NED, z"),
    *[(f"accel_bias_{a}_mps2", "m/s²", f"accelerometer bias, body {a}") for a in _XYZ],
    *[(f"gyro_bias_{a}_radps", "rad/s", f"gyro bias, body {a}") for a in _XYZ],
    ("terrain_m", "m", "terrain height above the NED origin, up positive"),
)

# A filter or smoother estimate (nav_tune's own EKF replay, the smoother): the 17
# states of the thesis' eq. 1 in its order, each with its covariance diagonal, plus
# the attitude error variance about the N, E, D axes (the quaternion block mapped
# through δθ = 2·vec(δq ⊗ q̂*)).
_ESTIMATE_COLUMNS = _cols(
    _TIME,
    *[(name, "float64", unit, doc) for name, unit, doc in _ESTIMATE_STATES],
    *[
        (f"var_{name}", "float64", f"({unit})²", f"covariance diagonal of {name}")
        for name, unit, _ in _ESTIMATE_STATES
    ],
    *[
        (f"var_att_{a}_rad2", "float64", "rad²", f"attitude error variance about {a.upper()}")
        for a in _NED
    ],
)


def _matrix_columns(prefix: str, unit: str, what: str) -> list[tuple[str, str, str, str, bool]]:
    """Upper triangle of a symmetric ≤3×3 matrix; all but element 00 optional (1-D sensors)."""
    return [
        (f"{prefix}_{i}{j}", "float64", unit, f"{what} element ({i}, {j})", (i, j) != (0, 0))
        for i in range(3)
        for j in range(i, 3)
    ]


# Both flags are set by the readers, and by :func:`nav_tune.parsers.assemble.refer_to_log_origin`
# from a stream's declared :class:`PositionReference` where that cannot be converted.
# Meta of an ``onboard_estimate`` or ``truth`` stream: "false" when its NED origin is the
# autopilot's (or the simulator's) own and the log does not say where that is (an ArduPilot
# log without ORGN, a PX4 EKF that never set its origin), so its positions sit an unknown
# offset from the log origin's. Against nav_tune's estimate (``vs_onboard``) the offset is
# removed; a comparison with the truth calls such positions "not comparable" instead.
ONBOARD_ORIGIN_IS_LOG_ORIGIN: Final = "ned_origin_is_log_origin"
# Meta of a ``truth`` (or ``onboard_estimate``) stream whose horizontal origin is known but
# whose heights are on another datum than the log's: "false" (a PX4 SITL simulator that
# reports its altitude as 0 m while its simulated GPS reports 488 m). Its vertical position
# figures are then "not comparable"; the horizontal ones stand.
HEIGHT_IS_LOG_DATUM: Final = "height_is_log_datum"
# Why, in words, next to each flag above (the summary's "not comparable: <why>").
ORIGIN_WHY: Final = "ned_origin"
HEIGHT_WHY: Final = "height_datum"


# One measurement update of nav_tune's filter, accepted or not (DESIGN.md's innovation
# record). Stream ``innovation.<sensor>`` per sensor; meta ``sensor``, ``dim``, ``unit``.
_INNOVATION_COLUMNS = _cols(
    _TIME,
    ("valid_t_ns", "int64", "ns", "measurement validity time: arrival − configured latency"),
    (
        "status",
        "int64",
        "1",
        "0 accepted, 1 rejected by the gate, 2 out of range, 3 older than the state history, "
        "4 filter not initialised, 5 degenerate, 6 sensor disabled, 7 the first reading of "
        "a sensor with an offset (the barometer): it set the offset",
    ),
    ("accepted", "bool", "1", "the update was applied"),
    ("nis", "float64", "1", "normalised innovation squared yᵀS⁻¹y (0: no innovation formed)"),
    ("gate_ratio", "float64", "1", "NIS / chi-square gate threshold (> 1 rejects)"),
    *[
        (
            f"innovation_{i}",
            "float64",
            "sensor unit",
            f"measurement − prediction, component {i}",
            i > 0,
        )
        for i in range(3)
    ],
    *_matrix_columns("s", "unit²", "innovation covariance S"),
    *_matrix_columns("r", "unit²", "measurement covariance R"),
)

KINDS: dict[str, tuple[Column, ...]] = {
    "imu": _cols(
        _TIME,
        _SENSOR_TIME,
        *[(f"accel_{a}_mps2", "float64", "m/s²", f"specific force, body FRD {a}") for a in _XYZ],
        *[(f"gyro_{a}_radps", "float64", "rad/s", f"angular rate, body FRD {a}") for a in _XYZ],
    ),
    "gps_position": _cols(
        _TIME,
        _SENSOR_TIME,
        ("lat_deg", "float64", "deg", "WGS-84 latitude of the antenna"),
        ("lon_deg", "float64", "deg", "WGS-84 longitude of the antenna"),
        (
            "height_m",
            "float64",
            "m",
            "antenna height above the WGS-84 ellipsoid (MSL where meta "
            "reference.height_datum says msl)",
        ),
        *[
            (f"p{a}_m", "float64", "m", f"antenna position {a.upper()} about the log origin")
            for a in _NED
        ],
        *[
            (
                f"sigma_{a}_m",
                "float64",
                "m",
                f"receiver-reported 1σ, {a.upper()} (NaN: not reported)",
            )
            for a in _NED
        ],
        ("fix_type", "int64", "1", "fix type, MAVLink GPS_FIX_TYPE scale (0 no GPS … 6 RTK fixed)"),
        ("satellites", "int64", "1", "satellites used in the solution (-1: not reported)"),
    ),
    "gps_velocity": _cols(
        _TIME,
        _SENSOR_TIME,
        *[(f"v{a}_mps", "float64", "m/s", f"antenna velocity {a.upper()}") for a in _NED],
        *[
            (
                f"sigma_v{a}_mps",
                "float64",
                "m/s",
                f"receiver-reported 1σ, {a.upper()} (NaN: not reported)",
            )
            for a in _NED
        ],
        ("latency_s", "float64", "s", "receiver-reported velocity latency (NaN: not reported)"),
    ),
    "mag": _cols(
        _TIME,
        _SENSOR_TIME,
        *[
            (f"mag_{a}_t", "float64", "T", f"magnetic flux density, sensor/body axis {a}")
            for a in _XYZ
        ],
    ),
    "sonar": _cols(
        _TIME,
        _SENSOR_TIME,
        ("range_m", "float64", "m", "measured range along the sensor axis"),
        ("valid", "bool", "1", "the sensor reported a valid echo within its range"),
    ),
    "radar": _cols(
        _TIME,
        _SENSOR_TIME,
        ("range_m", "float64", "m", "measured range along the sensor axis"),
        ("valid", "bool", "1", "the sensor reported a valid return within its range"),
    ),
    "baro": _cols(
        _TIME,
        _SENSOR_TIME,
        ("pressure_pa", "float64", "Pa", "static pressure"),
        ("temperature_c", "float64", "°C", "sensor temperature (NaN: not reported)"),
    ),
    # What drives the motors, for the magnetometer's motor-interference compensation: one
    # message may carry the current and another the throttle (the other column NaN).
    "power": _cols(
        _TIME,
        _SENSOR_TIME,
        ("current_a", "float64", "A", "battery current, discharge positive (NaN: not in this row)"),
        ("throttle", "float64", "1", "throttle, 0 idle … 1 full (NaN: not in this row)"),
    ),
    "onboard_estimate": _STATE_COLUMNS,
    "truth": _STATE_COLUMNS,
    # The onboard filter's own innovation record, one scalar component per stream
    # (meta: ``sensor``, ``component``, ``core``, ``source`` message).
    "onboard_innovation": _cols(
        _TIME,
        _SENSOR_TIME,
        (
            "innovation",
            "float64",
            "sensor unit",
            "measurement minus prediction (unit in meta 'unit')",
        ),
        ("innovation_variance", "float64", "unit²", "innovation variance S (NaN: not logged)"),
        ("test_ratio", "float64", "1", "gate test ratio, ≥ 1 rejects (NaN: not logged)"),
    ),
    "estimate": _ESTIMATE_COLUMNS,
    "innovation": _INNOVATION_COLUMNS,
}


def kind_of(stream_name: str) -> str:
    """The kind of a stream name: ``"imu.2"`` → ``"imu"``."""
    return stream_name.split(".", 1)[0]


def instance_name(kind: str, instance: int) -> str:
    """Stream name of instance ``instance`` of ``kind`` (0 → ``kind``)."""
    return kind if instance == 0 else f"{kind}.{instance}"


@dataclass
class Stream:
    """Equal-length columns of one sensor stream, sorted by ``t_ns``.

    ``meta`` holds facts about the stream (source port, protocol, sensor
    model, ``time_reference`` when t_ns is not host receive time).
    """

    name: str
    columns: dict[str, AnyArray]
    meta: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        kind = kind_of(self.name)
        if kind not in KINDS:
            raise FormatError(f"unknown stream kind {kind!r} (stream {self.name!r})")
        spec = {c.name: c for c in KINDS[kind]}
        missing = [c.name for c in KINDS[kind] if not c.optional and c.name not in self.columns]
        if missing:
            raise FormatError(f"stream {self.name!r} lacks columns {missing}")
        unknown = [n for n in self.columns if n not in spec]
        if unknown:
            raise FormatError(f"stream {self.name!r} has unknown columns {unknown}")
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise FormatError(f"stream {self.name!r} has columns of different lengths {lengths}")
        # Columns in declaration order, each with its declared dtype.
        self.columns = {
            c.name: np.ascontiguousarray(self.columns[c.name], dtype=c.dtype)
            for c in KINDS[kind]
            if c.name in self.columns
        }

    @property
    def kind(self) -> str:
        return kind_of(self.name)

    @property
    def t_ns(self) -> npt.NDArray[np.int64]:
        return self.columns["t_ns"]

    def __len__(self) -> int:
        return len(self.columns["t_ns"])

    def __getitem__(self, column: str) -> AnyArray:
        return self.columns[column]

    @property
    def duration_s(self) -> float:
        """Time from first to last sample, seconds (0 for fewer than two samples)."""
        if len(self) < 2:
            return 0.0
        return float(self.t_ns[-1] - self.t_ns[0]) * 1e-9

    @property
    def rate_hz(self) -> float:
        """Mean sample rate, Hz: (samples − 1) / duration (0 when undefined)."""
        d = self.duration_s
        return (len(self) - 1) / d if d > 0 else 0.0

    def equals(self, other: Stream) -> bool:
        """Exact equality (bitwise for floats, NaN equal to NaN)."""
        if self.name != other.name or self.meta != other.meta:
            return False
        if list(self.columns) != list(other.columns):
            return False
        return all(
            a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
            for a, b in zip(self.columns.values(), other.columns.values(), strict=True)
        )


ELLIPSOID: Final = "ellipsoid"  # height above the WGS-84 ellipsoid
MSL: Final = "msl"  # height above mean sea level (the geoid)
HEIGHT_DATUMS: Final = (ELLIPSOID, MSL)


@dataclass(frozen=True)
class Origin:
    """Geodetic origin of a local NED frame: WGS-84 latitude and longitude (deg) and its
    height (m) above ``height_datum``, the WGS-84 ellipsoid or mean sea level (an origin a
    log states as MSL without the geoid undulation to convert it). Heights about the
    origin (pd) are on its datum."""

    lat_deg: float
    lon_deg: float
    height_m: float
    height_datum: str = ELLIPSOID

    def __post_init__(self) -> None:
        if self.height_datum not in HEIGHT_DATUMS:
            raise FormatError(
                f"origin height datum must be one of {HEIGHT_DATUMS}, not {self.height_datum!r}"
            )

    def as_dict(self) -> dict[str, Any]:
        return {
            "lat_deg": self.lat_deg,
            "lon_deg": self.lon_deg,
            "height_m": self.height_m,
            "height_datum": self.height_datum,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Origin:
        """The origin of an ``as_dict`` record; one without ``height_datum`` (files written
        before it existed) is on the ellipsoid, as those files' origins were."""
        try:
            values = [float(d[k]) for k in ("lat_deg", "lon_deg", "height_m")]
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"bad origin record {dict(d)!r}") from exc
        if not all(math.isfinite(v) for v in values):
            raise FormatError(f"origin must be finite, got {values}")
        lat, lon, height = values
        return cls(lat, lon, height, str(d.get("height_datum", ELLIPSOID)))


# The declared reference of a position-carrying stream (``gps_position``,
# ``onboard_estimate``, ``truth``), in its meta under these keys (written by the readers,
# read by the assembler's :func:`~nav_tune.parsers.assemble.refer_to_log_origin`):
REFERENCE_KIND: Final = "reference.kind"  # one of REFERENCE_KINDS
REFERENCE_HEIGHT_DATUM: Final = "reference.height_datum"  # of lat/lon/height: HEIGHT_DATUMS
REFERENCE_ORIGIN: Final = "reference.origin"  # kind "ned": "lat_deg,lon_deg,height_m,datum"
REFERENCE_UNDULATION: Final = "reference.undulation_m"  # geoid undulation the log states
REFERENCE_NOTE: Final = "reference.note"  # where the reader found it, in words
# Kinds: "geodetic" (rows carry lat/lon/height; pn/pe/pd are derived), "ned" (pn/pe/pd
# about a stated origin), "ned-unstated" (about an origin the log does not give),
# "unknown" (nothing says what the positions are about).
GEODETIC, NED, NED_UNSTATED, UNKNOWN = "geodetic", "ned", "ned-unstated", "unknown"
REFERENCE_KINDS: Final = (GEODETIC, NED, NED_UNSTATED, UNKNOWN)


@dataclass(frozen=True)
class PositionReference:
    """What a stream's positions are about, as its reader found it in the log.

    ``kind`` (:data:`REFERENCE_KINDS`) says what its pn/pe/pd rows without a latitude
    are about; rows with lat/lon/height are geodetic whatever the kind, their height above
    ``height_datum`` (None: the log does not say). ``origin``: the stated NED origin (kind
    "ned"), its height on its own datum. ``undulation_m``: the geoid undulation N
    (ellipsoid − MSL height, m) the log itself states near the stream (a GPS's own
    ``alt_ellipsoid − alt``, GGA's geoid separation, BESTPOS's undulation), None when it
    states none: MSL and ellipsoidal heights are converted with it only, never a guessed
    geoid model. ``note``: where the reader found this, in words."""

    kind: str
    height_datum: str | None = ELLIPSOID
    origin: Origin | None = None
    undulation_m: float | None = None
    note: str = ""

    def __post_init__(self) -> None:
        if self.kind not in REFERENCE_KINDS:
            raise FormatError(f"position reference kind must be one of {REFERENCE_KINDS}")
        if self.height_datum is not None and self.height_datum not in HEIGHT_DATUMS:
            raise FormatError(f"height datum must be one of {HEIGHT_DATUMS} or None")
        if (self.kind == NED) != (self.origin is not None):
            raise FormatError("a position reference has an origin exactly when its kind is ned")

    def to_meta(self) -> dict[str, str]:
        """The reference as stream meta (the keys above; absent values left out)."""
        meta = {REFERENCE_KIND: self.kind, REFERENCE_HEIGHT_DATUM: self.height_datum or "unknown"}
        if self.origin is not None:
            o = self.origin
            meta[REFERENCE_ORIGIN] = f"{o.lat_deg!r},{o.lon_deg!r},{o.height_m!r},{o.height_datum}"
        if self.undulation_m is not None:
            meta[REFERENCE_UNDULATION] = repr(self.undulation_m)
        if self.note:
            meta[REFERENCE_NOTE] = self.note
        return meta

    def to_port_meta(self, kind: str) -> dict[str, str]:
        """The reference as the meta of a port that carries several kinds of stream (a
        decoder's ``stream_meta``): each key prefixed by ``kind`` and a dot; the assembler
        gives the stream of that kind the keys without the prefix (:func:`own_meta`)."""
        return {f"{kind}.{k}": v for k, v in self.to_meta().items()}

    @classmethod
    def from_meta(cls, meta: Mapping[str, str]) -> PositionReference | None:
        """The reference a stream's meta declares, None when it declares none."""
        if REFERENCE_KIND not in meta:
            return None
        origin = None
        if REFERENCE_ORIGIN in meta:
            try:
                lat, lon, h, datum = meta[REFERENCE_ORIGIN].split(",")
                origin = Origin(float(lat), float(lon), float(h), datum)
            except ValueError as exc:
                raise FormatError(f"bad {REFERENCE_ORIGIN} {meta[REFERENCE_ORIGIN]!r}") from exc
        datum = meta.get(REFERENCE_HEIGHT_DATUM, "unknown")
        undulation = meta.get(REFERENCE_UNDULATION)
        return cls(
            meta[REFERENCE_KIND],
            None if datum == "unknown" else datum,
            origin,
            None if undulation is None else float(undulation),
            meta.get(REFERENCE_NOTE, ""),
        )


# The stream kinds that carry positions, and so a PositionReference.
POSITION_KINDS: Final = ("gps_position", "onboard_estimate", "truth")
# The port-meta key prefixes of their references (PositionReference.to_port_meta).
_REFERENCE_PREFIXES: Final = tuple(f"{k}.{REFERENCE_KIND.split('.')[0]}." for k in POSITION_KINDS)


def own_meta(kind: str, meta: Mapping[str, str]) -> dict[str, str]:
    """The meta of a stream of ``kind`` from its port's: the keys of
    :meth:`PositionReference.to_port_meta` for ``kind`` without their prefix, those for
    other kinds left out, every other key as it is."""
    mine = f"{kind}."
    out = {}
    for key, value in meta.items():
        if key.startswith(_REFERENCE_PREFIXES):
            if key.startswith(mine):
                out[key[len(mine) :]] = value
        else:
            out[key] = value
    return out


@dataclass
class PortStats:
    """What decoding one serial port (or file) found.

    ``frames`` counts verified frames of every message type; ``messages``
    breaks them down by type (``"BESTPOS"``, ``"nmea"``, ``"rtcm"``…).
    ``skipped_bytes`` are bytes outside any verified frame (garbage, CRC
    failures, implausible ASCII records); ``truncated`` is 1 when the stream
    ended inside a frame.
    """

    protocol: str
    bytes: int = 0
    frames: int = 0
    crc_errors: int = 0
    skipped_bytes: int = 0
    implausible: int = 0
    truncated: int = 0
    messages: dict[str, int] = field(default_factory=dict)

    def count(self, message: str, n: int = 1) -> None:
        self.messages[message] = self.messages.get(message, 0) + n

    def damage(self) -> str | None:
        """What decoding lost, in the numbers the ports table shows; None when nothing.

        One rule for every input: any checksum failure, implausible record, truncated
        frame or skipped byte counts (a capture that starts mid-frame skips a few bytes:
        they are reported too, so the warning and the table never disagree).
        """
        if not (self.crc_errors or self.implausible or self.truncated or self.skipped_bytes):
            return None
        return (
            f"{self.crc_errors:,} checksum failures, {self.implausible:,} implausible records, "
            f"{self.truncated} truncated frame(s), {self.skipped_bytes:,} bytes skipped"
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "protocol": self.protocol,
            "bytes": self.bytes,
            "frames": self.frames,
            "crc_errors": self.crc_errors,
            "skipped_bytes": self.skipped_bytes,
            "implausible": self.implausible,
            "truncated": self.truncated,
            "messages": dict(sorted(self.messages.items())),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> PortStats:
        try:
            return cls(
                protocol=str(d["protocol"]),
                bytes=int(d["bytes"]),
                frames=int(d["frames"]),
                crc_errors=int(d["crc_errors"]),
                skipped_bytes=int(d["skipped_bytes"]),
                implausible=int(d.get("implausible", 0)),
                truncated=int(d.get("truncated", 0)),
                messages={str(k): int(v) for k, v in dict(d.get("messages", {})).items()},
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise FormatError(f"bad port statistics record: {exc}") from exc


@dataclass
class Log:
    """A normalized flight log.

    ``origin`` is the geodetic origin of the NED frame (None when the log has
    no geodetic position). ``vehicle`` holds the vehicle facts (lever arms,
    sensor models, tunable parameters) as JSON-compatible values;
    ``ports`` the decode statistics of each raw input; ``metadata`` any other
    named records (for example ``simulation``) as JSON-compatible dicts.
    """

    streams: dict[str, Stream] = field(default_factory=dict)
    origin: Origin | None = None
    vehicle: dict[str, Any] = field(default_factory=dict)
    ports: dict[str, PortStats] = field(default_factory=dict)
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __iter__(self) -> Iterator[Stream]:
        return iter(self.streams.values())

    def __getitem__(self, name: str) -> Stream:
        return self.streams[name]

    def __contains__(self, name: object) -> bool:
        return name in self.streams

    def add(self, stream: Stream) -> None:
        if stream.name in self.streams:
            raise ValueError(f"stream {stream.name!r} already in the log")
        self.streams[stream.name] = stream

    def of_kind(self, kind: str) -> list[Stream]:
        """Every instance of ``kind``, in instance order."""
        return [s for s in self.streams.values() if s.kind == kind]

    @property
    def time_span_ns(self) -> tuple[int, int] | None:
        """(first, last) t_ns over all streams, or None for an empty log."""
        firsts = [int(s.t_ns[0]) for s in self if len(s)]
        lasts = [int(s.t_ns[-1]) for s in self if len(s)]
        return (min(firsts), max(lasts)) if firsts else None

    def equals(self, other: Log) -> bool:
        """Exact equality of every stream, the origin and every record."""
        return (
            list(self.streams) == list(other.streams)
            and all(a.equals(b) for a, b in zip(self, other, strict=True))
            and self.origin == other.origin
            and self.vehicle == other.vehicle
            and {k: v.as_dict() for k, v in self.ports.items()}
            == {k: v.as_dict() for k, v in other.ports.items()}
            and self.metadata == other.metadata
        )


def sorted_stream(
    name: str, columns: Mapping[str, Iterable[Any]], meta: Mapping[str, str] | None = None
) -> Stream:
    """Build a :class:`Stream` from column sequences, stably sorted by ``t_ns``."""
    arrays = {
        k: np.asarray(list(v) if not isinstance(v, np.ndarray) else v) for k, v in columns.items()
    }
    order = np.argsort(arrays["t_ns"].astype(np.int64), kind="stable")
    return Stream(name, {k: v[order] for k, v in arrays.items()}, dict(meta or {}))
