"""GPS position and velocity latencies from the GPS against the IMU, by least squares on a grid.

The third way of the tuning issue's item 5, independent of the latencies the filter was
configured with. The IMU's specific force becomes a kinematic acceleration in NED,

    a(t) = R(t) · (f(t) − b_a − ω̇×r_IMU − ω×(ω×r_IMU)) + (0, 0, g)      [m/s², NED]

(``f`` specific force body FRD, ``ω = gyro − b_g`` rad/s body FRD, ``r_IMU`` =
``filter.imu_position_m``, m). Integrated once and twice over the IMU samples it gives the
IMU's velocity ``V(t)`` and position ``P(t)`` up to unknown constants; the GPS antenna sits at
``r = gps.antenna_position_m`` (body FRD), so the antenna moves as ``P + R·r`` and
``V + R·(ω×r)`` — not negligible on the simulator's tail-boom antenna: a pirouette at 90 °/s
swings its 1.2 m arm at 1.9 m/s. (ω in the lever-arm terms is low-passed at 4 Hz, zero phase:
the rotor's 22 Hz vibration on the gyros times 1.2 m is not a motion of the antenna.)

Attitude. R comes from the gyros on the IMU's own clock for everything faster than 20 s, and
from the EKF estimate passed in (its quaternion, and its bias estimates, as 20 s moving
means) for the rest. The estimate alone would not do: a filter replayed with GPS latencies
tens of milliseconds off tilts and turns its attitude by degrees in step with each manoeuvre
(it explains the GPS's lag by attitude), and a heading error in a steady turn is
indistinguishable from a time shift. Even the slow part of such an estimate moves τ by about
10 ms on the simulator's aggressive flight from a configured 0, so
:func:`gps_latency_xcorr_replayed` replays the EKF with the latencies found and estimates
again (two or three rounds); what is left (≈ 3 ms, measured against the truth attitude) is
added to the interval as a systematic term.

Each GPS sample's time is its arrival time ``t``; it is the antenna's state at ``t − τ``. For
a candidate τ the GPS is compared with the IMU signal at exactly the shifted instants, inside
windows of ``window_s`` (4 s), per window removing what the IMU integration does not know:

* **velocity** (τ_v): the fixes' velocities ``v_i`` against ``V(t_i − τ) + R·(ω×r)``, less a
  line in time per window and axis (an unknown velocity, and a constant acceleration error).
  That is the GPS's velocity changes within the window against the IMU acceleration
  integrated over the same shifted spans. ``velocity_form="differences"`` gives the issue's
  literal form instead — consecutive changes ``(v_{i+1} − v_i)/Δt`` against the mean IMU
  acceleration over the shifted interval, less a constant per window — but differencing
  doubles the white velocity noise and keeps only the jerk × τ part of the signal: on the
  simulator it scattered by ≈ 6 ms where the levels scatter by ≈ 1 ms.
* **position** (τ_p): the fixes ``p_i`` against ``P(t_i − τ) + R·r``, less a quadratic per
  window and axis (an unknown position and velocity, and a constant acceleration error).
  Not second differences of the 5 Hz fixes: a second difference of white position noise σ is
  √6·σ/Δt² (0.6 m/s² for 1 cm at 5 Hz) against a latency signal of jerk × τ; over a window the
  position responds to τ by the velocity change across it, against centimetres of noise.

The constant acceleration error per window absorbs a residual accelerometer bias and a slowly
varying tilt of the attitude (a degree of tilt is 0.17 m/s²). Only north and east are used:
the vertical GPS is noisier, and the vertical accelerometer carries gravity, its bias and the
vibration.

Criterion: the residual sum of squares (least squares), not a normalised cross-correlation.
The model has no free gain — the GPS and the IMU measure the same motion in the same units —
so the residual variance is the (Gaussian) likelihood of τ, uses the absolute agreement
rather than only the shape, and gives the residual variance a model-based interval needs; a
normalised correlation would also reward a τ at which the signals are merely proportional.

Search: a grid of ``grid_step_s`` over the whole range, from 40 ms below 0 (so that a true 0
is not at the edge) to ``max_latency_s`` + 40 ms, globally; then refined on the continuous
criterion (the integrated IMU signal linearly interpolated between samples) between the grid
neighbours of the best point. GPS outliers (a position jump) are dropped after a first pass
(beyond 6 robust σ of the residuals) and the search repeated.

Interval (95 %): a bootstrap over the windows (each replicate adds each window's residual
curve with the count the resample gives it: a block bootstrap whose blocks are the windows,
so the residuals' correlation within a window is kept), each replicate's minimum refined by
the parabola through its three best grid points; its percentile interval, re-centred on the
estimate, joined with the model-based ``τ ± 1.96·σ̂/√(½ ∂²SSE/∂τ²)`` (whichever reaches further
on each side), widened by the systematic term above.

Excitation: ``excited`` only when the flight carried the information — the model-based
standard error at most ``max_sigma_s``, the interval at most ``max_ci_width_s`` wide, the
minimum inside the grid and at least ``min_accel_s`` of ≥ 2 m/s² horizontal acceleration
(the model-based error alone is not enough: fitted to noise in a hover it still claims a few
ms; the bootstrap's spread is what shows that nothing was measured). Otherwise ``value`` is the prior (the configured latency), the
interval NaN, and the note names the manoeuvre that would excite it.

Times are float seconds of the replay clock (:mod:`nav_tune.estimation`); latencies are
arrival − validity, s, relative to the IMU's timeline (``filter.imu_latency_s`` already
applied by :func:`~nav_tune.replay.driver.replay_inputs`).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Final

import numpy as np
from scipy.ndimage import uniform_filter1d
from scipy.optimize import minimize_scalar
from scipy.signal import butter, sosfiltfilt
from scipy.spatial.transform import Rotation

from nav_tune.errors import NavTuneError
from nav_tune.estimation import F64, InitialState, ReplayInputs, ReplayResult
from nav_tune.replay.config import FilterConfig
from nav_tune.replay.driver import replay
from nav_tune.series import time_derivative
from nav_tune.tuning.parameter import Parameter

METHOD: Final = "xcorr"
EXCITE_NOTE: Final = (
    "dashes or figure-eights with ≥ 2 m/s² horizontal acceleration for 60 s make the GPS "
    "latency observable"
)
# Added to each side of the interval: what the residual attitude error of an EKF estimate
# replayed with near-true latencies still moves τ by (≈ 3 ms on the simulator's aggressive
# flight, measured against the truth attitude); the bootstrap does not see a shared bias.
_SYSTEMATIC_S: Final = 0.003
_MARGIN_S: Final = 0.04  # the grid reaches this far beyond 0 and max_latency_s
_OUTLIER_SIGMAS: Final = 6.0
_HORIZONTAL: Final = 2  # axes used: north, east
# The rate gyros' lever-arm terms are low-passed (zero phase) at this: a vehicle's rotation is
# far slower, while the rotor's vibration (≈ 22 Hz on the R-Max) times a 1.2 m arm would put
# centimetres per second of τ-dependent ripple into the velocity comparison.
_RATE_CUTOFF_HZ: Final = 4.0
# The estimate's attitude and IMU biases are used only through their moving means over this
# (s): the attitude's short-term motion comes from the gyros on the IMU's own clock (see
# imu_kinematics), so that a filter replayed with wrong GPS latencies — whose attitude and
# biases then wander with every manoeuvre, in step with it — does not pull τ towards its own.
_ESTIMATE_SMOOTH_S: Final = 20.0


@dataclass(frozen=True)
class LatencyCurve:
    """The criterion of one latency over the grid: ``tau_s`` (s) and ``rms`` — the root mean
    square residual at each τ (m/s² for the velocity's acceleration comparison, m for the
    position), ``samples`` residual terms per axis; ``tau_hat_s`` the refined minimum."""

    tau_s: F64
    rms: F64
    samples: int
    tau_hat_s: float


@dataclass(frozen=True)
class XcorrLatency:
    """GPS latencies by cross-correlation with the IMU: ``position`` and ``velocity``
    (:class:`Parameter`, method ``"xcorr"``, keys ``gps.position_latency_s`` /
    ``gps.velocity_latency_s``, unit s) and their criterion curves for a plot."""

    position: Parameter
    velocity: Parameter
    position_curve: LatencyCurve
    velocity_curve: LatencyCurve


@dataclass
class _Problem:
    """One latency's least-squares problem on the grid.

    ``y`` (k×2, north and east) the GPS side; ``model(tau)`` (k×G×2 for G latencies) the IMU
    side at those latencies; ``window`` (k) the window of each term; ``design`` (k×d) the
    nuisance regressors removed per window and axis; ``keep`` (k) terms in use (outliers
    dropped).

    A heading error of the attitude is not fitted: in a steady turn it cannot be told from a
    time shift (the acceleration turns with the vehicle), so a per-window heading nuisance
    throws away the turns' information, and on the simulator's flights it moved τ further from
    the truth than the heading error it absorbed; an estimate with a good heading (one
    replayed with near-true latencies: :func:`gps_latency_xcorr_replayed`) is the remedy."""

    y: F64
    model: Callable[[F64], F64]
    window: np.ndarray
    design: F64
    noise_floor: float = 0.0  # the least robust σ an outlier is measured against (y's unit)
    keep: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        if len(self.keep) == 0:
            self.keep = np.ones(len(self.y), dtype=bool)
        self._bases: list[tuple[np.ndarray, F64]] | None = None

    @property
    def params_per_window(self) -> int:
        return _HORIZONTAL * int(self.design.shape[1])

    def drop(self, bad: np.ndarray) -> None:
        """Stop using the terms flagged in ``bad`` (k)."""
        self.keep = self.keep & ~bad
        self._bases = None

    def _windows(self) -> list[tuple[np.ndarray, F64]]:
        """The kept terms of each window with enough of them to fit its nuisances, and an
        orthonormal basis of the window's nuisance regressors."""
        if self._bases is None:
            self._bases = []
            for w in np.unique(self.window[self.keep]):
                idx = np.flatnonzero(self.keep & (self.window == w))
                if _HORIZONTAL * len(idx) >= self.params_per_window + 4:
                    self._bases.append((idx, np.linalg.qr(self.design[idx])[0]))
        return self._bases

    @staticmethod
    def _residual(y: F64, q: F64, model: F64) -> F64:
        """Residuals (m×G×2) of ``y`` (m×2) against ``model`` (m×G×2) after the window's
        nuisances (the basis ``q``, fitted per axis and τ)."""
        e = y[:, None, :] - model
        r: F64 = e - np.einsum("mp,pga->mga", q, np.einsum("mp,mga->pga", q, e))
        return r

    def window_sse(self, tau: F64) -> tuple[F64, int, int]:
        """Per window, the residual sum of squares at each τ (windows×G) after the window's
        nuisances; plus the residual terms used (per axis) and the nuisances fitted."""
        model = self.model(tau)  # k×G×2
        windows = self._windows()
        if not windows:
            return np.zeros((0, len(tau))), 0, 0
        rows = []
        for idx, q in windows:
            r = self._residual(self.y[idx], q, model[idx])
            rows.append(np.einsum("mga,mga->g", r, r))
        used = sum(len(idx) for idx, _ in windows)
        return np.asarray(rows), used, len(windows) * self.params_per_window

    def residuals(self, tau: float) -> F64:
        """Residual terms (k×2) at one τ after the window's nuisances (0 where unused)."""
        model = self.model(np.array([tau]))
        out = np.zeros_like(self.y)
        for idx, q in self._windows():
            out[idx] = self._residual(self.y[idx], q, model[idx])[:, 0, :]
        return out


