"""The EKF on the simulator's flights: the thesis' SITL checks (§4) as tests.

Every replay runs with the simulator's true latencies in the configuration (finding
them is the tuning issue's job) and otherwise the defaults: thesis Table 2 noise, the
vehicle facts the simulator records (lever arms, compass calibration, declination).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from nav_tune.estimatefile import estimate_stream
from nav_tune.log import Log
from nav_tune.metrics import ErrorSeries, errors_against
from nav_tune.replay.run import ReplayOutcome, run_replay

from .conftest import NOISE_FREE, SIMULATOR_LATENCIES

SimLog = Callable[..., Log]


@pytest.fixture(scope="module")
def config_file() -> Path:
    """The simulator's default latencies (examples/simulator_latencies.toml)."""
    return SIMULATOR_LATENCIES


def _replay(log: Log, config: Path) -> tuple[ReplayOutcome, ErrorSeries]:
    outcome = run_replay(log, config)
    return outcome, errors_against(estimate_stream(outcome.result), log["truth"])


def _seconds(err: ErrorSeries, log: Log) -> np.ndarray:
    return (err.t_ns - log["truth"].t_ns[0]) * 1e-9


def test_noise_free_flight_follows_the_truth(simulated_log: SimLog, config_file: Path) -> None:
    """The thesis' SITL criterion: with perfect sensors the estimate is the truth."""
    log = simulated_log(
        "aggressive", 60.0, seed=1, **{k.replace(".", "__"): v for k, v in NOISE_FREE.items()}
    )
    outcome, err = _replay(log, config_file)
    t = _seconds(err, log)
    flying = t > 6.0  # after the static alignment
    assert np.linalg.norm(err.position[flying], axis=1).max() < 0.05
    assert np.linalg.norm(err.velocity[flying], axis=1).max() < 0.05
    assert np.degrees(err.angle_rad[flying]).max() < 1.0
    assert outcome.summary["position_rms_m"] < 0.02
    for sensor, s in outcome.summary["sensors"].items():
        assert s["rejected"] == 0, sensor


@pytest.mark.parametrize("scenario", ["fig16", "fig18", "aggressive"])
def test_errors_stay_inside_the_filters_3_sigma(
    simulated_log: SimLog, config_file: Path, scenario: str
) -> None:
    """NEES check: with noise, errors within the filter's own 3σ about 99 % of the time."""
    log = simulated_log(scenario, 60.0 if scenario == "aggressive" else 45.0, seed=3)
    outcome, _ = _replay(log, config_file)
    truth = outcome.summary["truth"]
    for group in ("position", "velocity", "attitude"):
        assert truth[f"{group}_within_3sigma"] >= 0.97, (group, truth)
    assert truth["position_rms_m"] < 0.1 and truth["attitude_rms_deg"] < 1.0


def test_gps_outage_drifts_north_east_but_not_down(
    simulated_log: SimLog, config_file: Path
) -> None:
    """Thesis figure 17: GPS lost 15–30 s on the ground; the sonar holds the height."""
    log = simulated_log("fig17", 45.0, seed=1)
    outcome, err = _replay(log, config_file)
    t = _seconds(err, log)
    est = estimate_stream(outcome.result)
    var = {a: est[f"var_p{a}_m"][err.index] for a in "ned"}
    before = (t > 10) & (t < 15)
    end_of_outage = (t > 29) & (t < 30)
    after = t > 35
    horizontal = np.linalg.norm(err.position[:, :2], axis=1)
    assert horizontal[end_of_outage].max() > 5 * horizontal[before].max()
    assert np.sqrt(var["n"][end_of_outage]).min() > 10 * np.sqrt(var["n"][before]).max()
    # Down: the sonar keeps error and σ small through the outage.
    assert np.abs(err.position[(t > 15) & (t < 30), 2]).max() < 0.1
    assert np.sqrt(var["d"][end_of_outage]).max() < 0.15
    # GPS back: the horizontal error returns to its pre-outage size.
    assert horizontal[after].max() < 2 * horizontal[before].max() + 0.02
    # No GPS update is applied inside the outage (filter time ≈ simulation time here).
    gps = outcome.result.innovations["gps_position"]
    t0 = (log["truth"].t_ns[0] - outcome.result.t0_ns) * 1e-9
    inside = (gps.valid_t_s - t0 > 15.0) & (gps.valid_t_s - t0 < 30.0)
    assert not np.any(inside & (gps.status == 0))


