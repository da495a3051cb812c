"""Autocovariance least squares on the EKF's innovations: the tuning issue's item 3.

Odelson, Rajamani & Rawlings (Automatica 42, 2006) estimate Q and R from the innovations of a
filter that runs with *wrong* Q and R: whatever gain K the filter uses, its state error
ε = x − x̂ obeys, between and at the updates,

    ε⁻ₖ₊₁ = Φₖ ε⁺ₖ + wₖ,        ε⁺ₖ = (I − KₖHₖ) ε⁻ₖ − Kₖ vₖ,        νₖ = Hₖ ε⁻ₖ + vₖ,

so the innovations' auto- and cross-covariances are *linear* in the true noise covariances,
with the filter's own Φ, H and K as coefficients — and a least-squares fit of the observed
products νₖνⱼᵀ to that linear model, with positivity constraints, gives Q and R. The
time-varying form (Rajamani's thesis, ch. 4; a GPS/INS never has a constant gain) is used:
nothing is averaged over time, the covariances are propagated along the flight.

Here every noise component of the configuration is one unknown *scale* θ_m ≥ 0 on its
configured value — the accelerometer's white noise per axis, the gyro's, the two bias random
walks (process noise; the terrain's is held), and each aid source's R per axis — so the true
Q = Σ θ_m Q_m and R = Σ θ_m R_m, and θ = 1 everywhere is the configuration. Then

    E[ε⁻ₖε⁻ₖᵀ] = Σₖ(θ) = Σ⁽⁰⁾ₖ + Σ_m θ_m Σ⁽ᵐ⁾ₖ

is affine in θ: each Σ⁽ᵐ⁾ is propagated like the filter's P (P ← J(ΦPΦᵀ + Q)Jᵀ, the
Joseph update (I − KH)P(I − KH)ᵀ + KRKᵀ with the filter's K, the renormalisation J), but
driven only by the noise component m (Σ⁽⁰⁾: by the initial covariance and the held terms).
At θ = 1 the sum *is* the filter's P (a test checks it, record by record). The model of
each update's products, for the same sensor's updates j < k within :data:`LAGS` of it:

    E[νₖνₖᵀ] = Hₖ Σₖ(θ) Hₖᵀ + Rₖ(θ),          E[νₖνⱼᵀ] = Hₖ Xₖ,ⱼ(θ),

with X the cross-covariance E[ε νⱼᵀ], started right after update j as (I − KⱼHⱼ)Σⱼ(θ)Hⱼᵀ
− KⱼRⱼ(θ) and carried by the same Φ, (I − KH) and J. The lags are what separate Q from R:
an R too small for the truth leaves innovations that are negatively correlated at lag one
(the filter chased the noise), a Q too small positively correlated ones (it lagged the
motion); the zero lag alone says only that S is too small.

The matrices come from the numpy oracle (:mod:`nav_tune.replay.oracle`, the independent
implementation of the C++ filter, agreeing with it to rounding) through its
:class:`~nav_tune.replay.oracle.LinearisationObserver` hook: the C++ filter keeps no
per-step Φ or K, and the oracle's are exactly what it applies. The oracle runs at a few
thousand IMU samples per second, so a long flight is analysed over its first
:data:`MAX_SPAN_S` after the filter settles.

The fit, in cvxpy: each product is normalised by √(S_aa S_bb) of the filter's own S (its
standard deviation when the filter is right: the sensors and lags weigh alike), the products
of the first :data:`SETTLE_S` after initialisation are left out (the initial error is
modelled as the configured P₀, which a wrong alignment is not), and the normal equations
are summed per :data:`BLOCK_S` block of time, so that a moving-block bootstrap over the
blocks re-solves the small positive least squares (one cvxpy Parameter problem) per
replicate: the 95 % intervals, percentiles of the replicates (blocks much longer than the
innovations' correlation carry it into the interval). A scale the flight does not pin down
— its interval spans more than :data:`~nav_tune.tuning.residual.EXCITED_SPAN` — is not
excited and keeps the configured value.

What it assumes, and so where it is biased: the filter's other parameters (latencies, lever
arms) are right — a wrong latency correlates the innovations too, and ALS reads that as
noise — and the model is linear about the filter's estimate. ``nav-tune tune``
(:mod:`nav_tune.tuning.run`) therefore runs it at the tuned configuration: the third
estimate of the noise it reports (scales near 1: the innovations agree with it). (As the
likelihood's starting point — the issue's other use — it helped on simulated flights and
hurt on real logs, whose model errors ALS reads as noise; not used so, for now.)
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import cvxpy
import numpy as np

from nav_tune.aiding import AID_SOURCES, AidSource
from nav_tune.estimation import F64, NUM_STATES, ImuColumns, InitialState, ReplayInputs
from nav_tune.replay import oracle
from nav_tune.replay.config import SPECS, FilterConfig
from nav_tune.tuning.likelihood import without
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.residual import interval_excited
from nav_tune.tuning.space import has_data

cp: Any = cvxpy  # cvxpy's annotations are partial (see residual.py)

METHOD: Final = "acls"
LAGS: Final = 5  # same-sensor lags modelled (updates, not seconds)
SETTLE_S: Final = 20.0  # products this soon after initialisation are left out, s
MAX_SPAN_S: Final = 150.0  # flight analysed after initialisation, s (the oracle: ~1 s per 10 s)
BLOCK_S: Final = 5.0  # bootstrap block length, s
N_BOOTSTRAP: Final = 200
# A scale whose column of the normal equations is below this fraction of the largest (a
# sensor without accepted updates, a random walk the span cannot show) is not fitted: NaN.
UNINFORMED: Final = 1e-12
# A tiny ridge on the Jacobi-scaled normal equations of the rest (unit diagonal), so that
# nearly collinear scales stay solvable (their bootstrap spread says they are).
RIDGE: Final = 1e-10


@dataclass(frozen=True)
class Component:
    """One noise component θ scales: configuration ``key`` (its ``axis``, None for a
    scalar key) and where it enters: the process-noise ``mask`` over the 17 states, or
    the aid source ``sensor``'s R element (axis, axis)."""

    key: str
    axis: int | None
    mask: F64 | None = None
    sensor: str = ""

    @property
    def label(self) -> str:
        return self.key if self.axis is None else f"{self.key}[{self.axis}]"


