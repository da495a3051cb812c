"""``nav-tune report``: the HTML report's numbers against values computed independently,
its determinism, its escaping of log strings, and its refusal of bad inputs (issue 17)."""

from __future__ import annotations

import json
import math
import os
import pty
import re
import shutil
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.estimatefile import result_from_log
from nav_tune.estimation import gate_rejected
from nav_tune.log import Log, PortStats, Stream
from nav_tune.logfile import load_log, save_log
from nav_tune.metrics import errors_against, rms_summary
from nav_tune.reports import write_report
from nav_tune.tuning.recovery import tuning_truths

from .test_tuning import CLEAN

SimLog = Callable[..., Log]
EVIL_SCRIPT = "<script>alert(1)</script>"
EVIL_IMG = '"><img src=x onerror=alert(1)>'
UNCALIBRATED_COMPASS = """
[mag]
hard_iron_t = [0.0, 0.0, 0.0]
soft_iron = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
"""
# The plots every report has (the per-sensor ones come three a sensor).
TRAJECTORY_PLOTS = ("plan", "altitude", "position", "velocity", "attitude", "biases")


def cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", *map(str, args)],
        capture_output=True, text=True, check=False, timeout=600,
    )  # fmt: skip


def ok(*args: str | Path) -> dict[str, Any]:
    """``nav-tune ARGS --json`` that must succeed: its JSON."""
    run = cli(*args, "--json")
    assert run.returncode == 0, run.stderr
    out: dict[str, Any] = json.loads(run.stdout)
    return out


def evil_log(log: Log) -> Log:
    """``log`` with script and tag injections in a stream name, a port name, a message
    name and a vehicle fact's name and value (a copy: the session's log is not touched)."""
    imu = log["imu"]
    streams = dict(log.streams)
    streams[f"imu.{EVIL_SCRIPT}"] = Stream(f"imu.{EVIL_SCRIPT}", dict(imu.columns), dict(imu.meta))
    ports = dict(log.ports)
    ports[EVIL_IMG] = PortStats(protocol="ubx", bytes=10, frames=1, messages={EVIL_SCRIPT: 1})
    vehicle = {**log.vehicle, EVIL_SCRIPT: EVIL_IMG}
    return Log(streams=streams, origin=log.origin, vehicle=vehicle, ports=ports,
               metadata=dict(log.metadata))  # fmt: skip


