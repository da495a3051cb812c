"""Timing of ``nav-tune play`` → ``nav-tune record`` on this machine, measured in one run.

A simulated flight (fig16, ``--duration`` s, five ports) is played at ``--speed`` over
UDP on localhost into ``nav-tune record``, both as the processes a user starts. Figures:

* play's lateness (write returned − scheduled time), p50 / p99 / max over every read;
* the baseline: the same schedule run by play's own scheduler in this process with a
  sink that does nothing, i.e. the floor the OS's wake-up sets;
* the recording's timing error: after ``nav-tune ingest`` of both files, each decoded
  sample's time in the recording minus its time in the original, less the median
  (one clock offset), p50 / p99 / max of its absolute value.

Prints the milliseconds, play's p99 as a ratio to the baseline's, and the machine (with
``--json`` one JSON object).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from nav_tune.commands.simulate import simulate_capture
from nav_tune.logfile import load_log
from nav_tune.parsers.capture import RawCapture
from nav_tune.parsers.playback import LEAD_S, load_ports, play_port

_NS = 1_000_000_000


class _NoSink:
    """A sink that takes every write and does nothing: only the scheduler is timed."""

    def write(self, data: bytes) -> None:
        pass

    def close(self) -> None:
        pass


def _ms(values: np.ndarray) -> dict[str, float]:
    return {
        "p50": float(np.percentile(values, 50)),
        "p99": float(np.percentile(values, 99)),
        "max": float(values.max()),
    }


def baseline(capture: Path, speed: float) -> dict[str, float]:
    """Lateness (ms) of play's scheduler alone: every port's thread, no I/O."""
    names = [p.name for p in RawCapture(capture).ports]
    plays, _ = load_ports(capture, names)
    t0 = min(p.t_ns[0] for p in plays.values())
    start = time.monotonic_ns() + round(LEAD_S * _NS)
    stop = threading.Event()
    threads = [
        threading.Thread(target=play_port, args=(p, _NoSink(), (start, t0, speed, None), stop))
        for p in plays.values()
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    late = np.concatenate([np.asarray(p.lateness_ns, dtype=np.float64) for p in plays.values()])
    return _ms(late / 1e6)


def _cli(*args: str | Path, **kwargs: Any) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "nav_tune.cli", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kwargs,
    )


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def played_and_recorded(capture: Path, speed: float, folder: Path) -> dict[str, Any]:
    """Play ``capture`` over UDP into ``nav-tune record``; play's report and the file."""
    ports = RawCapture(capture).ports
    numbers = {p.name: _free_udp_port() for p in ports}
    specs = []
    for p in ports:
        extra = "".join(
            f",{k}={v}" for k, v in p.metadata.items() if k not in ("protocol", "device", "baud")
        )
        specs += ["--port", f"{p.name}=udp://127.0.0.1:{numbers[p.name]}:{p.protocol}{extra}"]
    out = folder / "recorded.mcap"
    rec = _cli("record", *specs, "-o", out, "--json")
    assert rec.stderr is not None
    rec.stderr.readline()  # "recording …": every port is open
    targets = [a for n, k in numbers.items() for a in ("--port", f"{n}=udp://127.0.0.1:{k}")]
    play = _cli("play", capture, *targets, "--speed", str(speed), "--json")
    played, err = play.communicate()
    if play.returncode != 0:
        raise SystemExit(f"play failed: {err}")
    time.sleep(0.5)  # the last datagrams are in the recorder's sockets: its stop drains them
    rec.send_signal(signal.SIGINT)
    recorded, err = rec.communicate()
    if rec.returncode != 0:
        raise SystemExit(f"record failed: {err}")
    return {"play": json.loads(played), "record": json.loads(recorded), "file": out}


def timing_error(original: Path, recorded: Path, folder: Path) -> dict[str, float]:
    """|recorded − original − median| of every decoded sample's time, ms."""
    logs = []
    for name, path in (("original", original), ("recorded", recorded)):
        log_path = folder / f"{name}_log.mcap"
        subprocess.run(
            [sys.executable, "-m", "nav_tune.cli", "ingest", str(path), "-o", str(log_path), "-q"],
            check=True,
            capture_output=True,
        )
        logs.append(load_log(log_path))
    a, b = logs
    d = np.concatenate([s.t_ns - a[s.name].t_ns for s in b]).astype(np.float64) / 1e6
    return _ms(np.abs(d - np.median(d)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=30.0, help="flight length, s")
    parser.add_argument("--speed", type=float, default=1.0, help="play speed")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        capture = folder / "flight.mcap"
        simulate_capture("fig16", capture, duration_s=args.duration, seed=1)
        floor = baseline(capture, args.speed)
        run = played_and_recorded(capture, args.speed, folder)
        error = timing_error(capture, run["file"], folder)
    late = run["play"]["lateness_ms"]
    machine = (
        f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    result = {
        "machine": machine,
        "duration_s": args.duration,
        "speed": args.speed,
        "play_lateness_ms": late,
        "scheduler_only_lateness_ms": floor,
        "play_p99_over_scheduler_p99": late["p99"] / floor["p99"],
        "recording_time_error_ms": error,
        "bytes": {n: p["bytes"] for n, p in run["record"]["ports"].items()},
    }
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"machine: {machine}; fig16 {args.duration:g} s, five ports over UDP, ×{args.speed:g}")
    print(f"{'ms':38s} {'p50':>8s} {'p99':>8s} {'max':>8s}")
    for name, v in (
        ("play lateness", late),
        ("scheduler alone (baseline)", floor),
        ("recorded − original sample time", error),
    ):
        print(f"{name:38s} {v['p50']:8.3f} {v['p99']:8.3f} {v['max']:8.3f}")
    print(f"play p99 / baseline p99: {result['play_p99_over_scheduler_p99']:.1f}×")


if __name__ == "__main__":
    main()
