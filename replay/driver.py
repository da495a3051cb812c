"""Replay a normalized log through the C++ EKF: the log's streams in, a ReplayResult out.

The whole log runs inside C++ (the ``Replayer`` of :func:`nav_tune.replay.kernel.native`,
the extension build for this CPU): the columns are handed over once, as the binding's
typed series (:func:`native_inputs`), and read in place; the loop runs with the GIL
released, in chunks so that a progress bar can move. :func:`replay_inputs` chooses and converts the
streams (the one place that knows which stream feeds which update);
:func:`initial_state` decides how the filter starts.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from nav_tune import _native
from nav_tune.aiding import AID_SOURCES, AidSource
from nav_tune.clock import fit_clock
from nav_tune.errors import NavTuneError
from nav_tune.estimation import (
    F64,
    NUM_STATES,
    STATE_NAMES,
    AidColumns,
    ImuColumns,
    InitialState,
    InnovationColumns,
    RangeColumns,
    ReplayInputs,
    ReplayResult,
    ScalarColumns,
    Vector3Columns,
)
from nav_tune.log import Log, Stream
from nav_tune.replay import kernel
from nav_tune.replay.config import FilterConfig

log = logging.getLogger(__name__)
_MIN_CLOCK_SAMPLES: Final = 10

CHUNK_IMU_SAMPLES: Final = 50_000  # IMU samples per GIL-released call (progress granularity)

# A static period: gyro within this of its mean and |f| within this of g.
_STATIC_GYRO_STD_RADPS: Final = 0.02
_STATIC_ACCEL_STD_MPS2: Final = 0.5


def _seconds(stream: Stream, t0_ns: int) -> F64:
    return (stream.t_ns - t0_ns).astype(np.float64) * 1e-9


def sensor_time_on_host(stream: Stream) -> npt.NDArray[np.int64] | None:
    """The stream's own time tags mapped onto host time, or None when it has none
    usable (no tags, tags equal to t_ns, too few, not increasing, or no clean fit).

    The host receive time of serial data carries the read jitter of the recorder
    (a poll every 10 ms adds 0–10 ms); the sensor's clock does not. The robust fit
    (nav_tune.clock) gives host ≈ offset + (1 + drift)·sensor; its offset is moved to
    the lower envelope of the delays (1st percentile), so a mapped time is the
    sensor's time plus its fixed latency — what a configured latency means.
    """
    if "sensor_time_ns" not in stream.columns or len(stream) < _MIN_CLOCK_SAMPLES:
        return None
    sensor = stream["sensor_time_ns"]
    if np.array_equal(sensor, stream.t_ns) or np.any(np.diff(sensor) <= 0):
        return None
    try:
        fit = fit_clock(sensor, stream.t_ns)
    except NavTuneError:
        return None
    if fit.outliers > 0.1 * len(stream):
        log.warning("%s: its time tags fit host time badly; host time used", stream.name)
        return None
    mapped = fit.to_host(sensor)
    floor = int(np.percentile((stream.t_ns - mapped).astype(np.float64), 1.0))
    return np.asarray(mapped + floor, dtype=np.int64)


def _times(stream: Stream, t0_ns: int, config: FilterConfig) -> F64:
    """Sample times in replay seconds, by ``config.replay.time_source``."""
    if config.replay.time_source == "sensor":
        mapped = sensor_time_on_host(stream)
        if mapped is not None:
            return (mapped - t0_ns).astype(np.float64) * 1e-9
    return _seconds(stream, t0_ns)


_IMU_COLUMNS: Final = (*(f"accel_{a}_mps2" for a in "xyz"), *(f"gyro_{a}_radps" for a in "xyz"))
# Streams whose rates differ by less than this fraction are as fast (timing jitter, not a
# better IMU): of those the first, the autopilot's primary IMU (instance 0), is kept.
_SAME_RATE: Final = 0.01


@dataclass(frozen=True)
class ImuChoice:
    """The IMU stream a log's data choose: ``stream`` (its name), ``rate_hz`` (its rate,
    Hz), ``why`` (in words), and every IMU stream of the log with what it offers
    (``candidates``: name → words)."""

    stream: str
    rate_hz: float
    why: str
    candidates: dict[str, str]


# Streams made of the continuous stretches of sensor samples (ArduPilot's batches, its
# IMU_RAW ACC/GYR): replayed only as one stretch covering the flight.
_STRETCH_SEGMENTS: Final = ("continuous batches", "raw samples")
# A stream of the continuous stretches of batches must cover this fraction of the time the
# log's continuous IMU streams cover to be replayed.
_FULL_COVER: Final = 0.99


def _imu_offer(stream: Stream, span_s: float) -> tuple[str, float | None]:
    """What an IMU stream offers a replay, in words, and its rate (Hz) over the samples
    whose accelerometer and gyro are both finite (None: not usable). ``span_s``: the
    longest time (s) a continuous IMU stream of the log covers (0: none)."""
    source = stream.meta.get("source", stream.name)
    segment = stream.meta.get("segment")
    if segment == "batch":
        return _batch_offer(stream), None
    t = stream.t_ns[_finite_rows(*(stream[c] for c in _IMU_COLUMNS))]
    if len(t) < 2 or t[-1] <= t[0]:
        return f"{len(t)} usable samples", None
    rate_hz = (len(t) - 1) / ((t[-1] - t[0]) * 1e-9)
    if segment not in _STRETCH_SEGMENTS:
        return f"{rate_hz:.1f} Hz ({source})", rate_hz
    words = f"{rate_hz:.1f} Hz ({source}; {stream.meta.get('samples', 'samples not stated')})"
    # The continuous stretches of ArduPilot's batches or raw samples are replayed only when
    # one stretch covers the flight, never spliced into the regular IMU between stretches:
    # those samples are the sensor's own (raw, or post-filter at the backend rate) while IMU
    # holds filtered, decimated ones, so a spliced series would change its noise mid-flight
    # under one set of filter noise values, and tuning would fit a blend of the two.
    stretches, covered_s = int(stream.meta["continuous_stretches"]), float(t[-1] - t[0]) * 1e-9
    if stretches > 1:
        gaps = stream.meta.get("gaps", "")
        return f"{words} in {stretches} stretches with gaps between ({gaps})", None
    if covered_s < _FULL_COVER * span_s:
        return f"{words} over {covered_s:.1f} s of the {span_s:.1f} s the IMU covers", None
    return words, rate_hz


def _batch_offer(stream: Stream) -> str:
    """Why a stream of ArduPilot's ISBH/ISBD batches is not replayed, with their layout."""
    meta = stream.meta
    words = f"{len(stream):,} samples in batches at {meta.get('sample_rate_hz', '?')} Hz"
    words += f" ({meta.get('source', stream.name)}): bursts, not a continuous series"
    if "batches" not in meta:
        return words
    words += (
        f" ({meta['batches']} batches of {meta['batch_length_s']} s; one sensor's "
        f"batches {meta['batch_gap_s'] or '?'} s apart; "
    )
    if meta["continuous_stretches"] == "0":
        return words + "no stretch with accelerometer and gyro both continuous)"
    return words + f"continuous in {meta['continuous_stretches']} stretches)"