@pytest.fixture(scope="module")
def flight(simulated_log: SimLog, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 40-s aggressive flight with its replay and smoother files, written by the CLI."""
    folder = tmp_path_factory.mktemp("report")
    log = folder / "flight.mcap"
    save_log(simulated_log("aggressive", 40.0, seed=5, **CLEAN), log)
    estimate, reference = folder / "estimate.mcap", folder / "reference.mcap"
    ok("replay", log, "-o", estimate)
    ok("smooth", log, "-o", reference)
    return {"folder": folder, "log": log, "estimate": estimate, "reference": reference}


@pytest.fixture(scope="module")
def tuned(flight: dict[str, Path]) -> Path:
    """``nav-tune tune -o tuned.toml --compass truth`` of the flight, from a configuration
    that knows nothing of the compass's iron (the simulator's vehicle facts give it): the
    TOML and its tune.json sidecar (the compass calibrated against the simulated attitude)."""
    toml = flight["folder"] / "tuned.toml"
    start = flight["folder"] / "uncalibrated.toml"
    start.write_text(UNCALIBRATED_COMPASS, encoding="utf-8")
    out = ok("tune", flight["log"], "--config", start, "-o", toml, "--compass", "truth")
    assert out["tune_json"] == str(flight["folder"] / "tuned.tune.json")
    return toml


def on_terminal(*args: str | Path) -> tuple[dict[str, Any], str]:
    """``nav-tune ARGS --json`` that must succeed, its stderr a terminal (a pseudo-terminal,
    so that the progress bars draw): its JSON and what it drew there."""
    primary, secondary = pty.openpty()
    drawn = bytearray()

    def drain() -> None:  # a full pty would block the command
        while True:
            try:
                chunk = os.read(primary, 65536)
            except OSError:  # the command ended: the terminal closed
                return
            if not chunk:
                return
            drawn.extend(chunk)

    reader = threading.Thread(target=drain)
    reader.start()
    try:
        run = subprocess.run(
            [sys.executable, "-m", "nav_tune.cli", *map(str, args), "--json"],
            stdout=subprocess.PIPE, stderr=secondary, text=True, check=False, timeout=600,
        )  # fmt: skip
    finally:
        os.close(secondary)
        reader.join(timeout=10)
        os.close(primary)
    terminal = drawn.decode("utf-8", errors="replace")
    assert run.returncode == 0, terminal
    out: dict[str, Any] = json.loads(run.stdout)
    return out, terminal


@pytest.fixture(scope="module")
def tuned_report(flight: dict[str, Path], tuned: Path) -> tuple[Path, dict[str, Any], str]:
    """``report --tuned`` with the replay given and the reference computed (smoothed at the
    tuned configuration with the GPS time offsets calibrated), on a terminal: the page, its
    numbers and what the progress bars drew."""
    html = flight["folder"] / "tuned.html"
    out, terminal = on_terminal("report", flight["log"], "--estimate", flight["estimate"],
                                "--tuned", tuned, "-o", html)  # fmt: skip
    return html, out, terminal


def _counts(estimate: Path) -> dict[str, tuple[int, int, int]]:
    """(updates, accepted, gate-rejected wholly or in part, a reset included) per sensor,
    read straight off the estimate file's innovation streams."""
    out = {}
    for s in load_log(estimate).of_kind("innovation"):
        status = s["status"]
        rejected = int(np.sum(gate_rejected(status)))
        out[s.meta["sensor"]] = (len(status), int(np.sum(status == 0)), rejected)
    return out


def test_report_of_a_replay_alone(flight: dict[str, Path]) -> None:
    """The counts against the innovation records, the position RMS against nav_tune.metrics
    on the truth, and a page holding plotly.js once and every plot."""
    html = flight["folder"] / "replay.html"
    out = ok("report", flight["log"], "--estimate", flight["estimate"], "--no-reference",
             "-o", html)  # fmt: skip
    replay = out["estimates"]["replay"]
    assert set(out["estimates"]) == {"replay"}
    counts = _counts(flight["estimate"])
    assert {"gps_position", "gps_velocity", "mag"} <= set(counts)
    for sensor, (n, accepted, rejected) in counts.items():
        s = replay["sensors"][sensor]
        assert (s["updates"], s["accepted"], s["rejected"]) == (n, accepted, rejected), sensor
    est = load_log(flight["estimate"])
    err = errors_against(est["estimate"], load_log(flight["log"])["truth"])
    expected = rms_summary(err)["position_rms_m"]
    assert replay["errors"]["truth"]["position_rms_m"] == pytest.approx(expected, rel=1e-12)
    assert 0.0 < expected < 5.0
    log = load_log(flight["log"])
    assert log.ports and set(out["overview"]["ports"]) == set(log.ports)
    for name, port in log.ports.items():
        shown = out["overview"]["ports"][name]
        for key in ("bytes", "frames", "crc_errors", "skipped_bytes", "truncated"):
            assert shown[key] == getattr(port, key), (name, key)
    assert out["overview"]["streams"]["imu"]["count"] == len(log["imu"])
    text = html.read_text(encoding="utf-8")
    assert text.count("Plotly.newPlot") == 1  # the draw loop
    assert len(re.findall(r"plotly\.js v\d", text)) == 1  # the library embedded once
    ids = re.findall(r'<div class="plot" id="([^"]+)"', text)
    assert ids[: len(TRAJECTORY_PLOTS)] == list(TRAJECTORY_PLOTS)
    assert len(ids) == len(TRAJECTORY_PLOTS) + 3 * len(counts)
    assert "http://" not in text.split("<body>")[1] and "https://" not in text.split("<body>")[1]


