"""Which predictor the prediction-error method scores: the flight filter's magnetometer gain
restricted to heading, or the optimal gain.

The innovation likelihood of :mod:`nav_tune.tuning.likelihood` is the flight's likelihood
only for the optimal predictor. A filter whose gain is not the Kalman gain has innovations
correlated with its own past: its score at the true θ is not zero on average, and the fit
is biased. The flight filter's magnetometer update turns the attitude about Down only
(``mag.heading_only``, thesis §3.2.2: a disturbed field must not tilt the attitude), so it
is not optimal. At the true configuration of an agile simulated flight (aggressive, 120 s,
seed 100), the heading-only predictor's likelihood was lowest with the east process noise
17.9× its true variance (the magnetometer's own term pulled the most) and a GPS position
latency 0.7 ms short. The optimal predictor's was lowest at 1.8× and +0.15 ms.

Where the model holds, the optimal predictor gives the unbiased θ. Where the magnetometer
is disturbed beyond its white-noise model, the heading-only filter can predict the flight
better. Which predicts this flight better is what the prediction-error criterion itself
measures:
* the optimal predictor is fitted from the heading-only optimum (a few scoring iterations
  over the same knobs);
* both are scored on the same measurements, those neither one's screen rejects;
* the lower −log L wins (both have the same θ, so no penalty term is needed), unless the
  flight filter, run at the optimal predictor's θ, rejects more than
  :data:`MAX_EXTRA_REJECTED` more of any sensor's measurements than at its own optimum.
  That guard is for a magnetometer the model does not describe. With a compass whose
  hard iron (9 µT) the configuration does not know, on a 60 s agile simulated flight, the
  optimal predictor's −log L was lower by 2,700. At its θ, the flight filter's gate then
  rejected 76 % of the GPS positions; at the heading-only θ it rejected 2 %.

The tuned configuration keeps the flight filter's ``mag.heading_only``. θ holds the sensors'
noise, latencies and mounts, which do not depend on the filter that estimates them.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from nav_tune.tuning import likelihood as lk
from nav_tune.tuning.floor import rejected_shares

HEADING_ONLY: Final = "heading_only"
OPTIMAL: Final = "optimal"
# The scoring configuration's change that makes the predictor optimal.
OPTIMAL_VALUES: Final[dict[str, Any]] = {"mag.heading_only": False}
# Scoring iterations of the optimal predictor from the heading-only optimum (it moves the
# process noise by a factor of a few: three or four iterations on the simulated flights).
REFIT_ITERATIONS: Final = 6
# The most the flight filter's gate may reject of a sensor's measurements at the optimal
# predictor's θ beyond what it rejects at the heading-only θ (a fraction of them).
MAX_EXTRA_REJECTED: Final = 0.05


@dataclass
class PredictorChoice:
    """The comparison: −log L of each predictor on the same measurements, which won, and the
    winner's problem and fit (what the intervals and profiles come from)."""

    chosen: str  # HEADING_ONLY or OPTIMAL
    nll: dict[str, float]
    problem: lk.LikelihoodProblem
    fit: lk.LikelihoodFit
    # The fraction of each sensor's measurements the flight filter's gate rejects at each
    # predictor's θ, and why the likelier one was not chosen ("" when it was).
    rejected: dict[str, dict[str, float]] = dataclasses.field(default_factory=dict)
    reason: str = ""

    @property
    def scoring_values(self) -> dict[str, Any]:
        """The configuration changes the chosen predictor's scoring replays make."""
        return dict(OPTIMAL_VALUES) if self.chosen == OPTIMAL else {}

    def to_json(self) -> dict[str, Any]:
        return {
            "chosen": self.chosen,
            "nll": self.nll,
            "flight_filter_rejected": self.rejected,
            "reason": self.reason,
        }


def has_heading_only_magnetometer(problem: lk.LikelihoodProblem, fit: lk.Fit) -> bool:
    """Whether the flight filter restricts the magnetometer's gain and fused any of it."""
    mag = problem.base_config.mag
    records = fit.evaluation.records.get("mag")
    return bool(mag.enabled and mag.heading_only and records is not None and records.fused.any())


