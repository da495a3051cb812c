"""The GPS latencies three ways, position and velocity separately, and whether they agree.

1. **Likelihood** (the primary estimate): the prediction-error fit of
   :mod:`nav_tune.tuning.likelihood`, with its interval, and the **profile** of the
   likelihood over each latency around the optimum — the curve the report plots.
   The curve is computed conditionally (one replay per grid point, the other knobs at the
   optimum) and turned into a profile by the quadratic correction of the other knobs'
   adjustment: exact where L is quadratic in the others, it keeps the latency's own shape
   (a skewed or flat-bottomed curve), at 1/30 of the cost of refitting every knob at every
   point.
2. **Smoother**: the GTSAM smoother's GPS time-offset variables, started from the
   likelihood's latencies (started at zero they find a nearby wrong optimum, the
   failure the issue reports), their marginal σ for the interval.
3. **Cross-correlation** (:mod:`nav_tune.tuning.xcorr`): GPS against IMU, independent of
   the filter's noise settings.

The methods agree when, for each latency, the 95 % intervals of the methods that found it
(excited) share a point.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from nav_tune.aiding import AID_SOURCES
from nav_tune.log import Log
from nav_tune.replay.config import ResolvedConfig
from nav_tune.smoother.config import ResolvedSmootherConfig, SmootherConfig
from nav_tune.smoother.run import run_smoother
from nav_tune.tuning import likelihood as lk
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.xcorr import XcorrLatency

# The GPS's latency keys, from the aid-source table (its rows of section "gps").
GPS_LATENCY_KEYS: Final = tuple(row.latency_key for row in AID_SOURCES if row.section == "gps")
# The --json names of the two latencies (an interface: keep them).
JSON_NAMES: Final = {
    "gps.position_latency_s": "gps_position_latency_s",
    "gps.velocity_latency_s": "gps_velocity_latency_s",
}
PROFILE_HALF_WIDTH_S: Final = 0.03
PROFILE_STEP_S: Final = 0.0025
CHI2_1_95_HALF: Final = 1.920729410347062  # ½ χ²₁(0.95): the profile interval's rise


@dataclass(frozen=True)
class Profile:
    """The likelihood profile of one latency: grid (s), rise of −log L above its minimum
    (profile, robust-scaled: see :func:`profile`), and the interval where it stays below
    ½χ²₁(0.95)."""

    key: str
    grid_s: tuple[float, ...]
    rise: tuple[float, ...]
    ci95: tuple[float, float]


def _quadratic_interval(grid: np.ndarray, rise: np.ndarray) -> tuple[float, float]:
    """The interval where a parabola fitted to the profile stays below ½χ²₁(0.95).

    Fitted, not read off point by point: the likelihood is rough on the scale of one IMU
    period (the state between two IMU samples is interpolated, and the lever-arm term
    ω × r of a GPS velocity uses the noisy gyro samples around the validity time, so
    each 10 ms stretch of latency is its own parabola); the fitted one is the trend
    those pieces follow. NaN where the curve has no minimum (not convex)."""
    a, b, _ = np.polyfit(grid, rise, 2)
    if a <= 0.0:
        return (math.nan, math.nan)
    centre = -b / (2.0 * a)
    half = math.sqrt(CHI2_1_95_HALF / a)
    return (float(centre - half), float(centre + half))


def profile(problem: lk.LikelihoodProblem, fit: lk.Fit, i: int) -> Profile:
    """The profile of latency knob ``i`` about ``fit``'s optimum (see the module doc).

    With A = I + P⁻¹ at the optimum and C its inverse, refitting the other knobs lowers the
    conditional rise at offset d by ½ d² (A_ii − 1/C_ii); the result is scaled by
    C_ii(model)/C_ii(sandwich), so that its interval widens with the sandwich's where the
    model is wrong."""
    knob = problem.space.knobs[i]
    centre = float(fit.u[i])
    offsets = np.arange(-PROFILE_HALF_WIDTH_S, PROFILE_HALF_WIDTH_S + 1e-12, PROFILE_STEP_S)
    grid = np.clip(centre + offsets, *knob.bounds_u)
    grid = np.unique(grid)
    _, values = lk.grid_search(problem, fit.u, i, grid.tolist())
    cond = np.asarray(values) - min(values)
    a_ii = float(fit.information[i, i] + 1.0 / knob.prior_sigma**2)
    c_model = float(fit.model_covariance[i, i])
    c_robust = float(fit.covariance[i, i])
    d = grid - centre
    prof = cond - 0.5 * d**2 * max(a_ii - 1.0 / c_model, 0.0)
    prof = np.maximum(prof - prof.min(), 0.0) * (c_model / c_robust if c_robust > 0 else 1.0)
    lo, hi = _quadratic_interval(grid, prof)
    lo = max(lo, float(knob.bounds_u[0]))
    return Profile(knob.key, tuple(grid.tolist()), tuple(prof.tolist()), (lo, hi))


def with_time_offsets(smoother: ResolvedSmootherConfig) -> ResolvedSmootherConfig:
    """``smoother`` with the GPS time-offset variables calibrated: a smoothing that gives
    the smoother's latencies (:func:`smoother_latency_parameters`) beside its reference."""
    return ResolvedSmootherConfig(
        dataclasses.replace(smoother.config, calibrate_gps_time_offsets=True),
        {**smoother.sources, "smoother.calibrate_gps_time_offsets": "tuning"},
    )


