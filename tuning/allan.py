"""IMU noise from the Allan deviation of static segments (issue 14, item 4).

On a record where the vehicle does not move (on the ground, engine on or off) the
accelerometers measure gravity plus their errors and the gyros measure their errors only, so
the overlapping Allan deviation σ(τ) of each axis shows the IMU's noise terms directly
(IEEE Std 952, NIST SP 1065):

* white noise (velocity / angle random walk) of density ``N`` on the slope −½:
  σ(τ) = N/√τ, read on the line of slope −½ at τ = 1 s. ``N`` is in (m/s²)/√Hz for the
  accelerometers and (rad/s)/√Hz for the gyros; the per-sample 1σ at the IMU's rate ``fs`` is
  σ = N·√fs;
* bias random walk (rate random walk) of density ``K`` on the slope +½: σ(τ) = K·√(τ/3),
  read on that line at τ = 3 s (where σ = K). ``K`` is in (m/s²)/√s, resp. (rad/s)/√s —
  the simulator's ``imu.*_bias_walk_*`` densities;
* bias instability ``B`` at the flat minimum of the curve: B = σ_min/0.664 (flicker noise).
  The minimum is *not* the random walk.

Each fit uses only the part of the curve where its slope holds: the τ range is chosen from
the data, where the curve's local slope is within a tolerance of the line's and every point
agrees with the fitted line inside its own interval. That keeps the short-τ end, bent by
vibration (a rotor's 22 Hz sinusoid falls as 1/τ), out of the white-noise fit.

Confidence intervals are allantools': the equivalent degrees of freedom of the overlapping
ADEV at each τ by Greenhall's algorithm (``allantools.edf_greenhall``, the power-law noise
type at each τ identified from the curve's local slope) and the χ² interval
``allantools.confidence_interval`` at 95 %. A fitted coefficient takes that interval about
the fitted value, with the effective edf of the edf-weighted fit taken as if its points were
fully correlated (the overlapping estimates at neighbouring τ nearly are): never narrower
than the fit's true interval.

Frames and units: the IMU's body FRD axes as they come in
:class:`~nav_tune.estimation.ImuColumns` (specific force m/s², rate rad/s, time float s);
every value per axis x, y, z. :func:`analyse_imu` returns an :class:`AllanResult` (curves and
:class:`~nav_tune.tuning.parameter.Parameter` values, method ``"allan"``);
:func:`process_noise` maps it to the filter's ``[process]`` keys.
"""

from __future__ import annotations

import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Final

import allantools  # type: ignore[import-untyped]
import numpy as np
import numpy.typing as npt

from nav_tune.estimation import ImuColumns
from nav_tune.log import Log
from nav_tune.replay.config import FilterConfig, ProcessNoise
from nav_tune.replay.driver import replay_inputs
from nav_tune.tuning.likelihood import Z95
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.space import Prior

logger = logging.getLogger(__name__)

F64 = npt.NDArray[np.float64]

AXES: Final = ("x", "y", "z")
CI_LEVEL: Final = 0.95
BIAS_INSTABILITY_FACTOR: Final = 0.664  # σ_min = 0.664·B for flicker frequency noise
WHITE_READ_TAU_S: Final = 1.0
WALK_READ_TAU_S: Final = 3.0

# Units of the values (the curve, N, K, B) per sensor.
_CURVE_UNIT: Final = {"accel": "m/s^2", "gyro": "rad/s"}
_DENSITY_UNIT: Final = {"accel": "m/s^2/sqrt(Hz)", "gyro": "rad/s/sqrt(Hz)"}
_WALK_UNIT: Final = {"accel": "m/s^2/sqrt(s)", "gyro": "rad/s/sqrt(s)"}
_SIGMA_NAME: Final = {"accel": "accel_sigma_mps2", "gyro": "gyro_sigma_radps"}


# ----------------------------------------------------------------------------- segments


@dataclass(frozen=True)
class StaticSegment:
    """A time range of the IMU record in which the vehicle was still: ``[t0_s, t1_s]``,
    seconds on the :class:`~nav_tune.estimation.ImuColumns` clock (float s from the log
    start)."""

    t0_s: float
    t1_s: float

    @property
    def duration_s(self) -> float:
        return self.t1_s - self.t0_s


def _window_index(t_s: F64, window_s: float) -> tuple[npt.NDArray[np.int64], int]:
    """Each sample's window number (consecutive windows of ``window_s``; a new window after
    a gap of more than 5 sample periods, so that no window spans missing data)."""
    dt = np.diff(t_s)
    period = float(np.median(dt)) if len(dt) else window_s
    gap = np.concatenate([[False], dt > 5.0 * period])
    # Windows restart at each gap: index by (segment between gaps, time in it).
    piece = np.cumsum(gap)
    starts = t_s[np.concatenate([[0], np.flatnonzero(gap)])]
    local = np.floor((t_s - starts[piece]) / window_s).astype(np.int64)
    key = piece.astype(np.int64) * (1 + int(local.max(initial=0))) + local
    _, index = np.unique(key, return_inverse=True)
    return index.astype(np.int64), int(index.max(initial=-1)) + 1


