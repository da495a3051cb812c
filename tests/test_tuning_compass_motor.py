"""Motor interference: the ``power`` stream, the simulator's throttle and current, the fit of
the per-axis coefficient (nav_tune.tuning.compass) and its export (COMPASS_MOT*, CAL_MAG0_*COMP).

The simulated flights inject k·I into the compass (k per sensor axis, T/A; I the true battery
current, which follows the thrust), record the current and throttle as MAVLink
BATTERY_STATUS + VFR_HUD on their own port, and otherwise fly like tests/test_tuning_compass.py.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune.errors import NavTuneError
from nav_tune.log import Log
from nav_tune.parsers.ingest import ingest
from nav_tune.replay import driver
from nav_tune.replay.config import ResolvedConfig
from nav_tune.tuning.compass import (
    MIN_CURRENT_SPREAD_A,
    calibrate_log,
    calibrated_resolved,
)
from nav_tune.tuning.export import ardupilot as ap_file
from nav_tune.tuning.export import export, read_tuned
from nav_tune.tuning.export import px4 as px4_file
from nav_tune.tuning.export.mappings import ARDUPILOT, PX4, inverse

from .conftest import shared_data
from .test_tuning_compass import (
    HARD_IRON_T,
    SIM_DECLINATION_RAD,
    SOFT_IRON,
    SimLog,
    _iron_log,
    _replay_yaw_rms_deg,
    _uncalibrated,
)

MOTOR_T_PER_A = [0.5e-6, 0.0, -0.3e-6]  # 0.5 µT/A on x, none on y, −0.3 µT/A on z


def _motor_log(simulated_log: SimLog, scenario: str, duration_s: float, **extra: Any) -> Log:
    return _iron_log(
        simulated_log, scenario, duration_s, mag__motor_t_per_a=MOTOR_T_PER_A,
        power__enabled=True, **extra,
    )  # fmt: skip


def _with(resolved: ResolvedConfig, values: dict[str, Any]) -> ResolvedConfig:
    return ResolvedConfig(resolved.config.with_values(values), resolved.sources, resolved.path)


# --- the simulator and the power stream --------------------------------------------------


def test_the_simulated_power_follows_the_thrust_and_decodes_from_mavlink(
    simulated_log: SimLog,
) -> None:
    log = _motor_log(simulated_log, "aggressive", 120.0)
    power = log["power"]
    assert power.meta["protocol"] == "mavlink" or "power" in power.meta.get("port", "")
    current = power["current_a"][np.isfinite(power["current_a"])]
    throttle = power["throttle"][np.isfinite(power["throttle"])]
    assert len(current) == len(throttle) == 1201  # 10 Hz over 120 s, both ends
    # Hover (and the ground, at rest: hover thrust) is 1 + 20 A at throttle 0.5; the 8 m
    # climb and the 4–5 m/s² dashes push the thrust ratio well away from 1.
    assert np.median(current) == pytest.approx(21.0, abs=0.1)
    assert np.median(throttle) == pytest.approx(0.5, abs=0.005)
    assert current.max() > 27.0 and current.min() < 16.0
    # BATTERY_STATUS carries whole cA, VFR_HUD whole percent.
    np.testing.assert_allclose(current * 100.0, np.round(current * 100.0), atol=1e-6)
    np.testing.assert_allclose(throttle * 100.0, np.round(throttle * 100.0), atol=1e-9)
    assert log.metadata["simulation"]["mag.motor_t_per_a"] == MOTOR_T_PER_A


def test_a_flight_without_the_power_port_has_no_power_stream(simulated_log: SimLog) -> None:
    log = simulated_log("fig16", 20.0, seed=1)
    assert "power" not in log
    assert log.metadata["simulation"]["power.enabled"] is False


def test_the_replay_removes_the_configured_interference_before_the_calibration(
    simulated_log: SimLog,
) -> None:
    log = _motor_log(simulated_log, "aggressive", 120.0)
    resolved = _uncalibrated(log, timing=False)
    plain = driver.replay_inputs(log, resolved.config)
    k = [2e-6, -1e-6, 0.5e-6]
    corrected = driver.replay_inputs(log, resolved.config.with_values({"mag.motor_t_per_a": k}))
    power = driver.power_series(log, resolved.config, plain.t0_ns)
    current = np.interp(plain.mag.t_s, *power["current_a"])
    removed = np.stack(plain.mag.value, axis=1) - np.stack(corrected.mag.value, axis=1)
    np.testing.assert_allclose(removed, current[:, None] * np.array(k), rtol=1e-9, atol=1e-15)
    # A coefficient whose power column the log does not have: one clear message.
    bare = simulated_log("fig16", 20.0, seed=1)
    with pytest.raises(NavTuneError, match=r"mag\.motor_full_throttle_t is set but"):
        driver.replay_inputs(
            bare, resolved.config.with_values({"mag.motor_full_throttle_t": [1e-6, 0, 0]})
        )


# --- the fit -----------------------------------------------------------------------------


def test_against_truth_the_motor_coefficient_is_inside_its_interval_and_the_heading_improves(
    simulated_log: SimLog,
) -> None:
    log = _motor_log(simulated_log, "aggressive", 120.0)
    start = _uncalibrated(log)
    fit = calibrate_log(log, start, "truth")
    motor = fit.parameters["motor"]
    assert fit.motor_basis == "current_a" and motor.key == "mag.motor_t_per_a"
    assert motor.unit == "T/A" and fit.power_spread > MIN_CURRENT_SPREAD_A
    assert motor.excited == (True, True, True), motor
    assert motor.covers(MOTOR_T_PER_A) == (True, True, True), motor
    # The intervals are tight enough to mean something: ±0.01 µT/A or better.
    assert all(hi - lo < 0.02e-6 for lo, hi in motor.ci95), motor.ci95
    assert fit.parameters["hard_iron_t"].covers(HARD_IRON_T) == (True,) * 3
    assert fit.heading_rms_deg["after"] < 0.2
    # The replay: the true iron and declination but no motor compensation, against the
    # tuned configuration (the fitted iron, declination and motor coefficient).
    iron_only = _with(
        start,
        {"mag.hard_iron_t": HARD_IRON_T, "mag.soft_iron": SOFT_IRON,
         "mag.declination_rad": SIM_DECLINATION_RAD},
    )  # fmt: skip
    before = _replay_yaw_rms_deg(log, iron_only)
    tuned = calibrated_resolved(start, fit)
    after = _replay_yaw_rms_deg(log, tuned)
    assert after < 0.5 < before, (before, after)
    np.testing.assert_allclose(tuned.config.get("mag.motor_t_per_a"), motor.value)
    assert "compass" in tuned.sources["mag.motor_t_per_a"]


def test_without_a_power_stream_the_motor_terms_keep_the_prior_and_say_why(
    simulated_log: SimLog,
) -> None:
    log = simulated_log("aggressive", 60.0, seed=1)
    fit = calibrate_log(log, _uncalibrated(log, timing=False), "truth")
    motor = fit.parameters["motor"]
    assert fit.motor_basis == "" and motor.key == ""
    assert motor.excited == (False, False, False) and motor.value == (0.0, 0.0, 0.0)
    assert "no power stream" in motor.note
    assert "mag.motor_t_per_a" not in fit.config_values()


def test_a_steady_hover_keeps_the_motor_prior_and_names_the_manoeuvre(
    simulated_log: SimLog,
) -> None:
    """Rotors at hover thrust throughout (the ground run): the current is constant but for
    its sensor noise, so k·I is one more constant offset, the hard iron's."""
    log = _motor_log(simulated_log, "ground-run", 40.0)
    fit = calibrate_log(log, _uncalibrated(log, timing=False), "truth")
    motor = fit.parameters["motor"]
    assert fit.motor_basis == "current_a"
    assert fit.power_spread < 0.5  # 5–95 % of N(21 A, 0.05 A) and cA steps: about 0.16 A
    assert motor.excited == (False, False, False)
    assert motor.value == motor.prior == (0.0, 0.0, 0.0)
    assert all(math.isnan(lo) and math.isnan(hi) for lo, hi in motor.ci95)
    assert "climbs and descents with throttle changes" in motor.note
    assert f"at least {MIN_CURRENT_SPREAD_A:g} A places it" in motor.note


