"""The smoother's factor graph, built from the same inputs and configuration as the EKF replay.

Variables at keyframes k (symbols of :mod:`gtsam.symbol_shorthand`): X(k) the body→NED pose
with the centre of gravity (CG) as translation, V(k) the CG velocity (NED, m/s), B(k) the IMU
bias (accelerometer m/s², gyro rad/s, body FRD), T(k) the terrain height above the NED origin
(m, up positive; only when a range sensor gives a factor), Z(k) the barometer's offset (m,
pressure height − height above the origin; only when the barometer gives a factor).
Calibration variables, when
``[smoother]`` asks for them: L the GPS antenna lever arm (body FRD, m), O and W the GPS
position and velocity time offsets (s; the measurement was valid at its configured validity
time − the offset).

Keyframes: the first at the filter's initialisation instant (the EKF's first estimate row, so
the prior is the filter's own initialisation), then one at the validity instant (arrival −
``gps.position_latency_s``) of every GPS position measurement after it, extra ones where
``[smoother] keyframes`` asks for a minimum rate (by default every MAX_KEYFRAME_GAP_S through
a GPS outage), and a last one at the last IMU sample.

Factors:

- a prior on X(0), V(0), B(0), T(0) from the initial state and ``[init]`` 1σ (a quaternion
  element σ is half an angle σ: the rotation prior is 2·``quat_sigma`` rad);
- CombinedImuFactor between consecutive keyframes: IMU samples integrated trapezoidally (the
  samples are instantaneous; each interval uses the mean of its two end samples), the sample
  interval that contains a keyframe instant split there (the readings interpolated linearly to
  it), the specific force moved from the IMU to the CG first as the EKF's eq. 3 does
  (f − ω̇ × r − ω × (ω × r), with the EKF's gyro bias; GTSAM's body_P_sensor would leave out
  the ω̇ × r term); noise from ``[process]``: accelerometer (m/s²)²/Hz = ``accel_var_m2ps3``,
  gyro (rad/s)²/Hz = 4·``quat_var_ps`` (config.hpp puts d²/4 on each quaternion element), bias
  random walks ``accel_bias_var_m2ps5`` / ``gyro_bias_var_rad2ps3``;
- GPS position on its keyframe (lever arm, optional lever-arm calibration; with the time-offset
  calibration :func:`~nav_tune.smoother.factors.gps_position_offset_factor`, which moves the antenna back along its
  whole velocity, lever-arm rotation included);
- GPS velocity at its validity instant between keyframes a and b (interpolated velocity, the
  lever-arm term with the gyro rate there, the rotation from b back to that instant taken from
  the EKF's attitude, which is gyro integration over a fraction of a second); the measurement
  corrected by the velocity's known departure from the straight line between the keyframes
  (:class:`_Kinematics`: the IMU's acceleration integrated with the EKF's attitude), and, for
  the time-offset calibration, the antenna's acceleration as the known rate of change;
- magnetometer heading (heading only, as the filter) and sonar / radar range: every sample
  on its nearest keyframe (within half the keyframe spacing; ``[smoother]
  heading_range_samples = "nearest"``: only the sample nearest each keyframe), its rotation
  or velocity offset to the keyframe instant again from the EKF; the headings of one
  keyframe fused into one factor (:func:`_add_heading`); sonar and radar readings the EKF's
  gate rejected left out, the others corrected by the known ½a_dΔt² and mount rotation the
  factor does not model (:func:`_add_range`);
- a terrain random walk T(k−1) → T(k) with σ² = q·Δt, q = ``terrain_var_m2ps`` +
  ``terrain_var_per_speed2_s``·|v_NE|² (the EKF's horizontal speed);
- barometric height on the nearest keyframe (:func:`_add_baro`) with the offset Z(k): a
  random walk of ``baro.offset_drift_var_m2ps`` with ``offset_state``, else held constant
  (as the EKF), and a weak prior on Z(0).

GPS and range factors take the ``[smoother]`` robust kernel. Every factor is tagged with the
last keyframe it involves so the incremental solver can add the graph in keyframe order.
Initial values: the EKF replay's states at the keyframe instants (position and velocity
interpolated linearly, attitude by slerp).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import gtsam
import numpy as np
import numpy.typing as npt
from gtsam.symbol_shorthand import B, L, O, T, V, W, X, Z
from scipy.spatial.transform import Rotation, Slerp

from nav_tune import aiding
from nav_tune.aiding import AID_SOURCES, AidSource
from nav_tune.atmosphere import isa_height_m
from nav_tune.errors import NavTuneError
from nav_tune.estimation import F64, RangeColumns, ReplayInputs, ReplayResult, ScalarColumns
from nav_tune.replay.config import BaroConfig, FilterConfig, RangeConfig
from nav_tune.series import time_derivative
from nav_tune.smoother import factors
from nav_tune.smoother.config import SmootherConfig

logger = logging.getLogger(__name__)

I64 = npt.NDArray[np.int64]
INTEGRATION_VAR: Final = 1e-8  # integration covariance of the preintegration (m²/s)
MERGE_S: Final = 0.02  # keyframes closer than this to the previous one are not added (a
# very short IMU factor is nearly rigid: it makes the marginals ill-conditioned)
MAX_KEYFRAME_GAP_S: Final = 0.5  # keyframe spacing in GPS outages, s
MIN_DT_S: Final = 1e-9  # shorter IMU sub-intervals (a keyframe on a sample) are skipped
MEASUREMENT_SENSORS: Final = aiding.NAMES  # a residual record per aid source


@dataclass
class Measurements:
    """The measurement factors of one sensor, for the residual streams.

    ``factor_index`` indexes :attr:`SmootherGraph.factors`; ``t_s`` arrival and
    ``valid_t_s`` validity times (replay clock, s); ``r`` (n×d×d) the measurement
    covariance (before the robust kernel).
    """

    sensor: str
    factor_index: list[int] = field(default_factory=list)
    t_s: list[float] = field(default_factory=list)
    valid_t_s: list[float] = field(default_factory=list)
    r: list[F64] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.factor_index)


@dataclass
class SmootherGraph:
    """A built graph: its factors (each with the last keyframe it involves), initial values,
    keyframe times, the measurement factors by sensor and the calibration keys in use."""

    keyframe_t_s: F64
    factors: list[Any]
    factor_keyframe: list[int]
    initial: Any  # gtsam.Values
    measurements: dict[str, Measurements]
    has_terrain: bool
    has_baro_offset: bool
    calibration_keys: dict[str, int]
    initial_guess: ReplayResult
    timeline: Timeline

    def graph(self) -> Any:
        """All factors in one gtsam.NonlinearFactorGraph."""
        g = gtsam.NonlinearFactorGraph()
        for f in self.factors:
            g.add(f)
        return g

    def keys_of(self, k: int) -> list[int]:
        """The variables of keyframe k."""
        keys = [X(k), V(k), B(k)]
        if self.has_terrain:
            keys.append(T(k))
        if self.has_baro_offset:
            keys.append(Z(k))
        return keys


class _Builder:
    """Accumulates factors with their keyframe tags and measurement records."""

    def __init__(self) -> None:
        self.factors: list[Any] = []
        self.keyframe: list[int] = []
        self.measurements = {s: Measurements(s) for s in MEASUREMENT_SENSORS}
        self.baro_offset_m = 0.0  # the baro offset's initial value (set by _add_baro)

    def add(self, factor: Any, k: int) -> int:
        self.factors.append(factor)
        self.keyframe.append(k)
        return len(self.factors) - 1

    def measure(
        self, sensor: str, factor: Any, k: int, *, t_s: float, valid_t_s: float, r: F64
    ) -> None:
        m = self.measurements[sensor]
        m.factor_index.append(self.add(factor, k))
        m.t_s.append(t_s)
        m.valid_t_s.append(valid_t_s)
        m.r.append(r)


# --- the EKF as the initial guess -----------------------------------------------------------


@dataclass
class _Guess:
    """The EKF estimate, interpolable at any instant of its span."""

    t_s: F64
    x: F64
    slerp: Any
    result: ReplayResult

    @classmethod
    def of(cls, result: ReplayResult) -> _Guess:
        t = np.asarray(result.t_s, dtype=np.float64)
        if len(t) < 2:
            raise NavTuneError("the EKF produced fewer than two estimate rows: nothing to smooth")
        quat = result.x[:, 6:10]
        rot = Rotation.from_quat(quat[:, [1, 2, 3, 0]])
        return cls(t, np.asarray(result.x, dtype=np.float64), Slerp(t, rot), result)

    def linear(self, t: F64, columns: slice) -> F64:
        tc = np.clip(t, self.t_s[0], self.t_s[-1])
        cols = self.x[:, columns]
        return np.stack([np.interp(tc, self.t_s, cols[:, j]) for j in range(cols.shape[1])], 1)

    def rotations(self, t: F64) -> Any:
        return self.slerp(np.clip(t, self.t_s[0], self.t_s[-1]))

    def relative(self, t_from: F64, t_to: F64) -> F64:
        """R(t_from)ᵀ R(t_to) (n×3×3): the body rotation from t_from to t_to."""
        r = (self.rotations(t_from).inv() * self.rotations(t_to)).as_matrix()
        return np.asarray(r, dtype=np.float64)


# --- keyframes ------------------------------------------------------------------------------


def keyframe_times(
    inputs: ReplayInputs, config: FilterConfig, smoother: SmootherConfig, t_init: float
) -> F64:
    """Keyframe instants (s): the initialisation, the GPS position validity instants after it,
    extra ones for ``keyframe_rate_hz``, and the last IMU sample (see the module doc)."""
    t_end = float(inputs.imu.t_s[-1])
    times = [t_init]
    if config.gps.enabled:
        valid = inputs.gps_position.t_s - config.gps.position_latency_s
        for instant in valid[(valid > t_init) & (valid <= t_end)].tolist():
            if instant - times[-1] >= MERGE_S:
                times.append(instant)
    if t_end - times[-1] >= MERGE_S:
        times.append(t_end)
    t = np.asarray(times, dtype=np.float64)
    if smoother.keyframe_rate_hz is not None:
        return _densify(t, 1.0 / float(smoother.keyframe_rate_hz))
    # Through a GPS outage, keyframes every MAX_KEYFRAME_GAP_S: the magnetometer and
    # altimeter samples of the outage then attach to a keyframe near them (not all to the
    # outage's two ends, fused into over-confident factors rotated over seconds of gyro).
    # A log with no GPS at all is one outage: its reference is dead reckoning from the
    # initial state's prior, which the summary's warnings say (it once stopped here).
    return _densify(t, MAX_KEYFRAME_GAP_S)


def _densify(t: F64, max_gap_s: float) -> F64:
    """``t`` with evenly spaced instants inserted where two are more than ``max_gap_s``
    apart."""
    gaps = np.diff(t)
    extra = np.maximum(np.ceil(gaps / max_gap_s - 1e-9).astype(np.int64) - 1, 0)
    pieces = [t[:1]]
    for i, n in enumerate(extra.tolist()):
        if n:
            pieces.append(t[i] + gaps[i] * np.arange(1, n + 1) / (n + 1))
        pieces.append(t[i + 1 : i + 2])
    return np.concatenate(pieces)


def _assign(kf: F64, t: F64, nearest_only: bool) -> tuple[I64, I64]:
    """(sample index, keyframe index) of the samples to attach to keyframes: each sample
    goes to its nearest keyframe (so it lies within half the spacing to the neighbouring
    one; outside the keyframe span, within half the first / last spacing); with
    ``nearest_only`` just the sample nearest each keyframe."""
    if len(t) == 0 or len(kf) < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    j = np.clip(np.searchsorted(kf, t), 1, len(kf) - 1)
    left_closer = (t - kf[j - 1]) <= (kf[j] - t)
    k = np.where(left_closer, j - 1, j)
    inside = (t >= kf[0] - 0.5 * (kf[1] - kf[0])) & (t <= kf[-1] + 0.5 * (kf[-1] - kf[-2]))
    idx = np.flatnonzero(inside)
    if not nearest_only or len(idx) == 0:
        return idx.astype(np.int64), k[idx].astype(np.int64)
    dt = np.abs(t - kf[k])
    order = idx[np.lexsort((dt[idx], k[idx]))]
    _, first = np.unique(k[order], return_index=True)
    chosen = order[first]
    return chosen.astype(np.int64), k[chosen].astype(np.int64)


# --- IMU ------------------------------------------------------------------------------------


def imu_params(config: FilterConfig) -> Any:
    """PreintegrationCombinedParams from the filter's process noise (see the module doc)."""
    p = gtsam.PreintegrationCombinedParams.MakeSharedD(config.gravity_mps2)
    q = config.process
    p.setAccelerometerCovariance(np.diag(np.asarray(q.accel_var_m2ps3, dtype=np.float64)))
    p.setGyroscopeCovariance(np.eye(3) * 4.0 * q.quat_var_ps)
    p.setBiasAccCovariance(np.eye(3) * q.accel_bias_var_m2ps5)
    p.setBiasOmegaCovariance(np.eye(3) * q.gyro_bias_var_rad2ps3)
    p.setIntegrationCovariance(np.eye(3) * INTEGRATION_VAR)
    # No body_P_sensor: the samples are moved to the CG beforehand (with_cg_force), with the
    # Euler term GTSAM's own lever-arm correction leaves out.
    return p


