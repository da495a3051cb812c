"""Numerics of sampled time series that recorded stamps need and numpy does not give."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from nav_tune.estimation import F64


def time_derivative(values: F64, t_s: F64) -> F64:
    """d``values``/dt at each sample (rows of ``values``, any unit per second), by central
    differences over the series' distinct stamps ``t_s`` (s, non-decreasing).

    Why not ``np.gradient(values, t_s)`` alone: a recorder that stamps the frames of one
    serial read alike gives equal stamps, and there numpy divides by a zero step — inf and
    NaN at the stamp and its neighbours, which an IMU lever-arm correction then spreads
    through everything integrated after it. Samples sharing a stamp are one sample here,
    their mean, and each gets that sample's derivative. With distinct stamps this is
    ``np.gradient`` exactly. Fewer than two distinct stamps: zeros.
    """
    values = np.asarray(values, dtype=np.float64)
    stamps, which = np.unique(t_s, return_inverse=True)
    if len(stamps) < 2:
        return np.zeros_like(values)
    if len(stamps) == len(t_s):
        out: F64 = np.gradient(values, t_s, axis=0)
        return out
    sums = np.zeros((len(stamps), *values.shape[1:]))
    np.add.at(sums, which, values)
    counts = np.bincount(which).reshape(-1, *([1] * (values.ndim - 1)))
    derivative: F64 = np.gradient(sums / counts, stamps, axis=0)[which]
    return derivative


def strided_index(n: int, points: int) -> npt.NDArray[np.intp]:
    """Indices of at most about ``points`` (+1) of ``n`` samples, evenly strided from the
    first, the last always kept: every sample when ``n ≤ points``. What a plot or a stored
    curve needs of a long series (the report's display, the tune sidecar's compass curves);
    the numbers computed from the series use all of it."""
    if points < 1:
        raise ValueError(f"points must be at least 1, not {points}")
    if n <= points:
        return np.arange(n, dtype=np.intp)
    idx = np.arange(0, n, math.ceil(n / points), dtype=np.intp)
    return idx if idx[-1] == n - 1 else np.append(idx, np.intp(n - 1))
