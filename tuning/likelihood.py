"""The prediction-error method: θ that makes the EKF's innovations most likely, by C++ replays.

For a configuration θ the replay gives every measurement's innovation ν and its covariance
S = HPHᵀ + R (the filter's own, closed loop: a latency or a noise changes the trajectory the
later innovations are measured from). The negative log-likelihood of the flight is

    L(θ) = Σ_k ½ (log|2π S_k| + min(ν_kᵀ S_k⁻¹ ν_k, c))

over every aid-source measurement the filter could fuse — a robust form: a measurement the
gate rejects costs the gate ``c`` and not its NIS, so one GPS glitch does not drag a noise
variance up by orders of magnitude (c is the χ² quantile :data:`GATE_PROBABILITY`, and the
replays use it as their gate too, so the filter and the objective agree on what an outlier
is). Adding the Gaussian prior of :mod:`nav_tune.tuning.space`, the fit maximises the
posterior by **Fisher scoring**: one replay per knob at a small step gives the sensitivities
∂ν/∂θ and ∂S/∂θ of every record (finite differences: the filter is C++ and fast; analytic
sensitivities would mean a second, differentiated filter), from which

    I_ij = Σ_k ∂ν_iᵀ S⁻¹ ∂ν_j + ½ tr(S⁻¹ ∂S_i S⁻¹ ∂S_j)

is the expected information and the step is (I + P⁻¹)⁻¹ times the gradient — Gauss–Newton
for a likelihood, which converges in a handful of iterations where a quasi-Newton method on
L alone would need hundreds of replays. The same I, at the optimum, gives the 95 % intervals
(the posterior covariance (I + P⁻¹)⁻¹), the parameter correlations and "excited": a knob
whose posterior spread is not well inside its prior's carries no information from this flight
and keeps its prior.

The replays of one iteration are independent: they run on a thread pool (the C++ loop
releases the GIL), both cores busy.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from scipy.stats import chi2

from nav_tune.aiding import AID_SOURCES
from nav_tune.estimation import (
    ACCEPTED,
    F64,
    AidColumns,
    InitialState,
    ReplayInputs,
    ReplayResult,
    gate_rejected,
)
from nav_tune.replay import driver
from nav_tune.replay.config import FilterConfig
from nav_tune.tuning.space import ParameterSpace

logger = logging.getLogger(__name__)

# The gate of the tuning replays, as a χ² tail probability per measurement: 1e-4 lets a
# correct model reject one measurement in ten thousand.
GATE_PROBABILITY: Final = 1e-4
# Estimate rows are not needed to score θ: one row per this interval keeps replays lean.
SCORING_OUTPUT_INTERVAL_S: Final = 1e9
# "Excited": the posterior 1σ is below this fraction of the prior's.
EXCITED_FRACTION: Final = 0.5
Z95: Final = 1.959963984540054

Progress = Callable[[int], None]  # told of every n replays finished


def gate_chi2(dim: int) -> float:
    """The tuning gate of a ``dim``-dimensional innovation (χ² quantile 1 − GATE_PROBABILITY)."""
    return float(chi2.ppf(1.0 - GATE_PROBABILITY, dim))


# The gate of the scoring replays: none. Gating inside the filter makes the likelihood
# jump wherever a measurement near the gate flips between fused and rejected (the whole
# trajectory after it changes), and scoring needs a smooth L. The outliers the gate
# would reject are instead found once per iteration (:meth:`LikelihoodProblem.screen`,
# with :func:`gate_chi2`) and left out of the inputs the scoring replays see.
OPEN_GATE: Final = 1e30


# The tuning replays fuse a measurement whole or not at all, and never reset the state: the
# screening's outliers leave whole measurements out of the scoring replays, so a screening
# filter that fused a rejected fix's height, or moved its state to a fix by the reset after
# persistent rejection, would drift from the filter the scoring then runs on the rest (and
# the fit follow it: the miscalibrated-compass flight of tests/test_tuning.py then lost
# three quarters of its GPS positions at the heading-only θ).
WHOLE_FIXES: Final[dict[str, Any]] = {
    "gps.partial_position_fusion": False,
    "gps.reset_timeout_s": 0.0,
}


def scoring_config(config: FilterConfig) -> FilterConfig:
    """``config`` as the scoring replays run it: no gates (:data:`OPEN_GATE`) and (almost)
    no estimate rows, every measurement fused whole and no reset (:data:`WHOLE_FIXES`).
    The fusion order stays the real-time one (arrival): the filter
    tuned is the filter that flies. (``[replay] fusion_order = "validity"`` moves the
    fusion instant by one IMU sample whenever a validity time crosses a sample, a step
    in L of several units; arrival order keeps L continuous in a latency.)

    The magnetometer keeps its heading-only gain here too (``mag.heading_only``), although
    the prediction-error method finds the true noise only for the optimal predictor:
    scored with the optimal gain, two agile simulated seeds recovered the IMU's σ within
    5 % (2× with the heading-only gain), but a real ArduPilot log's tuned replay then
    lost 53 % of its GPS to the gate and the 3-seed coverage fell to 38 of 45."""
    values: dict[str, Any] = {g.key: OPEN_GATE for row in AID_SOURCES for g in row.gates}
    values.update(WHOLE_FIXES)
    values["replay.output_interval_s"] = SCORING_OUTPUT_INTERVAL_S
    values["replay.fusion_order"] = "arrival"
    return config.with_values(values)


def screening_config(config: FilterConfig) -> FilterConfig:
    """``config`` as the screening replay runs it: :func:`scoring_config` with every aid
    source's gate at :func:`gate_chi2` of its dimension."""
    values = {g.key: gate_chi2(row.dim) for row in AID_SOURCES for g in row.gates}
    return scoring_config(config).with_values(values)


