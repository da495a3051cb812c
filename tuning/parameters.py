"""From a fit to what the user reads: parameters by configuration key, and the ``--json`` names.

:func:`fitted_parameters` turns the likelihood fit (internal coordinates, per knob) into one
:class:`~nav_tune.tuning.parameter.Parameter` per configuration key, in the key's unit, with
its interval mapped through the knob's transform (a log-variance interval becomes an
asymmetric variance interval). :func:`tune_json` regroups them under the names ``nav-tune
tune --json`` promises (an interface: keep them): σ per sample at the sensor's own rate,
vectors per axis.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from nav_tune.aiding import AID_SOURCES
from nav_tune.estimation import F64
from nav_tune.replay.config import FilterConfig
from nav_tune.tuning.likelihood import Z95, LikelihoodFit
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.space import IMU_SOURCE, Knob, ParameterSpace, knobs_by_key

# What would excite a parameter the flight did not, by kind of key (the note of an
# unexcited parameter; the report shows it).
# (The latency and mounting knobs the flight's motion did not excite carry the manoeuvre
# nav_tune.tuning.excitation names; these are for knobs whose information fell short.)
EXCITATION_HINT: Final = {
    "latency": "the flight's innovations carry too little information on this latency",
    "mount": "the flight's innovations carry too little information on this mounting axis",
    "noise": "more updates of the sensor (a longer flight) pin its noise down",
    "process": "a longer flight with manoeuvres pins the process noise down",
}
NOT_FITTED_AXIS: Final = (
    "a range sensor's offset along its own axis is not fitted: the terrain height absorbs it"
)


def fitted_parameters(
    space: ParameterSpace, fit: LikelihoodFit, config: FilterConfig
) -> dict[str, Parameter]:
    """One parameter per configuration key of θ (method ``likelihood``; an element the
    flight did not excite holds its prior value), by dotted key. A vector key has all
    three axes: one θ does not fit (a range sensor's axial offset) keeps ``config``'s
    value, with no interval, as not excited."""
    out: dict[str, Parameter] = {}
    f = fit.fit
    sigma = np.sqrt(np.diag(f.covariance))
    for key, idx in knobs_by_key(space).items():
        knobs = [space.knobs[i] for i in idx]
        axes = {k.index: i for k, i in zip(knobs, idx, strict=True)}
        given = config.get(key)
        n = len(given) if isinstance(given, tuple) else 1
        values, cis, excited, priors, notes = [], [], [], [], []
        for axis in range(n):
            i = axes.get(axis if isinstance(given, tuple) else None)
            if i is None:  # an axis θ leaves alone
                v = float(given[axis])
                values.append(v)
                cis.append((math.nan, math.nan))
                excited.append(False)
                priors.append(v)
                notes.append(NOT_FITTED_AXIS)
                continue
            knob = space.knobs[i]
            u = float(f.u[i])
            lo, hi = u - Z95 * float(sigma[i]), u + Z95 * float(sigma[i])
            values.append(knob.from_u(u))
            cis.append(_natural_interval(knob.transform, knob.from_u, lo, hi, knob.kind))
            excited.append(bool(fit.excited[i]))
            priors.append(knob.prior)
            if knob.measured_prior is not None:
                notes.append(knob.measured_prior.note)
            if i in fit.held:
                notes.append(fit.held[i])
            elif not fit.excited[i]:
                notes.append(EXCITATION_HINT[knob.kind])
        out[key] = Parameter(
            name=key.split(".", 1)[1],
            key=key,
            unit=knobs[0].unit,
            value=tuple(values),
            ci95=tuple(cis),
            excited=tuple(excited),
            method=_method(knobs, excited),
            prior=tuple(priors),
            note="; ".join(dict.fromkeys(notes)),
        )
    return out


def _method(knobs: list[Knob], excited: list[bool]) -> str:
    """``likelihood``, or the measured priors' method (``allan``) when the flight excited
    no element of the key and every knob's prior was measured: the value is then that
    measurement's, not the fit's."""
    methods = [k.measured_prior.method for k in knobs if k.measured_prior is not None]
    if len(methods) == len(knobs) and len(set(methods)) == 1 and not any(excited):
        return methods[0]
    return "likelihood"


def _natural_interval(
    transform: str, from_u: Callable[[float], float], lo: float, hi: float, kind: str
) -> tuple[float, float]:
    a, b = from_u(lo), from_u(hi)
    if transform == "linear" and kind == "latency":
        a = max(a, 0.0)  # a latency is not negative
    return (a, b)


# --- the --json names -------------------------------------------------------------------------


@dataclass(frozen=True)
class _Shown:
    """How a configuration key is shown in ``--json``: group, name, value map (monotonic,
    so the interval maps with it) and unit."""

    group: str
    name: str
    convert: Callable[[float], float]
    unit: str


def _sqrt(x: float) -> float:
    return math.sqrt(max(x, 0.0))


def _per_sample(dt_s: float, factor: float) -> Callable[[float], float]:
    """A continuous-time density q → the per-sample σ at interval dt: √(factor·q/dt)."""
    return lambda q: math.sqrt(max(factor * q / dt_s, 0.0))


def _shown(key: str, unit: str, imu_dt_s: float) -> _Shown:
    """The ``--json`` form of ``key``: the IMU's keys as the issue names them (σ per sample
    at the IMU's rate: the process noise is σ²·dt per axis for the velocity, (σ_gyro/2)²·dt
    per quaternion element), variances as σ (``…_var_m2`` → ``…_sigma_m``), a range
    sensor's ``sigma0_m`` as ``sigma_m``, the GPS antenna as ``lever_arm_m``."""
    imu = {
        "process.accel_var_m2ps3": _Shown(IMU_SOURCE, "accel_sigma_mps2", _per_sample(imu_dt_s, 1.0), "m/s²"),
        "process.quat_var_ps": _Shown(IMU_SOURCE, "gyro_sigma_radps", _per_sample(imu_dt_s, 4.0), "rad/s"),
        "process.accel_bias_var_m2ps5": _Shown(IMU_SOURCE, "accel_bias_rw", _sqrt, "(m/s²)/√s"),
        "process.gyro_bias_var_rad2ps3": _Shown(IMU_SOURCE, "gyro_bias_rw", _sqrt, "(rad/s)/√s"),
        "filter.imu_position_m": _Shown(IMU_SOURCE, "position_m", float, "m"),
    }  # fmt: skip
    if key in imu:
        return imu[key]
    section, name = key.split(".", 1)
    if name == "antenna_position_m":
        return _Shown(section, "lever_arm_m", float, unit)
    if name == "sigma0_m":
        return _Shown(section, "sigma_m", float, unit)
    if "_var_" in name:
        stem, suffix = name.split("_var_", 1)
        sigma_suffix = {"m2": "m", "m2ps2": "mps", "rad2": "rad", "m2ps": "m_per_rts"}.get(suffix)
        if sigma_suffix is not None:
            return _Shown(section, f"{stem}_sigma_{sigma_suffix}", _sqrt, _sqrt_unit(unit))
    return _Shown(section, name, float, unit)


