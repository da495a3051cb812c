"""One smoothing of a log, end to end: configuration, the EKF guess, the graph, the solver,
the result and its summary.

:func:`run_smoother` is what ``nav-tune smooth`` calls: it resolves the filter configuration
exactly as :func:`nav_tune.replay.run.run_replay` does (file > vehicle facts > Table 2) and
reads the file's ``[smoother]`` section, replays the log through the C++ EKF (its
initialisation is the smoother's prior, its states the initial values; it takes a fraction of
the smoothing time), builds and solves the graph, and measures the smoothed trajectory with the
same summary as the replay (:func:`nav_tune.summary.summarize`: against the truth and the
onboard estimate). From the replay it uses only its entry points: the configuration of a log
(:func:`~nav_tune.replay.run.resolve_for_log`) and the EKF's batch driver
(:mod:`nav_tune.replay.driver`: the inputs, the initialisation, the replay).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from nav_tune.estimation import InitialState, ReplayInputs, ReplayResult
from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.config import ResolvedConfig, config_to_toml
from nav_tune.replay.run import resolve_for_log
from nav_tune.smoother.config import (
    ResolvedSmootherConfig,
    SmootherConfig,
    resolve_smoother_config,
    smoother_toml_lines,
)
from nav_tune.smoother.graph import SmootherGraph, build_graph
from nav_tune.smoother.output import calibration_summary, smoothed_result
from nav_tune.smoother.solve import Progress, Solution, solve
from nav_tune.summary import config_summary, outcome_log, summarize

logger = logging.getLogger(__name__)
SOURCE: Final = "nav_tune smoother"


@dataclass
class SmootherOutcome:
    """A finished smoothing: the result (the EKF result's shape), what produced it, its
    summary."""

    result: ReplayResult
    resolved: ResolvedConfig
    smoother: SmootherConfig
    inputs: ReplayInputs
    init: InitialState
    graph: SmootherGraph
    solution: Solution
    summary: dict[str, Any]
    smoother_sources: dict[str, str]

    def estimate_log(self, source: Log) -> Log:
        """The reference file's contents: the estimate format of the replay (same streams,
        records), its ``source`` "nav_tune smoother"; the summary without timings. Its
        configuration record holds the filter sections and ``[smoother]``."""
        smoother = ResolvedSmootherConfig(self.smoother, self.smoother_sources)
        toml = config_to_toml(self.resolved, smoother_toml_lines(smoother))
        return outcome_log(self.result, source, toml, self.summary, SOURCE)


def run_smoother(
    log: Log,
    config_path: Path | None = None,
    *,
    progress: Progress | None = None,
    resolved: ResolvedConfig | None = None,
    smoother_config: ResolvedSmootherConfig | None = None,
    log_warnings: bool = True,
) -> SmootherOutcome:
    """Smooth ``log`` (see the module doc); ``progress(description, done, total)`` follows
    the stages and the solver's iterations. ``resolved`` and ``smoother_config``, when
    given, stand for the filter and ``[smoother]`` configuration ``config_path`` would
    give (a stage that made its own configuration, as tuning does, passes it whole).
    ``log_warnings``: log the inputs' warnings (they stay in the summary either way)."""
    resolved_smoother = smoother_config or resolve_smoother_config(config_path)
    smoother = resolved_smoother.config
    resolved = resolved or resolve_for_log(log, config_path)
    cfg = resolved.config
    start = time.perf_counter()
    inputs = driver.replay_inputs(log, cfg, resolved.sources)
    init = driver.initial_state(log, inputs, cfg)
    if progress is not None:
        progress("EKF replay (initial guess)", 0, 1)
    ekf = driver.replay(inputs, cfg, init)
    t_ekf = time.perf_counter()
    if progress is not None:
        progress("building the graph", 0, 1)
    sg = build_graph(inputs, cfg, smoother, ekf)
    t_graph = time.perf_counter()
    duration = float(sg.keyframe_t_s[-1] - sg.keyframe_t_s[0])
    solution = solve(sg, smoother, duration, progress)
    t_solve = time.perf_counter()
    if progress is not None:
        progress("marginals and output", 0, 1)
    result = smoothed_result(sg, solution, cfg, inputs.t0_ns)
    wall_s = time.perf_counter() - start
    summary = summarize(log, result, inputs, init, wall_s, log_warnings=log_warnings)
    summary.update(
        engine="smoother",
        solver=solution.solver,
        iterations=solution.iterations,
        initial_error=solution.initial_error,
        final_error=solution.final_error,
        keyframes=len(sg.keyframe_t_s),
        factors=len(sg.factors),
        calibration=calibration_summary(sg, solution, cfg),
        stage_s={
            "ekf": t_ekf - start,
            "graph": t_graph - t_ekf,
            "solve": t_solve - t_graph,
            "output": time.perf_counter() - t_solve,
        },
        config=config_summary(resolved),
    )
    return SmootherOutcome(
        result, resolved, smoother, inputs, init, sg, solution, summary, resolved_smoother.sources
    )
