"""The one configuration schema: the native binding and its stub agree with it, every key of
every stage carries its unit, and the engine behaves alike for every stage."""

from __future__ import annotations

import ast
import logging
from pathlib import Path

import pytest

from nav_tune import _native, schema
from nav_tune.errors import ConfigError, NavTuneError
from nav_tune.replay import config as replay_config
from nav_tune.sim import config as sim_config
from nav_tune.smoother import config as smoother_config

STUB = Path(__file__).resolve().parent.parent / "nav_tune" / "_native.pyi"
SCHEMAS = {
    "replay": replay_config.SCHEMA,
    "smoother": smoother_config.SCHEMA,
    "sim": sim_config.SCHEMA,
}
# The stub's annotation of each native kind.
STUB_TYPES = {
    "float": "float",
    "bool": "bool",
    "int": "int",
    "vec3": "F64Array",
    "mat3": "F64Array",
}


def _bound_attributes(cls: type) -> set[str]:
    """The nanobind ``def_rw`` fields of a bound struct (properties on the class)."""
    return {k for k, v in vars(cls).items() if not k.startswith("_") and isinstance(v, property)}


def _stub_classes() -> dict[str, dict[str, str]]:
    """Annotated attributes of each class in ``_native.pyi``: name → {attribute: annotation}."""
    tree = ast.parse(STUB.read_text(encoding="utf-8"))
    return {
        node.name: {
            item.target.id: ast.unparse(item.annotation)
            for item in node.body
            if isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name)
        }
        for node in tree.body
        if isinstance(node, ast.ClassDef)
    }


def _native_sections() -> dict[str, list[schema.Field]]:
    out: dict[str, list[schema.Field]] = {}
    for spec in replay_config.NATIVE_FIELDS:
        out.setdefault(spec.section, []).append(spec)
    return out


def _binding_class(section: str) -> type:
    config = _native.EkfConfig()
    return type(config) if section == "filter" else type(getattr(config, section))


def test_every_native_field_is_bound_under_its_name_and_nothing_else_is() -> None:
    sections = _native_sections()
    for section, specs in sections.items():
        expected = {s.key for s in specs}
        if section == "filter":  # the top level also holds one struct per section
            expected |= set(sections) - {"filter"}
        assert _bound_attributes(_binding_class(section)) == expected, section


def test_the_stub_declares_every_native_field_with_its_type_and_nothing_else() -> None:
    stubs = _stub_classes()
    sections = _native_sections()
    for section, specs in sections.items():
        cls = _binding_class(section).__name__
        expected = {s.key: STUB_TYPES[s.kind] for s in specs}
        if section == "filter":
            expected |= {
                name: _binding_class(name).__name__ for name in sections if name != "filter"
            }
        assert stubs[cls] == expected, cls
    bound = {_binding_class(section).__name__ for section in sections}
    config_stubs = {
        name for name in stubs if name.startswith("Ekf") and name.endswith(("Config", "Noise"))
    }
    assert config_stubs == bound  # no stub of a config struct the schema does not know


def test_native_values_round_trip_through_the_binding() -> None:
    """The names match and each value lands in its own field (a default differs from the
    value written: a swapped binding would show)."""
    config = replay_config.FilterConfig.from_native(_native.EkfConfig())
    assert config == replay_config.FilterConfig()
    process = _native.EkfConfig().process
    process.accel_bias_var_m2ps5, process.gyro_bias_var_rad2ps3 = 3e-4, 5e-6
    assert (process.accel_bias_var_m2ps5, process.gyro_bias_var_rad2ps3) == (3e-4, 5e-6)


# --- units in the key names --------------------------------------------------------------------

# Units that need no name: pure numbers, ratios, counts, probabilities, σ multiples.
DIMENSIONLESS = {"", "1", "m/m", "σ", "1/sample", "1/epoch"}


@pytest.mark.parametrize("stage", SCHEMAS)
def test_every_key_names_its_unit_or_is_dimensionless(stage: str) -> None:
    for spec in SCHEMAS[stage].fields:
        if spec.kind in ("bool", "choice", "str"):
            continue
        if spec.unit in DIMENSIONLESS:
            continue
        assert schema.named_unit(spec.key) == spec.unit, f"{stage} {spec.dotted} [{spec.unit}]"


# --- the engine, alike for every stage ---------------------------------------------------------


