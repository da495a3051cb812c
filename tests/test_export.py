"""``nav-tune export`` and ``tune --export``: the tuned configuration back to the flight code.

The numbers are checked value by value against conversions done by hand here (each with its
arithmetic), the autopilot files are read back and converted back, the C++ header is compiled
with the EKF headers and its configuration compared bit for bit with the one the Python
loader hands the native filter.
"""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import nav_tune
from nav_tune import _native, cli
from nav_tune.log import Log
from nav_tune.logfile import save_log
from nav_tune.replay.config import NATIVE_FIELDS, path_of, resolve_config
from nav_tune.schema import Field
from nav_tune.tuning.export import ardupilot as ap_file
from nav_tune.tuning.export import export, from_resolved, read_tuned
from nav_tune.tuning.export import px4 as px4_file
from nav_tune.tuning.export.mappings import ARDUPILOT, PX4, firmware_version, inverse, parse_version
from nav_tune.tuning.export.provenance import parse_source

from .test_ekf_core import eigen_include
from .test_tuning import CLEAN, KNOWS_NOTHING

REPO = Path(__file__).resolve().parents[1]

# A tuned configuration as `tune -o` writes it (trailing `source:` notes), with numbers
# whose conversions are easy to do by hand.
KNOWN = """
[filter]
imu_latency_s = 0.008  # s; source: file
imu_position_m = [-0.12, 0.0, 0.03]  # m; source: file
[process]
accel_var_m2ps3 = [0.0009, 0.0009, 0.0009]  # (m/s)²/s; source: tuned: likelihood, 95 % [0.0008, 0.001]
quat_var_ps = 2.5e-7  # 1/s; source: tuned: likelihood, 95 % [2e-07, 3e-07]
accel_bias_var_m2ps5 = 1e-7  # source: tuned: kept (not excited), likelihood
gyro_bias_var_rad2ps3 = 4e-11  # source: tuned: allan, 95 % [3e-11, 5e-11]
[gps]
antenna_position_m = [0.3, -0.1, -0.45]  # m; source: [0] tuned: likelihood, 95 % [0.29, 0.31]; [1] tuned: likelihood, 95 % [-0.11, -0.09]; [2] tuned: kept (not excited), likelihood
position_latency_s = 0.128  # s; source: tuned: likelihood, 95 % [0.12, 0.136]
velocity_latency_s = 0.128  # s; source: tuned: likelihood, 95 % [0.118, 0.138]
position_var_m2 = [0.25, 0.25, 0.64]  # m²; source: tuned: likelihood, 95 % [0.2, 0.3]
velocity_var_m2ps2 = [0.09, 0.09, 0.16]  # (m/s)²; source: tuned: likelihood, 95 % [0.08, 0.1]
[mag]
declination_rad = 0.1  # rad; source: wmm
heading_var_rad2 = 0.01  # rad²; source: tuned: kept (not excited), likelihood
latency_s = 0.018  # s; source: tuned: likelihood, 95 % [0.01, 0.026]
[sonar]
position_m = [0.0, 0.2, 0.35]  # m; source: vehicle
latency_s = 0.028  # s; source: tuned: likelihood, 95 % [0.02, 0.036]
sigma0_m = 0.04  # m; source: tuned: likelihood, 95 % [0.03, 0.05]
sigma_fraction = 0.02  # m/m; source: file
[radar]
enabled = false
[baro]
height_var_m2 = 2.25  # m²; source: tuned: likelihood, 95 % [2.0, 2.5]
latency_s = 0.068  # s; source: tuned: likelihood, 95 % [0.06, 0.076]
"""

H_GAUSS = 0.2  # the site's horizontal field given for the 3-axis field noise