def test_report_with_a_reference(flight: dict[str, Path]) -> None:
    """The replay's errors against the smoother's reference: nav_tune.metrics on the two
    files; the reference's own sensor counts from its records."""
    html = flight["folder"] / "reference.html"
    out = ok("report", flight["log"], "--estimate", flight["estimate"],
             "--reference", flight["reference"], "-o", html)  # fmt: skip
    est, ref = load_log(flight["estimate"]), load_log(flight["reference"])
    err = errors_against(est["estimate"], ref["estimate"].columns)
    got = out["estimates"]["replay"]["errors"]["reference"]
    assert got["position_rms_m"] == pytest.approx(rms_summary(err)["position_rms_m"], rel=1e-12)
    assert got["samples"] == len(err) > 1000
    for sensor, (n, accepted, _) in _counts(flight["reference"]).items():
        s = out["estimates"]["reference"]["sensors"][sensor]
        assert (s["updates"], s["accepted"]) == (n, accepted)


def test_report_computes_what_it_is_not_given(flight: dict[str, Path]) -> None:
    """No --estimate, no --reference: the replay and the smoother run, and give the same
    numbers as their files."""
    out = ok("report", flight["log"], "-o", flight["folder"] / "computed.html")
    replay = out["estimates"]["replay"]
    for sensor, (n, accepted, rejected) in _counts(flight["estimate"]).items():
        s = replay["sensors"][sensor]
        assert (s["updates"], s["accepted"], s["rejected"]) == (n, accepted, rejected)
    assert "reference" in out["estimates"]
    assert "reference" in replay["errors"]


def test_the_same_inputs_give_the_same_bytes(flight: dict[str, Path], tmp_path: Path) -> None:
    log, est, ref = (load_log(flight[k]) for k in ("log", "estimate", "reference"))
    a, b = tmp_path / "a.html", tmp_path / "b.html"
    for path in (a, b):
        write_report(path, log, est, log_name="flight.mcap", reference=ref)
    assert a.read_bytes() == b.read_bytes()
    assert 4e6 < a.stat().st_size < 12e6  # plotly.js (4.6 MB) and the decimated plots


def test_report_with_a_tuned_configuration(
    flight: dict[str, Path], tuned: Path, tuned_report: tuple[Path, dict[str, Any], str]
) -> None:
    """--tuned with its sidecar: the parameter table is the tune's, the latency profiles are
    plotted, the tuned replay's counts are its own replay's; without the sidecar: the table
    from the TOML's comments and a note."""
    html, out, _ = tuned_report
    sidecar = json.loads((flight["folder"] / "tuned.tune.json").read_text(encoding="utf-8"))
    rows = {r["parameter"]: r for r in out["tuning"]["parameters"]}
    assert out["tuning"]["sidecar"] is True
    latency = sidecar["gps"]["position_latency_s"]
    assert rows["gps.position_latency_s"]["value"] == latency["value"]
    assert rows["gps.position_latency_s"]["ci95"] == latency["ci95"]
    profiles = sidecar["curves"]["latency_profiles"]
    assert set(profiles) == {"gps_position_latency_s", "gps_velocity_latency_s"}
    text = html.read_text(encoding="utf-8")
    for name in profiles:
        assert f'id="latency-{name}"' in text
    assert 'id="before-after"' in text
    tuned_est = flight["folder"] / "tuned_estimate.mcap"
    ok("replay", flight["log"], "--config", tuned, "-o", tuned_est)
    for sensor, (n, accepted, rejected) in _counts(tuned_est).items():
        s = out["estimates"]["tuned"]["sensors"][sensor]
        assert (s["updates"], s["accepted"], s["rejected"]) == (n, accepted, rejected)
    # The TOML alone, elsewhere: no sidecar.
    alone = flight["folder"] / "alone" / "tuned.toml"
    alone.parent.mkdir(exist_ok=True)
    shutil.copyfile(tuned, alone)
    out = ok("report", flight["log"], "--estimate", flight["estimate"], "--no-reference",
             "--tuned", alone, "-o", flight["folder"] / "alone.html")  # fmt: skip
    assert out["tuning"]["sidecar"] is False
    from_toml = {r["parameter"]: r for r in out["tuning"]["parameters"]}
    assert from_toml["gps.position_latency_s"]["value"] == pytest.approx(latency["value"])
    assert "need the sidecar" in (flight["folder"] / "alone.html").read_text(encoding="utf-8")


