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

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from nav_tune.estimation import F64, InitialState, ReplayInputs
from nav_tune.log import Log
from nav_tune.replay import driver
from nav_tune.replay.config import FIELDS, FilterConfig, ResolvedConfig, config_to_toml
from nav_tune.replay.run import resolve_for_log
from nav_tune.smoother.config import resolve_smoother_config, smoother_toml_lines
from nav_tune.summary import input_warnings
from nav_tune.tuning import likelihood as lk
from nav_tune.tuning.acls import AclsFit, acls_parameters, fit_acls
from nav_tune.tuning.allan import AllanCurve, AllanResult, analyse_imu, likelihood_priors
from nav_tune.tuning.compass import (
    AUTO,
    MOTOR_BASES,
    NONE,
    CompassFit,
    auto_reference,
    calibrate_log,
    calibrated_resolved,
    compass_curves,
)
from nav_tune.tuning.excitation import flight_excitation, unexcited_knobs
from nav_tune.tuning.floor import Floors, floored_parameters, gate_floor, rejected_shares
from nav_tune.tuning.gps_noise import (
    SCALE_KEY,
    NoiseModelChoice,
    apply_choice,
    compare_gps_noise_models,
)
from nav_tune.tuning.heading_floor import KEY as HEADING_KEY
from nav_tune.tuning.heading_floor import HeadingFloor, floored_heading, heading_floor
from nav_tune.tuning.latency import (
    GPS_LATENCY_KEYS,
    JSON_NAMES,
    LatencyResult,
    latency_result,
    smoother_latencies,
)
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.parameters import correlations, fitted_parameters, tune_json
from nav_tune.tuning.predictor import PredictorChoice, choose_predictor
from nav_tune.tuning.space import ParameterSpace, parameter_space
from nav_tune.tuning.validation import validate, validate_log
from nav_tune.tuning.xcorr import XcorrLatency, gps_latency_xcorr_replayed

Progress = Callable[[int], None]  # told of every n replays

# The shortest static stretch whose Allan deviation the tune reads (a second of samples
# each side of the −½ slope's τ range: 5 s at 100 Hz give the white noise within ±7 %).
# The bias random walk needs minutes, and shows only on stretches that long.
ALLAN_MIN_STATIC_S: Final = 5.0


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
    problem: lk.LikelihoodProblem
    xcorr: XcorrLatency | None
    allan: AllanResult
    gps_noise: NoiseModelChoice | None
    predictor: PredictorChoice  # which predictor the likelihood scored with
    floors: Floors
    acls: AclsFit  # at the tuned configuration: the third estimate of the noise
    acls_parameters: dict[str, Parameter]
    compass: CompassFit | None = None  # the compass calibration the fit started from
    # ``compass="auto"``'s decision in words (tuning.compass.auto_reference); "" otherwise.
    compass_choice: str = ""
    heading_floor: HeadingFloor | None = None  # None: too few headings to judge

    def toml(self) -> str:
        """The tuned configuration as TOML (every key; the fitted ones commented with method,
        interval and excitation; the input file's ``[smoother]`` section kept)."""
        return config_to_toml(self.tuned, self.smoother_lines)

    def diff(self) -> list[dict[str, Any]]:
        """Every key the tuning changed: ``{"key", "before", "after", "unit"}``."""
        out = []
        for spec in FIELDS:
            before = self.resolved.config.get(spec.dotted)
            after = self.tuned.config.get(spec.dotted)
            if before != after:
                out.append(
                    {"key": spec.dotted, "before": before, "after": after, "unit": spec.unit}
                )
        return out


def imu_interval_s(inputs: ReplayInputs) -> float:
    """The IMU's median sample interval, s (the rate per-sample σ refer to)."""
    t = inputs.imu.t_s
    return float(np.median(np.diff(t))) if len(t) > 1 else math.nan


def _tuned_resolved(
    resolved: ResolvedConfig, space: ParameterSpace, fit: lk.LikelihoodFit,
    parameters: Mapping[str, Parameter],
) -> ResolvedConfig:  # fmt: skip
    config = space.config(resolved.config, fit.fit.u)
    sources = dict(resolved.sources)
    for key, p in parameters.items():
        sources[key] = p.source_note()
    return ResolvedConfig(config, sources, resolved.path)


