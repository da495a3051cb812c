"""Measurement records emitted by the protocol decoders.

One frozen dataclass per stream kind of :mod:`nav_tune.log`; each field is
named exactly as the stream column it fills, in the column's unit, so the
assembler (:mod:`nav_tune.parsers.assemble`) needs no per-protocol code.
``instance`` selects the sensor instance on its port (``imu``, ``imu.1``…).
Optional values the protocol does not carry are NaN (floats) or None
(``sensor_time_ns``); a stream gets a ``sensor_time_ns`` column when its
records carry one.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import MISSING, dataclass, fields
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

NAN = math.nan


@dataclass(frozen=True, slots=True)
class ImuSample:
    """Specific force (m/s²) and angular rate (rad/s), body FRD."""

    KIND: ClassVar[str] = "imu"
    t_ns: int
    accel_x_mps2: float
    accel_y_mps2: float
    accel_z_mps2: float
    gyro_x_radps: float
    gyro_y_radps: float
    gyro_z_radps: float
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class GpsPosition:
    """Antenna position, WGS-84 (height above the ellipsoid, m), with receiver 1σ (m)."""

    KIND: ClassVar[str] = "gps_position"
    t_ns: int
    lat_deg: float
    lon_deg: float
    height_m: float
    sigma_n_m: float = NAN
    sigma_e_m: float = NAN
    sigma_d_m: float = NAN
    fix_type: int = 3
    satellites: int = -1
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class GpsVelocity:
    """Antenna velocity NED (m/s), receiver 1σ (m/s) and reported latency (s)."""

    KIND: ClassVar[str] = "gps_velocity"
    t_ns: int
    vn_mps: float
    ve_mps: float
    vd_mps: float
    sigma_vn_mps: float = NAN
    sigma_ve_mps: float = NAN
    sigma_vd_mps: float = NAN
    latency_s: float = NAN
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class MagSample:
    """Magnetic flux density (T) along the sensor axes."""

    KIND: ClassVar[str] = "mag"
    t_ns: int
    mag_x_t: float
    mag_y_t: float
    mag_z_t: float
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class SonarRange:
    """Sonar range (m) along the sensor axis; ``valid`` False for no echo / out of range."""

    KIND: ClassVar[str] = "sonar"
    t_ns: int
    range_m: float
    valid: bool = True
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class RadarRange:
    """Radar altimeter range (m); ``valid`` False for no return / out of range."""

    KIND: ClassVar[str] = "radar"
    t_ns: int
    range_m: float
    valid: bool = True
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class BaroSample:
    """Static pressure (Pa) and sensor temperature (°C, NaN when not reported)."""

    KIND: ClassVar[str] = "baro"
    t_ns: int
    pressure_pa: float
    temperature_c: float = NAN
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class PowerSample:
    """What drives the motors: battery current (A, discharge positive) and/or throttle
    (0 … 1, the motors' mean demand); the part a message does not carry is NaN."""

    KIND: ClassVar[str] = "power"
    t_ns: int
    current_a: float = NAN
    throttle: float = NAN
    sensor_time_ns: int | None = None
    instance: int = 0


@dataclass(frozen=True, slots=True)
class NavState:
    """A navigation solution: the onboard estimate (or, from a simulator, the truth).

    Position is given geodetically (lat/lon/height) or directly in the log's
    NED frame (pn/pe/pd); parts a message does not carry are NaN, so an
    attitude-only message and a position-only message each fill their part.
    Quaternion: Hamilton, scalar first, body→NED.
    """

    KIND: ClassVar[str] = "onboard_estimate"
    t_ns: int
    lat_deg: float = NAN
    lon_deg: float = NAN
    height_m: float = NAN
    pn_m: float = NAN
    pe_m: float = NAN
    pd_m: float = NAN
    vn_mps: float = NAN
    ve_mps: float = NAN
    vd_mps: float = NAN
    qw: float = NAN
    qx: float = NAN
    qy: float = NAN
    qz: float = NAN
    accel_bias_x_mps2: float = NAN
    accel_bias_y_mps2: float = NAN
    accel_bias_z_mps2: float = NAN
    gyro_bias_x_radps: float = NAN
    gyro_bias_y_radps: float = NAN
    gyro_bias_z_radps: float = NAN
    sensor_time_ns: int | None = None
    instance: int = 0
    truth: bool = False  # True: fills the ``truth`` stream instead


Record = (
    ImuSample
    | GpsPosition
    | GpsVelocity
    | MagSample
    | SonarRange
    | RadarRange
    | BaroSample
    | PowerSample
    | NavState
)
"""Any measurement record a decoder may emit."""


def record_kind(record: Record) -> str:
    """The stream kind a record fills."""
    if isinstance(record, NavState) and record.truth:
        return "truth"
    return record.KIND


@dataclass(frozen=True)
class Columns:
    """Records of one type and instance held as columns: what a decoder that decodes many
    frames at once (MAVLink) hands the assembler instead of one object per record.

    ``columns`` holds one 1-D NumPy array per field of ``record_type`` except
    ``instance`` (one row per record, each in the field's unit); ``sensor_time_ns``
    is absent when the records carry none. ``order`` (int64, one per row) places each
    row among the other rows its decoder returned, over the whole port (ascending = the
    order the records would have been emitted in one by one); it is not kept in streams.
    """

    record_type: type[Record]
    instance: int
    columns: dict[str, npt.NDArray[Any]]
    order: npt.NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.order)

    @property
    def kind(self) -> str:
        """The stream kind the rows fill (as :func:`record_kind`)."""
        truth = self.columns.get("truth")
        if truth is not None and len(truth) and bool(truth[0]):
            return "truth"
        return self.record_type.KIND

    @classmethod
    def of(
        cls,
        record_type: type[Record],
        instance: int,
        order: npt.NDArray[np.int64],
        **given: npt.NDArray[Any],
    ) -> Columns:
        """Columns of ``record_type`` from the ``given`` fields; every other field (but
        ``sensor_time_ns``, absent unless given) gets its default on every row."""
        n = len(order)
        columns: dict[str, npt.NDArray[Any]] = {}
        for f in fields(record_type):
            if f.name == "instance":
                continue
            if f.name in given:
                columns[f.name] = given[f.name]
            elif f.name != "sensor_time_ns":
                if f.default is MISSING:
                    raise TypeError(f"{record_type.__name__}.{f.name} must be given")
                columns[f.name] = np.full(n, f.default)
        unknown = set(given) - set(columns)
        if unknown:
            raise TypeError(f"{record_type.__name__} has no fields {sorted(unknown)}")
        return cls(record_type, instance, columns, order)

    def records(self) -> list[Record]:
        """The rows as records (Python ints and floats, as a decoder emits them)."""
        names = [f.name for f in fields(self.record_type)]
        lists = [
            _values(self.columns[n])
            if n in self.columns
            else [self.instance] * len(self)
            if n == "instance"
            else [None] * len(self)
            for n in names
        ]
        make = self.record_type
        return [make(*row) for row in zip(*lists, strict=True)]


