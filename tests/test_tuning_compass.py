"""Compass calibration (nav_tune.tuning.compass) on simulated flights whose iron is known.

The simulator's compass reads S·field + h + noise in its own field (declination −5°); the
configuration a user starts from knows none of it (no hard iron, S = I, the declination 3°
off). The earth field's intensity and inclination are set to the World Magnetic Model's
at the simulated site, which the calibration holds (only S·F is observable), so that the
fitted S is comparable with the injected one.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.metrics import errors_against
from nav_tune.replay import driver
from nav_tune.replay.config import ResolvedConfig
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning.compass import (
    MIN_YAW_COVERAGE_DEG,
    auto_reference,
    calibrate_log,
    calibrated_resolved,
    site_field,
    yaw_coverage_deg,
)
from nav_tune.tuning.export.provenance import read_tuned
from nav_tune.tuning.recovery import tuning_truths

SimLog = Callable[..., Log]
HARD_IRON_T = [8e-6, -5e-6, 3e-6]
SOFT_IRON = [[1.05, 0.02, -0.01], [0.02, 0.97, 0.015], [-0.01, 0.015, 1.01]]
SIM_DECLINATION_RAD = math.radians(-5.0)
IMU_LATENCY_S = 0.008


def _iron_log(simulated_log: SimLog, scenario: str, duration_s: float, **extra: Any) -> Log:
    """Seed 1 of ``scenario`` with the iron and the site's field (``extra``: more settings)."""
    site = site_field(simulated_log(scenario, duration_s, seed=1))
    return simulated_log(
        scenario, duration_s, seed=1,
        mag__hard_iron_t=HARD_IRON_T, mag__soft_iron=SOFT_IRON,
        mag__intensity_t=site.intensity_t,
        mag__inclination_deg=math.degrees(site.inclination_rad), **extra,
    )  # fmt: skip


def _uncalibrated(log: Log, *, timing: bool = True) -> ResolvedConfig:
    """What a user starts from: no calibration, the declination 3° off; with ``timing`` the
    GPS latencies the tune would find (a heading from GPS needs them)."""
    resolved = resolve_for_log(log, None)
    values: dict[str, Any] = {
        "mag.hard_iron_t": [0.0, 0.0, 0.0],
        "mag.soft_iron": np.eye(3).tolist(),
        "mag.declination_rad": SIM_DECLINATION_RAD + math.radians(3.0),
        "filter.imu_latency_s": IMU_LATENCY_S,
    }
    if timing:
        truth = tuning_truths(log, IMU_LATENCY_S)
        values["gps.position_latency_s"] = truth["gps_pos_lat"]
        values["gps.velocity_latency_s"] = truth["gps_vel_lat"]
    return ResolvedConfig(resolved.config.with_values(values), resolved.sources, resolved.path)


def _soft_elements(matrix: list[list[float]]) -> list[float]:
    m = np.asarray(matrix)
    return [m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2]]


def _replay_yaw_rms_deg(log: Log, resolved: ResolvedConfig) -> float:
    config = resolved.config
    inputs = driver.replay_inputs(log, config)
    result = driver.replay(inputs, config, driver.initial_state(log, inputs, config))
    names = ("pn_m", "pe_m", "pd_m", "vn_mps", "ve_mps", "vd_mps", "qw", "qx", "qy", "qz")
    estimate = {"t_ns": np.round(result.t_s * 1e9).astype(np.int64) + inputs.t0_ns}
    estimate.update({n: result.x[:, i] for i, n in enumerate(names)})
    yaw = errors_against(estimate, log["truth"]).attitude[:, 2]
    return float(np.degrees(np.sqrt(np.mean(yaw**2))))


def test_against_truth_every_injected_term_is_inside_its_interval(
    simulated_log: SimLog,
) -> None:
    log = _iron_log(simulated_log, "aggressive", 120.0)
    fit = calibrate_log(log, _uncalibrated(log, timing=False), "truth")
    p = fit.parameters
    assert fit.yaw_coverage_deg >= MIN_YAW_COVERAGE_DEG
    assert all(p["hard_iron_t"].excited) and all(p["soft_iron"].excited)
    assert p["hard_iron_t"].covers(HARD_IRON_T) == (True,) * 3, p["hard_iron_t"]
    assert p["soft_iron"].covers(_soft_elements(SOFT_IRON)) == (True,) * 6, p["soft_iron"]
    assert p["declination_rad"].covers(SIM_DECLINATION_RAD) == (True,), p["declination_rad"]
    assert p["inclination_rad"].excited == (True,)
    # Before: 3° of declination and 9 µT of iron; after: the compass's own noise.
    assert fit.heading_rms_deg["before"] > 5.0
    assert fit.heading_rms_deg["after"] < 0.2
    assert fit.field_rms_ut["after"] < 0.1 < fit.field_rms_ut["before"]
    assert fit.outliers < 0.02 * fit.readings