# Measurements arriving this soon after the filter starts are left out of tuning: their
# validity time, at a latency anywhere in the search range, may fall before the first
# state (status no_history), and a record that flips between fused and not makes L jump.
START_MARGIN_S: Final = 0.5


def _subset(columns: AidColumns, keep: np.ndarray) -> AidColumns:
    """``columns`` with only the samples ``keep`` (a boolean mask over its samples)."""
    n = len(columns.t_s)
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(columns):
        value = getattr(columns, f.name)
        if isinstance(value, tuple):
            changes[f.name] = tuple(
                np.ascontiguousarray(v[keep]) if len(v) == n else v for v in value
            )
        else:
            changes[f.name] = np.ascontiguousarray(value[keep])
    return dataclasses.replace(columns, **changes)


def without(inputs: ReplayInputs, drop: Mapping[str, np.ndarray]) -> ReplayInputs:
    """``inputs`` without the measurements ``drop`` marks (a boolean mask per sensor)."""
    aids = {}
    for row in AID_SOURCES:
        columns = inputs.aid(row.name)
        mask = drop.get(row.name)
        aids[row.name] = columns if mask is None or not mask.any() else _subset(columns, ~mask)
    return ReplayInputs.of(inputs.t0_ns, inputs.imu, aids)


@dataclass
class SensorRecords:
    """One sensor's innovations from one replay: ν (n×d), S (n×d×d) and which are usable
    (``fused``: accepted; ``scored``: accepted or rejected by the gate); ``t_s`` their
    arrival times."""

    t_s: F64
    innovation: F64
    s: F64
    fused: np.ndarray
    scored: np.ndarray


@dataclass
class Evaluation:
    """θ (internal coordinates), L(θ) without the prior, and the records it came from."""

    u: F64
    nll: float
    records: dict[str, SensorRecords]
    per_sensor_nll: dict[str, float] = field(default_factory=dict)


def _sensor_nll(rec: SensorRecords, gate: float) -> float:
    if not rec.scored.any():
        return 0.0
    nu = rec.innovation[rec.scored]
    s = rec.s[rec.scored]
    d = nu.shape[1]
    _, logdet = np.linalg.slogdet(s)
    nis = np.einsum("ni,ni->n", nu, np.linalg.solve(s, nu[..., None])[..., 0])
    return float(0.5 * np.sum(logdet + d * math.log(2.0 * math.pi) + np.minimum(nis, gate)))


def records_of(result: ReplayResult) -> dict[str, SensorRecords]:
    """The usable innovation records of a replay, by sensor (sensors without any left out)."""
    out = {}
    for row in AID_SOURCES:
        inn = result.innovations[row.name]
        if len(inn) == 0:
            continue
        d = row.dim
        status = inn.status
        out[row.name] = SensorRecords(
            t_s=np.asarray(inn.t_s, dtype=np.float64),
            innovation=np.asarray(inn.innovation, dtype=np.float64).reshape(-1, d),
            s=np.asarray(inn.s, dtype=np.float64).reshape(-1, d, d),
            fused=status == ACCEPTED,
            scored=(status == ACCEPTED) | gate_rejected(status),
        )
    return out