@dataclass
class Timeline:
    """The IMU samples from the first to the last keyframe with the keyframe instants
    inserted (readings interpolated linearly to them), sorted by time.

    ``keyframe_point[k]`` is the point of keyframe k; ``segment[j]`` the keyframe interval
    a (kf[a] ≤ t_j < kf[a + 1]; the last point: the last interval) of point j; ``is_imu``
    marks the points that are IMU samples (a keyframe on a sample is both).
    """

    t_s: F64
    accel: F64
    gyro: F64
    is_imu: npt.NDArray[np.bool_]
    keyframe_point: I64
    segment: I64
    accel_cg: F64 = field(default_factory=lambda: np.zeros((0, 3)))

    def intervals(self) -> tuple[I64, F64, F64, F64]:
        """(segment, dt, mean CG specific force, mean gyro) of each interval between
        consecutive points (trapezoidal means); zero-length intervals dropped."""
        dt = np.diff(self.t_s)
        keep = dt > MIN_DT_S
        mean_a = 0.5 * (self.accel_cg[:-1] + self.accel_cg[1:])
        mean_g = 0.5 * (self.gyro[:-1] + self.gyro[1:])
        return self.segment[:-1][keep], dt[keep], mean_a[keep], mean_g[keep]


def imu_timeline(inputs: ReplayInputs, kf: F64) -> Timeline:
    """The :class:`Timeline` of ``inputs``' IMU between keyframes ``kf`` (``accel_cg`` is the
    raw specific force until :func:`with_cg_force` moves it to the CG)."""
    imu = inputs.imu
    # Samples that do not advance time (a recorder read returning several at once) are
    # skipped, as the filter skips them: they would make zero-length intervals.
    advancing = np.concatenate([[True], np.diff(imu.t_s) > 0])
    t = imu.t_s[advancing]
    acc = np.stack(imu.accel, axis=1)[advancing]
    gyr = np.stack(imu.gyro, axis=1)[advancing]
    inside = np.flatnonzero((t >= kf[0]) & (t <= kf[-1]))
    on_kf = np.isin(t[inside], kf)
    samples = inside[~on_kf]
    kf_acc = np.stack([np.interp(kf, t, acc[:, j]) for j in range(3)], axis=1)
    kf_gyr = np.stack([np.interp(kf, t, gyr[:, j]) for j in range(3)], axis=1)
    pt = np.concatenate([t[samples], kf])
    order = np.argsort(pt, kind="stable")
    is_kf = np.concatenate([np.zeros(len(samples), bool), np.ones(len(kf), bool)])[order]
    is_imu = np.concatenate([np.ones(len(samples), bool), np.isin(kf, t[inside])])[order]
    pt = pt[order]
    segment = np.clip(np.searchsorted(kf, pt, side="right") - 1, 0, len(kf) - 2)
    return Timeline(
        t_s=pt,
        accel=np.concatenate([acc[samples], kf_acc])[order],
        gyro=np.concatenate([gyr[samples], kf_gyr])[order],
        is_imu=is_imu,
        keyframe_point=np.flatnonzero(is_kf).astype(np.int64),
        segment=segment.astype(np.int64),
        accel_cg=np.concatenate([acc[samples], kf_acc])[order],
    )


