"""Shared test fixtures: the ../shared/data recordings and hypothesis profiles."""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from nav_tune.commands.simulate import simulate_capture
from nav_tune.estimation import ReplayResult
from nav_tune.log import Log
from nav_tune.parsers.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

# The simulator's default latencies as a filter configuration (what tuning would find).
SIMULATOR_LATENCIES = REPO / "examples" / "simulator_latencies.toml"

# Simulator settings that switch every sensor error off (a noise-free flight).
NOISE_FREE = {
    "imu.accel_noise_mps2": 0, "imu.gyro_noise_radps": 0, "imu.accel_bias_mps2": [0, 0, 0],
    "imu.gyro_bias_radps": [0, 0, 0], "imu.accel_bias_walk_mps2_per_sqrt_s": 0,
    "imu.gyro_bias_walk_radps_per_sqrt_s": 0, "imu.accel_scale_error": [0, 0, 0],
    "imu.gyro_scale_error": [0, 0, 0], "imu.accel_resolution_mps2": 0,
    "imu.gyro_resolution_radps": 0, "imu.vibration_amplitude_mps2": 0,
    "imu.vibration_amplitude_radps": 0, "gps.position_noise_m": [0, 0, 0],
    "gps.gauss_markov_sigma_m": [0, 0, 0], "gps.velocity_noise_mps": [0, 0, 0],
    "gps.outlier_rate": 0, "mag.noise_t": 0, "sonar.noise_m": 0, "sonar.noise_fraction": 0,
    "sonar.dropout_rate": 0, "sonar.spurious_rate": 0, "radar.noise_m": 0,
    "radar.noise_fraction": 0, "radar.resolution_m": 0, "recorder.read_jitter_s": 0,
}  # fmt: skip

# simulated_log settings that leave only white sensor noise (no vibration, no wandering GPS
# error, no outliers), so that "the noise" has one true value: the tuning tests' flights.
WHITE_NOISE = {
    "imu__vibration_amplitude_mps2": 0.0,
    "imu__vibration_amplitude_radps": 0.0,
    "gps__gauss_markov_sigma_m": [0.0, 0.0, 0.0],
    "gps__outlier_rate": 0.0,
}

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


def assert_replays_agree(a: ReplayResult, b: ReplayResult) -> None:
    """Two engines' replays of the same inputs agree (the C++ and the numpy oracle: same
    events, states to 1e-9 relative, every record's status, innovation, S and NIS; the
    aid sources' own states, e.g. the baro offset, alike)."""
    assert a.init_t_s == b.init_t_s and a.imu_samples == b.imu_samples
    np.testing.assert_array_equal(a.t_s, b.t_s)
    np.testing.assert_allclose(a.x, b.x, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(a.p_diag, b.p_diag, rtol=1e-9, atol=1e-14)
    np.testing.assert_allclose(a.att_var, b.att_var, rtol=1e-9, atol=1e-16)
    for name, ra in a.innovations.items():
        rb = b.innovations[name]
        np.testing.assert_array_equal(ra.status, rb.status, err_msg=name)
        np.testing.assert_allclose(ra.innovation, rb.innovation, rtol=1e-7, atol=1e-10)
        np.testing.assert_allclose(ra.s, rb.s, rtol=1e-9, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(ra.nis, rb.nis, rtol=1e-7, atol=1e-9)
    for name, state in a.source_states.items():
        for key, value in state.items():
            other = b.source_states[name][key]
            np.testing.assert_allclose(value, other, rtol=1e-9, atol=1e-9, err_msg=f"{name}.{key}")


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
