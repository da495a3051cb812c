"""One tuning of a log, end to end: what ``nav-tune tune`` and ``nav-tune latency`` run.

:func:`run_tune` resolves the configuration as a replay does (file > vehicle facts > Table
2), derives θ from the aid-source table (:mod:`nav_tune.tuning.space`), fits it by the
innovation likelihood (:mod:`nav_tune.tuning.likelihood`), validates the input and the
tuned configuration side by side on the log (and on ``validate`` logs), and writes the
tuned configuration as TOML in the configuration schema, each fitted key commented with its
method, interval and excitation. :func:`run_latency` gives the GPS latencies three ways —
the likelihood's, the smoother's time-offset variables started from it, and the
cross-correlation of GPS velocity changes with the IMU's acceleration — and says whether
they agree.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nav_tune.estimation import InitialState, ReplayInputs
from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.config import ResolvedConfig, config_to_toml
from nav_tune.replay.run import resolve_for_log
from nav_tune.smoother.config import resolve_smoother_config, smoother_toml_lines
from nav_tune.tuning import likelihood as lk
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.parameters import correlations, fitted_parameters, tune_json
from nav_tune.tuning.space import ParameterSpace, parameter_space
from nav_tune.tuning.validation import validate, validate_log

Progress = Callable[[int], None]  # told of every n replays


@dataclass
class TuneOutcome:
    """A finished tuning: the input and tuned configuration, the fit, its parameters by
    dotted key, the validation (``before``/``after`` per log) and the warnings."""

    resolved: ResolvedConfig
    tuned: ResolvedConfig
    space: ParameterSpace
    fit: lk.LikelihoodFit
    parameters: dict[str, Parameter]
    validation: dict[str, Any]
    warnings: list[str]
    inputs: ReplayInputs
    init: InitialState
    wall_s: float
    smoother_lines: list[str]

    def toml(self) -> str:
        """The tuned configuration as TOML (every key; the fitted ones commented with method,
        interval and excitation; the input file's ``[smoother]`` section kept)."""
        return config_to_toml(self.tuned, self.smoother_lines)

    def diff(self) -> list[dict[str, Any]]:
        """The keys the tuning changed: ``{"key", "before", "after", "unit"}``."""
        out = []
        for key, p in self.parameters.items():
            before = self.resolved.config.get(key)
            after = self.tuned.config.get(key)
            if before != after:
                out.append({"key": key, "before": before, "after": after, "unit": p.unit})
        return out


def imu_interval_s(inputs: ReplayInputs) -> float:
    """The IMU's median sample interval, s (the rate per-sample σ refer to)."""
    t = inputs.imu.t_s
    return float(np.median(np.diff(t))) if len(t) > 1 else math.nan


def _source_note(p: Parameter, i: int) -> str:
    lo, hi = p.ci95[i]
    if not p.excited[i]:
        return f"tuned: kept (not excited), {p.method}"
    return f"tuned: {p.method}, 95 % [{lo:.6g}, {hi:.6g}]"


def _tuned_resolved(
    resolved: ResolvedConfig, space: ParameterSpace, fit: lk.LikelihoodFit,
    parameters: Mapping[str, Parameter],
) -> ResolvedConfig:  # fmt: skip
    config = space.config(resolved.config, fit.fit.u)
    sources = dict(resolved.sources)
    for key, p in parameters.items():
        notes = [_source_note(p, i) for i in range(len(p.value))]
        sources[key] = (
            notes[0]
            if len(set(notes)) == 1
            else "; ".join(f"[{i}] {n}" for i, n in enumerate(notes))
        )
    return ResolvedConfig(config, sources, resolved.path)


def _warnings(parameters: Mapping[str, Parameter], fit: lk.LikelihoodFit) -> list[str]:
    out = []
    for p in parameters.values():
        if not all(p.excited):
            axes = [i for i, e in enumerate(p.excited) if not e]
            where = "" if p.is_scalar else f" (axes {axes})"
            out.append(f"{p.key}{where}: not excited by this flight, kept at the prior — {p.note}")
    if not fit.fit.converged:
        out.append(
            f"the likelihood fit did not converge in {fit.fit.iterations} iterations "
            "(the values are the last iterate's)"
        )
    return out


def run_tune(
    log: Log,
    config_path: Path | None = None,
    *,
    validate_logs: Sequence[tuple[str, Log]] = (),
    progress: Progress | None = None,
    workers: int | None = None,
    exclude: Sequence[str] = (),
) -> TuneOutcome:
    """Tune ``log`` (see the module doc); ``progress(n)`` is told of every n replays."""
    start = time.perf_counter()
    resolved = resolve_for_log(log, config_path)
    cfg = resolved.config
    inputs = driver.replay_inputs(log, cfg)
    init = driver.initial_state(log, inputs, cfg)
    space = parameter_space(cfg, inputs, exclude=exclude)
    problem = lk.LikelihoodProblem(inputs, init, cfg, space, workers=workers, progress=progress)
    fit = lk.fit_likelihood(problem)
    parameters = fitted_parameters(space, fit, cfg)
    tuned = _tuned_resolved(resolved, space, fit, parameters)
    validation: dict[str, Any] = {
        "log": {
            "before": validate(log, inputs, init, cfg),
            "after": validate(log, inputs, init, tuned.config),
        }
    }
    for name, other in validate_logs:
        validation[name] = {
            "before": validate_log(other, cfg),
            "after": validate_log(other, tuned.config),
        }
    smoother_lines = list(smoother_toml_lines(resolve_smoother_config(config_path)))
    return TuneOutcome(
        resolved=resolved,
        tuned=tuned,
        space=space,
        fit=fit,
        parameters=parameters,
        validation=validation,
        warnings=_warnings(parameters, fit),
        inputs=inputs,
        init=init,
        wall_s=time.perf_counter() - start,
        smoother_lines=smoother_lines,
    )


def tune_summary(outcome: TuneOutcome) -> dict[str, Any]:
    """``nav-tune tune --json``: the parameters under their interface names, the validation,
    the warnings, the changed keys and how the fit went."""
    f = outcome.fit
    return {
        **tune_json(outcome.parameters, imu_interval_s(outcome.inputs)),
        "validation": outcome.validation,
        "warnings": outcome.warnings,
        "changed": outcome.diff(),
        "fit": {
            "knobs": len(outcome.space),
            "replays": f.replays,
            "iterations": f.first.iterations + f.fit.iterations,
            "converged": f.fit.converged,
            "neg_log_likelihood": f.fit.nll,
            "screened": outcome.fit.screened,
            "correlations": correlations(outcome.space, f.fit.covariance),
            "wall_s": outcome.wall_s,
        },
    }
