"""``nav-tune demo`` end to end: the README's main job, as a user runs it.

One run (about two minutes on an idle 2-core machine) simulates, decodes, replays, smooths,
tunes and replays again; the checks read what it printed and what it wrote.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.logfile import load_log
from nav_tune.metrics import errors_against
from nav_tune.tuning.recovery import tuning_truths

from .test_report import on_terminal
from .test_report_browser import CHROMIUM, _open


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], str]:
    """The demo's JSON and what it drew on its terminal (stderr a pseudo-terminal)."""
    out = tmp_path_factory.mktemp("demo") / "out"  # made by the demo
    return on_terminal("demo", "-o", str(out))


@pytest.fixture(scope="module")
def demo(demo_run: tuple[dict[str, Any], str]) -> dict[str, Any]:
    return demo_run[0]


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


def test_every_row_of_the_table_meets_its_target(demo: dict[str, Any]) -> None:
    """Issue 17's criterion, every row: the IMU's σ within 15 % where the flight excited it
    (an unexcited one keeps its prior and says so), the compass's terms and the
    magnetometer's latency inside their 95 % intervals — the truths from the simulator's
    record (the hard iron, the site's declination, the magnetometer's host-time delay)."""
    truths = tuning_truths(load_log(demo["files"]["log"]), 0.008)
    found = {r["parameter"]: r for r in demo["found"]}
    for i, a in enumerate("xyz"):
        row = found[f"compass hard iron {a}"]
        assert row["lo"] <= truths[f"hard_iron{i}"] <= row["hi"], row
    row = found["compass declination"]
    assert row["lo"] <= truths["declination"] <= row["hi"], row
    row = found["mag latency"]
    assert row["lo"] <= truths["mag_lat"] <= row["hi"], row
    row = found["IMU gyro σ"]
    assert row["excited"] and abs(row["value"] / truths["gyro_sigma"] - 1.0) <= 0.15, row
    for r in demo["found"]:
        assert r["met"] is not False, r
        assert r["met"] is not None or not r["excited"], r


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


def test_every_long_stage_draws_a_progress_bar(demo_run: tuple[dict[str, Any], str]) -> None:
    """Simulation, decoding, replays, tuning and the smoothing of the reference (through its
    solver's iterations) each draw a bar on a terminal."""
    terminal = demo_run[1]
    for stage in ("writing capture", "decoding", "replay", "tune (replays)", "smooth",
                  "LM iteration 1, error"):  # fmt: skip
        assert stage in terminal, stage


def _embedded(html: Path) -> dict[str, Any]:
    text = html.read_text(encoding="utf-8")
    found = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', text)
    assert found is not None
    numbers: dict[str, Any] = json.loads(found.group(1))
    return numbers


@pytest.mark.skipif(CHROMIUM is None, reason="Debian's chromium is not installed")
def test_the_reports_tuning_plots_are_drawn(demo: dict[str, Any]) -> None:
    """In Chromium: the latency profiles with the three methods' marks at their values; the
    Allan deviation's curves are the sidecar's numbers, its N marks the tune's values on
    their fitted lines, its K bounds the curves' last upper bounds; the compass fit's three
    plots."""
    html = Path(demo["files"]["report"])
    sidecar = json.loads(Path(demo["files"]["tune_result"]).read_text(encoding="utf-8"))
    numbers = _embedded(html)
    opened = _open(html)
    assert opened["errors"] == [] and opened["dialogs"] == []
    traces = opened["traces"]
    for div in ("before-after", "allan", "compass-heading", "compass-field", "compass-horizontal"):
        assert div in traces, div
    for name, found in numbers["tuning"]["latency"]["latencies"].items():
        assert set(found["methods"]) == {"likelihood", "smoother", "xcorr"}, name
        marks = {t["name"].split(" ")[0]: t["x"] for t in traces[f"latency-{name}"]
                 if t["name"].split(" ")[0] in ("likelihood", "smoother", "cross-correlation")}  # fmt: skip
        assert set(marks) == {"likelihood", "smoother", "cross-correlation"}, name
        for method, label in (("likelihood", "likelihood"), ("smoother", "smoother"),
                              ("xcorr", "cross-correlation")):  # fmt: skip
            assert marks[label] == pytest.approx([1e3 * found["methods"][method]["value"]])
    allan = {t["name"]: t for t in traces["allan"]}
    curves = sidecar["curves"]["allan"]
    assert len(curves) == 6
    for c in curves:
        drawn = allan[f"{c['sensor']} {c['axis']}"]
        assert drawn["x"] == pytest.approx(c["tau_s"], rel=1e-12)
        assert drawn["y"] == pytest.approx(c["adev"], rel=1e-12)
        assert c["white_fit_s"] is not None  # the 13-s static stretch shows the −½ slope
        n = sidecar["allan"][f"{c['sensor']}_noise_density"]["value"]["xyz".index(c["axis"])]
        mark = allan[f"{c['sensor']} {c['axis']}: N read at τ = 1 s"]
        assert mark["x"] == [1.0] and mark["y"] == pytest.approx([n])
        line = next(t for k, t in allan.items() if k.startswith(f"{c['sensor']} {c['axis']}: N = "))
        lo, hi = c["white_fit_s"]
        assert min(line["x"]) >= lo * (1 - 1e-9) and max(line["x"]) <= hi * (1 + 1e-9)
        for tau, sigma in zip(line["x"], line["y"], strict=True):
            assert sigma == pytest.approx(n / math.sqrt(tau), rel=1e-9)
        # 13 s show no +½ slope: K's bound, the +½ line through the longest τ's upper bound.
        k = sidecar["allan"][f"{c['sensor']}_bias_rw"]
        assert c["walk_fit_s"] is None and not k["excited"]["xyz".index(c["axis"])]
        bound = next(t for name, t in allan.items()
                     if name.startswith(f"{c['sensor']} {c['axis']}: K ≤"))  # fmt: skip
        assert bound["x"][-1] == pytest.approx(c["tau_s"][-1])
        assert bound["y"][-1] == pytest.approx(c["hi"][-1], rel=1e-9)
    segment = sidecar["curves"]["allan_segment_s"]
    assert 90.0 < segment[0] < segment[1] < 107.0
