"""The compass calibration exported as absolute autopilot parameters (tuning/export/compass.py).

The autopilot corrects its raw field before logging it, so nav_tune's fit is a correction on
top of the log's calibration. The check: the autopilot's own correction with the composed
parameters, applied to a raw field, equals nav_tune's correction applied to the field the
autopilot logged with its old parameters — exactly for the composed product, to the dropped
polar rotation for the symmetric matrix the autopilots take.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from nav_tune import cli
from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.replay.driver import calibrate_field
from nav_tune.tuning.export import ardupilot as ap_file
from nav_tune.tuning.export import export, read_tuned
from nav_tune.tuning.export import px4 as px4_file
from nav_tune.tuning.export.compass import (
    ASYMMETRY_WARN_DEG,
    GAUSS_T,
    MGAUSS_T,
    OnboardCompass,
    compose,
    correct,
    onboard_compass,
)

RNG_SEED = 7
# nav_tune's fit on top of the log's field: hard iron h (T), symmetric soft iron S.
FIT_H_T = np.array([4e-6, -2.5e-6, 1.5e-6])
FIT_S = np.array([[1.04, 0.03, -0.01], [0.03, 0.96, 0.02], [-0.01, 0.02, 1.01]])
# The log's own calibration (what its field already had).
LOG_W = np.array([[0.98, -0.02, 0.015], [-0.02, 1.03, 0.01], [0.015, 0.01, 0.99]])
LOG_OFFSET_T = np.array([120.0, -80.0, 45.0]) * MGAUSS_T
ROTATED = Rotation.from_euler("ZYX", [30.0, 5.0, -10.0], degrees=True).as_matrix()  # PX4's R


def _raw(n: int = 200) -> np.ndarray:
    """Raw readings (T) of a 50 µT field in every direction, plus an uncorrected offset."""
    directions = Rotation.random(n, random_state=RNG_SEED).apply([1.0, 0.0, 0.0])
    return np.asarray(50e-6 * directions + np.array([-11e-6, 7e-6, -4e-6]))


def _angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    cos = np.sum(a * b, axis=1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    return np.asarray(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


@pytest.mark.parametrize(
    "onboard",
    [
        OnboardCompass("ArduPilot", LOG_OFFSET_T, LOG_W, "test", scale=1.02),
        OnboardCompass("PX4", LOG_OFFSET_T, LOG_W, "test", rotation=ROTATED),
    ],
    ids=["ardupilot", "px4"],
)
def test_the_composed_calibration_is_the_fit_on_top_of_the_logs(onboard: OnboardCompass) -> None:
    raw = _raw()
    logged = correct(raw, onboard)  # what the log holds
    wanted = calibrate_field(logged, FIT_H_T, FIT_S)  # nav_tune's correction of it
    composed = compose(onboard, onboard.autopilot, FIT_H_T, FIT_S)
    # The product itself (not symmetric) reproduces nav_tune's correction to rounding.
    exact = OnboardCompass(
        onboard.autopilot, composed.offset_t, composed.product, "", onboard.scale,
        onboard.rotation,
    )  # fmt: skip
    np.testing.assert_allclose(correct(raw, exact), wanted, rtol=0, atol=1e-16)
    # The symmetric factor the autopilot takes: the same magnitude, turned by the dropped
    # rotation and no more.
    new = OnboardCompass(
        onboard.autopilot, composed.offset_t, composed.matrix, "", onboard.scale,
        onboard.rotation,
    )  # fmt: skip
    got = correct(raw, new)
    np.testing.assert_allclose(composed.matrix, composed.matrix.T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(
        np.linalg.norm(got, axis=1), np.linalg.norm(wanted, axis=1), rtol=1e-12
    )
    turned = _angles_deg(got, wanted)
    assert 0.0 < composed.dropped_rotation_deg < 1.0
    assert turned.max() <= composed.dropped_rotation_deg + 1e-9
    assert turned.max() > 0.5 * composed.dropped_rotation_deg  # some reading sees it


def test_commuting_matrices_compose_exactly_and_say_nothing_about_symmetry() -> None:
    """Diagonal S and W commute: the product is symmetric, nothing is dropped or warned."""
    onboard = OnboardCompass("ArduPilot", LOG_OFFSET_T, np.diag([0.97, 1.02, 1.0]), "test")
    composed = compose(onboard, "ArduPilot", FIT_H_T, np.diag([1.05, 0.99, 1.01]))
    assert composed.dropped_rotation_deg < 1e-6
    assert not [w for w in composed.warnings if "not symmetric" in w]
    # o' = o − W⁻¹h by hand on the x axis: 120 mG − 40 mG / 0.97 = 78.763 mG.
    assert composed.offset_t[0] / MGAUSS_T == pytest.approx(120.0 - 40.0 / 0.97, rel=1e-12)
    assert composed.matrix[0, 0] == pytest.approx(0.97 / 1.05, rel=1e-12)


def test_a_strongly_asymmetric_product_is_projected_with_a_warning() -> None:
    onboard = OnboardCompass(
        "ArduPilot", np.zeros(3), np.array([[1.2, 0.15, 0], [0.15, 0.85, 0], [0, 0, 1]]), "t"
    )
    s = np.array([[1.0, 0.0, 0.15], [0.0, 1.0, 0.1], [0.15, 0.1, 0.9]])
    composed = compose(onboard, "ArduPilot", np.zeros(3), s)
    assert 1.0 < composed.dropped_rotation_deg < 1.5  # 1.24°: the two do not commute
    assert composed.dropped_rotation_deg > ASYMMETRY_WARN_DEG
    assert [w for w in composed.warnings if "symmetric polar factor" in w]


# --- the parameter files ----------------------------------------------------------------

TUNED = """
[mag]
hard_iron_t = [4e-06, -2e-06, 0.0]  # T; source: [0] tuned: compass, 95 % [3.5e-06, 4.5e-06]; [1] tuned: compass, 95 % [-2.4e-06, -1.6e-06]; [2] tuned: kept (not excited), compass
soft_iron = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]  # 1; source: tuned: compass, 95 % [0.99, 1.01]
"""
ARDUPILOT_PARAMS = {
    "COMPASS_OFS_X": 150.0, "COMPASS_OFS_Y": -60.0, "COMPASS_OFS_Z": 30.0,
    "COMPASS_DIA_X": 0.0, "COMPASS_DIA_Y": 0.0, "COMPASS_DIA_Z": 0.0,  # all 0: taken as 1
    "COMPASS_ODI_X": 0.0, "COMPASS_ODI_Y": 0.0, "COMPASS_ODI_Z": 0.0,
    "COMPASS_SCALE": 0.0,  # 0: no scaling
}  # fmt: skip


@pytest.fixture
def tuned_toml(tmp_path: Path) -> Path:
    path = tmp_path / "tuned.toml"
    path.write_text(TUNED, encoding="utf-8")
    return path


def _log(autopilot: str, params: dict[str, float]) -> Log:
    return Log(vehicle={"autopilot": {"type": autopilot}}, metadata={"parameters": params})


def test_ardupilot_offsets_are_the_logs_minus_the_fit(tuned_toml: Path) -> None:
    result = export(read_tuned(tuned_toml), "ardupilot", log=_log("ArduPilot", ARDUPILOT_PARAMS))
    params = ap_file.read(result.text)
    # o' = o − h with W = I, s = 1: h = (40, −20, 0) mGauss (1 mGauss = 1e-7 T).
    assert params["COMPASS_OFS_X"] == pytest.approx(110.0, abs=1e-9)
    assert params["COMPASS_OFS_Y"] == pytest.approx(-40.0, abs=1e-9)
    assert params["COMPASS_OFS_Z"] == pytest.approx(30.0, abs=1e-9)
    assert [params[f"COMPASS_DIA_{a}"] for a in "XYZ"] == [1.0, 1.0, 1.0]
    assert [params[f"COMPASS_ODI_{a}"] for a in "XYZ"] == [0.0, 0.0, 0.0]
    text = result.text
    assert "# COMPASS_OFS_X [mGauss] = o' = o − (s·W)⁻¹·h" in text
    assert "compass, 95 % [3.5e-06, 4.5e-06], excited" in text
    assert "NOT EXCITED" in text  # hard_iron_t[2], kept: its OFS_Z is the log's
    assert not [w for w in result.warnings if "not known" in w]


def test_without_the_log_the_fit_is_exported_as_is_and_the_file_says_so(tuned_toml: Path) -> None:
    tuned = read_tuned(tuned_toml)
    ap = export(tuned, "ardupilot")
    assert ap_file.read(ap.text)["COMPASS_OFS_X"] == pytest.approx(-40.0, abs=1e-9)  # −h
    assert "# warning: compass: the log's own ArduPilot calibration is not known" in ap.text
    px4 = export(tuned, "px4")
    assert px4_file.read(px4.text)["CAL_MAG0_XOFF"] == pytest.approx(0.04, abs=1e-12)  # +h
    assert "PX4 calibration is not known" in px4.text


def test_px4_offsets_are_the_logs_plus_the_fit(tuned_toml: Path) -> None:
    params = {
        "CAL_MAG0_ID": 396809, "CAL_MAG0_ROT": 0, "CAL_MAG0_XOFF": 0.1, "CAL_MAG0_YOFF": -0.05,
        "CAL_MAG0_ZOFF": 0.02, "CAL_MAG0_XSCALE": 1.0, "CAL_MAG0_YSCALE": 1.0,
        "CAL_MAG0_ZSCALE": 1.0,
    }  # fmt: skip
    onboard = onboard_compass(_log("PX4", params), "PX4")
    assert onboard is not None
    result = export(read_tuned(tuned_toml), "px4", log=_log("PX4", params))
    read = px4_file.read(result.text)
    # o' = o + h: 0.1 + 0.04 gauss, −0.05 − 0.02 (1 gauss = 1e-4 T).
    assert read["CAL_MAG0_XOFF"] == pytest.approx(0.14, abs=1e-7)
    assert read["CAL_MAG0_YOFF"] == pytest.approx(-0.07, abs=1e-7)
    assert read["CAL_MAG0_XSCALE"] == 1.0
    # A rotated external sensor: its rotation is not in this table, so not composed.
    rotated = {**params, "CAL_MAG0_ROT": 2}
    assert onboard_compass(_log("PX4", rotated), "PX4") is None
    assert onboard_compass(_log("ArduPilot", ARDUPILOT_PARAMS), "PX4") is None  # another's


def test_an_ardupilot_log_without_compass_parameters_gives_no_calibration() -> None:
    assert onboard_compass(_log("ArduPilot", {"EK3_MAG_M_NSE": 0.05}), "ArduPilot") is None
    full = onboard_compass(_log("ArduPilot", ARDUPILOT_PARAMS), "ArduPilot")
    assert full is not None
    np.testing.assert_array_equal(full.matrix, np.eye(3))
    assert full.scale == 1.0 and full.offset_t[0] == pytest.approx(150.0 * MGAUSS_T)
    assert math.isclose(GAUSS_T / MGAUSS_T, 1000.0)


def test_export_log_option_composes_with_the_logs_calibration(
    tuned_toml: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`nav-tune export TUNED --format ardupilot --log LOG`: the log's COMPASS_* read from
    its parameters record (here a normalized-log MCAP holding only that)."""
    flight = tmp_path / "flight.mcap"
    save_log(_log("ArduPilot", ARDUPILOT_PARAMS), flight)
    out = tmp_path / "vehicle.param"
    argv = ["export", str(tuned_toml), "--format", "ardupilot", "--log", str(flight), "-o",
            str(out), "--json"]  # fmt: skip
    assert cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["parameters"]["COMPASS_OFS_X"]["value"] == pytest.approx(110.0, abs=1e-9)
    assert ap_file.read(out.read_text(encoding="utf-8"))["COMPASS_OFS_Y"] == pytest.approx(-40.0)
    assert not [w for w in summary["warnings"] if "not known" in w]
    # The log is an input: writing over it is refused before any work.
    assert cli.main([*argv[:6], "-o", str(flight)]) == cli.EXIT_USER
