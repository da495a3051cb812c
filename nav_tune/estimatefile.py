"""An estimate as normalized-log streams: the estimate file, and reading it back.

The one file format of every estimate of a log: ``nav-tune replay -o`` writes the EKF's,
``nav-tune smooth -o`` the smoother's reference trajectory in the same streams and
records (told apart by the ``source`` meta, :data:`SOURCE` or the smoother's); tuning and
reports read either with :func:`result_from_log`. The record keeps the name
``nav_tune.replay`` (:data:`REPLAY_RECORD`) for both, so files written before stay readable.

:func:`result_streams` turns a :class:`~nav_tune.estimation.ReplayResult` into one
``estimate`` stream (the 17 states, their covariance diagonal and the attitude error
variance about N, E, D, one row per IMU sample) and one ``innovation.<sensor>`` stream
per sensor that produced at least one update (the kinds of :mod:`nav_tune.log`).
:func:`estimate_log` wraps them into a :class:`~nav_tune.log.Log` together with the
source log's origin, vehicle facts and its ``truth`` / ``onboard_estimate[.N]`` streams,
so a single file, saved with :func:`nav_tune.logfile.save_log`, shows the estimate
against the truth in Foxglove. :func:`result_from_log` is the inverse.

Times: stream ``t_ns`` = ``t0_ns + round(t_s · 1e9)`` (int64 ns, host time like every
stream of the source log); reading back gives ``t_s = (t_ns − t0_ns) / 1e9``, within
0.5 ns of the original. Every other column round-trips bitwise. ``t0_ns`` (and the
filter's initialisation time and IMU sample count) are kept in the estimate stream's
meta and in the ``nav_tune.replay`` metadata record, so a reader restores the same t0.

Innovation streams store only the components the sensor has: ``innovation_0`` and the
(0, 0) elements of S and R for a 1-D sensor (heading, ranges), the three components and
the six upper-triangle elements for a 3-D one. Reading back mirrors the upper triangle
into the lower one: S and R are symmetric by construction (S = H P Hᵀ + R), though the
C++ product can leave the two triangles a few ulps apart; the file keeps the upper.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Mapping
from typing import Any, Final

import numpy as np

from nav_tune import aiding
from nav_tune.errors import FormatError
from nav_tune.estimation import (
    F64,
    NUM_STATES,
    SENSOR_DIMS,
    SENSORS,
    STATE_NAMES,
    STATUS_NAMES,
    InnovationColumns,
    ReplayResult,
)
from nav_tune.log import AnyArray, Log, Stream, kind_of

REPLAY_RECORD: Final = "nav_tune.replay"
CONFIG_RECORD: Final = "nav_tune.config"
SOURCE: Final = "nav_tune.replay"

# Unit of each sensor's innovation components (S and R are in this unit squared).
SENSOR_UNITS: Final = {row.name: row.unit for row in aiding.AID_SOURCES}

_ATT_VAR_COLUMNS: Final = ("var_att_n_rad2", "var_att_e_rad2", "var_att_d_rad2")
# Keys this module writes into the nav_tune.replay record beside the caller's summary.
_RECORD_KEYS: Final = ("estimate_stream", "t0_ns", "init_t_s", "imu_propagated", "final_p")
_COPIED_KINDS: Final = ("truth", "onboard_estimate")


def _to_ns(t0_ns: int, t_s: F64, what: str) -> AnyArray:
    """``t0_ns + round(t_s · 1e9)`` as int64; refuses non-finite times (no sentinels)."""
    t = np.asarray(t_s, dtype=np.float64)
    if not np.isfinite(t).all():
        raise ValueError(f"{what} has non-finite times")
    return np.int64(t0_ns) + np.rint(t * 1e9).astype(np.int64)


def _to_s(t_ns: AnyArray, t0_ns: int) -> F64:
    """Seconds from ``t0_ns``: the int64 difference is exact, the division correctly rounded."""
    return np.asarray((t_ns - np.int64(t0_ns)).astype(np.float64) / 1e9, dtype=np.float64)


def _innovation_suffix(name: str) -> str:
    """Innovation stream suffix of an estimate stream: ``estimate`` → ``""``, ``estimate.1`` → ``.1``."""
    if kind_of(name) != "estimate":
        raise ValueError(f"estimate stream name must be 'estimate[.N]', got {name!r}")
    return name[len("estimate") :]


def innovation_stream_name(sensor: str, estimate_name: str = "estimate") -> str:
    """``innovation.<sensor>`` (``innovation.<sensor>.N`` for estimate ``estimate.N``)."""
    return f"innovation.{sensor}{_innovation_suffix(estimate_name)}"


def estimate_stream(result: ReplayResult, name: str = "estimate", producer: str = SOURCE) -> Stream:
    """The ``estimate`` stream of ``result``: states, ``var_`` columns from p_diag, attitude variance.

    Meta: ``source`` = ``producer`` (``nav_tune.replay`` unless the smoother made it), ``t0_ns``, ``init_t_s`` (repr of the float,
    ``nan`` when the filter never initialised) and ``imu_propagated`` (the result's
    ``imu_samples``: propagation steps, one fewer than the rows).
    """
    _innovation_suffix(name)
    n = len(result.t_s)
    x, p, att = (np.asarray(a, dtype=np.float64) for a in (result.x, result.p_diag, result.att_var))
    if x.shape != (n, NUM_STATES) or p.shape != (n, NUM_STATES) or att.shape != (n, 3):
        raise ValueError(
            f"replay result shapes disagree: t_s {n}, x {x.shape}, p_diag {p.shape}, "
            f"att_var {att.shape}"
        )
    columns: dict[str, AnyArray] = {"t_ns": _to_ns(result.t0_ns, result.t_s, "estimate")}
    for i, state in enumerate(STATE_NAMES):
        columns[state] = x[:, i]
        columns[f"var_{state}"] = p[:, i]
    for i, col in enumerate(_ATT_VAR_COLUMNS):
        columns[col] = att[:, i]
    meta = {
        "source": producer,
        "t0_ns": str(int(result.t0_ns)),
        "init_t_s": repr(float(result.init_t_s)),
        "imu_propagated": str(int(result.imu_samples)),
    }
    return Stream(name, columns, meta)


def _sensor_dim(innov: InnovationColumns) -> int:
    dim = SENSOR_DIMS.get(innov.sensor)
    if dim is None:
        shape = np.asarray(innov.innovation).shape
        if len(shape) != 2:
            raise ValueError(f"cannot tell the dimension of sensor {innov.sensor!r}")
        dim = shape[1]
    if not 1 <= dim <= 3:
        raise ValueError(f"sensor {innov.sensor!r} has dimension {dim}, not 1..3")
    return dim


def innovation_stream(innov: InnovationColumns, t0_ns: int, name: str = "estimate") -> Stream:
    """The ``innovation.<sensor>`` stream of one sensor's updates (components up to its dim)."""
    dim = _sensor_dim(innov)
    n = len(innov)
    y = np.asarray(innov.innovation, dtype=np.float64).reshape(n, dim)
    s = np.asarray(innov.s, dtype=np.float64).reshape(n, dim, dim)
    r = np.asarray(innov.r, dtype=np.float64).reshape(n, dim, dim)
    status = np.asarray(innov.status)
    columns: dict[str, AnyArray] = {
        "t_ns": _to_ns(t0_ns, innov.t_s, f"{innov.sensor} innovations"),
        "valid_t_ns": _to_ns(t0_ns, innov.valid_t_s, f"{innov.sensor} validity"),
        "status": status.astype(np.int64),
        "accepted": status == 0,
        "nis": innov.nis,
        "gate_ratio": innov.gate_ratio,
    }
    for i in range(dim):
        columns[f"innovation_{i}"] = y[:, i]
        for j in range(i, dim):
            columns[f"s_{i}{j}"] = s[:, i, j]
            columns[f"r_{i}{j}"] = r[:, i, j]
    meta = {
        "sensor": innov.sensor,
        "dim": str(dim),
        "unit": SENSOR_UNITS.get(innov.sensor, "sensor unit"),
        "status_codes": json.dumps(list(STATUS_NAMES)),
        "estimate": name,
        "t0_ns": str(int(t0_ns)),
    }
    return Stream(innovation_stream_name(innov.sensor, name), columns, meta)