def with_gap(log: Log, stream: str, start_s: float, end_s: float) -> Log:
    """``log`` with ``stream``'s samples between ``start_s`` and ``end_s`` (s from its first
    sample) left out (a copy)."""
    s = log[stream]
    t = (s.t_ns - s.t_ns[0]) * 1e-9
    keep = (t < start_s) | (t >= end_s)
    streams = dict(log.streams)
    streams[stream] = Stream(stream, {k: v[keep] for k, v in s.columns.items()}, dict(s.meta))
    return Log(streams=streams, origin=log.origin, vehicle=log.vehicle, ports=log.ports,
               metadata=log.metadata)  # fmt: skip


def test_strings_from_the_log_are_escaped(
    simulated_log: SimLog, flight: dict[str, Path], tmp_path: Path
) -> None:
    """Injections in a stream, port, message and vehicle-fact name appear only escaped, in the
    HTML text and in the embedded JSON; a 3-s hole in the GPS velocity is a warned-of gap."""
    log = evil_log(simulated_log("aggressive", 40.0, seed=5, **CLEAN))
    log = with_gap(log, "gps_velocity", 20.0, 23.0)
    interval = float(np.median(np.diff(log["gps_velocity"].t_ns))) * 1e-9
    path = tmp_path / "evil.mcap"
    save_log(log, path)
    html = tmp_path / "evil.html"
    out = ok("report", path, "--no-reference", "-o", html)
    assert f"imu.{EVIL_SCRIPT}" in out["overview"]["streams"]
    gaps = out["overview"]["streams"]["gps_velocity"]["gaps"]
    assert gaps["count"] == 1
    assert gaps["longest_s"] == pytest.approx(3.0 + interval, abs=0.05)
    assert 20.0 - interval - 0.05 < gaps["longest_at_s"] < 20.0  # the last sample before it
    assert any(w.startswith("gps_velocity: 1 gap(s) in the data") for w in out["warnings"])
    assert out["overview"]["ports"][EVIL_IMG]["messages"] == {EVIL_SCRIPT: 1}
    text = html.read_text(encoding="utf-8")
    body = text.split("<body>", 1)[1]
    assert EVIL_SCRIPT not in body and "<img" not in body
    assert "&lt;script&gt;alert(1)&lt;/script&gt;" in body
    assert "&quot;&gt;&lt;img src=x onerror=alert(1)&gt;" in body
    assert "\\u003cscript\\u003ealert(1)\\u003c/script\\u003e" in body  # the embedded JSON


def test_bad_inputs_give_one_clear_error(flight: dict[str, Path], simulated_log: SimLog) -> None:
    missing = cli("report", flight["log"], "--estimate", flight["folder"] / "nope.mcap",
                  "--no-reference", "-o", flight["folder"] / "x.html")  # fmt: skip
    assert missing.returncode == 2
    assert missing.stderr.strip().splitlines() == [
        f"nav-tune report: error: --estimate {flight['folder'] / 'nope.mcap'} does not exist"
    ]
    other = flight["folder"] / "other.mcap"
    other_estimate = flight["folder"] / "other_estimate.mcap"
    save_log(simulated_log("aggressive", 30.0, seed=6, **CLEAN), other)
    ok("replay", other, "-o", other_estimate)
    wrong = cli("report", flight["log"], "--estimate", other_estimate, "--no-reference",
                "-o", flight["folder"] / "x.html")  # fmt: skip
    assert wrong.returncode == 2
    lines = wrong.stderr.strip().splitlines()
    assert len(lines) == 1 and "is an estimate of another log" in lines[0], wrong.stderr
    assert not (flight["folder"] / "x.html").exists()
    # A file that is not an estimate at all.
    notes = cli("report", flight["log"], "--estimate", flight["log"], "--no-reference",
                "-o", flight["folder"] / "x.html")  # fmt: skip
    assert notes.returncode == 2 and "is not an estimate file" in notes.stderr