def _low_pass(x: F64, t: F64) -> F64:
    """``x`` (n×3, sampled at ``t``, s) through a zero-phase Butterworth low-pass at
    :data:`_RATE_CUTOFF_HZ` (unchanged when the samples are too few or too slow for it)."""
    rate = 1.0 / float(np.median(np.diff(t)))
    if len(t) < 64 or rate <= 4 * _RATE_CUTOFF_HZ:
        return x
    sos = butter(2, _RATE_CUTOFF_HZ, fs=rate, output="sos")
    out: F64 = sosfiltfilt(sos, x, axis=0)
    return out


def _samples(t: F64, duration_s: float) -> int:
    """How many samples of the series timed ``t`` (s) span ``duration_s``, at least 1."""
    return max(1, min(len(t), round(duration_s / max(float(np.median(np.diff(t))), 1e-9))))


def _quat_multiply(p: F64, q: F64) -> F64:
    """Hamilton products p ⊗ q of quaternions (n×4, scalar first)."""
    pw, px, py, pz = p.T
    qw, qx, qy, qz = q.T
    out: F64 = np.stack(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ],
        axis=1,
    )
    return out


def _attitude(t: F64, gyro: F64, quat: F64, n_smooth: int, *, instantaneous: bool) -> F64:
    """Body→NED rotation matrices (n×3×3) at the IMU times ``t`` (s): the gyros' integral
    (``gyro``, n×3 rad/s body FRD, biases removed) for everything faster than ``n_smooth``
    samples, the estimate's attitude (``quat``, n×4 Hamilton scalar first) for the rest.

    R = S(t)·G(t), G the gyro integral started at the estimate's first attitude and S the
    moving mean (as a rotation vector) of the estimate's attitude against it, R_est·Gᵀ: the
    gyros' drift and the estimate's slow attitude remain, its fast errors go."""
    rate = 0.5 * (gyro[1:] + gyro[:-1]) if instantaneous else gyro[1:]
    steps = Rotation.from_rotvec(rate * np.diff(t)[:, None]).as_quat(scalar_first=True)
    estimate = Rotation.from_quat(quat, scalar_first=True)
    # Prefix product of the body-frame steps (a Hillis–Steele scan: log₂ n vectorised passes).
    prefix = np.vstack([[1.0, 0.0, 0.0, 0.0], steps])
    shift = 1
    while shift < len(prefix):
        prefix = np.vstack([prefix[:shift], _quat_multiply(prefix[:-shift], prefix[shift:])])
        shift *= 2
    start = np.broadcast_to(quat[0] / np.linalg.norm(quat[0]), prefix.shape)
    gyro_att = Rotation.from_quat(_quat_multiply(start, prefix), scalar_first=True)
    offset = (estimate * gyro_att.inv()).as_rotvec()
    offset = uniform_filter1d(offset, n_smooth, axis=0, mode="nearest")
    matrices: F64 = (Rotation.from_rotvec(offset) * gyro_att).as_matrix()
    return matrices