def find_static_segments(
    imu: ImuColumns,
    *,
    min_duration_s: float = 30.0,
    window_s: float = 1.0,
    gyro_std_radps: float = 0.05,
    accel_norm_std_mps2: float = 1.0,
    accel_mean_tol_mps2: float = 0.3,
    gyro_mean_tol_radps: float = 0.02,
    gravity_tol_mps2: float = 0.15,
) -> tuple[StaticSegment, ...]:
    """The static segments of an IMU record, longest first.

    The record is cut into windows of ``window_s``. A window is *quiet* when the scatter
    (standard deviation) of every gyro axis is below ``gyro_std_radps`` and that of the
    specific-force magnitude |f| below ``accel_norm_std_mps2`` (defaults loose enough for a
    rotor's vibration), its mean |f| is within ``gravity_tol_mps2`` of one g as the IMU
    reads it and its mean rate within ``gyro_mean_tol_radps`` of the gyro bias (both the
    medians over the windows quiet by scatter: a steady acceleration or turn is quiet too).
    Consecutive quiet windows form one segment as long as each window's mean specific force (vector, body FRD) stays within ``accel_mean_tol_mps2`` of the
    segment's mean so far and its mean rate within ``gyro_mean_tol_radps``: a smooth
    take-off or acceleration, quiet within each window, ends the segment. A gap in the
    samples ends it too. Segments shorter than ``min_duration_s`` are dropped.

    From the IMU alone a perfectly steady hover or a constant-velocity leg cannot be told from
    rest; on a real vehicle the scatter tells them apart, in a simulation it may not.
    """
    t = np.asarray(imu.t_s, dtype=np.float64)
    if len(t) < 2:
        return ()
    index, n_win = _window_index(t, window_s)
    count = np.bincount(index, minlength=n_win).astype(np.float64)

    def stats(x: F64) -> tuple[F64, F64]:
        s1 = np.bincount(index, weights=x, minlength=n_win)
        s2 = np.bincount(index, weights=x * x, minlength=n_win)
        mean = s1 / count
        return mean, np.sqrt(np.maximum(s2 / count - mean * mean, 0.0))

    accel = [np.asarray(a, dtype=np.float64) for a in imu.accel]
    gyro = [np.asarray(g, dtype=np.float64) for g in imu.gyro]
    a_mean = np.stack([stats(a)[0] for a in accel], axis=1)
    g_stats = [stats(g) for g in gyro]
    g_mean = np.stack([m for m, _ in g_stats], axis=1)
    g_std = np.stack([s for _, s in g_stats], axis=1).max(axis=1)
    _, f_std = stats(np.sqrt(accel[0] ** 2 + accel[1] ** 2 + accel[2] ** 2))
    quiet = (count >= 10) & (g_std < gyro_std_radps) & (f_std < accel_norm_std_mps2)
    # At rest |f| is one g as this IMU reads it (its biases included) and the mean rate is
    # the gyro bias: the medians over the quiet windows. A steady acceleration at constant
    # attitude is quiet but off by about a²/2g, a steady turn by its rate.
    f_mean = np.linalg.norm(a_mean, axis=1)
    if quiet.any():
        g_ref = np.median(g_mean[quiet], axis=0)
        quiet &= np.abs(f_mean - float(np.median(f_mean[quiet]))) <= gravity_tol_mps2
        quiet &= np.linalg.norm(g_mean - g_ref, axis=1) <= gyro_mean_tol_radps
    t_first = np.full(n_win, np.inf)
    np.minimum.at(t_first, index, t)
    t_last = np.full(n_win, -np.inf)
    np.maximum.at(t_last, index, t)
    period = float(np.median(np.diff(t)))

    segments: list[StaticSegment] = []
    start: int | None = None
    a_sum = np.zeros(3)
    g_sum = np.zeros(3)
    n_in = 0

    def close(last: int) -> None:
        if start is not None:
            segments.append(StaticSegment(float(t_first[start]), float(t_last[last])))

    for w in range(n_win):
        joins = (
            start is not None
            and quiet[w]
            and t_first[w] - t_last[w - 1] <= 5.0 * period
            and np.linalg.norm(a_mean[w] - a_sum / n_in) <= accel_mean_tol_mps2
            and np.linalg.norm(g_mean[w] - g_sum / n_in) <= gyro_mean_tol_radps
        )
        if joins:
            a_sum += a_mean[w]
            g_sum += g_mean[w]
            n_in += 1
            continue
        close(w - 1)
        start = w if quiet[w] else None
        a_sum, g_sum, n_in = a_mean[w].copy(), g_mean[w].copy(), 1
    close(n_win - 1)
    kept = [s for s in segments if s.duration_s >= min_duration_s]
    return tuple(sorted(kept, key=lambda s: -s.duration_s))


# ----------------------------------------------------------------------------- curves


