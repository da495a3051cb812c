"""``nav-tune demo`` end to end: the README's main job, as a user runs it.

One run (about two minutes on an idle 2-core machine) simulates, decodes, replays, smooths,
tunes and replays again; the checks read what it printed and what it wrote.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.logfile import load_log
from nav_tune.metrics import errors_against
from nav_tune.tuning.recovery import tuning_truths


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("demo") / "out"  # made by the demo
    run = subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", "demo", "-o", str(out), "--json"],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    result: dict[str, Any] = json.loads(run.stdout)
    return result


def test_every_value_with_a_target_is_recovered_within_it(demo: dict[str, Any]) -> None:
    """The tuning issue's targets (GPS latencies ±5 ms, antenna ±3 cm per axis, GPS and IMU
    noise σ ±15 %), judged against the simulator's own record, not the demo's table."""
    log = load_log(demo["files"]["log"])
    truths = tuning_truths(log, 0.008)
    found = {r["parameter"]: r for r in demo["found"]}
    checks = {
        "GPS position latency": (truths["gps_pos_lat"], 0.005, False),
        "GPS velocity latency": (truths["gps_vel_lat"], 0.005, False),
        **{f"GPS lever arm {a}": (truths[f"arm{i}"], 0.03, False) for i, a in enumerate("xyz")},
        **{f"GPS position σ {a}": (truths[f"pos_sigma{i}"], 0.15, True) for i, a in enumerate("NED")},
        **{f"GPS velocity σ {a}": (truths[f"vel_sigma{i}"], 0.15, True) for i, a in enumerate("NED")},
    }  # fmt: skip
    for name, (truth, tolerance, relative) in checks.items():
        row = found[name]
        assert row["injected"] == pytest.approx(truth)
        allowed = tolerance * (abs(truth) if relative else 1.0)
        assert abs(row["value"] - truth) <= allowed, (name, row["value"], truth)
        assert row["met"], name


def test_the_tuned_configuration_beats_the_starting_one_against_truth(
    demo: dict[str, Any],
) -> None:
    """Recomputed from the files the demo wrote: both estimates against the truth stream."""
    log = load_log(demo["files"]["log"])
    rms = {}
    for name in ("default_estimate", "tuned_estimate"):
        estimate = load_log(demo["files"][name])["estimate"]
        err = errors_against(estimate, log["truth"])
        rms[name] = float(np.sqrt(np.mean(np.sum(err.position**2, axis=1))))
        shown = demo["errors"]["default" if name == "default_estimate" else "tuned"]
        assert shown["position_rms_m"] == pytest.approx(rms[name], rel=1e-6)
    assert rms["tuned_estimate"] < 0.2 * rms["default_estimate"]
    # The compass: uncalibrated iron and a 3° declination error, calibrated to under a degree.
    heading = demo["compass"]["heading_rms_deg"]
    assert heading["before"] > 2.0
    assert heading["after"] < 1.0


def test_every_file_it_names_was_written(demo: dict[str, Any]) -> None:
    files = demo["files"]
    assert set(files) >= {"capture", "log", "start", "reference", "tuned", "tuned_estimate"}
    for path in files.values():
        assert Path(path).stat().st_size > 0, path
    assert "[gps]" in Path(files["tuned"]).read_text(encoding="utf-8")


def test_an_output_that_is_a_file_is_one_clear_error(tmp_path: Path) -> None:
    taken = tmp_path / "taken"
    taken.write_text("x", encoding="utf-8")
    run = subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", "demo", "-o", str(taken)],
        capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert run.returncode == 2
    assert run.stderr.strip() == f"nav-tune demo: error: -o {taken}: not a folder"