def _process_components(config: FilterConfig) -> list[Component]:
    """The fitted process-noise components, from the oracle's Q layout (Params.of: the
    velocity rows per accelerometer axis, the quaternion rows from the gyro, the bias
    rows; the terrain's random walk is held)."""
    out = []
    for axis in range(3):
        m = np.zeros(NUM_STATES)
        m[oracle.VEL.start + axis] = 1.0
        out.append(Component("process.accel_var_m2ps3", axis, m))
    for key, rows in (
        ("process.quat_var_ps", oracle.QUAT),
        ("process.accel_bias_var_m2ps5", oracle.ACC_BIAS),
        ("process.gyro_bias_var_rad2ps3", oracle.GYRO_BIAS),
    ):
        m = np.zeros(NUM_STATES)
        m[rows] = 1.0
        if np.any(np.asarray(config.get(key), dtype=np.float64) > 0):
            out.append(Component(key, None, m))
    return out


def _measurement_components(rows: Sequence[AidSource]) -> list[Component]:
    """One R scale per axis of each aid source that fused updates."""
    out = []
    for row in rows:
        for axis in range(row.dim):
            out.append(Component(row.noise_keys[0], axis if row.dim > 1 else None, sensor=row.name))
    return out


@dataclass
class _Blocks:
    """The normal equations of the weighted products, summed per block of time."""

    m: int
    gram: dict[int, F64] = field(default_factory=dict)
    rhs: dict[int, F64] = field(default_factory=dict)

    def add(self, block: int, coef: F64, target: F64) -> None:
        """Rows ``coef`` (n×M) with targets ``target`` (n) into ``block``."""
        if block not in self.gram:
            self.gram[block] = np.zeros((self.m, self.m))
            self.rhs[block] = np.zeros(self.m)
        self.gram[block] += coef.T @ coef
        self.rhs[block] += coef.T @ target


