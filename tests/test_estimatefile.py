"""Estimate files: ReplayResult → estimate/innovation streams → MCAP → ReplayResult."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from nav_tune import cli
from nav_tune.estimatefile import (
    estimate_log,
    estimate_stream,
    result_from_log,
    result_streams,
)
from nav_tune.estimation import (
    NUM_STATES,
    SENSOR_DIMS,
    STATE_NAMES,
    STATUS_NAMES,
    InnovationColumns,
    ReplayResult,
)
from nav_tune.log import KINDS, Log, Origin, Stream
from nav_tune.logfile import load_log, save_log

T0_NS = 1_718_000_000_123_456_789  # a realistic epoch-scale host time


def _innovations(rng: np.random.Generator, sensor: str, n: int) -> InnovationColumns:
    dim = SENSOR_DIMS[sensor]
    a = rng.normal(size=(n, dim, dim))
    s = a @ np.transpose(a, (0, 2, 1)) + np.eye(dim)  # symmetric positive definite
    r = np.abs(rng.normal(size=(n, 1, 1))) * np.eye(dim)
    t = np.sort(rng.uniform(5.0, 60.0, n))
    status = rng.choice([0, 0, 0, 1, 2, 5], size=n).astype(np.uint8)
    nis = rng.chisquare(dim, n)
    nis[status == 5] = np.nan
    nis[status == 2] = 0.0
    return InnovationColumns(
        sensor=sensor,
        t_s=t,
        valid_t_s=t - 0.05,
        status=status,
        nis=nis,
        gate_ratio=nis / 11.34,
        innovation=rng.normal(size=(n, dim)) * 10.0 ** rng.integers(-6, 3, (n, 1)),
        s=s,
        r=r,
    )


def _result(n: int = 200, seed: int = 1) -> ReplayResult:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, NUM_STATES)) * 100.0
    q = rng.normal(size=(n, 4))
    x[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
    innovations = {
        "gps_position": _innovations(rng, "gps_position", 40),
        "gps_velocity": _innovations(rng, "gps_velocity", 40),
        "mag": _innovations(rng, "mag", 70),
        "sonar": _innovations(rng, "sonar", 30),
        "radar": _innovations(rng, "radar", 0),  # no update: no stream
    }
    return ReplayResult(
        t0_ns=T0_NS,
        t_s=5.0 + np.arange(n) * 0.01 + rng.uniform(-1e-4, 1e-4, n),
        x=x,
        p_diag=np.abs(rng.normal(size=(n, NUM_STATES))) * 10.0 ** rng.integers(-12, 3, (n, 1)),
        att_var=np.abs(rng.normal(size=(n, 3))) * 1e-4,
        innovations=innovations,
        init_t_s=5.0,
        imu_samples=n,
        final_p=np.diag(np.arange(1.0, NUM_STATES + 1)) + 1e-3,
    )


def _source() -> Log:
    n = 30
    t = T0_NS + np.arange(n) * 10_000_000
    state = {c.name: np.zeros(n) for c in KINDS["truth"] if c.dtype == "float64"}
    state["qw"] = np.ones(n)
    log = Log(
        origin=Origin(33.7756, -84.3963, 280.5),
        vehicle={"gps_lever_arm_m": [0.1, -0.2, -0.5], "sensor_models": {"imu": "test"}},
    )
    log.add(Stream("truth", {"t_ns": t, **state}, {"source": "nav_tune simulator"}))
    log.add(Stream("onboard_estimate.1", {"t_ns": t, **state}, {"source": "EKF3"}))
    imu = {c.name: np.zeros(n) for c in KINDS["imu"] if c.dtype == "float64"}
    log.add(Stream("imu", {"t_ns": t, **imu}))
    log.metadata["simulation"] = {"seed": 3}
    return log


def _assert_results_equal(back: ReplayResult, want: ReplayResult, final_p: bool = True) -> None:
    assert back.t0_ns == want.t0_ns
    assert back.t_s.shape == want.t_s.shape
    assert np.all(np.abs(back.t_s - want.t_s) < 1e-9)
    for field in ("x", "p_diag", "att_var", *(["final_p"] if final_p else [])):
        a, b = getattr(back, field), getattr(want, field)
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), field
    assert back.init_t_s == want.init_t_s or (
        math.isnan(back.init_t_s) and math.isnan(want.init_t_s)
    )
    assert back.imu_samples == want.imu_samples
    assert sorted(back.innovations) == sorted(k for k, v in want.innovations.items() if len(v))
    for sensor, b in back.innovations.items():
        a = want.innovations[sensor]
        assert b.sensor == sensor
        assert np.all(np.abs(b.t_s - a.t_s) < 1e-9)
        assert np.all(np.abs(b.valid_t_s - a.valid_t_s) < 1e-9)
        for field in ("status", "nis", "gate_ratio", "innovation", "s", "r"):
            u, v = getattr(b, field), getattr(a, field)
            assert u.dtype == v.dtype and u.shape == v.shape, (sensor, field)
            assert u.tobytes() == v.tobytes(), (sensor, field)


def test_streams_carry_the_sensor_components_only() -> None:
    result = _result()
    streams = {s.name: s for s in result_streams(result)}
    assert list(streams) == [
        "estimate",
        "innovation.gps_position",
        "innovation.gps_velocity",
        "innovation.mag",
        "innovation.sonar",
    ]
    est = streams["estimate"]
    assert est.t_ns[0] == T0_NS + round(result.t_s[0] * 1e9)
    assert np.array_equal(est.t_ns - T0_NS, np.rint(result.t_s * 1e9).astype(np.int64))
    assert np.array_equal(est["pd_m"], result.x[:, 2])
    assert np.array_equal(est["var_terrain_m"], result.p_diag[:, 16])
    assert np.array_equal(est["var_att_d_rad2"], result.att_var[:, 2])
    assert est.meta["t0_ns"] == str(T0_NS)

    mag = streams["innovation.mag"]
    assert [c for c in mag.columns if c[:2] in ("in", "s_", "r_")] == [
        "innovation_0",
        "s_00",
        "r_00",
    ]
    assert mag.meta == {
        "sensor": "mag",
        "dim": "1",
        "unit": "rad",
        "status_codes": json.dumps(list(STATUS_NAMES)),
        "estimate": "estimate",
        "t0_ns": str(T0_NS),
    }
    gps = streams["innovation.gps_position"]
    assert {c for c in gps.columns if c[:2] in ("s_", "r_")} == {
        f"{m}_{i}{j}" for m in "sr" for i in range(3) for j in range(i, 3)
    }
    assert gps.meta["unit"] == "m" and gps.meta["dim"] == "3"
    assert streams["innovation.gps_velocity"].meta["unit"] == "m/s"
    src = result.innovations["gps_position"]
    assert np.array_equal(gps["s_12"], src.s[:, 1, 2])
    assert np.array_equal(gps["innovation_2"], src.innovation[:, 2])
    assert np.array_equal(gps["accepted"], src.status == 0)
    assert np.array_equal(gps["valid_t_ns"] - gps.t_ns, np.full(len(gps), -50_000_000))


def test_round_trip_through_mcap_is_bitwise(tmp_path: Path) -> None:
    result = _result()
    log = estimate_log(result, _source(), "[gps]\nlatency_s = 0.05\n", {"runtime_s": 1.5})
    save_log(log, tmp_path / "est.mcap")
    back = load_log(tmp_path / "est.mcap")
    assert back.equals(log)
    _assert_results_equal(result_from_log(back), result)


def test_never_initialised_and_empty_result_round_trip(tmp_path: Path) -> None:
    z = np.zeros((0, NUM_STATES))
    result = ReplayResult(T0_NS, np.zeros(0), z, z, np.zeros((0, 3)), {}, math.nan, 0)
    log = estimate_log(result, Log(), "", {})
    assert log.metadata["nav_tune.replay"]["init_t_s"] is None
    save_log(log, tmp_path / "e.mcap")
    _assert_results_equal(result_from_log(load_log(tmp_path / "e.mcap")), result)


def test_estimate_log_records_and_copies() -> None:
    source = _source()
    before = {s.name: s.t_ns.copy() for s in source}
    result = _result(50)
    log = estimate_log(result, source, "x = 1\n", {"rms": np.float64(0.5), "bad": math.nan})
    assert log.origin == source.origin and log.vehicle == source.vehicle
    assert log.vehicle is not source.vehicle
    assert list(log.streams)[-2:] == ["truth", "onboard_estimate.1"]
    assert "imu" not in log and "simulation" not in log.metadata
    assert log["truth"].equals(source["truth"])
    assert not np.shares_memory(log["truth"]["pn_m"], source["truth"]["pn_m"])
    assert log.metadata["nav_tune.config"] == {"toml": "x = 1\n"}
    record = log.metadata["nav_tune.replay"]
    assert record["rms"] == 0.5 and type(record["rms"]) is float and record["bad"] is None
    assert record["t0_ns"] == T0_NS and record["estimate_stream"] == "estimate"
    assert np.array_equal(np.array(record["final_p"]), result.final_p)
    assert {s.name: s.t_ns for s in source}.keys() == before.keys()  # source untouched
    with pytest.raises(ValueError, match="reserved"):
        estimate_log(result, source, "", {"t0_ns": 0})


def test_second_estimate_keeps_its_own_innovations() -> None:
    first, second = _result(20, seed=1), _result(30, seed=2)
    second.t0_ns = T0_NS + 7
    log = Log()
    for s in [*result_streams(first), *result_streams(second, "estimate.1")]:
        log.add(s)
    assert "innovation.mag.1" in log
    # Without any record the reader takes t0 from the stream meta; final_p is not there.
    _assert_results_equal(result_from_log(log, "estimate.1"), second, final_p=False)
    back = result_from_log(log)
    _assert_results_equal(back, first, final_p=False)
    assert not back.final_p.any()


def test_bad_inputs_raise() -> None:
    result = _result(10)
    with pytest.raises(ValueError, match="estimate"):
        result_streams(result, "truth")
    result.t_s[3] = math.nan
    with pytest.raises(ValueError, match="non-finite"):
        estimate_stream(result)
    result = _result(10)
    result.att_var = np.zeros((10, 2))
    with pytest.raises(ValueError, match="shapes"):
        estimate_stream(result)


def test_foxglove_decodes_the_estimate_file(tmp_path: Path) -> None:
    """The reference ROS 2 decoder reads every channel through its schema alone."""
    log = estimate_log(_result(20), _source(), "", {})
    save_log(log, tmp_path / "est.mcap")
    seen: dict[str, int] = {}
    with (tmp_path / "est.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            stream = log[channel.metadata["nav_tune.stream"]]
            i = seen.get(stream.name, 0)
            for col, values in stream.columns.items():
                want, got = values[i], getattr(decoded, col)
                assert got == want or (np.isnan(got) and np.isnan(want)), (channel.topic, col)
            seen[stream.name] = i + 1
    assert seen == {s.name: len(s) for s in log}


def test_info_lists_the_estimate_streams(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    save_log(estimate_log(_result(), _source(), "", {}), tmp_path / "est.mcap")
    assert cli.main(["info", str(tmp_path / "est.mcap"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["streams"]["estimate"]["count"] == 200
    assert info["streams"]["innovation.gps_position"]["count"] == 40
    assert info["streams"]["innovation.mag"]["columns"][-2:] == ["s_00", "r_00"]
    assert {"nav_tune.replay", "nav_tune.config"} <= set(info["records"])
    assert cli.main(["info", str(tmp_path / "est.mcap")]) == 0
    assert "innovation.sonar" in capsys.readouterr().out


def test_state_column_order_matches_the_filter() -> None:
    est = KINDS["estimate"]
    assert [c.name for c in est[1 : 1 + NUM_STATES]] == list(STATE_NAMES)
