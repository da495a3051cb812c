"""The parameter vector θ that tuning fits, derived from the aid-source table and the schema.

One :class:`Knob` is one scalar coordinate of θ: one configuration key, or one axis of a
vector key. The knobs are not listed here by sensor: :func:`parameter_space` walks the rows
of :data:`nav_tune.aiding.AID_SOURCES` (each row names its latency, noise and mounting keys)
for every aid source the log has data for and the configuration enables, and adds the IMU's
own keys (:data:`IMU_KEYS`: process noise and the IMU's position). A new sensor's row brings
its parameters into tuning with it.

Each knob is fitted in an internal coordinate ``u`` in which a Gaussian prior and a
finite-difference step make sense:

* a variance or a standard deviation (every noise key): ``u = ln(value)`` — positive by
  construction, and a step of ``u`` is a relative change;
* a latency, s, or a position, m: ``u = value``.

The prior of a knob is centred on the input configuration's value, with the 1σ of
:data:`PRIOR_SIGMA` in ``u``: wide enough that any flight that carries information moves it,
narrow enough that an unexcited knob stays where the user had it (the likelihood's
curvature, not the prior, decides "excited": :mod:`nav_tune.tuning.likelihood`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any, Final, Literal

import numpy as np

from nav_tune.aiding import AID_SOURCES, AidSource
from nav_tune.estimation import F64, ReplayInputs
from nav_tune.replay.config import SPECS, FilterConfig

Transform = Literal["log", "linear"]
Kind = Literal["noise", "latency", "mount", "process"]

# The IMU's keys that tuning fits (the IMU is no aid source: it drives the prediction).
IMU_KEYS: Final[tuple[tuple[str, Kind], ...]] = (
    ("process.accel_var_m2ps3", "process"),
    ("process.quat_var_ps", "process"),
    ("process.accel_bias_var_m2ps5", "process"),
    ("process.gyro_bias_var_rad2ps3", "process"),
)
# The IMU's position about the CG is not fitted with the other mounts by default: a
# kinematic filter cannot see where the CG is. Moving the CG by d moves every mount
# (IMU, GPS antenna, altimeters) by −d and the estimated trajectory by R·d, and the
# measurements do not change — only the mounts' differences are observable. The IMU's
# position is held as configured (the frame's origin is a definition), the aid sources'
# mounts are fitted relative to it; ``parameter_space(..., only=…)`` can still fit it
# when the others are held.
IMU_POSITION_KEY: Final = "filter.imu_position_m"
IMU_SOURCE: Final = "imu"

# Prior 1σ in the internal coordinate, by kind of key: a factor e^2.3 = 10 on a variance
# (≈ 3 on a σ), 0.1 s on a latency, 0.5 m on a mounting position.
PRIOR_SIGMA: Final[dict[Kind, float]] = {
    "noise": 2.3,
    "process": 2.3,
    "latency": 0.1,
    "mount": 0.5,
}
# Finite-difference step in the internal coordinate (the sensitivities of the Fisher
# scoring): a 5 % change of a variance, 5 ms of latency (more than the flat stretch below
# one IMU period, where the filter fuses at its newest state), 1 cm of mounting.
FD_STEP: Final[dict[Kind, float]] = {
    "noise": 0.05,
    "process": 0.05,
    "latency": 0.005,
    "mount": 0.01,
}
# Where a knob may go (natural units): latencies over what EKF2_GPS_DELAY allows and more,
# positions within a large airframe, variances over any sensor's.
LATENCY_RANGE_S: Final = (0.0, 0.5)
MOUNT_RANGE_M: Final = (-5.0, 5.0)
LOG_RANGE: Final = (math.log(1e-16), math.log(1e6))


@dataclass(frozen=True)
class Prior:
    """A prior measured from the log rather than taken from the configuration: ``value``
    (natural units), its 1σ ``sigma_u`` in the knob's internal coordinate, and ``method``
    and ``note`` saying where it came from (the Allan deviation of a static stretch)."""

    value: float
    sigma_u: float
    method: str
    note: str


@dataclass(frozen=True)
class Knob:
    """One scalar coordinate of θ.

    ``key`` the dotted configuration key; ``index`` the axis of a vector key (None for a
    scalar); ``source`` the aid source's row name (or ``"imu"``); ``kind`` what the key
    is; ``prior`` the input configuration's value (natural units) or a measured one
    (:class:`Prior`); ``transform`` how ``u`` relates to the value (see the module doc);
    ``measured_prior`` the :class:`Prior` that replaced the configuration's, if any.
    """

    key: str
    index: int | None
    source: str
    kind: Kind
    transform: Transform
    prior: float
    measured_prior: Prior | None = None

    @property
    def name(self) -> str:
        """``key`` or ``key[axis]`` (``gps.antenna_position_m[2]``)."""
        return self.key if self.index is None else f"{self.key}[{self.index}]"

    @property
    def unit(self) -> str:
        return SPECS[self.key].unit

    @property
    def prior_sigma(self) -> float:
        if self.measured_prior is not None:
            return self.measured_prior.sigma_u
        return PRIOR_SIGMA[self.kind]

    @property
    def step(self) -> float:
        return FD_STEP[self.kind]

    @property
    def bounds_u(self) -> tuple[float, float]:
        if self.transform == "log":
            return LOG_RANGE
        return LATENCY_RANGE_S if self.kind == "latency" else MOUNT_RANGE_M

    def to_u(self, value: float) -> float:
        return math.log(value) if self.transform == "log" else value

    def from_u(self, u: float) -> float:
        return math.exp(u) if self.transform == "log" else u


def _values(config: FilterConfig, key: str) -> tuple[float, ...]:
    value = config.get(key)
    return tuple(float(v) for v in value) if isinstance(value, tuple) else (float(value),)


def _knobs_of_key(
    config: FilterConfig, key: str, source: str, kind: Kind, skip_axes: Iterable[int] = ()
) -> list[Knob]:
    """The knobs of one key: one per axis of a vector but ``skip_axes`` (a matrix key is
    not fitted here)."""
    spec = SPECS[key]
    if spec.kind not in ("float", "vec3"):
        return []
    transform: Transform = "log" if kind in ("noise", "process") else "linear"
    values = _values(config, key)
    skip = set(skip_axes)
    knobs = []
    for i, v in enumerate(values):
        if i in skip:
            continue
        prior = v
        if transform == "log" and not v > 0.0:
            prior = 1e-12  # a zero variance has no logarithm: start just above it
        knobs.append(Knob(key, i if spec.kind == "vec3" else None, source, kind, transform, prior))
    return knobs


def has_data(inputs: ReplayInputs, row: AidSource) -> bool:
    """Whether the log gives the replay any measurement of aid source ``row``."""
    return len(inputs.aid(row.name).t_s) > 0


# A range sensor's offset along its own axis (body z, down) is not fitted: it moves every
# range by the same amount, exactly as the terrain height does, so the flight cannot tell
# the two apart (a tilt changes it by (1 − cos tilt): centimetres at 20°), and a fit
# would wander along that ridge after whatever the model gets wrong.
RANGE_AXIAL_AXIS: Final = 2


def _row_keys(row: AidSource, config: FilterConfig) -> Iterable[tuple[str, Kind, tuple[int, ...]]]:
    yield row.latency_key, "latency", ()
    for key in row.noise_keys:
        # The baro offset's drift is a parameter only where the offset is a random walk.
        if key == "baro.offset_drift_var_m2ps" and not config.baro.offset_state:
            continue
        yield key, "noise", ()
    for key in row.mount_keys:
        yield key, "mount", (RANGE_AXIAL_AXIS,) if row.layout == "range" else ()


def parameter_space(
    config: FilterConfig,
    inputs: ReplayInputs,
    *,
    exclude: Iterable[str] = (),
    only: Iterable[str] | None = None,
    priors: Mapping[str, Prior] | None = None,
) -> ParameterSpace:
    """θ for this log: the latency, noise and mounting keys of every aid source the log has
    data for and ``config`` enables (table order, a key shared by two rows once), then
    :data:`IMU_KEYS`. ``exclude`` drops keys; ``only`` keeps just the keys it names;
    ``priors`` replaces the configuration's value and the kind's σ as the prior of the
    knobs it names (``process.accel_var_m2ps3[0]``)."""
    skip = set(exclude)
    keep = None if only is None else set(only)
    seen: set[str] = set()
    knobs: list[Knob] = []

    def add(key: str, source: str, kind: Kind, skip_axes: tuple[int, ...] = ()) -> None:
        if key in seen or key in skip or (keep is not None and key not in keep):
            return
        seen.add(key)
        knobs.extend(_knobs_of_key(config, key, source, kind, skip_axes))

    for row in AID_SOURCES:
        if has_data(inputs, row) and config.get(f"{row.section}.enabled"):
            for key, kind, skip_axes in _row_keys(row, config):
                add(key, row.name, kind, skip_axes)
    for key, kind in IMU_KEYS:
        add(key, IMU_SOURCE, kind)
    if keep is not None and IMU_POSITION_KEY in keep:
        add(IMU_POSITION_KEY, IMU_SOURCE, "mount")
    measured = priors or {}
    return ParameterSpace(
        tuple(
            replace(k, prior=measured[k.name].value, measured_prior=measured[k.name])
            if k.name in measured
            else k
            for k in knobs
        )
    )


@dataclass(frozen=True)
class ParameterSpace:
    """θ: the knobs, their priors, and θ ↔ configuration."""

    knobs: tuple[Knob, ...]

    def __len__(self) -> int:
        return len(self.knobs)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(k.name for k in self.knobs)

    @property
    def keys(self) -> tuple[str, ...]:
        """The configuration keys θ touches, in order, each once."""
        return tuple(dict.fromkeys(k.key for k in self.knobs))

    def prior_u(self) -> F64:
        return np.array([k.to_u(k.prior) for k in self.knobs], dtype=np.float64)

    def prior_sigma(self) -> F64:
        return np.array([k.prior_sigma for k in self.knobs], dtype=np.float64)

    def steps(self) -> F64:
        return np.array([k.step for k in self.knobs], dtype=np.float64)

    def clip(self, u: Sequence[float] | F64) -> F64:
        lo = np.array([k.bounds_u[0] for k in self.knobs])
        hi = np.array([k.bounds_u[1] for k in self.knobs])
        return np.clip(np.asarray(u, dtype=np.float64), lo, hi)

    def index(self, name: str) -> int:
        """The position of knob ``name`` (``key`` or ``key[axis]``)."""
        return self.names.index(name)

    def values(self, base: FilterConfig, u: Sequence[float] | F64) -> dict[str, Any]:
        """The configuration values θ = ``u`` sets, by dotted key: a vector whole, the axes
        θ does not hold as ``base`` has them."""
        out: dict[str, Any] = {}
        vectors: dict[str, list[float]] = {}
        for knob, ui in zip(self.knobs, u, strict=True):
            value = knob.from_u(float(ui))
            if knob.index is None:
                out[knob.key] = value
            else:
                vector = vectors.setdefault(knob.key, list(_values(base, knob.key)))
                vector[knob.index] = value
        out.update({key: tuple(v) for key, v in vectors.items()})
        return out

    def config(self, base: FilterConfig, u: Sequence[float] | F64) -> FilterConfig:
        """``base`` with the keys of θ set to ``u``."""
        return base.with_values(self.values(base, u))


def knobs_by_key(space: ParameterSpace) -> Mapping[str, list[int]]:
    """Knob positions grouped by configuration key, in θ's order."""
    groups: dict[str, list[int]] = {}
    for i, k in enumerate(space.knobs):
        groups.setdefault(k.key, []).append(i)
    return groups