def with_cg_force(tl: Timeline, gyro_bias: F64, r_imu: F64) -> Timeline:
    """``tl`` with ``accel_cg`` the specific force at the CG (EKF eq. 3):
    f − ω̇ × r − ω × (ω × r), ω = gyro − ``gyro_bias`` (per point), ω̇ by central
    differences. GTSAM's body_P_sensor would correct only the centripetal term ω × (ω × r);
    the Euler term ω̇ × r is as large in a pirouette's onset (3 rad/s² × 0.1 m)."""
    w = tl.gyro - gyro_bias
    w_dot = time_derivative(w, tl.t_s)
    cg = tl.accel - np.cross(w_dot, r_imu) - np.cross(w, np.cross(w, r_imu))
    return dataclasses.replace(tl, accel_cg=np.asarray(cg, dtype=np.float64))


def cumulative_trapezoid(values: F64, dt: F64) -> F64:
    """Trapezoidal integral of ``values`` (points × columns, steps ``dt``) from the first
    point to each."""
    steps = 0.5 * (values[:-1] + values[1:]) * dt[:, None]
    out: F64 = np.concatenate([np.zeros((1, values.shape[1])), np.cumsum(steps, axis=0)])
    return out


@dataclass
class _Kinematics:
    """The EKF-guess CG acceleration (NED) integrated over the timeline: the shape of the
    velocity between keyframes, which a linear interpolation of the keyframe velocities
    misses (0.1 m/s at a dash's onset, ½·jerk·¼Δt² with Δt = 0.2 s)."""

    t_s: F64
    accel: F64  # NED m/s², per point
    velocity: F64  # ∫ accel from the first point, per point

    @classmethod
    def of(cls, tl: Timeline, guess: _Guess, gravity: float) -> _Kinematics:
        f = tl.accel_cg - guess.linear(tl.t_s, slice(10, 13))
        a = np.asarray(guess.rotations(tl.t_s).apply(f), dtype=np.float64)
        a[:, 2] += gravity
        return cls(tl.t_s, a, cumulative_trapezoid(a, np.diff(tl.t_s)))

    def _at(self, values: F64, t: F64) -> F64:
        return np.stack([np.interp(t, self.t_s, values[:, j]) for j in range(3)], axis=1)

    def chord_deviation(self, t: F64, t_a: F64, t_b: F64) -> F64:
        """v(t) − [(1 − α) v(t_a) + α v(t_b)] (n×3) of the integrated acceleration."""
        alpha = ((t - t_a) / (t_b - t_a))[:, None]
        va, vb, vt = (
            self._at(self.velocity, t_a),
            self._at(self.velocity, t_b),
            self._at(self.velocity, t),
        )
        return np.asarray(vt - (1.0 - alpha) * va - alpha * vb, dtype=np.float64)

    def accel_at(self, t: F64) -> F64:
        return self._at(self.accel, t)