def _continuous_span_s(log_: Log) -> float:
    """The longest time (s) a regular (not batch) IMU stream of ``log_`` covers."""
    spans = [
        (s.t_ns[-1] - s.t_ns[0]) * 1e-9
        for s in log_.of_kind("imu")
        if "segment" not in s.meta and len(s) > 1
    ]
    return float(max(spans, default=0.0))


def choose_imu_stream(log_: Log) -> ImuChoice | None:
    """The highest-rate usable IMU stream of ``log_`` (None: the log has none). Usable: a
    continuous series with at least two samples whose accelerometer and gyro are both
    finite — not ArduPilot's ISBH/ISBD batches themselves, and their continuous stretches
    (or those of its IMU_RAW ACC/GYR samples) only as one stretch covering the flight; of
    rates within 1 % the first stream. For raw samples ``why`` says what they are and that
    the process noise may need tuning for their vibration."""
    span_s = _continuous_span_s(log_)
    offers = {stream.name: _imu_offer(stream, span_s) for stream in log_.of_kind("imu")}
    rates = {name: rate for name, (_, rate) in offers.items() if rate is not None}
    if not rates:
        return None
    best = max(rates.values())
    name = next(n for n, rate in rates.items() if rate >= best * (1 - _SAME_RATE))
    candidates = {n: words for n, (words, _) in offers.items()}
    others = "; ".join(f"{n} {words}" for n, words in candidates.items() if n != name)
    why = f"the highest-rate continuous IMU stream ({rates[name]:.1f} Hz"
    chosen = log_[name].meta
    if chosen.get("segment") == "raw samples":  # say what they are and what they cost
        why += f", {chosen['samples']}; {chosen['note']}"
    why += f"; the others: {others})" if others else ")"
    return ImuChoice(name, rates[name], why, candidates)


