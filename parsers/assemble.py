"""Turn decoded measurement records into the streams of a :class:`~nav_tune.log.Log`.

Records are grouped by (port, kind, instance). Stream names are given per
kind in order of (port order, instance): the first group of a kind is
``kind``, the next ``kind.1`` and so on. Geodetic positions are projected onto
the local NED tangent plane about the log origin with pymap3d; a stream whose meta
declares its :class:`~nav_tune.log.PositionReference` is referred to the log origin by
:func:`refer_to_log_origin`, the one place that converts between references.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import fields
from itertools import groupby
from typing import Any, Final

import numpy as np
import numpy.typing as npt
import pymap3d

from nav_tune.log import (
    ELLIPSOID,
    FIX_2D,
    FIX_3D,
    HEIGHT_IS_LOG_DATUM,
    HEIGHT_WHY,
    KINDS,
    MSL,
    NED,
    ONBOARD_ORIGIN_IS_LOG_ORIGIN,
    ORIGIN_WHY,
    POSITION_KINDS,
    AnyArray,
    Log,
    Origin,
    PositionReference,
    Stream,
    instance_name,
    own_meta,
    sorted_stream,
)
from nav_tune.parsers.records import Columns, Decoded, Record, record_kind

_NOT_COLUMNS = ("instance", "truth")


class StreamAssembler:
    """Collects records port by port, then builds the log's streams."""

    def __init__(self) -> None:
        # Per group, its records in arrival order: runs of records and blocks of columns.
        self._groups: dict[tuple[int, str, int], list[Record | Columns]] = {}
        self._port_index: dict[str, int] = {}
        self._group_meta: dict[tuple[int, str, int], dict[str, str]] = {}

    def add(
        self, port: str, records: Iterable[Decoded], meta: dict[str, str] | None = None
    ) -> None:
        """Add records (or :class:`Columns` of records) decoded from ``port``; ``meta``
        becomes the streams' meta."""
        index = self._port_index.setdefault(port, len(self._port_index))
        for r in records:
            if isinstance(r, Columns):
                if not len(r):
                    continue
                key = (index, r.kind, r.instance)
            else:
                key = (index, record_kind(r), r.instance)
            group = self._groups.get(key)
            if group is None:
                group = self._groups[key] = []
                self._group_meta[key] = {"port": port, **(meta or {})}
            group.append(r)

    def first_fix(self) -> Origin | None:
        """The earliest position with at least a 2-D fix (GPS first, then estimates), as an
        origin; of positions at the same host time, the first port's, then the lowest
        instance's (an order that does not depend on how a decoder grouped its output)."""
        candidates: list[tuple[int, int, tuple[int, str, int], Origin]] = []
        for key, items in self._groups.items():
            found = _first_position(key[1], items)
            if found is not None:
                reference = PositionReference.from_meta(own_meta(key[1], self._group_meta[key]))
                datum = reference.height_datum if reference is not None else None
                origin = Origin(
                    found[2].lat_deg, found[2].lon_deg, found[2].height_m, datum or ELLIPSOID
                )
                candidates.append((found[0], found[1], key, origin))
        return min(candidates, key=lambda c: c[:3])[3] if candidates else None

    def build(self, log: Log) -> None:
        """Add every assembled stream to ``log`` (its origin must already be set if needed)."""
        taken: dict[str, int] = {}
        for s in log:
            taken[s.kind] = taken.get(s.kind, 0) + 1
        for key in sorted(self._groups):
            _, kind, _ = key
            n = taken.get(kind, 0)
            taken[kind] = n + 1
            log.add(
                _to_stream(
                    instance_name(kind, n), self._groups[key], log.origin, self._group_meta[key]
                )
            )


_ORIGIN_RANK = {"gps_position": 0, "onboard_estimate": 1}  # GPS first, then estimates
# (not "truth": a simulator's truth is no measurement to take an origin from)


