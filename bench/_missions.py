"""The simulated missions the benchmarks replay, simulated and decoded once each and kept
under build/bench/ (the same seed gives the same flight)."""

from __future__ import annotations

from pathlib import Path

from nav_tune.commands.simulate import simulate_capture
from nav_tune.log import Log
from nav_tune.logfile import load_log, save_log
from nav_tune.parsers.ingest import ingest

CACHE = Path("build/bench")
SEED = 3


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