# A replay is faithful when it integrates the IMU near the rate the onboard filter did; below
# this the log's IMU is a decimated copy (ArduPilot logs IMU at 25 Hz by default).
FAITHFUL_IMU_RATE_HZ: Final = 100.0
# What makes each autopilot log its IMU at full rate (vehicle fact autopilot.type).
IMU_LOG_SETTINGS: Final = {
    "ArduPilot": (
        "LOG_BITMASK bit 19 (IMU_RAW) logs every sensor sample as ACC/GYR messages, which "
        "nav_tune reads: the setting that gives a full-rate replay (raw samples, before the "
        "INS filters); LOG_BITMASK bit 18 (IMU_FAST) logs IMU at the main loop rate "
        "(SCHED_LOOP_RATE); no INS_LOG_BAT_MASK/INS_LOG_BAT_OPT setting gives a continuous "
        "series: ArduPilot's batch sampler fills one sensor's batch at a time, accelerometer "
        "and gyro in turn, so its ISBH/ISBD batches never hold both at once; LOG_REPLAY = 1 "
        "(ArduPilot's own Replay messages) logs it too, but nav_tune does not read those"
    ),
    "PX4": (
        "SDLOG_PROFILE bit 1 (estimator replay, +2) logs sensor_combined at the rate EKF2 "
        "consumed it"
    ),
}


def _imu_note(log_: Log, name: str, rate_hz: float, sources: Mapping[str, str]) -> dict[str, Any]:
    """Which IMU stream feeds the replay and why (the summary's ``imu_stream``): ``name``,
    ``rate_hz`` (Hz, of the samples replayed), ``source`` of the choice (``file``:
    ``[replay] imu_stream``; ``log``: the highest-rate usable stream; ``default``), ``why``
    in words, and ``streams``: every IMU stream of the log with what it offers."""
    source = sources.get("replay.imu_stream", "default")
    choice = choose_imu_stream(log_)
    if source == "file":
        why = "named by [replay] imu_stream"
        if choice is not None and choice.stream != name:  # the override costs rate: say so
            why += f" (the highest-rate continuous one: {choice.stream}, {choice.rate_hz:.1f} Hz)"
        meta = log_[name].meta if name in log_ else {}
        if meta.get("segment") == "raw samples":  # what the named samples cost, as the choice says
            why += f"; {meta['note']}"
    elif choice is not None and choice.stream == name:
        why = choice.why
    else:
        why = "[replay] imu_stream's default"
    return {
        "name": name,
        "rate_hz": rate_hz,
        "source": source,
        "why": why,
        "streams": choice.candidates if choice is not None else {},
    }


def _imu_fix(log_: Log, rate_hz: float) -> str:
    """The warning naming the log setting that would give a faithful replay when the
    replayed IMU (``rate_hz``, Hz) is too slow for one; "" when it is not, or when the log
    is no autopilot's (a simulated capture has no log setting to change)."""
    autopilot = log_.vehicle.get("autopilot")
    kind = autopilot.get("type") if isinstance(autopilot, dict) else None
    if rate_hz >= FAITHFUL_IMU_RATE_HZ or kind not in IMU_LOG_SETTINGS:
        return ""
    return (
        f"the log's IMU runs at {rate_hz:.1f} Hz, below the {FAITHFUL_IMU_RATE_HZ:.0f} Hz a "
        f"faithful replay of the onboard filter needs: log it at full rate next time "
        f"({kind}: {IMU_LOG_SETTINGS[kind]})"
    )


def _imu_stream(log_: Log, name: str) -> Stream:
    if name not in log_:
        raise NavTuneError(
            f"the log has no {name!r} stream to replay (streams: {list(log_.streams)})"
        )
    stream = log_[name]
    if stream.meta.get("segment") == "batch":
        raise NavTuneError(
            f"stream {name!r} holds IMU batch segments (bursts, not a continuous series); "
            "choose a continuous IMU stream with [replay] imu_stream"
        )
    if stream.meta.get("continuous_stretches", "1") != "1":
        raise NavTuneError(
            f"stream {name!r} is continuous only in {stream.meta['continuous_stretches']} "
            f"stretches (gaps: {stream.meta.get('gaps', '?')}); a replay would coast across "
            "the gaps: choose another IMU stream with [replay] imu_stream"
        )
    if len(stream) < 2:
        raise NavTuneError(f"stream {name!r} has {len(stream)} samples: nothing to replay")
    return stream


def _finite_rows(*columns: F64) -> np.ndarray:
    ok = np.ones(len(columns[0]), dtype=bool)
    for c in columns:
        ok &= np.isfinite(c)
    return ok


Clock = Callable[[Stream], F64]  # a stream's sample times in replay seconds