# By hand. PX4 EKF2 steps at dt = 0.01 s, ArduPilot EKF3 at 0.012 s; q = σ²·dt.
PX4_EXPECTED = {
    "EKF2_GPS_DELAY": 120.0,  # (0.128 − 0.008) s = 120 ms behind the IMU
    "EKF2_GPS_POS_X": 0.3, "EKF2_GPS_POS_Y": -0.1, "EKF2_GPS_POS_Z": -0.45,
    "EKF2_IMU_POS_X": -0.12, "EKF2_IMU_POS_Y": 0.0, "EKF2_IMU_POS_Z": 0.03,
    "EKF2_ACC_NOISE": 0.3,  # √(0.0009 / 0.01)
    "EKF2_GYR_NOISE": 0.01,  # √(4 · 2.5e-7 / 0.01) = √1e-4
    "EKF2_ACC_B_NOISE": math.sqrt(1e-5),  # √(1e-7 / 0.01) = 3.162e-3
    "EKF2_GYR_B_NOISE": math.sqrt(4e-9),  # √(4e-11 / 0.01) = 6.325e-5
    "EKF2_GPS_P_NOISE": 0.5,  # √0.25
    "EKF2_GPS_V_NOISE": 0.3,  # √0.09
    "EKF2_HEAD_NOISE": 0.1,  # √0.01 rad
    "EKF2_MAG_NOISE": 0.02,  # 0.1 rad × 0.2 gauss
    "EKF2_MAG_DECL": math.degrees(0.1),  # 5.7296°
    "EKF2_MAG_DELAY": 10.0,  # (0.018 − 0.008) s
    "EKF2_BARO_NOISE": 1.5,  # √2.25
    "EKF2_BARO_DELAY": 60.0,  # (0.068 − 0.008) s
    "EKF2_RNG_NOISE": 0.04, "EKF2_RNG_SFE": 0.02,
    "EKF2_RNG_DELAY": 20.0,  # (0.028 − 0.008) s
    "EKF2_RNG_POS_X": 0.0, "EKF2_RNG_POS_Y": 0.2, "EKF2_RNG_POS_Z": 0.35,
}  # fmt: skip
ARDUPILOT_EXPECTED = {
    "GPS1_DELAY_MS": 120.0,
    "GPS1_POS_X": 0.3, "GPS1_POS_Y": -0.1, "GPS1_POS_Z": -0.45,
    "INS_POS1_X": -0.12, "INS_POS1_Y": 0.0, "INS_POS1_Z": 0.03,
    "EK3_ACC_P_NSE": math.sqrt(0.0009 / 0.012),  # 0.27386
    "EK3_GYRO_P_NSE": math.sqrt(1e-6 / 0.012),  # √(4 · 2.5e-7 / 0.012) = 9.129e-3
    "EK3_ABIAS_P_NSE": math.sqrt(1e-7 / 0.012),  # 2.887e-3
    "EK3_GBIAS_P_NSE": math.sqrt(4e-11 / 0.012),  # 5.774e-5
    "EK3_VELNE_M_NSE": 0.3, "EK3_VELD_M_NSE": 0.4, "EK3_POSNE_M_NSE": 0.5,
    "EK3_YAW_M_NSE": 0.1, "EK3_MAG_M_NSE": 0.02,
    "COMPASS_DEC": 0.1,
    "EK3_ALT_M_NSE": 1.5, "EK3_HGT_DELAY": 60.0,
    "EK3_RNG_M_NSE": 0.1,  # sigma0 0.04 m clamped up to EK3_RNG_M_NSE's minimum 0.1
}  # fmt: skip


@pytest.fixture
def known(tmp_path: Path) -> Path:
    path = tmp_path / "tuned.toml"
    path.write_text(KNOWN, encoding="utf-8")
    return path


def _lines_about(text: str, name: str) -> str:
    """The comment block above parameter ``name`` and its line."""
    lines = text.splitlines()
    end = next(i for i, line in enumerate(lines) if not line.startswith("#") and name in line)
    start = max(i for i in range(end) if lines[i].startswith(f"# {name} ["))
    return "\n".join(lines[start : end + 1])


def test_px4_values_are_the_hand_conversions(known: Path) -> None:
    result = export(read_tuned(known), "px4", mag_horizontal_gauss=H_GAUSS, include_unexcited=True)
    assert result.text.startswith("# Onboard parameters for Vehicle 1\n")
    params = px4_file.read(result.text)
    assert set(params) == set(PX4_EXPECTED)
    for name, expected in PX4_EXPECTED.items():
        assert params[name] == pytest.approx(expected, rel=1e-12, abs=1e-15), name
    rows = [line.split("\t") for line in result.text.splitlines() if not line.startswith("#")]
    assert all(r[:2] == ["1", "1"] and r[4] == "9" for r in rows)  # float32, vehicle 1
    # Provenance: method, interval, excitation; the unexcited heading noise says so.
    assert "95 % [0.12, 0.136]" in _lines_about(result.text, "EKF2_GPS_DELAY")
    head = _lines_about(result.text, "EKF2_HEAD_NOISE")
    assert "NOT EXCITED" in head and "exported at its prior" in head
    assert "World Magnetic Model" in _lines_about(result.text, "EKF2_MAG_DECL")
    assert "allan, 95 % [3e-11, 5e-11], excited" in _lines_about(result.text, "EKF2_GYR_B_NOISE")
    gps_z = _lines_about(result.text, "EKF2_GPS_POS_Z")
    assert "NOT EXCITED" in gps_z and "[2]" in gps_z
    assert result.warnings == ()


