"""Write (or check) the replay golden file: the EKF's output on a fixed simulated flight.

The flight is the thesis' figure 18 (take-off, climb beyond the sonar's range and
back), 30 s, seed 11, replayed with the default configuration (Table 2, the vehicle
facts the simulator records). The golden file keeps every 50th estimate row (time,
17 states, covariance diagonal) and, per sensor, the status counts and the sum of
NIS, in shortest-repr decimal text so that a diff shows what moved.

``tests/test_replay_golden.py`` compares a fresh replay with the file (rtol 1e-9):
a rounding-level change (a different summation order) passes, a change of the
filter's numbers does not. After an intended change, regenerate with
``make golden`` (``python tools/make_replay_golden.py tests/golden/replay_fig18.json``)
and commit the diff.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from nav_tune.commands.simulate import simulate_capture
from nav_tune.parsers.ingest import ingest
from nav_tune.replay.run import run_replay

SCENARIO, DURATION_S, SEED, ROW_STEP = "fig18", 30.0, 11, 50


def golden_record() -> dict[str, Any]:
    """Simulate, decode and replay the golden flight; the record the file holds."""
    with tempfile.TemporaryDirectory() as tmp:
        capture = Path(tmp) / "capture.mcap"
        simulate_capture(SCENARIO, capture, duration_s=DURATION_S, seed=SEED)
        log = ingest([capture])
    result = run_replay(log).result
    rows = slice(0, None, ROW_STEP)
    return {
        "flight": {"scenario": SCENARIO, "duration_s": DURATION_S, "seed": SEED},
        "row_step": ROW_STEP,
        "init_t_s": result.init_t_s,
        "imu_samples": result.imu_samples,
        "t_s": result.t_s[rows].tolist(),
        "x": result.x[rows].tolist(),
        "p_diag": result.p_diag[rows].tolist(),
        "innovations": {
            name: {
                "status_counts": np.bincount(inn.status, minlength=7).tolist(),
                "nis_sum": float(np.nansum(inn.nis)),
            }
            for name, inn in result.innovations.items()
        },
    }


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python tools/make_replay_golden.py OUT.json", file=sys.stderr)
        return 2
    text = json.dumps(golden_record(), indent=1) + "\n"
    Path(argv[0]).write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