def _vector(
    stream: Stream | None,
    clock: Clock,
    names: tuple[str, str, str],
    sigma: tuple[str, str, str] | None,
    keep: np.ndarray | None = None,
) -> Vector3Columns:
    if stream is None or len(stream) == 0:
        return Vector3Columns()
    values = [np.asarray(stream[n], dtype=np.float64) for n in names]
    ok = _finite_rows(*values) if keep is None else keep & _finite_rows(*values)
    nan = np.full(len(stream), np.nan)
    sig = [
        np.asarray(stream[n], dtype=np.float64) if n in stream.columns else nan
        for n in (sigma or ("", "", ""))
    ]
    return Vector3Columns(
        t_s=np.ascontiguousarray(clock(stream)[ok]),
        value=tuple(np.ascontiguousarray(v[ok]) for v in values),  # type: ignore[arg-type]
        sigma=tuple(np.ascontiguousarray(s[ok]) for s in sig),  # type: ignore[arg-type]
    )


# What drives the motors: the power stream's column each mag.motor_* coefficient scales.
MOTOR_BASES: Final = {"current_a": "mag.motor_t_per_a", "throttle": "mag.motor_full_throttle_t"}


def power_series(log_: Log, config: FilterConfig, t0_ns: int) -> dict[str, tuple[F64, F64]]:
    """The ``[replay] power_stream``'s battery current (A) and throttle (0…1), each as (t_s
    on the replay clock that starts at ``t0_ns``, value) over its finite rows; a column
    the log does not fill is absent (an empty dict: no power stream)."""
    stream = log_.streams.get(config.replay.power_stream)
    if stream is None or len(stream) == 0:
        return {}
    t = _times(stream, t0_ns, config)
    out = {}
    for column in MOTOR_BASES:
        value = np.asarray(stream[column], dtype=np.float64)
        ok = np.isfinite(value)
        if ok.any():
            out[column] = (t[ok], value[ok])
    return out


def motor_interference(t_s: F64, log_: Log, config: FilterConfig, t0_ns: int) -> F64:
    """The motors' field in readings arriving at ``t_s`` (n × 3, T, sensor axes):
    ``mag.motor_t_per_a``·current + ``mag.motor_full_throttle_t``·throttle, each linearly
    interpolated from the log's power stream (:func:`power_series`, replay clock from
    ``t0_ns``) and held beyond its ends; zeros, without reading the stream, when both are
    zero. A nonzero coefficient whose column the log lacks is a :class:`NavTuneError`."""
    out = np.zeros((len(t_s), 3))
    given = {c: np.asarray(config.get(key), dtype=np.float64) for c, key in MOTOR_BASES.items()}
    if not any(k.any() for k in given.values()):
        return out
    power = power_series(log_, config, t0_ns)
    for column, k in given.items():
        if not k.any():
            continue
        if column not in power:
            key = MOTOR_BASES[column]
            raise NavTuneError(
                f"{key} is set but the log's {config.replay.power_stream!r} stream has no "
                f"{column} (set it to [0, 0, 0], or choose another [replay] power_stream)"
            )
        out += np.interp(t_s, *power[column])[:, None] * k
    return out


def calibrate_field(reading_t: F64, hard_iron_t: Any, soft_iron: Any) -> F64:
    """nav_tune's compass calibration of readings (n × 3, T, sensor axes, the motors' field
    removed): field = soft_iron⁻¹ (reading − hard_iron)."""
    reading = np.asarray(reading_t, dtype=np.float64) - np.asarray(hard_iron_t, dtype=np.float64)
    return np.asarray(np.linalg.solve(np.asarray(soft_iron, dtype=np.float64), reading.T).T)


def _calibrated(mag: Vector3Columns, config: FilterConfig, motors: F64) -> Vector3Columns:
    """Compass calibration of the readings: :func:`calibrate_field` of reading − motors,
    ``motors`` the motor interference at each reading (:func:`motor_interference`)."""
    if len(mag.t_s) == 0:
        return mag
    field = calibrate_field(
        np.stack(mag.value, axis=1) - motors, config.mag.hard_iron_t, config.mag.soft_iron
    )
    return Vector3Columns(
        t_s=mag.t_s,
        value=(
            np.ascontiguousarray(field[:, 0]),
            np.ascontiguousarray(field[:, 1]),
            np.ascontiguousarray(field[:, 2]),
        ),
        sigma=mag.sigma,
    )


