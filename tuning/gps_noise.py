"""Which GPS noise model fits the log: fixed variances per axis, or the receiver's own σ scaled.

A receiver reports a σ with each fix (NovAtel BESTPOS, UBX hAcc/vAcc, NMEA GST); it may
track the real error (more satellites, better σ) or just over-report it. The filter can use
either: ``gps.position_var_m2``/``gps.velocity_var_m2ps2`` per axis (what the likelihood fit
tunes first), or R = (σ_receiver · ``gps.receiver_sigma_scale``)² (``gps.use_receiver_sigma``).
After the fit, the scale is fitted with everything else held at the tuned values, both
models are scored on the same measurements, and the one with the lower Akaike criterion
(2k + 2·(−log L): six variances against one scale) is chosen — and said.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from nav_tune.estimation import InitialState, ReplayInputs
from nav_tune.replay.config import FilterConfig
from nav_tune.tuning import likelihood as lk
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.space import Knob, ParameterSpace

SCALE_KEY: Final = "gps.receiver_sigma_scale"
PER_AXIS_KEYS: Final = ("gps.position_var_m2", "gps.velocity_var_m2ps2")
PER_AXIS_PARAMETERS: Final = 6
SCALE_ITERATIONS: Final = 8


@dataclass(frozen=True)
class NoiseModelChoice:
    """The comparison: −log L and AIC of each model, the fitted scale, the choice."""

    chosen: str  # "per_axis" or "receiver_sigma"
    nll: dict[str, float]
    aic: dict[str, float]
    scale: Parameter

    def to_json(self) -> dict[str, Any]:
        return {
            "chosen": self.chosen,
            "nll": self.nll,
            "aic": self.aic,
            "scale": self.scale.to_json(),
        }


def has_receiver_sigma(inputs: ReplayInputs) -> bool:
    """Whether the GPS gave a usable σ with (most of) its fixes."""
    for columns in (inputs.gps_position, inputs.gps_velocity):
        sigma = columns.sigma[0]
        if len(sigma) == len(columns.t_s) and len(sigma) and np.isfinite(sigma).mean() > 0.5:
            return True
    return False


def compare_gps_noise_models(
    inputs: ReplayInputs,
    init: InitialState,
    tuned: FilterConfig,
    *,
    workers: int | None = None,
    scoring: Mapping[str, Any] | None = None,
) -> NoiseModelChoice | None:
    """Fit the receiver-σ scale at ``tuned`` (every other value held) and score both models
    on the same measurements (None: the receiver reports no σ). ``scoring``: configuration
    changes of the predictor the likelihood scored with (:mod:`nav_tune.tuning.predictor`)."""
    if not has_receiver_sigma(inputs) or not tuned.gps.enabled:
        return None
    tuned = tuned.with_values(dict(scoring or {}))
    prior = float(tuned.gps.receiver_sigma_scale)
    space = ParameterSpace((Knob(SCALE_KEY, None, "gps_position", "noise", "log", prior),))
    scaled = lk.LikelihoodProblem(
        inputs, init, tuned.with_values({"gps.use_receiver_sigma": True}), space, workers=workers
    )
    fit = lk.fisher_scoring(scaled, space.prior_u(), max_iterations=SCALE_ITERATIONS)
    fixed = lk.LikelihoodProblem(inputs, init, tuned, ParameterSpace(()), workers=workers)
    fixed.inputs = scaled.inputs  # the same measurements (scaled's last screening)
    nll = {
        "per_axis": fixed.evaluate(np.zeros(0)).nll,
        "receiver_sigma": scaled.evaluate(fit.u).nll,
    }
    aic = {
        "per_axis": 2 * PER_AXIS_PARAMETERS + 2 * nll["per_axis"],
        "receiver_sigma": 2 + 2 * nll["receiver_sigma"],
    }
    s = math.sqrt(fit.covariance[0, 0])
    value = math.exp(float(fit.u[0]))
    scale = Parameter.scalar(
        "receiver_sigma_scale", SCALE_KEY, "1", value,
        (math.exp(float(fit.u[0]) - lk.Z95 * s), math.exp(float(fit.u[0]) + lk.Z95 * s)),
        excited=bool(lk.excited(fit, space.prior_sigma())[0]), method="likelihood", prior=prior,
    )  # fmt: skip
    chosen = min(aic, key=lambda k: aic[k])
    return NoiseModelChoice(chosen, nll, aic, scale)


def apply_choice(config: FilterConfig, choice: NoiseModelChoice | None) -> FilterConfig:
    """``config`` with the chosen model: the receiver's σ scaled when that won."""
    if choice is None or choice.chosen != "receiver_sigma":
        return config
    return config.with_values({"gps.use_receiver_sigma": True, SCALE_KEY: choice.scale.value[0]})