def smoother_latencies(
    log: Log, resolved: ResolvedConfig, smoother: SmootherConfig | None = None
) -> dict[str, Parameter]:
    """The smoother's GPS latencies: its time-offset variables started at the latencies of
    ``resolved`` (method ``smoother``; σ the marginal's)."""
    base = smoother or SmootherConfig()
    config = with_time_offsets(ResolvedSmootherConfig(base, {}))
    outcome = run_smoother(log, resolved=resolved, smoother_config=config)
    calibration = outcome.summary.get("calibration") or {}
    return smoother_latency_parameters(calibration, base.gps_time_offset_sigma_s)


def smoother_latency_parameters(
    calibration: Mapping[str, Any], prior_sigma_s: float
) -> dict[str, Parameter]:
    """The GPS latencies of a smoothing's ``calibration`` summary (its time offsets, s, with
    their marginal σ, and the latencies they imply), by dotted key; the prior each started
    from is the configured latency (the implied one less the offset), excited where the σ is
    below half the offsets' prior σ ``prior_sigma_s``. Empty without time offsets."""
    out = {}
    for key in GPS_LATENCY_KEYS:
        name = key.split(".", 1)[1].replace("_latency_s", "")
        value = calibration.get(f"gps_{name}_latency_s")
        offset = calibration.get(f"gps_{name}_time_offset_s")
        sigma = calibration.get(f"gps_{name}_time_offset_sigma_s")
        if value is None or offset is None:
            continue
        s = float(sigma) if sigma is not None else math.nan
        out[key] = Parameter.scalar(
            key.split(".", 1)[1], key, "s", float(value),
            (float(value) - lk.Z95 * s, float(value) + lk.Z95 * s),
            excited=math.isfinite(s) and s < 0.5 * prior_sigma_s,
            method="smoother", prior=float(value) - float(offset),
        )  # fmt: skip
    return out


def intervals_agree(intervals: Sequence[tuple[float, float]]) -> bool | None:
    """Whether the finite 95 % intervals share a point (None: fewer than two of them)."""
    finite = [ci for ci in intervals if all(math.isfinite(x) for x in ci)]
    if len(finite) < 2:
        return None
    return max(lo for lo, _ in finite) <= min(hi for _, hi in finite)


def agree(methods: Mapping[str, Mapping[str, Parameter]], key: str) -> bool | None:
    """Whether the excited methods' intervals for ``key`` share a point (None: fewer than two
    methods found it)."""
    found = [m[key] for m in methods.values() if key in m and m[key].excited[0]]
    return intervals_agree([p.ci95[0] for p in found])


@dataclass
class LatencyResult:
    """The three methods' GPS latencies (by method name, then dotted key), the profiles, and
    the primary values (the likelihood's)."""

    primary: dict[str, Parameter]
    methods: dict[str, dict[str, Parameter]]
    profiles: dict[str, Profile] = field(default_factory=dict)
    xcorr: XcorrLatency | None = None

    def agreement(self) -> dict[str, bool | None]:
        return {key: agree(self.methods, key) for key in self.primary}

    def to_json(self) -> dict[str, Any]:
        """The ``nav-tune latency --json`` object (an interface: keep its keys)."""
        out: dict[str, Any] = {}
        for key, p in self.primary.items():
            out[JSON_NAMES[key]] = {
                "value": p.value[0], "ci95": list(p.ci95[0]), "excited": p.excited[0],
            }  # fmt: skip
        out["methods"] = {
            method: {JSON_NAMES[k]: p.to_json() for k, p in found.items()}
            for method, found in self.methods.items()
        }
        for key, prof in self.profiles.items():
            lik = out["methods"]["likelihood"].get(JSON_NAMES[key])
            if lik is not None:
                lik["profile"] = {
                    "grid_s": list(prof.grid_s), "rise": list(prof.rise), "ci95": list(prof.ci95),
                }  # fmt: skip
        verdicts = [v for v in self.agreement().values() if v is not None]
        out["agree"] = bool(verdicts) and all(verdicts)
        out["agreement"] = {JSON_NAMES[k]: v for k, v in self.agreement().items()}
        return out


def latency_result(
    parameters: Mapping[str, Parameter],
    problem: lk.LikelihoodProblem,
    fit: lk.Fit,
    *,
    xcorr: XcorrLatency | None,
    smoother: Mapping[str, Parameter] | None = None,
    keys: Sequence[str] = GPS_LATENCY_KEYS,
) -> LatencyResult:
    """Assemble the methods for the GPS latencies θ holds."""
    primary = {k: parameters[k] for k in keys if k in parameters}
    methods: dict[str, dict[str, Parameter]] = {"likelihood": dict(primary)}
    if smoother:
        methods["smoother"] = {k: smoother[k] for k in primary if k in smoother}
    if xcorr is not None:
        methods["xcorr"] = {p.key: p for p in (xcorr.position, xcorr.velocity) if p.key in primary}
    profiles = {}
    for key in primary:
        profiles[key] = profile(problem, fit, problem.space.index(key))
    return LatencyResult(primary, methods, profiles, xcorr)
