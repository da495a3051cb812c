"""The residual fit against the smoother's reference (tuning/residual.py): the cvxpy fit on
synthetic residuals with a known R, and the GPS noise of a simulated aggressive flight."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from nav_tune.log import Log
from nav_tune.replay.config import ResolvedConfig
from nav_tune.replay.run import resolve_for_log
from nav_tune.tuning.parameter import Parameter
from nav_tune.tuning.recovery import effective_latencies
from nav_tune.tuning.residual import fit_covariance, fit_range_sigma, residual_noise_of_log

from .conftest import SIMULATOR_LATENCIES, WHITE_NOISE

SimLog = Callable[..., Log]

CLEAN = WHITE_NOISE


def _synthetic(
    r_true: np.ndarray, n: int, seed: int, outliers: int = 0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residuals of a smoother that used the measurement: e ~ N(0, R − HPHᵀ), HPHᵀ a known
    fraction (10–60 %) of R varying per record, 10 Hz; ``outliers`` gross ones."""
    rng = np.random.default_rng(seed)
    frac = rng.uniform(0.1, 0.6, size=n)
    hph = frac[:, None, None] * r_true[None]
    chol = np.linalg.cholesky(r_true)
    e = np.sqrt(1.0 - frac)[:, None] * (rng.standard_normal((n, len(r_true))) @ chol.T)
    if outliers:
        idx = rng.choice(n, size=outliers, replace=False)
        e[idx] += 30.0 * np.sqrt(np.diag(r_true))
    return e, hph, 0.1 * np.arange(n)


def test_diagonal_fit_recovers_r_minus_hph_and_covers_it() -> None:
    r_true = np.diag([1e-4, 4e-4, 9e-4])
    e, hph, t = _synthetic(r_true, 3000, seed=11, outliers=15)
    fit = fit_covariance(e, hph, t, structure="diag", seed=1)
    np.testing.assert_allclose(np.diag(fit.r), np.diag(r_true), rtol=0.08)
    assert np.all(np.diag(fit.lo) <= np.diag(r_true))
    assert np.all(np.diag(r_true) <= np.diag(fit.hi))
    assert fit.rejected >= 15  # the gross outliers are gated out
    assert np.count_nonzero(fit.r - np.diag(np.diag(fit.r))) == 0
    # The residuals alone (without H P Hᵀ) would be ~35 % low: the fit is not just their spread.
    spread = (1.4826 * np.median(np.abs(e), axis=0)) ** 2
    assert np.all(spread < 0.8 * np.diag(r_true))


def test_full_fit_recovers_correlations_and_respects_the_floor() -> None:
    a = np.array([[1.0, 0.0, 0.0], [0.6, 0.8, 0.0], [-0.3, 0.2, 0.9]]) * 0.02
    r_true = a @ a.T
    e, hph, t = _synthetic(r_true, 4000, seed=12)
    fit = fit_covariance(e, hph, t, structure="full", seed=2)
    np.testing.assert_allclose(fit.r, r_true, atol=0.1 * np.max(np.diag(r_true)))
    assert np.all((fit.lo <= r_true + 1e-12) & (r_true <= fit.hi + 1e-12))
    # A floor above the truth binds: R − floor·I ⪰ 0.
    floor = 2.0 * float(np.max(np.linalg.eigvalsh(r_true)))
    bound = fit_covariance(e, hph, t, structure="full", floor=floor, n_bootstrap=5)
    assert np.min(np.linalg.eigvalsh(bound.r)) >= floor * (1 - 1e-3)


def test_range_sigma_fits_sigma0_and_fraction_on_range_bins() -> None:
    rng = np.random.default_rng(5)
    n = 3000
    ranges = 1.0 + 9.0 * rng.uniform(size=n)
    sigma = 0.03 + 0.02 * ranges
    hph = 0.3 * sigma**2
    e = np.sqrt(sigma**2 - hph) * rng.standard_normal(n)
    fit = fit_range_sigma(ranges, e, hph, 0.05 * np.arange(n), prior_fraction=0.01, seed=3)
    assert fit.fitted_fraction
    assert fit.sigma0_ci95[0] <= 0.03 <= fit.sigma0_ci95[1]
    assert fit.fraction_ci95[0] <= 0.02 <= fit.fraction_ci95[1]
    assert abs(fit.fraction - 0.02) < 0.003