def test_ardupilot_values_are_the_hand_conversions(known: Path) -> None:
    result = export(
        read_tuned(known), "ardupilot", mag_horizontal_gauss=H_GAUSS, include_unexcited=True
    )
    params = ap_file.read(result.text)
    assert set(params) == set(ARDUPILOT_EXPECTED)
    for name, expected in ARDUPILOT_EXPECTED.items():
        assert params[name] == pytest.approx(expected, rel=1e-12, abs=1e-15), name
    assert "GPS1_DELAY_MS,120\n" in result.text  # an integer parameter, whole ms
    assert [w for w in result.warnings if "EK3_RNG_M_NSE" in w and "clamped to 0.1" in w]
    assert "CLAMPED from 0.04" in _lines_about(result.text, "EK3_RNG_M_NSE")


def test_ardupilot_names_follow_the_version(known: Path) -> None:
    tuned = read_tuned(known)
    old = ap_file.read(export(tuned, "ardupilot", autopilot_version="4.5.7").text)
    new = ap_file.read(export(tuned, "ardupilot", autopilot_version="4.6.0").text)
    newest = ap_file.read(export(tuned, "ardupilot").text)
    assert {"GPS_DELAY_MS", "GPS_POS1_X", "GPS_POS1_Y"} <= set(old)  # (POS1_Z: unexcited)
    assert not {"GPS1_DELAY_MS", "GPS1_POS_X"} & set(old)
    assert {"GPS1_DELAY_MS", "GPS1_POS_X", "GPS1_POS_Y"} <= set(new)
    assert not {"GPS_DELAY_MS", "GPS_POS1_X"} & set(new)
    assert new == newest and old["GPS_DELAY_MS"] == new["GPS1_DELAY_MS"] == 120.0
    assert parse_version("V4.5.7") == (4, 5, 7) and parse_version("4.6.0-beta2") == (4, 6, 0)


def test_values_outside_the_documented_range_are_clamped_with_a_warning(tmp_path: Path) -> None:
    path = tmp_path / "wild.toml"
    path.write_text(
        "[filter]\nimu_latency_s = 0.0\n[gps]\nposition_latency_s = 0.4\n"
        "velocity_latency_s = 0.4\nantenna_position_m = [6.0, 0.0, 0.0]\n"
        "[process]\nquat_var_ps = 1e-4\n",
        encoding="utf-8",
    )
    tuned = read_tuned(path)
    px4 = export(tuned, "px4")
    params = px4_file.read(px4.text)
    # √(4 · 1e-4 / 0.01) = 0.2 rad/s > EKF2_GYR_NOISE's 0.1; 400 ms > EKF2_GPS_DELAY's 300.
    assert params["EKF2_GYR_NOISE"] == 0.1 and params["EKF2_GPS_DELAY"] == 300.0
    assert params["EKF2_GPS_POS_X"] == 6.0  # PX4 documents no range for the antenna offset
    assert any("EKF2_GYR_NOISE: 0.2 rad/s" in w and "clamped to 0.1" in w for w in px4.warnings)
    ap = export(tuned, "ardupilot")
    ap_params = ap_file.read(ap.text)
    assert ap_params["GPS1_DELAY_MS"] == 250.0 and ap_params["GPS1_POS_X"] == 5.0
    assert any(w.startswith("GPS1_POS_X: 6 m") for w in ap.warnings)


