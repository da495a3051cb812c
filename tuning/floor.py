"""A floor on each aid source's noise so the tuned filter's own gates keep its measurements.

The likelihood fits a white measurement noise. A real GPS's error is not white: besides its
centimetre-level jitter it wanders by decimetres over tens of seconds (multipath, the
satellite geometry changing), and the filter that best predicts the next fix follows the
GPS closely, with a σ of a few millimetres (the jitter) — the innovation likelihood's
optimum. Replayed with the user's χ² gates, that filter rejects every fix the slow error has
moved by more than a few σ, coasts on the IMU, and rejects more (on the real logs of
../shared/data: 25–54 % of the GPS positions, and 1.3 m from the onboard estimate instead of
0.03 m). The white-noise model cannot represent the slow error; the configuration has no
state for it. What the configuration can do is carry a σ large enough that the gate accepts
the flight's measurements, as the autopilots' defaults do (ArduPilot's GPS_POSNE_M 0.5 m).

So after the fit, the tuned configuration is replayed as the user's filter runs it (gates
included); an aid source whose gate rejects more than :data:`REJECTED_LIMIT` of its
measurements (and more than the input configuration's share, which says what the gate
rejects of this log anyway) gets its noise keys scaled up by :data:`STEP` in variance, step by
step, until it does not — one source per step, the one most over its limit: an over-tight
GPS velocity makes the filter reject GPS positions too, and raising both at once would
inflate the one that was right. Each floored key says so: its likelihood value and the
factor.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, Final

from nav_tune.aiding import AID_SOURCES, AidSource
from nav_tune.estimation import ACCEPTED, InitialState, ReplayInputs, gate_rejected
from nav_tune.replay import driver
from nav_tune.replay.config import FilterConfig
from nav_tune.tuning.gps_noise import SCALE_KEY
from nav_tune.tuning.parameter import Parameter

REJECTED_LIMIT: Final = 0.02  # share of a source's gated updates its gate may reject
INPUT_RATIO: Final = 1.5  # … and no more than this times the input configuration's share
STEP: Final = 2.0  # variance factor per step (σ × √2)
MAX_STEPS: Final = 16  # steps over all sources
# One source's noise is raised at most this much in variance (×4 in σ): rejections that
# persist beyond it are not the noise being too tight (a latency held at a wrong prior, a
# mount, a model the log breaks) and more inflation would only switch the sensor off. They
# are left to the validation's warning.
MAX_FACTOR: Final = 16.0


def rejected_shares(
    inputs: ReplayInputs, init: InitialState, config: FilterConfig
) -> dict[str, float]:
    """Per aid source, the share of its gated updates (accepted or rejected) the gate
    rejects in a replay with ``config`` — what the validation calls ``rejected_fraction``."""
    result = driver.replay(inputs, config.with_values({"replay.output_interval_s": 1e9}), init)
    out = {}
    for row in AID_SOURCES:
        status = result.innovations[row.name].status
        gated = int(((status == ACCEPTED) | gate_rejected(status)).sum())
        if gated:
            out[row.name] = float(gate_rejected(status).sum()) / gated
    return out


def _noise_values(row: AidSource, config: FilterConfig, factor: float) -> dict[str, Any]:
    """``row``'s noise keys scaled by ``factor`` in variance (a σ-type key by √factor); a GPS
    on the receiver's σ scales that instead (one scale for its position and velocity)."""
    values: dict[str, Any] = {}
    keys = row.noise_keys
    if row.section == "gps" and config.gps.use_receiver_sigma:
        keys = (SCALE_KEY,)
    for key in keys:
        if key == "baro.offset_drift_var_m2ps":
            continue  # the offset's drift is no measurement noise
        k = factor if "_var_" in key else math.sqrt(factor)
        v = config.get(key)
        values[key] = tuple(k * x for x in v) if isinstance(v, tuple) else k * v
    return values


@dataclass(frozen=True)
class Floors:
    """The variance factor applied to each floored aid source's noise, and the rejected shares
    (input, likelihood optimum, floored) that decided it."""

    factors: dict[str, float]
    shares: dict[str, dict[str, float]]


def gate_floor(
    inputs: ReplayInputs, init: InitialState, base: Mapping[str, float], tuned: FilterConfig
) -> tuple[FilterConfig, Floors]:
    """``tuned`` with each aid source's noise raised until the gates keep its measurements
    (see the module doc); ``base``: the input configuration's :func:`rejected_shares`."""
    fitted = current = rejected_shares(inputs, init, tuned)
    factors: dict[str, float] = {}
    config = tuned
    for _ in range(MAX_STEPS):
        excess = {
            row.name: current.get(row.name, 0.0)
            - max(REJECTED_LIMIT, INPUT_RATIO * base.get(row.name, 0.0))
            for row in AID_SOURCES
            if row.noise_keys and factors.get(row.name, 1.0) < MAX_FACTOR
        }
        if not excess:
            break
        worst = max(excess, key=lambda name: excess[name])
        if excess[worst] <= 0.0:
            break
        row = next(r for r in AID_SOURCES if r.name == worst)
        config = config.with_values(_noise_values(row, config, STEP))
        factors[worst] = factors.get(worst, 1.0) * STEP
        current = rejected_shares(inputs, init, config)
    shares = {
        name: {"input": base.get(name, 0.0), "fitted": fitted.get(name, 0.0), "floored": current.get(name, 0.0)}
        for name in factors
    }  # fmt: skip
    return config, Floors(factors, shares)


def floored_parameters(
    parameters: Mapping[str, Parameter], floored: FilterConfig, floors: Floors
) -> dict[str, Parameter]:
    """The parameters with each floored key's value from ``floored`` and a note; its interval
    (the likelihood's, of the white part) scaled with it, the likelihood's value kept in
    ``extra``."""
    out = dict(parameters)
    for row in AID_SOURCES:
        factor = floors.factors.get(row.name)
        if factor is None:
            continue
        for key, p in parameters.items():
            if key not in row.noise_keys or key == "baro.offset_drift_var_m2ps":
                continue
            k = factor if "_var_" in key else math.sqrt(factor)
            value = floored.get(key)
            values = tuple(value) if isinstance(value, tuple) else (value,)
            s = floors.shares[row.name]
            note = (
                f"floored ×{k:g}: at the likelihood's value the {row.name} gate rejected "
                f"{s['fitted']:.0%} of its measurements (the input configuration {s['input']:.0%}); "
                f"floored, {s['floored']:.0%} — the likelihood fits the white part of the error, "
                "the gate must also pass its slow part"
            )
            if row.section == "gps" and floored.gps.use_receiver_sigma:
                # _noise_values() floored the receiver's σ scale, which the tuned
                # configuration uses instead of these variances: they are as fitted.
                out[key] = replace(
                    p,
                    note="; ".join(
                        n for n in (p.note, f"{note} (applied to {SCALE_KEY}: the "
                                    "tuned configuration uses the receiver's σ, not this key)")
                        if n
                    ),
                )  # fmt: skip
                continue
            out[key] = replace(
                p,
                value=tuple(float(v) for v in values),
                ci95=tuple((lo * k, hi * k) for lo, hi in p.ci95),
                note="; ".join(n for n in (p.note, note) if n),
                extra={
                    **p.extra,
                    # A key floored before (the heading's own floor) keeps its first value.
                    "likelihood_value": p.extra.get("likelihood_value", list(p.value)),
                    "floor_factor": p.extra.get("floor_factor", 1.0) * k,
                },
            )
    return out