def _congruence(f: F64, a: F64) -> F64:
    """F Aₘ Fᵀ for every m of a stack A ((M+1)×17×17), as two matrix products (each one
    BLAS call over the whole stack: half the time of a broadcast ``f @ a @ f.T``)."""
    m, n, _ = a.shape
    af = (a.reshape(m * n, n) @ f.T).reshape(m, n, n)  # Aₘ Fᵀ
    return (f @ af.transpose(1, 0, 2).reshape(n, m * n)).reshape(n, m, n).transpose(1, 0, 2)


def _left(f: F64, x: F64) -> F64:
    """F X of an array with the state axis first (17×…), as one matrix product."""
    return (f @ x.reshape(x.shape[0], -1)).reshape(x.shape)


class Tracker:
    """The ALS bookkeeping as a :class:`~nav_tune.replay.oracle.LinearisationObserver`:
    Σ(θ) and the lagged X(θ) carried along the oracle's run, and each accepted update's
    products with their affine model added to the normal equations (module doc).

    Σ(θ) is held as its M+1 affine coefficients (``sigma``, (M+1)×17×17); the lagged
    cross-covariances of each sensor's last :data:`LAGS` updates as one array of slots
    (``lag_x``, 17×slots×(M+1)×3, a ring of LAGS slots per sensor, columns beyond the
    sensor's dimension zero), state axis first: every map the filter applies to them is
    one matrix product (a BLAS call, not a Python loop over slots and components).
    ``check`` (tests): keep, per update, the filter's S beside the model's S at θ = 1.
    Only the products from ``settle_s`` to ``span_s`` after the filter starts are fitted."""

    def __init__(
        self,
        components: Sequence[Component],
        *,
        settle_s: float = SETTLE_S,
        span_s: float = MAX_SPAN_S,
        check: bool = False,
    ) -> None:
        self.components = list(components)
        m = self.m = len(self.components)
        self.q_masks = np.zeros((m + 1, NUM_STATES))
        self.q_masks[0] = 1.0  # the held process noise (terrain)
        for i, c in enumerate(self.components):
            if c.mask is not None:
                self.q_masks[i + 1] = c.mask
                self.q_masks[0] -= c.mask
        # Per sensor, its fitted R elements: (component index, axis).
        self.r_index: dict[str, list[tuple[int, int]]] = {row.name: [] for row in AID_SOURCES}
        for i, c in enumerate(self.components):
            if c.sensor:
                self.r_index[c.sensor].append((i + 1, c.axis or 0))
        self.sensor_slot = {row.name: k for k, row in enumerate(AID_SOURCES)}
        slots = LAGS * len(AID_SOURCES)
        self.sigma = np.zeros((m + 1, NUM_STATES, NUM_STATES))
        self.lag_x = np.zeros((NUM_STATES, slots, m + 1, 3))
        self.lag_y = np.zeros((slots, 3))
        self.lag_sd = np.ones((slots, 3))
        self.lag_filled = np.zeros(slots, dtype=bool)
        self.updates = dict.fromkeys(self.sensor_slot, 0)
        self.blocks = _Blocks(m)
        self.settle_s, self.span_s = settle_s, span_s
        self.fit_from_s = self.fit_until_s = math.inf  # set when the filter starts
        self.products = 0
        # Per component, the sum and count of the R element it scales over the fitted
        # updates: the mean R the filter used (the receiver's σ², a range's (σ₀ + f·r)²).
        self.r_sum = np.zeros(m)
        self.r_count = np.zeros(m)
        self.check = check
        self.s_pairs: list[tuple[F64, F64]] = []

    # -- the observer protocol

    def started(self, t: float, p: F64) -> None:
        self.fit_from_s = t + self.settle_s
        self.fit_until_s = t + self.span_s
        self.sigma[:] = 0.0
        self.sigma[0] = p
        self.lag_x[:] = 0.0
        self.lag_filled[:] = False

    def propagated(self, phi: F64, q_diag_dt: F64, norm: F64) -> None:
        f = norm @ phi
        q = self.q_masks * q_diag_dt  # (M+1)×17: each component's diagonal Q
        self.sigma = _congruence(f, self.sigma) + (norm * q[:, None, :]) @ norm.T
        self.lag_x = _left(f, self.lag_x)

    def updated(self, update: oracle.AppliedUpdate) -> None:
        u = update
        d = len(u.y)
        used, r_aff = self._r_affine(u.sensor, u.r)  # R(θ) = Σ over ``used`` of r_aff
        hs = u.h @ self.sigma  # (M+1)×d×17
        if self.check:
            model = hs @ u.h.T
            model[used] += r_aff
            self.s_pairs.append((u.s.copy(), model.sum(axis=0)))
        ring = self._ring(u.sensor)
        if self.fit_from_s <= u.t < self.fit_until_s:
            self._observe(u, hs, (used, r_aff), ring)
        ng = u.norm @ (np.eye(NUM_STATES) - u.k @ u.h)
        x_new = ng @ hs.transpose(0, 2, 1)  # J(I − KH)ΣHᵀ, (M+1)×17×d
        kr = u.k @ r_aff  # len(used)×17×d
        x_new[used] -= u.norm @ kr
        self.sigma = _congruence(ng, self.sigma)
        self.sigma[used] += u.norm @ (kr @ u.k.T) @ u.norm.T
        self.lag_x = _left(ng, self.lag_x)
        # The new cross-covariance replaces the oldest of its sensor's ring (just used at
        # its last lag).
        slot = ring[self.updates[u.sensor] % LAGS]
        self.lag_x[:, slot] = 0.0
        self.lag_x[:, slot, :, :d] = x_new.transpose(1, 0, 2)
        self.lag_y[slot, :d] = u.y
        self.lag_sd[slot, :d] = np.sqrt(np.diag(u.s))
        self.lag_filled[slot] = True
        self.updates[u.sensor] += 1

    # -- the model and the products

    def _ring(self, sensor: str) -> np.ndarray:
        first = self.sensor_slot[sensor] * LAGS
        return np.arange(first, first + LAGS)

    def _r_affine(self, sensor: str, r: F64) -> tuple[np.ndarray, F64]:
        """R(θ): the component indices it depends on (0: the held part) and their
        matrices, len(used)×d×d — each fitted axis's element in its component."""
        pairs = self.r_index[sensor]
        used = np.array([0] + [i for i, _ in pairs], dtype=np.int64)
        out = np.zeros((len(used), *r.shape))
        out[0] = r
        for j, (_, axis) in enumerate(pairs, start=1):
            out[j, axis, axis] = r[axis, axis]
            out[0, axis, axis] = 0.0
        return used, out

    def _observe(
        self, u: oracle.AppliedUpdate, hs: F64, r_model: tuple[np.ndarray, F64], ring: np.ndarray
    ) -> None:
        """This update's products with their models into the normal equations: ν νᵀ (upper
        triangle) against H Σ Hᵀ + R, and ν νⱼᵀ against H X for its sensor's earlier
        updates j in the ring; each normalised by the filter's √(S_aa S_bb). ``hs`` is
        H Σ(θ); ``r_model`` R(θ) as :meth:`_r_affine` gives it."""
        y, h, s = u.y, u.h, u.s
        used, r_aff = r_model
        for i, axis in self.r_index[u.sensor]:
            self.r_sum[i - 1] += u.r[axis, axis]
            self.r_count[i - 1] += 1
        d = len(y)
        sd = np.sqrt(np.diag(s))
        model0 = hs @ h.T
        model0[used] += r_aff
        iu = np.triu_indices(d)
        w0 = 1.0 / (sd[iu[0]] * sd[iu[1]])
        coefs = [model0[:, iu[0], iu[1]] * w0]  # (M+1)×n
        targets = [y[iu[0]] * y[iu[1]] * w0]
        lags = ring[self.lag_filled[ring]]
        if len(lags):
            # H X per lag: d×lags×(M+1)×d, to lags×(M+1)×d×d.
            model = np.tensordot(h, self.lag_x[:, lags, :, :d], axes=(1, 0)).transpose(1, 2, 0, 3)
            w = 1.0 / (sd[None, :, None] * self.lag_sd[lags][:, None, :d])  # lags×d×d
            coefs.append((model * w[:, None]).transpose(1, 0, 2, 3).reshape(self.m + 1, -1))
            targets.append((y[None, :, None] * self.lag_y[lags][:, None, :d] * w).ravel())
        coef = np.concatenate(coefs, axis=1)
        target = np.concatenate(targets) - coef[0]
        self.blocks.add(math.floor(u.t / BLOCK_S), coef[1:].T, target)
        self.products += len(target)