def test_against_the_smoother_the_tuned_replay_heading_error_is_below_half_a_degree(
    simulated_log: SimLog, caplog: pytest.LogCaptureFixture
) -> None:
    """The product's reference: the smoother with the magnetometer off, its heading from GPS
    against the IMU at the GPS timing the tune finds. Its own attitude error (a few tenths
    of a degree on this flight) is in the intervals: they hold the injected iron."""
    log = _iron_log(simulated_log, "aggressive", 120.0)
    start = _uncalibrated(log)
    fit = calibrate_log(log, start, "smoother")
    # The reference switched the magnetometer off itself: no "not used" warning for the user.
    assert "not used" not in caplog.text
    p = fit.parameters
    np.testing.assert_allclose(p["hard_iron_t"].value, HARD_IRON_T, atol=0.5e-6)
    np.testing.assert_allclose(p["soft_iron"].value, _soft_elements(SOFT_IRON), atol=0.01)
    assert abs(p["declination_rad"].value[0] - SIM_DECLINATION_RAD) < math.radians(0.5)
    assert p["hard_iron_t"].covers(HARD_IRON_T) == (True,) * 3, p["hard_iron_t"]
    assert p["soft_iron"].covers(_soft_elements(SOFT_IRON)) == (True,) * 6, p["soft_iron"]
    assert p["declination_rad"].covers(SIM_DECLINATION_RAD) == (True,), p["declination_rad"]
    # …and say something: at Table 2's GPS σ (5 cm, 5× this flight's) the smoother states a
    # tilt σ of ~0.75°, 5× its error, and a heading σ of ~2.7°, so the hard iron's interval
    # is ±1.5 µT here (not 9 µT) and the declination's ±2.6°.
    assert all(hi - lo < 4e-6 for lo, hi in p["hard_iron_t"].ci95), p["hard_iron_t"].ci95
    lo, hi = p["declination_rad"].ci95[0]
    assert hi - lo < math.radians(6.0), p["declination_rad"].ci95
    truth_lat = tuning_truths(log, IMU_LATENCY_S)["mag_lat"]
    assert abs(p["latency_s"].value[0] - truth_lat) < 0.01
    assert fit.heading_rms_deg["after"] < 1.0
    before = _replay_yaw_rms_deg(log, start)
    after = _replay_yaw_rms_deg(log, calibrated_resolved(start, fit))
    assert after < 0.5 < before, (before, after)


def test_a_hover_keeps_the_horizontal_iron_and_says_which_turns_would_place_it(
    simulated_log: SimLog,
) -> None:
    log = _iron_log(simulated_log, "fig18", 45.0)
    fit = calibrate_log(log, _uncalibrated(log, timing=False), "truth")
    hard = fit.parameters["hard_iron_t"]
    assert fit.yaw_coverage_deg < 90.0
    assert hard.excited[:2] == (False, False) and hard.value[:2] == (0.0, 0.0)
    assert all(math.isnan(x) for x in hard.ci95[0])
    assert f"turns through at least {MIN_YAW_COVERAGE_DEG:.0f}°" in hard.note
    assert not any(fit.parameters["soft_iron"].excited)
    assert fit.parameters["intensity_t"].excited == (False,)
    assert fit.parameters["intensity_t"].value == (fit.intensity_t,)  # the model's, kept
    # What the turns would have placed is not claimed, so the heading is not "fixed" either.
    assert fit.heading_rms_deg["after"] > 1.0