def _values(column: npt.NDArray[Any]) -> list[Any]:
    """A column as Python values; NaN as :data:`NAN` itself, as decoders write it, so that
    records compare equal as one by one decoded records do (tuples compare NaN by identity)."""
    values: list[Any] = column.tolist()
    if column.dtype == np.float64 and np.isnan(column).any():
        # Only NaNs of NAN's own bits: another NaN (a payload's) is a different value.
        same = (column.view(np.uint64) == _NAN_BITS).tolist()
        values = [NAN if s else v for v, s in zip(values, same, strict=True)]
    return values


_NAN_BITS = np.array([NAN]).view(np.uint64)[0]


Decoded = Record | Columns
"""One item of a decoder's output: a record, or many records of one stream as columns."""


def records_of(items: Sequence[Decoded]) -> list[Record]:
    """The records of a decoder's output (one call's or several calls' in order), in the
    order they would be emitted one by one: each run of :class:`Columns` has its rows
    merged by their ``order``; records stay where they are."""
    if not any(isinstance(i, Columns) for i in items):
        return list(items)  # type: ignore[arg-type]
    out: list[Record] = []
    run: list[tuple[int, int, Record]] = []

    def close() -> None:
        run.sort(key=lambda e: (e[0], e[1]))
        out.extend(r for _, _, r in run)
        run.clear()

    for item in items:
        if isinstance(item, Columns):
            for k, r in zip(item.order.tolist(), item.records(), strict=True):
                run.append((k, len(run), r))
        else:
            close()
            out.append(item)
    close()
    return out
