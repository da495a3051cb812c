"""What ``--rerun`` costs: writing the Rerun recording against the replay itself, in one run.

Both run on a 10-minute simulated mission (``nav-tune simulate --scenario mission
--duration 600 --seed 3``: 100 Hz IMU, GPS 5 Hz, magnetometer 20 Hz, sonar and radar
10 Hz, the truth at 100 Hz). The replay is :func:`nav_tune.replay.run.run_replay` — what
``nav-tune replay`` does between reading the log and writing its outputs (configuration,
inputs, the C++ filter, the summary); the recording is
:func:`nav_tune.reports.rerun.write_recording` of that log and replay (the truth and the
estimate in 3-D, GPS fixes, every sensor column and innovation record). The figure is the
ratio of their wall times, best of ``--repeat`` runs each, with the absolute times, the
file's size and the machine.

Usage: ``python bench/bench_rerun.py [--log LOG.mcap] [--repeat 3] [--json]``. Without
``--log`` the mission is simulated and decoded first and kept in build/bench/
(bench/_missions.py).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from _missions import mission_log
from bench_replay import _machine

from nav_tune.logfile import load_log
from nav_tune.replay.run import run_replay
from nav_tune.reports.rerun import write_recording

T = TypeVar("T")


def _best(repeat: int, work: Callable[[], T]) -> tuple[float, T]:
    """The shortest wall time of ``repeat`` runs of ``work``, s, and its last result."""
    best, out = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        out = work()
        best = min(best, time.perf_counter() - start)
    assert out is not None
    return best, out


def run(log_path: Path | None, repeat: int) -> dict[str, Any]:
    log = load_log(log_path) if log_path is not None else mission_log(10)
    replay_s, outcome = _best(repeat, lambda: run_replay(log))
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "flight.rrd"
        rerun_s, _ = _best(
            repeat, lambda: write_recording(path, log=log, estimate=outcome.result) or True
        )
        size = path.stat().st_size
    return {
        "flight_s": outcome.summary["duration_s"],
        "imu_samples": outcome.summary["imu_samples"],
        "replay_s": replay_s,
        "rerun_s": rerun_s,
        "ratio": rerun_s / replay_s,
        "rrd_bytes": size,
        "machine": _machine(),
        "python": platform.python_version(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="normalized log (default: the 10-minute mission)")
    parser.add_argument("--repeat", type=int, default=3, help="runs of each (best is kept)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = run(args.log, args.repeat)
    if args.json:
        print(json.dumps(result))
        return
    print(f"--rerun on a {result['flight_s'] / 60:.0f}-minute flight on {result['machine']}")
    print(
        f"replay {result['replay_s']:.2f} s, recording {result['rerun_s']:.2f} s "
        f"({result['rrd_bytes'] / 1e6:.1f} MB): the recording takes {result['ratio']:.2f}× "
        "the replay"
    )


if __name__ == "__main__":
    main()
