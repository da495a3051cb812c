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
from typing import Any, Final

import numpy as np
import pymap3d

from nav_tune.log import (
    FIX_2D,
    FIX_3D,
    KINDS,
    AnyArray,
    Log,
    Origin,
    Stream,
    instance_name,
    sorted_stream,
)
from nav_tune.parsers.records import GpsPosition, NavState, Record, record_kind

_GEODETIC_KINDS = ("gps_position", "onboard_estimate", "truth")
_NOT_COLUMNS = ("instance", "truth")


class StreamAssembler:
    """Collects records port by port, then builds the log's streams."""

    def __init__(self) -> None:
        self._groups: dict[tuple[int, str, int], list[Record]] = {}
        self._port_index: dict[str, int] = {}
        self._group_meta: dict[tuple[int, str, int], dict[str, str]] = {}

    def add(self, port: str, records: Iterable[Record], meta: dict[str, str] | None = None) -> None:
        """Add records decoded from ``port``; ``meta`` becomes the streams' meta."""
        index = self._port_index.setdefault(port, len(self._port_index))
        for r in records:
            key = (index, record_kind(r), r.instance)
            group = self._groups.get(key)
            if group is None:
                group = self._groups[key] = []
                self._group_meta[key] = {"port": port, **(meta or {})}
            group.append(r)

    def first_fix(self) -> Origin | None:
        """The earliest position with at least a 2-D fix (GPS first, then estimates), as an origin."""
        candidates: list[tuple[int, int, Origin]] = []
        for (_, kind, _), recs in self._groups.items():
            for r in recs:
                if isinstance(r, GpsPosition) and r.fix_type >= FIX_2D:
                    candidates.append((0, r.t_ns, Origin(r.lat_deg, r.lon_deg, r.height_m)))
                    break
                if isinstance(r, NavState) and kind != "truth" and math.isfinite(r.lat_deg):
                    candidates.append((1, r.t_ns, Origin(r.lat_deg, r.lon_deg, r.height_m)))
                    break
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


def _to_stream(
    name: str, records: list[Record], origin: Origin | None, meta: dict[str, str]
) -> Stream:
    kind = name.split(".", 1)[0]
    names = [f.name for f in fields(records[0]) if f.name not in _NOT_COLUMNS]
    columns: dict[str, Any] = {n: [getattr(r, n) for r in records] for n in names}
    times = columns.pop("sensor_time_ns")
    if all(t is not None for t in times):
        columns["sensor_time_ns"] = times
    if kind in _GEODETIC_KINDS:
        add_ned(columns, origin)
    if kind in ("onboard_estimate", "truth") and all(math.isnan(v) for v in columns["lat_deg"]):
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
