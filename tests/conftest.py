"""Shared test fixtures: the ../shared/data recordings and hypothesis profiles."""

from __future__ import annotations

import contextlib
import io
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, settings

from nav_tune.cli import main as cli_main
from nav_tune.log import Log
from nav_tune.parsers.ingest import ingest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"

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
            folder = tmp_path_factory.mktemp(f"sim_{scenario}")
            capture = folder / "capture.mcap"
            args = ["simulate", "--scenario", scenario, "--duration", str(duration_s),
                    "--seed", str(seed), "-o", str(capture), "--json"]  # fmt: skip
            for k, v in settings.items():
                args += ["--set", f"{k.replace('__', '.')}={json.dumps(v)}"]
            with contextlib.redirect_stdout(io.StringIO()):
                assert cli_main(args) == 0
            cache[key] = ingest([capture], progress=False)
        return cache[key]

    return make
