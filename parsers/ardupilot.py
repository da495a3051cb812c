"""ArduPilot DataFlash logs (``.bin``, log format ``ardupilot-dataflash``), read through
pymavlink's :class:`~pymavlink.DFReader.DFReader_binary`.

DFReader indexes the file (message offsets by type) and parses its self-description:
FMT (layouts), and on firmware since 2017 FMTU/UNIT/MULT (each field's unit and
multiplier). Fields are then decoded column-wise with numpy from DFReader's own layout
table (``DFReader.FORMAT_TO_STRUCT``), with DFReader's semantics: the format characters
``c C e E L`` carry their multiplier (0.01, 0.01, 0.01, 0.01, 1e-7), which is applied
exactly as DFReader applies it. DFReader's clock search is skipped (it parses the whole
log in Python when the log has no GPS time): times come from each message's TimeUS.

Units. Every field this reader uses is converted to SI once, by :meth:`_Table.si`: from
the log's FMTU (unit label and multiplier of the field) when the log has one, else from
the layout documented in ArduPilot's LogStructure for that field (the fallback table in
this module, checked against FMTU on logs that carry both). A unit label that
contradicts the field's dimension (ArduCopter 3.6 labels longitude ``us``) is ignored
for the documented one. Fields used, after conversion:

* IMU (``IMU`` with instance ``I``; before 3.7 ``IMU``/``IMU2``/``IMU3``): GyrX..Z rad/s,
  AccX..Z m/s², body FRD, the filtered and decimated samples the logger writes (25 Hz
  to the loop rate). ``imu``, ``imu.1``, ``imu.2`` by instance.
* IMU batch sampler (``ISBH`` header + ``ISBD`` chunks of 32 int16 x/y/z): value = raw /
  ``mul`` (m/s² for ``type`` 0 accel, rad/s for ``type`` 1 gyro), sample k of a batch at
  ``SampleUS`` + k / ``smp_rate``. ArduPilot samples accelerometer and gyro batches one
  after the other, never together, so one stream per sampled IMU instance, named after
  the regular IMU streams (``imu.3`` for the first), holds both: accel columns are NaN on
  gyro samples and gyro columns NaN on accel samples. Meta ``segment: batch``,
  ``imu_instance``, ``sample_rate_hz``, ``samples`` (what they are, by INS_LOG_BAT_OPT),
  the layout (``batches``, ``batch_length_s``, ``batch_gap_s``: median gap between a
  sensor's consecutive batches) and ``continuous_stretches``/``continuous_s``; t_ns is
  each sample's own time. Where accel and gyro batches are both continuous
  (parsers/imu_batches.py), those stretches follow as one more IMU stream per instance
  (meta ``segment: continuous batches``, ``gaps``): gyro sample times, accel linearly
  interpolated onto them. ArduPilot's own sampler never writes such a layout (it fills
  one sensor's batch at a time, accel then gyro); other writers may.
* Raw IMU samples (LOG_BITMASK bit 19, IMU_RAW: ``ACC`` and ``GYR`` with instance ``I``;
  older firmware ``ACC1``…``ACC3``/``GYR1``…``GYR3``): SampleUS (µs, the sample's own
  boot-clock time; a message whose TimeUS is before it or over 1 s after it is corrupt),
  AccX..Z m/s², GyrX..Z rad/s, body FRD, at the backend rate before the INS low-pass and
  notch filters. Accelerometer and gyro are separate messages at their own rates and
  times: one IMU stream per instance with both, numbered after the batch streams, holds
  the stretches where both are continuous (parsers/imu_batches.py) on the gyro's times,
  the accelerometer linearly interpolated (meta ``segment: raw samples``,
  ``sample_rate_hz``, ``accel_rate_hz``, ``log_delay_s`` (median TimeUS − SampleUS),
  ``continuous_stretches``, ``gaps``, ``note``: the vibration they carry).
* MAG (``I``; ``MAG``/``MAG2``/``MAG3``): MagX..Z mGauss → T, body frame with the
  autopilot's offsets, scaling and motor compensation applied.
* BARO (``I``; ``BARO``/``BAR2``/``BAR3``): Press Pa, Temp cdegC → °C; ``sensor_time_ns``
  = SMS (ms, autopilot boot time of the sample).
* Power (``power``, ``power.1`` by battery instance): ``BAT`` (``Instance``; 3.6
  ``BAT``/``BAT2``; 3.4 ``CURR``) Curr A; on instance 0 also rows of ``CTUN.ThO`` (the
  throttle output, 0…1), current NaN there (and throttle NaN on the battery rows).
* GPS (``I``; ``GPS``/``GPS2``) with GPA matched by TimeUS (both are written together):
  Lat/Lng deg (int32 1e-7), Alt cm above MSL; ``Status`` is ArduPilot's GPS status,
  whose numbering is MAVLink's GPS_FIX_TYPE (0 no GPS, 1 no fix, 2 2-D … 6 RTK fixed).
  Rows without a fix (status < 2) carry no current position and are dropped. Heights:
  GPA ``Und`` (firmware 4.1+, the receiver's undulation as ArduPilot's u-blox, SBF and
  DroneCAN drivers define it: MSL minus ellipsoid height; 0 = not reported) gives
  ellipsoidal heights Alt − Und; without it heights stay MSL (meta
  ``height_reference``). Velocity: Spd (m/s) along GCrs (deg) → vn, ve; VZ (m/s, down
  positive, ArduPilot's NED velocity) → vd, NaN when GPA ``VV`` says the receiver has
  no vertical velocity. σ: HAcc/√2 for north and east (HAcc is the horizontal
  accuracy), VAcc down, SAcc for each velocity axis; 0 = not reported → NaN.
  ``sensor_time_ns`` = GWk·604800 s + GMS ms (GPS time since the GPS epoch).
* RFND (``Instance``; 3.5–3.6 ``Dist1/Stat1/Orient1/Dist2…``; 3.4 ``Dist1/Dist2``): Dist
  cm → m; ``valid`` when ``Stat`` is 4 (RangeFinder::Status::Good), else Dist > 0. A
  rangefinder is ``radar`` when its ``RNGFNDn_TYPE`` is a radar driver (uLanding/USD1,
  NRA24, JRE, Ainstein LR-D1, RDS02UF, Hexsoon), else ``sonar`` (sonars, lidars and
  unknown types: the range-to-ground sensors the filter fuses like the thesis' sonar).
  Orientation: RFND ``Orient`` where logged, else ``RNGFNDn_ORIENT``, else ArduPilot's
  default 25 (down; meta ``orientation`` says which); a rangefinder facing elsewhere is
  not a height sensor and gives no stream (a warning with its sample count).

Onboard estimate (``onboard_estimate[.N]``, one stream per EKF core, the active filter
of ``AHRS_EKF_TYPE`` first): EKF3 ``XKF1``/``XKF2``/``XKQ`` (instance ``C``; 3.6–4.0
``XKF1…5`` for core 0, ``XKF6…10`` for core 1, ``XKQ1``/``XKQ2``), EKF2 ``NKF*``/``NKQ*``
alike, the 2014-era EKF ``EKF1``/``EKF2``. Roll/Pitch/Yaw cdeg, VN..VD m/s, PN..PD m
(NED about the EKF origin), GX..GZ gyro bias cdeg/s → rad/s, XKF2 AX..AZ accel bias
0.01 m/s² (EKF2 estimates only Z: NKF2 AZbias, x/y NaN). Attitude from the same core's
XKQ/NKQ quaternion at the same TimeUS (Hamilton, scalar first, body→NED, as
ArduPilot's Quaternion), else from the Euler angles plus AHRS_TRIM_X/Y: the EKF
subtracts the trim from the Euler angles it logs but not from its quaternion, so the
body axes of the estimate are the IMU streams' axes either way.

SITL ground truth (``truth``, simulator logs only): ``SIM`` (the simulator's state, logged
by ArduPilot's SITL) gives the rows: Lat/Lng (deg), Alt (m, the simulated altitude, which
the simulated GPS reports as its MSL height; the GPS's undulation GPA Und is applied the
same way, so truth and GPS heights share a datum), then NED about the log origin with
pymap3d; attitude Q1..Q4 (Hamilton, scalar first, body→NED; before 3.6 only Roll/Pitch/Yaw
cdeg, no trim: the simulator's true body axes). Velocity from ``SIM2`` VN/VE/VD (m/s, NED;
4.1+) interpolated onto the SIM rows (NaN without SIM2; SIM2's PN/PE/PD are about the SITL
home, which the log does not give, and are not used). ``SITL`` (velocity, acceleration,
position about home) is compiled out of ArduPilot (``#if 0``) and not read. A truth whose
heights sit over :data:`~nav_tune.parsers.assemble.HEIGHT_DATUM_TOLERANCE_M` from the GPS's
is flagged (meta ``height_is_log_datum`` "false"). MAVLink ``SIM_STATE``/``SIMSTATE`` in
tlogs are not mapped.

Innovations (``onboard_innovation[.N]``, one scalar per stream): XKF3/NKF3/EKF3 IVN..IVD
(0.01 m/s, ``gps_velocity``), IPN/IPE (0.01 m, ``gps_position``), IPD (the height source
of ``EK3_SRC1_POSZ`` / ``EKn_ALT_SOURCE``: ``baro``, ``gps_position`` d, ``range``), IMX..IMZ
(mGauss → T, ``mag``), IYAW (cdeg → rad, ``heading``), IVT (0.01 m/s, ``airspeed``). The
test ratios come from the same core's XKF4/NKF4/EKF4 at the same TimeUS: the log holds
√(test ratio) (SV velocity, SP horizontal position, SH height, SM magnetometer and yaw,
SVT airspeed; ``getVariances`` in AP_NavEKF3_Outputs), stored squared, i.e.
innovation²/(gate²·S), ≥ 1 rejects, one value per sensor group repeated across its
components. Innovation variances are not logged (NaN). A component whose innovation
and ratio are zero throughout was not fused and gets no stream.

Parameters: every PARM → ``metadata["parameters"]`` (value at log start; later changes
in ``metadata["parameter_changes"]``); the tunable ones → vehicle facts by
:func:`vehicle_facts` (shared with the ``.tlog`` reader).

Time: t_ns = TimeUS × 1000, the autopilot's boot clock (meta ``time_reference``).
Origin: the EKF origin of the first ``ORGN`` message of type 0 (height with the GPS
undulation applied when the GPS heights are ellipsoidal); without ORGN the first GPS
fix with a 3-D fix, and the onboard estimate's NED positions are then about an EKF
origin the log does not name (meta ``ned_origin``).

Damage: DataFlash has no checksum. DFReader's indexer skips bytes that do not start a
message; a message whose TimeUS lies more than :data:`TIME_GATE_US` from that of 3 of its 4
nearest neighbours in the file, or whose fields are not finite, is counted
``implausible`` and dropped; a file cut inside a message counts ``truncated``; a layout
(FMT) that cannot be parsed or that redefines an earlier layout ends the readable part
of the log. Each gives a warning, never an exception; a file with no readable layout
raises :class:`~nav_tune.errors.FormatError`.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import os
import re
import struct
import sys
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import pymap3d
from pymavlink import DFReader

from nav_tune import vehicle as vf
from nav_tune.errors import FormatError
from nav_tune.log import (
    ELLIPSOID,
    FIX_2D,
    FIX_3D,
    HEIGHT_IS_LOG_DATUM,
    MSL,
    NED,
    NED_UNSTATED,
    ONBOARD_ORIGIN_IS_LOG_ORIGIN,
    AnyArray,
    Log,
    Origin,
    PortStats,
    PositionReference,
    Stream,
    sorted_stream,
)
from nav_tune.parsers import logformats
from nav_tune.parsers.assemble import HEIGHT_DATUM_TOLERANCE_M, height_offset_from_gps_m
from nav_tune.parsers.base import warn_damage
from nav_tune.parsers.imu_batches import Stretches, continuous_stretches
from nav_tune.parsers.mavlink_columns import euler_to_quaternion
from nav_tune.progress import Advance

log = logging.getLogger(__name__)

FORMAT_NAME = "ardupilot-dataflash"
HEAD = b"\xa3\x95"
FMT_TYPE = 0x80
TIME_GATE_US = 10_000_000  # a message this far from its neighbours' time is corrupt
_GPS_WEEK_NS = 604_800 * 10**9
_GATHER_ROWS = 1 << 16  # messages decoded per numpy gather (bounds the index array)
TIME_REFERENCE = "autopilot boot time (DataFlash TimeUS)"

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]

# ----------------------------------------------------------------------- units

_DEG = math.pi / 180.0
# SI unit and factor of each UNIT label ArduPilot logs (AP_Logger/LogStructure.h).
_UNIT_SI: dict[str, tuple[str, float]] = {
    "m": ("m", 1.0),
    "m/s": ("m/s", 1.0),
    "m/s/s": ("m/s/s", 1.0),
    "rad": ("rad", 1.0),
    "deg": ("rad", _DEG),
    "degheading": ("rad", _DEG),
    "rad/s": ("rad/s", 1.0),
    "deg/s": ("rad/s", _DEG),
    "Gauss": ("T", 1e-4),
    "Pa": ("Pa", 1.0),
    "degC": ("degC", 1.0),
    "deglatitude": ("deg", 1.0),
    "deglongitude": ("deg", 1.0),
    "Hz": ("Hz", 1.0),
    "s": ("s", 1.0),
    "A": ("A", 1.0),
}
_NO_UNIT = ("", "UNKNOWN", "instance")


@dataclass(frozen=True)
class _Field:
    """A field as ArduPilot's LogStructure documents it: stored integer (or float) ×
    ``raw_mult`` is a value in ``unit``; the reader wants it in SI ``target``."""

    target: str
    unit: str
    raw_mult: float = 1.0


# The documented layouts, used when a log has no FMTU (firmware before 3.5) or its
# FMTU says nothing about a field ('-' / '?').
_RAD_S, _MSS, _MS, _M = (
    _Field("rad/s", "rad/s"),
    _Field("m/s/s", "m/s/s"),
    _Field("m/s", "m/s"),
    _Field("m", "m"),
)
_FIELDS: dict[str, _Field] = {
    **{f"Gyr{a}": _RAD_S for a in "XYZ"},
    **{f"Acc{a}": _MSS for a in "XYZ"},
    **{f"Mag{a}": _Field("T", "Gauss", 1e-3) for a in "XYZ"},
    "Press": _Field("Pa", "Pa"),
    "Curr": _Field("A", "A"),  # a float in A in BAT and in 3.4's CURR
    "Lat": _Field("deg", "deglatitude", 1e-7),
    "Lng": _Field("deg", "deglongitude", 1e-7),
    "Spd": _MS,
    "GCrs": _Field("rad", "degheading"),
    "VZ": _MS,
    "HAcc": _Field("m", "m", 0.01),
    "VAcc": _Field("m", "m", 0.01),
    "SAcc": _Field("m/s", "m/s", 0.01),
    "Und": _M,
    "Dist": _Field("m", "m", 0.01),
    "Roll": _Field("rad", "deg", 0.01),
    "Pitch": _Field("rad", "deg", 0.01),
    "Yaw": _Field("rad", "degheading", 0.01),
    **{f"V{a}": _MS for a in "NED"},
    **{f"P{a}": _M for a in "NED"},
    **{f"G{a}": _Field("rad/s", "deg/s", 0.01) for a in "XYZ"},
    **{f"A{a}": _Field("m/s/s", "m/s/s", 0.01) for a in "XYZ"},
    "AZbias": _Field("m/s/s", "m/s/s", 0.01),
    **{f"IV{a}": _Field("m/s", "m/s", 0.01) for a in "NED"},
    **{f"IP{a}": _Field("m", "m", 0.01) for a in "NED"},
    **{f"IM{a}": _Field("T", "Gauss", 1e-3) for a in "XYZ"},
    "IYAW": _Field("rad", "deg", 0.01),
    "IVT": _Field("m/s", "m/s", 0.01),
    **{r: _Field("1", "", 0.01) for r in ("SV", "SP", "SH", "SM", "SMX", "SMY", "SMZ", "SVT")},
    **{f"Q{i}": _Field("1", "") for i in range(1, 5)},
}

# Names several messages use with different layouts: passed explicitly where used.
_GPS_ALT = _Field("m", "m", 0.01)  # GPS and ORGN Alt: cm (BARO Alt is a float in m)
_BARO_TEMP = _Field("degC", "degC", 0.01)  # BARO Temp: cdegC (IMU T/Temp is a float)

# DFReader's struct codes → numpy dtypes (DataFlash is little-endian and packed).
_NUMPY: dict[str, Any] = {
    "b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "f": "<f4",
    "d": "<f8", "q": "<i8", "Q": "<u8", "e": "<f2", "4s": "S4", "16s": "S16", "64s": "S64",
}  # fmt: skip


def _numpy_dtype(fmt: Any) -> np.dtype[Any] | None:
    """The packed numpy dtype of a DFReader format (None: a format numpy cannot view)."""
    fields: list[tuple[str, Any]] = []
    for i, char in enumerate(fmt.format):
        code = DFReader.FORMAT_TO_STRUCT.get(char, (None,))[0]
        if code is None or (char != "a" and code not in _NUMPY):
            return None
        name = fmt.columns[i] if i < len(fmt.columns) else f"_{i}"
        fields.append((name, ("<i2", (32,)) if char == "a" else _NUMPY[code]))
    try:
        dtype = np.dtype(fields)
    except (ValueError, TypeError):  # duplicate or empty column names in a corrupt FMT
        return None
    return dtype if dtype.itemsize == fmt.len - 3 else None


# ----------------------------------------------------------------------- index


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence pymavlink while it indexes: its C indexer prints a line per skipped byte on
    file descriptor 2 (a megabyte of garbage would print a million lines) and DFReader
    prints parse failures with ``print``. What was skipped is measured from the index
    instead (:meth:`_DataFlash.stats`)."""
    sink = io.StringIO()
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):  # no usable stderr: nothing to protect
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            yield
        return
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class _Indexer(DFReader.DFReader_binary):  # type: ignore[misc]
    """DFReader_binary without its clock search (this reader uses TimeUS directly, and the
    search parses the whole log in Python when the log holds no GPS time)."""

    def init_clock(self) -> None:
        self.clock = None