@dataclass(frozen=True)
class AllanCurve:
    """The overlapping Allan deviation of one IMU axis, and the fit ranges read off it.

    ``tau_s`` (s), ``adev`` and its 95 % interval ``lo``/``hi`` in the sensor's unit
    (``unit``: m/s² or rad/s), ``edf`` the equivalent degrees of freedom of each point
    (Greenhall), ``alpha`` the power-law noise type assumed at each point (the exponent of
    the rate's power spectral density: 0 white, −1 flicker, −2 random walk; identified from
    the local slope, see :func:`allan_curve`). ``white_fit_s`` and ``walk_fit_s`` are the τ
    ranges the −½ and +½ lines were fitted on (None: no such range); ``minimum_tau_s`` is
    where the curve is lowest."""

    sensor: str
    axis: str
    unit: str
    tau_s: F64
    adev: F64
    lo: F64
    hi: F64
    edf: F64
    alpha: npt.NDArray[np.int64]
    white_fit_s: tuple[float, float] | None = None
    walk_fit_s: tuple[float, float] | None = None
    minimum_tau_s: float = math.nan


def _averaging_factors(n: int, per_decade: int) -> npt.NDArray[np.int64]:
    """Averaging factors m (τ = m/fs), ``per_decade`` per decade, up to n/5: beyond that an
    overlapping ADEV has too few degrees of freedom to read."""
    m_max = max(1, n // 5)
    m = np.unique(
        np.round(np.logspace(0, math.log10(m_max), 1 + int(per_decade * math.log10(m_max) + 0.5)))
    )
    return m[m >= 1].astype(np.int64)


def _local_slope(log_tau: F64, log_dev: F64, half_width: int) -> F64:
    """Least-squares slope of log σ on log τ over ±``half_width`` neighbouring points."""
    n = len(log_tau)
    slope = np.zeros(n)
    for i in range(n):
        lo, hi = max(0, i - half_width), min(n, i + half_width + 1)
        if hi - lo < 2:
            slope[i] = math.nan
            continue
        x, y = log_tau[lo:hi], log_dev[lo:hi]
        xc = x - x.mean()
        slope[i] = float(np.dot(xc, y - y.mean()) / np.dot(xc, xc))
    return slope


def _edf(alpha: int, m: int, n_phase: int) -> float:
    """allantools' equivalent degrees of freedom of the overlapping ADEV (Greenhall's
    algorithm; its simple formula where Greenhall's has no case)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            edf = float(
                allantools.edf_greenhall(
                    alpha=alpha, d=2, m=int(m), N=n_phase, overlapping=True, modified=False
                )
            )
    except (NotImplementedError, AssertionError, ZeroDivisionError, ValueError):
        edf = float(allantools.edf_simple(n_phase, int(m), alpha))
    return edf if math.isfinite(edf) and edf > 0 else 1.0


def _interval(value: float, edf: float) -> tuple[float, float]:
    lo, hi = allantools.confidence_interval(value, edf, ci=CI_LEVEL)
    return float(lo), float(hi)


def allan_curve(
    samples: npt.ArrayLike, rate_hz: float, *, sensor: str = "gyro", axis: str = "x",
    per_decade: int = 12,
) -> AllanCurve:  # fmt: skip
    """The overlapping Allan deviation of one axis of rate (rad/s) or specific force
    (m/s²) sampled at ``rate_hz``, with allantools' 95 % intervals.

    The samples are handed to ``allantools.oadev`` as ``data_type="freq"`` (the quantity
    whose stability is measured; allantools integrates it to "phase", here angle or
    velocity), so σ(τ) comes out in the samples' own unit. τ runs from one sample to a
    fifth of the record, ``per_decade`` values per decade; the noise type at each τ, which
    Greenhall's edf needs, comes from the curve's local slope (allantools' lag-1
    autocorrelation identification is a Python loop over the samples, too slow for hours
    of data, and has nothing to work on beyond a thirtieth of the record)."""
    y = np.asarray(samples, dtype=np.float64)
    m = _averaging_factors(len(y), per_decade)
    tau, dev, _, _ = allantools.oadev(y, rate=rate_hz, data_type="freq", taus=m / rate_hz)
    tau = np.asarray(tau, dtype=np.float64)
    dev = np.asarray(dev, dtype=np.float64)
    ok = np.isfinite(dev) & (dev > 0)
    tau, dev = tau[ok], dev[ok]
    slope = _local_slope(np.log(tau), np.log(dev), 2)
    # Noise type from the local slope μ of σ(τ) ∝ τ^μ: α = −2μ − 1. Before the curve's
    # minimum it falls: white or flicker noise (a vibration's bumps, however they tilt the
    # local slope, are neither a random walk nor worth the many degrees of freedom of white
    # phase noise, α = +1, so they count as white). After it the curve rises: flicker or
    # random walk, and the dominant type can only get redder as τ grows, so that a noisy
    # slope at long τ cannot claim many degrees of freedom there.
    raw = np.round(-2.0 * np.nan_to_num(slope, nan=-0.5) - 1.0)
    k_min = int(np.argmin(dev))
    alpha = np.concatenate(
        [np.clip(raw[: k_min + 1], -1, 0), np.minimum.accumulate(np.clip(raw[k_min + 1 :], -2, -1))]
    ).astype(np.int64)
    n_phase = len(y) + 1
    mj = np.round(tau * rate_hz).astype(np.int64)
    edf = np.array([_edf(int(a), int(k), n_phase) for a, k in zip(alpha, mj, strict=True)])
    bounds = np.array([_interval(float(d), float(e)) for d, e in zip(dev, edf, strict=True)])
    return AllanCurve(
        sensor, axis, _CURVE_UNIT.get(sensor, ""), tau, dev, bounds[:, 0], bounds[:, 1],
        edf, alpha,
    )  # fmt: skip


@dataclass(frozen=True)
class _LineFit:
    coefficient: float  # N (slope −½) or K (slope +½)
    edf: float  # effective, as if the range's points were fully correlated
    tau_range_s: tuple[float, float]


def _runs(mask: npt.NDArray[np.bool_]) -> list[tuple[int, int]]:
    """The ``[start, stop)`` index ranges where ``mask`` holds."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(
        zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True)
    )