# --- real logs ---------------------------------------------------------------------------


def _dfreader_rows(path: Path, name: str, column: str, instance: int | None) -> tuple[Any, Any]:
    from pymavlink import DFReader  # type: ignore[import-untyped]  # noqa: PLC0415

    reader = DFReader.DFReader_binary(str(path))
    t, v = [], []
    while (m := reader.recv_match(type=name)) is not None:
        if instance is not None and getattr(m, "Instance", 0) != instance:
            continue
        t.append(int(m.TimeUS) * 1000)
        v.append(float(getattr(m, column)))
    return np.array(t, dtype=np.int64), np.array(v)


@pytest.mark.parametrize(
    ("folder", "file", "battery"),
    [
        ("ardupilot-copter43", "2023-07-06_10-12-18.bin", "BAT"),
        ("ardupilot-forum", "log_0036_mechanical_failure.bin", "CURR"),
    ],
)
def test_the_power_stream_of_a_real_ardupilot_log_is_what_dfreader_reads(
    folder: str, file: str, battery: str
) -> None:
    path = shared_data(folder, file)
    log = ingest([path], progress=False)
    power = log["power"]
    has_current = np.isfinite(power["current_a"])
    t_bat, current = _dfreader_rows(path, battery, "Curr", 0 if battery == "BAT" else None)
    np.testing.assert_array_equal(power.t_ns[has_current], t_bat)
    np.testing.assert_array_equal(power["current_a"][has_current], current)
    has_throttle = np.isfinite(power["throttle"])
    t_ctun, throttle = _dfreader_rows(path, "CTUN", "ThO", None)
    np.testing.assert_array_equal(power.t_ns[has_throttle], t_ctun)
    np.testing.assert_array_equal(power["throttle"][has_throttle], throttle)
    assert not np.any(has_current & has_throttle)
    assert throttle.min() >= 0.0 and throttle.max() <= 1.0 and throttle.max() > 0.2