class LikelihoodProblem:
    """L(θ) of one log: its inputs, start and base configuration, and θ's space.

    ``workers``: replays run at once (default: the CPUs this process may use).
    ``progress(n)`` is told of every n replays finished.
    """

    def __init__(
        self,
        inputs: ReplayInputs,
        init: InitialState,
        config: FilterConfig,
        space: ParameterSpace,
        *,
        workers: int | None = None,
        progress: Progress | None = None,
    ) -> None:
        self.base_config = config  # as given: the user's gates and fusion order
        self.all_inputs = inputs
        self.inputs = inputs  # what the scoring replays see: screen() leaves outliers out
        self.init = init
        self.base = scoring_config(config)
        self.screening = screening_config(config)
        self.space = space
        self.screened: dict[str, int] = {}
        self.workers = workers or max(1, len(os.sched_getaffinity(0)))
        self.progress = progress
        self.replays = 0
        self._gates = {row.name: gate_chi2(row.dim) for row in AID_SOURCES}

    def evaluate(self, u: Sequence[float] | F64) -> Evaluation:
        """One replay at θ = ``u``."""
        u = np.asarray(u, dtype=np.float64)
        result = driver.replay(self.inputs, self.space.config(self.base, u), self.init)
        records = records_of(result)
        per_sensor = {name: _sensor_nll(rec, self._gates[name]) for name, rec in records.items()}
        self.replays += 1
        if self.progress is not None:
            self.progress(1)
        return Evaluation(u, float(sum(per_sensor.values())), records, per_sensor)

    def screen(self, u: Sequence[float] | F64) -> dict[str, int]:
        """Replay every measurement at θ = ``u`` with the tuning gates; leave the ones
        the gates reject, and those arriving within :data:`START_MARGIN_S` of the
        filter's start, out of the inputs of the scoring replays that follow. Returns
        the count left out per sensor (also kept as ``screened``)."""
        drop = self.outliers(u)
        self.inputs = without(self.all_inputs, drop)
        self.screened = {name: int(mask.sum()) for name, mask in drop.items() if mask.any()}
        return self.screened

    def outliers(self, u: Sequence[float] | F64) -> dict[str, np.ndarray]:
        """What :meth:`screen` leaves out at θ = ``u``: a mask over each aid source's
        samples (of ``all_inputs``), from one replay with the tuning gates."""
        u = np.asarray(u, dtype=np.float64)
        config = self.space.config(self.screening, u)
        result = driver.replay(self.all_inputs, config, self.init)
        self.replays += 1
        start = result.init_t_s if math.isfinite(result.init_t_s) else -math.inf
        drop = {}
        for row in AID_SOURCES:
            inn = result.innovations[row.name]
            drop[row.name] = gate_rejected(inn.status) | (inn.t_s < start + START_MARGIN_S)
        return drop

    def evaluate_many(self, us: Sequence[F64]) -> list[Evaluation]:
        """Replays at every θ of ``us``, on the thread pool."""
        if self.workers == 1 or len(us) == 1:
            return [self.evaluate(u) for u in us]
        with ThreadPoolExecutor(self.workers) as pool:
            return list(pool.map(self.evaluate, us))

    def prior_penalty(self, u: F64) -> float:
        z = (u - self.space.prior_u()) / self.space.prior_sigma()
        return float(0.5 * np.sum(z * z))

    def objective(self, ev: Evaluation) -> float:
        """L(θ) plus the prior: what the fit minimises."""
        return ev.nll + self.prior_penalty(ev.u)


@dataclass
class Sensitivity:
    """The local picture of L at θ: its gradient and expected information (data only, in
    internal coordinates) from one forward-difference replay per free knob."""

    base: Evaluation
    gradient: F64
    information: F64
    score_outer: F64  # J = Σ_blocks g_b g_bᵀ of the block scores (the sandwich's meat)
    sensor_information: dict[str, F64]  # the diagonal of each sensor's share of I


# The sandwich's blocks: innovations of one aid source are correlated over a few seconds
# (a GPS error that wanders, a wind gust); scores summed over blocks this long are about
# independent, so their scatter measures the information the flight really carries.
SCORE_BLOCK_S: Final = 5.0