@dataclass(frozen=True)
class _Points:
    """The points a line is fitted to: τ, σ, its 95 % bounds and edf."""

    tau: F64
    dev: F64
    lo: F64
    hi: F64
    edf: F64


def _fit_line(
    points: _Points, candidates: npt.NDArray[np.bool_], *, exponent: float, scale: float,
    min_points: int,
) -> _LineFit | None:  # fmt: skip
    """Fit log σ = log(c/scale) + exponent·log τ, weighted by edf, on the longest run (in
    log τ) of ``candidates``, and trim the run from the end nearer the worst misfit while any
    point's own 95 % interval excludes the line: where another noise term bends the curve
    (vibration at short τ, a random walk at long τ) the line does not hold. ``c`` is
    returned."""
    tau, dev, lo_dev, hi_dev, edf = points.tau, points.dev, points.lo, points.hi, points.edf
    runs = [r for r in _runs(candidates) if r[1] - r[0] >= min_points]
    if not runs:
        return None
    log_tau = np.log(tau)
    lo, hi = max(runs, key=lambda r: (log_tau[r[1] - 1] - log_tau[r[0]], -r[0]))
    z = np.log(dev) - exponent * log_tau  # log(c/scale) at every point

    def level(i: int, j: int) -> float:
        w = edf[i:j]
        return float(np.dot(w, z[i:j]) / w.sum())

    def misfit(k: int, line: float) -> float:
        """How far point k lies outside its interval about the line (0: inside), in log σ."""
        return max(math.log(lo_dev[k] / line), math.log(line / hi_dev[k]), 0.0)

    while hi - lo >= min_points:
        c = level(lo, hi)
        bad = [misfit(k, math.exp(c + exponent * log_tau[k])) for k in range(lo, hi)]
        if not any(bad):
            w = edf[lo:hi] / edf[lo:hi].sum()
            # sd(log σ_i) ≈ 1/√(2·edf_i); a weighted mean of fully correlated points has the
            # weighted mean of their sd: an edf no larger than the mean's true one.
            edf_fit = 1.0 / float(np.dot(w, 1.0 / np.sqrt(edf[lo:hi]))) ** 2
            return _LineFit(math.exp(c) * scale, edf_fit, (float(tau[lo]), float(tau[hi - 1])))
        # Drop the end nearer the worst misfit (the ends are where another term takes over).
        worst = int(np.argmax(bad))
        if worst < (hi - lo) / 2:
            lo += 1
        else:
            hi -= 1
    return None


# ----------------------------------------------------------------------------- analysis


@dataclass(frozen=True)
class AllanResult:
    """What the Allan analysis of one IMU record found.

    ``segment`` is the static segment analysed (None: none, and ``reason`` says why);
    ``segments`` all static segments found (longest first; empty when the caller gave the
    range); ``rate_hz`` the IMU rate measured on the segment; ``curves`` the six Allan curves
    (accel x, y, z, gyro x, y, z, body FRD); ``parameters`` by name:

    * ``accel_noise_density`` ((m/s²)/√Hz), ``gyro_noise_density`` ((rad/s)/√Hz): N per axis;
    * ``accel_sigma_mps2``, ``gyro_sigma_radps``: the per-sample 1σ at ``rate_hz``, N·√fs;
    * ``accel_bias_rw`` ((m/s²)/√s), ``gyro_bias_rw`` ((rad/s)/√s): K per axis;
    * ``accel_bias_instability_mps2``, ``gyro_bias_instability_radps``: B per axis.
    """

    segment: StaticSegment | None
    segments: tuple[StaticSegment, ...]
    rate_hz: float
    curves: tuple[AllanCurve, ...] = ()
    parameters: dict[str, Parameter] = field(default_factory=dict)
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.segment is not None and bool(self.parameters)

    def curve(self, sensor: str, axis: str) -> AllanCurve:
        for c in self.curves:
            if c.sensor == sensor and c.axis == axis:
                return c
        raise KeyError(f"no Allan curve for {sensor} {axis}")


@dataclass(frozen=True)
class _AxisFit:
    white: _LineFit | None
    walk: _LineFit | None
    walk_upper: float  # K bound: the +½ line below the longest τ point's upper bound
    minimum: tuple[float, float, float, bool]  # τ, σ, edf, interior (a real minimum)


def _less(dev: F64, variance: F64) -> tuple[F64, F64, npt.NDArray[np.bool_]]:
    """σ with ``variance`` taken out where that leaves at least half of σ² (elsewhere σ
    itself), the factor that scales its interval, and where it was taken out."""
    rest = dev**2 - variance
    ok = rest >= 0.5 * dev**2
    out = np.sqrt(np.where(ok, rest, dev**2))
    return out, out / dev, ok