# Tune-and-calibrate rounds of run_tune(compass=…) before its final fit (its doc says why two).
COMPASS_ROUNDS: Final = 2
RATE_NOISE_KEY: Final = "gps.lever_arm_gyro_var_rad2ps"


def _with_rate_noise(resolved: ResolvedConfig, allan: AllanResult) -> ResolvedConfig:
    """``resolved`` with the GPS velocity's lever-arm rate noise modelled at the gyro's
    white-noise density N² the Allan deviation measured (the mean over the axes it found
    N on), unless the user's file set it or there is no static stretch. Without it the
    receiver's σ came out 2–4 % high on the aggressive flight with the antenna 1.3 m off
    the CG (bench/bench_tune.py), the noise of the lever-arm term taken for the
    receiver's. Not from the fitted process.quat_var_ps: coupled to the fit, R traded the
    receiver's σ against the gyro's (a compass error that pushed the gyro's σ up took the
    velocity's σ down with it)."""
    if resolved.sources.get(RATE_NOISE_KEY) not in (None, "default") or not allan.ok:
        return resolved
    density = allan.parameters["gyro_noise_density"]
    found = [v for v, e in zip(density.value, density.excited, strict=True) if e]
    if not found:
        return resolved
    n2 = float(np.mean(np.square(found)))
    sources = dict(resolved.sources)
    sources[RATE_NOISE_KEY] = (
        f"tuned: allan, the gyro's white noise N = {math.sqrt(n2):.3g} rad/s/√Hz"
    )
    return ResolvedConfig(resolved.config.with_values({RATE_NOISE_KEY: n2}), sources, resolved.path)


def _with_noise_model(tuned: ResolvedConfig, choice: NoiseModelChoice | None) -> ResolvedConfig:
    config = apply_choice(tuned.config, choice)
    if config is tuned.config or choice is None:
        return tuned
    sources = dict(tuned.sources)
    note = (
        f"tuned: the receiver's σ scaled fits better (AIC {choice.aic['receiver_sigma']:.1f} "
        f"against {choice.aic['per_axis']:.1f} for fixed variances)"
    )
    sources["gps.use_receiver_sigma"] = note
    lo, hi = choice.scale.ci95[0]
    sources[SCALE_KEY] = f"tuned: likelihood, 95 % [{lo:.6g}, {hi:.6g}]"
    return ResolvedConfig(config, sources, tuned.path)


def _floored_resolved(
    tuned: ResolvedConfig,
    floored: FilterConfig,
    parameters: Mapping[str, Parameter],
    gps_noise: NoiseModelChoice | None,
) -> ResolvedConfig:
    """``floored`` with each floored key's source note: per element its excitation and
    (floored) interval, as :meth:`Parameter.source_note` writes them, and the floor — and the
    receiver's σ scale's floor where the GPS is on it (one key for position and velocity:
    the product of the two rows' factors)."""
    sources = dict(tuned.sources)
    for key, p in parameters.items():
        if "floor_factor" in p.extra:
            sources[key] = p.source_note(f"floored ×{p.extra['floor_factor']:g} for the gate")
    before, after = tuned.config.get(SCALE_KEY), floored.get(SCALE_KEY)
    if gps_noise is not None and floored.gps.use_receiver_sigma and after != before:
        ratio = float(after) / float(before)
        lo, hi = gps_noise.scale.ci95[0]
        sources[SCALE_KEY] = (
            f"tuned: likelihood, 95 % [{lo * ratio:.6g}, {hi * ratio:.6g}], floored "
            f"×{ratio * ratio:.3g} in variance for the GPS gates"
        )
    return ResolvedConfig(floored, sources, tuned.path)


def _predictor_warnings(predictor: PredictorChoice) -> list[str]:
    if not predictor.reason:
        return []
    return [
        f"magnetometer: {predictor.reason}. The fit scored with the flight filter's "
        "heading-only gain instead, which overstates the process noise (tuning.predictor)"
    ]