def _sensor_information(
    base: SensorRecords, shifted: Sequence[SensorRecords], steps: Sequence[float]
) -> tuple[F64, F64, F64]:
    """One sensor's expected information I (p×p), the scores of its records summed per
    :data:`SCORE_BLOCK_S` block (blocks×p) and the block start times, from forward
    differences over the records fused in every replay.

    A record's score is ∂/∂θ_i of ½(log|S| + νᵀS⁻¹ν):
    ½ tr(S⁻¹∂S_i) + νᵀS⁻¹∂ν_i − ½ νᵀS⁻¹∂S_i S⁻¹ν."""
    p = len(shifted)
    ok = base.fused.copy()
    for rec in shifted:
        ok &= rec.fused
    if not ok.any():
        return np.zeros((p, p)), np.zeros((0, p)), np.zeros(0)
    s = base.s[ok]
    nu = base.innovation[ok]
    n, d = nu.shape
    s_inv = np.linalg.inv(s)
    dnu = np.stack(
        [(rec.innovation[ok] - nu) / h for rec, h in zip(shifted, steps, strict=True)], axis=-1
    )  # n×d×p
    ds = np.stack([(rec.s[ok] - s) / h for rec, h in zip(shifted, steps, strict=True)], axis=-1)
    # Batched matrix products, each sum a single (n·d·…)×p GEMM: the equivalent
    # three-operand einsums ("ndi,nde,nej->ij", …) run unoptimised loops, a quarter of a
    # 10-minute tune's wall time.
    sdnu = s_inv @ dnu  # S⁻¹ ∂ν_i
    info = dnu.reshape(n * d, p).T @ sdnu.reshape(n * d, p)
    m = (s_inv @ ds.reshape(n, d, d * p)).reshape(n, d, d, p)  # S⁻¹ ∂S_i
    m_swapped = m.transpose(0, 2, 1, 3)  # [n, a, b, i] = (S⁻¹ ∂S_i)_ba
    info += 0.5 * m.reshape(n * d * d, p).T @ np.ascontiguousarray(m_swapped).reshape(n * d * d, p)
    w = (s_inv @ nu[..., None])[..., 0]  # S⁻¹ν
    w_row = w[:, None, :]
    w_ds = (w_row @ ds.reshape(n, d, d * p)).reshape(n, d, p)  # Σ_a w_a ∂S_i[a, b]
    score = (
        0.5 * np.trace(m, axis1=1, axis2=2) + (w_row @ dnu)[:, 0, :] - 0.5 * (w_row @ w_ds)[:, 0, :]
    )
    block = np.floor(base.t_s[ok] / SCORE_BLOCK_S).astype(np.int64)
    starts, which = np.unique(block, return_inverse=True)
    sums = np.zeros((len(starts), p))
    np.add.at(sums, which, score)
    return np.asarray(info), sums, starts.astype(np.float64) * SCORE_BLOCK_S