def _first_position(kind: str, items: list[Record | Columns]) -> tuple[int, int, Origin] | None:
    """A group's first position (in record order) usable as an origin: (GPS 0 / estimate 1,
    host time t_ns in ns, origin: degrees and metres above the ellipsoid)."""
    rank = _ORIGIN_RANK.get(kind)
    if rank is None:
        return None
    for block in _iter_blocks(items):  # lazily: the first block with a fix ends the search
        hits = np.flatnonzero(_usable(kind, block))
        if len(hits):
            i = int(hits[0])
            lat, lon, h = (float(block[k][i]) for k in ("lat_deg", "lon_deg", "height_m"))
            return rank, int(block["t_ns"][i]), Origin(lat, lon, h)
    return None


def _usable(kind: str, block: dict[str, Any]) -> npt.NDArray[np.bool_]:
    """Per row of a block, whether it can be the origin: a GPS fix of at least 2-D, an
    estimate with a latitude."""
    if kind == "gps_position":
        usable: npt.NDArray[np.bool_] = np.asarray(block["fix_type"]) >= FIX_2D
    else:
        usable = np.isfinite(np.asarray(block["lat_deg"], dtype=float))
    return usable


def _iter_blocks(items: list[Record | Columns]) -> Iterator[dict[str, Any]]:
    """A group's items as column blocks (one sequence per column, each in its field's
    unit), in record order: each run of records becomes one block, and so does each run of
    :class:`Columns`. A stream may be filled by several messages of one port (ATTITUDE and
    LOCAL_POSITION_NED both fill the onboard estimate), each decoded in bulk into its own
    Columns: their rows are merged by ``order`` so that the stream's rows (and so its
    stable sort by t_ns, where rows share a host time) are those the records make."""
    for columns, run in groupby(items, key=lambda item: isinstance(item, Columns)):
        group = list(run)
        if columns:
            yield _columns_block([c for c in group if isinstance(c, Columns)])
        else:
            yield _records_block([r for r in group if not isinstance(r, Columns)])


def _records_block(run: list[Record]) -> dict[str, Any]:
    """A run of records (all of one type) as a block of Python lists."""
    names = [f.name for f in fields(run[0]) if f.name not in _NOT_COLUMNS]
    return {n: [getattr(r, n) for r in run] for n in names}


def _columns_block(batch: list[Columns]) -> dict[str, Any]:
    """A run of :class:`Columns` (all of one record type) as one block, rows merged by
    ``order``. ``sensor_time_ns`` is a column only when every Columns has it; otherwise
    it is None on every row, as in a record run where some record carries none (then
    the stream gets no such column either way)."""
    names = [k for k in batch[0].columns if k not in _NOT_COLUMNS and k != "sensor_time_ns"]
    if all("sensor_time_ns" in c.columns for c in batch):
        names.append("sensor_time_ns")
    if len(batch) == 1:
        block: dict[str, Any] = {n: batch[0].columns[n] for n in names}
    else:
        # The rows in the order the records would have come one by one.
        rows = np.argsort(np.concatenate([c.order for c in batch]), kind="stable")
        block = {n: np.concatenate([c.columns[n] for c in batch])[rows] for n in names}
    if "sensor_time_ns" not in block:
        block["sensor_time_ns"] = [None] * sum(len(c) for c in batch)
    return block


def _to_stream(
    name: str, items: list[Record | Columns], origin: Origin | None, meta: dict[str, str]
) -> Stream:
    """One group's stream: its blocks concatenated (each column cast to its declared
    dtype by :class:`Stream`), pn/pe/pd (m) about ``origin``, sorted by t_ns."""
    kind = name.split(".", 1)[0]
    meta = own_meta(kind, meta)
    blocks = list(_iter_blocks(items))
    columns: dict[str, Any] = {}
    for n in [*(k for k in blocks[0] if k != "sensor_time_ns"), "sensor_time_ns"]:
        parts = [b[n] for b in blocks]
        if n == "sensor_time_ns" and any(isinstance(p, list) and None in p for p in parts):
            continue  # some record carries none: no sensor_time_ns column
        columns[n] = parts[0] if len(parts) == 1 else np.concatenate([np.asarray(p) for p in parts])
    if kind in POSITION_KINDS:
        reference = PositionReference.from_meta(meta)
        if reference is None:
            add_ned(columns, origin)
        else:
            meta = {**meta, **refer_to_log_origin(columns, reference, origin)}
    if kind in ("onboard_estimate", "truth") and bool(
        np.all(np.isnan(np.asarray(columns["lat_deg"], dtype=float)))
    ):
        for k in ("lat_deg", "lon_deg", "height_m"):
            del columns[k]
    known = {c.name for c in KINDS[kind]}
    return sorted_stream(name, {k: v for k, v in columns.items() if k in known}, meta)