def _noise_model_warnings(choice: NoiseModelChoice | None) -> list[str]:
    if choice is None or choice.chosen != "receiver_sigma":
        return []
    return [
        f"GPS noise: the receiver's own σ scaled by {choice.scale.value[0]:.3g} fits the log "
        "better than fixed variances; the tuned configuration uses it (gps.use_receiver_sigma)"
    ]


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


# The validation's warnings. A tuned configuration whose replay (gated as the user's
# filter gates) rejects a far larger share of a sensor's measurements than the input's did
# was fitted to the measurements the fit kept, not to the flight: on the real logs of
# ../shared/data the GPS position σ comes out at 4–8 mm and the tuned replay rejects 25 %
# (PX4 SITL) to 54 % (ArduCopter forum log) of the GPS positions, with the error against
# the onboard estimate 0.03 → 1.3 m. Said, not hidden: the values are still reported.
REJECTION_WARN_FRACTION: Final = 0.05  # rejected share of a sensor's scored updates
REJECTION_WARN_RATIO: Final = 2.0  # … and this many times the input configuration's
ONBOARD_WARN_RATIO: Final = 2.0  # error against the onboard estimate, tuned/input
ONBOARD_WARN_MIN_M: Final = 0.1  # … and at least this far from it (position)
ONBOARD_WARN_MIN_DEG: Final = 1.0  # … (attitude: the PX4 SITL log sample_px4_events.ulg,
# whose tuned heading σ of 1° tilted the flight filter by 3°, 0.21° → 3.0° from EKF2)


def _validation_warnings(validation: Mapping[str, Any]) -> list[str]:
    """What the side-by-side replays say the tuned configuration does worse (see above)."""
    out = []
    for name, v in validation.items():
        where = "this log" if name == "log" else name
        before, after = v["before"], v["after"]
        for sensor, a in after["sensors"].items():
            fa = float(a["rejected_fraction"])
            fb = float(before["sensors"].get(sensor, {}).get("rejected_fraction", 0.0))
            if fa > REJECTION_WARN_FRACTION and fa > REJECTION_WARN_RATIO * fb:
                out.append(
                    f"{where}: the tuned configuration's gates reject {a['rejected']} "
                    f"{sensor} measurements ({fa:.0%}; the input configuration's {fb:.0%}): "
                    "its noise is tighter than this flight's errors — replay it before use"
                )
        for figure, unit, least in (
            ("position_rms_m", "m", ONBOARD_WARN_MIN_M),
            ("attitude_rms_deg", "°", ONBOARD_WARN_MIN_DEG),
        ):
            b_err = before.get("vs_onboard", {}).get(figure)
            a_err = after.get("vs_onboard", {}).get(figure)
            if b_err is None or a_err is None:
                continue
            if a_err > ONBOARD_WARN_RATIO * b_err and a_err > least:
                space = "" if unit == "°" else " "
                out.append(
                    f"{where}: the tuned replay's {figure.split('_')[0]} is {a_err:.3g}{space}"
                    f"{unit} RMS from the onboard estimate, the input configuration's "
                    f"{b_err:.3g}{space}{unit}"
                )
    return out


PRE_FIT_ITERATIONS: Final = 4


def _input_validation(
    log: Log, config: FilterConfig, inputs: ReplayInputs, init: InitialState,
    calibration: CompassFit | None,
) -> dict[str, Any]:  # fmt: skip
    """The input configuration's replay (the validation's "before"): of the tune's own inputs,
    or, when a compass calibration changed the magnetometer's readings, of the input's."""
    if calibration is None:
        return validate(log, inputs, init, config)
    raw = driver.replay_inputs(log, config)
    return validate(log, raw, driver.initial_state(log, raw, config), config)


