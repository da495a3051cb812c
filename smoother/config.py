"""The smoother's own settings: the ``[smoother]`` section of the replay's TOML file.

The filter sections of the same file (``[filter]``, ``[gps]``, …) configure the noise, lever
arms and latencies the smoother shares with the EKF (:func:`nav_tune.replay.config.resolve_config`
reads them and skips ``[smoother]``); this module reads and checks ``[smoother]`` alone, in the
same style: every error names the key, an unknown key gets a suggestion, and all of them are
:class:`~nav_tune.errors.ConfigError` (a user error, exit code 2).

Keys (units in their names):

``keyframe_rate_hz``
    unset (default): a keyframe at the validity instant (arrival − latency) of every GPS
    position measurement, and every 0.5 s through gaps between them (an outage); or a
    minimum keyframe rate in Hz: the GPS keyframes plus extra ones wherever two would be
    more than 1/rate apart (a GPS outage, a slow receiver). GPS position factors always sit
    on keyframes. The older key ``keyframes`` (``"gps"`` or the rate) still reads, with a
    warning.
``robust_kernel``
    ``"none"``, ``"huber"`` (default) or ``"cauchy"``: the M-estimator on GPS position and
    velocity and on the sonar and radar ranges.
``gps_robust_threshold``, ``altimeter_robust_threshold``
    the kernel's threshold in σ units (default: 1.345 for Huber, 2.3849 for Cauchy, the 95 %
    efficiency values).
``solver``
    ``"batch"`` (Levenberg–Marquardt over the whole log), ``"isam2"`` (incremental, chunks of
    ``isam2_chunk_keyframes``) or ``"auto"`` (default): batch for a flight up to
    ``batch_max_duration_s`` long, iSAM2 beyond.
``max_iterations``, ``relative_error_tol``
    stopping rules of the batch solver (and the relinearisation passes of iSAM2): at most 50
    iterations, and stop once an iteration lowers the error by less than this fraction
    (default 1e-4: on a 30-minute mission the next iteration would change it by 3e-5 and
    cost 1.3 s).
``calibrate_gps_lever_arm``, ``gps_lever_arm_sigma_m``
    estimate the GPS antenna position (one Point3 for the log, prior: the configured lever arm
    with this 1σ per axis, m).
``calibrate_imu_lever_arm``, ``imu_lever_arm_sigma_m``
    estimate the IMU position r_IMU (one Point3, prior: the configured one with this 1σ):
    the IMU factors become functions of it through the preintegrated deltas' first-order
    sensitivity to the CG correction −ω̇ × r − ω × (ω × r).
``calibrate_gps_time_offsets``, ``gps_time_offset_sigma_s``
    estimate a time offset δ of the GPS position and of the GPS velocity (s; the measurement
    was valid at keyframe time − δ, so the true latency is the configured one + δ; prior 0 with
    this 1σ).
``marginals``
    compute marginal covariances at the keyframes (true, default) for the σ columns.
``heading_range_samples``
    ``"all"`` (default): every magnetometer, sonar and radar sample gives a factor on its
    nearest keyframe; ``"nearest"``: only the sample nearest each keyframe (fewer factors, a
    faster solve, less heading and height information: the magnetometer runs at 4× the GPS
    rate).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from nav_tune import schema
from nav_tune.errors import ConfigError
from nav_tune.schema import NONNEG, POSITIVE, Bounds, InvalidValueError, leaf, read_toml

SECTION: Final = "smoother"
KERNELS: Final = ("none", "huber", "cauchy")
SOLVERS: Final = ("batch", "isam2", "auto")
SAMPLE_CHOICES: Final = ("all", "nearest")
# Thresholds (σ units) with 95 % asymptotic efficiency on Gaussian noise.
DEFAULT_THRESHOLDS: Final = {"none": math.inf, "huber": 1.345, "cauchy": 2.3849}
AT_LEAST_ONE: Final = Bounds(lo=1.0)
_SIGMA: Final = "σ"  # a robust threshold's unit: the residual's own standard deviation


@dataclass(frozen=True)
class SmootherConfig:
    """The ``[smoother]`` settings (see the module doc for each key).

    ``keyframe_rate_hz`` None means keyframes at the GPS epochs only. A threshold of None
    takes the kernel's default (:data:`DEFAULT_THRESHOLDS`).
    """

    keyframe_rate_hz: float | None = leaf(
        None,
        "float",
        "Hz",
        "minimum keyframe rate; unset: the GPS epochs (and every 0.5 s through gaps)",
        POSITIVE,
        nullable=True,
    )
    robust_kernel: str = leaf(
        "huber", "choice", "", "M-estimator on GPS and the altimeters", choices=KERNELS
    )
    gps_robust_threshold: float | None = leaf(
        None, "float", _SIGMA, "GPS kernel threshold; unset: the kernel's default", POSITIVE,
        nullable=True,
    )  # fmt: skip
    altimeter_robust_threshold: float | None = leaf(
        None, "float", _SIGMA, "altimeter kernel threshold; unset: the kernel's default",
        POSITIVE, nullable=True,
    )  # fmt: skip
    solver: str = leaf(
        "auto", "choice", "", "batch | isam2 | auto (by batch_max_duration_s)", choices=SOLVERS
    )
    batch_max_duration_s: float = leaf(
        3600.0, "float", "s", "auto: batch up to this flight duration, iSAM2 beyond", NONNEG
    )
    isam2_chunk_keyframes: int = leaf(
        200, "int", "1", "keyframes added per iSAM2 update", AT_LEAST_ONE
    )
    max_iterations: int = leaf(50, "int", "1", "batch solver iterations at most", AT_LEAST_ONE)
    relative_error_tol: float = leaf(
        1e-4, "float", "1", "stop when an iteration lowers the error by less than this", POSITIVE
    )
    calibrate_gps_lever_arm: bool = leaf(False, "bool", "", "estimate the GPS antenna position")
    gps_lever_arm_sigma_m: float = leaf(
        0.5, "float", "m", "prior 1σ per axis of the GPS lever arm", POSITIVE
    )
    calibrate_imu_lever_arm: bool = leaf(False, "bool", "", "estimate the IMU position r_IMU")
    imu_lever_arm_sigma_m: float = leaf(
        0.5, "float", "m", "prior 1σ per axis of the IMU lever arm", POSITIVE
    )
    calibrate_gps_time_offsets: bool = leaf(
        False, "bool", "", "estimate GPS position and velocity time offsets"
    )
    gps_time_offset_sigma_s: float = leaf(
        0.1, "float", "s", "prior 1σ of each GPS time offset", POSITIVE
    )
    marginals: bool = leaf(True, "bool", "", "marginal covariances at the keyframes (σ columns)")
    heading_range_samples: str = leaf(
        "all",
        "choice",
        "",
        "all: every magnetometer/range sample a factor; nearest: the one nearest each keyframe",
        choices=SAMPLE_CHOICES,
    )

    @property
    def nearest_sample_only(self) -> bool:
        """Attach only the magnetometer / range sample nearest each keyframe."""
        return self.heading_range_samples == "nearest"

    def threshold(self, group: str) -> float:
        """The robust threshold (σ units) of ``group`` "gps" or "altimeter"."""
        value = self.gps_robust_threshold if group == "gps" else self.altimeter_robust_threshold
        return DEFAULT_THRESHOLDS[self.robust_kernel] if value is None else value

    def solver_for(self, duration_s: float) -> str:
        """The solver that runs a flight of ``duration_s``: "batch" or "isam2"."""
        if self.solver != "auto":
            return self.solver
        return "batch" if duration_s <= self.batch_max_duration_s else "isam2"


def _keyframes(raw: Any) -> float | None:
    """The old ``keyframes`` key: ``"gps"`` (GPS epochs only) or a rate in Hz."""
    if raw == "gps":
        return None
    if isinstance(raw, str):
        raise InvalidValueError(f'expected "gps" or a rate in Hz, got {raw!r}')
    return schema.number(raw)


FIELDS: Final = schema.dataclass_fields(SECTION, SmootherConfig())
SCHEMA: Final = schema.Schema(
    FIELDS,
    [
        schema.Alias(
            SECTION,
            "keyframes",
            "keyframe_rate_hz",
            "Hz",
            '"gps" or the minimum keyframe rate (the name before the unit went into it)',
            _keyframes,
            deprecated=True,
        )
    ],
)


@dataclass(frozen=True)
class ResolvedSmootherConfig:
    """The ``[smoother]`` settings and where each came from (``"file"`` or ``"default"``, by
    dotted key ``"smoother.solver"``)."""

    config: SmootherConfig
    sources: dict[str, str]


def smoother_config_from(table: Mapping[str, Any], where: str = "") -> SmootherConfig:
    """A :class:`SmootherConfig` from the parsed ``[smoother]`` table (``where``: the
    ``"path: "`` prefix of error messages)."""
    return _resolved(table, where).config


def _resolved(table: Mapping[str, Any], where: str) -> ResolvedSmootherConfig:
    values, sources = schema.layered(FIELDS, [("file", SCHEMA.read_section(SECTION, table, where))])
    config = dataclasses.replace(SmootherConfig(), **{f.key: values[f.dotted] for f in FIELDS})
    return ResolvedSmootherConfig(config, sources)


def resolve_smoother_config(path: Path | None) -> ResolvedSmootherConfig:
    """The ``[smoother]`` section of the TOML file at ``path`` with its sources (defaults
    without a file or without the section)."""
    if path is None:
        return _resolved({}, "")
    doc = read_toml(path)
    table = doc.get(SECTION, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {SECTION}: expected a [{SECTION}] section, got a value")
    return _resolved(table, f"{path}: ")


def read_smoother_config(path: Path | None) -> SmootherConfig:
    """The ``[smoother]`` section of the TOML file at ``path`` (defaults without a file or
    without the section)."""
    return resolve_smoother_config(path).config


def smoother_toml_lines(resolved: ResolvedSmootherConfig) -> Iterator[str]:
    """``[smoother]`` as commented TOML (units, sources) that reads back to the same
    :class:`SmootherConfig` (an unset value is a commented-out key)."""
    values = {f.dotted: getattr(resolved.config, f.key) for f in FIELDS}
    doc = "Smoother: keyframes, robust kernel, solver, calibrations."
    return SCHEMA.toml_lines(SECTION, doc, values, resolved.sources)