def _range(stream: Stream | None, clock: Clock, row: AidSource) -> RangeColumns:
    if stream is None or len(stream) == 0:
        return RangeColumns()
    rng = np.asarray(stream[row.value_columns[0]], dtype=np.float64)
    return RangeColumns(
        t_s=np.ascontiguousarray(clock(stream)),
        range_m=np.ascontiguousarray(rng),
        valid=np.ascontiguousarray(stream[row.valid_column] & np.isfinite(rng)),
    )


def _scalar(stream: Stream | None, clock: Clock, row: AidSource) -> ScalarColumns:
    if stream is None or len(stream) == 0:
        return ScalarColumns()
    value = np.asarray(stream[row.value_columns[0]], dtype=np.float64)
    ok = np.isfinite(value)
    return ScalarColumns(
        t_s=np.ascontiguousarray(clock(stream)[ok]), value=np.ascontiguousarray(value[ok])
    )


def _aid_columns(
    row: AidSource, stream: Stream | None, clock: Clock, keep: np.ndarray | None
) -> AidColumns:
    """The replay columns of one aid source from its stream, by the row's layout."""
    if row.layout == "range":
        return _range(stream, clock, row)
    if row.layout == "scalar":
        return _scalar(stream, clock, row)
    names = (row.value_columns[0], row.value_columns[1], row.value_columns[2])
    sigma = row.sigma_columns
    return _vector(stream, clock, names, (sigma[0], sigma[1], sigma[2]) if sigma else None, keep)


# Where a disabled sensor's ``enabled = false`` came from, in words (ResolvedConfig.sources).
_DISABLED_BY = {
    "file": "set by the configuration file",
    "vehicle": "from the log's vehicle facts: the onboard filter did not fuse it",
}


def clock_start_ns(log_: Log, config: FilterConfig) -> int:
    """The replay clock's zero (ns, host time): the log's first sample, else the IMU's."""
    span = log_.time_span_ns
    return span[0] if span else int(_imu_stream(log_, config.replay.imu_stream).t_ns[0])


def replay_inputs(
    log_: Log, config: FilterConfig, sources: Mapping[str, str] | None = None
) -> ReplayInputs:
    """The columns a replay consumes, from the streams ``config.replay`` names (instance
    0 of each kind by default): IMU, GPS position with a fix of at least
    ``config.gps.min_fix_type`` (3-D by default), GPS velocity, magnetometer
    (calibrated), sonar and radar. Rows with non-finite values are dropped. Time zero
    is the first sample of the log; samples are timed by ``config.replay.time_source``,
    IMU samples less ``config.imu_latency_s``. Which stream feeds which aid source and
    which of its columns are read: the rows of :data:`nav_tune.aiding.AID_SOURCES`.

    A stream of the log the inputs leave out — every sample unusable, or its sensor
    disabled — is named in ``ReplayInputs.unused`` with its count and the reason
    (``sources``: where each configuration value came from, to say why a sensor is
    disabled). Which IMU stream feeds it and why: ``ReplayInputs.imu_stream``; the log
    setting an IMU too slow for a faithful replay needs: ``ReplayInputs.imu_fix``."""
    imu = _imu_stream(log_, config.replay.imu_stream)
    t0_ns = clock_start_ns(log_, config)

    def clock(stream: Stream) -> F64:
        return _times(stream, t0_ns, config)

    streams = {row.name: log_.streams.get(config.get(row.stream_key)) for row in AID_SOURCES}
    # Only fixes of at least the configured type: a 2-D or no-fix position is not a measurement.
    gps = streams["gps_position"]
    keep = {"gps_position": _fix_ok(gps, config)} if gps is not None else {}
    accel = tuple(np.asarray(imu[f"accel_{a}_mps2"], dtype=np.float64) for a in "xyz")
    gyro = tuple(np.asarray(imu[f"gyro_{a}_radps"], dtype=np.float64) for a in "xyz")
    ok = _finite_rows(*accel, *gyro)
    inputs = ReplayInputs.of(
        t0_ns,
        ImuColumns(
            t_s=np.ascontiguousarray(clock(imu)[ok] - config.imu_latency_s),
            accel=tuple(np.ascontiguousarray(a[ok]) for a in accel),  # type: ignore[arg-type]
            gyro=tuple(np.ascontiguousarray(g[ok]) for g in gyro),  # type: ignore[arg-type]
        ),
        {
            row.name: _aid_columns(row, streams[row.name], clock, keep.get(row.name))
            for row in AID_SOURCES
        },
    )
    motors = motor_interference(inputs.mag.t_s, log_, config, t0_ns)
    inputs.mag = _calibrated(inputs.mag, config, motors)
    inputs.imu_stream = _imu_note(log_, imu.name, inputs.imu.rate_hz, sources or {})
    inputs.imu_fix = _imu_fix(log_, inputs.imu.rate_hz)
    inputs.unused = [
        note
        for row in AID_SOURCES
        if (note := _unused(row, streams[row.name], inputs.aid(row.name), config, sources or {}))
        is not None
    ]
    return inputs