@dataclass
class _Index:
    """What DFReader found: layouts by type, message offsets by type, unit tables."""

    formats: dict[int, Any]
    offsets: dict[int, I64]
    unit_lookup: dict[str, str]
    mult_lookup: dict[str, float]
    length: int  # bytes of the file the index covers


def _index_file(path: Path, length: int, progress: Callable[[int], None] | None) -> _Index:
    with _quiet():
        reader = _Indexer(str(path), progress_callback=progress)
    try:
        offsets = {
            t: np.asarray(reader.offsets[t], dtype=np.int64) for t in reader.formats if 0 <= t < 256
        }
        return _Index(
            dict(reader.formats),
            offsets,
            dict(reader.unit_lookup),
            dict(reader.mult_lookup),
            length,
        )
    finally:
        reader.close()


def _index_prefix(data: bytes, length: int) -> _Index:
    with tempfile.TemporaryDirectory(prefix="nav_tune_df_") as tmp:
        part = Path(tmp) / "prefix.bin"
        part.write_bytes(data[:length])
        return _index_file(part, length, None)


def _redefinition(index: _Index, data: npt.NDArray[np.uint8]) -> int | None:
    """Offset of the first FMT that redefines an earlier layout (a corrupt FMT: ArduPilot
    never redefines a type within a log), or None."""
    fmt = index.formats[FMT_TYPE]
    seen: dict[int, bytes] = {}
    for off in index.offsets.get(FMT_TYPE, np.zeros(0, np.int64)).tolist():
        body = bytes(data[off + 3 : off + fmt.len])
        if len(body) < fmt.len - 3:
            break
        kind, rest = body[0], body[1:]
        if seen.setdefault(kind, rest) != rest:
            return int(off)
    return None


def _index(path: Path, data: npt.NDArray[np.uint8], progress: Callable[[int], None]) -> _Index:
    """Index ``path`` with DFReader; a layout DFReader cannot parse or a redefined layout
    ends the readable part of the log (every message before it is kept)."""
    try:
        index = _index_file(path, len(data), progress)
    except Exception as exc:  # DFReader raises bare Exceptions for a corrupt FMT
        log.warning("%s: DataFlash layout unreadable (%s); reading up to it", path, exc)
        index = _readable_prefix(path, data)
    cut = _redefinition(index, data)
    if cut is not None:
        log.warning("%s: FMT at byte %d redefines a message layout; reading up to it", path, cut)
        index = _index_prefix(data.tobytes(), cut)
    return index


def _readable_prefix(path: Path, data: npt.NDArray[np.uint8]) -> _Index:
    """The longest prefix ending at an FMT header that DFReader indexes (bisection over
    the FMT headers: a prefix fails exactly when it holds the unparsable layout)."""
    raw = data.tobytes()
    cuts = [m.start() for m in re.finditer(re.escape(HEAD + bytes([FMT_TYPE])), raw)]
    cuts = [c for c in cuts if c > 0]
    best: _Index | None = None
    lo, hi = 0, len(cuts) - 1
    while lo <= hi:
        mid = (lo + hi) // 2
        try:
            best, lo = _index_prefix(raw, cuts[mid]), mid + 1
        except Exception:
            hi = mid - 1
    if best is None:
        raise FormatError(f"{path}: no readable DataFlash layout (FMT) in the file")
    return best


# ----------------------------------------------------------------------- tables

# The numeric fields this reader needs of each message (by name without its instance
# digits); a layout without them is corrupt (or another message of the same name).
_EKF_STATE = ("Roll", "Pitch", "Yaw", "VN", "VE", "VD", "PN", "PE", "PD")
_REQUIRED: dict[str, tuple[str, ...]] = {
    "IMU": ("AccX", "AccY", "AccZ", "GyrX", "GyrY", "GyrZ"),
    "MAG": ("MagX", "MagY", "MagZ"),
    "BARO": ("Press",),
    "BAR": ("Press",),
    "GPS": ("Status", "Lat", "Lng", "Alt", "Spd", "GCrs"),
    "ORGN": ("Lat", "Lng", "Alt"),
    "ISBH": ("N", "type", "instance", "mul", "smp_cnt", "SampleUS", "smp_rate"),
    "ISBD": ("N", "seqno", "x", "y", "z"),
    "ACC": ("SampleUS", "AccX", "AccY", "AccZ"),
    "GYR": ("SampleUS", "GyrX", "GyrY", "GyrZ"),
    "PARM": ("Name", "Value"),
    "FMTU": ("FmtType", "UnitIds", "MultIds"),
    "XKQ": ("Q1", "Q2", "Q3", "Q4"),
    "NKQ": ("Q1", "Q2", "Q3", "Q4"),
}


def _required(name: str) -> tuple[str, ...]:
    base = name.rstrip("0123456789")
    number = name[len(base) :]
    if base in ("XKF", "NKF", "EKF") and number:
        return _EKF_STATE if (int(number) - 1) % 5 == 0 else ()
    return _REQUIRED.get(base, ())


