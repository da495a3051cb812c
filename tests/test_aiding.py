"""The aid-source table (nav_tune.aiding) against everything derived from it or mirroring it:
the C++ SensorId enum, the streams and columns the replay reads, the binding's series,
the innovation streams it writes, the configuration schema and the smoother's factors."""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from nav_tune import _native, aiding, schema
from nav_tune.aiding import AID_SOURCES
from nav_tune.estimatefile import result_streams
from nav_tune.estimation import (
    ImuColumns,
    RangeColumns,
    ReplayInputs,
    ScalarColumns,
    Vector3Columns,
)
from nav_tune.log import KINDS, Log, Stream, kind_of
from nav_tune.replay import driver, kernel
from nav_tune.replay.config import (
    SECTIONS,
    SPECS,
    STREAM_KINDS,
    FilterConfig,
    ReplayConfig,
    resolve_config,
)
from nav_tune.smoother import graph

SimLog = Callable[..., Log]
EKF_HEADERS = Path(__file__).resolve().parents[1] / "cpp" / "include" / "nav_tune" / "ekf"


def _cpp_sensor_ids() -> list[tuple[str, int]]:
    """(enumerator, value) of ``enum class SensorId``, wherever it lives under ekf/."""
    pattern = re.compile(r"enum\s+class\s+SensorId\b[^{;]*\{(?P<body>[^}]*)\}", re.S)
    found = [
        m.group("body")
        for path in sorted(EKF_HEADERS.rglob("*.h*"))
        if (m := pattern.search(path.read_text(encoding="utf-8")))
    ]
    assert len(found) == 1, f"expected one SensorId enum under {EKF_HEADERS}, found {len(found)}"
    body = re.sub(r"//[^\n]*|/\*.*?\*/", "", found[0], flags=re.S)
    ids, next_value = [], 0
    for item in (e.strip() for e in body.split(",")):
        if not item:
            continue
        name, _, value = (p.strip() for p in item.partition("="))
        next_value = int(value, 0) if value else next_value
        ids.append((name, next_value))
        next_value += 1
    return ids


def test_table_matches_the_cpp_sensor_id_enum() -> None:
    """Same sensors, ids and order as the C++ (the binding does not expose the enum)."""
    assert [(r.cpp_enumerator, r.sensor_id) for r in AID_SOURCES] == _cpp_sensor_ids()


def test_rows_are_consistent() -> None:
    for index, row in enumerate(AID_SOURCES):
        assert row.sensor_id == index, row.name
        assert aiding.aid_source(row.name) is row
    with pytest.raises(KeyError, match="known: gps_position"):
        aiding.aid_source("airspeed")


def test_stream_columns_exist_in_the_log_schema() -> None:
    """Each row reads columns its stream kind has (nav_tune.log.KINDS)."""
    for row in AID_SOURCES:
        columns = {c.name for c in KINDS[row.stream_kind]}
        wanted = {*row.value_columns, *row.sigma_columns, *filter(None, [row.valid_column])}
        assert wanted <= columns, (row.name, wanted - columns)
        assert len(row.value_columns) == (3 if row.layout == "vector3" else 1), row.name
        assert len(row.sigma_columns) in (0, 3), row.name
        assert bool(row.valid_column) == (row.layout == "range"), row.name


def test_replay_inputs_hold_one_attribute_per_row_of_its_layout() -> None:
    notes = {"unused", "imu_stream", "imu_fix"}  # what the summary says of the inputs
    fields = {f.name for f in dataclasses.fields(ReplayInputs)} - {"t0_ns", "imu", *notes}
    assert fields == set(aiding.NAMES)
    inputs = ReplayInputs(0, ImuColumns())
    for row in AID_SOURCES:
        layout = {"vector3": Vector3Columns, "range": RangeColumns, "scalar": ScalarColumns}
        assert isinstance(inputs.aid(row.name), layout[row.layout]), row.name


class _Reads(dict[str, Stream]):
    """A log's streams that remember which were looked up by name."""

    def __init__(self, streams: dict[str, Stream]) -> None:
        super().__init__(streams)
        self.read: set[str] = set()

    def get(self, key: str, default: Any = None) -> Any:
        self.read.add(key)
        return super().get(key, default)

    def __getitem__(self, key: str) -> Stream:
        self.read.add(key)
        return super().__getitem__(key)