def for_other_log(config: FilterConfig, resolved: ResolvedConfig, other: Log) -> FilterConfig:
    """``config`` (resolved for one log as ``resolved``) for a replay of ``other``: with
    ``other``'s own highest-rate usable IMU stream unless the file named one. The stream the
    first log chose need not exist in another, nor be its best."""
    if resolved.sources.get("replay.imu_stream") == "file":
        return config
    choice = driver.choose_imu_stream(other)
    return config if choice is None else config.with_values({"replay.imu_stream": choice.stream})


# What a compass calibration fits into the configuration, but for the latency (which the
# tune's likelihood refits from the calibration's).
_CALIBRATION_KEYS: Final = (
    "mag.hard_iron_t", "mag.soft_iron", "mag.declination_rad",
    *(basis.key for basis in MOTOR_BASES.values()),
)  # fmt: skip


def _recalibrated(
    log: Log, tuned: ResolvedConfig, input_cfg: FilterConfig, reference: str
) -> tuple[ResolvedConfig, CompassFit]:
    """The compass calibrated once more, at the tuned configuration, into it.

    The first calibration's reference took its heading from GPS against the IMU at the GPS
    timing and antenna a tune with the uncalibrated compass found; the tune's are closer
    (on nav-tune demo's flight, seed 1: the declination −3.02° the first time and −2.39°
    the second, truth −2.48°; the hard iron then within 0.1 µT). It starts from the
    input's compass calibration, so that its "before" is the user's; the magnetometer
    latency stays the tune's."""
    start = tuned.config.with_values({k: input_cfg.get(k) for k in _CALIBRATION_KEYS})
    fit = calibrate_log(log, ResolvedConfig(start, tuned.sources, tuned.path), reference)
    return calibrated_resolved(tuned, fit, keep=("mag.latency_s",)), fit


def global_start(
    problem: lk.LikelihoodProblem, held: Mapping[int, str]
) -> tuple[F64, list[int], XcorrLatency | None]:
    """Where the likelihood fit starts: every knob but the latencies fitted a few steps at
    the configured latencies (the lever arms above all: an antenna 1 m off hides any
    latency), then the GPS latencies from the cross-correlation of GPS and IMU at that
    configuration (:mod:`nav_tune.tuning.xcorr`: a global search over 0–300 ms that does
    not depend on the configured latencies). Returns the start, the latency knobs the
    cross-correlation placed (the likelihood's own grid searches the rest), and its result
    (None when θ has no GPS latency)."""
    space = problem.space
    u = space.prior_u()
    others = [i for i, k in enumerate(space.knobs) if k.kind != "latency" and i not in held]
    if others:
        u = lk.fisher_scoring(problem, u, others, max_iterations=PRE_FIT_ITERATIONS).u
    keys = {k.key: i for i, k in enumerate(space.knobs) if k.kind == "latency" and i not in held}
    if not any(key in keys for key in GPS_LATENCY_KEYS):
        return u, [], None
    config = space.config(problem.base_config, u)
    xcorr = gps_latency_xcorr_replayed(problem.all_inputs, config, problem.init)
    searched = []
    for p in (xcorr.position, xcorr.velocity):
        i = keys.get(p.key)
        if i is not None and p.excited[0]:
            u[i] = space.knobs[i].to_u(p.value[0])
            searched.append(i)
    return u, searched, xcorr


@dataclass(frozen=True)
class _FitSetup:
    """What every likelihood fit of one tune shares: the replay's inputs and start, the
    measured priors, the input configuration's rejected shares (the gate floor's base)."""

    inputs: ReplayInputs
    init: InitialState
    priors: Mapping[str, Any]
    input_shares: Mapping[str, float]
    workers: int | None
    progress: Progress | None


@dataclass
class _Fitted:
    """One likelihood fit of θ and what follows from it: the predictor, the parameters, the
    GPS noise model and the gate floor, and the tuned configuration they give."""

    space: ParameterSpace
    problem: lk.LikelihoodProblem
    fit: lk.LikelihoodFit
    predictor: PredictorChoice
    parameters: dict[str, Parameter]
    tuned: ResolvedConfig
    gps_noise: NoiseModelChoice | None
    floors: Floors
    xcorr: XcorrLatency | None