def _interp_columns(t: F64, tp: F64, values: F64) -> F64:
    return np.stack([np.interp(t, tp, values[:, j]) for j in range(values.shape[1])], axis=1)


@dataclass(frozen=True)
class _ImuKinematics:
    """The IMU side on the IMU's sample times ``t`` (s): the CG's integrated velocity ``v``
    (m/s) and position ``p`` (m) in NED up to constants, the antenna's offsets ``arm_v``
    = R(ω×r) (m/s) and ``arm_p`` = R·r (m), and the horizontal acceleration ``a_h`` (m/s²)."""

    t: F64
    v: F64
    p: F64
    arm_v: F64
    arm_p: F64
    a_h: F64

    def velocity(self, s: F64) -> F64:
        """Antenna velocity (…×2, north and east) at times ``s`` (any shape)."""
        flat = s.ravel()
        out = _interp_columns(flat, self.t, self.v[:, :_HORIZONTAL] + self.arm_v[:, :_HORIZONTAL])
        return out.reshape((*s.shape, _HORIZONTAL))

    def position(self, s: F64) -> F64:
        """Antenna position (…×2, north and east) at times ``s`` (any shape)."""
        flat = s.ravel()
        out = _interp_columns(flat, self.t, self.p[:, :_HORIZONTAL] + self.arm_p[:, :_HORIZONTAL])
        return out.reshape((*s.shape, _HORIZONTAL))