def _fit_axis(
    curve: AllanCurve, tol: float, walk_tol: float, min_points: int, rounds: int = 3
) -> _AxisFit:
    """The −½ line (white noise), the +½ line (random walk) and the minimum of one curve.

    The −½ line is fitted where the local slope is within ``tol`` of −½, at τ up to the
    curve's minimum; the +½ line where it is within ``walk_tol`` of +½ (wider: at long τ the
    curve has few degrees of freedom), beyond the minimum. Each line is fitted on the curve
    less the other's variance (σ² − K²τ/3 for the white noise, σ² − N²/τ for the random
    walk), where that leaves at least half of σ², alternately for ``rounds`` rounds: so
    that neither biases the other where the two are comparable."""
    tau, dev = curve.tau_s, curve.adev
    log_tau = np.log(tau)
    k_min = int(np.argmin(dev))
    idx = np.arange(len(dev))
    white: _LineFit | None = None
    walk: _LineFit | None = None
    for _ in range(rounds):
        k = walk.coefficient if walk else 0.0
        w_dev, w_f, w_ok = _less(dev, k**2 * tau / 3.0)
        w_slope = _local_slope(log_tau, np.log(w_dev), 2)
        white = _fit_line(
            _Points(tau, w_dev, curve.lo * w_f, curve.hi * w_f, curve.edf),
            w_ok & (np.abs(w_slope + 0.5) <= tol) & (idx <= k_min),
            exponent=-0.5, scale=math.sqrt(WHITE_READ_TAU_S), min_points=min_points,
        )  # fmt: skip
        n = white.coefficient / math.sqrt(WHITE_READ_TAU_S) if white else 0.0
        r_dev, r_f, r_ok = _less(dev, n**2 / tau)
        r_slope = _local_slope(log_tau, np.log(r_dev), 2)
        walk = _fit_line(
            _Points(tau, r_dev, curve.lo * r_f, curve.hi * r_f, curve.edf),
            r_ok & (np.abs(r_slope - 0.5) <= walk_tol) & (idx >= k_min),
            exponent=0.5, scale=math.sqrt(3.0), min_points=min_points,
        )  # fmt: skip
        if walk is None:
            break
    # Every noise term adds to σ², so K·√(τ/3) ≤ σ(τ): the longest τ's upper bound bounds K.
    walk_upper = float(curve.hi[-1] * math.sqrt(3.0 / tau[-1]))
    interior = 0 < k_min < len(dev) - 1 and (white is None or tau[k_min] > white.tau_range_s[1])
    minimum = (float(tau[k_min]), float(dev[k_min]), float(curve.edf[k_min]), interior)
    return _AxisFit(white, walk, walk_upper, minimum)


def _priors(process: ProcessNoise) -> dict[str, tuple[float, float, float]]:
    """Per-axis priors (body x, y, z) from the filter's process noise: accel N from
    ``accel_var_m2ps3`` (north/east onto x/y, down onto z), gyro N = 2·√quat_var_ps, K from
    the bias variances."""
    av = process.accel_var_m2ps3
    gn = 2.0 * math.sqrt(process.quat_var_ps)
    ka = math.sqrt(process.accel_bias_var_m2ps5)
    kg = math.sqrt(process.gyro_bias_var_rad2ps3)
    return {
        "accel_noise_density": (math.sqrt(av[0]), math.sqrt(av[1]), math.sqrt(av[2])),
        "gyro_noise_density": (gn, gn, gn),
        "accel_bias_rw": (ka, ka, ka),
        "gyro_bias_rw": (kg, kg, kg),
    }


def _record_needed_s(n: float, k: float, sigma_min: float) -> float:
    """About how long a static record must be for the +½ slope of density ``k`` to show
    clearly: the random-walk line must rise to twice the white line and the minimum by a τ
    that is still a fifth of the record."""
    if not (k > 0 and math.isfinite(k)):
        return math.inf
    tau_white = 3.0 * math.sqrt(12.0) * n / k if n > 0 else 0.0  # K√(τ/3) = 2N/√τ, ×3
    tau_flat = 3.0 * 12.0 * (sigma_min / k) ** 2  # K√(τ/3) = 2σ_min, ×3
    return 5.0 * max(tau_white, tau_flat)