def _config(log: Log) -> FilterConfig:
    return resolve_config(None, log.vehicle, origin=log.origin).config


def test_replay_reads_the_imu_and_the_tables_streams_only(simulated_log: SimLog) -> None:
    log = simulated_log("aggressive", 25.0, seed=2, baro__enabled=True)
    reads = _Reads(log.streams)
    driver.replay_inputs(dataclasses.replace(log, streams=reads), _config(log))
    assert reads.read == {"imu", *(row.stream_kind for row in AID_SOURCES)}


def test_each_rows_stream_key_feeds_that_row_only(simulated_log: SimLog) -> None:
    """Pointing ``[replay] <kind>_stream`` at an absent instance empties that row alone."""
    log = simulated_log("aggressive", 25.0, seed=2, baro__enabled=True)
    cfg = _config(log)
    full = driver.replay_inputs(log, cfg)
    for row in AID_SOURCES:
        assert len(full.aid(row.name).t_s) > 0, row.name
        field = row.stream_key.split(".")[1]
        absent = dataclasses.replace(cfg.replay, **{field: f"{row.stream_kind}.9"})
        inputs = driver.replay_inputs(log, dataclasses.replace(cfg, replay=absent))
        for other in AID_SOURCES:
            n = len(inputs.aid(other.name).t_s)
            assert n == (0 if other is row else len(full.aid(other.name).t_s)), (row, other)


def _record_counts(cfg: FilterConfig, inputs: _native.ReplayInputs) -> list[int]:
    """Innovation records per sensor id of a C++ replay of the binding's ``ReplayInputs``."""
    native = kernel.native()
    eye = np.eye(17)
    replayer = native.Replayer(cfg.to_native(native), inputs, True, 5.0, 0.0, eye[0], eye, 0.0)
    while not replayer.run(100_000):
        pass
    return [len(replayer.take_records(row.sensor_id)) for row in AID_SOURCES]


def _empty_series(native: kernel.NativeModule, series: _native.AidSeries) -> _native.AidSeries:
    """A series of the same type as ``series`` without samples."""
    t = np.zeros(0)
    if isinstance(series, native.RangeSeries):
        return native.RangeSeries(t, t, np.zeros(0, dtype=bool))
    if isinstance(series, native.ScalarSeries):
        return native.ScalarSeries(t, t)
    return native.Vector3Series(t, (t, t, t))


def test_binding_takes_every_rows_series_at_its_id(simulated_log: SimLog) -> None:
    """The binding reads each row's series at the row's id: every measurement gives one
    record of its row; an empty series makes the row's source absent (its records alone
    vanish); a series of another layout at a row's id, or a wrong count, is refused."""
    log = simulated_log("aggressive", 25.0, seed=2, baro__enabled=True)
    cfg = _config(log)
    inputs = driver.replay_inputs(log, cfg)
    native = kernel.native()
    packed = driver.native_inputs(native, inputs)
    full = _record_counts(cfg, packed)
    assert full == [len(inputs.aid(row.name).t_s) for row in AID_SOURCES]
    assert min(full) > 0
    aid = list(packed.aid)
    assert [len(series) for series in aid] == full
    for row in AID_SOURCES:
        without = [_empty_series(native, s) if i == row.sensor_id else s for i, s in enumerate(aid)]
        expected = [0 if other is row else n for other, n in zip(AID_SOURCES, full, strict=True)]
        assert _record_counts(cfg, native.ReplayInputs(packed.imu, without)) == expected, row.name
        stranger = next(s for s in aid if type(s) is not type(aid[row.sensor_id]))
        swapped = [stranger if i == row.sensor_id else s for i, s in enumerate(aid)]
        with pytest.raises(TypeError, match=re.escape(f"aid[{row.sensor_id}] ({row.name})")):
            native.ReplayInputs(packed.imu, swapped)
    with pytest.raises(ValueError, match="one per aid source"):
        native.ReplayInputs(packed.imu, aid[:-1])