def imu_kinematics(
    inputs: ReplayInputs, estimate: ReplayResult, config: FilterConfig
) -> _ImuKinematics:
    """The IMU's kinematic acceleration in NED integrated over the estimate's span (module
    docstring), with the estimate's attitude and biases interpolated to each IMU sample."""
    imu = inputs.imu
    if len(estimate.t_s) < 2:
        raise NavTuneError("the estimate has fewer than two rows: no attitude to rotate the IMU by")
    span = (imu.t_s >= estimate.t_s[0]) & (imu.t_s <= estimate.t_s[-1])
    t = imu.t_s[span]
    if len(t) < 3:
        raise NavTuneError("no IMU samples inside the estimate's time span")
    x = estimate.x
    quat = x[:, 6:10].copy()
    flip = np.cumprod(np.where(np.sum(quat[1:] * quat[:-1], axis=1) < 0, -1.0, 1.0))
    quat[1:] *= flip[:, None]  # one hemisphere, so that interpolation is meaningful
    n_smooth = _samples(t, _ESTIMATE_SMOOTH_S)
    accel_bias = uniform_filter1d(_interp_columns(t, estimate.t_s, x[:, 10:13]), n_smooth, 0)
    gyro_bias = uniform_filter1d(_interp_columns(t, estimate.t_s, x[:, 13:16]), n_smooth, 0)
    gyro = np.stack(imu.gyro, axis=1)[span] - gyro_bias
    rot = _attitude(
        t, gyro, _interp_columns(t, estimate.t_s, quat), n_smooth,
        instantaneous=config.imu_samples_instantaneous,
    )  # fmt: skip
    f = np.stack(imu.accel, axis=1)[span] - accel_bias
    omega = _low_pass(gyro, t)
    r_imu = np.asarray(config.imu_position_m, dtype=np.float64)
    if np.any(r_imu != 0):
        omega_dot = time_derivative(omega, t)
        f = f - np.cross(omega_dot, r_imu) - np.cross(omega, np.cross(omega, r_imu))
    a = np.einsum("nij,nj->ni", rot, f)
    a[:, 2] += config.gravity_mps2
    dt = np.diff(t)[:, None]
    # An instantaneous sample: trapezoids; else a sample is the mean over the interval ending
    # at its stamp.
    dv = 0.5 * (a[1:] + a[:-1]) * dt if config.imu_samples_instantaneous else a[1:] * dt
    v = np.vstack([np.zeros((1, 3)), np.cumsum(dv, axis=0)])
    p = np.vstack([np.zeros((1, 3)), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])
    r_ant = np.asarray(config.gps.antenna_position_m, dtype=np.float64)
    arm_p = np.einsum("nij,j->ni", rot, r_ant)
    arm_v = np.einsum("nij,nj->ni", rot, np.cross(omega, r_ant))
    return _ImuKinematics(t, v, p, arm_v, arm_p, np.hypot(a[:, 0], a[:, 1]))