def _sensor_parameters(
    sensor: str, fits: Sequence[_AxisFit], *, rate_hz: float,
    priors: dict[str, tuple[float, float, float]], duration_s: float,
) -> list[Parameter]:  # fmt: skip
    density_name = f"{sensor}_noise_density"
    walk_name = f"{sensor}_bias_rw"
    n_val: list[float] = []
    n_ci: list[tuple[float, float]] = []
    n_exc: list[bool] = []
    n_notes: list[str] = []
    for axis, f, prior in zip(AXES, fits, priors[density_name], strict=True):
        if f.white is None:
            n_val.append(prior)
            n_ci.append((math.nan, math.nan))
            n_exc.append(False)
            n_notes.append(f"{axis}: no range of slope −½ (white noise hidden, e.g. by vibration)")
        else:
            n_val.append(f.white.coefficient)
            n_ci.append(_interval(f.white.coefficient, f.white.edf))
            n_exc.append(True)
            lo, hi = f.white.tau_range_s
            n_notes.append(f"{axis}: −½ line fitted on τ = {lo:.3g}…{hi:.3g} s")
    sq = math.sqrt(rate_hz)
    out = [
        Parameter(
            density_name, "", _DENSITY_UNIT[sensor], tuple(n_val), tuple(n_ci), tuple(n_exc),
            "allan", priors[density_name], "; ".join(n_notes),
        ),
        Parameter(
            _SIGMA_NAME[sensor], "", _CURVE_UNIT[sensor], tuple(v * sq for v in n_val),
            tuple((lo * sq, hi * sq) for lo, hi in n_ci), tuple(n_exc), "allan",
            tuple(p * sq for p in priors[density_name]),
            f"per-sample 1σ at {rate_hz:.6g} Hz: the white-noise density × √fs",
        ),
    ]  # fmt: skip
    k_val: list[float] = []
    k_ci: list[tuple[float, float]] = []
    k_exc: list[bool] = []
    k_notes: list[str] = []
    for axis, f, prior, nv in zip(AXES, fits, priors[walk_name], n_val, strict=True):
        if f.walk is not None:
            k_val.append(f.walk.coefficient)
            k_ci.append(_interval(f.walk.coefficient, f.walk.edf))
            k_exc.append(True)
            lo, hi = f.walk.tau_range_s
            k_notes.append(f"{axis}: +½ line fitted on τ = {lo:.3g}…{hi:.3g} s, read at 3 s")
        else:
            k_val.append(prior)
            k_ci.append((0.0, f.walk_upper))
            k_exc.append(False)
            guess = prior if 0 < prior < f.walk_upper else f.walk_upper
            need = _record_needed_s(nv, guess, f.minimum[1])
            if need <= duration_s:  # the bound is loose: K may be far below it
                longer = f"longer than this one ({duration_s:.0f} s)"
            else:
                longer = f"of {'at least' if guess == f.walk_upper else 'about'} {need:.0f} s"
            beyond = ", above that bound," if prior > f.walk_upper else ""
            k_notes.append(
                f"{axis}: no +½ slope in the {duration_s:.0f} s static record: K ≤ "
                f"{f.walk_upper:.3g} {_WALK_UNIT[sensor]} (the prior{beyond} is kept); a "
                f"static record {longer} would show it"
            )
    out.append(
        Parameter(
            walk_name, "", _WALK_UNIT[sensor], tuple(k_val), tuple(k_ci), tuple(k_exc), "allan",
            priors[walk_name], "; ".join(k_notes),
        )
    )  # fmt: skip
    b_val: list[float] = []
    b_ci: list[tuple[float, float]] = []
    b_exc: list[bool] = []
    b_notes: list[str] = []
    for axis, f, nv in zip(AXES, fits, n_val, strict=True):
        tau_min, s_min, edf_min, interior = f.minimum
        lo, hi = _interval(s_min, edf_min)
        crossing = math.nan
        if f.white is not None and f.walk is not None:
            crossing = math.sqrt(nv**2 / tau_min + f.walk.coefficient**2 * tau_min / 3.0)
        if lo <= crossing <= hi:
            b_val.append(0.0)
            b_ci.append((0.0, hi / BIAS_INSTABILITY_FACTOR))
            b_exc.append(False)
            b_notes.append(
                f"{axis}: the minimum (σ = {s_min:.3g} at τ = {tau_min:.3g} s) is where the "
                "white-noise and random-walk lines cross: no flicker floor resolved (upper bound)"
            )
        elif interior:
            b_val.append(s_min / BIAS_INSTABILITY_FACTOR)
            b_ci.append((lo / BIAS_INSTABILITY_FACTOR, hi / BIAS_INSTABILITY_FACTOR))
            b_exc.append(True)
            b_notes.append(f"{axis}: minimum σ = {s_min:.3g} at τ = {tau_min:.3g} s")
        else:
            b_val.append(0.0)
            b_ci.append((0.0, hi / BIAS_INSTABILITY_FACTOR))
            b_exc.append(False)
            b_notes.append(f"{axis}: the curve has no minimum inside the record (upper bound)")
    out.append(
        Parameter(
            f"{sensor}_bias_instability_{'mps2' if sensor == 'accel' else 'radps'}", "",
            _CURVE_UNIT[sensor], tuple(b_val), tuple(b_ci), tuple(b_exc), "allan",
            (0.0, 0.0, 0.0),
            "B = σ_min/0.664 at the curve's minimum; the filter models no flicker term "
            "(prior 0); " + "; ".join(b_notes),
        )
    )  # fmt: skip
    return out