def test_one_gps_delay_from_two_latencies_is_their_weighted_mean(tmp_path: Path) -> None:
    path = tmp_path / "two.toml"
    path.write_text(
        "[gps]\n"
        "position_latency_s = 0.1  # s; source: tuned: likelihood, 95 % [0.09, 0.11]\n"
        "velocity_latency_s = 0.13  # s; source: tuned: likelihood, 95 % [0.11, 0.15]\n",
        encoding="utf-8",
    )
    result = export(read_tuned(path), "px4")
    # σ ∝ half widths 10 and 20 ms: weights 1/100 and 1/400 → (100·4 + 130·1)/5 = 106 ms.
    assert px4_file.read(result.text)["EKF2_GPS_DELAY"] == pytest.approx(106.0, rel=1e-12)
    assert any("position (100.0 ms) and velocity (130.0 ms)" in w for w in result.warnings)
    assert "weighted mean" in result.warnings[0]


def test_a_value_over_several_axes_is_the_excited_axes_alone(tmp_path: Path) -> None:
    """Guards an axis kept at the fit's prior averaged into a value the others were fitted
    for (copter43: the east GPS variance at its prior 0.25 m², the north's 1.6e-5 m², made
    EKF2_GPS_P_NOISE 0.35 m): the RMS rows use the excited elements, and the comment names
    the ones left out; with none excited the row is an unexcited one, left out."""
    path = tmp_path / "mixed.toml"
    path.write_text(
        "[process]\n"
        "accel_var_m2ps3 = [0.0009, 0.01, 0.01]  # (m/s)²/s; source: [0] tuned: likelihood, "
        "95 % [0.0008, 0.001]; [1] tuned: kept (not excited), likelihood; [2] tuned: kept "
        "(not excited), likelihood\n"
        "[gps]\n"
        "position_var_m2 = [0.0001, 0.25, 0.0004]  # m²; source: [0] tuned: likelihood, "
        "95 % [8e-05, 0.00012]; [1] tuned: kept (not excited), likelihood; [2] tuned: "
        "likelihood, 95 % [0.0003, 0.0005]\n"
        "velocity_var_m2ps2 = [0.09, 0.09, 0.2]  # (m/s)²; source: tuned: kept (not excited), "
        "likelihood\n",
        encoding="utf-8",
    )
    for fmt, read, position, accel, dt in (
        ("px4", px4_file.read, "EKF2_GPS_P_NOISE", "EKF2_ACC_NOISE", 0.01),
        ("ardupilot", ap_file.read, "EK3_POSNE_M_NSE", "EK3_ACC_P_NSE", 0.012),
    ):
        result = export(read_tuned(path), fmt)
        values = read(result.text)
        assert values[position] == pytest.approx(0.01, rel=1e-12) or fmt == "ardupilot"
        assert values[accel] == pytest.approx(math.sqrt(0.0009 / dt), rel=1e-12)
        assert (
            "gps.position_var_m2[1]: not excited by the flight, left out of this value"
            in _lines_about(result.text, position)
        )
        assert (
            "accel_var_m2ps3[1], process.accel_var_m2ps3[2]: not excited by the flight, left"
            in (_lines_about(result.text, accel))
        )
        left = {item.name for item in result.left_out}
        assert {"EKF2_GPS_V_NOISE", "EK3_VELNE_M_NSE"} & left  # every element unexcited
    # EK3_POSNE_M_NSE's documented minimum is 0.1 m: the 1 cm comes out clamped, said.
    ap = export(read_tuned(path), "ardupilot")
    assert ap_file.read(ap.text)["EK3_POSNE_M_NSE"] == pytest.approx(0.1)
    assert "CLAMPED from 0.01 " in _lines_about(ap.text, "EK3_POSNE_M_NSE")


def _config_elements(path: Path) -> dict[str, float]:
    config = resolve_config(path, {}).config
    out: dict[str, float] = {}
    for spec in NATIVE_FIELDS:
        value = config.get(spec.dotted)
        if spec.kind == "vec3":
            out.update({f"{spec.dotted}[{i}]": float(v) for i, v in enumerate(value)})
        elif spec.kind in ("float", "int"):
            out[spec.dotted] = float(value)
    return out


