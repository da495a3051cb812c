"""The replay filter configuration: defaults, TOML, precedence, validation, native mirror."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime as dt
import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from nav_tune import _native
from nav_tune import vehicle as vf
from nav_tune.errors import ConfigError, NavTuneError
from nav_tune.log import Origin
from nav_tune.replay.config import (
    FIELDS,
    NATIVE_FIELDS,
    SECTIONS,
    SPECS,
    STREAM_KINDS,
    FilterConfig,
    GpsConfig,
    RangeConfig,
    ResolvedConfig,
    config_to_toml,
    decimal_year,
    path_of,
    radar_defaults,
    resolve_config,
    wmm_declination_rad,
    write_native,
)
from nav_tune.schema import Field

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "replay.toml"
    path.write_text(text, encoding="utf-8")
    return path


def resolve_text(
    tmp_path: Path, text: str, vehicle: dict[str, Any] | None = None
) -> ResolvedConfig:
    return resolve_config(write(tmp_path, text), vehicle or {})


# --- defaults --------------------------------------------------------------------------------


def test_defaults_are_table2_as_read_in_config_hpp() -> None:
    c = FilterConfig()
    assert c.gravity_mps2 == 9.80665
    assert c.imu_position_m == (0.0, 0.0, 0.0)
    assert c.covariance_interval_s == 0.05
    assert c.max_imu_dt_s == 0.1
    assert c.process.accel_var_m2ps3 == (0.01, 0.01, 0.01)
    assert c.process.quat_var_ps == 0.0001
    assert c.process.accel_bias_var_m2ps5 == 0.0001
    assert c.process.gyro_bias_var_rad2ps3 == 1e-6
    assert c.process.terrain_var_m2ps == 1e-4
    assert c.process.terrain_var_per_speed2_s == 1e-3
    assert c.gps.enabled and not c.gps.use_receiver_sigma and not c.gps.lever_arm_jacobian
    assert c.gps.position_var_m2 == (0.0025, 0.0025, 0.0049)  # 5 cm / 7 cm, in m²
    assert c.gps.velocity_var_m2ps2 == (0.0025, 0.0025, 0.0049)
    assert c.gps.position_latency_s == c.gps.velocity_latency_s == 0.0
    assert c.gps.receiver_sigma_scale == 1.0
    assert c.gps.velocity_gate_chi2 == 14.156  # 3 dof
    # Both parts at the one 3-dof gate's threshold: every fix it accepted still passes.
    assert c.gps.horizontal_position_gate_chi2 == 14.156
    assert c.gps.vertical_position_gate_chi2 == 14.156
    assert c.gps.reset_timeout_s == 7.0
    assert c.gps.partial_position_fusion is True
    assert c.gps.min_fix_type == 3
    assert c.mag.heading_var_rad2 == 3.0461741978670859934e-4
    assert c.mag.heading_var_rad2 == pytest.approx((math.pi / 180) ** 2, rel=1e-15)
    assert c.mag.declination_rad == 0.0 and c.mag.latency_s == 0.0
    assert c.mag.rotation == ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    assert c.mag.min_horizontal_fraction == 0.05 and c.mag.gate_chi2 == 9.0
    assert (c.sonar.min_range_m, c.sonar.max_range_m) == (0.2, 10.0)
    assert (c.sonar.sigma0_m, c.sonar.sigma_fraction, c.sonar.gate_chi2) == (0.05, 0.01, 9.0)
    assert (c.radar.min_range_m, c.radar.max_range_m) == (0.5, 100.0)
    assert (c.radar.sigma0_m, c.radar.sigma_fraction) == (0.2, 0.01)
    assert c.radar == radar_defaults() and c.sonar == RangeConfig()
    assert c.init.position_sigma_m == 1.0 and c.init.velocity_sigma_mps == 0.1
    assert c.init.quat_sigma == 0.02 and c.init.accel_bias_sigma_mps2 == 0.1
    assert c.init.gyro_bias_sigma_radps == 0.002 and c.init.terrain_sigma_m == 1.0
    assert (c.init.mode, c.init.static_duration_s) == ("auto", 5.0)
    assert c.replay.output_interval_s == 0.0 and c.replay.imu_stream == "imu"


def test_every_field_has_unit_doc_and_a_dotted_key() -> None:
    assert len(SPECS) == len(FIELDS)
    for spec in FIELDS:
        assert spec.doc, spec.dotted
        assert FilterConfig().get(spec.dotted) == spec.default
    native = {s.dotted for s in FIELDS if s.native}
    assert "gps.min_fix_type" not in native and "init.mode" not in native
    assert not any(s.native for s in FIELDS if s.section == "replay")


def test_defaults_equal_a_default_constructed_native_config() -> None:
    assert FilterConfig.from_native(_native.EkfConfig()) == FilterConfig()


# --- native mirror ---------------------------------------------------------------------------


def _non_default_config() -> FilterConfig:
    c = FilterConfig()
    r = ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    return dataclasses.replace(
        c,
        gravity_mps2=9.79,
        imu_position_m=(0.1, -0.2, 0.3),
        process=dataclasses.replace(c.process, accel_var_m2ps3=(0.02, 0.03, 0.04)),
        gps=dataclasses.replace(c.gps, antenna_position_m=(0.5, 0.0, -0.4), enabled=False),
        mag=dataclasses.replace(c.mag, rotation=r, declination_rad=-0.1),
        sonar=dataclasses.replace(c.sonar, max_range_m=7.5, mount_jacobian=True),
        init=dataclasses.replace(c.init, quat_sigma=0.05),
    )


def test_to_native_and_back() -> None:
    cfg = _non_default_config()
    native = cfg.to_native()
    assert native.gps.antenna_position_m.tolist() == [0.5, 0.0, -0.4]
    assert native.mag.rotation.shape == (3, 3)
    assert native.sonar.max_range_m == 7.5 and native.init.quat_sigma == 0.05
    assert FilterConfig.from_native(native) == cfg


class _FakeSub:
    pass


class _CopyingNative:
    """Like a binding whose nested struct attributes return copies: only assignment sticks."""

    def __init__(self) -> None:
        for section in {path_of(s)[0] for s in NATIVE_FIELDS if len(path_of(s)) > 1}:
            object.__setattr__(self, section, _FakeSub())

    def __getattribute__(self, name: str) -> Any:
        value = object.__getattribute__(self, name)
        return copy.deepcopy(value) if isinstance(value, _FakeSub) else value


def test_write_native_assigns_nested_structs_back() -> None:
    cfg = _non_default_config()
    target = _CopyingNative()
    write_native(cfg, target)
    assert FilterConfig.from_native(target) == cfg
    gps: Any = target.gps
    assert isinstance(gps.antenna_position_m, np.ndarray)
    assert gps.antenna_position_m.dtype == np.float64
    assert not hasattr(gps, "min_fix_type")  # replay-only: not in the C++ struct


# --- precedence ------------------------------------------------------------------------------

VEHICLE: dict[str, Any] = {
    vf.IMU_POSITION_M: [0.01, 0.02, 0.03],
    vf.GPS_ANTENNA_POSITION_M: [0.3, 0.0, -0.2],
    vf.GPS_DELAY_S: 0.2,
    vf.GPS_VELOCITY_DELAY_S: 0.15,
    vf.SONAR_POSITION_M: [0.0, 0.1, 0.2],
    vf.MAG_ROTATION: [[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]],
    vf.MAG_DECLINATION_RAD: 0.2,
}


def test_precedence_file_over_vehicle_over_default(tmp_path: Path) -> None:
    text = "[gps]\nantenna_position_m = [1.0, 2.0, 3.0]\n[mag]\ndeclination_deg = 10.0\n"
    r = resolve_text(tmp_path, text, VEHICLE)
    c, s = r.config, r.sources
    assert c.gps.antenna_position_m == (1.0, 2.0, 3.0) and s["gps.antenna_position_m"] == "file"
    assert c.mag.declination_rad == math.radians(10.0) and s["mag.declination_rad"] == "file"
    assert c.imu_position_m == (0.01, 0.02, 0.03) and s["filter.imu_position_m"] == "vehicle"
    assert c.gps.position_latency_s == 0.2 and s["gps.position_latency_s"] == "vehicle"
    assert c.gps.velocity_latency_s == 0.15  # the specific fact beats gps_delay_s
    assert c.sonar.position_m == (0.0, 0.1, 0.2) and s["sonar.position_m"] == "vehicle"
    assert c.mag.rotation[1] == (-1.0, 0.0, 0.0) and s["mag.rotation"] == "vehicle"
    assert c.radar.position_m == (0.0, 0.0, 0.0) and s["radar.position_m"] == "default"
    assert s["filter.gravity_mps2"] == "default" and set(s) == set(SPECS)
    assert set(s.values()) == {"file", "vehicle", "default"}


def test_vehicle_declination_beats_wmm() -> None:
    r = resolve_config(None, VEHICLE, origin=Origin(47.6, -122.3, 0.0), date=2025.5)
    assert r.config.mag.declination_rad == 0.2 and r.sources["mag.declination_rad"] == "vehicle"


def test_no_origin_no_declination_gives_zero_default() -> None:
    r = resolve_config(None, {})
    assert r.config == FilterConfig() and r.path is None
    assert set(r.sources.values()) == {"default"}


# --- vehicle noise conversion ----------------------------------------------------------------

NOISE = {
    "accel_noise_mps2": 0.35,
    "gyro_noise_radps": 0.015,
    "accel_bias_noise_mps3": 0.003,
    "gyro_bias_noise_radps2": 0.001,
    "gps_position_noise_m": 0.5,
    "gps_velocity_noise_mps": 0.3,
    "gps_vertical_velocity_noise_mps": 0.5,
    "heading_noise_rad": 0.5,
    "range_noise_m": 0.1,
    "mag_delay_s": 0.02,
    "range_delay_s": 0.04,
    "baro_noise_m": 2.0,  # no filter value: ignored
    "mag_noise_t": 5e-6,
}


@pytest.mark.parametrize(
    ("autopilot", "dt_pred"),
    [
        ({"type": "ArduPilot", "filter": "EKF3"}, 0.012),
        ({"type": "ArduPilot"}, 0.012),
        ({"type": "ArduPilot", "filter": "EKF2"}, 0.01),
        ({"type": "PX4"}, 0.01),
    ],
)
def test_onboard_noise_maps_to_continuous_variances(
    autopilot: dict[str, str], dt_pred: float
) -> None:
    vehicle = {vf.AUTOPILOT: autopilot, vf.FILTER_NOISE: NOISE}
    r = resolve_config(None, vehicle)
    p = r.config.process
    # EK3: 0.35² · 0.012 = 0.00147 (m/s)²/s; PX4: 0.35² · 0.01 = 0.001225.
    assert p.accel_var_m2ps3 == pytest.approx((0.35**2 * dt_pred,) * 3, rel=1e-12)
    assert p.accel_var_m2ps3[0] == pytest.approx(0.00147 if dt_pred == 0.012 else 0.001225)
    # quat_var_ps = (rate density)²/4: EK3 0.015² · 0.012 / 4 = 6.75e-7; PX4 5.625e-7.
    assert p.quat_var_ps == pytest.approx(6.75e-7 if dt_pred == 0.012 else 5.625e-7, rel=1e-12)
    assert p.accel_bias_var_m2ps5 == pytest.approx(0.003**2 * dt_pred, rel=1e-12)
    assert p.gyro_bias_var_rad2ps3 == pytest.approx(0.001**2 * dt_pred, rel=1e-12)
    g, m, s = r.config.gps, r.config.mag, r.config.sonar
    # No vertical figure: 1.5× the horizontal σ, (1.5 · 0.5)².
    assert g.position_var_m2 == pytest.approx((0.25, 0.25, 0.5625))
    assert g.velocity_var_m2ps2 == pytest.approx((0.09, 0.09, 0.25))
    assert m.heading_var_rad2 == pytest.approx(0.25) and m.latency_s == 0.02
    assert s.sigma0_m == 0.1 and s.latency_s == 0.04
    for key in ("process.quat_var_ps", "gps.position_var_m2", "sonar.sigma0_m", "mag.latency_s"):
        assert r.sources[key] == "vehicle"
    assert r.sources["radar.sigma0_m"] == "default"


@pytest.mark.parametrize(("imu_rate_hz", "used"), [(400.0, True), (50.0, True), (25.0, False)])
def test_imu_noise_applies_only_to_an_imu_near_the_onboard_rate(
    imu_rate_hz: float, used: bool
) -> None:
    """ArduPilot EKF3 predicts at 83 Hz: a 25 Hz logged IMU is not what its noise describes."""
    vehicle = {vf.AUTOPILOT: {"type": "ArduPilot"}, vf.FILTER_NOISE: NOISE}
    r = resolve_config(None, vehicle, imu_rates_hz={"imu": imu_rate_hz})
    assert (r.sources["process.accel_var_m2ps3"] == "vehicle") is used
    assert r.sources["gps.position_var_m2"] == "vehicle"  # measurement noise maps anyway


def test_imu_noise_of_an_unknown_autopilot_is_not_used() -> None:
    r = resolve_config(None, {vf.AUTOPILOT: {"type": "ROS 2"}, vf.FILTER_NOISE: NOISE})
    assert r.config.process == FilterConfig().process
    assert r.sources["process.accel_var_m2ps3"] == "default"
    assert r.sources["gps.velocity_var_m2ps2"] == "vehicle"  # measurement σ still map


def test_vertical_position_noise_maps_to_the_down_component() -> None:
    noise = {"gps_position_noise_m": 0.1, "gps_vertical_position_noise_m": 0.2}
    r = resolve_config(None, {vf.FILTER_NOISE: noise})
    assert r.config.gps.position_var_m2 == pytest.approx((0.01, 0.01, 0.04))


@pytest.mark.parametrize(
    ("vehicle", "fragment"),
    [
        ({vf.GPS_ANTENNA_POSITION_M: [1.0, 2.0]}, "vehicle fact gps_antenna_position_m"),
        ({vf.MAG_ROTATION: [[1, 0, 0], [0, 1, 0], [0, 0, 2]]}, "vehicle fact mag_rotation"),
        ({vf.GPS_DELAY_S: -0.1}, "vehicle fact gps_delay_s"),
        ({vf.FILTER_NOISE: {"range_noise_m": "x"}}, "vehicle fact filter_noise.range_noise_m"),
        ({vf.FILTER_NOISE: {"heading_noise_rad": -1.0}}, "filter_noise.heading_noise_rad"),
        ({vf.FILTER_NOISE: [1.0]}, "vehicle fact filter_noise"),
    ],
)
def test_bad_vehicle_facts_are_named(vehicle: dict[str, Any], fragment: str) -> None:
    with pytest.raises(ConfigError, match=fragment):
        resolve_config(None, vehicle)


def test_a_file_value_hides_a_bad_vehicle_fact(tmp_path: Path) -> None:
    r = resolve_text(tmp_path, "[gps]\nposition_latency_s = 0.1\nvelocity_latency_s = 0.1\n",
                     {vf.GPS_DELAY_S: -1.0})  # fmt: skip
    assert r.config.gps.position_latency_s == 0.1


# --- magnetic declination --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("year", "expected_deg"),
    # pygeomag's documented values (GeoMag.calculate docstring) for the Space Needle,
    # Seattle: WMM-2025 at 2025.25 and WMM-2010 at 2013.25.
    [(2025.25, 15.065629638512593), (2013.25, 16.415602225952366)],
)
def test_wmm_declination_seattle(year: float, expected_deg: float) -> None:
    origin = {"lat_deg": 47.6205, "lon_deg": -122.3493, "height_m": 0.0}
    r = resolve_config(None, {}, origin=origin, date=year)
    assert math.degrees(r.config.mag.declination_rad) == pytest.approx(expected_deg, abs=1e-6)
    assert r.sources["mag.declination_rad"] == "wmm"
    assert r.config.mag.declination_rad == wmm_declination_rad(47.6205, -122.3493, 0.0, year)


def test_wmm_declination_atlanta_is_about_5_deg_west() -> None:
    # NOAA's declination maps put Atlanta at 5-5.5° W in the early 2020s.
    d = math.degrees(wmm_declination_rad(33.749, -84.388, 300.0, decimal_year(dt.date(2022, 7, 2))))
    assert -6.0 < d < -4.5


def test_decimal_year() -> None:
    assert decimal_year(dt.date(2020, 7, 2)) == 2020.5  # pygeomag's own docstring example
    assert decimal_year(dt.datetime(2025, 1, 1, 12, 0)) == 2025.0
    assert decimal_year(2024.25) == 2024.25
    assert 2024 < decimal_year(None) < 2100


def test_declination_outside_the_shipped_models_is_extrapolated() -> None:
    assert math.isfinite(wmm_declination_rad(47.6, -122.3, 0.0, 2031.0))
    assert math.isfinite(wmm_declination_rad(47.6, -122.3, 0.0, 2005.0))


# --- validation ------------------------------------------------------------------------------

BAD_VALUES = [
    ("gps", "position_var_m2", "[1.0, 2.0]", "expected 3 numbers, got 2"),
    ("gps", "position_var_m2", "[1.0, -2.0, 3.0]", "element 1 must be >= 0"),
    ("gps", "position_var_m2", '"big"', "expected 3 numbers, got str"),
    ("gps", "antenna_position_m", '[1.0, "a", 3.0]', "expected a number"),
    ("gps", "horizontal_position_gate_chi2", "0.0", "must be > 0"),
    ("gps", "vertical_position_gate_chi2", "-2.0", "must be > 0"),
    ("gps", "reset_timeout_s", "-1.0", "must be >= 0"),
    ("gps", "velocity_gate_chi2", "-1.0", "must be > 0"),
    ("gps", "enabled", "1", "expected true or false"),
    ("gps", "min_fix_type", "7", "must be in [0, 6]"),
    ("gps", "min_fix_type", "3.0", "expected an integer"),
    ("gps", "receiver_sigma_scale", "0.0", "must be > 0"),
    ("gps", "position_latency_s", "-0.01", "must be >= 0"),
    ("gps", "position_sigma_m", "[0.1, 0.1]", "expected 3 numbers"),
    ("filter", "gravity_mps2", "true", "expected a number"),
    ("filter", "gravity_mps2", "inf", "expected a finite number"),
    ("filter", "covariance_interval_s", "-0.05", "must be >= 0"),
    ("filter", "max_imu_dt_s", "0", "must be > 0"),
    ("process", "quat_var_ps", "-1e-4", "must be >= 0"),
    ("process", "accel_var_m2ps3", "[0.01, 0.01, nan]", "expected a finite number"),
    ("mag", "rotation", "[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.1]]", "not orthonormal"),
    ("mag", "rotation", "[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]", "reflection"),
    ("mag", "rotation", "[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]", "expected 3 rows of 3"),
    ("mag", "declination_rad", "4.0", "must be in [-3.14159, 3.14159]"),
    ("mag", "declination_deg", "200.0", "must be in [-180, 180]"),
    ("mag", "heading_sigma_deg", "-1.0", "must be >= 0"),
    ("mag", "min_horizontal_fraction", "1.0", "must be in [0, 1)"),
    ("sonar", "sigma0_m", "-0.1", "must be >= 0"),
    ("sonar", "max_range_m", "0.1", "must be greater than min_range_m"),
    ("radar", "gate_chi2", "0", "must be > 0"),
    ("init", "mode", '"warm"', "must be one of auto, static, onboard, truth"),
    ("init", "mode", "3", "expected a string"),
    ("init", "static_duration_s", "0.0", "must be > 0"),
    ("init", "quat_sigma", "-0.1", "must be >= 0"),
    ("replay", "output_interval_s", "-1.0", "must be >= 0"),
    ("replay", "imu_stream", '"gps"', "expected a imu stream name"),
    ("replay", "gps_position_stream", '"gps_position.0"', "expected a gps_position stream"),
]


@pytest.mark.parametrize(("section", "key", "value", "fragment"), BAD_VALUES)
def test_validation_errors_name_their_key(
    tmp_path: Path, section: str, key: str, value: str, fragment: str
) -> None:
    path = write(tmp_path, f"[{section}]\n{key} = {value}\n")
    with pytest.raises(ConfigError) as info:
        resolve_config(path, {})
    message = str(info.value)
    assert f"[{section}] {key}: " in message and fragment in message
    assert str(path) in message
    assert isinstance(info.value, NavTuneError)


def test_the_brief_s_example_message(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"\[gps\] position_var_m2: expected 3 numbers, got 2$"):
        resolve_text(tmp_path, "[gps]\nposition_var_m2 = [0.1, 0.1]\n")


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("[gps]\npostion_var_m2 = [1.0, 1.0, 1.0]\n", "[gps] postion_var_m2: unknown key "
         "(did you mean 'position_var_m2'?)"),
        ("[mag]\ndeclination_degs = 3.0\n", "(did you mean 'declination_deg'?)"),
        ("[gps]\ndeclination_rad = 0.1\n", "(did you mean [mag] declination_rad?)"),
        ("[gsp]\nenabled = true\n", "[gsp]: unknown section (did you mean 'gps'?)"),
        ("gravity_mps2 = 9.8\n", "gravity_mps2: a key outside any section "
         "(did you mean [filter] gravity_mps2?)"),
        ("[gps]\nfoo = 1\n", "[gps] foo: unknown key"),
        ("gps = 3\n", "gps: expected a [gps] section"),
    ],
)  # fmt: skip
def test_unknown_keys_are_rejected_with_a_suggestion(
    tmp_path: Path, text: str, fragment: str
) -> None:
    with pytest.raises(ConfigError) as info:
        resolve_text(tmp_path, text)
    assert fragment in str(info.value)


@pytest.mark.parametrize(
    "text",
    [
        "[mag]\ndeclination_rad = 0.1\ndeclination_deg = 5.0\n",
        "[mag]\nheading_var_rad2 = 0.1\nheading_sigma_deg = 5.0\n",
        "[gps]\nposition_sigma_m = [1.0, 1.0, 1.0]\nposition_var_m2 = [1.0, 1.0, 1.0]\n",
        "[gps]\nvelocity_var_m2ps2 = [1.0, 1.0, 1.0]\nvelocity_sigma_mps = [1.0, 1.0, 1.0]\n",
    ],
)
def test_both_spellings_of_one_value_are_an_error(tmp_path: Path, text: str) -> None:
    with pytest.raises(ConfigError, match="give only one of them"):
        resolve_text(tmp_path, text)


def test_alternative_spellings(tmp_path: Path) -> None:
    text = (
        "[mag]\ndeclination_deg = -4.5\nheading_sigma_deg = 2.0\n"
        "[gps]\nposition_sigma_m = [0.05, 0.05, 0.07]\nvelocity_sigma_mps = [0.1, 0.2, 0.3]\n"
    )
    r = resolve_text(tmp_path, text)
    assert r.config.mag.declination_rad == math.radians(-4.5)
    assert r.config.mag.heading_var_rad2 == math.radians(2.0) ** 2
    assert r.config.gps.position_var_m2 == (0.05**2, 0.05**2, 0.07**2)
    assert r.config.gps.velocity_var_m2ps2 == pytest.approx((0.01, 0.04, 0.09))
    assert r.sources["gps.position_var_m2"] == "file"


def test_integers_are_accepted_for_floats(tmp_path: Path) -> None:
    r = resolve_text(tmp_path, "[filter]\ngravity_mps2 = 10\nimu_position_m = [0, 1, 0]\n")
    assert r.config.gravity_mps2 == 10.0 and isinstance(r.config.gravity_mps2, float)
    assert r.config.imu_position_m == (0.0, 1.0, 0.0)


@pytest.mark.parametrize(
    ("content", "fragment"), [(b"[gps\n", "not valid TOML"), (b"\xff\xfe[gps]", "not valid TOML")]
)
def test_unreadable_files(tmp_path: Path, content: bytes, fragment: str) -> None:
    path = tmp_path / "bad.toml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=fragment):
        resolve_config(path, {})
    with pytest.raises(ConfigError, match="cannot read config"):
        resolve_config(tmp_path / "missing.toml", {})


# --- writing TOML ------------------------------------------------------------------------------


def test_toml_lists_every_key_with_unit_and_source() -> None:
    r = resolve_config(None, VEHICLE, origin=Origin(33.749, -84.388, 300.0), date=2025.5)
    text = config_to_toml(r)
    doc = tomllib.loads(text)
    for spec in FIELDS:
        assert spec.key in doc[spec.section], spec.dotted
    lines = {line.split(" = ")[0]: line for line in text.splitlines() if " = " in line}
    assert lines["position_var_m2"].endswith("# m²; source: default")
    assert lines["antenna_position_m"].endswith("# m; source: vehicle")
    assert lines["declination_rad"].endswith("# rad; source: vehicle")


def test_toml_round_trip_of_a_resolved_config(tmp_path: Path) -> None:
    vehicle = {**VEHICLE, vf.AUTOPILOT: {"type": "PX4"}, vf.FILTER_NOISE: NOISE}
    del vehicle[vf.MAG_DECLINATION_RAD]
    r = resolve_config(None, vehicle, origin=Origin(33.749, -84.388, 300.0), date=2025.5)
    assert r.sources["mag.declination_rad"] == "wmm"
    assert "# rad; source: wmm" in config_to_toml(r)
    again = resolve_text(tmp_path, config_to_toml(r))
    assert again.config == r.config
    assert set(again.sources.values()) == {"file"}


def test_example_file_loads() -> None:
    r = resolve_config(REPO / "examples" / "replay.toml", {})
    c = r.config
    assert c.covariance_interval_s == 0.0
    assert c.gps.position_var_m2 == (0.02**2, 0.02**2, 0.04**2)
    assert c.gps.min_fix_type == 6
    assert c.mag.declination_rad == math.radians(-4.9)
    assert not c.radar.enabled and c.init.mode == "static"
    assert r.sources["gps.antenna_position_m"] == "file"
    assert r.sources["gps.velocity_var_m2ps2"] == "default"


# --- property: random valid configurations round-trip through TOML -------------------------


def _float(spec: Field) -> st.SearchStrategy[float]:
    b = spec.bounds
    lo = b.lo if math.isfinite(b.lo) else -1e3
    hi = b.hi if math.isfinite(b.hi) else lo + 1e3
    return st.floats(lo, hi, exclude_min=b.lo_open, exclude_max=b.hi_open, allow_nan=False)


@st.composite
def _rotations(draw: st.DrawFn) -> tuple[tuple[float, ...], ...]:
    q = np.array(draw(st.lists(st.floats(-1, 1), min_size=4, max_size=4)))
    assume(np.linalg.norm(q) > 0.1)
    w, x, y, z = q / np.linalg.norm(q)
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return tuple(tuple(float(v) for v in row) for row in r)


def _strategy(spec: Field) -> st.SearchStrategy[Any]:
    if spec.kind == "float":
        return _float(spec)
    if spec.kind == "vec3":
        return st.tuples(_float(spec), _float(spec), _float(spec))
    if spec.kind == "mat3":
        return _rotations()
    if spec.kind == "bool":
        return st.booleans()
    if spec.kind == "int":
        return st.integers(int(spec.bounds.lo), int(spec.bounds.hi))
    if spec.choices:
        return st.sampled_from(spec.choices)
    kind = STREAM_KINDS[spec.dotted]
    return st.sampled_from([kind, f"{kind}.1", f"{kind}.12"])


@st.composite
def _configs(draw: st.DrawFn) -> FilterConfig:
    values = {spec.dotted: draw(_strategy(spec)) for spec in FIELDS}
    for name in ("sonar", "radar"):
        # Order the drawn pair instead of filtering (filtering half the draws trips
        # hypothesis' health check): min < max.
        lo, hi = sorted((values[f"{name}.min_range_m"], values[f"{name}.max_range_m"]))
        values[f"{name}.min_range_m"], values[f"{name}.max_range_m"] = lo, hi if hi > lo else lo + 1

    c = FilterConfig()
    top = {s.key: values[s.dotted] for s in FIELDS if s.section == "filter"}
    for section in ("process", "gps", "mag", "sonar", "radar", "init", "replay"):
        sub = {s.key: values[s.dotted] for s in FIELDS if s.section == section}
        top[section] = dataclasses.replace(getattr(c, section), **sub)
    return dataclasses.replace(c, **top)


@given(_configs())
def test_random_valid_configs_round_trip(
    tmp_path_factory: pytest.TempPathFactory, cfg: Any
) -> None:
    assert isinstance(cfg, FilterConfig)
    text = config_to_toml(ResolvedConfig(cfg, {}))
    path = tmp_path_factory.mktemp("rt") / "c.toml"
    path.write_text(text, encoding="utf-8")
    assert resolve_config(path, {vf.GPS_DELAY_S: 9.0}).config == cfg


def test_gps_config_is_frozen() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(GpsConfig(), "enabled", False)  # noqa: B010 - frozen


# --- untrusted files: any bytes give a configuration or one ConfigError --------------------

_TOML_SCALARS = (
    st.booleans()
    | st.integers(-(10**6), 10**6)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8)
)
_TOML_VALUES = (
    _TOML_SCALARS
    | st.lists(_TOML_SCALARS, max_size=4)
    | st.lists(st.lists(st.floats(-2, 2), min_size=3, max_size=3), max_size=4)
)
_KNOWN_KEYS = [*sorted({s.key for s in FIELDS}), "declination_deg", "position_sigma_m", "bogus"]


def _toml_literal(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return (
            "nan"
            if math.isnan(value)
            else ("inf" if value > 0 else "-inf")
            if math.isinf(value)
            else repr(value)
        )
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return json.dumps(value)
    return "[" + ", ".join(_toml_literal(v) for v in value) + "]"


@given(
    st.dictionaries(
        st.sampled_from([*SECTIONS, "smoother", "nope"]),
        st.dictionaries(st.sampled_from(_KNOWN_KEYS), _TOML_VALUES, max_size=6),
        max_size=5,
    )
)
def test_any_toml_document_gives_a_config_or_a_config_error(
    tmp_path_factory: pytest.TempPathFactory, doc: dict[str, dict[str, Any]]
) -> None:
    text = "".join(
        f"[{section}]\n" + "".join(f"{k} = {_toml_literal(v)}\n" for k, v in table.items())
        for section, table in doc.items()
    )
    path = tmp_path_factory.mktemp("fuzz") / "c.toml"
    path.write_text(text, encoding="utf-8")
    try:
        resolved = resolve_config(path, {})
    except ConfigError:
        return
    assert isinstance(resolved.config, FilterConfig)


@given(st.binary(max_size=200))
def test_any_bytes_give_a_config_or_a_config_error(
    tmp_path_factory: pytest.TempPathFactory, data: bytes
) -> None:
    path = tmp_path_factory.mktemp("bytes") / "c.toml"
    path.write_bytes(data)
    with contextlib.suppress(ConfigError):
        resolve_config(path, {})