def analyse_imu(
    imu: ImuColumns,
    *,
    segment: tuple[float, float] | None = None,
    process: ProcessNoise | None = None,
    min_duration_s: float = 30.0,
    slope_tol: float = 0.1,
    walk_slope_tol: float = 0.2,
    min_points: int = 4,
    per_decade: int = 12,
) -> AllanResult:
    """The Allan analysis of an IMU record (body FRD; specific force m/s², rate rad/s).

    ``segment``: the static time range ``(t0_s, t1_s)`` on ``imu.t_s`` to analyse; None:
    found by :func:`find_static_segments` (at least ``min_duration_s``) and the longest
    one analysed. ``process``: the filter's process noise the priors come from (an
    unexcited parameter keeps its prior; default :class:`ProcessNoise`'s). ``slope_tol``,
    ``walk_slope_tol``: how far the local slope may be from −½, +½ for a point to enter the
    white-noise, random-walk fit; ``min_points``:
    the fewest points of a fit range; ``per_decade``: τ values per decade.

    No static segment (or one with too few samples) is not an error: the result has no
    parameters and ``reason`` says why.
    """
    priors = _priors(process if process is not None else ProcessNoise())
    t = np.asarray(imu.t_s, dtype=np.float64)
    found: tuple[StaticSegment, ...] = ()
    if segment is None:
        found = find_static_segments(imu, min_duration_s=min_duration_s)
        if not found:
            span = float(t[-1] - t[0]) if len(t) > 1 else 0.0
            return AllanResult(
                None, (), math.nan,
                reason=f"no static segment of at least {min_duration_s:g} s in the "
                f"{span:.0f} s IMU record (the vehicle never rested that long)",
            )  # fmt: skip
        chosen = found[0]
        if len(found) > 1:
            logger.info(
                "Allan: %d static segments; analysing the longest, %.1f–%.1f s",
                len(found), chosen.t0_s, chosen.t1_s,
            )  # fmt: skip
    else:
        chosen = StaticSegment(float(segment[0]), float(segment[1]))
    inside = (t >= chosen.t0_s) & (t <= chosen.t1_s)
    n = int(inside.sum())
    if n < 50:
        return AllanResult(
            chosen, found, math.nan,
            reason=f"the segment {chosen.t0_s:.1f}–{chosen.t1_s:.1f} s holds {n} IMU samples, "
            "too few for an Allan deviation",
        )  # fmt: skip
    rate_hz = 1.0 / float(np.median(np.diff(t[inside])))
    duration = n / rate_hz
    curves: list[AllanCurve] = []
    params: list[Parameter] = []
    for sensor, cols in (("accel", imu.accel), ("gyro", imu.gyro)):
        sensor_curves = [
            allan_curve(
                np.asarray(c)[inside], rate_hz, sensor=sensor, axis=a, per_decade=per_decade
            )
            for a, c in zip(AXES, cols, strict=True)
        ]
        fits = [_fit_axis(c, slope_tol, walk_slope_tol, min_points) for c in sensor_curves]
        curves += [
            AllanCurve(
                c.sensor, c.axis, c.unit, c.tau_s, c.adev, c.lo, c.hi, c.edf, c.alpha,
                f.white.tau_range_s if f.white else None,
                f.walk.tau_range_s if f.walk else None, f.minimum[0],
            )
            for c, f in zip(sensor_curves, fits, strict=True)
        ]  # fmt: skip
        params += _sensor_parameters(
            sensor, fits, rate_hz=rate_hz, priors=priors, duration_s=duration
        )
    return AllanResult(chosen, found, rate_hz, tuple(curves), {p.name: p for p in params})


def analyse_log(
    log_: Log,
    config: FilterConfig | None = None,
    *,
    segment: tuple[float, float] | None = None,
    min_duration_s: float = 30.0,
) -> AllanResult:
    """:func:`analyse_imu` on a log's IMU stream, as the replay reads it (``config``'s IMU
    stream and time source; seconds from the log start), priors from ``config.process``."""
    cfg = config if config is not None else FilterConfig()
    imu = replay_inputs(log_, cfg).imu
    return analyse_imu(imu, segment=segment, process=cfg.process, min_duration_s=min_duration_s)


# ----------------------------------------------------------------------------- configuration


def _mean_sq(
    values: Sequence[float], ci: Sequence[tuple[float, float]], scale: float
) -> tuple[float, tuple[float, float]]:
    """scale·mean(v²) and the interval scale·mean(lo²)…scale·mean(hi²) (conservative: as if
    the axes' errors were fully correlated)."""
    v = scale * float(np.mean(np.square(values)))
    lo = scale * float(np.mean(np.square([c[0] for c in ci])))
    hi = scale * float(np.mean(np.square([c[1] for c in ci])))
    return v, (lo, hi)


