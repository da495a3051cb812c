"""nav_tune.tuning.recovery: the effective latencies of a simulated log, against its truth stream."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from nav_tune.log import Log
from nav_tune.tuning.recovery import effective_latencies, nominal_latencies

from .conftest import NOISE_FREE


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


def _antenna_truth(log_: Log) -> tuple[np.ndarray, np.ndarray]:
    """Truth times (host ns as float s) and the antenna position there, NED."""
    tr = log_["truth"]
    q = np.stack([tr[c] for c in ("qw", "qx", "qy", "qz")], axis=1)
    arm = np.asarray(log_.vehicle["gps_antenna_position_m"], dtype=np.float64)
    p = np.stack([tr["pn_m"], tr["pe_m"], tr["pd_m"]], axis=1) + _quat_to_matrix(q) @ arm
    return (tr.t_ns - tr.t_ns[0]).astype(np.float64) * 1e-9, p


def _position_misfit(log_: Log, delay_s: float) -> float:
    """RMS of GPS position − truth antenna position at (host time − delay), m."""
    t, p = _antenna_truth(log_)
    g = log_["gps_position"]
    tg = (g.t_ns - log_["truth"].t_ns[0]).astype(np.float64) * 1e-9 - delay_s
    z = np.stack([g["pn_m"], g["pe_m"], g["pd_m"]], axis=1)
    inside = (tg > t[0]) & (tg < t[-1])
    ref = np.stack([np.interp(tg[inside], t, p[:, i]) for i in range(3)], axis=1)
    return float(np.sqrt(np.mean((ref - z[inside]) ** 2)))


@pytest.fixture(scope="module")
def noise_free(simulated_log: Callable[..., Log]) -> Log:
    return simulated_log(
        "aggressive", 30.0, 1, **{k.replace(".", "__"): v for k, v in NOISE_FREE.items()}
    )


def test_measured_delays_match_the_settings(noise_free: Log) -> None:
    measured, nominal = effective_latencies(noise_free), nominal_latencies(noise_free)
    for name in ("imu_delay_s", "gps_position_delay_s", "gps_velocity_delay_s"):
        assert getattr(measured, name) == pytest.approx(getattr(nominal, name), abs=5e-5), name
    # The read delays are not small: the nominal latencies are not what a replay finds.
    sim = noise_free.metadata["simulation"]
    assert measured.gps_position_delay_s - sim["gps.position_latency_s"] > 1e-3
    assert measured.gps_velocity_delay_s - sim["gps.velocity_latency_s"] > 1e-3


def test_gps_position_delay_is_the_truths(noise_free: Log) -> None:
    """A noise-free GPS position is the truth's antenna position one measured delay
    before its host time: shifting the delay by 0.5 ms either way fits worse."""
    delay = effective_latencies(noise_free).gps_position_delay_s
    best = _position_misfit(noise_free, delay)
    assert best < 2e-3  # m: float32 BESTPOS geodetic rounding and interpolation only
    assert best < _position_misfit(noise_free, delay - 5e-4)
    assert best < _position_misfit(noise_free, delay + 5e-4)


def test_replay_latency_offsets_by_the_imu_clock(noise_free: Log) -> None:
    e = effective_latencies(noise_free, imu_latency_s=0.008)
    assert e.clock_offset_s == pytest.approx(e.imu_delay_s - 0.008)
    assert e.gps_position_latency_s == pytest.approx(e.gps_position_delay_s - e.clock_offset_s)
    assert e.gps_velocity_latency_s == pytest.approx(e.gps_velocity_delay_s - e.clock_offset_s)
