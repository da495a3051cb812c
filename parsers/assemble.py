"""Turn decoded measurement records into the streams of a :class:`~nav_tune.log.Log`.

Records are grouped by (port, kind, instance). Stream names are given per
kind in order of (port order, instance): the first group of a kind is
``kind``, the next ``kind.1`` and so on. Geodetic positions are projected onto
the local NED tangent plane about the log origin with pymap3d.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import fields
from typing import Any

import numpy as np
import pymap3d

from nav_tune.log import FIX_2D, KINDS, AnyArray, Log, Origin, Stream, instance_name, sorted_stream
from nav_tune.parsers.records import Columns, Decoded, GpsPosition, NavState, Record, record_kind

_GEODETIC_KINDS = ("gps_position", "onboard_estimate", "truth")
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
        """The earliest position with at least a 2-D fix (GPS first, then estimates), as an origin."""
        candidates: list[tuple[int, int, Origin]] = []
        for (_, kind, _), items in self._groups.items():
            found = _first_position(kind, items)
            if found is not None:
                candidates.append(found)
        return min(candidates, key=lambda c: (c[0], c[1]))[2] if candidates else None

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


def _first_position(kind: str, items: list[Record | Columns]) -> tuple[int, int, Origin] | None:
    """A group's first position usable as an origin: (GPS 0 / estimate 1, t_ns, origin)."""
    for item in items:
        if isinstance(item, Columns):
            c = item.columns
            if item.record_type is GpsPosition:
                hits = np.flatnonzero(c["fix_type"] >= FIX_2D)
                rank = 0
            elif item.record_type is NavState and kind != "truth":
                hits = np.flatnonzero(np.isfinite(c["lat_deg"]))
                rank = 1
            else:
                return None
            if len(hits):
                i = int(hits[0])
                where = Origin(
                    float(c["lat_deg"][i]), float(c["lon_deg"][i]), float(c["height_m"][i])
                )
                return rank, int(c["t_ns"][i]), where
            continue
        if isinstance(item, GpsPosition) and item.fix_type >= FIX_2D:
            return 0, item.t_ns, Origin(item.lat_deg, item.lon_deg, item.height_m)
        if isinstance(item, NavState) and kind != "truth" and math.isfinite(item.lat_deg):
            return 1, item.t_ns, Origin(item.lat_deg, item.lon_deg, item.height_m)
    return None


def _blocks(items: list[Record | Columns]) -> list[dict[str, Any]]:
    """A group's items as column blocks in arrival order (a run of records becomes one)."""
    blocks: list[dict[str, Any]] = []
    run: list[Record] = []

    def close() -> None:
        if run:
            names = [f.name for f in fields(run[0]) if f.name not in _NOT_COLUMNS]
            blocks.append({n: [getattr(r, n) for r in run] for n in names})
            run.clear()

    for item in items:
        if isinstance(item, Columns):
            close()
            block: dict[str, Any] = {k: v for k, v in item.columns.items() if k != "truth"}
            block.setdefault("sensor_time_ns", [None] * len(item))
            blocks.append(block)
        else:
            run.append(item)
    close()
    return blocks


def _to_stream(
    name: str, items: list[Record | Columns], origin: Origin | None, meta: dict[str, str]
) -> Stream:
    kind = name.split(".", 1)[0]
    blocks = _blocks(items)
    columns: dict[str, Any] = {}
    for n in [*(k for k in blocks[0] if k != "sensor_time_ns"), "sensor_time_ns"]:
        parts = [b[n] for b in blocks]
        if n == "sensor_time_ns" and any(isinstance(p, list) and None in p for p in parts):
            continue  # some record carries none: no sensor_time_ns column
        columns[n] = parts[0] if len(parts) == 1 else np.concatenate([np.asarray(p) for p in parts])
    if kind in _GEODETIC_KINDS:
        add_ned(columns, origin)
    if kind in ("onboard_estimate", "truth") and bool(
        np.all(np.isnan(np.asarray(columns["lat_deg"], dtype=float)))
    ):
        for k in ("lat_deg", "lon_deg", "height_m"):
            del columns[k]
    known = {c.name for c in KINDS[kind]}
    return sorted_stream(name, {k: v for k, v in columns.items() if k in known}, meta)


def add_ned(columns: dict[str, Any], origin: Origin | None) -> None:
    """Fill pn/pe/pd from lat/lon/height where the latter are finite."""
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
    columns["pn_m"], columns["pe_m"], columns["pd_m"] = pn, pe, pd