@pytest.mark.parametrize("fmt", ["px4", "ardupilot"])
def test_parameter_files_round_trip(fmt: str, known: Path, tmp_path: Path) -> None:
    """Export, read the file back, convert back: the configuration's elements (to the
    float formatting; the ArduPilot delays are whole ms, which the known file's are)."""
    tuned = read_tuned(known)
    result = export(tuned, fmt, mag_horizontal_gauss=H_GAUSS, include_unexcited=True)
    autopilot = PX4 if fmt == "px4" else ARDUPILOT
    read = px4_file.read if fmt == "px4" else ap_file.read
    back = inverse(
        autopilot, read(result.text), tuned, version=autopilot.newest,
        mag_horizontal_gauss=H_GAUSS,
    )  # fmt: skip
    clamped = {ref for v in result.values if v.clamped_from is not None for ref in
               (e.ref for e in v.elements)}  # fmt: skip
    original = _config_elements(known)
    assert len(back) >= 20
    for ref, value in back.items():
        if ref not in clamped:
            assert value == pytest.approx(original[ref], rel=1e-12, abs=1e-15), ref
    if fmt == "ardupilot":
        # What MAVProxy loads (pymavlink's parameter-file reader) is the same set.
        from pymavlink import mavparm  # type: ignore[import-untyped]  # noqa: PLC0415

        file = tmp_path / "out.param"
        file.write_text(result.text, encoding="utf-8")
        loaded = mavparm.MAVParmDict()
        loaded.load(str(file))
        assert {k: float(v) for k, v in loaded.items()} == read(result.text)


@pytest.mark.parametrize(
    ("fmt", "unexcited"),
    [
        ("px4", {"EKF2_ACC_B_NOISE", "EKF2_HEAD_NOISE", "EKF2_MAG_NOISE", "EKF2_GPS_POS_Z"}),
        ("ardupilot", {"EK3_ABIAS_P_NSE", "EK3_YAW_M_NSE", "EK3_MAG_M_NSE", "GPS1_POS_Z"}),
    ],
)
def test_unexcited_values_are_left_out_unless_asked(
    fmt: str, unexcited: set[str], known: Path
) -> None:
    # The known file's accelerometer-bias walk, heading noise and antenna height are the
    # fit's priors ("kept (not excited)"): the flight said nothing of them.
    read = px4_file.read if fmt == "px4" else ap_file.read
    result = export(read_tuned(known), fmt, mag_horizontal_gauss=H_GAUSS)
    asked = export(read_tuned(known), fmt, mag_horizontal_gauss=H_GAUSS, include_unexcited=True)
    assert set(read(asked.text)) - set(read(result.text)) == unexcited
    left = {item.name: item.reason for item in result.left_out}
    for name in unexcited:
        assert "not excited by the flight" in left[name] and "--include-unexcited" in left[name]
        assert f"#   {name}: not excited by the flight" in result.text
    # An excited element's row stays, whatever its neighbours (the antenna's x and y).
    assert {"EKF2_GPS_POS_X", "EKF2_GPS_POS_Y"} & set(read(result.text)) or fmt != "px4"


def test_defaults_and_unusable_values_are_left_out_and_listed(tmp_path: Path) -> None:
    path = tmp_path / "little.toml"
    path.write_text("[gps]\nantenna_position_m = [0.1, 0.0, -0.2]\n", encoding="utf-8")
    result = export(read_tuned(path), "px4")
    params = px4_file.read(result.text)
    assert set(params) == {"EKF2_GPS_POS_X", "EKF2_GPS_POS_Y", "EKF2_GPS_POS_Z"}
    left = {item.name: item.reason for item in result.left_out}
    assert "nav_tune's default" in left["EKF2_BARO_NOISE"]
    assert "# Left out:" in result.text and "#   EKF2_BARO_NOISE: nav_tune's default" in result.text
    everything = export(read_tuned(path), "px4", include_defaults=True)
    assert "EKF2_BARO_NOISE" in px4_file.read(everything.text)
    # The 3-axis field noise needs the site's field; the declination default is left out.
    assert "horizontal field" in {i.name: i.reason for i in everything.left_out}["EKF2_MAG_NOISE"]


def test_toml_export_is_the_normalised_schema_with_the_notes(known: Path, tmp_path: Path) -> None:
    normalised = tmp_path / "normalised.toml"
    normalised.write_text(export(read_tuned(known), "toml").text, encoding="utf-8")
    assert resolve_config(normalised, {}).config == resolve_config(known, {}).config
    text = normalised.read_text(encoding="utf-8")
    assert "[smoother]" not in text and "[replay]" in text  # every section of the schema
    again = read_tuned(normalised)
    assert again.provenance == read_tuned(known).provenance | {
        # keys the hand file left out are written, as defaults
        k: v
        for k, v in again.provenance.items()
        if v[0].source == "default"
    }
    a = export(read_tuned(known), "px4", mag_horizontal_gauss=H_GAUSS)
    b = export(again, "px4", mag_horizontal_gauss=H_GAUSS)
    assert a.text.replace(str(known), "X") == b.text.replace(str(normalised), "X")