# --- the fit ---------------------------------------------------------------------------------


class _Problem:
    """min ‖Lᵀθ − L⁻¹h‖² = θᵀGθ − 2hᵀθ + const over θ ≥ 0, G = LLᵀ the normal equations'
    Gram matrix and h their right side: one cvxpy problem, its data Parameters, re-solved
    per bootstrap replicate."""

    def __init__(self, m: int) -> None:
        self.theta = cp.Variable(m, nonneg=True)
        self.l_t = cp.Parameter((m, m))
        self.b = cp.Parameter(m)
        objective = cp.Minimize(cp.sum_squares(self.l_t @ self.theta - self.b))
        self.problem = cp.Problem(objective)

    def solve(self, gram: F64, rhs: F64) -> F64:
        m = len(rhs)
        # Solved for D θ, D = √diag(G) (Jacobi scaling: the scales' columns differ by many
        # decades — a GPS variance against a bias random walk — and the solver's
        # tolerances are absolute); D θ ≥ 0 ⇔ θ ≥ 0.
        d = np.sqrt(np.maximum(np.diagonal(gram), 1e-300))
        scaled = gram / np.outer(d, d) + RIDGE * np.eye(m)
        chol = np.linalg.cholesky(scaled)
        self.l_t.value = chol.T
        self.b.value = np.linalg.solve(chol, rhs / d)
        # Clarabel (interior point, a cvxpy dependency): OSQP, cvxpy's default for a QP,
        # stops at 1e-3 relative accuracy and warns on the ill-conditioned components.
        self.problem.solve(solver=cp.CLARABEL)
        if self.theta.value is None:
            raise RuntimeError(f"ACLS: cvxpy found no solution ({self.problem.status})")
        return np.maximum(np.asarray(self.theta.value, dtype=np.float64), 0.0) / d