def _grid(max_latency_s: float, step_s: float) -> F64:
    lo, hi = -_MARGIN_S, max_latency_s + _MARGIN_S
    n = round((hi - lo) / step_s) + 1
    return np.linspace(lo, hi, n)


def _in_span(t_s: F64, kin: _ImuKinematics, grid: F64) -> np.ndarray:
    return np.asarray((t_s - grid[-1] >= kin.t[0]) & (t_s - grid[0] <= kin.t[-1]))


def _empty_problem() -> _Problem:
    return _Problem(
        np.zeros((0, 2)), lambda tau: np.zeros((0, len(tau), 2)), np.zeros(0, int), np.zeros((0, 1))
    )


def _window_design(t: F64, t_start: float, window_s: float, order: int) -> tuple[np.ndarray, F64]:
    """The window of each time ``t`` (s) and the polynomial in time, up to ``order``, fitted
    per window (time centred on the window and scaled by its length)."""
    window = np.floor((t - t_start) / window_s).astype(np.int64)
    u = (t - (t_start + (window + 0.5) * window_s)) / window_s
    return window, np.stack([u**k for k in range(order + 1)], axis=1)


def _velocity_differences_problem(
    inputs: ReplayInputs, kin: _ImuKinematics, grid: F64, window_s: float
) -> _Problem:
    """Velocity changes between consecutive fixes over their interval (m/s²) against the IMU's
    mean acceleration over the shifted interval; a constant acceleration error per window."""
    gv = inputs.gps_velocity
    ok = _in_span(gv.t_s, kin, grid)
    t = gv.t_s[ok]
    v = np.stack(gv.value, axis=1)[ok][:, :_HORIZONTAL]
    if len(t) < 3:
        return _empty_problem()
    dt = np.diff(t)
    consecutive = (dt > 0) & (dt <= 1.5 * float(np.median(dt)))
    t0, t1, h = t[:-1][consecutive], t[1:][consecutive], dt[consecutive]
    y = (v[1:] - v[:-1])[consecutive] / h[:, None]

    def model(tau: F64) -> F64:
        s0 = t0[:, None] - tau[None, :]
        s1 = t1[:, None] - tau[None, :]
        out: F64 = (kin.velocity(s1) - kin.velocity(s0)) / h[:, None, None]
        return out

    window, design = _window_design(0.5 * (t0 + t1), kin.t[0], window_s, 0)
    return _Problem(y, model, window, design, noise_floor=0.02)


def _velocity_problem(
    inputs: ReplayInputs, kin: _ImuKinematics, grid: F64, window_s: float
) -> _Problem:
    """The fixes' velocities (m/s) against the IMU's integrated velocity at the shifted
    instants; per window an unknown velocity and a constant acceleration error (a line)."""
    gv = inputs.gps_velocity
    ok = _in_span(gv.t_s, kin, grid)
    t = gv.t_s[ok]
    y = np.stack(gv.value, axis=1)[ok][:, :_HORIZONTAL]
    if len(t) < 3:
        return _empty_problem()

    def model(tau: F64) -> F64:
        return kin.velocity(t[:, None] - tau[None, :])

    window, design = _window_design(t, kin.t[0], window_s, 1)
    return _Problem(y, model, window, design, noise_floor=0.005)