def _usable(columns: AidColumns) -> int:
    """Samples of an aid source the filter can fuse (a range sensor's: valid echoes)."""
    if isinstance(columns, RangeColumns):
        return int(np.count_nonzero(columns.valid))
    return len(columns.t_s)


def _unused(
    row: AidSource,
    stream: Stream | None,
    columns: AidColumns,
    config: FilterConfig,
    sources: Mapping[str, str],
) -> str | None:
    """Why the log's stream for ``row`` gives the replay no measurement, in words with the
    count (None: it gives some, or the log has none to give)."""
    if stream is None or len(stream) == 0:
        return None
    n = len(stream)
    where = f"{stream.name} ({n:,} samples)"
    if not getattr(config, row.section).enabled:
        by = _DISABLED_BY.get(sources.get(f"{row.section}.enabled", ""))
        return f"{where} not used: [{row.section}] enabled = false" + (f" ({by})" if by else "")
    if _usable(columns) > 0:
        return None
    reasons = []
    if row.name == "gps_position":
        low = int(np.count_nonzero(~_fix_ok(stream, config)))
        if low:
            reasons.append(
                f"{low:,} below the fix type {config.gps.min_fix_type} that [gps] min_fix_type "
                "asks for"
            )
    for c in row.value_columns:
        bad = int(np.count_nonzero(~np.isfinite(np.asarray(stream[c], dtype=np.float64))))
        if bad:
            reasons.append(f"{bad:,} without a finite {c}")
    if row.valid_column:
        invalid = int(np.count_nonzero(~np.asarray(stream[row.valid_column], dtype=bool)))
        if invalid:
            reasons.append(f"{invalid:,} flagged invalid by the sensor")
    return f"{where} not used: no sample is usable ({'; '.join(reasons) or 'none usable'})"


def _fix_ok(gps: Stream, config: FilterConfig) -> np.ndarray:
    return np.asarray(gps["fix_type"] >= max(config.gps.min_fix_type, 0))


def _looks_static(inputs: ReplayInputs, duration_s: float) -> bool:
    """The first ``duration_s`` of IMU data are at rest (small gyro and |f| scatter)."""
    t = inputs.imu.t_s
    window = t <= t[0] + duration_s
    if t[-1] - t[0] < duration_s or window.sum() < 10:
        return False
    gyro = np.stack([g[window] for g in inputs.imu.gyro], axis=1)
    f_norm = np.linalg.norm(np.stack([a[window] for a in inputs.imu.accel], axis=1), axis=1)
    return bool(
        gyro.std(axis=0).max() < _STATIC_GYRO_STD_RADPS and f_norm.std() < _STATIC_ACCEL_STD_MPS2
    )


class NoGivenStateError(NavTuneError):
    """The onboard estimate (or the truth) gives no state to start from."""


def _state_stream(log_: Log, mode: str) -> Stream:
    name = "truth" if mode == "truth" else "onboard_estimate"
    if name not in log_ or len(log_[name]) == 0:
        raise NoGivenStateError(f"[init] mode = {mode!r} but the log has no {name!r} stream")
    return log_[name]


def _given_state(log_: Log, inputs: ReplayInputs, config: FilterConfig, mode: str) -> InitialState:
    """Start from the truth or the onboard estimate at its first sample inside the IMU span."""
    ref = _state_stream(log_, mode)
    t_ref = _seconds(ref, inputs.t0_ns)
    # The first sample inside the IMU span with a complete position and attitude (an
    # autopilot logs NaN attitude before its filter has aligned).
    usable = (t_ref >= inputs.imu.t_s[0]) & _finite_rows(
        *(
            np.asarray(ref[n], dtype=np.float64)
            for n in ("pn_m", "pe_m", "pd_m", "qw", "qx", "qy", "qz")
        )
    )
    if not usable.any():
        raise NoGivenStateError(
            f"the {ref.name!r} stream has no complete position and attitude inside the IMU data"
        )
    k = int(np.flatnonzero(usable)[0])
    x = np.zeros(NUM_STATES)
    names = STATE_NAMES[:16]
    for i, n in enumerate(names):
        if n in ref.columns and math.isfinite(float(ref[n][k])):
            x[i] = float(ref[n][k])
    x[16] = _terrain_guess(inputs, float(t_ref[k]), x[2])
    sigma = _init_sigma(config)
    return InitialState(mode="given", t_s=float(t_ref[k]), x=x, p=np.diag(sigma**2), source=mode)