@dataclass(frozen=True)
class AclsFit:
    """The fitted scales θ on the configured noise components (``components``), their 95 %
    intervals (``lo``, ``hi``; bootstrap percentiles), the products and blocks they rest
    on, the span of flight analysed (s, from the filter's start) and the wall time, s."""

    components: tuple[Component, ...]
    theta: F64
    lo: F64
    hi: F64
    products: int
    mean_r: F64  # per component, the mean R element it scaled under ``config`` (NaN: process)
    blocks: int
    span_s: float
    wall_s: float


def fit_blocks(blocks: _Blocks, *, n_bootstrap: int = N_BOOTSTRAP, seed: int = 0) -> F64:
    """θ and its bootstrap replicates, (1 + n_bootstrap)×M: row 0 the fit to every block,
    the others to the blocks (of :data:`BLOCK_S`) drawn with replacement. A scale nothing
    informs (:data:`UNINFORMED`) is NaN throughout: not fitted, rather than any value the
    solver's tolerance leaves it at (all of them when no update was fused after the
    settling time: a short log)."""
    keys = sorted(blocks.gram)
    if not keys:  # no accepted update after the settling time: nothing is fitted
        return np.full((1 + n_bootstrap, blocks.m), np.nan)
    gram = np.stack([blocks.gram[k] for k in keys])
    rhs = np.stack([blocks.rhs[k] for k in keys])
    diag = np.diagonal(gram.sum(axis=0))
    informed = diag > UNINFORMED * max(float(diag.max()), 1e-300)
    idx = np.flatnonzero(informed)
    gram, rhs = gram[:, idx][:, :, idx], rhs[:, idx]
    problem = _Problem(len(idx))
    out = np.full((1 + n_bootstrap, blocks.m), np.nan)
    out[0, idx] = problem.solve(gram.sum(axis=0), rhs.sum(axis=0))
    rng = np.random.default_rng(seed)
    for b in range(n_bootstrap):
        pick = rng.integers(0, len(keys), size=len(keys))
        out[1 + b, idx] = problem.solve(gram[pick].sum(axis=0), rhs[pick].sum(axis=0))
    return out