_VELOCITY_FORMS: Final = {
    "levels": _velocity_problem,
    "differences": _velocity_differences_problem,
}


def _position_problem(
    inputs: ReplayInputs, kin: _ImuKinematics, grid: F64, window_s: float
) -> _Problem:
    gp = inputs.gps_position
    ok = _in_span(gp.t_s, kin, grid)
    t = gp.t_s[ok]
    y = np.stack(gp.value, axis=1)[ok][:, :_HORIZONTAL]

    def model(tau: F64) -> F64:
        return kin.position(t[:, None] - tau[None, :])

    # Per window: position, velocity and a constant acceleration error.
    window, design = _window_design(t, kin.t[0], window_s, 2)
    return _Problem(y, model, window, design, noise_floor=0.002)


def _parabola_vertex(grid: F64, curve: F64, j: np.ndarray) -> F64:
    """Sub-grid minima: the vertex of the parabola through each curve's best grid point
    ``j`` and its neighbours (the grid point itself at an edge or without curvature)."""
    n = len(grid)
    inner = (j > 0) & (j < n - 1)
    jc = np.clip(j, 1, n - 2)
    rows = np.arange(len(j))
    ym, y0, yp = curve[rows, jc - 1], curve[rows, jc], curve[rows, jc + 1]
    den = ym - 2 * y0 + yp
    step = grid[1] - grid[0]
    with np.errstate(divide="ignore", invalid="ignore"):
        shift = np.where(den > 0, 0.5 * (ym - yp) / den, 0.0)
    out: F64 = np.where(inner, grid[jc] + np.clip(shift, -0.5, 0.5) * step, grid[j])
    return out


@dataclass(frozen=True)
class _Fit:
    tau_hat: float
    sigma_model: float
    ci_boot: tuple[float, float]
    ci_model: tuple[float, float]
    rms: F64
    rms_min: float
    terms: int
    windows: int
    outliers: int
    interior: bool


