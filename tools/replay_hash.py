"""Print one hash per (flight, mode, kernel) of the C++ replay: the check for refactors.

A refactor of the EKF or its replay driver that claims "arithmetic unchanged" must leave
every line of this tool's output unchanged. Each line hashes (SHA-256 of the raw bytes,
in a fixed order) everything a replay produces: the estimate rows (time, 17 states,
covariance diagonal, attitude variances), every innovation record column of every sensor
(time, validity time, status, NIS, gate ratio, innovation, S, R), the final covariance,
the initialisation time and the IMU sample count.

Flights (simulated, then decoded through the real parsers, as ``nav-tune simulate`` +
``ingest``): ``fig18`` (30 s, seed 11: the golden flight), ``aggressive`` (120 s, seed 1)
and, unless ``--quick``, the 30-minute benchmark ``mission`` (seed 3, as bench/_missions.py).
Decoded logs are kept under build/replay_hash/ (the same seed gives the same flight).

Modes: the covariance propagated every IMU sample and at the thesis' 20 Hz; for fig18
also the exact lever-arm and mount Jacobians with the receiver-reported GPS sigma (the
update paths the defaults do not take). Kernels: every one ``nav_tune.replay.kernel``
finds here (baseline, and x86-64-v3 where it runs).

Usage: ``python tools/replay_hash.py [--quick] [--out FILE]``; compare two outputs with
``diff``. After a C++ change, rebuild first (``make .venv/.nav_tune-installed``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from nav_tune.commands.simulate import simulate_capture
from nav_tune.estimation import ReplayResult
from nav_tune.log import Log
from nav_tune.logfile import load_log, save_log
from nav_tune.parsers.ingest import ingest
from nav_tune.replay import driver, kernel
from nav_tune.replay.config import FilterConfig
from nav_tune.replay.run import resolve_for_log

CACHE = Path("build/replay_hash")
FLIGHTS = (("fig18", 30.0, 11), ("aggressive", 120.0, 1), ("mission", 1800.0, 3))
QUICK = ("fig18", "aggressive")


def _every_sample(c: FilterConfig) -> FilterConfig:
    return dataclasses.replace(c, covariance_interval_s=0.0)


def _twenty_hz(c: FilterConfig) -> FilterConfig:
    return dataclasses.replace(c, covariance_interval_s=0.05)


def _exact_jacobians(c: FilterConfig) -> FilterConfig:
    gps = dataclasses.replace(c.gps, lever_arm_jacobian=True, use_receiver_sigma=True)
    sonar = dataclasses.replace(c.sonar, mount_jacobian=True)
    radar = dataclasses.replace(c.radar, mount_jacobian=True)
    return dataclasses.replace(c, covariance_interval_s=0.0, gps=gps, sonar=sonar, radar=radar)


Mode = Callable[[FilterConfig], FilterConfig]
MODES: dict[str, Mode] = {"every-sample": _every_sample, "20Hz": _twenty_hz}
EXTRA_MODES: dict[str, dict[str, Mode]] = {"fig18": {"exact-jacobians": _exact_jacobians}}


def flight_log(scenario: str, duration_s: float, seed: int) -> Log:
    """The decoded simulated flight, from the cache when it is there."""
    path = CACHE / f"{scenario}_{duration_s:g}s_seed{seed}_log.mcap"
    if path.exists():
        return load_log(path)
    CACHE.mkdir(parents=True, exist_ok=True)
    capture = CACHE / f"{scenario}_{duration_s:g}s_seed{seed}_capture.mcap"
    simulate_capture(scenario, capture, duration_s=duration_s, seed=seed)
    log = ingest([capture])
    save_log(log, path)
    capture.unlink()
    return log


def _sensors(result: ReplayResult) -> list[str]:
    """The sensors with records, sorted: a sensor the flight does not have (one added to the
    aid-source table since) leaves the hash of the flight unchanged."""
    return sorted(name for name, inn in result.innovations.items() if len(inn) > 0)


def _arrays(result: ReplayResult) -> Iterator[np.ndarray]:
    """Every output array of a replay, in a fixed order."""
    yield from (result.t_s, result.x, result.p_diag, result.att_var, result.final_p)
    yield np.array([result.init_t_s, float(result.imu_samples)])
    for name in _sensors(result):
        inn = result.innovations[name]
        yield from (inn.t_s, inn.valid_t_s, inn.status, inn.nis, inn.gate_ratio)
        yield from (inn.innovation, inn.s, inn.r)


def result_hash(result: ReplayResult) -> str:
    """SHA-256 over the raw bytes of every output array (with shapes and dtypes)."""
    h = hashlib.sha256()
    for name in _sensors(result):
        h.update(name.encode())
    for a in _arrays(result):
        c = np.ascontiguousarray(a)
        h.update(f"{c.dtype.str}{c.shape}".encode())
        h.update(c.tobytes())
    return h.hexdigest()


def lines(flights: tuple[str, ...]) -> Iterator[str]:
    for scenario, duration_s, seed in FLIGHTS:
        if scenario not in flights:
            continue
        log = flight_log(scenario, duration_s, seed)
        base = resolve_for_log(log, None).config
        inputs = driver.replay_inputs(log, base)
        init = driver.initial_state(log, inputs, base)
        modes = {**MODES, **EXTRA_MODES.get(scenario, {})}
        for mode, make in modes.items():
            cfg = make(base)
            for name in kernel.available():
                with kernel.forced(name):
                    result = driver.replay(inputs, cfg, init)
                yield f"{scenario:<10} {mode:<15} {name:<9} {result_hash(result)}"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--quick", action="store_true", help="skip the 30-minute mission")
    parser.add_argument("--out", type=Path, help="also write the lines to this file")
    args = parser.parse_args(argv)
    flights = QUICK if args.quick else tuple(f[0] for f in FLIGHTS)
    out = []
    for line in lines(flights):
        print(line, flush=True)
        out.append(line)
    if args.out is not None:
        args.out.write_text("\n".join(out) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