def _terrain_guess(inputs: ReplayInputs, t_s: float, pd_m: float) -> float:
    """Terrain height (up positive) under the vehicle at t_s: CG height less the first
    valid sonar range after t_s, or the ground at the CG's height when there is none."""
    s = inputs.sonar
    valid = np.flatnonzero(s.valid & (s.t_s >= t_s))
    if len(valid):
        return -pd_m - float(s.range_m[valid[0]])
    return -pd_m


def initial_state(log_: Log, inputs: ReplayInputs, config: FilterConfig) -> InitialState:
    """How the filter starts, by ``config.init.mode``: "static" alignment over the first
    ``static_duration_s``; "onboard" or "truth" state at the first sample; "auto":
    static when the data start at rest, else the onboard estimate, else the truth. When
    the onboard estimate (or the truth) gives no state — incomplete, or outside the IMU
    data — the start falls back (:func:`_fallback`) and says so (``InitialState.fallback``,
    a warning)."""
    mode = config.init.mode
    auto = mode == "auto"
    if auto:
        if _looks_static(inputs, config.init.static_duration_s):
            mode = "static"
        elif "onboard_estimate" in log_:
            mode = "onboard"
        elif "truth" in log_:
            mode = "truth"
        else:
            mode = ""
        log.info("initialisation: %s", mode or "fallback")
    if mode == "static":
        state = _static(config)
    elif not mode:
        why = "the log does not start at rest and has no onboard estimate to start from"
        state = _fallback(inputs, config, why)
    else:
        try:
            state = _given_state(log_, inputs, config, mode)
        except NoGivenStateError as exc:
            state = _fallback(inputs, config, str(exc))
    state.chosen_by_auto = auto
    return state


def _static(config: FilterConfig) -> InitialState:
    return InitialState(
        mode="static", static_duration_s=config.init.static_duration_s, source="static"
    )


# The GPS course is the heading of a vehicle flying nose first: trusted from this speed on.
GPS_HEADING_MIN_SPEED_MPS: Final = 5.0


def _fallback(inputs: ReplayInputs, config: FilterConfig, why: str) -> InitialState:
    """The start when the onboard estimate (or the truth) gives none (``why``): static
    alignment when the data start at rest; else a state from the first GPS fix while the
    vehicle moves at :data:`GPS_HEADING_MIN_SPEED_MPS` or more (heading = course over
    ground, roll and pitch from the IMU's specific force); else static alignment anyway."""
    if _looks_static(inputs, config.init.static_duration_s):
        state, how = _static(config), "static alignment (the data start at rest)"
    else:
        gps_state = _gps_velocity_state(inputs, config)
        if gps_state is not None:
            state = gps_state
            how = (
                f"the GPS velocity at {gps_state.t_s:.2f} s: heading from the course over "
                "ground (assumes the vehicle flies nose first), roll and pitch from the "
                "accelerometers"
            )
        else:
            state = _static(config)
            how = (
                "static alignment although the data do not start at rest and the GPS "
                f"never shows {GPS_HEADING_MIN_SPEED_MPS:g} m/s: expect a poor start"
            )
    state.fallback = f"{why}: initialised by {how} instead"
    log.warning("%s", state.fallback)
    return state


def _gps_velocity_state(inputs: ReplayInputs, config: FilterConfig) -> InitialState | None:
    """A start at the first GPS velocity inside the IMU span with horizontal speed ≥
    :data:`GPS_HEADING_MIN_SPEED_MPS` and a GPS position within 0.5 s of it: position the
    GPS's (antenna, lever arm below the 1σ), velocity the GPS's, yaw atan2(v_E, v_N), roll
    atan2(−f_y, −f_z) and pitch atan2(f_x, √(f_y² + f_z²)) from the mean specific force of
    the IMU samples within 0.25 s (f = −g in body axes when unaccelerated). Times are
    validity times (arrival − the configured latency). None when there is no such sample."""
    vel, pos, imu = inputs.gps_velocity, inputs.gps_position, inputs.imu
    if len(vel.t_s) == 0 or len(pos.t_s) == 0:
        return None
    t_v = vel.t_s - config.gps.velocity_latency_s
    t_p = pos.t_s - config.gps.position_latency_s
    speed = np.hypot(vel.value[0], vel.value[1])
    for k in np.flatnonzero((speed >= GPS_HEADING_MIN_SPEED_MPS) & (t_v >= imu.t_s[0])):
        j = int(np.argmin(np.abs(t_p - t_v[k])))
        near = np.abs(imu.t_s - t_v[k]) <= 0.25
        if abs(t_p[j] - t_v[k]) > 0.5 or not near.any():
            continue
        f = [float(np.mean(a[near])) for a in imu.accel]
        roll = math.atan2(-f[1], -f[2])
        pitch = math.atan2(f[0], math.hypot(f[1], f[2]))
        yaw = math.atan2(float(vel.value[1][k]), float(vel.value[0][k]))
        q = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()  # x, y, z, w
        x = np.zeros(NUM_STATES)
        x[0:3] = [float(pos.value[i][j]) for i in range(3)]
        x[3:6] = [float(vel.value[i][k]) for i in range(3)]
        x[6:10] = [q[3], q[0], q[1], q[2]]
        x[16] = _terrain_guess(inputs, float(t_v[k]), x[2])
        return InitialState(
            mode="given", t_s=float(t_v[k]), x=x, p=np.diag(_init_sigma(config) ** 2),
            source="gps_velocity",
        )  # fmt: skip
    return None