def _gather(
    data: npt.NDArray[np.uint8], offsets: I64, start: int, stop: int
) -> npt.NDArray[np.uint8]:
    """Bytes ``start:stop`` of each message at ``offsets``, as one (n, stop - start) array,
    gathered in blocks so the index array stays small."""
    span = np.arange(start, stop)
    blocks = [
        data[offsets[i : i + _GATHER_ROWS, None] + span]
        for i in range(0, len(offsets), _GATHER_ROWS)
    ]
    return np.concatenate(blocks) if blocks else np.zeros((0, stop - start), np.uint8)


class _Table:
    """The messages of one type as numpy columns (DFReader's value semantics)."""

    def __init__(self, dfl: _DataFlash, name: str, fmt: Any, raw: AnyArray, offsets: I64) -> None:
        self.dfl = dfl
        self.name = name
        self.fmt = fmt
        self.raw = raw
        self.offsets = offsets

    def __len__(self) -> int:
        return len(self.raw)

    @property
    def columns(self) -> tuple[str, ...]:
        return tuple(self.raw.dtype.names or ())

    def has(self, column: str) -> bool:
        """Whether the layout has ``column`` as a number (or, for text, as a string)."""
        return column in self.columns and self.raw.dtype[column].base.kind in "iufS"

    def rows(self, mask: npt.NDArray[np.bool_] | I64) -> _Table:
        return _Table(self.dfl, self.name, self.fmt, self.raw[mask], self.offsets[mask])

    def col(self, column: str) -> AnyArray:
        """A numeric column as DFReader gives it: the format character's multiplier
        applied (dividing by its inverse, as DFReader does); NaN when the layout lacks it."""
        if column not in self.columns or self.raw.dtype[column].kind not in "iuf":
            return np.full(len(self), np.nan)  # a corrupt layout: missing or not a number
        values = self.raw[column]
        char = self.fmt.format[self.columns.index(column)]
        mult = DFReader.FORMAT_TO_STRUCT[char][1]
        if mult is not None:
            scaled: AnyArray = values.astype(np.float64) / (1 / mult)
            return scaled
        return np.asarray(values)

    def text(self, column: str) -> list[str]:
        if column not in self.columns or self.raw.dtype[column].kind != "S":
            return [""] * len(self)
        values = self.raw[column]
        return [v.split(b"\0", 1)[0].decode("utf-8", "replace") for v in values.tolist()]

    def t_ns(self) -> I64:
        """Autopilot boot time of each message, ns: TimeUS (µs), or on 2014-era logs
        TimeMS (ms) — except their GPS message, whose TimeMS/Week are GPS time and whose
        boot time is ``T`` (ms)."""
        for column, ns, ok in (
            ("TimeUS", 1000, True),
            ("T", 1_000_000, self.has("Week")),
            ("TimeMS", 1_000_000, True),
        ):
            if ok and self._integer(column):
                return self.raw[column].astype(np.int64) * ns
        return np.full(len(self), -1, np.int64)

    def _integer(self, column: str) -> bool:
        return column in self.columns and self.raw.dtype[column].kind in "iu"

    @property
    def timed(self) -> bool:
        return self._integer("TimeUS") or self._integer("TimeMS")

    def si(self, column: str, spec: _Field | None = None) -> F64:
        """``column`` in SI units (module docstring: FMTU first, documented layout else)."""
        return self.col(column).astype(np.float64) * self.scale(column, spec)

    def scale(self, column: str, spec: _Field | None = None, fmtu: bool = True) -> float:
        """Factor from :meth:`col` to SI: (multiplier not already applied) × unit factor,
        from the log's FMTU unless ``fmtu`` is False (then the documented layout)."""
        spec = spec or _FIELDS[column]
        if column not in self.columns:
            return 1.0
        self.dfl.converted.add((self.name, column, spec))
        i = self.columns.index(column)
        char_mult = DFReader.FORMAT_TO_STRUCT[self.fmt.format[i]][1]
        mult = 1.0 if char_mult is not None else spec.raw_mult
        unit_factor = _UNIT_SI[spec.unit][1] if spec.unit else 1.0
        ids = self.dfl.fmtu.get(self.fmt.type) if fmtu else None
        if ids is None:
            return mult * unit_factor
        unit_id, mult_id = (ids[0][i : i + 1], ids[1][i : i + 1])
        if char_mult is None and mult_id not in ("", "-", "?"):
            mult = self.dfl.index.mult_lookup.get(mult_id, mult) or mult
        label = self.dfl.index.unit_lookup.get(unit_id, "") if unit_id not in ("-", "?") else ""
        if label in _UNIT_SI and _UNIT_SI[label][0] == spec.target:
            unit_factor = _UNIT_SI[label][1]
        elif label not in _NO_UNIT and label != spec.unit:
            self.dfl.note_unit(self.name, column, label, spec)
        return mult * unit_factor


