"""The JSON summary of an estimate of a log, and the estimate file it goes into.

Stage-neutral: the replay (:func:`nav_tune.replay.run.run_replay`) and the smoother
(:func:`nav_tune.smoother.run.run_smoother`) summarise their results with the same
:func:`summarize` — counts, per-sensor NIS statistics, errors against the log's truth and
onboard estimate (:mod:`nav_tune.metrics`) — so their summaries have the same keys and
compare directly, and each writes its file with :func:`outcome_log`. The stage adds what
only it knows (engine, kernel, solver, stage timings).
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Final, Protocol

import numpy as np

from nav_tune.estimatefile import SOURCE as ESTIMATE_SOURCE
from nav_tune.estimatefile import estimate_log, estimate_stream
from nav_tune.estimation import RESET, InitialState, ReplayInputs, ReplayResult
from nav_tune.log import HEIGHT_WHY, ORIGIN_WHY, Log, Stream
from nav_tune.metrics import (
    consistency,
    errors_against,
    not_comparable,
    position_frame,
    rms_summary,
    sensor_summary,
)

logger = logging.getLogger(__name__)
TIMINGS: Final = ("wall_s", "realtime_factor", "stage_s")  # summary keys kept out of files
_HEADLINE: Final = ("position_rms_m", "velocity_rms_mps", "attitude_rms_deg")
MIN_INERTIAL_RATE_HZ: Final = 20.0


class ConfigProvenance(Protocol):
    """Where a resolved configuration came from (``nav_tune.replay.config.ResolvedConfig``):
    the file read, if any, and the source of every dotted key."""

    @property
    def path(self) -> Path | None: ...

    @property
    def sources(self) -> Mapping[str, str]: ...


def config_summary(resolved: ConfigProvenance) -> dict[str, Any]:
    """The summary's ``config``: the file read and how many values came from each source."""
    return {
        "path": str(resolved.path) if resolved.path is not None else None,
        "sources": dict(sorted(Counter(resolved.sources.values()).items())),
    }


def outcome_log(
    result: ReplayResult,
    source: Log,
    config_toml: str,
    summary: Mapping[str, Any],
    producer: str = ESTIMATE_SOURCE,
) -> Log:
    """The estimate file of a replay or a smoothing of ``source`` (``config_toml``: the
    configuration it ran with, as TOML): the summary goes in without its :data:`TIMINGS`,
    so the file is a function of the log and the configuration only (byte-reproducible)."""
    kept = {k: v for k, v in summary.items() if k not in TIMINGS}
    return estimate_log(result, source, config_toml, kept, producer)


def against_stream(
    log: Log, result: ReplayResult, estimate: Stream, name: str
) -> dict[str, Any] | None:
    """Errors of ``result`` (its ``estimate`` stream) against the log's stream ``name`` (a
    ``truth`` or ``onboard_estimate``): RMS and ±3σ consistency (:mod:`nav_tune.metrics`),
    the truth's position figures left out where its frame does not support them; None
    without the stream or an overlap."""
    if name not in log or len(log[name]) == 0 or len(result.t_s) == 0:
        return None
    err = errors_against(estimate, log[name])
    if len(err) == 0:
        return None
    summary = {**rms_summary(err), **consistency(err, result.p_diag, result.att_var)}
    if name == "truth":
        return _comparable(summary, log[name])
    return summary


def _comparable(summary: dict[str, Any], *streams: Stream) -> dict[str, Any]:
    """``summary`` less the position figures that the frames of ``streams`` do not support."""
    for stream in streams:
        frame = position_frame(stream)
        if frame == "unknown":
            why = stream.meta.get(
                ORIGIN_WHY, f"the {stream.name} positions are about an origin the log does not give"
            )
            return not_comparable(summary, frame, why)
    for stream in streams:
        frame = position_frame(stream)
        if frame == "horizontal":
            why = stream.meta.get(HEIGHT_WHY, f"the {stream.name} heights are on another datum")
            return not_comparable(summary, frame, why)
    return summary


