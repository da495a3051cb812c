"""Autocovariance least squares (nav_tune.tuning.acls) against the simulator's known noise.

The ALS model is checked where it must be exact (at θ = 1 it *is* the filter's own
covariance, update by update), on a synthetic linear case where the truth is known to the
last digit, and on a simulated flight replayed with the GPS noise configured far from the
truth (the latencies, lever arms and IMU noise the simulator injected are given, as the
likelihood fit's start has them), where the GPS variances must come back.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from nav_tune.log import Log
from nav_tune.replay import driver, oracle
from nav_tune.replay.config import FilterConfig
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning import acls
from nav_tune.tuning.recovery import tuning_truths

from .conftest import WHITE_NOISE

SimLog = Callable[..., Log]
IMU_LATENCY_S = 0.008
IMU_DT_S = 0.01  # the simulator's 100 Hz IMU


def _truth_config(log: Log, truth: dict[str, float]) -> FilterConfig:
    """The log's configuration with the latencies, mounts and IMU noise the simulator
    injected (the GPS noise left at the configuration's, 25–100× the truth)."""
    values: dict[str, Any] = {
        "filter.imu_latency_s": IMU_LATENCY_S,
        "gps.position_latency_s": truth["gps_pos_lat"],
        "gps.velocity_latency_s": truth["gps_vel_lat"],
        "mag.latency_s": truth["mag_lat"],
        "sonar.latency_s": truth["sonar_lat"],
        "radar.latency_s": truth["radar_lat"],
        "gps.antenna_position_m": tuple(truth[f"arm{i}"] for i in range(3)),
        "sonar.position_m": tuple(truth[f"sonar{i}"] for i in range(3)),
        "radar.position_m": tuple(truth[f"radar{i}"] for i in range(3)),
        "process.accel_var_m2ps3": (truth["accel_sigma"] ** 2 * IMU_DT_S,) * 3,
        "process.quat_var_ps": truth["gyro_sigma"] ** 2 * IMU_DT_S / 4,
    }
    return resolve_for_log(log, None).config.with_values(values)


@pytest.fixture(scope="module")
def flight(simulated_log: SimLog) -> tuple[Log, dict[str, float]]:
    log = simulated_log("aggressive", 120.0, seed=1, **WHITE_NOISE)
    return log, tuning_truths(log, IMU_LATENCY_S)


def test_at_the_configuration_the_model_is_the_filters_own_covariance(
    flight: tuple[Log, dict[str, float]],
) -> None:
    """Σ(θ = 1) carried by the tracker is the filter's P: H Σ Hᵀ + R equals the filter's S
    at every accepted update (to rounding), for every aid source — the bookkeeping of every
    map (propagation, Joseph update with the heading's projected gain, renormalisation)."""
    log, truth = flight
    config = _truth_config(log, truth)
    inputs = driver.replay_inputs(log, config)
    init = driver.initial_state(log, inputs, config)
    tracker = acls.Tracker(acls.components_of(config, inputs), check=True)
    oracle.oracle_replay(acls.until(inputs, 40.0), config, init, 1e9, observer=tracker)
    assert len(tracker.s_pairs) > 1000
    worst = max(
        float(np.max(np.abs(filt - model)) / np.max(np.abs(filt)))
        for filt, model in tracker.s_pairs
    )
    assert worst < 1e-10


def test_the_least_squares_returns_the_scales_the_products_were_made_of() -> None:
    """Normal equations of exact products (target = coefficients · θ_true) give θ_true in
    the fit and every replicate, and a component no product depends on is NaN (not fitted)
    rather than whatever the solver leaves it at."""
    rng = np.random.default_rng(3)
    theta = np.array([0.5, 2.0, 1.0, 7.0])
    blocks = acls._Blocks(4)
    for b in range(20):
        coef = rng.normal(size=(50, 4))
        coef[:, 3] = 0.0  # nothing informs the last component
        blocks.add(b, coef, coef @ theta)
    fitted = acls.fit_blocks(blocks, n_bootstrap=20)
    np.testing.assert_allclose(fitted[:, :3], np.broadcast_to(theta[:3], (21, 3)), atol=1e-6)
    assert np.isnan(fitted[:, 3]).all()


def test_the_gps_noise_comes_back_from_a_configuration_25_times_too_noisy(
    flight: tuple[Log, dict[str, float]],
) -> None:
    """The simulator's GPS σ (10/10/20 mm, 20/20/30 mm/s) from a filter configured with
    Table 2's (50/50/70 mm, 50/50/70 mm/s), two ALS passes: each variance within 25 % of the
    truth and reported excited, and at least 5 of the 6 intervals hold the truth (six
    honest 95 % intervals all do on 74 % of flights only). Measured at seed 1: +22 %
    (north position, its interval 1.05–1.42 × the truth: the miss), the others within
    13 %. The process noise, which a filter this far from its optimal gain says little
    about, is not asserted."""
    log, truth = flight
    config = _truth_config(log, truth)
    inputs = driver.replay_inputs(log, config)
    init = driver.initial_state(log, inputs, config)
    fit = acls.fit_acls(inputs, config, init, iterations=2, span_s=120.0, n_bootstrap=100)
    params = acls.acls_parameters(fit, config, config, where="the test's configuration")
    # The mean R each GPS scale multiplied, back in the input configuration's terms (the
    # second pass ran at R × θ₁): the configured variance itself.
    labels = [c.label for c in fit.components]
    for axis in range(3):
        i = labels.index(f"gps.position_var_m2[{axis}]")
        assert fit.mean_r[i] == pytest.approx(config.gps.position_var_m2[axis], rel=1e-9)
    covered = []
    for key, name in (
        ("gps.position_var_m2", "pos_sigma"),
        ("gps.velocity_var_m2ps2", "vel_sigma"),
    ):
        p = params[key]
        assert p.method == "acls"
        for axis in range(3):
            true_var = truth[f"{name}{axis}"] ** 2
            assert p.excited[axis], (key, axis, p.ci95[axis])
            assert abs(p.value[axis] / true_var - 1.0) < 0.25, (key, axis, p.value[axis], true_var)
            lo, hi = p.ci95[axis]
            covered.append(lo <= true_var <= hi)
    assert sum(covered) >= 5, covered