def until(inputs: ReplayInputs, t_end_s: float) -> ReplayInputs:
    """``inputs`` without anything after ``t_end_s`` (s from t0)."""
    imu = inputs.imu
    n = int(np.searchsorted(imu.t_s, t_end_s, side="right"))
    cut = ImuColumns(
        np.ascontiguousarray(imu.t_s[:n]),
        tuple(np.ascontiguousarray(a[:n]) for a in imu.accel),  # type: ignore[arg-type]
        tuple(np.ascontiguousarray(g[:n]) for g in imu.gyro),  # type: ignore[arg-type]
    )
    drop = {row.name: inputs.aid(row.name).t_s > t_end_s for row in AID_SOURCES}
    return dataclasses.replace(without(inputs, drop), imu=cut)


def components_of(config: FilterConfig, inputs: ReplayInputs) -> list[Component]:
    """The noise components of θ: the process noise's (:func:`_process_components`) and
    one R scale per axis of every enabled aid source with data."""
    rows = [
        row
        for row in AID_SOURCES
        if has_data(inputs, row) and bool(config.get(f"{row.section}.enabled"))
    ]
    return _process_components(config) + _measurement_components(rows)


def fit_acls(
    inputs: ReplayInputs,
    config: FilterConfig,
    init: InitialState,
    *,
    iterations: int = 1,
    span_s: float = MAX_SPAN_S,
    settle_s: float = SETTLE_S,
    n_bootstrap: int = N_BOOTSTRAP,
    seed: int = 0,
) -> AclsFit:
    """ALS of the log's innovations under ``config`` (module doc): the oracle replays the
    first ``span_s`` after the filter starts, products from ``settle_s`` on are fitted.
    ``iterations`` > 1 replays again with the noise scaled by the fitted θ (the scales it
    pinned down; :func:`scaled_config`) and fits again: the closer the filter's gain to the
    optimal, the more the innovations say about Q (one pass from a Q 100× too large finds
    little). The θ returned are relative to ``config``."""
    start = time.perf_counter()
    components = components_of(config, inputs)
    t_first = (
        init.t_s if init.mode == "given" else float(inputs.imu.t_s[0]) + init.static_duration_s
    )
    cut = until(inputs, t_first + span_s)
    total = np.ones(len(components))
    current = config
    for _ in range(max(iterations, 1)):
        tracker = Tracker(components, settle_s=settle_s, span_s=span_s)
        oracle.oracle_replay(cut, current, init, output_interval_s=1e9, observer=tracker)
        reps = fit_blocks(tracker.blocks, n_bootstrap=n_bootstrap, seed=seed) * total
        # The mean R of this pass, back to ``config``'s (this pass ran at R × total).
        mean_r = np.where(
            tracker.r_count > 0, tracker.r_sum / np.maximum(tracker.r_count, 1) / total, np.nan
        )
        lo, hi = np.percentile(reps[1:], [2.5, 97.5], axis=0) if n_bootstrap else (reps[0],) * 2
        # NaN (not fitted) or not pinned down: the scale stays where this pass ran.
        step = np.where(
            [interval_excited(float(a), float(b)) for a, b in zip(lo, hi, strict=True)],
            reps[0],
            total,
        )
        current = scaled_config(config, components, step)
        total = step
    return AclsFit(
        components=tuple(components),
        theta=reps[0],
        lo=np.asarray(lo),
        hi=np.asarray(hi),
        products=tracker.products,
        mean_r=mean_r,
        blocks=len(tracker.blocks.gram),
        span_s=span_s,
        wall_s=time.perf_counter() - start,
    )


def scaled_config(
    config: FilterConfig, components: Sequence[Component], theta: F64
) -> FilterConfig:
    """``config`` with each component's noise scaled by its θ (a range sensor's σ
    coefficients by √θ)."""
    values: dict[str, Any] = {}
    for c, t in zip(components, theta, strict=True):
        row = _row_of_key(c.key)
        if row is not None and row.layout == "range":
            for key in row.noise_keys:
                values[key] = float(config.get(key)) * math.sqrt(float(t))
            continue
        current = values.get(c.key, config.get(c.key))
        if isinstance(current, tuple):
            v = list(current)
            v[c.axis or 0] = float(config.get(c.key)[c.axis or 0]) * float(t)
            values[c.key] = tuple(v)
        else:
            values[c.key] = float(config.get(c.key)) * float(t)
    return config.with_values(values)