def test_series_read_the_callers_arrays_in_place_and_check_lengths() -> None:
    """float64 C-contiguous columns are read in place (no copy), other columns converted
    once; a column whose length is not the times' is refused, naming it."""
    native = kernel.native()
    t = np.arange(4.0)
    values = (t + 1.0, t + 2.0, t + 3.0)
    series = native.Vector3Series(t, values)
    assert np.shares_memory(series.t, t) and np.shares_memory(series.value[2], values[2])
    assert series.sigma is None
    strided = np.arange(8.0)[::2]
    converted = native.ScalarSeries(t, strided)
    assert not np.shares_memory(converted.value, strided)
    np.testing.assert_array_equal(converted.value, strided)
    with pytest.raises(ValueError, match=re.escape("RangeSeries: valid has 3 samples, t has 4")):
        native.RangeSeries(t, t, np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match=re.escape("ImuSeries: gyro[1] has 3 samples")):
        native.ImuSeries(t, values, (t, t[:3], t))


def test_replay_writes_the_tables_innovation_streams(simulated_log: SimLog) -> None:
    """A replay yields one innovation stream per row, in table order, of the row's dim and
    unit (the aggressive flight gives every sensor updates, the radar included)."""
    log = simulated_log("aggressive", 25.0, seed=2, baro__enabled=True)
    cfg = _config(log)
    inputs = driver.replay_inputs(log, cfg)
    result = driver.replay(inputs, cfg, driver.initial_state(log, inputs, cfg))
    assert tuple(result.innovations) == aiding.NAMES
    streams = [s for s in result_streams(result) if s.kind != "estimate"]
    assert [s.name for s in streams] == [row.innovation_kind for row in AID_SOURCES]
    for row, stream in zip(AID_SOURCES, streams, strict=True):
        assert kind_of(stream.name) == "innovation"
        assert stream.meta["dim"] == str(row.dim) and stream.meta["unit"] == row.unit
        assert {f"innovation_{i}" for i in range(row.dim)} <= set(stream.columns)
        assert f"innovation_{row.dim}" not in stream.columns
        assert result.innovations[row.name].innovation.shape[1] == row.dim


def test_config_schema_has_every_rows_keys_with_units_in_their_names() -> None:
    """Tuning fits these keys: each exists, in the row's section, its unit in its name."""
    for row in AID_SOURCES:
        assert row.section in SECTIONS, row.name
        assert STREAM_KINDS[row.stream_key] == row.stream_kind
        assert SPECS[row.latency_key].unit == "s" and row.latency_key.endswith("_s")
        gate_keys = tuple(g.key for g in row.gates)
        keys = (row.latency_key, *row.noise_keys, *row.mount_keys, *gate_keys)
        for dotted in keys:
            spec = SPECS[dotted]  # KeyError: the table names a key the schema lacks
            assert spec.section == row.section and spec.native, dotted
            named = schema.named_unit(spec.key)
            dimensionless = spec.unit in ("1", "m/m")  # gates, σ fraction, a rotation
            assert named == spec.unit or (named is None and dimensionless), dotted
        # The gates partition the innovation's rows, each row gated once.
        assert sorted(i for g in row.gates for i in g.rows) == list(range(row.dim)), row.name
        for dotted in row.mount_keys:
            assert SPECS[dotted].kind in ("vec3", "mat3"), dotted
        # The innovation's unit is the noise's: a variance in unit², or a σ in unit.
        unit = row.unit if "/" not in row.unit else f"({row.unit})"
        assert SPECS[row.noise_keys[0]].unit in (row.unit, f"{unit}²"), row.name


def test_config_sections_and_stream_keys_are_the_tables() -> None:
    aid_sections = [s for s in SECTIONS if s not in ("filter", "process", "init", "replay")]
    assert tuple(aid_sections) == aiding.sections() == ("gps", "mag", "sonar", "radar", "baro")
    streams = {f.name for f in dataclasses.fields(ReplayConfig) if f.name.endswith("_stream")}
    # Besides the aid sources: the IMU, and the power that corrects the magnetometer.
    others = {"imu_stream", "power_stream"}
    assert streams == {*others, *(row.stream_key.split(".")[1] for row in AID_SOURCES)}
    for section in aiding.sections():
        assert any(s.section == section for s in SPECS.values()), section
        assert hasattr(FilterConfig(), section), section


def test_smoother_has_a_factor_builder_for_every_row_and_none_unused() -> None:
    assert {row.smoother_factor for row in AID_SOURCES} == set(graph._FACTORS)
    assert graph.MEASUREMENT_SENSORS == aiding.NAMES