def sensitivity(problem: LikelihoodProblem, u: F64, free: Sequence[int]) -> Sensitivity:
    """Gradient and information of L at ``u`` over the ``free`` knobs (others: zero rows)."""
    steps = problem.space.steps()
    knobs = problem.space.knobs
    us = [u]
    opposite_us: list[F64] = []
    central: list[int] = []  # positions in ``free`` of the latencies: central differences
    for j, i in enumerate(free):
        v = u.copy()
        # Step away from a bound: forward differences must stay inside the knob's range.
        lo, hi = knobs[i].bounds_u
        h = steps[i] if u[i] + steps[i] <= hi else -steps[i]
        v[i] = u[i] + h
        us.append(v)
        if knobs[i].kind == "latency" and lo <= u[i] - h <= hi:
            w = u.copy()
            w[i] = u[i] - h
            opposite_us.append(w)
            central.append(j)
    us += opposite_us
    evs = problem.evaluate_many(us)
    base, shifted, opposite = evs[0], evs[1 : len(free) + 1], evs[len(free) + 1 :]
    n = len(problem.space)
    grad = np.zeros(n)
    info = np.zeros((n, n))
    signed = [float(ev.u[i] - u[i]) for ev, i in zip(shifted, free, strict=True)]
    idx = np.asarray(free, dtype=int)
    for j, (ev, h) in enumerate(zip(shifted, signed, strict=True)):
        grad[idx[j]] = (ev.nll - base.nll) / h
    blocks: dict[float, F64] = {}
    per_sensor: dict[str, F64] = {}
    for name, rec in base.records.items():
        sub, sums, starts = _sensor_information(rec, [ev.records[name] for ev in shifted], signed)
        info[np.ix_(idx, idx)] += sub
        per_sensor[name] = np.zeros(n)
        per_sensor[name][idx] = np.diag(sub)
        for t0, g in zip(starts.tolist(), sums, strict=True):  # blocks shared by the sensors
            blocks[t0] = blocks.get(t0, np.zeros(len(idx))) + g
    # A forward difference is the gradient at the step's midpoint, g + ½ H h: on a latency
    # (H ≈ 3·10⁶ s⁻² on an agile flight, h = 5 ms) that ½Hh is as large as the gradient
    # 2.5 ms from the optimum, so the scoring stopped h/2 short of it. The expected
    # information is the curvature (a test checks it), so the midpoint's share comes off:
    # second-order accurate, without the central difference's second replay per knob.
    grad[idx] -= 0.5 * np.diag(info)[idx] * np.asarray(signed)
    # On a latency that share is large (½Hh ≈ 8000 at H ≈ 3·10⁶ s⁻²) and the information
    # within 10–20 % of H, which leaves an error of ~1000, a millisecond of latency: there a
    # central difference, one replay more per latency.
    for j, ev in zip(central, opposite, strict=True):
        grad[idx[j]] = (shifted[j].nll - ev.nll) / (2.0 * signed[j])
    meat = np.zeros((n, n))
    if blocks:
        g = np.stack(list(blocks.values()))
        meat[np.ix_(idx, idx)] = g.T @ g
    return Sensitivity(base, grad, info, meat, per_sensor)


@dataclass
class Fit:
    """The maximum a-posteriori θ and what it rests on.

    ``u`` the optimum (internal coordinates); ``covariance`` the covariance the intervals
    come from: the sandwich A⁻¹(J + P⁻¹)A⁻¹ with A = I + P⁻¹ and J the scatter of the
    block scores — for a filter whose model is right J ≈ I and it is the posterior
    covariance A⁻¹ (``model_covariance``); where the model is wrong (coloured noise, a
    mismatched dynamic) the scores scatter more than I says and the intervals widen with
    them, instead of excluding the truth by many σ. ``information`` the data's I; ``free``
    the knobs fitted (the others held at their prior); ``history`` the objective per
    iteration.
    """

    u: F64
    objective: float
    nll: float
    covariance: F64
    model_covariance: F64
    information: F64
    free: tuple[int, ...]
    iterations: int
    converged: bool
    history: list[float]
    evaluation: Evaluation

    def sigma(self) -> F64:
        return np.sqrt(np.diag(self.covariance))

    def correlation(self) -> F64:
        s = self.sigma()
        with np.errstate(invalid="ignore", divide="ignore"):
            c = self.covariance / np.outer(s, s)
        return np.asarray(np.nan_to_num(c))


# The integrated autocorrelation time of a sensor's standardised innovations, summed over
# lags while the autocorrelation stays above this (Sokal's window; at most MAX_LAG lags).
AUTOCORRELATION_CUTOFF: Final = 0.05
MAX_LAG: Final = 200