def test_the_power_streams_of_a_px4_log_are_pyulogs_battery_and_throttle() -> None:
    from pyulog import ULog  # type: ignore[import-untyped]  # noqa: PLC0415

    path = shared_data("px4-ulog", "sample_log_small.ulg")
    log = ingest([path], progress=False)
    ulog = ULog(str(path), ["battery_status", "actuator_controls_0"])
    topics = {(d.name, d.multi_id): d.data for d in ulog.data_list}
    for k, name in ((0, "power"), (1, "power.1")):
        battery = topics[("battery_status", k)]
        ok = battery["current_a"] != -1.0
        stream = log[name]
        rows = np.isfinite(stream["current_a"])
        np.testing.assert_array_equal(
            stream.t_ns[rows], battery["timestamp"][ok].astype(np.int64) * 1000
        )
        np.testing.assert_array_equal(stream["current_a"][rows], battery["current_a"][ok])
    controls = topics[("actuator_controls_0", 0)]
    throttle = log["power"]["throttle"]
    np.testing.assert_array_equal(throttle[np.isfinite(throttle)], controls["control[3]"])
    assert not np.isfinite(log["power.1"]["throttle"]).any()


# --- export ------------------------------------------------------------------------------

TUNED_MOTOR = """
[mag]
motor_t_per_a = [5e-7, 0.0, -3e-7]  # T/A; source: tuned: compass, 95 % [4.9e-07, 5.1e-07]
"""