def test_sonar_leaving_its_range_causes_no_altitude_step(
    simulated_log: SimLog, config_file: Path
) -> None:
    """Thesis figure 18: climbing beyond the sonar's 35 ft and back gives no step in height."""
    log = simulated_log("fig18", 45.0, seed=1)
    outcome, err = _replay(log, config_file)
    t = _seconds(err, log)
    sonar = outcome.result.innovations["sonar"]
    out_of_range = sonar.status == 2
    assert out_of_range.sum() > 30  # the climb takes the sonar out of its range …
    assert (sonar.status[sonar.t_s > sonar.t_s[out_of_range].max()] == 0).sum() > 20  # … and back
    flying = t > 6.0
    vertical = err.position[flying, 2]
    assert np.abs(np.diff(vertical)).max() < 0.03  # no step, however the sonar comes and goes
    assert np.abs(vertical).max() < 0.15


def test_gps_outliers_are_rejected_by_the_gate(simulated_log: SimLog, config_file: Path) -> None:
    log = simulated_log(
        "aggressive", 60.0, seed=5, gps__outlier_rate=0.05, gps__outlier_sigma_m=3.0
    )
    outcome, _ = _replay(log, config_file)
    injected = np.array(log.metadata["simulation"]["drawn"]["gps.outliers"], dtype=float).reshape(
        -1, 4
    )
    gps = outcome.result.innovations["gps_position"]
    t0 = (log["truth"].t_ns[0] - outcome.result.t0_ns) * 1e-9
    valid_t = gps.valid_t_s - t0  # simulation time of each measurement's validity
    big = injected[np.linalg.norm(injected[:, 1:], axis=1) > 0.5]
    assert len(big) >= 5
    for t_out, *_ in big:
        k = int(np.argmin(np.abs(valid_t - t_out)))
        assert abs(valid_t[k] - t_out) < 0.02 and gps.status[k] == 1, t_out
    clean = np.ones(len(gps), dtype=bool)
    for t_out in injected[:, 0]:
        clean &= np.abs(valid_t - t_out) > 0.02
    assert (gps.status[clean] == 1).sum() <= 2  # hardly a good measurement is refused
    assert outcome.summary["position_rms_m"] < 0.1


def test_a_gyro_bias_step_is_tracked(simulated_log: SimLog, config_file: Path) -> None:
    """A 0.01 rad/s step in the z gyro bias at 25 s: the estimate follows it (at the pace
    Table 2's bias random walk and the heading noise allow: a time constant of ~20 s)."""
    log = simulated_log("fig16", 60.0, seed=2, imu__bias_step_time_s=25.0)
    outcome, err = _replay(log, config_file)
    est = estimate_stream(outcome.result)
    t = _seconds(err, log)
    truth = log["truth"]
    t_truth = (truth.t_ns - truth.t_ns[0]) * 1e-9
    true_bz = np.interp(t, t_truth, truth["gyro_bias_z_radps"])
    est_bz = est["gyro_bias_z_radps"][err.index]
    before = (t > 20) & (t < 25)
    late = t > 55
    assert np.abs(est_bz[before] - true_bz[before]).max() < 0.002
    assert est_bz[late].min() - est_bz[before].mean() > 0.006  # moved most of the 0.01 step
    assert np.abs(est_bz[late] - true_bz[late]).max() < 0.4 * 0.01
    # While the bias is being learnt the heading innovations, whose S and gain carry the
    # tilt the field's projection puts in them (aid/mag_heading.hpp), also move the states
    # correlated with the tilt: 2.6° of roll at the worst (1.8° with a heading-only H,
    # whose S was several times too small in agile flight).
    assert np.degrees(err.angle_rad[t > 6]).max() < 3.0
