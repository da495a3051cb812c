"""``nav-tune replay`` and the C++ batch driver: agreement with the numpy oracle,
determinism, the estimate file, the step API, JSON keys and user errors."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from nav_tune.cli import main
from nav_tune.commands import replay as replay_command
from nav_tune.estimatefile import result_from_log
from nav_tune.estimation import ReplayResult
from nav_tune.log import Log, Stream
from nav_tune.logfile import load_log, save_log
from nav_tune.progress import Bar
from nav_tune.replay import driver, kernel
from nav_tune.replay.config import FilterConfig, resolve_config
from nav_tune.replay.oracle import oracle_replay
from nav_tune.replay.run import engine_name, run_replay

from .conftest import assert_replays_agree

SimLog = Callable[..., Log]


def _both(log: Log, cfg: FilterConfig) -> tuple[ReplayResult, ReplayResult]:
    inputs = driver.replay_inputs(log, cfg)
    init = driver.initial_state(log, inputs, cfg)
    native = driver.replay(inputs, cfg, init)
    oracle = oracle_replay(
        inputs, cfg, init, cfg.replay.output_interval_s, fusion_order=cfg.replay.fusion_order
    )
    return native, oracle


@pytest.mark.parametrize(
    "covariance_interval_s, exact_jacobians", [(0.05, False), (0.0, True)], ids=["20Hz", "every"]
)
def test_cpp_agrees_with_the_numpy_oracle(
    simulated_log: SimLog, covariance_interval_s: float, exact_jacobians: bool
) -> None:
    """The issue's independent check: both engines give the same states and records."""
    log = simulated_log("aggressive", 25.0, seed=2)
    cfg = resolve_config(None, log.vehicle, origin=log.origin).config
    cfg = dataclasses.replace(
        cfg,
        covariance_interval_s=covariance_interval_s,
        gps=dataclasses.replace(cfg.gps, lever_arm_jacobian=exact_jacobians),
        sonar=dataclasses.replace(cfg.sonar, mount_jacobian=exact_jacobians),
    )
    native, oracle = _both(log, cfg)
    assert native.imu_samples > 1500
    assert (native.innovations["gps_position"].status == 0).sum() > 50
    assert_replays_agree(native, oracle)


def test_validity_order_agrees_with_the_oracle_and_fuses_after_the_validity_time(
    simulated_log: SimLog,
) -> None:
    """[replay] fusion_order = "validity": both engines merge by arrival − latency and fuse
    each measurement after the first IMU sample past its validity time (the oracle's event
    loop is written independently of the C++'s), with a GPS latency longer than the GPS
    period; the result differs from the arrival order's."""
    log = simulated_log("aggressive", 25.0, seed=2)
    cfg = resolve_config(None, log.vehicle, origin=log.origin).config.with_values(
        {"gps.position_latency_s": 0.25, "gps.velocity_latency_s": 0.12, "mag.latency_s": 0.03}
    )
    arrival, _ = _both(log, cfg)
    validity_cfg = cfg.with_values({"replay.fusion_order": "validity"})
    native, oracle = _both(log, validity_cfg)
    assert_replays_agree(native, oracle)
    assert not np.array_equal(native.x, arrival.x)
    gps = native.innovations["gps_position"]
    np.testing.assert_allclose(gps.t_s - gps.valid_t_s, 0.25, atol=1e-12)


def test_the_magnetometers_optimal_gain_agrees_with_the_oracle_and_corrects_the_tilt(
    simulated_log: SimLog,
) -> None:
    """``mag.heading_only = false`` (what tuning scores with): both engines give the
    optimal-gain heading update, whose roll and pitch corrections the heading-only gain
    never makes, so the states differ from the default's."""
    log = simulated_log("aggressive", 25.0, seed=2)
    cfg = resolve_config(None, log.vehicle, origin=log.origin).config
    heading_only, _ = _both(log, cfg)
    native, oracle = _both(log, cfg.with_values({"mag.heading_only": False}))
    assert_replays_agree(native, oracle)
    assert not np.allclose(native.x[:, 6:10], heading_only.x[:, 6:10], atol=1e-6)


