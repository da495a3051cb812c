"""The smoother's own settings: the ``[smoother]`` section of the replay's TOML file.

The filter sections of the same file (``[filter]``, ``[gps]``, …) configure the noise, lever
arms and latencies the smoother shares with the EKF (:func:`nav_tune.replay.config.resolve_config`
reads them and skips ``[smoother]``); this module reads and checks ``[smoother]`` alone, in the
same style: every error names the key, an unknown key gets a suggestion, and all of them are
:class:`~nav_tune.errors.ConfigError` (a user error, exit code 2).

Keys (units in their names):

``keyframes``
    ``"gps"`` (default): a keyframe at the validity instant (arrival − latency) of every GPS
    position measurement, and every 0.5 s through gaps between them (an outage); or a
    number, a minimum keyframe rate in Hz: the GPS keyframes plus
    extra ones wherever two would be more than 1/rate apart (a GPS outage, a slow receiver).
    GPS position factors always sit on keyframes.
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
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

from nav_tune.errors import ConfigError
from nav_tune.replay.config import read_toml

SECTION: Final = "smoother"
KERNELS: Final = ("none", "huber", "cauchy")
SOLVERS: Final = ("batch", "isam2", "auto")
SAMPLE_CHOICES: Final = ("all", "nearest")
# Thresholds (σ units) with 95 % asymptotic efficiency on Gaussian noise.
DEFAULT_THRESHOLDS: Final = {"none": math.inf, "huber": 1.345, "cauchy": 2.3849}


@dataclass(frozen=True)
class SmootherConfig:
    """The ``[smoother]`` settings (see the module doc for each key).

    ``keyframe_rate_hz`` None means keyframes at the GPS epochs only (``keyframes = "gps"``).
    A threshold of None takes the kernel's default (:data:`DEFAULT_THRESHOLDS`).
    """

    keyframe_rate_hz: float | None = None
    robust_kernel: str = "huber"
    gps_robust_threshold: float | None = None
    altimeter_robust_threshold: float | None = None
    solver: str = "auto"
    batch_max_duration_s: float = 3600.0
    isam2_chunk_keyframes: int = 200
    max_iterations: int = 50
    relative_error_tol: float = 1e-4
    calibrate_gps_lever_arm: bool = False
    gps_lever_arm_sigma_m: float = 0.5
    calibrate_imu_lever_arm: bool = False
    imu_lever_arm_sigma_m: float = 0.5
    calibrate_gps_time_offsets: bool = False
    gps_time_offset_sigma_s: float = 0.1
    marginals: bool = True
    heading_range_samples: str = "all"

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


def _number(raw: Any, label: str, *, positive: bool) -> float:
    if isinstance(raw, bool) or not isinstance(raw, int | float):
        raise ConfigError(f"{label}: expected a number, got {type(raw).__name__} {raw!r}")
    value = float(raw)
    if not math.isfinite(value) or value < 0 or (positive and value == 0):
        raise ConfigError(f"{label}: must be {'> 0' if positive else '>= 0'}, got {raw!r}")
    return value


def _integer(raw: Any, label: str) -> int:
    if isinstance(raw, bool) or not isinstance(raw, int):
        raise ConfigError(f"{label}: expected an integer, got {type(raw).__name__} {raw!r}")
    if raw < 1:
        raise ConfigError(f"{label}: must be >= 1, got {raw!r}")
    return int(raw)


def _flag(raw: Any, label: str) -> bool:
    if not isinstance(raw, bool):
        raise ConfigError(f"{label}: expected true or false, got {type(raw).__name__} {raw!r}")
    return raw


def _choice(raw: Any, label: str, choices: tuple[str, ...]) -> str:
    if not isinstance(raw, str) or raw not in choices:
        raise ConfigError(f"{label}: must be one of {', '.join(choices)}, got {raw!r}")
    return raw


def _keyframes(raw: Any, label: str) -> float | None:
    if raw == "gps":
        return None
    if isinstance(raw, str):
        raise ConfigError(f'{label}: expected "gps" or a rate in Hz, got {raw!r}')
    return _number(raw, label, positive=True)


# TOML key → (dataclass field, parser).
_KEYS: Final = {
    "keyframes": ("keyframe_rate_hz", _keyframes),
    "robust_kernel": ("robust_kernel", lambda r, lab: _choice(r, lab, KERNELS)),
    "gps_robust_threshold": (
        "gps_robust_threshold",
        lambda r, lab: _number(r, lab, positive=True),
    ),
    "altimeter_robust_threshold": (
        "altimeter_robust_threshold",
        lambda r, lab: _number(r, lab, positive=True),
    ),
    "solver": ("solver", lambda r, lab: _choice(r, lab, SOLVERS)),
    "batch_max_duration_s": (
        "batch_max_duration_s",
        lambda r, lab: _number(r, lab, positive=False),
    ),
    "isam2_chunk_keyframes": ("isam2_chunk_keyframes", _integer),
    "max_iterations": ("max_iterations", _integer),
    "relative_error_tol": ("relative_error_tol", lambda r, lab: _number(r, lab, positive=True)),
    "calibrate_gps_lever_arm": ("calibrate_gps_lever_arm", _flag),
    "gps_lever_arm_sigma_m": (
        "gps_lever_arm_sigma_m",
        lambda r, lab: _number(r, lab, positive=True),
    ),
    "calibrate_imu_lever_arm": ("calibrate_imu_lever_arm", _flag),
    "imu_lever_arm_sigma_m": (
        "imu_lever_arm_sigma_m",
        lambda r, lab: _number(r, lab, positive=True),
    ),
    "calibrate_gps_time_offsets": ("calibrate_gps_time_offsets", _flag),
    "gps_time_offset_sigma_s": (
        "gps_time_offset_sigma_s",
        lambda r, lab: _number(r, lab, positive=True),
    ),
    "marginals": ("marginals", _flag),
    "heading_range_samples": (
        "heading_range_samples",
        lambda r, lab: _choice(r, lab, SAMPLE_CHOICES),
    ),
}


def smoother_config_from(table: Mapping[str, Any], where: str = "") -> SmootherConfig:
    """A :class:`SmootherConfig` from the parsed ``[smoother]`` table (``where``: the
    ``"path: "`` prefix of error messages)."""
    values: dict[str, Any] = {}
    for key, raw in table.items():
        label = f"{where}[{SECTION}] {key}"
        if key not in _KEYS:
            close = difflib.get_close_matches(key, list(_KEYS), n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(f"{label}: unknown key{hint}")
        name, parse = _KEYS[key]
        values[name] = parse(raw, label)
    return dataclasses.replace(SmootherConfig(), **values)


def read_smoother_config(path: Path | None) -> SmootherConfig:
    """The ``[smoother]`` section of the TOML file at ``path`` (defaults without a file or
    without the section)."""
    if path is None:
        return SmootherConfig()
    doc = read_toml(path)
    table = doc.get(SECTION, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: {SECTION}: expected a [{SECTION}] section, got a value")
    return smoother_config_from(table, f"{path}: ")