def choose_predictor(
    problem: lk.LikelihoodProblem,
    fitted: lk.LikelihoodFit,
    *,
    max_iterations: int = REFIT_ITERATIONS,
) -> PredictorChoice:
    """Fit the optimal predictor from ``fitted`` (the heading-only fit of ``problem``), score
    both on the measurements neither rejects, and keep the likelier (module doc). Without a
    heading-only magnetometer the flight filter is the optimal predictor: ``fitted`` as is."""
    if not has_heading_only_magnetometer(problem, fitted.fit):
        return PredictorChoice(HEADING_ONLY, {}, problem, fitted)
    space = problem.space
    optimal = lk.LikelihoodProblem(
        problem.all_inputs,
        problem.init,
        problem.base_config.with_values(OPTIMAL_VALUES),
        space,
        workers=problem.workers,
        progress=problem.progress,
    )
    # The knobs the heading-only fit's final scoring was over (its first pass's excited).
    free = tuple(int(i) for i in np.flatnonzero(lk.excited(fitted.first, space.prior_sigma())))
    refit = lk.fisher_scoring(optimal, fitted.fit.u, free, max_iterations=max_iterations)
    own = problem.outliers(fitted.fit.u)
    drop = {name: mask | own[name] for name, mask in optimal.outliers(refit.u).items()}
    common = lk.without(problem.all_inputs, drop)
    problem.inputs = optimal.inputs = common
    nll = {
        HEADING_ONLY: problem.evaluate(fitted.fit.u).nll,
        OPTIMAL: optimal.evaluate(refit.u).nll,
    }
    rejected = {
        HEADING_ONLY: flight_rejected(problem, fitted.fit.u),
        OPTIMAL: flight_rejected(problem, refit.u),
    }
    chosen = min(nll, key=lambda k: nll[k])
    reason = _guard(rejected) if chosen == OPTIMAL else ""
    if reason:
        chosen = HEADING_ONLY
    winner = optimal if chosen == OPTIMAL else problem
    fit = refit if chosen == OPTIMAL else fitted.fit
    # The winner's own screening at its optimum again: the profiles that follow score from it.
    screened = winner.screen(fit.u)
    replays = problem.replays + optimal.replays
    if chosen == OPTIMAL:
        fitted = dataclasses.replace(
            fitted, fit=refit, excited=lk.excited(refit, space.prior_sigma()), screened=screened
        )
    fitted = dataclasses.replace(fitted, replays=replays)
    return PredictorChoice(chosen, nll, winner, fitted, rejected, reason)


def flight_rejected(problem: lk.LikelihoodProblem, u: np.ndarray) -> dict[str, float]:
    """The fraction of each sensor's measurements the flight filter — ``problem``'s input
    configuration with its own gates, at θ = ``u`` — rejects by its gate, of those it
    gated (one replay of every measurement). The GPS reset after persistent rejection is
    off here: it would accept the fixes after each reset and hide the disagreement between
    the gate and the predictor this measures."""
    config = problem.space.config(problem.base_config, u).with_values({"gps.reset_timeout_s": 0.0})
    problem.replays += 1
    return rejected_shares(problem.all_inputs, problem.init, config)


def _guard(rejected: dict[str, dict[str, float]]) -> str:
    """Why the optimal predictor's θ must not be taken ("" when it may)."""
    for name, share in rejected[OPTIMAL].items():
        extra = share - rejected[HEADING_ONLY].get(name, 0.0)
        if extra > MAX_EXTRA_REJECTED:
            return (
                f"at the optimal predictor's θ the flight filter's gate rejects {share:.0%} of "
                f"{name} ({rejected[HEADING_ONLY].get(name, 0.0):.0%} at the heading-only θ): "
                "the magnetometer is not what the model says (a calibration or a disturbance "
                "the configuration does not know)"
            )
    return ""
