"""A floor on the magnetometer's heading noise for the part of its error that is slow.

The likelihood fits a white heading noise. A real compass's heading error is mostly not
white: on top of a jitter of about a degree it wanders by degrees over seconds to minutes
(motor and wiring interference as the throttle changes, an iron calibration that is right
at one heading and not at another — what ArduPilot's EKF3 learns magnetometer biases in
flight for). The filter that best predicts the next reading follows the compass closely,
and the white-noise fit is the jitter's σ (:mod:`nav_tune.tuning.floor` says the same of
the GPS). A filter that believes it then takes ten readings a second as ten independent
headings, follows the compass's slow error, and — through the heading update's tilt
columns and the velocity and bias rows they correlate with — tilts too. On the ArduPilot
logs of ../shared/data the likelihood's heading σ came out at 3.4° (copter43, 10 Hz) and
0.65° (forum log 0036), and the tuned replay was 2.27° → 2.56° and 1.51° → 12.3° RMS from
the onboard EKF3's attitude: the fit had also raised the accelerometer-bias random walk 80×
to absorb the tilt the compass put in. The mag innovations at that optimum were strongly
correlated from one reading to the next.

So after the fit (and the gate floor: at the likelihood's own σ the filter follows the
compass so closely that its innovations look whiter than the error is), the tuned
configuration is replayed with the optimal magnetometer gain; when its standardised heading
innovations have a lag-1 autocorrelation ρ of :data:`MIN_RHO` or more, the heading variance
is multiplied by (1 + ρ)/(1 − ρ) — what n readings of an AR(1) error with that ρ
are worth against n independent ones, for their mean — and θ's other knobs are fitted
again with it held (:func:`nav_tune.tuning.run.run_tune`). ρ is taken about zero, not
about the mean: a constant heading offset is the slowest error of all and averages out as
little. Why the optimal gain: only a Kalman gain's innovations are white when the model
is right (:mod:`nav_tune.tuning.predictor`); the flight filter's heading-only gain leaves
its own past in them. On the simulated aggressive flight (120 s, seed 1, white compass
noise) ρ was 0.81 with the heading-only gain and 0.006 with the optimal one; on copter43
and log 0036, 0.92 and 0.68 with the heading-only gain, 0.65 and 0.48 with the optimal.
A flight whose compass error is white is left alone.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Final

import numpy as np

from nav_tune.estimation import ACCEPTED, InitialState, InnovationColumns, ReplayInputs
from nav_tune.replay import driver
from nav_tune.replay.config import FilterConfig
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.predictor import OPTIMAL_VALUES

KEY: Final = "mag.heading_var_rad2"
SENSOR: Final = "mag"
# ρ from which the error is called correlated: a variance factor of 2 (white innovations
# of a 1,000-reading flight give |ρ| < 0.07 at 95 %).
MIN_RHO: Final = 1.0 / 3.0
# The largest factor (σ × 10): ρ → 1 would switch the compass off.
MAX_FACTOR: Final = 100.0
# Readings further apart than this many median intervals are not a pair (a gap, a stretch
# the gate or the horizontal-field check left out).
MAX_GAP_INTERVALS: Final = 3.0
MIN_PAIRS: Final = 50


@dataclass(frozen=True)
class HeadingFloor:
    """The lag-1 autocorrelation ``rho`` of the standardised heading innovations at the
    likelihood's optimum over ``pairs`` consecutive fused readings, and the variance
    ``factor`` applied (1: none)."""

    rho: float
    pairs: int
    factor: float

    def to_json(self) -> dict[str, float]:
        return {
            "lag1_autocorrelation": self.rho,
            "pairs": self.pairs,
            "variance_factor": self.factor,
        }


def lag1_autocorrelation(innov: InnovationColumns) -> tuple[float, int]:
    """ρ₁ = Σ z_k z_{k+1} / Σ z_k² of the fused 1-D innovations standardised by their own
    S (z = ν/√S, about zero), over consecutive fused readings at most
    :data:`MAX_GAP_INTERVALS` median intervals apart; and the number of pairs (ρ NaN
    below :data:`MIN_PAIRS`)."""
    fused = innov.status == ACCEPTED
    t = np.asarray(innov.t_s, dtype=np.float64)[fused]
    nu = np.asarray(innov.innovation, dtype=np.float64).reshape(len(innov), -1)[fused, 0]
    s = np.asarray(innov.s, dtype=np.float64).reshape(len(innov), -1)[fused, 0]
    if len(t) < 2:
        return math.nan, 0
    z = nu / np.sqrt(s)
    dt = np.diff(t)
    pair = dt <= MAX_GAP_INTERVALS * float(np.median(dt))
    n = int(pair.sum())
    if n < MIN_PAIRS:
        return math.nan, n
    a, b = z[:-1][pair], z[1:][pair]
    return float(a @ b) / float(0.5 * (a @ a + b @ b)), n


def heading_floor(
    inputs: ReplayInputs, init: InitialState, config: FilterConfig
) -> HeadingFloor | None:
    """The floor of the heading variance of ``config`` (module doc), from one replay of
    ``inputs`` with its gates and the optimal magnetometer gain; None when the filter fused
    too few headings to say."""
    if not config.mag.enabled:
        return None
    optimal = config.with_values({**OPTIMAL_VALUES, "replay.output_interval_s": 1e9})
    result = driver.replay(inputs, optimal, init)
    rho, pairs = lag1_autocorrelation(result.innovations[SENSOR])
    if not math.isfinite(rho):
        return None
    factor = min((1.0 + rho) / (1.0 - rho), MAX_FACTOR) if rho >= MIN_RHO else 1.0
    return HeadingFloor(rho, pairs, factor)


def floored_heading(p: Parameter, floor: HeadingFloor) -> Parameter:
    """The likelihood's heading variance ``p`` raised by ``floor.factor``, its interval with
    it, the likelihood's value kept in ``extra`` and the reason in the note."""
    k = floor.factor
    before = p.extra.get("floor_factor", 1.0)  # the gate floor's, when it raised it first
    note = (
        f"floored ×{k:.3g}: the heading innovations (optimal gain) at the value the gates pass were correlated "
        f"from one reading to the next (lag-1 ρ = {floor.rho:.2f} over {floor.pairs} pairs), "
        "so the compass's error is mostly slow and its readings are worth fewer independent "
        "headings than the white-noise fit counts; the other knobs were fitted again with it held"
    )
    return replace(
        p,
        value=tuple(v * k for v in p.value),
        ci95=tuple((lo * k, hi * k) for lo, hi in p.ci95),
        note="; ".join(n for n in (p.note, note) if n),
        extra={
            **p.extra,
            "likelihood_value": p.extra.get("likelihood_value", list(p.value)),
            "floor_factor": before * k,
        },
    )