def test_vector_notes_are_read_per_element() -> None:
    notes = parse_source(
        "[0] tuned: likelihood, 95 % [0.29, 0.31]; [1] tuned: kept (not excited), likelihood; "
        "[2] tuned: likelihood, 95 % [-0.5, -0.4]",
        3,
    )
    assert [p.excited for p in notes] == [True, False, True]
    assert notes[0].ci95 == (0.29, 0.31) and notes[2].ci95 == (-0.5, -0.4)
    assert parse_source("default", 3)[2].source == "default"


# --- the C++ header ---------------------------------------------------------------------


def _include() -> Path:
    """nav_tune's header folder: the installed package's, else the source tree's."""
    shipped = Path(nav_tune.get_include())
    return (
        shipped
        if (shipped / "nav_tune" / "ekf" / "config.hpp").is_file()
        else REPO / "cpp" / "include"
    )


def _print_statement(spec: Field) -> str:
    path = ".".join(path_of(spec))
    if spec.kind == "bool":
        return f'std::printf("{spec.dotted} %d\\n", static_cast<int>(c.{path}));'
    if spec.kind == "vec3":
        args = ", ".join(f"c.{path}[{i}]" for i in range(3))
        return f'std::printf("{spec.dotted} %a %a %a\\n", {args});'
    if spec.kind == "mat3":
        args = ", ".join(f"c.{path}({i}, {j})" for i in range(3) for j in range(3))
        return f'std::printf("{spec.dotted}' + " %a" * 9 + f'\\n", {args});'
    return f'std::printf("{spec.dotted} %a\\n", c.{path});'


def _native_numbers(config: Any) -> dict[str, list[float]]:
    """Every native field as the Python loader sets it on nav_tune._native.EkfConfig."""
    native = config.to_native(_native)
    out = {}
    for spec in NATIVE_FIELDS:
        obj = native
        for name in path_of(spec):
            obj = getattr(obj, name)
        out[spec.dotted] = [float(x) for x in np.asarray(obj, dtype=np.float64).reshape(-1)]
    return out


def test_cpp_header_compiles_to_the_bits_the_replay_runs(known: Path, tmp_path: Path) -> None:
    compiler = shutil.which("g++")
    eigen = eigen_include()
    if compiler is None or eigen is None:
        pytest.skip("g++ or Eigen (cmeel-eigen) not available")
    header = tmp_path / "tuned_config.hpp"
    header.write_text(export(read_tuned(known), "cpp").text, encoding="utf-8")
    program = tmp_path / "print_config.cpp"
    program.write_text(
        '#include <cstdio>\n#include "tuned_config.hpp"\nint main() {\n'
        "  const nav_tune::ekf::Config c = nav_tune::tuned::config();\n  "
        + "\n  ".join(_print_statement(s) for s in NATIVE_FIELDS)
        + "\n  return 0;\n}\n",
        encoding="utf-8",
    )
    binary = tmp_path / "print_config"
    build = subprocess.run(
        [compiler, "-std=c++17", "-O1", "-Wall", "-Wextra", "-Werror", "-I", str(_include()),
         "-I", str(eigen), "-I", str(tmp_path), str(program), "-o", str(binary)],
        capture_output=True, text=True, check=False, timeout=300,
    )  # fmt: skip
    assert build.returncode == 0, f"compile failed:\n{build.stderr}"
    run = subprocess.run([str(binary)], capture_output=True, text=True, check=True, timeout=60)
    printed = {
        line.split(" ", 1)[0]: [float.fromhex(x) for x in line.split(" ")[1:]]
        for line in run.stdout.splitlines()
    }
    expected = _native_numbers(resolve_config(known, {}).config)
    assert set(printed) == set(expected) == {s.dotted for s in NATIVE_FIELDS}
    for key, values in expected.items():
        got = printed[key]
        # The same bits: equal, and zeros of the same sign.
        assert got == values and [math.copysign(1, x) for x in got] == [
            math.copysign(1, x) for x in values
        ], key