@pytest.mark.parametrize(
    ("old", "new"),
    [("accel_bias_var", "accel_bias_var_m2ps5"), ("gyro_bias_var", "gyro_bias_var_rad2ps3")],
)
def test_the_old_bias_variance_keys_still_read_with_a_warning(
    tmp_path: Path, caplog: pytest.LogCaptureFixture, old: str, new: str
) -> None:
    path = tmp_path / "old.toml"
    path.write_text(f"[process]\n{old} = 2e-5\n", encoding="utf-8")
    with caplog.at_level(logging.WARNING, logger="nav_tune.schema"):
        resolved = replay_config.resolve_config(path, {})
    assert getattr(resolved.config.process, new) == 2e-5
    assert resolved.sources[f"process.{new}"] == "file"
    assert f"{path}: [process] {old}: deprecated key, use {new} instead" in caplog.text
    path.write_text(f"[process]\n{old} = 2e-5\n{new} = 2e-5\n", encoding="utf-8")
    with pytest.raises(ConfigError, match=f"the same value as {old}; give only one of them"):
        replay_config.resolve_config(path, {})


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ("imu.accel_bias_walk_mps3", "imu.accel_bias_walk_mps2_per_sqrt_s"),
        ("imu.gyro_bias_walk_radps2", "imu.gyro_bias_walk_radps_per_sqrt_s"),
    ],
)
def test_the_old_simulator_bias_walk_keys_still_read_with_a_warning(
    caplog: pytest.LogCaptureFixture, old: str, new: str
) -> None:
    with caplog.at_level(logging.WARNING, logger="nav_tune.schema"):
        cfg = sim_config.build_config([sim_config.apply_assignments([f"{old}=0.002"])])
    assert cfg.number(new) == 0.002 and old not in cfg.as_dict()
    assert f"setting {old}: deprecated key, use {new.split('.')[1]} instead" in caplog.text
    with pytest.raises(NavTuneError, match=f"the same value as {old}; give only one of them"):
        sim_config.build_config([{old: 0.002, new: 0.002}])
    assert sim_config.build_config([{old: 0.001}, {new: 0.003}]).number(new) == 0.003


def test_written_toml_uses_the_new_names() -> None:
    text = replay_config.config_to_toml(replay_config.resolve_config(None, {}))
    assert "accel_bias_var_m2ps5 = 0.0001  # (m/s²)²/s; source: default" in text
    assert "gyro_bias_var_rad2ps3 = 1e-06  # (rad/s)²/s; source: default" in text
    assert "accel_bias_var =" not in text


@pytest.mark.parametrize(
    ("stage", "dotted", "raw", "message"),
    [
        ("replay", "gps.position_latency_s", -1, "L: must be >= 0, got -1.0"),
        ("smoother", "smoother.max_iterations", 2.5, "L: expected an integer, got float 2.5"),
        ("sim", "imu.rate_hz", "x", "L: expected a number, got str 'x'"),
        ("sim", "imu.position_m", [1, 2], "L: expected 3 numbers, got 2"),
        ("replay", "mag.rotation", [[1, 0, 0]] * 3, "L: not orthonormal"),
        ("sim", "gps.protocol", "sirf", "L: must be one of novatel-oem, ubx, nmea, got 'sirf'"),
    ],
)
def test_one_message_style_for_every_stage(
    stage: str, dotted: str, raw: object, message: str
) -> None:
    with pytest.raises(ConfigError) as info:
        SCHEMAS[stage][dotted].parse(raw, "L")
    assert str(info.value).startswith(message)


def test_suggestions_look_in_the_section_then_elsewhere() -> None:
    s = replay_config.SCHEMA
    assert s.hint("process", "accel_bias_var_m2ps") == " (did you mean 'accel_bias_var_m2ps5'?)"
    assert s.hint("gps", "declination_rad") == " (did you mean [mag] declination_rad?)"
    assert s.hint("gps", "zzz") == ""
    assert sim_config.SCHEMA.closest("imu.rate_h")[0] == "imu.rate_hz"


def test_layered_sources_name_the_last_layer_that_gave_a_value() -> None:
    fields = smoother_config.FIELDS
    values, sources = schema.layered(
        fields, [("a", {"smoother.solver": "batch"}), ("b", {"smoother.solver": "isam2"})]
    )
    assert values["smoother.solver"] == "isam2" and sources["smoother.solver"] == "b"
    assert sources["smoother.marginals"] == "default"