def test_write_report_takes_computed_inputs(flight: dict[str, Path], tmp_path: Path) -> None:
    """The Python entry point: the numbers it returns are those of the page it wrote."""
    log, est = load_log(flight["log"]), load_log(flight["estimate"])
    numbers = write_report(tmp_path / "r.html", log, est, log_name="flight.mcap")
    text = (tmp_path / "r.html").read_text(encoding="utf-8")
    embedded = re.search(r'<script type="application/json" id="report-data">(.*?)</script>', text)
    assert embedded is not None and json.loads(embedded.group(1)) == numbers
    result = result_from_log(est)
    assert numbers["estimates"]["replay"]["rows"] == len(result.t_s)


def test_the_report_draws_progress_bars(tuned_report: tuple[Path, dict[str, Any], str]) -> None:
    """On a terminal every long part of the report draws its bar: the tuned replay's, and
    the smoother's (the reference it computed) through its solver's iterations. (A stage
    shorter than the bar's refresh, a tenth of a second, may not be drawn: on a loaded
    machine the first iteration was not, and once the second was not.)"""
    terminal = tuned_report[2]
    for stage in ("replay (tuned)", "smooth"):
        assert stage in terminal, stage
    # Which iterations are drawn depends on the machine's speed: two at least, each once.
    drawn = set(re.findall(r"LM iteration (\d+), error", terminal))
    assert len(drawn) >= 2, drawn


def test_the_gps_latency_three_ways(
    flight: dict[str, Path], tuned: Path, tuned_report: tuple[Path, dict[str, Any], str]
) -> None:
    """The likelihood's and the cross-correlation's latencies are the sidecar's; the
    smoother's, from the reference the report smoothed at the tuned configuration, lies
    within 10 ms of what the simulation injected; ``agree`` is whether the excited methods'
    intervals share a point. A reference smoothed without time offsets: no smoother estimate,
    and the figure says why."""
    html, out, _ = tuned_report
    sidecar = json.loads((flight["folder"] / "tuned.tune.json").read_text(encoding="utf-8"))
    truths = tuning_truths(load_log(flight["log"]), 0.008)
    latency = out["tuning"]["latency"]
    assert latency["smoother"].startswith("the reference's GPS time offsets")
    for name, truth in (("gps_position_latency_s", truths["gps_pos_lat"]),
                        ("gps_velocity_latency_s", truths["gps_vel_lat"])):  # fmt: skip
        found = latency["latencies"][name]
        methods = found["methods"]
        assert set(methods) == {"likelihood", "xcorr", "smoother"}, name
        for method in ("likelihood", "xcorr"):
            assert methods[method]["value"] == sidecar["curves"]["latency_profiles"][name][
                "methods"][method]["value"]  # fmt: skip
        smoother = methods["smoother"]
        assert smoother["excited"], name
        # 40 s of flight: 5.7 ms off the position latency (the likelihood's 3.8 ms), seed 5.
        assert abs(smoother["value"] - truth) < 0.010, (name, smoother["value"], truth)
        lo, hi = smoother["ci95"]
        assert lo < smoother["value"] < hi and hi - lo < 0.02
        excited = [m["ci95"] for m in methods.values() if m["excited"] and m["ci95"]]
        assert found["agree"] == (max(c[0] for c in excited) <= min(c[1] for c in excited))
    text = html.read_text(encoding="utf-8")
    assert text.count("smoother (GPS time offsets)") >= 2  # a mark on each latency's figure
    # The flight's reference, smoothed without time offsets: the likelihood's and the
    # cross-correlation's only, and the figure says why.
    without = flight["folder"] / "tuned_given_reference.html"
    out = ok("report", flight["log"], "--estimate", flight["estimate"],
             "--reference", flight["reference"], "--tuned", tuned, "-o", without)  # fmt: skip
    latency = out["tuning"]["latency"]
    assert "without GPS time-offset calibration" in latency["smoother"]
    for found in latency["latencies"].values():
        assert set(found["methods"]) == {"likelihood", "xcorr"}
    assert "without GPS time-offset calibration" in without.read_text(encoding="utf-8")