def _sqrt_unit(unit: str) -> str:
    return {"m²": "m", "(m/s)²": "m/s", "rad²": "rad", "m²/s": "m/√s"}.get(unit, f"√({unit})")


def shown_parameter(p: Parameter, imu_dt_s: float) -> tuple[str, str, Parameter]:
    """``p`` as ``--json`` shows it: (group, name, the parameter in the shown unit)."""
    s = _shown(p.key, p.unit, imu_dt_s)
    return (
        s.group,
        s.name,
        Parameter(
            name=s.name,
            key=p.key,
            unit=s.unit,
            value=tuple(s.convert(v) for v in p.value),
            ci95=tuple((s.convert(lo), s.convert(hi)) for lo, hi in p.ci95),
            excited=p.excited,
            method=p.method,
            prior=tuple(s.convert(v) for v in p.prior),
            note=p.note,
        ),
    )


def tune_json(parameters: Mapping[str, Parameter], imu_dt_s: float) -> dict[str, Any]:
    """The parameters grouped as ``nav-tune tune --json`` gives them: ``{group: {name:
    {value, ci95, excited, method, …}}}``, groups in the aid-source table's order, then
    ``imu``."""
    groups: dict[str, dict[str, Any]] = {row.section: {} for row in AID_SOURCES}
    groups[IMU_SOURCE] = {}
    for p in parameters.values():
        group, name, shown = shown_parameter(p, imu_dt_s)
        groups.setdefault(group, {})[name] = shown.to_json()
    return {g: v for g, v in groups.items() if v}


def correlations(
    space: ParameterSpace, covariance: F64, threshold: float = 0.7
) -> list[dict[str, Any]]:
    """The pairs of knobs whose estimates correlate more than ``threshold`` (|ρ|)."""
    s = np.sqrt(np.diag(covariance))
    out = []
    n = len(space)
    for i in range(n):
        for j in range(i + 1, n):
            if s[i] > 0 and s[j] > 0:
                rho = float(covariance[i, j] / (s[i] * s[j]))
                if abs(rho) > threshold:
                    out.append({"a": space.knobs[i].name, "b": space.knobs[j].name, "rho": rho})
    return sorted(out, key=lambda c: -abs(c["rho"]))