@dataclass
class _Context:
    """What every measurement adder reads: the inputs, both configurations, the keyframes,
    the EKF guess, the calibration keys and the guess's kinematics."""

    inputs: ReplayInputs
    config: FilterConfig
    smoother: SmootherConfig
    kf: F64
    guess: _Guess
    calib: dict[str, int]
    kin: _Kinematics


def imu_factors(timeline: Timeline, config: FilterConfig, kf: F64, bias: F64) -> list[Any]:
    """One CombinedImuFactor per keyframe interval: the timeline's samples preintegrated
    from keyframe k to k + 1 about the bias guess ``bias[k]`` (accel, gyro)."""
    params = imu_params(config)
    seg, dt, acc, gyr = timeline.intervals()
    bounds = np.searchsorted(seg, np.arange(len(kf)))  # first interval of each segment
    acc_rows, gyr_rows, dt_list = acc.tolist(), gyr.tolist(), dt.tolist()
    factors = []
    for k in range(len(kf) - 1):
        start, stop = int(bounds[k]), int(bounds[k + 1])
        pim = gtsam.PreintegratedCombinedMeasurements(
            params, gtsam.imuBias.ConstantBias(bias[k, :3], bias[k, 3:])
        )
        for i in range(start, stop):
            pim.integrateMeasurement(acc_rows[i], gyr_rows[i], dt_list[i])
        if stop == start:
            raise NavTuneError(
                f"no IMU data between keyframes at {kf[k]:.3f} s and {kf[k + 1]:.3f} s"
            )
        factors.append(gtsam.CombinedImuFactor(X(k), V(k), X(k + 1), V(k + 1), B(k), B(k + 1), pim))
    return factors