def _truth_like(log: Log) -> ResolvedConfig:
    """examples/simulator_latencies.toml with the simulation's IMU and GPS noise, lever arms and the
    GPS latencies it effectively had (nav_tune.tuning.recovery: the nominal ones plus the read
    delays, a few ms: at the aggressive flight's accelerations 4 ms of velocity latency is
    2 cm/s, the size of the noise)."""
    sim: dict[str, Any] = log.metadata["simulation"]
    base = resolve_for_log(log, SIMULATOR_LATENCIES)
    lat = effective_latencies(log, base.config.imu_latency_s)
    dt = 1.0 / float(sim["imu.rate_hz"])
    values = {
        # The IMU's white noise and bias walks as the filter's Q (replay/config.py: σ²·dt):
        # the defaults' Q is 100× the simulated IMU's, and the reference's P with it.
        "process.accel_var_m2ps3": (float(sim["imu.accel_noise_mps2"]) ** 2 * dt,) * 3,
        "process.quat_var_ps": float(sim["imu.gyro_noise_radps"]) ** 2 * dt / 4.0,
        "process.accel_bias_var_m2ps5": float(sim["imu.accel_bias_walk_mps2_per_sqrt_s"]) ** 2,
        "process.gyro_bias_var_rad2ps3": float(sim["imu.gyro_bias_walk_radps_per_sqrt_s"]) ** 2,
        "gps.position_var_m2": tuple(np.asarray(sim["gps.position_noise_m"]) ** 2),
        "gps.velocity_var_m2ps2": tuple(np.asarray(sim["gps.velocity_noise_mps"]) ** 2),
        "gps.antenna_position_m": tuple(sim["gps.antenna_position_m"]),
        "filter.imu_position_m": tuple(sim["imu.position_m"]),
        "gps.position_latency_s": lat.gps_position_latency_s,
        "gps.velocity_latency_s": lat.gps_velocity_latency_s,
    }
    return ResolvedConfig(base.config.with_values(values), dict(base.sources), base.path)


@pytest.fixture(scope="module")
def aggressive(simulated_log: SimLog) -> tuple[Log, dict[str, Parameter]]:
    log = simulated_log("aggressive", 60.0, seed=1, **CLEAN)
    params, _ = residual_noise_of_log(log, _truth_like(log), config_path=SIMULATOR_LATENCIES)
    return log, params


def test_gps_noise_of_a_simulated_flight_is_recovered(
    aggressive: tuple[Log, dict[str, Parameter]],
) -> None:
    log, params = aggressive
    sim = log.metadata["simulation"]
    for key, truth_key in (
        ("gps.position_var_m2", "gps.position_noise_m"),
        ("gps.velocity_var_m2ps2", "gps.velocity_noise_mps"),
    ):
        p = params[key]
        truth = np.asarray(sim[truth_key], dtype=np.float64)
        sigma = np.sqrt(np.asarray(p.value))
        print(key, "σ", sigma, "truth", truth, "ci95 σ", np.sqrt(np.asarray(p.ci95)).tolist())
        assert p.method == "residual" and p.unit in ("m²", "(m/s)²")
        np.testing.assert_allclose(sigma, truth, rtol=0.2, err_msg=key)
        assert all(p.covers(truth**2)), (key, p.ci95, truth**2)
        assert all(p.excited)
        assert all(hi / lo < 1.8 for lo, hi in p.ci95), p.ci95  # informative, not just wide
        # The residuals' own spread is below R: the reference absorbed part of it.
        assert all(0.0 < f < 0.5 for f in p.extra["absorbed_fraction"])
    # The gyro noise through the 1.3 m GPS lever arm is in the velocity residuals, not in R.
    assert max(params["gps.velocity_var_m2ps2"].extra["lever_arm_gyro_var"]) > 2e-5
    # Every aid source with residuals gives its keys, named by its row.
    assert {"mag.heading_var_rad2", "sonar.sigma0_m", "sonar.sigma_fraction"} <= set(params)


def test_iterating_from_the_defaults_converges_on_the_gps_position_noise(
    simulated_log: SimLog,
) -> None:
    """From Table 2's GPS variances (σ 5 cm, 5× the truth) a single pass is pulled towards the
    prior — the reference's P is the posterior for the configured R and absorbs most of it —
    and smoothing again with the fitted R converges on the truth."""
    log = simulated_log("aggressive", 60.0, seed=1, **CLEAN)
    truth = np.asarray(log.metadata["simulation"]["gps.position_noise_m"], dtype=np.float64)
    resolved = resolve_for_log(log, SIMULATOR_LATENCIES)
    params, _ = residual_noise_of_log(log, resolved, config_path=SIMULATOR_LATENCIES, iterations=3)
    p = params["gps.position_var_m2"]
    sigma = np.sqrt(np.asarray(p.value))
    print("from the defaults: σ", sigma, "ci95 σ", np.sqrt(np.asarray(p.ci95)).tolist())
    assert p.prior == resolved.config.gps.position_var_m2  # the input configuration's
    np.testing.assert_allclose(sigma, truth, rtol=0.2)
    assert all(p.covers(truth**2))
