"""EKF replay speed: the C++ batch driver against the numpy oracle, in one run.

Both engines replay the same long simulated mission (``nav-tune simulate --scenario
mission``: 30 minutes, 100 Hz IMU, GPS 5 Hz, magnetometer 20 Hz, sonar and radar
10 Hz) with the same configuration, in the two covariance modes of the issue: P
propagated at every IMU sample, and at the thesis' 20 Hz. The figure is IMU samples
per second of wall time (one core; the C++ runs with the GIL released), best of
``--repeat`` runs for the C++ on each kernel this machine runs (the baseline build, and
the x86-64-v3 build that the replay picks where the CPU has AVX2/FMA:
nav_tune.replay.kernel), one run for the numpy oracle (it takes tens of seconds). The
outputs are also compared: the oracle is an independent check.

Usage: ``python bench/bench_replay.py [--log mission_log.mcap] [--repeat 20] [--json]``.
Without ``--log`` the mission is simulated and decoded first (about a minute), and
kept in build/bench/ for the next run (bench/_missions.py).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
from _missions import mission_log

from nav_tune.estimation import ReplayResult
from nav_tune.log import Log
from nav_tune.logfile import load_log
from nav_tune.replay import driver, kernel
from nav_tune.replay.config import FilterConfig, resolve_config
from nav_tune.replay.oracle import oracle_replay

MODES = {"every sample": 0.0, "20 Hz (thesis)": 0.05}


def _mission_log(path: Path | None) -> Log:
    return load_log(path) if path is not None else mission_log(30)


def _native_rate(
    inputs: Any, cfg: FilterConfig, init: Any, repeat: int
) -> tuple[float, ReplayResult]:
    best, result = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = driver.replay(inputs, cfg, init)
        best = min(best, time.perf_counter() - t0)
    assert result is not None
    return result.imu_samples / best, result


def _oracle_rate(inputs: Any, cfg: FilterConfig, init: Any) -> tuple[float, ReplayResult]:
    t0 = time.perf_counter()
    result = oracle_replay(inputs, cfg, init, cfg.replay.output_interval_s)
    return result.imu_samples / (time.perf_counter() - t0), result


def _machine() -> str:
    """CPU model and core count (from /proc/cpuinfo where there is one)."""
    model = platform.processor() or platform.machine()
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text(encoding="utf-8", errors="replace").splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    return f"{model}, {os.cpu_count()} cores"


def run(log: Log, repeat: int) -> dict[str, Any]:
    base = resolve_config(None, log.vehicle, origin=log.origin).config
    inputs = driver.replay_inputs(log, base)
    init = driver.initial_state(log, inputs, base)
    rows = []
    for label, interval in MODES.items():
        cfg = dataclasses.replace(base, covariance_interval_s=interval)
        numpy_rate, oracle = _oracle_rate(inputs, cfg, init)
        for name in kernel.available():
            with kernel.forced(name):
                native_rate, native = _native_rate(inputs, cfg, init, repeat)
            rows.append(
                {
                    "covariance": label,
                    "kernel": name,
                    "imu_samples": native.imu_samples,
                    "cpp_samples_per_s": native_rate,
                    "numpy_samples_per_s": numpy_rate,
                    "ratio": native_rate / numpy_rate,
                    "max_state_difference": float(np.abs(native.x - oracle.x).max()),
                }
            )
    return {
        "flight_s": float(inputs.imu.t_s[-1] - inputs.imu.t_s[0]),
        "machine": _machine(),
        "python": platform.python_version(),
        "modes": rows,
    }


def _print(result: dict[str, Any]) -> None:
    print(f"EKF replay of a {result['flight_s'] / 60:.0f}-minute mission on {result['machine']}")
    print(
        f"{'covariance':<16} {'kernel':<10} {'C++ samples/s':>14} {'numpy samples/s':>16}"
        f" {'ratio':>8} {'max |Δx|':>10}"
    )
    for r in result["modes"]:
        print(
            f"{r['covariance']:<16} {r['kernel']:<10} {r['cpp_samples_per_s']:>14,.0f}"
            f" {r['numpy_samples_per_s']:>16,.0f} {r['ratio']:>7,.0f}×"
            f" {r['max_state_difference']:>10.1e}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--log", type=Path, help="normalized log to replay (default: the mission)")
    parser.add_argument(
        "--repeat", type=int, default=20, help="C++ runs per mode and kernel (best is kept)"
    )
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    result = run(_mission_log(args.log), args.repeat)
    if args.json:
        print(json.dumps(result))
    else:
        _print(result)


if __name__ == "__main__":
    main()
