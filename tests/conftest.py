"""Shared test fixtures: the ../shared/data recordings and hypothesis profiles."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from nav_tune.commands.simulate import simulate_capture
from nav_tune.log import Log
from nav_tune.parsers.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

# The simulator's default latencies as a filter configuration (what tuning would find).
SIMULATOR_LATENCIES = REPO / "examples" / "simulator_latencies.toml"

# Simulator settings that switch every sensor error off (a noise-free flight).
NOISE_FREE = {
    "imu.accel_noise_mps2": 0, "imu.gyro_noise_radps": 0, "imu.accel_bias_mps2": [0, 0, 0],
    "imu.gyro_bias_radps": [0, 0, 0], "imu.accel_bias_walk_mps3": 0,
    "imu.gyro_bias_walk_radps2": 0, "imu.accel_scale_error": [0, 0, 0],
    "imu.gyro_scale_error": [0, 0, 0], "imu.accel_resolution_mps2": 0,
    "imu.gyro_resolution_radps": 0, "imu.vibration_amplitude_mps2": 0,
    "imu.vibration_amplitude_radps": 0, "gps.position_noise_m": [0, 0, 0],
    "gps.gauss_markov_sigma_m": [0, 0, 0], "gps.velocity_noise_mps": [0, 0, 0],
    "gps.outlier_rate": 0, "mag.noise_t": 0, "sonar.noise_m": 0, "sonar.noise_fraction": 0,
    "sonar.dropout_rate": 0, "sonar.spurious_rate": 0, "radar.noise_m": 0,
    "radar.noise_fraction": 0, "radar.resolution_m": 0, "recorder.read_jitter_s": 0,
}  # fmt: skip

# CI runs derandomized so a run is reproducible; locally hypothesis explores.
settings.register_profile(
    "ci",
    derandomize=True,
    max_examples=60,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile(
    "dev", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("ci" if os.environ.get("CI") else os.environ.get("HYPOTHESIS_PROFILE", "dev"))


def shared_data(*parts: str) -> Path:
    """Path of a recording under ../shared/data; skips the test when it is absent."""
    path = SHARED_DATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(
            f"shared recording {path} is absent (../shared/data not laid out beside the repo)"
        )
    return path


@pytest.fixture(scope="session")
def simulated_log(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Log]:
    """``simulated_log(scenario, duration_s, seed, **settings)``: a simulated flight,
    recorded as a raw capture by ``nav-tune simulate`` and decoded back by the parsers,
    cached for the session (settings use the simulator's dotted keys, ``gps.rate_hz``
    as ``gps__rate_hz``)."""
    cache: dict[tuple[Any, ...], Log] = {}

    def make(scenario: str, duration_s: float, seed: int = 1, **settings: Any) -> Log:
        key = (scenario, duration_s, seed, json.dumps(settings, sort_keys=True))
        if key not in cache:
            capture = tmp_path_factory.mktemp(f"sim_{scenario}") / "capture.mcap"
            overrides = {k.replace("__", "."): v for k, v in settings.items()}
            simulate_capture(
                scenario, capture, duration_s=duration_s, seed=seed, settings=overrides
            )
            cache[key] = ingest([capture], progress=False)
        return cache[key]

    return make