def _init_sigma(config: FilterConfig) -> F64:
    c = config.init
    return np.array(
        [c.position_sigma_m] * 3
        + [c.velocity_sigma_mps] * 3
        + [c.quat_sigma] * 4
        + [c.accel_bias_sigma_mps2] * 3
        + [c.gyro_bias_sigma_radps] * 3
        + [c.terrain_sigma_m]
    )


def _aid_series(native: kernel.NativeModule, aid: AidColumns) -> _native.AidSeries:
    """One aid source's columns as the binding's series of its layout (read in place)."""
    if isinstance(aid, RangeColumns):
        return native.RangeSeries(aid.t_s, aid.range_m, aid.valid)
    if isinstance(aid, ScalarColumns):
        return native.ScalarSeries(aid.t_s, aid.value)
    n = len(aid.t_s)  # the receiver σ is optional: the receiver may give none
    sigma = aid.sigma if all(len(s) == n for s in aid.sigma) else None
    return native.Vector3Series(aid.t_s, aid.value, sigma)


def native_inputs(native: kernel.NativeModule, inputs: ReplayInputs) -> _native.ReplayInputs:
    """The inputs the C++ ``Replayer`` of ``native`` takes: the IMU series and every aid
    source's series, by sensor id (the rows of :data:`nav_tune.aiding.AID_SOURCES`). The
    arrays are read in place where they are float64 (bool: flags) and contiguous."""
    imu = native.ImuSeries(inputs.imu.t_s, inputs.imu.accel, inputs.imu.gyro)
    aid = [_aid_series(native, inputs.aid(row.name)) for row in AID_SOURCES]
    return native.ReplayInputs(imu, aid)


def replay(
    inputs: ReplayInputs,
    config: FilterConfig,
    init: InitialState,
    progress: Callable[[int], None] | None = None,
) -> ReplayResult:
    """Run the C++ replay; ``progress(n)`` is told of every n IMU samples consumed."""
    native = kernel.native()  # once: the config and the replayer must be of one build
    replayer = native.Replayer(
        config.to_native(native),
        native_inputs(native, inputs),
        init.mode == "static",
        init.static_duration_s,
        init.t_s,
        np.asarray(init.x, dtype=np.float64),
        np.asarray(init.p, dtype=np.float64),
        config.replay.output_interval_s,
        config.replay.fusion_order == "validity",
    )
    done = False
    consumed = 0
    while not done:
        done = replayer.run(CHUNK_IMU_SAMPLES)
        if progress is not None:
            progress(replayer.imu_consumed - consumed)
        consumed = replayer.imu_consumed
    est = replayer.take_estimate()
    innovations = {}
    for row in AID_SOURCES:
        r = replayer.take_records(row.sensor_id)
        innovations[row.name] = InnovationColumns(
            sensor=row.name,
            t_s=r.t,
            valid_t_s=r.valid_t,
            status=r.status,
            nis=r.nis,
            gate_ratio=r.gate_ratio,
            innovation=r.innovation,
            s=r.s,
            r=r.r,
        )
    baro = replayer.baro_offset
    return ReplayResult(
        t0_ns=inputs.t0_ns,
        t_s=est.t,
        x=est.x,
        p_diag=est.p_diag,
        att_var=est.att_var,
        innovations=innovations,
        init_t_s=float(replayer.init_time),
        imu_samples=int(replayer.imu_propagated),
        final_p=np.asarray(replayer.final_covariance),
        source_states={
            "baro": {
                "started": float(baro.started),
                "offset_m": baro.offset_m,
                "offset_var_m2": baro.offset_var_m2,
            }
        },
    )
