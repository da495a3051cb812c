"""Solving the smoother's graph: batch Levenberg–Marquardt, or iSAM2 for long logs.

Batch: Levenberg–Marquardt one iteration at a time (so the progress can show the iteration
and the error), written out over GTSAM's linearisation and sparse solver (:func:`solve_batch`
says why not ``gtsam.LevenbergMarquardtOptimizer``); it stops after ``max_iterations``, when
the relative decrease of the error falls below ``relative_error_tol`` (GTSAM's
``checkConvergence``), or when no damping lowers the error any more. iSAM2: the factors enter in keyframe order,
``isam2_chunk_keyframes`` keyframes per update (each factor with the chunk of the last
keyframe it involves), then extra updates relinearise until the same stopping rule holds
(at most :data:`ISAM2_FINAL_PASSES`; iSAM2 relinearises only variables that moved more than
:data:`ISAM2_RELINEARIZE_THRESHOLD`, so its final error stays a little above the batch one:
11 % on a 10-minute mission). Its ``iterations`` are chunks + passes.

``progress(description, done, total)`` is told of each step (an iteration, a chunk).
Marginal covariances come from :class:`Marginals`, which wraps either solver's.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final

import gtsam
import numpy as np

from nav_tune.smoother.config import SmootherConfig
from nav_tune.smoother.graph import SmootherGraph

logger = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]
ISAM2_RELINEARIZE_THRESHOLD: Final = 0.01  # tangent-space step that triggers relinearisation
ISAM2_FINAL_PASSES: Final = 10  # at most this many relinearisation updates after the last chunk
# Levenberg–Marquardt λ (damping λ·I): GTSAM's initial value and factor (1e-5, ×10 / ÷10)
# and upper bound (1e5); the lower bound is the initial value — against information of 1 to
# 1e8 per variable 1e-5 is already a Gauss–Newton step, and a λ that keeps its value keeps
# its cached damping factors.
LAMBDA_INITIAL: Final = 1e-5
LAMBDA_FACTOR: Final = 10.0
LAMBDA_MIN: Final = LAMBDA_INITIAL
LAMBDA_MAX: Final = 1e5
# Damping of an ill-conditioned system's marginals: information λ = 1e-2 on every tangent
# coordinate, i.e. a 10 m / 10 rad / 10 m/s prior, negligible beside what the GPS and IMU
# give (σ of centimetres and tenths of a degree).
MARGINAL_DAMPING: Final = 1e-2


@dataclass
class Solution:
    """The solved values and how the solver got there (errors are GTSAM's ½Σ‖whitened‖²,
    with the robust kernels applied)."""

    values: Any  # gtsam.Values
    solver: str
    iterations: int
    initial_error: float
    final_error: float
    marginals: Any  # gtsam.Marginals, gtsam.ISAM2 or None: what gives marginal covariances

    def covariance(self, key: int) -> Any:
        """The marginal covariance of one variable (in its tangent space)."""
        return self.marginals.marginalCovariance(key)


def _converged(smoother: SmootherConfig, before: float, after: float) -> bool:
    return bool(gtsam.checkConvergence(smoother.relative_error_tol, 0.0, 0.0, before, after))


# Every variable kind, by symbol (X pose, V velocity, B bias, T terrain, L GPS lever arm, I IMU
# lever arm, O / W time offsets): its tangent dimension and the gtsam.Values accessor of its type
# (Values has no untyped accessor in Python).
_KINDS: Final = {
    "X": (6, "atPose3"),
    "V": (3, "atVector"),
    "B": (6, "atConstantBias"),
    "T": (1, "atDouble"),
    "L": (3, "atVector"),
    "I": (3, "atVector"),
    "O": (1, "atDouble"),
    "W": (1, "atDouble"),
    "Z": (1, "atDouble"),
}


def _kind(key: int) -> tuple[int, str]:
    return _KINDS[chr(gtsam.Symbol(key).chr()).upper()]


class _Damping:
    """λ·I damping factors of Levenberg–Marquardt for every variable, built once per λ (λ
    moves by factors of 10 within [LAMBDA_MIN, LAMBDA_MAX]: a few dozen values at most)."""

    def __init__(self, values: Any) -> None:
        keys = values.keys()  # a gtsam.KeyVector
        self.keys = [(key, _kind(key)[0]) for key in keys]
        self._cache: dict[float, Any] = {}

    def damped(self, linear: Any, lam: float) -> Any:
        if lam not in self._cache:
            g = gtsam.GaussianFactorGraph()
            root = math.sqrt(lam)
            for key, dim in self.keys:
                g.add(key, root * np.eye(dim), np.zeros(dim), gtsam.noiseModel.Unit.Create(dim))
            self._cache[lam] = g
        out = gtsam.GaussianFactorGraph()
        out.push_back(linear)
        out.push_back(self._cache[lam])
        return out


def solve_batch(
    sg: SmootherGraph, smoother: SmootherConfig, progress: Progress | None = None
) -> Solution:
    """Batch Levenberg–Marquardt over the whole graph (see the module doc).

    The loop is GTSAM's LM written out (linearise, solve the λ-damped system, accept the step
    if the error falls, else raise λ tenfold), not ``gtsam.LevenbergMarquardtOptimizer``:
    a Python ``CustomFactor`` callback handed a ``gtsam.Values`` that C++ owns (the optimizer's
    internal state) gets a *copy* of it (pybind's policy for a const reference), so every
    callback costs O(variables) and an iteration O(factors × variables) — 4.5 s for 4000
    one-variable factors against 0.02 s here, where every Values the callbacks see is a Python
    object already.
    """
    graph = sg.graph()
    values = sg.initial
    initial_error = error = float(graph.error(values))
    damping = _Damping(values)
    lam = LAMBDA_INITIAL
    iterations = trials = 0
    while iterations < smoother.max_iterations:
        linear = graph.linearize(values)
        iterations += 1
        accepted = False
        while lam <= LAMBDA_MAX:
            trials += 1
            try:
                delta = damping.damped(linear, lam).optimize()
            except RuntimeError as exc:
                # As GTSAM's own LM: an indeterminate (too poorly conditioned) damped
                # system is a failed trial; more damping makes it definite.
                if "Indeterminate" not in str(exc):
                    raise
                lam *= LAMBDA_FACTOR
                continue
            trial = values.retract(delta)
            trial_error = float(graph.error(trial))
            if trial_error <= error:
                accepted = True
                break
            lam *= LAMBDA_FACTOR
        if progress is not None:
            shown = trial_error if accepted else error
            progress(f"LM iteration {iterations}, error {shown:.6g}", iterations,
                     smoother.max_iterations)  # fmt: skip
        if not accepted:
            break
        done = _converged(smoother, error, trial_error)
        values, error = trial, trial_error
        lam = max(lam / LAMBDA_FACTOR, LAMBDA_MIN)
        if done:
            break
    logger.info(
        "LM: %d iterations (%d linear solves), error %.6g → %.6g",
        iterations, trials, initial_error, error,
    )  # fmt: skip
    marginals = _marginals(graph, values, damping) if smoother.marginals else None
    return Solution(values, "batch", iterations, initial_error, error, marginals)


class _ExactOrDamped:
    """Marginal covariances from ``exact`` (gtsam.Marginals), switching once to the damped
    system's (:func:`_damped_marginals`) when a query finds it indeterminate, and NaN for a
    variable even that cannot give (a warning names it): GTSAM can factorise the whole
    system and still fail on one variable's marginal (a 6 s PX4 log's first bias, which
    only its prior and a few IMU factors constrain) — its trajectory stands without it."""

    def __init__(self, exact: Any, graph: Any, values: Any, damping: _Damping) -> None:
        self._current: Any = exact
        self._fallback: tuple[Any, Any, _Damping] | None = (graph, values, damping)

    def marginalCovariance(self, key: int) -> Any:  # noqa: N802 - gtsam.Marginals' name
        try:
            return self._current.marginalCovariance(key)
        except RuntimeError as exc:
            if "Indeterminate" not in str(exc):
                raise
        if self._fallback is not None:
            damped, self._fallback = _damped_marginals(*self._fallback), None
            if damped is not None:
                self._current = damped
                return self.marginalCovariance(key)
        logger.warning("marginals: %s is indeterminate; no σ for it", gtsam.Symbol(key).string())
        dim = _kind(key)[0]
        return np.full((dim, dim), math.nan)


def _marginals(graph: Any, values: Any, damping: _Damping) -> Any:
    """gtsam.Marginals at the solution; when the system is too poorly conditioned for an
    exact factorisation (GTSAM's IndeterminateLinearSystem, e.g. a variable that only a
    25 Hz aliased IMU constrains), the marginals of the system with MARGINAL_DAMPING added,
    which changes well-determined σ negligibly; None, with a warning, when even that fails."""
    try:
        return _ExactOrDamped(gtsam.Marginals(graph, values), graph, values, damping)
    except RuntimeError as exc:
        if "Indeterminate" not in str(exc):
            raise
    return _damped_marginals(graph, values, damping)


def _damped_marginals(graph: Any, values: Any, damping: _Damping) -> Any:
    """The marginals of the system with MARGINAL_DAMPING added (a warning says so); None,
    with a warning, when even that is indeterminate."""
    try:
        damped = damping.damped(graph.linearize(values), MARGINAL_DAMPING)
        logger.warning(
            "marginals: ill-conditioned system, computed with λ = %g damping", MARGINAL_DAMPING
        )
        return gtsam.Marginals(damped, values)
    except RuntimeError as exc:
        if "Indeterminate" not in str(exc):
            raise
    logger.warning("marginals: the system is indeterminate; no σ in the output")
    return None


def _chunks(sg: SmootherGraph, size: int) -> list[tuple[list[int], range]]:
    """(factor indices, keyframes) of each iSAM2 update, in keyframe order."""
    n_kf = len(sg.keyframe_t_s)
    tags = np.asarray(sg.factor_keyframe, dtype=np.int64)
    order = np.argsort(tags, kind="stable")
    chunk_of = tags[order] // size
    bounds = np.searchsorted(chunk_of, np.arange((n_kf + size - 1) // size + 1))
    out = []
    for c in range(len(bounds) - 1):
        idx = order[bounds[c] : bounds[c + 1]].tolist()
        out.append((idx, range(c * size, min((c + 1) * size, n_kf))))
    return out


def solve_isam2(
    sg: SmootherGraph, smoother: SmootherConfig, progress: Progress | None = None
) -> Solution:
    """iSAM2 over the graph in keyframe chunks, then relinearisation passes (module doc)."""
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(ISAM2_RELINEARIZE_THRESHOLD)
    params.relinearizeSkip = 1
    isam = gtsam.ISAM2(params)
    # Held for the whole update loop: the callbacks then see the Python object of iSAM2's own
    # linearisation point instead of a copy of it (see solve_batch's doc) — 0.56 s → 0.02 s
    # for 2000 one-variable factors.
    theta = isam.getLinearizationPoint()
    chunks = _chunks(sg, smoother.isam2_chunk_keyframes)
    calib = list(sg.calibration_keys.values())
    for c, (factor_idx, keyframes) in enumerate(chunks):
        graph = gtsam.NonlinearFactorGraph()
        for i in factor_idx:
            graph.add(sg.factors[i])
        values = gtsam.Values()
        keys = [key for k in keyframes for key in sg.keys_of(k)]
        if c == 0:
            keys += calib
        for key in keys:
            _copy(values, sg.initial, key)
        isam.update(graph, values)
        if progress is not None:
            progress(f"iSAM2 keyframes {keyframes.stop}/{len(sg.keyframe_t_s)}", c + 1, len(chunks))
    full = sg.graph()
    initial_error = float(full.error(sg.initial))
    error = float(full.error(isam.calculateEstimate()))
    passes = 0
    for passes in range(1, ISAM2_FINAL_PASSES + 1):  # noqa: B007 - the count is reported
        isam.update()
        new_error = float(full.error(isam.calculateEstimate()))
        done = new_error >= error or _converged(smoother, error, new_error)
        error = min(error, new_error)
        if done:
            break
    del theta
    logger.info("iSAM2: %d chunks + %d passes, error %.6g → %.6g", len(chunks), passes,
                initial_error, error)  # fmt: skip
    values = isam.calculateEstimate()
    return Solution(values, "isam2", len(chunks) + passes, initial_error, error,
                    isam if smoother.marginals else None)  # fmt: skip


def _copy(target: Any, source: Any, key: int) -> None:
    """Insert ``source``'s value of ``key`` into ``target`` (the accessor from its symbol)."""
    target.insert(key, getattr(source, _kind(key)[1])(key))


def solve(
    sg: SmootherGraph, smoother: SmootherConfig, duration_s: float, progress: Progress | None = None
) -> Solution:
    """The solver the configuration chooses for a flight of ``duration_s`` (see config)."""
    if smoother.solver_for(duration_s) == "isam2":
        return solve_isam2(sg, smoother, progress)
    return solve_batch(sg, smoother, progress)