def autocorrelation_time(records: SensorRecords) -> float:
    """τ = 1 + 2 Σ_k ρ_k of the sensor's standardised innovations (each component, the
    largest): how many consecutive updates carry the information of one. A filter whose
    model is right has white innovations, τ = 1; a GPS whose slow error the white R cannot
    describe has τ of 10 or more, and its updates then say τ times less than the
    likelihood counts."""
    if not records.fused.any():
        return 1.0
    nu = records.innovation[records.fused]
    s = records.s[records.fused]
    z = nu / np.sqrt(np.einsum("nii->ni", s))
    worst = 1.0
    for component in z.T:
        e = component - component.mean()
        var = float(e @ e)
        lags = min(MAX_LAG, len(e) // 4)
        if len(e) < 10 or var <= 0.0 or lags < 2:
            continue
        # Every lag's Σ e_t e_(t+k) at once, by FFT (zero-padded past 2n: no wrap-around).
        spectrum = np.fft.rfft(e, 2 * len(e))
        rho = np.fft.irfft(spectrum * np.conj(spectrum))[1:lags] / var
        below = np.flatnonzero(rho < AUTOCORRELATION_CUTOFF)
        kept = rho[: below[0]] if len(below) else rho
        worst = max(worst, 1.0 + 2.0 * float(kept.sum()))
    return worst


def _inflated(covariance: F64, sens: Sensitivity) -> F64:
    """The sandwich widened for the innovations' correlation beyond the 5 s blocks: each
    knob's variance times the autocorrelation time of the sensors that inform it, weighted
    by their share of its information (the off-diagonals by the geometric mean)."""
    taus = {name: autocorrelation_time(rec) for name, rec in sens.base.records.items()}
    n = covariance.shape[0]
    total = np.zeros(n)
    weighted = np.zeros(n)
    for name, diag in sens.sensor_information.items():
        total += diag
        weighted += diag * taus.get(name, 1.0)
    factor = np.where(total > 0, weighted / np.where(total > 0, total, 1.0), 1.0)
    root = np.sqrt(np.maximum(factor, 1.0))
    return np.asarray(covariance * np.outer(root, root))


def _posterior(info: F64, meat: F64, prior_sigma: F64, free: Sequence[int]) -> tuple[F64, F64]:
    """The sandwich and the model covariance over the free knobs (:class:`Fit`); a held
    knob keeps its prior variance, uncorrelated."""
    model = np.diag(prior_sigma**2)
    robust = model.copy()
    idx = np.asarray(free, dtype=int)
    if len(idx):
        prior_info = np.diag(1.0 / prior_sigma[idx] ** 2)
        a_inv = np.linalg.inv(info[np.ix_(idx, idx)] + prior_info)
        model[np.ix_(idx, idx)] = a_inv
        robust[np.ix_(idx, idx)] = a_inv @ (meat[np.ix_(idx, idx)] + prior_info) @ a_inv
    return robust, model


def _informed(sens: Sensitivity, candidates: np.ndarray, prior_sigma: F64) -> np.ndarray:
    """The candidates the data inform: posterior 1σ (model) below EXCITED_FRACTION of the
    prior's, in the joint posterior over all candidates (so a pair that only the prior
    separates — a range sensor's offset along its axis and the terrain — counts as one)."""
    a = sens.information[np.ix_(candidates, candidates)] + np.diag(
        1.0 / prior_sigma[candidates] ** 2
    )
    post = np.sqrt(np.diag(np.linalg.inv(a)))
    return np.asarray(candidates[post < EXCITED_FRACTION * prior_sigma[candidates]])


def fisher_scoring(
    problem: LikelihoodProblem,
    u0: F64,
    free: Sequence[int] | None = None,
    *,
    max_iterations: int = 12,
    tolerance: float = 0.05,
) -> Fit:
    """Maximise the posterior from ``u0`` over the ``free`` knobs (default: all).

    Each iteration: the outliers screened at θ, the sensitivities (1 + len(free) replays),
    the knobs the data inform (:func:`_informed`; the others go back to their prior and
    stay out of the step — left in, a knob with no information takes its step from the
    prior alone, hits the trust region first and throttles every other knob's step), the
    scoring step δ = −(I + P⁻¹)⁻¹ ∇(L + prior) over the informed ones, and a backtracking
    line search on the objective. Stops when the step's predicted decrease is below
    ``tolerance`` (log-likelihood units) or after ``max_iterations``; the information at
    the last θ gives the covariance. ``Fit.free`` holds the knobs informed at the end.
    """
    space = problem.space
    candidates = np.asarray(tuple(range(len(space))) if free is None else tuple(free), dtype=int)
    u0p, sig = space.prior_u(), space.prior_sigma()
    u = space.clip(u0)
    history: list[float] = []
    converged = False
    problem.screen(u)
    sens = sensitivity(problem, u, candidates.tolist())
    idx = _informed(sens, candidates, sig)
    iterations = 0
    for iterations in range(1, max_iterations + 1):
        current = problem.objective(sens.base)
        history.append(current)
        start = u.copy()
        held = np.setdiff1d(candidates, idx)
        start[held] = u0p[held]
        if not len(idx):
            converged = True
            break
        grad = sens.gradient[idx] + (u[idx] - u0p[idx]) / sig[idx] ** 2
        a = sens.information[np.ix_(idx, idx)] + np.diag(1.0 / sig[idx] ** 2)
        step = _trusted(-np.linalg.solve(a, grad), sig[idx])
        predicted = -0.5 * float(grad @ step)
        logger.debug(
            "scoring %d: objective %.3f, predicted decrease %.3g, %d knobs informed, "
            "largest step %s",
            iterations, current, predicted, len(idx),
            space.knobs[int(idx[np.argmax(np.abs(step) / sig[idx])])].name,
        )  # fmt: skip
        if predicted < tolerance:
            converged = True
            break
        trial = _line_search(problem, start, idx, step, current)
        for damping in LM_DAMPING if trial is None else ():
            # The expected information can be far from the curvature away from the
            # optimum (a process noise's is positive where L is concave in it): damped
            # steps turn towards the scaled steepest descent, Levenberg–Marquardt's way.
            damped = a + damping * np.diag(np.diag(a))
            trial = _line_search(
                problem, start, idx, _trusted(-np.linalg.solve(damped, grad), sig[idx]), current
            )
            if trial is not None:
                logger.debug("scoring %d: damped step (λ = %g) taken", iterations, damping)
                break
        if trial is None:
            converged = True  # no step along the scoring direction improves: at the optimum
            break
        u = trial.u
        # The outliers are judged again at the new θ: the set is fixed within an
        # iteration (its replays and line search compare like with like).
        problem.screen(u)
        sens = sensitivity(problem, u, candidates.tolist())
        idx = _informed(sens, candidates, sig)
    free_now = tuple(int(i) for i in idx)
    robust, model = _posterior(sens.information, sens.score_outer, sig, free_now)
    robust = _inflated(robust, sens)
    return Fit(
        u=u,
        objective=problem.objective(sens.base),
        nll=sens.base.nll,
        covariance=robust,
        model_covariance=model,
        information=sens.information,
        free=free_now,
        iterations=iterations,
        converged=converged,
        history=history,
        evaluation=sens.base,
    )


# The largest scoring step, in prior σ of any knob: the expected information can
# underestimate the curvature several-fold far from the optimum, and a knob the data
# barely see takes its step from the prior alone.
MAX_STEP_PRIOR_SIGMA: Final = 1.0


LINE_SEARCH_STEPS: Final = (1.0, 0.5, 0.25, 0.125, 0.0625, 0.03125)
# Levenberg–Marquardt damping λ of the fallback steps, (I + P⁻¹)(1 + λ) on the diagonal,
# tried in turn when no step along the scoring direction lowers the objective.
LM_DAMPING: Final = (1.0, 10.0, 100.0)


def _trusted(step: F64, prior_sigma: F64) -> F64:
    """``step`` with each knob's move clipped to MAX_STEP_PRIOR_SIGMA of its prior σ (per
    knob, not by scaling the whole step: one knob the model pulls far must not stall
    the others; the line search keeps the clipped step honest)."""
    bound = MAX_STEP_PRIOR_SIGMA * prior_sigma
    return np.asarray(np.clip(step, -bound, bound))


def _line_search(
    problem: LikelihoodProblem, u: F64, idx: np.ndarray, step: F64, current: float
) -> Evaluation | None:
    """The first of the steps 1, ½, ¼, ⅛ of ``step`` that lowers the objective (None: none).
    The trial points are replayed together on the pool."""
    trials = []
    for alpha in LINE_SEARCH_STEPS:
        v = u.copy()
        v[idx] = u[idx] + alpha * step
        trials.append(problem.space.clip(v))
    for alpha, ev in zip(LINE_SEARCH_STEPS, problem.evaluate_many(trials), strict=True):
        if problem.objective(ev) < current:
            logger.debug("line search: step %g, objective %.3f", alpha, problem.objective(ev))
            return ev
    return None


def excited(fit: Fit, prior_sigma: F64) -> np.ndarray:
    """Per knob: fitted, and its posterior 1σ (the model's: what the flight's information
    says, not how well the model fits) below :data:`EXCITED_FRACTION` of the prior's."""
    mask = np.zeros(len(prior_sigma), dtype=bool)
    free = np.asarray(fit.free, dtype=int)
    model_sigma = np.sqrt(np.diag(fit.model_covariance))
    mask[free] = model_sigma[free] < EXCITED_FRACTION * prior_sigma[free]
    return mask


def grid_search(
    problem: LikelihoodProblem, u: F64, i: int, grid: Sequence[float]
) -> tuple[F64, list[float]]:
    """Knob ``i`` over ``grid`` (internal coordinates) with the others at ``u``: the objective
    at each point, and ``u`` with knob ``i`` at the best one (a global search: the scoring
    that follows only refines locally)."""
    us = []
    for g in grid:
        v = u.copy()
        v[i] = g
        us.append(v)
    values = [problem.objective(ev) for ev in problem.evaluate_many(us)]
    best = u.copy()
    best[i] = grid[int(np.argmin(values))]
    return best, values


# The global latency search: every latency knob over this grid, s (coordinate-wise, twice,
# the other knobs at their current values), before the scoring refines locally. It covers
# what EKF2_GPS_DELAY allows (0–300 ms); the scoring's local refinement is what gives
# sub-step resolution.
LATENCY_GRID_S: Final = tuple(round(0.01 * i, 2) for i in range(31))
LATENCY_GRID_PASSES: Final = 2
PRE_FIT_ITERATIONS: Final = 4  # scoring steps of the other knobs between the grid passes


@dataclass
class LikelihoodFit:
    """The whole prediction-error fit: the final :class:`Fit` and how it was reached.

    ``excited`` per knob; ``grids`` the global latency search's objective per latency knob
    (grid, values of its last pass); ``first`` the scoring over every knob, before the
    unexcited ones were put back at their prior and the rest refitted."""

    fit: Fit
    excited: np.ndarray
    grids: dict[str, tuple[tuple[float, ...], list[float]]]
    first: Fit
    replays: int
    screened: dict[str, int]  # measurements left out as outliers at the optimum, by sensor
    held: dict[int, str]  # knobs the flight did not excite: the manoeuvre that would


def fit_likelihood(
    problem: LikelihoodProblem,
    u0: F64 | None = None,
    *,
    max_iterations: int = 12,
    searched: Sequence[int] = (),
    held: Mapping[int, str] | None = None,
) -> LikelihoodFit:
    """The prediction-error fit of every knob of ``problem.space`` from ``u0`` (default: the
    prior): the global latency search, the scoring over all knobs, then — the knobs found
    unexcited back at their prior, where the flight cannot move them honestly — the scoring
    again over the excited ones, whose information gives the intervals. ``searched``: latency
    knobs another global method already placed in ``u0`` (the cross-correlation), left out
    of the grid. ``held``: knobs the flight did not excite (:mod:`nav_tune.tuning.excitation`,
    with the manoeuvre that would), kept at their prior throughout."""
    space = problem.space
    held = dict(held or {})
    u = space.prior_u() if u0 is None else np.asarray(u0, dtype=np.float64)
    u[list(held)] = space.prior_u()[list(held)]
    grids: dict[str, tuple[tuple[float, ...], list[float]]] = {}
    fitted = [i for i in range(len(space)) if i not in held]
    latency = [i for i in fitted if space.knobs[i].kind == "latency" and i not in searched]
    others = [i for i in fitted if space.knobs[i].kind != "latency"]
    for _ in range(LATENCY_GRID_PASSES):
        if others:
            # A latency and a lever arm both explain a moving antenna, and a lever-arm
            # error (ω × r: 2 m/s in a 90 °/s pirouette with the antenna 1.2 m off) swamps
            # a latency's (a·τ: 0.5 m/s for 0.1 s at 5 m/s²). So a few scoring steps of
            # everything but the latencies come first, at the latencies as they are,
            # then the global grid of each latency; twice.
            u = fisher_scoring(problem, u, others, max_iterations=PRE_FIT_ITERATIONS).u
        for i in latency:
            u, values = grid_search(problem, u, i, LATENCY_GRID_S)
            grids[space.knobs[i].name] = (LATENCY_GRID_S, values)
    first = fisher_scoring(problem, u, fitted, max_iterations=max_iterations)
    mask = excited(first, space.prior_sigma())
    restart = first.u.copy()
    restart[~mask] = space.prior_u()[~mask]
    free = tuple(int(i) for i in np.flatnonzero(mask))
    fit = fisher_scoring(problem, restart, free, max_iterations=max_iterations)
    return LikelihoodFit(
        fit, excited(fit, space.prior_sigma()), grids, first, problem.replays,
        problem.screened, held,
    )  # fmt: skip