def _circle(x: list[float], y: list[float]) -> tuple[list[float], float]:
    """The least-squares circle through the points (x, y): its centre and radius."""
    a = np.column_stack([x, y, np.ones(len(x))])
    b = np.square(x) + np.square(y)
    (cx2, cy2, c), *_ = np.linalg.lstsq(a, b, rcond=None)
    cx, cy = cx2 / 2.0, cy2 / 2.0
    return [float(cx), float(cy)], float(np.sqrt(c + cx**2 + cy**2))


def _rms(x: list[float]) -> float:
    return math.sqrt(sum(v * v for v in x) / len(x))


def test_the_magnetometer_fit(
    flight: dict[str, Path], tuned_report: tuple[Path, dict[str, Any], str]
) -> None:
    """The compass calibration's table is the tune's (µT, deg), its hard iron the one the
    simulation injected; the curves' RMS are the calibration's before/after numbers; the
    calibrated horizontal field lies on the circle of radius F cos I; every compass plot is
    on the page."""
    html, out, _ = tuned_report
    sidecar = json.loads((flight["folder"] / "tuned.tune.json").read_text(encoding="utf-8"))
    compass, curves = sidecar["compass"], sidecar["curves"]["compass"]
    truths = tuning_truths(load_log(flight["log"]), 0.008)
    terms = {t["term"]: t for t in out["tuning"]["compass_terms"]}
    for i, axis in enumerate("xy"):
        row = terms[f"hard iron {axis}"]
        assert row["unit"] == "µT" and row["method"] == "compass" and row["excited"]
        assert row["value"] == pytest.approx(compass["hard_iron_t"]["value"][i] * 1e6)
        assert abs(row["value"] - truths[f"hard_iron{i}"] * 1e6) < 0.3, (axis, row["value"])
    declination = terms["declination"]
    assert declination["value"] == pytest.approx(math.degrees(compass["declination_rad"]["value"]))
    assert abs(declination["value"] - math.degrees(truths["declination"])) < 0.5
    assert {"soft iron xx", "inclination", "latency"} <= set(terms)
    intensity = terms["field intensity"]
    assert intensity["unit"] == "µT"
    assert intensity["value"] == pytest.approx(compass["intensity_t"]["value"] * 1e6)
    assert not any(t.startswith("motor") for t in terms)  # no power stream to fit it against
    n = compass["readings"]
    # Fewer readings than compass.CURVE_POINTS: the curves hold every one.
    assert curves["readings"] == n and curves["stride"] == 1 and len(curves["t_s"]) == n
    for which in ("before", "after"):
        heading = curves["heading_error_deg"][which]
        field = curves["field_residual_ut"][which]
        assert len(heading) == len(field) == n
        assert _rms(heading) == pytest.approx(compass["heading_rms_deg"][which], rel=1e-9)
        assert _rms(field) == pytest.approx(compass["field_rms_ut"][which], rel=1e-9)
    assert compass["heading_rms_deg"]["after"] < 0.5 * compass["heading_rms_deg"]["before"]
    # The circle through each set of points (least squares): the raw one about the injected
    # hard iron (the levelled frame turns with the vehicle's heading, the iron with it), the
    # calibrated one about the origin with the radius of the earth field's horizontal part.
    radius = curves["horizontal_radius_ut"]
    for which, centre in (("raw", [truths["hard_iron0"] * 1e6, truths["hard_iron1"] * 1e6]),
                          ("calibrated", [0.0, 0.0])):  # fmt: skip
        fitted, r = _circle(*curves["horizontal_ut"][which])
        assert fitted == pytest.approx(centre, abs=0.3), which
        if which == "calibrated":
            assert r == pytest.approx(radius, rel=0.02)
    text = html.read_text(encoding="utf-8")
    for div in ("compass-terms", "compass-heading", "compass-field", "compass-horizontal"):
        assert f'id="{div}"' in text, div