def test_engine_names_and_the_oracles_former_name(caplog: pytest.LogCaptureFixture) -> None:
    """``--engine reference`` (the oracle's name before the smoother's trajectory took the
    word) still runs the oracle, with a warning; an unknown engine is refused."""
    assert [engine_name(e) for e in ("native", "oracle")] == ["native", "oracle"]
    with caplog.at_level(logging.WARNING):
        assert engine_name("reference") == "oracle"
    assert "now called 'oracle'" in caplog.text
    with pytest.raises(ValueError, match="native, oracle"):
        engine_name("numpy")


def test_replay_is_deterministic_byte_for_byte(simulated_log: SimLog, tmp_path: Path) -> None:
    log = simulated_log("fig16", 20.0)
    source = tmp_path / "log.mcap"
    save_log(log, source)
    outputs: list[bytes] = []
    for k in range(2):
        out = tmp_path / f"estimate{k}.mcap"
        assert main(["replay", str(source), "-o", str(out), "--json"]) == 0
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]


def test_estimate_file_reads_back(
    simulated_log: SimLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = simulated_log("fig16", 20.0)
    source = tmp_path / "log.mcap"
    save_log(log, source)
    out = tmp_path / "estimate.mcap"
    assert main(["replay", str(source), "-o", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    for key in ("duration_s", "imu_samples", "wall_s", "realtime_factor", "sensors",
                "position_rms_m", "velocity_rms_mps", "attitude_rms_deg"):  # fmt: skip
        assert key in summary, key
    assert summary["imu_samples"] > 1000 and summary["realtime_factor"] > 10
    for sensor in ("gps_position", "gps_velocity", "mag"):
        s = summary["sensors"][sensor]
        assert s["accepted"] + s["rejected"] + sum(s["other"].values()) == s["updates"] > 0
        assert s["mean_nis"] is not None
    back = load_log(out)
    assert {"estimate", "innovation.gps_position", "truth"} <= set(back.streams)
    result = result_from_log(back)
    assert len(result.t_s) == summary["estimate_rows"] == summary["imu_samples"]
    assert summary["imu_propagated"] == result.imu_samples == len(result.t_s) - 1
    assert "toml" in back.metadata["nav_tune.config"]


def test_step_api_matches_batch(simulated_log: SimLog) -> None:
    """The notebook API (one call per sample) gives the batch driver's states."""
    log = simulated_log("fig16", 20.0)
    cfg = resolve_config(None, log.vehicle, origin=log.origin).config
    inputs = driver.replay_inputs(log, cfg)
    batch = driver.replay(inputs, cfg, driver.initial_state(log, inputs, cfg))
    k0 = int(np.searchsorted(inputs.imu.t_s, batch.init_t_s))
    native = kernel.native()
    f = native.Ekf(cfg.to_native(native))
    p0 = np.diag(np.full(17, 0.01))
    x0 = batch.x[0]
    f.initialise(batch.init_t_s, x0, p0)
    g = inputs.gps_position
    j = int(np.searchsorted(g.t_s, batch.init_t_s, side="right"))
    for i in range(k0 + 1, k0 + 400):
        t = inputs.imu.t_s[i]
        f.propagate(t, np.array([a[i] for a in inputs.imu.accel]),
                    np.array([w[i] for w in inputs.imu.gyro]))  # fmt: skip
        while j < len(g.t_s) and g.t_s[j] < inputs.imu.t_s[i + 1]:
            rec = f.update_gps_position(g.t_s[j], np.array([v[j] for v in g.value]))
            assert rec.dim == 3 and rec.s.shape == (3, 3) and rec.sensor == 0
            j += 1
    assert f.initialised and f.time == inputs.imu.t_s[k0 + 399]
    assert np.linalg.norm(f.state[6:10]) == pytest.approx(1.0, abs=1e-12)
    # Different initial P and only GPS position updates: close to, not equal to, the batch.
    row = int(np.searchsorted(batch.t_s, f.time))
    assert np.abs(f.state[:3] - batch.x[row, :3]).max() < 0.5


def test_config_errors_are_user_errors(
    simulated_log: SimLog, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = simulated_log("fig16", 20.0)
    source = tmp_path / "log.mcap"
    save_log(log, source)
    bad = tmp_path / "bad.toml"
    bad.write_text("[gps]\nposition_latncy_s = 0.1\n", encoding="utf-8")
    assert main(["replay", str(source), "--config", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "position_latncy_s" in err and "position_latency_s" in err
    assert main(["replay", str(tmp_path / "missing.mcap")]) == 2


def test_log_without_imu_is_a_user_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = Log()
    log.add(Stream("mag", {"t_ns": np.array([1, 2]), "mag_x_t": np.zeros(2), "mag_y_t": np.zeros(2),
                           "mag_z_t": np.zeros(2)}))  # fmt: skip
    path = tmp_path / "nomu.mcap"
    save_log(log, path)
    assert main(["replay", str(path)]) == 2
    assert "no 'imu' stream" in capsys.readouterr().err


def test_sensor_time_source_removes_read_jitter(simulated_log: SimLog) -> None:
    """With a jittery recorder (3 ms), sensor time tags mapped by the clock fit time the
    IMU and GPS far better than host receive times."""
    log = simulated_log("fig16", 20.0, seed=4, recorder__read_jitter_s=0.003)
    imu = log["imu"]
    mapped = driver.sensor_time_on_host(imu)
    assert mapped is not None
    # The simulator reads every 10 ms: host delay = latency + transmission + wait + jitter.
    host_delay = np.diff(imu.t_ns) * 1e-9
    mapped_step = np.diff(mapped) * 1e-9
    assert np.std(mapped_step) < 0.1 * np.std(host_delay)
    assert abs(np.median(mapped_step) - 0.01) < 1e-6  # the IMU's own 100 Hz
    assert np.all(mapped <= imu.t_ns + 1_000_000)  # lower envelope: not later than receipt
    assert driver.sensor_time_on_host(log["mag"]) is None  # HMR2300: no time tags


def test_progress_is_sized_from_the_imu_stream_replayed(
    simulated_log: SimLog, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """With ``[replay] imu_stream`` naming another IMU, the progress total is its length."""
    base = simulated_log("fig16", 20.0)
    log = Log(streams=dict(base.streams), origin=base.origin, vehicle=base.vehicle)
    imu = base["imu"]
    log.add(Stream("imu.1", {k: v[::2] for k, v in imu.columns.items()}, meta=dict(imu.meta)))
    config = tmp_path / "second_imu.toml"
    config.write_text('[replay]\nimu_stream = "imu.1"\n', encoding="utf-8")
    totals: list[int] = []
    consumed: list[int] = []
    outcome = run_replay(log, config, progress=consumed.append, progress_total=totals.append)
    assert totals == [len(log["imu.1"])] and totals[0] < len(imu)
    assert sum(consumed) == totals[0]
    assert outcome.result.imu_samples < totals[0]  # samples after the static alignment

    # The command's bar is sized the same way (it used to take the "imu" stream's length).
    log_path = tmp_path / "two_imus.mcap"
    save_log(log, log_path)
    sized: list[int] = []

    @contextlib.contextmanager
    def recording_bar(description: str, total: int | None, enabled: bool = True) -> Iterator[Bar]:
        bar = Bar(None, None)
        bar.set_total = sized.append  # type: ignore[method-assign]
        yield bar

    monkeypatch.setattr(replay_command, "progress_bar", recording_bar)
    assert main(["replay", str(log_path), "--config", str(config), "--json"]) == 0
    assert sized == totals