def test_a_site_field_the_model_gets_wrong_is_measured_with_the_iron_configured(
    simulated_log: SimLog,
) -> None:
    """The simulator's default field (47.5 µT) is 2 % weaker than the World Magnetic
    Model's at its site. With the iron the configuration knows (the simulator's vehicle
    facts), the field magnitude gives the site's intensity within its interval; the soft
    iron, fitted with the model's F held (what the readings fix is S·F), comes out scaled
    by F_site / F_model."""
    log = simulated_log(
        "aggressive", 60.0, seed=1, mag__hard_iron_t=HARD_IRON_T, mag__soft_iron=SOFT_IRON
    )
    fit = calibrate_log(log, resolve_for_log(log, None), "truth")
    intensity = fit.parameters["intensity_t"]
    site_t = 4.75e-5  # sim/config.py's mag.intensity_t
    assert abs(fit.intensity_t - site_t) > 0.015 * site_t  # the model is wrong here
    assert intensity.excited == (True,) and intensity.covers(site_t) == (True,), intensity
    assert intensity.ci95[0][1] - intensity.ci95[0][0] < 0.002 * site_t
    expected = np.array(_soft_elements(SOFT_IRON)) * site_t / fit.intensity_t
    np.testing.assert_allclose(fit.parameters["soft_iron"].value, expected, atol=2e-3)


def test_auto_calibrates_a_flight_that_turned_and_says_why_not_otherwise(
    simulated_log: SimLog,
) -> None:
    """``tune --compass auto`` (the default): the aggressive flight turned through the whole
    circle, so it is calibrated against the smoother; the fig18 hover did not, and a
    configuration that does not fuse the compass is not calibrated either — each says why."""
    turned = _iron_log(simulated_log, "aggressive", 60.0)
    reference, why = auto_reference(turned, resolve_for_log(turned, None))
    assert reference == "smoother" and why.startswith("calibrated against the smoother")
    hover = _iron_log(simulated_log, "fig18", 45.0)
    reference, why = auto_reference(hover, resolve_for_log(hover, None))
    covered = float(why.split("covered ")[1].split("°")[0])
    assert reference is None and covered < 90.0 and "--compass smoother" in why
    off = resolve_for_log(turned, None)
    off = ResolvedConfig(off.config.with_values({"mag.enabled": False}), off.sources, off.path)
    reference, why = auto_reference(turned, off)
    assert reference is None and "[mag] enabled = false" in why


def test_yaw_coverage_counts_the_ten_degree_bins_visited() -> None:
    assert yaw_coverage_deg(np.radians(np.arange(0.0, 360.0, 1.0))) == 360.0
    assert yaw_coverage_deg(np.radians([5.0, 6.0, 15.0, -5.0])) == 30.0  # -5° is 355°
    assert yaw_coverage_deg(np.zeros(0)) == 0.0


def test_tune_compass_writes_the_calibration_with_its_provenance(
    simulated_log: SimLog, tmp_path: Path
) -> None:
    """`nav-tune tune --compass truth`: the calibration in --json and in the tuned TOML, each
    key's source comment the export's grammar, and the tune's validation against the
    input configuration."""
    log = _iron_log(simulated_log, "aggressive", 60.0)
    path = tmp_path / "iron.mcap"
    save_log(log, path)
    config = tmp_path / "start.toml"
    config.write_text(
        "[mag]\nhard_iron_t = [0.0, 0.0, 0.0]\nsoft_iron = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], "
        "[0.0, 0.0, 1.0]]\n",
        encoding="utf-8",
    )
    tuned = tmp_path / "tuned.toml"
    done = subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", "tune", str(path), "--config", str(config),
         "--compass", "truth", "-o", str(tuned), "--json"],
        capture_output=True, text=True, timeout=1200, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    compass = result["compass"]
    assert compass["reference"] == "truth"
    np.testing.assert_allclose(compass["hard_iron_t"]["value"], HARD_IRON_T, atol=0.2e-6)
    assert compass["heading_rms_deg"]["after"] < 0.5 < compass["heading_rms_deg"]["before"]
    # The export reads each element's method and interval back from the tuned TOML.
    exported = read_tuned(tuned)
    for key, n in (("mag.hard_iron_t", 3), ("mag.soft_iron", 9)):
        for i in range(n):
            provenance = exported.of(key, i)
            assert provenance.method == "compass" and provenance.ci95 is not None, (key, i)
    lo, hi = exported.of("mag.hard_iron_t", 0).ci95 or (0.0, 0.0)
    assert lo <= HARD_IRON_T[0] <= hi
    changed = {c["key"] for c in result["changed"]}
    assert {"mag.hard_iron_t", "mag.soft_iron"} <= changed
    mag = result["validation"]["log"]
    assert mag["after"]["sensors"]["mag"]["rejected"] <= mag["before"]["sensors"]["mag"]["rejected"]
