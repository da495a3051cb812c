"""The barometer, end to end: the ISA height, the simulator's SCALED_PRESSURE barometer, the
C++ update against the numpy oracle, the offset against the simulator's truth, the
smoother's baro factors, the onboard height source turning the offset state on, and the
forum ArduCopter log whose onboard height follows its barometer."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from nav_tune import vehicle as vf
from nav_tune.atmosphere import isa_height_m, isa_pressure_pa
from nav_tune.estimatefile import estimate_stream
from nav_tune.estimation import ReplayResult
from nav_tune.log import ONBOARD_ORIGIN_IS_LOG_ORIGIN, Log, Stream
from nav_tune.metrics import errors_against, rms_summary
from nav_tune.parsers.ingest import ingest
from nav_tune.replay import driver
from nav_tune.replay.config import FilterConfig, resolve_config
from nav_tune.replay.oracle import oracle_replay
from nav_tune.replay.run import run_replay
from nav_tune.smoother.config import SmootherConfig
from nav_tune.smoother.graph import build_graph
from nav_tune.smoother.solve import solve

from .conftest import assert_replays_agree, shared_data

SimLog = Callable[..., Log]
REPO = Path(__file__).resolve().parents[1]
ORIGIN_HEIGHT_M = 290.0  # the simulator's origin.height_m default
# A barometer that drifts visibly against GPS height over a short flight.
BARO = {"baro__enabled": True, "baro__offset_m": 4.0, "baro__offset_walk_m_per_sqrt_s": 0.05}


def _config(log: Log, **baro: object) -> FilterConfig:
    cfg = resolve_config(
        REPO / "examples" / "simulator_latencies.toml", log.vehicle, origin=log.origin
    )
    return dataclasses.replace(cfg.config, baro=dataclasses.replace(cfg.config.baro, **baro))


def _replay(log: Log, cfg: FilterConfig) -> ReplayResult:
    inputs = driver.replay_inputs(log, cfg)
    return driver.replay(inputs, cfg, driver.initial_state(log, inputs, cfg))


def test_isa_height_is_the_standard_atmosphere_and_the_simulators_inverse() -> None:
    # ICAO Doc 7488 table: 89 874.6 Pa at 1000 m, 79 495.2 Pa at 2000 m, 54 019.9 Pa at 5000 m.
    for pressure, height in (
        (101325.0, 0.0),
        (89874.6, 1000.0),
        (79495.2, 2000.0),
        (54019.9, 5000.0),
    ):
        assert isa_height_m(pressure, 101325.0) == pytest.approx(height, abs=0.5)
    heights = np.array([-300.0, 0.0, 290.0, 1234.5, 8000.0])
    for qnh in (98000.0, 101325.0, 103500.0):
        back = [isa_height_m(p, qnh) for p in isa_pressure_pa(heights, qnh)]
        np.testing.assert_allclose(back, heights, atol=1e-6)
    assert math.isnan(isa_height_m(0.0, 101325.0)) and math.isnan(isa_height_m(-5.0, 101325.0))


def test_simulated_barometer_decodes_to_the_pressure_of_the_true_height(
    simulated_log: SimLog,
) -> None:
    """SCALED_PRESSURE through the real MAVLink framing and parser: the pressure height less
    the origin height and the drawn offset is the true height, to the noise."""
    log = simulated_log("fig16", 30.0, seed=4, baro__enabled=True, baro__noise_m=0.0,
                        baro__offset_walk_m_per_sqrt_s=0.0, baro__offset_m=4.0)  # fmt: skip
    baro, truth = log.streams["baro"], log.streams["truth"]
    assert len(baro) == pytest.approx(30.0 * 10.0, abs=2)
    height = np.array([isa_height_m(p, 101325.0) for p in baro["pressure_pa"]])
    latency_ns = 20_000_000  # baro.latency_s: the sample instant is arrival − latency
    true_up = -np.interp(baro.t_ns - latency_ns, truth.t_ns, truth["pd_m"])
    # SCALED_PRESSURE carries hPa as float32: ~0.01 m of height resolution at 1000 hPa.
    np.testing.assert_allclose(height - ORIGIN_HEIGHT_M - 4.0, true_up, atol=0.06)
    assert np.all(baro["temperature_c"] == pytest.approx(25.0, abs=0.01))


@pytest.mark.parametrize("offset_state", [False, True], ids=["constant", "offset-state"])
def test_cpp_agrees_with_the_numpy_oracle_with_the_barometer(
    simulated_log: SimLog, offset_state: bool
) -> None:
    log = simulated_log("aggressive", 25.0, seed=2, **BARO)
    cfg = _config(log, offset_state=offset_state)
    inputs = driver.replay_inputs(log, cfg)
    init = driver.initial_state(log, inputs, cfg)
    native = driver.replay(inputs, cfg, init)
    oracle = oracle_replay(inputs, cfg, init, cfg.replay.output_interval_s)
    records = native.innovations["baro"]
    assert (records.status == 0).sum() > 150 and (records.status == 7).sum() == 1
    assert native.source_states["baro"]["started"] == 1.0
    assert_replays_agree(native, oracle)


def test_offset_state_tracks_the_simulated_drift(simulated_log: SimLog) -> None:
    """With the offset state the filter's offset ends where the simulator's drifted to
    (within 3σ of its own variance), and the drift does not pull the height off the truth
    the way a constant offset lets it."""
    log = simulated_log("fig16", 120.0, seed=5, **{**BARO, "baro__offset_walk_m_per_sqrt_s": 0.1})
    drawn = log.metadata["simulation"]["drawn"]
    true_offset = ORIGIN_HEIGHT_M + drawn["baro.offset_end_m"]
    assert abs(drawn["baro.offset_end_m"] - 4.0) > 0.3  # the walk moved it
    tracked = _replay(log, _config(log, offset_state=True, offset_drift_var_m2ps=0.01,
                                   height_var_m2=0.04))  # fmt: skip
    state = tracked.source_states["baro"]
    sigma = math.sqrt(state["offset_var_m2"])
    assert abs(state["offset_m"] - true_offset) < max(3.0 * sigma, 0.3)
    held = _replay(log, _config(log, offset_state=False, height_var_m2=0.04))
    # Held: its variance stays the start's P_DD + R; tracked: updates shrank it below R.
    assert held.source_states["baro"]["offset_var_m2"] > 0.04 > state["offset_var_m2"]

    def vertical(result: ReplayResult) -> float:
        err = errors_against(estimate_stream(result), log["truth"])
        return float(rms_summary(err)["vertical_rms_m"])

    assert vertical(tracked) < vertical(held)


def test_barometer_smooths_the_height_of_a_noisy_gps(simulated_log: SimLog) -> None:
    """GPS height 2 m noisy, a steady barometer 0.1 m: fused, the height's error scatters
    a quarter as much. Its mean is the error of the height the offset started from (the
    static alignment's GPS average): the offset is a one-state filter beside the 17
    (aid/baro.hpp), so later GPS fixes do not move what the first reading set."""
    log = simulated_log("fig16", 60.0, seed=6, baro__enabled=True,
                        baro__offset_walk_m_per_sqrt_s=0.0,
                        gps__position_noise_m=[0.3, 0.3, 2.0])  # fmt: skip
    cfg = _config(log, offset_state=True, offset_drift_var_m2ps=1e-4, height_var_m2=0.04)
    gps = dataclasses.replace(cfg.gps, position_var_m2=(0.09, 0.09, 4.0))
    cfg = dataclasses.replace(cfg, gps=gps)
    with_baro = _replay(log, cfg)
    without = _replay(
        log, dataclasses.replace(cfg, baro=dataclasses.replace(cfg.baro, enabled=False))
    )
    vertical = [
        errors_against(estimate_stream(r), log["truth"]).position[:, 2]
        for r in (with_baro, without)
    ]
    assert np.std(vertical[0]) < 0.3 * np.std(vertical[1]), [np.std(v) for v in vertical]
    assert abs(np.mean(vertical[0])) < 0.5  # the alignment's height error, 2 m / √(25 fixes)


def test_smoother_fuses_the_barometer_with_its_offset(simulated_log: SimLog) -> None:
    log = simulated_log("fig16", 30.0, seed=4, **BARO)
    cfg = _config(log, offset_state=True, height_var_m2=0.04)
    inputs = driver.replay_inputs(log, cfg)
    ekf = driver.replay(inputs, cfg, driver.initial_state(log, inputs, cfg))
    sg = build_graph(inputs, cfg, SmootherConfig(), ekf)
    assert sg.has_baro_offset and len(sg.measurements["baro"]) > 200
    assert len(sg.keys_of(0)) == 4 + int(sg.has_terrain)  # X, V, B (T), Z
    solution = solve(sg, SmootherConfig(), 30.0)
    offset = solution.values.atDouble(sg.keys_of(len(sg.keyframe_t_s) - 1)[-1])
    true_offset = ORIGIN_HEIGHT_M + log.metadata["simulation"]["drawn"]["baro.offset_end_m"]
    assert offset == pytest.approx(true_offset, abs=0.5)


def test_the_onboard_height_source_decides_how_the_barometer_is_used() -> None:
    """Baro as the onboard height source: fused with its offset state. GPS (or a
    rangefinder): not fused, as onboard. Unknown: fused, offset constant (the defaults)."""
    baro = resolve_config(None, {vf.HEIGHT_SOURCE: "baro"})
    assert baro.config.baro.enabled and baro.config.baro.offset_state
    assert baro.sources["baro.offset_state"] == "vehicle"
    gps = resolve_config(None, {vf.HEIGHT_SOURCE: "gps_position"})
    assert not gps.config.baro.enabled and gps.sources["baro.enabled"] == "vehicle"
    unknown = resolve_config(None, {}).config.baro
    assert unknown.enabled and not unknown.offset_state


def test_an_onboard_origin_the_log_does_not_give_is_compared_without_its_offset() -> None:
    t = np.arange(0, 10_000_000_000, 100_000_000, dtype=np.int64)
    columns = {
        "t_ns": t, "pn_m": np.sin(t * 1e-9), "pe_m": np.zeros(len(t)), "pd_m": -0.1 * t * 1e-9,
        "vn_mps": np.zeros(len(t)), "ve_mps": np.zeros(len(t)), "vd_mps": np.zeros(len(t)),
        "qw": np.ones(len(t)), "qx": np.zeros(len(t)), "qy": np.zeros(len(t)), "qz": np.zeros(len(t)),
    }  # fmt: skip
    estimate = dict(columns, pn_m=columns["pn_m"] + 0.8, pd_m=columns["pd_m"] - 2.0)
    known = Stream("onboard_estimate", columns, {ONBOARD_ORIGIN_IS_LOG_ORIGIN: "true"})
    unknown = Stream("onboard_estimate", columns, {ONBOARD_ORIGIN_IS_LOG_ORIGIN: "false"})
    assert rms_summary(errors_against(estimate, known))["vertical_rms_m"] == pytest.approx(2.0)
    summary = rms_summary(errors_against(estimate, unknown))
    assert summary["vertical_rms_m"] == pytest.approx(0.0, abs=1e-12)
    assert summary["origin_offset_m"] == pytest.approx([0.8, 0.0, -2.0])


def test_forum_copter_log_agrees_with_its_baro_following_onboard_height() -> None:
    """The issue's proof: the ArduCopter log (EK2_ALT_SOURCE 0: height from the baro, no
    ORGN) turns the offset state on, fuses its barometer, and agrees with the onboard
    height within 0.5 m RMS once the onboard origin's unknown offset is removed."""
    log = ingest(
        [shared_data("ardupilot-forum", "log_0036_mechanical_failure.bin")], progress=False
    )
    assert log.vehicle[vf.HEIGHT_SOURCE] == "baro"
    outcome = run_replay(log)
    assert outcome.resolved.config.baro.offset_state is True
    baro = outcome.summary["sensors"]["baro"]
    assert baro["accepted"] > 1400
    onboard = outcome.summary["vs_onboard"]
    assert onboard["vertical_rms_m"] < 0.5
    assert len(onboard["origin_offset_m"]) == 3
    cfg = outcome.resolved.config
    without = dataclasses.replace(cfg, baro=dataclasses.replace(cfg.baro, enabled=False))
    err = errors_against(estimate_stream(_replay(log, without)), log["onboard_estimate"])
    assert rms_summary(err)["vertical_rms_m"] > onboard["vertical_rms_m"]