def onboard_against_truth(log: Log, estimate: Stream) -> dict[str, Any] | None:
    """Errors of the log's own estimate (``onboard_estimate``, the filter the vehicle flew
    on) against its ``truth``, over the time span of nav_tune's ``estimate`` so that the two
    rows compare the same stretch of flight: RMS and largest errors as
    :func:`~nav_tune.metrics.rms_summary` (m, m/s, deg), no consistency figures (an
    autopilot logs no covariance with its states). Positions are "not comparable" when
    either stream's NED origin is not the log origin. None without both streams or an
    overlap. The autopilot's position is its own reference point (PX4: the body origin;
    ArduPilot: the IMU-corrected body origin), the truth the simulator's vehicle origin."""
    onboard, truth = log.streams.get("onboard_estimate"), log.streams.get("truth")
    if onboard is None or truth is None or len(onboard) == 0 or len(estimate) == 0:
        return None
    t = onboard.t_ns
    span = (t >= estimate.t_ns[0]) & (t <= estimate.t_ns[-1])
    err = errors_against({k: v[span] for k, v in onboard.columns.items()}, truth)
    if len(err) == 0:
        return None
    summary = rms_summary(err)
    summary.pop("origin_offset_m", None)
    return _comparable(summary, onboard, truth)


def input_warnings(inputs: ReplayInputs, *, log: bool = True) -> list[str]:
    """What makes this estimate weaker than the filter can do (``log``: logged; in the
    summary, and in ``nav-tune tune``'s warnings: a tuning of such inputs is as weak)."""
    out = []
    rate = inputs.imu.rate_hz
    if rate < MIN_INERTIAL_RATE_HZ:
        out.append(
            f"the IMU stream runs at {rate:.1f} Hz, too slow to integrate motion "
            f"(below {MIN_INERTIAL_RATE_HZ:.0f} Hz): expect a poor estimate"
        )
    if len(inputs.gps_position.t_s) == 0:
        out.append("no usable GPS position: the estimate is dead reckoning")
    if inputs.imu_fix:
        out.append(inputs.imu_fix)
    out.extend(inputs.unused)
    for w in out if log else ():
        logger.warning("%s", w)
    return out


# Reset times listed in a warning before it says "and n more".
MAX_LISTED_RESETS: Final = 5


def reset_warnings(result: ReplayResult, *, log: bool = True) -> list[str]:
    """One warning per aid source whose gate rejected it for longer than ``[gps]
    reset_timeout_s`` and whose state the filter then reset to the measurement (status
    ``reset``), naming when (filter seconds, arrival times). ``log``: also logged."""
    out = []
    for name, innov in result.innovations.items():
        t = np.asarray(innov.t_s)[np.asarray(innov.status) == RESET]
        if len(t) == 0:
            continue
        listed = ", ".join(f"{v:.2f}" for v in t[:MAX_LISTED_RESETS])
        more = f" and {len(t) - MAX_LISTED_RESETS} more" if len(t) > MAX_LISTED_RESETS else ""
        out.append(
            f"{name}: rejected by its gate for longer than [gps] reset_timeout_s, reset to "
            f"the measurement {len(t)} time(s), at t = {listed}{more} s"
        )
    for w in out if log else ():
        logger.warning("%s", w)
    return out


def summarize(
    log: Log, result: ReplayResult, inputs: ReplayInputs, init: InitialState, wall_s: float,
    *, log_warnings: bool = True,
) -> dict[str, Any]:  # fmt: skip
    """The estimate's JSON summary: counts, speed (``wall_s``: seconds it took), per-sensor
    statistics, and errors against the truth (top level and ``truth``; the onboard estimate's
    own errors against the truth in ``truth.onboard``) and against the onboard estimate
    (``vs_onboard``). ``log_warnings``: also log the inputs' warnings (a stage that runs the
    estimator on inputs it changed on purpose, as the compass's reference, says no)."""
    t = inputs.imu.t_s
    duration_s = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    summary: dict[str, Any] = {
        "warnings": [
            *input_warnings(inputs, log=log_warnings),
            *([init.fallback] if init.fallback else []),
            *reset_warnings(result, log=log_warnings),
        ],
        "duration_s": duration_s,
        "imu_stream": inputs.imu_stream,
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
            **({"fallback": init.fallback} if init.fallback else {}),
        },
        "sensors": {
            name: sensor_summary(innov)
            for name, innov in result.innovations.items()
            if len(innov) > 0
        },
    }
    estimate = estimate_stream(result)
    truth = against_stream(log, result, estimate, "truth")
    if truth is not None:
        summary.update({k: truth[k] for k in _HEADLINE})
        onboard_truth = onboard_against_truth(log, estimate)
        if onboard_truth is not None:
            truth["onboard"] = onboard_truth
        summary["truth"] = truth
    onboard = against_stream(log, result, estimate, "onboard_estimate")
    if onboard is not None:
        summary["vs_onboard"] = onboard
    return summary
