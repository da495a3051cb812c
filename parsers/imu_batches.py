"""Continuous IMU series from batches of accelerometer-only and gyro-only samples.

An autopilot's batch sampler (ArduPilot's ISBH/ISBD) logs windows of consecutive sensor
samples, one sensor at a time. A replay needs rows holding both, at one rate, with no
sample missing. :func:`continuous_stretches` finds where both sensors are continuous —
consecutive samples of a sensor no further apart than ``1 + tolerance`` sample periods —
and puts each such stretch on one time base: the gyro's own sample times, the
accelerometer linearly interpolated onto them (within one continuous accelerometer run,
never across a gap). Why the gyro's times: its samples are integrated into attitude, the
quantity a replay is most sensitive to, so they are kept exactly; specific force is
smoother (the vehicle's acceleration, low-pass by the airframe) and costs less to
interpolate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]
Bool = npt.NDArray[np.bool_]

# Consecutive samples of one sensor further apart than (1 + this) periods: a sample is
# missing. Half a period absorbs the jitter of SampleUS + k/rate times and rate rounding.
GAP_TOLERANCE: Final = 0.5


@dataclass(frozen=True)
class Stretches:
    """Where accelerometer and gyro are both continuous, on the gyro's time base.

    ``t_ns`` (int64 ns, strictly increasing), ``accel`` (n×3, m/s², body FRD) and
    ``gyro`` (n×3, rad/s, body FRD) hold every stretch's samples; ``spans_ns`` the first
    and last time of each stretch (k×2, ns)."""

    t_ns: I64
    accel: F64
    gyro: F64
    spans_ns: I64

    @property
    def gaps_ns(self) -> I64:
        """Between consecutive stretches: the last time of one and the first of the next
        (k−1 × 2, ns)."""
        return np.stack([self.spans_ns[:-1, 1], self.spans_ns[1:, 0]], axis=1)

    @property
    def covered_s(self) -> float:
        """Total time the stretches span (s)."""
        return float(np.sum(self.spans_ns[:, 1] - self.spans_ns[:, 0])) * 1e-9


def _runs(t_ns: I64, period_ns: F64) -> tuple[I64, list[tuple[int, int]]]:
    """The indices (into ``t_ns``) of one sensor's samples in time order with duplicates
    dropped (a sample within half a period of the one before it: the same instant logged
    twice, by overlapping batches), and the continuous runs among them as [first, last]
    positions in that index array (runs of one sample are left out)."""
    order = np.argsort(t_ns, kind="stable")
    t, period = t_ns[order], period_ns[order]
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = np.diff(t) >= 0.5 * period[1:]
    order, t, period = order[keep], t[keep], period[keep]
    breaks = np.flatnonzero(np.diff(t) > (1 + GAP_TOLERANCE) * period[1:]) + 1
    starts = np.concatenate([[0], breaks])
    ends = np.concatenate([breaks, [len(t)]]) - 1
    return order, [(int(a), int(b)) for a, b in zip(starts, ends, strict=True) if b > a]


def continuous_stretches(t_ns: I64, is_gyro: Bool, xyz: F64, rate_hz: F64) -> Stretches:
    """The stretches of one IMU's batch samples where accelerometer and gyro are both
    continuous. Inputs, one entry per sample in any order: ``t_ns`` (int64 ns),
    ``is_gyro`` (True: a gyro sample in rad/s; False: an accelerometer sample in m/s²),
    ``xyz`` (n×3, body FRD) and ``rate_hz`` (the sample rate of its batch, Hz, > 0).
    A stretch needs at least two gyro samples inside a continuous accelerometer run."""
    period = 1e9 / np.asarray(rate_hz, dtype=np.float64)
    gyro_i, accel_i = np.flatnonzero(is_gyro), np.flatnonzero(~is_gyro)
    g_order, g_runs = _runs(t_ns[gyro_i], period[gyro_i])
    a_order, a_runs = _runs(t_ns[accel_i], period[accel_i])
    g_idx, a_idx = gyro_i[g_order], accel_i[a_order]
    # Each sensor's runs are disjoint and in time order: the accelerometer runs that can
    # overlap a gyro run are found by bisection, not by trying every pair.
    a_first = np.array([t_ns[a_idx[a0]] for a0, _ in a_runs], dtype=np.int64)
    a_last = np.array([t_ns[a_idx[a1]] for _, a1 in a_runs], dtype=np.int64)
    pieces: list[tuple[I64, F64, F64]] = []
    for g0, g1 in g_runs:
        tg = t_ns[g_idx[g0 : g1 + 1]]
        lo = int(np.searchsorted(a_last, tg[0], side="left"))
        hi = int(np.searchsorted(a_first, tg[-1], side="right"))
        for a0, a1 in a_runs[lo:hi]:
            ta = t_ns[a_idx[a0 : a1 + 1]]
            inside = (tg >= ta[0]) & (tg <= ta[-1])
            if np.count_nonzero(inside) < 2:
                continue
            rows = g_idx[g0 : g1 + 1][inside]
            accel = np.stack(
                [np.interp(t_ns[rows], ta, xyz[a_idx[a0 : a1 + 1], k]) for k in range(3)],
                axis=1,
            )
            pieces.append((t_ns[rows], accel, xyz[rows]))
    pieces.sort(key=lambda p: int(p[0][0]))
    if not pieces:
        empty = np.zeros((0, 3))
        return Stretches(np.zeros(0, np.int64), empty, empty, np.zeros((0, 2), np.int64))
    return Stretches(
        t_ns=np.concatenate([p[0] for p in pieces]).astype(np.int64),
        accel=np.concatenate([p[1] for p in pieces]),
        gyro=np.concatenate([p[2] for p in pieces]).astype(np.float64),
        spans_ns=np.array([[p[0][0], p[0][-1]] for p in pieces], dtype=np.int64),
    )
