"""Start-up time of the ``nav-tune`` command line, measured in one run.

Each case is a fresh interpreter running ``nav-tune`` (``python -m nav_tune.cli``):
``--help``, ``--version``, and ``info`` on the bundled sample capture, against
a bare ``python -c pass`` as the baseline (the interpreter's own start-up, which
no change to nav_tune can remove). Each figure is the best of ``--repeat``
runs; it prints the seconds and the ratio to the baseline, and with ``--json``
one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

SAMPLE = Path(__file__).resolve().parents[1] / "examples" / "sample_capture.mcap"

CASES: dict[str, list[str]] = {
    "python -c pass": ["-c", "pass"],
    "nav-tune --help": ["-m", "nav_tune.cli", "--help"],
    "nav-tune --version": ["-m", "nav_tune.cli", "--version"],
    "nav-tune info sample_capture.mcap": ["-m", "nav_tune.cli", "info", str(SAMPLE)],
}


def _best(args: list[str], repeat: int) -> float:
    """The shortest wall time of ``repeat`` runs of ``python args``, in seconds."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, *args], capture_output=True, check=True)
        best = min(best, time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="runs per case (best is kept)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args()
    seconds = {name: _best(argv, args.repeat) for name, argv in CASES.items()}
    baseline = seconds["python -c pass"]
    machine = (
        f"{platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    if args.json:
        ratios = {name: s / baseline for name, s in seconds.items()}
        print(json.dumps({"machine": machine, "seconds": seconds, "ratios": ratios}, indent=1))
        return
    print(f"machine: {machine}")
    print(f"{'case':40s} {'s':>7s} {'× python -c pass':>17s}")
    for name, s in seconds.items():
        print(f"{name:40s} {s:7.3f} {s / baseline:17.1f}")


if __name__ == "__main__":
    main()