class _DataFlash:
    """A DataFlash file indexed by DFReader, read type by type into :class:`_Table`."""

    def __init__(self, path: Path, advance: Advance) -> None:
        self.path = path
        self.data = np.fromfile(path, dtype=np.uint8)
        size = len(self.data)
        if size < 3:
            raise FormatError(f"{path}: too short for a DataFlash log ({size} bytes)")
        share = size // 2  # indexing is reported as the first half of the bytes
        done = [0]

        def progress(pct: int) -> None:
            n = share * min(max(pct, 0), 100) // 100
            advance(n - done[0])
            done[0] = n

        self.index = _index(path, self.data, progress)
        advance(share - done[0])
        self.data = self.data[: self.index.length]
        if not len(self.index.offsets.get(FMT_TYPE, ())):
            raise FormatError(f"{path}: no DataFlash layout (FMT) message in the file")
        self.by_name = {f.name: t for t, f in self.index.formats.items() if t in self.index.offsets}
        self._complete()
        self.implausible = 0  # rows dropped for non-finite fields
        self.implausible_time = 0
        self._bad = self._time_outliers()
        self._cache: dict[str, _Table | None] = {}
        self._unit_notes: set[tuple[str, str]] = set()
        self.converted: set[tuple[str, str, _Field]] = set()  # what :meth:`_Table.si` converted
        self.fmtu = self._fmtu()

    def _complete(self) -> None:
        """Keep only messages wholly inside the data (the last one may be cut off)."""
        for t, offs in self.index.offsets.items():
            self.index.offsets[t] = offs[offs + self.index.formats[t].len <= len(self.data)]

    def _time_outliers(self) -> I64:
        """Sorted offsets of messages whose TimeUS is implausible (see module docstring)."""
        offs, times = [], []
        for t, fmt in self.index.formats.items():
            o = self.index.offsets.get(t)
            if (
                o is None
                or not len(o)
                or not fmt.format.startswith("Q")
                or fmt.columns[:1] != ["TimeUS"]
            ):
                continue
            stamp = _gather(self.data, o, 3, 11).view("<u8").reshape(-1)
            offs.append(o)
            times.append(stamp.astype(np.float64))
        if not offs:
            return np.zeros(0, np.int64)
        o_all, t_all = np.concatenate(offs), np.concatenate(times)
        order = np.argsort(o_all, kind="stable")
        o_all, t_all = o_all[order], t_all[order]
        # A message must agree (within the gate) with at least 2 of its 4 nearest
        # neighbours in the file: a corrupt time disagrees with all of them, a good
        # message next to one or two corrupt ones still agrees with the others.
        agree = np.zeros(len(t_all), np.int64)
        neighbours = 0
        for shift in (1, 2):
            if len(t_all) <= shift:
                break
            close = np.abs(t_all[shift:] - t_all[:-shift]) <= TIME_GATE_US
            agree[shift:] += close
            agree[:-shift] += close
            neighbours += 2
        bad = o_all[agree < min(2, neighbours // 2)]
        self.implausible_time = len(bad)
        return bad

    def _fmtu(self) -> dict[int, tuple[str, str]]:
        table = self.table("FMTU")
        if table is None or not table.has("FmtType"):
            return {}
        types = table.col("FmtType").tolist()
        return dict(
            zip(types, zip(table.text("UnitIds"), table.text("MultIds"), strict=True), strict=True)
        )

    def table(self, name: str) -> _Table | None:
        """Every intact message of type ``name`` (None when the log has none)."""
        if name not in self._cache:
            self._cache[name] = self._read(name)
        return self._cache[name]

    def _read(self, name: str) -> _Table | None:
        t = self.by_name.get(name)
        if t is None:
            return None
        fmt, offs = self.index.formats[t], self.index.offsets[t]
        if len(self._bad):
            offs = offs[~np.isin(offs, self._bad)]
        if not len(offs):
            return None
        dtype = _numpy_dtype(fmt)
        if dtype is None:
            log.warning("%s: cannot decode message %s (layout %r)", self.path, name, fmt.format)
            return None
        raw = _gather(self.data, offs, 3, fmt.len).view(dtype).reshape(-1)
        table = _Table(self, name, fmt, raw, offs)
        missing = [c for c in _required(name) if not table.has(c)]
        if missing:
            log.warning(
                "%s: message %s lacks %s (a corrupt layout?): ignored", self.path, name, missing
            )
            return None
        return table

    def note_unit(self, message: str, column: str, label: str, spec: _Field) -> None:
        if (message, column) not in self._unit_notes:
            self._unit_notes.add((message, column))
            log.debug(
                "%s.%s: FMTU unit %r is not %s; using %s",
                message,
                column,
                label,
                spec.target,
                spec.unit,
            )

    def stats(self) -> PortStats:
        """Messages read per type, bytes outside any message, truncation."""
        stats = PortStats(protocol=FORMAT_NAME, bytes=int(self.path.stat().st_size))
        spans = []
        for t, offs in self.index.offsets.items():
            name, n = self.index.formats[t].name, len(offs)
            if len(self._bad):
                n -= int(np.isin(offs, self._bad).sum())
            if n:
                stats.count(name, n)
            spans.append(np.stack([offs, offs + self.index.formats[t].len], axis=1))
        stats.frames = sum(stats.messages.values())
        stats.implausible = self.implausible_time + self.implausible
        covered = np.concatenate(spans) if spans else np.zeros((0, 2), np.int64)
        covered = covered[np.argsort(covered[:, 0], kind="stable")]
        end = int(covered[-1, 1]) if len(covered) else 0
        gaps = covered[1:, 0] - covered[:-1, 1] if len(covered) > 1 else np.zeros(0, np.int64)
        head = int(covered[0, 0]) if len(covered) else 0
        tail = stats.bytes - end
        stats.skipped_bytes = head + int(gaps[gaps > 0].sum()) + tail
        stats.truncated = int(tail > 0 and bytes(self.data[end : end + 2]) == HEAD)
        return stats


# ----------------------------------------------------------------------- helpers


def _instances(dfl: _DataFlash, names: Sequence[str], field: str) -> list[tuple[int, _Table]]:
    """(instance, messages) of a sensor logged as one message type with an instance field
    (firmware 3.7+) or as one type per instance (``IMU``, ``IMU2``, ``IMU3``)."""
    first = dfl.table(names[0])
    if first is not None and first.has(field):
        values = first.col(field).astype(np.int64)
        return [(int(v), first.rows(values == v)) for v in np.unique(values)]
    out = []
    for k, name in enumerate(names):
        table = dfl.table(name)
        if table is not None and len(table) and table.timed:
            out.append((k, table))
    return out


def _stream(
    dfl: _DataFlash,
    name: str,
    columns: dict[str, AnyArray],
    meta: dict[str, str],
    required: Sequence[str],
) -> Stream | None:
    """A stream of the rows whose ``required`` columns are finite (the rest count as
    implausible); None when no row is left."""
    keep = np.ones(len(columns["t_ns"]), dtype=bool)
    for c in required:
        keep &= np.isfinite(columns[c])
    keep &= columns["t_ns"] >= 0
    dfl.implausible += int((~keep).sum())
    if not keep.any():
        return None
    return _sorted(name, {k: v[keep] for k, v in columns.items()}, meta)


def _sorted(name: str, columns: dict[str, AnyArray], meta: dict[str, str]) -> Stream:
    """A stream of ``columns``, sorted by t_ns (without copying when they already are)."""
    t = columns["t_ns"]
    if len(t) < 2 or bool(np.all(t[1:] >= t[:-1])):
        return Stream(name, columns, meta)
    return sorted_stream(name, columns, meta)


def _match(a_ns: I64, b_ns: I64, tolerance_ns: int = 0) -> I64:
    """For each time of ``a``, the index of the nearest time of ``b`` within
    ``tolerance_ns`` (-1: none)."""
    if not len(b_ns):
        return np.full(len(a_ns), -1, np.int64)
    order = np.argsort(b_ns, kind="stable")
    b = b_ns[order]
    right = np.clip(np.searchsorted(b, a_ns), 0, len(b) - 1)
    left = np.clip(right - 1, 0, len(b) - 1)
    nearer = np.where(np.abs(b[left] - a_ns) <= np.abs(b[right] - a_ns), left, right)
    ok = np.abs(b[nearer] - a_ns) <= tolerance_ns
    return np.where(ok, order[nearer], -1)


def _take(values: F64, index: I64) -> F64:
    """``values[index]``, NaN where index is -1."""
    out = np.full(len(index), np.nan)
    ok = index >= 0
    out[ok] = values[index[ok]]
    return out


def _base(meta: Mapping[str, str], source: str, instance: int) -> dict[str, str]:
    return {"source": source, "instance": str(instance), "time_reference": TIME_REFERENCE, **meta}


def _name(kind: str, n: int) -> str:
    return kind if n == 0 else f"{kind}.{n}"


# ----------------------------------------------------------------------- sensors


def _imu_streams(dfl: _DataFlash) -> list[Stream]:
    out = []
    for inst, t in _instances(dfl, ("IMU", "IMU2", "IMU3"), "I"):
        cols: dict[str, AnyArray] = {"t_ns": t.t_ns()}
        cols.update({f"accel_{a.lower()}_mps2": t.si(f"Acc{a}") for a in "XYZ"})
        cols.update({f"gyro_{a.lower()}_radps": t.si(f"Gyr{a}") for a in "XYZ"})
        meta = {"samples": "filtered (INS_*_FILTER, notches) and decimated to the logging rate"}
        for col, key in (("GHz", "gyro_sensor_rate_hz"), ("AHz", "accel_sensor_rate_hz")):
            if t.has(col) and len(t):
                meta[key] = f"{float(np.median(t.col(col))):g}"
        s = _stream(dfl, _name("imu", inst), cols, _base(meta, t.name, inst), list(cols)[1:])
        if s is not None:
            out.append(s)
    return out


# INS_LOG_BAT_OPT (ArduPilot's BatchSampler options) → what its batch samples are.
_BATCH_SAMPLES: Final = {
    0: "raw sensor samples at the backend rate, before the INS filters (INS_LOG_BAT_OPT 0)",
    1: "raw sensor samples at the full sensor rate, before the INS filters (INS_LOG_BAT_OPT 1)",
    2: "post-filter samples (INS_*_FILTER low-pass and notches applied) at the backend rate "
    "(INS_LOG_BAT_OPT 2)",
}
_PRE_POST_FILTER: Final = 4  # INS_LOG_BAT_OPT bit 2: pre- and post-filter batches of one sensor
_GAPS_LISTED: Final = 5  # gaps between continuous stretches named one by one in meta "gaps"


def _batch_samples(params: Mapping[str, float]) -> str:
    """What ArduPilot's batch samples are, by INS_LOG_BAT_OPT (post-filter wins over
    sensor rate, as BatchSampler::update_doing_sensor_rate_logging decides)."""
    if "INS_LOG_BAT_OPT" not in params:
        return "not stated (the log has no INS_LOG_BAT_OPT)"
    opt = int(params["INS_LOG_BAT_OPT"])
    if opt & _PRE_POST_FILTER:
        return f"pre- and post-filter batches of each sensor (INS_LOG_BAT_OPT {opt})"
    return _BATCH_SAMPLES[2 if opt & 2 else opt & 1]


def _batch_layout(head: _Table, stretches: Stretches) -> dict[str, str]:
    """How one IMU's batches lie in time (meta of its batch stream): how many, the median
    batch length (s) and the median gap (s) from the last sample of a batch to the first
    of the next batch of the same sensor (one sample period when they abut), from
    SampleUS, smp_cnt and smp_rate; and the stretches where accelerometer and gyro are
    both continuous (count, total s)."""
    start_s = head.col("SampleUS").astype(np.float64) * 1e-6
    length_s = (head.col("smp_cnt").astype(np.float64) - 1) / head.col("smp_rate").astype(
        np.float64
    )
    gaps = []
    for sensor in (0, 1):
        sel = head.col("type") == sensor
        order = np.argsort(start_s[sel], kind="stable")
        first, last = start_s[sel][order], (start_s + length_s)[sel][order]
        gaps.append(first[1:] - last[:-1])
    gap = np.concatenate(gaps)
    return {
        "batches": str(len(head)),
        "batch_length_s": f"{float(np.median(length_s)):.4g}" if len(head) else "",
        "batch_gap_s": f"{float(np.median(gap)):.4g}" if len(gap) else "",
        "continuous_stretches": str(len(stretches.spans_ns)),
        "continuous_s": f"{stretches.covered_s:.3f}",
    }


def _stretch_columns(stretches: Stretches) -> dict[str, AnyArray]:
    """IMU stream columns of ``stretches``: gyro sample times (ns), accel m/s², gyro rad/s."""
    cols: dict[str, AnyArray] = {"t_ns": stretches.t_ns}
    for k, a in enumerate("xyz"):
        cols[f"accel_{a}_mps2"] = stretches.accel[:, k]
        cols[f"gyro_{a}_radps"] = stretches.gyro[:, k]
    return cols


def _stretch_meta(stretches: Stretches) -> dict[str, str]:
    """How many continuous stretches, the time they cover (s) and the gaps between them
    (boot-clock seconds), as the meta of a stream of ``stretches``."""
    gaps = [f"{a * 1e-9:.3f}–{b * 1e-9:.3f} s" for a, b in stretches.gaps_ns.tolist()]
    if len(gaps) > _GAPS_LISTED:  # the words go into the summary: the first few and a count
        gaps = [*gaps[:_GAPS_LISTED], f"… {len(gaps)} gaps in all"]
    return {
        "continuous_stretches": str(len(stretches.spans_ns)),
        "continuous_s": f"{stretches.covered_s:.3f}",
        "gaps": "; ".join(gaps),
    }


def _continuous_stream(name: str, batch: Stream, stretches: Stretches, samples: str) -> Stream:
    """The continuous stretches of one IMU's batches as an IMU stream: gyro sample times,
    the accelerometer linearly interpolated onto them (parsers/imu_batches.py)."""
    meta = {
        "segment": "continuous batches",
        "imu_instance": batch.meta["imu_instance"],
        "samples": samples,
        "time_reference": "gyro sample times of the batches; accelerometer linearly interpolated",
        "source": f"ISBH/ISBD continuous stretches ({batch.name})",
        **_stretch_meta(stretches),
    }
    return Stream(name, _stretch_columns(stretches), meta)


def _batch_streams(dfl: _DataFlash, first: int, params: Mapping[str, float]) -> list[Stream]:
    """High-rate IMU batches (ISBH/ISBD), one stream per sampled IMU instance, then one
    stream per instance of the stretches where its batches are continuous (if any)."""
    head, body = dfl.table("ISBH"), dfl.table("ISBD")
    if head is None or body is None:
        return []
    # Each ISBD belongs to the latest ISBH before it in the file with the same N.
    idx = np.searchsorted(head.offsets, body.offsets) - 1
    ok = (idx >= 0) & (head.col("N")[np.clip(idx, 0, None)] == body.col("N"))
    dfl.implausible += int((~ok).sum())
    idx, body = idx[ok], body.rows(ok)

    def per_sample(column: str) -> AnyArray:  # a header field for each sample
        return np.repeat(head.col(column)[idx], 32)

    k = (body.col("seqno").astype(np.int64)[:, None] * 32 + np.arange(32)).reshape(-1)
    rate, mul = per_sample("smp_rate").astype(np.float64), per_sample("mul").astype(np.float64)
    use = (k < per_sample("smp_cnt")) & (mul > 0) & (rate > 0)
    imu, sensor, rate = per_sample("instance")[use], per_sample("type")[use], rate[use]
    t_us = per_sample("SampleUS")[use].astype(np.float64) + k[use] * 1e6 / rate
    xyz = np.stack([body.raw[a].reshape(-1)[use] / mul[use] for a in "xyz"], axis=1)
    samples = _batch_samples(params)
    out: list[Stream] = []
    continuous: list[tuple[Stream, Stretches]] = []
    for inst in np.unique(head.col("instance")[idx]).tolist():
        sel = imu == inst
        if not sel.any():
            continue
        accel, gyro = sensor[sel] == 0, sensor[sel] == 1
        cols: dict[str, AnyArray] = {"t_ns": np.round(t_us[sel] * 1000).astype(np.int64)}
        for a, v in zip("xyz", xyz.T, strict=True):
            cols[f"accel_{a}_mps2"] = np.where(accel, v[sel], np.nan)
            cols[f"gyro_{a}_radps"] = np.where(gyro, v[sel], np.nan)
        stretches = _stretches(cols["t_ns"], sensor[sel], xyz[sel], rate[sel], params)
        meta = {
            "segment": "batch",
            "imu_instance": str(inst),
            "sample_rate_hz": f"{float(np.median(rate[sel])):.6g}",
            "samples": samples,
            "time_reference": "autopilot boot time of each sample (ISBH SampleUS + k/smp_rate)",
            "columns": "accel NaN on gyro-batch samples, gyro NaN on accel-batch samples",
            "source": "ISBH/ISBD",
            **_batch_layout(head.rows(head.col("instance") == inst), stretches),
        }
        out.append(_sorted(_name("imu", first + len(out)), cols, meta))
        if len(stretches.t_ns):
            continuous.append((out[-1], stretches))
    for batch, stretches in continuous:
        out.append(_continuous_stream(_name("imu", first + len(out)), batch, stretches, samples))
    return out


def _stretches(
    t_ns: I64, sensor: AnyArray, xyz: AnyArray, rate: AnyArray, params: Mapping[str, float]
) -> Stretches:
    """Where one IMU's accel (type 0) and gyro (type 1) batches are both continuous. None
    with pre- and post-filter batches: two batches of one sensor then cover the same
    time with different samples, and nothing in ISBH says which is which."""
    known = (sensor == 0) | (sensor == 1)
    if int(params.get("INS_LOG_BAT_OPT", 0)) & _PRE_POST_FILTER:
        known[:] = False
    return continuous_stretches(t_ns[known], sensor[known] == 1, xyz[known], rate[known])


# A raw sample is logged as the backend reads it: TimeUS (logging time) minus SampleUS (the
# sample's own time) beyond this, or negative, is a corrupt message, not a slow logger.
_RAW_MAX_DELAY_US: Final = 1_000_000
RAW_VIBRATION_NOTE: Final = (
    "raw samples carry the vibration the onboard filter's IMU did not (it sees them through "
    "the INS low-pass and notch filters): the replay's process noise may need tuning "
    "(nav-tune tune fits it)"
)


def _raw_instances(dfl: _DataFlash, prefix: str) -> list[tuple[int, _Table]]:
    """(instance, messages) of IMU_RAW's ``ACC``/``GYR`` (field ``I``), or of the older
    numbered ``ACC1``/``ACC2``/``ACC3`` (instance 0, 1, 2)."""
    table = dfl.table(prefix)
    if table is not None and table.has("I"):
        return _instances(dfl, (prefix,), "I")
    return _instances(dfl, tuple(f"{prefix}{k}" for k in (1, 2, 3)), "I")


@dataclass(frozen=True)
class _RawSensor:
    """One sensor's raw samples: their own times (ns, boot clock), values (n×3, SI, body
    FRD), the sensor's rate (Hz, from the median sample spacing), the message name, the
    median logging delay TimeUS − SampleUS (s)."""

    t_ns: I64
    xyz: F64
    rate_hz: float
    message: str
    delay_s: float


def _raw_sensor(dfl: _DataFlash, t: _Table, column: str) -> _RawSensor | None:
    """The plausible raw samples of one ACC/GYR table (``column`` "Acc" or "Gyr"); None
    when fewer than two are left or the layout has no SampleUS."""
    if not t._integer("SampleUS"):
        return None
    sample_us, time_us = t.raw["SampleUS"].astype(np.int64), t.t_ns() // 1000
    xyz = np.stack([t.si(f"{column}{a}") for a in "XYZ"], axis=1)
    delay_us = time_us - sample_us
    keep = (delay_us >= 0) & (delay_us <= _RAW_MAX_DELAY_US) & np.isfinite(xyz).all(axis=1)
    dfl.implausible += int((~keep).sum())
    if np.count_nonzero(keep) < 2:
        return None
    t_ns = sample_us[keep] * 1000
    spacing = np.diff(np.sort(t_ns)).astype(np.float64)
    if not (spacing > 0).any():
        return None
    period_ns = float(np.median(spacing[spacing > 0]))
    return _RawSensor(
        t_ns=t_ns,
        xyz=xyz[keep],
        rate_hz=1e9 / period_ns,
        message=t.name,
        delay_s=float(np.median(delay_us[keep])) * 1e-6,
    )


def _raw_streams(dfl: _DataFlash, first: int) -> list[Stream]:
    """IMU_RAW (LOG_BITMASK bit 19): every accelerometer and gyro sample as ACC/GYR, one
    IMU stream per instance with both, named after the IMU and batch streams (``first``:
    the number of the first): the stretches where both are continuous, on the gyro's
    SampleUS times with the accelerometer interpolated (parsers/imu_batches.py); gaps are
    listed in meta ``gaps``, never bridged. An instance with no such stretch gets a warning."""
    accels = dict(_raw_instances(dfl, "ACC"))
    out: list[Stream] = []
    for inst, gyr in _raw_instances(dfl, "GYR"):
        if inst not in accels:
            continue
        accel, gyro = _raw_sensor(dfl, accels[inst], "Acc"), _raw_sensor(dfl, gyr, "Gyr")
        if accel is None or gyro is None:
            continue
        stretches = continuous_stretches(
            np.concatenate([accel.t_ns, gyro.t_ns]),
            np.repeat([False, True], [len(accel.t_ns), len(gyro.t_ns)]),
            np.concatenate([accel.xyz, gyro.xyz]),
            np.repeat([accel.rate_hz, gyro.rate_hz], [len(accel.t_ns), len(gyro.t_ns)]),
        )
        if not len(stretches.t_ns):
            log.warning(
                "%s/%s (IMU instance %d): no stretch with accelerometer and gyro both "
                "continuous; not an IMU stream",
                accel.message, gyro.message, inst,
            )  # fmt: skip
            continue
        meta = _raw_meta(inst, accel, gyro, stretches)
        out.append(Stream(_name("imu", first + len(out)), _stretch_columns(stretches), meta))
    return out


def _raw_meta(
    inst: int, accel: _RawSensor, gyro: _RawSensor, stretches: Stretches
) -> dict[str, str]:
    """What a raw IMU stream holds (module docstring)."""
    return {
        "segment": "raw samples",
        "imu_instance": str(inst),
        "samples": f"raw sensor samples at {gyro.rate_hz:.6g} Hz, before the INS low-pass "
        "and notch filters (LOG_BITMASK bit 19, IMU_RAW)",
        "note": RAW_VIBRATION_NOTE,
        "source": f"{accel.message}/{gyro.message}",
        "sample_rate_hz": f"{gyro.rate_hz:.6g}",
        "accel_rate_hz": f"{accel.rate_hz:.6g}",
        "time_reference": "gyro SampleUS (each sample's own time, autopilot boot clock); "
        "accelerometer linearly interpolated",
        "log_delay_s": f"{max(accel.delay_s, gyro.delay_s):.6f}",
        **_stretch_meta(stretches),
    }


def _mag_streams(dfl: _DataFlash) -> list[Stream]:
    out = []
    for inst, t in _instances(dfl, ("MAG", "MAG2", "MAG3"), "I"):
        cols: dict[str, AnyArray] = {"t_ns": t.t_ns()}
        cols.update({f"mag_{a.lower()}_t": t.si(f"Mag{a}") for a in "XYZ"})
        meta = {"frame": "body, with the autopilot's offsets, scaling and motor compensation"}
        s = _stream(dfl, _name("mag", inst), cols, _base(meta, t.name, inst), list(cols)[1:])
        if s is not None:
            out.append(s)
    return out


def _baro_streams(dfl: _DataFlash) -> list[Stream]:
    out = []
    for inst, t in _instances(dfl, ("BARO", "BAR2", "BAR3"), "I"):
        cols: dict[str, AnyArray] = {"t_ns": t.t_ns(), "pressure_pa": t.si("Press")}
        cols["temperature_c"] = (
            t.si("Temp", _BARO_TEMP) if t.has("Temp") else np.full(len(t), np.nan)
        )
        meta: dict[str, str] = {}
        if t.has("SMS"):
            cols["sensor_time_ns"] = t.col("SMS").astype(np.int64) * 1_000_000
            meta["sensor_time"] = "SMS: autopilot boot time of the sample"
        s = _stream(dfl, _name("baro", inst), cols, _base(meta, t.name, inst), ["pressure_pa"])
        if s is not None:
            out.append(s)
    return out


def _power_streams(dfl: _DataFlash) -> list[Stream]:
    """Battery current per instance (``BAT`` with ``Instance``; ``BAT``/``BAT2``; before
    3.5 ``CURR``), and on instance 0 also the throttle (``CTUN.ThO``) in rows of its own."""
    batteries = _instances(dfl, ("BAT", "BAT2", "BAT3"), "Instance")
    if not batteries and dfl.table("CURR") is not None:
        batteries = _instances(dfl, ("CURR",), "Instance")
    current = {inst: t for inst, t in batteries if t.has("Curr")}
    ctun = dfl.table("CTUN")
    throttle = ctun if ctun is not None and ctun.has("ThO") else None
    out = []
    for inst in sorted(set(current) | ({0} if throttle is not None else set())):
        parts = []
        if inst in current:
            t = current[inst]
            parts.append((t.t_ns(), t.si("Curr"), np.full(len(t), np.nan)))
        if inst == 0 and throttle is not None:
            parts.append((throttle.t_ns(), np.full(len(throttle), np.nan), throttle.col("ThO")))
        cols: dict[str, AnyArray] = {
            "t_ns": np.concatenate([p[0] for p in parts]),
            "current_a": np.concatenate([p[1] for p in parts]),
            "throttle": np.concatenate([p[2] for p in parts]),
        }
        sources = [current[inst].name + ".Curr"] if inst in current else []
        sources += ["CTUN.ThO"] if inst == 0 and throttle is not None else []
        meta = _base({"columns": "current NaN on throttle rows and throttle NaN on current rows"},
                     ", ".join(sources), inst)  # fmt: skip
        finite = np.isfinite(cols["current_a"]) | np.isfinite(cols["throttle"])
        dfl.implausible += int((~finite).sum())
        keep = finite & (cols["t_ns"] >= 0)
        if keep.any():
            out.append(_sorted(_name("power", inst), {k: v[keep] for k, v in cols.items()}, meta))
    return out


# ----------------------------------------------------------------------- GPS


@dataclass
class _Fix:
    """One GPS instance's fixes (rows with at least a 2-D fix), geodetic, before NED."""

    instance: int
    table: _Table
    t_ns: I64
    columns: dict[str, AnyArray]  # geodetic and σ columns of gps_position, velocity columns
    height_reference: str
    undulation_m: float  # median MSL − ellipsoid height (NaN: not reported)


def _gps_time(t: _Table) -> I64 | None:
    """GPS time since the GPS epoch, ns (None when some fix lacks it)."""
    for week, ms in (("GWk", "GMS"), ("Week", "TimeMS")):
        if t.has(week) and t.has(ms):
            w, m = t.col(week).astype(np.int64), t.col(ms).astype(np.int64)
            return w * _GPS_WEEK_NS + m * 1_000_000 if len(w) and (w > 0).all() else None
    return None


def _accuracy(values: F64) -> F64:
    return np.where(values > 0, values, np.nan)


def _undulation(t: _Table, gpa: _Table | None, at: I64) -> F64:
    """Per fix, MSL − ellipsoid height (m) from the matching GPA's Und; NaN without one."""
    if gpa is None or not gpa.has("Und"):
        return np.full(len(t), np.nan)
    und = _take(gpa.si("Und"), at)
    known = np.isfinite(und) & (und != 0) & (np.abs(und) < 150)
    if not known.any():
        return np.full(len(t), np.nan)
    t_ns = t.t_ns()
    filled: F64 = np.interp(t_ns, t_ns[known], und[known])  # it varies by cm over a flight
    return filled


def _gps_fixes(dfl: _DataFlash) -> list[_Fix]:
    accuracies = dict(_instances(dfl, ("GPA", "GPA2"), "I"))
    out = []
    for inst, every in _instances(dfl, ("GPS", "GPS2"), "I"):
        t = every.rows(every.col("Status").astype(np.int64) >= FIX_2D)
        if not len(t):
            continue
        gpa = accuracies.get(inst)
        at = _match(t.t_ns(), gpa.t_ns(), 0) if gpa is not None else np.full(len(t), -1)
        und = _undulation(t, gpa, at)
        alt = t.si("Alt", _GPS_ALT)
        ellipsoidal = bool(np.isfinite(und).all())
        cols: dict[str, AnyArray] = {
            "lat_deg": t.si("Lat"),
            "lon_deg": t.si("Lng"),
            "height_m": alt - und if ellipsoidal else alt,
            "fix_type": t.col("Status").astype(np.int64),
            "satellites": t.col("NSats").astype(np.int64)
            if t.has("NSats")
            else np.full(len(t), -1),
        }
        acc = {
            c: _accuracy(_take(gpa.si(c), at))
            if gpa is not None and gpa.has(c)
            else np.full(len(t), np.nan)
            for c in ("HAcc", "VAcc", "SAcc")
        }
        cols["sigma_n_m"] = cols["sigma_e_m"] = acc["HAcc"] / math.sqrt(2.0)
        cols["sigma_d_m"] = acc["VAcc"]
        speed, course = t.si("Spd"), t.si("GCrs")
        vd = t.si("VZ") if t.has("VZ") else np.full(len(t), np.nan)
        if gpa is not None and gpa.has("VV"):
            vv = _take(gpa.col("VV").astype(np.float64), at)
            vd = np.where(vv == 0, np.nan, vd)
        cols.update(vn_mps=speed * np.cos(course), ve_mps=speed * np.sin(course), vd_mps=vd)
        cols.update(sigma_vn_mps=acc["SAcc"], sigma_ve_mps=acc["SAcc"], sigma_vd_mps=acc["SAcc"])
        reference = (
            "WGS-84 ellipsoid (GPS Alt − GPA Und)"
            if ellipsoidal
            else "MSL (the log gives no undulation)"
        )
        median_und = float(np.median(und)) if ellipsoidal else math.nan
        out.append(_Fix(inst, t, t.t_ns(), cols, reference, median_und))
    return out


def _gps_streams(dfl: _DataFlash, fixes: Sequence[_Fix], origin: Origin | None) -> list[Stream]:
    out = []
    for fix in fixes:
        c = fix.columns
        ned = _ned(c["lat_deg"], c["lon_deg"], c["height_m"], origin)
        sensor_time = _gps_time(fix.table)
        timing = {"t_ns": fix.t_ns} | (
            {"sensor_time_ns": sensor_time} if sensor_time is not None else {}
        )
        meta = _base({"height_reference": fix.height_reference}, fix.table.name, fix.instance)
        if sensor_time is not None:
            meta["sensor_time"] = "GPS time since 1980-01-06 (GWk, GMS)"
        position = {
            **timing,
            **{k: c[k] for k in ("lat_deg", "lon_deg", "height_m", "fix_type", "satellites")},
        }
        position.update(pn_m=ned[0], pe_m=ned[1], pd_m=ned[2])
        position.update({k: c[k] for k in ("sigma_n_m", "sigma_e_m", "sigma_d_m")})
        velocity = {**timing, **{k: c[k] for k in c if k.startswith(("v", "sigma_v"))}}
        velocity["latency_s"] = np.full(len(fix.t_ns), np.nan)
        for s in (
            _stream(
                dfl,
                _name("gps_position", fix.instance),
                position,
                meta,
                ["lat_deg", "lon_deg", "height_m"],
            ),
            _stream(dfl, _name("gps_velocity", fix.instance), velocity, meta, ["vn_mps", "ve_mps"]),
        ):
            if s is not None:
                out.append(s)
    return out


def _ned(lat: F64, lon: F64, h: F64, origin: Origin | None) -> tuple[F64, F64, F64]:
    if origin is None or not len(lat):
        nan = np.full(len(lat), np.nan)
        return nan, nan, nan
    n, e, d = pymap3d.geodetic2ned(lat, lon, h, origin.lat_deg, origin.lon_deg, origin.height_m)
    return np.asarray(n, float), np.asarray(e, float), np.asarray(d, float)


def _origin(dfl: _DataFlash, fixes: Sequence[_Fix]) -> tuple[Origin | None, str]:
    """The log origin: the EKF origin (ORGN type 0), else the first 3-D GPS fix."""
    und = next((f.undulation_m for f in fixes if math.isfinite(f.undulation_m)), 0.0)
    orgn = dfl.table("ORGN")
    if orgn is not None and orgn.has("Lat"):
        ekf = orgn.rows(orgn.col("Type").astype(np.int64) == 0) if orgn.has("Type") else orgn
        lat, lon, alt = ekf.si("Lat"), ekf.si("Lng"), ekf.si("Alt", _GPS_ALT)
        ok = (
            np.isfinite(lat + lon + alt)
            & (np.abs(lat) <= 90)
            & (np.abs(lon) <= 180)
            & ((lat != 0) | (lon != 0))
        )
        if ok.any():
            i = int(np.argmax(ok))
            if len(np.unique(np.stack([lat[ok], lon[ok], alt[ok]]), axis=1).T) > 1:
                log.warning("%s: the EKF origin changes during the log; using the first", dfl.path)
            datum = ELLIPSOID if any(math.isfinite(f.undulation_m) for f in fixes) else MSL
            return Origin(float(lat[i]), float(lon[i]), float(alt[i] - und), datum), "ORGN"
    first: tuple[int, Origin] | None = None
    for f in fixes:
        three_d = np.flatnonzero(f.columns["fix_type"] >= FIX_3D)
        if len(three_d):
            i = int(three_d[0])
            c = f.columns
            cand = (
                int(f.t_ns[i]),
                Origin(
                    float(c["lat_deg"][i]),
                    float(c["lon_deg"][i]),
                    float(c["height_m"][i]),
                    ELLIPSOID if math.isfinite(f.undulation_m) else MSL,
                ),
            )
            first = cand if first is None or cand[0] < first[0] else first
    return (first[1], "first 3-D GPS fix") if first is not None else (None, "none")


# ----------------------------------------------------------------------- rangefinders

# RangeFinder::Type values of radar drivers (AP_RangeFinder/AP_RangeFinder.h).
RADAR_TYPES = frozenset({11, 33, 39, 41, 42, 43, 44})
_RANGE_GOOD = 4  # RangeFinder::Status::Good


def _range_param(params: Mapping[str, float], n: int, suffix: str) -> float | None:
    """RNGFNDn_<suffix> (the first rangefinder was RNGFND_<suffix> before 4.0)."""
    names = [f"RNGFND{n}_{suffix}"] + ([f"RNGFND_{suffix}"] if n == 1 else [])
    return next((params[k] for k in names if k in params), None)


def range_kind(params: Mapping[str, float], n: int) -> str:
    """``radar`` or ``sonar`` for rangefinder ``n`` (1-based) from its RNGFNDn_TYPE."""
    kind = _range_param(params, n, "TYPE")
    return "radar" if kind is not None and int(kind) in RADAR_TYPES else "sonar"


_ROTATION_PITCH_270 = 25  # MAV_SENSOR_ORIENTATION: facing down; RNGFNDn_ORIENT's default


def _range_orientation(params: Mapping[str, float], n: int, logged: F64) -> tuple[int, str]:
    """Which way rangefinder ``n`` faces and what says so: the RFND Orient field where the
    log has it, else the RNGFNDn_ORIENT parameter, else ArduPilot's default (25, down)."""
    if np.isfinite(logged).any():
        return int(np.nanmedian(logged)), "RFND Orient"
    param = _range_param(params, n, "ORIENT")
    if param is not None:
        return int(param), f"RNGFND{n}_ORIENT"
    return _ROTATION_PITCH_270, "not logged: ArduPilot's default"


def _orientation(t: _Table, column: str) -> F64:
    return t.col(column).astype(np.float64) if t.has(column) else np.full(len(t), np.nan)


def _range_readings(t: _Table) -> list[tuple[int, _Table, F64, npt.NDArray[np.bool_], F64]]:
    """(rangefinder number 1.., rows, distance m, valid, orientation) per logged rangefinder."""
    out = []
    if t.has("Instance"):
        if not t.has("Dist"):
            return []
        inst = t.col("Instance").astype(np.int64)
        for v in np.unique(inst).tolist():
            rows = t.rows(inst == v)
            dist = rows.si("Dist")
            valid = rows.col("Stat") == _RANGE_GOOD if rows.has("Stat") else dist > 0
            orient = _orientation(rows, "Orient")
            out.append((v + 1, rows, dist, valid, orient))
        return out
    for k in (1, 2):
        if not t.has(f"Dist{k}"):
            continue
        dist = t.si(f"Dist{k}", _FIELDS["Dist"])
        if t.has(f"Stat{k}"):
            stat = t.col(f"Stat{k}").astype(np.int64)
            if not stat.any() and not dist.any():
                continue  # RangeFinder::Status::NotConnected throughout: no such sensor
            valid = stat == _RANGE_GOOD
        elif not dist.any():
            continue
        else:
            valid = dist > 0
        orient = _orientation(t, f"Orient{k}")
        out.append((k, t, dist, valid, orient))
    return out


def _range_streams(dfl: _DataFlash, params: Mapping[str, float]) -> list[Stream]:
    t = dfl.table("RFND")
    if t is None:
        return []
    out, counts = [], {"sonar": 0, "radar": 0}
    for n, rows, dist, valid, orient in _range_readings(t):
        kind = range_kind(params, n)
        cols: dict[str, AnyArray] = {"t_ns": rows.t_ns(), "range_m": dist, "valid": valid}
        meta = {"rangefinder": str(n)}
        facing, said_by = _range_orientation(params, n, orient)
        meta["orientation"] = f"{facing} (MAV_SENSOR_ORIENTATION, {said_by}; 25 = down)"
        if facing != _ROTATION_PITCH_270:
            # nav_tune's range sensors measure height above the terrain: a rangefinder that
            # faces elsewhere (obstacle avoidance, a forward lidar) is not one
            log.warning(
                "%s: rangefinder %d (%d RFND samples) faces orientation %d (%s), not down "
                "(25): not used",
                dfl.path.name,
                n,
                len(rows),
                facing,
                said_by,
            )
            continue
        kind_param = _range_param(params, n, "TYPE")
        if kind_param is not None:
            meta["rangefinder_type"] = f"{int(kind_param)}"
        s = _stream(dfl, _name(kind, counts[kind]), cols, _base(meta, "RFND", n - 1), ["range_m"])
        if s is not None:
            out.append(s)
            counts[kind] += 1
    return out


# ----------------------------------------------------------------------- SITL truth

_SIM_ALT = _Field("m", "m")  # SIM Alt: a float in m (GPS and ORGN Alt are cm)
_SIM_VELOCITY_GAP_NS = 100_000_000  # SIM2 rows further apart than this give no velocity


def _truth_streams(
    dfl: _DataFlash, fixes: Sequence[_Fix], origin: Origin | None, gps: Stream | None
) -> list[Stream]:
    """ArduPilot SITL's simulator state as the ``truth`` stream (see the module docstring)."""
    sim = dfl.table("SIM")
    if sim is None or not sim.timed or not len(sim) or not sim.has("Lat"):
        return []
    t_ns = sim.t_ns()
    und = next((f.undulation_m for f in fixes if math.isfinite(f.undulation_m)), math.nan)
    ellipsoidal = math.isfinite(und)
    lat, lon = sim.si("Lat"), sim.si("Lng")
    height = sim.si("Alt", _SIM_ALT) - (und if ellipsoidal else 0.0)
    cols: dict[str, AnyArray] = {"t_ns": t_ns, "lat_deg": lat, "lon_deg": lon, "height_m": height}
    n, e, d = _ned(lat, lon, height, origin)
    cols.update(pn_m=n, pe_m=e, pd_m=d)
    velocity = _sim_velocity(dfl.table("SIM2"), t_ns)
    cols.update({f"v{a}_mps": velocity[:, i] for i, a in enumerate("ned")})
    q = np.full((len(t_ns), 4), np.nan)
    if all(sim.has(f"Q{i}") for i in range(1, 5)):
        q = np.stack([sim.si(f"Q{i}") for i in range(1, 5)], axis=1)
        q[np.abs(np.linalg.norm(q, axis=1) - 1.0) > 0.01] = np.nan
    missing = np.flatnonzero(~np.isfinite(q).all(axis=1))
    if len(missing):  # before 3.6 SIM had Euler angles only (no trim: the true body axes)
        euler = np.stack([sim.si("Roll"), sim.si("Pitch"), sim.si("Yaw")], axis=1)[missing]
        q[missing] = [euler_to_quaternion(*a) for a in euler.tolist()]
    cols.update({k: q[:, i] for i, k in enumerate(("qw", "qx", "qy", "qz"))})
    meta = {
        "source": "SIM+SIM2" if dfl.table("SIM2") is not None else "SIM",
        "time_reference": TIME_REFERENCE,
        "position": "the simulator's vehicle reference point (ArduPilot SITL)",
        "height_reference": "WGS-84 ellipsoid (SIM Alt − GPA Und, as the GPS heights)"
        if ellipsoidal
        else "MSL, as the GPS heights (the log gives no undulation)",
        "attitude": "SIM Q1..Q4" if not len(missing) else "SIM Roll/Pitch/Yaw where Q is absent",
        "velocity": "SIM2 VN/VE/VD interpolated onto the SIM rows"
        if dfl.table("SIM2") is not None
        else "not logged (no SIM2): NaN",
        ONBOARD_ORIGIN_IS_LOG_ORIGIN: "true" if origin is not None else "false",
    }
    offset = height_offset_from_gps_m(t_ns, height, gps)
    if offset is not None and abs(offset) > HEIGHT_DATUM_TOLERANCE_M:
        meta[HEIGHT_IS_LOG_DATUM] = "false"
        meta["height_datum"] = (
            f"the simulator's heights sit {offset:+.1f} m from the GPS's: not the same height datum"
        )
    stream = _stream(dfl, "truth", cols, meta, ["lat_deg", "lon_deg", "height_m", "qw"])
    return [] if stream is None else [stream]


def _sim_velocity(sim2: _Table | None, t_ns: I64) -> F64:
    """(n, 3) NED velocity (m/s) of SIM2 linearly interpolated at ``t_ns``: NaN outside its
    span, across gaps over :data:`_SIM_VELOCITY_GAP_NS`, or without SIM2."""
    out = np.full((len(t_ns), 3), np.nan)
    if sim2 is None or not sim2.timed or len(sim2) < 2 or not sim2.has("VN"):
        return out
    t2 = sim2.t_ns()
    order = np.argsort(t2, kind="stable")
    t2 = t2[order]
    v = np.stack([sim2.si(f"V{a}")[order] for a in "NED"], axis=1)
    right = np.clip(np.searchsorted(t2, t_ns), 1, len(t2) - 1)
    gap = t2[right] - t2[right - 1]
    ok = (t_ns >= t2[0]) & (t_ns <= t2[-1]) & (gap <= _SIM_VELOCITY_GAP_NS)
    x = (t2 - t2[0]).astype(np.float64)
    at = (t_ns - t2[0]).astype(np.float64)
    for i in range(3):
        out[ok, i] = np.interp(at[ok], x, v[:, i])
    return out


# ----------------------------------------------------------------------- onboard EKF


@dataclass(frozen=True)
class _Core:
    """The messages one EKF core logged."""

    filter: str
    core: int
    state: _Table  # XKF1: attitude, velocity, position, gyro bias
    bias: _Table | None  # XKF2: accelerometer bias
    innovations: _Table | None  # XKF3
    ratios: _Table | None  # XKF4: √test ratios
    quaternion: _Table | None  # XKQ


# (filter, message prefix, quaternion message); the 2014-era EKF logged EKF1…EKF4.
_FILTERS = (("EKF3", "XKF", "XKQ"), ("EKF2", "NKF", "NKQ"), ("EKF1", "EKF", ""))
_FILTER_OF_TYPE = {0: "DCM", 1: "EKF1", 2: "EKF2", 3: "EKF3", 10: "SITL", 11: "external AHRS"}


def _split(table: _Table | None, core: int) -> _Table | None:
    if table is None or not table.has("C"):
        return table
    return table.rows(table.col("C").astype(np.int64) == core)


def _core(
    name: str, c: int, state: _Table, parts: Sequence[_Table | None], q: _Table | None
) -> _Core:
    return _Core(name, c, state, parts[0], parts[1], parts[2], q)


def _cores(dfl: _DataFlash, name: str, prefix: str, quat: str) -> list[_Core]:
    first = dfl.table(prefix + "1")
    if first is None or not first.timed or not first.has("PN"):
        return []
    if first.has("C"):  # firmware 4.0+: one message type, core in field C
        tables = [dfl.table(f"{prefix}{k}") for k in (2, 3, 4)]
        q = dfl.table(quat) if quat else None
        return [
            _core(
                name,
                c,
                first.rows(first.col("C") == c),
                [_split(t, c) for t in tables],
                _split(q, c),
            )
            for c in np.unique(first.col("C").astype(np.int64)).tolist()
        ]
    out = []
    for c in range(3):  # before 4.0: XKF1…5 for core 0, XKF6…10 for core 1, XKQ1, XKQ2
        state = dfl.table(f"{prefix}{1 + 5 * c}")
        if state is None or not state.has("PN"):
            break
        parts = [dfl.table(f"{prefix}{k + 5 * c}") for k in (2, 3, 4)]
        q = (dfl.table(f"{quat}{c + 1}") or (dfl.table(quat) if c == 0 else None)) if quat else None
        out.append(_core(name, c, state, parts, q))
    return out


def active_filter(params: Mapping[str, float]) -> str | None:
    """The filter the vehicle flies on: AHRS_EKF_TYPE, else the enabled EKF."""
    if "AHRS_EKF_TYPE" in params:
        return _FILTER_OF_TYPE.get(
            int(params["AHRS_EKF_TYPE"]), f"type {int(params['AHRS_EKF_TYPE'])}"
        )
    for name, enable in (("EKF3", "EK3_ENABLE"), ("EKF2", "EK2_ENABLE")):
        if params.get(enable, 0) > 0:
            return name
    return None


def _all_cores(dfl: _DataFlash, params: Mapping[str, float]) -> list[_Core]:
    active = active_filter(params)
    cores = [c for spec in _FILTERS for c in _cores(dfl, *spec)]
    return sorted(
        cores, key=lambda c: (c.filter != active, [f[0] for f in _FILTERS].index(c.filter), c.core)
    )


def _quaternions(core: _Core, t_ns: I64, params: Mapping[str, float]) -> F64:
    """(n, 4) attitude quaternions of the IMU axes: the core's XKQ at the same TimeUS,
    else from the Euler angles with AHRS_TRIM_X/Y added back (the EKF logs its Euler
    angles minus the trim, its quaternion without)."""
    q = np.full((len(t_ns), 4), np.nan)
    if core.quaternion is not None and core.quaternion.has("Q1"):
        at = _match(t_ns, core.quaternion.t_ns(), 0)
        for i in range(4):
            q[:, i] = _take(core.quaternion.si(f"Q{i + 1}"), at)
        q[np.abs(np.linalg.norm(q, axis=1) - 1.0) > 0.01] = np.nan
    s = core.state
    missing = np.flatnonzero(~np.isfinite(q).all(axis=1))
    if len(missing):
        trim = [params.get("AHRS_TRIM_X", 0.0), params.get("AHRS_TRIM_Y", 0.0), 0.0]
        euler = np.stack([s.si("Roll"), s.si("Pitch"), s.si("Yaw")], axis=1)[missing] + trim
        q[missing] = [euler_to_quaternion(*e) for e in euler.tolist()]
    return q


def _accel_bias(core: _Core, t_ns: I64) -> dict[str, F64]:
    b = core.bias
    if b is None or not (b.has("AX") or b.has("AZbias")):
        return {}
    at = _match(t_ns, b.t_ns(), 0)
    nan = np.full(len(t_ns), np.nan)
    if b.has("AX"):
        return {f"accel_bias_{a.lower()}_mps2": _take(b.si(f"A{a}"), at) for a in "XYZ"}
    return {
        "accel_bias_x_mps2": nan,
        "accel_bias_y_mps2": nan,
        "accel_bias_z_mps2": _take(b.si("AZbias"), at),
    }


def _imu_of_core(params: Mapping[str, float], core: _Core) -> str | None:
    """The IMU instance an EKF core runs on: the core-th set bit of EKn_IMU_MASK."""
    mask = params.get({"EKF3": "EK3_IMU_MASK", "EKF2": "EK2_IMU_MASK"}.get(core.filter, ""))
    if mask is None:
        return None
    bits = [i for i in range(8) if int(mask) >> i & 1]
    return str(bits[core.core]) if core.core < len(bits) else None


def _estimate_streams(
    dfl: _DataFlash,
    cores: Sequence[_Core],
    params: Mapping[str, float],
    origin: Origin | None,
    origin_source: str,
) -> list[Stream]:
    out = []
    reference = (
        PositionReference(NED, origin.height_datum, origin, note="PN/PE/PD about ORGN")
        if origin is not None and origin_source == "ORGN"
        else PositionReference(
            NED_UNSTATED, None, note="PN/PE/PD about an EKF origin the log does not give (no ORGN)"
        )
    )
    for n, core in enumerate(cores):
        s = core.state
        t_ns = s.t_ns()
        q = _quaternions(core, t_ns, params)
        cols: dict[str, AnyArray] = {"t_ns": t_ns}
        cols.update({f"p{a.lower()}_m": s.si(f"P{a}") for a in "NED"})
        cols.update({f"v{a.lower()}_mps": s.si(f"V{a}") for a in "NED"})
        cols.update({k: q[:, i] for i, k in enumerate(("qw", "qx", "qy", "qz"))})
        cols.update(_accel_bias(core, t_ns))
        if all(s.has(f"G{a}") for a in "XYZ"):
            cols.update({f"gyro_bias_{a.lower()}_radps": s.si(f"G{a}") for a in "XYZ"})
        meta = {
            "source": s.name,
            "filter": core.filter,
            "core": str(core.core),
            "time_reference": TIME_REFERENCE,
            "attitude": f"{core.quaternion.name} quaternion"
            if core.quaternion is not None
            else f"{s.name} Euler angles + AHRS_TRIM_X/Y",
            "frame": "body = the IMU axes (AHRS_ORIENTATION applied, AHRS_TRIM not)",
            "ned_origin": (
                "the EKF origin (ORGN), which is the log origin"
                if origin_source == "ORGN"
                else "the EKF origin, which this log does not give (no ORGN): not the log origin"
            ),
            ONBOARD_ORIGIN_IS_LOG_ORIGIN: "true" if origin_source == "ORGN" else "false",
            **reference.to_meta(),
        }
        imu = _imu_of_core(params, core)
        if imu is not None:
            meta["imu_instance"] = imu
        required = [
            c for c in cols if c != "t_ns" and not c.startswith(("accel_bias", "gyro_bias"))
        ]
        stream = _stream(dfl, _name("onboard_estimate", n), cols, meta, required)
        if stream is not None:
            out.append(stream)
    return out


# (column, sensor, component, SI unit, test-ratio columns in order of preference)
_INNOVATIONS = (
    ("IVN", "gps_velocity", "n", "m/s", ("SV",)),
    ("IVE", "gps_velocity", "e", "m/s", ("SV",)),
    ("IVD", "gps_velocity", "d", "m/s", ("SV",)),
    ("IPN", "gps_position", "n", "m", ("SP",)),
    ("IPE", "gps_position", "e", "m", ("SP",)),
    ("IPD", "", "d", "m", ("SH",)),  # sensor: the height source
    ("IMX", "mag", "x", "T", ("SMX", "SM")),
    ("IMY", "mag", "y", "T", ("SMY", "SM")),
    ("IMZ", "mag", "z", "T", ("SMZ", "SM")),
    ("IYAW", "heading", "yaw", "rad", ("SM",)),
    ("IVT", "airspeed", "tas", "m/s", ("SVT",)),
)
# EK3_SRC1_POSZ (4.1+) and the older EKn_ALT_SOURCE number the height sources differently.
_POSZ_SOURCE = {1: "baro", 2: "range", 3: "gps_position", 4: "beacon", 6: "external_nav"}
_ALT_SOURCE = {0: "baro", 1: "range", 2: "gps_position", 3: "beacon", 4: "external_nav"}


def height_source(params: Mapping[str, float], filter_name: str) -> str:
    """The sensor an EKF fuses as height (the ``IPD`` innovation): baro unless set."""
    if filter_name == "EKF3" and "EK3_SRC1_POSZ" in params:
        return _POSZ_SOURCE.get(int(params["EK3_SRC1_POSZ"]), "height")
    key = {"EKF3": "EK3_ALT_SOURCE", "EKF2": "EK2_ALT_SOURCE"}.get(filter_name, "")
    return _ALT_SOURCE.get(int(params.get(key, 0)), "height")


def _innovation_streams(
    dfl: _DataFlash, cores: Sequence[_Core], params: Mapping[str, float]
) -> list[Stream]:
    out: list[Stream] = []
    for core in cores:
        innov = core.innovations
        if innov is None or not innov.timed:
            continue
        t_ns = innov.t_ns()
        at = (
            _match(t_ns, core.ratios.t_ns(), 0)
            if core.ratios is not None
            else np.full(len(t_ns), -1)
        )
        for column, sensor, component, unit, ratio_columns in _INNOVATIONS:
            if not innov.has(column):
                continue
            value = innov.si(column)
            ratio_col = next(
                (r for r in ratio_columns if core.ratios is not None and core.ratios.has(r)), None
            )
            root = (
                _take(core.ratios.si(ratio_col), at)
                if core.ratios is not None and ratio_col
                else np.full(len(t_ns), np.nan)
            )
            if not np.any(value) and not np.any(np.nan_to_num(root)):
                continue  # never fused
            meta = {
                "sensor": sensor or height_source(params, core.filter),
                "component": component,
                "core": str(core.core),
                "filter": core.filter,
                "source": innov.name,
                "unit": unit,
                "time_reference": TIME_REFERENCE,
                "test_ratio": f"{core.ratios.name}.{ratio_col}² (innovation²/(gate²·S))"
                if ratio_col and core.ratios is not None
                else "not logged",
            }
            cols: dict[str, AnyArray] = {
                "t_ns": t_ns,
                "innovation": value,
                "innovation_variance": np.full(len(t_ns), np.nan),
                "test_ratio": root**2,
            }
            s = _stream(dfl, _name("onboard_innovation", len(out)), cols, meta, ["innovation"])
            if s is not None:
                out.append(s)
    return out


# ----------------------------------------------------------------------- parameters


def _xyz(params: Mapping[str, float], prefixes: Sequence[str]) -> list[float] | None:
    """[X, Y, Z] of the first prefix with all three parameters (``GPS1_POS_`` → GPS1_POS_X…)."""
    for p in prefixes:
        keys = [f"{p}{a}" for a in "XYZ"]
        if all(k in params for k in keys):
            return [float(params[k]) for k in keys]
    return None


# EKn_ parameter → (FILTER_NOISE key, factor to SI); units from ArduPilot's parameter docs.
_NOISE_PARAMS: dict[str, tuple[str, float]] = {
    "ACC_P_NSE": ("accel_noise_mps2", 1.0),  # m/s/s
    "GYRO_P_NSE": ("gyro_noise_radps", 1.0),  # rad/s
    "ABIAS_P_NSE": ("accel_bias_noise_mps3", 1.0),  # m/s/s/s
    "GBIAS_P_NSE": ("gyro_bias_noise_radps2", 1.0),  # rad/s/s
    "POSNE_M_NSE": ("gps_position_noise_m", 1.0),  # m
    "VELNE_M_NSE": ("gps_velocity_noise_mps", 1.0),  # m/s
    "VELD_M_NSE": ("gps_vertical_velocity_noise_mps", 1.0),  # m/s
    "ALT_M_NSE": ("baro_noise_m", 1.0),  # m
    "MAG_M_NSE": ("mag_noise_t", 1e-4),  # gauss
    "YAW_M_NSE": ("heading_noise_rad", 1.0),  # rad
    "RNG_M_NSE": ("range_noise_m", 1.0),  # m
    "HGT_DELAY": ("baro_delay_s", 1e-3),  # ms
}


def _gps_facts(params: Mapping[str, float], filter_prefix: str) -> dict[str, Any]:
    facts: dict[str, Any] = {}
    for n, stream in ((1, "gps"), (2, "gps.1")):
        pos = _xyz(params, [f"GPS{n}_POS_", f"GPS_POS{n}_"])
        if pos is not None:
            facts[vf.instance_key(vf.GPS_ANTENNA_POSITION_M, stream)] = pos
        names = [f"GPS{n}_DELAY_MS", "GPS_DELAY_MS" if n == 1 else "GPS_DELAY_MS2"]
        delay = next((params[k] for k in names if k in params), None)
        if delay is None and n == 1:  # EKF2 before 3.5 kept its own GPS delay
            delay = params.get(f"{filter_prefix}GPS_DELAY")
        if delay is not None and delay > 0:  # 0: the GPS driver's default lag, not logged
            facts[vf.instance_key(vf.GPS_DELAY_S, stream)] = float(delay) * 1e-3
    return facts


def _sensor_facts(params: Mapping[str, float]) -> dict[str, Any]:
    facts: dict[str, Any] = {}
    for n in (1, 2, 3):
        pos = _xyz(params, [f"INS_POS{n}_"])
        if pos is not None:
            facts[vf.instance_key(vf.IMU_POSITION_M, _name("imu", n - 1))] = pos
    counts = {"sonar": 0, "radar": 0}
    for n in (1, 2):
        kind = range_kind(params, n)
        kind_param = _range_param(params, n, "TYPE")
        if kind_param is None or int(kind_param) == 0:
            continue  # RangeFinder::Type::NONE
        pos = _xyz(params, [f"RNGFND{n}_POS_"] + (["RNGFND_POS_"] if n == 1 else []))
        if pos is not None:
            key = vf.SONAR_POSITION_M if kind == "sonar" else vf.RADAR_POSITION_M
            facts[vf.instance_key(key, _name(kind, counts[kind]))] = pos
        counts[kind] += 1
    return facts


def filter_prefix(params: Mapping[str, float]) -> str:
    """``EK3_`` or ``EK2_``: the parameter prefix of the filter the vehicle flies on."""
    active = active_filter(params)
    if active == "EKF2" or (
        active not in ("EKF3",) and not any(k.startswith("EK3_") for k in params)
    ):
        return "EK2_"
    return "EK3_"


def vehicle_facts(params: Mapping[str, float], firmware: str | None = None) -> dict[str, Any]:
    """Vehicle facts (:mod:`nav_tune.vehicle`) from ArduPilot parameters: GPS antenna
    positions and delays, IMU and rangefinder positions (body FRD, m), the active EKF's
    noise and delay settings in SI, the sensor its height came from, and the autopilot
    (firmware, filter)."""
    prefix = filter_prefix(params)
    facts: dict[str, Any] = {**_gps_facts(params, prefix), **_sensor_facts(params)}
    noise = {
        key: float(params[prefix + name]) * factor
        for name, (key, factor) in _NOISE_PARAMS.items()
        if prefix + name in params
    }
    if noise:
        facts[vf.FILTER_NOISE] = noise
    autopilot: dict[str, Any] = {"type": "ArduPilot"}
    if firmware:
        autopilot["firmware"] = firmware
    active = active_filter(params)
    if active:
        autopilot["filter"] = active
        if any(k in params for k in ("EK3_SRC1_POSZ", "EK3_ALT_SOURCE", "EK2_ALT_SOURCE")):
            facts[vf.HEIGHT_SOURCE] = height_source(params, active)
    facts[vf.AUTOPILOT] = autopilot
    return facts


def param_value(value: float) -> float:
    """A parameter as the float32 the autopilot stores, written with the fewest digits
    (0.6, not 0.6000000238418579)."""
    return float(str(np.float32(value)))


def _parameters(dfl: _DataFlash) -> tuple[dict[str, float], dict[str, list[list[float]]]]:
    """Every parameter at log start, and the later changes as [[t_s, value], …]."""
    t = dfl.table("PARM")
    if t is None or not t.has("Name"):
        return {}, {}
    times = t.t_ns() if t.timed else np.zeros(len(t), np.int64)
    values: dict[str, float] = {}
    changes: dict[str, list[list[float]]] = {}
    for name, value, t_ns in zip(
        t.text("Name"), t.raw["Value"].tolist(), times.tolist(), strict=True
    ):
        v = param_value(value)
        if name not in values:
            values[name] = v
        elif v != (changes[name][-1][1] if name in changes else values[name]) and not (
            math.isnan(v)
        ):
            changes.setdefault(name, []).append([t_ns * 1e-9, v])
    return values, changes


FIRMWARE_PATTERN = re.compile(
    r"^(Ardu\w+|APM:\w+|Rover|Blimp|AntennaTracker|ArduPilot)\b.*\d+\.\d+"
)


def _firmware(dfl: _DataFlash) -> str | None:
    ver = dfl.table("VER")
    if ver is not None and ver.has("FWS") and len(ver):
        text = ver.text("FWS")[0].strip()
        if text:
            return text
    msg = dfl.table("MSG")
    texts = msg.text("Message") if msg is not None and msg.has("Message") else []
    return next((m.strip() for m in texts if FIRMWARE_PATTERN.match(m.strip())), None)


def _messages(dfl: _DataFlash) -> list[list[Any]]:
    msg = dfl.table("MSG")
    if msg is None or not msg.has("Message") or not msg.timed:
        return []
    return [[t * 1e-9, m] for t, m in zip(msg.t_ns().tolist(), msg.text("Message"), strict=True)]


# ----------------------------------------------------------------------- reader


def read_dataflash(path: Path, advance: Advance) -> Log:
    """Read an ArduPilot DataFlash log (see the module docstring for what it maps)."""
    dfl = _DataFlash(path, advance)
    with np.errstate(all="ignore"):  # a corrupt message may hold any bit pattern
        result = _log_of(dfl)
    size = result.ports[path.name].bytes
    advance(size - size // 2)
    return result


def _log_of(dfl: _DataFlash) -> Log:
    path = dfl.path
    params, changes = _parameters(dfl)
    fixes = _gps_fixes(dfl)
    origin, origin_source = _origin(dfl, fixes)
    imu = _imu_streams(dfl)
    first_batch = max((int(s.meta["instance"]) for s in imu), default=-1) + 1
    cores = _all_cores(dfl, params)
    gps = _gps_streams(dfl, fixes, origin)
    batches = _batch_streams(dfl, first_batch, params)
    streams = [
        *imu,
        *batches,
        *_raw_streams(dfl, first_batch + len(batches)),
        *gps,
        *_mag_streams(dfl),
        *_baro_streams(dfl),
        *_power_streams(dfl),
        *_range_streams(dfl, params),
        *_estimate_streams(dfl, cores, params, origin, origin_source),
        *_innovation_streams(dfl, cores, params),
        *_truth_streams(
            dfl, fixes, origin, next((s for s in gps if s.name == "gps_position"), None)
        ),
    ]
    metadata: dict[str, dict[str, Any]] = {vf.PARAMETERS_RECORD: params}
    if changes:
        metadata["parameter_changes"] = changes
    messages = _messages(dfl)
    if messages:
        metadata["autopilot_messages"] = {"MSG": messages}
    stats = dfl.stats()
    result = Log(
        origin=origin,
        vehicle=vehicle_facts(params, _firmware(dfl)),
        ports={path.name: stats},
        metadata=metadata,
    )
    for s in streams:
        result.add(s)
    warn_damage(str(path), stats, "damaged DataFlash log: ")
    return result


def sniff_dataflash(head: bytes, path: Path) -> bool:
    """A DataFlash log starts with a FMT message (0xA3 0x95, type 128) describing FMT
    itself or another type: a plausible length and an ASCII name."""
    if len(head) < 3 + 86 or head[:3] != HEAD + bytes([FMT_TYPE]):
        return False
    kind, length, name = struct.unpack_from("<BB4s", head, 3)
    name = name.rstrip(b"\0")
    return (
        kind != 0xFF and length >= 3 and bool(name) and name.isascii() and name.decode().isalnum()
    )


logformats.register(
    logformats.LogFormatSpec(
        name=FORMAT_NAME,
        description="ArduPilot DataFlash .bin (pymavlink DFReader): IMU, batch IMU, GPS, mag, baro, rangefinder, EKF",
        sniff=sniff_dataflash,
        read=read_dataflash,
        label="ArduPilot DataFlash .bin",
    )
)