def process_noise(result: AllanResult, process: ProcessNoise | None = None) -> dict[str, Parameter]:
    """The filter's ``[process]`` keys the Allan analysis determines, by dotted key, each a
    :class:`Parameter` in the key's unit (method ``"allan"``):

    * ``process.accel_var_m2ps3`` ((m/s²)²/Hz = (m/s)²/s, per NED axis): N² of the
      accelerometers. The key is on the NED velocity states while N is per body axis; a
      heading change mixes x and y, so north and east both take the mean of x's and y's N²,
      down takes z's (a vehicle near level);
    * ``process.quat_var_ps`` (1/s, one scalar): the mean over the three gyro axes of N²/4;
    * ``process.accel_bias_var_m2ps5`` ((m/s²)²/s), ``process.gyro_bias_var_rad2ps3``
      ((rad/s)²/s): the mean over the axes of K², from the excited axes only; none excited:
      the prior, unexcited.

    An axis whose N was not found counts with its prior. Intervals: the squares of the
    axes' bounds averaged (conservative). ``process`` gives the priors (default
    :class:`ProcessNoise`'s). Empty when the result has no parameters.
    """
    if not result.ok:
        return {}
    prior = process if process is not None else ProcessNoise()
    out: dict[str, Parameter] = {}
    an = result.parameters["accel_noise_density"]
    h_val, h_ci = _mean_sq(an.value[:2], an.ci95[:2], 1.0)
    d_val, d_ci = _mean_sq(an.value[2:], an.ci95[2:], 1.0)
    out["process.accel_var_m2ps3"] = Parameter(
        "accel_var_m2ps3", "process.accel_var_m2ps3", "(m/s)^2/s", (h_val, h_val, d_val),
        (h_ci, h_ci, d_ci), (all(an.excited[:2]),) * 2 + (an.excited[2],), "allan",
        prior.accel_var_m2ps3,
        "accelerometer white-noise density N²: north and east the mean of body x and y, "
        "down body z",
    )  # fmt: skip
    gn = result.parameters["gyro_noise_density"]
    q_val, q_ci = _mean_sq(gn.value, gn.ci95, 0.25)
    out["process.quat_var_ps"] = Parameter.scalar(
        "quat_var_ps", "process.quat_var_ps", "1/s", q_val, q_ci, excited=all(gn.excited),
        method="allan", prior=prior.quat_var_ps,
        note="the mean over the three gyro axes of N²/4 (one scalar in the filter)",
    )  # fmt: skip
    for sensor, key, unit, prior_value in (
        ("accel", "process.accel_bias_var_m2ps5", "(m/s^2)^2/s", prior.accel_bias_var_m2ps5),
        ("gyro", "process.gyro_bias_var_rad2ps3", "(rad/s)^2/s", prior.gyro_bias_var_rad2ps3),
    ):
        k = result.parameters[f"{sensor}_bias_rw"]
        axes = [i for i, e in enumerate(k.excited) if e]
        if axes:
            v, ci = _mean_sq([k.value[i] for i in axes], [k.ci95[i] for i in axes], 1.0)
            note = f"the mean of K² over the excited {sensor} axes " + ", ".join(
                AXES[i] for i in axes
            )
            out[key] = Parameter.scalar(
                key.split(".")[1], key, unit, v, ci, excited=True, method="allan",
                prior=prior_value, note=note,
            )  # fmt: skip
        else:
            upper = float(np.mean(np.square([c[1] for c in k.ci95])))
            out[key] = Parameter.scalar(
                key.split(".")[1], key, unit, prior_value, (0.0, upper), excited=False,
                method="allan", prior=prior_value,
                note=f"the {sensor} bias random walk did not show (no +½ slope): prior kept; "
                + k.note,
            )  # fmt: skip
    return out


# The Allan values anchor the likelihood's process noise (:func:`likelihood_priors`): the
# prior's 1σ is the Allan interval's, but not below this in log-variance (a factor 2 in
# the variance): the noise the filter must carry in flight may exceed the noise at rest
# (vibration grows with throttle; the filter's model leaves things out), and a prior
# tighter than that would hold a process noise the flight's innovations contradict.
PRIOR_SIGMA_FLOOR_U: Final = math.log(2.0)


def likelihood_priors(result: AllanResult, process: ProcessNoise | None = None) -> dict[str, Prior]:
    """The priors the Allan analysis gives the likelihood's process-noise knobs, by knob
    name (``process.accel_var_m2ps3[0]``, ``process.quat_var_ps``): the excited values of
    :func:`process_noise`, each with 1σ (log-variance) from its 95 % interval, floored at
    :data:`PRIOR_SIGMA_FLOOR_U`. Empty without a static segment: the configuration's
    values and the usual wide priors stand. A likelihood that a flight barely informs
    (a short flight: the velocity noise and the process noise trade off) then stays at
    the IMU's measured noise rather than at Table 2's, 100 times the simulator's IMU."""
    if not result.ok or result.segment is None:
        return {}
    stretch = f"{result.segment.t0_s:.1f}–{result.segment.t1_s:.1f} s"
    out: dict[str, Prior] = {}
    for key, p in process_noise(result, process).items():
        for axis, (value, (lo, hi), excited) in enumerate(
            zip(p.value, p.ci95, p.excited, strict=True)
        ):
            if not (excited and 0.0 < lo <= value <= hi):
                continue
            sigma = max(math.log(hi / lo) / (2.0 * Z95), PRIOR_SIGMA_FLOOR_U)
            name = key if p.is_scalar else f"{key}[{axis}]"
            out[name] = Prior(
                value, sigma, "allan", f"prior: the Allan deviation of the static stretch {stretch}"
            )
    return out


def config_values(
    result: AllanResult, process: ProcessNoise | None = None
) -> dict[str, float | tuple[float, ...]]:
    """``{dotted key: value}`` of :func:`process_noise` (each in its key's unit: the unit is
    in the key's name), excited or not (an unexcited key holds its prior)."""
    return {
        key: (p.value[0] if p.is_scalar else p.value)
        for key, p in process_noise(result, process).items()
    }