def _tuned(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "tuned.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _motor_params(path: Path, fmt: str) -> tuple[dict[str, float], Any]:
    result = export(read_tuned(path), fmt)
    read = ap_file.read if fmt == "ardupilot" else px4_file.read
    params = read(result.text)
    # The motor rows only (the compass's own COMPASS_OFS/DIA/ODI rows go out beside them).
    motor = {k for k in params if "MOT" in k or k.endswith("COMP") or k == "CAL_MAG_COMP_TYP"}
    return {k: params[k] for k in motor}, result


def test_export_compass_mot_is_minus_the_interference_in_mgauss_per_amp(tmp_path: Path) -> None:
    path = _tuned(tmp_path, TUNED_MOTOR)
    ap, result = _motor_params(path, "ardupilot")
    # ArduPilot ADDS COMPASS_MOT·I (mGauss/A): −(5e-7 T/A) · 1e7 mGauss/T = −5 mGauss/A.
    assert ap == pytest.approx(
        {"COMPASS_MOTCT": 2.0, "COMPASS_MOT_X": -5.0, "COMPASS_MOT_Y": 0.0, "COMPASS_MOT_Z": 3.0},
        abs=1e-12,
    )
    assert "COMPASS_MOTCT,2\n" in result.text  # an integer parameter
    px4, _ = _motor_params(path, "px4")
    # PX4 ADDS CAL_MAG0_xCOMP·I(kA) (G/kA): −(5e-7 T/A) · 1e4 G/T · 1e3 A/kA = −5 G/kA.
    assert px4 == pytest.approx(
        {"CAL_MAG_COMP_TYP": 2.0, "CAL_MAG0_XCOMP": -5.0, "CAL_MAG0_YCOMP": 0.0,
         "CAL_MAG0_ZCOMP": 3.0},
        abs=1e-12,
    )  # fmt: skip
    rows = {r.name((9, 9, 9)): r for r in (*ARDUPILOT.rows, *PX4.rows)}
    assert (rows["COMPASS_MOT_X"].unit, rows["COMPASS_MOT_X"].lo, rows["COMPASS_MOT_X"].hi) == (
        "mGauss/A", -1000.0, 1000.0,
    )  # fmt: skip
    assert (rows["COMPASS_MOTCT"].lo, rows["COMPASS_MOTCT"].hi) == (0.0, 2.0)
    assert rows["CAL_MAG0_ZCOMP"].unit == "G/kA"
    assert (rows["CAL_MAG_COMP_TYP"].lo, rows["CAL_MAG_COMP_TYP"].hi) == (0.0, 3.0)


def test_export_compass_mot_against_throttle_and_through_iron_and_mount(tmp_path: Path) -> None:
    # 20 µT at full throttle on sensor x; the compass turned 90° about z (sensor x = body y)
    # and a soft-iron scale of 1.25 on x: ArduPilot's body-frame value is −M·S⁻¹·k.
    path = _tuned(
        tmp_path,
        "[mag]\nmotor_full_throttle_t = [2e-5, 0.0, 0.0]  # T; source: tuned: compass\n"
        "rotation = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]\n"
        "soft_iron = [[1.25, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n",
    )
    ap, _ = _motor_params(path, "ardupilot")
    # k/1.25 = 1.6e-5 T along sensor x = body y: −1.6e-5 · 1e7 = −160 mGauss at full throttle.
    assert ap == pytest.approx(
        {"COMPASS_MOTCT": 1.0, "COMPASS_MOT_X": 0.0, "COMPASS_MOT_Y": -160.0, "COMPASS_MOT_Z": 0.0},
        abs=1e-9,
    )
    px4, _ = _motor_params(path, "px4")
    # PX4 compensates in sensor axes before the scale: −2e-5 T · 1e4 G/T = −0.2 G.
    assert px4 == pytest.approx(
        {"CAL_MAG_COMP_TYP": 1.0, "CAL_MAG0_XCOMP": -0.2, "CAL_MAG0_YCOMP": 0.0,
         "CAL_MAG0_ZCOMP": 0.0},
        abs=1e-12,
    )  # fmt: skip


def test_export_compass_mot_round_trips_and_clamps_to_its_range(tmp_path: Path) -> None:
    path = _tuned(tmp_path, TUNED_MOTOR)
    tuned = read_tuned(path)
    for autopilot, fmt, read in (
        (ARDUPILOT, "ardupilot", ap_file.read),
        (PX4, "px4", px4_file.read),
    ):
        back = inverse(autopilot, read(export(tuned, fmt).text), tuned, version=autopilot.newest)
        for i, k in enumerate((5e-7, 0.0, -3e-7)):
            assert back[f"mag.motor_t_per_a[{i}]"] == pytest.approx(k, rel=1e-12, abs=1e-20), fmt
    wild = _tuned(tmp_path, "[mag]\nmotor_t_per_a = [2e-4, 0.0, 0.0]\n")
    ap, result = _motor_params(wild, "ardupilot")
    assert ap["COMPASS_MOT_X"] == -1000.0
    assert any(w.startswith("COMPASS_MOT_X: -2000 mGauss/A") for w in result.warnings)


def test_an_unfitted_motor_compensation_is_not_exported(tmp_path: Path) -> None:
    ap, result = _motor_params(_tuned(tmp_path, "[mag]\nlatency_s = 0.02\n"), "ardupilot")
    assert ap == {}
    left = {item.name: item.reason for item in result.left_out}
    assert "nav_tune's default" in left["COMPASS_MOT_X"]
    assert "nav_tune's default" in left["COMPASS_MOTCT"]
