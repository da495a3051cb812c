"""One replay of a log, end to end: configuration, inputs, the engine, the summary.

:func:`run_replay` is what ``nav-tune replay`` calls and what a notebook calls:
it resolves the configuration (file > the log's vehicle facts > thesis Table 2),
chooses the streams and the initialisation, runs the C++ driver (or the numpy
reference implementation), and measures the result against the log's truth and
onboard estimate when it has them.
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from nav_tune.log import Log, Stream
from nav_tune.replay import driver, kernel
from nav_tune.replay.config import ResolvedConfig, config_to_toml, resolve_config
from nav_tune.replay.estimate import SOURCE as ESTIMATE_SOURCE
from nav_tune.replay.estimate import estimate_log, estimate_stream
from nav_tune.replay.metrics import consistency, errors_against, rms_summary, sensor_summary
from nav_tune.replay.reference import reference_replay
from nav_tune.replay.types import InitialState, ReplayInputs, ReplayResult

ENGINES: Final = ("native", "reference")
logger = logging.getLogger(__name__)
GPS_EPOCH: Final = dt.datetime(1980, 1, 6, tzinfo=dt.timezone.utc)
TIMINGS: Final = ("wall_s", "realtime_factor", "stage_s")  # summary keys kept out of files
_HEADLINE: Final = ("position_rms_m", "velocity_rms_mps", "attitude_rms_deg")


@dataclass
class ReplayOutcome:
    """A finished replay: its result, the configuration it ran with, and its summary."""

    result: ReplayResult
    resolved: ResolvedConfig
    inputs: ReplayInputs
    init: InitialState
    summary: dict[str, Any]

    def estimate_log(self, source: Log) -> Log:
        """The estimate file's contents (states, covariance diagonals, innovation records).

        The summary goes in without its timings (wall_s, realtime_factor): the file is a
        function of the log and the configuration only, so a replay is byte-reproducible.
        """
        return outcome_log(self.result, source, self.resolved, self.summary)


def outcome_log(
    result: ReplayResult,
    source: Log,
    resolved: ResolvedConfig,
    summary: Mapping[str, Any],
    producer: str = ESTIMATE_SOURCE,
    *others: Iterable[str],
) -> Log:
    """The estimate file of a replay or a smoothing of ``source``: the summary goes in
    without its :data:`TIMINGS`, so the file is a function of the log and the configuration
    only (byte-reproducible). Its configuration record is every section that produced it:
    ``resolved`` and the lines of ``others`` (the smoother's ``[smoother]``)."""
    kept = {k: v for k, v in summary.items() if k not in TIMINGS}
    return estimate_log(result, source, config_to_toml(resolved, *others), kept, producer)


def log_date(log: Log) -> dt.datetime | None:
    """The flight's date from the first GPS time tag (GPS time, close enough for a
    magnetic model), or None when the log has none."""
    gps = log.streams.get("gps_position")
    if gps is None or "sensor_time_ns" not in gps.columns or len(gps) == 0:
        return None
    t_ns = int(gps["sensor_time_ns"][0])
    if t_ns <= 0:
        return None
    return GPS_EPOCH + dt.timedelta(microseconds=t_ns // 1000)


def resolve_for_log(log: Log, config_path: Path | None) -> ResolvedConfig:
    """The filter configuration a replay or a smoothing of ``log`` runs with: the file,
    else the log's vehicle facts, else Table 2; the declination from the World Magnetic
    Model at the log's origin and date; the onboard IMU noise only for an IMU near the
    onboard filter's rate."""
    return resolve_config(
        config_path,
        log.vehicle,
        origin=log.origin,
        date=log_date(log),
        imu_rates_hz={name: stream.rate_hz for name, stream in log.streams.items()},
    )


def config_summary(resolved: ResolvedConfig) -> dict[str, Any]:
    """The summary's ``config``: the file read and how many values came from each source."""
    return {
        "path": str(resolved.path) if resolved.path is not None else None,
        "sources": dict(sorted(Counter(resolved.sources.values()).items())),
    }


def run_replay(
    log: Log,
    config_path: Path | None = None,
    *,
    engine: str = "native",
    progress: Callable[[int], None] | None = None,
    progress_total: Callable[[int], None] | None = None,
) -> ReplayOutcome:
    """Replay ``log`` through the filter and summarise the result (see the module doc).

    ``progress(n)`` is told of every n IMU samples consumed; ``progress_total(n)``, once
    the configuration has chosen the IMU stream, how many samples that stream has.
    """
    resolved = resolve_for_log(log, config_path)
    cfg = resolved.config
    inputs = driver.replay_inputs(log, cfg)
    if progress_total is not None:
        progress_total(len(inputs.imu.t_s))
    init = driver.initial_state(log, inputs, cfg)
    start = time.perf_counter()
    if engine == "native":
        result = driver.replay(inputs, cfg, init, progress)
    else:
        result = reference_replay(inputs, cfg, init, cfg.replay.output_interval_s, progress)
    wall_s = time.perf_counter() - start
    summary = summarize(log, result, inputs, init, wall_s)
    summary["engine"] = engine
    if engine == "native":
        summary["kernel"] = kernel.name()
    summary["config"] = config_summary(resolved)
    return ReplayOutcome(result, resolved, inputs, init, summary)


def _against(log: Log, result: ReplayResult, estimate: Stream, name: str) -> dict[str, Any] | None:
    if name not in log or len(log[name]) == 0 or len(result.t_s) == 0:
        return None
    err = errors_against(estimate, log[name])
    if len(err) == 0:
        return None
    return {**rms_summary(err), **consistency(err, result.p_diag, result.att_var)}


MIN_INERTIAL_RATE_HZ: Final = 20.0


def _warnings(inputs: ReplayInputs) -> list[str]:
    """What makes this replay's estimate weaker than the filter can do (logged, and in the
    summary)."""
    out = []
    t = inputs.imu.t_s
    rate = (len(t) - 1) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0
    if rate < MIN_INERTIAL_RATE_HZ:
        out.append(
            f"the IMU stream runs at {rate:.1f} Hz, too slow to integrate motion "
            f"(below {MIN_INERTIAL_RATE_HZ:.0f} Hz): expect a poor estimate"
        )
    if len(inputs.gps_position.t_s) == 0:
        out.append("no usable GPS position: the estimate is dead reckoning")
    for w in out:
        logger.warning("%s", w)
    return out


def summarize(
    log: Log, result: ReplayResult, inputs: ReplayInputs, init: InitialState, wall_s: float
) -> dict[str, Any]:
    """The replay's JSON summary: counts, speed, per-sensor statistics, and errors
    against the truth (top level) and the onboard estimate (``vs_onboard``)."""
    t = inputs.imu.t_s
    duration_s = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    summary: dict[str, Any] = {
        "warnings": _warnings(inputs),
        "duration_s": duration_s,
        # The IMU samples of the log from the initialisation on: the same count for the
        # EKF and the smoother of one log (their outputs end differently: the smoother's
        # at its last keyframe). The EKF propagated one step fewer than it used.
        "imu_samples": int(np.count_nonzero(t >= result.init_t_s)),
        "imu_propagated": result.imu_samples,
        "estimate_rows": len(result.t_s),
        "wall_s": wall_s,
        "realtime_factor": duration_s / wall_s if wall_s > 0 else None,
        "init": {
            "mode": init.mode,
            "source": init.source,
            "chosen_by_auto": init.chosen_by_auto,
            "t_s": result.init_t_s,
        },
        "sensors": {
            name: sensor_summary(innov)
            for name, innov in result.innovations.items()
            if len(innov) > 0
        },
    }
    estimate = estimate_stream(result)
    truth = _against(log, result, estimate, "truth")
    if truth is not None:
        summary.update({k: truth[k] for k in _HEADLINE})
        summary["truth"] = truth
    onboard = _against(log, result, estimate, "onboard_estimate")
    if onboard is not None:
        summary["vs_onboard"] = onboard
    return summary