# --- the parameters --------------------------------------------------------------------------


def _row_of_key(key: str) -> AidSource | None:
    return next((row for row in AID_SOURCES if key in row.noise_keys), None)


def acls_parameters(
    fit: AclsFit, run_config: FilterConfig, prior_config: FilterConfig, *, where: str
) -> dict[str, Parameter]:
    """One :class:`Parameter` per noise key of the fit (method ``"acls"``), by dotted key:
    θ times ``run_config``'s value (the configuration the ALS ran at), a variance key
    scaled by θ, a range sensor's σ = sigma0_m + sigma_fraction · range by √θ (one scale on
    its R: both coefficients; ALS does not separate them). Priors and the value of an
    unexcited element: ``prior_config``'s. ``extra``: ``scale`` and ``scale_ci95`` per element.
    ``where`` says in the note which configuration the ALS ran at."""
    by_key: dict[str, list[int]] = {}
    for i, c in enumerate(fit.components):
        by_key.setdefault(c.key, []).append(i)
    out: dict[str, Parameter] = {}
    for key, idx in by_key.items():
        row = _row_of_key(key)
        keys = row.noise_keys if row is not None and row.layout == "range" else (key,)
        power = 0.5 if row is not None and row.layout == "range" else 1.0
        for k in keys:
            out[k] = _scaled_parameter(
                k,
                components=[fit.components[i] for i in idx],
                fit=fit,
                idx=idx,
                power=power,
                run_config=run_config,
                prior_config=prior_config,
                where=where,
            )
    return out


def _scaled_parameter(
    key: str,
    *,
    components: Sequence[Component],
    fit: AclsFit,
    idx: Sequence[int],
    power: float,
    run_config: FilterConfig,
    prior_config: FilterConfig,
    where: str,
) -> Parameter:
    base = np.atleast_1d(np.asarray(run_config.get(key), dtype=np.float64))
    prior = np.atleast_1d(np.asarray(prior_config.get(key), dtype=np.float64))
    theta, lo, hi = fit.theta[list(idx)], fit.lo[list(idx)], fit.hi[list(idx)]
    axes = [c.axis or 0 for c in components]
    # A receiver-σ GPS: the filter's R was the receiver's σ² (× the scale²), not the key's
    # variance; θ scales that, so the value is θ times the mean R it used.
    row = _row_of_key(key)
    receiver = (
        row is not None
        and bool(row.sigma_columns)
        and bool(run_config.get("gps.use_receiver_sigma"))
    )
    values, cis, excited = [], [], []
    for j, axis in enumerate(axes):
        b = float(base[axis if len(base) > 1 else 0])
        if receiver and math.isfinite(float(fit.mean_r[idx[j]])):
            b = float(fit.mean_r[idx[j]])
        x = interval_excited(float(lo[j]), float(hi[j]))
        excited.append(x)
        values.append(
            b * float(theta[j]) ** power if x else float(prior[axis if len(prior) > 1 else 0])
        )
        cis.append((b * float(lo[j]) ** power, b * float(hi[j]) ** power))
    note = (
        f"autocovariance least squares of {fit.products} innovation products over"
        f" {fit.span_s:.0f} s (lags ≤ {LAGS}), at {where}"
    )
    if receiver:
        note += "; the filter used the receiver's σ: the value is θ × the mean R it used"
    if not all(excited):
        note += "; an unexcited element: its interval spans more than ×10, prior kept"
    return Parameter(
        name=key.split(".", 1)[1],
        key=key,
        unit=SPECS[key].unit,
        value=tuple(values),
        ci95=tuple(cis),
        excited=tuple(excited),
        method=METHOD,
        prior=tuple(float(prior[a if len(prior) > 1 else 0]) for a in axes),
        note=note,
        extra={
            "scale": [float(t) for t in theta],
            "scale_ci95": [[float(a), float(b)] for a, b in zip(lo, hi, strict=True)],
        },
    )