def _fit(
    setup: _FitSetup, start: ResolvedConfig, exclude: Sequence[str], *,
    previous: _Fitted | None = None, given: Mapping[str, Parameter] | None = None,
) -> _Fitted:  # fmt: skip
    """θ fitted from ``start``'s configuration (``exclude``: keys left out of θ), the GPS
    noise model chosen and the gates floored. ``previous``: a fit of a larger θ to start
    from (its values, its latencies placed: no second global search); ``given``: parameters
    of keys θ leaves out, reported as they are (their values are ``start``'s)."""
    cfg, inputs, init = start.config, setup.inputs, setup.init
    space = parameter_space(cfg, inputs, exclude=exclude, priors=setup.priors)
    problem = lk.LikelihoodProblem(
        inputs, init, cfg, space, workers=setup.workers, progress=setup.progress
    )
    held = unexcited_knobs(space, flight_excitation(inputs))
    if previous is None:
        u0, searched, xcorr = global_start(problem, held)
    else:
        first = previous.space
        u0 = np.array([previous.fit.fit.u[first.index(name)] for name in space.names])
        searched = [i for i, k in enumerate(space.knobs) if k.kind == "latency"]
        xcorr = previous.xcorr
        problem.replays = previous.fit.replays
    fit = lk.fit_likelihood(problem, u0, searched=searched, held=held)
    predictor = choose_predictor(problem, fit)
    problem, fit = predictor.problem, predictor.fit
    parameters = {**fitted_parameters(space, fit, cfg), **(given or {})}
    tuned = _tuned_resolved(start, space, fit, parameters)
    gps_noise = compare_gps_noise_models(
        inputs, init, tuned.config, workers=setup.workers, scoring=predictor.scoring_values
    )
    tuned = _with_noise_model(tuned, gps_noise)
    floored, floors = gate_floor(inputs, init, setup.input_shares, tuned.config)
    parameters = floored_parameters(parameters, floored, floors)
    tuned = _floored_resolved(tuned, floored, parameters, gps_noise)
    for key in given or {}:  # a floor of its own (the heading's): said in its source
        factor = parameters[key].extra.get("floor_factor", 1.0)
        tuned.sources[key] = f"tuned: likelihood, floored ×{factor:.3g} for its slow error"
    return _Fitted(space, problem, fit, predictor, parameters, tuned, gps_noise, floors, xcorr)