def _sensor_order(sensor: str) -> tuple[int, str]:
    return (SENSORS.index(sensor) if sensor in SENSORS else len(SENSORS), sensor)


def result_streams(
    result: ReplayResult, name: str = "estimate", producer: str = SOURCE
) -> list[Stream]:
    """The estimate stream, then one innovation stream per sensor with ≥ 1 update (SENSORS order)."""
    streams = [estimate_stream(result, name, producer)]
    for sensor in sorted(result.innovations, key=_sensor_order):
        innov = result.innovations[sensor]
        if len(innov):
            streams.append(innovation_stream(innov, result.t0_ns, name))
    return streams


def jsonable(value: Any) -> Any:
    """Plain JSON values: NumPy scalars/arrays unwrapped, tuples as lists, NaN/inf as None."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if value is None or isinstance(value, bool | int | str):
        return value
    raise TypeError(f"summary value {value!r} is not JSON-compatible")


def replay_record(result: ReplayResult, summary: Mapping[str, Any], name: str) -> dict[str, Any]:
    """The ``nav_tune.replay`` record: the caller's summary plus what restores the result.

    Added keys: ``estimate_stream``, ``t0_ns``, ``init_t_s`` (None: never initialised),
    ``imu_propagated`` and ``final_p`` (17×17 nested lists). The summary may hold them
    only with the result's own values (``imu_propagated`` is also in the summary).
    """
    record_values = {"imu_propagated": int(result.imu_samples)}
    clash = sorted(
        k for k in set(summary) & set(_RECORD_KEYS) if summary[k] != record_values.get(k, object())
    )
    if clash:
        raise ValueError(f"summary keys {clash} are reserved for the replay record")
    record: dict[str, Any] = jsonable(dict(summary))
    record.update(
        estimate_stream=name,
        t0_ns=int(result.t0_ns),
        init_t_s=jsonable(float(result.init_t_s)),
        imu_propagated=int(result.imu_samples),
        final_p=jsonable(np.asarray(result.final_p, dtype=np.float64)),
    )
    return record


def _copy_stream(stream: Stream) -> Stream:
    return Stream(stream.name, {k: v.copy() for k, v in stream.columns.items()}, dict(stream.meta))


def estimate_log(
    result: ReplayResult,
    source: Log,
    config_toml: str,
    summary: Mapping[str, Any],
    producer: str = SOURCE,
) -> Log:
    """The estimate file's log: result streams, source origin/vehicle/truth, replay records.

    Records: ``nav_tune.replay`` (:func:`replay_record`) and ``nav_tune.config``
    (``{"toml": config_toml}``, the configuration the replay ran with). The source's
    ``truth`` and ``onboard_estimate[.N]`` streams are copied (not shared) so the file
    compares the estimate with them on its own. ``source`` is not modified.
    """
    log = Log(
        origin=source.origin,
        vehicle=copy.deepcopy(source.vehicle),
        metadata={
            REPLAY_RECORD: replay_record(result, summary, "estimate"),
            CONFIG_RECORD: {"toml": config_toml},
        },
    )
    for stream in result_streams(result, producer=producer):
        log.add(stream)
    for stream in source:
        if stream.kind in _COPIED_KINDS:
            log.add(_copy_stream(stream))
    return log


def _replay_facts(log: Log, stream: Stream) -> tuple[int, float, int]:
    """(t0_ns, init_t_s, imu_propagated) from the stream meta, else the nav_tune.replay record.

    Older estimate files name the count ``imu_samples``; it is read from there too.
    """
    record = log.metadata.get(REPLAY_RECORD, {})
    if record.get("estimate_stream", stream.name) != stream.name:
        record = {}
    try:
        t0 = int(stream.meta["t0_ns"]) if "t0_ns" in stream.meta else int(record["t0_ns"])
        if "init_t_s" in stream.meta:
            init = float(stream.meta["init_t_s"])
        else:
            init = math.nan if record.get("init_t_s") is None else float(record["init_t_s"])
        samples = int(
            next(
                (
                    src[k]
                    for k in ("imu_propagated", "imu_samples")
                    for src in (stream.meta, record)
                    if k in src
                ),
                0,
            )
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(f"estimate stream {stream.name!r} lacks its t0_ns: {exc}") from exc
    return t0, init, samples


def _final_p(log: Log, name: str) -> F64:
    record = log.metadata.get(REPLAY_RECORD, {})
    values = record.get("final_p") if record.get("estimate_stream") == name else None
    if values is None:
        return np.zeros((NUM_STATES, NUM_STATES))
    p = np.array(values, dtype=np.float64)  # None (non-finite when written) → NaN
    if p.shape != (NUM_STATES, NUM_STATES):
        raise FormatError(f"final_p of {name!r} has shape {p.shape}")
    return p


def _belongs(stream: Stream, name: str) -> bool:
    """Whether innovation stream ``stream`` belongs to estimate ``name`` (meta, else its name)."""
    if "estimate" in stream.meta:
        return stream.meta["estimate"] == name
    parts = stream.name.split(".")  # innovation, sensor[, N]
    return len(parts) >= 2 and ".".join(parts[2:]) == _innovation_suffix(name).lstrip(".")


def _innovations_of(stream: Stream, t0_ns: int) -> InnovationColumns:
    sensor = stream.meta.get("sensor") or stream.name.split(".")[1]
    dim = int(stream.meta.get("dim", SENSOR_DIMS.get(sensor, 1)))
    n = len(stream)
    status = stream["status"]
    if n and (status.min() < 0 or status.max() > 255):
        raise FormatError(f"stream {stream.name!r} has status codes outside 0..255")
    s, r = np.zeros((n, dim, dim)), np.zeros((n, dim, dim))
    try:
        y = np.stack([stream[f"innovation_{i}"] for i in range(dim)], axis=1)
        for i in range(dim):
            for j in range(i, dim):
                s[:, i, j] = s[:, j, i] = stream[f"s_{i}{j}"]
                r[:, i, j] = r[:, j, i] = stream[f"r_{i}{j}"]
    except KeyError as exc:
        raise FormatError(f"stream {stream.name!r} lacks column {exc} for dim {dim}") from exc
    return InnovationColumns(
        sensor=sensor,
        t_s=_to_s(stream.t_ns, t0_ns),
        valid_t_s=_to_s(stream["valid_t_ns"], t0_ns),
        status=status.astype(np.uint8),
        nis=stream["nis"].copy(),
        gate_ratio=stream["gate_ratio"].copy(),
        innovation=np.ascontiguousarray(y),
        s=s,
        r=r,
    )


def result_from_log(log: Log, name: str = "estimate") -> ReplayResult:
    """The :class:`ReplayResult` stored in ``log`` (an estimate file) under stream ``name``.

    Innovation streams are those named ``innovation.<sensor>`` with the estimate's suffix.
    ``final_p`` comes from the ``nav_tune.replay`` record (zeros when absent).
    """
    if name not in log:
        raise FormatError(f"the log has no estimate stream {name!r}")
    stream = log[name]
    if stream.kind != "estimate":
        raise FormatError(f"stream {name!r} is a {stream.kind} stream, not an estimate")
    t0, init, samples = _replay_facts(log, stream)
    innovations: dict[str, InnovationColumns] = {}
    for s in log.of_kind("innovation"):
        if _belongs(s, name):
            innov = _innovations_of(s, t0)
            innovations[innov.sensor] = innov
    return ReplayResult(
        t0_ns=t0,
        t_s=_to_s(stream.t_ns, t0),
        x=np.stack([stream[c] for c in STATE_NAMES], axis=1),
        p_diag=np.stack([stream[f"var_{c}"] for c in STATE_NAMES], axis=1),
        att_var=np.stack([stream[c] for c in _ATT_VAR_COLUMNS], axis=1),
        innovations=innovations,
        init_t_s=init,
        imu_samples=samples,
        final_p=_final_p(log, name),
    )


def recorded_config(log: Log) -> str:
    """The TOML configuration an estimate file records (``nav_tune.config``): every section
    that produced it, written so that it configures the same run again (``--config``)."""
    record = log.metadata.get(CONFIG_RECORD)
    if not isinstance(record, Mapping) or not isinstance(record.get("toml"), str):
        raise FormatError(f"the log has no {CONFIG_RECORD} record with a configuration")
    return str(record["toml"])
