"""The simulated missions the benchmarks replay, simulated and decoded once each and kept
under build/bench/ (the same seed gives the same flight)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from nav_tune.commands.simulate import simulate_capture
from nav_tune.log import Log
from nav_tune.logfile import load_log, save_log
from nav_tune.parsers.ingest import ingest

CACHE = Path("build/bench")
SEED = 3


def simulated_log(
    name: str, scenario: str, duration_s: float, seed: int, settings: dict[str, Any]
) -> Log:
    """``nav-tune simulate --scenario … --duration … --seed …`` with simulator ``settings``,
    decoded, and kept as build/bench/``name``_log.mcap (``name`` must tell the settings
    apart: the cache is by name)."""
    path = CACHE / f"{name}_log.mcap"
    if path.exists():
        return load_log(path)
    CACHE.mkdir(parents=True, exist_ok=True)
    capture = CACHE / f"{name}_capture.mcap"
    simulate_capture(scenario, capture, duration_s=duration_s, seed=seed, settings=settings)
    log = ingest([capture], progress=False)
    save_log(log, path)
    capture.unlink()  # the decoded log is what the benchmarks read
    return log


def mission_log(minutes: int) -> Log:
    """``nav-tune simulate --scenario mission --duration 60·minutes --seed 3``, decoded."""
    path = CACHE / f"mission_{minutes}min_log.mcap"
    if path.exists():
        return load_log(path)
    CACHE.mkdir(parents=True, exist_ok=True)
    capture = CACHE / f"mission_{minutes}min_capture.mcap"
    simulate_capture("mission", capture, duration_s=60.0 * minutes, seed=SEED)
    log = ingest([capture])
    save_log(log, path)
    return log