def run_tune(
    log: Log,
    config_path: Path | None = None,
    *,
    validate_logs: Sequence[tuple[str, Log]] = (),
    progress: Progress | None = None,
    workers: int | None = None,
    exclude: Sequence[str] = (),
    validation_enabled: bool = True,
    compass: str | None = None,
    start_from: ResolvedConfig | None = None,
) -> TuneOutcome:
    """Tune ``log`` (see the module doc); ``progress(n)`` is told of every n replays.
    ``start_from``: the configuration the fit starts from instead of ``config_path``'s
    (which stays the input: the validation's "before"); the compass rounds use it.

    ``compass``: also calibrate the compass (:mod:`nav_tune.tuning.compass`) against that
    reference attitude (one of its ``REFERENCES``; None or ``"none"``: keep the
    configuration's; ``"auto"``: decide from the log, :func:`~nav_tune.tuning.compass.auto_reference`). The
    reference's heading comes from GPS against the IMU, which needs the GPS latencies and
    lever arm right (left at 0 against 51 and 124 ms, they turned the smoother's heading by
    2–10° on the aggressive flight), so a first tune without the calibration gives them; the calibration is fitted at its configuration,
    and the tune is repeated from the input configuration with the calibration in it (the
    magnetometer's noise and latency then fitted to calibrated readings), and the compass
    is calibrated once more at the tuned configuration (:func:`_recalibrated`).

    That round is made twice before the final tune: the first calibration's reference is
    smoothed at the noise a tune with the uncalibrated compass found, and what that
    calibration left (on nav-tune demo's flight, seed 1: the hard iron 0.1 µT off, a
    heading error of 0.2–0.3° that turns with the heading) the final fit let the gyro's
    noise follow: its σ came out 14.6 mrad/s [12.1, 17.7] against the simulator's 10.
    Started from the calibration of a second round, the same fit gives 10.5 [9.4, 11.8]
    (the magnetometer latency 14.7 ms [13.9, 15.5] against 15.5). Three tunes' time and
    three smoothings."""
    start = time.perf_counter()
    resolved = resolve_for_log(log, config_path)
    input_cfg = resolved.config
    calibration = None
    start_resolved = resolved if start_from is None else start_from
    compass_choice = ""
    if compass == AUTO:
        compass, compass_choice = auto_reference(log, start_resolved)
    elif compass == NONE:
        compass = None
    if compass is not None:
        begin: ResolvedConfig | None = None  # the first round: from the input
        for _ in range(COMPASS_ROUNDS):
            earlier = run_tune(
                log, config_path, progress=progress, workers=workers, exclude=exclude,
                validation_enabled=False, start_from=begin,
            )  # fmt: skip
            calibration = calibrate_log(log, earlier.tuned, compass)
            begin = calibrated_resolved(start_resolved, calibration)
        start_resolved = begin or start_resolved
    cfg = start_resolved.config
    inputs = driver.replay_inputs(log, cfg, resolved.sources)
    init = driver.initial_state(log, inputs, cfg)
    # The IMU's own noise, from its longest static stretch, is the prior of the process
    # noise (allan.likelihood_priors says why); without one, the configuration's.
    allan = analyse_imu(inputs.imu, process=cfg.process, min_duration_s=ALLAN_MIN_STATIC_S)
    start_resolved = _with_rate_noise(start_resolved, allan)
    cfg = start_resolved.config
    # The input configuration's replay: the validation's "before", and the floor's measure
    # of what the gates reject of this log anyway (one replay for both).
    before = (
        _input_validation(log, input_cfg, inputs, init, calibration) if validation_enabled else None
    )
    input_shares = (
        {name: s["rejected_fraction"] for name, s in before["sensors"].items()}
        if before is not None
        else rejected_shares(inputs, init, cfg)
    )
    setup = _FitSetup(
        inputs, init, likelihood_priors(allan, cfg.process), input_shares, workers, progress
    )
    fitted = _fit(setup, start_resolved, exclude)
    # The compass's heading noise floored for its slow error, and θ fitted again with it
    # held: the first fit's other knobs had made up for a compass trusted too much.
    # (A heading variance θ does not hold, or the flight did not excite, stays the user's.)
    fitted_heading = fitted.parameters.get(HEADING_KEY)
    heading = heading_floor(inputs, init, fitted.tuned.config)
    if (
        heading is not None
        and heading.factor > 1.0
        and fitted_heading
        and all(fitted_heading.excited)
    ):
        floored = floored_heading(fitted_heading, heading)
        again = start_resolved.config.with_values({HEADING_KEY: floored.value[0]})
        fitted = _fit(
            setup, dataclasses.replace(start_resolved, config=again), [*exclude, HEADING_KEY],
            previous=fitted, given={HEADING_KEY: floored},
        )  # fmt: skip
    space, problem, fit, predictor = fitted.space, fitted.problem, fitted.fit, fitted.predictor
    parameters, tuned, gps_noise, floors = (
        fitted.parameters, fitted.tuned, fitted.gps_noise, fitted.floors
    )  # fmt: skip
    xcorr = fitted.xcorr
    if compass is not None:
        tuned, calibration = _recalibrated(log, tuned, input_cfg, compass)
        # The readings as the new calibration corrects them, for what replays the tuned
        # configuration below (the fit's own problem keeps its inputs).
        inputs = driver.replay_inputs(log, tuned.config, resolved.sources)
        init = driver.initial_state(log, inputs, tuned.config)
    # The autocovariance least squares again, at the tuned configuration: the third estimate
    # of the noise. Its scales θ near 1 say the innovations agree with the tuned noise.
    acls_tuned = fit_acls(inputs, tuned.config, init)
    if progress is not None:
        progress(1)
    validation: dict[str, Any] = {}
    if before is not None:
        validation["log"] = {
            "before": before,
            "after": validate(log, inputs, init, tuned.config),
        }
    for name, other in validate_logs:
        validation[name] = {
            "before": validate_log(other, for_other_log(input_cfg, resolved, other)),
            "after": validate_log(other, for_other_log(tuned.config, resolved, other)),
        }
    smoother_lines = list(smoother_toml_lines(resolve_smoother_config(config_path)))
    return TuneOutcome(
        resolved=resolved,
        tuned=tuned,
        space=space,
        fit=fit,
        parameters=parameters,
        validation=validation,
        # What the inputs lack (an IMU too slow to integrate, no GPS) weakens a tuning as
        # much as a replay: the replay's warnings, said here too (they were not: a 2.6 Hz
        # IMU log tuned to a 0.12 s magnetometer latency with a ±0.1 ms interval).
        warnings=[
            *input_warnings(inputs, log=False),
            *_warnings(parameters, fit),
            *_noise_model_warnings(gps_noise),
            *_predictor_warnings(predictor),
            *_validation_warnings(validation),
        ],
        inputs=inputs,
        init=init,
        wall_s=time.perf_counter() - start,
        smoother_lines=smoother_lines,
        problem=problem,
        xcorr=xcorr,
        allan=allan,
        gps_noise=gps_noise,
        predictor=predictor,
        floors=floors,
        acls=acls_tuned,
        # Priors: the likelihood's (the Allan noise where measured).
        compass=calibration,
        compass_choice=compass_choice,
        heading_floor=heading,
        acls_parameters=acls_parameters(
            acls_tuned,
            tuned.config,
            space.config(cfg, space.prior_u()),
            where="the tuned configuration",
        ),
    )