def _fit(problem: _Problem, grid: F64, *, bootstrap: int, rng: np.random.Generator) -> _Fit | None:
    """Global grid search, outlier rejection, sub-sample refinement and both intervals."""
    outliers = 0
    for _ in range(3):
        per_window, used, params = problem.window_sse(grid)
        if len(per_window) < 3:
            return None
        total = per_window.sum(axis=0)
        j = int(np.argmin(total))
        r = problem.residuals(float(grid[j]))[problem.keep]
        dev = np.abs(r - np.median(r, axis=0))
        robust = 1.4826 * np.median(dev, axis=0)
        bad = np.zeros(len(problem.y), dtype=bool)
        bad[problem.keep] = np.any(
            dev > _OUTLIER_SIGMAS * np.maximum(robust, problem.noise_floor), axis=1
        )
        if not bad.any():
            break
        problem.drop(bad)
        outliers += int(bad.sum())
    dof = _HORIZONTAL * used - params - 1
    step = float(grid[1] - grid[0])

    def sse(tau: float) -> float:
        w, _, _ = problem.window_sse(np.array([tau]))
        return float(w.sum())

    lo, hi = float(grid[max(j - 1, 0)]), float(grid[min(j + 1, len(grid) - 1)])
    res = minimize_scalar(sse, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
    tau_hat = float(res.x)
    f0 = sse(tau_hat)
    h = step
    curvature = (sse(tau_hat + h) - 2 * f0 + sse(tau_hat - h)) / (2 * h * h)  # Σ (∂r/∂τ)²
    sigma2 = f0 / max(dof, 1)
    sigma_model = math.sqrt(sigma2 / curvature) if curvature > 0 else math.inf
    # Bootstrap over windows: each replicate weighs each window's curve by its count.
    nw = len(per_window)
    counts = rng.multinomial(nw, np.full(nw, 1.0 / nw), size=bootstrap).astype(np.float64)
    curves = counts @ per_window
    replicas = _parabola_vertex(grid, curves, np.argmin(curves, axis=1))
    centre = float(_parabola_vertex(grid, total[None, :], np.array([j]))[0])
    q_lo, q_hi = np.percentile(replicas - centre, [2.5, 97.5])
    ci_boot = (tau_hat + float(q_lo), tau_hat + float(q_hi))
    half = 1.96 * sigma_model
    return _Fit(
        tau_hat=tau_hat,
        sigma_model=sigma_model,
        ci_boot=ci_boot,
        ci_model=(tau_hat - half, tau_hat + half),
        rms=np.sqrt(total / max(_HORIZONTAL * used, 1)),
        rms_min=math.sqrt(f0 / max(_HORIZONTAL * used, 1)),
        terms=used,
        windows=nw,
        outliers=outliers,
        interior=0 < j < len(grid) - 1,
    )


def _parameter(
    name: str,
    key: str,
    fit: _Fit | None,
    prior: float,
    *,
    max_sigma_s: float,
    max_ci_width_s: float,
    min_accel_s: float,
    accel_time_s: float,
) -> Parameter:
    nan = (math.nan, math.nan)
    if fit is None:
        return Parameter.scalar(
            name, key, "s", prior, nan, excited=False, method=METHOD, prior=prior,
            note=f"too few GPS samples inside the IMU data; {EXCITE_NOTE}",
        )  # fmt: skip
    ci = (
        min(fit.ci_boot[0], fit.ci_model[0]) - _SYSTEMATIC_S,
        max(fit.ci_boot[1], fit.ci_model[1]) + _SYSTEMATIC_S,
    )
    excited = (
        fit.interior
        and fit.sigma_model <= max_sigma_s
        and ci[1] - ci[0] <= max_ci_width_s
        and accel_time_s >= min_accel_s
    )
    extra = {
        "xcorr_estimate_s": fit.tau_hat,
        "sigma_model_s": fit.sigma_model if math.isfinite(fit.sigma_model) else None,
        "ci95_bootstrap": list(fit.ci_boot),
        "ci95_model": list(fit.ci_model) if math.isfinite(fit.sigma_model) else None,
        "rms_residual": fit.rms_min,
        "terms": fit.terms,
        "windows": fit.windows,
        "outliers": fit.outliers,
        "horizontal_accel_2mps2_s": accel_time_s,
    }
    if excited:
        p = Parameter.scalar(
            name, key, "s", fit.tau_hat, ci, excited=True, method=METHOD, prior=prior
        )
    else:
        if accel_time_s < min_accel_s:
            why = f"{accel_time_s:.1f} s of ≥ 2 m/s² horizontal acceleration"
        elif not fit.interior:
            why = "minimum at the edge of the search range"
        else:
            why = f"interval {ci[1] - ci[0]:.3f} s wide, standard error {fit.sigma_model:.3g} s"
        p = Parameter.scalar(
            name, key, "s", prior, nan, excited=False, method=METHOD, prior=prior,
            note=f"not observable in this flight ({why}); {EXCITE_NOTE}",
        )  # fmt: skip
    p.extra.update(extra)
    return p


def gps_latency_xcorr(
    inputs: ReplayInputs,
    estimate: ReplayResult,
    config: FilterConfig,
    *,
    max_latency_s: float = 0.3,
    grid_step_s: float = 0.002,
    window_s: float = 4.0,
    bootstrap: int = 2000,
    seed: int = 0,
    max_sigma_s: float = 0.01,
    max_ci_width_s: float = 0.06,
    min_accel_s: float = 2.0,
    velocity_form: str = "levels",
) -> XcorrLatency:
    """GPS position and velocity latencies (s, arrival − validity) by least squares of the
    GPS against the IMU (module docstring), each with its own 95 % interval.

    ``inputs``: the replay's columns (IMU body FRD, GPS antenna position and velocity NED,
    arrival times in s); ``estimate``: an EKF replay of the same inputs, of which only the
    slow part (20 s means) of the attitude quaternion (body→NED) and of the IMU bias
    estimates is used — the fast part of the attitude comes from the gyros. The estimate's
    GPS latencies enter only through that slow attitude, which they still tilt and turn when
    tens of milliseconds off: :func:`gps_latency_xcorr_replayed` removes that dependence by
    replaying with the latencies found. ``config``: the lever arms (``gps.antenna_position_m``,
    ``filter.imu_position_m``, m, body FRD), gravity, the IMU sample convention, and the
    priors (``gps.position_latency_s``, ``gps.velocity_latency_s``) kept when the flight does
    not excite a latency. τ is searched over [−40 ms, ``max_latency_s`` + 40 ms] on a grid
    of ``grid_step_s``; ``window_s`` (s) is the length of the nuisance and bootstrap windows;
    ``bootstrap`` replicates drawn with ``seed``. A latency is ``excited`` when its
    model-based standard error is at most ``max_sigma_s`` (s), its interval at most
    ``max_ci_width_s`` (s) wide, its minimum inside the grid and the flight's horizontal
    acceleration (1 s means) at least 2 m/s² for ``min_accel_s`` (s) in all.
    ``velocity_form``:
    ``"levels"`` (velocities against the integrated IMU velocity) or ``"differences"``
    (consecutive changes against the mean IMU acceleration).
    """
    if velocity_form not in _VELOCITY_FORMS:
        raise ValueError(f"velocity_form {velocity_form!r}: one of {sorted(_VELOCITY_FORMS)}")
    if not (max_latency_s > 0 and grid_step_s > 0 and window_s > 0 and bootstrap > 0):
        raise ValueError("max_latency_s, grid_step_s, window_s and bootstrap must be positive")
    kin = imu_kinematics(inputs, estimate, config)
    grid = _grid(max_latency_s, grid_step_s)
    rng = np.random.default_rng(seed)
    smooth = max(1, round(1.0 / max(float(np.median(np.diff(kin.t))), 1e-6)))
    a_h = np.convolve(kin.a_h, np.ones(smooth) / smooth, mode="same")  # 1 s mean
    accel_time = float(np.sum(np.diff(kin.t)[a_h[1:] >= 2.0]))
    limits = {
        "max_sigma_s": max_sigma_s,
        "max_ci_width_s": max_ci_width_s,
        "min_accel_s": min_accel_s,
    }
    results = []
    for name, problem, prior in (
        ("position_latency_s", _position_problem(inputs, kin, grid, window_s),
         config.gps.position_latency_s),
        ("velocity_latency_s", _VELOCITY_FORMS[velocity_form](inputs, kin, grid, window_s),
         config.gps.velocity_latency_s),
    ):  # fmt: skip
        fit = _fit(problem, grid, bootstrap=bootstrap, rng=rng) if len(problem.y) else None
        param = _parameter(name, f"gps.{name}", fit, prior, accel_time_s=accel_time, **limits)
        curve = LatencyCurve(
            grid,
            fit.rms if fit is not None else np.full(len(grid), np.nan),
            fit.terms if fit is not None else 0,
            fit.tau_hat if fit is not None else math.nan,
        )
        results.append((param, curve))
    (pos, pos_curve), (vel, vel_curve) = results
    return XcorrLatency(pos, vel, pos_curve, vel_curve)


def gps_latency_xcorr_replayed(
    inputs: ReplayInputs,
    config: FilterConfig,
    init: InitialState,
    *,
    iterations: int = 3,
    max_latency_s: float = 0.3,
    bootstrap: int = 2000,
    seed: int = 0,
) -> XcorrLatency:
    """:func:`gps_latency_xcorr` made independent of the configured latencies: replay the EKF
    (``init`` as :func:`~nav_tune.replay.driver.initial_state` gives it), estimate, replay
    again with the estimated latencies (clipped to [0, ``max_latency_s``]), estimate again —
    ``iterations`` estimates in all (it settles in two or three). ``bootstrap`` and ``seed``
    as :func:`gps_latency_xcorr`; its other options keep their defaults.

    Why: the estimate's attitude enters the IMU side, and a filter replayed with latencies
    tens of milliseconds off tilts and turns its attitude in step with every manoeuvre (it
    explains the GPS's lag by attitude); on the simulator's aggressive flight that moves a
    single pass by about 10 ms from a configured 0. The priors reported stay ``config``'s."""
    current = config
    result: XcorrLatency | None = None
    for _ in range(max(1, iterations)):
        estimate = replay(inputs, current, init)
        result = gps_latency_xcorr(
            inputs, estimate, config, max_latency_s=max_latency_s, bootstrap=bootstrap, seed=seed
        )
        found = {}
        for p in (result.position, result.velocity):
            tau = float(p.extra.get("xcorr_estimate_s", p.value[0]))
            if p.excited[0] and math.isfinite(tau):
                found[p.key] = min(max(tau, 0.0), max_latency_s)
        if not found:
            break
        current = current.with_values(found)
    assert result is not None
    return result