# --- the command line -------------------------------------------------------------------


def _refused(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    assert cli.main(argv) == cli.EXIT_USER
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    return err


def test_bad_input_is_one_line_and_exit_2(
    known: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "nope.toml"
    assert "cannot read config" in _refused(["export", str(missing), "--format", "px4"], capsys)
    bad = tmp_path / "bad.toml"
    bad.write_text("[gps\nx = ", encoding="utf-8")
    assert "not valid TOML" in _refused(["export", str(bad), "--format", "px4"], capsys)
    unknown = tmp_path / "unknown.toml"
    unknown.write_text("[gps]\nlatency_s = 0.1\n", encoding="utf-8")
    assert "unknown key" in _refused(["export", str(unknown), "--format", "px4"], capsys)
    with pytest.raises(SystemExit) as exit_code:  # argparse's own one-line usage error
        cli.main(["export", str(known), "--format", "inav"])
    assert exit_code.value.code == cli.EXIT_USER
    assert "invalid choice: 'inav'" in capsys.readouterr().err
    err = _refused(
        ["export", str(known), "--format", "ardupilot", "--autopilot-version", "latest"], capsys
    )
    assert "expected a version such as 4.6" in err
    assert "it is the input" in _refused(
        ["export", str(known), "--format", "toml", "-o", str(known)], capsys
    )


def test_export_command_writes_the_file(
    known: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "vehicle.param"
    argv = ["export", str(known), "--format", "ardupilot", "--autopilot-version", "4.5", "-o",
            str(out), "--json"]  # fmt: skip
    assert cli.main(argv) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["output"] == str(out) and result["autopilot_version"] == "4.5.0"
    assert ap_file.read(out.read_text(encoding="utf-8"))["GPS_DELAY_MS"] == 120.0
    assert result["parameters"]["EK3_RNG_M_NSE"]["clamped_from"] == 0.04


SimLog = Callable[..., Log]


def test_tune_writes_the_exports_next_to_its_output(simulated_log: SimLog, tmp_path: Path) -> None:
    """`tune -o tuned.toml --export px4,ardupilot`: both files next to tuned.toml, in the
    JSON, and their values those `export` gives from the tuned TOML."""
    log = tmp_path / "flight.mcap"
    save_log(simulated_log("aggressive", 30.0, seed=5, **CLEAN), log)
    start = tmp_path / "start.toml"
    start.write_text(KNOWS_NOTHING, encoding="utf-8")
    tuned = tmp_path / "tuned.toml"
    run = subprocess.run(
        [sys.executable, "-m", "nav_tune.cli", "tune", str(log), "--config", str(start),
         "-o", str(tuned), "--export", "px4,ardupilot", "--autopilot-version", "4.5", "--json",
         "--compass", "none"],
        capture_output=True, text=True, check=False, timeout=900,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    out = json.loads(run.stdout)
    px4_path, ap_path = tmp_path / "tuned.px4.params", tmp_path / "tuned.ardupilot.param"
    assert out["exports"]["px4"]["output"] == str(px4_path)
    assert out["exports"]["ardupilot"]["output"] == str(ap_path)
    from_file = read_tuned(tuned)
    for fmt, path in (("px4", px4_path), ("ardupilot", ap_path)):
        # The same text as exporting the tuned TOML: its notes carry the provenance whole.
        again = export(from_file, fmt, autopilot_version="4.5").text
        assert path.read_text(encoding="utf-8") == again, fmt
    assert "GPS_DELAY_MS" in ap_file.read(ap_path.read_text(encoding="utf-8"))
    assert "EKF2_ACC_NOISE" in out["exports"]["px4"]["parameters"]


def test_tune_refuses_a_bad_export_before_the_fit(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The export options are checked before the (long) tuning starts: the log given here
    does not even exist, and the error is about the export."""
    log, out = str(tmp_path / "absent.mcap"), str(tmp_path / "tuned.toml")
    assert "expected some of cpp, px4, ardupilot" in _refused(
        ["tune", log, "-o", out, "--export", "px4,inav"], capsys
    )
    assert "give -o TUNED.toml" in _refused(["tune", log, "--export", "px4"], capsys)
    assert "expected a version" in _refused(
        ["tune", log, "-o", out, "--export", "ardupilot", "--autopilot-version", "four"], capsys
    )


@pytest.mark.parametrize(
    ("fmt", "autopilot", "noise", "expected"),
    [
        (
            "px4",
            "PX4",
            {"accel_noise_mps2": 0.35, "gyro_noise_radps": 0.015, "accel_bias_noise_mps3": 0.003,
             "gyro_bias_noise_radps2": 0.001, "gps_position_noise_m": 0.5,
             "gps_velocity_noise_mps": 0.3, "heading_noise_rad": 0.3, "baro_noise_m": 3.5},
            {"EKF2_ACC_NOISE": 0.35, "EKF2_GYR_NOISE": 0.015, "EKF2_ACC_B_NOISE": 0.003,
             "EKF2_GYR_B_NOISE": 0.001, "EKF2_GPS_P_NOISE": 0.5, "EKF2_GPS_V_NOISE": 0.3,
             "EKF2_HEAD_NOISE": 0.3, "EKF2_BARO_NOISE": 3.5},
        ),
        (
            "ardupilot",
            "ArduPilot",
            {"accel_noise_mps2": 0.35, "gyro_noise_radps": 0.015, "accel_bias_noise_mps3": 0.003,
             "gyro_bias_noise_radps2": 0.001, "gps_position_noise_m": 0.5,
             "gps_velocity_noise_mps": 0.3, "heading_noise_rad": 0.5, "baro_noise_m": 2.0},
            {"EK3_ACC_P_NSE": 0.35, "EK3_GYRO_P_NSE": 0.015, "EK3_ABIAS_P_NSE": 0.003,
             "EK3_GBIAS_P_NSE": 0.001, "EK3_POSNE_M_NSE": 0.5, "EK3_VELNE_M_NSE": 0.3,
             "EK3_YAW_M_NSE": 0.5, "EK3_ALT_M_NSE": 2.0},
        ),
    ],
)  # fmt: skip
def test_export_inverts_the_vehicle_fact_import(
    fmt: str, autopilot: str, noise: dict[str, float], expected: dict[str, float]
) -> None:
    """The autopilots' default noise parameters (PX4 EKF2's, ArduCopter EKF3's), read from a
    log's vehicle facts into the configuration (replay/config.py: q = σ²·dt at the onboard
    prediction step) and exported again: the same parameters — the two directions agree."""
    vehicle = {"autopilot": {"type": autopilot}, "filter_noise": noise}
    tuned = from_resolved(resolve_config(None, vehicle))
    params = (px4_file.read if fmt == "px4" else ap_file.read)(export(tuned, fmt).text)
    for name, value in expected.items():
        assert params[name] == pytest.approx(value, rel=1e-12), name


def test_px4_names_follow_the_version(known: Path) -> None:
    """PX4 v1.18 moved the GPS delay (an int32 from then) and antenna offset to SENS_GPS0_*."""
    tuned = read_tuned(known)
    old = export(tuned, "px4").text
    new = export(tuned, "px4", autopilot_version="v1.18.0").text
    assert "1\t1\tEKF2_GPS_DELAY\t120\t9\n" in old
    assert not [name for name in px4_file.read(old) if name.startswith("SENS_GPS0")]
    assert "1\t1\tSENS_GPS0_DELAY\t120\t6\n" in new
    assert px4_file.read(new)["SENS_GPS0_OFFY"] == -0.1  # (OFFZ: unexcited, left out)
    assert not {"EKF2_GPS_DELAY", "EKF2_GPS_POS_X"} & set(px4_file.read(new))


def test_the_firmware_version_is_read_from_the_vehicle_facts() -> None:
    ardupilot = {"autopilot": {"type": "ArduPilot", "firmware": "ArduCopter V4.5.7 (2a3dc4b7)"}}
    px4 = {"autopilot": {"type": "PX4", "firmware": "v1.18.0 beta"}}
    assert firmware_version(ardupilot, "ardupilot") == (4, 5, 7)
    assert firmware_version(px4, "px4") == (1, 18, 0)
    assert firmware_version(ardupilot, "px4") is None  # another autopilot's log
    assert firmware_version({"autopilot": {"type": "PX4", "firmware": "3f2a9c1"}}, "px4") is None
    assert firmware_version({}, "ardupilot") is None