# The groups of tune_summary (and of the tune.json sidecar, nav-tune tune's -o) that are
# not fitted parameters.
NOT_PARAMETERS: Final = (
    "validation",
    "warnings",
    "changed",
    "fit",
    "log",
    "output",
    "allan",
    "acls",
    "gps_noise_model",
    "predictor",
    "compass",
    "compass_choice",
    "noise_floors",
    "heading_floor",
    "exports",
    "curves",
)


def tune_summary(outcome: TuneOutcome) -> dict[str, Any]:
    """``nav-tune tune --json``: the parameters under their interface names, the validation,
    the warnings, the changed keys and how the fit went."""
    f = outcome.fit
    allan = outcome.allan
    return {
        **tune_json(outcome.parameters, imu_interval_s(outcome.inputs)),
        # The IMU's own noise from the Allan deviation of its longest static stretch, beside
        # the likelihood's process noise (which also absorbs what the filter's model gets
        # wrong, so it is the larger on an agile flight).
        "allan": (
            {name: p.to_json() for name, p in allan.parameters.items()}
            if allan.ok
            else {"reason": allan.reason}
        ),
        # The noise by autocovariance least squares (tuning.acls) at the tuned configuration,
        # by configuration key: a third estimate beside the likelihood's and the Allan's.
        "acls": {key: p.to_json() for key, p in outcome.acls_parameters.items()},
        "gps_noise_model": outcome.gps_noise.to_json() if outcome.gps_noise else None,
        # The predictor the likelihood scored with (tuning.predictor): the flight filter's
        # heading-only magnetometer gain or the optimal gain, by −log L on the same data.
        "predictor": outcome.predictor.to_json(),
        # The compass calibration (tuning.compass) the fit started from, when asked for.
        "compass": outcome.compass.to_json() if outcome.compass is not None else None,
        # What --compass auto decided, and why ("" when the reference was given).
        "compass_choice": outcome.compass_choice,
        "noise_floors": {
            name: {"variance_factor": f, "rejected": outcome.floors.shares[name]}
            for name, f in outcome.floors.factors.items()
        },
        # The magnetometer heading noise's floor for its slow error (tuning.heading_floor).
        "heading_floor": outcome.heading_floor.to_json() if outcome.heading_floor else None,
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


def sidecar_path(toml: Path) -> Path:
    """The tune result beside a tuned TOML: ``T.toml`` → ``T.tune.json`` (what ``nav-tune
    tune -o T.toml`` writes and ``nav-tune report --tuned T.toml`` reads)."""
    return toml.with_name(f"{toml.stem}.tune.json")


def tune_curves(outcome: TuneOutcome) -> dict[str, Any]:
    """The curves the report plots, for the sidecar beside :func:`tune_summary`.

    ``latency_profiles``: by ``--json`` latency name, the likelihood profile of each GPS
    latency θ holds (:func:`nav_tune.tuning.latency.profile`: one replay per grid point, 25
    a latency, against the tune's thousands) — ``grid_s``, ``rise``, ``ci95`` — with the
    likelihood's and the cross-correlation's estimates (``methods``; the smoother's is
    ``nav-tune latency``'s, a smoothing more); ``allan``: the six Allan deviation curves of
    the IMU's longest static stretch (computed by the tune already; empty without one) and
    ``allan_segment_s`` that stretch (s from the log start; None without one); ``compass``:
    the compass calibration's curves (:func:`~nav_tune.tuning.compass.compass_curves`; None
    without a calibration)."""
    latency = latency_result(
        outcome.parameters, outcome.problem, outcome.fit.fit, xcorr=outcome.xcorr
    )
    profiles = {}
    for key, prof in latency.profiles.items():
        profiles[JSON_NAMES[key]] = {
            "grid_s": list(prof.grid_s),
            "rise": list(prof.rise),
            "ci95": list(prof.ci95),
            "methods": {
                method: found[key].to_json() for method, found in latency.methods.items()
                if key in found
            },
        }  # fmt: skip
    allan = [_allan_curve(c) for c in outcome.allan.curves]
    segment = outcome.allan.segment
    return {
        "latency_profiles": profiles,
        "allan": allan,
        "allan_segment_s": [segment.t0_s, segment.t1_s] if segment is not None else None,
        "compass": compass_curves(outcome.compass) if outcome.compass is not None else None,
    }


def _allan_curve(c: AllanCurve) -> dict[str, Any]:
    return {
        "sensor": c.sensor, "axis": c.axis, "unit": c.unit, "tau_s": c.tau_s.tolist(),
        "adev": c.adev.tolist(), "lo": c.lo.tolist(), "hi": c.hi.tolist(),
        "white_fit_s": c.white_fit_s, "walk_fit_s": c.walk_fit_s,
    }  # fmt: skip


def run_latency(
    log: Log,
    config_path: Path | None = None,
    *,
    progress: Progress | None = None,
    workers: int | None = None,
    smoother: bool = True,
) -> tuple[TuneOutcome, LatencyResult]:
    """The GPS latencies three ways (:mod:`nav_tune.tuning.latency`): the likelihood fit of
    θ (as :func:`run_tune`, without the validation), the cross-correlation at the tuned
    configuration, and (``smoother``) the smoother's time offsets started from the
    likelihood's latencies."""
    outcome = run_tune(
        log, config_path, progress=progress, workers=workers, validation_enabled=False
    )
    tuned = outcome.tuned.config
    xcorr = gps_latency_xcorr_replayed(outcome.inputs, tuned, outcome.init, iterations=1)
    xcorr = _with_input_priors(xcorr, outcome.resolved)
    smoothed = (
        smoother_latencies(log, outcome.tuned, resolve_smoother_config(config_path).config)
        if smoother
        else None
    )
    result = latency_result(
        outcome.parameters, outcome.problem, outcome.fit.fit, xcorr=xcorr, smoother=smoothed
    )
    return outcome, result


def _with_input_priors(xcorr: XcorrLatency, resolved: ResolvedConfig) -> XcorrLatency:
    """The cross-correlation's parameters with the input configuration's latencies as their
    priors (it ran at the tuned configuration, whose latencies it would report)."""

    def fix(p: Parameter) -> Parameter:
        return dataclasses.replace(p, prior=(float(resolved.config.get(p.key)),))

    return dataclasses.replace(xcorr, position=fix(xcorr.position), velocity=fix(xcorr.velocity))
