"""One replay of a log, end to end: configuration, inputs, the engine, the summary.

:func:`run_replay` is what ``nav-tune replay`` calls and what a notebook calls:
it resolves the configuration (file > the log's vehicle facts > thesis Table 2),
chooses the streams and the initialisation, runs the C++ driver (or the numpy
oracle), and measures the result against the log's truth and
onboard estimate when it has them (:func:`nav_tune.summary.summarize`, as the smoother).
"""

from __future__ import annotations

import datetime as dt
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from nav_tune.estimation import InitialState, ReplayInputs, ReplayResult
from nav_tune.log import Log
from nav_tune.replay import driver, kernel
from nav_tune.replay.config import ResolvedConfig, config_to_toml, resolve_config
from nav_tune.replay.oracle import oracle_replay
from nav_tune.summary import config_summary, outcome_log, summarize

ENGINES: Final = ("native", "oracle")
# Former engine names, still accepted (with a warning) for the name they stand for: the oracle
# was "reference" until that word was left to the smoother's trajectory.
RENAMED_ENGINES: Final = {"reference": "oracle"}
logger = logging.getLogger(__name__)
GPS_EPOCH: Final = dt.datetime(1980, 1, 6, tzinfo=dt.timezone.utc)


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
        return outcome_log(self.result, source, config_to_toml(self.resolved), self.summary)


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
    onboard filter's rate; the highest-rate usable IMU stream unless the file names one."""
    choice = driver.choose_imu_stream(log)
    return resolve_config(
        config_path,
        log.vehicle,
        origin=log.origin,
        date=log_date(log),
        imu_rates_hz={name: stream.rate_hz for name, stream in log.streams.items()},
        imu_stream=choice.stream if choice is not None else None,
    )


def engine_name(engine: str) -> str:
    """The engine ``engine`` names, one of :data:`ENGINES` (a former name: with a warning)."""
    if engine in RENAMED_ENGINES:
        logger.warning(
            "engine %r is now called %r (the old name will go)", engine, RENAMED_ENGINES[engine]
        )
        return RENAMED_ENGINES[engine]
    if engine not in ENGINES:
        raise ValueError(f"engine must be one of {', '.join(ENGINES)}, not {engine!r}")
    return engine


def run_replay(
    log: Log,
    config_path: Path | None = None,
    *,
    engine: str = "native",
    progress: Callable[[int], None] | None = None,
    progress_total: Callable[[int], None] | None = None,
) -> ReplayOutcome:
    """Replay ``log`` through the filter and summarise the result (see the module doc).

    ``engine``: ``"native"`` the C++ EKF, ``"oracle"`` the numpy one (:mod:`nav_tune.replay.oracle`).

    ``progress(n)`` is told of every n IMU samples consumed; ``progress_total(n)``, once
    the configuration has chosen the IMU stream, how many samples that stream has.
    """
    engine = engine_name(engine)
    resolved = resolve_for_log(log, config_path)
    cfg = resolved.config
    inputs = driver.replay_inputs(log, cfg, resolved.sources)
    if progress_total is not None:
        progress_total(len(inputs.imu.t_s))
    init = driver.initial_state(log, inputs, cfg)
    start = time.perf_counter()
    if engine == "native":
        result = driver.replay(inputs, cfg, init, progress)
    else:
        result = oracle_replay(
            inputs,
            cfg,
            init,
            cfg.replay.output_interval_s,
            progress,
            fusion_order=cfg.replay.fusion_order,
        )
    wall_s = time.perf_counter() - start
    summary = summarize(log, result, inputs, init, wall_s)
    summary["engine"] = engine
    if engine == "native":
        summary["kernel"] = kernel.name()
    summary["config"] = config_summary(resolved)
    return ReplayOutcome(result, resolved, inputs, init, summary)