def add_ned(
    columns: dict[str, Any], origin: Origin | None, out: dict[str, Any] | None = None
) -> None:
    """Fill pn/pe/pd (m, NED about ``origin``) of ``out`` (default: ``columns``) from the
    lat/lon/height of ``columns`` where the latter are finite (heights on the origin's
    datum)."""
    lat = np.asarray(columns["lat_deg"], dtype=float)
    lon = np.asarray(columns["lon_deg"], dtype=float)
    h = np.asarray(columns["height_m"], dtype=float)
    pn: AnyArray = np.asarray(columns.get("pn_m", np.full(lat.shape, np.nan)), dtype=float)
    pe: AnyArray = np.asarray(columns.get("pe_m", np.full(lat.shape, np.nan)), dtype=float)
    pd: AnyArray = np.asarray(columns.get("pd_m", np.full(lat.shape, np.nan)), dtype=float)
    geo = np.isfinite(lat) & np.isfinite(lon) & np.isfinite(h)
    if origin is not None and geo.any():
        n, e, d = pymap3d.geodetic2ned(
            lat[geo], lon[geo], h[geo], origin.lat_deg, origin.lon_deg, origin.height_m
        )
        pn, pe, pd = pn.copy(), pe.copy(), pd.copy()
        pn[geo], pe[geo], pd[geo] = n, e, d
    target = columns if out is None else out
    target["pn_m"], target["pe_m"], target["pd_m"] = pn, pe, pd


def height_shift_m(
    from_datum: str | None, to_datum: str, undulation_m: float | None
) -> float | None:
    """What to add (m) to a height above ``from_datum`` to have it above ``to_datum``:
    0 on the same datum, ±N across MSL and the ellipsoid with the undulation N (ellipsoid −
    MSL) the log states; None when the log does not say enough (an unknown datum, or no
    undulation: a guessed geoid would be a wrong number)."""
    if from_datum is None:
        return None
    if from_datum == to_datum:
        return 0.0
    if undulation_m is None:
        return None
    return undulation_m if (from_datum, to_datum) == (MSL, ELLIPSOID) else -undulation_m


def refer_to_log_origin(
    columns: dict[str, Any], reference: PositionReference, origin: Origin | None
) -> dict[str, str]:
    """Fill pn/pe/pd (m) of a position stream's ``columns`` about the log ``origin`` from
    what ``reference`` says they are about, in place, and return the meta flags of what it
    cannot convert (:data:`~nav_tune.log.ONBOARD_ORIGIN_IS_LOG_ORIGIN` "false" and
    :data:`~nav_tune.log.HEIGHT_IS_LOG_DATUM` "false", each with its reason), so that the
    comparisons say "not comparable" instead of giving a wrong number.

    Rows with lat/lon/height: heights moved onto the origin's datum (:func:`height_shift_m`),
    then projected with pymap3d. Rows with NED only: about the stated origin (kind "ned")
    through geodetic (pymap3d ``ned2geodetic`` about it, its height moved onto the log
    origin's datum, ``geodetic2ned`` about the log origin); about an origin the log does not
    give (kinds "ned-unstated", "unknown") they stay as logged and are flagged."""
    n = len(columns["t_ns"])
    lat = np.asarray(columns.get("lat_deg", np.full(n, np.nan)), dtype=float)
    geo = np.isfinite(lat)
    local = ~geo & np.isfinite(np.asarray(columns.get("pn_m", np.full(n, np.nan)), dtype=float))
    flags: dict[str, str] = {}
    if local.any() and (reference.kind != NED or reference.origin is None):
        flags[ONBOARD_ORIGIN_IS_LOG_ORIGIN] = "false"
        flags[ORIGIN_WHY] = (
            f"NED about an origin the log does not give ({reference.note or reference.kind})"
        )
    if "lat_deg" in columns:
        _geodetic_about(columns, geo, reference, origin, flags)
    if origin is not None and local.any() and reference.origin is not None:
        flags.update(_ned_about(columns, local, reference.origin, origin, reference))
    return flags