def _skew_rows(v: F64) -> F64:
    """[v]× for each row of v (n×3 → n×3×3)."""
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2], out[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    out[:, 1, 0], out[:, 2, 0], out[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return out


def imu_lever_arm_sensitivity(
    timeline: Timeline, kf: F64, bias: F64, gyro_bias: F64
) -> tuple[F64, F64]:
    """∂Δp/∂r and ∂Δv/∂r (each (K−1)×3×3, body frame of the interval's first keyframe) of
    the preintegrated IMU deltas with respect to the IMU lever arm r.

    The preintegration integrates f_cg = f − M r per interval (M = [ω̇]× + [ω]×², the
    trapezoid mean of its two points, ω = gyro − ``gyro_bias`` per point as
    :func:`with_cg_force` uses), rotated by ΔR at the start of the interval (as GTSAM does;
    checked against GTSAM in the tests): Δv' = Δv + ΔR f dt, Δp' = Δp + Δv dt + ½ΔR f dt²,
    ΔR' = ΔR Exp((ω̄ − b_g) dt) with b_g the keyframe's bias guess ``bias[k, 3:]``.
    """
    w = timeline.gyro - gyro_bias
    w_dot = time_derivative(w, timeline.t_s)
    sw = _skew_rows(w)
    m_pt = _skew_rows(w_dot) + sw @ sw
    dt_all = np.diff(timeline.t_s)
    keep = dt_all > MIN_DT_S
    m_int = (0.5 * (m_pt[:-1] + m_pt[1:]))[keep]
    seg, dt, _acc, gyr = timeline.intervals()
    d_p = np.zeros((len(kf) - 1, 3, 3))
    d_v = np.zeros((len(kf) - 1, 3, 3))
    # Exp((ω̄ − b_g) dt) of every interval at once (bit-identical to one at a time).
    steps = Rotation.from_rotvec((gyr - bias[seg, 3:]) * dt[:, None]).as_matrix()
    rot = np.eye(3)
    current = -1
    for i in range(len(dt)):
        k = int(seg[i])
        if k != current:
            rot, current = np.eye(3), k
        h = float(dt[i])
        rm = rot @ m_int[i]
        d_p[k] += d_v[k] * h - 0.5 * rm * h * h
        d_v[k] -= rm * h
        rot = rot @ steps[i]
    return d_p, d_v


# --- measurements ---------------------------------------------------------------------------


def _gps_position_cov(inputs: ReplayInputs, config: FilterConfig) -> F64:
    """Measurement covariance (n×3×3) of each GPS position (configured, or receiver σ)."""
    n = len(inputs.gps_position.t_s)
    var = np.tile(np.asarray(config.gps.position_var_m2, dtype=np.float64), (n, 1))
    return _receiver_var(var, inputs.gps_position.sigma, config)


def _receiver_var(var: F64, sigma: tuple[F64, F64, F64], config: FilterConfig) -> F64:
    if config.gps.use_receiver_sigma and len(sigma[0]) == len(var):
        s = np.stack(sigma, axis=1) * config.gps.receiver_sigma_scale
        ok = np.isfinite(s).all(axis=1) & (s > 0).all(axis=1)
        var[ok] = s[ok] ** 2
    return np.stack([np.diag(v) for v in var]) if len(var) else np.zeros((0, 3, 3))


def _gaussian(cov: F64) -> Any:
    return gtsam.noiseModel.Gaussian.Covariance(np.ascontiguousarray(cov))


def _sigma(s: float) -> Any:
    return gtsam.noiseModel.Isotropic.Sigma(1, s)


def _add_gps_position(b: _Builder, ctx: _Context, row: AidSource) -> None:
    """GPS position factors at the keyframes on the validity instants of the fixes."""
    inputs, config, smoother, kf, guess, calib = (
        ctx.inputs, ctx.config, ctx.smoother, ctx.kf, ctx.guess, ctx.calib
    )  # fmt: skip
    if not config.gps.enabled:
        return
    kernel, thr = smoother.robust_kernel, smoother.threshold("gps")
    arm = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
    gp = inputs.gps_position
    cov = _gps_position_cov(inputs, config)
    valid = gp.t_s - config.gps.position_latency_s
    k_of = np.searchsorted(kf, valid)
    offset_key = calib.get("gps_position_time_offset")
    rate = _body_rate(inputs, guess, valid) if offset_key is not None else None
    for i in range(len(valid)):
        k = int(k_of[i])
        if k >= len(kf) or abs(kf[k] - valid[i]) > 1e-9:
            continue  # not a keyframe: before the initialisation or merged away
        z = np.array([gp.value[0][i], gp.value[1][i], gp.value[2][i]])
        noise = factors.robust(_gaussian(cov[i]), kernel, thr)
        if rate is None or offset_key is None:
            f = factors.gps_position_factor(X(k), z, noise, arm, arm_key=calib.get("gps_lever_arm"))
        else:
            f = factors.gps_position_offset_factor(
                X(k), V(k), offset_key, z_ned=z, body_rate_radps=rate[i], lever_arm_m=arm,
                noise=noise, arm_key=calib.get("gps_lever_arm"),
            )  # fmt: skip
        b.measure(row.name, f, k, t_s=float(gp.t_s[i]), valid_t_s=float(valid[i]), r=cov[i])


def _body_rate(inputs: ReplayInputs, guess: _Guess, t: F64) -> F64:
    """Body rate ω = gyro − b_g (rad/s, n×3) at t, the gyro interpolated, the EKF's bias."""
    imu = inputs.imu
    w = np.stack([np.interp(t, imu.t_s, imu.gyro[j]) for j in range(3)], axis=1)
    return np.asarray(w - guess.linear(t, slice(13, 16)), dtype=np.float64)


ANTENNA_ACCEL_HALF_WINDOW_S: Final = 0.05


def _antenna_velocity(inputs: ReplayInputs, guess: _Guess, t: F64, arm: F64) -> F64:
    """The EKF's GPS antenna velocity v + R(ω × r) (NED, m/s) at t."""
    lever = np.cross(_body_rate(inputs, guess, t), arm)
    return np.asarray(guess.linear(t, slice(3, 6)) + guess.rotations(t).apply(lever), np.float64)


def _antenna_accel_ned(inputs: ReplayInputs, guess: _Guess, t: F64, config: FilterConfig) -> F64:
    """The NED acceleration of the GPS antenna at t (m/s²): the central difference over
    ±:data:`ANTENNA_ACCEL_HALF_WINDOW_S` of the EKF's antenna velocity v + R(ω × r).

    The antenna's, not the CG's: in a pirouette the lever-arm terms are the larger part (3 m/s²
    centripetal at 90°/s and 1.2 m), and a time offset shifts the antenna's velocity. A
    difference over 0.1 s, not ω̇ from consecutive gyro samples: the gyro's noise and the
    rotor's vibration differenced over 10 ms would swamp the signal, and noise in this known
    regressor biases the estimated offset towards zero (errors in variables).
    """
    h = ANTENNA_ACCEL_HALF_WINDOW_S
    arm = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
    after = _antenna_velocity(inputs, guess, t + h, arm)
    before = _antenna_velocity(inputs, guess, t - h, arm)
    return np.asarray((after - before) / (2.0 * h), dtype=np.float64)


def _add_gps_velocity(b: _Builder, ctx: _Context, row: AidSource) -> None:
    """GPS velocity factors; the measurement less the known shape of the velocity between the
    keyframes (:class:`_Kinematics`), which the factor's interpolation lacks."""
    inputs, config, smoother, kf, guess, calib = (
        ctx.inputs, ctx.config, ctx.smoother, ctx.kf, ctx.guess, ctx.calib
    )  # fmt: skip
    if not config.gps.enabled:
        return
    gv = inputs.gps_velocity
    valid = gv.t_s - config.gps.velocity_latency_s
    use = np.flatnonzero((valid >= kf[0]) & (valid < kf[-1]))
    if len(use) == 0:
        return
    t = valid[use]
    a_idx = np.searchsorted(kf, t, side="right") - 1
    alpha = (t - kf[a_idx]) / (kf[a_idx + 1] - kf[a_idx])
    shape = ctx.kin.chord_deviation(t, kf[a_idx], kf[a_idx + 1])
    rel = guess.relative(kf[a_idx + 1], t)  # R_bᵀ R(t): body at t_b → body at t
    imu = inputs.imu
    gyro = np.stack([np.interp(t, imu.t_s, imu.gyro[j]) for j in range(3)], axis=1)
    offset_key = calib.get("gps_velocity_time_offset")
    accel = _antenna_accel_ned(inputs, guess, t, config) if offset_key is not None else None
    var = np.tile(np.asarray(config.gps.velocity_var_m2ps2, dtype=np.float64), (len(gv.t_s), 1))
    cov = _receiver_var(var, gv.sigma, config)
    arm = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
    kernel, thr = smoother.robust_kernel, smoother.threshold("gps")
    for n, i in enumerate(use.tolist()):
        a = int(a_idx[n])
        z = np.array([gv.value[0][i], gv.value[1][i], gv.value[2][i]]) - shape[n]
        f = factors.gps_velocity_factor(
            V(a),
            V(a + 1),
            X(a + 1),
            B(a + 1),
            float(alpha[n]),
            z,
            gyro[n],
            gtsam.Rot3(rel[n]),
            arm,
            factors.robust(_gaussian(cov[i]), kernel, thr),
            arm_key=calib.get("gps_lever_arm"),
            offset_key=offset_key,
            accel_ned=accel[n] if accel is not None else None,
        )
        b.measure(row.name, f, a + 1, t_s=float(gv.t_s[i]), valid_t_s=float(t[n]), r=cov[i])


def _add_heading(b: _Builder, ctx: _Context, row: AidSource) -> None:
    """Magnetometer heading factors, one per keyframe: the samples attached to a keyframe
    (:func:`_assign`) each rotated to the keyframe's body axes (ΔR = R_kᵀ R(t_m) from the EKF,
    gyro integration over ≤ half a keyframe spacing) and their field directions averaged, σ²/n.
    The same information as n factors to first order, a quarter of the factors (the
    magnetometer runs at 4× the GPS rate, and heading factors are Python callbacks: the
    smoother's hot path). The residual record of a keyframe is valid at the keyframe instant,
    with the mean arrival time of its samples."""
    inputs, kf, guess = ctx.inputs, ctx.kf, ctx.guess
    mc = ctx.config.mag
    if not mc.enabled or len(inputs.mag.t_s) == 0:
        return
    valid = inputs.mag.t_s - mc.latency_s
    field_body = np.stack(inputs.mag.value, axis=1) @ np.asarray(mc.rotation, dtype=np.float64).T
    idx, k = _assign(kf, valid, ctx.smoother.nearest_sample_only)
    if len(idx) == 0:
        return
    # The filter's own guard: no heading from a field that is nearly vertical.
    ned = guess.rotations(valid[idx]).apply(field_body[idx])
    horizontal = np.linalg.norm(ned[:, :2], axis=1)
    ok = horizontal >= mc.min_horizontal_fraction * np.linalg.norm(ned, axis=1)
    idx, k = idx[ok], k[ok]
    rel = guess.relative(kf[k], valid[idx])  # R_kᵀ R(t_m)
    at_kf = np.einsum("nij,nj->ni", rel, field_body[idx])  # the field in keyframe axes
    at_kf /= np.linalg.norm(at_kf, axis=1, keepdims=True)
    frames, group, count = np.unique(k, return_inverse=True, return_counts=True)
    direction = np.zeros((len(frames), 3))
    np.add.at(direction, group, at_kf)
    arrival = np.zeros(len(frames))
    np.add.at(arrival, group, inputs.mag.t_s[idx])
    identity = gtsam.Rot3()
    for j, kk in enumerate(frames.tolist()):
        var = mc.heading_var_rad2 / float(count[j])
        f = factors.heading_factor(
            X(kk), direction[j], identity, mc.declination_rad, _sigma(math.sqrt(var))
        )
        b.measure(
            row.name, f, kk, t_s=float(arrival[j] / count[j]), valid_t_s=float(kf[kk]),
            r=np.array([[var]]),
        )  # fmt: skip


REJECTED_GATE: Final = 1  # UpdateStatus kRejectedGate (nav_tune/estimation.py STATUS_NAMES)


def _ekf_rejected(ekf: ReplayResult, sensor: str, t_s: F64) -> npt.NDArray[np.bool_]:
    """Which of the readings arriving at ``t_s`` the EKF's χ² gate rejected."""
    records = ekf.innovations.get(sensor)
    if records is None or len(records) == 0:
        return np.zeros(len(t_s), dtype=bool)
    rejected = records.t_s[records.status == REJECTED_GATE]
    return np.isin(t_s, rejected)


def _add_range(b: _Builder, ctx: _Context, row: AidSource) -> None:
    """Range factors, for the valid readings inside the configured limits that the EKF's
    gate did not reject: a sonar's spurious echo at 30 m of height reads a few metres, a
    hundred σ off, and even a Huber kernel lets a hundred of them bend the height and, through
    it, the accelerometer bias and the pitch (0.9° RMS on a 2-minute mission).
    The factor moves the keyframe's height by v_d·Δt with the attitude held;
    the reading is corrected by what that leaves out, known from the EKF guess:
    ½ a_d Δt² and the mount's change (R(t) r)_d − (R_k r)_d (a 1 m mount pitching at 30°/s
    over 0.1 s moves 5 cm)."""
    sensor = row.name
    columns = ctx.inputs.aid(sensor)
    rc: RangeConfig = getattr(ctx.config, row.section)
    if not isinstance(columns, RangeColumns):
        raise TypeError(f"range factors of {sensor!r}, a {row.layout} aid source")
    kf, guess = ctx.kf, ctx.guess
    if not rc.enabled or len(columns.t_s) == 0:
        return
    valid_t = columns.t_s - rc.latency_s
    good = np.flatnonzero(
        columns.valid
        & (columns.range_m >= rc.min_range_m)
        & (columns.range_m <= rc.max_range_m)
        & ~_ekf_rejected(ctx.guess.result, sensor, columns.t_s)
    )
    idx, k = _assign(kf, valid_t[good], ctx.smoother.nearest_sample_only)
    if len(idx) == 0:
        return
    rows = good[idx]
    t, dt = valid_t[rows], valid_t[rows] - kf[k]
    mount = np.asarray(rc.position_m, dtype=np.float64)
    mount_change = guess.rotations(t).apply(mount)[:, 2] - guess.rotations(kf[k]).apply(mount)[:, 2]
    shift = 0.5 * ctx.kin.accel_at(t)[:, 2] * dt**2 + mount_change
    kernel, thr = ctx.smoother.robust_kernel, ctx.smoother.threshold("altimeter")
    for n in range(len(idx)):
        i, kk = int(rows[n]), int(k[n])
        rng = float(columns.range_m[i])
        sigma = rc.sigma0_m + rc.sigma_fraction * rng
        f = factors.range_factor(
            X(kk),
            V(kk),
            T(kk),
            rng + float(shift[n]),
            float(dt[n]),
            mount,
            factors.robust(_sigma(sigma), kernel, thr),
        )
        b.measure(
            sensor, f, kk, t_s=float(columns.t_s[i]), valid_t_s=float(valid_t[i]),
            r=np.array([[sigma**2]]),
        )  # fmt: skip


# The baro offset with [baro] offset_state = false: constant, as the EKF holds it — a walk
# this tight (1 mm over 100 s) instead of one shared variable keeps every keyframe's
# variables its own for the incremental solver.
CONSTANT_OFFSET_VAR_M2PS: Final = 1e-8
BARO_OFFSET_PRIOR_SIGMA_M: Final = 100.0  # the offset's prior: the data decide it


def _add_baro(b: _Builder, ctx: _Context, row: AidSource) -> None:
    """Barometric height factors (:func:`~nav_tune.smoother.factors.baro_factor`): every
    reading the EKF's gate did not reject, on its nearest keyframe as the range factors,
    the ½ a_d Δt² the factor leaves out corrected from the EKF guess; the offset starts at
    the median of pressure height − guessed height."""
    columns = ctx.inputs.aid(row.name)
    bc: BaroConfig = getattr(ctx.config, row.section)
    if not isinstance(columns, ScalarColumns):
        raise TypeError(f"baro factors of {row.name!r}, a {row.layout} aid source")
    if not bc.enabled or len(columns.t_s) == 0:
        return
    height = np.array([isa_height_m(float(p), bc.qnh_pa) for p in columns.value])
    valid_t = columns.t_s - bc.latency_s
    good = np.flatnonzero(
        np.isfinite(height) & ~_ekf_rejected(ctx.guess.result, row.name, columns.t_s)
    )
    idx, k = _assign(ctx.kf, valid_t[good], ctx.smoother.nearest_sample_only)
    if len(idx) == 0:
        return
    rows = good[idx]
    t, dt = valid_t[rows], valid_t[rows] - ctx.kf[k]
    shift = -0.5 * ctx.kin.accel_at(t)[:, 2] * dt**2  # the height's ½a Δt², up positive
    z = height[rows] - shift
    b.baro_offset_m = float(np.median(z + ctx.guess.linear(t, slice(2, 3))[:, 0]))
    sigma = math.sqrt(bc.height_var_m2)
    kernel, thr = ctx.smoother.robust_kernel, ctx.smoother.threshold("altimeter")
    for n in range(len(idx)):
        i, kk = int(rows[n]), int(k[n])
        f = factors.baro_factor(
            X(kk), V(kk), Z(kk), float(z[n]), float(dt[n]),
            factors.robust(_sigma(sigma), kernel, thr),
        )  # fmt: skip
        b.measure(
            row.name, f, kk, t_s=float(columns.t_s[i]), valid_t_s=float(valid_t[i]),
            r=np.array([[bc.height_var_m2]]),
        )  # fmt: skip


def _add_offset_walk(b: _Builder, config: FilterConfig, kf: F64) -> None:
    baro = config.baro
    q = baro.offset_drift_var_m2ps if baro.offset_state else CONSTANT_OFFSET_VAR_M2PS
    for k in range(1, len(kf)):
        sigma = max(math.sqrt(q * float(kf[k] - kf[k - 1])), 1e-6)
        b.add(factors.random_walk_factor(Z(k - 1), Z(k), sigma), k)


@dataclass(frozen=True)
class _FactorKind:
    """A smoother factor builder an aid source names (``AidSource.smoother_factor``):
    ``build(b, ctx, row)`` adds the row's factors; ``observes_terrain`` /
    ``observes_baro_offset``: the factors involve the terrain height T(k) / the baro offset
    Z(k), which then get their states, random walk (and, the offset, its prior)."""

    build: Callable[[_Builder, _Context, AidSource], None]
    observes_terrain: bool = False
    observes_baro_offset: bool = False


_FACTORS: Final = {
    "gps_position": _FactorKind(_add_gps_position),
    "gps_velocity": _FactorKind(_add_gps_velocity),
    "heading": _FactorKind(_add_heading),
    "range": _FactorKind(_add_range, observes_terrain=True),
    "baro": _FactorKind(_add_baro, observes_baro_offset=True),
}


def _add_terrain_walk(b: _Builder, config: FilterConfig, kf: F64, guess: _Guess) -> None:
    v_ne = guess.linear(kf, slice(3, 5))
    speed2 = np.sum(v_ne**2, axis=1)
    q = config.process.terrain_var_m2ps + config.process.terrain_var_per_speed2_s * speed2
    dt = np.diff(kf)
    q_mid = 0.5 * (q[:-1] + q[1:])
    for k in range(1, len(kf)):
        sigma = max(math.sqrt(float(q_mid[k - 1] * dt[k - 1])), 1e-6)
        b.add(factors.random_walk_factor(T(k - 1), T(k), sigma), k)


# --- priors and initial values --------------------------------------------------------------


def _pose(rot: F64, p: F64) -> Any:
    return gtsam.Pose3(gtsam.Rot3(rot), p)


def _add_priors(b: _Builder, ctx: _Context, x0: F64, has_terrain: bool) -> None:
    """Priors from the initial state (see the module doc) and on the calibration variables."""
    config, smoother, calib = ctx.config, ctx.smoother, ctx.calib
    rot0 = Rotation.from_quat(x0[[7, 8, 9, 6]]).as_matrix()
    c = config.init
    pose_sigma = np.array([2.0 * c.quat_sigma] * 3 + [c.position_sigma_m] * 3)
    prior_pose = gtsam.noiseModel.Diagonal.Sigmas(np.maximum(pose_sigma, 1e-9))
    b.add(gtsam.PriorFactorPose3(X(0), _pose(rot0, x0[0:3]), prior_pose), 0)
    vel_noise = gtsam.noiseModel.Isotropic.Sigma(3, max(c.velocity_sigma_mps, 1e-9))
    b.add(gtsam.PriorFactorVector(V(0), x0[3:6], vel_noise), 0)
    bias_sigma = np.array([c.accel_bias_sigma_mps2] * 3 + [c.gyro_bias_sigma_radps] * 3)
    bias_noise = gtsam.noiseModel.Diagonal.Sigmas(np.maximum(bias_sigma, 1e-12))
    prior_bias = gtsam.imuBias.ConstantBias(x0[10:13], x0[13:16])
    b.add(gtsam.PriorFactorConstantBias(B(0), prior_bias, bias_noise), 0)
    if has_terrain:
        b.add(gtsam.PriorFactorDouble(T(0), float(x0[16]), _sigma(max(c.terrain_sigma_m, 1e-6))), 0)
    if "gps_lever_arm" in calib:
        arm = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
        noise = gtsam.noiseModel.Isotropic.Sigma(3, smoother.gps_lever_arm_sigma_m)
        b.add(gtsam.PriorFactorPoint3(calib["gps_lever_arm"], arm, noise), 0)
    if "imu_lever_arm" in calib:
        arm = np.asarray(config.imu_position_m, dtype=np.float64)
        noise = gtsam.noiseModel.Isotropic.Sigma(3, smoother.imu_lever_arm_sigma_m)
        b.add(gtsam.PriorFactorPoint3(calib["imu_lever_arm"], arm, noise), 0)
    for name in ("gps_position_time_offset", "gps_velocity_time_offset"):
        if name in calib:
            noise = _sigma(smoother.gps_time_offset_sigma_s)
            b.add(gtsam.PriorFactorDouble(calib[name], 0.0, noise), 0)


def _initial_values(  # noqa: PLR0917 (one call site)
    guess: _Guess,
    kf: F64,
    config: FilterConfig,
    has_terrain: bool,
    calib: dict[str, int],
    baro_offset_m: float | None,
) -> Any:
    values = gtsam.Values()
    p = guess.linear(kf, slice(0, 3))
    v = guess.linear(kf, slice(3, 6))
    bias = guess.linear(kf, slice(10, 16))
    terrain = guess.linear(kf, slice(16, 17))[:, 0]
    rot = guess.rotations(kf).as_matrix()
    for k in range(len(kf)):
        values.insert(X(k), _pose(rot[k], p[k]))
        values.insert(V(k), v[k])
        values.insert(B(k), gtsam.imuBias.ConstantBias(bias[k, :3], bias[k, 3:]))
        if has_terrain:
            values.insert(T(k), float(terrain[k]))
        if baro_offset_m is not None:
            values.insert(Z(k), baro_offset_m)
    if "gps_lever_arm" in calib:
        values.insert(calib["gps_lever_arm"], np.asarray(config.gps.antenna_position_m, float))
    if "imu_lever_arm" in calib:
        values.insert(calib["imu_lever_arm"], np.asarray(config.imu_position_m, float))
    for name in ("gps_position_time_offset", "gps_velocity_time_offset"):
        if name in calib:
            values.insert(calib[name], 0.0)
    return values


def calibration_keys(smoother: SmootherConfig) -> dict[str, int]:
    """The calibration variables the configuration asks for, by name."""
    keys: dict[str, int] = {}
    if smoother.calibrate_gps_lever_arm:
        keys["gps_lever_arm"] = L(0)
    if smoother.calibrate_imu_lever_arm:
        keys["imu_lever_arm"] = gtsam.symbol("I", 0)
    if smoother.calibrate_gps_time_offsets:
        keys["gps_position_time_offset"] = O(0)
        keys["gps_velocity_time_offset"] = W(0)
    return keys


def build_graph(
    inputs: ReplayInputs,
    config: FilterConfig,
    smoother: SmootherConfig,
    ekf: ReplayResult,
) -> SmootherGraph:
    """The factor graph of a log (see the module doc). ``ekf`` is the EKF replay of the same
    inputs and configuration: its first row is the prior (the filter's initialisation), its
    states the initial values."""
    if not math.isfinite(ekf.init_t_s) or len(ekf.t_s) < 2:
        raise NavTuneError("the EKF never initialised on this log: nothing to smooth")
    guess = _Guess.of(ekf)
    kf = keyframe_times(inputs, config, smoother, float(ekf.t_s[0]))
    calib = calibration_keys(smoother)
    b = _Builder()
    bias = guess.linear(kf, slice(10, 16))
    timeline = imu_timeline(inputs, kf)
    timeline = with_cg_force(
        timeline,
        guess.linear(timeline.t_s, slice(13, 16)),
        np.asarray(config.imu_position_m, dtype=np.float64),
    )
    ctx = _Context(
        inputs, config, smoother, kf, guess, calib,
        _Kinematics.of(timeline, guess, config.gravity_mps2),
    )  # fmt: skip
    imu = imu_factors(timeline, config, kf, bias)
    if "imu_lever_arm" in calib:
        gyro_bias = guess.linear(timeline.t_s, slice(13, 16))
        d_p, d_v = imu_lever_arm_sensitivity(timeline, kf, bias, gyro_bias)
        r0 = np.asarray(config.imu_position_m, dtype=np.float64)
        imu = [
            factors.imu_lever_arm_factor(f, calib["imu_lever_arm"], d_p[k], d_v[k], r0)
            for k, f in enumerate(imu)
        ]
    for k, factor in enumerate(imu):
        b.add(factor, k + 1)
    for row in AID_SOURCES:  # the table's order: the order of the factors in the graph
        _FACTORS[row.smoother_factor].build(b, ctx, row)
    measured = [row for row in AID_SOURCES if len(b.measurements[row.name]) > 0]
    has_terrain = any(_FACTORS[row.smoother_factor].observes_terrain for row in measured)
    if has_terrain:
        _add_terrain_walk(b, config, kf, guess)
    has_baro_offset = any(_FACTORS[row.smoother_factor].observes_baro_offset for row in measured)
    if has_baro_offset:
        _add_offset_walk(b, config, kf)
        prior = _sigma(BARO_OFFSET_PRIOR_SIGMA_M)
        b.add(gtsam.PriorFactorDouble(Z(0), b.baro_offset_m, prior), 0)
    _add_priors(b, ctx, np.asarray(ekf.x[0], dtype=np.float64), has_terrain)
    logger.info(
        "smoother graph: %d keyframes, %d factors (%s)",
        len(kf),
        len(b.factors),
        ", ".join(f"{s} {len(m)}" for s, m in b.measurements.items()),
    )
    return SmootherGraph(
        keyframe_t_s=kf,
        factors=b.factors,
        factor_keyframe=b.keyframe,
        initial=_initial_values(
            guess, kf, config, has_terrain, calib, b.baro_offset_m if has_baro_offset else None
        ),
        measurements=b.measurements,
        has_terrain=has_terrain,
        has_baro_offset=has_baro_offset,
        calibration_keys=calib,
        initial_guess=ekf,
        timeline=timeline,
    )