def _geodetic_about(
    columns: dict[str, Any],
    geo: npt.NDArray[np.bool_],
    reference: PositionReference,
    origin: Origin | None,
    flags: dict[str, str],
) -> None:
    """pn/pe/pd (m) of the rows with lat/lon/height about ``origin``, heights moved onto
    its datum; the height flag into ``flags`` where they cannot be."""
    if origin is None:
        add_ned(columns, None)
        return
    shift = height_shift_m(reference.height_datum, origin.height_datum, reference.undulation_m)
    h = np.asarray(columns["height_m"], dtype=float)
    add_ned({**columns, "height_m": h + (shift or 0.0)}, origin, out=columns)
    if shift is None and geo.any():
        flags.update(_height_flag(reference.height_datum, origin, reference))


def _ned_about(
    columns: dict[str, Any],
    rows: npt.NDArray[np.bool_],
    stated: Origin,
    origin: Origin,
    reference: PositionReference,
) -> dict[str, str]:
    """pn/pe/pd of ``rows`` (about ``stated``, heights on its datum) about ``origin``."""
    shift = height_shift_m(stated.height_datum, origin.height_datum, reference.undulation_m)
    if (stated.lat_deg, stated.lon_deg) == (origin.lat_deg, origin.lon_deg) and (
        shift is not None and abs(stated.height_m + shift - origin.height_m) < 1e-6
    ):
        return {}  # the same point on two datums: the rows are about the log origin already
    pn, pe, pd = (np.array(columns[k], dtype=float) for k in ("pn_m", "pe_m", "pd_m"))
    lat, lon, h = pymap3d.ned2geodetic(
        pn[rows], pe[rows], pd[rows], stated.lat_deg, stated.lon_deg, stated.height_m
    )
    n, e, d = pymap3d.geodetic2ned(
        lat, lon, h + (shift or 0.0), origin.lat_deg, origin.lon_deg, origin.height_m
    )
    pn[rows], pe[rows], pd[rows] = n, e, d
    columns["pn_m"], columns["pe_m"], columns["pd_m"] = pn, pe, pd
    return {} if shift is not None else _height_flag(stated.height_datum, origin, reference)


def _height_flag(datum: str | None, origin: Origin, reference: PositionReference) -> dict[str, str]:
    """The flag and reason of heights that cannot be moved onto the log origin's datum."""
    what = (
        f"heights above {datum}" if datum is not None else "heights on a datum the log does not say"
    )
    return {
        HEIGHT_IS_LOG_DATUM: "false",
        HEIGHT_WHY: f"{what}, the log origin's above {origin.height_datum}, and no geoid "
        f"undulation in the log to convert them ({reference.note or reference.kind})",
    }


# A stream whose heights sit further than this from the GPS's (median over the fixes) is on
# another height datum: GPS vertical errors are metres, a datum mix-up tens to hundreds
# (MSL against the ellipsoid is up to ±107 m; a simulator that calls its start 0 m, 488 m at
# PX4's default SITL home).
HEIGHT_DATUM_TOLERANCE_M: Final = 20.0


def height_offset_from_gps_m(
    t_ns: AnyArray, height_m: AnyArray, gps: Stream | None
) -> float | None:
    """Median of (``height_m`` − the GPS height) at the primary GPS's fixes of at least 3-D
    inside the span of ``t_ns`` (``height_m`` linearly interpolated onto them), m; None when
    there is no such fix. Both heights as the streams give them (WGS-84 ellipsoid, or MSL
    where the receiver gave no ellipsoidal height)."""
    if gps is None or len(t_ns) < 2:
        return None
    h = np.asarray(height_m, dtype=float)
    t = np.asarray(t_ns, dtype=np.int64)
    ok = np.isfinite(h)
    if ok.sum() < 2:
        return None
    t, h = t[ok], h[ok]
    g_t, g_h = gps.t_ns, np.asarray(gps["height_m"], dtype=float)
    use = (gps["fix_type"] >= FIX_3D) & np.isfinite(g_h) & (g_t >= t[0]) & (g_t <= t[-1])
    if not use.any():
        return None
    at = np.interp((g_t[use] - t[0]).astype(float), (t - t[0]).astype(float), h)
    return float(np.median(at - g_h[use]))
